/* The MHE window's state beside the solver's data (mhe_window.c; sizes of riccati_active_set.h). */
typedef struct {
    real x_filt[4];
    real P_filt[4][4];
    real prior_x[KR_N1][4];
    real prior_P[KR_N1][4][4];
    real y_win[KR_N1][2];
    signed char valid_win[KR_N1];
    real prev[KR_N1][4]; /* the last window's solution (have_prev: it exists) */
    int have_prev;
    int first;
    int count;
} mw_window;

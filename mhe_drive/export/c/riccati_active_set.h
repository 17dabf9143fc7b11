/*
 * The data of the active-set method of riccati_active_set.c: the window QP, its solution
 * and the work arrays, for sizes fixed at compile time.
 *
 * Needs before it: the type `real` and the sizes KR_N, KR_NX, KR_NW, KR_NC (0 allowed),
 * KR_CAP (most held rows, and columns computed, per solve). KR_DUALS 0 leaves out the
 * multipliers lam and y (and their columns, CAP N nx reals); the primal solution and the
 * active set are the same. KR_B_IDENTITY 1: every B_k is the identity (not stored).
 */

#ifndef KR_DUALS
#define KR_DUALS 1
#endif

#define KR_N1 (KR_N + 1)
#define KR_MR (KR_N1 * KR_NX + KR_N * KR_NW + KR_N1 * KR_NC)
#if KR_NC > 0
#define KR_NCA KR_NC
#else
#define KR_NCA 1
#endif
/* inequality rows of a stage as the interior point writes them: [x; -x; C x; -C x], [w; -w] */
#define KR_MXW (2 * KR_NX + 2 * KR_NC)
#define KR_MWW (2 * KR_NW)
#ifndef KR_IPM
#define KR_IPM 0
#endif
#ifndef KR_B_IDENTITY
#define KR_B_IDENTITY 0
#endif
#if KR_B_IDENTITY && KR_NX != KR_NW
#error "KR_B_IDENTITY needs nw = nx"
#endif
/* KR_CONST_RW: the name of a constant (nw, nw) array that is every R_k, with r_k = 0 (then
   neither is stored: the RAM of a small target); not with the interior point */
#if KR_IPM && defined(KR_CONST_RW)
#error "the interior point (KR_IPM) reads R_k and r_k from the data: no KR_CONST_RW"
#endif
#if KR_IPM && !KR_DUALS
#error "the interior point (KR_IPM) needs the multipliers (KR_DUALS)"
#endif
typedef struct {
    /* the window: set by the caller before each solve */
    real A[KR_N][KR_NX][KR_NX];
#if !KR_B_IDENTITY
    real B[KR_N][KR_NX][KR_NW];
#endif
    real c[KR_N][KR_NX];
    real Q[KR_N1][KR_NX][KR_NX];
    real q[KR_N1][KR_NX];
#ifndef KR_CONST_RW
    real Rw[KR_N][KR_NW][KR_NW];
    real r[KR_N][KR_NW];
#endif
    real C[KR_N1][KR_NCA][KR_NX];
    real lb[KR_MR];
    real ub[KR_MR];
    /* the solution: primal, dynamics and bound multipliers, active set (+1 upper,
       -1 lower, 0 free; the working set on entry: the warm start) */
    real x[KR_N1][KR_NX];
    real w[KR_N][KR_NW];
#if KR_DUALS
    real lam[KR_N][KR_NX];
    real y[KR_MR];
#endif
    signed char act[KR_MR];
    /* the Riccati factorization and the unconstrained solution z_0 */
    real Pm[KR_N1][KR_NX][KR_NX];
    real Kg[KR_N][KR_NW][KR_NX];
    real Lww[KR_N][KR_NW][KR_NW];
    real L0[KR_NX][KR_NX];
    real pv[KR_N1][KR_NX];
    real kff[KR_N][KR_NW];
    real x0[KR_N1][KR_NX];
    real w0[KR_N][KR_NW];
    real l0[KR_N][KR_NX];
    /* the columns of the held rows and the Schur complement */
    real cx[KR_CAP][KR_N1][KR_NX];
    real cw[KR_CAP][KR_N][KR_NW];
#if KR_DUALS
    real cl[KR_CAP][KR_N][KR_NX];
#endif
    real S[KR_CAP][KR_CAP]; /* its Cholesky factor in place */
    real nu[KR_CAP];
    real work[KR_CAP];
    short col_of[KR_MR];
    short rows[KR_CAP];
    /* columns computed by the last solve (a diagnostic of KR_CAP) */
    int ncol;
#if KR_IPM
    /* the interior point (riccati_ipm.c): the rows G z <= h with their mask (1: a finite
       bound), slacks s, multipliers z (kept between solves: the warm start), the barrier
       weights W = Z / S, residuals and steps; its steps dx, dw, dlam are x0, w0, l0 */
    real hx[KR_N1][KR_MXW], mx[KR_N1][KR_MXW], sx[KR_N1][KR_MXW], zx[KR_N1][KR_MXW];
    real Wx[KR_N1][KR_MXW], rgx[KR_N1][KR_MXW], rcx[KR_N1][KR_MXW], tx[KR_N1][KR_MXW];
    real dsx[KR_N1][KR_MXW], dzx[KR_N1][KR_MXW], dsx_a[KR_N1][KR_MXW], dzx_a[KR_N1][KR_MXW];
    real hw[KR_N][KR_MWW], mw[KR_N][KR_MWW], sw[KR_N][KR_MWW], zw[KR_N][KR_MWW];
    real Ww[KR_N][KR_MWW], rgw[KR_N][KR_MWW], rcw[KR_N][KR_MWW], tw[KR_N][KR_MWW];
    real dsw[KR_N][KR_MWW], dzw[KR_N][KR_MWW], dsw_a[KR_N][KR_MWW], dzw_a[KR_N][KR_MWW];
    real rx[KR_N1][KR_NX], g[KR_N1][KR_NX], re[KR_N][KR_NX];
    real rw[KR_N][KR_NW], hh[KR_N][KR_NW];
#endif
} kr_qp;

/*
 * The MHE window of paper 001 (formulations/mhe.py, formulations/_mhe_kernels.py) on the
 * active-set solver's data (riccati_active_set.c, which comes before this fragment):
 * the speed-scheduled Luenberger transition (formulations/active_flux.py:
 * luenberger_transition, eq. 14-15), the Kalman filter of the arrival cost (eq. 20) and
 * one sample's shift and rewrite of the window (advance_window), the tangent half-planes
 * of the flux lower bound (flux_halfplanes).
 *
 * Needs before it: `real`, R(), R_SQRT, R_FABS, R_SIN, R_COS, R_EXP, R_HYPOT, INFINITY, the
 * window's state mw_window (mhe_window.h), the sizes of riccati_active_set.h (KR_N, KR_NX = 4, KR_NW = 4, KR_NC) and the model constants
 * MW_R [ohm], MW_L_Q [H], MW_TS [s], MW_TERMS, MW_ZETA, MW_OMEGA_C [rad/s], MW_Z1 (the
 * current-error pole exp(-kappa R / L_q Ts)), MW_ARRIVAL_SCALE and the row offsets
 * MW_NV (2 with a residual bound, else 0), MW_NPSI (1 with a flux lower bound, else 0).
 */

/* a complex number, with the arithmetic of the Python kernels (numba's complex division) */
typedef struct {
    real re;
    real im;
} mw_cplx;

static mw_cplx mw_c(real re, real im)
{
    mw_cplx z;
    z.re = re;
    z.im = im;
    return z;
}

static mw_cplx mw_add(mw_cplx a, mw_cplx b)
{
    return mw_c(a.re + b.re, a.im + b.im);
}

static mw_cplx mw_sub(mw_cplx a, mw_cplx b)
{
    return mw_c(a.re - b.re, a.im - b.im);
}

static mw_cplx mw_mul(mw_cplx a, mw_cplx b)
{
    return mw_c(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}

static mw_cplx mw_scale(real s, mw_cplx a)
{
    return mw_c(s * a.re, s * a.im);
}

static mw_cplx mw_div(mw_cplx a, mw_cplx b)
{
    real ratio, denom;
    if (R_FABS(b.re) >= R_FABS(b.im)) {
        ratio = b.im / b.re;
        denom = b.re + b.im * ratio;
        return mw_c((a.re + a.im * ratio) / denom, (a.im - a.re * ratio) / denom);
    }
    ratio = b.re / b.im;
    denom = b.re * ratio + b.im;
    return mw_c((a.re * ratio + a.im) / denom, (a.im * ratio - a.re) / denom);
}

/* The transition x_{k+1} = F x_k + c + w_k at speed omega [rad/s] (001 eq. 14-15):
   F = A_d - L C, c = B_d u + L y, L = 0 without feedback (a sample without a measurement). */
static void mw_transition(real omega, const real u[2], const real y[2], int feedback, real F[4][4], real c[4])
{
    const mw_cplx al = mw_c(-MW_R / MW_L_Q, R(0.0));
    const mw_cplx be = mw_c(R(0.0), -omega);
    const mw_cplx ga = mw_c(R(0.0), omega);
    mw_cplx s11 = mw_c(R(0.0), R(0.0)), s12 = s11, s22 = s11;
    mw_cplx p11 = mw_c(R(1.0), R(0.0)), p12 = mw_c(R(0.0), R(0.0)), p22 = p11;
    mw_cplx a11, a12, a22, b1, l1, l2, blk[3];
    real coef = MW_TS;
    real Bd[4][2], L[4][2];
    int n, r, i;
    for (n = 0; n < MW_TERMS; ++n) {
        s11 = mw_add(s11, mw_scale(coef, p11));
        s12 = mw_add(s12, mw_scale(coef, p12));
        s22 = mw_add(s22, mw_scale(coef, p22));
        p12 = mw_add(mw_mul(al, p12), mw_mul(be, p22));
        p11 = mw_mul(al, p11);
        p22 = mw_mul(ga, p22);
        coef = coef * MW_TS / (real)(n + 2);
    }
    a11 = mw_add(mw_c(R(1.0), R(0.0)), mw_mul(al, s11));
    a12 = mw_add(mw_mul(al, s12), mw_mul(be, s22));
    a22 = mw_add(mw_c(R(1.0), R(0.0)), mw_mul(ga, s22));
    b1 = mw_c(s11.re / MW_L_Q, s11.im / MW_L_Q);
    l1 = mw_c(R(0.0), R(0.0));
    l2 = l1;
    if (feedback) {
        /* eig(A_d - L C) at z1 = exp(p_1 Ts), z2 = exp(p_2 Ts), 001 eq. 10 */
        real sigma = MW_ZETA * omega * omega / R_SQRT(omega * omega + MW_OMEGA_C * MW_OMEGA_C);
        real e = R_EXP(-sigma * MW_TS);
        mw_cplx z1 = mw_c(MW_Z1, R(0.0));
        mw_cplx z2 = mw_c(e * R_COS(omega * MW_TS), e * R_SIN(omega * MW_TS));
        real mag = R_HYPOT(a12.re, a12.im);
        l1 = mw_sub(mw_sub(mw_add(a11, a22), z1), z2);
        if (!(mag < R(1e-300)) && mag > R(0.0)) {
            l2 = mw_div(mw_mul(mw_sub(z1, a22), mw_sub(z2, a22)), a12);
        }
    }
    KR_UNROLL
    for (r = 0; r < 4; ++r) {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            F[r][i] = R(0.0);
        }
    }
    blk[0] = a11;
    blk[1] = a12;
    blk[2] = a22;
    for (n = 0; n < 3; ++n) {
        int br = n == 2 ? 1 : 0;
        int bc = n == 0 ? 0 : 1;
        F[2 * br][2 * bc] = blk[n].re;
        F[2 * br][2 * bc + 1] = -blk[n].im;
        F[2 * br + 1][2 * bc] = blk[n].im;
        F[2 * br + 1][2 * bc + 1] = blk[n].re;
    }
    KR_UNROLL
    for (r = 0; r < 4; ++r) {
        Bd[r][0] = R(0.0);
        Bd[r][1] = R(0.0);
    }
    Bd[0][0] = b1.re;
    Bd[0][1] = -b1.im;
    Bd[1][0] = b1.im;
    Bd[1][1] = b1.re;
    L[0][0] = l1.re;
    L[0][1] = -l1.im;
    L[1][0] = l1.im;
    L[1][1] = l1.re;
    L[2][0] = l2.re;
    L[2][1] = -l2.im;
    L[3][0] = l2.im;
    L[3][1] = l2.re;
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        F[i][0] -= L[i][0];
        F[i][1] -= L[i][1];
        c[i] = Bd[i][0] * u[0] + Bd[i][1] * u[1] + L[i][0] * y[0] + L[i][1] * y[1];
    }
}


/* Kalman prediction (xn, Pn) = (F x + c, F P F' + Q_w) (001 eq. 20) */
static void mw_kalman_predict(const real F[4][4], const real c[4], const real x[4], const real P[4][4],
                              const real Qw[4][4], real xn[4], real Pn[4][4])
{
    real FP[4][4];
    int i, j, k;
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        xn[i] = c[i];
        KR_UNROLL
        for (j = 0; j < 4; ++j) {
            real acc = R(0.0);
            xn[i] += F[i][j] * x[j];
            KR_UNROLL
            for (k = 0; k < 4; ++k) {
                acc += F[i][k] * P[k][j];
            }
            FP[i][j] = acc;
        }
    }
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        KR_UNROLL
        for (j = 0; j < 4; ++j) {
            Pn[i][j] = Qw[i][j];
        }
    }
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        KR_UNROLL
        for (j = i; j < 4; ++j) {
            real acc = R(0.0);
            KR_UNROLL
            for (k = 0; k < 4; ++k) {
                acc += FP[i][k] * F[j][k];
            }
            Pn[i][j] += acc;
            if (j > i) {
                Pn[j][i] = Pn[i][j];
            }
        }
    }
}

/* Measurement update with C = [I_2, 0] into (x, P) */
static void mw_kalman_update(const real xbar[4], const real Pi[4][4], const real y[2], const real Rv[2][2],
                             real x[4], real P[4][4])
{
    real s11 = Pi[0][0] + Rv[0][0];
    real s12 = R(0.5) * (Pi[0][1] + Pi[1][0] + Rv[0][1] + Rv[1][0]);
    real s22 = Pi[1][1] + Rv[1][1];
    real det = s11 * s22 - s12 * s12;
    real i11 = s22 / det, i12 = -s12 / det, i22 = s11 / det;
    real K[4][2];
    real e0 = y[0] - xbar[0], e1 = y[1] - xbar[1];
    int r, j;
    KR_UNROLL
    for (r = 0; r < 4; ++r) {
        K[r][0] = Pi[r][0] * i11 + Pi[r][1] * i12;
        K[r][1] = Pi[r][0] * i12 + Pi[r][1] * i22;
    }
    KR_UNROLL
    for (r = 0; r < 4; ++r) {
        x[r] = xbar[r] + (K[r][0] * e0 + K[r][1] * e1);
    }
    KR_UNROLL
    for (r = 0; r < 4; ++r) {
        for (j = r; j < 4; ++j) {
            real a = Pi[r][j] - K[r][0] * Pi[0][j] - K[r][1] * Pi[1][j];
            real b = Pi[j][r] - K[j][0] * Pi[0][r] - K[j][1] * Pi[1][r];
            P[r][j] = R(0.5) * (a + b);
            P[j][r] = P[r][j];
        }
    }
}

/* out = P^{-1} of a symmetric positive definite 4x4 P by its Cholesky factor;
   0 when P is not numerically positive definite */
static int mw_inverse4(const real P[4][4], real out[4][4])
{
    real L[4][4], Li[4][4];
    int i, j, k;
    if (!kr_cholesky_stage(1, &P[0][0], &L[0][0])) {
        return 0;
    }
    for (j = 0; j < 4; ++j) { /* Li = L^{-1}, column by column */
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            real acc = i == j ? R(1.0) : R(0.0);
            KR_UNROLL
            for (k = 0; k < i; ++k) {
                acc -= L[i][k] * Li[k][j];
            }
            Li[i][j] = acc / L[i][i];
        }
    }
    for (i = 0; i < 4; ++i) { /* P^{-1} = Li' Li */
        KR_UNROLL
        for (j = 0; j < 4; ++j) {
            real acc = R(0.0);
            KR_UNROLL
            for (k = 0; k < 4; ++k) {
                acc += Li[k][i] * Li[k][j];
            }
            out[i][j] = acc;
        }
    }
    return 1;
}

/* One sample of MHEWindow.advance (prior "window" or "kalman", arrival model "window"):
   the filter alongside, the shift by the transition (F_prev, c_prev) of the step just
   ended and the rewrite of the sample-dependent data of the QP in s. use_prev: the prior
   mean is the last window's estimate of the new first sample (prior "window"). Returns 0
   when the arrival covariance cannot be inverted. */
static int mw_advance(mw_window *win, kr_qp *s, const real F_prev[4][4], const real c_prev[4], const real y[2],
                      int valid, const real Qw[4][4], const real Rv[2][2], const real Rinv[2][2],
                      const real v_lb[2], const real v_ub[2], int use_prev)
{
    real xbar[4], Pi[4][4];
    int k, i, j;
    if (win->first) {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            xbar[i] = win->x_filt[i];
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                Pi[i][j] = win->P_filt[i][j];
            }
        }
    } else {
        mw_kalman_predict(F_prev, c_prev, win->x_filt, (const real (*)[4])win->P_filt, Qw, xbar, Pi);
    }
    win->first = 0;
    ++win->count;
    for (k = 0; k < KR_N; ++k) {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            win->prior_x[k][i] = win->prior_x[k + 1][i];
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                win->prior_P[k][i][j] = win->prior_P[k + 1][i][j];
            }
        }
    }
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        win->prior_x[KR_N][i] = xbar[i];
        KR_UNROLL
        for (j = 0; j < 4; ++j) {
            win->prior_P[KR_N][i][j] = Pi[i][j];
        }
    }
    if (valid) {
        mw_kalman_update(xbar, (const real (*)[4])Pi, y, Rv, win->x_filt, win->P_filt);
    } else {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            win->x_filt[i] = xbar[i];
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                win->P_filt[i][j] = Pi[i][j];
            }
        }
    }
    for (k = 0; k < KR_N - 1; ++k) {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            s->c[k][i] = s->c[k + 1][i];
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                s->A[k][i][j] = s->A[k + 1][i][j];
            }
        }
    }
    KR_UNROLL
    for (i = 0; i < 4; ++i) {
        s->c[KR_N - 1][i] = c_prev[i];
        KR_UNROLL
        for (j = 0; j < 4; ++j) {
            s->A[KR_N - 1][i][j] = F_prev[i][j];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        win->y_win[k][0] = win->y_win[k + 1][0];
        win->y_win[k][1] = win->y_win[k + 1][1];
        win->valid_win[k] = win->valid_win[k + 1];
    }
    win->y_win[KR_N][0] = valid ? y[0] : R(0.0);
    win->y_win[KR_N][1] = valid ? y[1] : R(0.0);
    win->valid_win[KR_N] = (signed char)(valid != 0);
    for (k = 0; k < KR_N1; ++k) {
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            s->q[k][i] = R(0.0);
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                s->Q[k][i][j] = R(0.0);
            }
        }
        if (win->valid_win[k]) {
            for (i = 0; i < 2; ++i) {
                s->Q[k][i][0] = Rinv[i][0];
                s->Q[k][i][1] = Rinv[i][1];
                s->q[k][i] = -(Rinv[i][0] * win->y_win[k][0] + Rinv[i][1] * win->y_win[k][1]);
            }
        }
#if MW_NV > 0
        for (j = 0; j < 2; ++j) {
            int row = KR_N1 * KR_NX + KR_N * KR_NW + k * KR_NC + j;
            s->lb[row] = win->valid_win[k] ? win->y_win[k][j] - v_ub[j] : -INFINITY;
            s->ub[row] = win->valid_win[k] ? win->y_win[k][j] - v_lb[j] : INFINITY;
        }
#else
        (void)v_lb;
        (void)v_ub;
#endif
    }
    if (win->count >= KR_N + 1) {
        real Pinv[4][4];
        const real *mean = use_prev ? win->prev[1] : win->prior_x[0];
        if (!mw_inverse4((const real (*)[4])win->prior_P[0], Pinv)) {
            return 0;
        }
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                Pinv[i][j] = Pinv[i][j] / MW_ARRIVAL_SCALE;
            }
        }
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                s->Q[0][i][j] += R(0.5) * (Pinv[i][j] + Pinv[j][i]);
            }
        }
        KR_UNROLL
        for (i = 0; i < 4; ++i) {
            real acc = R(0.0);
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                acc += R(0.5) * (Pinv[i][j] + Pinv[j][i]) * mean[j];
            }
            s->q[0][i] -= acc;
        }
    }
    return 1;
}

#if MW_NPSI > 0
/* Rows cos(phi_k) x_3 + sin(phi_k) x_4 >= psi_min (the last row of each C_k): the direction
   of the last window's estimate of the sample, the newest stage that of F_prev x_prev +
   c_prev, without a last window the filter's estimate */
static void mw_flux_halfplanes(const mw_window *win, kr_qp *s, const real F_prev[4][4], const real c_prev[4],
                               const real x_prev[4], real psi_min)
{
    int k, j;
    for (k = 0; k < KR_N1; ++k) {
        real a, b, mag;
        int row = KR_N1 * KR_NX + KR_N * KR_NW + k * KR_NC + (KR_NC - 1);
        if (win->have_prev && k < KR_N) {
            a = win->prev[k + 1][2];
            b = win->prev[k + 1][3];
        } else if (win->have_prev) {
            a = c_prev[2];
            b = c_prev[3];
            KR_UNROLL
            for (j = 0; j < 4; ++j) {
                a += F_prev[2][j] * x_prev[j];
                b += F_prev[3][j] * x_prev[j];
            }
        } else {
            a = win->x_filt[2];
            b = win->x_filt[3];
        }
        mag = R_SQRT(a * a + b * b);
        if (mag > R(0.0)) {
            s->C[k][KR_NC - 1][2] = a / mag;
            s->C[k][KR_NC - 1][3] = b / mag;
            s->lb[row] = psi_min;
        } else {
            s->lb[row] = -INFINITY;
        }
    }
}
#endif

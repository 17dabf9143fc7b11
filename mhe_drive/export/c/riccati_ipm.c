/*
 * The interior point of the kkt-riccati solver (solvers/kkt/_riccati_kernels.py: ipm_staged,
 * Mehrotra's predictor-corrector with Riccati Newton steps) on the data of
 * riccati_active_set.h (KR_IPM 1), for the windows the active-set method hands over.
 *
 * Rows of stage k: Gx x_k + sx_k = hx_k, Gw w_k + sw_k = hw_k, s >= 0, with
 * Gx = [I; -I; C_k; -C_k], hx = [x_ub; -x_lb; d_ub; -d_lb], Gw = [I; -I], hw = [w_ub; -w_lb],
 * a row without a finite bound masked out (mask 0: s = 1, z = 0). Stopping test and
 * infeasibility certificates as in solvers/kkt/dense.py, on the unscaled data; the
 * iterate (x, w, lam, s, z) is the warm start when asked for (slacks and multipliers
 * floored at the margin).
 *
 * Needs before it: riccati_active_set.c (its factorization and solve) and R_SQRT, R_FABS.
 */

/* statuses of kr_ipm (solvers/kkt/_dense_kernels.py) */
#define KR_IPM_SOLVED 0
#define KR_IPM_SOLVED_INACCURATE 1
#define KR_IPM_PRIMAL_INFEASIBLE 2
#define KR_IPM_DUAL_INFEASIBLE 3
#define KR_IPM_MAX_ITER 4
#define KR_IPM_NUMERICAL_ERROR 5
#define KR_STEP_FRACTION R(0.99)
#define KR_EPS_INFEASIBLE R(1e-8)
#define KR_EPS_SINGULAR R(1e-6)
#define KR_STALL_STEP R(1e-10)
#define KR_REGULARIZATION R(1e-9)

static real kr_max(real a, real b)
{
    return a >= b ? a : b;
}

static real kr_min(real a, real b)
{
    return a <= b ? a : b;
}

static real kr_inf(const real *v, int n)
{
    real out = R(0.0);
    int i;
    for (i = 0; i < n; ++i) {
        real a = R_FABS(v[i]);
        if (a > out) {
            out = a;
        }
    }
    return out;
}

/* largest alpha <= a with v + alpha dv >= 0 */
static real kr_max_step(const real *v, const real *dv, int n, real a)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (dv[i] < R(0.0)) {
            real t = -v[i] / dv[i];
            if (t < a) {
                a = t;
            }
        }
    }
    return a;
}

static void kr_axpy(real *y, real a, const real *x, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        y[i] += a * x[i];
    }
}

/* out = Gx X[k] = [x; -x; C_k x; -C_k x] */
static void kr_gx(const kr_qp *s, const real (*X)[KR_NX], int k, real out[KR_MXW])
{
    int i, j;
    for (i = 0; i < KR_NX; ++i) {
        out[i] = X[k][i];
        out[KR_NX + i] = -X[k][i];
    }
    for (j = 0; j < KR_NC; ++j) {
        real acc = R(0.0);
        for (i = 0; i < KR_NX; ++i) {
            acc += s->C[k][j][i] * X[k][i];
        }
        out[2 * KR_NX + j] = acc;
        out[2 * KR_NX + KR_NC + j] = -acc;
    }
}

/* out[k] += Gx' (M[k] * V[k]) */
static void kr_gxT_add(const kr_qp *s, const real (*V)[KR_MXW], const real (*M)[KR_MXW], int k, real (*out)[KR_NX])
{
    int i, j;
    for (i = 0; i < KR_NX; ++i) {
        out[k][i] += M[k][i] * V[k][i] - M[k][KR_NX + i] * V[k][KR_NX + i];
    }
    for (j = 0; j < KR_NC; ++j) {
        real d = M[k][2 * KR_NX + j] * V[k][2 * KR_NX + j] - M[k][2 * KR_NX + KR_NC + j] * V[k][2 * KR_NX + KR_NC + j];
        if (d != R(0.0)) {
            for (i = 0; i < KR_NX; ++i) {
                out[k][i] += s->C[k][j][i] * d;
            }
        }
    }
}

/* out = Gw X[k] = [w; -w] */
static void kr_gw(const real (*X)[KR_NW], int k, real out[KR_MWW])
{
    int i;
    for (i = 0; i < KR_NW; ++i) {
        out[i] = X[k][i];
        out[KR_NW + i] = -X[k][i];
    }
}

/* out[k] += Gw' (M[k] * V[k]) */
static void kr_gwT_add(const real (*V)[KR_MWW], const real (*M)[KR_MWW], int k, real (*out)[KR_NW])
{
    int i;
    for (i = 0; i < KR_NW; ++i) {
        out[k][i] += M[k][i] * V[k][i] - M[k][KR_NW + i] * V[k][KR_NW + i];
    }
}

/* the rows' h and mask from the bounds lb, ub of the canonical rows */
static void kr_ipm_rows(kr_qp *s)
{
    int k, i, j = 0;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i, ++j) {
            s->mx[k][i] = s->ub[j] != INFINITY ? R(1.0) : R(0.0);
            s->hx[k][i] = s->ub[j] != INFINITY ? s->ub[j] : R(0.0);
            s->mx[k][KR_NX + i] = s->lb[j] != -INFINITY ? R(1.0) : R(0.0);
            s->hx[k][KR_NX + i] = s->lb[j] != -INFINITY ? -s->lb[j] : R(0.0);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i, ++j) {
            s->mw[k][i] = s->ub[j] != INFINITY ? R(1.0) : R(0.0);
            s->hw[k][i] = s->ub[j] != INFINITY ? s->ub[j] : R(0.0);
            s->mw[k][KR_NW + i] = s->lb[j] != -INFINITY ? R(1.0) : R(0.0);
            s->hw[k][KR_NW + i] = s->lb[j] != -INFINITY ? -s->lb[j] : R(0.0);
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NC; ++i, ++j) {
            int u = 2 * KR_NX + i, l = 2 * KR_NX + KR_NC + i;
            s->mx[k][u] = s->ub[j] != INFINITY ? R(1.0) : R(0.0);
            s->hx[k][u] = s->ub[j] != INFINITY ? s->ub[j] : R(0.0);
            s->mx[k][l] = s->lb[j] != -INFINITY ? R(1.0) : R(0.0);
            s->hx[k][l] = s->lb[j] != -INFINITY ? -s->lb[j] : R(0.0);
        }
    }
}

/* kr_riccati_factor with the barrier weights, retried once with rho I added to every stage
   Hessian (a singular but convex LQ problem becomes solvable) */
static int kr_factor_regularized(kr_qp *s)
{
    real rho;
    int k, i;
    if (kr_riccati_factor(s, (const real (*)[KR_MXW])s->Wx, (const real (*)[KR_MWW])s->Ww)) {
        return 1;
    }
    rho = kr_max(kr_max(R(1.0), kr_inf(&s->Q[0][0][0], KR_N1 * KR_NX * KR_NX)),
                 kr_inf(&s->Rw[0][0][0], KR_N * KR_NW * KR_NW));
    rho = KR_REGULARIZATION * rho;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            s->Wx[k][i] += rho;
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i) {
            s->Ww[k][i] += rho;
        }
    }
    return kr_riccati_factor(s, (const real (*)[KR_MXW])s->Wx, (const real (*)[KR_MWW])s->Ww);
}

/* stationarity rx, rw, dynamics re and inequality rgx, rgw residuals */
static void kr_residuals(kr_qp *s)
{
    real vx[KR_MXW], vw[KR_MWW];
    int k, i, j;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            real acc = s->q[k][i];
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Q[k][i][j] * s->x[k][j];
            }
            if (k < KR_N) {
                for (j = 0; j < KR_NX; ++j) {
                    acc += s->A[k][j][i] * s->lam[k][j];
                }
            }
            if (k > 0) {
                acc -= s->lam[k - 1][i];
            }
            s->rx[k][i] = acc;
        }
        kr_gxT_add(s, (const real (*)[KR_MXW])s->zx, (const real (*)[KR_MXW])s->mx, k, s->rx);
        kr_gx(s, (const real (*)[KR_NX])s->x, k, vx);
        for (i = 0; i < KR_MXW; ++i) {
            s->rgx[k][i] = s->mx[k][i] * (vx[i] + s->sx[k][i] - s->hx[k][i]);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i) {
            real acc = s->r[k][i];
            for (j = 0; j < KR_NW; ++j) {
                acc += s->Rw[k][i][j] * s->w[k][j];
            }
#if KR_B_IDENTITY
            acc += s->lam[k][i];
#else
            for (j = 0; j < KR_NX; ++j) {
                acc += s->B[k][j][i] * s->lam[k][j];
            }
#endif
            s->rw[k][i] = acc;
        }
        kr_gwT_add((const real (*)[KR_MWW])s->zw, (const real (*)[KR_MWW])s->mw, k, s->rw);
        kr_gw((const real (*)[KR_NW])s->w, k, vw);
        for (i = 0; i < KR_MWW; ++i) {
            s->rgw[k][i] = s->mw[k][i] * (vw[i] + s->sw[k][i] - s->hw[k][i]);
        }
        for (i = 0; i < KR_NX; ++i) {
            real acc = s->c[k][i] - s->x[k + 1][i];
            for (j = 0; j < KR_NX; ++j) {
                acc += s->A[k][i][j] * s->x[k][j];
            }
#if KR_B_IDENTITY
            acc += s->w[k][i];
#else
            for (j = 0; j < KR_NW; ++j) {
                acc += s->B[k][i][j] * s->w[k][j];
            }
#endif
            s->re[k][i] = acc;
        }
    }
}

/* Newton step for the complementarity right-hand sides rcx, rcw into (x0, w0, l0) = (dx, dw,
   dlam) and dsx, dzx, dsw, dzw: t = S^-1 (Z r_g - r_c), LQ terms g = r_x + Gx't,
   h = r_w + Gw't, e = r_e; then dz = W G d + t and ds = -r_g - G d */
static void kr_newton_step(kr_qp *s)
{
    real vx[KR_MXW], vw[KR_MWW];
    int k, i;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            s->tx[k][i] = s->mx[k][i] * (s->zx[k][i] * s->rgx[k][i] - s->rcx[k][i]) / s->sx[k][i];
        }
        for (i = 0; i < KR_NX; ++i) {
            s->g[k][i] = s->rx[k][i];
        }
        kr_gxT_add(s, (const real (*)[KR_MXW])s->tx, (const real (*)[KR_MXW])s->mx, k, s->g);
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            s->tw[k][i] = s->mw[k][i] * (s->zw[k][i] * s->rgw[k][i] - s->rcw[k][i]) / s->sw[k][i];
        }
        for (i = 0; i < KR_NW; ++i) {
            s->hh[k][i] = s->rw[k][i];
        }
        kr_gwT_add((const real (*)[KR_MWW])s->tw, (const real (*)[KR_MWW])s->mw, k, s->hh);
    }
    kr_riccati_solve(s, (const real (*)[KR_NX])s->g, (const real (*)[KR_NW])s->hh, (const real (*)[KR_NX])s->re,
                     s->x0, s->w0, s->l0);
    for (k = 0; k < KR_N1; ++k) {
        kr_gx(s, (const real (*)[KR_NX])s->x0, k, vx);
        for (i = 0; i < KR_MXW; ++i) {
            real m = s->mx[k][i];
            s->dzx[k][i] = m * (s->zx[k][i] / s->sx[k][i] * vx[i] + s->tx[k][i]);
            s->dsx[k][i] = m * (-s->rgx[k][i] - vx[i]);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        kr_gw((const real (*)[KR_NW])s->w0, k, vw);
        for (i = 0; i < KR_MWW; ++i) {
            real m = s->mw[k][i];
            s->dzw[k][i] = m * (s->zw[k][i] / s->sw[k][i] * vw[i] + s->tw[k][i]);
            s->dsw[k][i] = m * (-s->rgw[k][i] - vw[i]);
        }
    }
}

/* Is (dx, dw) (normalized) a ray of unbounded descent: Q dx, R dw ~ 0, q'dx + r'dw < 0,
   A dx + B dw - dx_{k+1} ~ 0, G d <= 0? */
static int kr_dual_certificate(const kr_qp *s, const real (*dx)[KR_NX], const real (*dw)[KR_NW], real eps)
{
    real vx[KR_MXW], vw[KR_MWW];
    real dn = kr_max(kr_inf(&dx[0][0], KR_N1 * KR_NX), kr_inf(&dw[0][0], KR_N * KR_NW));
    real tol, lin = R(0.0);
    int k, i, j;
    if (!(dn > R(0.0))) {
        return 0;
    }
    tol = eps * dn;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            real acc = R(0.0);
            lin += s->q[k][i] * dx[k][i];
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Q[k][i][j] * dx[k][j];
            }
            if (R_FABS(acc) > tol) {
                return 0;
            }
        }
        kr_gx(s, dx, k, vx);
        for (i = 0; i < KR_MXW; ++i) {
            if (s->mx[k][i] != R(0.0) && vx[i] > tol) {
                return 0;
            }
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i) {
            real acc = R(0.0);
            lin += s->r[k][i] * dw[k][i];
            for (j = 0; j < KR_NW; ++j) {
                acc += s->Rw[k][i][j] * dw[k][j];
            }
            if (R_FABS(acc) > tol) {
                return 0;
            }
        }
        kr_gw(dw, k, vw);
        for (i = 0; i < KR_MWW; ++i) {
            if (s->mw[k][i] != R(0.0) && vw[i] > tol) {
                return 0;
            }
        }
        for (i = 0; i < KR_NX; ++i) {
            real acc = -dx[k + 1][i];
            for (j = 0; j < KR_NX; ++j) {
                acc += s->A[k][i][j] * dx[k][j];
            }
#if KR_B_IDENTITY
            acc += dw[k][i];
#else
            for (j = 0; j < KR_NW; ++j) {
                acc += s->B[k][i][j] * dw[k][j];
            }
#endif
            if (R_FABS(acc) > tol) {
                return 0;
            }
        }
    }
    return lin < -tol;
}

/* The cold starting point (CVXOPT's): min 1/2 z'Pz + q'z + 1/2 ||G z - h||^2 s.t. the
   dynamics, slacks and multipliers shifted into the cone; 0 when it cannot be factored */
static int kr_ipm_cold(kr_qp *s)
{
    real vx[KR_MXW], vw[KR_MWW];
    real a_p = -INFINITY, a_d = -INFINITY;
    int k, i;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            s->Wx[k][i] = s->mx[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            s->Ww[k][i] = s->mw[k][i];
        }
    }
    if (!kr_factor_regularized(s)) {
        return 0;
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            s->g[k][i] = s->q[k][i];
        }
        for (i = 0; i < KR_MXW; ++i) {
            s->tx[k][i] = -s->hx[k][i];
        }
        kr_gxT_add(s, (const real (*)[KR_MXW])s->tx, (const real (*)[KR_MXW])s->mx, k, s->g);
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i) {
            s->hh[k][i] = s->r[k][i];
        }
        for (i = 0; i < KR_MWW; ++i) {
            s->tw[k][i] = -s->hw[k][i];
        }
        kr_gwT_add((const real (*)[KR_MWW])s->tw, (const real (*)[KR_MWW])s->mw, k, s->hh);
    }
    kr_riccati_solve(s, (const real (*)[KR_NX])s->g, (const real (*)[KR_NW])s->hh, (const real (*)[KR_NX])s->c,
                     s->x, s->w, s->lam);
    for (k = 0; k < KR_N1; ++k) {
        kr_gx(s, (const real (*)[KR_NX])s->x, k, vx);
        for (i = 0; i < KR_MXW; ++i) {
            if (s->mx[k][i] != R(0.0)) {
                s->sx[k][i] = s->hx[k][i] - vx[i];
                s->zx[k][i] = -s->sx[k][i];
                a_p = kr_max(a_p, -s->sx[k][i]);
                a_d = kr_max(a_d, -s->zx[k][i]);
            } else {
                s->sx[k][i] = R(1.0);
                s->zx[k][i] = R(0.0);
            }
        }
    }
    for (k = 0; k < KR_N; ++k) {
        kr_gw((const real (*)[KR_NW])s->w, k, vw);
        for (i = 0; i < KR_MWW; ++i) {
            if (s->mw[k][i] != R(0.0)) {
                s->sw[k][i] = s->hw[k][i] - vw[i];
                s->zw[k][i] = -s->sw[k][i];
                a_p = kr_max(a_p, -s->sw[k][i]);
                a_d = kr_max(a_d, -s->zw[k][i]);
            } else {
                s->sw[k][i] = R(1.0);
                s->zw[k][i] = R(0.0);
            }
        }
    }
    if (a_p >= R(0.0)) {
        kr_axpy(&s->sx[0][0], R(1.0) + a_p, &s->mx[0][0], KR_N1 * KR_MXW);
        kr_axpy(&s->sw[0][0], R(1.0) + a_p, &s->mw[0][0], KR_N * KR_MWW);
    }
    if (a_d >= R(0.0)) {
        kr_axpy(&s->zx[0][0], R(1.0) + a_d, &s->mx[0][0], KR_N1 * KR_MXW);
        kr_axpy(&s->zw[0][0], R(1.0) + a_d, &s->mw[0][0], KR_N * KR_MWW);
    }
    return 1;
}

/* The warm starting point: the iterate, slacks and multipliers floored at margin */
static void kr_ipm_warm(kr_qp *s, real margin)
{
    real vx[KR_MXW], vw[KR_MWW];
    int k, i;
    for (k = 0; k < KR_N1; ++k) {
        kr_gx(s, (const real (*)[KR_NX])s->x, k, vx);
        for (i = 0; i < KR_MXW; ++i) {
            if (s->mx[k][i] != R(0.0)) {
                s->sx[k][i] = kr_max(s->hx[k][i] - vx[i], margin);
                s->zx[k][i] = kr_max(s->zx[k][i], margin);
            } else {
                s->sx[k][i] = R(1.0);
                s->zx[k][i] = R(0.0);
            }
        }
    }
    for (k = 0; k < KR_N; ++k) {
        kr_gw((const real (*)[KR_NW])s->w, k, vw);
        for (i = 0; i < KR_MWW; ++i) {
            if (s->mw[k][i] != R(0.0)) {
                s->sw[k][i] = kr_max(s->hw[k][i] - vw[i], margin);
                s->zw[k][i] = kr_max(s->zw[k][i], margin);
            } else {
                s->sw[k][i] = R(1.0);
                s->zw[k][i] = R(0.0);
            }
        }
    }
}

/* the scales of the stopping test of one iterate */
typedef struct {
    real xPx, qx, Px_n, Ey_n, sz, hz, Gx_n, h_n, cl;
} kr_scales;

static void kr_ipm_scales(const kr_qp *s, kr_scales *t)
{
    int k, i, j;
    t->xPx = t->qx = t->Px_n = t->Ey_n = t->sz = t->hz = t->Gx_n = t->h_n = t->cl = R(0.0);
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            real acc = R(0.0);
            for (j = 0; j < KR_NX; ++j) {
                acc += s->Q[k][i][j] * s->x[k][j];
            }
            t->xPx += s->x[k][i] * acc;
            t->qx += s->q[k][i] * s->x[k][i];
            t->Px_n = kr_max(t->Px_n, R_FABS(acc));
            t->Ey_n = kr_max(t->Ey_n, R_FABS(s->rx[k][i] - acc - s->q[k][i]));
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i) {
            real acc = R(0.0);
            for (j = 0; j < KR_NW; ++j) {
                acc += s->Rw[k][i][j] * s->w[k][j];
            }
            t->xPx += s->w[k][i] * acc;
            t->qx += s->r[k][i] * s->w[k][i];
            t->Px_n = kr_max(t->Px_n, R_FABS(acc));
            t->Ey_n = kr_max(t->Ey_n, R_FABS(s->rw[k][i] - acc - s->r[k][i]));
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            if (s->mx[k][i] != R(0.0)) {
                t->sz += s->sx[k][i] * s->zx[k][i];
                t->hz += s->hx[k][i] * s->zx[k][i];
                t->Gx_n = kr_max(t->Gx_n, R_FABS(s->rgx[k][i] - s->sx[k][i] + s->hx[k][i]));
                t->h_n = kr_max(t->h_n, R_FABS(s->hx[k][i]));
            }
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            if (s->mw[k][i] != R(0.0)) {
                t->sz += s->sw[k][i] * s->zw[k][i];
                t->hz += s->hw[k][i] * s->zw[k][i];
                t->Gx_n = kr_max(t->Gx_n, R_FABS(s->rgw[k][i] - s->sw[k][i] + s->hw[k][i]));
                t->h_n = kr_max(t->h_n, R_FABS(s->hw[k][i]));
            }
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NX; ++i) {
            t->cl += s->c[k][i] * s->lam[k][i];
            t->Gx_n = kr_max(t->Gx_n, R_FABS(s->re[k][i] - s->c[k][i]));
            t->h_n = kr_max(t->h_n, R_FABS(s->c[k][i]));
        }
    }
}

/* the corrector's right-hand sides and the step length after the predictor (Mehrotra) */
static void kr_ipm_corrector_rhs(kr_qp *s, real mu, real mi)
{
    real a = R(1.0), mu_aff = R(0.0), ratio, sigma;
    int k, i;
    a = kr_max_step(&s->sx[0][0], &s->dsx[0][0], KR_N1 * KR_MXW, a);
    a = kr_max_step(&s->sw[0][0], &s->dsw[0][0], KR_N * KR_MWW, a);
    a = kr_max_step(&s->zx[0][0], &s->dzx[0][0], KR_N1 * KR_MXW, a);
    a = kr_max_step(&s->zw[0][0], &s->dzw[0][0], KR_N * KR_MWW, a);
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            mu_aff += (s->sx[k][i] + a * s->dsx[k][i]) * (s->zx[k][i] + a * s->dzx[k][i]) * s->mx[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            mu_aff += (s->sw[k][i] + a * s->dsw[k][i]) * (s->zw[k][i] + a * s->dzw[k][i]) * s->mw[k][i];
        }
    }
    mu_aff /= mi;
    ratio = mu_aff / mu;
    sigma = kr_min(kr_max(ratio * (ratio * ratio), R(0.0)), R(1.0));
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            s->dsx_a[k][i] = s->dsx[k][i];
            s->dzx_a[k][i] = s->dzx[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            s->dsw_a[k][i] = s->dsw[k][i];
            s->dzw_a[k][i] = s->dzw[k][i];
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            s->rcx[k][i] = s->mx[k][i] * (s->sx[k][i] * s->zx[k][i] + s->dsx_a[k][i] * s->dzx_a[k][i] - sigma * mu);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            s->rcw[k][i] = s->mw[k][i] * (s->sw[k][i] * s->zw[k][i] + s->dsw_a[k][i] * s->dzw_a[k][i] - sigma * mu);
        }
    }
}

/* x, w, lam, s, z += alpha * step */
static void kr_ipm_move(kr_qp *s, real alpha)
{
    kr_axpy(&s->x[0][0], alpha, &s->x0[0][0], KR_N1 * KR_NX);
    kr_axpy(&s->w[0][0], alpha, &s->w0[0][0], KR_N * KR_NW);
    kr_axpy(&s->lam[0][0], alpha, &s->l0[0][0], KR_N * KR_NX);
    kr_axpy(&s->sx[0][0], alpha, &s->dsx[0][0], KR_N1 * KR_MXW);
    kr_axpy(&s->zx[0][0], alpha, &s->dzx[0][0], KR_N1 * KR_MXW);
    kr_axpy(&s->sw[0][0], alpha, &s->dsw[0][0], KR_N * KR_MWW);
    kr_axpy(&s->zw[0][0], alpha, &s->dzw[0][0], KR_N * KR_MWW);
}

/* the barrier weights W = Z / S and the complementarity r_c = S z of the predictor */
static void kr_ipm_weights(kr_qp *s)
{
    int k, i;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            s->Wx[k][i] = s->mx[k][i] * s->zx[k][i] / s->sx[k][i];
            s->rcx[k][i] = s->mx[k][i] * s->sx[k][i] * s->zx[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            s->Ww[k][i] = s->mw[k][i] * s->zw[k][i] / s->sw[k][i];
            s->rcw[k][i] = s->mw[k][i] * s->sw[k][i] * s->zw[k][i];
        }
    }
}

/* Mehrotra's predictor-corrector on the window in s (warm: from the iterate in s);
   returns its status (KR_IPM_*), *iterations its iterations */
static int kr_ipm(kr_qp *s, real eps_abs, real eps_rel, int max_iter, int warm, real margin, int *iterations)
{
    real mi = R(0.0);
    int it = 0, stalls = 0, inaccurate, k, i;
    *iterations = 0;
    kr_ipm_rows(s);
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) {
            mi += s->mx[k][i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) {
            mi += s->mw[k][i];
        }
    }
    if (!warm || mi == R(0.0)) {
        if (!kr_ipm_cold(s)) {
            return KR_IPM_NUMERICAL_ERROR;
        }
    } else {
        kr_ipm_warm(s, margin);
    }
    for (;;) {
        kr_scales t;
        real pres, dres, pobj, dobj, p_tol, d_tol, o_scale, lo_abs, lo_rel, ynorm, mu, a, alpha;
        *iterations = it;
        kr_residuals(s);
        kr_ipm_scales(s, &t);
        pres = kr_max(kr_max(kr_inf(&s->re[0][0], KR_N * KR_NX), kr_inf(&s->rgx[0][0], KR_N1 * KR_MXW)),
                      kr_inf(&s->rgw[0][0], KR_N * KR_MWW));
        dres = kr_max(kr_inf(&s->rx[0][0], KR_N1 * KR_NX), kr_inf(&s->rw[0][0], KR_N * KR_NW));
        pobj = R(0.5) * t.xPx + t.qx;
        dobj = R(-0.5) * t.xPx + t.cl - t.hz;
        p_tol = eps_abs + eps_rel * kr_max(t.Gx_n, t.h_n);
        d_tol = eps_abs + eps_rel * kr_max(kr_max(kr_max(t.Px_n, kr_inf(&s->q[0][0], KR_N1 * KR_NX)),
                                                  kr_inf(&s->r[0][0], KR_N * KR_NW)), t.Ey_n);
        o_scale = kr_max(R(1.0), kr_min(R_FABS(pobj), R_FABS(dobj)));
        if (!(isfinite(pres) && isfinite(dres) && isfinite(t.sz))) {
            return KR_IPM_NUMERICAL_ERROR;
        }
        if (mi == R(0.0)) { /* equality-only: the one solve above (infeasibility: not solved) */
            return (pres <= p_tol && dres <= d_tol) ? KR_IPM_SOLVED : KR_IPM_NUMERICAL_ERROR;
        }
        if (pres <= p_tol && dres <= d_tol && t.sz <= eps_abs + eps_rel * o_scale) {
            return KR_IPM_SOLVED;
        }
        lo_abs = eps_abs > R(0.0) ? R_SQRT(eps_abs) : R(1e-5);
        lo_rel = eps_rel > R(0.0) ? R_SQRT(eps_rel) : R(1e-5);
        inaccurate = pres <= lo_abs + lo_rel * kr_max(t.Gx_n, t.h_n)
                     && dres <= lo_abs + lo_rel * kr_max(kr_max(kr_max(t.Px_n, kr_inf(&s->q[0][0], KR_N1 * KR_NX)),
                                                                kr_inf(&s->r[0][0], KR_N * KR_NW)), t.Ey_n)
                     && t.sz <= lo_abs + lo_rel * o_scale;
        if (it >= max_iter) {
            return KR_IPM_MAX_ITER;
        }
        ynorm = kr_max(kr_max(kr_inf(&s->lam[0][0], KR_N * KR_NX), kr_inf(&s->zx[0][0], KR_N1 * KR_MXW)),
                       kr_inf(&s->zw[0][0], KR_N * KR_MWW));
        if (ynorm > R(0.0) && pres > p_tol && t.Ey_n / ynorm <= KR_EPS_INFEASIBLE
            && (t.hz - t.cl) / ynorm < -KR_EPS_INFEASIBLE) {
            return KR_IPM_PRIMAL_INFEASIBLE;
        }
        mu = t.sz / mi;
        kr_ipm_weights(s);
        if (!kr_factor_regularized(s)) {
            if (ynorm > R(0.0) && t.Ey_n / ynorm <= KR_EPS_SINGULAR && (t.hz - t.cl) / ynorm < -KR_EPS_SINGULAR) {
                return KR_IPM_PRIMAL_INFEASIBLE;
            }
            return inaccurate ? KR_IPM_SOLVED_INACCURATE : KR_IPM_NUMERICAL_ERROR;
        }
        kr_newton_step(s);
        kr_ipm_corrector_rhs(s, mu, mi);
        kr_newton_step(s);
        if (dres > d_tol
            && (kr_dual_certificate(s, (const real (*)[KR_NX])s->x0, (const real (*)[KR_NW])s->w0, KR_EPS_INFEASIBLE)
                || kr_dual_certificate(s, (const real (*)[KR_NX])s->x, (const real (*)[KR_NW])s->w,
                                       KR_EPS_INFEASIBLE))) {
            return KR_IPM_DUAL_INFEASIBLE;
        }
        a = kr_max_step(&s->sx[0][0], &s->dsx[0][0], KR_N1 * KR_MXW, R(1.0));
        a = kr_max_step(&s->sw[0][0], &s->dsw[0][0], KR_N * KR_MWW, a);
        a = kr_max_step(&s->zx[0][0], &s->dzx[0][0], KR_N1 * KR_MXW, a);
        a = kr_max_step(&s->zw[0][0], &s->dzw[0][0], KR_N * KR_MWW, a);
        alpha = kr_min(R(1.0), KR_STEP_FRACTION * a);
        if (alpha < KR_STALL_STEP) {
            if (++stalls >= 3) {
                return inaccurate ? KR_IPM_SOLVED_INACCURATE : KR_IPM_NUMERICAL_ERROR;
            }
        } else {
            stalls = 0;
        }
        kr_ipm_move(s, alpha);
        ++it;
    }
}

/* bound multipliers y = z_upper - z_lower of an interior-point answer and its active set
   (+1 / -1 where the upper / lower multiplier exceeds its slack, else 0) */
static void kr_multipliers_from_slacks(kr_qp *s)
{
    int k, i, p = 0;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NX; ++i, ++p) {
            s->y[p] = s->zx[k][i] - s->zx[k][KR_NX + i];
            s->act[p] = s->zx[k][i] > s->sx[k][i] ? 1 : (s->zx[k][KR_NX + i] > s->sx[k][KR_NX + i] ? -1 : 0);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_NW; ++i, ++p) {
            s->y[p] = s->zw[k][i] - s->zw[k][KR_NW + i];
            s->act[p] = s->zw[k][i] > s->sw[k][i] ? 1 : (s->zw[k][KR_NW + i] > s->sw[k][KR_NW + i] ? -1 : 0);
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NC; ++i, ++p) {
            int j = 2 * KR_NX + i;
            s->y[p] = s->zx[k][j] - s->zx[k][j + KR_NC];
            s->act[p] = s->zx[k][j] > s->sx[k][j] ? 1 : (s->zx[k][j + KR_NC] > s->sx[k][j + KR_NC] ? -1 : 0);
        }
    }
}

/* The solver's fallback: the interior point (warm started when asked, retried cold when that
   fails); on success the multipliers and the active set that seeds the next solve.
   Returns 1 when solved (possibly to reduced accuracy). */
static int kr_ipm_solve(kr_qp *s, real eps_abs, real eps_rel, int max_iter, int warm, real margin, int *iterations)
{
    int more = 0;
    int code = kr_ipm(s, eps_abs, eps_rel, max_iter, warm, margin, iterations);
    int ok = code == KR_IPM_SOLVED || code == KR_IPM_SOLVED_INACCURATE;
    if (warm && !ok) {
        code = kr_ipm(s, eps_abs, eps_rel, max_iter, 0, margin, &more);
        *iterations += more;
        ok = code == KR_IPM_SOLVED || code == KR_IPM_SOLVED_INACCURATE;
    }
    if (ok) {
        kr_multipliers_from_slacks(s);
    }
    return ok;
}

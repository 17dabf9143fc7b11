/* ---- Q-PLL, lock monitor and flying start (mhe_drive.estimators.pll) ---- */

/* status bits of lock_step and of the estimators' steps */
#define LOCKED 1
#define FLIP 2
#define LOST 4

/* Unambiguous error sin(theta - th) of an active-flux vector, 0 for a zero vector. */
static real pll_error_single(real x3, real x4, real th) {
    real mag = R_HYPOT(x3, x4);
    if (!(mag > R(0.0))) return R(0.0);
    return (x4 * R_COS(th) - x3 * R_SIN(th)) / mag;
}

/* Normalized Q-PLL error sin(2 (theta - th)) (001 eq. 8, corrected), 0 for a zero vector. */
static real pll_error(real x3, real x4, real th) {
    real mag2 = x3 * x3 + x4 * x4, c2, s2;
    if (!(mag2 > R(0.0))) return R(0.0);
    c2 = R_COS(R(2.0) * th);
    s2 = R_SIN(R(2.0) * th);
    return (R(2.0) * x3 * x4 * c2 - s2 * (x3 * x3 - x4 * x4)) / mag2;
}

/* One sample of the Q-PLL on pll = [th, omega_I, omega]; returns theta_k, writes omega_k. */
static real pll_step(real pll[3], real x3, real x4, real K_p, real K_i, real Ts, int single,
                     real *omega_k) {
    real theta_k = pll[0], e, w;
    if (single) e = pll_error_single(x3, x4, theta_k);
    else e = R(0.5) * pll_error(x3, x4, theta_k);
    w = pll[1] + K_p * e;
    pll[1] += Ts * K_i * e;
    pll[2] = w;
    pll[0] = wrap_to_pi(theta_k + Ts * w);
    *omega_k = w;
    return theta_k;
}

static void pll_reset(real pll[3], real theta0, real omega0) {
    pll[0] = theta0;
    pll[1] = omega0;
    pll[2] = omega0;
}

/* The lock monitor's state mon = [rho_err, sin_err, count_pi, count_lost]. */
static void monitor_reset(real mon[4]) {
    mon[0] = R(1.0);
    mon[1] = R(1.0);
    mon[2] = R(0.0);
    mon[3] = R(0.0);
}

/* One sample of the lock monitor (LockMonitor: MON_ALPHA, MON_N_PI, MON_N_LOST, MON_RHO_TOL,
 * MON_SIN_TOL); returns LOCKED | FLIP | LOST of this sample. */
static int monitor_step(real mon[4], real x3, real x4, real theta, real x_nom) {
    real mag = R_HYPOT(x3, x4), c, s, cos_e, sin_e, rho;
    int bits = 0;
    if (!(mag > R(0.0) && x_nom > R(0.0))) {
        mon[3] += R(1.0);
        return mon[3] >= MON_N_LOST ? LOST : 0;
    }
    c = R_COS(theta);
    s = R_SIN(theta);
    cos_e = (x3 * c + x4 * s) / mag;
    sin_e = (x4 * c - x3 * s) / mag;
    rho = mag / x_nom;
    mon[0] += MON_ALPHA * (R_FABS(rho - R(1.0)) - mon[0]);
    mon[1] += MON_ALPHA * (R_FABS(sin_e) - mon[1]);
    mon[2] = (cos_e < R(0.0) && rho > R(0.5)) ? mon[2] + R(1.0) : R(0.0);
    if (mon[2] >= MON_N_PI) {
        bits |= FLIP;
        mon[2] = R(0.0);
    }
    mon[3] = !(R(0.5) <= rho && rho <= R(2.0)) ? mon[3] + R(1.0) : R(0.0);
    if (mon[3] >= MON_N_LOST) bits |= LOST;
    if (cos_e > R(0.0) && mon[0] < MON_RHO_TOL && mon[1] < MON_SIN_TOL) bits |= LOCKED;
    return bits;
}

/* monitor_step, then the pi correction (with correct, above omega_low): a pi lock turns the
 * PLL's next angle by pi, a lost flux leaves LOST for the caller to re-acquire. */
static int lock_step(real mon[4], real pll[3], real x3, real x4, real theta, real x_nom,
                     real omega_low, int correct) {
    int bits = monitor_step(mon, x3, x4, theta, x_nom);
    if (!correct || R_FABS(pll[1]) < omega_low) return bits & LOCKED;
    if (bits & FLIP) {
        pll[0] = wrap_to_pi(pll[0] + PI_);
        return bits & (LOCKED | FLIP);
    }
    return bits;
}

/* ---- flying start: the circle fit of the voltage model's active flux (FluxCircleFit) ----
 * In the library's precision: the least squares are kept in square-root information form
 * [Rf | d] (Givens rotations, no normal equations), which single precision carries as well
 * as double. fit_t holds lambda_s, [Rf | d], the centre, radius, the previous point, the
 * history of the last FIT_N_MIN points, the previous current, the speed and n. */

static void fit_reset(fit_t *f, real l0, real l1) {
    int i, j;
    f->lambda_s[0] = l0;
    f->lambda_s[1] = l1;
    for (i = 0; i < 3; ++i) {
        f->d[i] = R(0.0);
        for (j = 0; j < 3; ++j) f->Rf[i][j] = R(0.0);
    }
    f->center[0] = f->center[1] = R(0.0);
    f->radius = R(0.0);
    f->has_p_prev = 0;
    f->has_i_prev = 0;
    for (i = 0; i < FIT_N_MIN; ++i) f->history[i][0] = f->history[i][1] = R(0.0);
    f->omega = R(0.0);
    f->n = 0;
}

/* Take the row [row | t] into the triangular [Rf | d]: three Givens rotations, each zeroing
 * row[k] against Rf[k][k] (givens_row). */
static void givens_row(real Rf[3][3], real d[3], real row[3], real t) {
    int k, j;
    for (k = 0; k < 3; ++k) {
        real a = Rf[k][k], b = row[k], h = R_SQRT(a * a + b * b);
        if (h > R(0.0)) {
            real c = a / h, s = b / h, dk;
            for (j = k; j < 3; ++j) {
                real rk = Rf[k][j], rj = row[j];
                Rf[k][j] = c * rk + s * rj;
                row[j] = c * rj - s * rk;
            }
            dk = d[k];
            d[k] = c * dk + s * t;
            t = c * t - s * dk;
        }
    }
}

/* The centre and radius from [Rf | d] where the fit is determined (FluxCircleFit._refit). */
static void fit_refit(fit_t *f) {
    real (*Rf)[3] = f->Rf, *d = f->d;
    real w = Rf[0][0] * Rf[0][0], m, m2, g;
    m = Rf[0][1] * Rf[0][1] + Rf[1][1] * Rf[1][1];
    m2 = Rf[0][2] * Rf[0][2] + Rf[1][2] * Rf[1][2] + Rf[2][2] * Rf[2][2];
    if (m2 > m) m = m2;
    if (!(m > R(1e-30))) m = R(1e-30);
    g = Rf[0][0] * Rf[1][1] * Rf[2][2];
    if (g * g > R(1e-12) * (w * w * w) * (m * m)) {
        real u2 = d[2] / Rf[2][2];
        real u1 = (d[1] - Rf[1][2] * u2) / Rf[1][1];
        real u0 = (d[0] - Rf[0][1] * u1 - Rf[0][2] * u2) / Rf[0][0];
        real c0 = R(0.5) * u1, c1 = R(0.5) * u2, c2;
        f->center[0] = c0;
        f->center[1] = c1;
        c2 = u0 + (c0 * c0 + c1 * c1);
        f->radius = R_SQRT(c2 > R(0.0) ? c2 : R(0.0));
    }
}

/* Take sample k (currents [A], the voltage of the interval that ended [V]); writes the
 * active-flux estimate q = p - c [Wb]. */
static void fit_update(fit_t *f, const real i_ab[2], const real v_prev[2], real q[2]) {
    real p[2], row[3];
    int i, j;
    if (f->has_i_prev) {
        for (i = 0; i < 2; ++i)
            f->lambda_s[i] += FIT_TS * (v_prev[i] - (FIT_R * R(0.5)) * (f->i_prev[i] + i_ab[i]));
    }
    f->i_prev[0] = i_ab[0];
    f->i_prev[1] = i_ab[1];
    f->has_i_prev = 1;
    p[0] = f->lambda_s[0] - FIT_L_Q * i_ab[0];
    p[1] = f->lambda_s[1] - FIT_L_Q * i_ab[1];
    row[0] = R(1.0);
    row[1] = p[0];
    row[2] = p[1];
    for (i = 0; i < 3; ++i) {
        f->d[i] *= FIT_SQRT_FORGET;
        for (j = i; j < 3; ++j) f->Rf[i][j] *= FIT_SQRT_FORGET;
    }
    givens_row(f->Rf, f->d, row, p[0] * p[0] + p[1] * p[1]);
    f->n += 1;
    if (f->n >= 3) fit_refit(f);
    q[0] = p[0] - f->center[0];
    q[1] = p[1] - f->center[1];
    if (f->has_p_prev) {
        real qp0 = f->p_prev[0] - f->center[0], qp1 = f->p_prev[1] - f->center[1];
        real rate = R_ATAN2(qp0 * q[1] - qp1 * q[0], qp0 * q[0] + qp1 * q[1]) / FIT_TS;
        if (f->n > 2) f->omega += FIT_ALPHA_W * (rate - f->omega);
        else f->omega += rate - f->omega;
    }
    f->p_prev[0] = p[0];
    f->p_prev[1] = p[1];
    f->has_p_prev = 1;
    f->history[f->n % FIT_N_MIN][0] = p[0];
    f->history[f->n % FIT_N_MIN][1] = p[1];
}

/* The mean rotation rate [rad/s] about the newest centre over the last FIT_N_MIN samples. */
static real fit_arc_speed(const fit_t *f) {
    long m = f->n < FIT_N_MIN ? f->n : FIT_N_MIN, j;
    real turn = R(0.0);
    if (m <= 1) return f->omega;
    for (j = f->n - m + 1; j < f->n; ++j) {
        const real *a = f->history[j % FIT_N_MIN], *b = f->history[(j + 1) % FIT_N_MIN];
        real a0 = a[0] - f->center[0], a1 = a[1] - f->center[1];
        real b0 = b[0] - f->center[0], b1 = b[1] - f->center[1];
        turn += R_ATAN2(a0 * b1 - a1 * b0, a0 * b0 + a1 * b1);
    }
    return turn / ((real)(m - 1) * FIT_TS);
}

/* Whether the fit can be trusted: the arc spans enough and the radius is the nominal one. */
static int fit_done(const fit_t *f, real radius_nominal) {
    const real (*Rf)[3] = (const real (*)[3])f->Rf;
    real w, cxx, cyy, cxy, lam_min, s;
    if (f->n < FIT_N_MIN || !(radius_nominal > R(0.0))) return 0;
    w = Rf[0][0] * Rf[0][0];
    cxx = Rf[1][1] * Rf[1][1] / w;
    cxy = Rf[1][1] * Rf[1][2] / w;
    cyy = (Rf[1][2] * Rf[1][2] + Rf[2][2] * Rf[2][2]) / w;
    lam_min = R(0.5) * (cxx + cyy) - R_SQRT(R(0.25) * ((cxx - cyy) * (cxx - cyy)) + cxy * cxy);
    s = FIT_SPREAD * radius_nominal;
    return lam_min >= s * s && R_FABS(f->radius / radius_nominal - R(1.0)) <= FIT_RADIUS_TOL;
}

/* ---- direct position and speed estimation (mhe_drive.estimators.direct, paper 002) ----
 * Per sample: the residual of 002 eq. 6 at the interval's midpoint, Newton from the guess
 * (formulations.direct.solve_newton) or, while the estimate is lost, from the coarse search
 * over the angle (coarse_search), the selective filter on the robustness factor, the output
 * filter (FIR least squares 002 eq. 7-11, the dual PLL of 002 Fig. 3, or none), the lock
 * monitor and the polarity check (mhe_drive.estimators.dual_pll.LockMonitor). */

/* NewtonSettings.hessian */
#define HESSIAN_EXACT 0
#define HESSIAN_GAUSS_NEWTON 1
#define HESSIAN_HYBRID 2
/* NewtonStatus */
#define STATUS_CONVERGED 0
#define STATUS_MAX_ITER 1
#define STATUS_NOT_CONVEX 2
#define STATUS_OUT_OF_DOMAIN 3
/* output_filter */
#define FILTER_NONE 0
#define FILTER_FIR 1
#define FILTER_DUAL_PLL 2

typedef struct {
    real theta, omega, rho, cost; /* estimate [rad, rad/s], robustness factor [V], c = r'r [V^2] */
    int status;
} newton_t;

typedef struct {
    real g1, g2, h11, h12, h22, cost;
} deriv_t;

/* Gradient, Hessian and cost of c = r'r at the normalized z (formulations.direct._terms and
 * _derivatives_at); x = [i_ab (2), di_ab (2), v_bar (2)]. exact = 0: Gauss-Newton 2 J'J. */
static void derivatives(real z1, real z2, const real x[6], int exact, deriv_t *d) {
    real theta = z1 * THETA_BASE, omega = z2 * DIR_OMEGA_BASE;
    real ia = x[0], ib = x[1], da = x[2], db = x[3];
    real c1 = R_COS(theta), s1 = R_SIN(theta);
    real c2 = c1 * c1 - s1 * s1, s2 = R(2.0) * s1 * c1; /* the double angle: two calls fewer */
    real Qd_a = c2 * da + s2 * db, Qd_b = s2 * da - c2 * db;
    real Qi_a = c2 * ia + s2 * ib, Qi_b = s2 * ia - c2 * ib;
    real Pd_a = -s2 * da + c2 * db, Pd_b = c2 * da + s2 * db;
    real Pi_a = -s2 * ia + c2 * ib, Pi_b = c2 * ia + s2 * ib;
    real r_a = DIR_L_S * da + DIR_L_D * Qd_a + R(2.0) * DIR_L_D * omega * Pi_a - omega * DIR_PSI_F * s1 - x[4];
    real r_b = DIR_L_S * db + DIR_L_D * Qd_b + R(2.0) * DIR_L_D * omega * Pi_b + omega * DIR_PSI_F * c1 - x[5];
    real rt_a = R(2.0) * DIR_L_D * Pd_a - R(4.0) * DIR_L_D * omega * Qi_a - omega * DIR_PSI_F * c1;
    real rt_b = R(2.0) * DIR_L_D * Pd_b - R(4.0) * DIR_L_D * omega * Qi_b - omega * DIR_PSI_F * s1;
    real rw_a = R(2.0) * DIR_L_D * Pi_a - DIR_PSI_F * s1;
    real rw_b = R(2.0) * DIR_L_D * Pi_b + DIR_PSI_F * c1;
    real J11 = rt_a * THETA_BASE, J21 = rt_b * THETA_BASE;
    real J12 = rw_a * DIR_OMEGA_BASE, J22 = rw_b * DIR_OMEGA_BASE;
    real h11 = J11 * J11 + J21 * J21, h12 = J11 * J12 + J21 * J22;
    if (exact) {
        real rtt_a = -R(4.0) * DIR_L_D * Qd_a - R(8.0) * DIR_L_D * omega * Pi_a + omega * DIR_PSI_F * s1;
        real rtt_b = -R(4.0) * DIR_L_D * Qd_b - R(8.0) * DIR_L_D * omega * Pi_b - omega * DIR_PSI_F * c1;
        real rtw_a = -R(4.0) * DIR_L_D * Qi_a - DIR_PSI_F * c1;
        real rtw_b = -R(4.0) * DIR_L_D * Qi_b - DIR_PSI_F * s1;
        h11 += THETA_BASE * THETA_BASE * (r_a * rtt_a + r_b * rtt_b);
        h12 += THETA_BASE * DIR_OMEGA_BASE * (r_a * rtw_a + r_b * rtw_b);
    }
    d->g1 = R(2.0) * (J11 * r_a + J21 * r_b);
    d->g2 = R(2.0) * (J12 * r_a + J22 * r_b);
    d->h11 = h11 * R(2.0);
    d->h12 = h12 * R(2.0);
    d->h22 = R(2.0) * (J12 * J12 + J22 * J22);
    d->cost = r_a * r_a + r_b * r_b;
}

/* Smallest eigenvalue of [[h11, h12], [h12, h22]] (formulations.direct.lambda_min_2x2). */
static real lambda_min(real h11, real h12, real h22) {
    return R(0.5) * (h11 + h22) - R_HYPOT(R(0.5) * (h11 - h22), h12);
}

/* Newton's method from the guess (formulations.direct.solve_newton): at most NEWTON_MAX_ITER
 * steps, stop at |grad c| <= NEWTON_EPS; the guess (rho = 0, the guess's cost) when a Hessian
 * is not positive definite or the solution leaves the search domain. */
static newton_t newton(real theta_g, real omega_g, const real x[6]) {
    real z1_g = theta_g / THETA_BASE, z2_g = omega_g / DIR_OMEGA_BASE, z1 = z1_g, z2 = z2_g;
    real cost_g = R(0.0), lam, det, grad;
    int n = 0, final;
    newton_t res;
    deriv_t d;
    for (;;) {
        derivatives(z1, z2, x, NEWTON_HESSIAN != HESSIAN_GAUSS_NEWTON, &d);
        if (n == 0) cost_g = d.cost; /* the cost at the guess does not depend on the Hessian */
        lam = lambda_min(d.h11, d.h12, d.h22);
        grad = R_HYPOT(d.g1, d.g2);
        final = grad <= NEWTON_EPS || n == NEWTON_MAX_ITER;
        if (!(lam > R(0.0)) && !final && NEWTON_HESSIAN == HESSIAN_HYBRID) {
            deriv_t gn; /* not convex here: the Gauss-Newton step instead */
            derivatives(z1, z2, x, 0, &gn);
            d.h11 = gn.h11;
            d.h12 = gn.h12;
            d.h22 = gn.h22;
            lam = lambda_min(d.h11, d.h12, d.h22);
        }
        if (!(lam > R(0.0) && d.h11 * d.h22 > d.h12 * d.h12)) { /* also NaN, a zero determinant */
            res.status = STATUS_NOT_CONVEX;
            break;
        }
        if (final) {
            res.theta = z1 * THETA_BASE;
            res.omega = z2 * DIR_OMEGA_BASE;
            if (R_FABS(res.theta - theta_g) > THETA_DOMAIN || R_FABS(res.omega - omega_g) > OMEGA_DOMAIN) {
                res.status = STATUS_OUT_OF_DOMAIN;
                break;
            }
            res.status = grad <= NEWTON_EPS ? STATUS_CONVERGED : STATUS_MAX_ITER;
            res.rho = R(0.5) * R_SQRT(lam);
            res.cost = d.cost;
            return res;
        }
        det = d.h11 * d.h22 - d.h12 * d.h12;
        z1 -= NEWTON_STEP * (d.h22 * d.g1 - d.h12 * d.g2) / det;
        z2 -= NEWTON_STEP * (d.h11 * d.g2 - d.h12 * d.g1) / det;
        n += 1;
    }
    res.theta = theta_g;
    res.omega = omega_g;
    res.rho = R(0.0);
    res.cost = cost_g;
    return res;
}

/* The coarse search's sums over the samples (coarse_search below), indices of G[N_SUMS]:
 *   sum a'a = AA0 + 2 (cos 2g AA_C + sin 2g AA_S)
 *   sum a'b = AB0 + cos 2g AB_C2 + sin 2g AB_S2 + cos g AB_C1 + sin g AB_S1
 *   sum b'b = BB0 + 2 (cos g BB_C - sin g BB_S) */
enum { AA0, AA_C, AA_S, AB0, AB_C2, AB_S2, AB_C1, AB_S1, BB0, BB_C, BB_S, N_SUMS };

static real dot2(real x0, real x1, real y0, real y1) { return x0 * y0 + x1 * y1; }
/* x . J y with J the rotation by +90 degrees */
static real dotj(real x0, real x1, real y0, real y1) { return x1 * y0 - x0 * y1; }

/* Add one sample to the sums, or start them with it (first): x = [i_ab, di_ab, v_bar] taken
 * at the angle g - s, (c, s1) = (cos s, sin s). By the angle-sum rules the residual's parts
 * of coarse_search are a(g) = p0 + Rot(2g) p1 and b(g) = Rot(2g) q1 + Rot(g) q3, with
 * Rot(phi) = cos phi I + sin phi J, so that |Rot(2g) p1|^2 = |p1|^2,
 * p0 . Rot(2g) p1 = cos 2g p0 . p1 + sin 2g p0 . J p1, Rot(2g) q1 . Rot(g) q3 = q1 . Rot(-g) q3.
 * (Started by assignment: a zero initializer becomes a call of memset.) */
static void coarse_add(const real x[6], real c, real s1, int first, real G[N_SUMS]) {
    real c2 = c * c - s1 * s1, s2 = R(2.0) * c * s1;
    real p0a = DIR_L_S * x[2] - x[4], p0b = DIR_L_S * x[3] - x[5];
    real p1a = DIR_L_D * (c2 * x[2] - s2 * x[3]), p1b = -DIR_L_D * (s2 * x[2] + c2 * x[3]);
    real q1a = R(2.0) * DIR_L_D * (s2 * x[0] + c2 * x[1]), q1b = R(2.0) * DIR_L_D * (c2 * x[0] - s2 * x[1]);
    real q3a = DIR_PSI_F * s1, q3b = DIR_PSI_F * c;
    real v[N_SUMS];
    int j;
    v[AA0] = dot2(p0a, p0b, p0a, p0b) + dot2(p1a, p1b, p1a, p1b);
    v[AA_C] = dot2(p0a, p0b, p1a, p1b);
    v[AA_S] = dotj(p0a, p0b, p1a, p1b);
    v[AB0] = dot2(p1a, p1b, q1a, q1b);
    v[AB_C2] = dot2(p0a, p0b, q1a, q1b);
    v[AB_S2] = dotj(p0a, p0b, q1a, q1b);
    v[AB_C1] = dot2(p0a, p0b, q3a, q3b) + dot2(p1a, p1b, q3a, q3b);
    v[AB_S1] = dotj(p0a, p0b, q3a, q3b) - dotj(p1a, p1b, q3a, q3b);
    v[BB0] = dot2(q1a, q1b, q1a, q1b) + dot2(q3a, q3b, q3a, q3b);
    v[BB_C] = dot2(q1a, q1b, q3a, q3b);
    v[BB_S] = dotj(q1a, q1b, q3a, q3b);
    for (j = 0; j < N_SUMS; ++j) G[j] = first ? v[j] : G[j] + v[j];
}

/* The coarse search (formulations.direct.coarse_search) over the grid angles g = j pi / N_GRID
 * for the k newest samples of the ring w (the newest at head, sample m taken at the angle
 * g - m dshift) at one speed: the grid angle of the least concentrated cost
 * sum a'a - (sum a'b)^2 / sum b'b, and its best speed -sum a'b / sum b'b. With
 * a_m(g) = p0 + Rot(2g) p1 and b_m(g) = Rot(2g) q1 + Rot(g) q3, the three sums are
 * trigonometric polynomials of g whose coefficients are sums over the samples (N_SUMS):
 * k + N_GRID terms and two trigonometric calls, where numpy evaluates the k N_GRID
 * residuals. The shifts m dshift are reached by rotation. */
static void coarse_search(const real (*w)[6], int head, int k, real dshift, real *theta, real *omega) {
    real c = R(1.0), s1 = R(0.0), cd = R_COS(dshift), sd = R_SIN(dshift), t, aa, ab, bb, cost, best = R(0.0);
    int m, g, found = 0;
    real G[N_SUMS];
    for (m = 0; m < k; ++m) {
        coarse_add(w[(head + m) % SEARCH_SAMPLES], c, s1, m == 0, G);
        t = c * cd - s1 * sd; /* the next sample's shift */
        s1 = s1 * cd + c * sd;
        c = t;
    }
    for (g = 0; g < N_GRID; ++g) {
        real C1 = GRID_COS[g], S1 = GRID_SIN[g], C2 = GRID_COS2[g], S2 = GRID_SIN2[g];
        aa = G[AA0] + R(2.0) * (C2 * G[AA_C] + S2 * G[AA_S]);
        ab = G[AB0] + C2 * G[AB_C2] + S2 * G[AB_S2] + C1 * G[AB_C1] + S1 * G[AB_S1];
        bb = G[BB0] + R(2.0) * (C1 * G[BB_C] - S1 * G[BB_S]);
        if (bb < SEARCH_BB_MIN) bb = SEARCH_BB_MIN; /* np.maximum: NaN stays NaN */
        cost = aa - ab * ab / bb;
        if (!found || cost < best || (cost != cost && best == best)) { /* np.argmin: the first */
            best = cost;
            *theta = (real)g * GRID_STEP;
            *omega = -ab / bb;
            found = 1;
        }
    }
}

/* ---- the output filters (mhe_drive.estimators.dual_pll: PassThrough, FIROutput, PLLOutput);
 * f_theta, f_omega are the filter's output. */

#if OUTPUT_FILTER == FILTER_FIR
/* The window is a ring: the j-th newest estimate at (fir_head + j) mod FIR_LEN. */
static void filter_reset(@NAME@_state *s, real theta0, real omega0) {
    int j;
    s->fir_head = 0;
    for (j = 0; j < FIR_LEN; ++j) {
        s->fir_theta[j] = theta0 - (real)j * DIR_TS * omega0;
        s->fir_omega[j] = omega0;
    }
    s->f_theta = wrap_to_pi(theta0);
    s->f_omega = omega0;
}

/* Take a raw estimate: the window (angles unwrapped) moves on, the fit xi = H^+ F
 * (002 eq. 10) of the angles relative to the newest gives the output. */
static void filter_update(@NAME@_state *s, real theta, real omega) {
    real th[FIR_LEN], om[FIR_LEN], ref, b = R(0.0), c = R(0.0);
    int j, head = s->fir_head;
    ref = s->fir_theta[head] + wrap_to_pi(theta - s->fir_theta[head]);
    head = head == 0 ? FIR_LEN - 1 : head - 1; /* the oldest makes way */
    s->fir_head = head;
    s->fir_theta[head] = ref;
    s->fir_omega[head] = omega;
    for (j = 0; j < FIR_LEN; ++j) {
        int m = head + j < FIR_LEN ? head + j : head + j - FIR_LEN;
        th[j] = s->fir_theta[m] - ref;
        om[j] = s->fir_omega[m];
    }
    /* F = [omega_k..omega_(k-N), theta increments (N), theta_k..theta_(k-N)] */
    for (j = 0; j < FIR_LEN; ++j) {
        b += FIR_PINV[0][j] * om[j];
        c += FIR_PINV[1][j] * om[j];
    }
    for (j = 0; j < FIR_LEN - 1; ++j) {
        b += FIR_PINV[0][FIR_LEN + j] * (th[j] - th[j + 1]);
        c += FIR_PINV[1][FIR_LEN + j] * (th[j] - th[j + 1]);
    }
    for (j = 0; j < FIR_LEN; ++j) {
        b += FIR_PINV[0][2 * FIR_LEN - 1 + j] * th[j];
        c += FIR_PINV[1][2 * FIR_LEN - 1 + j] * th[j];
    }
    if (R_FABS(ref) > FIR_REBASE) { /* rebase the stored angles by whole turns */
        real shift = TWO_PI * R_RINT(ref / TWO_PI);
        for (j = 0; j < FIR_LEN; ++j) s->fir_theta[j] -= shift;
    }
    s->f_theta = wrap_to_pi(ref + c);
    s->f_omega = b;
}

static void filter_coast(@NAME@_state *s) {
    filter_update(s, wrap_to_pi(s->f_theta + DIR_TS * s->f_omega), s->f_omega);
}
#elif OUTPUT_FILTER == FILTER_DUAL_PLL
static void filter_reset(@NAME@_state *s, real theta0, real omega0) {
    s->f_theta = wrap_to_pi(theta0);
    s->pll_theta_2 = s->f_theta;
    s->pll_omega_lp = omega0;
    s->f_omega = omega0;
}

/* The dual PLL (DualPLL.update): speed loop (low-pass k3, slow PLL k2), position loop k1. */
static void filter_update(@NAME@_state *s, real theta, real omega) {
    real pred_2, e_2, pred;
    s->pll_omega_lp += PLL_G3 * (omega - s->pll_omega_lp);
    pred_2 = s->pll_theta_2 + DIR_TS * s->pll_omega_lp;
    e_2 = wrap_to_pi(theta - pred_2);
    s->pll_theta_2 = wrap_to_pi(pred_2 + PLL_G2 * e_2);
    s->f_omega = s->pll_omega_lp + PLL_G2 * e_2 / DIR_TS;
    pred = s->f_theta + DIR_TS * s->f_omega;
    s->f_theta = wrap_to_pi(pred + PLL_G1 * wrap_to_pi(theta - pred));
}

static void filter_coast(@NAME@_state *s) {
    s->pll_theta_2 = wrap_to_pi(s->pll_theta_2 + DIR_TS * s->f_omega);
    s->f_theta = wrap_to_pi(s->f_theta + DIR_TS * s->f_omega);
}
#else
static void filter_reset(@NAME@_state *s, real theta0, real omega0) {
    s->f_theta = wrap_to_pi(theta0);
    s->f_omega = omega0;
}

static void filter_update(@NAME@_state *s, real theta, real omega) {
    s->f_theta = theta;
    s->f_omega = omega;
}

static void filter_coast(@NAME@_state *s) {
    filter_update(s, wrap_to_pi(s->f_theta + DIR_TS * s->f_omega), s->f_omega);
}
#endif

/* ---- the lock status and the polarity check (LockMonitor) ---- */

static void lock_reset(@NAME@_state *s, int known) {
    s->lock_cost = known ? R(0.0) : LOCK_COST;
    s->lock_innovation = known ? R(0.0) : LOCK_INNOVATION;
    s->lock_rho = known ? R(100.0) : R(0.0);
    s->lock_solved = known ? R(1.0) : R(0.5);
    s->polarity_known = known;
    s->block_a = s->block_b = R(0.0);
    s->block_n = 0;
    s->theta_prev = NAN;
}

/* min(x, cap) as Python's min: x when x is NaN */
static real py_min(real x, real cap) { return cap < x ? cap : x; }

static void lock_update(@NAME@_state *s, real cost, real innovation, real rho, int solved) {
    real x = isfinite(cost) ? cost / (R(2.0) * LOCK_SIGMA_V * LOCK_SIGMA_V) : R(100.0);
    s->lock_cost += LOCK_G * (py_min(x, R(100.0)) - s->lock_cost);
    s->lock_innovation += LOCK_G * (py_min(R_FABS(innovation), PI_) - s->lock_innovation);
    s->lock_rho += LOCK_G * (py_min(rho / LOCK_SIGMA_V, R(100.0)) - s->lock_rho);
    s->lock_solved += LOCK_G * ((solved ? R(1.0) : R(0.0)) - s->lock_solved);
}

static int lock_consistent(const @NAME@_state *s) {
    return s->lock_cost < LOCK_COST && s->lock_innovation < LOCK_INNOVATION && s->lock_rho > LOCK_RHO
           && s->lock_solved > R(0.5);
}

static int lock_lost(const @NAME@_state *s) {
    return s->lock_cost >= LOST_COST || s->lock_innovation >= LOST_INNOVATION || s->lock_solved < R(0.25);
}

/* Take the filtered output; 1 when it has the wrong polarity (LockMonitor.polarity). */
static int lock_polarity(@NAME@_state *s, real theta, real omega) {
    real a, b;
    int flip;
    if (isfinite(s->theta_prev)) {
        s->block_a += R_REMAINDER(theta - s->theta_prev, TWO_PI);
        s->block_b += omega * DIR_TS;
        s->block_n += 1;
    }
    s->theta_prev = theta;
    a = s->block_a;
    b = s->block_b;
    if (R_FABS(b) < R(0.25) * PI_ && (real)s->block_n * DIR_TS < POLARITY_BLOCK) return 0;
    flip = R_FABS(b) >= R(0.25) * PI_ && a * b < R(0.0);
    if (R_FABS(b) >= R(0.25) * PI_ && R_FABS(a - b) < R(0.5) * R_FABS(b)) s->polarity_known = 1;
    s->block_a = s->block_b = R(0.0);
    s->block_n = 0;
    if (flip) s->theta_prev = NAN;
    return flip;
}

/* ---- the estimator (DirectEstimator) ---- */

void @NAME@_init(@NAME@_state *s) { @NAME@_reset(s, R(0.0), R(0.0)); }

/* Forget the past; start from theta0 [rad], omega0 [rad/s]; (0, 0) is no knowledge (not
 * locked; the acquisition finds angle and polarity). */
void @NAME@_reset(@NAME@_state *s, real theta0, real omega0) {
    s->has_i_prev = 0;
    s->i_prev[0] = s->i_prev[1] = R(0.0);
    s->theta_raw = wrap_to_pi(theta0);
    s->omega_raw = omega0;
    filter_reset(s, theta0, omega0);
    lock_reset(s, !(theta0 == R(0.0) && omega0 == R(0.0)));
    s->searching = 0;
    s->acquired = 0;
    s->window_head = s->window_n = 0;
}

/* A sample without a usable estimate (DirectEstimator._flagged): the output filter predicts,
 * or, with reset, the estimator restarts from no knowledge. */
static void flagged(@NAME@_state *s, int reset, @NAME@_outputs *out) {
    s->has_i_prev = 0;
    if (reset) @NAME@_reset(s, R(0.0), R(0.0));
    else filter_coast(s);
    out->theta = s->f_theta;
    out->omega = s->f_omega;
    out->ok = 0;
    out->locked = 0;
}

/* The compensated voltage v - R i - dv of the interval (DirectEstimator._v_bar). */
static void v_bar_of(const real v_prev[2], const real i_mid[2], real v[2]) {
    v[0] = v_prev[0];
    v[1] = v_prev[1];
    if (COMPENSATE_RESISTANCE) {
        v[0] = v[0] - DIR_R * i_mid[0];
        v[1] = v[1] - DIR_R * i_mid[1];
    }
    if (INVERTER_DROP > R(0.0) && INVERTER_BAND > R(0.0)) {
        real e[2];
        inverter_error_ab(i_mid[0], i_mid[1], INVERTER_DROP, INVERTER_BAND, e);
        v[0] = v[0] + e[0];
        v[1] = v[1] + e[1];
    } else if (INVERTER_DROP > R(0.0)) { /* the sign of each phase current (paper 002) */
        real i_b = R(-0.5) * i_mid[0] + R(0.5) * SQRT3 * i_mid[1];
        real i_c = R(-0.5) * i_mid[0] - R(0.5) * SQRT3 * i_mid[1], s_a, s_b;
        clarke((real)((i_mid[0] > R(0.0)) - (i_mid[0] < R(0.0))), (real)((i_b > R(0.0)) - (i_b < R(0.0))),
               (real)((i_c > R(0.0)) - (i_c < R(0.0))), &s_a, &s_b);
        v[0] = v[0] - INVERTER_DROP * s_a;
        v[1] = v[1] - INVERTER_DROP * s_b;
    }
}

/* The speed (2/Ts) asin(w Ts/2) of a model speed w (speed_chord). */
static real unchord(real w) {
    real x = DIR_HALF_TS * w;
    x = x < R(1.0) ? x : R(1.0); /* Python's min(1, x), max(-1, x): NaN -> 1 */
    x = x > R(-1.0) ? x : R(-1.0);
    return R_ASIN(x) * DIR_TWO_OVER_TS;
}

/* Newton from the guess; while searching, from the coarse search's best angle over the last
 * SEARCH_SAMPLES samples (of the two polarities the one nearer the guess) (_solve). */
static newton_t solve(@NAME@_state *s, real theta_g, real omega_g, const real x[6]) {
    const real(*w)[6] = (const real(*)[6])s->window;
    real theta_c, omega_c;
    int j;
    if (!s->searching) return newton(theta_g, omega_g, x);
    s->window_head = s->window_head == 0 ? SEARCH_SAMPLES - 1 : s->window_head - 1; /* a ring, newest first */
    for (j = 0; j < 6; ++j) s->window[s->window_head][j] = x[j];
    if (s->window_n < SEARCH_SAMPLES) s->window_n += 1;
    coarse_search(w, s->window_head, 1, R(0.0), &theta_c, &omega_c);
    if (R_FABS(omega_c) * DIR_TS * (real)s->window_n < R(0.25) * PI_) /* the last samples, one speed */
        coarse_search(w, s->window_head, s->window_n, omega_c * DIR_TS, &theta_c, &omega_c);
    if (R_FABS(wrap_to_pi(theta_c - theta_g)) > R(0.5) * PI_) {
        theta_c = wrap_to_pi(theta_c + PI_);
        omega_c = -omega_c;
    }
    return newton(theta_c, omega_c, x);
}

/* The output filter's step; while searching, a raw estimate more than pi/4 from the filter's
 * prediction restarts the filter on it (_filter). */
static void filter_step(@NAME@_state *s, real theta_raw, real omega_raw, int replaced) {
    if (s->searching && !replaced) {
        real pred = s->f_theta + DIR_TS * s->f_omega;
        if (R_FABS(wrap_to_pi(theta_raw - pred)) > R(0.25) * PI_) {
            s->acquired = 0;
            filter_reset(s, theta_raw, omega_raw);
            return;
        }
        s->acquired += 1;
        if (s->acquired >= ACQUIRE_SAMPLES) s->searching = 0;
    }
    if (replaced && !GUESS_RAW) filter_coast(s); /* no information: predict */
    else filter_update(s, theta_raw, omega_raw);
}

/* Lock monitor, search trigger and polarity check; 1 when the output was flipped (_supervise). */
static int supervise(@NAME@_state *s, const newton_t *res, int solved, real innovation) {
    lock_update(s, res->cost, innovation, res->rho, solved && res->rho >= RHO_MIN);
    if (!ACQUISITION) return 0;
    if (!s->searching && lock_lost(s)) {
        s->searching = 1;
        s->acquired = 0;
        s->window_n = 0;
    }
    if (!lock_polarity(s, s->f_theta, s->f_omega)) return 0;
    s->theta_raw = wrap_to_pi(s->theta_raw + PI_);
    s->omega_raw = -s->omega_raw;
    filter_reset(s, s->f_theta + PI_, -s->f_omega);
    return 1;
}

/* Process sample k: Newton at the interval's midpoint, selective filter, output filter, lock
 * status (DirectEstimator.step); writes the angle and speed at t_k. */
void @NAME@_step(@NAME@_state *s, const @NAME@_inputs *in, @NAME@_outputs *out) {
    real i_ab[2], x[6], theta_b, omega_b, theta_g, omega_m, theta_raw, omega_raw;
    int searching, failed, guessed, rejected;
    newton_t res;
    out->i_ab[0] = out->i_ab[1] = NAN;
    if (sensed_currents(in->i_abc, DIR_I_LIMIT, i_ab) != CURRENTS_OK) {
        flagged(s, 0, out);
        return;
    }
    if (!s->has_i_prev) { /* first sample: no current derivative yet */
        s->i_prev[0] = i_ab[0];
        s->i_prev[1] = i_ab[1];
        s->has_i_prev = 1;
        out->theta = s->f_theta;
        out->omega = s->f_omega;
        out->ok = 1;
        out->locked = 0;
        return;
    }
    x[0] = R(0.5) * (s->i_prev[0] + i_ab[0]);
    x[1] = R(0.5) * (s->i_prev[1] + i_ab[1]);
    x[2] = (i_ab[0] - s->i_prev[0]) / DIR_TS;
    x[3] = (i_ab[1] - s->i_prev[1]) / DIR_TS;
    s->i_prev[0] = i_ab[0];
    s->i_prev[1] = i_ab[1];
    v_bar_of(in->v_ab_prev, x, x + 4);
    if (!(isfinite(x[4]) && isfinite(x[5]))) {
        flagged(s, 0, out);
        return;
    }
    theta_b = GUESS_RAW ? s->theta_raw : s->f_theta;
    omega_b = GUESS_RAW ? s->omega_raw : s->f_omega;
    theta_g = theta_b + DIR_HALF_TS * omega_b; /* midpoint of [t_(k-1), t_k) */
    searching = s->searching;
    omega_m = SPEED_CHORD ? R_SIN(DIR_HALF_TS * omega_b) * DIR_TWO_OVER_TS : omega_b;
    res = solve(s, theta_g, omega_m, x);
    /* while searching, a failed Newton step leaves the coarse search's point, not the guess */
    failed = res.status == STATUS_NOT_CONVEX || res.status == STATUS_OUT_OF_DOMAIN;
    guessed = failed && !searching;
    rejected = !guessed && res.rho < RHO_MIN;
    if (rejected || guessed) {
        theta_raw = wrap_to_pi(theta_g + DIR_HALF_TS * omega_b);
        omega_raw = omega_b;
    } else {
        omega_raw = SPEED_CHORD ? unchord(res.omega) : res.omega;
        theta_raw = wrap_to_pi(res.theta + DIR_HALF_TS * omega_raw);
    }
    s->theta_raw = theta_raw;
    s->omega_raw = omega_raw;
    filter_step(s, theta_raw, omega_raw, rejected || guessed);
    if (!(isfinite(s->f_theta) && R_FABS(s->f_omega) <= DIR_OMEGA_LIMIT)) {
        flagged(s, 1, out);
        return;
    }
    supervise(s, &res, !failed, R_REMAINDER(theta_raw - theta_g - DIR_HALF_TS * omega_b, TWO_PI));
    out->theta = s->f_theta;
    out->omega = s->f_omega;
    out->ok = !rejected && !guessed;
    out->locked = !s->searching && s->polarity_known && lock_consistent(s);
}

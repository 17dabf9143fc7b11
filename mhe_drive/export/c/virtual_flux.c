/* ---- the one-phase virtual-flux observer (mhe_drive.estimators.virtual_flux) ----
 * Paper 000 eq. 15-23: the flux model predicts lambda_g, the two-sample problem (one phase
 * current at k-1 and k, the filter term rho) is solved by Newton's iteration, the PI offset
 * compensation feeds the prediction's current error back as a voltage. */

/* One sample's problem (formulations.virtual_flux.ObserverStep):
 * min |G x - b|^2 + rho |W^(1/2) (A x + d - lambda_g)|^2 over x = lambda_(k-1); the
 * estimate is lambda_k = A x + d. G [1/H], b [A], A [-], d [Wb]. */
typedef struct {
    real G[2][2], b[2], A[2][2], d[2];
} vf_problem;

/* i_dq = L^-1 (lambda_dq - psi_r) [A] (000 eq. 17; VirtualFluxModel.current). */
static void current_of(const real lam[2], real i_dq[2]) {
    i_dq[0] = VF_L_D_INV * (lam[0] - VF_PSI_F);
    i_dq[1] = VF_L_Q_INV * lam[1];
}

/* (x_alpha, x_beta) = P(theta)' (x_d, x_q) with c = cos(theta), s = sin(theta)
 * (mhe_drive.signals.inverse_park). */
static void rotate_back(real c, real s, real x_d, real x_q, real x_ab[2]) {
    x_ab[0] = c * x_d - s * x_q;
    x_ab[1] = s * x_d + c * x_q;
}

/* cos and sin of an angle theta and of theta - s 2 pi / 3, phase s's output row
 * c_s(theta) = [cos, -sin] of the latter (000 eq. 12): each computed once per sample. */
typedef struct {
    real c, s, c_s, s_s;
} vf_angle;

static void angle_of(real theta, int ph, vf_angle *a) {
    a->c = R_COS(theta);
    a->s = R_SIN(theta);
    if (ph == 0) { /* theta - 0 = theta */
        a->c_s = a->c;
        a->s_s = a->s;
    } else {
        a->c_s = R_COS(theta - VF_SHIFT[ph]);
        a->s_s = R_SIN(theta - VF_SHIFT[ph]);
    }
}

/* The flux transition A of lambda_dq+ = A lambda_dq + Ts u_dq (transition_matrix). */
static void transition(real omega, real A[2][2]) {
    real delta = VF_TS * omega;
    if (VF_EXACT) {
        real c = R_COS(delta), s = R_SIN(delta);
        A[0][0] = c;
        A[0][1] = s;
        A[1][0] = -s;
        A[1][1] = c;
    } else {
        A[0][0] = R(1.0);
        A[0][1] = delta;
        A[1][0] = -delta;
        A[1][1] = R(1.0);
    }
}

/* Steps 1-2 of the module docstring (_prediction) at the angle now of theta_k: the model
 * input u_dq [V] over [t_(k-1), t_k) and the prediction lambda_g [Wb], with the transition A. */
static void prediction(const @NAME@_state *s, const @NAME@_inputs *in, real w, const vf_angle *now,
                       real A[2][2], real u_dq[2], real lambda_g[2]) {
    real i_dq_prev[2], v[2], c = now->c, sn = now->s;
    current_of(s->lambda_dq, i_dq_prev);
    transition(w, A);
    if (!VF_EXACT) { /* the mid-interval frame of the Euler transition */
        real frame = in->theta - R(0.5) * VF_TS * w;
        c = R_COS(frame);
        sn = R_SIN(frame);
    }
    v[0] = in->v_ab_prev[0];
    v[1] = in->v_ab_prev[1];
    if (VF_DV != R(0.0)) {
        real i_ab[2], e[2];
        rotate_back(s->prev_angle[0], s->prev_angle[1], i_dq_prev[0], i_dq_prev[1], i_ab);
        inverter_error_ab(i_ab[0], i_ab[1], VF_DV, VF_BAND, e);
        v[0] = v[0] + e[0];
        v[1] = v[1] + e[1];
    }
    u_dq[0] = (c * v[0] + sn * v[1]) + s->u_comp[0];
    u_dq[1] = (-sn * v[0] + c * v[1]) + s->u_comp[1];
    if (VF_RESISTIVE) {
        u_dq[0] = u_dq[0] - VF_R * i_dq_prev[0];
        u_dq[1] = u_dq[1] - VF_R * i_dq_prev[1];
    }
    lambda_g[0] = (A[0][0] * s->lambda_dq[0] + A[0][1] * s->lambda_dq[1]) + VF_TS * u_dq[0];
    lambda_g[1] = (A[1][0] * s->lambda_dq[0] + A[1][1] * s->lambda_dq[1]) + VF_TS * u_dq[1];
}

/* G, b, d of the sample's problem (step_arrays; A given): phase ph's output rows
 * c_s(theta)' L^-1 at k-1 (stored with sample k-1 for its phase) and k, the latter through A. */
static void problem(vf_problem *pr, const @NAME@_state *s, real i, const real u[2], int ph,
                    const vf_angle *now) {
    real p0, p1, c0, c1, cp = s->prev_angle[2], sp = s->prev_angle[3];
    if (ph != s->prev_phase) {
        cp = R_COS(s->prev_theta - VF_SHIFT[ph]);
        sp = R_SIN(s->prev_theta - VF_SHIFT[ph]);
    }
    p0 = cp / VF_L_D;
    p1 = -sp / VF_L_Q;
    c0 = now->c_s / VF_L_D;
    c1 = -now->s_s / VF_L_Q;
    pr->d[0] = VF_TS * u[0];
    pr->d[1] = VF_TS * u[1];
    pr->G[0][0] = p0;
    pr->G[0][1] = p1;
    pr->G[1][0] = c0 * pr->A[0][0] + c1 * pr->A[1][0];
    pr->G[1][1] = c0 * pr->A[0][1] + c1 * pr->A[1][1];
    pr->b[0] = s->prev_i[ph] + p0 * VF_PSI_F;
    pr->b[1] = (i + c0 * (VF_PSI_F - pr->d[0])) - c1 * pr->d[1];
}

/* x = A^-1 r by LU with partial pivoting (the start point's np.linalg.solve; det A > 0). */
static void solve2(const real A[2][2], const nreal r[2], nreal x[2]) {
    int p = R_FABS(A[1][0]) > R_FABS(A[0][0]);
    nreal a00 = A[p][0], a01 = A[p][1], a10 = A[1 - p][0], a11 = A[1 - p][1];
    nreal l = a10 / a00, y0 = r[p], y1 = r[1 - p] - l * y0, u11 = a11 - l * a01;
    x[1] = y1 / u11;
    x[0] = (y0 - a01 * x[1]) / a00;
}

/* The Hessian P = 2 (G'G + rho A'WA) and q = -2 (G'b + rho A'W r), r = lambda_g - d (N = I). */
static void hessian(const vf_problem *pr, const nreal r[2], nreal P[2][2], nreal q[2]) {
    nreal W[2] = {VF_W_D, VF_W_Q};
    int i, j;
    for (i = 0; i < 2; ++i) {
        nreal AtW0 = (nreal)pr->A[0][i] * W[0], AtW1 = (nreal)pr->A[1][i] * W[1];
        nreal Gb = (nreal)pr->G[0][i] * pr->b[0] + (nreal)pr->G[1][i] * pr->b[1];
        for (j = 0; j < 2; ++j) {
            nreal gg = (nreal)pr->G[0][i] * pr->G[0][j] + (nreal)pr->G[1][i] * pr->G[1][j];
            nreal aa = AtW0 * pr->A[0][j] + AtW1 * pr->A[1][j];
            P[i][j] = (nreal)2.0 * (gg + VF_RHO * aa);
        }
        q[i] = (nreal)-2.0 * (Gb + VF_RHO * (AtW0 * r[0] + AtW1 * r[1]));
    }
}

/* The paper's Newton iteration (000 eq. 22-23; newton_kernel) from the decision whose
 * prediction is lambda_g: x <- x - gamma H^-1 grad, stopped at |dx|^2 <= eps |x|^2. A
 * Hessian not positive definite to VF_MAX_CONDITION fails at once, and so does an iteration
 * that has not stopped within VF_MAX_ITER (the caller keeps lambda_g). Writes
 * lambda_k = A x + d and returns whether it converged. */
static int newton(const vf_problem *pr, const real lambda_g[2], real lam[2]) {
    nreal P[2][2], q[2], x[2], r[2], p11, p12, p22, mean, rad, eig_max, eig_min, g_step, l11, l21, l22;
    int j;
    r[0] = (nreal)lambda_g[0] - (nreal)pr->d[0];
    r[1] = (nreal)lambda_g[1] - (nreal)pr->d[1];
    solve2(pr->A, r, x);
    hessian(pr, r, P, q);
    p11 = P[0][0];
    p12 = (nreal)0.5 * (P[0][1] + P[1][0]);
    p22 = P[1][1];
    mean = (nreal)0.5 * (p11 + p22);
    rad = N_HYPOT((nreal)0.5 * (p11 - p22), p12);
    eig_max = mean + rad;
    eig_min = eig_max > (nreal)0.0 ? (p11 * p22 - p12 * p12) / eig_max : mean - rad;
    g_step = VF_GAMMA;
    if (VF_GAMMA_RULE) g_step = (nreal)1.0 / eig_max < (nreal)1.0 ? (nreal)1.0 / eig_max : (nreal)1.0;
    if (!(eig_max > (nreal)0.0 && eig_min > eig_max / VF_MAX_CONDITION)) return 0;
    l11 = N_SQRT(p11);
    l21 = p12 / l11;
    l22 = N_SQRT(p22 - l21 * l21);
    for (j = 1; j <= VF_MAX_ITER; ++j) {
        nreal g1 = (P[0][0] * x[0] + P[0][1] * x[1]) + q[0];
        nreal g2 = (P[1][0] * x[0] + P[1][1] * x[1]) + q[1];
        nreal z1 = g1 / l11, z2 = (g2 - l21 * z1) / l22;
        nreal s2 = z2 / l22, s1 = (z1 - l21 * s2) / l11, nx = x[0] * x[0] + x[1] * x[1];
        int small;
        s1 *= g_step;
        s2 *= g_step;
        small = s1 * s1 + s2 * s2 <= VF_EPS * (nx > VF_TINY ? nx : VF_TINY);
        x[0] = x[0] - s1;
        x[1] = x[1] - s2;
        if (small) {
            lam[0] = (real)((pr->A[0][0] * x[0] + pr->A[0][1] * x[1]) + pr->d[0]);
            lam[1] = (real)((pr->A[1][0] * x[0] + pr->A[1][1] * x[1]) + pr->d[1]);
            return 1;
        }
    }
    return 0;
}

void @NAME@_init(@NAME@_state *s) {
    (void)wrap_to_pi; /* signals of common.c this observer does not use */
    (void)sensed_currents;
    @NAME@_reset(s, R(0.0), R(0.0));
}

/* The state of zero current (lambda_dq = psi_r), no compensation, nothing stored (_restart). */
static void restart(@NAME@_state *s) {
    s->lambda_dq[0] = VF_PSI_F;
    s->lambda_dq[1] = R(0.0);
    s->integral[0] = s->integral[1] = R(0.0);
    s->u_comp[0] = s->u_comp[1] = R(0.0);
    s->has_prev = 0;
}

/* Start from zero current with an empty lock; theta0 and omega0 are not needed (the
 * position sensor gives them every sample). */
void @NAME@_reset(@NAME@_state *s, real theta0, real omega0) {
    (void)theta0;
    (void)omega0;
    restart(s);
    s->lock_ms = R(0.0);
    s->lock_count = 0;
    s->i_ab[0] = s->i_ab[1] = R(0.0);
}

/* The phase used at this sample (sensed_phase): VF_PHASE if fixed, else the lowest sensed. */
static int phase_of(const real i_abc[3]) {
    int j;
    if (VF_PHASE >= 0) return VF_PHASE;
    for (j = 0; j < 3; ++j)
        if (!isnan(i_abc[j])) return j;
    return -1;
}

static int lock_locked(const @NAME@_state *s) {
    return s->lock_count >= VF_LOCK_N && s->lock_ms <= VF_LOCK_TOL2;
}

/* A sample not estimated (_flagged, ok = 0): the last estimate held, in the frame of theta
 * when finite; first_ok: the first sample of a pair instead (_first, ok = 1, not locked). */
static void hold(@NAME@_state *s, real theta, int first_ok, @NAME@_outputs *out) {
    if (isfinite(theta)) {
        real i_dq[2];
        current_of(s->lambda_dq, i_dq);
        rotate_back(R_COS(theta), R_SIN(theta), i_dq[0], i_dq[1], s->i_ab);
    }
    out->i_ab[0] = s->i_ab[0];
    out->i_ab[1] = s->i_ab[1];
    out->ok = first_ok;
    out->locked = first_ok ? 0 : lock_locked(s);
}

/* Store sample k (read with phase ph, at the angle now) as the next one's k-1. */
static void store(@NAME@_state *s, const @NAME@_inputs *in, int ph, const vf_angle *now) {
    s->prev_angle[0] = now->c;
    s->prev_angle[1] = now->s;
    s->prev_angle[2] = now->c_s;
    s->prev_angle[3] = now->s_s;
    s->prev_phase = ph;
    s->prev_theta = in->theta;
    s->prev_omega = in->omega;
    s->prev_i[0] = in->i_abc[0];
    s->prev_i[1] = in->i_abc[1];
    s->prev_i[2] = in->i_abc[2];
    s->has_prev = 1;
}

/* Steps 4-5 with an accepted estimate lam: the compensation's error e, its PI update, the
 * lock, the alpha-beta current. */
static void accept(@NAME@_state *s, const real lam[2], const real lambda_g[2], real i_s,
                   const vf_angle *now, @NAME@_outputs *out) {
    real i_dq[2], i_ref[2], c_s0 = now->c_s, c_s1 = -now->s_s, e, e_d, e_q, n;
    current_of(lam, i_dq);
    s->lambda_dq[0] = lam[0];
    s->lambda_dq[1] = lam[1];
    if (VF_COMP_PREDICTION) {
        current_of(lambda_g, i_ref);
    } else {
        i_ref[0] = i_dq[0];
        i_ref[1] = i_dq[1];
    }
    e = i_s - (c_s0 * i_ref[0] + c_s1 * i_ref[1]);
    e_d = c_s0 * e;
    e_q = c_s1 * e;
    s->integral[0] = s->integral[0] + VF_TS * e_d;
    s->integral[1] = s->integral[1] + VF_TS * e_q;
    s->u_comp[0] = COMP_K_P * e_d + COMP_K_I * s->integral[0];
    s->u_comp[1] = COMP_K_P * e_q + COMP_K_I * s->integral[1];
    rotate_back(now->c, now->s, i_dq[0], i_dq[1], s->i_ab);
    if (s->lock_count < VF_LOCK_N) s->lock_count += 1;
    n = (real)s->lock_count;
    s->lock_ms += (e * e - s->lock_ms) / n;
    out->i_ab[0] = s->i_ab[0];
    out->i_ab[1] = s->i_ab[1];
    out->locked = lock_locked(s);
}

/* Process sample k and write the current estimate at t_k (the observer gives no angle or
 * speed: the position sensor does). Where the Python step raises on a sensor that the
 * configuration does not match (a NaN encoder or phase at the first sample, a fixed phase
 * reading NaN, a phase sensed at k but not at k-1), this step flags the sample or starts a
 * new pair instead. */
void @NAME@_step(@NAME@_state *s, const @NAME@_inputs *in, @NAME@_outputs *out) {
    real theta = in->theta, u_dq[2], lambda_g[2], lam[2], i_dq[2], i_s;
    int ph = phase_of(in->i_abc), converged = 0;
    vf_problem pr;
    vf_angle now;
    out->theta = out->omega = NAN;
    if (ph < 0 || !isfinite(theta + in->omega + in->v_ab_prev[0] + in->v_ab_prev[1])
        || !(R_FABS(in->i_abc[ph]) <= VF_I_ABSURD)) {
        s->has_prev = 0;
        hold(s, theta, 0, out);
        return;
    }
    i_s = in->i_abc[ph];
    angle_of(theta, ph, &now);
    if (!s->has_prev || isnan(s->prev_i[ph])) {
        store(s, in, ph, &now);
        hold(s, theta, 1, out);
        return;
    }
    prediction(s, in, R(0.5) * (s->prev_omega + in->omega), &now, pr.A, u_dq, lambda_g);
    if (isfinite(lambda_g[0] + lambda_g[1] + u_dq[0] + u_dq[1])) {
        problem(&pr, s, i_s, u_dq, ph, &now);
        converged = newton(&pr, lambda_g, lam);
    }
    if (!converged) {
        lam[0] = lambda_g[0];
        lam[1] = lambda_g[1];
    }
    current_of(lam, i_dq);
    store(s, in, ph, &now);
    if (!(i_dq[0] * i_dq[0] + i_dq[1] * i_dq[1] <= VF_I_MAX2)) {
        restart(s);
        s->lock_ms = R(0.0);
        s->lock_count = 0;
        hold(s, theta, 0, out);
        return;
    }
    accept(s, lam, lambda_g, i_s, &now, out);
    out->ok = converged;
}

/* ---- the active-flux observer with Q-PLL (mhe_drive.estimators.af_observer) ----
 * st = [lambda_s (2), i_prev (2), u_comp (2), comp_I (2), lambda_a (2), has_prev, i_ab (2)] */

#define DIVERGED 8
#define REJECTED 16

/* One tracking sample: readings, voltage model, Q-PLL, current-model correction, lock status
 * and divergence test (_track_step); returns theta_k, writes omega_k, returns the bits. */
static real track_step(@NAME@_state *s, const real i_abc[3], const real v_prev[2], real *omega_k,
                       int *bits_out) {
    real *st = s->st, *i_ab = s->st + 11;
    real theta, omega, c, sn, i_d, i_q, lam_d, lam_q, err0, err1, g, x_nom;
    int code = sensed_currents(i_abc, AF_I_LIMIT, i_ab), has_prev = st[10] > R(0.0), bits, finite;
    if (code != CURRENTS_OK) {
        i_ab[0] = has_prev ? st[2] : R(0.0);
        i_ab[1] = has_prev ? st[3] : R(0.0);
    }
    if (has_prev) {
        real v0 = v_prev[0], v1 = v_prev[1], r = AF_R * R(0.5);
        if (AF_DV > R(0.0)) {
            real e[2];
            inverter_error_ab(R(0.5) * (st[2] + i_ab[0]), R(0.5) * (st[3] + i_ab[1]), AF_DV, AF_BAND, e);
            v0 = v0 + e[0];
            v1 = v1 + e[1];
        }
        st[0] = st[0] + AF_TS * (v0 - r * (st[2] + i_ab[0]) + st[4]);
        st[1] = st[1] + AF_TS * (v1 - r * (st[3] + i_ab[1]) + st[5]);
    }
    st[2] = i_ab[0];
    st[3] = i_ab[1];
    st[10] = R(1.0);
    st[8] = st[0] - AF_L_Q * i_ab[0];
    st[9] = st[1] - AF_L_Q * i_ab[1];
    theta = pll_step(s->pll, st[8] / AF_L_Q, st[9] / AF_L_Q, PLL_K_P, PLL_K_I, AF_TS, PLL_SINGLE, &omega);
    c = R_COS(theta);
    sn = R_SIN(theta);
    i_d = c * i_ab[0] + sn * i_ab[1];
    i_q = -sn * i_ab[0] + c * i_ab[1];
    lam_d = AF_L_D * i_d + AF_PSI_F;
    lam_q = AF_L_Q * i_q;
    err0 = (c * lam_d - sn * lam_q) - st[0];
    err1 = (sn * lam_d + c * lam_q) - st[1];
    g = AF_TS * COMP_K_I;
    st[6] = st[6] + g * err0;
    st[7] = st[7] + g * err1;
    st[4] = COMP_K_P * err0 + st[6];
    st[5] = COMP_K_P * err1 + st[7];
    x_nom = AF_PSI_F + (AF_L_D - AF_L_Q) * i_d;
    bits = lock_step(s->mon, s->pll, st[8], st[9], theta, x_nom, AF_OMEGA_LOW, AF_ACQUISITION);
    finite = isfinite(st[0]) && isfinite(st[1]) && isfinite(theta) && isfinite(omega);
    if (!(finite && (R_FABS(st[0]) > R_FABS(st[1]) ? R_FABS(st[0]) : R_FABS(st[1])) <= AF_LAMBDA_LIMIT))
        bits |= DIVERGED;
    if (code == CURRENTS_ABSURD) bits |= REJECTED;
    *omega_k = omega;
    *bits_out = bits;
    return theta;
}

void @NAME@_init(@NAME@_state *s) { @NAME@_reset(s, R(0.0), R(0.0)); }

/* Start at theta0 [rad], omega0 [rad/s] with zero current; with AF_ACQUISITION,
 * theta0 = omega0 = 0 (no knowledge) starts the flying start. */
void @NAME@_reset(@NAME@_state *s, real theta0, real omega0) {
    int j;
    for (j = 0; j < 13; ++j) s->st[j] = R(0.0);
    s->st[0] = AF_PSI_F * R_COS(theta0);
    s->st[1] = AF_PSI_F * R_SIN(theta0);
    pll_reset(s->pll, theta0, omega0);
    monitor_reset(s->mon);
    s->acquiring = AF_ACQUISITION && theta0 == R(0.0) && omega0 == R(0.0);
    if (s->acquiring) fit_reset(&s->fit, s->st[0], s->st[1]);
}

static void diverged(@NAME@_state *s, @NAME@_outputs *out) {
    @NAME@_reset(s, R(0.0), R(0.0));
    out->theta = R(0.0);
    out->omega = R(0.0);
    out->ok = 0;
    out->locked = 0;
}

/* A flying-start sample: the angle of the fitted active flux, its rotation the speed; hands
 * over to the tracking observer once the fit is done. */
static void acquire(@NAME@_state *s, const @NAME@_inputs *in, @NAME@_outputs *out) {
    real *st = s->st, i_ab[2], v[2], q[2], theta, omega, i_d;
    int code = sensed_currents(in->i_abc, AF_I_LIMIT, i_ab), has_prev = st[10] > R(0.0);
    if (code != CURRENTS_OK) {
        i_ab[0] = has_prev ? st[2] : R(0.0);
        i_ab[1] = has_prev ? st[3] : R(0.0);
    }
    v[0] = in->v_ab_prev[0];
    v[1] = in->v_ab_prev[1];
    if (AF_DV > R(0.0) && has_prev) {
        real e[2];
        inverter_error_ab(R(0.5) * (st[2] + i_ab[0]), R(0.5) * (st[3] + i_ab[1]), AF_DV, AF_BAND, e);
        v[0] = v[0] + e[0];
        v[1] = v[1] + e[1];
    }
    fit_update(&s->fit, i_ab, v, q);
    theta = R_ATAN2(q[1], q[0]);
    omega = s->fit.omega;
    st[0] = q[0] + AF_L_Q * i_ab[0];
    st[1] = q[1] + AF_L_Q * i_ab[1];
    st[2] = i_ab[0];
    st[3] = i_ab[1];
    st[10] = R(1.0);
    i_d = i_ab[0] * R_COS(theta) + i_ab[1] * R_SIN(theta);
    if (fit_done(&s->fit, AF_PSI_F + (AF_L_D - AF_L_Q) * i_d)) {
        s->acquiring = 0;
        omega = fit_arc_speed(&s->fit);
        st[4] = st[5] = st[6] = st[7] = R(0.0);
        pll_reset(s->pll, wrap_to_pi(theta + AF_TS * omega), omega);
    }
    if (!(isfinite(theta) && isfinite(omega) && isfinite(st[0]) && isfinite(st[1])
          && R_FABS(st[0]) <= AF_LAMBDA_LIMIT && R_FABS(st[1]) <= AF_LAMBDA_LIMIT)) {
        diverged(s, out);
        return;
    }
    out->theta = theta;
    out->omega = omega;
    out->ok = code != CURRENTS_ABSURD;
    out->locked = 0;
}

/* Process sample k and write the angle and speed at t_k. */
void @NAME@_step(@NAME@_state *s, const @NAME@_inputs *in, @NAME@_outputs *out) {
    real theta, omega;
    int bits;
    out->i_ab[0] = out->i_ab[1] = NAN;
    if (s->acquiring) {
        acquire(s, in, out);
        return;
    }
    theta = track_step(s, in->i_abc, in->v_ab_prev, &omega, &bits);
    if (bits & DIVERGED) {
        diverged(s, out);
        return;
    }
    if (bits & LOST && !(bits & FLIP)) {
        s->acquiring = 1;
        fit_reset(&s->fit, s->st[0], s->st[1]);
    }
    out->theta = theta;
    out->omega = omega;
    out->ok = !(bits & REJECTED);
    out->locked = (bits & LOCKED) != 0;
}

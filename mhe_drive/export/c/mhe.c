/* ---- the constrained active-flux MHE with Q-PLL (mhe_drive.estimators.mhe) ----
 * Per sample: the readings, the window update with its Kalman arrival cost, the window QP
 * solved by the active-set method warm started from the last active set, the Q-PLL on the
 * flux states, the next transition at the model speed, the lock status and the divergence
 * test; the flying start (circle fit) from reset(0, 0) with MHE_ACQUISITION. */

#define DIVERGED 8
#define VOLTAGE_ABSURD 3

/* The state and the window at x0 [A] for the next sample, the PLL at (theta0, omega0) */
static void start(@NAME@_state *s, const real x0[4], real theta0, real omega0) {
    int i, j, k;
    mw_window *w = &s->win;
    w->count = 0;
    w->first = 1;
    w->have_prev = 0;
    for (i = 0; i < 4; ++i) {
        w->x_filt[i] = x0[i];
        s->x[i] = x0[i];
        s->c[i] = R(0.0);
        for (j = 0; j < 4; ++j) {
            w->P_filt[i][j] = MHE_PI0[i][j];
            s->F[i][j] = i == j ? R(1.0) : R(0.0);
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        w->valid_win[k] = 0;
        for (i = 0; i < 4; ++i) {
            w->prior_x[k][i] = R(0.0);
            for (j = 0; j < 4; ++j) w->prior_P[k][i][j] = R(0.0);
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < 4; ++i) {
            s->qp.c[k][i] = R(0.0);
            for (j = 0; j < 4; ++j) s->qp.A[k][i][j] = R(0.0);
        }
    }
    pll_reset(s->pll, theta0, omega0);
    /* the solver starts afresh at the window's first solve: no iterate, no active set */
    s->warm = 0;
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < 4; ++i) s->qp.x[k][i] = R(0.0);
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < 4; ++i) {
            s->qp.w[k][i] = R(0.0);
#if KR_DUALS
            s->qp.lam[k][i] = R(0.0);
#endif
        }
    }
#if KR_IPM
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_MXW; ++i) s->qp.zx[k][i] = R(0.0);
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < KR_MWW; ++i) s->qp.zw[k][i] = R(0.0);
    }
#endif
}

/* The constant data of the window QP: R_k = Q_w^-1, the boxes, the constraint rows (B_k = I:
 * KR_B_IDENTITY). */
static void load_constants(@NAME@_state *s) {
    kr_qp *q = &s->qp;
    int k, i, j, row = 0;
#ifndef KR_CONST_RW
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < 4; ++i) {
            q->r[k][i] = R(0.0);
            for (j = 0; j < 4; ++j) q->Rw[k][i][j] = MHE_RW[i][j];
        }
    }
#endif
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < 4; ++i, ++row) {
            q->lb[row] = MHE_X_LB[i];
            q->ub[row] = MHE_X_UB[i];
        }
    }
    for (k = 0; k < KR_N; ++k) {
        for (i = 0; i < 4; ++i, ++row) {
            q->lb[row] = MHE_W_LB[i];
            q->ub[row] = MHE_W_UB[i];
        }
    }
    for (k = 0; k < KR_N1; ++k) {
        for (i = 0; i < KR_NCA; ++i) {
            for (j = 0; j < 4; ++j) q->C[k][i][j] = MHE_C0[i][j];
        }
        for (i = 0; i < KR_NC; ++i, ++row) {
            q->lb[row] = MHE_D_LB0[i];
            q->ub[row] = MHE_D_UB0[i];
        }
    }
    for (row = 0; row < KR_MR; ++row) q->act[row] = 0;
}

void @NAME@_init(@NAME@_state *s) {
    load_constants(s);
    @NAME@_reset(s, R(0.0), R(0.0));
}

/* Start from angle theta0 [rad] and speed omega0 [rad/s], zero current; with
 * MHE_ACQUISITION, theta0 = omega0 = 0 (no knowledge) starts the flying start. */
void @NAME@_reset(@NAME@_state *s, real theta0, real omega0) {
    real x0[4];
    x0[0] = R(0.0);
    x0[1] = R(0.0);
    x0[2] = MHE_I_C * R_COS(theta0);
    x0[3] = MHE_I_C * R_SIN(theta0);
    start(s, x0, theta0, omega0);
    monitor_reset(s->mon);
    s->acquiring = MHE_ACQUISITION && theta0 == R(0.0) && omega0 == R(0.0);
    if (s->acquiring) fit_reset(&s->fit, MHE_L_Q * x0[2], MHE_L_Q * x0[3]);
}

/* Re-initialize after a non-finite or exploding state or input: to the flying start with
 * MHE_ACQUISITION, else at the last angle and speed; a flagged sample. */
static void diverged(@NAME@_state *s, @NAME@_outputs *out) {
    real theta = MHE_ACQUISITION ? R(0.0) : s->pll[0];
    real omega = MHE_ACQUISITION ? R(0.0) : s->pll[1];
    if (!(isfinite(theta) && isfinite(omega))) {
        theta = R(0.0);
        omega = R(0.0);
    }
    @NAME@_reset(s, theta, omega);
    out->theta = theta;
    out->omega = omega;
    out->i_ab[0] = R(0.0);
    out->i_ab[1] = R(0.0);
    out->ok = 0;
    out->locked = 0;
}

/* A flying-start sample: the circle fit on the measured currents; once the fit is done the
 * window restarts from its flux, angle and speed. */
static void acquire(@NAME@_state *s, const real y[2], int valid, const real v_prev[2], @NAME@_outputs *out) {
    real q[2], theta, omega, i_d;
    out->locked = 0;
    out->ok = 1;
    if (!valid) {
        out->theta = s->theta_acq;
        out->omega = s->fit.omega;
        out->i_ab[0] = s->x[0];
        out->i_ab[1] = s->x[1];
        return;
    }
    fit_update(&s->fit, y, v_prev, q);
    theta = R_ATAN2(q[1], q[0]);
    omega = s->fit.omega;
    s->theta_acq = theta;
    i_d = y[0] * R_COS(theta) + y[1] * R_SIN(theta);
    s->x[0] = y[0];
    s->x[1] = y[1];
    s->x[2] = q[0] / MHE_L_Q;
    s->x[3] = q[1] / MHE_L_Q;
    if (fit_done(&s->fit, MHE_PSI_F + MHE_DL * i_d)) {
        real step, c, sn, x0[4];
        omega = fit_arc_speed(&s->fit);
        step = MHE_TS * omega;
        c = R_COS(step);
        sn = R_SIN(step);
        x0[0] = y[0];
        x0[1] = y[1];
        x0[2] = (c * q[0] - sn * q[1]) / MHE_L_Q;
        x0[3] = (sn * q[0] + c * q[1]) / MHE_L_Q;
        start(s, x0, wrap_to_pi(theta + step), omega);
        monitor_reset(s->mon);
        s->acquiring = 0;
    }
    out->theta = theta;
    out->omega = omega;
    out->i_ab[0] = y[0];
    out->i_ab[1] = y[1];
}

/* The window QP of this sample solved into x_T; 0 when the solve failed (then x_T is the
 * model prediction F x + c and the sample is flagged). */
static int solve_window(@NAME@_state *s, real x_T[4]) {
    int code, it, i, j, k;
#if MW_NPSI > 0
    mw_flux_halfplanes(&s->win, &s->qp, (const real (*)[4])s->F, s->c, s->x, MHE_PSI_MIN);
#endif
    if (!s->warm) {
        for (i = 0; i < KR_MR; ++i) s->qp.act[i] = 0;
    }
    code = kr_active_set(&s->qp, MHE_EPS_ABS, MHE_EPS_REL, MHE_PASSES, &it);
#if KR_IPM
    if (code != KR_SOLVED
        && kr_ipm_solve(&s->qp, MHE_EPS_ABS, MHE_EPS_REL, MHE_IPM_MAX_ITER, s->warm, MHE_MARGIN, &it)) {
        code = KR_SOLVED;
    }
#endif
    if (code == KR_SOLVED) {
        for (k = 0; k < KR_N1; ++k) {
            for (i = 0; i < 4; ++i) s->win.prev[k][i] = s->qp.x[k][i];
        }
        for (i = 0; i < 4; ++i) x_T[i] = s->qp.x[KR_N][i];
        s->win.have_prev = 1;
        s->warm = 1;
        return 1;
    }
    for (i = 0; i < 4; ++i) {
        x_T[i] = s->c[i];
        for (j = 0; j < 4; ++j) x_T[i] += s->F[i][j] * s->x[j];
    }
    s->win.have_prev = 0;
    s->warm = 0;
    return 0;
}

/* A tracking sample: window, solve, Q-PLL, next transition, lock status. */
static void track(@NAME@_state *s, const real y[2], int valid, const real v_ab[2], @NAME@_outputs *out) {
    real x_T[4], u[2], theta, omega, omega_model, i_d, x_nom;
    int i, ok = 1, bits, use_prev = MHE_PRIOR_WINDOW && s->win.have_prev;
    if (!mw_advance(&s->win, &s->qp, (const real (*)[4])s->F, s->c, y, valid, MHE_QW, MHE_RV, MHE_RINV,
                    MHE_V_LB, MHE_V_UB, use_prev)) {
        ok = 0;
    }
    if (s->win.count >= KR_N + 1) {
        if (!solve_window(s, x_T)) ok = 0;
    } else {
        for (i = 0; i < 4; ++i) x_T[i] = s->win.x_filt[i];
    }
    for (i = 0; i < 4; ++i) s->x[i] = x_T[i];
    theta = pll_step(s->pll, x_T[2], x_T[3], PLL_K_P, PLL_K_I, MHE_TS, PLL_SINGLE, &omega);
    u[0] = R(0.0);
    u[1] = R(0.0);
    if (MHE_DV > R(0.0)) inverter_error_ab(x_T[0], x_T[1], MHE_DV, MHE_BAND, u);
    u[0] += v_ab[0];
    u[1] += v_ab[1];
    omega_model = MHE_INTEGRATOR_SPEED ? s->pll[1] : omega;
    mw_transition(omega_model, u, y, valid, s->F, s->c);
    i_d = x_T[0] * R_COS(theta) + x_T[1] * R_SIN(theta);
    x_nom = (MHE_PSI_F + MHE_DL * i_d) / MHE_L_Q;
    bits = lock_step(s->mon, s->pll, x_T[2], x_T[3], theta, x_nom, MHE_OMEGA_LOW, MHE_ACQUISITION);
    if (!(isfinite(theta) && isfinite(omega) && R_FABS(x_T[0]) <= MHE_X_LIMIT && R_FABS(x_T[1]) <= MHE_X_LIMIT)) {
        diverged(s, out);
        return;
    }
    if (!(bits & FLIP) && (bits & LOST)) {
        s->acquiring = 1;
        fit_reset(&s->fit, MHE_L_Q * (x_T[2] + x_T[0]), MHE_L_Q * (x_T[3] + x_T[1]));
    }
    out->theta = theta;
    out->omega = omega;
    out->i_ab[0] = x_T[0];
    out->i_ab[1] = x_T[1];
    out->ok = ok;
    out->locked = (bits & LOCKED) != 0;
}

/* Process sample k and write the estimate at t_k. */
void @NAME@_step(@NAME@_state *s, const @NAME@_inputs *in, @NAME@_outputs *out) {
    real y[2];
    int code, valid, j;
    for (j = 0; j < 2; ++j) {
        if (!(R_FABS(in->v_ab[j]) <= MHE_V_LIMIT && R_FABS(in->v_ab_prev[j]) <= MHE_V_LIMIT)) {
            diverged(s, out);
            return;
        }
    }
    code = sensed_currents(in->i_abc, MHE_I_LIMIT, y);
    if (code == CURRENTS_ABSURD) {
        y[0] = R(0.0);
        y[1] = R(0.0);
    }
    valid = code == CURRENTS_OK;
    if (s->acquiring) {
        acquire(s, y, valid, in->v_ab_prev, out);
        if (!(isfinite(out->theta) && isfinite(out->omega) && R_FABS(s->x[0]) <= MHE_X_LIMIT
              && R_FABS(s->x[1]) <= MHE_X_LIMIT)) {
            diverged(s, out);
            return;
        }
    } else {
        track(s, y, valid, in->v_ab, out);
    }
    if (code == CURRENTS_ABSURD) out->ok = 0;
}

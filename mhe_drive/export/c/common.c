/* ---- signals (mhe_drive.signals, mhe_drive.estimators.pll.sensed_currents) ---- */

#define TWO_PI R(6.283185307179586)
#define PI_ R(3.141592653589793)
#define SQRT3 R(1.7320508075688772)

/* codes of sensed_currents */
#define CURRENTS_OK 0
#define CURRENTS_MISSING 1
#define CURRENTS_ABSURD 2

/* Angle wrapped to [-pi, pi): fmod is exact, and so is the one shift by 2 pi. */
static real wrap_to_pi(real angle) {
    real r = R_FMOD(angle, TWO_PI);
    if (r >= PI_) r -= TWO_PI;
    if (r < -PI_) r += TWO_PI;
    return r;
}

/* Amplitude-invariant Clarke transform. */
static void clarke(real a, real b, real c, real *alpha, real *beta) {
    *alpha = (R(2.0) * a - b - c) / R(3.0);
    *beta = (b - c) / SQRT3;
}

/* The alpha-beta currents of phase readings (NAN: no sensor); two sensed phases are completed
 * by i_a + i_b + i_c = 0. CURRENTS_MISSING (and i_ab = 0) for fewer than two, CURRENTS_ABSURD
 * for a component non-finite or beyond limit [A]. */
static int sensed_currents(const real i_abc[3], real limit, real i_ab[2]) {
    real a = i_abc[0], b = i_abc[1], c = i_abc[2];
    int na = isnan(a) != 0, nb = isnan(b) != 0, nc = isnan(c) != 0;
    if (na + nb + nc > 1) {
        i_ab[0] = R(0.0);
        i_ab[1] = R(0.0);
        return CURRENTS_MISSING;
    }
    if (na) a = -b - c;
    else if (nb) b = -a - c;
    else if (nc) c = -a - b;
    clarke(a, b, c, &i_ab[0], &i_ab[1]);
    if (!(R_FABS(i_ab[0]) <= limit && R_FABS(i_ab[1]) <= limit)) return CURRENTS_ABSURD;
    return CURRENTS_OK;
}

/* Average voltage error of one phase, -dv sat(i / i_band) [V] (-dv sign(i) for i_band = 0). */
static real inverter_error_phase(real i, real dv, real i_band) {
    if (i_band > R(0.0)) {
        real x = i / i_band;
        if (x > R(1.0)) x = R(1.0);
        if (x < R(-1.0)) x = R(-1.0);
        return -dv * x;
    }
    return -dv * (real)((i > R(0.0)) - (i < R(0.0)));
}

/* Alpha-beta image of the phase voltage errors at the currents (i_alpha, i_beta) [A]. */
static void inverter_error_ab(real i_alpha, real i_beta, real dv, real i_band, real e[2]) {
    real i_a = i_alpha;
    real i_b = R(-0.5) * i_alpha + R(0.5) * SQRT3 * i_beta;
    real i_c = R(-0.5) * i_alpha - R(0.5) * SQRT3 * i_beta;
    clarke(inverter_error_phase(i_a, dv, i_band), inverter_error_phase(i_b, dv, i_band),
           inverter_error_phase(i_c, dv, i_band), &e[0], &e[1]);
}

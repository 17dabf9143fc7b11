r"""The C of the parts the active-flux estimators share (:mod:`mhe_drive.estimators.pll`): the
signals, the Q-PLL, the lock monitor and the flying start's circle fit, with their constants.

The fragments ``c/common.c`` and ``c/pll.c`` read the constants written here by name
(``MON_*``, ``FIT_*``, ``PLL_*``); :func:`fit_type` is the circle fit's state, declared in
the header because the library's state holds one.
"""

from __future__ import annotations

from mhe_drive.estimators.pll import FluxCircleFit, LockMonitor, QuadraturePLL
from mhe_drive.export.cwriter import constant, fragment, int_constant
from mhe_drive.export.library import ExportContext


def fit_type(name: str, fit: FluxCircleFit, precision: str) -> str:
    """The header's declarations of the circle fit's state ``NAME_fit`` (and its history size),
    in the library's precision."""
    r = precision
    return f"""#define {name.upper()}_FIT_N_MIN {fit.n_min}

/* The flying start's circle fit (FluxCircleFit). */
typedef struct {{
    {r} lambda_s[2], Rf[3][3], d[3], center[2], radius, p_prev[2], i_prev[2];
    {r} history[{name.upper()}_FIT_N_MIN][2], omega;
    long n;
    int has_p_prev, has_i_prev;
}} {name}_fit;
"""


def constants(ctx: ExportContext, pll: QuadraturePLL, monitor: LockMonitor, fit: FluxCircleFit) -> str:
    """The Q-PLL's gains, the lock monitor's and the circle fit's settings, each with its origin."""
    p = ctx.precision
    rule = "K_p = sqrt(2) w_b, K_i = w_b^2, w_b = 2 pi pll_bandwidth"
    band = ctx.origin("pll_bandwidth", "min(100 Hz, 1 / (40 Ts))")
    lines = [
        f"/* Q-PLL (001 eq. 8-9): pll_bandwidth = {pll.bandwidth!r} Hz; {band} */\n",
        constant("PLL_K_P", pll.K_p, p, rule),
        constant("PLL_K_I", pll.K_i, p, rule),
        int_constant(
            "PLL_SINGLE", int(pll.error == "single"), ctx.origin("pll_error", '"double" (001 eq. 8)')
        ),
        "/* lock monitor (LockMonitor: tau = 5 ms, pi_time = 2 ms, lost_time = 10 ms) */\n",
        constant("MON_ALPHA", monitor.alpha, p, "1 - exp(-Ts / tau)"),
        constant("MON_N_PI", float(monitor.n_pi), p, "max(3, round(pi_time / Ts)) samples"),
        constant("MON_N_LOST", float(monitor.n_lost), p, "max(3, round(lost_time / Ts)) samples"),
        constant("MON_RHO_TOL", monitor.rho_tol, p, "|rho - 1| below which the magnitude is locked"),
        constant("MON_SIN_TOL", monitor.sin_tol, p, "sin(10 deg): the alignment tolerance"),
        "/* flying start (FluxCircleFit: tau = 0.1 s, tau_w = 1 ms) */\n",
        f"#define FIT_N_MIN {ctx.name.upper()}_FIT_N_MIN /* max(20, round(2 ms / Ts)) samples */\n",
        f"typedef {ctx.name}_fit fit_t;\n",
        constant("FIT_TS", fit.Ts, p, "Ts [s]"),
        constant("FIT_R", fit.R, p, "R [ohm], motor file"),
        constant("FIT_L_Q", fit.L_q, p, "L_q [H], motor file"),
        constant("FIT_SQRT_FORGET", fit.sqrt_forget, p, "exp(-Ts / (2 tau)), the forgetting's square root"),
        constant("FIT_ALPHA_W", fit.alpha_w, p, "1 - exp(-Ts / tau_w)"),
        constant(
            "FIT_SPREAD",
            fit.spread,
            p,
            "smaller principal spread / nominal radius: about 120 deg of arc",
        ),
        constant("FIT_RADIUS_TOL", fit.radius_tol, p, "fitted radius within 10 % of the nominal one"),
    ]
    return "".join(lines)


def shared_code() -> str:
    """The C of the signals, the Q-PLL, the lock monitor and the circle fit."""
    return fragment("common.c") + "\n" + fragment("pll.c")

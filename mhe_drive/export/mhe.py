r"""The ``mhe`` exporter: :class:`~mhe_drive.estimators.mhe.MHEEstimator` as C.

The C step (``c/mhe.c``) is the Python one: the readings, the window update with the Kalman
arrival cost (``c/mhe_window.c``: :func:`formulations._mhe_kernels.advance_window`, the
4x4 inverse of the arrival covariance by its Cholesky factor, the flux half-planes with
``psi_min``), the window QP solved by ``kkt-riccati``'s active-set method
(``c/riccati_active_set.c``, warm started from the last active set), the Q-PLL, the next
Luenberger transition (:func:`formulations.active_flux.luenberger_transition`), the lock
monitor, the flying start and the reset after a divergence. The numbers are those of the
estimator object the registry built (its window, weights, bounds, PLL, monitor, fit and
solver settings), each written with its origin.

Where the Python solver hands a window to its interior point (the active set does not
settle within ``ACTIVE_SET_PASSES`` passes, a singular working set, more rows held than the
solver's ``max_active``), the C keeps the model prediction and flags the sample
(``ok = 0``): the interior point is not exported. In single precision the C holds at most
:data:`FLOAT_CAP` rows (the RAM of a small controller), and its active-set tolerances are
at least :data:`FLOAT_EPS`.

Options the C does not implement raise :class:`~mhe_drive.errors.ConfigError` naming them:
``solver`` other than ``kkt-riccati`` with ``method = "active-set"`` and ``warm_start``,
``arrival_model = "plant"``, ``window_speed = "latest"``, and ``psi_min`` together with a
finite ``v_max``.
"""

from __future__ import annotations

import math
import re

import numpy as np

from mhe_drive.errors import ConfigError
from mhe_drive.estimators.mhe import ABSURD, MHEEstimator
from mhe_drive.export import pll_parts
from mhe_drive.export.cwriter import array, constant, fragment, header, int_constant, prelude
from mhe_drive.export.library import CLibrary, ExportContext, unsupported
from solvers.kkt.riccati import ACTIVE_SET_PASSES, DEFAULT_MAX_ACTIVE, DEFAULT_WARM_START_MARGIN
from solvers.settings import KKT_MAX_ITER

#: most rows held (and columns computed) per solve in a single-precision library
FLOAT_CAP = 8
#: smallest active-set tolerances (eps_abs, eps_rel) of a single-precision library
FLOAT_EPS = 1e-5
#: the size macros of ``c/riccati_active_set.h`` the header defines with the library's prefix
_SIZE_MACROS = (
    *("KR_N", "KR_NX", "KR_NW", "KR_NC", "KR_CAP", "KR_DUALS", "KR_IPM", "KR_B_IDENTITY"),
    *("KR_N1", "KR_MR", "KR_NCA", "KR_MXW", "KR_MWW"),
)

_STATE = """
{name}_qp qp;            /* the window QP and the active-set method's data */
{name}_window win;       /* the arrival cost's Kalman filter, the window's measurements */
{name}_real F[4][4];     /* transition x_T = F x_(T-1) + c of the step just ended */
{name}_real c[4];
{name}_real x[4];        /* the last estimate x_T [A] */
{name}_real pll[3];      /* Q-PLL: next angle [rad], speed integrator, last speed [rad/s] */
{name}_real mon[4];      /* lock monitor: rho error, sin error, pi count, lost count */
{name}_fit fit;          /* flying start */
{name}_real theta_acq;   /* the flying start's last angle [rad] */
int acquiring;
int warm;                /* the active set of the last solve seeds the next */
"""


def check_supported(est: MHEEstimator, ctx: ExportContext) -> None:
    """:class:`ConfigError` for an option value the C does not implement (module docstring)."""
    cfg = est.config
    if cfg.solver != "kkt-riccati":
        raise unsupported(ctx, "solver", cfg.solver, 'the C solves with "kkt-riccati"')
    st = est.solver.settings
    if st.options.get("method") != "active-set" or not st.warm_start:
        raise unsupported(
            ctx, "solver_settings", cfg.solver_settings,
            'the C runs the warm-started active-set method: options.method = "active-set", warm_start = true',
        )  # fmt: skip
    if cfg.arrival_model != "window":
        raise unsupported(ctx, "arrival_model", cfg.arrival_model, 'the C writes "window"')
    if cfg.window_speed != "sample":
        raise unsupported(ctx, "window_speed", cfg.window_speed, 'the C writes "sample"')
    if est.window.n_psi and est.window.n_v:
        raise ConfigError(
            f"export of {ctx.estimator}: options psi_min = {cfg.psi_min!r} and v_max = {cfg.v_max!r} together"
            " are not exported (the estimator then passes the residual bounds' updates to its solver"
            " only at setup); give one of them"
        )


def constraint_rows(est: MHEEstimator, precision: str) -> list[int]:
    """The rows of the window's ``C_k`` the library keeps: all in double (the Python
    solver's problem); in single precision the polygon rows that repeat a box row of the
    flux states (``phi = 0, pi/2`` when ``psi_max`` is also their box bound) are left out.
    The feasible set and so the solution are the same, and the active set no longer meets
    the singular working set of a row held twice (where the Python solver turns to its
    interior point, which the single-precision library does not have). A row repeats a
    box row when it is the unit vector to 1e-12 (``cos(pi/2)`` is 6e-17) with the same
    bounds."""
    win = est.window
    rows = list(range(win.nc))
    if precision != "float":
        return rows
    x_ub, x_lb = win.x_ub[0], win.x_lb[0]
    keep = []
    for j in rows:
        c, lo, hi = win.C[0, j], win.d_lb[0, j], win.d_ub[0, j]
        poly = win.n_v <= j < win.n_v + win.n_poly
        axis = [i for i in (2, 3) if np.allclose(c, np.eye(4)[i], rtol=0.0, atol=1e-12)]
        if poly and axis and lo == x_lb[axis[0]] and hi == x_ub[axis[0]]:
            continue
        keep.append(j)
    return keep


def sizes(est: MHEEstimator, precision: str) -> dict[str, int]:
    """The fixed sizes of the library: horizon, constraint rows, held-row capacity."""
    N, nc = est.window.N, len(constraint_rows(est, precision))
    rows = (N + 1) * 4 + N * 4 + (N + 1) * nc
    cap = min(int(est.solver.settings.options.get("max_active", DEFAULT_MAX_ACTIVE)), rows)
    ipm = int(precision == "double")
    if precision == "float":
        cap = min(cap, FLOAT_CAP)
    sizes = {"KR_N": N, "KR_NX": 4, "KR_NW": 4, "KR_NC": nc, "KR_CAP": cap, "KR_DUALS": ipm, "KR_IPM": ipm}
    return sizes | {"KR_B_IDENTITY": 1}  # the window's B_k = I (formulations.mhe)


def header_types(name: str, size: dict[str, int]) -> str:
    """The header's declarations of the solver's data ``NAME_qp`` and the window's state
    ``NAME_window`` (the fragments ``c/riccati_active_set.h`` and ``c/mhe_window.h`` with the
    library's prefix on their types and sizes)."""
    prefix = name.upper() + "_"
    text = "".join(f"#define {prefix}{k} {v}\n" for k, v in size.items())
    if not size["KR_IPM"]:  # R_k = Q_w^-1 and r_k = 0 are constants of the source (MHE_RW)
        text += f"#define {prefix}KR_CONST_RW 1\n"
    body = fragment("riccati_active_set.h") + "\n" + fragment("mhe_window.h")
    body = re.sub(r"\breal\b", f"{name}_real", body)
    body = re.sub(r"\b(KR_\w+)\b", lambda m: prefix + m.group(1), body)
    body = body.replace("kr_qp", f"{name}_qp").replace("mw_window", f"{name}_window")
    return text + body


def _source_sizes(name: str) -> str:
    prefix = name.upper() + "_"
    lines = [f"#define {m} {prefix}{m}\n" for m in _SIZE_MACROS]
    lines.append(f"typedef {name}_qp kr_qp;\ntypedef {name}_window mw_window;\n")
    return "".join(lines)


def _model_constants(est: MHEEstimator, ctx: ExportContext) -> str:
    """The motor, the sample period and the model's (Luenberger) settings."""
    p, m, cfg = ctx.precision, est.motor, est.config
    h = est.Ts
    lines = [
        "/* motor (motor file) and sample period */\n",
        constant("MHE_PSI_F", m.psi_f, p, "psi_f [Wb]"),
        constant("MHE_DL", m.L_d - m.L_q, p, "L_d - L_q [H]"),
        constant("MHE_L_Q", m.L_q, p, "L_q [H]"),
        constant("MHE_TS", h, p, "Ts [s], --Ts"),
        constant("MHE_I_C", m.psi_f / m.L_q, p, "I_c = psi_f / L_q [A]: the flux states' size"),
        "/* model (001 eq. 7, 14) and Luenberger gain (001 eq. 10, 15) */\n",
        constant("MW_R", m.R, p, "R [ohm]"),
        constant("MW_L_Q", m.L_q, p, "L_q [H]"),
        constant("MW_TS", h, p, "Ts [s]"),
        int_constant("MW_TERMS", cfg.terms, ctx.origin("terms", "3 (001 eq. 14)")),
        constant("MW_ZETA", cfg.zeta, p, ctx.origin("zeta", "0.5")),
        constant("MW_OMEGA_C", est._omega_c, p, f"kappa R / L_q [rad/s]; {ctx.origin('kappa', '10')}"),
        constant("MW_Z1", math.exp((-cfg.kappa * m.R / m.L_q) * h), p, "exp(-kappa R / L_q Ts)"),
        int_constant(
            "MHE_INTEGRATOR_SPEED",
            int(cfg.model_speed == "integrator"),
            ctx.origin("model_speed", '"integrator": the model at the Q-PLL integrator'),
        ),  # fmt: skip
        "/* inverter voltage error */\n",
        constant(
            "MHE_DV", cfg.inverter_dv, p, ctx.origin("inverter_dv", "the motor file's [inverter], else 0")
        ),
        constant("MHE_BAND", cfg.inverter_band, p, ctx.origin("inverter_band", "0.1 A")),
    ]
    return "".join(lines)


def _weight_constants(est: MHEEstimator, ctx: ExportContext) -> str:
    """The covariances of the window (001 eq. 16-20) and the arrival cost's settings."""
    p, w, cfg = ctx.precision, est.weights, est.config
    s_i, s_wi, s_wp = (math.sqrt(w.R_v[0, 0]), math.sqrt(w.Q_w[0, 0]), math.sqrt(w.Q_w[2, 2]))
    s0_i, s0_p = math.sqrt(w.Pi_0[0, 0]), math.sqrt(w.Pi_0[2, 2])
    lines = [
        "/* weights (001 eq. 16-20), docs/defaults.md:\n",
        f" * sigma_i = {s_i!r} A; {ctx.origin('sigma_i', '0.005 I_c')}\n",
        f" * sigma_w_i = Ts sigma_v / L_q = {s_wi!r} A; {ctx.origin('sigma_v', 'R I_c')}\n",
        f" * sigma_w_psi = Ts sigma_omega I_c = {s_wp!r} A; {ctx.origin('sigma_omega', '10 R / L_q')}\n",
        f" * sigma0_i = {s0_i!r} A; {ctx.origin('sigma0_i', '0.1 I_c')}\n",
        f" * sigma0_psi = {s0_p!r} A; {ctx.origin('sigma0_psi', '0.5 I_c')} */\n",
        array("MHE_QW", w.Q_w, p, "Q_w = diag(sigma_w_i^2, sigma_w_i^2, sigma_w_psi^2, sigma_w_psi^2) [A^2]"),
        array("MHE_RV", w.R_v, p, "R_v = sigma_i^2 I [A^2]"),
        array("MHE_RINV", est.window.R_inv, p, "R_v^-1 [1/A^2]"),
        array("MHE_PI0", w.Pi_0, p, "Pi_0 = diag(sigma0_i^2, sigma0_i^2, sigma0_psi^2, sigma0_psi^2) [A^2]"),
        array("MHE_RW", est.window.R[0], p, "R_k = Q_w^-1 (symmetrized) [1/A^2]"),
        constant("MW_ARRIVAL_SCALE", cfg.arrival_scale, p, ctx.origin("arrival_scale", "1")),
        int_constant(
            "MHE_PRIOR_WINDOW", int(cfg.prior == "window"), ctx.origin("prior", '"window": the last window')
        ),
    ]
    return "".join(lines)


def _bound_constants(est: MHEEstimator, ctx: ExportContext) -> str:
    """The boxes and the constraint rows of the window (001 eq. 15)."""
    p, b, win = ctx.precision, est.bounds, est.window
    box = ctx.origin("constrained", "true")
    i_max = ctx.origin("i_max", "1.5 psi_f / L_d: 1.5 times the short-circuit current")
    psi_max = ctx.origin("psi_max", "1.5 (psi_f + |L_d - L_q| 1.5 psi_f / L_d) / L_q")
    w_sig = ctx.origin("w_sigmas", "5")
    kept = constraint_rows(est, p)
    nc = max(len(kept), 1)
    C0 = win.C[0, kept] if kept else np.zeros((1, 4))
    d_lb0 = win.d_lb[0, kept] if kept else [-math.inf]
    d_ub0 = win.d_ub[0, kept] if kept else [math.inf]
    left_out = win.nc - len(kept)
    lines = [
        f"/* bounds (001 eq. 15); {box} */\n",
        array("MHE_X_LB", win.x_lb[0], p, f"x_lb = -(i_max, i_max, psi_max, psi_max); {i_max}"),
        array("MHE_X_UB", win.x_ub[0], p, f"x_ub = -x_lb; psi_max = {b.psi_max!r} A; {psi_max}"),
        array("MHE_W_LB", win.w_lb[0], p, f"w_lb = -w_sigmas sigma_w; {w_sig}"),
        array("MHE_W_UB", win.w_ub[0], p, "w_ub = -w_lb"),
        array("MHE_V_LB", b.v_lb, p, f"v_lb = -v_max [A]; {ctx.origin('v_max', 'inf (none)')}"),
        array("MHE_V_UB", b.v_ub, p, "v_ub = v_max [A]"),
        f"/* constraint rows C_k: residual ({win.n_v}), polygon ({win.n_poly}; "
        f"{ctx.origin('n_polygon', '4')}), flux half-plane ({win.n_psi})"
        + (f"; {left_out} polygon rows that repeat box rows left out (single precision)" if left_out else "")
        + " */\n",
        array("MHE_C0", C0.reshape(nc, 4), p, "rows at the start (the half-plane's direction moves)"),
        array("MHE_D_LB0", d_lb0, p, "their lower bounds at the start"),
        array("MHE_D_UB0", d_ub0, p, "their upper bounds at the start"),
        int_constant("MW_NV", win.n_v, "2 with a finite v_max, else 0"),
        int_constant("MW_NPSI", win.n_psi, "1 with psi_min > 0, else 0"),
    ]
    psi_min = ctx.origin("psi_min", "0 (none)")
    if win.n_psi:
        lines.append(constant("MHE_PSI_MIN", b.psi_min, p, f"[A]; {psi_min}"))
    else:
        lines.append(f"/* no flux lower bound; {psi_min} */\n")
    if not kept:
        lines.insert(8, "/* (no constraint rows: one zero row keeps the arrays' sizes nonzero) */\n")
    return "".join(lines)


def _margin(est: MHEEstimator) -> float:
    """The interior point's warm-start margin of the estimator's solver (option ``warm_start_margin``)."""
    return float(est.solver.settings.options.get("warm_start_margin", DEFAULT_WARM_START_MARGIN))


def _solver_constants(est: MHEEstimator, ctx: ExportContext, size: dict[str, int]) -> str:
    """The active-set method's tolerances and limits, the limits of the readings."""
    p, st = ctx.precision, est.solver.settings
    defaults = "eps_abs = eps_rel = 1e-7, max_iter = 100, options.method = active-set"
    settings = ctx.origin("solver_settings", defaults)
    eps_abs, eps_rel = float(st.eps_abs), float(st.eps_rel)
    rule = f"eps_abs, eps_rel of {settings}"
    if p == "float":
        eps_abs, eps_rel = max(eps_abs, FLOAT_EPS), max(eps_rel, FLOAT_EPS)
        rule += f"; at least {FLOAT_EPS:g} in single precision"
    cap = f"held rows: min(max_active, rows) = {size['KR_CAP']}"
    if p == "float":
        cap += f" (at most {FLOAT_CAP} in single precision: the RAM of a small controller)"
    if size["KR_IPM"]:
        ipm = [
            "/* its interior point, for the windows the active set cannot settle */\n",
            int_constant("MHE_IPM_MAX_ITER", st.max_iter_or(KKT_MAX_ITER), f"max_iter; {settings}"),
            constant("MHE_MARGIN", _margin(est), p, "warm_start_margin of kkt-riccati (default 1e-3)"),
        ]
    else:
        ipm = ["/* no interior point in single precision (RAM): those windows are flagged, ok = 0 */\n"]
    lines = [
        f"/* active-set method of kkt-riccati; {cap} */\n",
        constant("MHE_EPS_ABS", eps_abs, p, rule),
        constant("MHE_EPS_REL", eps_rel, p, rule),
        int_constant("MHE_PASSES", ACTIVE_SET_PASSES, "ACTIVE_SET_PASSES: then the interior point"),
        *ipm,
        "/* limits */\n",
        constant("MHE_I_LIMIT", est.i_limit, p, f"{ABSURD:g} psi_f / min(L_d, L_q): an absurd reading [A]"),
        constant("MHE_V_LIMIT", est.v_limit, p, f"{ABSURD:g} psi_f / Ts: an absurd voltage [V]"),
        constant("MHE_X_LIMIT", est.x_limit, p, f"{ABSURD:g} times the state bound: a diverged current [A]"),
        constant("MHE_OMEGA_LOW", est.omega_low, p, "10 R / L_q: below it no pi correction [rad/s]"),
        int_constant("MHE_ACQUISITION", int(est.config.acquisition), ctx.origin("acquisition", "true")),
    ]
    return "".join(lines)


def generate(est: MHEEstimator, ctx: ExportContext) -> CLibrary:
    """The C library of ``est`` (built by the registry from ``ctx``)."""
    check_supported(est, ctx)
    name = ctx.name
    size = sizes(est, ctx.precision)
    types = pll_parts.fit_type(name, est.fit, ctx.precision) + "\n" + header_types(name, size)
    description = f"constrained active-flux MHE (N = {size['KR_N']}) with Q-PLL (paper 001)"
    head = header(name, ctx.precision, _STATE.format(name=name), description, types)
    source = (
        prelude(name, ctx.precision)
        + _model_constants(est, ctx)
        + _weight_constants(est, ctx)
        + _bound_constants(est, ctx)
        + _solver_constants(est, ctx, size)
        + pll_parts.constants(ctx, est.pll, est.monitor, est.fit)
        + "\n"
        + pll_parts.shared_code()
        + "\n"
        + _source_sizes(name)
        + ("" if size["KR_IPM"] else "#define KR_CONST_RW MHE_RW /* R_k = Q_w^-1, r_k = 0: not stored */\n")
        + fragment("riccati_active_set.c")
        + "\n"
        + (fragment("riccati_ipm.c") + "\n" if size["KR_IPM"] else "")
        + fragment("mhe_window.c")
        + "\n"
        + fragment("mhe.c").replace("@NAME@", name)
    )
    return CLibrary(name=name, header=head, source=source, precision=ctx.precision)

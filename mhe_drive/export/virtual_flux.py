r"""The ``virtual-flux`` exporter: :class:`~mhe_drive.estimators.virtual_flux.VirtualFluxObserver` as C.

The C step (``c/virtual_flux.c``) is the Python one with its default solver, the paper's
Newton iteration (000 eq. 22-23, :func:`formulations._virtual_flux_kernels.newton_kernel`):
the health checks of the readings, the model prediction (either transition, the resistive
drop, the inverter's voltage error), the sample's problem (``step_arrays``), the Newton
iteration with its conditioning test, the divergence reset, the PI offset compensation
(000 section III-D) and the residual lock. Its constants are those of the observer object
(its model, compensator gains, inverter model and Newton settings), each with its origin.

A float library keeps the Newton iteration in single precision when the bound on the
Hessian's condition number (:func:`condition_bound`) says that its rounding stays below both
the stopping test and :data:`FLOAT_TOLERANCE` (the default ``rho`` on every motor), and in
double otherwise (``rho`` far below the nameplate rule). A QP backend (``solver`` other than
``"newton"``, which flux or current bounds need) is not exported.
"""

from __future__ import annotations

import math

import numpy as np

from formulations.virtual_flux import GAMMA_RULE, MAX_CONDITION
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.virtual_flux import (
    ABSURD_CURRENT,
    COMP_FRACTION,
    LOCK_SAMPLES,
    LOCK_TOLERANCE,
    MAX_CURRENT,
    NEWTON,
    VirtualFluxObserver,
)
from mhe_drive.export.cwriter import array, constant, fragment, header, int_constant, prelude
from mhe_drive.export.library import CLibrary, ExportContext, unsupported

#: unit roundoff of single precision
FLOAT_UNIT = 2.0**-24
#: the relative accuracy a float library keeps: sin(0.05 deg), the float export's bound on an
#: angle, here of the current vector. A float library computes the Newton iteration in single
#: precision when ``cond(H) 2^-24`` (the relative rounding of its step, :func:`condition_bound`)
#: is below both this and ``sqrt(eps)`` (so that its stopping test is met as in double).
FLOAT_TOLERANCE = math.sin(math.radians(0.05))

_STATE = """
{name}_real lambda_dq[2];   /* flux estimate lambda_hat_(k-1) [Wb] */
{name}_real integral[2];    /* PI compensator: sum of Ts e_dq [A s] */
{name}_real u_comp[2];      /* PI compensator output [V] */
{name}_real prev_theta, prev_omega, prev_i[3]; /* the stored sample k-1 (encoder, phases) */
{name}_real prev_angle[4];  /* cos, sin of theta_(k-1) and of theta_(k-1) - s 2 pi / 3 */
int prev_phase;             /* the phase s of sample k-1 */
{name}_real i_ab[2];        /* the last estimate's alpha-beta current [A] */
{name}_real lock_ms;        /* residual lock: mean square of e [A^2] */
int lock_count;             /* residual lock: residuals taken, saturated at LOCK_N */
int has_prev;               /* whether the stored sample can be paired with the next */
"""


def _check(obs: VirtualFluxObserver, ctx: ExportContext) -> None:
    """:class:`ConfigError` for what the C step does not compute."""
    if obs.solver_name != NEWTON:
        raise unsupported(ctx, "solver", obs.solver_name, "the Newton iteration 'newton' is exported")
    if not np.array_equal(obs.models[0].N, np.eye(2)):
        raise ConfigError(f"export of {ctx.estimator}: a residual weight N other than I is not exported")


def _model_constants(obs: VirtualFluxObserver, ctx: ExportContext) -> str:
    """The model's numbers: motor, sample period, filter term, transition, input terms."""
    p, m, model = ctx.precision, obs.motor, obs.models[0]
    shifts = [s * 2.0 * math.pi / 3.0 for s in range(3)]
    phase = -1 if obs.phase is None else obs.phase
    return "".join(
        [
            "/* motor (motor file) and sample period */\n",
            constant("VF_R", m.R, p, "R [ohm]"),
            constant("VF_L_D", model.L_d, p, "L_d [H]"),
            constant("VF_L_Q", model.L_q, p, "L_q [H]"),
            constant("VF_L_D_INV", float(model.L_inv[0, 0]), p, "1 / L_d [1/H]"),
            constant("VF_L_Q_INV", float(model.L_inv[1, 1]), p, "1 / L_q [1/H]"),
            constant("VF_PSI_F", model.psi_f, p, "psi_f [Wb]"),
            constant("VF_TS", obs.Ts, p, "Ts [s], --Ts"),
            "/* the sensed phase s and its output row's shift s 2 pi / 3 (000 eq. 12) */\n",
            int_constant("VF_PHASE", phase, ctx.origin("phase", "none (-1): the lowest sensed phase")),
            array("VF_SHIFT", shifts, p, "s 2 pi / 3 [rad], s = 0, 1, 2"),
            "/* flux model and its input */\n",
            int_constant(
                "VF_EXACT",
                int(model.transition == "exact"),
                ctx.origin("transition", '"exact" rotation P(Ts omega)'),
            ),
            int_constant("VF_RESISTIVE", int(obs.resistive_drop), ctx.origin("resistive_drop", "true")),
            constant(
                "VF_DV", obs.inverter.dv, p, ctx.origin("inverter_dv", "the motor file's [inverter], else 0")
            ),
            constant("VF_BAND", obs.inverter.i_band, p, ctx.origin("inverter_band", "0.003 psi_f / L_d [A]")),
        ]
    )


def condition_bound(obs: VirtualFluxObserver) -> float:
    r"""An upper bound on the condition number of the Newton Hessian ``H = 2 (G'G + rho A'WA)``
    over every sample: the rows of ``G`` have norms at most ``1 / L_min`` (times
    ``sqrt(1 + (Ts omega)^2)`` for the Euler transition, as ``A'A``), so
    ``kappa <= (2 / L_min^2 + rho w_max) / (rho w_min)`` with ``w`` the diagonal of ``W``
    (``2 L_max / L_min + 1`` for the default ``rho``); infinite for ``rho = 0``."""
    model = obs.models[0]
    w = np.diag(model.W)
    if model.rho <= 0.0:
        return math.inf
    L_min = min(model.L_d, model.L_q)
    return float((2.0 / L_min**2 + model.rho * w.max()) / (model.rho * w.min()))


def newton_precision(obs: VirtualFluxObserver, precision: str) -> str:
    """The real type of the Newton iteration: the library's, except in a float library whose
    Hessian may be too ill-conditioned for single precision (:data:`FLOAT_TOLERANCE`)."""
    if precision == "double":
        return "double"
    limit = min(math.sqrt(obs.eps), FLOAT_TOLERANCE) / FLOAT_UNIT
    return "float" if condition_bound(obs) <= limit else "double"


def _newton_constants(obs: VirtualFluxObserver, ctx: ExportContext) -> str:
    """The Newton iteration's real type and settings, in that type."""
    p = newton_precision(obs, ctx.precision)
    model, rule = obs.models[0], obs.gamma == GAMMA_RULE
    kappa = condition_bound(obs)
    gamma = ctx.origin("gamma", "1")
    metric = ctx.origin("filter_metric", '"flux" (000 eq. 20)')
    rho_rule = "1 / (L_d L_q) [A^2/Wb^2] on the flux metric, 1 on the current metric"
    if p == ctx.precision:
        why = f"the library's (cond H <= {kappa:.3g})"
        ntype = "typedef real nreal;\n#define N_SQRT R_SQRT\n#define N_HYPOT R_HYPOT\n"
    else:
        why = (
            f"double: cond H may reach {kappa:.3g}, and in single precision the step after the"
            f" minimizer (rounding, about cond H 2^-24 of x) would miss eps or {FLOAT_TOLERANCE:.2g}"
        )
        ntype = "typedef double nreal;\n#define N_SQRT sqrt\n#define N_HYPOT hypot\n"
    tiny = float(np.finfo(np.float32 if p == "float" else np.float64).tiny)
    return "".join(
        [
            f"/* the real of the Newton iteration: {why} */\n",
            ntype,
            "/* filter term (000 eq. 20) */\n",
            constant("VF_RHO", model.rho, p, ctx.origin("rho", rho_rule)),
            constant("VF_W_D", float(model.W[0, 0]), p, f"metric W = S'S, d axis; {metric}"),
            constant("VF_W_Q", float(model.W[1, 1]), p, "metric W = S'S, q axis: 1 (flux) or 1 / L_q^2"),
            "/* Newton iteration (000 eq. 22-23) */\n",
            int_constant(
                "VF_GAMMA_RULE", int(rule), f"1: gamma = {GAMMA_RULE!r}, the paper's rule; " + gamma
            ),
            constant("VF_GAMMA", 1.0 if rule else float(obs.gamma), p, gamma),
            constant("VF_EPS", obs.eps, p, ctx.origin("eps", "1e-12 on |dx|^2 / |x|^2")),
            int_constant("VF_MAX_ITER", obs.max_iter, ctx.origin("max_iter", "20")),
            constant("VF_MAX_CONDITION", MAX_CONDITION, p, "largest condition number of H accepted"),
            constant("VF_TINY", tiny, p, "smallest normal number of nreal: the floor of |x|^2"),
        ]
    )


def _loop_constants(obs: VirtualFluxObserver, ctx: ExportContext) -> str:
    """The compensator's gains and the health and lock thresholds."""
    p, g, i_scale = ctx.precision, obs.compensator.gains, obs.i_scale
    tol = LOCK_TOLERANCE * i_scale
    f_c = ctx.origin("comp_bandwidth", f"{COMP_FRACTION!r} / Ts [Hz]")
    zeta = ctx.origin("comp_damping", "1")
    return "".join(
        [
            f"/* PI offset compensation (000 section III-D): {f_c}; {zeta} */\n",
            constant("COMP_K_P", g.K_p, p, "4 zeta L_Sigma w_c, L_Sigma = (L_d + L_q) / 2, w_c = 2 pi f_c"),
            constant("COMP_K_I", g.K_i, p, "2 L_Sigma w_c^2"),
            int_constant(
                "VF_COMP_PREDICTION",
                int(obs.comp_error == "prediction"),
                ctx.origin("comp_error", '"prediction": the current of lambda_g'),
            ),
            "/* health and lock */\n",
            constant(
                "VF_I_MAX2",
                (MAX_CURRENT * i_scale) ** 2,
                p,
                f"({MAX_CURRENT:g} psi_f / L_d)^2: a diverged estimate [A^2]",
            ),
            constant(
                "VF_I_ABSURD",
                ABSURD_CURRENT * i_scale,
                p,
                f"{ABSURD_CURRENT:g} psi_f / L_d: an absurd reading [A]",
            ),
            constant("VF_LOCK_TOL2", tol * tol, p, f"({LOCK_TOLERANCE:g} psi_f / L_d)^2 [A^2]"),
            int_constant("VF_LOCK_N", LOCK_SAMPLES, "residuals of the lock's mean square"),
        ]
    )


def generate(obs: VirtualFluxObserver, ctx: ExportContext) -> CLibrary:
    """The C library of ``obs`` (built by the registry from ``ctx``); :class:`ConfigError`
    for a QP backend or bounds."""
    _check(obs, ctx)
    name = ctx.name
    head = header(
        name,
        ctx.precision,
        _STATE.format(name=name),
        "one-phase virtual-flux observer, Newton step and PI compensation (000 eq. 15-23)",
    )
    source = (
        prelude(name, ctx.precision)
        + _model_constants(obs, ctx)
        + _newton_constants(obs, ctx)
        + _loop_constants(obs, ctx)
        + "\n"
        + fragment("common.c")
        + "\n"
        + fragment("virtual_flux.c").replace("@NAME@", name)
    )
    return CLibrary(name=name, header=head, source=source, precision=ctx.precision)

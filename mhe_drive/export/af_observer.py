r"""The ``af-observer`` exporter: :class:`~mhe_drive.estimators.af_observer.AFObserver` as C.

The C step (``c/af_observer.c``) is the Python one line for line: the tracking sample of
``_track_step``, the flying start of ``_acquire`` with the circle fit, the ``pi`` correction,
re-acquisition after a lost flux and the reset after a divergence. Its constants are those of
the observer object (``_par``, the PLL, the monitor, the fit), each with its origin.
"""

from __future__ import annotations

from mhe_drive.estimators.af_observer import ABSURD, AFObserver
from mhe_drive.export import pll_parts
from mhe_drive.export.cwriter import constant, fragment, header, int_constant, prelude
from mhe_drive.export.library import CLibrary, ExportContext

_STATE = """
{name}_real st[13];      /* lambda_s, i_prev, u_comp, comp_I, lambda_a, has_prev, i_ab */
{name}_real pll[3];      /* Q-PLL: next angle [rad], speed integrator, last speed [rad/s] */
{name}_real mon[4];      /* lock monitor: rho error, sin error, pi count, lost count */
{name}_fit fit;          /* flying start */
int acquiring;
"""


def _constants(obs: AFObserver, ctx: ExportContext) -> str:
    """The observer's own numbers (``AFObserver._par``) with their origins."""
    p, m, cfg = ctx.precision, obs.motor, obs.config
    comp = f"comp_bandwidth = {cfg.comp_bandwidth!r} Hz; " + ctx.origin("comp_bandwidth", "5 Hz")
    lines = [
        "/* motor (motor file) and sample period */\n",
        constant("AF_R", m.R, p, "R [ohm]"),
        constant("AF_L_D", m.L_d, p, "L_d [H]"),
        constant("AF_L_Q", m.L_q, p, "L_q [H]"),
        constant("AF_PSI_F", m.psi_f, p, "psi_f [Wb]"),
        constant("AF_TS", obs.Ts, p, "Ts [s], --Ts"),
        f"/* voltage compensation (001 eq. 24): {comp} */\n",
        constant("COMP_K_P", obs.K_p, p, "sqrt(2) w_c, w_c = 2 pi comp_bandwidth"),
        constant("COMP_K_I", obs.K_i, p, "w_c^2"),
        "/* inverter voltage error */\n",
        constant(
            "AF_DV", obs.inverter.dv, p, ctx.origin("inverter_dv", "the motor file's [inverter], else 0")
        ),
        constant(
            "AF_BAND", obs.inverter.i_band, p, ctx.origin("inverter_band", "0.1 psi_f / L_d with [inverter]")
        ),
        "/* limits and the pi correction */\n",
        constant("AF_I_LIMIT", obs.i_limit, p, f"{ABSURD:g} psi_f / min(L_d, L_q): an absurd reading [A]"),
        constant("AF_LAMBDA_LIMIT", ABSURD * m.psi_f, p, f"{ABSURD:g} psi_f: a diverged flux [Wb]"),
        constant("AF_OMEGA_LOW", obs.omega_low, p, "10 R / L_q: below it no pi correction [rad/s]"),
        int_constant("AF_ACQUISITION", int(cfg.acquisition), ctx.origin("acquisition", "true")),
    ]
    return "".join(lines)


def generate(obs: AFObserver, ctx: ExportContext) -> CLibrary:
    """The C library of ``obs`` (built by the registry from ``ctx``)."""
    name = ctx.name
    types = pll_parts.fit_type(name, obs.fit, ctx.precision)
    head = header(
        name, ctx.precision, _STATE.format(name=name), "active-flux observer with Q-PLL (001 eq. 24)", types
    )
    source = (
        prelude(name, ctx.precision)
        + _constants(obs, ctx)
        + pll_parts.constants(ctx, obs.pll, obs.monitor, obs.fit)
        + "\n"
        + pll_parts.shared_code()
        + "\n"
        + fragment("af_observer.c").replace("@NAME@", name)
    )
    return CLibrary(name=name, header=head, source=source, precision=ctx.precision)

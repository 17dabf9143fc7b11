r"""The ``direct`` exporter: :class:`~mhe_drive.estimators.direct.DirectEstimator` as C.

The C step (``c/direct.c``) takes the Python step's decisions in the Python step's order:
the residual at the interval's midpoint with the resistive and inverter compensation,
Newton's method (:func:`formulations.direct.solve_newton`, every Hessian option), the flying
start and re-acquisition by the coarse search over the angle
(:func:`formulations.direct.coarse_search`), the selective filter on the robustness factor,
the output filter (the closed-form FIR least squares of 002 eq. 10 with ``H^+`` written at
export, the dual PLL, or none), the lock monitor and the polarity check
(:class:`~mhe_drive.estimators.dual_pll.LockMonitor`), the flagged samples and the reset
after a diverged output. The bounded FIR (a QP per sample) is not exported.

Three evaluations are arranged for a controller, which changes rounding only: the coarse
search's three sums are trigonometric polynomials of the grid angle whose eleven
coefficients are summed over the samples once (``k + 36`` terms, two trigonometric calls;
numpy evaluates ``36 k`` residuals), the double angle comes from the angle's cosine and
sine, and in float the FIR window is rebased by whole turns beyond 4 pi (64 pi in Python
and in double).

One difference in kind: the Python estimator raises :class:`ConfigError` when its first
sample has fewer than two phase currents; the C step, which cannot raise, flags that sample
(``ok = 0``) as it flags a phase lost later.
"""

from __future__ import annotations

import math

import numpy as np

from mhe_drive.estimators import direct as py_direct
from mhe_drive.estimators import dual_pll
from mhe_drive.estimators.direct import DirectEstimator
from mhe_drive.estimators.dual_pll import FIROutput, PLLOutput
from mhe_drive.export.cwriter import array, constant, fragment, header, int_constant, prelude
from mhe_drive.export.library import CLibrary, ExportContext, unsupported

#: the coarse search's grid over [0, pi) (formulations.direct.coarse_search's default)
N_GRID = 36
_FILTERS = {"none": 0, "fir": 1, "dual-pll": 2}
_HESSIANS = {"exact": 0, "gauss-newton": 1, "hybrid": 2}

_STATE = """
{name}_real i_prev[2];          /* the previous sample's alpha-beta current [A] */
int has_i_prev;
{name}_real theta_raw, omega_raw; /* the last direct estimate after the selective filter */
{name}_real f_theta, f_omega;   /* the output filter's output [rad, rad/s] */
{filter}
{name}_real lock_cost, lock_innovation, lock_rho, lock_solved; /* LockMonitor's averages */
{name}_real block_a, block_b, theta_prev; /* polarity block: angle advance, speed integral */
long block_n;
int polarity_known, searching, acquired;
{name}_real window[{upper}_SEARCH_SAMPLES][6]; /* the coarse search's samples: i_ab, di_ab, v_bar */
int window_head, window_n; /* the newest sample's row, the samples held */
"""


def _check(est: DirectEstimator, ctx: ExportContext) -> None:
    """:func:`unsupported` for what the C step does not write: the bounded FIR's QP."""
    cfg = est.config
    if cfg.bounded_fir:
        name = "alpha_max" if math.isfinite(cfg.alpha_max) else "omega_max"
        raise unsupported(
            ctx, name, getattr(cfg, name), "the closed-form FIR (alpha_max = omega_max = inf) is exported"
        )


def _state(est: DirectEstimator, ctx: ExportContext) -> tuple[str, str]:
    """The header's declarations before the state (sizes) and the state's fields."""
    name, upper = ctx.name, ctx.name.upper()
    kind = est.config.output_filter
    types = f"#define {upper}_SEARCH_SAMPLES {py_direct.SEARCH_SAMPLES}\n"
    if kind == "fir":
        types += f"#define {upper}_FIR_LEN {est.config.fir_N + 1}\n"
        filt = (
            f"{name}_real fir_theta[{upper}_FIR_LEN]; /* the window, angles unwrapped [rad] */\n"
            f"{name}_real fir_omega[{upper}_FIR_LEN]; /* [rad/s] */\n"
            "int fir_head; /* the newest estimate's index */"
        )
    elif kind == "dual-pll":
        filt = f"{name}_real pll_theta_2, pll_omega_lp; /* the dual PLL's speed loop [rad, rad/s] */"
    else:
        filt = "/* no output filter */"
    return types, _STATE.format(name=name, upper=upper, filter=filt)


def _model(est: DirectEstimator, ctx: ExportContext) -> str:
    """The residual's parameters, the sample period and the compensation."""
    p, m, cfg, mod = ctx.precision, est.motor, est.config, est.model
    Ts = est.Ts
    return "".join([
        "/* motor (motor file), sample period and the residual of 002 eq. 6 */\n",
        constant("DIR_L_S", mod.L_S, p, "(L_d + L_q) / 2 [H]"),
        constant("DIR_L_D", mod.L_D, p, "(L_d - L_q) / 2 [H]"),
        constant("DIR_PSI_F", mod.psi_f, p, "psi_f [Wb]"),
        constant("DIR_R", m.R, p, "R [ohm]"),
        constant("DIR_TS", Ts, p, "Ts [s], --Ts"),
        constant("DIR_HALF_TS", 0.5 * Ts, p, "Ts / 2 [s]"),
        constant("DIR_TWO_OVER_TS", 2.0 / Ts, p, "2 / Ts [1/s]"),
        constant("THETA_BASE", math.pi, p, "Theta = pi: the angle normalization (002 section II-C)"),
        constant(
            "DIR_OMEGA_BASE", mod.Omega, p,
            f"Omega [rad/s]: {ctx.origin('omega_base', 'n_p 2 pi 25, the electrical speed of 1500 rpm')}",
        ),
        int_constant(
            "COMPENSATE_RESISTANCE", int(cfg.compensate_resistance),
            ctx.origin("compensate_resistance", "true"),
        ),
        constant(
            "INVERTER_DROP", cfg.inverter_drop, p,
            "[V] " + ctx.origin("inverter_drop", "0, or dead_time f_sw V_dc + V_on with [inverter]"),
        ),
        constant(
            "INVERTER_BAND", cfg.inverter_band, p,
            f"[A] {ctx.origin('inverter_band', '0 (the sign), or 0.03 psi_f / L_d with [inverter]')}",
        ),
        int_constant("SPEED_CHORD", int(cfg.speed_chord), ctx.origin("speed_chord", "true")),
        int_constant("GUESS_RAW", int(cfg.guess == "raw"), ctx.origin("guess", '"filtered"')),
        constant("DIR_I_LIMIT", est.i_limit, p, "100 psi_f / min(L_d, L_q): an absurd reading [A]"),
        constant("DIR_OMEGA_LIMIT", est.omega_limit, p, "100 omega_base: a diverged output [rad/s]"),
    ])  # fmt: skip


def _newton(est: DirectEstimator, ctx: ExportContext) -> str:
    """Newton's settings and the selective filter's threshold."""
    p, s, cfg = ctx.precision, est.newton, est.config
    return "".join([
        "/* Newton (NewtonSettings) and the selective filter (002 section III-A) */\n",
        int_constant("NEWTON_MAX_ITER", s.max_iter, ctx.origin("max_iter", "5 (002: M in 1..5)")),
        constant("NEWTON_EPS", s.eps, p, ctx.origin("eps", "1e-4 on |grad c|")),
        constant("NEWTON_STEP", s.step, p, ctx.origin("step", "1, the full Newton step")),
        int_constant(
            "NEWTON_HESSIAN", _HESSIANS[s.hessian],
            f"{s.hessian!r}: {ctx.origin('hessian', 'hybrid (exact, Gauss-Newton where not convex)')}",
        ),
        constant("THETA_DOMAIN", s.theta_domain, p, "[rad] " + ctx.origin("theta_domain", "pi / 4")),
        constant("OMEGA_DOMAIN", s.omega_domain, p, "[rad/s] " + ctx.origin("omega_domain", "inf, none")),
        constant("RHO_MIN", cfg.rho_min, p, "[V] " + ctx.origin("rho_min", "0, the selective filter off")),
    ])  # fmt: skip


def _supervision(est: DirectEstimator, ctx: ExportContext) -> str:
    """The lock monitor's and the acquisition's constants (dual_pll and direct module constants)."""
    p, cfg, lock = ctx.precision, est.config, est.lock
    tiny = 1e-300 if p == "double" else float(np.finfo(np.float32).tiny)
    sigma = ctx.origin("sigma_v", "2 L_S (0.005 psi_f / L_q) / Ts")
    grid = np.arange(N_GRID) * (math.pi / N_GRID)  # as coarse_search
    return "".join([
        "/* lock status (LockMonitor) and acquisition (docs/defaults.md, direct) */\n",
        int_constant("ACQUISITION", int(cfg.acquisition), ctx.origin("acquisition", "true")),
        constant("LOCK_SIGMA_V", lock.sigma_v, p, f"sigma_v [V]: {sigma}"),
        constant("LOCK_G", lock.g, p, f"1 / LOCK_SAMPLES, an EWMA over {dual_pll.LOCK_SAMPLES} samples"),
        constant("LOCK_COST", dual_pll.LOCK_COST, p, "c / (2 sigma_v^2) below which locked"),
        constant("LOST_COST", dual_pll.LOST_COST, p, "c / (2 sigma_v^2) from which lost"),
        constant("LOCK_INNOVATION", dual_pll.LOCK_INNOVATION, p, "mean innovation below which locked [rad]"),
        constant("LOST_INNOVATION", dual_pll.LOST_INNOVATION, p, "mean innovation from which lost [rad]"),
        constant("LOCK_RHO", dual_pll.LOCK_RHO, p, "least rho / sigma_v when locked"),
        constant("POLARITY_BLOCK", dual_pll.POLARITY_BLOCK, p, "longest polarity block [s]"),
        int_constant("ACQUIRE_SAMPLES", py_direct.ACQUIRE_SAMPLES, "consistent samples that end a search"),
        f"#define SEARCH_SAMPLES {ctx.name.upper()}_SEARCH_SAMPLES /* samples the coarse search fits */\n",
        int_constant("N_GRID", N_GRID, "angles of the coarse search's grid over [0, pi): 5 degrees"),
        constant("GRID_STEP", math.pi / N_GRID, p, "pi / N_GRID [rad]"),
        array("GRID_COS", np.cos(grid), p, "cos g of the grid g = j pi / N_GRID"),
        array("GRID_SIN", np.sin(grid), p, "sin g"),
        array("GRID_COS2", np.cos(2.0 * grid), p, "cos 2g"),
        array("GRID_SIN2", np.sin(2.0 * grid), p, "sin 2g"),
        constant("SEARCH_BB_MIN", tiny, p, "least sum b'b of the concentrated cost (coarse_search: 1e-300)"),
    ])  # fmt: skip


def _filter(est: DirectEstimator, ctx: ExportContext) -> str:
    """The output filter's kind and numbers: ``H^+`` of the FIR, or the dual PLL's gains."""
    p, cfg, filt = ctx.precision, est.config, est.filter
    kind = cfg.output_filter
    lines = [
        "/* output filter (002 Fig. 3, section III-B/C) */\n",
        int_constant("OUTPUT_FILTER", _FILTERS[kind], f"{kind!r}: {ctx.origin('output_filter', 'fir')}"),
    ]
    if isinstance(filt, FIROutput):
        lines += [
            f"#define FIR_LEN {ctx.name.upper()}_FIR_LEN /* N + 1: {ctx.origin('fir_N', '10 (002)')} */\n",
            array(
                "FIR_PINV", filt.fir.H_pinv[1:3], p,
                "rows b (speed) and c (angle) of H^+ = pinv(H), H of 002 eq. 10-11 (formulations.fir); "
                "columns: the N + 1 speeds, N angle increments, N + 1 angles",
            ),
            constant(
                "FIR_REBASE", (64.0 if p == "double" else 4.0) * math.pi, p,
                "|newest stored angle| [rad] beyond which the window moves by whole turns: "
                + ("64 pi, as FIROutput" if p == "double" else "4 pi in float: 64 pi would cost 4 bits"),
            ),
        ]  # fmt: skip
    elif isinstance(filt, PLLOutput):
        pll = filt.pll
        band = f"pll_bandwidth = {pll.params.f_bw!r} Hz; {ctx.origin('pll_bandwidth', '1 / (20 Ts)')}"
        lines += [
            f"/* dual PLL (002 eq. 12-13): {band}; g = 1 - exp(-k Ts) */\n",
            constant("PLL_G1", pll._g1, p, "k1 = 2 pi pll_bandwidth"),
            constant("PLL_G2", pll._g2, p, "k2 = pll_k2_ratio k1, " + ctx.origin("pll_k2_ratio", "1e-2")),
            constant("PLL_G3", pll._g3, p, "k3 = pll_k3_ratio k1, " + ctx.origin("pll_k3_ratio", "1")),
        ]
    return "".join(lines)


def generate(est: DirectEstimator, ctx: ExportContext) -> CLibrary:
    """The C library of ``est`` (built by the registry from ``ctx``); :class:`ConfigError` for
    the bounded FIR."""
    _check(est, ctx)
    name = ctx.name
    types, fields = _state(est, ctx)
    head = header(
        name, ctx.precision, fields,
        "direct position/speed estimation by Newton with selective and output filters (paper 002)", types,
    )  # fmt: skip
    source = (
        prelude(name, ctx.precision)
        + _model(est, ctx)
        + _newton(est, ctx)
        + _supervision(est, ctx)
        + _filter(est, ctx)
        + "\n"
        + fragment("common.c")
        + "\n"
        + fragment("direct.c").replace("@NAME@", name)
    )
    return CLibrary(name=name, header=head, source=source, precision=ctx.precision)

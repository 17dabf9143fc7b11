"""Options of the ``mhe`` estimator (:class:`MHEConfig`) and the window's weights and bounds
from them and the nameplate (:func:`weights_and_bounds`); the rules are in
:mod:`mhe_drive.estimators.mhe` and docs/defaults.md."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from formulations.active_flux import KAPPA, ZETA
from formulations.mhe import ARRIVAL_MODELS, PRIORS
from formulations.mhe_parameters import MHEBounds, MHEWeights
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import check_choice, solver_settings
from mhe_drive.estimators.pll import ERRORS as PLL_ERRORS
from solvers import SolverSettings, available_solvers, solver_traits

MODEL_SPEEDS = ("integrator", "pll")
#: a current reading beyond this multiple of the short-circuit current, a voltage beyond this
#: multiple of ``psi_f / Ts`` or a state beyond this multiple of its bound is absurd
ABSURD = 100.0
WINDOW_SPEEDS = ("sample", "latest")
#: Iteration cap of the default settings on a first-order (ADMM-type) backend and on the others.
MAX_ITER_FIRST_ORDER, MAX_ITER = 4000, 100


@dataclass(frozen=True)
class MHEConfig:
    """Options of the ``mhe`` estimator (the keyword options of :func:`make_estimator`).

    Attributes
    ----------
    N : int
        Horizon (001 eq. 17), ``>= 1``.
    solver : str
        Backend name (:func:`solvers.available_solvers`).
    prior : str
        Arrival-cost prior mean: ``"window"`` (previous window) or ``"kalman"``.
    constrained : bool
        Whether the boxes X, W (and V if ``v_max``) are imposed; ``False`` solves the
        unconstrained window.
    pll_bandwidth : float or None
        Q-PLL bandwidth ``f_b`` [Hz]; ``None``: ``min(100 Hz, 1 / (40 Ts))``
        (:func:`~mhe_drive.estimators.pll.default_bandwidth`; 001 uses 20 Hz).
    pll_error : str
        Q-PLL error: ``"double"`` (001 eq. 8) or ``"single"`` (:mod:`mhe_drive.estimators.pll`).
    sigma_i, sigma_v, sigma_omega : float or None
        Current-sensor noise [A], voltage error [V], speed uncertainty [rad/s]; ``None``
        for the nameplate defaults (module docstring).
    sigma0_i, sigma0_psi : float or None
        Initial uncertainty of the current and flux states [A]; defaults ``0.1 I_c``, ``0.5 I_c``.
    i_max, psi_max : float or None
        State bounds [A] (``inf`` for none); defaults in the module docstring.
    psi_min : float or None
        Lower bound of the flux-state magnitude [A] (tangent half-plane at the previous
        window's flux direction, :mod:`formulations.mhe`); ``None`` or 0: none (the default).
    n_polygon : int
        The flux bound is a ``2 n_polygon``-gon (0: the box only).
    w_sigmas : float
        ``|w_j| <= w_sigmas sigma_w,j`` (``inf`` for no bound).
    v_max : float
        Residual bound ``|v_j| <= v_max`` [A] (``inf``: none).
    kappa, zeta : float
        Luenberger pole placement (:mod:`formulations.active_flux`).
    terms : int
        Terms of the discretization series (001 eq. 14 uses 3).
    arrival_scale : float
        Arrival cost covariance ``arrival_scale Pi`` (``>= 1``; 1: the Kalman covariance of
        001 eq. 20, :class:`formulations.mhe.MHEWindow`).
    arrival_model : str
        Model of the Kalman filter that gives the arrival cost and the ``"kalman"`` prior:
        ``"window"`` (the window's model with the Luenberger term: the exact arrival cost) or
        ``"plant"`` (001 eq. 20 as printed, ``A_d`` alone; :mod:`formulations.mhe`).
    window_speed : str
        Speed of the window's stage transitions: ``"sample"`` (each stage at the speed
        estimate it was formed at) or ``"latest"`` (every stage re-formed at the newest speed
        estimate each sample; module docstring).
    model_speed : str
        Speed the model and the Luenberger gain are formed at: ``"integrator"`` (the Q-PLL's
        ``omega_I``) or ``"pll"`` (its output; module docstring).
    inverter_dv : float
        Per-phase inverter voltage error ``(T_i / T_sw) V_dc + V_on`` [V] added to the
        commanded voltage (0: none).
    inverter_band : float
        Current band [A] within which that error falls linearly to zero.
    activity : bool
        Record the constraint activity of every solve in ``Estimate.info["activity"]``.
    acquisition : bool
        Flying start from ``reset(0, 0)`` and ``pi``-lock correction (module docstring);
        ``False``: paper 001's estimator as printed, started wherever ``reset`` puts it.
    solver_settings : mapping or None
        Settings of the backend, keys the fields of :class:`solvers.SolverSettings`; a key
        not given takes the default of :meth:`default_solver_settings` (``options`` as a
        whole).
    """

    N: int = 5
    solver: str = "kkt-riccati"
    prior: str = "window"
    constrained: bool = True
    pll_bandwidth: float | None = None
    pll_error: str = "double"
    sigma_i: float | None = None
    sigma_v: float | None = None
    sigma_omega: float | None = None
    sigma0_i: float | None = None
    sigma0_psi: float | None = None
    i_max: float | None = None
    psi_max: float | None = None
    psi_min: float | None = None
    n_polygon: int = 4
    w_sigmas: float = 5.0
    v_max: float = math.inf
    kappa: float = KAPPA
    zeta: float = ZETA
    terms: int = 3
    model_speed: str = "integrator"
    arrival_scale: float = 1.0
    arrival_model: str = "window"
    window_speed: str = "sample"
    inverter_dv: float = 0.0
    inverter_band: float = 0.1
    activity: bool = False
    acquisition: bool = True
    solver_settings: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        _check_numbers(self)
        for name, allowed in (
            ("pll_error", PLL_ERRORS),
            ("model_speed", MODEL_SPEEDS),
            ("arrival_model", ARRIVAL_MODELS),
            ("window_speed", WINDOW_SPEEDS),
            ("prior", PRIORS),
        ):
            check_choice("mhe option ", name, getattr(self, name), allowed)
        if not all(isinstance(v, bool) for v in (self.constrained, self.activity, self.acquisition)):
            raise ConfigError("mhe options constrained, activity and acquisition must be true or false")
        check_choice("mhe option ", "solver", self.solver, available_solvers())
        self.qp_settings()

    def default_solver_settings(self) -> dict[str, Any]:
        """The settings of ``solver`` that ``solver_settings`` overrides: ``eps_abs = eps_rel =
        1e-7``, ``max_iter`` 4000 on a first-order backend (:func:`solvers.solver_traits`) and
        100 on the others, warm start, and ``options = {"method": "active-set"}`` on
        ``kkt-riccati`` (its active-set method on the Riccati factorization), none elsewhere."""
        first_order = solver_traits(self.solver).first_order
        return {
            "eps_abs": 1e-7,
            "eps_rel": 1e-7,
            "max_iter": MAX_ITER_FIRST_ORDER if first_order else MAX_ITER,
            "warm_start": True,
            "options": {"method": "active-set"} if self.solver == "kkt-riccati" else {},
        }

    def qp_settings(self) -> SolverSettings:
        """:meth:`default_solver_settings` overridden by ``solver_settings``."""
        return solver_settings("mhe option ", self.solver_settings, self.default_solver_settings())


def _check_numbers(cfg: MHEConfig) -> None:
    """The numeric options of ``cfg``; :class:`ConfigError` naming the first bad one."""

    def number(name: str, low: int = 0, strict: bool = True, inf: bool = False, none: bool = False) -> None:
        v = getattr(cfg, name)
        if v is None and none:
            return
        ok = isinstance(v, int | float) and not isinstance(v, bool) and (v > low if strict else v >= low)
        if not (ok and (math.isfinite(v) or (inf and v == math.inf))):
            unit = {"psi_min": " [A]", "inverter_dv": " [V]"}.get(name, "")
            relation = ">" if strict else ">="
            raise ConfigError(f"mhe option {name} = {v!r}: expected a number {relation} {low}{unit}")

    for name, low in (("N", 1), ("n_polygon", 0), ("terms", 1)):
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise ConfigError(f"mhe option {name} = {v!r}: expected an int >= {low}")
    for name in ("kappa", "zeta"):
        number(name)
    for name in ("pll_bandwidth", "sigma_i", "sigma_v", "sigma_omega", "sigma0_i", "sigma0_psi"):
        number(name, none=True)
    number("psi_min", strict=False, none=True)
    for name in ("i_max", "psi_max"):
        number(name, inf=True, none=True)
    for name in ("w_sigmas", "v_max"):
        number(name, inf=True)
    number("inverter_band")
    number("inverter_dv", strict=False)
    number("arrival_scale", low=1, strict=False)


def weights_and_bounds(motor: MotorParameters, Ts: float, cfg: MHEConfig) -> tuple[MHEWeights, MHEBounds]:
    """The window's weights and bounds: the options of ``cfg``, or the nameplate defaults of the
    module docstring where they are ``None``."""
    I_c = motor.psi_f / motor.L_q
    if motor.R == 0 and (cfg.sigma_v is None or cfg.sigma_omega is None):
        raise ConfigError("mhe options sigma_v and sigma_omega must be given for a motor with R = 0")
    sigma_i = cfg.sigma_i if cfg.sigma_i is not None else 0.005 * I_c
    sigma_v = cfg.sigma_v if cfg.sigma_v is not None else motor.R * I_c
    sigma_omega = cfg.sigma_omega if cfg.sigma_omega is not None else 10.0 * motor.R / motor.L_q
    sigma_w_i = Ts * sigma_v / motor.L_q
    sigma_w_psi = Ts * sigma_omega * I_c
    weights = MHEWeights.from_noise(
        sigma_i=sigma_i,
        sigma_w_i=sigma_w_i,
        sigma_w_psi=sigma_w_psi,
        sigma0_i=cfg.sigma0_i if cfg.sigma0_i is not None else 0.1 * I_c,
        sigma0_psi=cfg.sigma0_psi if cfg.sigma0_psi is not None else 0.5 * I_c,
    )
    i_max = cfg.i_max if cfg.i_max is not None else 1.5 * motor.psi_f / motor.L_d
    lam_max = motor.psi_f + abs(motor.L_d - motor.L_q) * (1.5 * motor.psi_f / motor.L_d)
    psi_max = cfg.psi_max if cfg.psi_max is not None else 1.5 * lam_max / motor.L_q
    psi_min = cfg.psi_min if cfg.psi_min is not None else 0.0
    if not psi_min < psi_max:
        raise ConfigError(f"mhe options psi_min = {psi_min!r} must be < psi_max = {psi_max!r} [A]")
    if not cfg.constrained:
        return weights, MHEBounds()
    x_max = np.array([i_max, i_max, psi_max, psi_max])
    w_max = cfg.w_sigmas * np.array([sigma_w_i, sigma_w_i, sigma_w_psi, sigma_w_psi])
    bounds = MHEBounds(
        x_lb=-x_max,
        x_ub=x_max,
        w_lb=-w_max,
        w_ub=w_max,
        v_lb=np.full(2, -cfg.v_max),
        v_ub=np.full(2, cfg.v_max),
        psi_max=psi_max,
        n_polygon=cfg.n_polygon,
        psi_min=psi_min,
    )
    return weights, bounds

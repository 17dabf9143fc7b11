r"""Constrained active-flux MHE with Luenberger feedback and Q-PLL (paper 001), estimator ``mhe``.

Per sample ``T`` (see :mod:`mhe_drive.estimators.base` for the timing, docs/estimators.md
for the problem):

1. ``y_T = i_ab`` from the phase currents (Clarke; a missing third phase is completed by
   ``i_a + i_b + i_c = 0``; fewer than two sensed phases, or NaN readings, make the sample
   a missing measurement: no output cost, no Luenberger term);
2. the window (:class:`formulations.mhe.MHEWindow`) takes the transition ``T-1 -> T``
   formed at the previous sample and ``y_T``; its Kalman filter runs alongside (001 eq. 20);
3. the window QP (001 eq. 15-19) is updated in a persistent solver of the chosen backend
   and solved, warm-started; on a backend with the stage-wise fast path (``kkt-riccati``)
   the stage arrays go straight into the solver's buffers (``update_stages`` /
   ``solve_fast``), on every other backend through ``update_problem``. Until ``N + 1``
   samples exist the estimate is the Kalman filter's. A failed solve keeps the model
   prediction ``F_{T-1} x_{T-1} + c_{T-1}`` and flags the sample (``Estimate.ok = False``);
4. the Q-PLL (001 eq. 8-9) turns the active-flux states ``x_3, x_4`` into angle and speed;
5. the transition ``T -> T+1`` is formed at the model speed (001 eq. 7, 14 and the
   speed-scheduled Luenberger gain) with ``u_T = v_ab + dv_ab(i_hat_T)``: the commanded
   voltage plus, when ``inverter_dv`` is given, the inverter's average voltage error
   (dead time and on-state drop, :func:`mhe_drive.signals.inverter_error_ab`) at the
   estimated currents. Within its current band that error is ``-(dv / i_band) i`` per
   phase, an extra series resistance.

Model speed (``model_speed``): the Q-PLL's integrator ``omega_I`` (``"integrator"``, the
default), its frequency state, free of the proportional path ``K_p e`` (it lags the speed
by ``K_p a / K_i`` under an acceleration ``a``, against which ``sigma_omega`` sizes the flux
states' process noise), or the PLL's output ``omega_I + K_p e`` (``"pll"``).

Stage speeds (``window_speed``): each stage keeps the transition formed at its own sample
(``"sample"``, the default: the window is the model as it was run), or every stage is
re-formed each sample at the newest model speed, with the stored inputs and measurements
(``"latest"``, :func:`formulations.mhe.restage_at_speed`). At constant speed the two are
the same window. The Kalman filter of the arrival cost runs forward with each sample's own
transition in both cases (it summarizes samples that have left the window).

Arrival-cost model (``arrival_model``): the window's own, with the Luenberger term
(``"window"``, the exact arrival cost of the unconstrained problem), or the plant's ``A_d``
as 001 eq. 20 prints it (``"plant"``); see :mod:`formulations.mhe`.

Defaults from the nameplate (:class:`~mhe_drive.drive.parameters.MotorParameters` alone),
with the characteristic current ``I_c = psi_f / L_q`` (the size of the flux states):
sensor noise ``sigma_i = 0.5 % I_c``; voltage error ``sigma_v = R I_c`` [V] (the current
states' process noise is ``Ts sigma_v / L_q`` per sample); speed uncertainty
``sigma_omega = 10 R / L_q`` [rad/s] (the flux states' process noise is
``Ts sigma_omega I_c``); bounds ``|i_a|, |i_b| <= 1.5 psi_f / L_d`` (1.5 times the
short-circuit current), flux states within ``psi_max`` (an octagon) with
``psi_max L_q = 1.5 (psi_f + |L_d - L_q| 1.5 psi_f / L_d)``, and ``|w_j| <= 5 sigma_w,j``;
no residual bound unless ``v_max`` is given, no flux-magnitude lower bound unless
``psi_min`` is given. Solver settings: ``eps_abs = eps_rel = 1e-7``, at most 4000
iterations on a first-order backend (:func:`solvers.solver_traits`) and 100 on the others,
warm start, and on ``kkt-riccati`` its active-set method. Why these choices:
docs/notes/mhe.md.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from formulations.active_flux import KAPPA, ZETA, luenberger_transition
from formulations.mhe import ARRIVAL_MODELS, PRIORS, MHEWindow, restage_at_speed
from formulations.mhe_activity import ConstraintActivity
from formulations.mhe_parameters import NX, MHEBounds, MHEWeights
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import (
    check_choice,
    check_motor_and_Ts,
    clarke_currents,
    config_from_options,
    make_qp_solver,
    solver_settings,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.pll import ERRORS as PLL_ERRORS
from mhe_drive.estimators.pll import QuadraturePLL, pll_step
from mhe_drive.signals import inverter_error_ab
from solvers import SolverSettings, available_solvers, solver_traits
from solvers.solution import SolveStatus

MODEL_SPEEDS = ("integrator", "pll")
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
    pll_bandwidth : float
        Q-PLL bandwidth ``f_b`` [Hz] (001 uses 20 Hz).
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
    solver_settings : mapping or None
        Settings of the backend, keys the fields of :class:`solvers.SolverSettings`; a key
        not given takes the default of :meth:`default_solver_settings` (``options`` as a
        whole).
    """

    N: int = 5
    solver: str = "kkt-riccati"
    prior: str = "window"
    constrained: bool = True
    pll_bandwidth: float = 20.0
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
        if not isinstance(self.constrained, bool) or not isinstance(self.activity, bool):
            raise ConfigError("mhe options constrained and activity must be bool")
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
    for name in ("pll_bandwidth", "kappa", "zeta"):
        number(name)
    for name in ("sigma_i", "sigma_v", "sigma_omega", "sigma0_i", "sigma0_psi"):
        number(name, none=True)
    number("psi_min", strict=False, none=True)
    for name in ("i_max", "psi_max"):
        number(name, inf=True, none=True)
    for name in ("w_sigmas", "v_max"):
        number(name, inf=True)
    number("inverter_band")
    number("inverter_dv", strict=False)
    number("arrival_scale", low=1, strict=False)


@numba.njit(cache=True)
def _finish_step(
    x_T, pll_state, K_p, K_i, Ts, single, v_ab, dv, i_band,
    R, L_q, terms, kappa, zeta, omega_c, y, valid, F, c, u, integrator_speed, plant, A_d, b,
):  # fmt: skip
    """Steps 4-5 of the module docstring in one compiled call: the Q-PLL on ``x_T[2:]``, the
    input ``u = v_ab + dv_ab(x_T[:2])`` and the next transition ``F, c`` (in place) at the
    PLL's speed output or, with ``integrator_speed``, its integrator; with ``plant`` also the
    plant's transition ``A_d, b = B_d u`` (no Luenberger term) at the same speed. Returns
    ``(theta_T, omega_T, omega_model)``."""
    theta, omega = pll_step(pll_state, x_T[2], x_T[3], K_p, K_i, Ts, single)
    if dv > 0.0:
        u[0], u[1] = inverter_error_ab(x_T[0], x_T[1], dv, i_band)
    else:
        u[0] = 0.0
        u[1] = 0.0
    u[0] += v_ab[0]
    u[1] += v_ab[1]
    omega_model = pll_state[1] if integrator_speed else omega
    luenberger_transition(omega_model, R, L_q, Ts, terms, kappa, zeta, omega_c, u, y, valid, F, c)
    if plant:
        luenberger_transition(omega_model, R, L_q, Ts, terms, kappa, zeta, omega_c, u, y, False, A_d, b)
    return theta, omega, omega_model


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


class MHEEstimator:
    """The ``mhe`` estimator (see the module docstring). Build it with :func:`make_estimator`.

    Parameters
    ----------
    motor
        The estimator's own motor parameters (only ``R`` and ``L_q`` enter the model;
        ``psi_f`` and ``L_d`` set the default weights and bounds).
    Ts
        Sample period [s].
    config
        :class:`MHEConfig`.
    """

    provides = frozenset({"theta", "omega", "i_ab"})

    def __init__(self, motor: MotorParameters, Ts: float, config: MHEConfig) -> None:
        self.Ts = check_motor_and_Ts("mhe", motor, Ts)
        self.motor = motor
        self.config = cfg = config
        self.weights, self.bounds = weights_and_bounds(motor, self.Ts, cfg)
        self.window = MHEWindow(
            cfg.N,
            self.weights,
            self.bounds,
            prior=cfg.prior,  # type: ignore[arg-type]
            arrival_scale=float(cfg.arrival_scale),
            arrival_model=cfg.arrival_model,  # type: ignore[arg-type]
        )
        self.pll = QuadraturePLL(self.Ts, cfg.pll_bandwidth, cfg.pll_error)
        self.solver = make_qp_solver("mhe option ", cfg.solver, cfg.qp_settings())
        self._fast = self.solver.fast_path
        self._omega_c = cfg.kappa * motor.R / motor.L_q
        self._u = np.zeros(2)
        # The window's stage arrays that change every sample (rewritten in place, so the
        # references hold for the estimator's life).
        win = self.window
        self._changed: dict[str, np.ndarray] = {"A": win.A, "c": win.c, "Q": win.Q, "q": win.q}
        if win.n_psi:  # the half-plane directions move every sample (their d_ub is inf)
            self._changed.update(C=win.C, d_lb=win.d_lb)
        elif win.n_v:  # the residual bounds follow y; the polygon's are constant
            self._changed.update(d_lb=win.d_lb, d_ub=win.d_ub)
        self.reset()

    # -- protocol ------------------------------------------------------------------------

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start from angle ``theta0`` [rad] and speed ``omega0`` [rad/s], zero current."""
        I_c = self.motor.psi_f / self.motor.L_q
        x0 = np.array([0.0, 0.0, I_c * math.cos(theta0), I_c * math.sin(theta0)])
        self.window.reset(x0)
        self.pll.reset(theta0, omega0)
        self._F = np.eye(NX)
        self._c = np.zeros(NX)
        self._A_plant = np.eye(NX)
        self._b_plant = np.zeros(NX)
        # inputs u_{T-N..T-1} of the window's transitions and the speed of the newest one
        self._u_win = np.zeros((self.config.N, 2))
        self._omega_model = omega0
        self._x = x0.copy()
        self._set_up = False
        self.k = 0

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` (see the module docstring) and return the estimate at ``t_k``."""
        cfg = self.config
        y, valid = clarke_currents(meas.i_abc)
        win = self.window
        if cfg.arrival_model == "plant":
            win.advance(self._F, self._c, y, valid, self._A_plant, self._b_plant)
        else:
            win.advance(self._F, self._c, y, valid)
        if cfg.window_speed == "latest" and win.full:
            m = self.motor
            restage_at_speed(
                self._omega_model, m.R, m.L_q, self.Ts, cfg.terms, cfg.kappa, cfg.zeta, self._omega_c,
                self._u_win, win.y_win, win.valid_win, win.A, win.c,
            )  # fmt: skip
        ok = True
        solve_time = 0.0
        iterations = 0
        info: dict[str, Any] = {"full": win.full}
        if win.full:
            x_win, status, iterations, solve_time, activity = self._solve()
            ok = status.ok
            info["status"] = status.value
            if ok:
                x_T = x_win[-1]
                win.record_solution(x_win)
                if activity is not None:
                    info["activity"] = activity
            else:
                x_T = self._F @ self._x + self._c  # F, c still hold the step T-1 -> T
                win.record_solution(None)
        else:
            x_T = win.x_filt.copy()
        self._x = x_T
        m, pll = self.motor, self.pll
        theta, omega, self._omega_model = _finish_step(
            x_T, pll.state, pll.K_p, pll.K_i, self.Ts, pll.error == "single",
            np.asarray(meas.v_ab, dtype=float), float(cfg.inverter_dv), float(cfg.inverter_band),
            m.R, m.L_q, cfg.terms, cfg.kappa, cfg.zeta, self._omega_c, y, valid, self._F, self._c, self._u,
            cfg.model_speed == "integrator", cfg.arrival_model == "plant", self._A_plant, self._b_plant,
        )  # fmt: skip
        if cfg.window_speed == "latest":
            self._u_win[:-1] = self._u_win[1:]
            self._u_win[-1] = self._u
        self.k += 1
        return Estimate(
            theta=theta,
            omega=omega,
            i_ab=x_T[:2].copy(),
            ok=ok,
            solve_time=solve_time,
            iterations=iterations,
            info=info,
        )

    # -- internals -----------------------------------------------------------------------

    def _solve(self) -> tuple[np.ndarray, SolveStatus, int, float, ConstraintActivity | None]:
        win, solver = self.window, self.solver
        win.set_flux_halfplanes(self._F, self._c, self._x)  # F, c: the step T-1 -> T
        if not self._set_up:
            solver.setup(win.staged())
            self._set_up = True
        elif self._fast:
            solver.update_stages(**self._changed)  # type: ignore[attr-defined]
        else:
            solver.update_problem(win.staged())
        activity = None
        if self._fast:
            t0 = time.perf_counter()
            res = solver.solve_fast()  # type: ignore[attr-defined]
            solve_time = time.perf_counter() - t0
            if res.status.ok and self.config.activity:
                activity = ConstraintActivity.from_stages(win, res.x, res.w, res.y_x, res.y_w, res.y_d)
            return res.x, res.status, res.iterations, solve_time, activity
        sol = solver.solve()
        if not sol.status.ok:
            return np.empty((0, NX)), sol.status, sol.iterations, sol.solve_time, None
        x, _ = win.template.split(sol.x)
        if self.config.activity:
            activity = ConstraintActivity.of(win, sol)
        return x, sol.status, sol.iterations, sol.solve_time, activity


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> MHEEstimator:
    """The ``mhe`` estimator for ``motor`` sampled every ``Ts`` seconds.

    Options are the fields of :class:`MHEConfig`; an unknown one raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    return MHEEstimator(motor, Ts, config_from_options("mhe", MHEConfig, options))

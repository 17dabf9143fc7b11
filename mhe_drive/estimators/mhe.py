r"""Constrained active-flux MHE with Luenberger feedback and Q-PLL (paper 001), estimator ``mhe``.

Per sample ``T`` (see :mod:`mhe_drive.estimators.base` for the timing, docs/estimators.md
for the problem):

1. ``y_T = i_ab`` from the phase currents (Clarke; a missing third phase is completed by
   ``i_a + i_b + i_c = 0``; fewer than two sensed phases, or NaN readings, make the sample
   a missing measurement: no output cost, no Luenberger term);
2. the window (:class:`formulations.mhe.MHEWindow`) takes the transition ``T-1 -> T``
   formed at the previous sample and ``y_T``; its Kalman filter runs alongside (001 eq. 20);
3. the window QP (001 eq. 15-19) is updated in a persistent solver of the chosen backend
   and solved, warm-started: the stage arrays that changed go to the solver through
   ``update_stages`` (scattered into the backend's data, :mod:`solvers.staged_layout`),
   then ``solve_fast`` on a backend with the stage-wise fast path (``kkt-riccati``), else
   ``solve``; ``Estimate.solve_time`` is the backend's own time (its update and its
   solve). Until ``N + 1``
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
from dataclasses import replace
from typing import Any

import numba
import numpy as np

from formulations.active_flux import luenberger_transition
from formulations.mhe import MHEWindow, restage_at_speed
from formulations.mhe_activity import ConstraintActivity
from formulations.mhe_parameters import NX
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.estimators import mhe_compiled
from mhe_drive.estimators._common import (
    check_motor_and_Ts,
    check_phase_count,
    config_from_options,
    currents_absurd,
    make_qp_solver,
    short_circuit_current,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.compiled import CompiledStep
from mhe_drive.estimators.mhe_config import (
    ABSURD,
    MAX_ITER,
    MAX_ITER_FIRST_ORDER,
    MODEL_SPEEDS,
    WINDOW_SPEEDS,
    MHEConfig,
    weights_and_bounds,
)
from mhe_drive.estimators.pll import (
    CURRENTS_ABSURD,
    CURRENTS_OK,
    FLIP,
    LOCKED,
    LOST,
    FluxCircleFit,
    LockMonitor,
    QuadraturePLL,
    default_bandwidth,
    lock_step,
    pll_step,
    sensed_currents,
)
from mhe_drive.signals import inverter_error_ab, wrap_to_pi
from solvers.solution import SolveStatus

__all__ = [
    "ABSURD",
    "MAX_ITER",
    "MAX_ITER_FIRST_ORDER",
    "MODEL_SPEEDS",
    "WINDOW_SPEEDS",
    "MHEConfig",
    "MHEEstimator",
    "make_estimator",
    "weights_and_bounds",
]


#: status bits of :func:`_finish_step` beyond :data:`~mhe_drive.estimators.pll.LOCKED`,
#: ``FLIP``, ``LOST``: a non-finite output or a current state beyond its limit
DIVERGED = 8

#: positions in the estimator's scalar state (``MHEEstimator._s``): samples since the reset,
#: the flying start running, the solver set up for this start, the model speed of the newest
#: transition [rad/s], the flying start's last angle [rad]
S_K, S_ACQUIRING, S_SET_UP, S_OMEGA_MODEL, S_THETA_ACQ = range(5)
N_SCALARS = 5


@numba.njit(cache=True)
def _finish_step(
    x_T, pll_state, K_p, K_i, Ts, single, v_ab, dv, i_band,
    R, L_q, terms, kappa, zeta, omega_c, y, valid, F, c, u, integrator_speed, plant, A_d, b,
    mon, mon_par, lam_nom, omega_low, correct, x_limit,
):  # fmt: skip
    """Steps 4-5 of the module docstring in one compiled call: the Q-PLL on ``x_T[2:]``, the
    input ``u = v_ab + dv_ab(x_T[:2])`` and the next transition ``F, c`` (in place) at the
    PLL's speed output or, with ``integrator_speed``, its integrator; with ``plant`` also the
    plant's transition ``A_d, b = B_d u`` (no Luenberger term) at the same speed. Then the
    lock status of the flux states (:func:`~mhe_drive.estimators.pll.lock_step` against
    ``x_nom = (psi_f + (L_d - L_q) i_d) / L_q``, ``lam_nom = (psi_f, L_d - L_q)``; with
    ``correct`` the ``pi`` turn) and the divergence test (a non-finite angle or speed, or a
    current state beyond ``x_limit``). Returns ``(theta_T, omega_T, omega_model, bits)``."""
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
    i_d = x_T[0] * math.cos(theta) + x_T[1] * math.sin(theta)
    x_nom = (lam_nom[0] + lam_nom[1] * i_d) / L_q
    bits = lock_step(mon, mon_par, pll_state, x_T[2], x_T[3], theta, x_nom, omega_low, correct)
    finite = math.isfinite(theta) and math.isfinite(omega)
    if not (finite and abs(x_T[0]) <= x_limit and abs(x_T[1]) <= x_limit):
        bits |= DIVERGED
    return theta, omega, omega_model, bits


@numba.njit(cache=True)
def predict(F: np.ndarray, c: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The model prediction ``F x + c`` (a new vector), as loops: a failed solve's estimate."""
    out = c.copy()
    for i in range(F.shape[0]):
        for j in range(F.shape[1]):
            out[i] += F[i, j] * x[j]
    return out


#: code of :func:`_readings` beyond those of :func:`~mhe_drive.estimators.pll.sensed_currents`
VOLTAGE_ABSURD = 3


@numba.njit(cache=True)
def _readings(i_abc, v_ab, v_ab_prev, i_limit, v_limit, y):  # fmt: skip
    """Step 1 of the module docstring and the input test in one compiled call:
    :func:`~mhe_drive.estimators.pll.sensed_currents` into ``y``, or ``VOLTAGE_ABSURD`` when a
    component of either voltage [V] is non-finite or beyond ``v_limit``."""
    for v in (v_ab, v_ab_prev):
        if not (abs(v[0]) <= v_limit and abs(v[1]) <= v_limit):
            return VOLTAGE_ABSURD
    return sensed_currents(i_abc, i_limit, y)


def x0_flux(x: np.ndarray) -> np.ndarray:
    """The flux states ``x_3, x_4`` [A] of a state vector."""
    return np.asarray(x[2:4], dtype=float)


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
        f_b = cfg.pll_bandwidth if cfg.pll_bandwidth is not None else default_bandwidth(self.Ts)
        self.pll = QuadraturePLL(self.Ts, f_b, cfg.pll_error)
        self.solver = make_qp_solver("mhe option ", cfg.solver, cfg.qp_settings())
        self._fast = self.solver.fast_path
        self._x_index = self.window.template.x_index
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
        self.fit = FluxCircleFit(self.Ts, motor.R, motor.L_q)
        self.monitor = LockMonitor(self.Ts)
        self.i_limit = ABSURD * short_circuit_current(motor)
        self.v_limit = ABSURD * motor.psi_f / self.Ts
        self.x_limit = ABSURD * max(float(np.max(np.abs(self.bounds.x_ub))) if cfg.constrained else 0.0,
                                    short_circuit_current(motor))  # fmt: skip
        #: the scalar state a compiled step shares (:data:`S_K` ...), updated in place
        self._s = np.zeros(N_SCALARS)
        # the transitions T-1 -> T (window's, plant's), the input u_T, the inputs of the
        # window's transitions and the estimate x_T: arrays kept for the estimator's life
        self._F = np.eye(NX)
        self._c = np.zeros(NX)
        self._A_plant = np.eye(NX)
        self._b_plant = np.zeros(NX)
        self._u_win = np.zeros((cfg.N, 2))
        self._x = np.zeros(NX)
        self._single = cfg.pll_error == "single"
        self._integrator_speed = cfg.model_speed == "integrator"
        self._plant = cfg.arrival_model == "plant"
        self._lam_nom = np.array([motor.psi_f, motor.L_d - motor.L_q])
        #: below this speed [rad/s] neither the pi correction nor re-acquisition acts
        self.omega_low = 10.0 * motor.R / motor.L_q
        self.reset()

    @property
    def k(self) -> int:
        """Samples processed since the last reset."""
        return int(self._s[S_K])

    @k.setter
    def k(self, value: int) -> None:
        self._s[S_K] = value

    @property
    def acquiring(self) -> bool:
        """Whether the flying start (or a re-acquisition) is running."""
        return bool(self._s[S_ACQUIRING])

    @acquiring.setter
    def acquiring(self, value: bool) -> None:
        self._s[S_ACQUIRING] = bool(value)

    # -- protocol ------------------------------------------------------------------------

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start from angle ``theta0`` [rad] and speed ``omega0`` [rad/s], zero current; with
        ``acquisition``, ``theta0 = omega0 = 0`` (no knowledge) starts the flying start."""
        I_c = self.motor.psi_f / self.motor.L_q
        self._start(np.array([0.0, 0.0, I_c * math.cos(theta0), I_c * math.sin(theta0)]), theta0, omega0)
        self.monitor.reset()
        self.acquiring = self.config.acquisition and theta0 == 0.0 and omega0 == 0.0
        if self.acquiring:
            self.fit.reset(self.motor.L_q * x0_flux(self._x))
        self.k = 0

    def _start(self, x0: np.ndarray, theta0: float, omega0: float) -> None:
        """The window, the Q-PLL and the transitions started from ``x0`` at the next sample."""
        self.window.reset(x0)
        self.pll.reset(theta0, omega0)
        self._F[:] = np.eye(NX)
        self._c[:] = 0.0
        self._A_plant[:] = np.eye(NX)
        self._b_plant[:] = 0.0
        # inputs u_{T-N..T-1} of the window's transitions and the speed of the newest one
        self._u_win[:] = 0.0
        self._s[S_OMEGA_MODEL] = omega0
        self._x[:] = x0
        self._s[S_SET_UP] = 0.0

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` (see the module docstring) and return the estimate at ``t_k``."""
        if self.k == 0:
            check_phase_count("mhe", meas)
        y = np.empty(2)
        code = _readings(meas.i_abc, meas.v_ab, meas.v_ab_prev, self.i_limit, self.v_limit, y)
        if code == VOLTAGE_ABSURD:
            return self._diverged()
        rejected = code == CURRENTS_ABSURD
        if rejected:  # an absurd reading is a missing measurement
            y[:] = 0.0
        valid = code == CURRENTS_OK
        if self.acquiring:
            est = self._acquire(meas, y, valid)
            if not (math.isfinite(est.theta) and math.isfinite(est.omega)) or currents_absurd(
                self._x, self.x_limit
            ):
                return self._diverged()
        else:
            est = self._track(meas, y, valid)
            if est.info.get("reset"):
                return est
        if rejected:
            return replace(est, ok=False)
        return est

    def compiled_step(self) -> CompiledStep | None:
        """The step over this estimator's arrays for a compiled sample loop
        (:mod:`mhe_drive.estimators.mhe_compiled`); ``None`` for the options it does not cover."""
        return mhe_compiled.compiled_step(self)

    def _diverged(self) -> Estimate:
        """Re-initialize after a non-finite or exploding state or input: to the flying start with
        ``acquisition``, else at the last angle and speed; a flagged sample with ``reset``."""
        theta, omega = (0.0, 0.0) if self.config.acquisition else (self.pll.theta, self.pll.omega_I)
        if not (math.isfinite(theta) and math.isfinite(omega)):
            theta, omega = 0.0, 0.0
        k = self.k
        self.reset(theta, omega)
        self.k = k + 1
        return Estimate(
            theta=theta, omega=omega, i_ab=np.zeros(2), ok=False, info={"locked": False, "reset": True}
        )

    def _acquire(self, meas: Measurement, y: np.ndarray, valid: bool) -> Estimate:
        """A flying-start sample (:class:`~mhe_drive.estimators.pll.FluxCircleFit` on the measured
        currents); once the fit is done the window restarts from its flux, angle and speed."""
        fit, m = self.fit, self.motor
        self.k += 1
        if not valid:
            return Estimate(theta=float(self._s[S_THETA_ACQ]), omega=fit.omega, i_ab=self._x[:2].copy(),
                            info={"full": False, "locked": False, "acquiring": True})  # fmt: skip
        lam = fit.update(y, np.asarray(meas.v_ab_prev, dtype=float))
        theta = math.atan2(float(lam[1]), float(lam[0]))
        omega = fit.omega
        self._s[S_THETA_ACQ] = theta
        i_d = float(y[0]) * math.cos(theta) + float(y[1]) * math.sin(theta)
        self._x[:] = np.concatenate((y, lam / m.L_q))
        if fit.done(m.psi_f + (m.L_d - m.L_q) * i_d):
            omega = fit.arc_speed()
            step = self.Ts * omega
            c, s = math.cos(step), math.sin(step)
            flux = np.array([c * lam[0] - s * lam[1], s * lam[0] + c * lam[1]]) / m.L_q
            self._start(np.concatenate((y, flux)), float(wrap_to_pi(theta + step)), omega)
            self.monitor.reset()
            self.acquiring = False
        return Estimate(
            theta=theta, omega=omega, i_ab=y.copy(), info={"full": False, "locked": False, "acquiring": True}
        )

    def _track(self, meas: Measurement, y: np.ndarray, valid: bool) -> Estimate:
        """Steps 2-5 of the module docstring, with the lock status and, with ``acquisition``, the
        ``pi``-lock correction and re-acquisition when the flux is lost."""
        cfg = self.config
        win = self.window
        if cfg.arrival_model == "plant":
            win.advance(self._F, self._c, y, valid, self._A_plant, self._b_plant)
        else:
            win.advance(self._F, self._c, y, valid)
        if cfg.window_speed == "latest" and win.full:
            m = self.motor
            restage_at_speed(
                float(self._s[S_OMEGA_MODEL]), m.R, m.L_q, self.Ts, cfg.terms, cfg.kappa, cfg.zeta,
                self._omega_c, self._u_win, win.y_win, win.valid_win, win.A, win.c,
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
                x_T = predict(self._F, self._c, self._x)  # F, c still hold the step T-1 -> T
                win.record_solution(None)
        else:
            x_T = win.x_filt.copy()
        self._x[:] = x_T
        m, pll, mon = self.motor, self.pll, self.monitor
        theta, omega, self._s[S_OMEGA_MODEL], bits = _finish_step(
            x_T, pll.state, pll.K_p, pll.K_i, self.Ts, self._single,
            np.asarray(meas.v_ab, dtype=float), float(cfg.inverter_dv), float(cfg.inverter_band),
            m.R, m.L_q, cfg.terms, cfg.kappa, cfg.zeta, self._omega_c, y, valid, self._F, self._c, self._u,
            self._integrator_speed, self._plant, self._A_plant, self._b_plant,
            mon.state, mon.par, self._lam_nom, self.omega_low, cfg.acquisition, self.x_limit,
        )  # fmt: skip
        if cfg.window_speed == "latest":
            self._u_win[:-1] = self._u_win[1:]
            self._u_win[-1] = self._u
        self.k += 1
        if bits & DIVERGED:
            return self._diverged()
        self._lock(bits, x_T, info)
        return Estimate(theta=theta, omega=omega, i_ab=x_T[:2].copy(), ok=ok, solve_time=solve_time,
                        iterations=iterations, info=info)  # fmt: skip

    def _lock(self, bits: int, x_T: np.ndarray, info: dict[str, Any]) -> None:
        """``info["locked"]`` from the status bits of :func:`_finish_step`; after a ``pi`` turn
        ``info["pi_corrected"]``, and a lost flux restarts the flying start from the last one."""
        info["locked"] = bool(bits & LOCKED)
        if bits & FLIP:
            info["pi_corrected"] = True
        elif bits & LOST:
            self.acquiring = True
            self.fit.reset(self.motor.L_q * (x_T[2:] + x_T[:2]))
            info["reacquire"] = True

    # -- internals -----------------------------------------------------------------------

    def _solve(self) -> tuple[np.ndarray, SolveStatus, int, float, ConstraintActivity | None]:
        win, solver = self.window, self.solver
        win.set_flux_halfplanes(self._F, self._c, self._x)  # F, c: the step T-1 -> T
        if not self._s[S_SET_UP]:
            solver.setup(win.staged())
            self._s[S_SET_UP] = 1.0
        else:
            solver.update_stages(**self._changed)
        activity = None
        if self._fast:
            t0 = time.perf_counter()
            res = solver.solve_fast()  # type: ignore[attr-defined]
            solve_time = time.perf_counter() - t0
            if res.status.ok and self.config.activity:
                activity = ConstraintActivity.from_stages(win, res.x, res.w, res.y_x, res.y_w, res.y_d)
            return res.x, res.status, res.iterations, solve_time, activity
        sol = solver.solve()
        # the backend's own calls this sample: its update (e.g. a refactorization) and solve
        solve_time = solver.update_time + sol.solve_time
        if not sol.status.ok:
            return np.empty((0, NX)), sol.status, sol.iterations, solve_time, None
        x = sol.x[self._x_index]
        if self.config.activity:
            activity = ConstraintActivity.of(win, sol)
        return x, sol.status, sol.iterations, solve_time, activity


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> MHEEstimator:
    """The ``mhe`` estimator for ``motor`` sampled every ``Ts`` seconds.

    Options are the fields of :class:`MHEConfig`; an unknown one raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    return MHEEstimator(motor, Ts, config_from_options("mhe", MHEConfig, options))

r"""One-phase-current-sensor virtual-flux observer with the rho term and PI compensation (paper 000).

The drive keeps its position sensor and one phase current sensor; the observer estimates
the dq flux and returns the alpha-beta currents, which the field-oriented controller can
use in place of the missing sensors (000 Fig. 1-2).

At sample ``k`` (docs/estimators.md, 000 eq. 15-20), with the stored previous estimate
``lambda_hat_{k-1}``, angle ``theta_{k-1}`` and phase current ``i_{k-1}``:

1. model input over ``[t_{k-1}, t_k)``: ``u_dq = P(theta_m) (v_ab,k-1 + dv_ab) + u_comp -
   R i_dq_hat,k-1`` [V] (the resistive term only with ``resistive_drop=True``; 000 neglects
   it; ``dv_ab`` the inverter's dead-time error of
   :class:`~mhe_drive.estimators._common.InverterModel`, zero by default). The voltage is
   constant in alpha-beta over the interval, so its dq value depends on the frame: with the
   Euler transition ``A = I - Ts omega J`` (000 eq. 18) the mid-interval angle
   ``theta_m = theta_k - Ts omega / 2`` makes the model second-order accurate (the
   ``-(Ts omega)^2/2 lambda`` error of ``A`` cancels against the back-EMF term's rotation),
   and with the exact rotation ``A = P(Ts omega)`` the alpha-beta model
   ``lambda_ab+ = lambda_ab + Ts u_ab`` (000 eq. 13a) is exact in the frame ``theta_m = theta_k``;
2. the prediction ``lambda_g = A lambda_hat_{k-1} + Ts u_dq``;
3. the 2-variable problem of :mod:`formulations.virtual_flux`, solved by the paper's Newton
   iteration (000 eq. 22-23; ``gamma = 1`` by default, which reaches the minimizer, or the
   paper's damped step ``gamma = "1/lambda_max"``, which moves the estimate from
   ``lambda_g`` towards the minimizer by ``gamma`` per sample) or by a QP backend (needed
   when flux or current bounds are set); a failed solve keeps ``lambda_g`` and flags the
   sample (``Estimate.ok = False``);
4. ``i_dq_hat = L^-1 (lambda_hat_k - psi_r)``, ``i_ab_hat = P(theta_k)' i_dq_hat``;
5. PI offset compensation (000 section III-D): ``e = i_k - c_s(theta_k)' i_dq``,
   ``e_dq = c_s(theta_k) e`` (the incomplete transformation ``P(theta) C^+ e``), and
   ``u_comp = K_p e_dq + K_i sum(Ts e_dq)`` [V], applied from the next sample on as a
   voltage on the flux model: in steady state every parameter error of the linear model
   (R, L_d, L_q, psi_f) is equivalent to a constant dq voltage error, which the integrator
   removes. The estimated current ``i_dq`` in ``e`` is by default the prediction's,
   ``L^-1 (lambda_g - psi_r)`` (``comp_error="prediction"``), or the optimized estimate's
   (``comp_error="estimate"``). Gains: ``K_p = 4 zeta L_Sigma w_c``,
   ``K_i = 2 L_Sigma w_c^2`` (``w_c = 2 pi f_c``, ``L_Sigma = (L_d + L_q)/2``) place the
   loop's poles at ``w_c`` at standstill, where the flux error integrates the voltage error and
   the mean of ``e_dq`` is ``L_Sigma^-1 d_lambda / 2``; at speed the rotation couples the
   axes, so ``f_c`` is a gain scale rather than the bandwidth (default ``1 / (80 Ts)``). The
   loop also passes the second harmonic of ``e_dq`` that the paper notes.

Health (the same rules as the linear observer's): a sample whose encoder, voltage or sensed
current is not finite, or whose current is beyond ``100 psi_f / L_d``, is not used (flagged,
the estimate held, the next sample starts a new pair); an estimate beyond ``5 psi_f / L_d`` or
not finite re-initializes the observer to zero current (flagged, ``info["reset"]``);
``info["locked"]``: the RMS of the prediction residual ``e`` over about 16 samples is at most
``0.02 psi_f / L_d``. No encoder or no sensed phase at the first sample is a ConfigError.

``omega`` in ``A`` is the mean of the speed readings at ``k-1`` and ``k``. Suffixes:
``_ab`` stationary frame, ``_dq`` rotor frame; angles electrical [rad], speeds [rad/s].
How the defaults were chosen: docs/notes/virtual-flux.md.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

import solvers
from formulations.virtual_flux import (
    FILTER_METRICS,
    GAMMA_RULE,
    TRANSITIONS,
    VirtualFluxModel,
    phase_row,
    transition_matrix,
)
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import (
    CompensatorGains,
    InverterModel,
    OffsetCompensator,
    ResidualLock,
    check_choice,
    check_inverter,
    check_motor,
    check_number,
    check_options,
    check_phase,
    make_qp_solver,
    one_phase_sensors,
    sensed_phase,
    solver_settings,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.linear_observer import inverter_options
from mhe_drive.signals import inverse_park, park

#: Solver name of the paper's Newton iteration (every other name is a QP backend).
NEWTON = "newton"
#: Which estimated current the offset compensation compares with the measurement.
COMP_ERRORS = ("prediction", "estimate")
#: An estimate beyond ``MAX_CURRENT psi_f / L_d`` (or not finite) has diverged: re-initialize.
MAX_CURRENT = 5.0
#: A sensed current beyond ``ABSURD_CURRENT psi_f / L_d`` (or not finite) is not used.
ABSURD_CURRENT = 100.0
#: Locked: the measured phase's prediction residual RMS over about ``LOCK_SAMPLES`` samples
#: is at most ``LOCK_TOLERANCE psi_f / L_d``.
LOCK_TOLERANCE = 0.02
LOCK_SAMPLES = 16


class VirtualFluxObserver:
    """The stateful observer (see the module docstring); implements the ``Estimator`` protocol.

    Parameters
    ----------
    motor : MotorParameters
        The observer's model (its own copy is kept; give an erroneous copy for robustness studies).
    Ts : float
        Sample period [s].
    rho : float
        Filter-term weight of 000 eq. 20 [A^2/Wb^2], >= 0.
    phase : {"a", "b", "c"} or None
        Sensed phase; ``None`` takes the lowest-index sensed phase at each sample.
    solver : str
        ``"newton"`` (000 eq. 22-23) or a QP backend name of :func:`solvers.available_solvers`.
    gamma, eps, max_iter
        Newton step multiplier in (0, 1] or ``"1/lambda_max"`` (the paper's rule, see
        :meth:`formulations.virtual_flux.ObserverStep.newton`), threshold of eq. 23, iteration
        cap. A QP backend returns the minimizer itself: these are Newton's alone.
    inverter : InverterModel
        Dead-time and on-state voltage error added to the commanded voltage, with the
        previous estimate's phase currents (``InverterModel()``: none).
    resistive_drop : bool
        Include ``-R i_dq_hat`` (previous estimate) in the model input.
    comp_bandwidth : float
        Bandwidth of the PI offset compensation [Hz]; 0 disables it.
    comp_damping : float
        Damping of the compensation loop.
    comp_error : {"prediction", "estimate"}
        Current compared with the measurement by the compensation (module docstring).
    flux_bounds, current_bounds : (lower[2], upper[2]) or None
        Boxes on ``lambda_dq`` [Wb] and ``i_dq`` [A] of the estimate (need a QP solver).
    transition : {"euler", "exact"}
        Flux model discretization (:func:`formulations.virtual_flux.transition_matrix`).
    filter_metric : {"flux", "current"}
        Metric of the filter term (:class:`formulations.virtual_flux.VirtualFluxModel`).
    solver_settings : SolverSettings or None
        Settings of a QP backend (``None`` for Newton).
    """

    provides = frozenset({"i_ab"})

    def __init__(
        self,
        motor: MotorParameters,
        Ts: float,
        *,
        rho: float,
        phase: int | None,
        solver: str,
        gamma: float | str,
        eps: float,
        max_iter: int,
        resistive_drop: bool,
        inverter: InverterModel,
        gains: CompensatorGains,
        comp_error: str,
        flux_bounds: Any,
        current_bounds: Any,
        transition: str,
        filter_metric: str,
        solver_settings: solvers.SolverSettings | None,
    ) -> None:
        self.motor = replace(motor)
        self.Ts = Ts
        self.phase = phase
        self.solver_name = solver
        self.gamma, self.eps, self.max_iter = gamma, eps, max_iter
        self.resistive_drop = resistive_drop
        self.inverter = inverter
        self.comp_error = comp_error
        self.models = [
            VirtualFluxModel(
                L_d=motor.L_d,
                L_q=motor.L_q,
                psi_f=motor.psi_f,
                Ts=Ts,
                phase=s,
                rho=rho,
                flux_bounds=flux_bounds,
                current_bounds=current_bounds,
                transition=transition,
                filter_metric=filter_metric,
            )
            for s in range(3)
        ]
        self.compensator = OffsetCompensator(gains, Ts)
        #: current scale psi_f / L_d [A] of the divergence and input checks
        self.i_scale = motor.psi_f / motor.L_d
        self._i_max2 = (MAX_CURRENT * self.i_scale) ** 2
        self._i_absurd = ABSURD_CURRENT * self.i_scale
        self._lock = ResidualLock(LOCK_TOLERANCE * self.i_scale, LOCK_SAMPLES)
        self._settings = solver_settings
        self._qp_solvers: dict[int, solvers.BaseSolver] = {}
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start from zero current (``lambda_dq = psi_r``), no compensation, no stored sample.

        ``theta0`` and ``omega0`` are not needed: the position sensor gives them every sample.
        """
        self._restart()
        self._lock.reset()
        self._started = False
        self._i_ab = np.zeros(2)

    def _restart(self) -> None:
        """Re-initialize the state: the flux of zero current, no compensation, nothing stored."""
        self.lambda_dq = self.models[0].psi_r.copy()
        self.compensator.reset()
        self._prev: tuple[float, float, np.ndarray] | None = None  # theta, omega, i_abc at k-1
        self._qp_solvers = {}

    def _solve(self, step, s: int) -> tuple[np.ndarray | None, int, float]:
        """The estimate ``lambda_k`` (None on failure), the iteration count and the solver's
        time [s]: Newton's whole call, or a QP backend's own update and solve."""
        if self.solver_name == NEWTON:
            t0 = time.perf_counter()
            res = step.newton(gamma=self.gamma, eps=self.eps, max_iter=self.max_iter)
            return (res.lambda_dq if res.converged else None), res.iterations, time.perf_counter() - t0
        qp_solver = self._qp_solvers.get(s)
        if qp_solver is None:
            qp_solver = solvers.make_solver(self.solver_name, self._settings)
            qp_solver.setup(step.staged())
            self._qp_solvers[s] = qp_solver
            update_time = 0.0
        else:
            qp_solver.update_stages(**step.stage_update())  # no rebuild of the QP
            update_time = qp_solver.update_time
        if qp_solver.fast_path:
            t0 = time.perf_counter()
            res = qp_solver.solve_fast()  # type: ignore[attr-defined]
            solve_time = time.perf_counter() - t0
            return (step.predict(res.x[0]) if res.status.ok else None), res.iterations, solve_time
        sol = qp_solver.solve()
        lam = step.predict(sol.x) if sol.status.ok else None
        return lam, sol.iterations, update_time + sol.solve_time

    def _prediction(self, meas: Measurement, prev: tuple, model: VirtualFluxModel) -> tuple:
        """``(lambda_g, u_dq, omega)`` of steps 1-2 (module docstring) from the stored sample."""
        theta_prev, omega_prev, _ = prev
        i_dq_prev = model.current(self.lambda_dq)
        w = 0.5 * (omega_prev + meas.omega)
        A = transition_matrix(w, self.Ts, model.transition)
        frame = meas.theta if model.transition == "exact" else meas.theta - 0.5 * self.Ts * w
        v_ab = np.asarray(meas.v_ab_prev, dtype=float) + self.inverter.error_ab(
            np.array(inverse_park(theta_prev, i_dq_prev[0], i_dq_prev[1]))
        )
        u_dq = np.array(park(frame, v_ab[0], v_ab[1])) + self.compensator.u_comp
        if self.resistive_drop:
            u_dq = u_dq - self.motor.R * i_dq_prev
        return A @ self.lambda_dq + self.Ts * u_dq, u_dq, w

    def _usable(self, meas: Measurement, s: int) -> bool:
        """Whether the sample's encoder, voltage and phase-s current are finite and sane."""
        v = meas.v_ab_prev
        if not math.isfinite(meas.theta + meas.omega + float(v[0]) + float(v[1])):
            return False
        return abs(float(meas.i_abc[s])) <= self._i_absurd  # False for NaN

    def _flagged(self, theta: float, info: dict[str, Any]) -> Estimate:
        """A flagged sample: the last estimate held (in the frame of ``theta`` when finite)."""
        if math.isfinite(theta):
            i_dq = self.models[0].current(self.lambda_dq)
            self._i_ab = np.array(inverse_park(theta, i_dq[0], i_dq[1]))
        info.update(lambda_dq=self.lambda_dq.copy(), locked=self._lock.locked)
        return Estimate(i_ab=self._i_ab.copy(), ok=False, info=info)

    def step(self, meas: Measurement) -> Estimate:
        if not self._started:
            one_phase_sensors(meas, self.phase, "the virtual-flux observer")
            self._started = True
        s = self.phase if self.phase is not None else sensed_phase(meas, None)
        info: dict[str, Any] = {"phase": s, "reset": False}
        if s is None or not self._usable(meas, s):
            self._prev = None  # nothing to pair the next sample with
            return self._flagged(meas.theta, info)
        model = self.models[s]
        theta, prev = float(meas.theta), self._prev
        self._prev = (theta, float(meas.omega), np.array(meas.i_abc, dtype=float))
        if prev is None:
            # first usable sample: nothing to pair the measurement with; the state stands
            return self._first(theta, info)
        lambda_g, u_dq, w = self._prediction(meas, prev, model)
        lam, iterations, solve_time = None, 0, 0.0
        if math.isfinite(lambda_g[0] + lambda_g[1] + u_dq[0] + u_dq[1]):
            step = model.step(
                theta_prev=prev[0], theta=theta, omega=w, i_prev=float(prev[2][s]),
                i=float(meas.i_abc[s]), u_dq=u_dq, lambda_g=lambda_g,
            )  # fmt: skip
            lam, iterations, solve_time = self._solve(step, s)
        candidate = lam if lam is not None else lambda_g
        i_dq = model.current(candidate)
        a, b = float(i_dq[0]), float(i_dq[1])
        if not a * a + b * b <= self._i_max2:  # False for NaN
            self._restart()
            self._lock.reset()
            info["reset"] = True
            return self._flagged(theta, info)
        self.lambda_dq = candidate
        c_s = phase_row(theta, s)
        i_ref = model.current(lambda_g) if self.comp_error == "prediction" else i_dq
        e = float(meas.i_abc[s]) - float(c_s @ i_ref)
        self.compensator.update(e, c_s)
        self._i_ab = np.array(inverse_park(theta, i_dq[0], i_dq[1]))
        info.update(
            lambda_dq=self.lambda_dq.copy(), i_dq=i_dq, e=e, u_comp=self.compensator.u_comp.copy(),
            locked=self._lock.update(e),
        )  # fmt: skip
        ok, i_ab = lam is not None, self._i_ab  # replaced, never changed in place
        return Estimate(i_ab=i_ab, ok=ok, solve_time=solve_time, iterations=iterations, info=info)

    def _first(self, theta: float, info: dict[str, Any]) -> Estimate:
        """The first usable sample: the initial state in the frame of ``theta``, not flagged."""
        i_dq = self.models[0].current(self.lambda_dq)
        self._i_ab = np.array(inverse_park(theta, i_dq[0], i_dq[1]))
        info.update(lambda_dq=self.lambda_dq.copy(), i_dq=i_dq, locked=False)
        return Estimate(i_ab=self._i_ab.copy(), info=info)


#: option -> (default, one-line description); the defaults need only the nameplate parameters.
OPTIONS: dict[str, tuple[Any, str]] = {
    "rho": (None, "filter weight of 000 eq. 20 [A^2/Wb^2 on the flux], >= 0; None: 1/(L_d L_q)"),
    "phase": (None, "sensed phase 'a', 'b' or 'c'; None: the lowest-index sensed phase"),
    "solver": (None, "'newton' (000 eq. 22-23) or a QP backend; None: newton, or clarabel with bounds"),
    "gamma": (1.0, f"Newton step multiplier (000 eq. 22) in (0, 1], or {GAMMA_RULE!r}: the paper's rule"),
    "eps": (1e-12, "Newton threshold on ||dx||^2 / ||x||^2 (000 eq. 23)"),
    "max_iter": (20, "Newton iteration cap"),
    "resistive_drop": (True, "subtract R i_dq_hat in the flux model (000 neglects it: false)"),
    "inverter_dv": (0.0, "inverter voltage error (T_i/T_sw) V_dc + V_on to compensate [V], 0: none"),
    "inverter_band": (None, "current band of the inverter error's sign [A]; None: 0.003 psi_f / L_d"),
    "comp_bandwidth": (None, "PI offset compensation bandwidth [Hz], 0 disables it; None: 1/(80 Ts)"),
    "comp_damping": (1.0, "PI offset compensation damping"),
    "comp_error": ("prediction", "current the PI compares with the measurement: 'prediction' or 'estimate'"),
    "flux_bounds": (None, "(lower[2], upper[2]) box on lambda_dq [Wb]"),
    "current_bounds": (None, "(lower[2], upper[2]) box on i_dq [A]"),
    "transition": ("exact", "flux model discretization: 'exact' rotation or 'euler' (000 eq. 18)"),
    "filter_metric": ("flux", "filter term on the 'flux' (000 eq. 20, rho in A^2/Wb^2) or the 'current'"),
    "solver_settings": (None, "QP backend settings: SolverSettings fields overriding the backend's defaults"),
}



#: Default compensation bandwidth ``f_c = COMP_FRACTION / Ts`` [Hz] (250 Hz at 20 kHz).
COMP_FRACTION = 1.0 / 80.0


def default_rho(motor: MotorParameters, filter_metric: str) -> float:
    """The nameplate rule for ``rho``: ``1 / (L_d L_q)`` [A^2/Wb^2] on the flux metric, so the
    filter term weighs a flux change like the residuals weigh the current it implies; 1 on
    the current metric (the same balance, dimensionless)."""
    return 1.0 if filter_metric == "current" else 1.0 / (motor.L_d * motor.L_q)


def _newton_options(who: str, o: Mapping[str, Any]) -> tuple[float | str, float, int]:
    """``(gamma, eps, max_iter)`` of the Newton iteration, checked."""
    gamma = o["gamma"]
    if isinstance(gamma, str) and gamma != GAMMA_RULE:
        raise ConfigError(f"{who}: gamma = {gamma!r}: expected a number in (0, 1] or {GAMMA_RULE!r}")
    if gamma != GAMMA_RULE:
        gamma = check_number(who, "gamma", gamma, low=0.0, high=1.0, strict=True)
    eps = check_number(who, "eps", o["eps"], low=0.0, strict=True)
    max_iter = o["max_iter"]
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ConfigError(f"{who}: max_iter = {max_iter!r}: expected an int >= 1")
    return gamma, eps, max_iter


def _solver(who: str, o: Mapping[str, Any], gamma: float | str) -> tuple[str, solvers.SolverSettings | None]:
    """The solver name (``None``: Newton, or clarabel with bounds) and a QP backend's settings
    (the backend's own defaults, overridden by ``solver_settings``)."""
    bounded = o["flux_bounds"] is not None or o["current_bounds"] is not None
    solver = o["solver"]
    if solver is None:
        solver = "clarabel" if bounded else NEWTON
    allowed_solvers = [NEWTON, *solvers.available_solvers()]
    if solver not in allowed_solvers:
        raise ConfigError(f"{who}: solver = {solver!r}: allowed values are {allowed_solvers}")
    if solver != NEWTON and (gamma != 1.0 or o["eps"] != OPTIONS["eps"][0]):
        raise ConfigError(
            f"{who}: gamma and eps set the Newton iteration; solver = {solver!r} returns the minimizer"
        )
    if solver == NEWTON and bounded:
        raise ConfigError(
            f"{who}: solver = 'newton' cannot take flux_bounds/current_bounds; choose a QP solver"
        )
    if solver == NEWTON:
        return solver, None
    settings = solver_settings(f"{who}: ", o["solver_settings"], {})
    make_qp_solver(f"{who}: ", solver, settings)  # the backend checks its options now
    return solver, settings


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> VirtualFluxObserver:
    """The virtual-flux observer for ``motor`` sampled every ``Ts`` seconds (options: :data:`OPTIONS`)."""
    who = "virtual-flux"
    Ts = check_motor(who, motor, Ts)
    o = check_options(options, OPTIONS, who)
    rho = default_rho(motor, o["filter_metric"]) if o["rho"] is None else o["rho"]
    rho = check_number(who, "rho", rho, low=0.0)
    gamma, eps, max_iter = _newton_options(who, o)
    if not isinstance(o["resistive_drop"], bool):
        raise ConfigError(f"{who}: resistive_drop = {o['resistive_drop']!r}: expected True or False")
    f_c = COMP_FRACTION / Ts if o["comp_bandwidth"] is None else o["comp_bandwidth"]
    f_c = check_number(who, "comp_bandwidth", f_c, low=0.0, high=0.1 / Ts)
    zeta = check_number(who, "comp_damping", o["comp_damping"], low=0.0, strict=True)
    check_choice(f"{who}: ", "comp_error", o["comp_error"], COMP_ERRORS)
    check_choice(f"{who}: ", "filter_metric", o["filter_metric"], FILTER_METRICS)
    check_choice(f"{who}: ", "transition", o["transition"], TRANSITIONS)
    solver, settings = _solver(who, o, gamma)
    gains = CompensatorGains.from_bandwidth(0.5 * (motor.L_d + motor.L_q), f_c, zeta)
    try:
        return VirtualFluxObserver(
            motor,
            Ts,
            rho=rho,
            phase=check_phase(who, o["phase"]),
            solver=solver,
            gamma=gamma,
            eps=eps,
            max_iter=max_iter,
            resistive_drop=o["resistive_drop"],
            inverter=check_inverter(who, inverter_options(motor, o)),
            gains=gains,
            comp_error=o["comp_error"],
            flux_bounds=o["flux_bounds"],
            current_bounds=o["current_bounds"],
            transition=o["transition"],
            filter_metric=o["filter_metric"],
            solver_settings=settings,
        )
    except solvers.InvalidProblemError as exc:
        raise ConfigError(f"{who}: {exc}") from exc

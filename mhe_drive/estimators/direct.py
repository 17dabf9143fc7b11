r"""Direct position and speed estimation with selective and output filters (paper 002).

Every sample the estimator solves the two-unknown nonlinear least squares of 002 eq. 2 and 6
(:mod:`formulations.direct`) by Newton's method, then

1. **selective filter** (002 section III-A): when the robustness factor
   ``rho = sqrt(lambda_min(Hess c)) / 2`` of the solution is below ``rho_min`` the estimate is
   replaced by the guess (the previous output extrapolated by the speed);
2. **output filter** (002 Fig. 3 and section III-B/C): none, the FIR least squares over the
   last ``N + 1`` estimates (:mod:`formulations.fir`, closed form, or a QP with acceleration
   and speed bounds), or the dual PLL (:mod:`mhe_drive.estimators.dual_pll`).

Sample timing. At sample ``k`` the estimator has ``i_{k-1}``, ``i_k`` and the voltage
``v_{k-1}`` averaged over ``[t_{k-1}, t_k)``. The residual is evaluated at the midpoint of
that interval, where the difference quotient ``(i_k - i_{k-1}) / Ts`` is a second-order
approximation of ``di/dt``: ``i = (i_{k-1} + i_k)/2``, ``v_bar = v_{k-1} - R i`` (the
resistive drop is compensated unless ``compensate_resistance=False``, the inverter's
dead-time and on-state drop when ``inverter_drop`` is given; the paper's results use no
compensation). The unknown angle is the midpoint angle; the raw estimate at ``t_k``
is that angle plus ``omega Ts / 2``. The guess is the previous filtered output (or, as an
option, the previous direct estimate) extrapolated by half a sample to the next midpoint.

Suffixes: ``_ab`` stationary frame, ``_raw`` the selective-filtered direct estimate before
the output filter. Angles electrical [rad], speeds electrical [rad/s].
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import numpy as np

from formulations.direct import (
    DirectModel,
    NewtonResult,
    NewtonSettings,
    NewtonStatus,
    Pair,
    coarse_search,
    solve_newton,
)
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError, ParameterError
from mhe_drive.estimators._common import (
    check_motor_and_Ts,
    config_from_options,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.direct_config import (
    ACQUIRE_SAMPLES,
    SEARCH_SAMPLES,
    TWO_PI,
    DirectEstimatorConfig,
    nameplate_config,
)
from mhe_drive.estimators.dual_pll import (
    DualPLLParameters,
    LockMonitor,
    OutputFilter,
    make_output_filter,
)
from mhe_drive.signals import clarke, inverse_clarke, inverter_error_ab, wrap_to_pi


def _output_filter(config: DirectEstimatorConfig, Ts: float) -> OutputFilter:
    assert config.pll_bandwidth is not None
    pll = DualPLLParameters(config.pll_bandwidth, config.pll_k2_ratio, config.pll_k3_ratio)
    bounds = (config.alpha_max, config.omega_max) if config.bounded_fir else None
    return make_output_filter(
        config.output_filter,
        Ts,
        fir_N=config.fir_N,
        bounds=bounds,
        solver=config.solver,
        settings=config.qp_settings(),
        pll=pll,
    )


class DirectEstimator:
    """Direct position/speed estimator (002) implementing the :class:`Estimator` protocol.

    Parameters: ``motor`` (its own copy of the model: ``L_d``, ``L_q``, ``psi_f``, ``R``), the
    sample period ``Ts`` [s] and the options ``config`` (:class:`DirectEstimatorConfig`).

    Diagnostics in ``Estimate.info``: ``rho`` (robustness factor of this sample's solution),
    ``theta_raw``/``omega_raw`` (after the selective filter), ``rejected`` (selective filter
    fired), ``newton`` (:class:`~formulations.direct.NewtonStatus` value), ``filter_ok``,
    ``locked`` (:class:`LockMonitor`), ``searching`` (the coarse search ran), ``flipped`` (the
    polarity check turned the estimate by pi), ``reset`` (re-initialized after a non-finite
    state). ``Estimate.ok`` is False when the sample's estimate is the guess (Hessian not
    positive definite, or rejected by the selective filter), the bounded FIR's QP failed, or
    the input or the state was not finite.
    """

    provides = frozenset({"theta", "omega"})

    def __init__(self, motor: MotorParameters, Ts: float, config: DirectEstimatorConfig) -> None:
        self.Ts = check_motor_and_Ts("direct", motor, Ts, error=ParameterError)
        self.motor = motor
        self.config = config = nameplate_config(motor, self.Ts, config)
        assert config.omega_base is not None and config.sigma_v is not None
        self.model = DirectModel(L_d=motor.L_d, L_q=motor.L_q, psi_f=motor.psi_f, Omega=config.omega_base)
        self.newton = NewtonSettings(
            max_iter=config.max_iter,
            eps=config.eps,
            step=config.step,
            hessian=config.hessian,
            theta_domain=config.theta_domain,
            omega_domain=config.omega_domain,
        )
        self.i_limit = 100.0 * motor.psi_f / min(motor.L_d, motor.L_q)  # 100 short-circuit currents
        self.omega_limit = 100.0 * config.omega_base
        self.filter = _output_filter(config, self.Ts)
        self.lock = LockMonitor(config.sigma_v, self.Ts)
        self._chord = config.speed_chord
        self._sensed: int | None = None
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; start from angle ``theta0`` [rad] and speed ``omega0`` [rad/s];
        ``(0, 0)`` is no knowledge (not locked; the acquisition finds angle and polarity)."""
        self._i_prev: tuple[float, float] | None = None
        self._theta_raw, self._omega_raw = wrap_to_pi(theta0), float(omega0)
        self.filter.reset(theta0, omega0)
        self.lock.reset(known=(theta0, omega0) != (0.0, 0.0))
        self._searching = False
        self._acquired = 0
        self._window: deque[tuple[Pair, Pair, Pair]] = deque(maxlen=SEARCH_SAMPLES)

    def offset(self, d_theta: float, d_omega: float) -> tuple[float, float]:
        """Shift the estimator's state by an estimation error, as in 002 Fig. 6.

        The current outputs, the last direct estimate (the next guess) and the output
        filter's state (the FIR window, the PLL outputs) all move by ``d_theta`` [rad] and
        ``d_omega`` [rad/s]. Returns the shifted outputs ``(theta, omega)``.
        """
        self._theta_raw = wrap_to_pi(self._theta_raw + d_theta)
        self._omega_raw += d_omega
        return self.filter.offset(d_theta, d_omega)

    def _currents(self, meas: Measurement) -> tuple[float, float] | None:
        """The alpha-beta current (:func:`~mhe_drive.estimators._common.clarke_currents` on
        floats); None for a non-finite value, one beyond 100 short-circuit currents or fewer
        than two sensed phases (at the first sample: :class:`ConfigError`)."""
        i = meas.i_abc
        a, b, c = float(i[0]), float(i[1]), float(i[2])
        na, nb, nc = math.isnan(a), math.isnan(b), math.isnan(c)
        sensed = 3 - na - nb - nc
        if self._sensed is None:
            if sensed < 2:
                raise ConfigError(f"direct needs two or three sensed phase currents, got {sensed}")
            self._sensed = sensed
        if sensed < 2:  # a phase lost mid-run: two still serve
            return None
        if na:
            a = -b - c
        elif nb:
            b = -a - c
        elif nc:
            c = -a - b
        i_alpha, i_beta = clarke(a, b, c)
        lim = self.i_limit
        return (i_alpha, i_beta) if abs(i_alpha) <= lim and abs(i_beta) <= lim else None

    def _flagged(self, reset: bool) -> Estimate:
        """A sample without a usable estimate: the output filter predicts (or restarts)."""
        self._i_prev = None
        if reset:
            self.reset()
        theta, omega = self.filter.theta, self.filter.omega
        if not reset:
            theta, omega, _ = self.filter.coast()
        info = {"locked": False, "reset": reset, "searching": self._searching}
        return Estimate(theta=theta, omega=omega, ok=False, info=info)

    def _v_bar(self, meas: Measurement, i_mid: tuple[float, float]) -> tuple[float, float]:
        """``v - R i - dv`` (module docstring), on plain floats."""
        v0, v1 = float(meas.v_ab_prev[0]), float(meas.v_ab_prev[1])
        if self.config.compensate_resistance:
            R = self.motor.R
            v0, v1 = v0 - R * i_mid[0], v1 - R * i_mid[1]
        dv, band = self.config.inverter_drop, self.config.inverter_band
        if dv > 0.0 and band > 0.0:
            e_a, e_b = inverter_error_ab(i_mid[0], i_mid[1], dv, band)
            v0, v1 = v0 + float(e_a), v1 + float(e_b)
        elif dv > 0.0:
            s_a, s_b = clarke(*np.sign(inverse_clarke(i_mid[0], i_mid[1])))
            v0, v1 = v0 - dv * float(s_a), v1 - dv * float(s_b)
        return v0, v1

    def _unchord(self, w: float) -> float:
        """The speed ``(2/Ts) asin(w Ts/2)`` of a model speed ``w`` (``speed_chord``; the model
        speed of a speed ``omega`` is ``(2/Ts) sin(omega Ts/2)``)."""
        return math.asin(max(-1.0, min(1.0, 0.5 * self.Ts * w))) * (2.0 / self.Ts)

    def _solve(self, theta_g: float, omega_g: float, i_mid: Pair, di_ab: Pair, v_bar: Pair) -> NewtonResult:
        """Newton from the guess; while searching, from the coarse search's best angle over the
        last ``SEARCH_SAMPLES`` samples of the search (of the two polarities the one nearer the
        guess) within the search domain around it; a failed step returns that point."""
        if not self._searching:
            return solve_newton(self.model, theta_g, omega_g, i_mid, di_ab, v_bar, self.newton)
        self._window.appendleft((i_mid, di_ab, v_bar))
        theta_c, omega_c, _ = coarse_search(self.model, i_mid, di_ab, v_bar)
        if abs(omega_c) * self.Ts * len(self._window) < 0.25 * math.pi:  # the last samples, one speed
            shift = omega_c * self.Ts * np.arange(len(self._window))
            I, D, V = (np.array(x) for x in zip(*self._window))
            theta_c, omega_c, _ = coarse_search(self.model, I, D, V, shift)
        if abs(wrap_to_pi(theta_c - theta_g)) > 0.5 * math.pi:
            theta_c, omega_c = wrap_to_pi(theta_c + math.pi), -omega_c
        return solve_newton(self.model, theta_c, omega_c, i_mid, di_ab, v_bar, self.newton)

    def _filter(self, theta_raw: float, omega_raw: float, replaced: bool) -> tuple[float, float, bool]:
        """The output filter's step; while searching, a raw estimate more than pi/4 from the
        filter's prediction restarts the filter on it."""
        if self._searching and not replaced:
            pred = self.filter.theta + self.Ts * self.filter.omega
            if abs(wrap_to_pi(theta_raw - pred)) > 0.25 * math.pi:
                self._acquired = 0
                self.filter.reset(theta_raw, omega_raw)
                return self.filter.theta, self.filter.omega, True
            self._acquired += 1
            if self._acquired >= ACQUIRE_SAMPLES:
                self._searching = False
        if replaced and self.config.guess == "filtered":
            return self.filter.coast()  # no information: predict
        return self.filter.update(theta_raw, omega_raw)

    def _supervise(
        self, res: NewtonResult, solved: bool, innovation: float, theta_f: float, omega_f: float
    ) -> bool:
        """Lock monitor, search trigger and polarity check; True when the output was flipped."""
        self.lock.update(res.cost, innovation, res.rho, solved and res.rho >= self.config.rho_min)
        if not self.config.acquisition:
            return False
        if not self._searching and self.lock.lost:
            self._searching, self._acquired = True, 0
            self._window.clear()
        if not self.lock.polarity(theta_f, omega_f):
            return False
        self._theta_raw, self._omega_raw = wrap_to_pi(self._theta_raw + math.pi), -self._omega_raw
        self.filter.reset(theta_f + math.pi, -omega_f)
        return True

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k``: Newton, selective filter, output filter (module docstring)."""
        i_ab = self._currents(meas)
        if i_ab is None:
            return self._flagged(reset=False)
        i_prev = self._i_prev
        self._i_prev = i_ab
        theta_out, omega_out = self.filter.theta, self.filter.omega
        if i_prev is None:  # first sample: no current derivative yet
            start = {"startup": True, "locked": False, "reset": False, "searching": self._searching}
            return Estimate(theta=theta_out, omega=omega_out, ok=True, info=start)
        Ts = self.Ts
        half = 0.5 * Ts
        i_mid = (0.5 * (i_prev[0] + i_ab[0]), 0.5 * (i_prev[1] + i_ab[1]))
        di_ab = ((i_ab[0] - i_prev[0]) / Ts, (i_ab[1] - i_prev[1]) / Ts)
        v_bar = self._v_bar(meas, i_mid)
        if not (math.isfinite(v_bar[0]) and math.isfinite(v_bar[1])):
            return self._flagged(reset=False)
        if self.config.guess == "raw":
            theta_b, omega_b = self._theta_raw, self._omega_raw
        else:
            theta_b, omega_b = theta_out, omega_out
        theta_g, searching = theta_b + half * omega_b, self._searching  # midpoint of [t_{k-1}, t_k)
        t0 = time.perf_counter()
        omega_m = math.sin(half * omega_b) * (2.0 / Ts) if self._chord else omega_b
        res = self._solve(theta_g, omega_m, i_mid, di_ab, v_bar)
        solve_time = time.perf_counter() - t0
        # while searching, a failed Newton step leaves the coarse search's point, not the guess
        failed = res.status is NewtonStatus.NOT_CONVEX or res.status is NewtonStatus.OUT_OF_DOMAIN
        guessed = failed and not searching
        rejected = not guessed and res.rho < self.config.rho_min
        if rejected or guessed:
            theta_raw, omega_raw = wrap_to_pi(theta_g + half * omega_b), omega_b
        else:
            omega_raw = self._unchord(res.omega) if self._chord else res.omega
            theta_raw = wrap_to_pi(res.theta + half * omega_raw)
        self._theta_raw, self._omega_raw = theta_raw, omega_raw
        theta_f, omega_f, filter_ok = self._filter(theta_raw, omega_raw, rejected or guessed)
        if not (math.isfinite(theta_f) and abs(omega_f) <= self.omega_limit):
            return self._flagged(reset=True)
        innovation = math.remainder(theta_raw - theta_g - half * omega_b, TWO_PI)
        flipped = self._supervise(res, not failed, innovation, theta_f, omega_f)
        if flipped:
            theta_f, omega_f = self.filter.theta, self.filter.omega
        info: dict[str, Any] = {
            "rho": res.rho,
            "theta_raw": theta_raw,
            "omega_raw": omega_raw,
            "rejected": rejected,
            "newton": res.status.value,
            "filter_ok": filter_ok,
            "locked": self.locked,
            "searching": searching,
            "flipped": flipped,
            "reset": False,
        }
        ok = filter_ok and not rejected and not guessed
        return Estimate(
            theta=theta_f, omega=omega_f, ok=ok, solve_time=solve_time, iterations=res.iterations, info=info
        )

    @property
    def locked(self) -> bool:
        """Tracking (no search running), polarity confirmed, residuals consistent (:class:`LockMonitor`)."""
        return not self._searching and self.lock.polarity_known and self.lock.consistent


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> DirectEstimator:
    """Direct position/speed estimator of paper 002 for ``motor`` sampled every ``Ts`` s.

    Options are the fields of :class:`DirectEstimatorConfig` (all optional); an unknown one
    raises :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    check_motor_and_Ts("direct", motor, Ts, error=ParameterError)
    return DirectEstimator(motor, Ts, config_from_options("direct", DirectEstimatorConfig, options))

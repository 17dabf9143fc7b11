r"""Active-flux observer with Q-PLL, the MHE's benchmark (paper 001 eq. 24), estimator ``af-observer``.

Voltage model with a current-model correction (001 eq. 24, after Kalluf et al. [16]),
stationary frame, per sample ``k`` (``Ts`` [s])::

    lambda_s,k = lambda_s,k-1 + Ts (v_{k-1} - R (i_{k-1} + i_k) / 2 + u_comp,k-1)
    lambda_a,k = lambda_s,k - L_q i_k                          (active flux, on the d axis)
    (theta_k, omega_k) = Q-PLL(lambda_a,k / L_q)               (001 eq. 8-9)
    lambda_cm,k = P(theta_k)' (L P(theta_k) i_k + psi_r)         (current model)
    u_comp,k = K_p (lambda_cm,k - lambda_s,k) + K_i sum_j Ts (lambda_cm,j - lambda_s,j)

``v`` [V] is the commanded voltage plus, when ``inverter_dv`` is given, the inverter's
average voltage error (dead time and on-state drop,
:class:`~mhe_drive.estimators._common.InverterModel`) at the interval's mean current
``(i_{k-1} + i_k) / 2``; an error left uncompensated enters as a drift that ``u_comp`` only
removes below ``f_c``. ``i`` [A] are the measured currents, ``L = diag(L_d, L_q)`` [H],
``psi_r = [psi_f, 0]`` [Wb]. With the current model exact, the voltage-model error obeys
``s^2 + K_p s + K_i = 0``; ``K_p = sqrt(2) w_c``, ``K_i = w_c^2`` put its poles at
``(-1 +- j) w_c / sqrt(2)``: below ``w_c = 2 pi f_c`` the current model dominates (its flux
is built at the estimated angle, so it stabilizes the integrator but carries no position
information), above it the voltage model. A sample with fewer than two sensed phases keeps
the previous currents. Measurements behind the inverter-error compensation:
docs/notes/mhe.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import (
    InverterModel,
    check_motor_and_Ts,
    check_phase_count,
    config_from_options,
    short_circuit_current,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.compiled import AF_OBSERVER, CompiledStep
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
from mhe_drive.estimators.pll import ERRORS as PLL_ERRORS
from mhe_drive.signals import inverter_error_ab, wrap_to_pi

#: a reading beyond this multiple of the short-circuit current is absurd; a flux beyond this
#: multiple of ``psi_f`` has diverged
ABSURD = 100.0


@dataclass(frozen=True)
class AFObserverConfig:
    """Options of the ``af-observer`` estimator.

    Attributes
    ----------
    pll_bandwidth : float or None
        Q-PLL bandwidth [Hz]; ``None``: ``min(100 Hz, 1 / (40 Ts))``
        (:func:`~mhe_drive.estimators.pll.default_bandwidth`; 001 uses 20 Hz).
    comp_bandwidth : float
        ``f_c`` [Hz] of the voltage compensation ``u_comp`` (the voltage/current model
        crossover); default 5 Hz.
    pll_error : str
        Q-PLL error: ``"double"`` (001 eq. 8) or ``"single"`` (:mod:`mhe_drive.estimators.pll`).
    inverter_dv : float
        Per-phase inverter voltage error ``(T_i / T_sw) V_dc + V_on`` [V] added to the
        commanded voltage (0: none).
    inverter_band : float
        Current band [A] within which that error falls linearly to zero.
    acquisition : bool
        Flying start and ``pi``-lock correction (module docstring); ``False``: paper 001's
        observer as printed, started wherever :meth:`AFObserver.reset` puts it.
    """

    pll_bandwidth: float | None = None
    comp_bandwidth: float = 5.0
    pll_error: str = "double"
    inverter_dv: float = 0.0
    inverter_band: float = 0.1
    acquisition: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.acquisition, bool):
            raise ConfigError(
                f"af-observer option acquisition = {self.acquisition!r}: expected true or false"
            )
        if self.pll_error not in PLL_ERRORS:
            raise ConfigError(
                f"af-observer option pll_error = {self.pll_error!r}: allowed values are {list(PLL_ERRORS)}"
            )
        for name, unit, zero_ok in (
            ("pll_bandwidth", "Hz", False),
            ("comp_bandwidth", "Hz", False),
            ("inverter_dv", "V", True),
            ("inverter_band", "A", False),
        ):
            v = getattr(self, name)
            if v is None and name == "pll_bandwidth":
                continue
            ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
            if not (ok and (v > 0 or (zero_ok and v == 0))):
                bound = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"af-observer option {name} = {v!r}: expected a number {bound} [{unit}]")


#: status bits of :func:`_track_step` beyond :data:`~mhe_drive.estimators.pll.LOCKED`,
#: ``FLIP``, ``LOST``: the flux or the outputs diverged, the current reading was absurd
DIVERGED, REJECTED = 8, 16


@numba.njit(cache=True)
def _track_step(
    i_abc: np.ndarray, v_prev: np.ndarray, st: np.ndarray, par: np.ndarray, pll_state: np.ndarray,
    mon: np.ndarray, mon_par: np.ndarray, single: bool, correct: bool,
) -> tuple[float, float, int]:  # fmt: skip
    """One tracking sample of the observer of the module docstring in one compiled call: the
    readings (:func:`~mhe_drive.estimators.pll.sensed_currents`; a missing or absurd reading
    keeps the previous currents), the voltage model, the Q-PLL, the current-model
    correction, the lock status (:func:`~mhe_drive.estimators.pll.lock_step`, with
    ``correct`` the ``pi`` turn) and the divergence test (a non-finite flux or output, or
    ``|lambda_s|`` beyond ``par[13]``).

    ``st = [lambda_s (2), i_prev (2), u_comp (2), comp_I (2), lambda_a (2), has_prev, i_ab (2)]``
    and ``pll_state``, ``mon`` are updated in place; ``par = [R, L_d, L_q, psi_f, Ts, K_p, K_i,
    dv, i_band, i_limit, omega_low, -, -, lambda_limit]``. Returns ``(theta_k, omega_k, bits)``.
    """
    R, L_d, L_q, psi_f, Ts, K_p, K_i = par[0], par[1], par[2], par[3], par[4], par[5], par[6]
    i_ab = st[11:13]
    code = sensed_currents(i_abc, par[9], i_ab)
    has_prev = st[10] > 0.0
    if code != CURRENTS_OK:
        i_ab[0] = st[2] if has_prev else 0.0
        i_ab[1] = st[3] if has_prev else 0.0
    if has_prev:
        v0, v1 = v_prev[0], v_prev[1]
        if par[7] > 0.0:
            e0, e1 = inverter_error_ab(0.5 * (st[2] + i_ab[0]), 0.5 * (st[3] + i_ab[1]), par[7], par[8])
            v0, v1 = v0 + e0, v1 + e1
        r = R * 0.5
        st[0] = st[0] + Ts * (v0 - r * (st[2] + i_ab[0]) + st[4])
        st[1] = st[1] + Ts * (v1 - r * (st[3] + i_ab[1]) + st[5])
    st[2], st[3], st[10] = i_ab[0], i_ab[1], 1.0
    st[8], st[9] = st[0] - L_q * i_ab[0], st[1] - L_q * i_ab[1]
    theta, omega = pll_step(pll_state, st[8] / L_q, st[9] / L_q, par[11], par[12], Ts, single)
    c, s = math.cos(theta), math.sin(theta)
    i_d, i_q = c * i_ab[0] + s * i_ab[1], -s * i_ab[0] + c * i_ab[1]
    lam_d, lam_q = L_d * i_d + psi_f, L_q * i_q
    err0, err1 = (c * lam_d - s * lam_q) - st[0], (s * lam_d + c * lam_q) - st[1]
    g = Ts * K_i
    st[6], st[7] = st[6] + g * err0, st[7] + g * err1
    st[4], st[5] = K_p * err0 + st[6], K_p * err1 + st[7]
    x_nom = psi_f + (L_d - L_q) * i_d
    bits = lock_step(mon, mon_par, pll_state, st[8], st[9], theta, x_nom, par[10], correct)
    finite = math.isfinite(st[0]) and math.isfinite(st[1]) and math.isfinite(theta) and math.isfinite(omega)
    if not (finite and max(abs(st[0]), abs(st[1])) <= par[13]):
        bits |= DIVERGED
    if code == CURRENTS_ABSURD:
        bits |= REJECTED
    return theta, omega, bits


class AFObserver:
    """The ``af-observer`` estimator (see the module docstring); build it with :func:`make_estimator`."""

    provides = frozenset({"theta", "omega"})

    def __init__(self, motor: MotorParameters, Ts: float, config: AFObserverConfig) -> None:
        self.Ts = check_motor_and_Ts("af-observer", motor, Ts)
        self.motor = m = motor
        self.config = config
        w_c = 2.0 * math.pi * config.comp_bandwidth
        if w_c * self.Ts > 0.5:
            raise ConfigError(
                f"af-observer option comp_bandwidth = {config.comp_bandwidth} Hz is too high for "
                f"Ts = {self.Ts:g} s (needs 2 pi f Ts <= 0.5, f <= {0.25 / (math.pi * self.Ts):.3g} Hz)"
            )
        self.K_p = math.sqrt(2.0) * w_c
        self.K_i = w_c * w_c
        f_b = config.pll_bandwidth if config.pll_bandwidth is not None else default_bandwidth(self.Ts)
        self.pll = QuadraturePLL(self.Ts, f_b, config.pll_error)
        self.inverter = InverterModel(dv=float(config.inverter_dv), i_band=float(config.inverter_band))
        self.fit = FluxCircleFit(self.Ts, motor.R, motor.L_q)
        self.monitor = LockMonitor(self.Ts)
        self.i_limit = ABSURD * short_circuit_current(motor)
        self._checked = False
        #: below this speed [rad/s] neither the pi correction nor re-acquisition acts
        self.omega_low = 10.0 * motor.R / motor.L_q
        #: the state of :func:`_track_step`; ``lambda_s`` [Wb] is a view of it
        self._st = np.zeros(13)
        self.lambda_s = self._st[0:2]
        self._par = np.array([
            m.R, m.L_d, m.L_q, m.psi_f, self.Ts, self.K_p, self.K_i, self.inverter.dv, self.inverter.i_band,
            self.i_limit, self.omega_low, self.pll.K_p, self.pll.K_i, ABSURD * m.psi_f,
        ])  # fmt: skip
        self._single = config.pll_error == "single"
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start at angle ``theta0`` [rad] and speed ``omega0`` [rad/s] with zero current;
        with ``acquisition``, ``theta0 = omega0 = 0`` (no knowledge) starts the flying start."""
        psi_f = self.motor.psi_f
        self._st[:] = 0.0
        self.lambda_s[:] = (psi_f * math.cos(theta0), psi_f * math.sin(theta0))
        self.pll.reset(theta0, omega0)
        self.monitor.reset()
        self.acquiring = self.config.acquisition and theta0 == 0.0 and omega0 == 0.0
        if self.acquiring:
            self.fit.reset(self.lambda_s)

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` and return the angle and speed at ``t_k``."""
        self._check_first(meas)
        if self.acquiring:
            return self._acquire(meas)
        theta, omega, bits = _track_step(
            meas.i_abc, meas.v_ab_prev, self._st, self._par, self.pll.state, self.monitor.state,
            self.monitor.par, self._single, self.config.acquisition,
        )  # fmt: skip
        if bits & DIVERGED:
            return self._diverged()
        info: dict[str, Any] = {"lambda_a": self._st[8:10].copy(), "locked": bool(bits & LOCKED)}
        if bits & FLIP:
            info["pi_corrected"] = True
        elif bits & LOST:
            self.acquiring = True
            self.fit.reset(self.lambda_s)
            info["reacquire"] = True
        return Estimate(theta=theta, omega=omega, ok=not bits & REJECTED, info=info)

    def compiled_step(self) -> CompiledStep | None:
        """The tracking step over this observer's arrays for a compiled sample loop
        (:mod:`mhe_drive.estimators.compiled`); ``None`` with ``acquisition`` (the flying start
        and re-acquisition run in Python)."""
        if self.config.acquisition or self.acquiring:
            return None
        arrays = (self._st, self._par, self.pll.state, self.monitor.state, self.monitor.par)
        return CompiledStep(AF_OBSERVER, arrays, (self._single,), check_first=self._check_first)

    def _check_first(self, meas: Measurement) -> None:
        if not self._checked:
            check_phase_count("af-observer", meas)
            self._checked = True

    def _diverged(self) -> Estimate:
        """Re-initialize after a non-finite or exploding flux or output: a flagged sample."""
        self.reset()
        return Estimate(theta=0.0, omega=0.0, ok=False, info={"locked": False, "reset": True})

    def _acquire(self, meas: Measurement) -> Estimate:
        """A flying-start sample: the angle of the fitted active flux (:class:`FluxCircleFit`),
        its rotation the speed; hand over to the tracking observer once the fit is done."""
        fit, m, st = self.fit, self.motor, self._st
        i_ab = np.empty(2)
        code = sensed_currents(meas.i_abc, self.i_limit, i_ab)
        has_prev = st[10] > 0.0
        if code != CURRENTS_OK:
            i_ab[:] = st[2:4] if has_prev else 0.0
        v = np.asarray(meas.v_ab_prev, dtype=float)
        if self.inverter.dv > 0.0 and has_prev:
            v = v + self.inverter.error_ab(0.5 * (st[2:4] + i_ab))
        lam_a = fit.update(i_ab, v)
        theta = math.atan2(float(lam_a[1]), float(lam_a[0]))
        omega = fit.omega
        self.lambda_s[:] = lam_a + m.L_q * i_ab
        st[2:4], st[10] = i_ab, 1.0
        i_d = float(i_ab[0]) * math.cos(theta) + float(i_ab[1]) * math.sin(theta)
        if fit.done(m.psi_f + (m.L_d - m.L_q) * i_d):
            self.acquiring = False
            omega = fit.arc_speed()
            st[4:8] = 0.0
            self.pll.reset(float(wrap_to_pi(theta + self.Ts * omega)), omega)
        if not (math.isfinite(theta) and math.isfinite(omega) and np.all(np.isfinite(self.lambda_s))
                and float(np.abs(self.lambda_s).max()) <= ABSURD * m.psi_f):  # fmt: skip
            return self._diverged()
        info = {"lambda_a": lam_a, "locked": False, "acquiring": True}
        return Estimate(theta=theta, omega=omega, ok=code != CURRENTS_ABSURD, info=info)


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> AFObserver:
    """The ``af-observer`` estimator for ``motor`` sampled every ``Ts`` seconds.

    Options are the fields of :class:`AFObserverConfig`; an unknown one raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    return AFObserver(motor, Ts, config_from_options("af-observer", AFObserverConfig, options))

r"""Linear Luenberger current observer with one phase current sensor (paper 000's baseline, ref. [13]).

The comparison observer of 000 Table II ("Linear"). Same inputs as the virtual-flux
observer: position sensor (``theta``, ``omega``), one phase current ``i_s``, applied voltage.
State: ``i_dq_hat`` at sample ``k``. With ``lambda = L i + psi_r``, the flux model with the
resistive term (which the one-sensor observer needs: the unmeasured current component is
corrected only through it and the saliency) and the exact rotation of the rotor frame over
the interval (the alpha-beta model 000 eq. 13a in the frame of ``theta_k``),

    prediction   i_pred = L^-1 (A (L i_hat_{k-1} + psi_r) + Ts u_dq - psi_r),
                 u_dq = P(theta_k) (v_ab,k-1 + dv_ab) - R i_hat_{k-1} + u_comp,   A = P(Ts omega),
    correction   i_hat_k = i_pred + l c_s(theta_k) (i_k - c_s(theta_k)' i_pred):

(``dv_ab`` the inverter's error, :class:`~mhe_drive.estimators._common.InverterModel`):
output injection along the measured phase (the incomplete transformation ``P(theta) C^+``
of 000 section III-D). The measured-direction error is multiplied by ``1 - l`` per sample,
``l = 1 - exp(-2 pi f_o Ts)`` for an observer bandwidth ``f_o``; the other direction decays
through the model, about with the ``L/R`` time constant at every speed (the "one eigenvalue
determined by L/R" of 000 section I). The error dynamics

    eps_k = (I - l c_k c_k') Phi(omega) eps_{k-1},   Phi = L^-1 A L - Ts R L^-1,

are stable for ``0 < l < 2`` over the speed range (tested by their Lyapunov exponent). The
Euler transition ``I - Ts omega J`` is not used here: its eigenvalues have modulus
``sqrt(1 + Ts^2 omega^2)``, which outgrows the ``L/R`` damping at high speed and makes the
error dynamics unstable (docs/notes/virtual-flux.md). The PI offset
compensation is the virtual-flux observer's
(:class:`~mhe_drive.estimators._common.OffsetCompensator`), driven by the innovation
``i_k - c_s(theta_k)' i_pred``. A linear observer never fails: every sample is ``ok``
unless no phase is sensed or the sample is unusable
(non-finite encoder or voltage, a current beyond ``100 psi_f / L_d``); a prediction beyond
``5 psi_f / L_d`` re-initializes the observer (``info["reset"]``). ``info["locked"]``: the
innovation's RMS over about 16 samples is below ``0.02 psi_f / L_d``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from formulations.virtual_flux import phase_row, transition_matrix
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import (
    CompensatorGains,
    InverterModel,
    OffsetCompensator,
    ResidualLock,
    check_inverter,
    check_motor,
    check_number,
    check_options,
    check_phase,
    one_phase_sensors,
    sensed_phase,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.signals import inverse_park, park

#: Default observer bandwidth ``f_o = BANDWIDTH_FRACTION / Ts`` [Hz] (1000 Hz at 20 kHz).
BANDWIDTH_FRACTION = 1.0 / 20.0
#: Default compensation bandwidth ``f_c = COMP_FRACTION / Ts`` [Hz], the virtual-flux observer's.
COMP_FRACTION = 1.0 / 80.0
#: Default inverter band ``BAND_FRACTION psi_f / L_d`` [A].
BAND_FRACTION = 0.003
#: A prediction beyond ``MAX_CURRENT psi_f / L_d`` (or not finite) has diverged: re-initialize.
MAX_CURRENT = 5.0
#: A sensed current beyond ``ABSURD_CURRENT psi_f / L_d`` (or not finite) is not used.
ABSURD_CURRENT = 100.0
#: Locked: the innovation's RMS over about ``LOCK_SAMPLES`` samples is at most
#: ``LOCK_TOLERANCE psi_f / L_d``.
LOCK_TOLERANCE = 0.02
LOCK_SAMPLES = 16


def error_transition(motor: MotorParameters, Ts: float, omega: float) -> np.ndarray:
    """``Phi(omega) = L^-1 P(Ts omega) L - Ts R L^-1``: the prediction's action on the current error."""
    L = np.diag([motor.L_d, motor.L_q])
    L_inv = np.diag([1.0 / motor.L_d, 1.0 / motor.L_q])
    return L_inv @ transition_matrix(omega, Ts, "exact") @ L - Ts * motor.R * L_inv


def error_lyapunov_exponent(
    motor: MotorParameters, Ts: float, omega: float, gain: float, phase: int = 0, n: int = 20000
) -> float:
    """Mean log growth per sample of the error ``eps_k = (I - l c_k c_k') Phi eps_{k-1}`` over
    ``n`` samples at constant speed (negative: the error decays) [1/sample]."""
    Phi = error_transition(motor, Ts, omega)
    M = np.eye(2)
    log_growth = 0.0
    for k in range(1, n + 1):
        c = phase_row(omega * Ts * k, phase)
        M = (np.eye(2) - gain * np.outer(c, c)) @ Phi @ M
        norm = np.linalg.norm(M, 2)
        log_growth += math.log(norm)
        M = M / norm
    return log_growth / n


class LinearCurrentObserver:
    """The stateful linear observer (module docstring); implements the ``Estimator`` protocol.

    Parameters
    ----------
    motor : MotorParameters
        The observer's model (its own copy is kept).
    Ts : float
        Sample period [s].
    gain : float
        Output-injection gain ``l`` in (0, 2).
    phase : int or None
        Sensed phase index; ``None`` takes the lowest-index sensed phase at each sample.
    gains : CompensatorGains
        PI offset compensation.
    inverter : InverterModel
        Dead-time and on-state voltage error added to the commanded voltage.
    """

    provides = frozenset({"i_ab"})

    def __init__(
        self,
        motor: MotorParameters,
        Ts: float,
        *,
        gain: float,
        phase: int | None,
        gains: CompensatorGains,
        inverter: InverterModel,
    ) -> None:
        self.motor = replace(motor)
        self.Ts = Ts
        self.gain = gain
        self.phase = phase
        self.L = np.diag([motor.L_d, motor.L_q])
        self.L_inv = np.diag([1.0 / motor.L_d, 1.0 / motor.L_q])
        self.psi_r = np.array([motor.psi_f, 0.0])
        self.compensator = OffsetCompensator(gains, Ts)
        self.inverter = inverter
        #: current scale psi_f / L_d [A] of the divergence and input checks
        self.i_scale = motor.psi_f / motor.L_d
        self._i_max2 = (MAX_CURRENT * self.i_scale) ** 2
        self._i_absurd = ABSURD_CURRENT * self.i_scale
        self._lock = ResidualLock(LOCK_TOLERANCE * self.i_scale, LOCK_SAMPLES)
        self._started = False
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Zero current estimate and compensation; ``theta0``, ``omega0`` come from the sensor."""
        self._restart()
        self._lock.reset()
        self._started = False

    def _restart(self) -> None:
        self.i_dq = np.zeros(2)
        self._i_ab = np.zeros(2)  # the previous estimate in alpha-beta (for the inverter error)
        self.compensator.reset()
        self._omega_prev: float | None = None

    def _predict(self, meas: Measurement) -> np.ndarray:
        """``i_pred`` of the module docstring (the state itself on the first sample)."""
        if self._omega_prev is None:
            return self.i_dq
        w = 0.5 * (self._omega_prev + meas.omega)
        v_ab = np.asarray(meas.v_ab_prev, dtype=float) + self.inverter.error_ab(self._i_ab)
        u_dq = np.array(park(meas.theta, v_ab[0], v_ab[1])) - self.motor.R * self.i_dq
        u_dq = u_dq + self.compensator.u_comp
        A = transition_matrix(w, self.Ts, "exact")
        lam = A @ (self.L @ self.i_dq + self.psi_r) + self.Ts * u_dq
        return self.L_inv @ (lam - self.psi_r)

    def step(self, meas: Measurement) -> Estimate:
        if not self._started:
            one_phase_sensors(meas, self.phase, "the linear observer")
            self._started = True
        s = self.phase if self.phase is not None else sensed_phase(meas, None)
        info: dict[str, Any] = {"phase": s, "reset": False}
        v = meas.v_ab_prev
        if not math.isfinite(meas.theta + meas.omega + float(v[0]) + float(v[1])):
            self._omega_prev = None  # the model restarts from the held state
            return Estimate(i_ab=self._i_ab.copy(), ok=False, info={**info, "locked": self._lock.locked})
        theta = float(meas.theta)
        i_pred = self._predict(meas)
        self._omega_prev = float(meas.omega)
        a, b = float(i_pred[0]), float(i_pred[1])
        if not a * a + b * b <= self._i_max2:  # False for NaN
            self._restart()
            self._lock.reset()
            info["reset"] = True
            return Estimate(i_ab=self._i_ab.copy(), ok=False, info={**info, "locked": False})
        y = float(meas.i_abc[s]) if s is not None else math.nan
        if s is None or not abs(y) <= self._i_absurd:  # no phase, NaN, or beyond ABSURD_CURRENT psi_f / L_d
            self.i_dq = i_pred  # no usable measurement: the model prediction, flagged
            self._i_ab = np.array(inverse_park(theta, self.i_dq[0], self.i_dq[1]))
            info.update(i_dq=self.i_dq.copy(), locked=self._lock.locked)
            return Estimate(i_ab=self._i_ab.copy(), ok=False, info=info)
        c_s = phase_row(theta, s)
        e = y - float(c_s @ i_pred)
        self.i_dq = i_pred + self.gain * c_s * e
        self.compensator.update(e, c_s)
        self._i_ab = np.array(inverse_park(theta, self.i_dq[0], self.i_dq[1]))
        locked = self._lock.update(e)
        info.update(i_dq=self.i_dq.copy(), e=e, u_comp=self.compensator.u_comp.copy(), locked=locked)
        return Estimate(i_ab=self._i_ab, info=info)  # replaced each sample, never changed in place


#: option -> (default, one-line description); the defaults need only the nameplate parameters.
OPTIONS: dict[str, tuple[Any, str]] = {
    "bandwidth": (None, "output-injection bandwidth f_o [Hz]: l = 1 - exp(-2 pi f_o Ts); None: 1/(20 Ts)"),
    "gain": (None, "output-injection gain l in (0, 2), overrides bandwidth"),
    "phase": (None, "sensed phase 'a', 'b' or 'c'; None: the lowest-index sensed phase"),
    "comp_bandwidth": (None, "PI offset compensation bandwidth [Hz], 0 disables it; None: 1/(80 Ts)"),
    "inverter_dv": (0.0, "inverter voltage error (T_i/T_sw) V_dc + V_on to compensate [V], 0: none"),
    "inverter_band": (None, "current band of the inverter error's sign [A]; None: 0.003 psi_f / L_d"),
    "comp_damping": (1.0, "PI offset compensation damping"),
}


def inverter_options(motor: MotorParameters, o: Mapping[str, Any]) -> dict[str, Any]:
    """``o`` with the nameplate rule for ``inverter_band`` when it is None: ``0.003 psi_f / L_d``
    [A] (0.1 A on the paper 000 motor, about 1 % of a typical rated current)."""
    if o["inverter_band"] is not None:
        return dict(o)
    return {**o, "inverter_band": BAND_FRACTION * motor.psi_f / motor.L_d}


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> LinearCurrentObserver:
    """The linear one-sensor current observer for ``motor`` sampled every ``Ts`` seconds."""
    who = "linear-observer"
    Ts = check_motor(who, motor, Ts)
    o = check_options(options, OPTIONS, who)
    if o["gain"] is None:
        f_o = BANDWIDTH_FRACTION / Ts if o["bandwidth"] is None else o["bandwidth"]
        f_o = check_number(who, "bandwidth", f_o, low=0.0, strict=True)
        gain = 1.0 - math.exp(-2.0 * math.pi * f_o * Ts)
    else:
        gain = check_number(who, "gain", o["gain"], low=0.0, high=2.0, strict=True)
        if gain == 2.0:
            raise ConfigError(f"{who}: gain = 2.0: expected a number in (0, 2)")
    f_c = COMP_FRACTION / Ts if o["comp_bandwidth"] is None else o["comp_bandwidth"]
    f_c = check_number(who, "comp_bandwidth", f_c, low=0.0, high=0.1 / Ts)
    zeta = check_number(who, "comp_damping", o["comp_damping"], low=0.0, strict=True)
    gains = CompensatorGains.from_bandwidth(0.5 * (motor.L_d + motor.L_q), f_c, zeta)
    inverter = check_inverter(who, inverter_options(motor, o))
    phase = check_phase(who, o["phase"])
    return LinearCurrentObserver(motor, Ts, gain=gain, phase=phase, gains=gains, inverter=inverter)

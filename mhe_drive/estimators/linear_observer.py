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
unless no phase is sensed.
"""

from __future__ import annotations

import math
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
    check_inverter,
    check_motor,
    check_number,
    check_options,
    check_phase,
    position,
    sensed_phase,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.signals import inverse_park, park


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
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Zero current estimate and compensation; ``theta0``, ``omega0`` come from the sensor."""
        self.i_dq = np.zeros(2)
        self._i_ab = np.zeros(2)  # the previous estimate in alpha-beta (for the inverter error)
        self.compensator.reset()
        self._omega_prev: float | None = None

    def step(self, meas: Measurement) -> Estimate:
        theta, omega = position(meas, "the linear observer")
        s = sensed_phase(meas, self.phase)
        if self._omega_prev is None:
            i_pred = self.i_dq
        else:
            w = 0.5 * (self._omega_prev + omega)
            v_ab = np.asarray(meas.v_ab_prev, dtype=float) + self.inverter.error_ab(self._i_ab)
            u_dq = np.array(park(theta, v_ab[0], v_ab[1])) - self.motor.R * self.i_dq
            u_dq = u_dq + self.compensator.u_comp
            A = transition_matrix(w, self.Ts, "exact")
            lam = A @ (self.L @ self.i_dq + self.psi_r) + self.Ts * u_dq
            i_pred = self.L_inv @ (lam - self.psi_r)
        self._omega_prev = omega
        if s is None:
            self.i_dq = i_pred
            self._i_ab = np.array(inverse_park(theta, self.i_dq[0], self.i_dq[1]))
            return Estimate(i_ab=self._i_ab, ok=False, info={"i_dq": self.i_dq, "phase": None})
        c_s = phase_row(theta, s)
        y = float(meas.i_abc[s])
        e = y - float(c_s @ i_pred)
        self.i_dq = i_pred + self.gain * c_s * e
        self.compensator.update(e, c_s)
        self._i_ab = np.array(inverse_park(theta, self.i_dq[0], self.i_dq[1]))
        return Estimate(
            i_ab=self._i_ab,
            info={"i_dq": self.i_dq.copy(), "phase": s, "e": e, "u_comp": self.compensator.u_comp.copy()},
        )


#: option -> (default, one-line description); the defaults need only the nameplate parameters.
OPTIONS: dict[str, tuple[Any, str]] = {
    "bandwidth": (1000.0, "output-injection bandwidth f_o [Hz]: gain l = 1 - exp(-2 pi f_o Ts)"),
    "gain": (None, "output-injection gain l in (0, 2), overrides bandwidth"),
    "phase": (None, "sensed phase 'a', 'b' or 'c'; None: the lowest-index sensed phase"),
    "comp_bandwidth": (400.0, "PI offset compensation bandwidth [Hz], 0 disables it"),
    "inverter_dv": (0.0, "inverter voltage error (T_i/T_sw) V_dc + V_on to compensate [V], 0: none"),
    "inverter_band": (0.1, "current band of the inverter error's sign [A]"),
    "comp_damping": (1.0, "PI offset compensation damping"),
}


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> LinearCurrentObserver:
    """The linear one-sensor current observer for ``motor`` sampled every ``Ts`` seconds."""
    who = "linear-observer"
    Ts = check_motor(who, motor, Ts)
    o = check_options(options, OPTIONS, who)
    if o["gain"] is None:
        f_o = check_number(who, "bandwidth", o["bandwidth"], low=0.0, strict=True)
        gain = 1.0 - math.exp(-2.0 * math.pi * f_o * Ts)
    else:
        gain = check_number(who, "gain", o["gain"], low=0.0, high=2.0, strict=True)
        if gain == 2.0:
            raise ConfigError(f"{who}: gain = 2.0: expected a number in (0, 2)")
    f_c = check_number(who, "comp_bandwidth", o["comp_bandwidth"], low=0.0, high=0.1 / Ts)
    zeta = check_number(who, "comp_damping", o["comp_damping"], low=0.0, strict=True)
    gains = CompensatorGains.from_bandwidth(0.5 * (motor.L_d + motor.L_q), f_c, zeta)
    return LinearCurrentObserver(
        motor, Ts, gain=gain, phase=check_phase(who, o["phase"]), gains=gains, inverter=check_inverter(who, o)
    )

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

import numpy as np

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import (
    InverterModel,
    check_motor_and_Ts,
    clarke_currents,
    config_from_options,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.pll import ERRORS as PLL_ERRORS
from mhe_drive.estimators.pll import QuadraturePLL
from mhe_drive.signals import inverse_park, park


@dataclass(frozen=True)
class AFObserverConfig:
    """Options of the ``af-observer`` estimator.

    Attributes
    ----------
    pll_bandwidth : float
        Q-PLL bandwidth [Hz] (001 uses 20 Hz).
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
    """

    pll_bandwidth: float = 20.0
    comp_bandwidth: float = 5.0
    pll_error: str = "double"
    inverter_dv: float = 0.0
    inverter_band: float = 0.1

    def __post_init__(self) -> None:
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
            ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
            if not (ok and (v > 0 or (zero_ok and v == 0))):
                bound = ">= 0" if zero_ok else "> 0"
                raise ConfigError(f"af-observer option {name} = {v!r}: expected a number {bound} [{unit}]")


class AFObserver:
    """The ``af-observer`` estimator (see the module docstring); build it with :func:`make_estimator`."""

    provides = frozenset({"theta", "omega"})

    def __init__(self, motor: MotorParameters, Ts: float, config: AFObserverConfig) -> None:
        self.Ts = check_motor_and_Ts("af-observer", motor, Ts)
        self.motor = motor
        self.config = config
        w_c = 2.0 * math.pi * config.comp_bandwidth
        if w_c * self.Ts > 0.5:
            raise ConfigError(
                f"af-observer option comp_bandwidth = {config.comp_bandwidth} Hz is too high for Ts"
            )
        self.K_p = math.sqrt(2.0) * w_c
        self.K_i = w_c * w_c
        self.pll = QuadraturePLL(self.Ts, config.pll_bandwidth, config.pll_error)
        self.inverter = InverterModel(dv=float(config.inverter_dv), i_band=float(config.inverter_band))
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start at angle ``theta0`` [rad] and speed ``omega0`` [rad/s] with zero current."""
        psi_f = self.motor.psi_f
        self.lambda_s = np.array([psi_f * math.cos(theta0), psi_f * math.sin(theta0)])
        self.comp_I = np.zeros(2)
        self.u_comp = np.zeros(2)
        self.i_prev: np.ndarray | None = None
        self.pll.reset(theta0, omega0)

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` and return the angle and speed at ``t_k``."""
        m, Ts = self.motor, self.Ts
        i_ab, valid = clarke_currents(meas.i_abc)
        if not valid:
            i_ab = self.i_prev if self.i_prev is not None else np.zeros(2)
        if self.i_prev is not None:
            v = np.asarray(meas.v_ab_prev, dtype=float)
            if self.inverter.dv > 0.0:
                v = v + self.inverter.error_ab(0.5 * (self.i_prev + i_ab))
            self.lambda_s = self.lambda_s + Ts * (v - m.R * 0.5 * (self.i_prev + i_ab) + self.u_comp)
        self.i_prev = i_ab
        lam_a = self.lambda_s - m.L_q * i_ab
        theta, omega = self.pll.update(float(lam_a[0]) / m.L_q, float(lam_a[1]) / m.L_q)
        i_d, i_q = park(theta, i_ab[0], i_ab[1])
        lam_d, lam_q = m.L_d * i_d + m.psi_f, m.L_q * i_q
        lam_cm = np.array(inverse_park(theta, lam_d, lam_q))
        err = lam_cm - self.lambda_s
        self.comp_I = self.comp_I + Ts * self.K_i * err
        self.u_comp = self.K_p * err + self.comp_I
        return Estimate(theta=theta, omega=omega, info={"lambda_a": lam_a})


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> AFObserver:
    """The ``af-observer`` estimator for ``motor`` sampled every ``Ts`` seconds.

    Options are the fields of :class:`AFObserverConfig`; an unknown one raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    return AFObserver(motor, Ts, config_from_options("af-observer", AFObserverConfig, options))

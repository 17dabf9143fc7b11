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
    check_phase_count,
    clarke_currents,
    config_from_options,
    currents_absurd,
    short_circuit_current,
)
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.pll import ERRORS as PLL_ERRORS
from mhe_drive.estimators.pll import FluxCircleFit, LockMonitor, QuadraturePLL
from mhe_drive.signals import inverse_park, park, wrap_to_pi

#: a reading beyond this multiple of the short-circuit current is absurd; a flux beyond this
#: multiple of ``psi_f`` has diverged
ABSURD = 100.0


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
    acquisition : bool
        Flying start and ``pi``-lock correction (module docstring); ``False``: paper 001's
        observer as printed, started wherever :meth:`AFObserver.reset` puts it.
    """

    pll_bandwidth: float = 20.0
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
        self.fit = FluxCircleFit(self.Ts, motor.R, motor.L_q)
        self.monitor = LockMonitor(self.Ts)
        self.i_limit = ABSURD * short_circuit_current(motor)
        self._checked = False
        #: below this speed [rad/s] neither the pi correction nor re-acquisition acts
        self.omega_low = 10.0 * motor.R / motor.L_q
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start at angle ``theta0`` [rad] and speed ``omega0`` [rad/s] with zero current;
        with ``acquisition``, ``theta0 = omega0 = 0`` (no knowledge) starts the flying start."""
        psi_f = self.motor.psi_f
        self.lambda_s = np.array([psi_f * math.cos(theta0), psi_f * math.sin(theta0)])
        self.comp_I = np.zeros(2)
        self.u_comp = np.zeros(2)
        self.i_prev: np.ndarray | None = None
        self.pll.reset(theta0, omega0)
        self.monitor.reset()
        self.acquiring = self.config.acquisition and theta0 == 0.0 and omega0 == 0.0
        if self.acquiring:
            self.fit.reset(self.lambda_s)

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` and return the angle and speed at ``t_k``."""
        if not self._checked:
            check_phase_count("af-observer", meas)
            self._checked = True
        i_ab, valid = clarke_currents(meas.i_abc)
        rejected = valid and currents_absurd(i_ab, self.i_limit)
        if rejected or not valid:
            i_ab = self.i_prev if self.i_prev is not None else np.zeros(2)
        v = np.asarray(meas.v_ab_prev, dtype=float)
        if self.inverter.dv > 0.0 and self.i_prev is not None:
            v = v + self.inverter.error_ab(0.5 * (self.i_prev + i_ab))
        if self.acquiring:
            theta, omega, info = self._acquire(i_ab, v)
        else:
            theta, omega, info = self._track(i_ab, v)
        if not (np.all(np.isfinite(self.lambda_s)) and math.isfinite(theta) and math.isfinite(omega)
                and float(np.abs(self.lambda_s).max()) <= ABSURD * self.motor.psi_f):  # fmt: skip
            self.reset()
            return Estimate(theta=0.0, omega=0.0, ok=False, info={"locked": False, "reset": True})
        return Estimate(theta=theta, omega=omega, ok=not rejected, info=info)

    def _nominal_flux(self, i_ab: np.ndarray, theta: float) -> float:
        """``|lambda_a| = psi_f + (L_d - L_q) i_d`` [Wb] at angle ``theta``."""
        m = self.motor
        i_d = float(i_ab[0]) * math.cos(theta) + float(i_ab[1]) * math.sin(theta)
        return m.psi_f + (m.L_d - m.L_q) * i_d

    def _acquire(self, i_ab: np.ndarray, v: np.ndarray) -> tuple[float, float, dict[str, Any]]:
        """A flying-start sample: the angle of the fitted active flux (:class:`FluxCircleFit`),
        its rotation the speed; hand over to the tracking observer once the fit is done."""
        fit = self.fit
        lam_a = fit.update(i_ab, v)
        theta = math.atan2(float(lam_a[1]), float(lam_a[0]))
        omega = fit.omega
        self.lambda_s = lam_a + self.motor.L_q * i_ab
        self.i_prev = i_ab
        if fit.done(self._nominal_flux(i_ab, theta)):
            self.acquiring = False
            omega = fit.arc_speed()
            self.comp_I = np.zeros(2)
            self.u_comp = np.zeros(2)
            self.pll.reset(float(wrap_to_pi(theta + self.Ts * omega)), omega)
        return theta, omega, {"lambda_a": lam_a, "locked": False, "acquiring": True}

    def _track(self, i_ab: np.ndarray, v: np.ndarray) -> tuple[float, float, dict[str, Any]]:
        """A sample of the observer of the module docstring, with the lock status and, with
        ``acquisition``, the ``pi``-lock correction and re-acquisition when the flux is lost."""
        m, Ts = self.motor, self.Ts
        if self.i_prev is not None:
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
        locked, flip, lost = self.monitor.update(
            float(lam_a[0]), float(lam_a[1]), theta, m.psi_f + (m.L_d - m.L_q) * i_d
        )
        info: dict[str, Any] = {"lambda_a": lam_a, "locked": locked}
        if abs(self.pll.omega_I) < self.omega_low:  # the flux's direction is not observable
            return theta, omega, info
        if self.config.acquisition and flip:
            self.pll.state[0] = wrap_to_pi(self.pll.state[0] + math.pi)
            info["pi_corrected"] = True
        elif self.config.acquisition and lost:
            self.acquiring = True
            self.fit.reset(self.lambda_s)
            info["reacquire"] = True
        return theta, omega, info


def make_estimator(motor: MotorParameters, Ts: float, **options: Any) -> AFObserver:
    """The ``af-observer`` estimator for ``motor`` sampled every ``Ts`` seconds.

    Options are the fields of :class:`AFObserverConfig`; an unknown one raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones.
    """
    return AFObserver(motor, Ts, config_from_options("af-observer", AFObserverConfig, options))

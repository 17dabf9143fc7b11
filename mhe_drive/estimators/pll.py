r"""Normalized quadrature PLL on an active-flux vector (paper 001 eq. 8-9).

The active-flux states ``x_3 = |psi| cos(theta)``, ``x_4 = |psi| sin(theta)`` give the error
(001 eq. 8 as corrected in docs/papers.md — the paper prints ``x_2^2`` for ``x_3^2``)

    e = (2 x_3 x_4 cos(2 th) - sin(2 th) (x_3^2 - x_4^2)) / (x_3^2 + x_4^2) = sin(2 (theta - th)),

independent of the flux magnitude and of the direction of rotation. A PI controller on the
error gives the speed and its integral the angle. Small-signal ``e ~ 2 (theta - th)``; the
PI acts on ``e / 2`` so that the closed loop is exactly 001 eq. 9,

    th / theta = (s K_p + K_i) / (s^2 + s K_p + K_i),   K_p = sqrt(2) w_b,  K_i = w_b^2,

poles at ``(-1 +- j) w_b / sqrt(2)``; ``w_b = 2 pi f_b`` the bandwidth. The double angle
makes the loop lock at ``theta`` or ``theta + pi``: it must start within 90 electrical
degrees of the true angle, and an error beyond 90 degrees (near zero speed, where the flux
estimate is least reliable) makes it slip to ``theta + pi``, after which a sensorless drive
runs with the torque reversed. The double angle is what makes a PLL on a back-EMF vector
indifferent to the reversal of the EMF with the speed; an active-flux vector does not
reverse, so ``error = "single"`` offers the unambiguous error

    e = (x_4 cos(th) - x_3 sin(th)) / sqrt(x_3^2 + x_4^2) = sin(theta - th)

with the same gains (small-signal ``e ~ theta - th``, the same closed loop 001 eq. 9).

Discrete form (sample period ``Ts``, forward Euler on the integrators)::

    e_k = sin(2 (theta_k - th_k)) / 2       (or sin(theta_k - th_k) for error = "single")
    omega_k = omega_I,k + K_p e_k,   omega_I,k+1 = omega_I,k + Ts K_i e_k
    th_{k+1} = th_k + Ts omega_k

The estimate at ``t_k`` is ``(th_k, omega_k)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mhe_drive.errors import ParameterError
from mhe_drive.signals import wrap_to_pi_jit

ERRORS = ("double", "single")


@numba.njit(cache=True)
def pll_error_single(x3: float, x4: float, theta_hat: float) -> float:
    """Unambiguous error ``sin(theta - theta_hat)`` of an active-flux vector, 0 for a zero vector."""
    mag = math.hypot(x3, x4)
    if not mag > 0.0:
        return 0.0
    return (x4 * math.cos(theta_hat) - x3 * math.sin(theta_hat)) / mag


@numba.njit(cache=True)
def pll_error(x3: float, x4: float, theta_hat: float) -> float:
    """Normalized Q-PLL error ``sin(2 (theta - theta_hat))`` of 001 eq. 8 (corrected), 0 for a zero vector."""
    mag2 = x3 * x3 + x4 * x4
    if not mag2 > 0.0:
        return 0.0
    c2, s2 = math.cos(2.0 * theta_hat), math.sin(2.0 * theta_hat)
    return (2.0 * x3 * x4 * c2 - s2 * (x3 * x3 - x4 * x4)) / mag2


@numba.njit(cache=True)
def pll_step(
    state: np.ndarray, x3: float, x4: float, K_p: float, K_i: float, Ts: float, single: bool
) -> tuple[float, float]:
    """One sample of the discrete Q-PLL (module docstring) on ``state = [th, omega_I, omega]``
    (updated in place); returns ``(theta_k, omega_k)`` [rad, rad/s]."""
    theta_k = state[0]
    if single:
        e = pll_error_single(x3, x4, theta_k)
    else:
        e = 0.5 * pll_error(x3, x4, theta_k)
    omega_k = state[1] + K_p * e
    state[1] += Ts * K_i * e
    state[2] = omega_k
    state[0] = wrap_to_pi_jit(theta_k + Ts * omega_k)
    return theta_k, omega_k


class QuadraturePLL:
    """The Q-PLL of 001 eq. 8-9 (see the module docstring).

    Parameters
    ----------
    Ts
        Sample period [s].
    bandwidth
        ``f_b`` [Hz]; ``w_b = 2 pi f_b``, ``K_p = sqrt(2) w_b``, ``K_i = w_b^2``.
    error
        ``"double"`` (001 eq. 8) or ``"single"`` (see the module docstring).
    """

    def __init__(self, Ts: float, bandwidth: float, error: str = "double") -> None:
        if error not in ERRORS:
            raise ParameterError(f"QuadraturePLL.error must be one of {ERRORS}, got {error!r}")
        for name, value in (("Ts", Ts), ("bandwidth", bandwidth)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"QuadraturePLL.{name} must be a finite number > 0, got {value!r}")
        w_b = 2.0 * math.pi * bandwidth
        if w_b * Ts > 0.5:
            raise ParameterError(
                f"QuadraturePLL.bandwidth = {bandwidth} Hz is too high for Ts = {Ts} s"
                " (need 2 pi bandwidth Ts <= 0.5)"
            )
        self.Ts = float(Ts)
        self.bandwidth = float(bandwidth)
        self.error = error
        self.K_p = math.sqrt(2.0) * w_b
        self.K_i = w_b * w_b
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start at angle ``theta0`` [rad] and speed ``omega0`` [rad/s]."""
        #: ``[th, omega_I, omega]``: the next angle, the speed integrator, the last speed
        self.state = np.array([float(theta0), float(omega0), float(omega0)])

    @property
    def theta(self) -> float:
        """Angle estimate of the next sample [rad]."""
        return float(self.state[0])

    @property
    def omega_I(self) -> float:
        """Integrator of the speed [rad/s]."""
        return float(self.state[1])

    @property
    def omega(self) -> float:
        """Speed estimate of the last sample [rad/s]."""
        return float(self.state[2])

    def update(self, x3: float, x4: float) -> tuple[float, float]:
        """Process the flux vector of sample ``k``; return ``(theta_k, omega_k)`` [rad, rad/s].

        The angle is wrapped to ``[-pi, pi)``.
        """
        return pll_step(self.state, x3, x4, self.K_p, self.K_i, self.Ts, self.error == "single")

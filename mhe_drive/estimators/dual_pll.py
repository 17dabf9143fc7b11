r"""Dual-PLL output filter of direct position and speed estimates (paper 002 Fig. 3, eq. 12-13).

Direct estimation delivers an independent angle ``theta*`` and speed ``omega*`` every sample,
so two loops can share the work (002 section III-C):

- speed loop: the speed feed-forward ``omega*`` is low-passed with bandwidth ``k3``, and a
  slow PLL (gain ``k2 << k1``) on ``theta*`` removes the offset between that speed and the
  position increment::

      d omega_lp/dt = k3 (omega* - omega_lp)
      d theta_2/dt  = omega_lp + k2 (theta* - theta_2) =: omega_f   (eq. 13: omega_f/omega* ~ k3/(s + k3))

- position loop: a fast PLL with the filtered speed as feed-forward::

      d theta_f/dt  = omega_f + k1 (theta* - theta_f)               (eq. 12: theta_f/theta* = k1/(s + k1))

The paper's tuning: ``k1 = 2 pi f_bw``, ``k2 = 1e-2 k1``, ``k3 = k1`` with ``f_bw = 1 kHz``.

Discretization (sample period ``Ts``): each first-order correction uses the zero-order-hold
equivalent gain ``g = 1 - exp(-k Ts)``, so the discrete loop keeps the continuous time
constant ``1/k`` and stays stable for any ``k Ts``; angle errors are wrapped to
``[-pi, pi)`` (:func:`mhe_drive.signals.wrap_to_pi`). Units: rad (electrical), rad/s (electrical), s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mhe_drive.errors import ParameterError
from mhe_drive.signals import wrap_to_pi


@dataclass(frozen=True)
class DualPLLParameters:
    """Gains of the dual PLL (002 Fig. 3).

    Attributes
    ----------
    f_bw : float
        Position-loop bandwidth [Hz]; ``k1 = 2 pi f_bw`` [1/s].
    k2_ratio : float
        ``k2 / k1``, slow speed-offset loop (the paper: 1e-2).
    k3_ratio : float
        ``k3 / k1``, speed feed-forward low-pass (the paper: 1).
    """

    f_bw: float = 1000.0
    k2_ratio: float = 1e-2
    k3_ratio: float = 1.0

    def __post_init__(self) -> None:
        for name in ("f_bw", "k2_ratio", "k3_ratio"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ParameterError(f"DualPLLParameters.{name} must be a finite number > 0, got {value!r}")
            if value <= 0:
                raise ParameterError(f"DualPLLParameters.{name} must be > 0, got {value!r}")

    @property
    def k1(self) -> float:
        """Position-loop gain ``2 pi f_bw`` [1/s]."""
        return 2.0 * math.pi * self.f_bw

    @property
    def k2(self) -> float:
        """Speed-offset loop gain [1/s]."""
        return self.k2_ratio * self.k1

    @property
    def k3(self) -> float:
        """Speed feed-forward low-pass bandwidth [1/s]."""
        return self.k3_ratio * self.k1


class DualPLL:
    """Stateful dual PLL stepped once per sample (see the module docstring).

    Parameters
    ----------
    params : DualPLLParameters
        Gains.
    Ts : float
        Sample period [s].
    """

    def __init__(self, params: DualPLLParameters, Ts: float) -> None:
        if isinstance(Ts, bool) or not isinstance(Ts, int | float) or not (math.isfinite(Ts) and Ts > 0):
            raise ParameterError(f"Ts must be a finite number > 0, got {Ts!r}")
        self.params = params
        self.Ts = float(Ts)
        self._g1 = -math.expm1(-params.k1 * Ts)
        self._g2 = -math.expm1(-params.k2 * Ts)
        self._g3 = -math.expm1(-params.k3 * Ts)
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start locked on ``theta0`` [rad] at ``omega0`` [rad/s]."""
        self.theta_f = wrap_to_pi(theta0)
        self.theta_2 = self.theta_f
        self.omega_lp = float(omega0)
        self.omega_f = float(omega0)

    def update(self, theta_raw: float, omega_raw: float) -> tuple[float, float]:
        """Take the raw estimates of this sample; return ``(theta_f, omega_f)`` [rad, rad/s]."""
        Ts = self.Ts
        self.omega_lp += self._g3 * (omega_raw - self.omega_lp)
        pred_2 = self.theta_2 + Ts * self.omega_lp
        e_2 = wrap_to_pi(theta_raw - pred_2)
        self.theta_2 = wrap_to_pi(pred_2 + self._g2 * e_2)
        self.omega_f = self.omega_lp + self._g2 * e_2 / Ts
        pred = self.theta_f + Ts * self.omega_f
        self.theta_f = wrap_to_pi(pred + self._g1 * wrap_to_pi(theta_raw - pred))
        return self.theta_f, self.omega_f

    def coast(self) -> tuple[float, float]:
        """A sample without a raw estimate: both angles advance by ``Ts omega_f``, no correction.

        (Feeding the loop its own prediction instead would let the speed-offset loop
        integrate its own correction.)
        """
        self.theta_2 = wrap_to_pi(self.theta_2 + self.Ts * self.omega_f)
        self.theta_f = wrap_to_pi(self.theta_f + self.Ts * self.omega_f)
        return self.theta_f, self.omega_f

    def offset(self, d_theta: float, d_omega: float) -> tuple[float, float]:
        """Shift the filter outputs by an error (002 Fig. 6 tests); return the shifted outputs."""
        self.theta_f = wrap_to_pi(self.theta_f + d_theta)
        self.omega_lp += d_omega
        self.omega_f += d_omega
        return self.theta_f, self.omega_f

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

The module also holds the direct estimator's three output filters behind one interface
(``reset``, ``update``, ``coast``, ``offset``, ``theta``, ``omega``): :class:`PassThrough`,
:class:`FIROutput` (002 eq. 7-11) and :class:`PLLOutput` (this dual PLL), and the lock
status that supervises them (:class:`LockMonitor`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from formulations.fir import BoundedFIRFilter, FIRFilter
from mhe_drive.errors import ConfigError, ParameterError
from mhe_drive.signals import wrap_to_pi
from solvers import InvalidSettingsError, SolverSettings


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


# -- the direct estimator's output filters behind one interface ---------------------------------


class PassThrough:
    """No output filter: the output is the raw estimate."""

    def __init__(self, Ts: float) -> None:
        self.Ts = Ts

    def reset(self, theta0: float, omega0: float) -> None:
        self.theta, self.omega = wrap_to_pi(theta0), float(omega0)

    def update(self, theta: float, omega: float) -> tuple[float, float, bool]:
        self.theta, self.omega = theta, omega
        return theta, omega, True

    def offset(self, d_theta: float, d_omega: float) -> tuple[float, float]:
        self.theta, self.omega = wrap_to_pi(self.theta + d_theta), self.omega + d_omega
        return self.theta, self.omega

    def coast(self) -> tuple[float, float, bool]:
        return self.update(wrap_to_pi(self.theta + self.Ts * self.omega), self.omega)


class FIROutput:
    """FIR least-squares output filter over the last ``N + 1`` raw estimates (002 eq. 7-11).

    Angles are stored unwrapped (each new angle is placed within pi of the previous one) and
    handed to the fit relative to the newest, so the numbers stay small.
    """

    def __init__(self, fir: FIRFilter, bounded: BoundedFIRFilter | None, Ts: float) -> None:
        self.fir = fir
        self.bounded = bounded
        self.Ts = Ts
        self.theta_buf: deque[float] = deque(maxlen=fir.N + 1)
        self.omega_buf: deque[float] = deque(maxlen=fir.N + 1)

    def reset(self, theta0: float, omega0: float) -> None:
        """Fill the window with the history of a constant-speed motion ending at ``theta0``."""
        self.theta_buf.clear()
        self.omega_buf.clear()
        for j in range(self.fir.N, -1, -1):
            self.theta_buf.appendleft(theta0 - j * self.Ts * omega0)
            self.omega_buf.appendleft(float(omega0))
        self.theta, self.omega = wrap_to_pi(theta0), float(omega0)

    def update(self, theta: float, omega: float) -> tuple[float, float, bool]:
        last = self.theta_buf[0]
        self.theta_buf.appendleft(last + wrap_to_pi(theta - last))
        self.omega_buf.appendleft(omega)
        ref = self.theta_buf[0]
        th = np.fromiter(self.theta_buf, float, len(self.theta_buf)) - ref
        om = np.fromiter(self.omega_buf, float, len(self.omega_buf))
        ok = True
        if self.bounded is None:
            xi = self.fir.fit(th, om)
        else:
            sol = self.bounded.solve(th, om)
            ok = sol.status.ok
            xi = sol.x if ok else np.array([0.0, omega, 0.0])  # failed solve: pass the raw estimate
        if abs(ref) > 64.0 * math.pi:  # rebase the stored angles by whole turns
            shift = 2.0 * math.pi * round(ref / (2.0 * math.pi))
            for j in range(len(self.theta_buf)):
                self.theta_buf[j] -= shift
        self.theta, self.omega = wrap_to_pi(ref + float(xi[2])), float(xi[1])
        return self.theta, self.omega, ok

    def offset(self, d_theta: float, d_omega: float) -> tuple[float, float]:
        for j in range(len(self.theta_buf)):
            self.theta_buf[j] += d_theta
            self.omega_buf[j] += d_omega
        self.theta, self.omega = wrap_to_pi(self.theta + d_theta), self.omega + d_omega
        return self.theta, self.omega

    def coast(self) -> tuple[float, float, bool]:
        """A sample without a direct estimate: the window takes the extrapolated output."""
        return self.update(wrap_to_pi(self.theta + self.Ts * self.omega), self.omega)


class PLLOutput:
    """Dual-PLL output filter (002 Fig. 3)."""

    def __init__(self, pll: DualPLL) -> None:
        self.pll = pll

    def reset(self, theta0: float, omega0: float) -> None:
        self.pll.reset(theta0, omega0)

    def update(self, theta: float, omega: float) -> tuple[float, float, bool]:
        th, om = self.pll.update(theta, omega)
        return th, om, True

    def coast(self) -> tuple[float, float, bool]:
        th, om = self.pll.coast()
        return th, om, True

    def offset(self, d_theta: float, d_omega: float) -> tuple[float, float]:
        return self.pll.offset(d_theta, d_omega)

    @property
    def theta(self) -> float:
        return self.pll.theta_f

    @property
    def omega(self) -> float:
        return self.pll.omega_f


# -- the direct estimator's lock status ---------------------------------------------------------

#: The lock test (:class:`LockMonitor`): EWMA length [samples]; the solution's residual
#: ``c / (2 sigma_v^2)`` below which the estimate counts as locked and above which the
#: coarse search starts; the mean angle innovation [rad] likewise; the least
#: ``rho / sigma_v``; the longest polarity block [s].
LOCK_SAMPLES = 20
LOCK_COST, LOST_COST = 1.5, 3.0
LOCK_INNOVATION, LOST_INNOVATION = 0.25, 0.6
LOCK_RHO = 2.0
POLARITY_BLOCK = 0.1


class LockMonitor:
    r"""Lock status from the estimator's own residuals, and the polarity check.

    Per sample (EWMA over ``LOCK_SAMPLES``): the residual at Newton's solution
    ``c / (2 sigma_v^2)`` (002 eq. 2, capped at 100; two equations in two unknowns fit
    exactly at the minimum, so a residual well above the noise is a wrong local minimum or a
    failed solve), the angle innovation ``|theta_raw - theta_pred|`` against the output
    filter's prediction, the robustness factor ``rho / sigma_v`` (002 section III-A: the
    angle error of one sample is about ``pi sigma_v / rho``) and the fraction of samples with
    a Newton solution. Polarity: the residual of every sample is the same at
    ``(theta + pi, -omega)`` as at ``(theta, omega)``, only the motion tells them apart; over
    a block in which the estimated speed integrates to ``|B| = |sum omega Ts| >= pi/4``, the
    estimated angle must have advanced by ``A ~ B``. ``A B < 0`` is the other polarity
    (flip); ``A ~ B`` confirms it.
    """

    def __init__(self, sigma_v: float, Ts: float) -> None:
        self.sigma_v, self.Ts = sigma_v, Ts
        self.g = 1.0 / LOCK_SAMPLES
        self.reset(known=False)

    def reset(self, known: bool) -> None:
        """``known``: start locked (a given start state) or from no knowledge (on the lock
        limits, neither locked nor lost until the samples say which)."""
        if known:
            self.cost, self.innovation, self.rho, self.solved = 0.0, 0.0, 100.0, 1.0
        else:
            self.cost, self.innovation, self.rho, self.solved = LOCK_COST, LOCK_INNOVATION, 0.0, 0.5
        self.polarity_known = known
        self.block_a = self.block_b = 0.0
        self.block_n = 0
        self.theta_prev = math.nan

    @property
    def consistent(self) -> bool:
        """Residual, innovation, robustness and solved fraction all within the lock limits."""
        good = self.cost < LOCK_COST and self.innovation < LOCK_INNOVATION
        return good and self.rho > LOCK_RHO and self.solved > 0.5

    @property
    def lost(self) -> bool:
        """Residual or innovation beyond the lost limits, or most samples unsolved."""
        return self.cost >= LOST_COST or self.innovation >= LOST_INNOVATION or self.solved < 0.25

    def update(self, cost: float, innovation: float, rho: float, solved: bool) -> None:
        """Take one sample's solution cost [V^2], innovation [rad], ``rho`` [V] and success."""
        g, sv = self.g, self.sigma_v
        x = cost / (2.0 * sv * sv) if math.isfinite(cost) else 100.0
        self.cost += g * (min(x, 100.0) - self.cost)
        self.innovation += g * (min(abs(innovation), math.pi) - self.innovation)
        self.rho += g * (min(rho / sv, 100.0) - self.rho)
        self.solved += g * (float(solved) - self.solved)

    def polarity(self, theta: float, omega: float) -> bool:
        """Take the filtered output; True when it has the wrong polarity (flip it)."""
        if math.isfinite(self.theta_prev):
            self.block_a += math.remainder(theta - self.theta_prev, 2.0 * math.pi)
            self.block_b += omega * self.Ts
            self.block_n += 1
        self.theta_prev = theta
        a, b = self.block_a, self.block_b
        if abs(b) < 0.25 * math.pi and self.block_n * self.Ts < POLARITY_BLOCK:
            return False
        flip = abs(b) >= 0.25 * math.pi and a * b < 0.0
        if abs(b) >= 0.25 * math.pi and abs(a - b) < 0.5 * abs(b):
            self.polarity_known = True
        self.block_a = self.block_b = 0.0
        self.block_n = 0
        if flip:
            self.theta_prev = math.nan
        return flip


OutputFilter = PassThrough | FIROutput | PLLOutput


def make_output_filter(
    kind: str,
    Ts: float,
    *,
    fir_N: int,
    bounds: tuple[float, float] | None,
    solver: str,
    settings: SolverSettings,
    pll: DualPLLParameters,
) -> OutputFilter:
    """The output filter ``kind`` (``"none"``, ``"fir"``, ``"dual-pll"``); ``bounds`` =
    ``(alpha_max, omega_max)`` makes the FIR the bounded QP fit (None: the closed form)."""
    if kind == "none":
        return PassThrough(Ts)
    if kind == "dual-pll":
        return PLLOutput(DualPLL(pll, Ts))
    bounded = None
    if bounds is not None:
        try:
            bounded = BoundedFIRFilter(
                fir_N, Ts, alpha_max=bounds[0], omega_max=bounds[1], solver=solver, settings=settings
            )
        except InvalidSettingsError as exc:
            raise ConfigError(f"solver_settings: {exc}") from exc
    return FIROutput(FIRFilter(fir_N, Ts), bounded, Ts)

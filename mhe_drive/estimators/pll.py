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
from mhe_drive.signals import clarke_jit, wrap_to_pi_jit

ERRORS = ("double", "single")
#: the nameplate rule of the active-flux estimators' ``pll_bandwidth`` (:func:`default_bandwidth`)
BANDWIDTH_MAX, BANDWIDTH_TS = 100.0, 1.0 / 40.0


def default_bandwidth(Ts: float) -> float:
    """The default Q-PLL bandwidth [Hz] of ``mhe`` and ``af-observer`` at the sample period
    ``Ts`` [s]: ``f_b = min(100 Hz, 1 / (40 Ts))``.

    The lag of the PLL behind a constant electrical acceleration ``a`` is ``a / w_b^2``
    (the loop 001 eq. 9 is type 2), so ``f_b`` must be high for a drive that reaches rated
    speed in a fraction of a second; above it the flux-angle ripple of the voltage model
    (uncompensated inverter error, sensor noise through ``L_q i``) passes into the angle.
    100 Hz is where the family of docs/defaults.md is best for the MHE (its angle error
    grows again at 0.02 / Ts, i.e. 320-400 Hz at 16-20 kHz); ``1 / (40 Ts)``
    (``w_b Ts <= 0.16``) keeps the forward-Euler loop near its continuous poles at slow
    sampling.
    """
    return min(BANDWIDTH_MAX, BANDWIDTH_TS / Ts)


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
        #: ``[th, omega_I, omega]``: the next angle, the speed integrator, the last speed (kept
        #: for the PLL's life: a compiled step shares it)
        self.state = np.zeros(3)
        self.reset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Start at angle ``theta0`` [rad] and speed ``omega0`` [rad/s]."""
        self.state[:] = (float(theta0), float(omega0), float(omega0))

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


# -- acquisition (flying start) and lock status ------------------------------------------------


def givens_row(R: list[list[float]], d: list[float], row: list[float], t: float) -> None:
    """Take the row ``[row | t]`` into the upper-triangular square-root information ``[R | d]``
    (3 columns): three Givens rotations, each zeroing ``row[k]`` against ``R[k][k]``, which
    stays ``>= 0``; afterwards ``[R | d]^T [R | d]`` has gained ``[row | t]^T [row | t]``.

    Written out so that the exported C (``mhe_drive/export/c/pll.c``, ``givens_row``) does the
    same operations in the same order, and the flying start's fit is the same to the last bit
    in both.
    """
    for k in range(3):
        a, b = R[k][k], row[k]
        h = math.sqrt(a * a + b * b)
        if h > 0.0:
            c, s = a / h, b / h
            for j in range(k, 3):
                rk, rj = R[k][j], row[j]
                R[k][j] = c * rk + s * rj
                row[j] = c * rj - s * rk
            dk = d[k]
            d[k] = c * dk + s * t
            t = c * t - s * dk


class FluxCircleFit:
    r"""Flying start: the active flux of a turning machine from the voltage model alone.

    The voltage model integrated from an unknown start, ``p = int (v - R i) dt - L_q i``
    (trapezoidal current, ``v`` the interval's voltage), is the active flux plus an unknown
    constant: ``p = lambda_a + c``. A PM machine's active flux lies on the d axis with the
    magnitude ``|lambda_a| = psi_f + (L_d - L_q) i_d``, so at speed ``p`` runs on a circle of
    that radius around ``c``. The circle is fitted by linear least squares (Kasa),
    ``|p|^2 = (r^2 - |c|^2) + 2 p . c``, with exponential forgetting (time constant ``tau``).
    Then ``lambda_a = p - c`` gives the angle ``atan2`` without the ``pi`` ambiguity of the
    double-angle error (``psi_f > 0`` fixes the sign), and its rotation per sample the speed
    ``omega = atan2(q_{k-1} x q_k, q_{k-1} . q_k) / Ts`` (both about the newest centre,
    ``q_j = p_j - c_k``; first-order filtered at ``1 / tau_w``). The fit is ``done`` when the
    arc spans enough (the smaller principal spread of ``p`` is at least ``spread`` times the
    nominal radius: about 120 degrees of arc), the fitted radius is within ``radius_tol`` of
    the nominal one and at least ``n_min`` samples (2 ms, 20 at least) are in.

    The least squares are kept in square-root information form: the rows ``[1, p_x, p_y |
    |p|^2]``, weighted by the forgetting, are reduced by Givens rotations to a triangular
    ``[R | d]`` (:func:`givens_row`), never forming the normal equations. That squares no
    condition number, so the fit of a short arc is as good in single precision (the exported
    C's float build) as the normal equations were in double. With the constant column first,
    ``R[0][0]^2`` is the forgetting weight ``w`` and the trailing 2x2 block of ``R`` is the
    square root of ``w`` times the points' covariance, the spread :meth:`done` tests, without
    cancellation.
    """

    def __init__(self, Ts: float, R: float, L_q: float, tau: float = 0.1, tau_w: float = 1e-3) -> None:
        self.Ts, self.R, self.L_q = float(Ts), float(R), float(L_q)
        self.sqrt_forget = math.exp(-0.5 * Ts / tau)
        self.alpha_w = 1.0 - math.exp(-Ts / tau_w)
        self.spread, self.radius_tol = 0.1, 0.1
        self.n_min = max(20, round(2e-3 / Ts))
        self.reset(np.zeros(2))

    def reset(self, lambda_s0: np.ndarray) -> None:
        """Start the voltage-model integral at ``lambda_s0`` [Wb] and forget the fit."""
        self.lambda_s = np.asarray(lambda_s0, dtype=float).copy()
        self.Rf = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        self.d = [0.0, 0.0, 0.0]
        self.center: np.ndarray = np.zeros(2)
        self.radius = 0.0
        self.p_prev: np.ndarray | None = None
        self.history = np.zeros((self.n_min, 2))
        self.i_prev: np.ndarray | None = None
        self.omega = 0.0
        self.n = 0

    def _refit(self) -> None:
        """The centre and radius from ``[R | d]`` where the fit is determined (the
        determinant of the normal matrix above ``1e-12 w^3 m^2``, ``m`` its largest diagonal
        entry of the point coordinates)."""
        R, d = self.Rf, self.d
        w = R[0][0] * R[0][0]
        m_x = R[0][1] * R[0][1] + R[1][1] * R[1][1]
        m_y = R[0][2] * R[0][2] + R[1][2] * R[1][2] + R[2][2] * R[2][2]
        m = max(m_x, m_y, 1e-30)
        g = R[0][0] * R[1][1] * R[2][2]
        if g * g > 1e-12 * (w * w * w) * (m * m):
            u2 = d[2] / R[2][2]
            u1 = (d[1] - R[1][2] * u2) / R[1][1]
            u0 = (d[0] - R[0][1] * u1 - R[0][2] * u2) / R[0][0]
            c0, c1 = 0.5 * u1, 0.5 * u2
            self.center = np.array([c0, c1])
            self.radius = math.sqrt(max(u0 + (c0 * c0 + c1 * c1), 0.0))

    def update(self, i_ab: np.ndarray, v_prev: np.ndarray) -> np.ndarray:
        """Take sample ``k`` (currents [A], the voltage of the interval that ended [V]); return
        the active-flux estimate ``lambda_a = p - c`` [Wb]."""
        if self.i_prev is not None:
            self.lambda_s += self.Ts * (v_prev - self.R * 0.5 * (self.i_prev + i_ab))
        self.i_prev = i_ab.copy()
        p = self.lambda_s - self.L_q * i_ab
        p0, p1 = float(p[0]), float(p[1])
        f = self.sqrt_forget
        for k in range(3):
            self.d[k] *= f
            for j in range(k, 3):
                self.Rf[k][j] *= f
        givens_row(self.Rf, self.d, [1.0, p0, p1], p0 * p0 + p1 * p1)
        self.n += 1
        if self.n >= 3:
            self._refit()
        q = p - self.center
        if self.p_prev is not None:
            qp = self.p_prev - self.center
            rate = math.atan2(qp[0] * q[1] - qp[1] * q[0], qp[0] * q[0] + qp[1] * q[1]) / self.Ts
            self.omega += self.alpha_w * (rate - self.omega) if self.n > 2 else rate - self.omega
        self.p_prev = p
        self.history[self.n % self.history.shape[0]] = p
        return q

    def arc_speed(self) -> float:
        """The mean rotation rate [rad/s] about the newest centre over the last ``n_min``
        samples: the speed handed over to the PLL, free of the filter's lag."""
        n_min = self.history.shape[0]
        m = min(self.n, n_min)
        if m <= 1:
            return self.omega
        c0, c1 = float(self.center[0]), float(self.center[1])
        turn = 0.0
        for j in range(self.n - m + 1, self.n):
            a, b = self.history[j % n_min], self.history[(j + 1) % n_min]
            a0, a1, b0, b1 = float(a[0]) - c0, float(a[1]) - c1, float(b[0]) - c0, float(b[1]) - c1
            turn += math.atan2(a0 * b1 - a1 * b0, a0 * b0 + a1 * b1)
        return turn / ((m - 1) * self.Ts)

    def done(self, radius_nominal: float) -> bool:
        """Whether the fit can be trusted: the arc spans enough and the radius is the nominal
        ``|lambda_a|`` [Wb] within ``radius_tol``."""
        if self.n < self.n_min or not radius_nominal > 0.0:
            return False
        R = self.Rf
        w = R[0][0] * R[0][0]
        cxx, cxy = R[1][1] * R[1][1] / w, R[1][1] * R[1][2] / w
        cyy = (R[1][2] * R[1][2] + R[2][2] * R[2][2]) / w
        lam_min = 0.5 * (cxx + cyy) - math.sqrt(0.25 * ((cxx - cyy) * (cxx - cyy)) + cxy * cxy)
        spread_ok = lam_min >= (self.spread * radius_nominal) ** 2
        return spread_ok and abs(self.radius / radius_nominal - 1.0) <= self.radius_tol


#: bits of the status word of :func:`lock_step` and of the estimators' compiled steps
LOCKED, FLIP, LOST = 1, 2, 4


@numba.njit(cache=True)
def monitor_step(mon: np.ndarray, par: np.ndarray, x3: float, x4: float, theta: float, x_nom: float) -> int:
    """One sample of :class:`LockMonitor` on its state ``mon = [rho_err, sin_err, count_pi,
    count_lost]`` (updated in place) with ``par = [alpha, n_pi, n_lost, rho_tol, sin_tol]``;
    returns the bits ``LOCKED | FLIP | LOST`` of this sample."""
    mag = math.hypot(x3, x4)
    if not (mag > 0.0 and x_nom > 0.0):
        mon[3] += 1.0
        return LOST if mon[3] >= par[2] else 0
    c, s = math.cos(theta), math.sin(theta)
    cos_e, sin_e = (x3 * c + x4 * s) / mag, (x4 * c - x3 * s) / mag
    rho = mag / x_nom
    mon[0] += par[0] * (abs(rho - 1.0) - mon[0])
    mon[1] += par[0] * (abs(sin_e) - mon[1])
    mon[2] = mon[2] + 1.0 if (cos_e < 0.0 and rho > 0.5) else 0.0
    bits = 0
    if mon[2] >= par[1]:
        bits |= FLIP
        mon[2] = 0.0
    mon[3] = mon[3] + 1.0 if not 0.5 <= rho <= 2.0 else 0.0
    if mon[3] >= par[2]:
        bits |= LOST
    if cos_e > 0.0 and mon[0] < par[3] and mon[1] < par[4]:
        bits |= LOCKED
    return bits


@numba.njit(cache=True)
def lock_step(
    mon: np.ndarray, par: np.ndarray, pll_state: np.ndarray, x3: float, x4: float, theta: float,
    x_nom: float, omega_low: float, correct: bool,
) -> int:  # fmt: skip
    """:func:`monitor_step`, then the estimators' response: with ``correct`` and the PLL's
    integrator ``|omega_I| >= omega_low`` (below it the flux's direction is not observable), a
    ``pi`` lock turns the PLL's next angle ``pll_state[0]`` by ``pi`` (the ``FLIP`` bit stays
    set) and a lost flux, unless flipped, leaves ``LOST`` set for the caller to re-acquire;
    otherwise both bits are cleared. Returns the status bits."""
    bits = monitor_step(mon, par, x3, x4, theta, x_nom)
    if not correct or abs(pll_state[1]) < omega_low:
        return bits & LOCKED
    if bits & FLIP:
        pll_state[0] = wrap_to_pi_jit(pll_state[0] + math.pi)
        return bits & (LOCKED | FLIP)
    return bits


class LockMonitor:
    r"""Lock status and ``pi``-lock detection of a Q-PLL on an active-flux vector.

    Per sample, from the flux vector ``x = (x_3, x_4)`` and the PLL's angle ``th``: the
    magnitude ratio ``rho = |x| / x_nom`` (``x_nom`` the nameplate's active flux in the
    vector's units) and the alignment ``cos(angle(x) - th)``, ``sin(angle(x) - th)``. Both
    ``|rho - 1|`` and ``|sin|`` are first-order filtered (time constant ``tau``). Locked:
    aligned (``cos > 0``), ``|rho - 1|`` filtered below ``rho_tol`` and ``|sin|`` filtered
    below ``sin_tol``. A ``pi`` lock, the flux pointing against the PLL angle (``cos < 0``
    with ``rho > 1/2``) on ``n_pi`` consecutive samples, is reported once (``flip``) and the
    count restarts; the caller turns the PLL by ``pi``. Lost: ``rho`` outside
    ``[1/2, 2]`` on ``n_lost`` consecutive samples.
    """

    def __init__(self, Ts: float, tau: float = 5e-3, pi_time: float = 2e-3, lost_time: float = 10e-3) -> None:
        self.alpha = 1.0 - math.exp(-Ts / tau)
        self.n_pi = max(3, round(pi_time / Ts))
        self.n_lost = max(3, round(lost_time / Ts))
        self.rho_tol, self.sin_tol = 0.15, math.sin(math.radians(10.0))
        #: ``[alpha, n_pi, n_lost, rho_tol, sin_tol]`` for :func:`monitor_step`
        self.par = np.array([self.alpha, self.n_pi, self.n_lost, self.rho_tol, self.sin_tol], dtype=float)
        #: ``[rho_err, sin_err, count_pi, count_lost]``
        self.state = np.zeros(4)
        self.reset()

    def reset(self) -> None:
        self.state[:] = (1.0, 1.0, 0.0, 0.0)
        self.locked = False

    def update(self, x3: float, x4: float, theta: float, x_nom: float) -> tuple[bool, bool, bool]:
        """``(locked, flip, lost)`` of this sample (class docstring)."""
        bits = monitor_step(self.state, self.par, float(x3), float(x4), float(theta), float(x_nom))
        self.locked = bool(bits & LOCKED)
        return self.locked, bool(bits & FLIP), bool(bits & LOST)


# -- the readings ------------------------------------------------------------------------------

#: codes of :func:`sensed_currents`
CURRENTS_OK, CURRENTS_MISSING, CURRENTS_ABSURD = 0, 1, 2


@numba.njit(cache=True)
def sensed_currents(i_abc: np.ndarray, limit: float, i_ab: np.ndarray) -> int:
    """The alpha-beta currents [A] of phase readings with NaN for unsensed phases, written to
    ``i_ab``: two sensed phases are completed by ``i_a + i_b + i_c = 0`` (as
    :func:`~mhe_drive.estimators._common.clarke_currents`). Returns ``CURRENTS_MISSING`` (and
    ``i_ab = 0``) for fewer than two sensed phases, ``CURRENTS_ABSURD`` when a component is
    non-finite or beyond ``limit`` [A], else ``CURRENTS_OK``."""
    a, b, c = i_abc[0], i_abc[1], i_abc[2]
    na, nb, nc = math.isnan(a), math.isnan(b), math.isnan(c)
    if int(na) + int(nb) + int(nc) > 1:
        i_ab[0] = 0.0
        i_ab[1] = 0.0
        return CURRENTS_MISSING
    if na:
        a = -b - c
    elif nb:
        b = -a - c
    elif nc:
        c = -a - b
    i_ab[0], i_ab[1] = clarke_jit(a, b, c)
    if not (abs(i_ab[0]) <= limit and abs(i_ab[1]) <= limit):
        return CURRENTS_ABSURD
    return CURRENTS_OK

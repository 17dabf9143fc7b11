r"""Direct position and speed estimation: the per-sample nonlinear least squares of paper 002.

Model (002 eq. 4-5) in the stationary frame, linear flux map::

    lambda_ab(theta, i_ab) = P(theta)' (L P(theta) i_ab + psi_r)
                           = (L_S I + L_D Qm(2 theta)) i_ab + psi_f [cos theta, sin theta]

with ``L_S = (L_d + L_q)/2``, ``L_D = (L_d - L_q)/2``, ``Qm(a) = [[cos a, sin a], [sin a, -cos a]]``
(the paper's ``Pbar(2 theta)``). Its time derivative at constant speed ``omega`` equals the
compensated voltage ``v_bar = v - R i - dv``, so the residual (002 eq. 6) is::

    r(theta, omega) = (L_S I + L_D Qm(2 theta)) di_ab + 2 L_D omega Qm'(2 theta) i_ab
                      + omega psi_f [-sin theta, cos theta] - v_bar            [V]

with ``Qm'(a) = dQm/da = [[-sin a, cos a], [cos a, sin a]]`` (``Qm'' = -Qm``, ``Qm''' = -Qm'``).

Unknowns are normalized (002 section II-C): ``z = [theta / Theta, omega / Omega]`` with
``Theta = pi`` and ``Omega`` a base speed [rad/s, electrical]. The cost is ``c(z) = r' r``
(002 eq. 2) [V^2], its gradient ``2 J' r`` and Hessian ``2 (J' J + sum_i r_i Hess r_i)``,
``J = dr/dz``. Newton's method is invariant under the scaling of ``z``, so ``Omega`` changes
only the meaning of the stopping tolerance and the scale of the robustness factor
``rho = sqrt(lambda_min(Hess c)) / 2`` (002 section III-A): a linearized estimation error
obeys ``||z_err|| <= ||w|| / rho`` for a disturbance ``w`` [V] in the residual.

Everything here takes plain numbers and arrays (SI units); the stateful estimator with the
selective and output filters lives in :mod:`mhe_drive.estimators.direct`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from formulations._checks import positive
from solvers.errors import InvalidProblemError

#: A 2-vector of the residual's inputs: an array of shape (2,) or a pair of floats.
Pair = np.ndarray | tuple[float, float]
THETA_BASE = math.pi  #: position normalization ``Theta`` (002 section II-C) [rad]
HESSIANS = ("exact", "gauss-newton", "hybrid")


@dataclass(frozen=True)
class DirectModel:
    """Parameters of the residual (002 eq. 6).

    Attributes
    ----------
    L_d, L_q : float
        d- and q-axis inductances [H].
    psi_f : float
        Permanent-magnet flux linkage [Wb].
    Omega : float
        Base speed of the normalization ``z_2 = omega / Omega`` [rad/s, electrical].
    """

    L_d: float
    L_q: float
    psi_f: float
    Omega: float

    def __post_init__(self) -> None:
        for name in ("L_d", "L_q", "psi_f", "Omega"):
            positive(f"DirectModel.{name}", getattr(self, name))

    @property
    def L_S(self) -> float:
        """Sum inductance ``(L_d + L_q) / 2`` [H]."""
        return 0.5 * (self.L_d + self.L_q)

    @property
    def L_D(self) -> float:
        """Difference inductance ``(L_d - L_q) / 2`` [H]."""
        return 0.5 * (self.L_d - self.L_q)

    def normalize(self, theta: float, omega: float) -> tuple[float, float]:
        """``(theta, omega)`` [rad, rad/s] -> ``z = (theta / pi, omega / Omega)``."""
        return theta / THETA_BASE, omega / self.Omega

    def denormalize(self, z1: float, z2: float) -> tuple[float, float]:
        """``z`` -> ``(theta, omega)`` [rad, rad/s]."""
        return z1 * THETA_BASE, z2 * self.Omega


@dataclass(frozen=True)
class CostDerivatives:
    """Residual, cost and its derivatives at one point ``z``.

    Attributes
    ----------
    r : ndarray, shape (2,)
        Residual (002 eq. 6) [V].
    J : ndarray, shape (2, 2)
        ``dr/dz`` [V per normalized unit], columns ``d/dz_1``, ``d/dz_2``.
    cost : float
        ``c = r' r`` [V^2].
    grad : ndarray, shape (2,)
        ``dc/dz = 2 J' r``.
    hess : ndarray, shape (2, 2)
        ``d^2 c/dz^2 = 2 (J' J + sum_i r_i d^2 r_i/dz^2)``.
    hess_gn : ndarray, shape (2, 2)
        Gauss-Newton Hessian ``2 J' J``: the Hessian of the cost of the residual linearized
        at ``z`` (the one 002's error bound ``||z_err|| <= ||w|| / rho`` is derived from).
    """

    r: np.ndarray
    J: np.ndarray
    cost: float
    grad: np.ndarray
    hess: np.ndarray
    hess_gn: np.ndarray


def _terms(
    model: DirectModel, theta: float, omega: float, i_ab: Pair, di_ab: Pair, v_bar: Pair
) -> tuple[float, ...]:
    """Residual and its theta/omega partial derivatives, all as scalars (the hot path)."""
    L_S, L_D, psi = model.L_S, model.L_D, model.psi_f
    ia, ib = float(i_ab[0]), float(i_ab[1])
    da, db = float(di_ab[0]), float(di_ab[1])
    c1, s1 = math.cos(theta), math.sin(theta)
    c2, s2 = math.cos(2.0 * theta), math.sin(2.0 * theta)
    # Qm(2th) x and Qm'(2th) x for x = di and x = i
    Qd_a, Qd_b = c2 * da + s2 * db, s2 * da - c2 * db
    Qi_a, Qi_b = c2 * ia + s2 * ib, s2 * ia - c2 * ib
    Pd_a, Pd_b = -s2 * da + c2 * db, c2 * da + s2 * db
    Pi_a, Pi_b = -s2 * ia + c2 * ib, c2 * ia + s2 * ib
    r_a = L_S * da + L_D * Qd_a + 2.0 * L_D * omega * Pi_a - omega * psi * s1 - float(v_bar[0])
    r_b = L_S * db + L_D * Qd_b + 2.0 * L_D * omega * Pi_b + omega * psi * c1 - float(v_bar[1])
    # first derivatives
    rt_a = 2.0 * L_D * Pd_a - 4.0 * L_D * omega * Qi_a - omega * psi * c1
    rt_b = 2.0 * L_D * Pd_b - 4.0 * L_D * omega * Qi_b - omega * psi * s1
    rw_a = 2.0 * L_D * Pi_a - psi * s1
    rw_b = 2.0 * L_D * Pi_b + psi * c1
    # second derivatives (d^2 r / d omega^2 = 0)
    rtt_a = -4.0 * L_D * Qd_a - 8.0 * L_D * omega * Pi_a + omega * psi * s1
    rtt_b = -4.0 * L_D * Qd_b - 8.0 * L_D * omega * Pi_b - omega * psi * c1
    rtw_a = -4.0 * L_D * Qi_a - psi * c1
    rtw_b = -4.0 * L_D * Qi_b - psi * s1
    return r_a, r_b, rt_a, rt_b, rw_a, rw_b, rtt_a, rtt_b, rtw_a, rtw_b


def residual(
    model: DirectModel, theta: float, omega: float, i_ab: np.ndarray, di_ab: np.ndarray, v_bar: np.ndarray
) -> np.ndarray:
    r"""Residual of the dynamic model (002 eq. 6).

    Parameters
    ----------
    model
        Inductances, flux and normalization.
    theta, omega
        Candidate electrical angle [rad] and speed [rad/s].
    i_ab, di_ab, v_bar
        Current [A], its time derivative [A/s] and the compensated voltage [V], alpha-beta.

    Returns
    -------
    ndarray, shape (2,)
        ``(L_S I + L_D Qm(2 th)) di + 2 L_D w Qm'(2 th) i + w psi_f [-sin th, cos th] - v_bar`` [V].
    """
    t = _terms(model, theta, omega, i_ab, di_ab, v_bar)
    return np.array([t[0], t[1]])


def _derivatives_at(
    model: DirectModel,
    z1: float,
    z2: float,
    i_ab: Pair,
    di_ab: Pair,
    v_bar: Pair,
    exact: bool = True,
) -> tuple[float, float, float, float, float, float, float, float]:
    """``(r_a, r_b, g1, g2, h11, h12, h22, cost)`` in normalized units, as scalars.

    ``exact=False`` drops the second-order residual terms: ``h = 2 J'J`` (Gauss-Newton).
    """
    Th, Om = THETA_BASE, model.Omega
    r_a, r_b, rt_a, rt_b, rw_a, rw_b, rtt_a, rtt_b, rtw_a, rtw_b = _terms(
        model, z1 * Th, z2 * Om, i_ab, di_ab, v_bar
    )
    J11, J21 = rt_a * Th, rt_b * Th
    J12, J22 = rw_a * Om, rw_b * Om
    g1 = 2.0 * (J11 * r_a + J21 * r_b)
    g2 = 2.0 * (J12 * r_a + J22 * r_b)
    h11 = J11 * J11 + J21 * J21
    h12 = J11 * J12 + J21 * J22
    if exact:
        h11 += Th * Th * (r_a * rtt_a + r_b * rtt_b)
        h12 += Th * Om * (r_a * rtw_a + r_b * rtw_b)
    h11 *= 2.0
    h12 *= 2.0
    h22 = 2.0 * (J12 * J12 + J22 * J22)
    cost = r_a * r_a + r_b * r_b
    return r_a, r_b, g1, g2, h11, h12, h22, cost


def cost_derivatives(
    model: DirectModel, z: np.ndarray, i_ab: np.ndarray, di_ab: np.ndarray, v_bar: np.ndarray
) -> CostDerivatives:
    r"""Residual, Jacobian, cost ``c = r'r``, analytic gradient and Hessian at normalized ``z``.

    Parameters
    ----------
    model
        Inductances, flux and normalization.
    z : array_like, shape (2,)
        ``[theta / pi, omega / Omega]``.
    i_ab, di_ab, v_bar
        Current [A], current derivative [A/s], compensated voltage [V] (alpha-beta).

    Returns
    -------
    CostDerivatives
        ``grad = 2 J'r`` and ``hess = 2 (J'J + sum_i r_i d^2 r_i/dz^2)`` (002 eq. 2, 6).
    """
    z1, z2 = float(z[0]), float(z[1])
    Th, Om = THETA_BASE, model.Omega
    t = _terms(model, z1 * Th, z2 * Om, i_ab, di_ab, v_bar)
    r_a, r_b, rt_a, rt_b, rw_a, rw_b = t[:6]
    J = np.array([[rt_a * Th, rw_a * Om], [rt_b * Th, rw_b * Om]])
    _, _, g1, g2, h11, h12, h22, cost = _derivatives_at(model, z1, z2, i_ab, di_ab, v_bar)
    return CostDerivatives(
        r=np.array([r_a, r_b]),
        J=J,
        cost=cost,
        grad=np.array([g1, g2]),
        hess=np.array([[h11, h12], [h12, h22]]),
        hess_gn=2.0 * J.T @ J,
    )


def lambda_min_2x2(h11: float, h12: float, h22: float) -> float:
    """Smallest eigenvalue of the symmetric matrix ``[[h11, h12], [h12, h22]]`` (closed form)."""
    mean = 0.5 * (h11 + h22)
    return mean - math.hypot(0.5 * (h11 - h22), h12)


def robustness_factor(hess: np.ndarray) -> float:
    r"""Robustness factor ``rho = sqrt(lambda_min(Hess c)) / 2`` (002 section III-A).

    Zero when the Hessian is not positive definite (the cost is not strictly convex there).
    Units: V per normalized unit of ``z``.
    """
    H = np.asarray(hess, dtype=float)
    if H.shape != (2, 2):
        raise InvalidProblemError(f"hess must have shape (2, 2), got {H.shape}")
    m = lambda_min_2x2(float(H[0, 0]), 0.5 * float(H[0, 1] + H[1, 0]), float(H[1, 1]))
    return 0.5 * math.sqrt(m) if m > 0.0 else 0.0


class NewtonStatus(enum.Enum):
    """Outcome of :func:`solve_newton`."""

    CONVERGED = "converged"  #: ``||grad c|| <= eps``
    MAX_ITER = "max_iter"  #: ``M`` Newton steps taken; the last iterate is returned
    NOT_CONVEX = "not_convex"  #: a Hessian was not positive definite; the guess is returned
    OUT_OF_DOMAIN = "out_of_domain"  #: the solution left the search domain; the guess is returned


@dataclass(frozen=True)
class NewtonSettings:
    """Settings of the Newton solver (002 section II-C).

    Attributes
    ----------
    max_iter : int
        Iteration cap ``M`` (the paper: 1..5).
    eps : float
        Stopping tolerance on ``||grad c||`` [V^2 per normalized unit] (the paper: 1e-5..1e-2).
    step : float
        Step size ``gamma`` in ``z <- z - gamma H^-1 grad c``, ``0 < gamma <= 1``.
    hessian : {"exact", "gauss-newton", "hybrid"}
        ``H`` of the step, the eigenvalue check and the robustness factor: the exact Hessian
        of ``c``; its Gauss-Newton part ``2 J'J`` (positive semidefinite by construction, so
        the check passes almost always); or "hybrid": the exact Hessian, but at an iterate
        where it is not positive definite the Gauss-Newton step is taken instead of giving
        up, while the returned point must still pass the exact check (a guess far from the
        minimum then still reaches it; a point where the cost is not convex is still
        rejected).
    theta_domain, omega_domain : float
        Search domain ``D`` of 002 eq. 2 around the guess: a solution with
        ``|theta - theta_g| > theta_domain`` [rad] or ``|omega - omega_g| > omega_domain``
        [rad/s] is discarded and the guess returned (``inf``: no domain). At standstill the
        model cannot tell ``theta`` from ``theta + pi`` (both give the same residual at
        ``omega = 0``); a domain narrower than ``pi/2`` keeps one noisy sample from jumping
        to the other minimum.
    """

    max_iter: int = 5
    eps: float = 1e-4
    step: float = 1.0
    hessian: str = "exact"
    theta_domain: float = math.inf
    omega_domain: float = math.inf

    def __post_init__(self) -> None:
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise InvalidProblemError(f"NewtonSettings.max_iter must be an int >= 1, got {self.max_iter!r}")
        positive("NewtonSettings.eps", self.eps)
        step = positive("NewtonSettings.step", self.step)
        if step > 1.0:
            raise InvalidProblemError(f"NewtonSettings.step must be in (0, 1], got {self.step!r}")
        for name in ("theta_domain", "omega_domain"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise InvalidProblemError(f"NewtonSettings.{name} must be > 0 (inf: none), got {value!r}")
        if self.hessian not in HESSIANS:
            raise InvalidProblemError(
                f"NewtonSettings.hessian must be one of {HESSIANS}, got {self.hessian!r}"
            )


@dataclass(frozen=True)
class NewtonResult:
    """Result of :func:`solve_newton`.

    Attributes
    ----------
    theta, omega : float
        Estimate [rad, rad/s]; the guess when ``status`` is ``NOT_CONVEX`` or
        ``OUT_OF_DOMAIN``. ``theta`` is not wrapped.
    status : NewtonStatus
    iterations : int
        Newton steps taken.
    rho : float
        Robustness factor at the returned point (0 when the guess is returned).
    cost : float
        ``c = r'r`` at the returned point [V^2].
    grad_norm : float
        ``||grad c||`` at the returned point.
    cost_guess : float
        ``c`` at the guess [V^2]: the prediction residual an estimator's lock test uses.
    """

    theta: float
    omega: float
    status: NewtonStatus
    iterations: int
    rho: float
    cost: float
    grad_norm: float
    cost_guess: float = math.nan


def solve_newton(
    model: DirectModel, theta_g: float, omega_g: float,
    i_ab: Pair, di_ab: Pair, v_bar: Pair,
    settings: NewtonSettings | None = None,
) -> NewtonResult:  # fmt: skip
    r"""Minimize ``c = ||r||^2`` (002 eq. 2, 6) by Newton's method from the guess.

    ``z <- z - gamma H_c^-1 grad c`` from ``z_g = (theta_g / pi, omega_g / Omega)``, at most
    ``M`` steps, stopping when ``||grad c|| <= eps``; ``H_c`` is the exact Hessian or its
    Gauss-Newton part (``settings.hessian``). Every Hessian is checked (closed-form
    eigenvalue of the 2x2 matrix): when one is not positive definite the guess is returned
    with status ``NOT_CONVEX`` (002: "the solver returns the initial guess"); so is a solution
    outside the search domain around the guess (``OUT_OF_DOMAIN``). The robustness factor is
    evaluated at the returned point (0 when the guess is returned).

    Parameters
    ----------
    model
        Inductances, flux and normalization.
    theta_g, omega_g
        Guess [rad, rad/s], e.g. the previous estimate extrapolated by one sample.
    i_ab, di_ab, v_bar
        Current [A], current derivative [A/s], compensated voltage [V] (alpha-beta).
    settings
        Iteration cap, tolerance, step size. The result's ``cost_guess`` is ``c`` at the guess.
    """
    s = NewtonSettings() if settings is None else settings
    z1_g, z2_g = model.normalize(theta_g, omega_g)
    z1, z2 = z1_g, z2_g
    exact = s.hessian != "gauss-newton"
    n, cost0 = 0, math.nan
    while True:
        _, _, g1, g2, h11, h12, h22, cost = _derivatives_at(model, z1, z2, i_ab, di_ab, v_bar, exact)
        cost0 = cost if n == 0 else cost0
        grad_norm = math.hypot(g1, g2)
        lam = lambda_min_2x2(h11, h12, h22)
        final = grad_norm <= s.eps or n == s.max_iter
        if not lam > 0.0 and not final and s.hessian == "hybrid":
            # an iterate where the cost is not convex: take the Gauss-Newton step instead
            _, _, _, _, h11, h12, h22, _ = _derivatives_at(model, z1, z2, i_ab, di_ab, v_bar, False)
            lam = lambda_min_2x2(h11, h12, h22)
        if not (lam > 0.0 and h11 * h22 > h12 * h12):  # also catches NaN and a zero determinant
            _, _, g1, g2, _, _, _, cost_g = _derivatives_at(model, z1_g, z2_g, i_ab, di_ab, v_bar, exact)
            status = NewtonStatus.NOT_CONVEX
            return NewtonResult(theta_g, omega_g, status, n, 0.0, cost_g, math.hypot(g1, g2), cost0)
        if final:
            status = NewtonStatus.CONVERGED if grad_norm <= s.eps else NewtonStatus.MAX_ITER
            theta, omega = model.denormalize(z1, z2)
            if abs(theta - theta_g) > s.theta_domain or abs(omega - omega_g) > s.omega_domain:
                _, _, g1, g2, _, _, _, cost_g = _derivatives_at(model, z1_g, z2_g, i_ab, di_ab, v_bar, exact)
                status = NewtonStatus.OUT_OF_DOMAIN
                return NewtonResult(theta_g, omega_g, status, n, 0.0, cost_g, math.hypot(g1, g2), cost0)
            return NewtonResult(theta, omega, status, n, 0.5 * math.sqrt(lam), cost, grad_norm, cost0)
        det = h11 * h22 - h12 * h12
        z1 -= s.step * (h22 * g1 - h12 * g2) / det
        z2 -= s.step * (h11 * g2 - h12 * g1) / det
        n += 1


def coarse_search(
    model: DirectModel,
    i_ab: Pair,
    di_ab: Pair,
    v_bar: Pair,
    shift: np.ndarray | None = None,
    n_grid: int = 36,
) -> tuple[float, float, float]:
    r"""Global minimum of ``c = sum_j r_j' r_j`` (002 eq. 2, 6) over the angle, by a grid.

    ``i_ab``, ``di_ab``, ``v_bar`` hold one sample (shape ``(2,)``) or ``K`` samples (shape
    ``(K, 2)``, newest first) taken at the angles ``theta - shift_j`` [rad] (``shift``, shape
    ``(K,)``, e.g. ``omega j Ts``; default 0) with one speed. The residual is affine in the
    speed, ``r_j = a_j(theta) + omega b_j(theta)`` with
    ``a_j = (L_S I + L_D Qm(2 theta_j)) di_j - v_bar_j`` and
    ``b_j = 2 L_D Qm'(2 theta_j) i_j + psi_f [-sin theta_j, cos theta_j]``, so for each angle
    the best speed is ``omega* = -sum a'b / sum b'b`` and the concentrated cost
    ``sum a'a - (sum a'b)^2 / sum b'b``. One sample (two equations) fits almost any angle
    with its own speed; several samples at one speed carry the injection's saliency
    information at standstill. As ``a(theta + pi) = a(theta)`` and
    ``b(theta + pi) = -b(theta)``, ``(theta + pi, -omega*)`` fits exactly as well as
    ``(theta, omega*)``: the grid covers ``[0, pi)`` (``n_grid`` angles) and the caller picks
    the polarity. Returns ``(theta, omega*, c)`` at the best grid angle [rad, rad/s, V^2].
    """
    I, D, V = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (i_ab, di_ab, v_bar))
    sh = np.zeros(I.shape[0]) if shift is None else np.asarray(shift, dtype=float)
    th = (np.arange(n_grid) * (math.pi / n_grid))[:, None] - sh[None, :]  # (n_grid, K)
    c1, s1, c2, s2 = np.cos(th), np.sin(th), np.cos(2.0 * th), np.sin(2.0 * th)
    L_S, L_D, psi = model.L_S, model.L_D, model.psi_f
    ia, ib, da, db = I[:, 0], I[:, 1], D[:, 0], D[:, 1]
    a_a = L_S * da + L_D * (c2 * da + s2 * db) - V[:, 0]
    a_b = L_S * db + L_D * (s2 * da - c2 * db) - V[:, 1]
    b_a = 2.0 * L_D * (-s2 * ia + c2 * ib) - psi * s1
    b_b = 2.0 * L_D * (c2 * ia + s2 * ib) + psi * c1
    ab = np.sum(a_a * b_a + a_b * b_b, axis=1)
    bb = np.maximum(np.sum(b_a * b_a + b_b * b_b, axis=1), 1e-300)
    cost = np.sum(a_a * a_a + a_b * a_b, axis=1) - ab * ab / bb
    j = int(np.argmin(cost))
    return float(th[j, 0] + sh[0]), float(-ab[j] / bb[j]), float(cost[j])

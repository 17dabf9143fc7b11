r"""Identifiability and convexity of the virtual-flux observer problem (paper 000, section IV).

The determinant of the Jacobian ``J_h`` of the two residuals (000 Theorem 1) and its zero
set (Corollary 1, eq. 21), ``J_h``, its condition number and the cost's Hessian on grids of
``(theta, omega)`` for a :class:`~formulations.virtual_flux.VirtualFluxModel` (Theorems 2-5,
Fig. 4). Notation as in :mod:`formulations.virtual_flux`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from formulations._checks import check_phase
from formulations.virtual_flux import VirtualFluxModel, transition_matrix
from solvers.errors import InvalidProblemError


def det_jacobian(
    theta: ArrayLike,
    omega: ArrayLike,
    *,
    L_d: float,
    L_q: float,
    Ts: float,
    phase: int = 0,
    variable: str = "lambda",
) -> np.ndarray:
    r"""Closed form of ``det J_h`` for the Euler model (000 Theorem 1), vectorized.

    ``theta`` is the angle of the first sample and ``theta+ = theta + Ts omega`` that of the
    second. With ``phi = theta - s 2pi/3``, ``delta = Ts omega`` and ``A = I - delta J =
    [[1, delta], [-delta, 1]]``, the rows of ``J_h = dh/dlambda`` are

        r1 = [cos(phi)/L_d, -sin(phi)/L_q]
        r2 = c_s(theta+)' L^-1 A = [cos(phi+)/L_d + delta sin(phi+)/L_q,
                                    delta cos(phi+)/L_d - sin(phi+)/L_q],   phi+ = phi + delta,

    so that

        det J_h = delta (cos phi cos phi+ / L_d^2 + sin phi sin phi+ / L_q^2)
                  + (sin phi cos phi+ - cos phi sin phi+) / (L_d L_q)
                = delta (cos phi cos phi+ / L_d^2 + sin phi sin phi+ / L_q^2) - sin(delta) / (L_d L_q).

    With ``cos phi cos phi+ = (cos delta + cos(2 phi + delta))/2`` and
    ``sin phi sin phi+ = (cos delta - cos(2 phi + delta))/2``:

        det J_h = [ delta (L_d^2 + L_q^2) cos(delta) - 2 L_d L_q sin(delta)
                    - delta (L_d^2 - L_q^2) cos(2 theta - s 4pi/3 + delta) ] / (2 L_d^2 L_q^2),

    which is 000 Theorem 1's numerator (``a cos x - b sin x = c cos(x + alpha)`` with
    ``a = (L_d^2 + L_q^2) delta``, ``b = 2 L_d L_q``). ``variable = "lambda"`` is the
    derivative with respect to ``lambda_{k-1}`` (this module's decision). With respect to
    ``lambda_k = A lambda_{k-1} + Ts u`` (``variable = "lambda_next"``) the Jacobian is
    ``J_h A^-1`` and the determinant is divided by ``det A = 1 + delta^2`` — the factor
    ``(Ts^2 omega^2 + 1)`` in the paper's printed denominator. Either way it is zero for
    ``omega = 0`` at every angle; for ``L_d = L_q = L`` it is ``(delta cos delta - sin delta)/L^2``
    (divided by ``1 + delta^2``), about ``-delta^3 / (3 L^2)``.
    """
    check_phase(phase)
    th = np.asarray(theta, dtype=float)
    delta = Ts * np.asarray(omega, dtype=float)
    num = (
        delta * (L_d**2 + L_q**2) * np.cos(delta)
        - 2.0 * L_d * L_q * np.sin(delta)
        - delta * (L_d**2 - L_q**2) * np.cos(2.0 * th - phase * 4.0 * np.pi / 3.0 + delta)
    )
    det = num / (2.0 * L_d**2 * L_q**2)
    if variable == "lambda":
        return det
    if variable == "lambda_next":
        return det / (1.0 + delta**2)
    raise InvalidProblemError(f"variable = {variable!r}: allowed values are ['lambda', 'lambda_next']")


def singular_positions(omega: float, *, L_d: float, L_q: float, Ts: float, phase: int = 0) -> np.ndarray:
    r"""The four angles per electrical period where ``det J_h = 0`` (000 Corollary 1, eq. 21).

    ``theta_1 = (arccos x + s 4pi/3 - Ts omega)/2``, ``theta_2 = theta_1 + pi``,
    ``theta_3 = (2pi - arccos x + s 4pi/3 - Ts omega)/2``, ``theta_4 = theta_3 + pi``, with
    ``x = [(L_d^2 + L_q^2) delta cos delta - 2 L_d L_q sin delta] / ((L_d^2 - L_q^2) delta)``
    (the paper's ``c_SigmaDelta cos(Ts omega + alpha) / (2 L_Sigma L_Delta Ts omega)``),
    returned sorted in ``[0, 2pi)`` [rad]. Empty when ``omega = 0`` (every angle is singular),
    when ``L_d = L_q`` (none is) or when ``|x| > 1`` (none is).
    """
    check_phase(phase)
    delta = Ts * omega
    if delta == 0.0 or L_d == L_q:
        return np.zeros(0)
    x = ((L_d**2 + L_q**2) * delta * math.cos(delta) - 2.0 * L_d * L_q * math.sin(delta)) / (
        (L_d**2 - L_q**2) * delta
    )
    if abs(x) > 1.0:
        return np.zeros(0)
    a = math.acos(x)
    t1 = 0.5 * (a + phase * 4.0 * math.pi / 3.0 - delta)
    t3 = 0.5 * (2.0 * math.pi - a + phase * 4.0 * math.pi / 3.0 - delta)
    return np.sort(np.mod([t1, t1 + math.pi, t3, t3 + math.pi], 2.0 * math.pi))


def jacobian_grid(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``J_h`` of ``model`` (its transition) at every ``(theta, omega)`` pair of the broadcast
    grid, with ``theta+ = theta + Ts omega``; shape ``broadcast.shape + (2, 2)`` [1/H]."""
    th, om = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(omega, dtype=float))
    out = np.empty(th.shape + (2, 2))
    for idx in np.ndindex(th.shape):
        t, w = float(th[idx]), float(om[idx])
        out[idx] = model.jacobian(t, t + model.Ts * w, w)
    return out


def det_jacobian_extended(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``det J_h`` of ``model`` on the grid from its rows (:meth:`VirtualFluxModel.jacobian`)
    evaluated in ``np.longdouble``, as an independent reference for :func:`det_jacobian`.

    Near the zero set the float64 determinant of float64 rows loses about
    ``eps |r1| |r2| / |det J_h|`` relative accuracy (the rows' rounding alone, before any
    cancellation in the determinant); extended precision (64-bit mantissa on x86-64; equal to
    float64 on platforms without it) moves that floor three decades down. [1/H^2]
    """
    ld = np.longdouble
    th, om = np.broadcast_arrays(np.asarray(theta, dtype=ld), np.asarray(omega, dtype=ld))
    delta = ld(model.Ts) * om
    phi = th - ld(model.phase) * ld(2.0) * ld(np.pi) / ld(3.0)
    inv_d, inv_q = ld(1.0) / ld(model.L_d), ld(1.0) / ld(model.L_q)
    a1, b1 = np.cos(phi) * inv_d, -np.sin(phi) * inv_q  # c_s(theta)' L^-1
    c0, c1 = np.cos(phi + delta) * inv_d, -np.sin(phi + delta) * inv_q  # c_s(theta+)' L^-1
    if model.transition == "euler":  # A = [[1, delta], [-delta, 1]]
        a2, b2 = c0 - delta * c1, delta * c0 + c1
    else:  # A = [[cos delta, sin delta], [-sin delta, cos delta]]
        cd, sd = np.cos(delta), np.sin(delta)
        a2, b2 = c0 * cd - c1 * sd, c0 * sd + c1 * cd
    return np.asarray(a1 * b2 - b1 * a2, dtype=float)


def jacobian_condition(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """2-norm condition number of ``J_h`` on the grid (``inf`` where it is singular)."""
    return np.linalg.cond(jacobian_grid(model, theta, omega))


def hessian_grid(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """Hessian ``2 (J_h' N J_h + rho A'WA)`` of the cost (000 eq. 6, 20) on the grid."""
    Jh = jacobian_grid(model, theta, omega)
    om = np.broadcast_to(np.asarray(omega, dtype=float), Jh.shape[:-2])
    A = np.empty(Jh.shape)
    for idx in np.ndindex(om.shape):
        A[idx] = transition_matrix(float(om[idx]), model.Ts, model.transition)
    AtWA = np.swapaxes(A, -1, -2) @ model.W @ A
    return 2.0 * (np.swapaxes(Jh, -1, -2) @ model.N @ Jh + model.rho * AtWA)


def det_hessian(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``det`` of the cost's Hessian on the grid (000 Fig. 4) [1/H^4]."""
    return np.linalg.det(hessian_grid(model, theta, omega))


def min_hessian_eigenvalue(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """Smallest eigenvalue of the Hessian on the grid: ``> 0`` means strictly convex (000 Theorem 5)."""
    return np.linalg.eigvalsh(hessian_grid(model, theta, omega))[..., 0]

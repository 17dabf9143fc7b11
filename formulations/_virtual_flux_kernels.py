"""Compiled kernels of the virtual-flux observer problem (:mod:`formulations.virtual_flux`).

:func:`step_arrays` builds one sample's ``(G, b, A, d)`` (000 eq. 12, 18-20),
:func:`newton_kernel` runs the paper's damped Newton iteration (000 eq. 22-23) on it and
:func:`stage_arrays` forms its QP as the stage arrays of a one-stage window.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def step_arrays(theta_prev, theta, omega, i_prev, i, u, Ts, phase, L_d, L_q, psi_f, exact):  # fmt: skip
    """``(G, b, A, d)`` of :meth:`formulations.virtual_flux.VirtualFluxModel.step`,
    compiled: ``A`` of :func:`~formulations.virtual_flux.transition_matrix`,
    ``c = c_s(theta)' L^-1`` from :func:`~formulations.virtual_flux.phase_row`,
    ``G = [c_prev; c_now A]``, ``b = [i_prev + c_prev psi_r; i + c_now (psi_r - d)]``,
    ``d = Ts u``."""
    delta = Ts * omega
    A = np.empty((2, 2))
    if exact:
        A[0, 0], A[0, 1], A[1, 0], A[1, 1] = (
            math.cos(delta),
            math.sin(delta),
            -math.sin(delta),
            math.cos(delta),
        )
    else:
        A[0, 0], A[0, 1], A[1, 0], A[1, 1] = 1.0, delta, -delta, 1.0
    shift = phase * 2.0 * math.pi / 3.0
    p0, p1 = math.cos(theta_prev - shift) / L_d, -math.sin(theta_prev - shift) / L_q
    c0, c1 = math.cos(theta - shift) / L_d, -math.sin(theta - shift) / L_q
    d = Ts * u
    G = np.empty((2, 2))
    G[0, 0], G[0, 1] = p0, p1
    G[1, 0], G[1, 1] = c0 * A[0, 0] + c1 * A[1, 0], c0 * A[0, 1] + c1 * A[1, 1]
    b = np.empty(2)
    b[0] = i_prev + p0 * psi_f
    b[1] = i + c0 * (psi_f - d[0]) - c1 * d[1]
    return G, b, A, d


@numba.njit(cache=True)
def newton_kernel(
    G, b, A, d, lambda_g, N, W, rho, x, from_start, gamma, rule, eps, max_iter, max_condition
):  # fmt: skip
    """The iteration of :meth:`formulations.virtual_flux.ObserverStep.newton`, compiled:
    ``H = P``, ``grad = P x + q`` with ``P``, ``q`` of ``ObserverStep.P`` / ``ObserverStep.q``,
    the 2x2 Cholesky factor and eigenvalues written out; ``from_start``: ``x`` is
    ``ObserverStep.start()``. Returns ``(x, A x + d, iterations, converged, gamma)``."""
    if from_start:
        x = np.linalg.solve(A, lambda_g - d)
    GtN = G.T @ N
    AtW = A.T @ W
    P = 2.0 * (GtN @ G + rho * (AtW @ A))
    q = -2.0 * (GtN @ b + rho * (AtW @ (lambda_g - d)))
    p11, p12, p22 = P[0, 0], 0.5 * (P[0, 1] + P[1, 0]), P[1, 1]
    mean = 0.5 * (p11 + p22)
    rad = math.hypot(0.5 * (p11 - p22), p12)
    eig_max = mean + rad
    eig_min = (p11 * p22 - p12 * p12) / eig_max if eig_max > 0.0 else mean - rad
    g_step = min(1.0, 1.0 / eig_max) if rule else gamma
    if not (eig_max > 0.0 and eig_min > eig_max / max_condition):
        return x, A @ x + d, 0, False, g_step
    l11 = math.sqrt(p11)
    l21 = p12 / l11
    l22 = math.sqrt(p22 - l21 * l21)
    tiny = np.finfo(np.float64).tiny
    for j in range(1, max_iter + 1):
        g1 = P[0, 0] * x[0] + P[0, 1] * x[1] + q[0]
        g2 = P[1, 0] * x[0] + P[1, 1] * x[1] + q[1]
        z1 = g1 / l11  # L z = g, then L' s = z
        z2 = (g2 - l21 * z1) / l22
        s2 = z2 / l22
        s1 = (z1 - l21 * s2) / l11
        s1 *= g_step
        s2 *= g_step
        small = s1 * s1 + s2 * s2 <= eps * max(x[0] * x[0] + x[1] * x[1], tiny)
        x = np.array([x[0] - s1, x[1] - s2])
        if small:
            return x, A @ x + d, j, True, g_step
    return x, A @ x + d, max_iter, False, g_step


@numba.njit(cache=True)
def stage_arrays(
    G, b, A, d, lambda_g, Nw, W, rho, L_inv, psi_r, flux_lb, flux_ub, has_flux, cur_lb, cur_ub, has_cur
):  # fmt: skip
    """The one-stage arrays of :meth:`~formulations.virtual_flux.ObserverStep.staged`:
    ``Q (1, 2, 2) = P``, ``q (1, 2)``, ``C (1, nc, 2)``, ``d_lb, d_ub (1, nc)`` (the flux box
    rows ``A``, then the current box rows ``L^-1 A``), new arrays."""
    Q = np.zeros((1, 2, 2))
    q = np.zeros((1, 2))
    NG = np.zeros((2, 2))
    WA = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            for k in range(2):
                NG[i, j] += Nw[i, k] * G[k, j]
                WA[i, j] += W[i, k] * A[k, j]
    r = lambda_g - d
    for i in range(2):
        for j in range(i, 2):
            s = 0.0
            for k in range(2):
                s += G[k, i] * NG[k, j] + rho * A[k, i] * WA[k, j]
            Q[0, i, j] = 2.0 * s
            Q[0, j, i] = 2.0 * s
        s = 0.0
        for k in range(2):
            s += NG[k, i] * b[k] + rho * WA[k, i] * r[k]
        q[0, i] = -2.0 * s
    nc = 2 * (int(has_flux) + int(has_cur))
    C = np.zeros((1, nc, 2))
    d_lb = np.zeros((1, nc))
    d_ub = np.zeros((1, nc))
    row = 0
    if has_flux:
        for i in range(2):
            C[0, row, :] = A[i, :]
            d_lb[0, row] = flux_lb[i] - d[i]
            d_ub[0, row] = flux_ub[i] - d[i]
            row += 1
    if has_cur:
        for i in range(2):
            off = 0.0
            for k in range(2):
                C[0, row, k] = L_inv[i, 0] * A[0, k] + L_inv[i, 1] * A[1, k]
                off += L_inv[i, k] * (d[k] - psi_r[k])
            d_lb[0, row] = cur_lb[i] - off
            d_ub[0, row] = cur_ub[i] - off
            row += 1
    return Q, q, C, d_lb, d_ub

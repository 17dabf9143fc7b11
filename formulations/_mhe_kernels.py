"""Compiled kernels of the MHE window (:mod:`formulations.mhe`, paper 001).

The Kalman prediction and measurement update of the arrival cost (001 eq. 20), one
sample's shift and rewrite of the window's stage arrays, the window's transitions at one
speed (001 eq. 14-15) and the tangent half-planes of the flux lower bound. Every function
works in place on the window's preallocated arrays or returns small new ones.
"""

from __future__ import annotations

import numba
import numpy as np

from formulations.active_flux import luenberger_transition
from solvers._views import as_shape
from solvers.kkt._riccati_kernels import cholesky


@numba.njit(cache=True)
def kalman_predict(F: np.ndarray, c: np.ndarray, x: np.ndarray, P: np.ndarray, Q_w: np.ndarray) -> tuple:
    """``(F x + c, F P F' + Q_w)``: with ``(x, P)`` the filtered pair this is 001 eq. 20
    (:func:`kalman_predict_into` on new arrays)."""
    n = F.shape[0]
    xn = np.empty(n)
    Pn = np.empty((n, n))
    kalman_predict_into(F, c, x, P, Q_w, xn, Pn, np.empty((n, n)))
    return xn, Pn


@numba.njit(cache=True, inline="always")
def kalman_predict_into(F, c, x, P, Q_w, xn, Pn, FP) -> None:  # fmt: skip
    """:func:`kalman_predict` into ``xn (n,)``, ``Pn (n, n)`` with the work array ``FP (n, n)``
    (none of them an input): no allocation in the per-sample path.

    Written as loops over the 4x4 entries: at this size a BLAS call costs more than the
    arithmetic it does.
    """
    n = F.shape[0]
    for i in range(n):
        xn[i] = c[i]
        for j in range(n):
            FP[i, j] = 0.0
    for i in range(n):
        for j in range(n):
            xn[i] += F[i, j] * x[j]
            for k in range(n):
                FP[i, j] += F[i, k] * P[k, j]
    for i in range(n):
        for j in range(n):
            Pn[i, j] = Q_w[i, j]
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += FP[i, k] * F[j, k]
            Pn[i, j] += acc
            if j > i:
                Pn[j, i] = Pn[i, j]


@numba.njit(cache=True)
def kalman_update(xbar: np.ndarray, Pi: np.ndarray, y: np.ndarray, R_v: np.ndarray) -> tuple:
    """Measurement update with ``C = [I_2, 0]`` (:func:`kalman_update_into` on new arrays)."""
    n = Pi.shape[0]
    x = np.empty(n)
    P = np.empty((n, n))
    kalman_update_into(xbar, Pi, y, R_v, x, P, np.empty((n, 2)))
    return x, P


@numba.njit(cache=True, inline="always")
def kalman_update_into(xbar, Pi, y, R_v, x, P, K) -> None:  # fmt: skip
    """Measurement update with ``C = [I_2, 0]``: ``K = Pi C' S^-1``, ``S = C Pi C' + R_v``,
    into ``x (n,)``, ``P (n, n)`` with the gain in the work array ``K (n, >= 2)`` (none of
    them an input).

    ``S`` is 2x2 and symmetric: its inverse is ``[[s22, -s12], [-s12, s11]] / det S``.
    """
    n = Pi.shape[0]
    s11 = Pi[0, 0] + R_v[0, 0]
    s12 = 0.5 * (Pi[0, 1] + Pi[1, 0] + R_v[0, 1] + R_v[1, 0])
    s22 = Pi[1, 1] + R_v[1, 1]
    det = s11 * s22 - s12 * s12
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    for r in range(n):  # K = Pi C' S^-1, Pi C' the first two columns of Pi
        K[r, 0] = Pi[r, 0] * i11 + Pi[r, 1] * i12
        K[r, 1] = Pi[r, 0] * i12 + Pi[r, 1] * i22
    e0, e1 = y[0] - xbar[0], y[1] - xbar[1]
    for r in range(n):
        x[r] = xbar[r] + (K[r, 0] * e0 + K[r, 1] * e1)
    for r in range(n):  # P = Pi - K C Pi, symmetrized
        for j in range(r, n):
            a = Pi[r, j] - K[r, 0] * Pi[0, j] - K[r, 1] * Pi[1, j]
            b = Pi[j, r] - K[j, 0] * Pi[0, r] - K[j, 1] * Pi[1, r]
            P[r, j] = 0.5 * (a + b)
            P[j, r] = P[r, j]


@numba.njit(cache=True)
def spd_inverse(P: np.ndarray) -> np.ndarray:
    """``P^-1`` of a symmetric positive definite ``P`` (:func:`spd_inverse_into` on new
    arrays)."""
    n = P.shape[0]
    out = np.empty((n, n))
    spd_inverse_into(P, out, np.empty((n, n)), np.empty((n, n)))
    return out


@numba.njit(cache=True, inline="always")
def spd_inverse_into(P, out, L, Li) -> None:  # fmt: skip
    """``P^-1`` of a symmetric positive definite ``P`` into ``out`` by its Cholesky factor
    ``L`` (:func:`solvers.kkt._riccati_kernels.cholesky`, the stage factorization of the
    solver): ``L^-1`` column by column (into ``Li``), then ``L^-T L^-1``; LAPACK's ``inv``
    when ``P`` is not numerically positive definite. ``out``, ``L``, ``Li`` are ``(n, n)``,
    none of them ``P``.

    Written out so that the exported C (``mhe_drive/export/c/mhe_window.c``) does the same
    operations in the same order: the arrival cost is then the same to the last bit in both,
    which a window near zero speed, where the MHE amplifies its own rounding, needs for the
    two to stay equal.
    """
    n = P.shape[0]
    if not cholesky(P, L):
        out[:] = np.linalg.inv(P)
        return
    for j in range(n):
        for i in range(n):
            acc = 1.0 if i == j else 0.0
            for k in range(i):
                acc -= L[i, k] * Li[k, j]
            Li[i, j] = acc / L[i, i]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += Li[k, i] * Li[k, j]
            out[i, j] = acc


@numba.njit(cache=True)
def advance_window(
    F_prev, c_prev, M_prev, m_prev, y, valid, first, Q_w, R_v, R_inv, x_filt, P_filt, prior_x, prior_P,
    A, c, Q, q, d_lb, d_ub, y_win, valid_win, v_lb, v_ub, has_v, full, prev1, use_prev1, arrival_scale,
    work, N, n,
):  # fmt: skip
    """One sample of :meth:`formulations.mhe.MHEWindow.advance`, in place: Kalman
    prediction on the arrival model ``x_T = M x_{T-1} + m`` and update (the arrival cost,
    001 eq. 20), shift of the window (stage transition ``F_prev, c_prev``) and rewrite of
    its sample-dependent data. ``work (4, n, n)`` is scratch (no allocation per sample).

    ``N`` is the window's length, ``n`` the state's size: the arrays are seen at the shapes
    they give (:func:`solvers._views.as_shape`), constants where the caller has them as
    such (the compiled sample loop), so that the loops have fixed trip counts."""
    N1 = N + 1
    F_prev, c_prev = as_shape(F_prev, (n, n)), as_shape(c_prev, (n,))
    M_prev, m_prev = as_shape(M_prev, (n, n)), as_shape(m_prev, (n,))
    x_filt, P_filt = as_shape(x_filt, (n,)), as_shape(P_filt, (n, n))
    prior_x, prior_P = as_shape(prior_x, (N1, n)), as_shape(prior_P, (N1, n, n))
    A, c = as_shape(A, (N, n, n)), as_shape(c, (N, n))
    Q, q = as_shape(Q, (N1, n, n)), as_shape(q, (N1, n))
    work = as_shape(work, (4, n, n))
    _shift(prior_x, prior_P, N)
    xbar = prior_x[N]
    Pi = prior_P[N]
    if first:
        _put(xbar, Pi, x_filt, P_filt)
    else:
        kalman_predict_into(M_prev, m_prev, x_filt, P_filt, Q_w, xbar, Pi, work[0])
    if valid:
        kalman_update_into(xbar, Pi, y, R_v, x_filt, P_filt, work[0])
    else:
        _put(x_filt, P_filt, xbar, Pi)
    _shift(c, A, N - 1)
    for i in range(n):
        for j in range(n):
            A[N - 1, i, j] = F_prev[i, j]
        c[N - 1, i] = c_prev[i]
    for k in range(N):
        for i in range(y_win.shape[1]):
            y_win[k, i] = y_win[k + 1, i]
        valid_win[k] = valid_win[k + 1]
    for i in range(y_win.shape[1]):
        y_win[N, i] = y[i]
    valid_win[N] = valid
    _window_costs(Q, q, d_lb, d_ub, y_win, valid_win, R_inv, v_lb, v_ub, has_v)
    if full:
        _arrival_cost(Q, q, prior_P[0], prev1 if use_prev1 else prior_x[0], arrival_scale, work)


@numba.njit(cache=True, inline="always")
def _shift(v, M, steps) -> None:  # fmt: skip
    """``v[k] = v[k + 1]``, ``M[k] = M[k + 1]`` for ``k < steps`` (``v (K, n)``, ``M (K, n, n)``),
    entry by entry: a view per stage costs more than the copy."""
    n = v.shape[1]
    for k in range(steps):
        for i in range(n):
            v[k, i] = v[k + 1, i]
            for j in range(n):
                M[k, i, j] = M[k + 1, i, j]


@numba.njit(cache=True, inline="always")
def _put(x, P, x_src, P_src) -> None:  # fmt: skip
    """``x[:] = x_src``, ``P[:] = P_src`` (``(n,)`` and ``(n, n)``)."""
    n = x.shape[0]
    for i in range(n):
        x[i] = x_src[i]
        for j in range(n):
            P[i, j] = P_src[i, j]


@numba.njit(cache=True, inline="always")
def _window_costs(Q, q, d_lb, d_ub, y_win, valid_win, R_inv, v_lb, v_ub, has_v) -> None:  # fmt: skip
    """The measurement costs ``Q_k, q_k`` of every stage and, with ``has_v``, the voltage rows'
    bounds ``d_lb, d_ub``."""
    for k in range(Q.shape[0]):
        for i in range(Q.shape[1]):
            for j in range(Q.shape[2]):
                Q[k, i, j] = 0.0
            q[k, i] = 0.0
        if valid_win[k]:
            for i in range(2):
                for j in range(2):
                    Q[k, i, j] = R_inv[i, j]
                q[k, i] = -(R_inv[i, 0] * y_win[k, 0] + R_inv[i, 1] * y_win[k, 1])
        if has_v:
            for j in range(2):
                if valid_win[k]:
                    d_lb[k, j] = y_win[k, j] - v_ub[j]
                    d_ub[k, j] = y_win[k, j] - v_lb[j]
                else:
                    d_lb[k, j] = -np.inf
                    d_ub[k, j] = np.inf


@numba.njit(cache=True, inline="always")
def _arrival_cost(Q, q, P0, mean, arrival_scale, work) -> None:  # fmt: skip
    """The arrival cost ``1/2 (x_0 - mean)' Pi^-1 (x_0 - mean)``, ``Pi^-1 = P0^-1 / arrival_scale``
    (symmetrized), added to ``Q_0, q_0``; ``work[1:4]`` scratch."""
    Pi_inv = work[1]
    spd_inverse_into(P0, Pi_inv, work[2], work[3])
    n = Pi_inv.shape[0]
    for i in range(n):
        for j in range(n):
            Pi_inv[i, j] = Pi_inv[i, j] / arrival_scale
    for i in range(n):
        for j in range(n):
            Q[0, i, j] += 0.5 * (Pi_inv[i, j] + Pi_inv[j, i])
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += 0.5 * (Pi_inv[i, j] + Pi_inv[j, i]) * mean[j]
        q[0, i] -= acc


@numba.njit(cache=True)
def restage_at_speed(
    omega, R, L_q, h, terms, kappa, zeta, omega_c, u_win, y_win, valid_win, A, c,
):  # fmt: skip
    """Every stage transition of the window at one speed ``omega`` [rad/s], in place.

    Stage ``k`` (sample ``T-N+k``, ``k = 0..N-1``) becomes ``A_k = A_d - L_k C``,
    ``c_k = B_d u_k + L_k y_k`` (001 eq. 15) with ``A_d, B_d`` (001 eq. 14) and the Luenberger
    gain at ``omega`` for every stage (``L_k = 0`` where ``valid_win[k]`` is False), instead of
    at the speed stored with each sample; ``u_win (N, 2)`` [V], ``y_win (N+1, 2)`` [A],
    ``valid_win (N+1,)``, the model parameters as in
    :func:`formulations.active_flux.luenberger_transition`.
    """
    for k in range(A.shape[0]):
        luenberger_transition(
            omega, R, L_q, h, terms, kappa, zeta, omega_c, u_win[k], y_win[k], valid_win[k], A[k], c[k]
        )


@numba.njit(cache=True)
def flux_halfplanes(prev, have_prev, F_prev, c_prev, x_prev, x_filt, C, d_lb, psi_min):  # fmt: skip
    """Rows ``cos(phi_k) x_3 + sin(phi_k) x_4 >= psi_min`` (last row of each ``C_k``), in place."""
    N1 = C.shape[0]
    for k in range(N1):
        if have_prev and k < N1 - 1:
            a, b = prev[k + 1, 2], prev[k + 1, 3]
        elif have_prev:
            a = c_prev[2]
            b = c_prev[3]
            for j in range(4):
                a += F_prev[2, j] * x_prev[j]
                b += F_prev[3, j] * x_prev[j]
        else:
            a, b = x_filt[2], x_filt[3]
        mag = np.sqrt(a * a + b * b)
        if mag > 0.0:
            C[k, -1, 2] = a / mag
            C[k, -1, 3] = b / mag
            d_lb[k, -1] = psi_min
        else:
            d_lb[k, -1] = -np.inf

r"""Numba kernels of the stage-wise interior-point method (solver ``kkt-riccati``).

Problem (the :class:`~solvers.problem.StagedQP`), with the inequalities of stage ``k``
written as ``Gx x_k + sx_k = hx_k`` and ``Gw w_k + sw_k = hw_k``, ``s >= 0``::

    Gx = [I; -I; C_k; -C_k],  hx_k = [x_ub; -x_lb; d_ub; -d_lb]      (rows of width mx = 2 nx + 2 nc)
    Gw = [I; -I],             hw_k = [w_ub; -w_lb]                   (rows of width mw = 2 nw)

Rows with an infinite bound are masked out (mask 0: ``s = 1``, ``z = 0`` and never move).
The dynamics ``A_k x_k + B_k w_k - x_{k+1} = -c_k`` have multipliers ``lam_k`` in the
canonical dual convention, so stationarity reads

    Q_k x_k + q_k + Gx' zx_k + A_k' lam_k - lam_{k-1} = 0,   R_k w_k + r_k + Gw' zw_k + B_k' lam_k = 0.

Each Newton system, after eliminating ``ds`` and ``dz`` (``W = Z/S``), is the equality
constrained LQ problem

    min sum 1/2 dx_k' Qt_k dx_k + g_k' dx_k + 1/2 dw_k' Rt_k dw_k + h_k' dw_k
    s.t. dx_{k+1} = A_k dx_k + B_k dw_k + e_k,      Qt_k = Q_k + Gx' W Gx,  Rt_k = R_k + Gw' W Gw,

solved in O(N) by the Riccati recursion (backward, ``V_k(x) = 1/2 x'P_k x + p_k'x``)::

    H_ww = Rt_k + B'P_{k+1}B,  H_wx = B'P_{k+1}A,  H_xx = Qt_k + A'P_{k+1}A
    K_k = -H_ww^{-1} H_wx,     P_k = H_xx + H_wx' K_k
    u = P_{k+1} e_k + p_{k+1}, kff_k = -H_ww^{-1}(h_k + B'u),  p_k = g_k + A'u + K_k'(h_k + B'u)

then ``dx_0 = -P_0^{-1} p_0`` and forward ``dw_k = K_k dx_k + kff_k``,
``dx_{k+1} = A_k dx_k + B_k dw_k + e_k``, ``dlam_k = P_{k+1} dx_{k+1} + p_{k+1}`` (the costate
is the gradient of the cost-to-go). ``H_ww`` and ``P_0`` are factored by Cholesky; the
factorization depends on ``W`` only and is shared by the predictor and the corrector.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from solvers._views import as_shape
from solvers.kkt._dense_kernels import (
    DUAL_INFEASIBLE,
    EPS_INFEASIBLE,
    EPS_SINGULAR,
    MAX_ITER,
    NUMERICAL_ERROR,
    PRIMAL_INFEASIBLE,
    SOLVED,
    SOLVED_INACCURATE,
    STALL_STEP,
    STEP_FRACTION,
)

_jit = njit(cache=True, nogil=True, error_model="numpy")
#: small helpers inlined into their callers (constant shapes reach the loops that use them)
_inline = njit(cache=True, nogil=True, error_model="numpy", inline="always")


# -- small dense linear algebra -----------------------------------------------------------


@_jit
def _cholesky(M: np.ndarray, L: np.ndarray) -> bool:
    """``M = L L'`` (lower ``L``); False when ``M`` is not numerically positive definite."""
    n = M.shape[0]
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        ljj = np.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
        for i in range(j):
            L[i, j] = 0.0
    return True


#: the factorization under its public name (the MHE window's arrival-cost inverse uses it too)
cholesky = _cholesky


@_jit
def _chol_solve(L: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = (L L')^{-1} b``."""
    n = L.shape[0]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc / L[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]


@_jit
def _fill(a: np.ndarray, value: float) -> None:
    """``a[...] = value`` as a flat loop (numba's slice assignment costs far more here)."""
    f = as_shape(a, (a.size,))
    for i in range(f.size):
        f[i] = value


@_jit
def _axpy(y: np.ndarray, a: float, x: np.ndarray) -> None:
    """``y += a x`` (same-shaped C-contiguous arrays), without a temporary."""
    yf = as_shape(y, (y.size,))
    xf = as_shape(x, (x.size,))
    for i in range(yf.size):
        yf[i] += a * xf[i]


@_jit
def _copy(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[...] = src`` (same-shaped C-contiguous arrays)."""
    d = as_shape(dst, (dst.size,))
    t = as_shape(src, (src.size,))
    for i in range(d.size):
        d[i] = t[i]


# -- stage inequality maps ----------------------------------------------------------------
# (stage-indexed: in numba a view such as ``x[k]`` costs reference counting, here about as
# much as the arithmetic of a stage, so the kernels index ``x[k, i]`` directly)


@_jit
def _gx(C: np.ndarray, X: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out = Gx X[k] = [x; -x; C_k x; -C_k x]``."""
    nx = X.shape[1]
    nc = C.shape[1]
    for i in range(nx):
        out[i] = X[k, i]
        out[nx + i] = -X[k, i]
    for j in range(nc):
        acc = 0.0
        for i in range(nx):
            acc += C[k, j, i] * X[k, i]
        out[2 * nx + j] = acc
        out[2 * nx + nc + j] = -acc


@_jit
def _gxT_add(C: np.ndarray, V: np.ndarray, M: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out[k] += Gx' (M[k] * V[k])`` (``M`` the row mask)."""
    nx = out.shape[1]
    nc = C.shape[1]
    for i in range(nx):
        out[k, i] += M[k, i] * V[k, i] - M[k, nx + i] * V[k, nx + i]
    for j in range(nc):
        d = M[k, 2 * nx + j] * V[k, 2 * nx + j] - M[k, 2 * nx + nc + j] * V[k, 2 * nx + nc + j]
        if d != 0.0:
            for i in range(nx):
                out[k, i] += C[k, j, i] * d


@_jit
def _gw(X: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out = Gw X[k] = [w; -w]``."""
    nw = X.shape[1]
    for i in range(nw):
        out[i] = X[k, i]
        out[nw + i] = -X[k, i]


@_jit
def _gwT_add(V: np.ndarray, M: np.ndarray, k: int, out: np.ndarray) -> None:
    """``out[k] += Gw' (M[k] * V[k])``."""
    nw = out.shape[1]
    for i in range(nw):
        out[k, i] += M[k, i] * V[k, i] - M[k, nw + i] * V[k, nw + i]


# -- Riccati factorization and solve --------------------------------------------------------


@_inline
def _cholesky3(M: np.ndarray, L: np.ndarray, k: int) -> bool:
    """``M = L[k] L[k]'`` (lower); False when ``M`` is not numerically positive definite."""
    n = M.shape[0]
    for j in range(n):
        d = M[j, j]
        for m in range(j):
            d -= L[k, j, m] * L[k, j, m]
        if not d > 0.0:
            return False
        ljj = np.sqrt(d)
        L[k, j, j] = ljj
        for i in range(j + 1, n):
            acc = M[i, j]
            for m in range(j):
                acc -= L[k, i, m] * L[k, j, m]
            L[k, i, j] = acc / ljj
        for i in range(j):
            L[k, i, j] = 0.0
    return True


@_jit
def riccati_factor(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    C: np.ndarray,
    Wx: np.ndarray,
    Ww: np.ndarray,
    Pm: np.ndarray,
    Kg: np.ndarray,
    Lww: np.ndarray,
    L0: np.ndarray,
    F: np.ndarray,
    Gm: np.ndarray,
    H: np.ndarray,
    N: int,
    nx: int,
    nw: int,
    nc: int,
    b_eye: bool = False,
) -> bool:
    """Backward pass: ``P_k`` into ``Pm``, ``K_k`` into ``Kg``, Cholesky factors of ``H_ww``
    into ``Lww`` and of ``P_0`` into ``L0``. ``F (nx, nx)``, ``Gm (nx, nw)``, ``H (nw, nw)``
    are work arrays. False when a pivot is not positive (the LQ problem is not convex).

    The dimensions are arguments and the arrays are seen at those shapes (:func:`as_shape`):
    a caller compiled for constant dimensions has its loops at fixed trip counts, which the
    compiler unrolls (the operations and their order are the same for any caller).

    ``b_eye`` (a constant of the caller: every ``B_k`` is the identity, ``nw = nx``) skips
    the products with ``B``, as the exported C's ``KR_B_IDENTITY``: a sum over ``l`` of
    ``B_li v_l`` with ``B = I`` adds only exact zeros besides ``v_i``, so ``0 + v_i`` (or
    ``acc + v_i``) is the same float but for the sign of a zero result."""
    N1 = N + 1
    A = as_shape(A, (N, nx, nx))
    B = as_shape(B, (N, nx, nw))
    Q = as_shape(Q, (N1, nx, nx))
    R = as_shape(R, (N, nw, nw))
    C = as_shape(C, (N1, nc, nx))
    Wx = as_shape(Wx, (N1, 2 * nx + 2 * nc))
    Ww = as_shape(Ww, (N, 2 * nw))
    Pm = as_shape(Pm, (N1, nx, nx))
    Kg = as_shape(Kg, (N, nw, nx))
    Lww = as_shape(Lww, (N, nw, nw))
    L0 = as_shape(L0, (nx, nx))
    F = as_shape(F, (nx, nx))
    Gm = as_shape(Gm, (nx, nw))
    H = as_shape(H, (nw, nw))
    for k in range(N, -1, -1):
        # Qt_k = Q_k + Gx' W Gx into Pm[k]
        for i in range(nx):
            for j in range(nx):
                Pm[k, i, j] = Q[k, i, j]
            Pm[k, i, i] += Wx[k, i] + Wx[k, nx + i]
        for c in range(nc):
            wc = Wx[k, 2 * nx + c] + Wx[k, 2 * nx + nc + c]
            if wc != 0.0:
                for i in range(nx):
                    f = wc * C[k, c, i]
                    for j in range(nx):
                        Pm[k, i, j] += f * C[k, c, j]
        if k == N:
            continue
        # F = P_{k+1} A_k, Gm = P_{k+1} B_k
        for i in range(nx):
            for j in range(nx):
                acc = 0.0
                for l in range(nx):
                    acc += Pm[k + 1, i, l] * A[k, l, j]
                F[i, j] = acc
            if not b_eye:
                for j in range(nw):
                    acc = 0.0
                    for l in range(nx):
                        acc += Pm[k + 1, i, l] * B[k, l, j]
                    Gm[i, j] = acc
        # H_ww = Rt_k + B'Gm (symmetrized); Gm = 0 + P_{k+1} when B = I
        for i in range(nw):
            for j in range(nw):
                acc = R[k, i, j]
                if b_eye:
                    acc += 0.0 + Pm[k + 1, i, j]
                else:
                    for l in range(nx):
                        acc += B[k, l, i] * Gm[l, j]
                H[i, j] = acc
            H[i, i] += Ww[k, i] + Ww[k, nw + i]
        for i in range(nw):
            for j in range(i):
                v = 0.5 * (H[i, j] + H[j, i])
                H[i, j] = v
                H[j, i] = v
        if not _cholesky3(H, Lww, k):
            return False
        # H_xx = Qt + A'F into Pm[k]; H_wx = B'F into Kg[k], then K = -H_ww^-1 H_wx
        for i in range(nx):
            for j in range(nx):
                acc = 0.0
                for l in range(nx):
                    acc += A[k, l, i] * F[l, j]
                Pm[k, i, j] += acc
        for i in range(nw):
            for j in range(nx):
                if b_eye:
                    Kg[k, i, j] = 0.0 + F[i, j]
                    continue
                acc = 0.0
                for l in range(nx):
                    acc += B[k, l, i] * F[l, j]
                Kg[k, i, j] = acc
        for j in range(nx):
            for i in range(nw):
                acc = -Kg[k, i, j]
                for l in range(i):
                    acc -= Lww[k, i, l] * Kg[k, l, j]
                Kg[k, i, j] = acc / Lww[k, i, i]
            for i in range(nw - 1, -1, -1):
                acc = Kg[k, i, j]
                for l in range(i + 1, nw):
                    acc -= Lww[k, l, i] * Kg[k, l, j]
                Kg[k, i, j] = acc / Lww[k, i, i]
        # P_k = H_xx + H_wx' K = H_xx - (L'K)'(L'K), symmetric; (L'K)' into Gm
        for i in range(nw):
            for j in range(nx):
                acc = 0.0
                for l in range(i, nw):
                    acc += Lww[k, l, i] * Kg[k, l, j]
                Gm[j, i] = acc
        for i in range(nx):
            for j in range(i + 1):
                acc = 0.0
                for l in range(nw):
                    acc += Gm[i, l] * Gm[j, l]
                v = 0.5 * (Pm[k, i, j] + Pm[k, j, i]) - acc
                Pm[k, i, j] = v
                Pm[k, j, i] = v
    return _cholesky(as_shape(Pm[0], (nx, nx)), L0)


@_jit
def riccati_solve(
    A: np.ndarray,
    B: np.ndarray,
    Pm: np.ndarray,
    Kg: np.ndarray,
    Lww: np.ndarray,
    L0: np.ndarray,
    g: np.ndarray,
    h: np.ndarray,
    e: np.ndarray,
    pv: np.ndarray,
    kff: np.ndarray,
    dx: np.ndarray,
    dw: np.ndarray,
    dlam: np.ndarray,
    u: np.ndarray,
    hw: np.ndarray,
    N: int,
    nx: int,
    nw: int,
    b_eye: bool = False,
) -> None:
    """Solve the LQ problem of the module docstring with a factorization from
    :func:`riccati_factor`; ``pv (N+1, nx)``, ``kff (N, nw)``, ``u (nx)``, ``hw (nw)`` are
    work arrays. The dimensions and ``b_eye`` as in :func:`riccati_factor`."""
    N1 = N + 1
    A = as_shape(A, (N, nx, nx))
    B = as_shape(B, (N, nx, nw))
    Pm = as_shape(Pm, (N1, nx, nx))
    Kg = as_shape(Kg, (N, nw, nx))
    Lww = as_shape(Lww, (N, nw, nw))
    L0 = as_shape(L0, (nx, nx))
    g = as_shape(g, (N1, nx))
    h = as_shape(h, (N, nw))
    e = as_shape(e, (N, nx))
    pv = as_shape(pv, (N1, nx))
    kff = as_shape(kff, (N, nw))
    dx = as_shape(dx, (N1, nx))
    dw = as_shape(dw, (N, nw))
    dlam = as_shape(dlam, (N, nx))
    u = as_shape(u, (nx,))
    hw = as_shape(hw, (nw,))
    for i in range(nx):
        pv[N, i] = g[N, i]
    for k in range(N - 1, -1, -1):
        for i in range(nx):
            acc = pv[k + 1, i]
            for j in range(nx):
                acc += Pm[k + 1, i, j] * e[k, j]
            u[i] = acc
        for i in range(nw):
            acc = h[k, i]
            if b_eye:
                acc += u[i]
            else:
                for l in range(nx):
                    acc += B[k, l, i] * u[l]
            hw[i] = acc
        # kff = -(L L')^{-1} hw: _chol_solve written out on the stage slices, without
        # views (the faster of the two on the hot path, docs/notes/solvers.md)
        for i in range(nw):
            acc = hw[i]
            for l in range(i):
                acc -= Lww[k, i, l] * kff[k, l]
            kff[k, i] = acc / Lww[k, i, i]
        for i in range(nw - 1, -1, -1):
            acc = kff[k, i]
            for l in range(i + 1, nw):
                acc -= Lww[k, l, i] * kff[k, l]
            kff[k, i] = acc / Lww[k, i, i]
        for i in range(nw):
            kff[k, i] = -kff[k, i]
        for i in range(nx):
            acc = g[k, i]
            for l in range(nx):
                acc += A[k, l, i] * u[l]
            for l in range(nw):
                acc += Kg[k, l, i] * hw[l]
            pv[k, i] = acc
    # dx_0 = -P_0^{-1} p_0
    for i in range(nx):
        acc = pv[0, i]
        for l in range(i):
            acc -= L0[i, l] * dx[0, l]
        dx[0, i] = acc / L0[i, i]
    for i in range(nx - 1, -1, -1):
        acc = dx[0, i]
        for l in range(i + 1, nx):
            acc -= L0[l, i] * dx[0, l]
        dx[0, i] = acc / L0[i, i]
    for i in range(nx):
        dx[0, i] = -dx[0, i]
    for k in range(N):
        for i in range(nw):
            acc = kff[k, i]
            for j in range(nx):
                acc += Kg[k, i, j] * dx[k, j]
            dw[k, i] = acc
        for i in range(nx):
            acc = e[k, i]
            for j in range(nx):
                acc += A[k, i, j] * dx[k, j]
            if b_eye:
                acc += dw[k, i]
            else:
                for j in range(nw):
                    acc += B[k, i, j] * dw[k, j]
            dx[k + 1, i] = acc
        for i in range(nx):
            acc = pv[k + 1, i]
            for j in range(nx):
                acc += Pm[k + 1, i, j] * dx[k + 1, j]
            dlam[k, i] = acc


# -- the interior-point method ------------------------------------------------------------

#: Diagonal regularization (relative to the largest Hessian entry) added when a stage
#: factorization fails: it makes a singular but convex LQ problem solvable (then the
#: residual test decides), and sends an unbounded one off along its certificate.
REGULARIZATION = 1e-9


@_jit
def _factor_regularized(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc) -> bool:
    """:func:`riccati_factor`, retried once with ``rho I`` added to every stage Hessian."""
    if riccati_factor(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc):
        return True
    rho = REGULARIZATION * max(1.0, _inf(Q), _inf(R))
    # Wx[:, :nx] and Ww[:, :nw] add to the diagonals of Qt and Rt (upper-bound rows).
    for k in range(Wx.shape[0]):
        for i in range(nx):
            Wx[k, i] += rho
    for k in range(Ww.shape[0]):
        for i in range(nw):
            Ww[k, i] += rho
    return riccati_factor(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc)


@_jit
def _residuals(
    A, B, c, Q, q, R, r, C, hx, hw, mx, mw, x, w, lam, sx, zx, sw, zw,
    rx, rw, re, rgx, rgw, vx, vw,
):  # fmt: skip
    """Stationarity ``rx, rw``, dynamics ``re`` and inequality ``rgx, rgw`` residuals."""
    N = A.shape[0]
    nx = Q.shape[1]
    nw = B.shape[2]
    for k in range(N + 1):
        for i in range(nx):
            acc = q[k, i]
            for j in range(nx):
                acc += Q[k, i, j] * x[k, j]
            if k < N:
                for j in range(nx):
                    acc += A[k, j, i] * lam[k, j]
            if k > 0:
                acc -= lam[k - 1, i]
            rx[k, i] = acc
        _gxT_add(C, zx, mx, k, rx)
        _gx(C, x, k, vx)
        for i in range(vx.size):
            rgx[k, i] = mx[k, i] * (vx[i] + sx[k, i] - hx[k, i])
    for k in range(N):
        for i in range(nw):
            acc = r[k, i]
            for j in range(nw):
                acc += R[k, i, j] * w[k, j]
            for j in range(nx):
                acc += B[k, j, i] * lam[k, j]
            rw[k, i] = acc
        _gwT_add(zw, mw, k, rw)
        _gw(w, k, vw)
        for i in range(vw.size):
            rgw[k, i] = mw[k, i] * (vw[i] + sw[k, i] - hw[k, i])
        for i in range(nx):
            acc = c[k, i] - x[k + 1, i]
            for j in range(nx):
                acc += A[k, i, j] * x[k, j]
            for j in range(nw):
                acc += B[k, i, j] * w[k, j]
            re[k, i] = acc


@_jit
def _max_step(v: np.ndarray, dv: np.ndarray, a: float) -> float:
    """Largest ``alpha <= a`` with ``v + alpha dv >= 0`` (same-shaped C-contiguous arrays)."""
    vf = as_shape(v, (v.size,))
    df = as_shape(dv, (dv.size,))
    for i in range(vf.size):
        if df[i] < 0.0:
            t = -vf[i] / df[i]
            if t < a:
                a = t
    return a


@_jit
def _inf(v: np.ndarray) -> float:
    out = 0.0
    f = as_shape(v, (v.size,))
    for i in range(f.size):
        a = abs(f[i])
        if a > out:
            out = a
    return out


@_jit
def _newton_step(
    A, B, C, Pm, Kg, Lww, L0, sx, zx, sw, zw, mx, mw, rx, rw, re, rgx, rgw, rcx, rcw,
    g, hh, tx, tw, pv, kff, dx, dw, dlam, dsx, dzx, dsw, dzw, u, hwv, vx, vw, N, nx, nw,
):  # fmt: skip
    """Newton step for the complementarity right-hand sides ``rcx, rcw``.

    ``t = S^-1 (Z r_g - r_c)``, LQ linear terms ``g = r_x + Gx't``, ``h = r_w + Gw't``,
    ``e = r_e``; then ``dz = W G d + t`` and ``ds = -r_g - G d``.
    """
    for k in range(N + 1):
        for i in range(tx.shape[1]):
            tx[k, i] = mx[k, i] * (zx[k, i] * rgx[k, i] - rcx[k, i]) / sx[k, i]
        for i in range(nx):
            g[k, i] = rx[k, i]
        _gxT_add(C, tx, mx, k, g)
    for k in range(N):
        for i in range(tw.shape[1]):
            tw[k, i] = mw[k, i] * (zw[k, i] * rgw[k, i] - rcw[k, i]) / sw[k, i]
        for i in range(nw):
            hh[k, i] = rw[k, i]
        _gwT_add(tw, mw, k, hh)
    riccati_solve(A, B, Pm, Kg, Lww, L0, g, hh, re, pv, kff, dx, dw, dlam, u, hwv, N, nx, nw)
    for k in range(N + 1):
        _gx(C, dx, k, vx)
        for i in range(vx.size):
            m = mx[k, i]
            dzx[k, i] = m * (zx[k, i] / sx[k, i] * vx[i] + tx[k, i])
            dsx[k, i] = m * (-rgx[k, i] - vx[i])
    for k in range(N):
        _gw(dw, k, vw)
        for i in range(vw.size):
            m = mw[k, i]
            dzw[k, i] = m * (zw[k, i] / sw[k, i] * vw[i] + tw[k, i])
            dsw[k, i] = m * (-rgw[k, i] - vw[i])


#: The solver's flat buffer: groups of same-shaped arrays, in order (see ``layout``);
#: a group of several members is stored as ``(members, *shape)``.
LAYOUT = (
    ("A", "N nx nx", ("A",)),
    ("B", "N nx nw", ("B",)),
    ("Kg", "N nw nx", ("Kg",)),
    ("C", "N1 nc nx", ("C",)),
    ("G_Q", "N1 nx nx", ("Q", "Pm")),
    ("G_R", "N nw nw", ("R", "Lww")),
    ("G_X", "N1 nx", ("q", "x", "rx", "g", "pv", "dx")),
    ("G_L", "N nx", ("c", "lam", "re", "dlam")),
    ("G_W", "N nw", ("r", "w", "rw", "hh", "kff", "dw")),
    ("G_MX", "N1 mx", ("hx", "mx", "sx", "zx", "Wx", "rgx", "rcx", "tx", "dsx", "dzx", "dsx_a", "dzx_a")),
    ("G_MW", "N mw", ("hw", "mw", "sw", "zw", "Ww", "rgw", "rcw", "tw", "dsw", "dzw", "dsw_a", "dzw_a")),
    ("G_F", "nx nx", ("L0", "F")),
    ("Gm", "nx nw", ("Gm",)),
    ("H", "nw nw", ("H",)),
    ("u", "nx", ("u",)),
    ("hwv", "nw", ("hwv",)),
    ("vx", "mx", ("vx",)),
    ("vw", "mw", ("vw",)),
)


def _position(group: str) -> int:
    """Position of ``group`` in :data:`LAYOUT` (its index into the offsets)."""
    return [name for name, _, _ in LAYOUT].index(group)


def _size(group: str) -> int:
    """Number of member arrays of ``group``."""
    return len(LAYOUT[_position(group)][2])


def _index(member: str) -> int:
    """Position of the array ``member`` within its group."""
    for _, _, names in LAYOUT:
        if member in names:
            return names.index(member)
    raise KeyError(member)


# The buffer's indices by name, for the kernels (numba freezes these globals when it
# compiles): AT_<group> is the group's position in LAYOUT, SIZE_<group> the number of
# members of a group of several, IX_<member> the member's position within its group.
AT_A = _position("A")
AT_B = _position("B")
AT_Kg = _position("Kg")
AT_C = _position("C")
AT_G_Q = _position("G_Q")
AT_G_R = _position("G_R")
AT_G_X = _position("G_X")
AT_G_L = _position("G_L")
AT_G_W = _position("G_W")
AT_G_MX = _position("G_MX")
AT_G_MW = _position("G_MW")
AT_G_F = _position("G_F")
AT_Gm = _position("Gm")
AT_H = _position("H")
AT_u = _position("u")
AT_hwv = _position("hwv")
AT_vx = _position("vx")
AT_vw = _position("vw")
SIZE_G_Q = _size("G_Q")
SIZE_G_R = _size("G_R")
SIZE_G_X = _size("G_X")
SIZE_G_L = _size("G_L")
SIZE_G_W = _size("G_W")
SIZE_G_MX = _size("G_MX")
SIZE_G_MW = _size("G_MW")
SIZE_G_F = _size("G_F")
IX_Q = _index("Q")
IX_Pm = _index("Pm")
IX_R = _index("R")
IX_Lww = _index("Lww")
IX_q = _index("q")
IX_x = _index("x")
IX_rx = _index("rx")
IX_g = _index("g")
IX_pv = _index("pv")
IX_dx = _index("dx")
IX_c = _index("c")
IX_lam = _index("lam")
IX_re = _index("re")
IX_dlam = _index("dlam")
IX_r = _index("r")
IX_w = _index("w")
IX_rw = _index("rw")
IX_hh = _index("hh")
IX_kff = _index("kff")
IX_dw = _index("dw")
IX_hx = _index("hx")
IX_mx = _index("mx")
IX_sx = _index("sx")
IX_zx = _index("zx")
IX_Wx = _index("Wx")
IX_rgx = _index("rgx")
IX_rcx = _index("rcx")
IX_tx = _index("tx")
IX_dsx = _index("dsx")
IX_dzx = _index("dzx")
IX_dsx_a = _index("dsx_a")
IX_dzx_a = _index("dzx_a")
IX_hw = _index("hw")
IX_mw = _index("mw")
IX_sw = _index("sw")
IX_zw = _index("zw")
IX_Ww = _index("Ww")
IX_rgw = _index("rgw")
IX_rcw = _index("rcw")
IX_tw = _index("tw")
IX_dsw = _index("dsw")
IX_dzw = _index("dzw")
IX_dsw_a = _index("dsw_a")
IX_dzw_a = _index("dzw_a")
IX_L0 = _index("L0")
IX_F = _index("F")


def layout(N: int, nx: int, nw: int, nc: int) -> tuple[dict[str, tuple[int, ...]], np.ndarray]:
    """Shapes of the buffer's groups (with the member axis for groups of several arrays)
    and their offsets (``len(LAYOUT) + 1`` entries)."""
    dims = {"N": N, "N1": N + 1, "nx": nx, "nw": nw, "nc": nc, "mx": 2 * nx + 2 * nc, "mw": 2 * nw}
    shapes = {}
    for name, spec, members in LAYOUT:
        shape = tuple(dims[d] for d in spec.split())
        shapes[name] = shape if len(members) == 1 else (len(members), *shape)
    sizes = [int(np.prod(shapes[name])) for name, _, _ in LAYOUT]
    return shapes, np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def views(buf: np.ndarray, N: int, nx: int, nw: int, nc: int) -> dict[str, np.ndarray]:
    """Every member array of the buffer as a numpy view, by name."""
    shapes, off = layout(N, nx, nw, nc)
    out = {}
    for i, (name, _, members) in enumerate(LAYOUT):
        group = buf[off[i] : off[i + 1]].reshape(shapes[name])
        if len(members) == 1:
            out[members[0]] = group
        else:
            for j, m in enumerate(members):
                out[m] = group[j]
    return out


@_jit
def _load_bound(h: np.ndarray, m: np.ndarray, src: np.ndarray, col: int, sign: float) -> None:
    """``h[:, col:col+n] = sign * src`` where finite (else 0), mask 1 where finite."""
    for k in range(src.shape[0]):
        for i in range(src.shape[1]):
            v = src[k, i]
            if np.isfinite(v):
                h[k, col + i] = sign * v
                m[k, col + i] = 1.0
            else:
                h[k, col + i] = 0.0
                m[k, col + i] = 0.0


@_inline
def _load3(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[...] = src`` (same shapes, checked by the caller), over ``dst``'s shape: a view of
    the buffer, whose shape is constant where the dimensions are."""
    for k in range(dst.shape[0]):
        for i in range(dst.shape[1]):
            for j in range(dst.shape[2]):
                dst[k, i, j] = src[k, i, j]


@_inline
def _load2(dst: np.ndarray, src: np.ndarray) -> None:
    """:func:`_load3` of 2-D arrays."""
    for k in range(dst.shape[0]):
        for i in range(dst.shape[1]):
            dst[k, i] = src[k, i]


@_jit
def load_stages(buf, off, N, nx, nw, nc, A, B, c, Q, q, R, r, C, x_ub, x_lb, d_ub, d_lb, w_ub, w_lb):
    """Copy the stage arrays into ``buf`` (one compiled call for the whole update).

    An empty array (size 0) leaves its field unchanged; the others have the stacked
    shapes of the ``StagedQP`` fields (checked by the caller). A bound is stored as
    ``hx = [x_ub; -x_lb; d_ub; -d_lb]``, ``hw = [w_ub; -w_lb]`` with mask 1 where finite.
    """
    N1 = N + 1
    mxw = 2 * nx + 2 * nc
    if A.size:
        _load3(_v3(buf, off, AT_A, N, nx, nx), A)
    if B.size:
        _load3(_v3(buf, off, AT_B, N, nx, nw), B)
    if C.size:
        _load3(_v3(buf, off, AT_C, N1, nc, nx), C)
    if Q.size:
        _load3(_v4(buf, off, AT_G_Q, SIZE_G_Q, N1, nx, nx)[IX_Q], Q)
    if R.size:
        _load3(_v4(buf, off, AT_G_R, SIZE_G_R, N, nw, nw)[IX_R], R)
    if q.size:
        _load2(_v3(buf, off, AT_G_X, SIZE_G_X, N1, nx)[IX_q], q)
    if c.size:
        _load2(_v3(buf, off, AT_G_L, SIZE_G_L, N, nx)[IX_c], c)
    if r.size:
        _load2(_v3(buf, off, AT_G_W, SIZE_G_W, N, nw)[IX_r], r)
    G_MX = _v3(buf, off, AT_G_MX, SIZE_G_MX, N1, mxw)
    hx = G_MX[IX_hx]
    mx = G_MX[IX_mx]
    if x_ub.size:
        _load_bound(hx, mx, x_ub, 0, 1.0)
    if x_lb.size:
        _load_bound(hx, mx, x_lb, nx, -1.0)
    if d_ub.size:
        _load_bound(hx, mx, d_ub, 2 * nx, 1.0)
    if d_lb.size:
        _load_bound(hx, mx, d_lb, 2 * nx + nc, -1.0)
    G_MW = _v3(buf, off, AT_G_MW, SIZE_G_MW, N, 2 * nw)
    if w_ub.size:
        _load_bound(G_MW[IX_hw], G_MW[IX_mw], w_ub, 0, 1.0)
    if w_lb.size:
        _load_bound(G_MW[IX_hw], G_MW[IX_mw], w_lb, nw, -1.0)


@_inline
def _v4(buf, off, i, a, b, c, d):
    return as_shape(buf[off[i] : off[i + 1]], (a, b, c, d))


@_jit
def _dual_certificate(Q, q, R, r, A, B, C, mx, mw, dx, dw, vx, vw, eps) -> bool:
    """Is ``(dx, dw)`` (normalized) a ray of unbounded descent: ``Q dx, R dw ~ 0``,
    ``q'dx + r'dw < 0``, ``A dx + B dw - dx_{k+1} ~ 0``, ``G d <= 0``?"""
    N = A.shape[0]
    nx = Q.shape[1]
    nw = B.shape[2]
    dn = max(_inf(dx), _inf(dw))
    if not dn > 0.0:
        return False
    tol = eps * dn
    lin = 0.0
    for k in range(N + 1):
        for i in range(nx):
            lin += q[k, i] * dx[k, i]
            acc = 0.0
            for j in range(nx):
                acc += Q[k, i, j] * dx[k, j]
            if abs(acc) > tol:
                return False
        _gx(C, dx, k, vx)
        for i in range(vx.size):
            if mx[k, i] != 0.0 and vx[i] > tol:
                return False
    for k in range(N):
        for i in range(nw):
            lin += r[k, i] * dw[k, i]
            acc = 0.0
            for j in range(nw):
                acc += R[k, i, j] * dw[k, j]
            if abs(acc) > tol:
                return False
        _gw(dw, k, vw)
        for i in range(vw.size):
            if mw[k, i] != 0.0 and vw[i] > tol:
                return False
        for i in range(nx):
            acc = -dx[k + 1, i]
            for j in range(nx):
                acc += A[k, i, j] * dx[k, j]
            for j in range(nw):
                acc += B[k, i, j] * dw[k, j]
            if abs(acc) > tol:
                return False
    return lin < -tol


@_inline
def _v1(buf, off, i, a):
    return as_shape(buf[off[i] : off[i + 1]], (a,))


@_inline
def _v2(buf, off, i, a, b):
    return as_shape(buf[off[i] : off[i + 1]], (a, b))


@_inline
def _v3(buf, off, i, a, b, c):
    return as_shape(buf[off[i] : off[i + 1]], (a, b, c))


@_jit
def ipm_staged(
    buf: np.ndarray,
    off: np.ndarray,
    N: int,
    nx: int,
    nw: int,
    nc: int,
    eps_abs: float,
    eps_rel: float,
    max_iter: int,
    warm: bool,
    margin: float,
) -> tuple[int, int]:
    """Mehrotra predictor-corrector on the staged QP held in ``buf`` (arrays at ``off`` in
    the order of :data:`LAYOUT`). The iterate ``x, w, lam, sx, zx, sw, zw`` is read as the
    warm start when ``warm`` (slacks and duals floored at ``margin``) and holds the answer
    on return. Returns ``(status, iterations)``; stopping test and infeasibility
    certificates as in :func:`solvers.kkt._dense_kernels.ipm_dense` (unscaled data)."""
    N1 = N + 1
    mxw = 2 * nx + 2 * nc
    mww = 2 * nw
    A = _v3(buf, off, AT_A, N, nx, nx)
    B = _v3(buf, off, AT_B, N, nx, nw)
    G_L = _v3(buf, off, AT_G_L, SIZE_G_L, N, nx)
    G_Q = _v4(buf, off, AT_G_Q, SIZE_G_Q, N1, nx, nx)
    G_X = _v3(buf, off, AT_G_X, SIZE_G_X, N1, nx)
    G_R = _v4(buf, off, AT_G_R, SIZE_G_R, N, nw, nw)
    G_W = _v3(buf, off, AT_G_W, SIZE_G_W, N, nw)
    C = _v3(buf, off, AT_C, N1, nc, nx)
    G_MX = _v3(buf, off, AT_G_MX, SIZE_G_MX, N1, mxw)
    G_MW = _v3(buf, off, AT_G_MW, SIZE_G_MW, N, mww)
    Kg = _v3(buf, off, AT_Kg, N, nw, nx)
    G_F = _v3(buf, off, AT_G_F, SIZE_G_F, nx, nx)
    Gm = _v2(buf, off, AT_Gm, nx, nw)
    H = _v2(buf, off, AT_H, nw, nw)
    u = _v1(buf, off, AT_u, nx)
    hwv = _v1(buf, off, AT_hwv, nw)
    vx = _v1(buf, off, AT_vx, mxw)
    vw = _v1(buf, off, AT_vw, mww)
    c = G_L[IX_c]
    Q = G_Q[IX_Q]
    q = G_X[IX_q]
    R = G_R[IX_R]
    r = G_W[IX_r]
    hx = G_MX[IX_hx]
    hw = G_MW[IX_hw]
    mx = G_MX[IX_mx]
    mw = G_MW[IX_mw]
    x = G_X[IX_x]
    w = G_W[IX_w]
    lam = G_L[IX_lam]
    sx = G_MX[IX_sx]
    zx = G_MX[IX_zx]
    sw = G_MW[IX_sw]
    zw = G_MW[IX_zw]
    Wx = G_MX[IX_Wx]
    Ww = G_MW[IX_Ww]
    Pm = G_Q[IX_Pm]
    Lww = G_R[IX_Lww]
    L0 = G_F[IX_L0]
    F = G_F[IX_F]
    rx = G_X[IX_rx]
    rw = G_W[IX_rw]
    re = G_L[IX_re]
    rgx = G_MX[IX_rgx]
    rgw = G_MW[IX_rgw]
    rcx = G_MX[IX_rcx]
    rcw = G_MW[IX_rcw]
    g = G_X[IX_g]
    hh = G_W[IX_hh]
    tx = G_MX[IX_tx]
    tw = G_MW[IX_tw]
    pv = G_X[IX_pv]
    kff = G_W[IX_kff]
    dx = G_X[IX_dx]
    dw = G_W[IX_dw]
    dlam = G_L[IX_dlam]
    dsx = G_MX[IX_dsx]
    dzx = G_MX[IX_dzx]
    dsw = G_MW[IX_dsw]
    dzw = G_MW[IX_dzw]
    dsx_a = G_MX[IX_dsx_a]
    dzx_a = G_MX[IX_dzx_a]
    dsw_a = G_MW[IX_dsw_a]
    dzw_a = G_MW[IX_dzw_a]

    mi = 0.0
    for v in mx.flat:
        mi += v
    for v in mw.flat:
        mi += v

    if not warm or mi == 0.0:
        # Cold start (CVXOPT's point): min 1/2 z'Pz + q'z + 1/2 ||G z - h||^2 s.t. dynamics,
        # i.e. W = mask, linear terms q - G'h, e = c. Without finite bounds this one
        # Riccati solve is the KKT solution.
        _copy(Wx, mx)
        _copy(Ww, mw)
        if not _factor_regularized(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc):
            return NUMERICAL_ERROR, 0
        for k in range(N1):
            for i in range(nx):
                g[k, i] = q[k, i]
            for i in range(mxw):
                tx[k, i] = -hx[k, i]
            _gxT_add(C, tx, mx, k, g)
        for k in range(N):
            for i in range(nw):
                hh[k, i] = r[k, i]
            for i in range(mww):
                tw[k, i] = -hw[k, i]
            _gwT_add(tw, mw, k, hh)
        riccati_solve(A, B, Pm, Kg, Lww, L0, g, hh, c, pv, kff, x, w, lam, u, hwv, N, nx, nw)
        a_p = -np.inf
        a_d = -np.inf
        for k in range(N1):
            _gx(C, x, k, vx)
            for i in range(mxw):
                if mx[k, i] != 0.0:
                    sx[k, i] = hx[k, i] - vx[i]
                    zx[k, i] = -sx[k, i]
                    a_p = max(a_p, -sx[k, i])
                    a_d = max(a_d, -zx[k, i])
                else:
                    sx[k, i] = 1.0
                    zx[k, i] = 0.0
        for k in range(N):
            _gw(w, k, vw)
            for i in range(mww):
                if mw[k, i] != 0.0:
                    sw[k, i] = hw[k, i] - vw[i]
                    zw[k, i] = -sw[k, i]
                    a_p = max(a_p, -sw[k, i])
                    a_d = max(a_d, -zw[k, i])
                else:
                    sw[k, i] = 1.0
                    zw[k, i] = 0.0
        if a_p >= 0.0:
            _axpy(sx, 1.0 + a_p, mx)
            _axpy(sw, 1.0 + a_p, mw)
        if a_d >= 0.0:
            _axpy(zx, 1.0 + a_d, mx)
            _axpy(zw, 1.0 + a_d, mw)
    else:
        for k in range(N1):
            _gx(C, x, k, vx)
            for i in range(mxw):
                if mx[k, i] != 0.0:
                    sx[k, i] = max(hx[k, i] - vx[i], margin)
                    zx[k, i] = max(zx[k, i], margin)
                else:
                    sx[k, i] = 1.0
                    zx[k, i] = 0.0
        for k in range(N):
            _gw(w, k, vw)
            for i in range(mww):
                if mw[k, i] != 0.0:
                    sw[k, i] = max(hw[k, i] - vw[i], margin)
                    zw[k, i] = max(zw[k, i], margin)
                else:
                    sw[k, i] = 1.0
                    zw[k, i] = 0.0

    inaccurate = False
    stalls = 0
    it = 0
    while True:
        _residuals(
            A, B, c, Q, q, R, r, C, hx, hw, mx, mw, x, w, lam, sx, zx, sw, zw,
            rx, rw, re, rgx, rgw, vx, vw,
        )  # fmt: skip
        # -- scales of the stopping test --------------------------------------------------
        xPx = 0.0
        qx = 0.0
        Px_n = 0.0
        Ey_n = 0.0
        for k in range(N1):
            for i in range(nx):
                acc = 0.0
                for j in range(nx):
                    acc += Q[k, i, j] * x[k, j]
                xPx += x[k, i] * acc
                qx += q[k, i] * x[k, i]
                Px_n = max(Px_n, abs(acc))
                Ey_n = max(Ey_n, abs(rx[k, i] - acc - q[k, i]))
        for k in range(N):
            for i in range(nw):
                acc = 0.0
                for j in range(nw):
                    acc += R[k, i, j] * w[k, j]
                xPx += w[k, i] * acc
                qx += r[k, i] * w[k, i]
                Px_n = max(Px_n, abs(acc))
                Ey_n = max(Ey_n, abs(rw[k, i] - acc - r[k, i]))
        sz = 0.0
        hz = 0.0
        Gx_n = 0.0
        h_n = 0.0
        for k in range(N1):
            for i in range(mxw):
                if mx[k, i] != 0.0:
                    sz += sx[k, i] * zx[k, i]
                    hz += hx[k, i] * zx[k, i]
                    Gx_n = max(Gx_n, abs(rgx[k, i] - sx[k, i] + hx[k, i]))
                    h_n = max(h_n, abs(hx[k, i]))
        for k in range(N):
            for i in range(mww):
                if mw[k, i] != 0.0:
                    sz += sw[k, i] * zw[k, i]
                    hz += hw[k, i] * zw[k, i]
                    Gx_n = max(Gx_n, abs(rgw[k, i] - sw[k, i] + hw[k, i]))
                    h_n = max(h_n, abs(hw[k, i]))
        cl = 0.0
        for k in range(N):
            for i in range(nx):
                cl += c[k, i] * lam[k, i]
                Gx_n = max(Gx_n, abs(re[k, i] - c[k, i]))
                h_n = max(h_n, abs(c[k, i]))
        pres = max(_inf(re), _inf(rgx), _inf(rgw))
        dres = max(_inf(rx), _inf(rw))
        pobj = 0.5 * xPx + qx
        dobj = -0.5 * xPx + cl - hz
        p_tol = eps_abs + eps_rel * max(Gx_n, h_n)
        d_tol = eps_abs + eps_rel * max(Px_n, _inf(q), _inf(r), Ey_n)
        o_scale = max(1.0, min(abs(pobj), abs(dobj)))
        if not (np.isfinite(pres) and np.isfinite(dres) and np.isfinite(sz)):
            return NUMERICAL_ERROR, it
        if mi == 0.0:
            # Equality-only: the single Riccati solve above is the answer (or a certificate).
            if pres <= p_tol and dres <= d_tol:
                return SOLVED, 1
            if _dual_certificate(Q, q, R, r, A, B, C, mx, mw, x, w, vx, vw, EPS_SINGULAR):
                return DUAL_INFEASIBLE, 1
            ynorm = _inf(lam)
            if ynorm > 0.0 and Ey_n / ynorm <= EPS_SINGULAR and -cl / ynorm < -EPS_SINGULAR:
                return PRIMAL_INFEASIBLE, 1
            return (DUAL_INFEASIBLE if pres <= p_tol else PRIMAL_INFEASIBLE), 1
        if pres <= p_tol and dres <= d_tol and sz <= eps_abs + eps_rel * o_scale:
            return SOLVED, it
        lo_abs = np.sqrt(eps_abs) if eps_abs > 0 else 1e-5
        lo_rel = np.sqrt(eps_rel) if eps_rel > 0 else 1e-5
        inaccurate = (
            pres <= lo_abs + lo_rel * max(Gx_n, h_n)
            and dres <= lo_abs + lo_rel * max(Px_n, _inf(q), _inf(r), Ey_n)
            and sz <= lo_abs + lo_rel * o_scale
        )
        if it >= max_iter:
            return MAX_ITER, it
        # -- primal infeasibility (Farkas on the normalized duals) ------------------------
        ynorm = max(_inf(lam), _inf(zx), _inf(zw))
        if ynorm > 0.0 and pres > p_tol:
            if Ey_n / ynorm <= EPS_INFEASIBLE and (hz - cl) / ynorm < -EPS_INFEASIBLE:
                return PRIMAL_INFEASIBLE, it
        # -- factor once, predictor and corrector -----------------------------------------
        mu = sz / mi
        for k in range(N1):
            for i in range(mxw):
                Wx[k, i] = mx[k, i] * zx[k, i] / sx[k, i]
                rcx[k, i] = mx[k, i] * sx[k, i] * zx[k, i]
        for k in range(N):
            for i in range(mww):
                Ww[k, i] = mw[k, i] * zw[k, i] / sw[k, i]
                rcw[k, i] = mw[k, i] * sw[k, i] * zw[k, i]
        if not _factor_regularized(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc):
            # A breakdown as the duals run off: accept the certificate at a looser tolerance.
            if ynorm > 0.0 and Ey_n / ynorm <= EPS_SINGULAR and (hz - cl) / ynorm < -EPS_SINGULAR:
                return PRIMAL_INFEASIBLE, it
            return SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR, it
        _newton_step(
            A, B, C, Pm, Kg, Lww, L0, sx, zx, sw, zw, mx, mw, rx, rw, re, rgx, rgw, rcx, rcw,
            g, hh, tx, tw, pv, kff, dx, dw, dlam, dsx, dzx, dsw, dzw, u, hwv, vx, vw, N, nx, nw,
        )  # fmt: skip
        a = _max_step(sx, dsx, 1.0)
        a = _max_step(sw, dsw, a)
        a = _max_step(zx, dzx, a)
        a = _max_step(zw, dzw, a)
        mu_aff = 0.0
        for k in range(N1):
            for i in range(mxw):
                mu_aff += (sx[k, i] + a * dsx[k, i]) * (zx[k, i] + a * dzx[k, i]) * mx[k, i]
        for k in range(N):
            for i in range(mww):
                mu_aff += (sw[k, i] + a * dsw[k, i]) * (zw[k, i] + a * dzw[k, i]) * mw[k, i]
        mu_aff /= mi
        sigma = min(max((mu_aff / mu) ** 3, 0.0), 1.0)
        _copy(dsx_a, dsx)
        _copy(dzx_a, dzx)
        _copy(dsw_a, dsw)
        _copy(dzw_a, dzw)
        for k in range(N1):
            for i in range(mxw):
                rcx[k, i] = mx[k, i] * (sx[k, i] * zx[k, i] + dsx_a[k, i] * dzx_a[k, i] - sigma * mu)
        for k in range(N):
            for i in range(mww):
                rcw[k, i] = mw[k, i] * (sw[k, i] * zw[k, i] + dsw_a[k, i] * dzw_a[k, i] - sigma * mu)
        _newton_step(
            A, B, C, Pm, Kg, Lww, L0, sx, zx, sw, zw, mx, mw, rx, rw, re, rgx, rgw, rcx, rcw,
            g, hh, tx, tw, pv, kff, dx, dw, dlam, dsx, dzx, dsw, dzw, u, hwv, vx, vw, N, nx, nw,
        )  # fmt: skip
        # -- dual infeasibility (a ray of unbounded descent in the step or the iterate) ---
        if dres > d_tol and (
            _dual_certificate(Q, q, R, r, A, B, C, mx, mw, dx, dw, vx, vw, EPS_INFEASIBLE)
            or _dual_certificate(Q, q, R, r, A, B, C, mx, mw, x, w, vx, vw, EPS_INFEASIBLE)
        ):
            return DUAL_INFEASIBLE, it
        a = _max_step(sx, dsx, 1.0)
        a = _max_step(sw, dsw, a)
        a = _max_step(zx, dzx, a)
        a = _max_step(zw, dzw, a)
        alpha = min(1.0, STEP_FRACTION * a)
        if alpha < STALL_STEP:
            stalls += 1
            if stalls >= 3:
                return SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR, it
        else:
            stalls = 0
        _axpy(x, alpha, dx)
        _axpy(w, alpha, dw)
        _axpy(lam, alpha, dlam)
        _axpy(sx, alpha, dsx)
        _axpy(zx, alpha, dzx)
        _axpy(sw, alpha, dsw)
        _axpy(zw, alpha, dzw)
        it += 1


# -- primal-dual active-set method ----------------------------------------------------------

#: Status of :func:`active_set_staged` asking the caller to fall back to the interior point.
FALLBACK = -1
#: Passes that update every row of the working set at once; later passes change one row.
FULL_PASSES = 4
#: Smallest pivot of the Schur complement's Cholesky factor, relative to its largest
#: diagonal entry, taken as independent held rows.
SCHUR_PIVOT = 1e-12


#: Kinds of bound rows in the row tables of :func:`row_tables`.
ROW_X, ROW_W, ROW_C = 0, 1, 2


def row_tables(N: int, nx: int, nw: int, nc: int) -> np.ndarray:
    """``(3, rows)`` int table of the bound rows in canonical order (x, w, C rows): kind
    (``ROW_X``, ``ROW_W``, ``ROW_C``), stage ``k`` and index ``i`` within the stage, so that
    the kernels never divide row numbers by the stage widths."""
    kinds, stages, index = [], [], []
    for kind, n_stages, width in ((ROW_X, N + 1, nx), (ROW_W, N, nw), (ROW_C, N + 1, nc)):
        kinds.append(np.full(n_stages * width, kind))
        stages.append(np.repeat(np.arange(n_stages), width))
        index.append(np.tile(np.arange(width), n_stages))
    return np.stack([np.concatenate(kinds), np.concatenate(stages), np.concatenate(index)]).astype(np.int64)


def active_set_work(N: int, nx: int, nw: int, nc: int, cap: int) -> tuple[np.ndarray, np.ndarray]:
    """Work arrays of :func:`active_set_staged` for at most ``cap`` held rows: an int array
    (row tables, column of each row, held rows) and a float array (row bounds, the
    columns ``c_j``, the Schur complement and its factor), allocated once per structure."""
    mr = (N + 1) * nx + N * nw + (N + 1) * nc
    iw = np.zeros(5 * mr + cap, dtype=np.int64)
    iw[: 3 * mr] = row_tables(N, nx, nw, nc).reshape(-1)
    fw = np.zeros(2 * mr + cap * ((N + 1) * nx + N * nw + N * nx) + 2 * cap * cap + 2 * cap)
    return iw, fw


@_jit
def _row_value(kind, k, i, C, X, Wv):
    """Value of a bound row (kind, stage, index) at the point ``(X, Wv)``."""
    if kind == ROW_X:
        return X[k, i]
    if kind == ROW_W:
        return Wv[k, i]
    acc = 0.0
    for l in range(X.shape[1]):
        acc += C[k, i, l] * X[k, l]
    return acc


@_jit
def _col_value(kind, k, i, C, cx, cw, col):
    """Value of a bound row (kind, stage, index) at column ``col`` of ``(cx, cw)``."""
    if kind == ROW_X:
        return cx[col, k, i]
    if kind == ROW_W:
        return cw[col, k, i]
    acc = 0.0
    for l in range(cx.shape[2]):
        acc += C[k, i, l] * cx[col, k, l]
    return acc


@_jit
def _riccati_column(
    A, B, C, Pm, Kg, Lww, L0, kind, kj, ij, pv, kff, u, hwv, cx, cw, cl, col, N, nx, nw, nc, b_eye=False
):  # fmt: skip
    r"""Column ``col``: the solution ``c_j = -M F_j'`` of the LQ problem of the module
    docstring for the linear term ``F_j'`` of one bound row (``e = 0``), with the
    factorization of :func:`riccati_factor`.

    The right-hand side lives at stage ``kj`` alone, so ``p_k = 0`` and ``kff_k = 0`` for
    ``k > kj`` and the backward pass starts there (stage ``kj``: ``p = F_j'`` for a row on
    ``x_kj``; ``kff = -H_ww^{-1} e_i``, ``p = K' e_i`` for a row on ``w_kj``). The forward
    pass runs over the whole window (``dw_k = K_k dx_k`` past ``kj``). ``b_eye`` as in
    :func:`riccati_factor`.
    """
    N1 = N + 1
    A = as_shape(A, (N, nx, nx))
    B = as_shape(B, (N, nx, nw))
    C = as_shape(C, (N1, nc, nx))
    Pm = as_shape(Pm, (N1, nx, nx))
    Kg = as_shape(Kg, (N, nw, nx))
    Lww = as_shape(Lww, (N, nw, nw))
    L0 = as_shape(L0, (nx, nx))
    pv = as_shape(pv, (N1, nx))
    kff = as_shape(kff, (N, nw))
    u = as_shape(u, (nx,))
    hwv = as_shape(hwv, (nw,))
    # stage kj
    if kind == ROW_W:
        for i in range(nw):
            hwv[i] = 1.0 if i == ij else 0.0
        for i in range(nw):
            acc = hwv[i]
            for l in range(i):
                acc -= Lww[kj, i, l] * kff[kj, l]
            kff[kj, i] = acc / Lww[kj, i, i]
        for i in range(nw - 1, -1, -1):
            acc = kff[kj, i]
            for l in range(i + 1, nw):
                acc -= Lww[kj, l, i] * kff[kj, l]
            kff[kj, i] = acc / Lww[kj, i, i]
        for i in range(nw):
            kff[kj, i] = -kff[kj, i]
        for i in range(nx):
            pv[kj, i] = Kg[kj, ij, i]
    else:
        for i in range(nx):
            pv[kj, i] = (1.0 if i == ij else 0.0) if kind == ROW_X else C[kj, ij, i]
        if kj < N:
            for i in range(nw):
                kff[kj, i] = 0.0
    # backward over k < kj (g = h = e = 0 there)
    for k in range(kj - 1, -1, -1):
        for i in range(nw):
            if b_eye:
                hwv[i] = 0.0 + pv[k + 1, i]
                continue
            acc = 0.0
            for l in range(nx):
                acc += B[k, l, i] * pv[k + 1, l]
            hwv[i] = acc
        for i in range(nw):
            acc = hwv[i]
            for l in range(i):
                acc -= Lww[k, i, l] * kff[k, l]
            kff[k, i] = acc / Lww[k, i, i]
        for i in range(nw - 1, -1, -1):
            acc = kff[k, i]
            for l in range(i + 1, nw):
                acc -= Lww[k, l, i] * kff[k, l]
            kff[k, i] = acc / Lww[k, i, i]
        for i in range(nw):
            kff[k, i] = -kff[k, i]
        for i in range(nx):
            acc = 0.0
            for l in range(nx):
                acc += A[k, l, i] * pv[k + 1, l]
            for l in range(nw):
                acc += Kg[k, l, i] * hwv[l]
            u[i] = acc
        for i in range(nx):
            pv[k, i] = u[i]
    # dx_0 = -P_0^{-1} p_0
    for i in range(nx):
        acc = pv[0, i]
        for l in range(i):
            acc -= L0[i, l] * cx[col, 0, l]
        cx[col, 0, i] = acc / L0[i, i]
    for i in range(nx - 1, -1, -1):
        acc = cx[col, 0, i]
        for l in range(i + 1, nx):
            acc -= L0[l, i] * cx[col, 0, l]
        cx[col, 0, i] = acc / L0[i, i]
    for i in range(nx):
        cx[col, 0, i] = -cx[col, 0, i]
    for k in range(N):
        ff = k <= kj
        for i in range(nw):
            acc = kff[k, i] if ff else 0.0
            for j in range(nx):
                acc += Kg[k, i, j] * cx[col, k, j]
            cw[col, k, i] = acc
        for i in range(nx):
            acc = 0.0
            for j in range(nx):
                acc += A[k, i, j] * cx[col, k, j]
            if b_eye:
                acc += cw[col, k, i]
            else:
                for j in range(nw):
                    acc += B[k, i, j] * cw[col, k, j]
            cx[col, k + 1, i] = acc
        pf = k + 1 <= kj
        for i in range(nx):
            acc = pv[k + 1, i] if pf else 0.0
            for j in range(nx):
                acc += Pm[k + 1, i, j] * cx[col, k + 1, j]
            cl[col, k, i] = acc


@_jit
def active_set_staged(
    buf: np.ndarray,
    off: np.ndarray,
    N: int,
    nx: int,
    nw: int,
    nc: int,
    eps_abs: float,
    eps_rel: float,
    max_iter: int,
    cap: int,
    act: np.ndarray,
    y: np.ndarray,
    iw: np.ndarray,
    fw: np.ndarray,
    b_eye: bool = False,
) -> tuple[int, int]:
    r"""Primal-dual active-set method on the staged QP in ``buf`` (see ``ipm_staged``).

    ``act`` (one entry per bound row, canonical order: x rows, w rows, C rows) is the
    working set on entry (the warm start: +1 held at the upper bound, -1 at the lower,
    0 free) and the optimal active set on return; ``y`` receives the bound rows'
    multipliers, ``lam`` (in ``buf``) those of the dynamics, ``x, w`` the solution.
    ``iw, fw`` are the work arrays of :func:`active_set_work` for ``cap`` held rows (no
    allocation here).

    The LQ problem without bounds is factored once (barrier-free Riccati, ``W = 0``) and
    solved for ``z_0``; each bound row ``j`` held in the working set adds one Riccati solve
    ``c_j = -M F_j'`` (``M`` the inverse of the reduced KKT matrix; cached for the call;
    its backward pass starts at the row's stage, :func:`_riccati_column`), and the
    working-set solution is ``z = z_0 + sum_j nu_j c_j`` with the Schur complement
    ``S nu = F z_0 - f``, ``S = F M F'`` (Cholesky). The working set is then updated as in
    the primal-dual active-set (semismooth Newton) method: a held row whose multiplier has
    the wrong sign is released, a free row that is violated is added (all at once for the
    first ``FULL_PASSES`` passes, then one row per pass -- the worst multiplier, else the
    most violated row -- which breaks the cycles the all-at-once rule can fall into); no
    change means the KKT conditions hold exactly. Returns ``(SOLVED, iterations)`` or
    ``(FALLBACK, it)`` when the Riccati or Schur factorization fails, more than ``cap`` rows
    are held, or ``max_iter`` passes do not settle (the caller then runs the interior point).
    ``b_eye``: every ``B_k`` is the identity (:func:`riccati_factor`).
    """
    N1 = N + 1
    mxw = 2 * nx + 2 * nc
    mww = 2 * nw
    A = _v3(buf, off, AT_A, N, nx, nx)
    B = _v3(buf, off, AT_B, N, nx, nw)
    Kg = _v3(buf, off, AT_Kg, N, nw, nx)
    C = _v3(buf, off, AT_C, N1, nc, nx)
    G_Q = _v4(buf, off, AT_G_Q, SIZE_G_Q, N1, nx, nx)
    G_R = _v4(buf, off, AT_G_R, SIZE_G_R, N, nw, nw)
    G_X = _v3(buf, off, AT_G_X, SIZE_G_X, N1, nx)
    G_L = _v3(buf, off, AT_G_L, SIZE_G_L, N, nx)
    G_W = _v3(buf, off, AT_G_W, SIZE_G_W, N, nw)
    G_MX = _v3(buf, off, AT_G_MX, SIZE_G_MX, N1, mxw)
    G_MW = _v3(buf, off, AT_G_MW, SIZE_G_MW, N, mww)
    G_F = _v3(buf, off, AT_G_F, SIZE_G_F, nx, nx)
    Gm = _v2(buf, off, AT_Gm, nx, nw)
    H = _v2(buf, off, AT_H, nw, nw)
    u = _v1(buf, off, AT_u, nx)
    hwv = _v1(buf, off, AT_hwv, nw)
    c = G_L[IX_c]
    lam = G_L[IX_lam]
    dlam = G_L[IX_dlam]
    Q = G_Q[IX_Q]
    Pm = G_Q[IX_Pm]
    R = G_R[IX_R]
    Lww = G_R[IX_Lww]
    q = G_X[IX_q]
    x = G_X[IX_x]
    pv = G_X[IX_pv]
    dx = G_X[IX_dx]
    r = G_W[IX_r]
    w = G_W[IX_w]
    kff = G_W[IX_kff]
    dw = G_W[IX_dw]
    hx = G_MX[IX_hx]
    mx = G_MX[IX_mx]
    Wx = G_MX[IX_Wx]
    hw = G_MW[IX_hw]
    mw = G_MW[IX_mw]
    Ww = G_MW[IX_Ww]
    L0 = G_F[IX_L0]
    F = G_F[IX_F]
    x0, w0, l0 = dx, dw, dlam  # z_0 in the step arrays

    mr = act.size
    nX = N1 * nx
    nW = N * nw
    kinds = iw[:mr]
    stage = iw[mr : 2 * mr]
    index = iw[2 * mr : 3 * mr]
    col_of = iw[3 * mr : 4 * mr]
    rows = iw[4 * mr : 4 * mr + cap]
    lbs = fw[:mr]
    ubs = fw[mr : 2 * mr]
    o = 2 * mr
    cx = as_shape(fw[o : o + cap * nX], (cap, N1, nx))
    o += cap * nX
    cw = as_shape(fw[o : o + cap * nW], (cap, N, nw))
    o += cap * nW
    cl = as_shape(fw[o : o + cap * N * nx], (cap, N, nx))
    o += cap * N * nx
    S = as_shape(fw[o : o + cap * cap], (cap, cap))
    o += cap * cap
    Ls = as_shape(fw[o : o + cap * cap], (cap, cap))
    o += cap * cap
    nu = fw[o : o + cap]
    work = fw[o + cap : o + 2 * cap]

    for k in range(N1):
        for i in range(mxw):
            Wx[k, i] = 0.0
    for k in range(N):
        for i in range(mww):
            Ww[k, i] = 0.0
    if not riccati_factor(A, B, Q, R, C, Wx, Ww, Pm, Kg, Lww, L0, F, Gm, H, N, nx, nw, nc, b_eye):
        return FALLBACK, 0
    riccati_solve(A, B, Pm, Kg, Lww, L0, q, r, c, pv, kff, x0, w0, l0, u, hwv, N, nx, nw, b_eye)

    # row bounds (infinite where the mask is 0), stage by stage; an equality row is held
    j = 0
    for k in range(N1):
        for i in range(nx):
            ubs[j] = hx[k, i] if mx[k, i] != 0.0 else np.inf
            lbs[j] = -hx[k, nx + i] if mx[k, nx + i] != 0.0 else -np.inf
            j += 1
    for k in range(N):
        for i in range(nw):
            ubs[j] = hw[k, i] if mw[k, i] != 0.0 else np.inf
            lbs[j] = -hw[k, nw + i] if mw[k, nw + i] != 0.0 else -np.inf
            j += 1
    for k in range(N1):
        for i in range(nc):
            ubs[j] = hx[k, 2 * nx + i] if mx[k, 2 * nx + i] != 0.0 else np.inf
            lbs[j] = -hx[k, 2 * nx + nc + i] if mx[k, 2 * nx + nc + i] != 0.0 else -np.inf
            j += 1
    for j in range(mr):
        col_of[j] = -1
        if lbs[j] == ubs[j]:
            act[j] = 1  # an equality row is always held; its multiplier has either sign
        elif (act[j] > 0 and ubs[j] == np.inf) or (act[j] < 0 and lbs[j] == -np.inf):
            act[j] = 0
    ncol = 0
    for it in range(max_iter):
        na = 0
        for j in range(mr):
            if act[j] != 0:
                if na >= cap:
                    return FALLBACK, it
                rows[na] = j
                na += 1
        # columns c_j = -M F_j' of the newly held rows (one partial Riccati solve each)
        for a in range(na):
            j = rows[a]
            if col_of[j] >= 0:
                continue
            if ncol >= cap:
                return FALLBACK, it
            _riccati_column(
                A, B, C, Pm, Kg, Lww, L0, kinds[j], stage[j], index[j], pv, kff, u, hwv, cx, cw, cl, ncol,
                N, nx, nw, nc, b_eye,
            )  # fmt: skip
            col_of[j] = ncol
            ncol += 1
        # Schur complement S nu = F z_0 - f,  S_ab = -F_a c_b
        for a in range(na):
            ja = rows[a]
            kind_a, k_a, i_a = kinds[ja], stage[ja], index[ja]
            fz0 = _row_value(kind_a, k_a, i_a, C, x0, w0)
            nu[a] = fz0 - (ubs[ja] if act[ja] > 0 else lbs[ja])
            for b in range(na):
                S[a, b] = -_col_value(kind_a, k_a, i_a, C, cx, cw, col_of[rows[b]])
        for a in range(na):
            for b in range(a):
                v = 0.5 * (S[a, b] + S[b, a])
                S[a, b] = v
                S[b, a] = v
        if na > 0:
            Sa = S[:na, :na]
            La = Ls[:na, :na]
            if not _cholesky(Sa, La):
                return FALLBACK, it
            # dependent held rows (a singular S) are not always caught by a zero pivot
            s_max = 0.0
            l_min = np.inf
            for a in range(na):
                s_max = max(s_max, S[a, a])
                l_min = min(l_min, Ls[a, a] * Ls[a, a])
            if l_min <= SCHUR_PIVOT * s_max:
                return FALLBACK, it
            for a in range(na):
                work[a] = nu[a]
            _chol_solve(La, work, nu)
        # z = z_0 + sum nu_b c_b
        for k in range(N1):
            for i in range(nx):
                x[k, i] = x0[k, i]
        for k in range(N):
            for i in range(nw):
                w[k, i] = w0[k, i]
            for i in range(nx):
                lam[k, i] = l0[k, i]
        for b in range(na):
            cb = col_of[rows[b]]
            nb = nu[b]
            for k in range(N1):
                for i in range(nx):
                    x[k, i] += nb * cx[cb, k, i]
            for k in range(N):
                for i in range(nw):
                    w[k, i] += nb * cw[cb, k, i]
                for i in range(nx):
                    lam[k, i] += nb * cl[cb, k, i]
        # working-set update: all rows at once for the first passes, then (against cycling)
        # one row per pass, the worst multiplier first, else the most violated row
        ymax = 0.0
        for a in range(na):
            ymax = max(ymax, abs(nu[a]))
        y_tol = eps_abs + eps_rel * ymax
        single = it >= FULL_PASSES
        changed = False
        worst = 0.0
        worst_row = -1
        for j in range(mr):
            y[j] = 0.0
        for a in range(na):
            j = rows[a]
            y[j] = nu[a]
            if lbs[j] == ubs[j]:
                continue
            wrong = -nu[a] if act[j] > 0 else nu[a]
            if wrong > y_tol:
                if single:
                    if wrong > worst:
                        worst = wrong
                        worst_row = j
                else:
                    act[j] = 0
                    changed = True
        if single and worst_row >= 0:
            act[worst_row] = 0
            changed = True
        if not (single and changed):
            worst = 0.0
            worst_row = -1
            worst_side = 0
            # stage by stage, the row values inline (a helper call per row costs reference
            # counting of its array arguments, several times the comparison itself)
            j = 0
            for kind in range(3):
                n_st = N if kind == ROW_W else N1
                width = nx if kind == ROW_X else nw if kind == ROW_W else nc
                for k in range(n_st):
                    for i in range(width):
                        ub = ubs[j]
                        lb = lbs[j]
                        if act[j] != 0 or (ub == np.inf and lb == -np.inf):
                            j += 1
                            continue
                        if kind == ROW_X:
                            v = x[k, i]
                        elif kind == ROW_W:
                            v = w[k, i]
                        else:
                            v = 0.0
                            for l in range(nx):
                                v += C[k, i, l] * x[k, l]
                        over = v - ub - eps_abs - eps_rel * abs(ub)
                        under = lb - eps_abs - eps_rel * abs(lb) - v
                        if over > 0.0 or under > 0.0:
                            side = 1 if over > 0.0 else -1
                            viol = over if over > 0.0 else under
                            if single:
                                if viol > worst:
                                    worst = viol
                                    worst_row = j
                                    worst_side = side
                            else:
                                act[j] = side
                                changed = True
                        j += 1
            if single and worst_row >= 0:
                act[worst_row] = worst_side
                changed = True
        if not changed:
            # the held rows must sit on their bounds (else the working set was inconsistent)
            for a in range(na):
                j = rows[a]
                f = ubs[j] if act[j] > 0 else lbs[j]
                v = _row_value(kinds[j], stage[j], index[j], C, x, w)
                if abs(v - f) > 10.0 * (eps_abs + eps_rel * abs(f)):
                    return FALLBACK, it + 1
            return SOLVED, it + 1
    return FALLBACK, max_iter


@njit(cache=True, nogil=True)
def shift_active(act: np.ndarray, N: int, nx: int, nw: int, nc: int, steps: int) -> None:
    """Shift each group (x rows, w rows, C rows) of the active set ``act`` by ``steps`` stages
    toward stage 0, in place; the newest stages become free (0)."""
    start = 0
    for stages, width in ((N + 1, nx), (N, nw), (N + 1, nc)):
        for k in range(stages):
            for i in range(width):
                src = k + steps
                act[start + k * width + i] = act[start + src * width + i] if src < stages else 0
        start += stages * width


@_jit
def multipliers_from_slacks(
    zx: np.ndarray, zw: np.ndarray, sx: np.ndarray, sw: np.ndarray, nc: int, y: np.ndarray, act: np.ndarray
) -> None:
    """Bound multipliers ``y = z_upper - z_lower`` of an interior-point answer and its active
    set ``act`` (+1 / -1 where the upper / lower multiplier exceeds its slack, else 0), in the
    canonical row order: x rows, w rows, C rows."""
    N1 = zx.shape[0]
    N = zw.shape[0]
    nx = (zx.shape[1] - 2 * nc) // 2
    nw = zw.shape[1] // 2
    p = 0
    for k in range(N1):
        for i in range(nx):
            _multiplier(zx[k, i], zx[k, nx + i], sx[k, i], sx[k, nx + i], y, act, p)
            p += 1
    for k in range(N):
        for i in range(nw):
            _multiplier(zw[k, i], zw[k, nw + i], sw[k, i], sw[k, nw + i], y, act, p)
            p += 1
    for k in range(N1):
        for i in range(nc):
            j = 2 * nx + i
            _multiplier(zx[k, j], zx[k, j + nc], sx[k, j], sx[k, j + nc], y, act, p)
            p += 1


@_jit
def _multiplier(
    z_up: float, z_lo: float, s_up: float, s_lo: float, y: np.ndarray, act: np.ndarray, p: int
) -> None:
    y[p] = z_up - z_lo
    if z_up > s_up:
        act[p] = 1
    elif z_lo > s_lo:
        act[p] = -1
    else:
        act[p] = 0

"""Compiled kernels of :mod:`solvers.verify`: the measures of an answer and the verdict.

The maths, the tolerances and the verdicts are stated in :mod:`solvers.verify`.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import overload

from solvers._views import as_shape, shaped

SAFETY = 10.0
LOOSE = 1e3
EPS_REL_FLOOR = 1e-10

#: Kernel verdicts (NONFINITE: the answer itself holds NaN or inf).
PASS, INACCURATE, FAIL, NONFINITE = 0, 1, 2, 3
#: Positions in the kernel's output vector (the measures, for diagnostics and tests).
R_P, S_P, R_D, S_D, GAP, S_F, Y_1 = range(7)
N_MEASURES = 7

_jit = njit(cache=True, nogil=True, error_model="numpy")
_inline = njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def _verdict(out: np.ndarray, eps_abs: float, eps_rel: float) -> int:
    """PASS / INACCURATE / FAIL for the measures in ``out`` (module docstring)."""
    e_rel = max(eps_rel, EPS_REL_FLOOR)
    t_p = SAFETY * (eps_abs + e_rel * out[S_P])
    t_d = SAFETY * (eps_abs + e_rel * out[S_D])
    t_g = SAFETY * (eps_abs + e_rel * out[S_F]) + t_p * out[Y_1]
    r_p, r_d, g = out[R_P], out[R_D], out[GAP]
    if not (np.isfinite(r_p) and np.isfinite(r_d) and np.isfinite(g)):
        return FAIL
    if r_p <= t_p and r_d <= t_d and g <= t_g:
        return PASS
    if r_p <= LOOSE * t_p and r_d <= LOOSE * t_d and g <= LOOSE * t_g:
        return INACCURATE
    return FAIL


def _finite(v: np.ndarray) -> bool:
    """Whether every entry of ``v`` is finite (compiled only, :func:`_finite_typed`)."""
    return bool(np.isfinite(v).all())


@overload(_finite)
def _finite_typed(v):  # type: ignore[no-untyped-def]
    """:func:`_finite` by the layout of ``v``: a flat loop over a C-contiguous array
    (``v.flat[t]`` would work the index out of ``t`` by divisions), else ``v.flat``."""
    if isinstance(v, types.Array) and v.layout == "C":

        def finite_c(v):  # type: ignore[no-untyped-def]
            f = shaped(v, (v.size,))
            for t in range(f.size):
                if not np.isfinite(f[t]):
                    return False
            return True

        return finite_c

    def finite_any(v):  # type: ignore[no-untyped-def]
        for t in range(v.size):
            if not np.isfinite(v.flat[t]):
                return False
        return True

    return finite_any


@_jit
def _rows(Ax: np.ndarray, l: np.ndarray, u: np.ndarray, y: np.ndarray, out: np.ndarray) -> None:
    """Primal residual, its scale, wrong-signed multipliers (into ``R_D``), gap, ``||y||_1``."""
    r_p = out[R_P]
    s_p = out[S_P]
    wrong = out[R_D]
    gap = out[GAP]
    y1 = out[Y_1]
    for i in range(Ax.size):
        a = Ax[i]
        yi = y[i]
        s_p = max(s_p, abs(a))
        lo, hi = l[i], u[i]
        lo_finite = lo > -np.inf
        hi_finite = hi < np.inf
        if lo_finite:
            s_p = max(s_p, abs(lo))
            r_p = max(r_p, lo - a)
        if hi_finite:
            s_p = max(s_p, abs(hi))
            r_p = max(r_p, a - hi)
        if yi > 0.0:
            if hi_finite:
                gap += yi * max(hi - a, 0.0)
            else:
                wrong = max(wrong, yi)
        elif yi < 0.0:
            if lo_finite:
                gap -= yi * max(a - lo, 0.0)
            else:
                wrong = max(wrong, -yi)
        y1 += abs(yi)
    out[R_P], out[S_P], out[R_D], out[GAP], out[Y_1] = r_p, s_p, wrong, gap, y1


@_jit
def measure_qp(
    Pp: np.ndarray, Pi: np.ndarray, Pd: np.ndarray,
    Ap: np.ndarray, Ai: np.ndarray, Ad: np.ndarray,
    q: np.ndarray, l: np.ndarray, u: np.ndarray, x: np.ndarray, y: np.ndarray,
    eps_abs: float, eps_rel: float, out: np.ndarray,
) -> int:  # fmt: skip
    """The measures of ``(x, y)`` on the CSC data of ``P`` (full) and ``A`` into ``out``;
    returns the verdict (:func:`_verdict`)."""
    n = q.size
    if not (_finite(x) and _finite(y)):
        return NONFINITE
    Ax = np.zeros(l.size)
    r_d = 0.0
    s_d = 0.0
    xPx = 0.0
    qx = 0.0
    for j in range(n):
        xj = x[j]
        px = 0.0
        for k in range(Pp[j], Pp[j + 1]):
            px += Pd[k] * x[Pi[k]]
        aty = 0.0
        for k in range(Ap[j], Ap[j + 1]):
            i = Ai[k]
            aty += Ad[k] * y[i]
            Ax[i] += Ad[k] * xj
        r_d = max(r_d, abs(px + q[j] + aty))
        s_d = max(s_d, abs(px), abs(q[j]), abs(aty))
        xPx += xj * px
        qx += q[j] * xj
    out[:] = 0.0
    _rows(Ax, l, u, y, out)
    out[R_D] = max(out[R_D], r_d)
    out[S_D] = s_d
    out[S_F] = max(abs(xPx), abs(qx), 1.0)
    return _verdict(out, eps_abs, eps_rel)


@_jit
def measure_buffer(
    buf: np.ndarray, o_P: int, o_A: int, o_q: int, o_l: int, o_u: int,
    Pp: np.ndarray, Pi: np.ndarray, Ap: np.ndarray, Ai: np.ndarray,
    x: np.ndarray, y: np.ndarray, eps_abs: float, eps_rel: float, out: np.ndarray,
) -> int:  # fmt: skip
    """:func:`measure_qp` on a problem whose values lie in one buffer (a stage layout's,
    :mod:`solvers.staged_layout`): ``P.data`` (full) at ``o_P``, ``A.data`` at ``o_A``, and
    ``q``, ``l``, ``u`` at ``o_q``, ``o_l``, ``o_u``; the patterns ``Pp, Pi``, ``Ap, Ai``."""
    n = Pp.size - 1
    m = y.size
    return measure_qp(
        Pp, Pi, buf[o_P : o_P + Pp[n]], Ap, Ai, buf[o_A : o_A + Ap[n]], buf[o_q : o_q + n],
        buf[o_l : o_l + m], buf[o_u : o_u + m], x, y, eps_abs, eps_rel, out,
    )  # fmt: skip


@_inline
def measure_staged(
    A: np.ndarray, B: np.ndarray, c: np.ndarray, Q: np.ndarray, q: np.ndarray,
    R: np.ndarray, r: np.ndarray, C: np.ndarray, hx: np.ndarray, mx: np.ndarray,
    hw: np.ndarray, mw: np.ndarray, x: np.ndarray, w: np.ndarray, lam: np.ndarray,
    y: np.ndarray, eps_abs: float, eps_rel: float, out: np.ndarray,
) -> int:  # fmt: skip
    """The measures of :func:`measure_qp` on a stage-wise window and its answer.

    Stage data as held by ``kkt-riccati`` (bounds as ``hx = [x_ub, -x_lb, d_ub, -d_lb]``
    with mask ``mx``, ``hw = [w_ub, -w_lb]`` with ``mw``), the answer ``x (N+1, nx)``,
    ``w (N, nw)``, ``lam (N, nx)`` and the bound multipliers ``y`` in the canonical row
    order (x rows, w rows, C rows). Rows in the canonical order: dynamics, x, w, C.
    """
    N1, nx = x.shape
    N = N1 - 1
    nw = w.shape[1]
    nc = C.shape[1]
    nX, nW = N1 * nx, N * nw
    if not (_finite(x) and _finite(w) and _finite(lam) and _finite(y)):
        return NONFINITE
    for t in range(out.size):
        out[t] = 0.0
    r_p = 0.0
    s_p = 0.0
    r_d = 0.0
    s_d = 0.0
    wrong = 0.0
    gap = 0.0
    y1 = 0.0
    xPx = 0.0
    qx = 0.0
    for k in range(N):  # dynamics rows: A_k x_k + B_k w_k - x_{k+1} = -c_k
        for i in range(nx):
            a = -x[k + 1, i]
            for j in range(nx):
                a += A[k, i, j] * x[k, j]
            for j in range(nw):
                a += B[k, i, j] * w[k, j]
            r_p = max(r_p, abs(a + c[k, i]))
            s_p = max(s_p, abs(a), abs(c[k, i]))
            yi = lam[k, i]
            gap += abs(yi) * max(-c[k, i] - a if yi > 0.0 else a + c[k, i], 0.0)
            y1 += abs(yi)
    for k in range(N1):
        for i in range(nx):  # stationarity in x_k
            px = 0.0
            for j in range(nx):
                px += Q[k, i, j] * x[k, j]
            aty = y[k * nx + i]
            if k < N:
                for j in range(nx):
                    aty += A[k, j, i] * lam[k, j]
            if k > 0:
                aty -= lam[k - 1, i]
            for j in range(nc):
                aty += C[k, j, i] * y[nX + nW + k * nc + j]
            r_d = max(r_d, abs(px + q[k, i] + aty))
            s_d = max(s_d, abs(px), abs(q[k, i]), abs(aty))
            xPx += x[k, i] * px
            qx += q[k, i] * x[k, i]
    for k in range(N):
        for i in range(nw):  # stationarity in w_k
            pw = 0.0
            for j in range(nw):
                pw += R[k, i, j] * w[k, j]
            aty = y[nX + k * nw + i]
            for j in range(nx):
                aty += B[k, j, i] * lam[k, j]
            r_d = max(r_d, abs(pw + r[k, i] + aty))
            s_d = max(s_d, abs(pw), abs(r[k, i]), abs(aty))
            xPx += w[k, i] * pw
            qx += r[k, i] * w[k, i]
    out[R_P], out[S_P], out[R_D], out[GAP], out[Y_1] = r_p, s_p, wrong, gap, y1
    for k in range(N1):  # bound rows: x_k, then C_k x_k
        for i in range(nx):
            _bound(x[k, i], hx[k, i], mx[k, i], hx[k, nx + i], mx[k, nx + i], y[k * nx + i], out)
        for i in range(nc):
            a = 0.0
            for j in range(nx):
                a += C[k, i, j] * x[k, j]
            t = 2 * nx + i
            _bound(a, hx[k, t], mx[k, t], hx[k, t + nc], mx[k, t + nc], y[nX + nW + k * nc + i], out)
    for k in range(N):
        for i in range(nw):
            _bound(w[k, i], hw[k, i], mw[k, i], hw[k, nw + i], mw[k, nw + i], y[nX + k * nw + i], out)
    out[R_D] = max(out[R_D], r_d)
    out[S_D] = s_d
    out[S_F] = max(abs(xPx), abs(qx), 1.0)
    return _verdict(out, eps_abs, eps_rel)


@_inline
def _bound(a: float, h_up: float, m_up: float, h_lo: float, m_lo: float, yi: float, out: np.ndarray) -> None:
    """One bound row ``-h_lo <= a <= h_up`` (sides present where the mask is nonzero)."""
    s_p = max(out[S_P], abs(a))
    if m_lo != 0.0:
        s_p = max(s_p, abs(h_lo))
        out[R_P] = max(out[R_P], -h_lo - a)
    if m_up != 0.0:
        s_p = max(s_p, abs(h_up))
        out[R_P] = max(out[R_P], a - h_up)
    out[S_P] = s_p
    if yi > 0.0:
        if m_up != 0.0:
            out[GAP] += yi * max(h_up - a, 0.0)
        else:
            out[R_D] = max(out[R_D], yi)
    elif yi < 0.0:
        if m_lo != 0.0:
            out[GAP] -= yi * max(a + h_lo, 0.0)
        else:
            out[R_D] = max(out[R_D], -yi)
    out[Y_1] += abs(yi)


@_jit
def measure_packed(
    buf: np.ndarray,
    off: np.ndarray,
    shp: np.ndarray,
    y: np.ndarray,
    eps_abs: float,
    eps_rel: float,
    out: np.ndarray,
) -> int:
    """:func:`measure_staged` on stage arrays that are all views of one buffer ``buf``:
    field ``i`` (in :data:`_STAGED_FIELDS` order) starts at ``off[i]`` with shape ``shp[i]``
    (three entries; 2-D fields use the first two). One call with seven arguments instead of
    nineteen: the unboxing of each array argument is most of a small kernel's call cost. The
    views are made one by one (:func:`_f3`, :func:`_f2`; a list of them costs an allocation
    and reference counting per entry, more than the measures)."""
    return measure_staged(
        _f3(buf, off, shp, 0), _f3(buf, off, shp, 1), _f2(buf, off, shp, 2), _f3(buf, off, shp, 3),
        _f2(buf, off, shp, 4), _f3(buf, off, shp, 5), _f2(buf, off, shp, 6), _f3(buf, off, shp, 7),
        _f2(buf, off, shp, 8), _f2(buf, off, shp, 9), _f2(buf, off, shp, 10), _f2(buf, off, shp, 11),
        _f2(buf, off, shp, 12), _f2(buf, off, shp, 13), _f2(buf, off, shp, 14), y, eps_abs, eps_rel, out,
    )  # fmt: skip


@_jit
def measure_window(
    buf: np.ndarray,
    off: np.ndarray,
    shp: np.ndarray,
    y: np.ndarray,
    eps_abs: float,
    eps_rel: float,
    out: np.ndarray,
    N: int,
    nx: int,
    nw: int,
    nc: int,
) -> int:
    """:func:`measure_packed` on ``kkt-riccati``'s buffer when the caller knows the window's
    dimensions (constants in a compiled loop): the fields are seen at the shapes these give
    (checked against ``shp``; :func:`measure_packed` where they differ), so that the loops of
    :func:`measure_staged` run at fixed trip counts. The same operations in the same order."""
    N1 = N + 1
    mx = 2 * nx + 2 * nc
    if not (
        _is(shp, 0, N, nx, nx) and _is(shp, 1, N, nx, nw) and _is(shp, 2, N, nx, 1)
        and _is(shp, 3, N1, nx, nx) and _is(shp, 4, N1, nx, 1) and _is(shp, 5, N, nw, nw)
        and _is(shp, 6, N, nw, 1) and _is(shp, 7, N1, nc, nx) and _is(shp, 8, N1, mx, 1)
        and _is(shp, 9, N1, mx, 1) and _is(shp, 10, N, 2 * nw, 1) and _is(shp, 11, N, 2 * nw, 1)
        and _is(shp, 12, N1, nx, 1) and _is(shp, 13, N, nw, 1) and _is(shp, 14, N, nx, 1)
    ):  # fmt: skip
        return measure_packed(buf, off, shp, y, eps_abs, eps_rel, out)
    return measure_staged(
        _g3(buf, off, 0, N, nx, nx), _g3(buf, off, 1, N, nx, nw), _g2(buf, off, 2, N, nx),
        _g3(buf, off, 3, N1, nx, nx), _g2(buf, off, 4, N1, nx), _g3(buf, off, 5, N, nw, nw),
        _g2(buf, off, 6, N, nw), _g3(buf, off, 7, N1, nc, nx), _g2(buf, off, 8, N1, mx),
        _g2(buf, off, 9, N1, mx), _g2(buf, off, 10, N, 2 * nw), _g2(buf, off, 11, N, 2 * nw),
        _g2(buf, off, 12, N1, nx), _g2(buf, off, 13, N, nw), _g2(buf, off, 14, N, nx), y, eps_abs, eps_rel,
        out,
    )  # fmt: skip


@_inline
def _is(shp: np.ndarray, i: int, a: int, b: int, c: int) -> bool:
    """Whether field ``i`` of ``shp`` is ``(a, b, c)``."""
    return shp[i, 0] == a and shp[i, 1] == b and shp[i, 2] == c


@_inline
def _g3(buf: np.ndarray, off: np.ndarray, i: int, a: int, b: int, c: int) -> np.ndarray:
    """Field ``i`` of :func:`measure_window` at the shape ``(a, b, c)``."""
    return as_shape(buf[off[i] : off[i] + a * b * c], (a, b, c))


@_inline
def _g2(buf: np.ndarray, off: np.ndarray, i: int, a: int, b: int) -> np.ndarray:
    """Field ``i`` of :func:`measure_window` at the shape ``(a, b)``."""
    return as_shape(buf[off[i] : off[i] + a * b], (a, b))


@_inline
def _f3(buf: np.ndarray, off: np.ndarray, shp: np.ndarray, i: int) -> np.ndarray:
    """Field ``i`` of :func:`measure_packed` (3-D)."""
    a, b, c = shp[i, 0], shp[i, 1], shp[i, 2]
    return as_shape(buf[off[i] : off[i] + a * b * c], (a, b, c))


@_inline
def _f2(buf: np.ndarray, off: np.ndarray, shp: np.ndarray, i: int) -> np.ndarray:
    """Field ``i`` of :func:`measure_packed` (2-D)."""
    a, b = shp[i, 0], shp[i, 1]
    return as_shape(buf[off[i] : off[i] + a * b], (a, b))


@_jit
def blocks_positive_definite(M: np.ndarray, delta: float) -> bool:
    """Whether every block ``M[k] + delta I`` of a stack ``(K, n, n)`` of symmetric blocks has a
    Cholesky factor (a block-diagonal ``P`` is convex exactly when each of its blocks is)."""
    K, n = M.shape[0], M.shape[1]
    L = np.empty((n, n))
    for k in range(K):
        for j in range(n):
            s = M[k, j, j] + delta
            for p in range(j):
                s -= L[j, p] * L[j, p]
            if not s > 0.0:  # also False for NaN
                return False
            L[j, j] = np.sqrt(s)
            for i in range(j + 1, n):
                t = M[k, i, j]
                for p in range(j):
                    t -= L[i, p] * L[j, p]
                L[i, j] = t / L[j, j]
    return True

"""Compiled scatter of stage arrays into the canonical QP's data (:mod:`solvers.staged_layout`).

``buf`` is one float vector holding, one after the other, the CSC ``data`` of ``P``'s upper
triangle, of ``P``, of ``A``, then ``q``, ``l`` and ``u``. ``pos`` lists, for every entry of
every stage field (C order within the field), its position in ``buf`` (``-1``: the entry
has no place there, e.g. the lower triangle of ``Q_k`` in ``P``'s upper triangle);
``table[f] = (first, second, negate)`` gives the offsets in ``pos`` of field ``f``'s first
and second destination (``second = -1``: none) and whether the value is written negated
(``c_k`` goes to ``l`` and ``u`` as ``-c_k``).

Error codes returned by :func:`scatter`: ``0`` for none, else ``kind * 16 + field`` (field
in :data:`solvers.staged_layout.FIELDS` order; ``field = 15`` for the bound scan).

:func:`scatter_stages` is the per-sample call of :meth:`solvers.base.BaseSolver.update_stages`:
the same scatter, then, when it succeeded, the convexity of the new ``Q_k`` / ``R_k`` blocks
(:func:`solvers.verify.blocks_convex`) into a state vector, in one compiled call.
"""

from __future__ import annotations

import numba
import numpy as np

from solvers._verify_kernels import blocks_positive_definite

NAN = 1
NONFINITE = 2
ASYMMETRIC = 3
CROSSED = 4  # l > u
EMPTY_SET = 5  # l = +inf or u = -inf
BOUNDS_FIELD = 15


@numba.njit(cache=True)
def _write(buf, pos, first, second, i, v):
    p = pos[first + i]
    if p >= 0:
        buf[p] = v
    if second >= 0:
        p = pos[second + i]
        if p >= 0:
            buf[p] = v


@numba.njit(cache=True)
def _put3(buf, pos, table, f, src, finite):
    """Field ``f`` (3-D source) into ``buf``; an error kind, or 0."""
    first, second, neg = table[f, 0], table[f, 1], table[f, 2]
    i = 0
    for a in range(src.shape[0]):
        for b in range(src.shape[1]):
            for c in range(src.shape[2]):
                v = src[a, b, c]
                if v != v:
                    return NAN
                if finite and not np.isfinite(v):
                    return NONFINITE
                _write(buf, pos, first, second, i, -v if neg else v)
                i += 1
    return 0


@numba.njit(cache=True)
def _put2(buf, pos, table, f, src, finite):
    """Field ``f`` (2-D source) into ``buf``; an error kind, or 0."""
    first, second, neg = table[f, 0], table[f, 1], table[f, 2]
    i = 0
    for a in range(src.shape[0]):
        for b in range(src.shape[1]):
            v = src[a, b]
            if v != v:
                return NAN
            if finite and not np.isfinite(v):
                return NONFINITE
            _write(buf, pos, first, second, i, -v if neg else v)
            i += 1
    return 0


@numba.njit(cache=True)
def _symmetric(M, rtol):
    """Whether every ``M[k]`` is symmetric within ``rtol * max(1, max |M|)``."""
    big = 1.0
    asym = 0.0
    for k in range(M.shape[0]):
        for a in range(M.shape[1]):
            for b in range(M.shape[2]):
                big = max(big, abs(M[k, a, b]))
                asym = max(asym, abs(M[k, a, b] - M[k, b, a]))
    return asym <= rtol * big


@numba.njit(cache=True)
def _bounds(buf, l0, u0, m):
    """An error kind for ``l > u`` or an empty side in the ``l``, ``u`` segments, or 0."""
    for i in range(m):
        lo = buf[l0 + i]
        hi = buf[u0 + i]
        if lo > hi:
            return CROSSED
        if lo == np.inf or hi == -np.inf:
            return EMPTY_SET
    return 0


@numba.njit(cache=True)
def scatter(
    buf, pos, table, l0, u0, m, rtol, A, B, c, Q, q, R, r, x_lb, x_ub, w_lb, w_ub, C, d_lb, d_ub
):  # fmt: skip
    """Write the given stage arrays (size 0: not given) into ``buf``; an error code, or 0.

    Matrices and ``c, q, r`` must be finite, bounds free of NaN, ``Q_k`` and ``R_k``
    symmetric, and the resulting ``l <= u`` with no empty side. On an error ``buf`` is left
    partly written (the caller scatters into a copy).
    """
    e = _put3(buf, pos, table, 0, A, True)
    if e:
        return e * 16 + 0
    e = _put3(buf, pos, table, 1, B, True)
    if e:
        return e * 16 + 1
    e = _put2(buf, pos, table, 2, c, True)
    if e:
        return e * 16 + 2
    if Q.size and not _symmetric(Q, rtol):
        return ASYMMETRIC * 16 + 3
    e = _put3(buf, pos, table, 3, Q, True)
    if e:
        return e * 16 + 3
    e = _put2(buf, pos, table, 4, q, True)
    if e:
        return e * 16 + 4
    if R.size and not _symmetric(R, rtol):
        return ASYMMETRIC * 16 + 5
    e = _put3(buf, pos, table, 5, R, True)
    if e:
        return e * 16 + 5
    e = _put2(buf, pos, table, 6, r, True)
    if e:
        return e * 16 + 6
    e = _put2(buf, pos, table, 7, x_lb, False)
    if e:
        return e * 16 + 7
    e = _put2(buf, pos, table, 8, x_ub, False)
    if e:
        return e * 16 + 8
    e = _put2(buf, pos, table, 9, w_lb, False)
    if e:
        return e * 16 + 9
    e = _put2(buf, pos, table, 10, w_ub, False)
    if e:
        return e * 16 + 10
    e = _put3(buf, pos, table, 11, C, True)
    if e:
        return e * 16 + 11
    e = _put2(buf, pos, table, 12, d_lb, False)
    if e:
        return e * 16 + 12
    e = _put2(buf, pos, table, 13, d_ub, False)
    if e:
        return e * 16 + 13
    e = _bounds(buf, l0, u0, m)
    if e:
        return e * 16 + BOUNDS_FIELD
    return 0


#: Positions in the convexity state of :func:`scatter_stages`.
SCALE_Q, SCALE_R, CONVEX_Q, CONVEX_R = 0, 1, 2, 3


@numba.njit(cache=True)
def _max_abs(M):
    big = 0.0
    for v in M.flat:
        big = max(big, abs(v))
    return big


@numba.njit(cache=True)
def scatter_stages(
    buf, pos, table, l0, u0, m, rtol, convexity_rtol, state,
    A, B, c, Q, q, R, r, x_lb, x_ub, w_lb, w_ub, C, d_lb, d_ub,
):  # fmt: skip
    """:func:`scatter`, then (on success) the convexity state of the window after new
    ``Q`` and/or ``R`` blocks (size 0: not given), in ``state`` (float64, 4 entries):
    ``SCALE_Q, SCALE_R`` the largest ``|entry|`` of each field, ``CONVEX_Q, CONVEX_R``
    1.0 when every block plus ``delta I`` has a Cholesky factor, ``delta = convexity_rtol
    max(1, SCALE_Q, SCALE_R)`` at the time of the field's update. Returns the error code
    of :func:`scatter` (``state`` untouched on an error)."""
    code = scatter(
        buf, pos, table, l0, u0, m, rtol, A, B, c, Q, q, R, r, x_lb, x_ub, w_lb, w_ub, C, d_lb, d_ub
    )  # fmt: skip
    if code:
        return code
    if Q.size:
        state[SCALE_Q] = _max_abs(Q)
    if R.size:
        state[SCALE_R] = _max_abs(R)
    delta = convexity_rtol * max(1.0, max(state[SCALE_Q], state[SCALE_R]))
    if Q.size:
        state[CONVEX_Q] = 1.0 if blocks_positive_definite(Q, delta) else 0.0
    if R.size:
        state[CONVEX_R] = 1.0 if blocks_positive_definite(R, delta) else 0.0
    return 0

"""Numba kernels of the sparse path of solver ``kkt`` (:mod:`solvers.kkt.sparse`): Ruiz
passes on CSC arrays, the terms of ``G'WG`` and a CSR matrix-vector product."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def ruiz_passes(Pp, Pi, Px, Ap, Ai, Ax, m, iterations, limit):  # type: ignore[no-untyped-def]
    """Ruiz passes on CSC arrays (values scaled in place): returns ``(D, E)``."""
    n = Pp.size - 1
    D = np.ones(n)
    E = np.ones(m)
    col = np.empty(n)
    row = np.empty(m)
    for _ in range(iterations):
        col[:] = 0.0
        row[:] = 0.0
        for j in range(n):
            for k in range(Pp[j], Pp[j + 1]):
                col[j] = max(col[j], abs(Px[k]))
            for k in range(Ap[j], Ap[j + 1]):
                a = abs(Ax[k])
                col[j] = max(col[j], a)
                row[Ai[k]] = max(row[Ai[k]], a)
        for j in range(n):
            col[j] = min(max(1.0 / np.sqrt(col[j] if col[j] > 0 else 1.0), 1.0 / limit), limit)
            D[j] *= col[j]
        for i in range(m):
            row[i] = min(max(1.0 / np.sqrt(row[i] if row[i] > 0 else 1.0), 1.0 / limit), limit)
            E[i] *= row[i]
        for j in range(n):
            for k in range(Pp[j], Pp[j + 1]):
                Px[k] *= col[Pi[k]] * col[j]
            for k in range(Ap[j], Ap[j + 1]):
                Ax[k] *= row[Ai[k]] * col[j]
    return D, E


@njit(cache=True, nogil=True)
def gram_terms(Gp, Gi, Gx):  # type: ignore[no-untyped-def]
    """The terms of ``G'WG`` (``G`` in CSR): for every row ``r`` and pair of its columns
    ``i <= j``, ``(i, j, r, G_ri G_rj)``."""
    count = 0
    for r in range(Gp.size - 1):
        k = Gp[r + 1] - Gp[r]
        count += k * (k + 1) // 2
    ii = np.empty(count, np.int64)
    jj = np.empty(count, np.int64)
    rr = np.empty(count, np.int64)
    vv = np.empty(count)
    t = 0
    for r in range(Gp.size - 1):
        for a in range(Gp[r], Gp[r + 1]):
            for b in range(Gp[r], Gp[r + 1]):
                i, j = Gi[a], Gi[b]
                if i <= j:
                    ii[t], jj[t], rr[t], vv[t] = i, j, r, Gx[a] * Gx[b]
                    t += 1
    return ii, jj, rr, vv


@njit(cache=True, nogil=True)
def csr_mv(indptr, indices, data, x):  # type: ignore[no-untyped-def]
    """``y = M x`` for ``M`` in CSR arrays."""
    m = indptr.size - 1
    y = np.zeros(m)
    for i in range(m):
        acc = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            acc += data[k] * x[indices[k]]
        y[i] = acc
    return y

"""The data of the sparse path of solver ``kkt`` (:mod:`solvers.kkt.sparse`): the
scaled split problem, built as ``dense.py`` builds it, on sparse matrices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from solvers.kkt import _sparse_kernels as K
from solvers.problem import QP

#: Scaling factors are clipped to [1/SCALE_LIMIT, SCALE_LIMIT] per pass (as in ``dense.py``).
SCALE_LIMIT = 1e4


def ruiz_scaling_sparse(
    P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`solvers.kkt.dense.ruiz_scaling` on sparse ``P`` (full, symmetric) and ``A``."""
    n = q.size
    P, A = P.tocsc(), A.tocsc()
    Px = P.data.astype(float)
    D, E = K.ruiz_passes(P.indptr, P.indices, Px, A.indptr, A.indices, A.data.astype(float),
                        A.shape[0], iterations, SCALE_LIMIT)  # fmt: skip
    if iterations == 0:
        return D, E, 1.0
    colmax = np.zeros(n)
    cols = np.repeat(np.arange(n), np.diff(P.indptr))
    np.maximum.at(colmax, cols, np.abs(Px))
    p_norm = float(np.mean(colmax)) if n else 0.0
    q_norm = float(np.abs(D * q).max(initial=0.0))
    scale = max(p_norm, q_norm)
    c = 1.0 / scale if scale > 0 else 1.0
    return D, E, float(np.clip(c, 1.0 / SCALE_LIMIT, SCALE_LIMIT))


@dataclass
class SplitQP:
    """The scaled split problem and the maps of its residuals to the unscaled ones (see
    :func:`solvers.kkt._dense_kernels.ipm_dense` for the meaning of each field)."""

    P: sp.csr_matrix
    q: np.ndarray
    E: sp.csr_matrix
    b: np.ndarray
    G: sp.csr_matrix
    h: np.ndarray
    d_inv: np.ndarray
    e_inv: np.ndarray
    g_inv: np.ndarray
    c_inv: float


def split_scaled(
    qp: QP, iterations: int
) -> tuple[SplitQP, tuple[np.ndarray, ...], tuple[np.ndarray, np.ndarray, float]]:
    """The scaled split problem of ``qp`` (as ``dense.py`` builds it, sparse), its row sets
    ``(eq, up, lo)`` and the scaling ``(D, E, c)``."""
    n, m = qp.n, qp.m
    D, E, c = ruiz_scaling_sparse(qp.P, qp.q, qp.A, iterations)
    Pc = qp.P.tocoo()
    Ps = sp.csr_matrix((c * D[Pc.row] * Pc.data * D[Pc.col], (Pc.row, Pc.col)), shape=(n, n))
    is_eq = qp.l == qp.u
    is_up = np.isfinite(qp.u) & ~is_eq
    is_lo = np.isfinite(qp.l) & ~is_eq
    eq, up, lo = np.flatnonzero(is_eq), np.flatnonzero(is_up), np.flatnonzero(is_lo)
    # position of a row in E, among G's upper rows, among G's lower rows
    at_eq, at_up, at_lo = np.zeros(m, np.int64), np.zeros(m, np.int64), np.zeros(m, np.int64)
    at_eq[eq], at_up[up], at_lo[lo] = np.arange(eq.size), np.arange(up.size), np.arange(lo.size)
    Ac = qp.A.tocoo()
    v = E[Ac.row] * Ac.data * D[Ac.col]
    ke, ku, kl = is_eq[Ac.row], is_up[Ac.row], is_lo[Ac.row]
    Es = sp.csr_matrix((v[ke], (at_eq[Ac.row[ke]], Ac.col[ke])), shape=(eq.size, n))
    g_rows = np.concatenate([at_up[Ac.row[ku]], up.size + at_lo[Ac.row[kl]]])
    g_cols = np.concatenate([Ac.col[ku], Ac.col[kl]])
    Gs = sp.csr_matrix((np.concatenate([v[ku], -v[kl]]), (g_rows, g_cols)), shape=(up.size + lo.size, n))
    ls, us = E * qp.l, E * qp.u
    split = SplitQP(
        P=Ps,
        q=c * D * qp.q,
        E=Es,
        b=ls[eq],
        G=Gs,
        h=np.concatenate([us[up], -ls[lo]]),
        d_inv=1.0 / (c * D),
        e_inv=1.0 / E[eq],
        g_inv=1.0 / np.concatenate([E[up], E[lo]]),
        c_inv=1.0 / c,
    )
    return split, (eq, up, lo), (D, E, c)

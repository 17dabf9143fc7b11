"""Index maps from the canonical QP's CSC data into the blocks and dense arrays of native solvers.

A backend whose solver takes equalities and inequalities as separate matrices (PIQP,
ProxQP), or dense arrays (DAQP, ProxQP's dense API), computes these maps once at setup;
an update is then one gather (``A.data[src]``) or one scatter (``buf[pos] = data``) per
changed field, on the pattern of the setup.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from solvers.backends._common import RowSides
from solvers.problem import QP


@dataclass(frozen=True, eq=False)
class RowBlock:
    """The rows ``rows`` of a CSC matrix ``A`` as their own CSC matrix, explicit zeros kept.

    ``src[k]`` is the index in ``A.data`` of the block's ``k``-th stored entry, so the
    block's values are ``A.data[src]`` for any matrix on ``A``'s pattern.
    """

    rows: np.ndarray
    src: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    shape: tuple[int, int]

    @classmethod
    def of(cls, A: sp.csc_matrix, rows: np.ndarray) -> RowBlock:
        m, n = A.shape
        where = np.full(m, -1, dtype=np.int64)
        where[rows] = np.arange(rows.size)
        new_row = where[A.indices]
        keep = new_row >= 0
        # A is CSC with sorted indices and ``where`` is increasing on ``rows``, so the
        # kept entries are already in the block's CSC order.
        src = np.flatnonzero(keep)
        cols = np.repeat(np.arange(n), np.diff(A.indptr))[keep]
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.add.at(indptr, cols + 1, 1)
        return cls(
            rows=np.asarray(rows, dtype=np.int64),
            src=src,
            indices=new_row[keep].astype(np.int32),
            indptr=np.cumsum(indptr).astype(np.int32),
            shape=(int(rows.size), n),
        )

    def matrix(self, A_data: np.ndarray) -> sp.csc_matrix:
        """The block as a CSC matrix of ``A_data[src]`` (a new matrix object)."""
        return sp.csc_matrix((A_data[self.src], self.indices, self.indptr), shape=self.shape)

    def dense_positions(self, order: str) -> np.ndarray:
        """Position of each stored entry in the block's dense array raveled in ``order``."""
        rows = self.indices.astype(np.int64)
        cols = np.repeat(np.arange(self.shape[1], dtype=np.int64), np.diff(self.indptr))
        return dense_positions(rows, cols, self.shape, order)


def dense_positions(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], order: str) -> np.ndarray:
    """Linear positions of entries ``(rows, cols)`` in a dense ``shape`` array raveled in ``order``."""
    if order == "C":
        return rows * shape[1] + cols
    return cols * shape[0] + rows


def upper_positions(P_upper: sp.csc_matrix, order: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions of ``P_upper``'s entries in the dense symmetric ``P`` and of their mirror images."""
    n = P_upper.shape[0]
    rows = P_upper.indices.astype(np.int64)
    cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(P_upper.indptr))
    return dense_positions(rows, cols, (n, n), order), dense_positions(cols, rows, (n, n), order)


def layout_key(l: np.ndarray, u: np.ndarray) -> bytes:
    """Which rows are equalities and which constrain at all, as bytes (cheap to compare)."""
    return (l == u).tobytes() + ((l > -np.inf) | (u < np.inf)).tobytes()


@dataclass(frozen=True, eq=False)
class EqIneqSplit:
    """``l <= A x <= u`` as ``A_eq x = b`` (rows with ``l = u``) and ``l_in <= G x <= u_in``.

    Rows with both sides infinite constrain nothing and are in neither block (PIQP warns on
    them and ProxQP spends work on them). The project's multiplier of an equality row is the
    native equality multiplier and that of an inequality row is the native two-sided one
    (``z_upper - z_lower`` where the solver reports the sides apart), both with the sign
    convention ``P x + q + A'y = 0``; a dropped row's multiplier is zero.
    """

    key: bytes
    eq: RowBlock
    ineq: RowBlock

    @classmethod
    def of(cls, qp: QP) -> EqIneqSplit:
        sides = RowSides.of(qp)
        eq_rows = np.flatnonzero(sides.eq)
        in_rows = np.flatnonzero(sides.upper | sides.lower)
        return cls(layout_key(qp.l, qp.u), RowBlock.of(qp.A, eq_rows), RowBlock.of(qp.A, in_rows))

    def same_layout(self, qp: QP) -> bool:
        """Whether ``qp``'s rows fall into the same blocks (equalities, dropped rows)."""
        return layout_key(qp.l, qp.u) == self.key

    def y(self, y_eq: np.ndarray | None, y_in: np.ndarray | None, m: int) -> np.ndarray:
        """The project's ``y`` (length ``m``) from the native equality and inequality multipliers."""
        y = np.zeros(m)
        if y_eq is not None and self.eq.rows.size:
            y[self.eq.rows] = y_eq
        if y_in is not None and self.ineq.rows.size:
            y[self.ineq.rows] = y_in
        return y


class LastValues:
    """The values of ``P_upper.data`` and ``A.data`` last handed to a native solver.

    :meth:`new_P` and :meth:`new_A` say whether an update flagged as changing ``P`` or ``A``
    really changes its values: a per-sample window often keeps ``P`` (constant weights), and
    handing an unchanged matrix to a native ``update`` makes the solver refactor for nothing.
    The comparison is of the raw bytes (a fraction of a microsecond at the MHE's sizes).
    """

    def __init__(self, qp: QP) -> None:
        self._P = qp.P_upper_data.tobytes()
        self._A = qp.A_data.tobytes()

    def new_P(self, qp: QP) -> bool:
        """Whether ``qp``'s ``P`` differs from the last one (which it then becomes)."""
        data = qp.P_upper_data.tobytes()
        if data == self._P:
            return False
        self._P = data
        return True

    def new_A(self, qp: QP) -> bool:
        """Whether ``qp``'s ``A`` differs from the last one (which it then becomes)."""
        data = qp.A_data.tobytes()
        if data == self._A:
            return False
        self._A = data
        return True

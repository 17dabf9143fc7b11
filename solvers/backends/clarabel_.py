r"""Clarabel behind :class:`~solvers.base.BaseSolver`.

Conversion to Clarabel's conic form ``A_c x + s = b_c``, ``s in K`` (stacked in this order):

* equality rows ``l_i = u_i``: zero cone, ``A_i x + s = u_i``;
* finite upper sides: nonnegative cone, ``A_i x + s = u_i``;
* finite lower sides: nonnegative cone, ``-A_i x + s = -l_i``.

Rows with both sides infinite are left out. With Clarabel's ``P x + q + A_c' z = 0``, the
project's multiplier of row ``i`` is ``y_i = z_eq,i`` or ``y_i = z_upper,i - z_lower,i``.

Persistence: the solver is built once and new values go through Clarabel's data-update
API (``DefaultSolver.update(P=, q=, A=, b=)``), which Clarabel allows only with
``presolve_enable = False`` (presolve removes rows) and ``input_sparse_dropzeros = False``
(dropped zeros change the pattern); chordal decomposition only acts on PSD cones, which
never appear here. This backend therefore turns presolve off. When an update changes which
rows are equalities or which sides are finite, the cone layout changes and the solver is
rebuilt (as it is if Clarabel reports that updates are not allowed, e.g. because the
caller turned presolve on through ``options``). Clarabel is an interior-point method and
takes no warm start: a guess is ignored.
"""

from __future__ import annotations

from typing import Any, ClassVar

import clarabel
import numba
import numpy as np
import scipy.sparse as sp

from solvers.backends._common import RowSides, SettingsTable, same, translate_settings
from solvers.base import BaseSolver, RawResult
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

_S = clarabel.SolverStatus

#: Clarabel status -> SolveStatus (anything else: ERROR).
STATUS: dict[Any, SolveStatus] = {
    _S.Solved: SolveStatus.SOLVED,
    _S.AlmostSolved: SolveStatus.SOLVED_INACCURATE,
    _S.PrimalInfeasible: SolveStatus.PRIMAL_INFEASIBLE,
    _S.AlmostPrimalInfeasible: SolveStatus.PRIMAL_INFEASIBLE,
    _S.DualInfeasible: SolveStatus.DUAL_INFEASIBLE,
    _S.AlmostDualInfeasible: SolveStatus.DUAL_INFEASIBLE,
    _S.MaxIterations: SolveStatus.MAX_ITER,
    _S.MaxTime: SolveStatus.TIME_LIMIT,
    _S.NumericalError: SolveStatus.NUMERICAL_ERROR,
    _S.InsufficientProgress: SolveStatus.NUMERICAL_ERROR,
}

#: SolverSettings field -> Clarabel option names. Clarabel's feasibility tolerance is
#: relative to the data's norms; the absolute tolerance sets it and the absolute gap.
#: ``warm_start`` has no Clarabel counterpart.
SETTINGS: SettingsTable = {
    "eps_abs": (("tol_gap_abs", same), ("tol_feas", same)),
    "eps_rel": (("tol_gap_rel", same),),
    "max_iter": (("max_iter", same),),
    "time_limit": (("time_limit", lambda t: float("inf") if t is None else float(t)),),
    "warm_start": (),
    "verbose": (("verbose", bool),),
}

#: Defaults of this backend that differ from Clarabel's own (see the module docstring).
DEFAULTS: dict[str, Any] = {"presolve_enable": False}


def _native_names() -> frozenset[str]:
    return frozenset(k for k in dir(clarabel.DefaultSettings()) if not k.startswith("_") and k != "default")


@numba.njit(cache=True)
def _signed_gather(data, src, sign):  # fmt: skip
    """``sign * data[src]`` (a new array)."""
    out = np.empty(src.size)
    for i in range(src.size):
        out[i] = sign[i] * data[src[i]]
    return out


@numba.njit(cache=True)
def _conic_rhs(l, u, eq_rows, up_rows, lo_rows):  # fmt: skip
    """``b_c = [u_eq, u_up, -l_lo]`` (a new array)."""
    ne, nu = eq_rows.size, up_rows.size
    out = np.empty(ne + nu + lo_rows.size)
    for i in range(ne):
        out[i] = u[eq_rows[i]]
    for i in range(nu):
        out[ne + i] = u[up_rows[i]]
    for i in range(lo_rows.size):
        out[ne + nu + i] = -l[lo_rows[i]]
    return out


class _ConicMap:
    """``A_c = S A`` and ``b_c`` for one row layout; ``A_c.data = sign * A.data[src]``."""

    def __init__(self, qp: QP, sides: RowSides) -> None:
        m = qp.m
        eq_rows = np.flatnonzero(sides.eq)
        up_rows = np.flatnonzero(sides.upper)
        lo_rows = np.flatnonzero(sides.lower)
        self.sides = sides
        self.cones: list[Any] = []
        if eq_rows.size:
            self.cones.append(clarabel.ZeroConeT(int(eq_rows.size)))
        if up_rows.size + lo_rows.size:
            self.cones.append(clarabel.NonnegativeConeT(int(up_rows.size + lo_rows.size)))
        self.eq_rows, self.up_rows, self.lo_rows = eq_rows, up_rows, lo_rows
        # conic row of each (source row, copy): position in the stacked order
        A = qp.A.tocoo()
        entry = np.arange(A.nnz)
        conic_rows, cols, src, sign = [], [], [], []
        offset = 0
        for rows, s in ((eq_rows, 1.0), (up_rows, 1.0), (lo_rows, -1.0)):
            where = np.full(m, -1, dtype=np.int64)
            where[rows] = offset + np.arange(rows.size)
            keep = where[A.row] >= 0
            conic_rows.append(where[A.row[keep]])
            cols.append(A.col[keep])
            src.append(entry[keep])
            sign.append(np.full(int(keep.sum()), s))
            offset += rows.size
        r = np.concatenate(conic_rows).astype(np.int64)
        c = np.concatenate(cols).astype(np.int64)
        order = np.lexsort((r, c))
        # qp.A is CSC with sorted indices, so COO entries are in CSC order and ``entry``
        # indexes qp.A_data directly.
        self.src = np.concatenate(src)[order]
        self.sign = np.concatenate(sign)[order]
        self.rows_c = r[order]
        self.cols_c = c[order]
        self.m_c = offset
        self.n = qp.n

    def A_c(self, qp: QP) -> sp.csc_matrix:
        indptr = np.zeros(self.n + 1, dtype=np.int64)
        np.add.at(indptr, self.cols_c + 1, 1)
        return sp.csc_matrix((self.A_c_data(qp), self.rows_c, np.cumsum(indptr)), shape=(self.m_c, self.n))

    def A_c_data(self, qp: QP) -> np.ndarray:
        return _signed_gather(qp.A_data, self.src, self.sign)

    def b_c(self, qp: QP) -> np.ndarray:
        return _conic_rhs(qp.l, qp.u, self.eq_rows, self.up_rows, self.lo_rows)

    def y(self, z: np.ndarray, m: int) -> np.ndarray:
        ne, nu = self.eq_rows.size, self.up_rows.size
        y = np.zeros(m)
        y[self.eq_rows] = z[:ne]
        y[self.up_rows] += z[ne : ne + nu]
        y[self.lo_rows] -= z[ne + nu :]
        return y


class ClarabelSolver(BaseSolver):
    """Persistent Clarabel solver (see the module docstring)."""

    name: ClassVar[str] = "clarabel"
    known_options: ClassVar[frozenset[str]] = _native_names()
    _map: _ConicMap  # built by _setup (BaseSolver calls nothing else before setup)

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        self._settings = clarabel.DefaultSettings()
        for key, value in {**DEFAULTS, **translate_settings(self.settings, SETTINGS)}.items():
            setattr(self._settings, key, value)
        self._solver: Any = None
        #: How many times the solver was built (setup plus rebuilds); updates in place keep it.
        self.builds = 0

    def _build(self, qp: QP) -> None:
        self._map = _ConicMap(qp, RowSides.of(qp))
        self._solver = clarabel.DefaultSolver(
            qp.P_upper, qp.q, self._map.A_c(qp), self._map.b_c(qp), self._map.cones, self._settings
        )
        self._m = qp.m
        self._updatable = bool(self._solver.is_data_update_allowed())
        self.builds += 1

    def _setup(self, qp: QP) -> None:
        self.builds = 0
        self._build(qp)

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        cmap = self._map
        bounds = changed["l"] or changed["u"]
        if not self._updatable or (bounds and not cmap.sides.match(qp.l, qp.u)):
            self._build(qp)
            return
        kwargs: dict[str, np.ndarray] = {}
        if changed["q"]:
            kwargs["q"] = qp.q
        if bounds:
            kwargs["b"] = cmap.b_c(qp)
        if changed["P"]:
            kwargs["P"] = qp.P_upper_data
        if changed["A"]:
            kwargs["A"] = cmap.A_c_data(qp)
        if kwargs:
            self._solver.update(**kwargs)

    def _solve(self) -> RawResult:
        res = self._solver.solve()
        status = STATUS.get(res.status, SolveStatus.ERROR)
        x = np.asarray(res.x, dtype=float)
        y = self._map.y(np.asarray(res.z, dtype=float), self._m)
        return RawResult(x, y, status, int(res.iterations))

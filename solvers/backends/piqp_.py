r"""PIQP through its own Python API (``piqp.SparseSolver``) behind :class:`~solvers.base.BaseSolver`.

PIQP solves ``min 1/2 x'Px + c'x  s.t.  A x = b,  h_l <= G x <= h_u,  x_l <= x <= x_u``.
At setup the rows of ``l <= A x <= u`` are split once (:class:`~solvers.backends._split.EqIneqSplit`):
rows with ``l = u`` go to ``A x = b``, the others to the two-sided ``G`` (an infinite side
stays infinite, PIQP's own convention), and rows with both sides infinite are left out
(PIQP warns on them). The box ``x_l <= x <= x_u`` is not used: a single-entry row stays a
row of ``G``, so an update of its coefficient (even to zero) needs no change of layout.
With PIQP's ``P x + c + A'y + G'(z_u - z_l) = 0`` and ``y, z_l, z_u`` as PIQP returns them,
the project's multiplier is ``y`` on an equality row and ``z_u - z_l`` on an inequality row.

What persists: the ``SparseSolver`` (its symbolic KKT factorization and workspace) and the
CSC matrices of ``P``'s upper triangle, ``A_eq`` and ``G`` with their index maps into the
canonical QP's ``P_upper.data`` / ``A.data``. :meth:`update` gathers the changed values
into those arrays (one indexed copy per field) and marks them; the next :meth:`solve` hands
the marked ones to PIQP's ``update`` (which rescales and refactors, PIQP's own work, so it
is counted in ``solve_time``) and solves. ``P`` and ``A`` flagged as changed but equal to the
values last pushed are not pushed again. An update that moves a row between the blocks (a
row becoming an equality, or both of its sides becoming infinite) rebuilds the solver.

The sparse interface is used because it is the faster one on the MHE window: at ``N = 5``
(n = 44, m = 64, 224 nonzeros in ``A``) ``SparseSolver.solve`` takes 78 us and
``DenseSolver.solve`` 147 us (medians, same process, eps 1e-7).

Warm start: none. PIQP is an interior-point method without a warm-start interface; a guess
is ignored and every solve starts from PIQP's own initial point (same iterations on a
re-solve of the same problem). PIQP has no time limit. An exception raised by PIQP (e.g.
on data it rejects) is a failure of the solver: ``ERROR``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import piqp

from solvers.backends._common import SettingsTable, same, translate_settings
from solvers.backends._split import EqIneqSplit, LastValues
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

#: PIQP status -> SolveStatus (anything else: ERROR).
STATUS: dict[Any, SolveStatus] = {
    piqp.PIQP_SOLVED: SolveStatus.SOLVED,
    piqp.PIQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
    piqp.PIQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    piqp.PIQP_NUMERICS: SolveStatus.NUMERICAL_ERROR,
    piqp.PIQP_UNSOLVED: SolveStatus.ERROR,
    piqp.PIQP_INVALID_SETTINGS: SolveStatus.ERROR,
}

#: SolverSettings field -> PIQP settings. The tolerances set both the residual and the
#: duality-gap criteria; PIQP has no time limit and no warm start.
SETTINGS: SettingsTable = {
    "eps_abs": (("eps_abs", same), ("eps_duality_gap_abs", same)),
    "eps_rel": (("eps_rel", same), ("eps_duality_gap_rel", same)),
    "max_iter": (("max_iter", same),),
    "time_limit": (),
    "warm_start": (),
    "verbose": (("verbose", bool),),
}

#: Exceptions PIQP's bindings raise on data or a state they reject.
NATIVE_ERRORS = (RuntimeError, ValueError)


def _native_names() -> frozenset[str]:
    return frozenset(k for k in dir(piqp.SparseSolver().settings) if not k.startswith("_"))


class PIQPSolver(BaseSolver):
    """Persistent PIQP solver (see the module docstring)."""

    name: ClassVar[str] = "piqp"
    warm_starts_from_last: ClassVar[bool] = False  # no warm start at all
    known_options: ClassVar[frozenset[str]] = _native_names()
    _split: EqIneqSplit  # set by _setup (BaseSolver calls nothing else before setup)

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        self._options = translate_settings(self.settings, SETTINGS)
        self._check_options()
        self._solver: Any = None
        self._dirty: set[str] = set()
        #: How many times the solver was built (setup plus rebuilds); updates in place keep it.
        self.builds = 0
        self._setup_failure: SolveStatus | None = None

    def _check_options(self) -> None:
        trial = piqp.SparseSolver()
        try:
            self._apply_options(trial)
        except (TypeError, ValueError) as exc:
            raise InvalidSettingsError(f"piqp rejected the settings {self._options}: {exc}") from exc

    def _apply_options(self, solver: Any) -> None:
        for key, value in self._options.items():
            setattr(solver.settings, key, value)

    def _setup(self, qp: QP) -> None:
        self.builds = 0
        self._build(qp)

    def _build(self, qp: QP) -> None:
        split = EqIneqSplit.of(qp)
        self._split = split
        self._P = qp.P_upper.copy()
        self._A_eq = split.eq.matrix(qp.A_data)
        self._G = split.ineq.matrix(qp.A_data)
        self._q = qp.q.copy()
        self._b = qp.u[split.eq.rows]
        self._h_l = qp.l[split.ineq.rows]
        self._h_u = qp.u[split.ineq.rows]
        self._last_values = LastValues(qp)
        self._dirty = set()
        self._solver = piqp.SparseSolver()
        self._apply_options(self._solver)
        self._setup_failure = None
        has_eq, has_in = split.eq.rows.size > 0, split.ineq.rows.size > 0
        try:
            self._solver.setup(
                self._P,
                self._q,
                self._A_eq if has_eq else None,
                self._b if has_eq else None,
                self._G if has_in else None,
                self._h_l if has_in else None,
                self._h_u if has_in else None,
            )
        except NATIVE_ERRORS:
            self._setup_failure = SolveStatus.ERROR
        self.builds += 1

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        split = self._split
        if self._setup_failure is not None or ((changed["l"] or changed["u"]) and not split.same_layout(qp)):
            self._build(qp)
            return
        if changed["P"] and self._last_values.new_P(qp):
            self._P.data[:] = qp.P_upper_data
            self._dirty.add("P")
        if changed["A"] and self._last_values.new_A(qp):
            if split.eq.rows.size:
                self._A_eq.data[:] = qp.A_data[split.eq.src]
                self._dirty.add("A")
            if split.ineq.rows.size:
                self._G.data[:] = qp.A_data[split.ineq.src]
                self._dirty.add("G")
        if changed["q"]:
            self._q[:] = qp.q
            self._dirty.add("c")
        if changed["l"] or changed["u"]:
            if split.eq.rows.size:
                self._b[:] = qp.u[split.eq.rows]
                self._dirty.add("b")
            if split.ineq.rows.size:
                self._h_l[:] = qp.l[split.ineq.rows]
                self._h_u[:] = qp.u[split.ineq.rows]
                self._dirty.add("h")

    def _push(self) -> None:
        """Hand the values changed since the last solve to PIQP's ``update``."""
        dirty = self._dirty
        kwargs: dict[str, Any] = {}
        if "P" in dirty:
            kwargs["P"] = self._P
        if "c" in dirty:
            kwargs["c"] = self._q
        if "A" in dirty:
            kwargs["A"] = self._A_eq
        if "b" in dirty:
            kwargs["b"] = self._b
        if "G" in dirty:
            kwargs["G"] = self._G
        if "h" in dirty:
            kwargs["h_l"], kwargs["h_u"] = self._h_l, self._h_u
        self._dirty = set()
        if kwargs:
            self._solver.update(**kwargs)

    def _solve(self) -> RawResult:
        if self._setup_failure is not None:
            return RawResult(None, None, self._setup_failure)
        try:
            self._push()
            code = self._solver.solve()
        except NATIVE_ERRORS:
            return RawResult(None, None, SolveStatus.ERROR)
        res = self._solver.result
        status = STATUS.get(code, SolveStatus.ERROR)
        iterations = int(res.info.iter)
        if not status.ok:
            return RawResult(None, None, status, iterations)
        split = self._split
        y_in = np.asarray(res.z_u, dtype=float) - np.asarray(res.z_l, dtype=float)
        y = split.y(np.asarray(res.y, dtype=float), y_in, self.qp.m)
        return RawResult(np.array(res.x, dtype=float), y, status, iterations)

r"""cvxpy behind :class:`~solvers.base.BaseSolver`: one DPP-parametrized problem per structure.

The QP is written with cvxpy Parameters so that cvxpy canonicalizes it once per structure
and later solves only substitute values (Disciplined Parametrized Programming)::

    minimize    1/2 ||F x||^2 + q' x            F'F = P  (F = diag(sqrt(w)) V', P = V diag(w) V')
    subject to  A_eq x == u_eq,   A_up x <= u_up,   A_lo x >= l_lo

``F`` is a dense ``(n, n)`` Parameter (``quad_form(x, P)`` with a parameter ``P`` is not
DPP), ``q`` and the bound vectors are Parameters, and each block of ``A`` is a dense
Parameter (cvxpy 1.9's sparse Parameters, ``Parameter(shape, sparsity=...)``, made the
solve fail together with the Parameter ``F``, so they are not used). The structure is
``(n, m)``, the patterns of ``P`` and ``A`` and the row layout (equalities, finite upper
and lower sides); the compiled problem for a structure is cached in this module (a bounded
table shared by the instances of this process), so ``update`` and a new solver on a
same-structure problem only set values: an update sets the Parameters of the fields that
changed (a new ``P`` costs an eigendecomposition), and a solve first sets them all again
if another solver filled the shared problem since. Use one solver per thread.

The inner solver is the option ``solver`` (a cvxpy solver name, default ``"CLARABEL"``);
``solver_options`` passes native keyword arguments to it. Duals: cvxpy's ``dual_value`` of
``A_up x <= u`` and of ``A_lo x >= l`` are nonnegative, so ``y = dual_up - dual_lo``; for
``A_eq x == u`` cvxpy's multiplier already satisfies ``P x + q + A_eq' y = 0``.
``warm_start`` is cvxpy's flag (the inner solver reuses its previous iterate where cvxpy
supports it, e.g. OSQP and SCS); cvxpy takes no explicit guess, so one given to
``solve`` is not used.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, ClassVar

import cvxpy as cp
import numpy as np

from solvers.backends._common import RowSides, SettingsTable, same, translate_settings
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

#: cvxpy status -> SolveStatus (anything else: ERROR). cvxpy reports iteration and time
#: limits alike as USER_LIMIT.
STATUS: dict[str, SolveStatus] = {
    cp.OPTIMAL: SolveStatus.SOLVED,
    cp.OPTIMAL_INACCURATE: SolveStatus.SOLVED_INACCURATE,
    cp.INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: SolveStatus.PRIMAL_INFEASIBLE,
    cp.UNBOUNDED: SolveStatus.DUAL_INFEASIBLE,
    cp.UNBOUNDED_INACCURATE: SolveStatus.DUAL_INFEASIBLE,
    cp.USER_LIMIT: SolveStatus.MAX_ITER,
}


def _limit(t: float | None) -> float | None:
    """A time limit, or None (left out of the solver's arguments) for no limit."""
    return None if t is None else float(t)


#: Inner cvxpy solver -> (SolverSettings field -> native keyword arguments).
SETTINGS: dict[str, SettingsTable] = {
    "CLARABEL": {
        "eps_abs": (("tol_gap_abs", same), ("tol_feas", same)),
        "eps_rel": (("tol_gap_rel", same),),
        "max_iter": (("max_iter", same),),
        "time_limit": (("time_limit", _limit),),
    },
    "OSQP": {
        "eps_abs": (("eps_abs", same),),
        "eps_rel": (("eps_rel", same),),
        "max_iter": (("max_iter", same),),
        "time_limit": (("time_limit", _limit),),
    },
    "SCS": {
        "eps_abs": (("eps_abs", same),),
        "eps_rel": (("eps_rel", same),),
        "max_iter": (("max_iters", same),),
        "time_limit": (("time_limit_secs", _limit),),
    },
    "PIQP": {
        "eps_abs": (("eps_abs", same),),
        "eps_rel": (("eps_rel", same),),
        "max_iter": (("max_iter", same),),
    },
    "PROXQP": {
        "eps_abs": (("eps_abs", same),),
        "eps_rel": (("eps_rel", same),),
        "max_iter": (("max_iter", same),),
    },
    "DAQP": {"eps_abs": (("primal_tol", same),), "max_iter": (("iter_limit", same),)},
}

DEFAULT_SOLVER = "CLARABEL"
CACHE_SIZE = 16


@dataclass(eq=False)
class _Compiled:
    """One parametrized cvxpy problem and its Parameters."""

    problem: cp.Problem
    x: cp.Variable
    F: cp.Parameter | None
    q: cp.Parameter
    blocks: list[tuple[np.ndarray, cp.Parameter, cp.Parameter, cp.Constraint]]  # rows, A, bound, con
    signs: list[float]
    #: the solver whose values the Parameters hold (the table is shared between solvers)
    owner: Any = None


def _structure(qp: QP, sides: RowSides) -> tuple[Any, ...]:
    return (
        qp.n,
        qp.m,
        qp.P.indptr.tobytes(),
        qp.P.indices.tobytes(),
        qp.A.indptr.tobytes(),
        qp.A.indices.tobytes(),
        sides.eq.tobytes(),
        sides.upper.tobytes(),
        sides.lower.tobytes(),
    )


def _compile(qp: QP, sides: RowSides) -> _Compiled:
    x = cp.Variable(qp.n)
    q = cp.Parameter(qp.n)
    objective = q @ x
    F = None
    if qp.P.nnz:
        F = cp.Parameter((qp.n, qp.n))
        objective = 0.5 * cp.sum_squares(F @ x) + objective
    blocks = []
    constraints = []
    signs = []
    for mask, kind, sign in ((sides.eq, "eq", 1.0), (sides.upper, "up", 1.0), (sides.lower, "lo", -1.0)):
        rows = np.flatnonzero(mask)
        if not rows.size:
            continue
        A_k = cp.Parameter((rows.size, qp.n))
        bound = cp.Parameter(rows.size)
        if kind == "eq":
            con = A_k @ x == bound
        elif kind == "up":
            con = A_k @ x <= bound
        else:
            con = A_k @ x >= bound
        blocks.append((rows, A_k, bound, con))
        constraints.append(con)
        signs.append(sign)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    return _Compiled(problem, x, F, q, blocks, signs)


_CACHE: OrderedDict[tuple[Any, ...], _Compiled] = OrderedDict()


def _cached(qp: QP, sides: RowSides) -> _Compiled:
    key = _structure(qp, sides)
    compiled = _CACHE.get(key)
    if compiled is None:
        compiled = _compile(qp, sides)
        _CACHE[key] = compiled
        if len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return compiled


def _factor(P: np.ndarray) -> np.ndarray:
    """``F`` with ``F'F = P`` for a symmetric positive semidefinite ``P`` (negative eigenvalues
    from rounding are clipped to zero)."""
    w, V = np.linalg.eigh(P)
    return np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T


class CvxpySolver(BaseSolver):
    """cvxpy with a cached DPP problem per structure (see the module docstring)."""

    name: ClassVar[str] = "cvxpy"
    known_options: ClassVar[frozenset[str]] = frozenset({"solver", "solver_options"})
    _compiled: _Compiled  # set by _setup (BaseSolver calls nothing else before setup)

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        inner = str(self.settings.options.get("solver", DEFAULT_SOLVER)).upper()
        if inner not in cp.installed_solvers():
            raise InvalidSettingsError(
                f"option solver={inner!r} is not an installed cvxpy solver;"
                f" installed: {cp.installed_solvers()}"
            )
        extra = self.settings.options.get("solver_options", {})
        if not isinstance(extra, dict):
            raise InvalidSettingsError(f"option solver_options must be a dict, got {type(extra).__name__}")
        self.inner = inner
        base = SolverSettings(
            eps_abs=self.settings.eps_abs,
            eps_rel=self.settings.eps_rel,
            max_iter=self.settings.max_iter,
            time_limit=self.settings.time_limit,
        )
        self._kwargs = {**translate_settings(base, SETTINGS.get(inner, {})), **extra}
        self._kwargs = {k: v for k, v in self._kwargs.items() if v is not None}

    def _setup(self, qp: QP) -> None:
        self._sides = RowSides.of(qp)
        self._compiled = _cached(qp, self._sides)
        self._m = qp.m
        self._set_values(qp, dict.fromkeys(("P", "q", "A", "l", "u"), True))

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        if (changed["l"] or changed["u"]) and not self._sides.match(qp.l, qp.u):
            self._setup(qp)  # another row layout: another compiled problem
            return
        self._set_values(qp, changed)

    def _set_values(self, qp: QP, changed: dict[str, bool]) -> None:
        """The Parameters of the compiled problem from ``qp``, those the flags say changed
        (a cached problem is shared: every solve sets them again before solving)."""
        c = self._compiled
        if c.owner is not self:
            changed = dict.fromkeys(changed, True)
            c.owner = self
        if changed["q"]:
            c.q.value = qp.q
        if c.F is not None and changed["P"]:
            c.F.value = _factor(qp.P_dense)
        if changed["A"]:
            A = qp.A.tocsr()
            for rows, A_k, _, _ in c.blocks:
                A_k.value = A[rows].toarray()
        if changed["l"] or changed["u"]:
            for (rows, _, bound, _), sign in zip(c.blocks, c.signs, strict=True):
                bound.value = qp.l[rows] if sign < 0 else qp.u[rows]

    def _solve(self) -> RawResult:
        c = self._compiled
        if c.owner is not self:  # the cached problem was last filled by another solver
            self._set_values(self.qp, dict.fromkeys(("P", "q", "A", "l", "u"), True))
        try:
            with warnings.catch_warnings():
                # cvxpy warns on inaccurate answers; the status says it.
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                c.problem.solve(
                    solver=self.inner,
                    warm_start=self.settings.warm_start,
                    verbose=self.settings.verbose,
                    **self._kwargs,
                )
        except cp.error.SolverError:
            return RawResult(None, None, SolveStatus.NUMERICAL_ERROR)
        status = STATUS.get(c.problem.status, SolveStatus.ERROR)
        iters = c.problem.solver_stats.num_iters if c.problem.solver_stats is not None else None
        iterations = int(iters) if iters is not None else 0
        if not status.ok:
            return RawResult(None, None, status, iterations)
        y = np.zeros(self._m)
        for (rows, _, _, con), sign in zip(c.blocks, c.signs, strict=True):
            dual = con.dual_value
            if dual is None:
                return RawResult(None, None, SolveStatus.ERROR, iterations)
            y[rows] += sign * np.asarray(dual, dtype=float).reshape(-1)
        return RawResult(np.asarray(c.x.value, dtype=float), y, status, iterations)

r"""Every solver qpsolvers finds installed, behind :class:`~solvers.base.BaseSolver`.

``QpsolversSolver(inner_name, settings)``, registered as ``"qpsolvers:<inner>"``.

Conversion to qpsolvers' :class:`qpsolvers.Problem`
(``min 1/2 x'Px + q'x  s.t.  G x <= h,  A x = b,  lb <= x <= ub``):

* rows with ``l_i = u_i`` -> ``A x = b``;
* the first non-equality row with a single nonzero ``a`` in column ``j`` -> the bounds of
  ``x_j`` (``[l_i, u_i] / a``, sides swapped when ``a < 0``);
* every other row -> ``G x <= h``: ``A_i x <= u_i`` for a finite upper side and
  ``-A_i x <= -l_i`` for a finite lower side (rows with both sides infinite are dropped).

qpsolvers' duals satisfy ``P x + q + G'z + A'y + z_box = 0`` with ``z >= 0`` and ``z_box``
positive at upper bounds, so the project's multiplier of row ``i`` is ``y_eq``, ``z_upper -
z_lower`` or ``z_box_j / a``.

qpsolvers' wrappers are stateless: every call builds the inner solver from scratch, so
``update`` only rebuilds the converted problem (in ``setup`` / ``update`` time) and the
inner solver's own setup is counted in ``solve_time``. This is a comparison backend, not
one for a per-sample hot path. A warm start passes the primal guess as ``initvals`` to the
inner solvers that use it (table :data:`INNER`).

Statuses: ``solution.found`` means solved; otherwise the inner solver's own code in
``solution.extras`` is mapped where qpsolvers keeps it (Clarabel, OSQP, ProxQP, PIQP, SCS).
quadprog fails only on inconsistent constraints (its P must be positive definite, so it
cannot be unbounded): PRIMAL_INFEASIBLE. DAQP and HiGHS give no code through qpsolvers:
ERROR, the honest answer. HiGHS reports an unbounded QP as optimal with a capped,
non-stationary ``x`` (e.g. ``x_j = 1e7``), so for it a "found" answer whose stationarity
residual ``||P x + q + A'y||_inf`` exceeds ``max(1e-4, 1e3 eps) (1 + ||q||_inf + ||P x||_inf)``
is reported as ERROR (table flag ``check_stationarity``; the threshold lies between the
residuals of HiGHS's correct answers and those of the capped ones, docs/notes/solvers.md).
An exception raised by qpsolvers or the inner solver (e.g. quadprog's "P is not positive
definite") is a failure of that solver: ERROR.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import qpsolvers
import scipy.sparse as sp

from solvers.backends._common import SettingsTable, quiet, same, translate_settings
from solvers.base import BaseSolver, RawResult
from solvers.errors import UnknownSolverError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus


def _no_limit_zero(t: float | None) -> float:
    return 0.0 if t is None else float(t)


def _clarabel_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    from solvers.backends.clarabel_ import STATUS

    code = sol.extras.get("status")
    return None if code is None else STATUS.get(code)


def _osqp_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    from solvers.backends.osqp_ import STATUS

    info = sol.extras.get("info")
    return None if info is None else STATUS.get(int(info.status_val))


def _proxqp_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    import proxsuite

    out = proxsuite.proxqp.QPSolverOutput
    table = {
        out.PROXQP_SOLVED: SolveStatus.SOLVED,
        out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: SolveStatus.SOLVED_INACCURATE,
        out.PROXQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
        out.PROXQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
        out.PROXQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
    }
    info = sol.extras.get("info")
    return None if info is None else table.get(info.status)


def _piqp_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    import piqp

    table = {
        piqp.PIQP_SOLVED: SolveStatus.SOLVED,
        piqp.PIQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
        piqp.PIQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
        piqp.PIQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
        piqp.PIQP_NUMERICS: SolveStatus.NUMERICAL_ERROR,
    }
    info = sol.extras.get("info")
    return None if info is None else table.get(info.status)


#: SCS exit flags (https://www.cvxgrp.org/scs/api/exit_flags.html) -> SolveStatus. SCS
#: says "solved/inaccurate" (2) when it stops at its iteration or time limit, whatever the
#: iterate (after one iteration too): that is MAX_ITER, not a usable answer.
_SCS_STATUS = {
    1: SolveStatus.SOLVED,
    2: SolveStatus.MAX_ITER,
    -1: SolveStatus.DUAL_INFEASIBLE,
    -6: SolveStatus.DUAL_INFEASIBLE,
    -2: SolveStatus.PRIMAL_INFEASIBLE,
    -7: SolveStatus.PRIMAL_INFEASIBLE,
    -4: SolveStatus.NUMERICAL_ERROR,
}


def _scs_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    code = sol.extras.get("status_val")
    return None if code is None else _SCS_STATUS.get(int(code))


def _quadprog_status(sol: qpsolvers.Solution) -> SolveStatus | None:
    return SolveStatus.PRIMAL_INFEASIBLE


def _no_code(sol: qpsolvers.Solution) -> SolveStatus | None:
    return None


def _iter_info(sol: qpsolvers.Solution) -> int:
    info = sol.extras.get("info")
    return int(getattr(info, "iter", 0)) if info is not None else 0


def _iter_none(sol: qpsolvers.Solution) -> int:
    return 0


@dataclass(frozen=True)
class InnerSolver:
    """How to drive one inner solver through qpsolvers."""

    #: SolverSettings field -> the inner solver's keyword arguments.
    settings: SettingsTable = field(default_factory=dict)
    #: Further keyword arguments accepted in ``SolverSettings.options``.
    options: frozenset[str] = frozenset()
    #: The inner solver needs dense matrices.
    dense: bool = False
    #: Whether the inner solver uses ``initvals``.
    warm: bool = False
    #: Whether the inner solver takes cheap first-order (ADMM-type) iterations, many of them.
    first_order: bool = False
    #: The inner solver's own code from ``solution.extras`` -> SolveStatus (None: unknown).
    status: Callable[[qpsolvers.Solution], SolveStatus | None] = _no_code
    iterations: Callable[[qpsolvers.Solution], int] = _iter_none
    #: Check stationarity of a "found" answer (the inner solver may call a failure optimal).
    check_stationarity: bool = False
    #: Keyword arguments this backend always passes (before the translated settings).
    defaults: Mapping[str, Any] = field(default_factory=dict)


_CLARABEL_SETTINGS: SettingsTable = {
    "eps_abs": (("tol_gap_abs", same), ("tol_feas", same)),
    "eps_rel": (("tol_gap_rel", same),),
    "max_iter": (("max_iter", same),),
    "time_limit": (("time_limit", lambda t: float("inf") if t is None else float(t)),),
}

#: The one table of inner solvers: tolerances, options, warm start, status codes.
INNER: dict[str, InnerSolver] = {
    "clarabel": InnerSolver(
        settings=_CLARABEL_SETTINGS,
        options=frozenset({"presolve_enable", "equilibrate_enable", "static_regularization_constant"}),
        status=_clarabel_status,
    ),
    "daqp": InnerSolver(
        settings={
            "eps_abs": (("primal_tol", same),),
            "max_iter": (("iter_limit", same),),
            "time_limit": (("time_limit", _no_limit_zero),),
        },
        options=frozenset({"dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol", "eps_prox"}),
        dense=True,
        warm=True,
    ),
    "highs": InnerSolver(
        settings={
            "eps_abs": (("primal_feasibility_tolerance", same), ("dual_feasibility_tolerance", same)),
            "max_iter": (("qp_iteration_limit", same),),
            "time_limit": (("time_limit", lambda t: None if t is None else float(t)),),
        },
        options=frozenset({"presolve", "qp_regularization_value"}),
        check_stationarity=True,
    ),
    "osqp": InnerSolver(
        settings={
            "eps_abs": (("eps_abs", same),),
            "eps_rel": (("eps_rel", same),),
            "max_iter": (("max_iter", same),),
            "time_limit": (("time_limit", lambda t: None if t is None else float(t)),),
        },
        options=frozenset({"polishing", "rho", "sigma", "alpha", "eps_prim_inf", "eps_dual_inf", "scaling"}),
        warm=True,
        first_order=True,
        status=_osqp_status,
        iterations=_iter_info,
    ),
    "piqp": InnerSolver(
        settings={
            "eps_abs": (("eps_abs", same), ("eps_duality_gap_abs", same)),
            "eps_rel": (("eps_rel", same), ("eps_duality_gap_rel", same)),
            "max_iter": (("max_iter", same),),
        },
        options=frozenset({"backend", "rho_init", "delta_init", "preconditioner_iter", "check_duality_gap"}),
        status=_piqp_status,
        iterations=_iter_info,
    ),
    "proxqp": InnerSolver(
        settings={
            "eps_abs": (("eps_abs", same), ("eps_duality_gap_abs", same)),
            "eps_rel": (("eps_rel", same), ("eps_duality_gap_rel", same)),
            "max_iter": (("max_iter", same),),
        },
        options=frozenset({"backend", "rho", "mu_eq", "mu_in", "check_duality_gap"}),
        # with the duality-gap check ProxQP does not stop on small residuals alone
        # (docs/notes/solvers.md)
        defaults={"check_duality_gap": True},
        warm=True,
        first_order=True,
        status=_proxqp_status,
        iterations=_iter_info,
    ),
    "quadprog": InnerSolver(dense=True, status=_quadprog_status),
    "scs": InnerSolver(
        settings={
            "eps_abs": (("eps_abs", same),),
            "eps_rel": (("eps_rel", same),),
            "max_iter": (("max_iters", same),),
            "time_limit": (("time_limit_secs", _no_limit_zero),),
        },
        options=frozenset({"eps_infeas", "normalize", "scale", "adaptive_scale", "acceleration_lookback"}),
        warm=True,
        first_order=True,
        status=_scs_status,
        iterations=lambda sol: int(sol.extras.get("iter", 0)),
    ),
}

#: Inner solvers qpsolvers may find that this table does not describe: no tolerance
#: translation, no options, statuses from ``found`` only.
GENERIC = InnerSolver()


@dataclass(frozen=True, eq=False)
class _Conversion:
    """The qpsolvers problem for one QP and the maps that bring its duals back."""

    problem: qpsolvers.Problem
    eq_rows: np.ndarray
    up_rows: np.ndarray
    lo_rows: np.ndarray
    box_rows: np.ndarray  # row of each variable bound taken from A
    box_cols: np.ndarray
    box_coef: np.ndarray

    @classmethod
    def of(cls, qp: QP, dense: bool) -> _Conversion:
        A = qp.A.tocsr()
        l, u = qp.l, qp.u
        eq = l == u
        row_nnz = np.diff(A.indptr)
        single = np.flatnonzero(~eq & (row_nnz == 1) & (np.isfinite(l) | np.isfinite(u)))
        cols = A.indices[A.indptr[single]]
        coef = A.data[A.indptr[single]]
        keep = coef != 0
        single, cols, coef = single[keep], cols[keep], coef[keep]
        _, first = np.unique(cols, return_index=True)  # one bound row per variable
        box_rows, box_cols, box_coef = single[first], cols[first], coef[first]
        in_box = np.zeros(qp.m, dtype=bool)
        in_box[box_rows] = True
        eq_rows = np.flatnonzero(eq)
        up_rows = np.flatnonzero(~eq & ~in_box & np.isfinite(u))
        lo_rows = np.flatnonzero(~eq & ~in_box & np.isfinite(l))

        def mat(m: sp.spmatrix) -> Any:
            return m.toarray() if dense else sp.csc_matrix(m)

        G = sp.vstack([A[up_rows], -A[lo_rows]]) if up_rows.size + lo_rows.size else None
        h = np.concatenate([u[up_rows], -l[lo_rows]]) if G is not None else None
        lb = ub = None
        if box_rows.size:
            lb = np.full(qp.n, -np.inf)
            ub = np.full(qp.n, np.inf)
            lo_side = l[box_rows] / box_coef
            hi_side = u[box_rows] / box_coef
            pos = box_coef > 0
            lb[box_cols] = np.where(pos, lo_side, hi_side)
            ub[box_cols] = np.where(pos, hi_side, lo_side)
        problem = qpsolvers.Problem(
            mat(qp.P),
            qp.q.copy(),
            G=None if G is None else mat(G),
            h=h,
            A=mat(A[eq_rows]) if eq_rows.size else None,
            b=u[eq_rows] if eq_rows.size else None,
            lb=lb,
            ub=ub,
        )
        return cls(problem, eq_rows, up_rows, lo_rows, box_rows, box_cols, box_coef)

    def y(self, sol: qpsolvers.Solution, m: int) -> np.ndarray | None:
        y = np.zeros(m)
        if self.eq_rows.size:
            if sol.y is None:
                return None
            y[self.eq_rows] = sol.y
        nu = self.up_rows.size
        if nu + self.lo_rows.size:
            if sol.z is None:
                return None
            z = np.asarray(sol.z, dtype=float)
            y[self.up_rows] += z[:nu]
            y[self.lo_rows] -= z[nu:]
        if self.box_rows.size:
            if sol.z_box is None:
                return None
            y[self.box_rows] = np.asarray(sol.z_box, dtype=float)[self.box_cols] / self.box_coef
        return y


class QpsolversSolver(BaseSolver):
    """One qpsolvers inner solver (see the module docstring); ``name`` is ``"qpsolvers:<inner>"``."""

    known_options: ClassVar[frozenset[str]] = frozenset()  # per instance: the inner solver's
    first_order: ClassVar[bool] = False  # per instance: the inner solver's
    _conv: _Conversion  # set by _setup (BaseSolver calls nothing else before setup)

    def __init__(self, inner_name: str, settings: SolverSettings | None = None) -> None:
        if inner_name not in qpsolvers.available_solvers:
            raise UnknownSolverError(
                f"qpsolvers has no installed solver {inner_name!r};"
                f" installed: {sorted(qpsolvers.available_solvers)}"
            )
        self.inner_name = inner_name
        self.inner = INNER.get(inner_name, GENERIC)
        self.name = f"qpsolvers:{inner_name}"  # type: ignore[misc]
        self.known_options = frozenset(self.inner.options)  # type: ignore[misc]
        self.first_order = self.inner.first_order  # type: ignore[misc]
        super().__init__(settings)
        self._kwargs = {**self.inner.defaults, **translate_settings(self.settings, self.inner.settings)}
        self._initvals: np.ndarray | None = None

    def _setup(self, qp: QP) -> None:
        self._conv = _Conversion.of(qp, self.inner.dense)

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        self._conv = _Conversion.of(qp, self.inner.dense)

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:
        self._initvals = guess[0].copy() if (guess is not None and self.inner.warm) else None

    def _solve(self) -> RawResult:
        conv = self._conv
        with warnings.catch_warnings(), quiet(self.settings.verbose):
            # qpsolvers warns on every failed solve; the status says it. Some inner solvers
            # print whatever their verbosity (OSQP's polish message).
            warnings.simplefilter("ignore")
            try:
                sol = qpsolvers.solve_problem(
                    conv.problem,
                    self.inner_name,
                    initvals=self._initvals,
                    verbose=self.settings.verbose,
                    **self._kwargs,
                )
            except qpsolvers.QPError:
                # Raised by the inner solver on data it cannot take (e.g. quadprog with a
                # singular P): that solver failed on a valid problem.
                return RawResult(None, None, SolveStatus.ERROR)
        iterations = self.inner.iterations(sol)
        if sol.found:
            status = SolveStatus.SOLVED
        else:
            status = self.inner.status(sol) or SolveStatus.ERROR
            if status == SolveStatus.SOLVED:  # inner says solved, qpsolvers disagrees
                status = SolveStatus.SOLVED_INACCURATE
        if not status.ok or sol.x is None:
            return RawResult(None, None, status if not status.ok else SolveStatus.ERROR, iterations)
        x = np.asarray(sol.x, dtype=float)
        y = conv.y(sol, self.qp.m)
        if self.inner.check_stationarity and y is not None and not self._stationary(x, y):
            return RawResult(None, None, SolveStatus.ERROR, iterations)
        return RawResult(x, y, status, iterations)

    def _stationary(self, x: np.ndarray, y: np.ndarray) -> bool:
        qp = self.qp
        Px = qp.P @ x
        residual = float(np.max(np.abs(Px + qp.q + qp.A.T @ y), initial=0.0))
        eps = max(self.settings.eps_abs, self.settings.eps_rel)
        scale = 1.0 + float(np.max(np.abs(qp.q), initial=0.0)) + float(np.max(np.abs(Px), initial=0.0))
        return residual <= max(1e-4, 1e3 * eps) * scale

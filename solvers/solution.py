"""The typed result every backend returns.

Objective, residuals and the active set are computed from ``(x, y)`` and the problem in
this one place, on first access (a per-sample estimator that only reads ``x`` pays
nothing for them).

Active set (decided here, the same way for every backend), per finite bound of row ``i``
with the scaled slack ``s = (u_i - (Ax)_i) / (1 + |u_i|)`` (upper side; likewise for the
lower side) and the scaled multiplier ``z = y_i / (1 + max|y|)`` (``-y_i`` on the lower
side): the side is active when ``s <= ACTIVE_TOL``, or when ``z > s`` — its multiplier
outweighs its slack, as at an interior-point iterate near an active bound, where
``s z`` is the small barrier parameter and ``z`` the larger of the two. A leftover
multiplier of 1e-6 on a row whose slack is 1e2 is therefore inactive. Equality rows are
always active. ``active_upper`` / ``active_lower`` say which side (an equality row is both).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from solvers.problem import QP, StagedQP

ACTIVE_TOL = 1e-6


class StatusClass(enum.Enum):
    """What a :class:`SolveStatus` says about the problem or the run, for comparisons."""

    OPTIMAL = "optimal"  # x is a verified solution
    INFEASIBLE = "infeasible"  # the constraints have no common point
    UNBOUNDED = "unbounded"  # the objective is unbounded below on the feasible set
    NON_CONVEX = "non_convex"  # P is not positive semidefinite
    LIMIT = "limit"  # stopped by an iteration or time cap
    FAILURE = "failure"  # the backend failed or gave an answer that fails the check


class SolveStatus(enum.Enum):
    """Outcome of a solve: the backend's own code mapped in its module, then checked.

    ====================  ===========  ====================================================
    status                class        meaning
    ====================  ===========  ====================================================
    ``SOLVED``            optimal      reported optimal and passes the layer's KKT check
                                       (:mod:`solvers.verify`) at the settings' tolerances
    ``SOLVED_INACCURATE`` optimal      reported (inaccurately) optimal; passes the check
                                       within its loose factor only
    ``PRIMAL_INFEASIBLE`` infeasible   the backend found the constraints inconsistent
    ``DUAL_INFEASIBLE``   unbounded    the backend found a direction of unbounded descent
    ``NON_CONVEX``        non_convex   ``P`` is not positive semidefinite (found at setup;
                                       the backend is not called)
    ``MAX_ITER``          limit        iteration cap reached
    ``TIME_LIMIT``        limit        time cap reached
    ``NUMERICAL_ERROR``   failure      the backend broke down (a factorization, a step,
                                       non-finite values, an arithmetic exception)
    ``CHECK_FAILED``      failure      the backend reported an optimum that fails the
                                       layer's check beyond the loose factor
    ``ERROR``             failure      anything else: a backend that cannot tell (no code),
                                       an exception raised inside the backend
    ====================  ===========  ====================================================

    Only ``SOLVED`` and ``SOLVED_INACCURATE`` are :attr:`ok`; ``x`` and ``y`` are NaN for
    every other status.
    """

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NON_CONVEX = "non_convex"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"
    CHECK_FAILED = "check_failed"
    ERROR = "error"

    @property
    def ok(self) -> bool:
        """True when ``x`` is a usable solution (solved, possibly to reduced accuracy)."""
        return self is SolveStatus.SOLVED or self is SolveStatus.SOLVED_INACCURATE

    @property
    def kind(self) -> StatusClass:
        """The :class:`StatusClass` of this status (table above)."""
        return _CLASS[self]


_CLASS = {
    SolveStatus.SOLVED: StatusClass.OPTIMAL,
    SolveStatus.SOLVED_INACCURATE: StatusClass.OPTIMAL,
    SolveStatus.PRIMAL_INFEASIBLE: StatusClass.INFEASIBLE,
    SolveStatus.DUAL_INFEASIBLE: StatusClass.UNBOUNDED,
    SolveStatus.NON_CONVEX: StatusClass.NON_CONVEX,
    SolveStatus.MAX_ITER: StatusClass.LIMIT,
    SolveStatus.TIME_LIMIT: StatusClass.LIMIT,
    SolveStatus.NUMERICAL_ERROR: StatusClass.FAILURE,
    SolveStatus.CHECK_FAILED: StatusClass.FAILURE,
    SolveStatus.ERROR: StatusClass.FAILURE,
}


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Solution of a :class:`~solvers.problem.QP` (or of a :class:`StagedQP`'s conversion).

    Attributes
    ----------
    problem
        The problem solved (a ``StagedQP``'s vectors are in its canonical ordering).
    x, y
        Primal and dual vectors (NaN when the status is not ``ok``); ``y`` follows the sign
        convention of :mod:`solvers.problem` (``P x + q + A'y = 0``, ``y >= 0`` at upper
        bounds).
    status
        :class:`SolveStatus`.
    iterations
        Backend iterations (0 where the backend does not report them).
    setup_time, solve_time
        Wall time in seconds around the backend's own setup and solve calls, measured with
        ``time.perf_counter`` in the common base class.
    solver
        Backend name.

    Derived on access: ``objective`` (``1/2 x'Px + q'x``, NaN when not ``ok``),
    ``primal_residual`` (``max_i dist((A x)_i, [l_i, u_i])``), ``dual_residual``
    (``||P x + q + A'y||_inf``), ``active``, ``active_lower``, ``active_upper`` (bool per row).
    """

    problem: QP | StagedQP
    x: np.ndarray
    y: np.ndarray
    status: SolveStatus
    iterations: int
    setup_time: float
    solve_time: float
    solver: str

    @classmethod
    def build(
        cls,
        problem: QP | StagedQP,
        x: np.ndarray | None,
        y: np.ndarray | None,
        status: SolveStatus,
        *,
        iterations: int,
        setup_time: float,
        solve_time: float,
        solver: str,
    ) -> QPSolution:
        """Package a backend's answer; a non-finite answer is reported as a failure."""
        n, m = problem.n, problem.m
        usable = (
            status.ok
            and x is not None
            and y is not None
            and bool(np.isfinite(x).all())
            and bool(np.isfinite(y).all())
        )
        if not usable:
            bad = status if not status.ok else SolveStatus.NUMERICAL_ERROR
            return cls(
                problem,
                np.full(n, np.nan),
                np.full(m, np.nan),
                bad,
                iterations,
                setup_time,
                solve_time,
                solver,
            )
        x = np.asarray(x, dtype=float).reshape(n)
        y = np.asarray(y, dtype=float).reshape(m)
        return cls(problem, x, y, status, iterations, setup_time, solve_time, solver)

    @classmethod
    def trusted(
        cls,
        problem: QP | StagedQP,
        x: np.ndarray,
        y: np.ndarray,
        status: SolveStatus,
        *,
        iterations: int,
        setup_time: float,
        solve_time: float,
        solver: str,
    ) -> QPSolution:
        """Package an answer already checked (:func:`solvers.verify.checked`: ``x``, ``y``
        finite float64 vectors of the problem's sizes, ``status`` ok) without the checks of
        :meth:`build`."""
        sol = object.__new__(cls)
        sol.__dict__.update(
            problem=problem, x=x, y=y, status=status, iterations=iterations, setup_time=setup_time,
            solve_time=solve_time, solver=solver,
        )  # fmt: skip
        return sol

    @cached_property
    def qp(self) -> QP:
        """The canonical problem."""
        return self.problem.canonical if isinstance(self.problem, StagedQP) else self.problem

    @cached_property
    def objective(self) -> float:
        return self.qp.objective(self.x) if self.status.ok else float("nan")

    @cached_property
    def primal_residual(self) -> float:
        if not self.status.ok:
            return float("nan")
        qp = self.qp
        Ax = qp.A @ self.x
        return float(np.max(np.maximum(qp.l - Ax, 0) + np.maximum(Ax - qp.u, 0), initial=0.0))

    @cached_property
    def dual_residual(self) -> float:
        if not self.status.ok:
            return float("nan")
        qp = self.qp
        r = qp.P @ self.x + qp.q + qp.A.T @ self.y  # type: ignore[union-attr]
        return float(np.max(np.abs(r), initial=0.0))

    @cached_property
    def _sides(self) -> tuple[np.ndarray, np.ndarray]:
        qp = self.qp
        m = qp.m
        if not self.status.ok:
            return np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
        Ax = qp.A @ self.x
        l, u, y = qp.l, qp.u, self.y
        z = y / (1 + float(np.max(np.abs(y), initial=0.0)))
        with np.errstate(invalid="ignore"):
            s_u = (u - Ax) / (1 + np.abs(u))
            s_l = (Ax - l) / (1 + np.abs(l))
        upper = np.isfinite(u) & ((s_u <= ACTIVE_TOL) | (z > s_u))
        lower = np.isfinite(l) & ((s_l <= ACTIVE_TOL) | (-z > s_l))
        eq = qp.equality_rows
        return lower | eq, upper | eq

    @property
    def active_lower(self) -> np.ndarray:
        return self._sides[0]

    @property
    def active_upper(self) -> np.ndarray:
        return self._sides[1]

    @property
    def active(self) -> np.ndarray:
        return self._sides[0] | self._sides[1]

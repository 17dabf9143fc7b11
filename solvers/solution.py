"""The typed result every backend returns.

Active set (decided here, the same way for every backend): row ``i`` is active when its
slack to the nearer finite bound is at most ``ACTIVE_TOL * (1 + |bound|)``, or when its
multiplier is larger than ``ACTIVE_TOL * (1 + max|y|)`` in magnitude. Equality rows are
always active. ``active_upper`` / ``active_lower`` say which side (an equality row is both).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from solvers.problem import QP

ACTIVE_TOL = 1e-6


class SolveStatus(enum.Enum):
    """Outcome of a solve, mapped from each backend's own codes in that backend's module."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"
    ERROR = "error"

    @property
    def ok(self) -> bool:
        """True when ``x`` is a usable solution (solved, possibly to reduced accuracy)."""
        return self in (SolveStatus.SOLVED, SolveStatus.SOLVED_INACCURATE)


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Solution of a :class:`~solvers.problem.QP`.

    Attributes
    ----------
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
    objective
        ``1/2 x'Px + q'x`` (NaN when not ``ok``).
    primal_residual
        ``max_i dist((A x)_i, [l_i, u_i])``.
    dual_residual
        ``||P x + q + A'y||_inf``.
    active, active_lower, active_upper
        Boolean per constraint row (see the module docstring).
    solver
        Backend name.
    """

    x: np.ndarray
    y: np.ndarray
    status: SolveStatus
    iterations: int
    setup_time: float
    solve_time: float
    objective: float
    primal_residual: float
    dual_residual: float
    active: np.ndarray
    active_lower: np.ndarray
    active_upper: np.ndarray
    solver: str

    @classmethod
    def build(
        cls,
        qp: QP,
        x: np.ndarray | None,
        y: np.ndarray | None,
        status: SolveStatus,
        *,
        iterations: int,
        setup_time: float,
        solve_time: float,
        solver: str,
    ) -> QPSolution:
        """Compute objective, residuals and active set from ``(x, y)`` in one place."""
        n, m = qp.n, qp.m
        usable = (
            status.ok
            and x is not None
            and y is not None
            and np.all(np.isfinite(x))
            and np.all(np.isfinite(y))
        )
        if not usable:
            nan_x, nan_y = np.full(n, np.nan), np.full(m, np.nan)
            none = np.zeros(m, dtype=bool)
            bad = status if not status.ok else SolveStatus.NUMERICAL_ERROR
            return cls(nan_x, nan_y, bad, iterations, setup_time, solve_time, np.nan,
                       np.nan, np.nan, none, none, none.copy(), solver)
        x = np.asarray(x, dtype=float).reshape(n)
        y = np.asarray(y, dtype=float).reshape(m)
        Ax = qp.A @ x
        l, u = qp.l, qp.u
        primal = float(np.max(np.maximum(l - Ax, 0) + np.maximum(Ax - u, 0), initial=0.0))
        dual = float(np.max(np.abs(qp.P @ x + qp.q + qp.A.T @ y), initial=0.0))
        ymax = float(np.max(np.abs(y), initial=0.0))
        with np.errstate(invalid="ignore"):
            near_u = (u - Ax) <= ACTIVE_TOL * (1 + np.abs(u))
            near_l = (Ax - l) <= ACTIVE_TOL * (1 + np.abs(l))
        big_y = ACTIVE_TOL * (1 + ymax)
        active_upper = np.isfinite(u) & (near_u | (y > big_y))
        active_lower = np.isfinite(l) & (near_l | (y < -big_y))
        eq = qp.equality_rows
        active_upper |= eq
        active_lower |= eq
        return cls(x, y, status, iterations, setup_time, solve_time, qp.objective(x),
                   primal, dual, active_upper | active_lower, active_lower, active_upper, solver)

"""Layer 1 of mhe_drive: one canonical QP, one solution type, every backend behind one protocol.

>>> from solvers import QP, solve
>>> sol = solve(QP(P=[[2.0]], q=[-2.0], A=[[1.0]], l=[-0.5], u=[0.5]), solver="clarabel")
>>> round(float(sol.x[0]), 6), sol.status.name
(0.5, 'SOLVED')
"""

from solvers.base import BaseSolver, RawResult, Solver
from solvers.errors import (
    InvalidProblemError,
    InvalidSettingsError,
    SolversError,
    SolverUnavailableError,
    SolverUsageError,
    UnknownSolverError,
)
from solvers.problem import QP, StagedQP
from solvers.registry import SolverTraits, available_solvers, known_solvers, make_solver, solve, solver_traits
from solvers.settings import SolverSettings
from solvers.solution import ACTIVE_TOL, QPSolution, SolveStatus

__all__ = [
    "ACTIVE_TOL",
    "QP",
    "BaseSolver",
    "InvalidProblemError",
    "InvalidSettingsError",
    "QPSolution",
    "RawResult",
    "SolveStatus",
    "Solver",
    "SolverSettings",
    "SolverUnavailableError",
    "SolverTraits",
    "SolverUsageError",
    "SolversError",
    "StagedQP",
    "UnknownSolverError",
    "available_solvers",
    "known_solvers",
    "make_solver",
    "solve",
    "solver_traits",
]

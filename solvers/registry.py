"""The table of backends, imported lazily.

Names: ``osqp``, ``clarabel``, ``cvxpy``, the persistent native interfaces ``daqp``,
``piqp`` and ``proxsuite`` (ProxQP), ``kkt`` (the project's interior-point method,
dense LU of the KKT matrix), ``kkt-riccati`` (the same for :class:`~solvers.problem.StagedQP`,
Newton systems by a Riccati recursion), and ``qpsolvers:<name>`` for each solver that
qpsolvers finds installed (``qpsolvers:daqp``, ``qpsolvers:proxqp``, ...).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass

from solvers.base import BaseSolver
from solvers.errors import SolverUnavailableError, UnknownSolverError
from solvers.problem import QP, StagedQP
from solvers.settings import SolverSettings
from solvers.solution import QPSolution


@dataclass(frozen=True)
class BackendEntry:
    module: str
    cls: str
    requires: str | None  # the package to import for availability, None for our own
    install: str


_BACKENDS: dict[str, BackendEntry] = {
    "osqp": BackendEntry("solvers.backends.osqp_", "OSQPSolver", "osqp", "pip install osqp"),
    "clarabel": BackendEntry(
        "solvers.backends.clarabel_", "ClarabelSolver", "clarabel", "pip install clarabel"
    ),
    "cvxpy": BackendEntry("solvers.backends.cvxpy_", "CvxpySolver", "cvxpy", "pip install cvxpy"),
    "daqp": BackendEntry("solvers.backends.daqp_", "DAQPSolver", "daqp", "pip install daqp"),
    "piqp": BackendEntry("solvers.backends.piqp_", "PIQPSolver", "piqp", "pip install piqp"),
    "proxsuite": BackendEntry(
        "solvers.backends.proxsuite_", "ProxQPSolver", "proxsuite", "pip install proxsuite"
    ),
    "kkt": BackendEntry("solvers.kkt.dense", "KKTSolver", None, ""),
    "kkt-riccati": BackendEntry("solvers.kkt.riccati", "RiccatiKKTSolver", None, ""),
}
QPSOLVERS_PREFIX = "qpsolvers:"


def _qpsolvers_installed() -> list[str]:
    try:
        import qpsolvers
    except ImportError:
        return []
    return sorted(qpsolvers.available_solvers)


def _importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def known_solvers() -> list[str]:
    """Every backend name this package knows (installed or not, qpsolvers' installed ones)."""
    return list(_BACKENDS) + [QPSOLVERS_PREFIX + s for s in _qpsolvers_installed()]


def _present(entry: BackendEntry) -> bool:
    """The backend's package is installed (or, for the project's own, its module exists)."""
    if entry.requires is not None:
        return _importable(entry.requires)
    return importlib.util.find_spec(entry.module) is not None


def available_solvers() -> list[str]:
    """Backend names whose packages are installed here (and whose modules exist)."""
    names = [n for n, e in _BACKENDS.items() if _present(e)]
    return names + [QPSOLVERS_PREFIX + s for s in _qpsolvers_installed()]


@dataclass(frozen=True)
class SolverTraits:
    """What a backend is, known without constructing it (see :class:`~solvers.base.BaseSolver`)."""

    #: Cheap first-order (ADMM-type) iterations, many more of them than other methods need.
    first_order: bool
    #: Has the stage-wise fast path ``update_stages(...)`` / ``solve_fast()``.
    fast_path: bool
    #: ``solve()`` without a guess starts from the previous solution.
    warm_starts_from_last: bool


def _qpsolvers_inner(name: str) -> str:
    """The inner solver's name of ``"qpsolvers:<inner>"``, checked to be installed."""
    inner = name[len(QPSOLVERS_PREFIX) :]
    installed = _qpsolvers_installed()
    if inner not in installed:
        raise UnknownSolverError(
            f"unknown or uninstalled qpsolvers backend {inner!r}; installed: {installed}"
            " (install more with pip install 'qpsolvers[<name>]')"
        )
    return inner


def _backend_class(name: str) -> type[BaseSolver]:
    """The class of the registered backend ``name`` (not a qpsolvers one), imported."""
    entry = _BACKENDS.get(name)
    if entry is None:
        raise UnknownSolverError(f"unknown solver {name!r}; known: {known_solvers()}")
    if entry.requires is not None and not _importable(entry.requires):
        raise SolverUnavailableError(f"solver {name!r} needs the package {entry.requires!r}: {entry.install}")
    module = importlib.import_module(entry.module)
    cls: type[BaseSolver] = getattr(module, entry.cls)
    return cls


def _check_name(name: object) -> None:
    if not isinstance(name, str):
        raise UnknownSolverError(f"solver name must be a string, got {name!r}")


def make_solver(name: str, settings: SolverSettings | None = None) -> BaseSolver:
    """A persistent solver of backend ``name`` (see the module docstring for names)."""
    _check_name(name)
    if name.startswith(QPSOLVERS_PREFIX):
        inner = _qpsolvers_inner(name)
        from solvers.backends.qpsolvers_ import QpsolversSolver

        return QpsolversSolver(inner, settings)
    return _backend_class(name)(settings)


def solver_traits(name: str) -> SolverTraits:
    """The traits of backend ``name`` without constructing a solver.

    Raises the errors of :func:`make_solver` for an unknown or uninstalled name.
    """
    _check_name(name)
    if name.startswith(QPSOLVERS_PREFIX):
        inner = _qpsolvers_inner(name)
        from solvers.backends.qpsolvers_ import GENERIC, INNER, QpsolversSolver

        return SolverTraits(
            first_order=INNER.get(inner, GENERIC).first_order,
            fast_path=QpsolversSolver.fast_path,
            warm_starts_from_last=QpsolversSolver.warm_starts_from_last,
        )
    cls = _backend_class(name)
    return SolverTraits(
        first_order=cls.first_order,
        fast_path=cls.fast_path,
        warm_starts_from_last=cls.warm_starts_from_last,
    )


def solve(
    problem: QP | StagedQP,
    solver: str = "clarabel",
    settings: SolverSettings | None = None,
) -> QPSolution:
    """Solve once: make a solver, set it up, solve."""
    s = make_solver(solver, settings)
    s.setup(problem)
    return s.solve()

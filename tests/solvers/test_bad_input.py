"""Bad input raises a documented error naming the problem; a failing solver returns a status."""

from __future__ import annotations

import numpy as np
import pytest

import solvers.registry as registry
from solvers import (
    QP,
    InvalidProblemError,
    InvalidSettingsError,
    QPSolution,
    SolverSettings,
    SolverUnavailableError,
    SolverUsageError,
    SolveStatus,
    StagedQP,
    UnknownSolverError,
    make_solver,
)
from tests.solvers.conftest import BACKENDS, cases, spec
from tests.solvers.problems import random_feasible, random_primal_infeasible, staged_feasible


def test_error_types_subclass_builtins() -> None:
    assert issubclass(InvalidProblemError, ValueError)
    assert issubclass(InvalidSettingsError, ValueError)
    assert issubclass(UnknownSolverError, ValueError)
    assert issubclass(SolverUnavailableError, ImportError)
    assert issubclass(SolverUsageError, RuntimeError)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"P": np.eye(2), "q": np.ones(3)}, "P has shape"),
        ({"P": np.eye(2), "q": np.ones(2), "A": np.ones((1, 3)), "l": [0.0], "u": [1.0]}, "A has shape"),
        (
            {"P": np.eye(2), "q": np.ones(2), "A": np.ones((2, 2)), "l": [0.0], "u": [1.0, 1.0]},
            "l has 1 entries",
        ),
        ({"P": np.eye(2), "q": np.ones(2), "A": np.ones((1, 2)), "l": [2.0], "u": [1.0]}, "l > u in row 0"),
        ({"P": np.eye(2), "q": [1.0, np.nan]}, "q contains NaN"),
        ({"P": [[1.0, np.nan], [np.nan, 1.0]], "q": np.ones(2)}, "P must be finite"),
        ({"P": np.eye(2), "q": np.ones(2), "A": [[np.nan, 1.0]], "l": [0.0], "u": [1.0]}, "A must be finite"),
        ({"P": np.eye(2), "q": np.ones(2), "A": [[1.0, 1.0]], "l": [np.nan], "u": [1.0]}, "l contains NaN"),
        ({"P": [[1.0, 2.0], [0.0, 1.0]], "q": np.ones(2)}, "P is not symmetric"),
        ({"P": np.eye(2), "q": np.ones(2), "l": [0.0]}, "l and u given without A"),
        ({"P": np.eye(1), "q": [0.0], "A": [[1.0]], "l": [np.inf], "u": [np.inf]}, "constraint set is empty"),
    ],
)
def test_malformed_qp(kwargs: dict, message: str) -> None:
    with pytest.raises(InvalidProblemError, match=message):
        QP(**kwargs)


def test_malformed_staged() -> None:
    good = staged_feasible(np.random.default_rng(0), 2, 2, 1, 0)
    with pytest.raises(InvalidProblemError, match="B has shape"):
        StagedQP(A=good.A, B=np.zeros((2, 3, 1)), c=good.c, Q=good.Q, q=good.q, R=good.R, r=good.r)
    with pytest.raises(InvalidProblemError, match="x_lb > x_ub"):
        StagedQP(A=good.A, B=good.B, c=good.c, Q=good.Q, q=good.q, R=good.R, r=good.r, x_lb=1.0, x_ub=0.0)
    Q = good.Q.copy()
    Q[0, 0, 1] += 1.0
    with pytest.raises(InvalidProblemError, match="Q_k must be symmetric"):
        StagedQP(A=good.A, B=good.B, c=good.c, Q=Q, q=good.q, R=good.R, r=good.r)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"eps_abs": -1.0}, "eps_abs"),
        ({"eps_rel": float("nan")}, "eps_rel"),
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"time_limit": -1.0}, "time_limit"),
        ({"options": [("a", 1)]}, "options must be a mapping"),
    ],
)
def test_bad_settings(kwargs: dict, message: str) -> None:
    with pytest.raises(InvalidSettingsError, match=message):
        SolverSettings(**kwargs)


def test_unknown_solver() -> None:
    with pytest.raises(UnknownSolverError, match="no_such_solver"):
        make_solver("no_such_solver")
    with pytest.raises(UnknownSolverError, match="nope"):
        make_solver("qpsolvers:nope")


def test_missing_package_names_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, "_importable", lambda module: False)
    with pytest.raises(SolverUnavailableError, match="pip install osqp"):
        make_solver("osqp")


@pytest.mark.parametrize("name", BACKENDS)
def test_unknown_option(name: str) -> None:
    with pytest.raises(InvalidSettingsError, match="no_such_option"):
        make_solver(name, SolverSettings(options={"no_such_option": 1}))


@pytest.mark.parametrize(("name", "form"), cases())
def test_solve_or_update_before_setup(name: str, form: str) -> None:
    solver = make_solver(name)
    with pytest.raises(SolverUsageError, match="setup"):
        solver.solve()
    with pytest.raises(SolverUsageError, match="setup"):
        solver.update(q=np.zeros(2))


@pytest.mark.parametrize(("name", "form"), cases(("canonical",)))
def test_update_with_changed_sparsity(name: str, form: str) -> None:
    qp = QP(P=np.diag([2.0, 2.0]), q=[1.0, -1.0], A=[[1.0, 0.0]], l=[-1.0], u=[1.0])
    solver = make_solver(name, spec(name).settings)
    solver.setup(qp)
    with pytest.raises(InvalidProblemError, match="P has 2 nonzeros outside the sparsity pattern"):
        solver.update(P=[[2.0, 1.0], [1.0, 2.0]])
    with pytest.raises(InvalidProblemError, match="A has 1 nonzeros outside the sparsity pattern"):
        solver.update(A=[[1.0, 1.0]])
    with pytest.raises(InvalidProblemError, match="q has 3 entries, expected 2"):
        solver.update(q=np.zeros(3))
    with pytest.raises(InvalidProblemError, match="dimensions changed"):
        solver.update_problem(QP(P=np.eye(3), q=np.zeros(3)))
    with pytest.raises(InvalidProblemError, match="warm_start sizes"):
        solver.solve(warm_start=(np.zeros(3), np.zeros(1)))


@pytest.mark.parametrize("name", [b for b in BACKENDS if not spec(b).staged_only])
def test_setup_with_wrong_type(name: str) -> None:
    with pytest.raises(TypeError, match="QP or StagedQP"):
        make_solver(name).setup("not a problem")  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "form"), cases())
def test_infeasible_is_a_status(name: str, form: str) -> None:
    rng = np.random.default_rng(2)
    problem = random_primal_infeasible(rng) if form == "canonical" else _staged_infeasible(rng)
    sol = make_and_solve(name, problem, spec(name).settings)
    assert isinstance(sol, QPSolution) and not sol.status.ok
    assert np.isnan(sol.x).all()


def _staged_infeasible(rng: np.random.Generator) -> StagedQP:
    from tests.solvers.problems import staged_primal_infeasible

    return staged_primal_infeasible(rng)


def make_and_solve(name: str, problem: QP | StagedQP, settings: SolverSettings) -> QPSolution:
    solver = make_solver(name, settings)
    solver.setup(problem)
    return solver.solve()


#: Backends whose iteration cap reaches the inner solver and whose status says so.
REPORTS_MAX_ITER = {
    "osqp",
    "clarabel",
    "cvxpy",
    "kkt",
    "kkt-riccati",
    "qpsolvers:clarabel",
    "qpsolvers:osqp",
    "qpsolvers:piqp",
    "qpsolvers:proxqp",
    "qpsolvers:scs",
}


@pytest.mark.parametrize(("name", "form"), cases())
def test_max_iter_one_is_a_status(name: str, form: str) -> None:
    """One iteration on a 12-variable problem: a status (MAX_ITER where the backend reports
    it), never an exception; an answer called usable must be one."""
    rng = np.random.default_rng(4)
    problem: QP | StagedQP = (
        random_feasible(rng, 12, 14) if form == "canonical" else staged_feasible(rng, 6, 3, 2, 1)
    )
    settings = SolverSettings(
        eps_abs=1e-10, eps_rel=1e-10, max_iter=1, options=dict(spec(name).settings.options)
    )
    sol = make_and_solve(name, problem, settings)
    assert isinstance(sol.status, SolveStatus)
    if name in REPORTS_MAX_ITER:
        assert sol.status == SolveStatus.MAX_ITER, f"{name}: {sol.status}"
    if sol.status.ok:
        assert sol.primal_residual <= 1e-6 * (1 + np.max(np.abs(sol.qp.A @ sol.x), initial=0.0))

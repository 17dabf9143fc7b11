"""One suite every backend passes (the table is in ``conftest.py``).

For every available backend: each problem family of ``problems.py`` in both forms (right
status, no exception; agreement with Clarabel at 1e-12; KKT residuals), hypothesis-drawn
random feasible problems, the equality-only closed form, and warm-started / updated
solvers against fresh ones.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from solvers import QP, SolverSettings, StagedQP, make_solver
from tests.solvers.conftest import (
    FAMILIES,
    REFERENCE_SETTINGS,
    allowed,
    cases,
    family_problem,
    family_reference,
    kkt_residuals,
    rel_error,
    run,
    spec,
)
from tests.solvers.problems import random_equality, random_feasible, random_primal_infeasible, staged_feasible

SEEDS = (0, 1)
HYPOTHESIS = settings(
    max_examples=6,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def check_against(name: str, sol, ref, *, what: str) -> None:
    tol = spec(name).tol
    ex, eo = rel_error(sol, ref)
    assert ex <= tol, f"{name} on {what}: x differs from Clarabel by {ex:.2e} (tolerance {tol:.0e})"
    assert eo <= tol, f"{name} on {what}: objective differs from Clarabel by {eo:.2e} (tolerance {tol:.0e})"
    primal, dual, comp = kkt_residuals(sol)
    rtol = max(10 * tol, 1e-7)
    assert primal <= rtol, f"{name} on {what}: primal residual {primal:.2e}"
    assert dual <= rtol, f"{name} on {what}: dual residual {dual:.2e}"
    assert comp <= rtol, f"{name} on {what}: complementarity {comp:.2e}"


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize(("name", "form"), cases())
def test_family(name: str, form: str, family: str, seed: int) -> None:
    """Right status on every family; on the solvable ones, Clarabel's answer and small residuals."""
    problem = family_problem(family, form, seed)
    ref = family_reference(family, form, seed)
    assert ref.status == FAMILIES[family].status, f"reference gave {ref.status} on {family}"
    sol = run(name, problem)
    ok = allowed(name, family)
    assert sol.status in ok, (
        f"{name} on {family}/{form}/{seed}: {sol.status}, allowed {sorted(s.name for s in ok)}"
    )
    if sol.status.ok:
        check_against(name, sol, ref, what=f"{family}/{form}/{seed}")
    else:
        assert np.isnan(sol.x).all() and np.isnan(sol.objective)


@pytest.mark.parametrize(("name", "form"), cases(("canonical",)))
@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 10),
    m=st.integers(0, 12),
)
def test_random_feasible(name: str, form: str, seed: int, n: int, m: int) -> None:
    """Hypothesis-drawn random feasible QPs (sizes and data) agree with Clarabel."""
    qp = random_feasible(np.random.default_rng(seed), n, m)
    ref = run("clarabel", qp, REFERENCE_SETTINGS)
    assert ref.status.name == "SOLVED"
    sol = run(name, qp)
    assert sol.status.ok, f"{name}: {sol.status} on a feasible QP (n={n}, m={m}, seed={seed})"
    check_against(name, sol, ref, what=f"random n={n} m={m} seed={seed}")


@pytest.mark.parametrize(("name", "form"), cases(("staged",)))
@HYPOTHESIS
@given(
    seed=st.integers(0, 2**32 - 1),
    N=st.integers(1, 6),
    nx=st.integers(1, 4),
    nw=st.integers(1, 3),
    nc=st.integers(0, 2),
)
def test_random_staged(name: str, form: str, seed: int, N: int, nx: int, nw: int, nc: int) -> None:
    """Hypothesis-drawn random feasible stage-wise QPs agree with Clarabel on their canonical form."""
    staged = staged_feasible(np.random.default_rng(seed), N, nx, nw, nc)
    ref = run("clarabel", staged.canonical, REFERENCE_SETTINGS)
    assert ref.status.name == "SOLVED"
    sol = run(name, staged)
    assert sol.status.ok, f"{name}: {sol.status} on a feasible staged QP"
    check_against(name, sol, ref, what=f"staged N={N} nx={nx} nw={nw} nc={nc} seed={seed}")


@pytest.mark.parametrize(("name", "form"), cases(("staged",)))
def test_near_degenerate_staged(name: str, form: str) -> None:
    """A stage-wise QP hypothesis once drew, kept as a fixed case: a weakly active bound makes
    ``x`` sensitive (objective error 1e-13 for an x error of 1e-7).

    Here Clarabel at 1e-12 is itself 4e-9 from the exact answer (which DAQP, quadprog and
    OSQP agree on to 1e-14), so the reference is that exact answer (quadprog); at eps 1e-10
    Clarabel, cvxpy and kkt stop about 3e-7 away, hence the interior-point methods' eps of
    1e-11 in the table.
    """
    staged = staged_feasible(np.random.default_rng(1233), 6, 2, 2, 1)
    ref = run("qpsolvers:quadprog", staged.canonical)
    assert ref.status.ok
    sol = run(name, staged)
    assert sol.status.ok
    check_against(name, sol, ref, what="the near-degenerate staged case")


@pytest.mark.parametrize(("name", "form"), cases(("canonical",)))
def test_equality_closed_form(name: str, form: str) -> None:
    """Equality-only QP equals one solve of ``[[P, A'], [A, 0]] [x; y] = [-q; b]``."""
    qp = random_equality(np.random.default_rng(7), 8, 3)
    K = np.block([[qp.P_dense, qp.A_dense.T], [qp.A_dense, np.zeros((qp.m, qp.m))]])
    xy = np.linalg.solve(K, np.concatenate([-qp.q, qp.u]))
    sol = run(name, qp)
    assert sol.status.ok
    tol = spec(name).tol
    assert np.max(np.abs(sol.x - xy[: qp.n])) <= tol * (1 + np.max(np.abs(xy[: qp.n])))
    assert np.max(np.abs(sol.y - xy[qp.n :])) <= 100 * tol * (1 + np.max(np.abs(xy[qp.n :])))


def _perturbed(qp: QP, rng: np.random.Generator) -> dict[str, object]:
    """New values on the same structure: q, bounds shifted, P and A values scaled."""
    P = qp.P.copy()
    P.data = P.data * (1 + 0.05 * rng.standard_normal(P.nnz))
    P = (P + P.T) / 2 + 0.05 * sp.eye(qp.n)  # still positive definite, same pattern (diagonal stored)
    A = qp.A.copy()
    A.data = A.data * (1 + 0.05 * rng.standard_normal(A.nnz))
    shift = 0.1 * rng.standard_normal(qp.m)
    return {"q": qp.q + 0.3 * rng.standard_normal(qp.n), "l": qp.l + shift, "u": qp.u + shift, "P": P, "A": A}


def _perturbed_staged(staged: StagedQP, rng: np.random.Generator) -> StagedQP:
    return dataclasses.replace(
        staged,
        A=staged.A * (1 + 0.05 * rng.standard_normal(staged.A.shape)),
        q=staged.q + 0.3 * rng.standard_normal(staged.q.shape),
        x_lb=staged.x_lb + 0.05,
        x_ub=staged.x_ub + 0.05,
    )


@pytest.mark.parametrize(("name", "form"), cases())
def test_update_and_warm_start_equal_fresh(name: str, form: str) -> None:
    """A set-up solver updated to new values, warm-started or not, equals a fresh solver."""
    rng = np.random.default_rng(11)
    tol = spec(name).tol
    first: QP | StagedQP
    second: QP | StagedQP
    if form == "canonical":
        first_qp = random_feasible(rng, 8, 10)
        new_values = _perturbed(first_qp, rng)
        first, second = first_qp, first_qp.with_values(**new_values)  # type: ignore[arg-type]
    else:
        first_staged = staged_feasible(rng, 5, 3, 2, 1)
        first, second = first_staged, _perturbed_staged(first_staged, rng)
    solver = make_solver(name, spec(name).settings)
    solver.setup(first)
    sol1 = solver.solve()
    assert sol1.status.ok
    if form == "canonical":
        solver.update(**new_values)  # type: ignore[arg-type]
    else:
        solver.update_problem(second)
    updated = solver.solve()  # warm-started from sol1 when the backend supports it
    fresh = run(name, second)
    ref = run("clarabel", second, REFERENCE_SETTINGS)
    assert updated.status.ok and fresh.status.ok
    ex, eo = rel_error(updated, fresh)
    assert max(ex, eo) <= 2 * tol, f"{name}: updated solve differs from a fresh one by {max(ex, eo):.2e}"
    check_against(name, updated, ref, what="updated problem")
    # an explicit warm start from a previous solution, and the previous answer fed back
    again = solver.solve(warm_start=updated)
    ex, eo = rel_error(again, fresh)
    assert again.status.ok and max(ex, eo) <= 2 * tol
    pair = solver.solve(warm_start=(sol1.x, sol1.y))
    ex, eo = rel_error(pair, fresh)
    assert pair.status.ok and max(ex, eo) <= 2 * tol


@pytest.mark.parametrize(("name", "form"), cases(("canonical",)))
def test_update_refills_dropped_entries(name: str, form: str) -> None:
    """An entry updated to zero and later back to a nonzero stays in the solver's pattern."""
    qp = random_feasible(np.random.default_rng(3), 4, 5)
    A0 = qp.A_dense
    zeroed = A0.copy()
    zeroed[0, 0] = 0.0
    solver = make_solver(name, spec(name).settings)
    solver.setup(qp)
    solver.update(A=zeroed)
    sol_zero = solver.solve()
    solver.update(A=A0)
    sol_back = solver.solve()
    ref_zero = run("clarabel", qp.with_values(A=zeroed), REFERENCE_SETTINGS)
    assert sol_zero.status.ok and sol_back.status.ok
    check_against(name, sol_zero, ref_zero, what="A with a zeroed entry")
    check_against(name, sol_back, run("clarabel", qp, REFERENCE_SETTINGS), what="A refilled")


def test_clarabel_updates_in_place_and_rebuilds_on_new_layout() -> None:
    """Clarabel keeps its solver across value updates; a bound turning infinite rebuilds it."""
    qp = random_feasible(np.random.default_rng(5), 5, 6)
    solver = make_solver("clarabel", SolverSettings(eps_abs=1e-10, eps_rel=1e-10))
    solver.setup(qp)
    solver.solve()
    solver.update(q=qp.q + 0.1)
    solver.solve()
    assert solver.builds == 1  # type: ignore[attr-defined]
    u = qp.u.copy()
    u[np.flatnonzero(np.isfinite(u) & (qp.l < qp.u))[0]] = np.inf
    solver.update(u=u)
    sol = solver.solve()
    assert solver.builds == 2  # type: ignore[attr-defined]
    ref = run("clarabel", qp.with_values(q=qp.q + 0.1, u=u), REFERENCE_SETTINGS)
    assert rel_error(sol, ref)[0] <= 1e-7


def test_cvxpy_problem_is_dpp_and_cached_per_structure() -> None:
    """cvxpy canonicalizes once per structure: same-structure solvers share one DPP problem."""
    from solvers.backends import cvxpy_

    rng = np.random.default_rng(9)
    qp = random_feasible(rng, 5, 6)
    first = make_solver("cvxpy", spec("cvxpy").settings)
    first.setup(qp)
    compiled = first._compiled  # type: ignore[attr-defined]
    assert compiled.problem.is_dpp()
    second = make_solver("cvxpy", spec("cvxpy").settings)
    second.setup(qp.with_values(q=qp.q + 1.0))
    assert second._compiled is compiled  # type: ignore[attr-defined]
    sol = second.solve()
    ref = run("clarabel", qp.with_values(q=qp.q + 1.0), REFERENCE_SETTINGS)
    check_against("cvxpy", sol, ref, what="a cached cvxpy problem")
    assert len(cvxpy_._CACHE) <= cvxpy_.CACHE_SIZE


def test_osqp_uses_the_warm_start() -> None:
    """Started at the solution, OSQP stops at its first termination check; cold it needs more."""
    qp = random_feasible(np.random.default_rng(13), 10, 12)
    settings = SolverSettings(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    solver = make_solver("osqp", settings)
    solver.setup(qp)
    cold = solver.solve(warm_start=(np.zeros(qp.n), np.zeros(qp.m)))
    warm = solver.solve(warm_start=cold)
    assert cold.status.ok and warm.status.ok
    assert warm.iterations < cold.iterations, (warm.iterations, cold.iterations)
    assert rel_error(warm, cold)[0] <= 1e-8


@pytest.mark.parametrize("inner", ["OSQP", "SCS", "DAQP"])
def test_cvxpy_inner_solver_option(inner: str) -> None:
    """The option ``solver`` picks cvxpy's inner solver; answers and statuses still map back."""
    import cvxpy as cp

    if inner not in cp.installed_solvers():
        pytest.skip(f"cvxpy has no {inner} here")
    settings = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=20000, options={"solver": inner})
    qp = random_feasible(np.random.default_rng(21), 6, 8)
    sol = run("cvxpy", qp, settings)
    assert sol.status.ok
    check_against("cvxpy", sol, run("clarabel", qp, REFERENCE_SETTINGS), what=f"cvxpy with {inner}")
    bad = run("cvxpy", random_primal_infeasible(np.random.default_rng(22)), settings)
    assert bad.status.name == "PRIMAL_INFEASIBLE"


@pytest.mark.parametrize("name", ["osqp", "qpsolvers:osqp"])
def test_osqp_is_silent_unless_verbose(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """OSQP 1.x prints a line after every polish without an active set, whatever its own
    verbosity (osqp/osqp#785); the backend drops it unless ``verbose``."""
    qp = QP(
        P=sp.csc_matrix(np.eye(2)),
        q=np.array([1.0, -1.0]),
        A=sp.csc_matrix(np.eye(2)),
        l=np.full(2, -10.0),
        u=np.full(2, 10.0),
    )
    for verbose in (False, True):
        solver = make_solver(name, SolverSettings(verbose=verbose, options={"polishing": True}))
        solver.setup(qp)
        sol = solver.solve()
        assert sol.status.ok
        np.testing.assert_allclose(sol.x, [-1.0, 1.0], atol=1e-8)
        printed = capsys.readouterr().out
        if verbose:
            assert "OSQP" in printed  # its log passes through
        else:
            assert printed == ""


def test_default_max_iter_is_each_backends_own() -> None:
    """``max_iter=None`` (the default) leaves the cap to the backend: OSQP needs 300 iterations
    on this problem at eps 1e-9, which a shared cap of 200 would have cut off."""
    qp = random_feasible(np.random.default_rng(13), 10, 12)
    tight = SolverSettings(eps_abs=1e-9, eps_rel=1e-9, options={"polishing": False})
    capped = make_solver("osqp", dataclasses.replace(tight, max_iter=200))
    capped.setup(qp)
    assert capped.solve().status.name == "MAX_ITER"
    own = make_solver("osqp", tight)
    own.setup(qp)
    sol = own.solve()
    assert sol.status.ok and sol.iterations > 200
    assert SolverSettings().max_iter is None
    assert SolverSettings().max_iter_or(200) == 200 and SolverSettings(max_iter=7).max_iter_or(200) == 7
    # the project's interior-point solvers take their own cap and still converge
    for name, problem in (("kkt", qp), ("kkt-riccati", staged_feasible(np.random.default_rng(13)))):
        solver = make_solver(name, SolverSettings())
        solver.setup(problem)
        assert solver.solve().status.ok

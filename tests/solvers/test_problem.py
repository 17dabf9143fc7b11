"""The canonical QP, the stage-wise form's conversion, and the solution type."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solvers import QP, QPSolution, SolveStatus, StagedQP, solve
from tests.solvers.problems import FAMILIES, staged_feasible


def test_qp_stores_csc_and_sizes() -> None:
    qp = QP(P=np.diag([1.0, 2.0]), q=[0.0, 1.0], A=[[1.0, 1.0]], l=[-1.0], u=[1.0])
    assert sp.issparse(qp.P) and qp.P.format == "csc" and qp.A.format == "csc"
    assert (qp.n, qp.m) == (2, 1)
    unconstrained = QP(P=np.eye(3), q=np.ones(3))
    assert unconstrained.m == 0 and unconstrained.A.shape == (0, 3)


def test_with_values_keeps_the_pattern_and_refills_it() -> None:
    qp = QP(P=[[2.0, 1.0], [1.0, 2.0]], q=[1.0, 1.0], A=[[1.0, 1.0]], l=[0.0], u=[1.0])
    zeroed = qp.with_values(P=[[2.0, 0.0], [0.0, 2.0]], A=[[0.0, 1.0]])
    assert zeroed.P.nnz == qp.P.nnz and zeroed.A.nnz == qp.A.nnz  # explicit zeros kept
    np.testing.assert_array_equal(zeroed.P.toarray(), [[2.0, 0.0], [0.0, 2.0]])
    assert zeroed.P_upper.nnz == qp.P_upper.nnz == 3
    refilled = zeroed.with_values(P=[[3.0, 0.5], [0.5, 3.0]], A=[[2.0, 1.0]])
    np.testing.assert_array_equal(refilled.P.toarray(), [[3.0, 0.5], [0.5, 3.0]])
    np.testing.assert_array_equal(refilled.A.toarray(), [[2.0, 1.0]])


@pytest.mark.parametrize(("N", "nx", "nw", "nc"), [(1, 1, 1, 0), (3, 3, 2, 1), (4, 2, 3, 2), (0, 2, 1, 1)])
def test_staged_conversion(N: int, nx: int, nw: int, nc: int) -> None:
    """Canonical objective equals the stage-wise one; a rolled-out trajectory satisfies the
    dynamics rows exactly; bound rows pick the right variables."""
    rng = np.random.default_rng(N * 100 + nx * 10 + nw)
    st = staged_feasible(rng, N, nx, nw, nc) if N else None
    if st is None:
        st = StagedQP(
            A=np.zeros((0, nx, nx)),
            B=np.zeros((0, nx, nw)),
            c=np.zeros((0, nx)),
            Q=np.eye(nx)[None],
            q=rng.standard_normal((1, nx)),
            R=np.zeros((0, nw, nw)),
            r=np.zeros((0, nw)),
            C=rng.standard_normal((1, nc, nx)),
        )
    qp = st.canonical
    assert (qp.n, qp.m) == (st.n, st.m)
    x = rng.standard_normal((N + 1, nx))
    w = rng.standard_normal((N, nw))
    for k in range(N):
        x[k + 1] = st.A[k] @ x[k] + st.B[k] @ w[k] + st.c[k]
    z = st.join(x, w)
    x2, w2 = st.split(z)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(w2, w)
    assert qp.objective(z) == pytest.approx(st.objective(x, w), rel=1e-12, abs=1e-12)
    Az = qp.A @ z
    g = st.row_groups
    np.testing.assert_allclose(Az[g["dynamics"]], -st.c, atol=1e-12)
    np.testing.assert_allclose(qp.l[g["dynamics"]], -st.c)
    np.testing.assert_array_equal(Az[g["x"]], x)
    np.testing.assert_array_equal(Az[g["w"]], w)
    np.testing.assert_allclose(Az[g["C"]], np.einsum("kij,kj->ki", st.C, x), atol=1e-12)
    np.testing.assert_array_equal(qp.u[g["x"]], st.x_ub)


def test_staged_pattern_depends_on_dimensions_only() -> None:
    """Two windows of the same dimensions convert to the same sparsity pattern, zeros included."""
    a = staged_feasible(np.random.default_rng(1), 3, 3, 2, 1)
    b = StagedQP(
        A=np.zeros_like(a.A),
        B=a.B,
        c=a.c,
        Q=a.Q,
        q=a.q,
        R=a.R,
        r=a.r,
        x_lb=a.x_lb,
        x_ub=a.x_ub,
        w_lb=a.w_lb,
        w_ub=a.w_ub,
        C=a.C,
        d_lb=a.d_lb,
        d_ub=a.d_ub,
    )
    for M, M2 in ((a.canonical.A, b.canonical.A), (a.canonical.P, b.canonical.P)):
        np.testing.assert_array_equal(M.indptr, M2.indptr)
        np.testing.assert_array_equal(M.indices, M2.indices)


def test_every_family_builds_in_both_forms() -> None:
    rng = np.random.default_rng(0)
    for family in FAMILIES.values():
        assert isinstance(family.canonical(rng), QP)
        staged = family.staged(rng)
        assert isinstance(staged, StagedQP) and isinstance(staged.canonical, QP)


def test_solution_derived_quantities_by_hand() -> None:
    """min (x - 1)^2 s.t. x <= 0.5: x = 0.5, y = 1 (P x + q + y = 1 - 2 + 1 = 0), upper active."""
    qp = QP(P=[[2.0]], q=[-2.0], A=[[1.0], [1.0]], l=[-np.inf, -5.0], u=[0.5, 5.0])
    sol = solve(qp, "clarabel")
    assert sol.status == SolveStatus.SOLVED
    assert sol.x[0] == pytest.approx(0.5, abs=1e-7)
    assert sol.y == pytest.approx([1.0, 0.0], abs=1e-6)
    assert sol.objective == pytest.approx(0.25 - 1.0, abs=1e-7)
    assert sol.primal_residual <= 1e-9 and sol.dual_residual <= 1e-6
    np.testing.assert_array_equal(sol.active_upper, [True, False])
    np.testing.assert_array_equal(sol.active_lower, [False, False])


def test_failed_solution_is_nan() -> None:
    qp = QP(P=[[1.0]], q=[0.0], A=[[1.0], [1.0]], l=[1.0, -np.inf], u=[np.inf, -1.0])
    sol = QPSolution.build(
        qp,
        None,
        None,
        SolveStatus.PRIMAL_INFEASIBLE,
        iterations=3,
        setup_time=0.0,
        solve_time=0.0,
        solver="x",
    )
    assert np.isnan(sol.x).all() and np.isnan(sol.objective) and not sol.active.any()


def test_active_set_rule_weighs_multiplier_against_slack() -> None:
    """Rows: 0 = leftover multiplier 1e-5 far from its bound (inactive); 1 = interior-point
    iterate at its upper bound (slack 1e-8, y = 2: active); 2 = degenerate, y = 0 and slack 0
    (active by slack); 3 = lower bound with a lower-side multiplier (active lower only)."""
    qp = QP(
        P=np.eye(4),
        q=np.zeros(4),
        A=np.eye(4),
        l=[-1e3, -1.0, -1.0, 0.0],
        u=[500.0, 1.0, 1.0, 1.0],
    )
    x = np.array([5.0, 1.0 - 1e-8, 1.0, 1e-9])
    y = np.array([1e-5, 2.0, 0.0, -3.0])
    sol = QPSolution.build(
        qp, x, y, SolveStatus.SOLVED, iterations=1, setup_time=0.0, solve_time=0.0, solver="x"
    )
    np.testing.assert_array_equal(sol.active_upper, [False, True, True, False])
    np.testing.assert_array_equal(sol.active_lower, [False, False, False, True])


def test_updating_a_persistent_solver_leaves_the_set_up_problem_unchanged() -> None:
    from solvers import make_solver

    qp = QP(P=np.eye(2), q=[1.0, -1.0], A=[[1.0, 2.0], [3.0, 4.0]], l=[-1.0, -1.0], u=[1.0, 1.0])
    A_before, q_before = qp.A.toarray().copy(), qp.q.copy()
    for name in ("osqp", "clarabel", "kkt"):
        solver = make_solver(name)
        solver.setup(qp)
        solver.update(A=np.array([[5.0, 6.0], [7.0, 8.0]]), q=np.array([2.0, 2.0]))
        solver.solve()
        np.testing.assert_array_equal(qp.A.toarray(), A_before, err_msg=name)
        np.testing.assert_array_equal(qp.q, q_before, err_msg=name)

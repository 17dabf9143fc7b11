"""The stage-wise solver ``kkt-riccati`` (interior point and active set) and its fast path."""

from __future__ import annotations

import numpy as np
import pytest

from solvers import (
    QP,
    InvalidProblemError,
    InvalidSettingsError,
    SolverSettings,
    SolveStatus,
    StagedQP,
    make_solver,
    solve,
)
from solvers.kkt.riccati import RiccatiKKTSolver
from tests.solvers.problems import (
    staged_bounds,
    staged_dual_infeasible,
    staged_feasible,
    staged_primal_infeasible,
)

TIGHT = SolverSettings(eps_abs=1e-10, eps_rel=1e-10)
METHODS = ["ipm", "active-set"]


def settings(method: str, **kw) -> SolverSettings:
    return SolverSettings(eps_abs=1e-10, eps_rel=1e-10, options={"method": method}, **kw)


def rel_x(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref)) / (1.0 + np.max(np.abs(ref))))


def rel_f(f: float, ref: float) -> float:
    return abs(f - ref) / (1.0 + abs(ref))


def window(
    rng: np.random.Generator, N: int, nx: int = 4, nw: int = 4, nc: int = 1, bounds: bool = True
) -> StagedQP:
    """Random window: near-identity dynamics, PSD ``Q_k`` with an arrival cost on ``x_0``, PD
    ``R_k``; boxes on w (active), an upper box on some states, two-sided ``C_k x_k`` bounds."""
    A = 0.3 * rng.standard_normal((N, nx, nx)) + np.eye(nx)
    B = rng.standard_normal((N, nx, nw))
    M = rng.standard_normal((N + 1, nx, 2))
    Q = M @ M.transpose(0, 2, 1)
    Q[0] += np.eye(nx)
    M = rng.standard_normal((N, nw, nw))
    R = M @ M.transpose(0, 2, 1) + 0.5 * np.eye(nw)
    data = dict(
        A=A,
        B=B,
        c=0.1 * rng.standard_normal((N, nx)),
        Q=Q,
        q=rng.standard_normal((N + 1, nx)),
        R=R,
        r=rng.standard_normal((N, nw)),
    )
    if bounds:
        data.update(
            x_lb=-2.0,
            x_ub=np.where(rng.random((N + 1, nx)) < 0.5, 0.8, np.inf),
            w_lb=-0.3,
            w_ub=0.3,
            C=rng.standard_normal((N + 1, nc, nx)),
            d_lb=-0.5,
            d_ub=0.5,
        )
    return StagedQP(**data)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("N", [0, 1, 4, 15])
@pytest.mark.parametrize("seed", range(2))
def test_agrees_with_clarabel_and_dense(method: str, N: int, seed: int) -> None:
    p = window(np.random.default_rng(seed), N)
    ref = solve(p, "clarabel", TIGHT)
    dense = solve(p, "kkt", TIGHT)
    sol = solve(p, "kkt-riccati", settings(method))
    assert sol.status is SolveStatus.SOLVED
    assert sol.problem is p
    for other in (ref, dense):
        assert rel_x(sol.x, other.x) <= 1e-7
        assert rel_f(sol.objective, other.objective) <= 1e-7
    assert rel_x(sol.y, ref.y) <= 1e-6
    assert sol.primal_residual <= 1e-9
    assert sol.dual_residual <= 1e-8


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_shared_families(method: str, seed: int) -> None:
    for make in (staged_feasible, staged_bounds):
        p = make(np.random.default_rng(seed))
        ref = solve(p, "clarabel", TIGHT)
        sol = solve(p, "kkt-riccati", settings(method))
        assert sol.status.ok
        assert rel_x(sol.x, ref.x) <= 1e-7
        assert rel_f(sol.objective, ref.objective) <= 1e-7


@pytest.mark.parametrize("N", [0, 1, 6])
def test_equality_only_is_one_riccati_solve(N: int) -> None:
    """No finite bound: one Riccati solve, equal to numpy's solve of the canonical KKT system."""
    p = window(np.random.default_rng(N), N, bounds=False)
    sol = solve(p, "kkt-riccati", TIGHT)
    qp = p.canonical
    eq = qp.equality_rows  # the dynamics; the bound rows are all free here
    E = qp.A_dense[eq]
    n, m = qp.n, E.shape[0]
    xy = np.linalg.solve(
        np.block([[qp.P_dense, E.T], [E, np.zeros((m, m))]]), np.concatenate([-qp.q, qp.l[eq]])
    )
    assert sol.status is SolveStatus.SOLVED
    assert sol.iterations == 1
    scale = 1 + np.abs(xy).max()
    np.testing.assert_allclose(sol.x, xy[:n], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(sol.y[eq], xy[n:], rtol=0, atol=1e-10 * scale)
    assert np.all(sol.y[~eq] == 0.0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", range(3))
def test_infeasibility(method: str, seed: int) -> None:
    s = SolverSettings(options={"method": method})
    assert solve(staged_primal_infeasible(np.random.default_rng(seed)), "kkt-riccati", s).status is (
        SolveStatus.PRIMAL_INFEASIBLE
    )
    assert solve(staged_dual_infeasible(np.random.default_rng(seed)), "kkt-riccati", s).status is (
        SolveStatus.DUAL_INFEASIBLE
    )


def test_plain_qp_is_a_type_error() -> None:
    s = make_solver("kkt-riccati")
    with pytest.raises(TypeError, match="StagedQP.*'kkt'"):
        s.setup(QP(P=[[1.0]], q=[0.0]))
    s.setup(window(np.random.default_rng(0), 2))
    with pytest.raises(TypeError, match="StagedQP"):
        s.update_problem(QP(P=[[1.0]], q=[0.0]))


def test_bad_input() -> None:
    s = RiccatiKKTSolver()
    s.setup(window(np.random.default_rng(0), 3))
    with pytest.raises(InvalidProblemError, match="A has shape"):
        s.update_stages(A=np.zeros((2, 4, 4)))
    with pytest.raises(InvalidProblemError, match="x_lb has shape"):
        s.update_stages(x_lb=np.zeros((3, 4)))
    with pytest.raises(InvalidProblemError, match="dimensions"):
        s.update_problem(window(np.random.default_rng(0), 4))
    for options in ({"method": "newton"}, {"max_active": 0}, {"warm_start_margin": 0.0}):
        with pytest.raises(InvalidSettingsError):
            RiccatiKKTSolver(SolverSettings(options=options))


def sequence(rng: np.random.Generator, N: int, count: int) -> list[StagedQP]:
    """Windows that change a little from one to the next (dynamics, linear terms, bounds)."""
    base = window(rng, N)
    out = []
    for _ in range(count):
        out.append(
            StagedQP(
                A=base.A + 0.02 * rng.standard_normal(base.A.shape),
                B=base.B,
                c=base.c + 0.05 * rng.standard_normal(base.c.shape),
                Q=base.Q,
                q=base.q + 0.1 * rng.standard_normal(base.q.shape),
                R=base.R,
                r=base.r,
                x_lb=base.x_lb,
                x_ub=base.x_ub + 0.05 * rng.random(base.x_ub.shape),
                w_lb=base.w_lb,
                w_ub=base.w_ub,
                C=base.C,
                d_lb=base.d_lb,
                d_ub=base.d_ub,
            )
        )
    return out


@pytest.mark.parametrize("method", METHODS)
def test_warm_started_updates_equal_fresh_solves(method: str) -> None:
    windows = sequence(np.random.default_rng(4), 8, 6)
    persistent = RiccatiKKTSolver(settings(method))
    persistent.setup(windows[0])
    for p in windows:
        persistent.update_problem(p)
        warm = persistent.solve()
        fresh = solve(p, "kkt-riccati", settings(method, warm_start=False))
        assert warm.status is SolveStatus.SOLVED
        assert rel_x(warm.x, fresh.x) <= 1e-8
        assert warm.problem is p


@pytest.mark.parametrize("method", METHODS)
def test_fast_path_equals_solve(method: str) -> None:
    windows = sequence(np.random.default_rng(5), 6, 5)
    fast = RiccatiKKTSolver(settings(method))
    fast.setup(windows[0])
    names = ("A", "B", "c", "Q", "q", "R", "r", "x_lb", "x_ub", "w_lb", "w_ub", "C", "d_lb", "d_ub")
    for p in windows:
        fast.update_stages(**{k: getattr(p, k) for k in names})
        res = fast.solve_fast()
        sol = solve(p, "kkt-riccati", settings(method))
        x, w = p.split(sol.x)
        assert res.status is SolveStatus.SOLVED
        assert rel_x(res.x, x) <= 1e-8 and rel_x(res.w, w) <= 1e-8
        g = p.row_groups
        y = sol.y
        for mine, rows in ((res.lam, "dynamics"), (res.y_x, "x"), (res.y_w, "w"), (res.y_d, "C")):
            assert rel_x(mine, y[g[rows]]) <= 1e-6
        # solve() after update_stages gives the updated window's full solution
        full = fast.solve()
        assert rel_x(full.x, sol.x) <= 1e-8
        assert full.problem.n == p.n and np.array_equal(full.problem.x_ub, p.x_ub)


@pytest.mark.parametrize("method", METHODS)
def test_setup_after_update_stages_solves_the_new_window(method: str) -> None:
    """``setup`` of a solver whose buffers were updated stage-wise takes the window it is
    given (not the buffers read back)."""
    windows = sequence(np.random.default_rng(8), 5, 3)
    s = RiccatiKKTSolver(settings(method))
    s.setup(windows[0])
    s.update_stages(q=windows[1].q, c=windows[1].c)
    s.solve_fast()
    s.setup(windows[2])
    res = s.solve_fast()
    x, _ = windows[2].split(solve(windows[2], "clarabel", TIGHT).x)
    assert res.status is SolveStatus.SOLVED and rel_x(res.x, x) <= 1e-6


def test_fast_path_initial_guess_and_active_set() -> None:
    p = window(np.random.default_rng(6), 5)
    s = RiccatiKKTSolver(settings("active-set"))
    s.setup(p)
    first = s.solve_fast()
    again = s.solve_fast(active=s.active_set)
    assert again.iterations == 1  # the optimal working set is confirmed in one pass
    np.testing.assert_allclose(again.x, first.x, atol=1e-12)
    ipm = RiccatiKKTSolver(TIGHT)
    ipm.setup(p)
    cold = ipm.solve_fast()
    guess = ipm.solve_fast(x0=cold.x, w0=cold.w, lam0=cold.lam)
    assert rel_x(guess.x, cold.x) <= 1e-8


@pytest.mark.parametrize("stage", [0, 3, 6])
def test_bound_row_columns_equal_full_riccati_solves(stage: int) -> None:
    """A held row's column ``c_j = -M F_j'`` (backward pass from the row's stage only)
    equals the full Riccati solve with the row as the linear term, for x, w and C rows."""
    from solvers.kkt import _riccati_kernels as K

    N, nx, nw = 6, 4, 4
    p = window(np.random.default_rng(11), N)
    s = RiccatiKKTSolver()
    s.setup(p)
    v = s._v
    v["Wx"][:] = 0.0
    v["Ww"][:] = 0.0
    args = ("A", "B", "Q", "R", "C", "Wx", "Ww", "Pm", "Kg", "Lww", "L0", "F", "Gm", "H")
    assert K.riccati_factor(*(v[a] for a in args), *s._dims)
    kinds = [(K.ROW_X, 2), (K.ROW_C, 0)] + ([(K.ROW_W, 1)] if stage < N else [])
    for kind, i in kinds:
        g = np.zeros((N + 1, nx))
        h = np.zeros((N, nw))
        if kind == K.ROW_X:
            g[stage, i] = 1.0
        elif kind == K.ROW_W:
            h[stage, i] = 1.0
        else:
            g[stage] = p.C[stage, i]
        dx, dw, dl = np.zeros((N + 1, nx)), np.zeros((N, nw)), np.zeros((N, nx))
        K.riccati_solve(
            v["A"], v["B"], v["Pm"], v["Kg"], v["Lww"], v["L0"], g, h, np.zeros((N, nx)),
            np.zeros((N + 1, nx)), np.zeros((N, nw)), dx, dw, dl, np.zeros(nx), np.zeros(nw), N, nx, nw,
        )  # fmt: skip
        cx, cw, cl = np.full((2, N + 1, nx), np.nan), np.full((2, N, nw), np.nan), np.full((2, N, nx), np.nan)
        pv, kff = np.full((N + 1, nx), np.nan), np.full((N, nw), np.nan)
        K._riccati_column(
            v["A"], v["B"], v["C"], v["Pm"], v["Kg"], v["Lww"], v["L0"], kind, stage, i,
            pv, kff, np.zeros(nx), np.zeros(nw), cx, cw, cl, 1, *s._dims,
        )  # fmt: skip
        scale = 1.0 + np.max(np.abs(dx))
        assert np.max(np.abs(cx[1] - dx)) <= 1e-12 * scale
        assert np.max(np.abs(cw[1] - dw)) <= 1e-12 * scale
        assert np.max(np.abs(cl[1] - dl)) <= 1e-12 * scale


def test_canonical_update_maps_back_to_stages() -> None:
    rng = np.random.default_rng(8)
    p = window(rng, 4)
    s = make_solver("kkt-riccati", TIGHT)
    s.setup(p)
    qp = p.canonical
    q2 = qp.q + rng.standard_normal(qp.n)
    s.update(q=q2)
    sol = s.solve()
    fresh = solve(QP(P=qp.P, q=q2, A=qp.A, l=qp.l, u=qp.u), "kkt", TIGHT)
    assert rel_x(sol.x, fresh.x) <= 1e-7
    assert isinstance(sol.problem, StagedQP)


def test_active_set_falls_back_to_the_interior_point() -> None:
    """With room for one held row the active-set method gives up; the answer is the IPM's."""
    p = window(np.random.default_rng(9), 6)
    ref = solve(p, "clarabel", TIGHT)
    sol = solve(
        p,
        "kkt-riccati",
        SolverSettings(eps_abs=1e-10, eps_rel=1e-10, options={"method": "active-set", "max_active": 1}),
    )
    assert sol.status is SolveStatus.SOLVED
    assert rel_x(sol.x, ref.x) <= 1e-7


def test_iterations_do_not_grow_with_N() -> None:
    """O(N) structure: the work per iteration is one O(N) recursion, and the iteration count
    of the interior point stays flat in N (compared here, not times)."""
    its = {
        N: np.median(
            [solve(window(np.random.default_rng(s), N), "kkt-riccati", TIGHT).iterations for s in range(4)]
        )
        for N in (2, 40)
    }
    assert its[40] <= 2 * its[2] + 4


def test_riccati_recursion_is_stage_local() -> None:
    """The backward recursion makes ``P_k, K_k`` depend on stages ``k..N`` only: changing
    stage 0's data changes ``K_0`` and leaves every later ``P_k, K_k`` bit for bit."""
    from solvers.kkt import _riccati_kernels as K

    p = window(np.random.default_rng(10), 6, bounds=False)
    s = RiccatiKKTSolver()
    s.setup(p)
    v = s._v
    args = ("A", "B", "Q", "R", "C", "Wx", "Ww", "Pm", "Kg", "Lww", "L0", "F", "Gm", "H")
    v["Wx"][:] = 0.0
    v["Ww"][:] = 0.0
    assert K.riccati_factor(*(v[a] for a in args), *s._dims)
    P_before, K_before = v["Pm"].copy(), v["Kg"].copy()
    v["A"][0] += 0.1
    v["Q"][0] += np.eye(4)
    assert K.riccati_factor(*(v[a] for a in args), *s._dims)
    np.testing.assert_array_equal(v["Pm"][1:], P_before[1:])
    np.testing.assert_array_equal(v["Kg"][1:], K_before[1:])
    assert not np.array_equal(v["Kg"][0], K_before[0])


@pytest.mark.parametrize("warm", [False, True])
def test_interior_point_at_eps_1e8_is_within_1e6_of_the_exact_point(warm: bool) -> None:
    """Bounded windows (bounds active): the interior point's answer at eps 1e-8, cold or
    warm started along a sequence, is within 1e-6 (relative, in x and w) of the exact KKT
    point, the active-set method's answer, which the dense ``kkt`` at 1e-12 confirms (to 1e-7)."""
    windows = sequence(np.random.default_rng(8), 5, 6)
    ipm = RiccatiKKTSolver(SolverSettings(eps_abs=1e-8, eps_rel=1e-8, warm_start=warm))
    exact = RiccatiKKTSolver(settings("active-set"))
    ipm.setup(windows[0])
    exact.setup(windows[0])
    held = 0
    for p in windows:
        ipm.update_problem(p)
        exact.update_problem(p)
        res, ref = ipm.solve_fast(), exact.solve_fast()
        assert res.status is SolveStatus.SOLVED and ref.status is SolveStatus.SOLVED
        dense = solve(p, "kkt", SolverSettings(eps_abs=1e-12, eps_rel=1e-12))
        x_d, w_d = p.split(dense.x)
        z_ref = np.concatenate([ref.x.ravel(), ref.w.ravel()])
        assert rel_x(np.concatenate([x_d.ravel(), w_d.ravel()]), z_ref) <= 1e-7
        assert rel_x(np.concatenate([res.x.ravel(), res.w.ravel()]), z_ref) <= 1e-6
        held += int(np.count_nonzero(exact.active_set))
    assert held > 0


def test_interior_point_multipliers_and_active_set_from_slacks() -> None:
    """The bound multipliers of an interior-point answer are ``z_upper - z_lower`` and its
    active set holds the rows whose multiplier exceeds the slack: equal to the active-set
    method's at a nondegenerate optimum."""
    p = window(np.random.default_rng(9), 6)
    ipm = RiccatiKKTSolver(TIGHT)
    ipm.setup(p)
    res = ipm.solve_fast()
    exact = RiccatiKKTSolver(settings("active-set"))
    exact.setup(p)
    ref = exact.solve_fast()
    np.testing.assert_array_equal(ipm.active_set, exact.active_set)
    for mine, theirs in ((res.y_x, ref.y_x), (res.y_w, ref.y_w), (res.y_d, ref.y_d)):
        assert rel_x(mine, theirs) <= 1e-6

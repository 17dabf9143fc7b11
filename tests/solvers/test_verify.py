"""The layer's answer check (solvers.verify) and the base class's status rules."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest
import scipy.sparse as sp

from solvers import QP, BaseSolver, RawResult, SolverSettings, SolveStatus, StagedQP, make_solver, verify
from solvers.solution import StatusClass

SETTINGS = SolverSettings(eps_abs=1e-8, eps_rel=1e-8)


def _random_qp(rng: np.random.Generator, n: int = 12, m: int = 20) -> QP:
    M = rng.standard_normal((n, n))
    A = sp.random(m, n, density=0.3, random_state=rng) + sp.eye(m, n)
    l = rng.uniform(-2, -0.5, m)
    u = rng.uniform(0.5, 2, m)
    l[::5] = -np.inf
    u[1::7] = np.inf
    u[3] = l[3] = 0.3  # an equality
    return QP(P=M @ M.T, q=rng.standard_normal(n), A=A, l=l, u=u)


def _numpy_measures(qp: QP, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The measures of the module docstring, written with dense numpy."""
    P, A = qp.P_dense, qp.A_dense
    Ax, Px, ATy = A @ x, P @ x, A.T @ y
    l, u = qp.l, qp.u
    r_p = max(
        float(np.max(np.maximum(l - Ax, 0), initial=0)), float(np.max(np.maximum(Ax - u, 0), initial=0))
    )
    bounds = np.concatenate([np.abs(l[np.isfinite(l)]), np.abs(u[np.isfinite(u)])])
    s_p = max(float(np.max(np.abs(Ax), initial=0)), float(np.max(bounds, initial=0)))
    wrong = max(float(np.max(y[~np.isfinite(u)], initial=0)), float(np.max(-y[~np.isfinite(l)], initial=0)))
    r_d = max(float(np.max(np.abs(Px + qp.q + ATy))), wrong)
    s_d = max(float(np.max(np.abs(Px))), float(np.max(np.abs(qp.q))), float(np.max(np.abs(ATy))))
    yp, ym = np.maximum(y, 0), np.maximum(-y, 0)
    fu, fl = np.isfinite(u), np.isfinite(l)
    gap = float(
        np.sum(yp[fu] * np.maximum(u[fu] - Ax[fu], 0)) + np.sum(ym[fl] * np.maximum(Ax[fl] - l[fl], 0))
    )
    s_f = max(abs(float(x @ Px)), abs(float(qp.q @ x)), 1.0)
    return np.array([r_p, s_p, r_d, s_d, gap, s_f, float(np.sum(np.abs(y)))])


@pytest.mark.parametrize("seed", range(4))
def test_measures_match_dense_formulas(seed: int) -> None:
    rng = np.random.default_rng(seed)
    qp = _random_qp(rng)
    x = rng.standard_normal(qp.n)
    y = rng.standard_normal(qp.m)
    _, out = verify.measures(qp, x, y, SETTINGS)
    np.testing.assert_allclose(out, _numpy_measures(qp, x, y), rtol=1e-12, atol=1e-12)


def test_int64_indices_give_the_same_measures() -> None:
    rng = np.random.default_rng(7)
    qp = _random_qp(rng)
    big = QP(P=qp.P, q=qp.q, A=qp.A, l=qp.l, u=qp.u)
    for mat in (big.P, big.A):
        mat.indices = mat.indices.astype(np.int64)
        mat.indptr = mat.indptr.astype(np.int64)
    x, y = rng.standard_normal(qp.n), rng.standard_normal(qp.m)
    np.testing.assert_array_equal(
        verify.measures(qp, x, y, SETTINGS)[1], verify.measures(big, x, y, SETTINGS)[1]
    )


def _exact(qp: QP) -> tuple[np.ndarray, np.ndarray]:
    solver = make_solver("kkt", SolverSettings(eps_abs=1e-12, eps_rel=1e-12))
    solver.setup(qp)
    res = solver.solve()
    assert res.status.ok
    return res.x, res.y


def test_downgrades_by_distance_from_the_optimum() -> None:
    """Exact point: kept; a 1e-6 perturbation of x: inaccurate; 1e-2: CHECK_FAILED."""
    qp = _random_qp(np.random.default_rng(3))
    x, y = _exact(qp)
    solved = SolveStatus.SOLVED
    assert verify.checked_status(qp, x, y, solved, SETTINGS) is solved
    e = np.zeros(qp.n)
    e[0] = 1.0
    scale = 1.0 + float(np.max(np.abs(x)))
    assert (
        verify.checked_status(qp, x + 1e-6 * scale * e, y, solved, SETTINGS) is SolveStatus.SOLVED_INACCURATE
    )
    assert verify.checked_status(qp, x + 1e-2 * scale * e, y, solved, SETTINGS) is SolveStatus.CHECK_FAILED
    # a multiplier on a row whose side is infinite is a wrong sign, whatever the rest
    y_bad = y.copy()
    row = int(np.flatnonzero(~np.isfinite(qp.u))[0])
    y_bad[row] = 1.0
    assert verify.checked_status(qp, x, y_bad, solved, SETTINGS) is SolveStatus.CHECK_FAILED
    # statuses that are not ok pass unchanged
    assert verify.checked_status(qp, x, y, SolveStatus.MAX_ITER, SETTINGS) is SolveStatus.MAX_ITER


def test_complementarity_catches_a_stationary_lie() -> None:
    """x = 0 with y = -q on the box [-1, 1] is stationary and feasible but not optimal."""
    qp = QP(P=[[1.0]], q=[3.0], A=[[1.0]], l=[-1.0], u=[1.0])
    status = verify.checked_status(qp, np.array([0.0]), np.array([-3.0]), SolveStatus.SOLVED, SETTINGS)
    assert status is SolveStatus.CHECK_FAILED
    x, y = np.array([-1.0]), np.array([-2.0])  # the optimum: P x + q + y = 0, lower bound held
    assert verify.checked_status(qp, x, y, SolveStatus.SOLVED, SETTINGS) is SolveStatus.SOLVED


def test_staged_measures_equal_canonical_ones() -> None:
    """The stage-wise kernel measures the same as the canonical one at any point."""
    rng = np.random.default_rng(11)
    N, nx, nw, nc = 3, 2, 2, 1
    staged = StagedQP(
        A=rng.standard_normal((N, nx, nx)), B=rng.standard_normal((N, nx, nw)),
        c=rng.standard_normal((N, nx)),
        Q=np.broadcast_to(np.eye(nx), (N + 1, nx, nx)), q=rng.standard_normal((N + 1, nx)),
        R=np.broadcast_to(np.eye(nw), (N, nw, nw)), r=rng.standard_normal((N, nw)),
        x_lb=-1.0, x_ub=np.where(rng.random((N + 1, nx)) < 0.3, np.inf, 1.0), w_lb=-0.5, w_ub=0.5,
        C=rng.standard_normal((N + 1, nc, nx)), d_lb=-np.inf, d_ub=2.0,
    )  # fmt: skip
    solver = make_solver("kkt-riccati", SETTINGS)
    solver.setup(staged)
    v = solver._v  # the arrays the fast path checks
    x, w = rng.standard_normal((N + 1, nx)), rng.standard_normal((N, nw))
    lam = rng.standard_normal((N, nx))
    y_b = rng.standard_normal(solver._y.size)
    v["x"][:], v["w"][:], v["lam"][:] = x, w, lam
    out = np.empty(verify.N_MEASURES)
    fields = [v[k] for k in verify._STAGED_FIELDS]
    verify.measure_staged(*fields, y_b, 1e-8, 1e-8, out)
    args, fn = verify._staged_args(v, y_b, SETTINGS)
    assert len(args) == 7  # the one-buffer form of the call
    args[-1][:] = np.nan
    assert fn(*args) == verify.measure_staged(*fields, y_b, 1e-8, 1e-8, out)
    np.testing.assert_array_equal(args[-1], out)
    qp = staged.canonical
    _, ref = verify.measures(qp, staged.join(x, w), np.concatenate([lam.reshape(-1), y_b]), SETTINGS)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)


def test_convexity_check() -> None:
    rng = np.random.default_rng(5)
    V = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    psd = V @ np.diag([0, 0, 1, 2, 3, 4.0]) @ V.T
    psd = 0.5 * (psd + psd.T)
    assert verify.convex(QP(P=psd, q=np.zeros(6)))
    bad = V @ np.diag([-1e-6, 0, 1, 2, 3, 4.0]) @ V.T
    assert not verify.convex(QP(P=0.5 * (bad + bad.T), q=np.zeros(6)))
    assert verify.convex(QP(P=np.diag([0.0, 2.0]), q=np.zeros(2)))
    assert not verify.convex(QP(P=np.diag([-1.0, 2.0]), q=np.zeros(2)))
    assert verify.convex(QP(P=np.zeros((3, 3)), q=np.zeros(3)))


@pytest.mark.parametrize("negative", [False, True])
def test_sparse_convexity_agrees_with_eigenvalues(negative: bool) -> None:
    """Above DENSE_LIMIT the sparse LU decides; the smallest eigenvalue says the truth."""
    rng = np.random.default_rng(9)
    n = verify.DENSE_LIMIT + 100
    blocks = []
    for k in range(n // 3):
        M = rng.standard_normal((3, 3))
        B = M @ M.T
        if negative and k == 57:
            B -= (np.linalg.eigvalsh(B)[0] + 0.01) * np.eye(3)  # smallest eigenvalue -0.01
        blocks.append(B)
    P = sp.block_diag(blocks, format="csc")
    lam_min = min(float(np.linalg.eigvalsh(b)[0]) for b in blocks)
    assert (lam_min < 0) == negative
    assert verify.convex(QP(P=P, q=np.zeros(P.shape[0]))) == (not negative)


class _Fake(BaseSolver):
    """A backend whose _solve does what the test says."""

    name: ClassVar[str] = "fake"
    action: ClassVar[object] = None

    def __init__(self) -> None:
        super().__init__(SETTINGS)
        self.calls = 0

    def _setup(self, qp: QP) -> None:
        pass

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        pass

    def _solve(self) -> RawResult:
        self.calls += 1
        act = type(self).action
        if isinstance(act, BaseException):
            raise act
        assert isinstance(act, RawResult)
        return act


BOX = QP(P=[[1.0]], q=[3.0], A=[[1.0]], l=[-1.0], u=[1.0])


@pytest.mark.parametrize(
    ("action", "status"),
    [
        (ZeroDivisionError("x"), SolveStatus.NUMERICAL_ERROR),
        (np.linalg.LinAlgError("singular"), SolveStatus.NUMERICAL_ERROR),
        (ValueError("inner solver refused"), SolveStatus.ERROR),
        (IndexError("out of bounds"), SolveStatus.ERROR),
        (RawResult(np.array([0.0]), np.array([-3.0]), SolveStatus.SOLVED), SolveStatus.CHECK_FAILED),
        (RawResult(np.array([-1.0]), np.array([-2.0]), SolveStatus.SOLVED), SolveStatus.SOLVED),
        (RawResult(np.array([np.nan]), np.array([0.0]), SolveStatus.SOLVED), SolveStatus.NUMERICAL_ERROR),
    ],
)
def test_base_class_maps_failures(
    action: object, status: SolveStatus, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_Fake, "action", action)
    solver = _Fake()
    solver.setup(BOX)
    sol = solver.solve()
    assert sol.status is status
    assert (solver.last_error is action) == isinstance(action, BaseException)
    assert sol.status.ok == (status is SolveStatus.SOLVED)


def test_non_convex_and_empty_never_reach_the_backend(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_Fake, "action", AssertionError("the backend was called"))
    solver = _Fake()
    solver.setup(QP(P=[[-1.0]], q=[0.0], A=[[1.0]], l=[-1.0], u=[1.0]))
    assert solver.solve().status is SolveStatus.NON_CONVEX
    solver.update(P=[[2.0]])  # a new P is checked again
    monkeypatch.setattr(_Fake, "action", RawResult(np.array([0.0]), np.array([0.0]), SolveStatus.SOLVED))
    assert solver.solve().status is SolveStatus.SOLVED
    assert solver.calls == 1
    empty = _Fake()
    empty.setup(QP(P=np.zeros((0, 0)), q=np.zeros(0), A=np.zeros((1, 0)), l=[0.5], u=[1.0]))
    assert empty.solve().status is SolveStatus.PRIMAL_INFEASIBLE and empty.calls == 0


def test_status_classes() -> None:
    assert {s.kind for s in SolveStatus} == set(StatusClass)
    assert [s for s in SolveStatus if s.ok] == [SolveStatus.SOLVED, SolveStatus.SOLVED_INACCURATE]
    assert all(s.kind is StatusClass.OPTIMAL for s in SolveStatus if s.ok)


def test_blocks_convex_equals_the_whole_matrix_check() -> None:
    """The block-by-block Cholesky gives the verdict of verify.convex on the block-diagonal P."""
    import scipy.sparse as sp

    from solvers import QP
    from solvers.verify import blocks_convex, convex

    rng = np.random.default_rng(7)
    for trial in range(200):
        K, n = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        M = rng.normal(size=(K, n, n))
        blocks = np.einsum("kij,klj->kil", M, M)  # PSD
        if trial % 2:
            k, i = int(rng.integers(K)), int(rng.integers(n))
            blocks[k, i, i] -= float(rng.uniform(0.0, 2.0)) * (1.0 + blocks[k, i, i])
            blocks[k] = 0.5 * (blocks[k] + blocks[k].T)
        P = sp.block_diag(list(blocks), format="csc")
        qp = QP(P=P, q=np.zeros(K * n))
        assert blocks_convex(blocks, float(np.max(np.abs(blocks)))) == convex(qp), trial

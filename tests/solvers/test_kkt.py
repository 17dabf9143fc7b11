"""The interior-point solver ``kkt`` (dense and sparse factorization) against Clarabel,
closed forms, one KKT solve and each other.

The Maros-Meszaros check reads the problem folder from ``MAROS_MESZAROS_DIR`` (skipped
without it): three small problems in the default run, all of them under ``-m slow``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp

from solvers import QP, InvalidSettingsError, SolverSettings, SolveStatus, make_solver, solve
from tests.solvers.conftest import kkt_residuals
from tests.solvers.problems import (
    random_degenerate,
    random_dual_infeasible,
    random_feasible,
    random_primal_infeasible,
    random_semidefinite,
)

TIGHT = SolverSettings(eps_abs=1e-10, eps_rel=1e-10)


def rel_x(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref)) / (1.0 + np.max(np.abs(ref))))


def rel_f(f: float, ref: float) -> float:
    return abs(f - ref) / (1.0 + abs(ref))


def random_mixed(rng: np.random.Generator, n: int, m: int) -> QP:
    """P positive definite; rows of every kind (equality, two-sided, one-sided, free) around
    a feasible point, so that some inequalities are active at the optimum."""
    M = rng.standard_normal((n, n))
    P = M @ M.T + 0.1 * np.eye(n)
    q = 3.0 * rng.standard_normal(n)
    A = rng.standard_normal((m, n))
    Ax = A @ rng.standard_normal(n)
    kind = rng.integers(0, 5, m)
    l = np.where(kind == 0, Ax, np.where((kind == 1) | (kind == 3), Ax - rng.random(m), -np.inf))
    u = np.where(kind == 0, Ax, np.where((kind == 1) | (kind == 2), Ax + rng.random(m), np.inf))
    return QP(P=P, q=q, A=A, l=l, u=u)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("size", [(5, 8), (20, 30)])
def test_agrees_with_clarabel(seed: int, size: tuple[int, int]) -> None:
    qp = random_mixed(np.random.default_rng(seed), *size)
    ref = solve(qp, "clarabel", TIGHT)
    sol = solve(qp, "kkt", TIGHT)
    assert sol.status is SolveStatus.SOLVED
    assert rel_x(sol.x, ref.x) <= 1e-7
    assert rel_f(sol.objective, ref.objective) <= 1e-7
    assert rel_x(sol.y, ref.y) <= 1e-6
    assert sol.dual_residual <= 1e-8 * (1 + np.abs(qp.q).max())
    assert sol.primal_residual <= 1e-8


@pytest.mark.parametrize("make", [random_semidefinite, random_degenerate])
@pytest.mark.parametrize("seed", range(3))
def test_semidefinite_and_degenerate(make, seed: int) -> None:
    qp = make(np.random.default_rng(seed))
    ref = solve(qp, "clarabel", TIGHT)
    sol = solve(qp, "kkt", TIGHT)
    assert sol.status.ok
    assert rel_f(sol.objective, ref.objective) <= 1e-7


def test_redundant_equalities_and_singular_P() -> None:
    """Duplicated equality rows and a zero block of P: regularization plus refinement."""
    rng = np.random.default_rng(7)
    n = 6
    E = rng.standard_normal((2, n))
    E = np.vstack([E, E[0], 2.0 * E[1]])
    b = E @ rng.standard_normal(n)
    P = np.zeros((n, n))
    P[:3, :3] = np.eye(3)
    A = np.vstack([E, np.eye(n)])
    qp = QP(
        P=P,
        q=rng.standard_normal(n),
        A=A,
        l=np.concatenate([b, -np.ones(n)]),
        u=np.concatenate([b, np.ones(n)]),
    )
    ref = solve(qp, "clarabel", TIGHT)
    sol = solve(qp, "kkt", TIGHT)
    assert sol.status is SolveStatus.SOLVED
    assert rel_f(sol.objective, ref.objective) <= 1e-8
    assert rel_x(sol.x, ref.x) <= 1e-6


def test_closed_form_and_dual_sign() -> None:
    """min (x - 2)^2 s.t. x <= 1: x = 1, and P x + q + y = 0 gives y = 2 >= 0 at the upper bound;
    the same bound as a lower one on -x gives y = -2."""
    up = solve(QP(P=[[2.0]], q=[-4.0], A=[[1.0]], l=[-np.inf], u=[1.0]), "kkt", TIGHT)
    assert up.x[0] == pytest.approx(1.0, abs=1e-9)
    assert up.y[0] == pytest.approx(2.0, abs=1e-8)
    lo = solve(QP(P=[[2.0]], q=[-4.0], A=[[-1.0]], l=[-1.0], u=[np.inf]), "kkt", TIGHT)
    assert lo.x[0] == pytest.approx(1.0, abs=1e-9)
    assert lo.y[0] == pytest.approx(-2.0, abs=1e-8)
    assert lo.active_lower[0] and not lo.active_upper[0]


def test_equality_only_is_one_kkt_solve() -> None:
    """An equality-only QP takes one solve equal to numpy's solve of the KKT system (001 eq. 23)."""
    rng = np.random.default_rng(3)
    n, m = 7, 3
    M = rng.standard_normal((n, n))
    P = M @ M.T + np.eye(n)
    q = rng.standard_normal(n)
    A = rng.standard_normal((m, n))
    b = rng.standard_normal(m)
    sol = solve(QP(P=P, q=q, A=A, l=b, u=b), "kkt", TIGHT)
    kkt = np.block([[P, A.T], [A, np.zeros((m, m))]])
    xy = np.linalg.solve(kkt, np.concatenate([-q, b]))
    assert sol.status is SolveStatus.SOLVED
    assert sol.iterations == 1
    np.testing.assert_allclose(sol.x, xy[:n], rtol=0, atol=1e-10 * (1 + np.abs(xy).max()))
    np.testing.assert_allclose(sol.y, xy[n:], rtol=0, atol=1e-9 * (1 + np.abs(xy).max()))


def test_free_rows_are_ignored() -> None:
    rng = np.random.default_rng(11)
    qp = random_mixed(rng, 6, 5)
    A = np.vstack([qp.A_dense, rng.standard_normal((2, 6))])
    with_free = QP(
        P=qp.P, q=qp.q, A=A, l=np.concatenate([qp.l, [-np.inf] * 2]), u=np.concatenate([qp.u, [np.inf] * 2])
    )
    a, b = solve(qp, "kkt", TIGHT), solve(with_free, "kkt", TIGHT)
    np.testing.assert_allclose(b.x, a.x, atol=1e-9)
    assert np.all(b.y[-2:] == 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_infeasibility(seed: int) -> None:
    assert (
        solve(random_primal_infeasible(np.random.default_rng(seed)), "kkt").status
        is SolveStatus.PRIMAL_INFEASIBLE
    )
    assert (
        solve(random_dual_infeasible(np.random.default_rng(seed)), "kkt").status
        is SolveStatus.DUAL_INFEASIBLE
    )


def test_equality_only_infeasibility() -> None:
    inconsistent = QP(P=np.eye(2), q=[0.0, 0.0], A=[[1.0, 1.0], [1.0, 1.0]], l=[1.0, 2.0], u=[1.0, 2.0])
    assert solve(inconsistent, "kkt").status is SolveStatus.PRIMAL_INFEASIBLE
    unbounded = QP(P=np.diag([1.0, 0.0]), q=[0.0, 1.0], A=[[1.0, 0.0]], l=[1.0], u=[1.0])
    assert solve(unbounded, "kkt").status is SolveStatus.DUAL_INFEASIBLE


def test_max_iter_is_a_status() -> None:
    qp = random_mixed(np.random.default_rng(2), 20, 30)
    sol = solve(qp, "kkt", SolverSettings(max_iter=2))
    assert sol.status is SolveStatus.MAX_ITER
    assert np.isnan(sol.x).all()


def test_updated_equals_fresh() -> None:
    rng = np.random.default_rng(5)
    qp = random_feasible(rng)
    s = make_solver("kkt", TIGHT)
    s.setup(qp)
    s.solve()
    q2 = qp.q + rng.standard_normal(qp.n)
    u2 = qp.u + 0.1
    s.update(q=q2, u=u2)
    updated = s.solve()
    fresh = solve(QP(P=qp.P, q=q2, A=qp.A, l=qp.l, u=u2), "kkt", TIGHT)
    np.testing.assert_allclose(updated.x, fresh.x, atol=1e-12)


@pytest.mark.parametrize(
    "options",
    [{"regularization": -1.0}, {"scaling_iterations": 1.5}, {"unknown": 1}, {"factorization": "lu"}],
)
def test_bad_options(options: dict) -> None:
    with pytest.raises(InvalidSettingsError):
        make_solver("kkt", SolverSettings(options=options))


def test_without_scaling_same_answer() -> None:
    qp = random_mixed(np.random.default_rng(9), 10, 12)
    a = solve(qp, "kkt", TIGHT)
    b = solve(qp, "kkt", SolverSettings(eps_abs=1e-10, eps_rel=1e-10, options={"scaling_iterations": 0}))
    assert rel_x(a.x, b.x) <= 1e-8


# -- the sparse factorization ---------------------------------------------------------------

SPARSE = {"factorization": "sparse"}
DENSE = {"factorization": "dense"}


def random_sparse(rng: np.random.Generator, n: int, m: int) -> QP:
    """A sparse ``feasible``-family QP: ``P = M'M / 2 + 0.1 I`` (``M`` about 2 nonzeros a
    row), ``A`` about 3 nonzeros a row, rows of every kind (10 % equalities) around a
    feasible point."""
    M = sp.random(n, n, density=2.0 / n, random_state=rng, data_rvs=rng.standard_normal)
    P = (M.T @ M / 2.0 + 0.1 * sp.eye(n)).tocsc()
    A = sp.random(m, n, density=3.0 / n, random_state=rng, data_rvs=rng.standard_normal).tocsc()
    Ax = A @ rng.standard_normal(n)
    kind = rng.choice(5, size=m, p=[0.1, 0.4, 0.2, 0.2, 0.1])
    lo, hi = Ax - rng.uniform(0.1, 1.0, m), Ax + rng.uniform(0.1, 1.0, m)
    l = np.where(kind == 0, Ax, np.where((kind == 2) | (kind == 4), -np.inf, lo))
    u = np.where(kind == 0, Ax, np.where((kind == 3) | (kind == 4), np.inf, hi))
    return QP(P=P, q=2.0 * rng.standard_normal(n), A=A, l=l, u=u)


def with_options(eps: float, options: dict) -> SolverSettings:
    return SolverSettings(eps_abs=eps, eps_rel=eps, max_iter=200, options=options)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("size", [(30, 30), (120, 90)])
def test_sparse_equals_dense(seed: int, size: tuple[int, int]) -> None:
    """The same iterations on the same data: the sparse path's answer is the dense path's."""
    qp = random_sparse(np.random.default_rng(seed), *size)
    assert np.any(qp.l == qp.u)
    a = solve(qp, "kkt", with_options(1e-10, DENSE))
    b = solve(qp, "kkt", with_options(1e-10, SPARSE))
    assert a.status is SolveStatus.SOLVED and b.status is SolveStatus.SOLVED
    assert rel_x(b.x, a.x) <= 1e-9
    assert rel_x(b.y, a.y) <= 1e-8
    ref = solve(qp, "clarabel", TIGHT)
    assert rel_f(b.objective, ref.objective) <= 1e-8


def test_sparse_equals_dense_redundant_equalities() -> None:
    """Duplicated equality rows and a singular P on the sparse path."""
    rng = np.random.default_rng(7)
    n = 6
    E = rng.standard_normal((2, n))
    E = np.vstack([E, E[0], 2.0 * E[1]])
    P = np.zeros((n, n))
    P[:3, :3] = np.eye(3)
    b = E @ rng.standard_normal(n)
    qp = QP(P=P, q=rng.standard_normal(n), A=np.vstack([E, np.eye(n)]),
            l=np.concatenate([b, -np.ones(n)]), u=np.concatenate([b, np.ones(n)]))  # fmt: skip
    a = solve(qp, "kkt", with_options(1e-10, DENSE))
    s = solve(qp, "kkt", with_options(1e-10, SPARSE))
    assert s.status is SolveStatus.SOLVED
    assert rel_f(s.objective, a.objective) <= 1e-9
    assert rel_x(s.x, a.x) <= 1e-6


def test_sparse_equality_only_is_one_solve() -> None:
    rng = np.random.default_rng(3)
    n, m = 7, 3
    M = rng.standard_normal((n, n))
    P = M @ M.T + np.eye(n)
    q, A, b = rng.standard_normal(n), rng.standard_normal((m, n)), rng.standard_normal(m)
    sol = solve(QP(P=P, q=q, A=A, l=b, u=b), "kkt", with_options(1e-10, SPARSE))
    xy = np.linalg.solve(np.block([[P, A.T], [A, np.zeros((m, m))]]), np.concatenate([-q, b]))
    assert sol.status is SolveStatus.SOLVED and sol.iterations == 1
    np.testing.assert_allclose(sol.x, xy[:n], rtol=0, atol=1e-10 * (1 + np.abs(xy).max()))


@pytest.mark.parametrize("seed", range(3))
def test_sparse_infeasibility(seed: int) -> None:
    st = with_options(1e-8, SPARSE)
    assert (
        solve(random_primal_infeasible(np.random.default_rng(seed)), "kkt", st).status
        is SolveStatus.PRIMAL_INFEASIBLE
    )
    assert (
        solve(random_dual_infeasible(np.random.default_rng(seed)), "kkt", st).status
        is SolveStatus.DUAL_INFEASIBLE
    )
    inconsistent = QP(P=np.eye(2), q=[0.0, 0.0], A=[[1.0, 1.0], [1.0, 1.0]], l=[1.0, 2.0], u=[1.0, 2.0])
    assert solve(inconsistent, "kkt", st).status is SolveStatus.PRIMAL_INFEASIBLE
    unbounded = QP(P=np.diag([1.0, 0.0]), q=[0.0, 1.0], A=[[1.0, 0.0]], l=[1.0], u=[1.0])
    assert solve(unbounded, "kkt", st).status is SolveStatus.DUAL_INFEASIBLE


def test_sparse_updated_equals_fresh() -> None:
    rng = np.random.default_rng(5)
    qp = random_sparse(rng, 40, 30)
    s = make_solver("kkt", with_options(1e-10, SPARSE))
    s.setup(qp)
    s.solve()
    q2 = qp.q + rng.standard_normal(qp.n)
    s.update(q=q2)
    fresh = solve(QP(P=qp.P, q=q2, A=qp.A, l=qp.l, u=qp.u), "kkt", with_options(1e-10, SPARSE))
    np.testing.assert_allclose(s.solve().x, fresh.x, atol=1e-12)


def test_auto_factorization_by_size() -> None:
    """``auto`` takes the dense path below ``SPARSE_FROM`` and the sparse one from it on
    (the same answer either way)."""
    from solvers.kkt.dense import SPARSE_FROM

    small = random_sparse(np.random.default_rng(1), 20, 20)
    large = random_sparse(np.random.default_rng(1), SPARSE_FROM, 20)
    for qp, sparse in ((small, False), (large, True)):
        s = make_solver("kkt", TIGHT)
        s.setup(qp)
        assert (s._sparse is not None) is sparse  # type: ignore[attr-defined]
        ref = solve(qp, "kkt", with_options(1e-10, SPARSE if not sparse else DENSE))
        assert rel_x(s.solve().x, ref.x) <= 1e-9


# -- Maros-Meszaros -------------------------------------------------------------------------


def load_maros_meszaros(path: Path) -> QP:
    """A problem of the Maros-Meszaros set (OSQP form; ``|value| >= 1e20`` is infinite)."""
    d = scipy.io.loadmat(str(path))
    l = np.asarray(d["l"], dtype=float).ravel()
    u = np.asarray(d["u"], dtype=float).ravel()
    l[l <= -1e20] = -np.inf
    u[u >= 1e20] = np.inf
    P = sp.csc_matrix(d["P"], dtype=float)
    return QP(P=(P + P.T) / 2, q=np.asarray(d["q"], dtype=float).ravel(), A=sp.csc_matrix(d["A"]), l=l, u=u)


def _mm_dir() -> Path:
    env = os.environ.get("MAROS_MESZAROS_DIR")
    if not env:
        pytest.skip("set MAROS_MESZAROS_DIR to the folder of the Maros-Meszaros .mat files")
    return Path(env)


def _check_mm(path: Path) -> None:
    qp = load_maros_meszaros(path)
    ref = solve(qp, "clarabel", SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500))
    sol = solve(qp, "kkt", SolverSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=300))
    assert sol.status.ok, f"{path.name}: {sol.status}"
    if ref.status.ok:
        assert abs(sol.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective)), path.name
    else:
        # No reference (Clarabel reports PRIMALC2 dual infeasible after one iteration): a point
        # that meets the KKT conditions of a convex QP is its optimum, checked independently.
        assert max(kkt_residuals(sol)) <= 1e-6, (path.name, ref.status, kkt_residuals(sol))


@pytest.mark.parametrize("name", ["HS21", "HS35", "GENHS28"])
def test_maros_meszaros_quick(name: str) -> None:
    _check_mm(_mm_dir() / f"{name}.mat")


@pytest.mark.slow
def test_maros_meszaros_all() -> None:
    files = sorted(_mm_dir().glob("*.mat"))
    assert files
    for f in files:
        _check_mm(f)

"""The per-sample path ``update_stages``: the stage layout and every backend behind it.

The layout's scatter must reproduce ``StagedQP.to_qp`` exactly (the reference is the
independent conversion in ``solvers.problem``); ``update_stages`` on a backend must give the
solution a fresh solver set up on the new window gives (same backend, same settings).
"""

from __future__ import annotations

import numpy as np
import pytest

from solvers import InvalidProblemError, SolverSettings, SolverUsageError, StagedQP, make_solver
from solvers.staged_layout import FIELDS, BufferedStagedQP, StagedLayout
from tests.solvers.conftest import BACKENDS, rel_error, spec
from tests.solvers.problems import staged_bounds, staged_feasible

#: (N, nx, nw, nc): C rows, no C rows, N = 0, nw != nx
DIMS = [(3, 2, 1, 2), (4, 3, 2, 0), (0, 3, 2, 1), (0, 2, 1, 0), (2, 2, 3, 0), (5, 4, 4, 3)]


def random_window(rng: np.random.Generator, N: int, nx: int, nw: int, nc: int) -> StagedQP:
    """Every field random (bounds with some infinite entries), Q_k and R_k symmetric."""

    def sym(k: int, n: int) -> np.ndarray:
        M = rng.standard_normal((k, n, n))
        return M + M.transpose(0, 2, 1)

    def box(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        mid = rng.standard_normal(shape)
        lo, hi = mid - rng.uniform(0.1, 1, shape), mid + rng.uniform(0.1, 1, shape)
        lo[rng.random(shape) < 0.2] = -np.inf
        hi[rng.random(shape) < 0.2] = np.inf
        return lo, hi

    x_lb, x_ub = box((N + 1, nx))
    w_lb, w_ub = box((N, nw))
    d_lb, d_ub = box((N + 1, nc))
    return StagedQP(
        A=rng.standard_normal((N, nx, nx)),
        B=rng.standard_normal((N, nx, nw)),
        c=rng.standard_normal((N, nx)),
        Q=sym(N + 1, nx),
        q=rng.standard_normal((N + 1, nx)),
        R=sym(N, nw),
        r=rng.standard_normal((N, nw)),
        x_lb=x_lb,
        x_ub=x_ub,
        w_lb=w_lb,
        w_ub=w_ub,
        C=rng.standard_normal((N + 1, nc, nx)),
        d_lb=d_lb,
        d_ub=d_ub,
    )


def _fields(s: StagedQP, names: tuple[str, ...] = FIELDS) -> dict[str, np.ndarray]:
    return {name: getattr(s, name) for name in names}


@pytest.mark.parametrize("dims", DIMS)
def test_scatter_equals_to_qp_exactly(dims: tuple[int, int, int, int]) -> None:
    rng = np.random.default_rng(sum(dims))
    first, second = random_window(rng, *dims), random_window(rng, *dims)
    layout = StagedLayout(first)
    buf = layout.buffer.copy()
    changed = layout.scatter(buf, tuple(getattr(second, name) for name in FIELDS))
    assert all(changed.values())
    ref = second.to_qp()
    qp = layout.qp_of(buf)
    for mine, theirs in ((qp.P_upper, ref.P_upper), (qp.P, ref.P), (qp.A, ref.A)):
        assert np.array_equal(mine.indptr, theirs.indptr) and np.array_equal(mine.indices, theirs.indices)
        assert np.array_equal(mine.data, theirs.data)
        assert np.array_equal(mine.toarray(), theirs.toarray())
    for name in ("q", "l", "u"):
        assert np.array_equal(getattr(qp, name), getattr(ref, name))
    staged = layout.staged_of(buf, qp)
    assert isinstance(staged, BufferedStagedQP) and staged.canonical is qp
    assert (staged.N, staged.nx, staged.nw, staged.nc, staged.n, staged.m) == (*dims, second.n, second.m)
    for name in FIELDS:
        assert np.array_equal(getattr(staged, name), getattr(second, name)), name


@pytest.mark.parametrize("dims", DIMS[:3])
def test_partial_scatter_keeps_the_other_fields(dims: tuple[int, int, int, int]) -> None:
    rng = np.random.default_rng(7 + sum(dims))
    first, second = random_window(rng, *dims), random_window(rng, *dims)
    given = ("A", "Q", "r", "C")
    layout = StagedLayout(first)
    buf = layout.buffer.copy()
    changed = layout.scatter(buf, tuple(getattr(second, n) if n in given else None for n in FIELDS))
    assert changed == {"P": True, "q": True, "A": True, "l": False, "u": False}
    mixed = {**_fields(first), **_fields(second, given)}
    ref = StagedQP(**mixed).to_qp()
    qp = layout.qp_of(buf)
    for name in ("P", "A"):
        assert np.array_equal(getattr(qp, name).toarray(), getattr(ref, name).toarray())
    for name in ("q", "l", "u"):
        assert np.array_equal(getattr(qp, name), getattr(ref, name))


def test_scatter_rejects_what_stagedqp_rejects() -> None:
    rng = np.random.default_rng(3)
    s = random_window(rng, 3, 2, 1, 2)
    layout = StagedLayout(s)
    bad_A = s.A.copy()
    bad_A[1, 0, 0] = np.nan
    asym = s.Q.copy()
    asym[0, 0, 1] += 1.0
    crossed = s.x_ub - 10.0
    cases = [
        ({"A": bad_A}, "A contains NaN"),
        ({"q": np.full_like(s.q, np.inf)}, "q must be finite"),
        ({"Q": asym}, "Q must be symmetric"),
        ({"x_lb": np.where(np.isfinite(s.x_ub), s.x_ub + 1.0, 0.0), "x_ub": s.x_ub}, "l > u"),
        ({"x_ub": np.where(np.isfinite(crossed), crossed, -np.inf)}, "l > u|empty"),
        ({"d_lb": np.full_like(s.d_lb, np.inf)}, "l > u|empty"),
        ({"c": np.zeros((2, 2))}, "c has shape"),
        ({"B": "x"}, "B must be numeric"),
    ]
    for fields, message in cases:
        with pytest.raises(InvalidProblemError, match=message):
            layout.scatter(layout.buffer.copy(), tuple(fields.get(n) for n in FIELDS))


def _settings(name: str) -> SolverSettings:
    base = spec(name).settings
    return SolverSettings(
        eps_abs=base.eps_abs, eps_rel=base.eps_rel, max_iter=base.max_iter, warm_start=False
    )


def _windows(seed: int) -> tuple[StagedQP, StagedQP]:
    """Two feasible, strictly convex windows of one shape (with C rows), different data."""
    rng = np.random.default_rng(seed)
    return staged_feasible(rng, N=4, nx=3, nw=2, nc=2), staged_feasible(rng, N=4, nx=3, nw=2, nc=2)


@pytest.mark.parametrize("name", BACKENDS)
def test_update_stages_equals_a_fresh_setup(name: str) -> None:
    """Every backend: setup on one window, update_stages to another, solve; the same as a
    solver set up on the other window (tolerance: the backend's conformance tolerance)."""
    first, second = _windows(11)
    solver = make_solver(name, _settings(name))
    solver.setup(first)
    old = solver.solve()
    assert old.status.ok
    fresh = make_solver(name, _settings(name))
    fresh.setup(second)
    ref = fresh.solve()
    assert ref.status.ok
    solver.update_stages(**_fields(second))
    sol = solver.solve()
    assert sol.status.ok
    ex, eo = rel_error(sol, ref)
    assert ex <= spec(name).tol and eo <= spec(name).tol
    # the solution describes the new window, the old one the old window
    assert sol.primal_residual <= 1e-6 * (1 + float(np.max(np.abs(second.canonical.A @ sol.x))))
    assert np.array_equal(sol.qp.q, second.canonical.q) and np.array_equal(old.qp.q, first.canonical.q)
    assert np.array_equal(solver.qp.A.toarray(), second.canonical.A.toarray())
    assert np.array_equal(solver.problem.x_ub, second.x_ub)  # type: ignore[union-attr]


@pytest.mark.parametrize("name", [b for b in BACKENDS if b != "kkt-riccati"])
def test_update_stages_of_some_fields_over_samples(name: str) -> None:
    """A few samples that change q, the bounds and A only (as an estimator does), warm
    started: every solve matches a fresh solver on the window built with StagedQP."""
    rng = np.random.default_rng(5)
    base = staged_bounds(rng, N=3, nx=2, nw=2)
    solver = make_solver(name, spec(name).settings)
    solver.setup(base)
    for _ in range(3):
        new = {
            "q": rng.standard_normal(base.q.shape),
            "A": base.A + 0.05 * rng.standard_normal(base.A.shape),
            "x_ub": base.x_ub + rng.uniform(0.0, 0.2, base.x_ub.shape),
        }
        solver.update_stages(**new)
        window = StagedQP(**{**_fields(base), **new})
        sol = solver.solve()
        fresh = make_solver(name, spec(name).settings)
        fresh.setup(window)
        ref = fresh.solve()
        assert sol.status == ref.status and sol.status.ok
        ex, _ = rel_error(sol, ref)
        assert ex <= spec(name).tol


def test_update_stages_usage_errors() -> None:
    first, second = _windows(2)
    solver = make_solver("osqp")
    with pytest.raises(SolverUsageError, match="StagedQP"):
        solver.update_stages(q=second.q)
    solver.setup(first.canonical)  # a canonical QP has no stages
    with pytest.raises(SolverUsageError, match="StagedQP"):
        solver.update_stages(q=second.q)
    solver.setup(first)
    bad = second.B.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InvalidProblemError, match="NaN"):
        solver.update_stages(A=second.A, q=second.q, B=bad)
    assert np.array_equal(solver.qp.q, first.canonical.q)  # a refused update changes nothing
    assert np.array_equal(solver.problem.A, first.A)  # type: ignore[union-attr]
    solver.update(q=second.canonical.q)  # canonical data need not be stage-wise any more
    with pytest.raises(SolverUsageError, match="update_problem"):
        solver.update_stages(q=second.q)
    solver.update_problem(second)  # stage-wise again
    solver.update_stages(q=first.q)
    assert np.array_equal(solver.qp.q, StagedQP(**{**_fields(second), "q": first.q}).canonical.q)


def test_vector_update_shares_the_checked_matrices() -> None:
    first, second = _windows(4)
    qp = first.canonical
    new = qp.with_values(q=second.canonical.q, u=qp.u + 1.0)
    assert new.P is qp.P and new.A is qp.A
    assert np.array_equal(new.q, second.canonical.q) and np.array_equal(new.u, qp.u + 1.0)
    with pytest.raises(InvalidProblemError, match="l > u"):
        qp.with_values(u=qp.l - 1.0)
    with pytest.raises(InvalidProblemError, match="finite"):
        qp.with_values(q=np.full(qp.n, np.inf))

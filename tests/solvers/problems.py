"""Shared QP generators for the solver tests and benchmarks.

Every function takes a ``numpy.random.Generator`` (and sizes) and returns a problem; each
family comes in two forms: canonical (:class:`solvers.QP`) and stage-wise
(:class:`solvers.StagedQP`, whose canonical form is ``staged.canonical``), so a solver
that only takes ``StagedQP`` (``kkt-riccati``) runs on every family too.

Families (``FAMILIES`` maps each name to its two generators and the status a correct
solver reports):

``feasible``
    ``P = M'M + shift I``, ``A`` random; rows mix equalities, two-sided, one-sided and
    free rows around a known feasible point ``x0``.
``semidefinite``
    Rank-deficient ``P = M'M`` (rank about n/2), box bounds on every variable so the
    objective is bounded.
``equality``
    Equality rows only (full row rank, fewer rows than variables), ``P`` positive definite.
``bounds``
    Box bounds on the variables only (``A`` diagonal), ``P`` positive definite.
``degenerate``
    Duplicate and redundant rows (an equality row repeated, the sum of two equality rows,
    an inequality row repeated), singular ``P``, and variables with zero curvature and
    zero cost that are pinned by equalities, so the objective is bounded and ``x`` unique.
``primal_infeasible``
    Two rows ``a'x <= -1`` and ``a'x >= 1`` among feasible ones.
``dual_infeasible``
    A direction ``d`` with ``P d = 0``, ``A d = 0`` and ``q'd < 0``: unbounded below.

Stage-wise forms use random stable ``A_k`` (spectral radius 0.9), random ``B_k``, ``c_k``,
bounds on ``x_k``, ``w_k`` and ``C_k x_k`` around a rolled-out feasible trajectory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from solvers import QP, SolveStatus, StagedQP

# -- canonical forms ----------------------------------------------------------------------


def _pd(rng: np.random.Generator, n: int, shift: float = 0.1) -> np.ndarray:
    M = rng.standard_normal((n, n))
    return M.T @ M / n + shift * np.eye(n)


def _bounds_around(
    rng: np.random.Generator, Ax: np.ndarray, kinds: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds around ``Ax`` by row kind: 0 equality, 1 two-sided, 2 upper only, 3 lower only, 4 free.

    Widths are random in [0.1, 1], so a fair share of the inequality rows end up active.
    """
    lo = Ax - rng.uniform(0.1, 1.0, Ax.size)
    hi = Ax + rng.uniform(0.1, 1.0, Ax.size)
    l = np.where(kinds == 0, Ax, lo)
    u = np.where(kinds == 0, Ax, hi)
    u = np.where((kinds == 3) | (kinds == 4), np.inf, u)
    l = np.where((kinds == 2) | (kinds == 4), -np.inf, l)
    return l, u


def random_feasible(rng: np.random.Generator, n: int = 6, m: int = 8) -> QP:
    """``feasible`` family: P positive definite, mixed row kinds around a feasible point."""
    P = _pd(rng, n)
    q = rng.standard_normal(n) * 2.0
    A = rng.standard_normal((m, n))
    x0 = rng.standard_normal(n)
    kinds = rng.choice(5, size=m, p=[0.1, 0.4, 0.2, 0.2, 0.1])
    # at most n - 1 equalities keep the equality rows independent (with probability one)
    eq = np.flatnonzero(kinds == 0)
    kinds[eq[max(n - 1, 0) :]] = 1
    l, u = _bounds_around(rng, A @ x0, kinds)
    return QP(P=P, q=q, A=A, l=l, u=u)


def random_semidefinite(rng: np.random.Generator, n: int = 6, m: int = 4) -> QP:
    """``semidefinite`` family: rank-deficient P, boxes on every variable keep it bounded."""
    r = max(1, n // 2)
    M = rng.standard_normal((r, n))
    P = M.T @ M
    q = rng.standard_normal(n) * 2.0
    x0 = rng.standard_normal(n)
    G = rng.standard_normal((m, n))
    l_g, u_g = _bounds_around(rng, G @ x0, rng.choice([1, 2, 3], size=m))
    A = np.vstack([G, np.eye(n)])
    l = np.concatenate([l_g, x0 - rng.uniform(0.5, 1.5, n)])
    u = np.concatenate([u_g, x0 + rng.uniform(0.5, 1.5, n)])
    return QP(P=P, q=q, A=A, l=l, u=u)


def random_equality(rng: np.random.Generator, n: int = 6, m: int = 3) -> QP:
    """``equality`` family: ``A x = b`` only (``m < n``), P positive definite."""
    m = min(m, n)
    P = _pd(rng, n)
    q = rng.standard_normal(n)
    A = rng.standard_normal((m, n))
    b = A @ rng.standard_normal(n)
    return QP(P=P, q=q, A=A, l=b, u=b)


def random_bounds(rng: np.random.Generator, n: int = 6) -> QP:
    """``bounds`` family: ``l <= D x <= u`` with ``D`` diagonal (some sides infinite)."""
    P = _pd(rng, n)
    q = rng.standard_normal(n) * 3.0
    D = np.diag(rng.choice([-1.0, 1.0], n) * rng.uniform(0.5, 2.0, n))
    x0 = rng.standard_normal(n)
    l, u = _bounds_around(rng, D @ x0, rng.choice([1, 2, 3], size=n, p=[0.6, 0.2, 0.2]))
    return QP(P=P, q=q, A=D, l=l, u=u)


def random_degenerate(rng: np.random.Generator, n: int = 6, m: int = 4) -> QP:
    """``degenerate`` family (see the module docstring)."""
    k = max(1, n // 3)  # zero-curvature variables
    n1 = n - k
    P = np.zeros((n, n))
    P[:n1, :n1] = _pd(rng, n1)
    q = np.concatenate([rng.standard_normal(n1) * 2.0, np.zeros(k)])
    x0 = rng.standard_normal(n)
    # pin each zero-curvature variable: x_j - c_j' x_{:n1} = d_j
    C = rng.standard_normal((k, n1))
    E = np.hstack([-C, np.eye(k)])
    b = E @ x0
    rows = [E, E[:1], E[:1] + E[-1:]]  # repeated row, and a consistent linear combination
    rhs = [b, b[:1], b[:1] + b[-1:]]
    G = rng.standard_normal((m, n))
    l_g, u_g = _bounds_around(rng, G @ x0, np.ones(m, dtype=int))
    A = np.vstack([*rows, G, G[:1]])
    l = np.concatenate([*rhs, l_g, l_g[:1]])
    u = np.concatenate([*rhs, u_g, u_g[:1]])
    return QP(P=P, q=q, A=A, l=l, u=u)


def random_primal_infeasible(rng: np.random.Generator, n: int = 6, m: int = 6) -> QP:
    """``primal_infeasible`` family: ``a'x <= -1`` and ``a'x >= 1`` among feasible rows."""
    base = random_feasible(rng, n, m)
    a = rng.standard_normal((1, n))
    A = np.vstack([base.A_dense, a, a])
    l = np.concatenate([base.l, [-np.inf, 1.0]])
    u = np.concatenate([base.u, [-1.0, np.inf]])
    return QP(P=base.P, q=base.q, A=A, l=l, u=u)


def random_dual_infeasible(rng: np.random.Generator, n: int = 6, m: int = 4) -> QP:
    """``dual_infeasible`` family: the last variable has no curvature, no row and cost -1."""
    n1 = n - 1
    P = np.zeros((n, n))
    P[:n1, :n1] = _pd(rng, n1)
    q = np.concatenate([rng.standard_normal(n1), [-1.0]])
    G = np.hstack([rng.standard_normal((m, n1)), np.zeros((m, 1))])
    x0 = rng.standard_normal(n)
    l, u = _bounds_around(rng, G @ x0, rng.choice([1, 2, 3], size=m))
    return QP(P=P, q=q, A=G, l=l, u=u)


# -- stage-wise forms ---------------------------------------------------------------------


def _stable(rng: np.random.Generator, nx: int, radius: float = 0.9) -> np.ndarray:
    """Random ``A_k`` with spectral radius ``radius``."""
    M = rng.standard_normal((nx, nx))
    return radius * M / np.max(np.abs(np.linalg.eigvals(M)))


def _rollout(
    rng: np.random.Generator, A: np.ndarray, B: np.ndarray, c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    N, nx, nw = B.shape
    x = np.empty((N + 1, nx))
    w = rng.standard_normal((N, nw))
    x[0] = rng.standard_normal(nx)
    for k in range(N):
        x[k + 1] = A[k] @ x[k] + B[k] @ w[k] + c[k]
    return x, w


def _stage_data(rng: np.random.Generator, N: int, nx: int, nw: int) -> dict[str, np.ndarray]:
    A = np.stack([_stable(rng, nx) for _ in range(N)])
    B = rng.standard_normal((N, nx, nw))
    c = 0.1 * rng.standard_normal((N, nx))
    Q = np.stack([_pd(rng, nx) for _ in range(N + 1)])
    R = np.stack([_pd(rng, nw) for _ in range(N)])
    return {
        "A": A,
        "B": B,
        "c": c,
        "Q": Q,
        "q": rng.standard_normal((N + 1, nx)),
        "R": R,
        "r": rng.standard_normal((N, nw)),
    }


def _box_around(rng: np.random.Generator, v: np.ndarray, p_inf: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    lo = v - rng.uniform(0.05, 0.5, v.shape)
    hi = v + rng.uniform(0.05, 0.5, v.shape)
    lo[rng.random(v.shape) < p_inf] = -np.inf
    hi[rng.random(v.shape) < p_inf] = np.inf
    return lo, hi


def staged_feasible(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2, nc: int = 1) -> StagedQP:
    """``feasible`` family, stage-wise: boxes on x, w and ``C x`` around a feasible trajectory."""
    d = _stage_data(rng, N, nx, nw)
    x, w = _rollout(rng, d["A"], d["B"], d["c"])
    C = rng.standard_normal((N + 1, nc, nx))
    x_lb, x_ub = _box_around(rng, x)
    w_lb, w_ub = _box_around(rng, w)
    d_lb, d_ub = _box_around(rng, np.einsum("kij,kj->ki", C, x))
    return StagedQP(**d, x_lb=x_lb, x_ub=x_ub, w_lb=w_lb, w_ub=w_ub, C=C, d_lb=d_lb, d_ub=d_ub)


def staged_semidefinite(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``semidefinite`` family, stage-wise: rank-one ``Q_k`` for ``k >= 1`` (``Q_0``, ``R_k``
    positive definite keep it strictly convex in the free ``x_0, w``), boxes on x and w."""
    d = _stage_data(rng, N, nx, nw)
    for k in range(1, N + 1):
        v = rng.standard_normal(nx)
        d["Q"][k] = np.outer(v, v)
    x, w = _rollout(rng, d["A"], d["B"], d["c"])
    x_lb, x_ub = _box_around(rng, x, p_inf=0.0)
    w_lb, w_ub = _box_around(rng, w, p_inf=0.0)
    return StagedQP(**d, x_lb=x_lb, x_ub=x_ub, w_lb=w_lb, w_ub=w_ub)


def staged_equality(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``equality`` family, stage-wise: the dynamics only, every bound infinite."""
    return StagedQP(**_stage_data(rng, N, nx, nw))


def staged_bounds(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``bounds`` family, stage-wise: boxes on x and w (and the dynamics), no ``C`` rows."""
    d = _stage_data(rng, N, nx, nw)
    x, w = _rollout(rng, d["A"], d["B"], d["c"])
    x_lb, x_ub = _box_around(rng, x)
    w_lb, w_ub = _box_around(rng, w)
    return StagedQP(**d, x_lb=x_lb, x_ub=x_ub, w_lb=w_lb, w_ub=w_ub)


def staged_degenerate(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``degenerate`` family, stage-wise.

    ``R_0 = 0`` with ``w_0`` unbounded (zero curvature; bounded because ``Q_1`` is positive
    definite and ``B_0`` has full column rank), singular ``Q_k`` at the last stage, and
    ``C_k`` repeating a row and duplicating the bounds of ``x_k[0]`` (redundant rows).
    """
    d = _stage_data(rng, N, nx, nw)
    d["R"][0] = 0.0
    d["r"][0] = 0.0
    v = rng.standard_normal(nx)
    d["Q"][N] = np.outer(v, v)
    x, w = _rollout(rng, d["A"], d["B"], d["c"])
    x_lb, x_ub = _box_around(rng, x, p_inf=0.2)
    x_lb[:, 0] = x[:, 0] - 0.2
    x_ub[:, 0] = x[:, 0] + 0.2
    w_lb, w_ub = _box_around(rng, w, p_inf=0.2)
    w_lb[0], w_ub[0] = -np.inf, np.inf
    row = rng.standard_normal(nx)
    e0 = np.eye(nx)[0]
    C = np.broadcast_to(np.stack([row, row, e0]), (N + 1, 3, nx)).copy()
    cx = x @ row
    d_lb = np.stack([cx - 0.3, cx - 0.3, x_lb[:, 0]], axis=1)
    d_ub = np.stack([cx + 0.3, cx + 0.3, x_ub[:, 0]], axis=1)
    return StagedQP(**d, x_lb=x_lb, x_ub=x_ub, w_lb=w_lb, w_ub=w_ub, C=C, d_lb=d_lb, d_ub=d_ub)


def staged_primal_infeasible(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``primal_infeasible`` family, stage-wise: ``x_k[0] <= -1`` and ``C_k x_k = x_k[0] >= 1``
    at one stage."""
    d = _stage_data(rng, N, nx, nw)
    k = int(rng.integers(0, N + 1))
    x_ub = np.full((N + 1, nx), np.inf)
    x_ub[k, 0] = -1.0
    C = np.zeros((N + 1, 1, nx))
    C[:, 0, 0] = 1.0
    d_lb = np.full((N + 1, 1), -np.inf)
    d_lb[k, 0] = 1.0
    return StagedQP(**d, x_ub=x_ub, C=C, d_lb=d_lb)


def staged_dual_infeasible(rng: np.random.Generator, N: int = 4, nx: int = 3, nw: int = 2) -> StagedQP:
    """``dual_infeasible`` family, stage-wise: ``Q_N = 0``, ``R_{N-1} = 0``, ``w_{N-1}`` free and
    ``q_N`` with ``B_{N-1}' q_N != 0``, so ``w_{N-1}`` drives the cost to minus infinity."""
    d = _stage_data(rng, N, nx, nw)
    d["Q"][N] = 0.0
    d["R"][N - 1] = 0.0
    d["r"][N - 1] = 0.0
    d["q"][N] = d["B"][N - 1] @ np.ones(nw)  # B' q_N = B'B 1 != 0
    return StagedQP(**d)


# -- the table ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Family:
    """A problem family in both forms and the status a correct solver reports on it."""

    canonical: Callable[[np.random.Generator], QP]
    staged: Callable[[np.random.Generator], StagedQP]
    status: SolveStatus


FAMILIES: dict[str, Family] = {
    "feasible": Family(random_feasible, staged_feasible, SolveStatus.SOLVED),
    "semidefinite": Family(random_semidefinite, staged_semidefinite, SolveStatus.SOLVED),
    "equality": Family(random_equality, staged_equality, SolveStatus.SOLVED),
    "bounds": Family(random_bounds, staged_bounds, SolveStatus.SOLVED),
    "degenerate": Family(random_degenerate, staged_degenerate, SolveStatus.SOLVED),
    "primal_infeasible": Family(
        random_primal_infeasible, staged_primal_infeasible, SolveStatus.PRIMAL_INFEASIBLE
    ),
    "dual_infeasible": Family(random_dual_infeasible, staged_dual_infeasible, SolveStatus.DUAL_INFEASIBLE),
}

r"""The canonical QP and the stage-wise form of an estimation window.

Canonical form (:class:`QP`)::

    minimize    1/2 x' P x + q' x
    subject to  l <= A x <= u

Rows with ``l_i == u_i`` are equalities; ``-inf`` / ``+inf`` bounds are allowed.

Dual sign convention (the same as OSQP's): ``y`` is the multiplier of ``A x`` in the
Lagrangian ``1/2 x'Px + q'x + y'(A x)`` minus the bound terms, so that at an optimum

    P x + q + A' y = 0,   y_i >= 0 if row i is at its upper bound,
                          y_i <= 0 if row i is at its lower bound,
                          y_i = 0 if l_i < (A x)_i < u_i.

Stage-wise form (:class:`StagedQP`), stages ``k = 0..N``::

    minimize    sum_{k=0}^{N}   1/2 x_k' Q_k x_k + q_k' x_k
              + sum_{k=0}^{N-1} 1/2 w_k' R_k w_k + r_k' w_k
    subject to  x_{k+1} = A_k x_k + B_k w_k + c_k         k = 0..N-1
                x_lb_k <= x_k <= x_ub_k                    k = 0..N
                w_lb_k <= w_k <= w_ub_k                    k = 0..N-1
                d_lb_k <= C_k x_k <= d_ub_k                k = 0..N

Its canonical conversion orders the variables stage by stage,
``z = [x_0, w_0, x_1, w_1, ..., x_{N-1}, w_{N-1}, x_N]``, and the rows as
``[dynamics (N nx), x bounds ((N+1) nx), w bounds (N nw), C bounds ((N+1) nc)]``;
the dynamics rows read ``A_k x_k + B_k w_k - x_{k+1} = -c_k``. Dense blocks are stored
with every entry structural, so the sparsity of the conversion depends only on the
dimensions: an updated window keeps the pattern a persistent solver was set up with.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from solvers._problem_checks import _as_csc, _as_vector, _check_sides, _on_pattern, _stack
from solvers.errors import InvalidProblemError

Matrix = Any  # dense array-like or scipy.sparse matrix

SYMMETRY_RTOL = 1e-10


@dataclass(frozen=True, eq=False)
class QP:
    """``minimize 1/2 x'Px + q'x  s.t.  l <= A x <= u``, validated on construction.

    ``P`` (n x n, symmetric positive semidefinite — symmetry is checked, definiteness is
    not) and ``A`` (m x n) may be dense arrays or scipy.sparse matrices; they are stored as
    CSC. ``A``, ``l`` and ``u`` may be ``None`` for an unconstrained problem. See the
    module docstring for the dual sign convention.
    """

    # Array-likes on input; after construction P and A are CSC, q, l, u float vectors.
    P: Any
    q: Any
    A: Any = None
    l: Any = None
    u: Any = None

    def __post_init__(self) -> None:
        q = _as_vector("q", self.q, np.size(self.q), allow_inf=False)
        n = q.size
        P = _as_csc("P", self.P, (n, n))
        asym = abs(P - P.T)
        scale = max(1.0, float(abs(P).max()) if P.nnz else 1.0)
        if asym.nnz and float(asym.max()) > SYMMETRY_RTOL * scale:
            raise InvalidProblemError(f"P is not symmetric: max |P - P'| = {float(asym.max()):.3g}")
        if self.A is None:
            if self.l is not None or self.u is not None:
                raise InvalidProblemError("l and u given without A")
            A = sp.csc_matrix((0, n))
            m = 0
            l = np.zeros(0)
            u = np.zeros(0)
        else:
            m = int(np.shape(self.A)[0]) if np.ndim(self.A) == 2 else -1
            if m < 0:
                raise InvalidProblemError(f"A must be 2-D, got shape {np.shape(self.A)}")
            A = _as_csc("A", self.A, (m, n))
            l = _as_vector("l", -np.inf * np.ones(m) if self.l is None else self.l, m, allow_inf=True)
            u = _as_vector("u", np.inf * np.ones(m) if self.u is None else self.u, m, allow_inf=True)
            _check_sides(l, u)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "l", l)
        object.__setattr__(self, "u", u)

    @classmethod
    def trusted(cls, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray,
                **cached: Any) -> QP:  # fmt: skip
        """A QP of data already known to be valid (CSC with sorted indices, symmetric ``P``,
        float vectors, ``l <= u`` with no empty side), built without the checks of the
        constructor; ``cached`` presets derived values (``P_upper``, ``P_dense``, ...)."""
        qp = object.__new__(cls)
        qp.__dict__.update(P=P, q=q, A=A, l=l, u=u, **cached)
        return qp

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.q.size)

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return int(self.l.size)

    @cached_property
    def P_dense(self) -> np.ndarray:
        return self.P.toarray()

    @cached_property
    def A_dense(self) -> np.ndarray:
        return self.A.toarray()

    @cached_property
    def P_upper(self) -> sp.csc_matrix:
        """Upper triangle of ``P`` (what OSQP and Clarabel take), explicit zeros kept.

        Its pattern depends only on ``P``'s pattern, so ``P_upper.data`` of an updated
        problem lines up with the one a solver was set up with.
        """
        return sp.triu(self.P, format="csc")

    @property
    def P_upper_data(self) -> np.ndarray:
        """``P_upper.data``: the values of ``P``'s upper triangle in CSC order (a backend's
        per-sample update reads them; a problem on a stage buffer, without making the matrix)."""
        return self.P_upper.data

    @property
    def A_data(self) -> np.ndarray:
        """``A.data``: the values of ``A`` in CSC order (see :attr:`P_upper_data`)."""
        return self.A.data

    @cached_property
    def equality_rows(self) -> np.ndarray:
        return np.asarray(self.l == self.u)

    def objective(self, x: np.ndarray) -> float:
        """``1/2 x'Px + q'x``."""
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    def with_values(
        self,
        *,
        P: Matrix | None = None,
        q: np.ndarray | None = None,
        A: Matrix | None = None,
        l: np.ndarray | None = None,
        u: np.ndarray | None = None,
    ) -> QP:
        """A copy with some data replaced; ``P`` and ``A`` must keep their sparsity pattern.

        The copy stores new ``P`` and ``A`` values on the pattern of this problem (entries
        that became zero stay as explicit zeros), so a persistent solver can pass ``.data``
        arrays to its backend and a later update may fill those entries again.
        """
        n, m = self.n, self.m
        if q is not None:
            q = _as_vector("q", q, n, allow_inf=False)
        if l is not None:
            l = _as_vector("l", l, m, allow_inf=True)
        if u is not None:
            u = _as_vector("u", u, m, allow_inf=True)
        if P is None and A is None:  # new vectors only: the matrices (checked) are shared
            new_l = self.l if l is None else l
            new_u = self.u if u is None else u
            if l is not None or u is not None:
                _check_sides(new_l, new_u)
            kept = {k: v for k, v in self.__dict__.items() if k in ("P_upper", "P_dense", "A_dense")}
            return QP.trusted(self.P, self.q if q is None else q, self.A, new_l, new_u, **kept)
        if P is not None:
            P = _on_pattern("P", self.P, _as_csc("P", P, self.P.shape))
        if A is not None:
            A = _on_pattern("A", self.A, _as_csc("A", A, self.A.shape))  # type: ignore[arg-type]
        return QP(
            P=self.P if P is None else P,
            q=self.q if q is None else q,
            A=self.A if A is None else A,
            l=self.l if l is None else l,
            u=self.u if u is None else u,
        )


@dataclass(frozen=True, eq=False)
class StagedQP:
    """Stage-wise QP of an estimation window (see the module docstring for the maths).

    Arrays are stacked over stages: ``A (N, nx, nx)``, ``B (N, nx, nw)``, ``c (N, nx)``,
    ``Q (N+1, nx, nx)``, ``q (N+1, nx)``, ``R (N, nw, nw)``, ``r (N, nw)``,
    ``x_lb, x_ub (N+1, nx)``, ``w_lb, w_ub (N, nw)``, ``C (N+1, nc, nx)``,
    ``d_lb, d_ub (N+1, nc)``. Bounds default to infinite, ``C`` to no rows (``nc = 0``).
    Each ``Q_k`` and ``R_k`` must be symmetric; convexity is the caller's responsibility.
    """

    # Array-likes on input (bounds broadcast); stacked float arrays after construction.
    A: Any
    B: Any
    c: Any
    Q: Any
    q: Any
    R: Any
    r: Any
    x_lb: Any = None
    x_ub: Any = None
    w_lb: Any = None
    w_ub: Any = None
    C: Any = None
    d_lb: Any = None
    d_ub: Any = None

    def __post_init__(self) -> None:
        Q = np.asarray(self.Q, dtype=float)
        B = np.asarray(self.B, dtype=float)
        if Q.ndim != 3 or Q.shape[1] != Q.shape[2]:
            raise InvalidProblemError(f"Q must have shape (N+1, nx, nx), got {Q.shape}")
        if B.ndim != 3:
            raise InvalidProblemError(f"B must have shape (N, nx, nw), got {B.shape}")
        N = Q.shape[0] - 1
        nx = Q.shape[1]
        nw = B.shape[2]
        if N < 0 or nx < 1:
            raise InvalidProblemError(f"need N >= 0 and nx >= 1, got N = {N}, nx = {nx}")
        nc = 0 if self.C is None else int(np.shape(self.C)[1]) if np.ndim(self.C) == 3 else -1
        if nc < 0:
            raise InvalidProblemError(f"C must have shape (N+1, nc, nx), got {np.shape(self.C)}")
        inf = np.inf
        fields = {
            "A": _stack("A", self.A, (N, nx, nx)),
            "B": _stack("B", B, (N, nx, nw)),
            "c": _stack("c", self.c, (N, nx)),
            "Q": _stack("Q", Q, (N + 1, nx, nx)),
            "q": _stack("q", self.q, (N + 1, nx)),
            "R": _stack("R", self.R, (N, nw, nw)),
            "r": _stack("r", self.r, (N, nw)),
            "x_lb": _stack("x_lb", -inf if self.x_lb is None else self.x_lb, (N + 1, nx), allow_inf=True),
            "x_ub": _stack("x_ub", inf if self.x_ub is None else self.x_ub, (N + 1, nx), allow_inf=True),
            "w_lb": _stack("w_lb", -inf if self.w_lb is None else self.w_lb, (N, nw), allow_inf=True),
            "w_ub": _stack("w_ub", inf if self.w_ub is None else self.w_ub, (N, nw), allow_inf=True),
            "C": _stack("C", np.zeros((N + 1, 0, nx)) if self.C is None else self.C, (N + 1, nc, nx)),
            "d_lb": _stack("d_lb", -inf if self.d_lb is None else self.d_lb, (N + 1, nc), allow_inf=True),
            "d_ub": _stack("d_ub", inf if self.d_ub is None else self.d_ub, (N + 1, nc), allow_inf=True),
        }
        for name in ("Q", "R"):
            M = fields[name]
            if M.size and np.max(np.abs(M - M.transpose(0, 2, 1))) > SYMMETRY_RTOL * max(
                1.0, np.max(np.abs(M))
            ):
                raise InvalidProblemError(f"{name}_k must be symmetric for every stage")
        for lo, hi in (("x_lb", "x_ub"), ("w_lb", "w_ub"), ("d_lb", "d_ub")):
            bad = np.argwhere(fields[lo] > fields[hi])
            if bad.size:
                raise InvalidProblemError(f"{lo} > {hi} at stage/index {tuple(int(i) for i in bad[0])}")
            if np.any(fields[lo] == inf) or np.any(fields[hi] == -inf):
                raise InvalidProblemError(f"{lo} = +inf or {hi} = -inf: the constraint set is empty")
        for name, value in fields.items():
            object.__setattr__(self, name, value)

    @property
    def N(self) -> int:
        """Number of dynamics steps (stages are 0..N)."""
        return int(self.Q.shape[0] - 1)

    @property
    def nx(self) -> int:
        return int(self.Q.shape[1])

    @property
    def nw(self) -> int:
        return int(self.B.shape[2])

    @property
    def nc(self) -> int:
        return int(self.C.shape[1])

    @property
    def n(self) -> int:
        """Number of variables of the canonical conversion."""
        return (self.N + 1) * self.nx + self.N * self.nw

    @property
    def m(self) -> int:
        """Number of rows of the canonical conversion."""
        return self.N * self.nx + (self.N + 1) * self.nx + self.N * self.nw + (self.N + 1) * self.nc

    @cached_property
    def canonical(self) -> QP:
        """``to_qp()``, computed once per instance."""
        return self.to_qp()

    # -- index maps of the canonical conversion -------------------------------------------

    @cached_property
    def x_index(self) -> np.ndarray:
        """``(N+1, nx)`` positions of ``x_k`` in the canonical variable vector."""
        stride = self.nx + self.nw
        return np.arange(self.N + 1)[:, None] * stride + np.arange(self.nx)[None, :]

    @cached_property
    def w_index(self) -> np.ndarray:
        """``(N, nw)`` positions of ``w_k`` in the canonical variable vector."""
        stride = self.nx + self.nw
        return np.arange(self.N)[:, None] * stride + self.nx + np.arange(self.nw)[None, :]

    @cached_property
    def row_groups(self) -> dict[str, np.ndarray]:
        """Row indices of the canonical conversion, by group, shaped by stage.

        ``"dynamics" (N, nx)``, ``"x" (N+1, nx)``, ``"w" (N, nw)``, ``"C" (N+1, nc)``.
        """
        N, nx, nw, nc = self.N, self.nx, self.nw, self.nc
        start = 0
        groups = {}
        for name, shape in (
            ("dynamics", (N, nx)),
            ("x", (N + 1, nx)),
            ("w", (N, nw)),
            ("C", (N + 1, nc)),
        ):
            size = shape[0] * shape[1]
            groups[name] = np.arange(start, start + size).reshape(shape)
            start += size
        return groups

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x (N+1, nx), w (N, nw))`` from a canonical variable vector."""
        return z[self.x_index], z[self.w_index]

    def join(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Canonical variable vector from ``x (N+1, nx)`` and ``w (N, nw)``."""
        z = np.empty(self.n)
        z[self.x_index] = x
        z[self.w_index] = w
        return z

    def objective(self, x: np.ndarray, w: np.ndarray) -> float:
        """Stage-wise objective (the same value as the canonical ``QP.objective``)."""
        val = 0.5 * np.einsum("ki,kij,kj->", x, self.Q, x) + np.sum(self.q * x)
        if self.N:
            val += 0.5 * np.einsum("ki,kij,kj->", w, self.R, w) + np.sum(self.r * w)
        return float(val)

    def to_qp(self) -> QP:
        """The canonical :class:`QP` (ordering in the module docstring)."""
        N, nx, nw, nc, n = self.N, self.nx, self.nw, self.nc, self.n
        xi, wi = self.x_index, self.w_index
        # P: block diagonal, every block entry structural.
        rows, cols, vals = [], [], []
        for k in range(N + 1):
            rows.append(np.repeat(xi[k], nx))
            cols.append(np.tile(xi[k], nx))
            vals.append(self.Q[k].reshape(-1))
        for k in range(N):
            rows.append(np.repeat(wi[k], nw))
            cols.append(np.tile(wi[k], nw))
            vals.append(self.R[k].reshape(-1))
        P = _coo(rows, cols, vals, (n, n))
        qv = np.zeros(n)
        qv[xi] = self.q
        qv[wi] = self.r
        groups = self.row_groups
        m = N * nx + (N + 1) * nx + N * nw + (N + 1) * nc
        rows, cols, vals = [], [], []
        for k in range(N):
            dyn = groups["dynamics"][k]
            rows += [np.repeat(dyn, nx), np.repeat(dyn, nw), dyn]
            cols += [np.tile(xi[k], nx), np.tile(wi[k], nx), xi[k + 1]]
            vals += [self.A[k].reshape(-1), self.B[k].reshape(-1), -np.ones(nx)]
        rows.append(groups["x"].reshape(-1))
        cols.append(xi.reshape(-1))
        vals.append(np.ones((N + 1) * nx))
        rows.append(groups["w"].reshape(-1))
        cols.append(wi.reshape(-1))
        vals.append(np.ones(N * nw))
        for k in range(N + 1):
            crow = groups["C"][k]
            rows.append(np.repeat(crow, nx))
            cols.append(np.tile(xi[k], nc))
            vals.append(self.C[k].reshape(-1))
        A = _coo(rows, cols, vals, (m, n))
        l = np.concatenate(
            [
                -self.c.reshape(-1),
                self.x_lb.reshape(-1),
                self.w_lb.reshape(-1),
                self.d_lb.reshape(-1),
            ]
        )
        u = np.concatenate(
            [
                -self.c.reshape(-1),
                self.x_ub.reshape(-1),
                self.w_ub.reshape(-1),
                self.d_ub.reshape(-1),
            ]
        )
        return QP(P=P, q=qv, A=A, l=l, u=u)


def _coo(rows: list, cols: list, vals: list, shape: tuple[int, int]) -> sp.csc_matrix:
    """CSC matrix keeping explicit zeros (so the pattern depends on dimensions only)."""
    if rows:
        r = np.concatenate(rows).astype(np.int64)
        c = np.concatenate(cols).astype(np.int64)
        v = np.concatenate(vals).astype(float)
    else:
        r = c = np.zeros(0, dtype=np.int64)
        v = np.zeros(0)
    # Build CSC by hand: scipy's constructors drop explicit zeros on sum_duplicates.
    order = np.lexsort((r, c))
    r, c, v = r[order], c[order], v[order]
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, c + 1, 1)
    indptr = np.cumsum(indptr)
    return sp.csc_matrix((v, r, indptr), shape=shape)

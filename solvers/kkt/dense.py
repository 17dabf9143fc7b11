r"""The project's own QP solver for any :class:`~solvers.problem.QP`: solver name ``kkt``.

A primal-dual interior-point method with Mehrotra's predictor-corrector, whose Newton
systems are solved by LU of the (reduced) KKT matrix (dense, or sparse for larger
problems: option ``factorization``); the dense kernels are compiled with numba
(:mod:`solvers.kkt._dense_kernels`, which states the method and the linear algebra).

Rows of ``l <= A x <= u`` are split into equalities (``l_i == u_i``), finite upper and finite
lower inequalities; rows with both bounds infinite are dropped. The duals are returned in
the project's convention (``P x + q + A'y = 0``, ``y_i >= 0`` at an upper bound):
``y_i = yE_i`` for an equality row, ``y_i = z_upper_i - z_lower_i`` otherwise.

Before solving, the data are equilibrated by modified Ruiz scaling (columns and rows of
the KKT matrix ``[[P, A'], [A, 0]]`` scaled to unit infinity norm, then the cost by
``1 / max(mean ||P_j||, ||q||)``, as OSQP does); the stopping test is on the unscaled
residuals:

    ||A x - proj(A x)||_inf <= eps_abs + eps_rel max(||A x||, ||bounds||)
    ||P x + q + A'y||_inf   <= eps_abs + eps_rel max(||P x||, ||q||, ||A'y||)
    s'z                     <= eps_abs + eps_rel max(1, min(|primal obj|, |dual obj|))

An equality-only problem takes one KKT solve (001 eq. 23). Primal and dual infeasibility
are detected by certificates on the diverging iterates (see ``ipm_dense``); a stall with
residuals below the square roots of the tolerances is ``SOLVED_INACCURATE``.

Options (``SolverSettings.options``): ``regularization`` (static diagonal regularization
of the scaled KKT matrix, default 1e-9; refinement removes its effect),
``scaling_iterations`` (Ruiz passes, default 10; 0 disables scaling), ``factorization``
(``"dense"``: the compiled LU above; ``"sparse"``: the same method with the KKT matrix
factored sparse by QDLDL, :mod:`solvers.kkt.sparse`; ``"auto"``, the default: sparse from
``n + m >= SPARSE_FROM`` on, where it is the faster, ``benchmarks/kkt_sparse.py``).

The interior-point method does not use a warm start: a previous optimum lies on the
boundary of the feasible set, which is the worst starting point for a barrier method.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.kkt import _dense_kernels as K
from solvers.kkt.sparse import SparseIPM
from solvers.kkt.sparse_data import split_scaled
from solvers.problem import QP
from solvers.settings import KKT_MAX_ITER, SolverSettings
from solvers.solution import SolveStatus

STATUS = {
    K.SOLVED: SolveStatus.SOLVED,
    K.SOLVED_INACCURATE: SolveStatus.SOLVED_INACCURATE,
    K.PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    K.DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    K.MAX_ITER: SolveStatus.MAX_ITER,
    K.NUMERICAL_ERROR: SolveStatus.NUMERICAL_ERROR,
}

DEFAULT_REGULARIZATION = 1e-9
DEFAULT_SCALING_ITERATIONS = 10
FACTORIZATIONS = ("auto", "dense", "sparse")
#: ``factorization="auto"`` factors sparse from this size of the KKT matrix ``n + m`` on
#: (``benchmarks/kkt_sparse.py``: below it the compiled dense LU is the faster).
SPARSE_FROM = 300
#: Scaling factors are clipped to [1/SCALE_LIMIT, SCALE_LIMIT] per pass.
SCALE_LIMIT = 1e4


def ruiz_scaling(
    P: np.ndarray, q: np.ndarray, A: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:
    r"""Modified Ruiz equilibration of ``[[P, A'], [A, 0]]`` and a cost scaling.

    Returns ``(D, E, c)`` such that the scaled problem ``P_s = c D P D``, ``q_s = c D q``,
    ``A_s = E A D``, ``l_s = E l``, ``u_s = E u`` has KKT columns of infinity norm near 1;
    its solution maps back as ``x = D x_s``, ``y = E y_s / c``.
    """
    n = q.size
    m = A.shape[0]
    D = np.ones(n)
    E = np.ones(m)
    Ps, As = P.copy(), A.copy()
    for _ in range(iterations):
        col = np.maximum(np.abs(Ps).max(axis=0, initial=0.0), np.abs(As).max(axis=0, initial=0.0))
        row = np.abs(As).max(axis=1, initial=0.0)
        d = 1.0 / np.sqrt(np.where(col > 0, col, 1.0))
        e = 1.0 / np.sqrt(np.where(row > 0, row, 1.0))
        d = np.clip(d, 1.0 / SCALE_LIMIT, SCALE_LIMIT)
        e = np.clip(e, 1.0 / SCALE_LIMIT, SCALE_LIMIT)
        Ps = d[:, None] * Ps * d[None, :]
        As = e[:, None] * As * d[None, :]
        D *= d
        E *= e
    if iterations == 0:
        return D, E, 1.0
    p_norm = float(np.mean(np.abs(Ps).max(axis=0, initial=0.0))) if n else 0.0
    q_norm = float(np.abs(D * q).max(initial=0.0))
    scale = max(p_norm, q_norm)
    c = 1.0 / scale if scale > 0 else 1.0
    c = float(np.clip(c, 1.0 / SCALE_LIMIT, SCALE_LIMIT))
    return D, E, c


class KKTSolver(BaseSolver):
    """Primal-dual interior-point QP solver, dense or sparse KKT factorization (see the
    module docstring)."""

    name: ClassVar[str] = "kkt"
    known_options: ClassVar[frozenset[str]] = frozenset(
        {"regularization", "scaling_iterations", "factorization"}
    )

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        opts = self.settings.options
        reg = opts.get("regularization", DEFAULT_REGULARIZATION)
        if not isinstance(reg, int | float) or not np.isfinite(reg) or reg < 0:
            raise InvalidSettingsError(f"option regularization must be a finite number >= 0, got {reg!r}")
        iters = opts.get("scaling_iterations", DEFAULT_SCALING_ITERATIONS)
        if isinstance(iters, bool) or not isinstance(iters, int) or iters < 0:
            raise InvalidSettingsError(f"option scaling_iterations must be an int >= 0, got {iters!r}")
        factorization = opts.get("factorization", "auto")
        if factorization not in FACTORIZATIONS:
            raise InvalidSettingsError(
                f"option factorization must be one of {FACTORIZATIONS}, got {factorization!r}"
            )
        self._reg = float(reg)
        self._scaling_iterations = iters
        self._factorization = factorization
        self._sparse: SparseIPM | None = None

    def _use_sparse(self, qp: QP) -> bool:
        if self._factorization == "auto":
            return qp.n + qp.m >= SPARSE_FROM
        return self._factorization == "sparse"

    def _setup(self, qp: QP) -> None:
        self._load(qp)

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        self._load(qp)

    def _load(self, qp: QP) -> None:
        if self._use_sparse(qp):
            split, self._rows, self._scale = split_scaled(qp, self._scaling_iterations)
            self._sparse = SparseIPM(split, self._reg, self._reg)
            return
        self._sparse = None
        P = qp.P_dense
        A = qp.A_dense
        D, E, c = ruiz_scaling(P, qp.q, A, self._scaling_iterations)
        Ps = c * (D[:, None] * P * D[None, :])
        qs = c * D * qp.q
        As = E[:, None] * A * D[None, :]
        ls, us = E * qp.l, E * qp.u
        eq = np.flatnonzero(qp.l == qp.u)
        up = np.flatnonzero(np.isfinite(qp.u) & (qp.l != qp.u))
        lo = np.flatnonzero(np.isfinite(qp.l) & (qp.l != qp.u))
        self._rows = (eq, up, lo)
        self._data = (
            Ps,
            qs,
            np.ascontiguousarray(As[eq]),
            ls[eq].copy(),
            np.ascontiguousarray(np.vstack([As[up], -As[lo]])),
            np.concatenate([us[up], -ls[lo]]),
            1.0 / (c * D),
            1.0 / E[eq],
            1.0 / np.concatenate([E[up], E[lo]]),
            1.0 / c,
        )
        self._scale = (D, E, c)

    def _solve(self) -> RawResult:
        st = self.settings
        if self._sparse is not None:
            code, iters = self._sparse.run(float(st.eps_abs), float(st.eps_rel), st.max_iter_or(KKT_MAX_ITER))
            x, yE, s, z = self._sparse.answer
            return self._result(code, iters, x, yE, z)
        Ps, qs, Es, bs, Gs, hs, d_inv, e_inv, g_inv, c_inv = self._data
        n, me, mi = qs.size, bs.size, hs.size
        x, yE, s, z = np.zeros(n), np.zeros(me), np.zeros(mi), np.zeros(mi)
        code, iters = K.ipm_dense(
            Ps, qs, Es, bs, Gs, hs, d_inv, e_inv, g_inv, c_inv,
            float(st.eps_abs), float(st.eps_rel), st.max_iter_or(KKT_MAX_ITER), self._reg, self._reg,
            x, yE, s, z,
        )  # fmt: skip
        return self._result(code, iters, x, yE, z)

    def _result(self, code: int, iters: int, x: np.ndarray, yE: np.ndarray, z: np.ndarray) -> RawResult:
        """The unscaled answer in the canonical convention from the split iterate."""
        eq, up, lo = self._rows
        status = STATUS[code]
        if not status.ok:
            return RawResult(None, None, status, iters)
        D, E, c = self._scale
        y_s = np.zeros(self.qp.m)
        y_s[eq] = yE
        y_s[up] += z[: up.size]
        y_s[lo] -= z[up.size :]
        return RawResult(D * x, E * y_s / c, status, iters)

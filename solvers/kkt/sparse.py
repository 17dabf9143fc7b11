r"""The sparse linear algebra of solver ``kkt``: the interior-point method of
:func:`solvers.kkt._dense_kernels.ipm_dense` with its Newton systems factored sparse.

The method (Mehrotra's predictor-corrector on the split QP ``E x = b``, ``G x + s = h``,
``s >= 0``; CVXOPT's initial point; the stopping test on the unscaled residuals; the Farkas
and unbounded-ray certificates; the stall rule) is the dense kernel's, step for step; only
the linear algebra differs. Each Newton system is solved through the quasi-definite
matrix (Clarabel's form)::

    [P + rho I   E'        G'            ] [dx ]   [-r_d          ]
    [E           -delta I  0             ] [dyE] = [-r_e          ],   ds = -r_g - G dx,
    [G           0         -S/Z - delta I] [dz ]   [r_c / z - r_g ]

or, once that has lost a pivot, through the reduced one of the dense path::

    [P + G'WG + rho I   E'      ] [dx ]   [-r_d - G't]
    [E                  -delta I] [dyE] = [-r_e      ],   W = Z/S,  t = S^-1 (Z r_g - r_c).

Both patterns are fixed over the iterations; they are built once, and QDLDL (``qdldl``:
LDL' of a quasi-definite matrix, AMD ordering) analyses each on its first factorization
and refactors numerically after (per iteration the new diagonal, or ``G'WG`` as one
weighted sum over the precomputed terms of ``G'G``, is written into the matrix' ``data``;
one factorization serves the predictor and the corrector). The regularization ``rho``,
``delta`` is removed by iterative refinement on the unreduced Newton equations
(``P dx + E'dyE + G'dz = -r_d``, ``E dx = -r_e``, ``G dx + ds = -r_g``,
``Z ds + S dz = -r_c``) for as long as the largest residual shrinks, as in the dense path.

QDLDL does not pivot. A refined step that still misses its equations by more than
``ACCEPT`` (relative) means a lost pivot: the solve moves to the reduced matrix (its
``P + G'WG`` block is positive definite), and a step that misses there is taken again by
SuperLU (partial pivoting) of the same matrix, the better one kept.

Why (``benchmarks/kkt_sparse.py``; ``--factor`` times one refactorization):

* QDLDL refactors in 0.01-0.2 of SuperLU's (``splu``, which orders and analyses on every
  call) time on the Newton matrices of QSCTAP1, QSCTAP2, QSHIP04S, QSCSD6, the MHE window
  at N = 200 and a random QP of 1000 variables; CHOLMOD (scikit-sparse) would need the
  SuiteSparse system library for an LDL' that, on a quasi-definite matrix, is QDLDL's;
* the quasi-definite matrix is the sparser (QSHIP04S 0.3 ms against 32 ms for the reduced
  one, QSCTAP2 10 against 49 ms), but without the dynamic regularization the ``qdldl``
  package does not offer it loses pivots: alone, 8 of the Maros-Meszaros problems of
  100-2000 variables that Clarabel solves ended in NUMERICAL_ERROR; with the move to the
  reduced matrix every one of them is solved;
* below ``n + m = 300`` the compiled dense LU is faster (``solvers.kkt.dense.SPARSE_FROM``).
"""

from __future__ import annotations

import numpy as np
import qdldl
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from solvers.kkt import _sparse_kernels as K
from solvers.kkt._dense_kernels import (
    DUAL_INFEASIBLE,
    EPS_INFEASIBLE,
    EPS_SINGULAR,
    MAX_ITER,
    NUMERICAL_ERROR,
    PRIMAL_INFEASIBLE,
    REFINE_STEPS,
    SOLVED,
    SOLVED_INACCURATE,
    STALL_STEP,
    STEP_FRACTION,
)
from solvers.kkt.sparse_data import SplitQP

#: A refined Newton step must meet its equations to this (relative to the right-hand side)...
ACCEPT = 1e-9
#: ... or the matrix is factored again by a pivoting LU.


def _upper_csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, nk: int) -> tuple:  # type: ignore[type-arg]
    """The CSC matrix (zero values) of the pattern of the upper-triangle entries ``(rows,
    cols)`` plus the diagonal, the entries' values summed on it, and its sorted keys
    ``col * nk + row``."""
    rows = np.concatenate([rows, np.arange(nk)]).astype(np.int64)
    cols = np.concatenate([cols, np.arange(nk)]).astype(np.int64)
    keys = rows + nk * cols
    pattern = np.unique(keys)
    indptr = np.zeros(nk + 1, np.int64)
    np.cumsum(np.bincount(pattern // nk, minlength=nk), out=indptr[1:])
    K = sp.csc_matrix((np.zeros(pattern.size), pattern % nk, indptr), shape=(nk, nk))
    vals = np.concatenate([vals, np.zeros(nk)])
    base = np.bincount(np.searchsorted(pattern, keys), weights=vals, minlength=pattern.size).astype(float)
    return K, base, pattern


class _QDLDL:
    """A matrix ``K`` (upper CSC) factored by QDLDL: symbolic analysis on the first
    factorization, numeric refactorization after; or, with ``pivoting``, by SuperLU."""

    K: sp.csc_matrix
    solver: qdldl.Solver | None = None
    _lu: object = None

    def _refactor(self, pivoting: bool) -> bool:
        self._lu = None
        try:
            if pivoting:
                self._lu = sla.splu((self.K + sp.triu(self.K, 1, format="csc").T).tocsc())
            elif self.solver is None:
                self.solver = qdldl.Solver(self.K, upper=True)
            else:
                self.solver.update(self.K, upper=True)
        except (ValueError, RuntimeError):
            return False
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        if self._lu is not None:
            return self._lu.solve(rhs)  # type: ignore[attr-defined, no-any-return]
        assert self.solver is not None
        return self.solver.solve(rhs)


class UnreducedKKT(_QDLDL):
    """The quasi-definite matrix ``[[P + rho I, E', G'], [E, -delta I, 0], [G, 0, -S/Z -
    delta I]]`` (Clarabel's form; sparser than the reduced one), factored by QDLDL."""

    def __init__(self, d: SplitQP, rho: float, delta: float) -> None:
        n, me, mi = d.q.size, d.b.size, d.h.size
        self.n, self.me, self.mi = n, me, mi
        Pc, Ec, Gc = d.P.tocoo(), d.E.tocoo(), d.G.tocoo()
        up = Pc.row <= Pc.col
        rows = np.concatenate([Pc.row[up], Ec.col, Gc.col])
        cols = np.concatenate([Pc.col[up], n + Ec.row, n + me + Gc.row])
        self.K, self.base, _ = _upper_csc(
            rows, cols, np.concatenate([Pc.data[up], Ec.data, Gc.data]), n + me + mi
        )
        diag = self.K.indptr[1:] - 1  # upper triangle, sorted rows: the diagonal is last
        self.base[diag[:n]] += rho
        self.base[diag[n:]] -= delta
        self.diag_z = diag[n + me :]

    def factor(self, W: np.ndarray) -> bool:
        """Refactor with ``-S/Z - delta I`` as the inequality block."""
        self.K.data[:] = self.base
        self.K.data[self.diag_z] -= 1.0 / W
        return self._refactor(False)


class ReducedKKT(_QDLDL):
    """The reduced Newton matrix of the module docstring, factored by QDLDL.

    The pattern (upper triangle of ``P``, ``G'G``, ``E'`` and every diagonal entry) is
    built and analysed once; :meth:`factor` writes ``P + G'WG + rho I`` into the
    matrix' ``data`` (one weighted sum over the precomputed terms of ``G'G``) and
    refactors numerically.
    """

    def __init__(self, d: SplitQP, rho: float, delta: float) -> None:
        n, me, mi = d.q.size, d.b.size, d.h.size
        self.n, self.me, self.mi = n, me, mi
        nk = n + me
        G = d.G.tocsr()
        G.sort_indices()
        gi, gj, self.g_row, self.g_val = K.gram_terms(G.indptr, G.indices, G.data)
        Pc, Ec = d.P.tocoo(), d.E.tocoo()
        up = Pc.row <= Pc.col
        rows = np.concatenate([Pc.row[up], Ec.col, gi])
        cols = np.concatenate([Pc.col[up], n + Ec.row, gj])
        vals = np.concatenate([Pc.data[up], Ec.data, np.zeros(gi.size)])
        self.K, self.base, keys = _upper_csc(rows, cols, vals, nk)
        diag = self.K.indptr[1:] - 1
        self.base[diag[:n]] += rho
        self.base[diag[n:]] -= delta
        self.g_pos = np.searchsorted(keys, gi + nk * gj)

    def factor(self, W: np.ndarray, pivoting: bool = False) -> bool:
        """Refactor with ``W = Z/S`` (by QDLDL, or with ``pivoting`` by SuperLU); False when
        the factorization breaks down."""
        gram = np.bincount(self.g_pos, weights=self.g_val * W[self.g_row], minlength=self.base.size)
        self.K.data[:] = self.base + gram
        return self._refactor(pivoting)


class _CSR:
    """A CSR matrix whose product with a vector is one compiled call (scipy's ``@`` costs
    more in its Python layer than the product itself at these sizes)."""

    def __init__(self, M: sp.spmatrix) -> None:
        M = sp.csr_matrix(M)
        self.indptr, self.indices, self.data = M.indptr, M.indices, M.data.astype(float)

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return K.csr_mv(self.indptr, self.indices, self.data, x)  # type: ignore[no-any-return]


def _inf(v: np.ndarray) -> float:
    return float(np.max(np.abs(v), initial=0.0))


class SparseIPM:
    """:func:`solvers.kkt._dense_kernels.ipm_dense` on a :class:`SplitQP` with sparse
    matrices, the Newton systems factored by :class:`UnreducedKKT`, after a lost pivot by
    :class:`ReducedKKT` (see the module docstring)."""

    def __init__(self, d: SplitQP, rho: float, delta: float) -> None:
        self.d = d
        self.P = _CSR(d.P)
        self.E, self.ET = _CSR(d.E), _CSR(d.E.T)
        self.G, self.GT = _CSR(d.G), _CSR(d.G.T)
        self.kkt = UnreducedKKT(d, rho, delta)
        self.reduced: ReducedKKT | None = None  # built on the first lost pivot
        self._reg = (rho, delta)
        self._miss = 0.0
        self._eps = (0.0, 0.0)
        self._answer: tuple[np.ndarray, ...] = ()

    # -- linear algebra -------------------------------------------------------------------

    def _kkt_solve(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g, r_c) -> tuple:  # type: ignore[no-untyped-def]
        """One solve of the Newton system through the current factor: ``(dx, dyE, dz, ds)``."""
        n, me = self.kkt.n, self.kkt.me
        if self.reduced is None:
            v = self.kkt.solve(np.concatenate([-r_d, -r_e, r_c / z - r_g]))
            dx = v[:n]
            return dx, v[n : n + me], v[n + me :], -r_g - self.G @ dx
        t = (z * r_g - r_c) / s  # S^-1 (Z r_g - r_c)
        v = self.reduced.solve(np.concatenate([-r_d - self.GT @ t, -r_e]))
        dx = v[:n]
        Gdx = self.G @ dx
        return dx, v[n:], (z / s) * Gdx + t, -r_g - Gdx

    def _factored_newton(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g, r_c) -> tuple | None:  # type: ignore[no-untyped-def]
        """Factor at ``W = Z/S`` and take the (predictor) Newton step. QDLDL does not pivot:
        when the refined step still misses its equations by more than ``ACCEPT``
        (relative), a pivot was lost, and the step is taken again through the reduced
        matrix (from then on), then by a pivoting LU (SuperLU) of it, keeping the better.
        None when a factorization fails."""
        W = z / s
        scale = ACCEPT * max(1.0, _inf(r_d), _inf(r_e), _inf(r_g), _inf(r_c))
        if self.reduced is None:
            if self.kkt.factor(W):
                step = self._newton(s, z, r_d, r_e, r_g, r_c)
                if self._miss <= scale:
                    return step
            self.reduced = ReducedKKT(self.d, *self._reg)
        if not self.reduced.factor(W):
            return None
        step = self._newton(s, z, r_d, r_e, r_g, r_c)
        if self._miss <= scale:
            return step
        first, miss = step, self._miss
        if not self.reduced.factor(W, pivoting=True):
            return None
        step = self._newton(s, z, r_d, r_e, r_g, r_c)
        if self._miss > miss:  # keep the better (and QDLDL's factor for the corrector)
            self.reduced.factor(W)
            step, self._miss = first, miss
        return step

    def _predictor_corrector(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g) -> tuple | None:  # type: ignore[no-untyped-def]
        """Mehrotra's corrected step on one factorization (None when it fails). A corrector
        that misses its equations by more than ``ACCEPT`` on the quasi-definite matrix
        moves the solve to the reduced one, and the step is taken again there."""
        while True:
            pred = self._factored_newton(s, z, r_d, r_e, r_g, s * z)
            if pred is None:
                return None
            _, _, dz, ds = pred
            mu = (s @ z) / s.size
            a_aff = min(_max_step(s, ds), _max_step(z, dz))
            sigma = min(max((((s + a_aff * ds) @ (z + a_aff * dz)) / s.size / mu) ** 3, 0.0), 1.0)
            r_c = s * z + ds * dz - sigma * mu
            step = self._newton(s, z, r_d, r_e, r_g, r_c)
            scale = ACCEPT * max(1.0, _inf(r_d), _inf(r_e), _inf(r_g), _inf(r_c))
            if self.reduced is not None or self._miss <= scale:
                return step
            self.reduced = ReducedKKT(self.d, *self._reg)

    def _newton(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g, r_c) -> tuple:  # type: ignore[no-untyped-def]
        """Newton step for residuals ``(r_d, r_e, r_g, r_c)``, refined on the unreduced
        equations for as long as the largest residual shrinks (the last residual in
        ``_miss``)."""
        step = self._kkt_solve(s, z, r_d, r_e, r_g, r_c)
        f = self._newton_residuals(s, z, r_d, r_e, r_g, r_c, step)
        fn = max(_inf(v) for v in f)
        tiny = 1e-15 * max(1.0, _inf(r_d), _inf(r_e), _inf(r_g), _inf(r_c))
        for _ in range(REFINE_STEPS):
            if fn <= tiny:
                break
            corr = self._kkt_solve(s, z, *f)
            new = tuple(a + b for a, b in zip(step, corr, strict=True))
            f_new = self._newton_residuals(s, z, r_d, r_e, r_g, r_c, new)
            fn_new = max(_inf(v) for v in f_new)
            if not fn_new < fn:
                break
            step, f, fn = new, f_new, fn_new
        self._miss = fn
        return step

    def _newton_residuals(self, s, z, r_d, r_e, r_g, r_c, step) -> tuple:  # type: ignore[no-untyped-def]
        dx, dy, dz, ds = step
        return (
            r_d + self.P @ dx + self.ET @ dy + self.GT @ dz,
            r_e + self.E @ dx,
            r_g + self.G @ dx + ds,
            r_c + z * ds + s * dz,
        )

    # -- the method -----------------------------------------------------------------------

    def initial_point(self) -> tuple[np.ndarray, ...] | int:
        """CVXOPT's initial point ``(x, yE, s, z)``, or a status code when it ends the solve
        (the equality-only case, whose one solve is the answer), or NUMERICAL_ERROR."""
        d, mi = self.d, self.kkt.mi
        # min 1/2x'Px + q'x + 1/2||Gx - h||^2 s.t. Ex = b, as a Newton step from 0 with s = z = 1
        one = np.ones(mi)
        step = self._factored_newton(one, one, d.q, -d.b, -d.h, np.zeros(mi))
        if step is None:
            return NUMERICAL_ERROR
        x, yE, z, _ = step
        if mi == 0:
            return self._equality_only(x, yE)
        s = -(d.G @ x - d.h)
        z = -s.copy()
        a_p = -np.min(s)
        if a_p >= 0.0:
            s += 1.0 + a_p
        a_d = -np.min(z)
        if a_d >= 0.0:
            z += 1.0 + a_d
        # the shifts aim at min 1; with huge bounds (|h| ~ 1e17) rounding can leave a 0
        s[s <= 0.0] = 1.0
        z[z <= 0.0] = 1.0
        return x, yE, s, z

    def _equality_only(self, x: np.ndarray, yE: np.ndarray) -> int:
        """Status of the one KKT solve of an equality-only problem (``x, yE`` kept)."""
        d = self.d
        self._answer = (x, yE, np.zeros(0), np.zeros(0))
        r_d = self.P @ x + d.q + self.ET @ yE
        r_e = self.E @ x - d.b
        pres, dres = _inf(d.e_inv * r_e), _inf(d.d_inv * r_d)
        p_scale = max(_inf(d.e_inv * (self.E @ x)), _inf(d.e_inv * d.b))
        d_scale = max(_inf(d.d_inv * (self.P @ x)), _inf(d.d_inv * d.q), _inf(d.d_inv * (self.ET @ yE)))
        if not (np.isfinite(pres) and np.isfinite(dres)):
            return NUMERICAL_ERROR
        p_ok = pres <= self._eps[0] + self._eps[1] * p_scale
        d_ok = dres <= self._eps[0] + self._eps[1] * d_scale
        if p_ok and d_ok:
            return SOLVED
        xn = _inf(x)
        if xn > 0.0:
            v = x / xn
            if (
                d.q @ v < -EPS_SINGULAR
                and _inf(self.P @ v) <= EPS_SINGULAR
                and _inf(self.E @ v) <= EPS_SINGULAR
            ):
                return DUAL_INFEASIBLE
        yn = _inf(yE)
        if yn > 0.0 and _inf(self.ET @ yE) / yn <= EPS_SINGULAR and (d.b @ yE) / yn < -EPS_SINGULAR:
            return PRIMAL_INFEASIBLE
        return DUAL_INFEASIBLE if p_ok else PRIMAL_INFEASIBLE

    def run(self, eps_abs: float, eps_rel: float, max_iter: int) -> tuple[int, int]:
        """The interior-point method; returns ``(status, iterations)``, the iterate in
        :attr:`answer` ``(x, yE, s, z)``."""
        self._eps = (eps_abs, eps_rel)
        start = self.initial_point()
        if isinstance(start, int):
            return start, (0 if start == NUMERICAL_ERROR else 1)
        x, yE, s, z = start
        self._answer = start
        stalls = 0
        for it in range(max_iter):
            code, inaccurate, res = self._check(x, yE, s, z)
            if code >= 0:
                return code, it
            r_d, r_e, r_g, dres_bad = res
            step = self._predictor_corrector(s, z, r_d, r_e, r_g)
            if step is None:
                return (SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR), it
            dx, dy, dz, ds = step
            if dres_bad and (self._unbounded(dx) or self._unbounded(x)):
                return DUAL_INFEASIBLE, it
            alpha = min(1.0, STEP_FRACTION * min(_max_step(s, ds), _max_step(z, dz)))
            if alpha < STALL_STEP:
                stalls += 1
                if stalls >= 3:
                    return (SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR), it
            else:
                stalls = 0
            x, yE, z, s = x + alpha * dx, yE + alpha * dy, z + alpha * dz, s + alpha * ds
            self._answer = (x, yE, s, z)
        return MAX_ITER, max_iter

    @property
    def answer(self) -> tuple[np.ndarray, ...]:
        """The last iterate ``(x, yE, s, z)`` of the scaled split problem."""
        return self._answer

    def _check(self, x, yE, s, z) -> tuple[int, bool, tuple]:  # type: ignore[no-untyped-def]
        """Stopping test and primal certificate: ``(status or -1, inaccurate, residuals)``."""
        d = self.d
        eps_abs, eps_rel = self._eps
        Px = self.P @ x
        Ay = self.ET @ yE + self.GT @ z
        Ex, Gx = self.E @ x, self.G @ x
        r_d, r_e, r_g = Px + d.q + Ay, Ex - d.b, Gx + s - d.h
        pres = max(_inf(d.e_inv * r_e), _inf(d.g_inv * r_g))
        dres = _inf(d.d_inv * r_d)
        gap = d.c_inv * (s @ z)
        pobj = d.c_inv * (0.5 * (x @ Px) + d.q @ x)
        dobj = d.c_inv * (-0.5 * (x @ Px) - d.b @ yE - d.h @ z)
        p_scale = max(_inf(d.e_inv * Ex), _inf(d.e_inv * d.b), _inf(d.g_inv * Gx), _inf(d.g_inv * d.h))
        d_scale = max(_inf(d.d_inv * Px), _inf(d.d_inv * d.q), _inf(d.d_inv * Ay))
        o_scale = max(1.0, min(abs(pobj), abs(dobj)))
        res = (r_d, r_e, r_g, dres > eps_abs + eps_rel * d_scale)
        if not (np.isfinite(pres) and np.isfinite(dres) and np.isfinite(gap)):
            return NUMERICAL_ERROR, False, res
        p_bad = pres > eps_abs + eps_rel * p_scale
        if not p_bad and not res[3] and gap <= eps_abs + eps_rel * o_scale:
            return SOLVED, False, res
        lo_abs = np.sqrt(eps_abs) if eps_abs > 0 else 1e-5
        lo_rel = np.sqrt(eps_rel) if eps_rel > 0 else 1e-5
        inaccurate = bool(
            pres <= lo_abs + lo_rel * p_scale
            and dres <= lo_abs + lo_rel * d_scale
            and gap <= lo_abs + lo_rel * o_scale
        )
        ynorm = max(_inf(yE), _inf(z))
        if ynorm > 0.0 and p_bad:
            if _inf(Ay) / ynorm <= EPS_INFEASIBLE and (d.b @ yE + d.h @ z) / ynorm < -EPS_INFEASIBLE:
                return PRIMAL_INFEASIBLE, inaccurate, res
        return -1, inaccurate, res

    def _unbounded(self, v: np.ndarray) -> bool:
        """Is ``v`` (normalized) a ray of unbounded descent (the dual certificate)?"""
        vn = _inf(v)
        if not vn > 0.0:
            return False
        u = v / vn
        d = self.d
        return bool(
            d.q @ u < -EPS_INFEASIBLE
            and _inf(self.P @ u) <= EPS_INFEASIBLE
            and _inf(self.E @ u) <= EPS_INFEASIBLE
            and np.max(self.G @ u, initial=-np.inf) <= EPS_INFEASIBLE
        )


def _max_step(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0``."""
    neg = dv < 0.0
    if not neg.any():
        return 1.0
    return float(min(1.0, np.min(-v[neg] / dv[neg])))

r"""The sparse linear algebra of solver ``kkt``: the interior-point method of
:func:`solvers.kkt._dense_kernels.ipm_dense` with its Newton systems factored sparse.

The method (Mehrotra's predictor-corrector on the split QP ``E x = b``, ``G x + s = h``,
``s >= 0``; CVXOPT's initial point; the stopping test on the unscaled residuals; the Farkas
and unbounded-ray certificates; the stall rule) is the dense kernel's, step for step; only
the linear algebra differs. Each Newton system is reduced as in the dense path to::

    [P + G'WG + rho I   E'      ] [dx ]   [-r_d - G't]
    [E                  -delta I] [dyE] = [-r_e      ],   W = Z/S,  t = S^-1 (Z r_g - r_c),

whose pattern (``P``, ``G'G``, ``E'``, the diagonal) does not change over the iterations.
It is factored by QDLDL (``qdldl``: LDL' of a quasi-definite matrix with AMD ordering,
symbolic analysis on the first factorization, numeric refactorization after): per
iteration the new ``G'WG`` is one weighted sum over the precomputed terms of ``G'G``
written into the matrix' ``data`` array, then one refactorization serves the predictor
and the corrector. The regularization is removed by iterative refinement on the
unreduced Newton equations (``P dx + E'dyE + G'dz = -r_d``, ``E dx = -r_e``,
``G dx + ds = -r_g``, ``Z ds + S dz = -r_c``) for as long as the largest residual shrinks,
as in the dense path. QDLDL does not pivot: when the refined predictor still misses its
equations by more than ``ACCEPT`` (relative), the same matrix is factored by scipy's
SuperLU (partial pivoting) and the better step kept (on the Maros-Meszaros set that
happens in the last iterations of the hard problems only).

Why QDLDL, the reduced matrix and the switch (``benchmarks/kkt_sparse.py``):

* one refactorization by QDLDL takes 0.01-0.07 of the time of SuperLU (``splu``, which
  orders and analyses on every call) on the Newton matrices of QSCTAP1, QSHIP04S, QSCSD6
  and the MHE window at N = 200 (``--factor``); CHOLMOD (scikit-sparse) would need the
  SuiteSparse system library for an LDL' that, on a quasi-definite matrix, is QDLDL's;
* the unreduced quasi-definite matrix (``[[P, E', G'], [E, -delta, 0], [G, 0, -S/Z]]``,
  Clarabel's form) lost pivots without the dynamic regularization that the ``qdldl``
  package does not offer: 8 of the Maros-Meszaros problems of 100-2000 variables that
  Clarabel solves ended in NUMERICAL_ERROR; the reduced one solves all of them;
* below ``n + m = 300`` the compiled dense LU is faster (``solvers.kkt.dense.SPARSE_FROM``).
"""

from __future__ import annotations

from dataclasses import dataclass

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
from solvers.problem import QP

#: A refined Newton step must meet its equations to this (relative to the right-hand side)...
ACCEPT = 1e-9
#: ... or the matrix is factored again by a pivoting LU.
#: Scaling factors are clipped to [1/SCALE_LIMIT, SCALE_LIMIT] per pass (as in ``dense.py``).
SCALE_LIMIT = 1e4


def ruiz_scaling_sparse(
    P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`solvers.kkt.dense.ruiz_scaling` on sparse ``P`` (full, symmetric) and ``A``."""
    n = q.size
    P, A = P.tocsc(), A.tocsc()
    Px = P.data.astype(float)
    D, E = K.ruiz_passes(P.indptr, P.indices, Px, A.indptr, A.indices, A.data.astype(float),
                        A.shape[0], iterations, SCALE_LIMIT)  # fmt: skip
    if iterations == 0:
        return D, E, 1.0
    colmax = np.zeros(n)
    cols = np.repeat(np.arange(n), np.diff(P.indptr))
    np.maximum.at(colmax, cols, np.abs(Px))
    p_norm = float(np.mean(colmax)) if n else 0.0
    q_norm = float(np.abs(D * q).max(initial=0.0))
    scale = max(p_norm, q_norm)
    c = 1.0 / scale if scale > 0 else 1.0
    return D, E, float(np.clip(c, 1.0 / SCALE_LIMIT, SCALE_LIMIT))


@dataclass
class SplitQP:
    """The scaled split problem and the maps of its residuals to the unscaled ones (see
    :func:`solvers.kkt._dense_kernels.ipm_dense` for the meaning of each field)."""

    P: sp.csr_matrix
    q: np.ndarray
    E: sp.csr_matrix
    b: np.ndarray
    G: sp.csr_matrix
    h: np.ndarray
    d_inv: np.ndarray
    e_inv: np.ndarray
    g_inv: np.ndarray
    c_inv: float


class ReducedKKT:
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
        upper = Pc.row <= Pc.col
        # the entries of P (upper), E' and the diagonal; keys col * nk + row sort as CSC does
        rows = np.concatenate([Pc.row[upper], Ec.col, np.arange(nk)]).astype(np.int64)
        cols = np.concatenate([Pc.col[upper], n + Ec.row, np.arange(nk)]).astype(np.int64)
        vals = np.concatenate([Pc.data[upper], Ec.data, np.zeros(nk)])
        g_keys = gi + nk * gj
        keys = np.unique(np.concatenate([rows + nk * cols, g_keys]))
        indptr = np.zeros(nk + 1, np.int64)
        np.cumsum(np.bincount(keys // nk, minlength=nk), out=indptr[1:])
        self.K = sp.csc_matrix((np.zeros(keys.size), keys % nk, indptr), shape=(nk, nk))
        base: np.ndarray = np.bincount(
            np.searchsorted(keys, rows + nk * cols), weights=vals, minlength=keys.size
        ).astype(float)
        diag = indptr[1:] - 1  # upper triangle, sorted rows: the diagonal is last
        base[diag[:n]] += rho
        base[diag[n:]] -= delta
        self.base = base
        self.diag, self.rho, self.delta = diag, rho, delta
        self.g_pos = np.searchsorted(keys, g_keys)
        self.solver: qdldl.Solver | None = None

    def factor(self, W: np.ndarray, pivoting: bool = False) -> bool:
        """Refactor with ``W = Z/S`` (by QDLDL, or with ``pivoting`` by SuperLU); False when
        the factorization breaks down."""
        data = self.K.data
        data[:] = self.base + np.bincount(
            self.g_pos, weights=self.g_val * W[self.g_row], minlength=self.base.size
        )
        self._lu = None
        try:
            if pivoting:
                full = (self.K + sp.triu(self.K, 1, format="csc").T).tocsc()
                self._lu = sla.splu(full)
            elif self.solver is None:
                self.solver = qdldl.Solver(self.K, upper=True)
            else:
                self.solver.update(self.K, upper=True)
        except (ValueError, RuntimeError):
            return False
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        if self._lu is not None:
            return self._lu.solve(rhs)
        assert self.solver is not None
        return self.solver.solve(rhs)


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
    matrices and the Newton systems factored by :class:`ReducedKKT`."""

    def __init__(self, d: SplitQP, rho: float, delta: float) -> None:
        self.d = d
        self.P = _CSR(d.P)
        self.E, self.ET = _CSR(d.E), _CSR(d.E.T)
        self.G, self.GT = _CSR(d.G), _CSR(d.G.T)
        self.kkt = ReducedKKT(d, rho, delta)
        self._miss = 0.0
        self._eps = (0.0, 0.0)
        self._answer: tuple[np.ndarray, ...] = ()

    # -- linear algebra -------------------------------------------------------------------

    def _kkt_solve(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g, r_c) -> tuple:  # type: ignore[no-untyped-def]
        """One solve of the Newton system through the reduced factor: ``(dx, dyE, dz, ds)``."""
        n = self.kkt.n
        t = (z * r_g - r_c) / s  # S^-1 (Z r_g - r_c)
        v = self.kkt.solve(np.concatenate([-r_d - self.GT @ t, -r_e]))
        dx = v[:n]
        Gdx = self.G @ dx
        return dx, v[n:], (z / s) * Gdx + t, -r_g - Gdx

    def _factored_newton(self, s: np.ndarray, z: np.ndarray, r_d, r_e, r_g, r_c) -> tuple | None:  # type: ignore[no-untyped-def]
        """Factor at ``W = Z/S`` and take the (predictor) Newton step. When the refined step
        still misses its equations by more than ``ACCEPT`` (relative), QDLDL (which does not
        pivot) has lost a pivot: the step is taken again with a pivoting LU (SuperLU) of the
        same matrix, and the better of the two kept. None when a factorization fails."""
        W = z / s
        scale = max(1.0, _inf(r_d), _inf(r_e), _inf(r_g), _inf(r_c))
        if not self.kkt.factor(W):
            return None
        step = self._newton(s, z, r_d, r_e, r_g, r_c)
        if self._miss <= ACCEPT * scale:
            return step
        first, miss = step, self._miss
        if not self.kkt.factor(W, pivoting=True):
            return None
        step = self._newton(s, z, r_d, r_e, r_g, r_c)
        if self._miss > miss:  # keep the better (and QDLDL's factor for the corrector)
            self.kkt.factor(W)
            step, self._miss = first, miss
        return step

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
        if not self.kkt.factor(np.ones(mi)):
            return NUMERICAL_ERROR
        # min 1/2x'Px + q'x + 1/2||Gx - h||^2 s.t. Ex = b, as a Newton step from 0 with s = z = 1
        one = np.ones(mi)
        x, yE, z, _ = self._newton(one, one, d.q, -d.b, -d.h, np.zeros(mi))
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
            pred = self._factored_newton(s, z, r_d, r_e, r_g, s * z)
            if pred is None:
                return (SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR), it
            mi = s.size
            mu = (s @ z) / mi
            dx, dy, dz, ds = pred
            a_aff = min(_max_step(s, ds), _max_step(z, dz))
            sigma = min(max((((s + a_aff * ds) @ (z + a_aff * dz)) / mi / mu) ** 3, 0.0), 1.0)
            r_c = s * z + ds * dz - sigma * mu
            dx, dy, dz, ds = self._newton(s, z, r_d, r_e, r_g, r_c)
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


def split_scaled(
    qp: QP, iterations: int
) -> tuple[SplitQP, tuple[np.ndarray, ...], tuple[np.ndarray, np.ndarray, float]]:
    """The scaled split problem of ``qp`` (as ``dense.py`` builds it, sparse), its row sets
    ``(eq, up, lo)`` and the scaling ``(D, E, c)``."""
    n, m = qp.n, qp.m
    D, E, c = ruiz_scaling_sparse(qp.P, qp.q, qp.A, iterations)
    Pc = qp.P.tocoo()
    Ps = sp.csr_matrix((c * D[Pc.row] * Pc.data * D[Pc.col], (Pc.row, Pc.col)), shape=(n, n))
    is_eq = qp.l == qp.u
    is_up = np.isfinite(qp.u) & ~is_eq
    is_lo = np.isfinite(qp.l) & ~is_eq
    eq, up, lo = np.flatnonzero(is_eq), np.flatnonzero(is_up), np.flatnonzero(is_lo)
    # position of a row in E, among G's upper rows, among G's lower rows
    at_eq, at_up, at_lo = np.zeros(m, np.int64), np.zeros(m, np.int64), np.zeros(m, np.int64)
    at_eq[eq], at_up[up], at_lo[lo] = np.arange(eq.size), np.arange(up.size), np.arange(lo.size)
    Ac = qp.A.tocoo()
    v = E[Ac.row] * Ac.data * D[Ac.col]
    ke, ku, kl = is_eq[Ac.row], is_up[Ac.row], is_lo[Ac.row]
    Es = sp.csr_matrix((v[ke], (at_eq[Ac.row[ke]], Ac.col[ke])), shape=(eq.size, n))
    g_rows = np.concatenate([at_up[Ac.row[ku]], up.size + at_lo[Ac.row[kl]]])
    g_cols = np.concatenate([Ac.col[ku], Ac.col[kl]])
    Gs = sp.csr_matrix((np.concatenate([v[ku], -v[kl]]), (g_rows, g_cols)), shape=(up.size + lo.size, n))
    ls, us = E * qp.l, E * qp.u
    split = SplitQP(
        P=Ps,
        q=c * D * qp.q,
        E=Es,
        b=ls[eq],
        G=Gs,
        h=np.concatenate([us[up], -ls[lo]]),
        d_inv=1.0 / (c * D),
        e_inv=1.0 / E[eq],
        g_inv=1.0 / np.concatenate([E[up], E[lo]]),
        c_inv=1.0 / c,
    )
    return split, (eq, up, lo), (D, E, c)

r"""Numba kernels of the dense primal-dual interior-point method (solver ``kkt``).

The problem handed to :func:`ipm_dense` is the split form of the canonical QP::

    minimize 1/2 x'Px + q'x   s.t.   E x = b   (multiplier yE, free)
                                     G x + s = h,  s >= 0   (multiplier z >= 0)

(``G`` stacks the finite upper rows ``A_i`` and the negated finite lower rows ``-A_i``).
Each Newton system of Mehrotra's predictor-corrector method is reduced by eliminating
``ds`` and ``dz`` to::

    [P + G' W G + rho I   E'      ] [dx ]   [rhs_x]
    [E                    -delta I] [dyE] = [rhs_y],     W = diag(z / s),

factored by LU with partial pivoting (our own, so the factor is reused for the predictor
and the corrector) and solved with iterative refinement against the unregularized
matrix (``rho = delta = 0``), which makes redundant equality rows and singular ``P``
harmless.

That refinement measures residuals on the reduced matrix, whose entries grow like
``max W ~ 1/mu`` near the optimum, so its rounding error (about ``eps |G'WG| |dx|``) ends
up in the dual residual ``P dx + E'dyE + G'dz + r_d`` of the step and keeps it above
tight tolerances. The step is therefore refined once more on the unreduced Newton
equations (residuals of ``P dx + E'dyE + G'dz = -r_d``, ``E dx = -r_e``,
``G dx + ds = -r_g``, ``Z ds + S dz = -r_c``, which contain no ``W``), each correction
solved with the same factor, for as long as the largest residual shrinks.

Status codes returned by the kernels (mapped to ``SolveStatus`` in ``dense.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

SOLVED = 0
SOLVED_INACCURATE = 1
PRIMAL_INFEASIBLE = 2
DUAL_INFEASIBLE = 3
MAX_ITER = 4
NUMERICAL_ERROR = 5

#: Fraction of the step to the boundary taken by the corrector.
STEP_FRACTION = 0.99
#: Refinement steps per solve (stops early when the residual stops shrinking).
REFINE_STEPS = 8
#: Infeasibility certificates are accepted at this normalized tolerance.
EPS_INFEASIBLE = 1e-8
#: Certificate tolerance of the equality-only case, read off one regularized solve
#: (the run-off is about 1 / regularization, not the many iterations of the loop).
EPS_SINGULAR = 1e-6
#: A solve that stalls with residuals below sqrt of the tolerances is "inaccurate".
STALL_STEP = 1e-10

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def lu_factor(M: np.ndarray, piv: np.ndarray) -> bool:
    """In-place LU with partial pivoting, ``M[piv] = L U``; False on a zero pivot."""
    n = M.shape[0]
    for k in range(n):
        p = k
        big = abs(M[k, k])
        for i in range(k + 1, n):
            v = abs(M[i, k])
            if v > big:
                big = v
                p = i
        piv[k] = p
        if big == 0.0 or not np.isfinite(big):
            return False
        if p != k:
            for j in range(n):
                t = M[k, j]
                M[k, j] = M[p, j]
                M[p, j] = t
        inv = 1.0 / M[k, k]
        for i in range(k + 1, n):
            M[i, k] *= inv
            f = M[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    M[i, j] -= f * M[k, j]
    return True


@_jit
def lu_solve(LU: np.ndarray, piv: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve with a factor from :func:`lu_factor` (returns a new vector)."""
    n = LU.shape[0]
    x = b.copy()
    for k in range(n):
        p = piv[k]
        if p != k:
            t = x[k]
            x[k] = x[p]
            x[p] = t
    for i in range(n):
        acc = x[i]
        for j in range(i):
            acc -= LU[i, j] * x[j]
        x[i] = acc
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, n):
            acc -= LU[i, j] * x[j]
        x[i] = acc / LU[i, i]
    return x


@_jit
def _norm_inf(v: np.ndarray) -> float:
    out = 0.0
    for i in range(v.size):
        a = abs(v[i])
        if a > out:
            out = a
    return out


@_jit
def _solve_refined(K0: np.ndarray, LU: np.ndarray, piv: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``K0 v = rhs`` with the factor of the regularized matrix and refinement."""
    v = lu_solve(LU, piv, rhs)
    res = rhs - K0 @ v
    rn = _norm_inf(res)
    for _ in range(REFINE_STEPS):
        if rn <= 1e-14 * (1.0 + _norm_inf(rhs)):
            break
        dv = lu_solve(LU, piv, res)
        v_new = v + dv
        res_new = rhs - K0 @ v_new
        rn_new = _norm_inf(res_new)
        if not rn_new < rn:
            break
        v = v_new
        res = res_new
        rn = rn_new
    return v


@_jit
def _max_step(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0``."""
    a = 1.0
    for i in range(v.size):
        if dv[i] < 0.0:
            t = -v[i] / dv[i]
            if t < a:
                a = t
    return a


@_jit
def _build_reduced(P: np.ndarray, E: np.ndarray, G: np.ndarray, W: np.ndarray, K0: np.ndarray) -> None:
    """``K0 = [[P + G'WG, E'], [E, 0]]`` in place."""
    n = P.shape[0]
    me = E.shape[0]
    mi = G.shape[0]
    for i in range(n):
        for j in range(n):
            K0[i, j] = P[i, j]
    for r in range(mi):
        wr = W[r]
        if wr == 0.0:
            continue
        for i in range(n):
            gi = G[r, i]
            if gi == 0.0:
                continue
            f = wr * gi
            for j in range(n):
                K0[i, j] += f * G[r, j]
    for a in range(me):
        for j in range(n):
            K0[n + a, j] = E[a, j]
            K0[j, n + a] = E[a, j]
        for c in range(me):
            K0[n + a, n + c] = 0.0


@_jit
def _factor(K0: np.ndarray, n: int, rho: float, delta: float, LU: np.ndarray, piv: np.ndarray) -> bool:
    LU[:, :] = K0
    for i in range(n):
        LU[i, i] += rho
    for i in range(n, K0.shape[0]):
        LU[i, i] -= delta
    return lu_factor(LU, piv)


@_jit
def _reduced_step(
    K0: np.ndarray,
    LU: np.ndarray,
    piv: np.ndarray,
    G: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    r_d: np.ndarray,
    r_e: np.ndarray,
    r_g: np.ndarray,
    r_c: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One solve of the Newton system through the reduced matrix: ``(dx, dyE, dz, ds)``."""
    n = r_d.size
    me = r_e.size
    t = (z * r_g - r_c) / s  # S^-1 (Z r_g - r_c)
    rhs = np.empty(n + me)
    rhs[:n] = -r_d - G.T @ t
    rhs[n:] = -r_e
    v = _solve_refined(K0, LU, piv, rhs)
    dx = v[:n].copy()
    dyE = v[n:].copy()
    Gdx = G @ dx
    dz = (z / s) * Gdx + t
    ds = -r_g - Gdx
    return dx, dyE, dz, ds


@_jit
def _newton(
    K0: np.ndarray,
    LU: np.ndarray,
    piv: np.ndarray,
    P: np.ndarray,
    G: np.ndarray,
    E: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
    r_d: np.ndarray,
    r_e: np.ndarray,
    r_g: np.ndarray,
    r_c: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Newton step for residuals ``(r_d, r_e, r_g, r_c)``: returns ``(dx, dyE, dz, ds)``.

    The step solves ``P dx + E'dyE + G'dz = -r_d``, ``E dx = -r_e``, ``G dx + ds = -r_g``,
    ``Z ds + S dz = -r_c``, refined on these unreduced equations (see the module docstring).
    """
    dx, dyE, dz, ds = _reduced_step(K0, LU, piv, G, s, z, r_d, r_e, r_g, r_c)
    f_d = r_d + P @ dx + E.T @ dyE + G.T @ dz
    f_e = r_e + E @ dx
    f_g = r_g + G @ dx + ds
    f_c = r_c + z * ds + s * dz
    fn = max(_norm_inf(f_d), _norm_inf(f_e), _norm_inf(f_g), _norm_inf(f_c))
    for _ in range(REFINE_STEPS):
        if fn == 0.0:
            break
        cx, cy, cz, cs = _reduced_step(K0, LU, piv, G, s, z, f_d, f_e, f_g, f_c)
        dx_n, dy_n, dz_n, ds_n = dx + cx, dyE + cy, dz + cz, ds + cs
        fd_n = r_d + P @ dx_n + E.T @ dy_n + G.T @ dz_n
        fe_n = r_e + E @ dx_n
        fg_n = r_g + G @ dx_n + ds_n
        fc_n = r_c + z * ds_n + s * dz_n
        fn_n = max(_norm_inf(fd_n), _norm_inf(fe_n), _norm_inf(fg_n), _norm_inf(fc_n))
        if not fn_n < fn:
            break
        dx, dyE, dz, ds = dx_n, dy_n, dz_n, ds_n
        f_d, f_e, f_g, f_c, fn = fd_n, fe_n, fg_n, fc_n, fn_n
    return dx, dyE, dz, ds


@_jit
def ipm_dense(
    P: np.ndarray,
    q: np.ndarray,
    E: np.ndarray,
    b: np.ndarray,
    G: np.ndarray,
    h: np.ndarray,
    d_inv: np.ndarray,
    e_inv: np.ndarray,
    g_inv: np.ndarray,
    c_inv: float,
    eps_abs: float,
    eps_rel: float,
    max_iter: int,
    rho: float,
    delta: float,
    x: np.ndarray,
    yE: np.ndarray,
    s: np.ndarray,
    z: np.ndarray,
) -> tuple[int, int]:
    """Mehrotra predictor-corrector on the split QP; ``x, yE, s, z`` are outputs.

    The data are the scaled problem; ``d_inv`` (n), ``e_inv`` (me), ``g_inv`` (mi) and
    ``c_inv`` map scaled residuals to unscaled ones (dual residual ``d_inv * r_d``,
    primal residuals ``e_inv * r_e`` and ``g_inv * r_g``, gap ``c_inv * s'z``) so the
    stopping test is on the caller's problem. Returns ``(status, iterations)``.

    Infeasibility is detected by certificates on the iterates: primal infeasible when the
    normalized duals ``(yE, z) / ||(yE, z)||`` satisfy ``||E'yE + G'z|| <= eps`` and
    ``b'yE + h'z < -eps`` (Farkas); dual infeasible when the normalized step or iterate
    ``d`` satisfies ``||P d|| <= eps``, ``q'd < -eps``, ``||E d|| <= eps``, ``G d <= eps``.
    """
    n = q.size
    me = b.size
    mi = h.size
    nk = n + me
    K0 = np.zeros((nk, nk))
    LU = np.zeros((nk, nk))
    piv = np.zeros(nk, dtype=np.int64)

    # -- initial point (CVXOPT's): min 1/2x'Px + q'x + 1/2||Gx - h||^2 s.t. Ex = b ------
    W = np.ones(mi)
    _build_reduced(P, E, G, W, K0)
    if not _factor(K0, n, rho, delta, LU, piv):
        return NUMERICAL_ERROR, 0
    rhs = np.empty(nk)
    rhs[:n] = -q + G.T @ h
    rhs[n:] = b
    v = _solve_refined(K0, LU, piv, rhs)
    x[:] = v[:n]
    yE[:] = v[n:]
    if mi == 0:
        # Equality-only: that solve is the KKT solution (one solve, as in 001 eq. 23).
        r_d = P @ x + q + E.T @ yE
        r_e = E @ x - b
        pres = _norm_inf(e_inv * r_e)
        dres = _norm_inf(d_inv * r_d)
        p_scale = max(_norm_inf(e_inv * (E @ x)), _norm_inf(e_inv * b))
        d_scale = max(_norm_inf(d_inv * (P @ x)), _norm_inf(d_inv * q), _norm_inf(d_inv * (E.T @ yE)))
        if not (np.isfinite(pres) and np.isfinite(dres)):
            return NUMERICAL_ERROR, 1
        p_ok = pres <= eps_abs + eps_rel * p_scale
        d_ok = dres <= eps_abs + eps_rel * d_scale
        if p_ok and d_ok:
            return SOLVED, 1
        # The regularized solve of a singular system runs off along the certificate:
        # x along a direction of unbounded descent, yE along a Farkas direction.
        xn = _norm_inf(x)
        if xn > 0.0:
            d = x / xn
            if (
                q @ d < -EPS_SINGULAR
                and _norm_inf(P @ d) <= EPS_SINGULAR
                and _norm_inf(E @ d) <= EPS_SINGULAR
            ):
                return DUAL_INFEASIBLE, 1
        yn = _norm_inf(yE)
        if yn > 0.0 and _norm_inf(E.T @ yE) / yn <= EPS_SINGULAR and (b @ yE) / yn < -EPS_SINGULAR:
            return PRIMAL_INFEASIBLE, 1
        return (DUAL_INFEASIBLE if p_ok else PRIMAL_INFEASIBLE), 1
    Gx = G @ x
    for i in range(mi):
        s[i] = h[i] - Gx[i]
        z[i] = -s[i]
    a_p = -np.min(s)
    if a_p >= 0.0:
        s += 1.0 + a_p
    a_d = -np.min(z)
    if a_d >= 0.0:
        z += 1.0 + a_d

    inaccurate = False
    stalls = 0
    for it in range(max_iter):
        Px = P @ x
        ETy = E.T @ yE
        GTz = G.T @ z
        r_d = Px + q + ETy + GTz
        Ex = E @ x
        r_e = Ex - b
        Gx = G @ x
        r_g = Gx + s - h
        mu = (s @ z) / mi

        # -- termination on the unscaled problem --------------------------------------
        pres = max(_norm_inf(e_inv * r_e), _norm_inf(g_inv * r_g))
        dres = _norm_inf(d_inv * r_d)
        gap = c_inv * (s @ z)
        pobj = c_inv * (0.5 * (x @ Px) + q @ x)
        dobj = c_inv * (-0.5 * (x @ Px) - b @ yE - h @ z)
        p_scale = max(
            _norm_inf(e_inv * Ex),
            _norm_inf(e_inv * b),
            _norm_inf(g_inv * Gx),
            _norm_inf(g_inv * h),
        )
        d_scale = max(_norm_inf(d_inv * Px), _norm_inf(d_inv * q), _norm_inf(d_inv * (ETy + GTz)))
        o_scale = max(1.0, min(abs(pobj), abs(dobj)))
        if not (np.isfinite(pres) and np.isfinite(dres) and np.isfinite(gap)):
            return NUMERICAL_ERROR, it
        if (
            pres <= eps_abs + eps_rel * p_scale
            and dres <= eps_abs + eps_rel * d_scale
            and gap <= eps_abs + eps_rel * o_scale
        ):
            return SOLVED, it
        lo_abs = np.sqrt(eps_abs) if eps_abs > 0 else 1e-5
        lo_rel = np.sqrt(eps_rel) if eps_rel > 0 else 1e-5
        inaccurate = (
            pres <= lo_abs + lo_rel * p_scale
            and dres <= lo_abs + lo_rel * d_scale
            and gap <= lo_abs + lo_rel * o_scale
        )

        # -- primal infeasibility certificate (Farkas on the normalized duals) --------
        ynorm = max(_norm_inf(yE), _norm_inf(z))
        if ynorm > 0.0 and pres > eps_abs + eps_rel * p_scale:
            cert = _norm_inf(ETy + GTz) / ynorm
            bound = (b @ yE + h @ z) / ynorm
            if cert <= EPS_INFEASIBLE and bound < -EPS_INFEASIBLE:
                return PRIMAL_INFEASIBLE, it

        # -- Newton systems -----------------------------------------------------------
        W = z / s
        _build_reduced(P, E, G, W, K0)
        if not _factor(K0, n, rho, delta, LU, piv):
            return SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR, it
        r_c = s * z
        dx_a, dy_a, dz_a, ds_a = _newton(K0, LU, piv, P, G, E, s, z, r_d, r_e, r_g, r_c)
        a_aff = min(_max_step(s, ds_a), _max_step(z, dz_a))
        mu_aff = ((s + a_aff * ds_a) @ (z + a_aff * dz_a)) / mi
        sigma = (mu_aff / mu) ** 3
        sigma = min(max(sigma, 0.0), 1.0)
        r_c = s * z + ds_a * dz_a - sigma * mu
        dx, dyE, dz, ds = _newton(K0, LU, piv, P, G, E, s, z, r_d, r_e, r_g, r_c)

        # -- dual infeasibility certificate on the direction or the iterate -----------
        for d in (dx, x):
            dn = _norm_inf(d)
            if dn > 0.0 and dres > eps_abs + eps_rel * d_scale:
                dd = d / dn
                if (
                    q @ dd < -EPS_INFEASIBLE
                    and _norm_inf(P @ dd) <= EPS_INFEASIBLE
                    and _norm_inf(E @ dd) <= EPS_INFEASIBLE
                    and np.max(G @ dd) <= EPS_INFEASIBLE
                ):
                    return DUAL_INFEASIBLE, it

        alpha = min(1.0, STEP_FRACTION * min(_max_step(s, ds), _max_step(z, dz)))
        if alpha < STALL_STEP:
            stalls += 1
            if stalls >= 3:
                return SOLVED_INACCURATE if inaccurate else NUMERICAL_ERROR, it
        else:
            stalls = 0
        x += alpha * dx
        yE += alpha * dyE
        z += alpha * dz
        s += alpha * ds
    return MAX_ITER, max_iter

r"""``kkt-riccati``'s per-sample fast path as compiled functions, for callers that run in
compiled code (a closed-loop kernel) and never return to Python between samples.

:func:`setup_window` is :meth:`~solvers.kkt.riccati.RiccatiKKTSolver.setup` on the solver's
own arrays (a zeroed buffer, every stage field loaded, a cold iterate and active set, the
convexity of ``P`` decided); :func:`solve_window` is
:meth:`~solvers.kkt.riccati.RiccatiKKTSolver.solve_fast` without a guess: the warm start
rule, the active-set method with its interior-point fallback, the interior point's cold
retry, the multipliers of an interior-point answer, and the layer's check of the answer
(:func:`solvers.verify.run_staged`, :func:`~solvers._verify_kernels.measure_packed`), so
that the status codes (those of :mod:`solvers.kkt._dense_kernels`, :data:`NON_CONVEX`,
:data:`CHECK_FAILED`) are the Python path's statuses.

The solver's scalar state is an array ``state = [have_iterate, non_convex]`` (1.0 / 0.0)
that :meth:`~solvers.kkt.riccati.RiccatiKKTSolver.fast_arrays` hands out and
:meth:`~solvers.kkt.riccati.RiccatiKKTSolver.adopt_fast_state` takes back.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from solvers._verify_kernels import INACCURATE, NONFINITE, PASS, blocks_positive_definite, measure_window
from solvers.kkt._dense_kernels import NUMERICAL_ERROR, SOLVED, SOLVED_INACCURATE
from solvers.kkt._riccati_kernels import active_set_staged, ipm_staged, load_stages, multipliers_from_slacks

#: status codes beyond those of the interior point (:mod:`solvers.kkt._dense_kernels`)
NON_CONVEX = 6
CHECK_FAILED = 7
#: positions in the solver's scalar state
HAVE_ITERATE, NON_CONVEX_P = 0, 1


class FastArrays(NamedTuple):
    """What :meth:`RiccatiKKTSolver.fast_arrays` returns: the solver's buffer and layout
    ``off``, dimensions ``(N, nx, nw, nc)``, active set, bound multipliers, work arrays and
    the int work array as allocated, the slack views ``(zx, zw, sx, sw)``, the check's
    ``(off, shp, out)``, the primal view ``x (N+1, nx)``, the scalar state, and the settings:
    ``(eps_abs, eps_rel)``, the interior point's iteration cap, the warm-start margin,
    whether the active-set method runs, its passes, its cap on held rows, warm start."""

    buf: np.ndarray
    off: np.ndarray
    dims: tuple[int, int, int, int]
    act: np.ndarray
    y: np.ndarray
    iw: np.ndarray
    fw: np.ndarray
    iw0: np.ndarray
    slacks: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    measure: tuple[np.ndarray, np.ndarray, np.ndarray]
    x: np.ndarray
    state: np.ndarray
    tol: tuple[float, float]
    max_iter: int
    margin: float
    active_set: bool
    passes: int
    cap: int
    warm_start: bool


_jit = njit(cache=True, nogil=True, error_model="numpy")
#: the small steps, inlined into their caller (no call with a dozen array arguments)
_inline = njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_inline
def status_ok(code: int) -> bool:
    """Whether a status code is ``SOLVED`` or ``SOLVED_INACCURATE``."""
    return code == SOLVED or code == SOLVED_INACCURATE


@_jit
def setup_window(
    buf, off, N, nx, nw, nc, A, B, c, Q, q, R, r, C, x_ub, x_lb, d_ub, d_lb, w_ub, w_lb,
    act, y, iw, fw, iw0, delta_rtol, state,
):  # fmt: skip
    """The solver set up for this window, in place: the buffer zeroed and loaded, the active
    set, multipliers and work arrays as allocated (``iw0`` the int work array's start), no
    iterate, and ``P`` (blocks ``Q_k``, ``R_k``) convex when every block plus ``delta I``
    has a Cholesky factor, ``delta = delta_rtol max(1, max |P_ij|)``."""
    buf[:] = 0.0
    load_stages(buf, off, N, nx, nw, nc, A, B, c, Q, q, R, r, C, x_ub, x_lb, d_ub, d_lb, w_ub, w_lb)
    act[:] = 0
    y[:] = 0.0
    iw[:] = iw0
    fw[:] = 0.0
    scale = 1.0
    for v in Q.ravel():
        scale = max(scale, abs(v))
    for v in R.ravel():
        scale = max(scale, abs(v))
    delta = delta_rtol * scale
    convex = blocks_positive_definite(Q, delta) and blocks_positive_definite(R, delta)
    state[HAVE_ITERATE] = 0.0
    state[NON_CONVEX_P] = 0.0 if convex else 1.0


@_inline
def _run(
    buf, off, N, nx, nw, nc, tol, max_iter, margin, active_set, passes, cap, act, y, iw, fw, slacks, warm,
    state, b_eye,
):  # fmt: skip
    """``RiccatiKKTSolver._run``: ``(code, iterations)`` of the interior point's codes."""
    eps_abs, eps_rel = tol[0], tol[1]
    iters = 0
    if active_set:
        if not warm:
            act[:] = 0
        code, iters = active_set_staged(
            buf, off, N, nx, nw, nc, eps_abs, eps_rel, passes, cap, act, y, iw, fw, b_eye
        )  # fmt: skip
        if code == SOLVED:
            state[HAVE_ITERATE] = 1.0
            return SOLVED, iters
    code, more = ipm_staged(buf, off, N, nx, nw, nc, eps_abs, eps_rel, max_iter, warm, margin)
    if warm and not status_ok(code):
        code, again = ipm_staged(buf, off, N, nx, nw, nc, eps_abs, eps_rel, max_iter, False, margin)
        more += again
    state[HAVE_ITERATE] = 1.0 if status_ok(code) else 0.0
    if status_ok(code):
        zx, zw, sx, sw = slacks
        multipliers_from_slacks(zx, zw, sx, sw, nc, y, act)
    return code, iters + more


@_inline
def solve_window(
    buf, off, N, nx, nw, nc, tol, max_iter, margin, active_set, passes, cap, act, y, iw, fw, slacks,
    warm_start, measure, state, b_eye,
):  # fmt: skip
    """``solve_fast()`` on the window in ``buf``: ``(code, iterations)``; the answer is in the
    buffer's iterate when the code is ok. ``tol = (eps_abs, eps_rel)``, ``slacks = (zx, zw,
    sx, sw)`` views of the buffer, ``measure = (off, shp, out)`` of
    :func:`~solvers._verify_kernels.measure_packed` on it (its form at the window's
    dimensions, :func:`~solvers._verify_kernels.measure_window`). ``b_eye``: every ``B_k`` of
    the window is the identity, a constant of the caller
    (:func:`~solvers.kkt._riccati_kernels.riccati_factor`)."""
    if state[NON_CONVEX_P]:
        return NON_CONVEX, 0
    warm = warm_start and state[HAVE_ITERATE] != 0.0
    code, iters = _run(
        buf, off, N, nx, nw, nc, tol, max_iter, margin, active_set, passes, cap, act, y, iw, fw, slacks, warm,
        state, b_eye,
    )  # fmt: skip
    if not status_ok(code):
        return code, iters
    m_off, m_shp, m_out = measure
    verdict = measure_window(buf, m_off, m_shp, y, tol[0], tol[1], m_out, N, nx, nw, nc)
    if verdict == PASS:
        return code, iters
    if verdict == INACCURATE:
        return SOLVED_INACCURATE, iters
    if verdict == NONFINITE:
        return NUMERICAL_ERROR, iters
    return CHECK_FAILED, iters

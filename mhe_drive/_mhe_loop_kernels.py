r"""The closed loop with the ``mhe`` estimator in one compiled kernel (numba): :func:`run_mhe_loop`,
sample by sample as :func:`mhe_drive.simulate.simulate`'s Python loop runs
:meth:`~mhe_drive.estimators.mhe.MHEEstimator.step`.

The estimator's step in compiled code (:func:`mhe_step`) is ``MHEEstimator.step`` while
tracking, on the estimator's own arrays (:mod:`mhe_drive.estimators.mhe_compiled`): the
readings and their checks, the window's advance with its Kalman arrival cost
(:func:`~formulations._mhe_kernels.advance_window`), the restaging at the newest speed
(``window_speed = "latest"``), the flux half-planes (``psi_min``), the stage arrays that
changed loaded into ``kkt-riccati``'s buffers and its fast path
(:mod:`solvers.kkt._riccati_fast_kernels`: the solver set up at the first full window of
each start, warm starts, the active-set method and its interior-point fallback, the check
of the answer), the model prediction after a failed solve, the Q-PLL, the next transition,
the lock status and the re-initialization after a divergence (:func:`mhe_reset`).

Per sample the estimate goes into ``est`` (columns of :mod:`mhe_drive._loop_kernels` and
:data:`E_IA` ...): angle, speed, ok, status bits (``LOCKED``, ``FLIP``, ``LOST``, ``RESET``,
:data:`HAS_FULL`, :data:`FULL`), cycles of the step, the current estimate, the solver's
iterations and the cycles of its solve.

numba's cache does not see edits of the files of the functions called here: after one,
delete this module's cache files too (``docs/notes/drive.md``).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numba
import numpy as np

from formulations._mhe_kernels import advance_window, flux_halfplanes, restage_at_speed
from mhe_drive._loop_kernels import E_BITS, E_CYCLES, E_OK, E_OMEGA, E_THETA, RESET, cycles
from mhe_drive.drive.kernels import (
    C_IAM,
    C_IBM,
    C_ICM,
    C_OMEGA,
    C_THETA,
    C_THM,
    C_WM,
    _act,
    _measure,
    sensed_i_ab,
)
from mhe_drive.estimators.mhe import (
    DIVERGED,
    S_ACQUIRING,
    S_K,
    S_OMEGA_MODEL,
    S_SET_UP,
    VOLTAGE_ABSURD,
    _finish_step,
    _readings,
    predict,
)
from mhe_drive.estimators.pll import CURRENTS_ABSURD, CURRENTS_OK, FLIP, LOCKED, LOST
from solvers.kkt._riccati_fast_kernels import setup_window, solve_window, status_ok
from solvers.kkt._riccati_kernels import load_stages

#: columns of ``est`` beyond those of :mod:`mhe_drive._loop_kernels`
E_IA, E_IB, E_ITER, E_SOLVE = 5, 6, 7, 8
N_EST = 9
#: status bits of ``est[:, E_BITS]``: the sample has the entry ``full``; its value
HAS_FULL, FULL = 1 << 21, 1 << 22
#: what :func:`run_mhe_loop` stopped on (``stop[0]``; ``stop[1]`` the sample)
STOP_NONE, STOP_FEEDBACK, STOP_PHASES = 0, 1, 2


@numba.njit(cache=True)
def mhe_reset(w, e, p, theta0, omega0) -> None:
    """:meth:`~mhe_drive.estimators.mhe.MHEEstimator.reset`: zero current, the flux states at
    ``I_c (cos theta0, sin theta0)``, the window empty, the Q-PLL at ``(theta0, omega0)``, the
    transitions the identity, the lock monitor restarted, the solver to be set up again."""
    x0 = e.x
    x0[0] = 0.0
    x0[1] = 0.0
    x0[2] = p.I_c * math.cos(theta0)
    x0[3] = p.I_c * math.sin(theta0)
    w.flags[0] = 0.0
    w.flags[1] = 1.0
    w.flags[2] = 0.0
    w.x_filt[:] = x0
    w.P_filt[:] = w.Pi_0
    w.prior_x[:] = 0.0
    w.prior_P[:] = 0.0
    w.valid_win[:] = False
    w.A[:] = 0.0
    w.c[:] = 0.0
    e.pll[0] = theta0
    e.pll[1] = omega0
    e.pll[2] = omega0
    e.F[:] = 0.0
    e.A_plant[:] = 0.0
    for i in range(4):
        e.F[i, i] = 1.0
        e.A_plant[i, i] = 1.0
    e.cF[:] = 0.0
    e.b_plant[:] = 0.0
    e.u_win[:] = 0.0
    s = e.s
    s[S_OMEGA_MODEL] = omega0
    s[S_SET_UP] = 0.0
    e.mon[0] = 1.0
    e.mon[1] = 1.0
    e.mon[2] = 0.0
    e.mon[3] = 0.0
    s[S_ACQUIRING] = 1.0 if (p.acquisition and theta0 == 0.0 and omega0 == 0.0) else 0.0
    s[S_K] = 0.0


@numba.njit(cache=True, inline="always")
def _diverged(w, e, p) -> tuple[float, float]:
    """``MHEEstimator._diverged`` without acquisition: restart at the PLL's last angle and
    integrator speed (0 where not finite), the sample count kept; returns them."""
    theta, omega = e.pll[0], e.pll[1]
    if p.acquisition:
        theta, omega = 0.0, 0.0
    if not (math.isfinite(theta) and math.isfinite(omega)):
        theta, omega = 0.0, 0.0
    k = e.s[S_K]
    mhe_reset(w, e, p, theta, omega)
    e.s[S_K] = k + 1.0
    return theta, omega


@numba.njit(cache=True, inline="always")
def _advance(w, e, p, y, valid, N, nx) -> None:
    """:meth:`formulations.mhe.MHEWindow.advance` (and the restaging of ``window_speed =
    "latest"``) on the window's arrays (``N`` samples, ``nx`` states)."""
    flags = w.flags
    flags[0] += 1.0
    use_prev1 = p.prior_window and flags[2] != 0.0
    M, m = (e.A_plant, e.b_plant) if p.plant else (e.F, e.cF)
    y_k = y if valid else w.zero_y
    prev1 = w.prev[1] if use_prev1 else w.zero_x
    advance_window(
        e.F, e.cF, M, m, y_k, valid, flags[1] != 0.0, w.Q_w, w.R_v, w.R_inv, w.x_filt, w.P_filt, w.prior_x,
        w.prior_P, w.A, w.c, w.Q, w.q, w.d_lb, w.d_ub, w.y_win, w.valid_win, w.v_lb, w.v_ub, p.has_v,
        flags[0] >= p.N + 1, prev1, use_prev1, p.arrival_scale, w.work, N, nx,
    )  # fmt: skip
    flags[1] = 0.0
    if p.latest and flags[0] >= p.N + 1:
        restage_at_speed(
            e.s[S_OMEGA_MODEL], p.R, p.L_q, p.Ts, p.terms, p.kappa, p.zeta, p.omega_c, e.u_win,
            w.y_win, w.valid_win, w.A, w.c,
        )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _load(w, e, p, sol, N, nx, nw, nc) -> None:
    """``MHEEstimator._solve`` before the solve: the flux half-planes, then the solver set up
    (the first full window of a start) or the stage arrays that change loaded."""
    has_prev = w.flags[2] != 0.0
    if p.n_psi:
        prev = w.prev if has_prev else w.zero_win
        flux_halfplanes(prev, has_prev, e.F, e.cF, e.x, w.x_filt, w.C, w.d_lb, p.psi_min)
    if e.s[S_SET_UP] == 0.0:
        setup_window(
            sol.buf, sol.off, N, nx, nw, nc, w.A, w.B, w.c, w.Q, w.q, w.R, w.r, w.C, w.x_ub, w.x_lb,
            w.d_ub, w.d_lb, w.w_ub, w.w_lb, sol.act, sol.y, sol.iw, sol.fw, sol.iw0, p.delta_rtol, sol.state,
        )  # fmt: skip
        e.s[S_SET_UP] = 1.0
        return
    E2, E3 = w.empty2, w.empty3
    if p.n_psi:
        C, d_ub, d_lb = w.C, E2, w.d_lb
    elif p.has_v:
        C, d_ub, d_lb = E3, w.d_ub, w.d_lb
    else:
        C, d_ub, d_lb = E3, E2, E2
    load_stages(
        sol.buf, sol.off, N, nx, nw, nc, w.A, E3, w.c, w.Q, w.q, E3, E2, C, E2, E2, d_ub, d_lb, E2, E2
    )  # fmt: skip


@numba.njit(cache=True, inline="always")
def _solve(w, e, p, sol, x_T, N, nx, nw, nc) -> tuple[bool, int, int]:
    """The window solved, ``x_T`` its newest state or, after a failed solve, the model
    prediction ``F x + c``; returns ``(ok, iterations, cycles of the solve)``."""
    _load(w, e, p, sol, N, nx, nw, nc)
    c0 = cycles()
    # True: the window's B_k are the identity (formulations.mhe), the products with B skipped
    code, iters = solve_window(
        sol.buf, sol.off, N, nx, nw, nc, sol.tol, sol.max_iter, sol.margin,
        sol.active_set, sol.passes, sol.cap, sol.act, sol.y, sol.iw, sol.fw, sol.slacks, sol.warm_start,
        sol.measure, sol.state, True,
    )  # fmt: skip
    c1 = cycles()
    ok = status_ok(code)
    if ok:
        x_T[:] = sol.x[N]
        w.prev[:] = sol.x
        w.flags[2] = 1.0
    else:
        x_T[:] = predict(e.F, e.cF, e.x)
        w.flags[2] = 0.0
    return ok, iters, c1 - c0


@numba.njit(cache=True, inline="always")
def mhe_step(i_abc, v_prev, v_ab, w, e, p, sol, out, N, nx, nw, nc) -> None:
    """:meth:`~mhe_drive.estimators.mhe.MHEEstimator.step` while tracking: the estimate of
    this sample into ``out`` (a row of ``est``, columns of the module docstring but the
    step's cycles). ``N, nx, nw, nc`` are the solver's dimensions (``sol.dims``), compile-time
    constants where the caller has them as literals (:func:`run_mhe_loop`)."""
    y = e.y
    code = _readings(i_abc, v_ab, v_prev, p.i_limit, p.v_limit, y)
    if code != VOLTAGE_ABSURD:
        rejected = code == CURRENTS_ABSURD
        if rejected:
            y[:] = 0.0
        valid = code == CURRENTS_OK
        _advance(w, e, p, y, valid, N, nx)
        x_T = e.x_T
        ok, iters, solve_cycles = True, 0, 0
        full = w.flags[0] >= p.N + 1
        if full:
            ok, iters, solve_cycles = _solve(w, e, p, sol, x_T, N, nx, nw, nc)
        else:
            x_T[:] = w.x_filt
        e.x[:] = x_T
        theta, omega, e.s[S_OMEGA_MODEL], bits = _finish_step(
            x_T, e.pll, p.K_p, p.K_i, p.Ts, p.single, v_ab, p.dv, p.band, p.R, p.L_q, p.terms, p.kappa,
            p.zeta, p.omega_c, y, valid, e.F, e.cF, e.u, p.integrator_speed, p.plant, e.A_plant, e.b_plant,
            e.mon, e.mon_par, e.lam_nom, p.omega_low, p.acquisition, p.x_limit,
        )  # fmt: skip
        if p.latest:
            for j in range(e.u_win.shape[0] - 1):
                e.u_win[j] = e.u_win[j + 1]
            e.u_win[-1] = e.u
        e.s[S_K] += 1.0
        if not bits & DIVERGED:
            out[E_THETA] = theta
            out[E_OMEGA] = omega
            out[E_IA] = x_T[0]
            out[E_IB] = x_T[1]
            out[E_OK] = 1.0 if (ok and not rejected) else 0.0
            out[E_BITS] = (bits & (LOCKED | FLIP | LOST)) | HAS_FULL | (FULL if full else 0)
            out[E_ITER] = iters
            out[E_SOLVE] = solve_cycles
            return
    theta, omega = _diverged(w, e, p)
    out[E_THETA] = theta
    out[E_OMEGA] = omega
    out[E_IA] = 0.0
    out[E_IB] = 0.0
    out[E_OK] = 0.0
    out[E_BITS] = RESET
    out[E_ITER] = 0.0
    out[E_SOLVE] = 0.0


@numba.njit(cache=True)
def _feedback(k, row, e, position, current) -> tuple[float, float, float, float]:
    """The controller's feedback of sample ``k``: the estimate (angle, speed, currents) or
    the sensors, as the schedule says."""
    if position[k]:
        th, w = e[E_THETA], e[E_OMEGA]
    else:
        th, w = row[C_THM], row[C_WM]
    if current[k]:
        i_a, i_b = e[E_IA], e[E_IB]
    else:
        i_a, i_b = sensed_i_ab(row)
    return th, w, i_a, i_b


@numba.njit(cache=True)
def _sensed_phases(row) -> int:
    n = 0
    for col in (C_IAM, C_IBM, C_ICM):
        if not math.isnan(row[col]):
            n += 1
    return n


@numba.njit(cache=True)
def run_mhe_loop(
    dr_a, st_a, inputs, tables, rec, position, current, off_k, off_d, est, w, e, p, sol, stop, N, nx, nw, nc
) -> None:  # fmt: skip
    """The whole run with the ``mhe`` estimator (its arrays ``w, e, p, sol`` of
    :func:`mhe_drive.estimators.mhe_compiled.compiled_step`); resets ``off_d[j] = (d_theta,
    d_omega)`` before the step of sample ``off_k[j]`` (ascending). ``stop = (what, k)``: the
    first sample whose feedback is not finite (:data:`STOP_FEEDBACK`), or whose step after a
    reset sees fewer than two sensed phases (:data:`STOP_PHASES`); the run stops there.

    ``N, nx, nw, nc`` are ``sol.dims``; called with them as literals (:func:`mhe_loop_at`)
    the kernel is compiled for them as constants, and the solver's loops run at fixed trip
    counts, which the compiler unrolls."""
    dr = dr_a[0]
    st = st_a[0]
    i_abc = np.empty(3)
    v_prev = np.zeros(2)
    v_ab = np.empty(2)
    j = 0
    for k in range(rec.shape[0]):
        row = rec[k]
        u = inputs[k]
        _measure(k, dr, st, u, tables, row)
        while j < off_k.size and off_k[j] == k:
            mhe_reset(w, e, p, row[C_THETA] + off_d[j, 0], row[C_OMEGA] + off_d[j, 1])
            j += 1
        if e.s[S_K] == 0.0 and k > 0 and _sensed_phases(row) < 2:
            stop[0], stop[1] = STOP_PHASES, k
            return
        i_abc[0] = row[C_IAM]
        i_abc[1] = row[C_IBM]
        i_abc[2] = row[C_ICM]
        v_ab[0] = st.v_ab[0]
        v_ab[1] = st.v_ab[1]
        ek = est[k]
        c0 = cycles()
        mhe_step(i_abc, v_prev, v_ab, w, e, p, sol, ek, N, nx, nw, nc)
        ek[E_CYCLES] = cycles() - c0
        fb = _feedback(k, row, ek, position, current)
        th, om, i_a, i_b = fb
        if not (math.isfinite(th) and math.isfinite(om) and math.isfinite(i_a) and math.isfinite(i_b)):
            stop[0], stop[1] = STOP_FEEDBACK, k
            return
        v_prev[0] = v_ab[0]
        v_prev[1] = v_ab[1]
        _act(k, dr, st, u, tables, fb, row)


@functools.cache
def mhe_loop_at(N: int, nx: int, nw: int, nc: int) -> Any:
    """:func:`run_mhe_loop` for the window dimensions ``(N, nx, nw, nc)`` as compile-time
    constants: a small kernel passes them as literals, so that numba compiles ``run_mhe_loop``
    for them. Its arguments are those of :func:`run_mhe_loop` without the dimensions.
    (``numba.literally`` in the kernel itself would type it again with plain integers at every
    call from Python before.)

    The small kernel is cached on disk like the others (numba keys a closure's cache entry on
    the values it closes over, so each size has its own): compiling it links and optimizes
    ``run_mhe_loop``'s whole code again, 12-15 s a size, which every new process (each
    sweep worker, each test process) paid while it was compiled in memory only."""

    @numba.njit(cache=True)
    def run(  # type: ignore[no-untyped-def]
        dr_a, st_a, inputs, tables, rec, position, current, off_k, off_d, est, w, e, p, sol, stop
    ):  # fmt: skip
        run_mhe_loop(
            dr_a, st_a, inputs, tables, rec, position, current, off_k, off_d, est, w, e, p, sol, stop,
            N, nx, nw, nc,
        )  # fmt: skip

    return run

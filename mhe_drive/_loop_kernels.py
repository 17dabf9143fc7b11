r"""The closed loop with an estimator in one compiled kernel (numba), sample by sample as
:func:`mhe_drive.simulate.simulate`'s Python loop runs it.

Per sample ``k``: the plant and sensors at ``t_k`` (:func:`~mhe_drive.drive.kernels._measure`),
the scheduled estimator resets (``EstimateOffset`` events), the estimator's compiled step on
the readings, ``v_ab_prev`` and ``v_ab`` of the Python loop's
:class:`~mhe_drive.estimators.base.Measurement`, the feedback the schedule selects (estimate
or sensors), then control and plant (:func:`~mhe_drive.drive.kernels._act`). The series go
into preallocated arrays: the drive's record ``rec`` as in
:func:`~mhe_drive.drive.kernels.run_sensor_loop`, and per sample the estimate ``est`` =
``(theta, omega, ok, status bits, cycles)``, the last the processor's cycle count of the
estimator's step (:func:`cycles`).

numba's cache does not see edits of the files of the functions called here
(:mod:`mhe_drive.drive.kernels`, the estimators' modules): after one, delete this module's
cache files too (``docs/notes/drive.md``).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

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
from mhe_drive.estimators.af_observer import DIVERGED, REJECTED, _track_step

#: columns of the per-sample estimate ``est``
E_THETA, E_OMEGA, E_OK, E_BITS, E_CYCLES = range(5)
N_EST = 5
#: status bit of ``est[:, E_BITS]``: the estimator re-initialized itself this sample
RESET = 1 << 20


def _read_cycle_counter(typingctx: Any) -> tuple[Any, Any]:
    """The typing and code of :func:`cycles`."""
    sig = types.uint64()

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=fnty)
        return builder.call(fn, [])

    return sig, codegen


#: ``cycles()``: the processor's cycle counter in compiled code (``llvm.readcyclecounter``; 0
#: where there is none)
cycles: Any = intrinsic(_read_cycle_counter)


@numba.njit(cache=True)
def read_cycles() -> int:
    """:func:`cycles`, callable from Python."""
    return cycles()


@numba.njit(cache=True)
def af_reset(st, par, pll_state, mon, theta0, omega0) -> None:
    """:meth:`~mhe_drive.estimators.af_observer.AFObserver.reset` without acquisition: zero
    current, ``lambda_s = psi_f (cos theta0, sin theta0)``, the PLL at ``(theta0, omega0)``."""
    st[:] = 0.0
    st[0] = par[3] * math.cos(theta0)
    st[1] = par[3] * math.sin(theta0)
    pll_state[0] = theta0
    pll_state[1] = omega0
    pll_state[2] = omega0
    mon[0] = 1.0
    mon[1] = 1.0
    mon[2] = 0.0
    mon[3] = 0.0


@numba.njit(cache=True)
def af_step(i_abc, v_prev, st, par, pll_state, mon, mon_par, single) -> tuple[float, float, int]:
    """:meth:`~mhe_drive.estimators.af_observer.AFObserver.step` while tracking, without
    acquisition: ``(theta, omega, bits)``; a diverged sample re-initializes (``RESET``)."""
    theta, omega, bits = _track_step(i_abc, v_prev, st, par, pll_state, mon, mon_par, single, False)
    if bits & DIVERGED:
        af_reset(st, par, pll_state, mon, 0.0, 0.0)
        return 0.0, 0.0, RESET | REJECTED
    return theta, omega, bits


@numba.njit(cache=True)
def feedback(k, row, est_row, position, current) -> tuple[float, float, float, float]:
    """The controller's feedback ``(theta, omega, i_alpha, i_beta)`` of sample ``k``: the
    estimate (no currents: NaN) or the sensors, as the schedule's ``position[k]``,
    ``current[k]`` say."""
    if position[k]:
        th, w = est_row[E_THETA], est_row[E_OMEGA]
    else:
        th, w = row[C_THM], row[C_WM]
    if current[k]:
        i_a, i_b = math.nan, math.nan
    else:
        i_a, i_b = sensed_i_ab(row)
    return th, w, i_a, i_b


@numba.njit(cache=True)
def run_af_loop(dr_a, st_a, inputs, tables, rec, position, current, off_k, off_d, est, af, single) -> int:
    """The whole run with the active-flux observer (``af = (st, par, pll_state, mon,
    mon_par)`` of :meth:`~mhe_drive.estimators.af_observer.AFObserver.compiled_step`); resets
    ``off_d[j] = (d_theta, d_omega)`` before the step of sample ``off_k[j]`` (ascending).
    Returns ``-1``, or the first sample whose feedback is not finite (the run stops there)."""
    dr = dr_a[0]
    st = st_a[0]
    a_st, a_par, a_pll, a_mon, a_mon_par = af
    i_abc = np.empty(3)
    v_prev = np.zeros(2)
    j = 0
    for k in range(rec.shape[0]):
        row = rec[k]
        u = inputs[k]
        _measure(k, dr, st, u, tables, row)
        while j < off_k.size and off_k[j] == k:
            af_reset(a_st, a_par, a_pll, a_mon, row[C_THETA] + off_d[j, 0], row[C_OMEGA] + off_d[j, 1])
            j += 1
        i_abc[0] = row[C_IAM]
        i_abc[1] = row[C_IBM]
        i_abc[2] = row[C_ICM]
        c0 = cycles()
        theta, omega, bits = af_step(i_abc, v_prev, a_st, a_par, a_pll, a_mon, a_mon_par, single)
        c1 = cycles()
        e = est[k]
        e[E_THETA] = theta
        e[E_OMEGA] = omega
        e[E_OK] = 0.0 if bits & REJECTED else 1.0
        e[E_BITS] = bits
        e[E_CYCLES] = c1 - c0
        fb = feedback(k, row, e, position, current)
        th, w, i_a, i_b = fb
        if not (math.isfinite(th) and math.isfinite(w) and math.isfinite(i_a) and math.isfinite(i_b)):
            return k
        v_prev[0] = st.v_ab[0]
        v_prev[1] = st.v_ab[1]
        _act(k, dr, st, u, tables, fb, row)
    return -1

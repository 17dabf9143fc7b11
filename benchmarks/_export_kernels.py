"""The compiled (numba) steps of ``benchmarks/export.py``, each timed inside the kernel.

A step called from Python costs the dispatch (a few hundred ns), more than the active-flux
observer's step itself; so the loop over the log runs compiled and reads the processor's
cycle counter (:func:`mhe_drive._loop_kernels.cycles`) around each step, as the compiled
sample loop of the simulator does. The cycles are converted to ns by the caller at the rate
the counter ran during the call.
"""

from __future__ import annotations

import functools
from typing import Any

import numba
import numpy as np

from mhe_drive._loop_kernels import E_THETA, af_step, cycles
from mhe_drive._mhe_loop_kernels import mhe_step


@numba.njit(cache=False)
def time_af_steps(i_abc, v_prev, st, par, pll_state, mon, mon_par, single, theta, counts) -> None:
    """:func:`~mhe_drive._loop_kernels.af_step` over the rows of ``i_abc (n, 3)`` and
    ``v_prev (n, 2)`` on the observer's arrays; writes each angle into ``theta`` and each
    step's cycle count into ``counts``."""
    i_k = np.empty(3)
    v_k = np.empty(2)
    for k in range(i_abc.shape[0]):
        i_k[:] = i_abc[k]
        v_k[:] = v_prev[k]
        c0 = cycles()
        th, _, _ = af_step(i_k, v_k, st, par, pll_state, mon, mon_par, single)
        c1 = cycles()
        theta[k] = th
        counts[k] = c1 - c0


@numba.njit(cache=False)
def time_mhe_steps(i_abc, v_prev, v_ab, w, e, p, sol, theta, counts, N, nx, nw, nc) -> None:
    """:func:`~mhe_drive._mhe_loop_kernels.mhe_step` over the rows of ``i_abc (n, 3)``,
    ``v_prev (n, 2)`` and ``v_ab (n, 2)`` on the estimator's arrays (its compiled step's
    ``w, e, p, sol``); writes each angle into ``theta`` and each step's cycle count into
    ``counts``; ``N, nx, nw, nc`` are ``sol.dims``, literals from :func:`time_mhe_steps_at`
    (constants, as in the simulator's loop, :func:`~mhe_drive._mhe_loop_kernels.mhe_loop_at`)."""
    i_k = np.empty(3)
    vp_k = np.empty(2)
    v_k = np.empty(2)
    out = np.zeros(16)
    for k in range(i_abc.shape[0]):
        i_k[:] = i_abc[k]
        vp_k[:] = v_prev[k]
        v_k[:] = v_ab[k]
        c0 = cycles()
        mhe_step(i_k, vp_k, v_k, w, e, p, sol, out, N, nx, nw, nc)
        c1 = cycles()
        theta[k] = out[E_THETA]
        counts[k] = c1 - c0


@functools.cache
def time_mhe_steps_at(N: int, nx: int, nw: int, nc: int) -> Any:
    """:func:`time_mhe_steps` with the dimensions ``sol.dims`` as compile-time constants
    (arguments as its, without the dimensions)."""

    @numba.njit(cache=False)
    def timed(i_abc, v_prev, v_ab, w, e, p, sol, theta, counts):  # type: ignore[no-untyped-def]
        time_mhe_steps(i_abc, v_prev, v_ab, w, e, p, sol, theta, counts, N, nx, nw, nc)

    return timed

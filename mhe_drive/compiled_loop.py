r"""The compiled sample loop of :func:`mhe_drive.simulate.simulate` for estimators that have a
compiled step (:mod:`mhe_drive.estimators.compiled`).

:func:`run_compiled` gives the :class:`~mhe_drive.simulation_result.EstimatorTrace` of the
Python loop (``simulate._run_estimator``), number for number, from one call of the estimator's
loop kernel (:mod:`mhe_drive._loop_kernels`), or ``None`` when the estimator has no compiled
step in its configuration; ``simulate`` then runs the Python loop. :func:`python_loop` turns
the compiled path off (to compare the two, or to time the Python loop).

The per-sample step time the hooks receive is the estimator step's cycle count converted at
the rate the counter ran during the kernel call (its cycles over its wall time).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from mhe_drive import _mhe_loop_kernels as MK
from mhe_drive._loop_kernels import (
    E_BITS,
    E_CYCLES,
    E_OK,
    E_OMEGA,
    E_THETA,
    N_EST,
    RESET,
    read_cycles,
    run_af_loop,
)
from mhe_drive.drive.kernels import C_IAM, C_ICM, C_THM, C_WM, sensed_i_ab
from mhe_drive.errors import MheDriveError
from mhe_drive.estimators._common import check_phase_count
from mhe_drive.estimators.base import Measurement
from mhe_drive.estimators.compiled import AF_OBSERVER, MHE, CompiledOutputs, CompiledStep, compiled_step
from mhe_drive.estimators.pll import FLIP, LOCKED, LOST
from mhe_drive.simulation_result import EstimatorTrace

if TYPE_CHECKING:
    from mhe_drive.estimators.base import Estimator
    from mhe_drive.simulate import Packed, Schedule

_ENABLED = [True]


@contextlib.contextmanager
def python_loop() -> Iterator[None]:
    """Within the block, :func:`~mhe_drive.simulate.simulate` runs every estimator in the
    Python loop (the reference)."""
    previous = _ENABLED[0]
    _ENABLED[0] = False
    try:
        yield
    finally:
        _ENABLED[0] = previous


def _offsets(schedule: Schedule) -> tuple[np.ndarray, np.ndarray]:
    """The ``EstimateOffset`` resets as arrays: sample (ascending) and ``(d_theta, d_omega)``,
    in the order the Python loop applies them."""
    ks, ds = [], []
    for k in sorted(schedule.offsets):
        for ev in schedule.offsets[k]:
            ks.append(k)
            ds.append((ev.d_theta, ev.d_omega))
    return np.array(ks, dtype=np.int64), np.array(ds, dtype=float).reshape(-1, 2)


def _first_measurement(p: Packed, Ts: float) -> Measurement:
    """Sample 0's measurement as far as an estimator's first-sample check reads it: NaN for
    the phases not sensed."""
    i_abc = np.where(p.inputs["sensed"][0] != 0, 0.0, np.nan)
    return Measurement(k=0, t=0.0, Ts=Ts, i_abc=i_abc, v_ab_prev=np.zeros(2), v_ab=p.st["v_ab"][0].copy())


def _raise_feedback(k: int, est: np.ndarray, p: Packed, schedule: Schedule) -> None:
    """The Python loop's error for the non-finite feedback of sample ``k``."""
    row = p.rec[k]
    th, w = (est[k, E_THETA], est[k, E_OMEGA]) if schedule.position_estimated[k] else (row[C_THM], row[C_WM])
    if not schedule.current_estimated[k]:
        i_a, i_b = sensed_i_ab(row)
    elif est.shape[1] > MK.E_IB:
        i_a, i_b = est[k, MK.E_IA], est[k, MK.E_IB]
    else:
        i_a, i_b = math.nan, math.nan
    raise MheDriveError(
        f"non-finite feedback at k = {k} (theta {th!r}, omega {w!r}, i_ab ({i_a!r}, {i_b!r})); "
        "an estimator must return finite values for what it provides"
    )


def _af_trace(est: np.ndarray, n: int) -> tuple[EstimatorTrace, dict[str, np.ndarray]]:
    """The trace and the scalar info of the active-flux observer's per-sample outputs."""
    trace = EstimatorTrace(n)
    trace.theta_hat[:] = est[:, E_THETA]
    trace.omega_hat[:] = est[:, E_OMEGA]
    trace.ok[:] = est[:, E_OK] != 0.0
    bits = est[:, E_BITS].astype(np.int64)
    info = {"locked": ((bits & LOCKED) != 0).astype(float)}
    reset = (bits & RESET) != 0
    if reset.any():
        info["reset"] = np.where(reset, 1.0, np.nan)
    trace.info.update({key: value.copy() for key, value in info.items()})
    return trace, info


def _mhe_trace(est: np.ndarray, n: int, cycle_time: float) -> tuple[EstimatorTrace, dict[str, np.ndarray]]:
    """The trace and the scalar info of the ``mhe`` estimator's per-sample outputs, with the
    entries its Python step puts in ``Estimate.info`` (NaN where a sample has none)."""
    trace, info = _af_trace(est, n)
    trace.i_ab_hat[:] = est[:, MK.E_IA : MK.E_IB + 1]
    trace.iterations[:] = est[:, MK.E_ITER].astype(np.int64)
    trace.solve_time[:] = est[:, MK.E_SOLVE] * cycle_time
    bits = est[:, E_BITS].astype(np.int64)
    has_full = (bits & MK.HAS_FULL) != 0
    if has_full.any():
        info["full"] = np.where(has_full, ((bits & MK.FULL) != 0).astype(float), np.nan)
    for key, bit in (("pi_corrected", FLIP), ("reacquire", LOST)):
        if ((bits & bit) != 0).any():
            info[key] = np.where((bits & bit) != 0, 1.0, np.nan)
    trace.info.update({key: value.copy() for key, value in info.items()})
    return trace, info


def _run_kernel(step: CompiledStep, p: Packed, schedule: Schedule, est: np.ndarray) -> tuple[int, int, float]:
    """Run the estimator's loop kernel; returns what it stopped on (``MK.STOP_*``), the
    sample, and the duration of one cycle of the counter [s] (the call's wall time over its
    cycles; 0 without a counter)."""
    off_k, off_d = _offsets(schedule)
    args = (p.dr, p.st, p.inputs, p.tables, p.rec, schedule.position_estimated, schedule.current_estimated)
    c0, t0 = read_cycles(), time.perf_counter()
    if step.kind == AF_OBSERVER:
        k = int(run_af_loop(*args, off_k, off_d, est, step.arrays, *step.flags))
        what = MK.STOP_NONE if k < 0 else MK.STOP_FEEDBACK
    elif step.kind == MHE:
        stop = np.array([MK.STOP_NONE, -1], dtype=np.int64)
        w, e, par, sol = step.arrays
        MK.mhe_loop_at(*sol.dims)(*args, off_k, off_d, est, w, e, par, sol, stop)
        what, k = int(stop[0]), int(stop[1])
    else:  # pragma: no cover - every kind of compiled_step is handled above
        raise MheDriveError(f"no compiled loop for {step.kind!r}")
    wall, counted = time.perf_counter() - t0, read_cycles() - c0
    return what, k, wall / counted if counted > 0 else 0.0


def run_compiled(
    estimator: Estimator, p: Packed, schedule: Schedule, Ts: float, start: tuple[float, float]
) -> EstimatorTrace | None:
    """The sample loop with ``estimator`` in one compiled kernel, reset first to ``start =
    (theta0, omega0)``, or ``None`` (nothing run) when it has no compiled step."""
    if not _ENABLED[0] or compiled_step(estimator) is None:
        return None
    estimator.reset(*start)
    step = compiled_step(estimator)  # over the arrays the reset left
    if step is None:
        return None
    if step.check_first is not None:
        step.check_first(_first_measurement(p, Ts))
    n = schedule.n
    est = np.zeros((n, MK.N_EST if step.kind == MHE else N_EST))
    est[:, E_THETA] = est[:, E_OMEGA] = np.nan
    if step.kind == MHE:
        est[:, MK.E_IA : MK.E_IB + 1] = np.nan
    what, k, cycle_time = _run_kernel(step, p, schedule, est)
    if what == MK.STOP_FEEDBACK:
        _raise_feedback(k, est, p, schedule)
    if what == MK.STOP_PHASES:
        row = p.rec[k]
        check_phase_count("mhe", replace(_first_measurement(p, Ts), k=k, i_abc=row[C_IAM : C_ICM + 1].copy()))
    trace, info = _mhe_trace(est, n, cycle_time) if step.kind == MHE else _af_trace(est, n)
    step.finish(CompiledOutputs(step_time=est[:, E_CYCLES] * cycle_time, info=info))
    return trace

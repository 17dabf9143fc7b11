"""What the experiments record of an estimator beside a run: :class:`RecordingEstimator`
(per-sample step times, constraint activity, lock status, and the compiled step's
equivalents), :func:`run_estimator` on a measurement sequence, and the lock entries of
``Estimate.info`` (:func:`record_lock`, :func:`lock_metrics`)."""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from formulations.mhe_activity import ConstraintActivity
from mhe_drive.estimators.base import Estimate, Estimator, Measurement
from mhe_drive.estimators.compiled import CompiledOutputs, CompiledStep, compiled_step
from mhe_drive.simulation_result import EstimatorTrace


def activity_kind(group: str) -> str:
    """The kind of a bound group of :meth:`ConstraintActivity.groups
    <formulations.mhe_activity.ConstraintActivity.groups>`: ``"x3"`` -> ``"x"``, ``"psi"`` -> ``"psi"``."""
    return group.rstrip("0123456789")


class RecordingEstimator:
    """Delegates to an estimator and records, per sample ``k``, the wall time of ``step`` [s]
    and, per bound group of the constraint activity it reports (``Estimate.info["activity"]``,
    a :class:`~formulations.mhe_activity.ConstraintActivity`; groups ``x1..x4``, ``w1..w4``,
    ``v1, v2``, ``poly``, ``psi`` of :meth:`~formulations.mhe_activity.ConstraintActivity.groups`):

    - ``active_any[group][k]``: a bound of the group is active at any stage of the window;
    - ``active_newest[group][k]``: at the newest stage (the sample ``k`` itself).

    A group's arrays appear with the first sample that reports activity; samples without a
    report stay ``False``. ``lock_info["locked"]``, ``lock_info["reset"]``: the estimate's
    ``info`` entries of those names per sample (1.0, 0.0, NaN where absent; :func:`record_lock`).
    :meth:`active_by_kind` merges the groups of one kind (``x``, ``w``, ``v``, ``poly``, ``psi``).
    Used by the ``simulation`` kinds, and by any case that wraps an estimator in its own layer
    (e.g. corrupted measurements) inside this one::

        recorder = RecordingEstimator(CorruptedMeasurements(estimator, ...), n)
        result = simulate(drive, profile, estimator=recorder, ...)
        fraction = recorder.active_newest["x1"].mean()
    """

    def __init__(self, inner: Estimator, n: int):
        self.inner = inner
        self.provides = inner.provides
        self.turnaround = np.zeros(n)
        self.active_any: dict[str, np.ndarray] = {}
        self.active_newest: dict[str, np.ndarray] = {}
        self.lock_info: dict[str, np.ndarray] = {}
        self.k = 0

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.inner.reset(theta0, omega0)

    def step(self, meas: Measurement) -> Estimate:
        t0 = time.perf_counter()
        est = self.inner.step(meas)
        elapsed = time.perf_counter() - t0
        k = self.k
        if k < self.turnaround.size:
            self.turnaround[k] = elapsed
            activity = est.info.get("activity") if isinstance(est.info, dict) else None
            if isinstance(activity, ConstraintActivity):
                self._record_activity(k, activity)
            if isinstance(est.info, dict):
                record_lock(self.lock_info, k, est.info, self.turnaround.size)
        self.k += 1
        return est

    def compiled_step(self) -> CompiledStep | None:
        """The inner estimator's compiled step (:mod:`mhe_drive.estimators.compiled`), with
        the per-sample step times and lock entries recorded here as :meth:`step` records
        them; ``None`` when the inner estimator has none."""
        inner = compiled_step(self.inner)
        return None if inner is None else inner.with_hook(self._record_compiled)

    def _record_compiled(self, outputs: CompiledOutputs) -> None:
        n = min(self.turnaround.size, outputs.step_time.size)
        self.turnaround[:n] = outputs.step_time[:n]
        for key in LOCK_KEYS:
            if key in outputs.info:
                self.lock_info[key] = outputs.info[key][: self.turnaround.size].copy()
        self.k += outputs.step_time.size

    def _record_activity(self, k: int, activity: ConstraintActivity) -> None:
        n = self.turnaround.size
        for group, stages in activity.groups().items():
            if group not in self.active_any:
                self.active_any[group] = np.zeros(n, dtype=bool)
                self.active_newest[group] = np.zeros(n, dtype=bool)
            self.active_any[group][k] = bool(stages.any())
            self.active_newest[group][k] = bool(stages[-1])

    def active_by_kind(self) -> dict[str, np.ndarray]:
        """Kind of bound (``x``, ``w``, ``v``, ``poly``, ``psi``) -> per sample, whether a bound
        of that kind is active at any stage of the window (the union of its groups)."""
        out: dict[str, np.ndarray] = {}
        for group, active in self.active_any.items():
            kind = activity_kind(group)
            out[kind] = out[kind] | active if kind in out else active.copy()
        return out


def run_estimator(estimator: Estimator, measurements: Iterable[Measurement], n: int) -> EstimatorTrace:
    """Step ``estimator`` through ``measurements`` (a recorded log's, or a run's), keeping each
    estimate at its sample ``meas.k`` of an ``n``-sample :class:`EstimatorTrace` (the record
    :func:`~mhe_drive.simulate.simulate` keeps of the estimator it runs in its loop). The
    estimator is not reset: it starts from the state it is in."""
    trace = EstimatorTrace(n)
    for meas in measurements:
        trace.record(meas.k, estimator.step(meas))
    return trace


LOCK_KEYS = ("locked", "reset")  # the boolean entries of Estimate.info the lock metrics read


def record_lock(info: dict[str, np.ndarray], k: int, est_info: Mapping[str, Any], n: int) -> None:
    """Keep ``est_info["locked"]``, ``est_info["reset"]`` of sample ``k`` (any truth value:
    Python or numpy bool, 0/1) as 1.0/0.0 in ``info[key][k]`` (arrays of ``n``, NaN where absent)."""
    for key in LOCK_KEYS:
        if key in est_info:
            if key not in info:
                info[key] = np.full(n, np.nan)
            info[key][k] = 1.0 if bool(est_info[key]) else 0.0


def lock_metrics(info: Mapping[str, np.ndarray], keep: np.ndarray) -> dict[str, float]:
    """``locked_fraction`` (samples of ``keep`` the estimator reports locked, of those it reports
    on) and ``resets`` (samples of ``keep`` on which it re-initialized itself), from the per-sample
    ``info["locked"]``, ``info["reset"]`` (1.0, 0.0 or NaN where absent); empty when the estimator
    reports neither."""
    metrics: dict[str, float] = {}
    locked, reset = info.get("locked"), info.get("reset")
    if locked is not None:
        reported = keep & ~np.isnan(locked)
        metrics["locked_fraction"] = (
            float(np.mean(locked[reported] > 0.5)) if reported.any() else float("nan")
        )
    if locked is not None or reset is not None:
        metrics["resets"] = float(np.sum(reset[keep] > 0.5)) if reset is not None else 0.0
    return metrics

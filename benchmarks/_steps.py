"""Shared by the estimator-step benchmarks: one estimator stepped through a measurement sequence."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mhe_drive.estimators.registry import make_estimator


@dataclass(frozen=True)
class StepTimes:
    """Per-step wall times [s] (``time.perf_counter`` around ``step``), per-step solver times [s]
    (``Estimate.solve_time``), the fraction of samples the estimator flagged ok and the mean
    iteration count."""

    steps: np.ndarray
    solves: np.ndarray
    ok: float
    iterations: float


def time_steps(name: str, options: dict[str, Any], meas: list, drive: Any) -> StepTimes:
    """A fresh ``name`` estimator (``options``) for ``drive`` stepped once through ``meas``."""
    est = make_estimator(name, drive.motor, drive.Ts, **options)
    est.reset(meas[0].theta, meas[0].omega)
    steps = np.empty(len(meas))
    solves = np.empty(len(meas))
    ok = iterations = 0
    for k, m in enumerate(meas):
        t0 = time.perf_counter()
        e = est.step(m)
        steps[k] = time.perf_counter() - t0
        solves[k] = e.solve_time
        ok += e.ok
        iterations += e.iterations
    return StepTimes(steps, solves, ok / len(meas), iterations / len(meas))


@dataclass(frozen=True)
class StepSummary:
    """One configuration over the repeats: medians over repeats of the per-run median and p95
    step time and median solve time [us], the worst ok fraction, the mean iterations."""

    median_us: float
    p95_us: float
    solve_us: float
    ok: float
    iterations: float


def interleaved(
    configs: list[tuple[str, dict[str, Any]]], meas: list, drive: Any, repeats: int, warm: int
) -> list[StepSummary]:
    """Every ``(name, options)`` of ``configs`` timed ``repeats`` times, interleaved (a drift in
    the machine's load hits every configuration alike), the first ``warm`` samples left out."""
    runs: list[list[StepTimes]] = [[] for _ in configs]
    for _ in range(repeats):
        for i, (name, options) in enumerate(configs):
            runs[i].append(time_steps(name, options, meas, drive))

    def med(values: list[float]) -> float:
        return float(np.median(values)) * 1e6

    return [
        StepSummary(
            median_us=med([float(np.median(r.steps[warm:])) for r in rs]),
            p95_us=med([float(np.percentile(r.steps[warm:], 95)) for r in rs]),
            solve_us=med([float(np.median(r.solves[warm:])) for r in rs]),
            ok=min(r.ok for r in rs),
            iterations=float(np.mean([r.iterations for r in rs])),
        )
        for rs in runs
    ]

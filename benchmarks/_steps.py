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

"""Closed-loop samples per second per estimator: the compiled loop against the Python loop.

Paper 001's Table II run (drive ``andersson2018``, profile ``andersson2018-reversal``,
sensorless, the estimators as ``experiments/paper001_horizon_sweep.toml`` sets them) through
:func:`~mhe_drive.simulate.simulate`, for each estimator once with its compiled step in the
loop kernel (where it has one, :mod:`mhe_drive.compiled_loop`) and once in the Python loop
(:func:`~mhe_drive.compiled_loop.python_loop`), alternating run by run so that both see the
same load; also the sensor-fed loop without an estimator (the whole loop compiled). The
first (loading) run of each is not timed. Prints the median samples/s and the ratio
compiled / Python per estimator, with the load average.

Usage::

    python -m benchmarks.closed_loop [--repeats 5] [--duration 1.0]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import time
from typing import Any

from mhe_drive.compiled_loop import python_loop
from mhe_drive.drive.events import Feedback
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.compiled import compiled_step
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.simulate import simulate

DRIVE, PROFILE = "andersson2018", "andersson2018-reversal"
COMMON = {"pll_bandwidth": 20.0, "acquisition": False}
MHE = {"solver": "kkt-riccati", "prior": "window", "arrival_model": "window", "window_speed": "sample"}
ESTIMATORS: dict[str, tuple[str, dict[str, Any]]] = {
    "af-observer": ("af-observer", COMMON),
    "mhe N=1": ("mhe", {**COMMON, **MHE, "N": 1}),
    "mhe N=5": ("mhe", {**COMMON, **MHE, "N": 5}),
}


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _rate(estimator: tuple[str, dict[str, Any]] | None, duration: float, seed: int, python: bool) -> float:
    """Samples/s of one run (a new estimator each run)."""
    drive = drive_parameters(DRIVE)
    profile = get_profile(PROFILE)
    est = None
    if estimator is not None:
        name, options = estimator
        derived = {"inverter_dv": drive.inverter.dv, "inverter_band": drive.inverter.i_band}
        est = make_estimator(name, drive.motor, drive.Ts, **derived, **options)
    feedback = Feedback.SENSORS if est is None else Feedback.SENSORLESS
    n = int(round(duration / drive.Ts))
    with python_loop() if python else contextlib.nullcontext():
        t0 = time.perf_counter()
        simulate(drive, profile, duration=duration, estimator=est, feedback=feedback, seed=seed)
        return n / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--duration", type=float, default=1.0)
    args = parser.parse_args()
    print(f"closed loop, {DRIVE} {PROFILE}, {args.duration:g} s runs, median of {args.repeats}; {_load()}")
    _rate(None, 0.01, 0, False)
    kernel = statistics.median(_rate(None, args.duration, s, False) for s in range(args.repeats))
    print(f"  {'no estimator (kernel)':24s} {kernel:10.0f} samples/s")
    drive = drive_parameters(DRIVE)
    for label, spec in ESTIMATORS.items():
        has = compiled_step(make_estimator(spec[0], drive.motor, drive.Ts, **spec[1])) is not None
        _rate(spec, 0.01, 0, False)
        _rate(spec, 0.01, 0, True)
        compiled, python = [], []
        for s in range(args.repeats):
            compiled.append(_rate(spec, args.duration, s, False))
            python.append(_rate(spec, args.duration, s, True))
        c, p = statistics.median(compiled), statistics.median(python)
        kind = "compiled" if has else "no compiled step, Python"
        print(f"  {label:24s} {c:10.0f} samples/s ({kind}), Python loop {p:8.0f}, ratio {c / p:5.2f}")
    print(f"  ({_load()})")


if __name__ == "__main__":
    main()

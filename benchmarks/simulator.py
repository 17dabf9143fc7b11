"""Throughput of the drive simulator: samples per second, median over repeated runs.

Cases, each on its paper's profile:

- ``kernel``: plant + FOC with sensor (true-position) feedback, the whole loop compiled,
  averaged inverter (the set's own);
- ``switching``: the same compiled loop with the switching (carrier-PWM) inverter,
  ``update`` single when ``Ts = T_sw``, double when ``Ts = T_sw/2``;
- ``python-loop``: the same run through the Python sample loop with a passive estimator
  alongside (what every estimator run pays on top of its own ``step``) - the baseline the
  kernel is compared with, in the same process.

Usage::

    python benchmarks/simulator.py [--repeats 7] [--duration 0.5]

Prints, per drive set, the median samples/s of each case, the ratio kernel / python-loop and
the ratio switching / kernel.
The first (compiling) call of each case is not timed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.simulate import simulate

CASES = {
    "preindl2020": "preindl2020-speed",
    "eull2020": "eull2020-speed-step",
    "andersson2018": "andersson2018-reversal",
    "preindl2020-saturated": "preindl2020-speed",
}


class Passive:
    """Runs alongside and returns an empty estimate."""

    provides: frozenset[str] = frozenset()

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        return None

    def step(self, meas: Measurement) -> Estimate:
        return Estimate()


def switching(drive):
    """The drive with the switching inverter, single or double update as ``Ts`` says."""
    inv = drive.inverter
    update = "single" if abs(drive.Ts - inv.T_sw) <= 1e-9 * inv.T_sw else "double"
    return replace(drive, inverter=replace(inv, model="switching", update=update))


def rate(
    drive_name: str, profile_name: str, duration: float, repeats: int, estimator, model: str = "averaged"
) -> float:
    """Median samples per second over ``repeats`` timed runs (after one untimed warm-up run)."""
    drive = drive_parameters(drive_name)
    if model == "switching":
        drive = switching(drive)
    profile = get_profile(profile_name)
    simulate(drive, profile, duration=min(duration, 10 * drive.Ts), estimator=estimator)
    n = int(round(duration / drive.Ts))
    rates = []
    for seed in range(repeats):
        t0 = time.perf_counter()
        simulate(drive, profile, duration=duration, estimator=estimator, seed=seed)
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--duration", type=float, default=0.5, help="simulated time per run [s]")
    args = parser.parse_args()
    header = ("drive", "n_sub", "kernel [samples/s]", "python-loop [samples/s]", "ratio", "switching")
    print(
        f"{header[0]:24s} {header[1]:>5s} {header[2]:>20s} {header[3]:>24s} {header[4]:>7s} "
        f"{header[5] + ' [samples/s]':>22s} {'sw/kernel':>9s}"
    )
    for drive_name, profile_name in CASES.items():
        kernel = rate(drive_name, profile_name, args.duration, args.repeats, None)
        python = rate(drive_name, profile_name, args.duration / 10, max(3, args.repeats // 2), Passive())
        pwm = rate(drive_name, profile_name, args.duration, args.repeats, None, "switching")
        n_sub = drive_parameters(drive_name).n_sub
        print(
            f"{drive_name:24s} {n_sub:5d} {kernel:20,.0f} {python:24,.0f} {kernel / python:7.1f} "
            f"{pwm:22,.0f} {pwm / kernel:9.2f}"
        )


if __name__ == "__main__":
    main()

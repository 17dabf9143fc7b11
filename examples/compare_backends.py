"""The MHE on two QP backends over the sample log: the same estimates, different solve times.

    python examples/compare_backends.py OUT_DIR [--solvers kkt-riccati osqp] [--samples N]

Each backend solves the same moving-horizon QP every sample. Printed per backend: the RMS
angle error after 50 ms, the median solve time, and the largest angle difference from the
first backend; ``OUT_DIR/backends.csv`` holds the same, one row per backend.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import mhe_drive as md
from mhe_drive.signals import rms, wrap_to_pi

HERE = Path(__file__).resolve().parent


def run(log: md.RecordedLog, motor: md.MotorParameters, solver: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Angle estimates [rad] and solve times [s] of the MHE on ``solver`` over ``n`` rows."""
    estimator = md.make_estimator("mhe", motor, log.Ts, solver=solver)
    theta_hat, solve_time = np.full(n, np.nan), np.zeros(n)
    for meas in md.measurements(log):
        if meas.k == n:
            break
        est = estimator.step(meas)
        theta_hat[meas.k], solve_time[meas.k] = est.theta, est.solve_time
    return theta_hat, solve_time


def main(argv: Sequence[str] | None = None) -> list[dict[str, float | str]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--solvers", nargs=2, default=["kkt-riccati", "osqp"])
    parser.add_argument("--samples", type=int, help="only the first N rows (default: all)")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    log = md.read_log(HERE / "sample_log.csv")
    motor = md.load_motor(HERE / "motor.toml")
    n = len(log) if args.samples is None else min(args.samples, len(log))
    theta, _ = md.read_truth(HERE / "sample_truth.csv", log.t)
    keep = log.t[:n] >= log.t[0] + min(0.05, log.t[n - 1] / 2)
    rows: list[dict[str, float | str]] = []
    first: np.ndarray | None = None
    for solver in args.solvers:
        start = time.perf_counter()
        theta_hat, solve_time = run(log, motor, solver, n)
        wall = time.perf_counter() - start
        first = theta_hat if first is None else first
        rows.append(
            {
                "solver": solver,
                "theta_err_rms_deg": float(np.degrees(rms(wrap_to_pi(theta_hat - theta[:n])[keep]))),
                "max_diff_to_first_deg": float(np.degrees(np.max(np.abs(wrap_to_pi(theta_hat - first))))),
                "solve_time_median_us": float(1e6 * np.median(solve_time)),
                "wall_time_s": wall,
            }
        )
        shown = (f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in rows[-1].items())
        print(", ".join(shown))
    with open(args.out_dir / "backends.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return rows


if __name__ == "__main__":
    main()

"""Run an estimator on the sample log and write its estimates.

    python examples/estimate_log.py OUT_DIR [--estimator mhe] [--samples N]

Reads ``sample_log.csv`` (the measurements) and ``motor.toml`` (the nameplate) of this
folder, steps the estimator once per row from no knowledge of the angle, and writes
``OUT_DIR/estimates.csv`` (``t, theta_hat, omega_hat``). The true angle, in
``sample_truth.csv``, is read only to print the RMS angle error after the first 50 ms.
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import mhe_drive as md
from mhe_drive.signals import rms, wrap_to_pi

HERE = Path(__file__).resolve().parent


def estimate(name: str, samples: int | None, solver: str | None = None) -> tuple[md.RecordedLog, np.ndarray]:
    """The estimator's angle and speed on the first ``samples`` rows of the sample log,
    shape (n, 2) [rad, rad/s]."""
    log = md.read_log(HERE / "sample_log.csv")
    motor = md.load_motor(HERE / "motor.toml")
    options = {} if solver is None else {"solver": solver}
    estimator = md.make_estimator(name, motor, log.Ts, **options)  # starts at theta = omega = 0
    n = len(log) if samples is None else min(samples, len(log))
    out = np.full((n, 2), np.nan)
    for meas in md.measurements(log):
        if meas.k == n:
            break
        est = estimator.step(meas)
        out[meas.k] = est.theta, est.omega
    return log, out


def angle_error_deg(log: md.RecordedLog, theta_hat: np.ndarray, skip: float = 0.05) -> float:
    """RMS of the wrapped angle error after ``skip`` seconds [electrical degrees]."""
    theta, _ = md.read_truth(HERE / "sample_truth.csv", log.t)
    n = theta_hat.size
    keep = log.t[:n] >= log.t[0] + skip
    return float(np.degrees(rms(wrap_to_pi(theta_hat[keep] - theta[:n][keep]))))


def main(argv: Sequence[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--estimator", default="mhe")
    parser.add_argument("--samples", type=int, help="only the first N rows (default: all)")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    log, est = estimate(args.estimator, args.samples)
    with open(args.out_dir / "estimates.csv", "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["t", "theta_hat", "omega_hat"])
        writer.writerows(zip(log.t[: len(est)].tolist(), est[:, 0].tolist(), est[:, 1].tolist(), strict=True))
    error = angle_error_deg(log, est[:, 0])
    print(f"{args.estimator}: {len(est)} samples, RMS angle error after 50 ms = {error:.3f} deg")
    return error


if __name__ == "__main__":
    main()

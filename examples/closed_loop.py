"""A sensorless closed loop: the MHE's angle and speed feed the drive's controller.

    python examples/closed_loop.py OUT_DIR [--duration 0.3] [--estimator mhe]

Paper 001's drive (``andersson2018``) runs its torque-step profile with the controller on
the estimator's output (``Feedback.SENSORLESS``). Writes ``OUT_DIR/closed_loop.png`` (true and
estimated speed, the angle error) and ``OUT_DIR/closed_loop.csv`` (the run as a recorded log).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import mhe_drive as md  # noqa: E402
from mhe_drive.signals import rms, wrap_to_pi  # noqa: E402


def plot(result: md.SimulationResult, path: Path) -> None:
    """Speed (true and estimated) and angle error against time, in one figure."""
    fig, (ax_w, ax_e) = plt.subplots(2, 1, sharex=True, figsize=(7, 5), constrained_layout=True)
    ax_w.plot(result.t, result.omega, label="true")
    ax_w.plot(result.t, result.omega_hat, "--", label="estimated")
    ax_w.set_ylabel("speed [rad/s, electrical]")
    ax_w.legend()
    ax_e.plot(result.t, np.degrees(wrap_to_pi(result.theta_hat - result.theta)))
    ax_e.set_ylabel("angle error [deg, electrical]")
    ax_e.set_xlabel("t [s]")
    fig.suptitle(f"{result.drive}, {result.profile}: sensorless closed loop")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> float:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--duration", type=float, default=0.3, help="[s] (default: %(default)s)")
    parser.add_argument("--estimator", default="mhe")
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    drive = md.drive_parameters("andersson2018")
    estimator = md.make_estimator(args.estimator, drive.motor, drive.Ts)
    result = md.simulate(
        drive,
        md.get_profile("andersson2018-torque-step"),
        duration=args.duration,
        estimator=estimator,
        feedback=md.Feedback.SENSORLESS,
        seed=0,
    )
    plot(result, args.out_dir / "closed_loop.png")
    result.to_log(args.out_dir / "closed_loop.csv")
    error = float(np.degrees(rms(wrap_to_pi(result.theta_hat - result.theta))))
    print(f"{args.estimator} in the loop: {result.t.size} samples, RMS angle error = {error:.3f} deg")
    return error


if __name__ == "__main__":
    main()

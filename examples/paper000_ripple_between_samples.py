"""Paper 000 Table II: how much current ripple the samples miss on the switching inverter.

The ``ripple`` case measures the RMS ripple of the *sampled* currents. With regular sampling
synchronous with the carrier (the samples at its peak), every sample sees the current at the
middle of its switching pattern, close to the period's average, so the carrier's own ripple
does not reach it. This script measures what lies between the samples: it runs the case's
closed loop on the switching inverter, replays the run's commanded voltages open loop through
the same inverter (:func:`mhe_drive.drive.pwm.switching_response`) with the current recorded
at every switching event, and computes over the ripple window

- ``sampled``: the case's ripple of the true sampled currents (checked against the replay's);
- ``continuous``: the RMS of the continuous current about its mean;
- ``between``: the RMS of the continuous current about its sampled value (the sample held);
- ``offset``: the ripple of the currents sampled a quarter carrier period after the peak;
- ``estimated`` and ``est_error``: the ripple of the observer's estimated currents and of
  its estimation error (estimate minus the true sampled currents), to see whether the
  observer's parameter case reaches either.

Run: ``python examples/paper000_ripple_between_samples.py OUT [--param-case nominal] [--rho 10]``;
writes ``OUT/ripple_between_samples.csv``.
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.papers.p000.cases import CASE_KINDS, ripple_run
from mhe_drive.papers.p000.measures import estimated_dq, ripple, samples_between
from mhe_drive.papers.p000.reference import paper_ripple
from mhe_drive.signals import park, rms_norm

#: the carriers compared: (label, inverter overrides)
CARRIERS = {
    "switching 50 us single": {"model": "switching", "T_sw": 50e-6, "update": "single"},
    "switching 100 us double": {"model": "switching", "T_sw": 100e-6, "update": "double"},
}

#: the experiment files' observer options (paper000_table2_switching.toml)
OPTIONS = {
    "gamma": "1/lambda_max",
    "eps": 0.1,
    "comp_bandwidth": 200.0,
    "resistive_drop": False,
    "transition": "euler",
    "filter_metric": "flux",
}


def _dq(i_abc: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rotor-frame currents [A], shape (n, 2), of phase currents ``i_abc`` (n, 3) at ``theta``."""
    i_a, i_b, i_c = i_abc.T
    i_al = (2.0 * i_a - i_b - i_c) / 3.0
    i_be = (i_b - i_c) / math.sqrt(3.0)
    return np.column_stack(park(theta, i_al, i_be))


def measure(
    carrier: dict[str, Any], param_case: str, rho: float, seed: int = 0, **timing: float
) -> dict[str, float]:
    """The four ripples [A] of one ``ripple`` case on ``carrier`` (see the module docstring),
    the paper's value, and the largest difference [A] between the replay's sampled currents and
    the closed loop's (0: the replay is the same run); ``timing``: the case's ``settle`` and
    ``window`` [s] (default the experiment files')."""
    # imported here: mhe_drive.drive.pwm imported before the simulator's kernels is a circular import
    from mhe_drive.drive.pwm import switching_response

    kind = CASE_KINDS["ripple"]
    case = {"param_case": param_case, "inverter": carrier, "estimator_options": {**OPTIONS, "rho": rho}}
    params = kind.validate({**case, **timing})
    drive, res = ripple_run(seed=seed, **params)
    n = res.t.size
    speed = (np.array([0.0, res.t[-1] + drive.Ts]), np.full(2, res.omega[0]))
    rep = switching_response(
        drive, res.v_ab, omega0=res.omega[0], theta0=res.theta[0], speed=speed, trace_rows=40 * n
    )
    ss = samples_between(res, params["settle"], params["settle"] + params["window"])
    t_ev, i_ev = rep.trace[:, 0], rep.trace[:, 1:4]
    # the continuous current on a fine grid (linear between switching events)
    T_sw = drive.inverter.T_sw
    grid = np.arange(res.t[ss.start], res.t[ss.stop - 1] + drive.Ts, T_sw / 64.0)
    i_grid = np.column_stack([np.interp(grid, t_ev, i_ev[:, j]) for j in range(3)])
    theta_grid = res.theta[0] + res.omega[0] * grid
    i_dq_grid = _dq(i_grid, theta_grid)
    k_of = np.minimum(((grid + 1e-12) // drive.Ts).astype(int), n - 1)
    offset_t = res.t[ss] + 0.25 * T_sw
    i_off = np.column_stack([np.interp(offset_t, t_ev, i_ev[:, j]) for j in range(3)])
    i_dq_off = _dq(i_off, res.theta[0] + res.omega[0] * offset_t)
    i_hat = estimated_dq(res)[ss]
    return {
        "sampled": ripple(res.i_dq[ss]),
        "replay_mismatch": float(np.max(np.abs(rep.plant.i_abc[:n][ss] - res.i_abc[ss]))),
        "continuous": ripple(i_dq_grid),
        "between": rms_norm(i_dq_grid - res.i_dq[k_of]),
        "offset": ripple(i_dq_off),
        "estimated": ripple(i_hat),
        "est_error": ripple(i_hat - res.i_dq[ss]),
        "paper": paper_ripple("virtual-flux", rho, param_case),
    }


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="output folder")
    parser.add_argument("--param-case", action="append", help="000 Table II case(s); default all")
    parser.add_argument("--rho", type=float, action="append", help="rho value(s); default 10 and 0.01")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    cases = args.param_case or ["nominal", "0.8Ld", "1.2Ld", "0.6Lq", "1.4Lq", "0.9psi", "1.1psi", "tableI"]
    rows = []
    columns = ("sampled", "continuous", "between", "offset", "estimated", "est_error", "paper")
    print(f"{'carrier':24s} {'rho':>5s}  {'case':7s}" + "".join(f"{c:>12s}" for c in columns) + "  mismatch")
    for label, carrier in CARRIERS.items():
        for rho in args.rho or [10.0, 0.01]:
            for case in cases:
                m = measure(carrier, case, rho, args.seed)
                rows.append({"carrier": label, "rho": rho, "param_case": case, **m})
                ripples = "".join(f"{m[c]:12.3f}" for c in columns)
                print(f"{label:24s} {rho:5g}  {case:7s}{ripples}  {m['replay_mismatch']:.1e}")
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "ripple_between_samples.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows


if __name__ == "__main__":
    main()

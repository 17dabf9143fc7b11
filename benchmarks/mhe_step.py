r"""Turnaround of one MHE estimator step (paper 001 Table II, last column) for every backend and N.

One sensor-fed run of the ``andersson2018`` drive (its first profile, 8 kHz) gives the
measurement sequence; for every backend and horizon ``N`` a fresh ``mhe`` estimator is stepped
through it and each ``step`` (Kalman/arrival-cost update, window update, solve, Q-PLL, next
transition) is timed with ``time.perf_counter``. The baseline, timed in the same process and
interleaved with the others, is the active-flux observer. Printed per configuration: median
and 95th percentile of the step [us] (median over repeats), the median of the solver's own
call (``Estimate.solve_time``), the ratio to the baseline and the ratio of the paper's
turnaround (001 Table II: 8.8 / 20.8 / 38.1 / 61.3 / 93.4 us for N = 1..5) to ours.

Usage (from the repository root, as a module: as a script, ``benchmarks/solvers.py`` would
shadow the ``solvers`` package)::

    python -m benchmarks.mhe_step [--quick] [--N 1 2 3 4 5] [--backends kkt-riccati osqp] [--samples 2000]

``--quick`` times 300 samples of N = 1 and 5 on kkt-riccati and osqp, once.
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.mhe_step")

import argparse  # noqa: E402

from benchmarks._steps import interleaved  # noqa: E402
from mhe_drive.experiments.bench import recorded_measurements  # noqa: E402
from solvers import available_solvers  # noqa: E402

PAPER_TAT_US = {1: 8.8, 2: 20.8, 3: 38.1, 4: 61.3, 5: 93.4}
#: backends the window QP is not meant for (quadprog needs a positive definite Hessian)
UNSUPPORTED = {"qpsolvers:quadprog": "needs a positive definite Hessian; the window's is semidefinite"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--N", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    parser.add_argument("--backends", nargs="*", default=None)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.quick:
        args.N, args.samples, args.repeats = [1, 5], 300, 1
        args.backends = args.backends or ["kkt-riccati", "osqp"]
    backends = args.backends or [b for b in available_solvers() if b not in UNSUPPORTED]
    meas, drive, profile = recorded_measurements("andersson2018", args.samples, seed=0)
    warm = min(50, len(meas) // 4)  # first samples: start-up window and caches
    print(f"drive andersson2018, profile {profile}, {len(meas)} samples, {args.repeats} repeats")
    configs = [("af-observer", {}, None)] + [
        ("mhe", {"N": N, "solver": b}, (b, N)) for b in backends for N in args.N
    ]
    pairs = [(name, options) for name, options, _ in configs]
    summaries = interleaved(pairs, meas, drive, args.repeats, warm)
    base = summaries[0].median_us
    print(f"\nbaseline af-observer: median {base:.2f} us per step\n")
    header = f"{'backend':22s} {'N':>2s} {'median us':>10s} {'p95 us':>9s} {'solve us':>9s} {'x base':>8s}"
    print(header + f" {'paper us':>9s} {'paper/ours':>10s} {'ok':>6s}")
    for (_, _, key), r in zip(configs[1:], summaries[1:], strict=True):
        assert key is not None
        b, N = key
        paper = PAPER_TAT_US.get(N, float("nan"))
        print(
            f"{b:22s} {N:2d} {r.median_us:10.1f} {r.p95_us:9.1f} {r.solve_us:9.1f} {r.median_us / base:8.1f}"
            f" {paper:9.1f} {paper / r.median_us:10.2f} {r.ok:6.3f}"
        )
    for b, why in UNSUPPORTED.items():
        print(f"{b:22s} not timed: {why}")


if __name__ == "__main__":
    main()

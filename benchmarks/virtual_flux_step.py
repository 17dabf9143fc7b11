r"""Turnaround of one virtual-flux observer step (paper 000) against the linear observer.

One sensor-fed run of the ``eull2020`` drive (its first profile, 20 kHz) gives the measurement
sequence; a fresh estimator is stepped through it for every configuration and each ``step``
(model prediction, the sample's 2-variable problem and its solve, PI compensation) is timed
with ``time.perf_counter``. The baseline, timed in the same process and interleaved with the
others, is the one-sensor linear Luenberger observer (000 Table II, "Linear"). Printed per
configuration: median and 95th percentile of the step [us] (median over repeats), the median
of the solve alone (``Estimate.solve_time``), the mean Newton iterations, and the ratio to the
baseline. The paper's DSP figures (000 Section VI: about 5 us per iteration with eps = 0.1
against 1.5 us for the linear observer, a ratio of 3.3) are printed for reference; a Python
estimator on a PC is not a 200 MHz DSP, so only the ratios compare.

Usage (from the repository root, as a module, like the other benchmarks)::

    python -m benchmarks.virtual_flux_step [--quick] [--backends kkt clarabel] [--samples 4000]

``--quick`` times 500 samples of the Newton configurations and kkt, once.
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit(
        "run this benchmark as a module from the repository root: python -m benchmarks.virtual_flux_step"
    )

import argparse  # noqa: E402

from benchmarks._steps import interleaved  # noqa: E402
from formulations.virtual_flux import GAMMA_RULE  # noqa: E402
from mhe_drive.experiments.bench import recorded_measurements  # noqa: E402
from solvers import available_solvers  # noqa: E402

#: 000 Section VI: about 5 us per Newton iteration (eps = 0.1) and 1.5 us for the linear observer
PAPER_US = {"newton": 5.0, "linear": 1.5}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--backends", nargs="*", default=None, help="QP backends (default: all installed)")
    parser.add_argument("--samples", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.quick:
        args.samples, args.repeats = 500, 1
        args.backends = args.backends or ["kkt"]
    backends = args.backends if args.backends is not None else available_solvers()
    meas, drive, profile = recorded_measurements("eull2020", args.samples, seed=0)
    warm = min(50, len(meas) // 4)  # first samples: start-up and caches
    print(f"drive eull2020, profile {profile}, {len(meas)} samples, {args.repeats} repeats, rho = 10")
    configs = [
        ("linear-observer", {"phase": "a"}, "linear observer"),
        ("virtual-flux", {"phase": "a", "rho": 10.0}, "newton gamma=1"),
        (
            "virtual-flux",
            {"phase": "a", "rho": 10.0, "gamma": GAMMA_RULE, "eps": 0.1},
            "newton 1/lambda_max",
        ),
    ] + [("virtual-flux", {"phase": "a", "rho": 10.0, "solver": b}, b) for b in backends]
    pairs = [(name, options) for name, options, _ in configs]
    summaries = interleaved(pairs, meas, drive, args.repeats, warm)
    base = summaries[0].median_us
    print(f"\nbaseline linear observer: median {base:.2f} us per step", end="")
    print(f" (paper's DSP: {PAPER_US['linear']} us)\n")
    header = f"{'configuration':22s} {'median us':>10s} {'p95 us':>9s} {'solve us':>9s}"
    print(header + f" {'iter':>5s} {'x base':>7s}")
    for (_, _, label), r in zip(configs[1:], summaries[1:], strict=True):
        print(
            f"{label:22s} {r.median_us:10.1f} {r.p95_us:9.1f} {r.solve_us:9.1f} {r.iterations:5.2f}"
            f" {r.median_us / base:7.2f}"
        )
    print(f"\npaper (DSP): newton / linear = {PAPER_US['newton'] / PAPER_US['linear']:.1f} per iteration")


if __name__ == "__main__":
    main()

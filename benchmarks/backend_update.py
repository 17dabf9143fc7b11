r"""Cost of a backend's own per-sample update (``_update``) on the MHE windows, beside OSQP's.

The windows are those of :mod:`benchmarks.solvers` (active-flux MHE, drive
``andersson2018``). Each backend is set up on the first window's canonical QP; for every
following window, ``_update(qp, changed)`` with every field flagged as changed is timed
(``time.perf_counter``), then the window is solved (not timed) so that the solver's state is
that of a real run. The canonical QPs and their ``P_upper`` are built before the timing:
what is timed is the backend's part alone (scattering the new values into its native
arrays, or handing them to the native update where the backend does that at once), which
the layer above calls with arrays on the setup's pattern. Printed: median and 95th
percentile [us] and the ratio of the medians to OSQP's, timed in the same process.

Usage (from the repository root, as a module)::

    python -m benchmarks.backend_update [--N 5] [--samples 300] [--backends daqp piqp proxsuite osqp]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.backend_update")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.solvers import DriveData, windows  # noqa: E402
from solvers import QP, SolverSettings, StagedQP, available_solvers, make_solver  # noqa: E402

DEFAULT_BACKENDS = ("daqp", "piqp", "proxsuite", "osqp", "clarabel")
ALL_CHANGED = dict.fromkeys(("P", "q", "A", "l", "u"), True)


def update_times(name: str, qps: list[QP], settings: SolverSettings) -> np.ndarray:
    """Seconds of ``_update`` per window (every field flagged as changed)."""
    solver = make_solver(name, settings)
    solver.setup(qps[0])
    solver.solve()
    times = []
    for qp in qps[1:]:
        t0 = time.perf_counter()
        solver._update(qp, ALL_CHANGED)
        times.append(time.perf_counter() - t0)
        solver._qp = qp  # what BaseSolver.update does before calling _update
        solver.solve()
    return np.asarray(times)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--backends", nargs="+", default=list(DEFAULT_BACKENDS))
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    qps = [StagedQP(**w).canonical for w in windows(args.N, args.samples + args.N, DriveData(), rng)]
    for qp in qps:
        _ = qp.P_upper  # built before the timing (cached on the QP)
    settings = SolverSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=4000)
    present = set(available_solvers())
    rows = {b: update_times(b, qps, settings) for b in args.backends if b in present}
    print(f"N = {args.N}: n = {qps[0].n}, m = {qps[0].m}, {len(qps) - 1} updates per backend")
    base = float(np.median(rows["osqp"])) if "osqp" in rows else float("nan")
    print(f"{'backend':12s} {'median us':>10s} {'p95 us':>9s} {'x osqp':>7s}")
    for name, t in rows.items():
        med = float(np.median(t))
        print(f"{name:12s} {1e6 * med:10.2f} {1e6 * np.percentile(t, 95):9.2f} {med / base:7.2f}")


if __name__ == "__main__":
    main()

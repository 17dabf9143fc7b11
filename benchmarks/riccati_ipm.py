r"""``kkt-riccati``'s interior-point method against its active-set method on real MHE windows.

One sensor-fed run of the ``andersson2018`` drive (its first profile) is stepped through the
``mhe`` estimator (bounded window, horizon ``N``, ``kkt-riccati`` active-set method); the
window of every sample is recorded. Then, in the same process and interleaved sample by
sample, each window is solved by ``solve_fast`` of

* the active-set method (warm started from the previous window's active set, as the
  estimator runs it), the baseline;
* the interior-point method, warm started from the previous window's iterate;
* the interior-point method from its cold starting point;

and each call is timed with ``time.perf_counter``. The error of the interior point is
``||x - x*||_inf / max(1, ||x*||_inf)`` over the window's states and disturbances, with
``x*`` the active-set method's answer (an exact KKT point: it ends on a solved equality
constrained QP of its working set), at the same ``eps``.

Printed per configuration: median and 95th percentile of the solve [us], ratio of the
medians to the active-set method's, mean iterations, the median and largest error,
and the fraction of windows solved.

Usage (from the repository root, as a module)::

    python -m benchmarks.riccati_ipm [--N 5] [--samples 2000] [--eps 1e-8]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.riccati_ipm")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from mhe_drive.estimators.registry import make_estimator  # noqa: E402
from mhe_drive.experiments.bench import recorded_measurements  # noqa: E402
from solvers import SolverSettings, make_solver  # noqa: E402
from solvers.problem import StagedQP  # noqa: E402


def record_windows(N: int, samples: int) -> list[StagedQP]:
    """The bounded MHE window of every sample of one run (after the window has filled)."""
    meas, drive, _ = recorded_measurements("andersson2018", samples, seed=0)
    est = make_estimator("mhe", drive.motor, drive.Ts, N=N, solver="kkt-riccati")
    est.reset(meas[0].theta, meas[0].omega)
    windows = []
    for m in meas:
        est.step(m)
        if getattr(est.solver, "_staged", None) is None:
            continue  # the window has not been solved yet (start-up)
        staged = est.solver.problem  # type: ignore[attr-defined]
        if staged.N == N:
            windows.append(staged)
    return windows


def _solver(method: str, warm: bool, eps: float) -> object:
    opts = {"method": method}
    st = SolverSettings(eps_abs=eps, eps_rel=eps, max_iter=100, warm_start=warm, options=opts)
    return make_solver("kkt-riccati", st)


def run(windows: list[StagedQP], eps: float) -> dict[str, dict[str, np.ndarray]]:
    """Times [s], iterations, status and answers of the three configurations per window."""
    names = ("active-set", "ipm warm", "ipm cold")
    solvers = [_solver("active-set", True, eps), _solver("ipm", True, eps), _solver("ipm", False, eps)]
    for s in solvers:
        s.setup(windows[0])  # type: ignore[attr-defined]
    out = {n: {"t": [], "it": [], "ok": [], "z": []} for n in names}
    for win in windows:
        for name, s in zip(names, solvers, strict=True):
            s.update_problem(win)  # type: ignore[attr-defined]
            t0 = time.perf_counter()
            res = s.solve_fast()  # type: ignore[attr-defined]
            t1 = time.perf_counter()
            rec = out[name]
            rec["t"].append(t1 - t0)
            rec["it"].append(res.iterations)
            rec["ok"].append(res.status.ok)
            rec["z"].append(np.concatenate([res.x.ravel(), res.w.ravel()]))
    return {n: {k: np.asarray(v) for k, v in rec.items()} for n, rec in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--N", type=int, default=5)
    parser.add_argument("--samples", type=int, default=2000)
    parser.add_argument("--eps", type=float, default=1e-8)
    args = parser.parse_args()
    windows = record_windows(args.N, args.samples)
    run(windows[:50], args.eps)  # compile / load the kernels and warm the caches
    res = run(windows, args.eps)
    ref = res["active-set"]["z"]
    base = float(np.median(res["active-set"]["t"])) * 1e6
    print(f"mhe N = {args.N}, {len(windows)} windows, eps {args.eps:g}; reference: active-set answers")
    print(f"{'method':12s} {'median us':>10s} {'p95 us':>8s} {'x base':>7s} {'iters':>6s}"
          f" {'med err':>9s} {'max err':>9s} {'solved':>7s}")  # fmt: skip
    for name, rec in res.items():
        t = rec["t"] * 1e6
        scale = np.maximum(1.0, np.abs(ref).max(axis=1))
        err = np.abs(rec["z"] - ref).max(axis=1) / scale
        err = err[rec["ok"] & res["active-set"]["ok"]]
        print(
            f"{name:12s} {np.median(t):10.1f} {np.percentile(t, 95):8.1f} {np.median(t) / base:7.2f}"
            f" {rec['it'].mean():6.1f} {np.median(err):9.1e} {err.max():9.1e} {rec['ok'].mean():7.3f}"
        )


if __name__ == "__main__":
    main()

r"""Cost of the layer's answer check (:mod:`solvers.verify`) per solve.

Two problems: the canonical QP of an MHE window (``StagedQP`` with ``nx = nw = 4``,
``N = 4``: ``n = 36``, ``m = 72``; ``--N`` changes it) and a random sparse QP with
``n = 40``, ``m = 80``. For each, the answer is the exact KKT point from ``kkt``, and
the times (``time.perf_counter``, median and p95 over ``--samples`` calls, in us) are:

* ``check``: :func:`solvers.verify.checked_status`, the call ``BaseSolver.solve`` makes;
* ``staged``: :func:`solvers.verify.run_staged` around a run that returns at once, the
  call of ``kkt-riccati``'s ``solve_fast`` (MHE window only);
* baselines in the same process: one ``scipy.sparse`` product ``A @ x``, and the residuals
  as ``QPSolution`` computed them before (``A @ x``, ``P @ x``, ``A.T @ y`` and the norms).

With ``--mhe``, also the MHE estimator on ``kkt-riccati``'s fast path (``N = 5``, the
``andersson2018`` run of ``benchmarks.mhe_step``), stepped with the check and with
:func:`solvers.verify.run_staged` replaced by a bare run, interleaved over ``--repeats``:
medians of the step and of ``Estimate.solve_time`` (which contains the check) [us].

Usage (from the repository root)::

    python -m benchmarks.verify_check [--samples 20000] [--N 4] [--mhe] [--repeats 5]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.verify_check")

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from solvers import (  # noqa: E402
    QP,
    QPSolution,
    SolverSettings,
    SolveStatus,
    StagedQP,
    make_solver,
    verify,  # noqa: E402
)


def _times(fn: Callable[[], object], samples: int) -> tuple[float, float]:
    """Median and p95 of ``fn()``'s wall time [us] (one warm-up call first)."""
    fn()
    t = np.empty(samples)
    clock = time.perf_counter
    for i in range(samples):
        t0 = clock()
        fn()
        t[i] = clock() - t0
    return float(np.median(t) * 1e6), float(np.percentile(t, 95) * 1e6)


def window(N: int, rng: np.random.Generator) -> StagedQP:
    """An MHE-shaped window: 4 states, 4 process noises, a box on ``w``, 2 rows of ``C``."""
    nx = nw = 4
    A = np.eye(nx) + 0.05 * rng.standard_normal((N, nx, nx))
    return StagedQP(
        A=A, B=np.broadcast_to(np.eye(nx), (N, nx, nw)), c=0.1 * rng.standard_normal((N, nx)),
        Q=np.broadcast_to(np.eye(nx), (N + 1, nx, nx)), q=rng.standard_normal((N + 1, nx)),
        R=np.broadcast_to(10 * np.eye(nw), (N, nw, nw)), r=np.zeros((N, nw)),
        w_lb=-0.05, w_ub=0.05,
    )  # fmt: skip


def random_qp(n: int, m: int, rng: np.random.Generator) -> QP:
    M = sp.random(n, n, density=0.1, random_state=rng)
    P = M @ M.T + 0.1 * sp.eye(n)
    A = sp.random(m, n, density=0.1, random_state=rng) + sp.eye(m, n)
    return QP(P=P, q=rng.standard_normal(n), A=A, l=-np.ones(m), u=np.ones(m))


def _old_residuals(qp: QP, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    Ax = qp.A @ x
    rp = float(np.max(np.maximum(qp.l - Ax, 0) + np.maximum(Ax - qp.u, 0), initial=0.0))
    rd = float(np.max(np.abs(qp.P @ x + qp.q + qp.A.T @ y), initial=0.0))
    return rp, rd


def _row(name: str, med: float, p95: float, base: float) -> None:
    print(f"  {name:34s} {med:8.2f} {p95:8.2f} {med / base:8.2f}")


def bench(label: str, qp: QP, samples: int, staged: StagedQP | None) -> None:
    settings = SolverSettings(eps_abs=1e-8, eps_rel=1e-8)
    sol = _solve(qp)
    x, y = sol.x.copy(), sol.y.copy()
    ok = SolveStatus.SOLVED
    print(f"{label}: n = {qp.n}, m = {qp.m}, nnz(P) = {qp.P.nnz}, nnz(A) = {qp.A.nnz};"
          f" status after the check: {verify.checked_status(qp, x, y, ok, settings).name}")  # fmt: skip
    print(f"  {'':34s} {'median':>8s} {'p95':>8s} {'/ A@x':>8s}   [us]")
    base, base95 = _times(lambda: qp.A @ x, samples)
    _row("baseline: scipy A @ x", base, base95, base)
    _row("baseline: residuals via scipy", *_times(lambda: _old_residuals(qp, x, y), samples), base)
    _row(
        "check (BaseSolver.solve)",
        *_times(lambda: verify.checked_status(qp, x, y, ok, settings), samples),
        base,
    )
    if staged is not None:
        solver = make_solver("kkt-riccati", settings)
        solver.setup(staged)
        res = solver.solve_fast()
        print(f"  solve_fast status with the check: {res.status.name}")
        views, yb = solver._v, solver._y  # the arrays the fast path hands over

        def run(warm: bool) -> tuple[SolveStatus, int]:
            return ok, 0

        _row(
            "staged check (solve_fast)",
            *_times(lambda: verify.run_staged(run, False, views, yb, False, settings), samples),
            base,
        )


def _solve(qp: QP) -> QPSolution:
    solver = make_solver("kkt", SolverSettings(eps_abs=1e-12, eps_rel=1e-12))
    solver.setup(qp)
    sol = solver.solve()
    assert sol.status.ok, sol.status
    return sol


def _bare_run(
    run: Callable[[bool], tuple[SolveStatus, int]], warm: bool, *_: object
) -> tuple[SolveStatus, int]:
    return run(warm)


def mhe(repeats: int) -> None:
    """The estimator's step with and without the fast path's check, interleaved."""
    from benchmarks._steps import time_steps
    from mhe_drive.experiments.bench import recorded_measurements

    meas, drive, _ = recorded_measurements("andersson2018", 2000, seed=0)
    options = {"N": 5, "solver": "kkt-riccati"}
    checked = verify.run_staged
    runs: dict[str, list[tuple[float, float]]] = {"with check": [], "without": []}
    for _ in range(repeats):
        for label in runs:
            verify.run_staged = checked if label == "with check" else _bare_run  # type: ignore[assignment]
            try:
                t = time_steps("mhe", options, meas, drive)
            finally:
                verify.run_staged = checked
            runs[label].append((float(np.median(t.steps[50:])), float(np.median(t.solves[50:]))))
    print(f"MHE N = 5 on kkt-riccati (fast path), {len(meas)} samples, {repeats} repeats interleaved")
    print(f"  {'':12s} {'step':>8s} {'solve':>8s}   [us, median over repeats of per-run medians]")
    med = {k: np.median(np.array(v), axis=0) * 1e6 for k, v in runs.items()}
    for label, (step, solve) in med.items():
        print(f"  {label:12s} {step:8.2f} {solve:8.2f}")
    d = med["with check"] - med["without"]
    print(f"  {'difference':12s} {d[0]:8.2f} {d[1]:8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--N", type=int, default=4)
    parser.add_argument("--mhe", action="store_true")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    win = window(args.N, rng)
    bench(f"MHE window N = {args.N}", win.canonical, args.samples, win)
    bench("random sparse QP", random_qp(40, 80, rng), args.samples, None)
    if args.mhe:
        mhe(args.repeats)


if __name__ == "__main__":
    main()

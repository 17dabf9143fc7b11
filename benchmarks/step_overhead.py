r"""Per-sample overhead of the estimators around their QP backends: step time minus solve time.

One sensor-fed run of the ``andersson2018`` drive (8 kHz) gives the MHE's measurement
sequence, one of ``eull2020`` (20 kHz) the virtual-flux observer's. For every backend a fresh
estimator is stepped through it (``benchmarks._steps.time_steps``: ``time.perf_counter``
around ``step``), repeats interleaved. Printed per configuration, medians over repeats of
the per-run figures: median and p95 of the step [us], of ``Estimate.solve_time`` (the
backend's own calls: its update hook and its solve) and of the per-sample overhead
``step - solve``, and the ratio of the median step to the median solve.

OSQP on the same windows: the MHE windows of one run are recorded and replayed on a bare
OSQP solver through its compiled object (``update_data_vec``/``update_data_mat``, then
``solve``, warm started by OSQP itself, the MHE's settings); printed are its median update +
solve and solve alone, and the MHE step's median over each.

Virtual flux: the Newton configuration (no QP) is the estimator's own cost; a QP backend's
``overhead - overhead(newton)`` is what its QP path adds.

Baseline: with ``--baseline-tree DIR`` (a checkout of another commit, e.g. a worktree of
main) the MHE and virtual-flux tables are measured again in a subprocess on that tree, the
same way, interleaved run by run with this tree's (then also measured in a subprocess, so
that both run in a fresh process), and so is the OSQP comparison (its MHE step and bare
OSQP, both in that tree's process).

Usage (from the repository root, as a module)::

    python -m benchmarks.step_overhead [--samples 1500] [--repeats 3] [--backends osqp clarabel]
                                       [--baseline-tree DIR]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.step_overhead")

import argparse  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from solvers import available_solvers  # noqa: E402

MHE_BACKENDS = ["osqp", "clarabel", "kkt", "kkt-riccati", "cvxpy", "daqp", "piqp", "proxsuite"]
VF_BACKENDS = ["osqp", "clarabel"]
#: cvxpy canonicalizes in Python every solve (milliseconds): fewer samples
SLOW = {"cvxpy": 300}


def measure(spec: dict[str, Any]) -> dict[str, Any]:
    """Every configuration of ``spec`` timed ``repeats`` times, interleaved; per configuration
    the per-run (median, p95) of step, solve and step - solve [us] and the ok fraction.

    Self-contained (imports inside) so that it also runs, by its source, on another tree."""
    import numpy as np

    from benchmarks._steps import time_steps
    from mhe_drive.experiments.bench import recorded_measurements

    seqs = {d: recorded_measurements(d, spec["samples"], seed=0)[:2] for d in {c[1] for c in spec["configs"]}}
    out: dict[str, list] = {c[0]: [] for c in spec["configs"]}
    for _ in range(spec["repeats"]):
        for label, drive_name, name, options, samples in spec["configs"]:
            meas, drive = seqs[drive_name]
            t = time_steps(name, options, meas[:samples], drive)
            w = min(50, samples // 4)
            step, solve = t.steps[w:] * 1e6, t.solves[w:] * 1e6
            over = step - solve
            out[label].append(
                [float(np.median(step)), float(np.percentile(step, 95)), float(np.median(solve)),
                 float(np.percentile(solve, 95)), float(np.median(over)), float(np.percentile(over, 95)),
                 t.ok]
            )  # fmt: skip
    return out


def _configs(backends: list[str], vf_backends: list[str], samples: int) -> list[list[Any]]:
    configs: list[list[Any]] = []
    for b in backends:
        configs.append(
            [f"mhe {b}", "andersson2018", "mhe", {"N": 5, "solver": b}, min(samples, SLOW.get(b, samples))]
        )
    configs.append(["vf newton", "eull2020", "virtual-flux", {"phase": "a", "rho": 10.0}, samples])
    for b in vf_backends:
        configs.append(
            [f"vf {b}", "eull2020", "virtual-flux", {"phase": "a", "rho": 10.0, "solver": b}, samples]
        )
    return configs


def _on_tree(tree: str, spec: Any, fn: Any = None) -> Any:
    """``fn`` (default :func:`measure`) run by its source in a subprocess with ``tree`` first
    on the path, on the JSON argument ``spec``."""
    fn = measure if fn is None else fn
    code = (
        "import time\nimport numpy as np\n"
        + inspect.getsource(fn)
        + f"\nimport json, sys\nprint(json.dumps({fn.__name__}(json.loads(sys.argv[1]))))\n"
    )
    env = {**os.environ, "PYTHONPATH": tree}
    done = subprocess.run(
        [sys.executable, "-c", "from __future__ import annotations\n" + code, json.dumps(spec)],
        cwd=tree, env=env, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(done.stdout.strip().splitlines()[-1])


def osqp_on_windows(samples: int) -> dict[str, float]:
    """The MHE (N = 5, osqp) step against a bare OSQP on the windows of the same run [us]."""
    import osqp

    from mhe_drive.estimators.registry import make_estimator
    from mhe_drive.experiments.bench import recorded_measurements
    from solvers.backends._common import translate_settings
    from solvers.backends.osqp_ import DEFAULTS, OSQP_INFTY, SETTINGS

    meas, drive, _ = recorded_measurements("andersson2018", samples, seed=0)
    est = make_estimator("mhe", drive.motor, drive.Ts, N=5, solver="osqp")
    est.reset(meas[0].theta, meas[0].omega)
    windows, steps = [], []
    for m in meas:
        t0 = time.perf_counter()
        est.step(m)
        steps.append(time.perf_counter() - t0)
        if est.window.full:
            qp = est.solver.qp
            windows.append(
                (qp.P_upper, qp.q, qp.A, np.maximum(qp.l, -OSQP_INFTY), np.minimum(qp.u, OSQP_INFTY))
            )
    bare = osqp.OSQP()
    P, q, A, l, u = windows[0]
    bare.setup(
        P=P.copy(),
        q=q.copy(),
        A=A.copy(),
        l=l,
        u=u,
        **{**DEFAULTS, **translate_settings(est.solver.settings, SETTINGS)},
    )
    ext = bare._solver  # the compiled solver the wrapper calls
    both, alone = [], []
    for P, q, A, l, u in windows[1:]:
        t0 = time.perf_counter()
        ext.update_data_vec(q=q, l=l, u=u)
        ext.update_data_mat(P_x=P.data, P_i=None, A_x=A.data, A_i=None)
        t1 = time.perf_counter()
        ext.solve()
        t2 = time.perf_counter()
        both.append(t2 - t0)
        alone.append(t2 - t1)
    w = min(50, len(alone) // 4)
    return {
        "step": float(np.median(steps[-len(alone) + w :])) * 1e6,
        "update_solve": float(np.median(both[w:])) * 1e6,
        "solve": float(np.median(alone[w:])) * 1e6,
    }


def _table(title: str, res: dict[str, Any], labels: list[str]) -> None:
    print(f"\n{title}")
    head = f"{'configuration':18s} {'step p50':>9s} {'p95':>8s} {'solve p50':>10s} {'p95':>8s}"
    print(head + f" {'over p50':>9s} {'p95':>8s} {'step/solve':>10s} {'ok':>5s}")
    for label in labels:
        if label not in res:
            continue
        r = np.median(np.array(res[label]), axis=0)
        ratio = r[0] / r[2] if r[2] > 0 else float("nan")
        print(
            f"{label:18s} {r[0]:9.1f} {r[1]:8.1f} {r[2]:10.1f} {r[3]:8.1f} {r[4]:9.1f} {r[5]:8.1f}"
            f" {ratio:10.2f} {r[6]:5.2f}"
        )
    if "vf newton" in res:
        base = float(np.median(np.array(res["vf newton"]), axis=0)[4])
        for label in labels:
            if label.startswith("vf ") and label != "vf newton" and label in res:
                extra = float(np.median(np.array(res[label]), axis=0)[4]) - base
                print(f"  {label}: overhead - overhead(newton) = {extra:.1f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=1500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--backends", nargs="*", default=None)
    parser.add_argument("--baseline-tree", default=None)
    args = parser.parse_args()
    have = available_solvers()
    backends = [b for b in (args.backends or MHE_BACKENDS) if b in have]
    vf = [b for b in VF_BACKENDS if b in have and (args.backends is None or b in args.backends)]
    configs = _configs(backends, vf, args.samples)
    labels = [c[0] for c in configs]
    print(
        f"MHE N = 5 on andersson2018, virtual flux on eull2020; {args.samples} samples,"
        f" {args.repeats} repeats"
    )
    if os.getloadavg()[0] > 1.0:
        print(f"load average {os.getloadavg()[0]:.1f}: figures are slower than on an idle machine")
    mine: dict[str, list] = {label: [] for label in labels}
    base: dict[str, list] = {label: [] for label in labels}
    for _ in range(args.repeats):  # one repeat at a time on each tree, so a load drift hits both
        spec = {"samples": args.samples, "repeats": 1, "configs": configs}
        # against a baseline, this tree is measured in a fresh process too (a long-lived
        # process, the benchmark's own, measured even unchanged paths 20-30% slower)
        here = _on_tree(os.getcwd(), spec) if args.baseline_tree else measure(spec)
        for label, rows in here.items():
            mine[label] += rows
        if args.baseline_tree:
            for label, rows in _on_tree(args.baseline_tree, spec).items():
                base[label] += rows
    _table("this tree (us)", mine, labels)
    if args.baseline_tree:
        _table(f"baseline tree {args.baseline_tree} (us)", base, labels)
        print("\nratio baseline / this tree, median step and median overhead:")
        for label in labels:
            b, m = np.median(np.array(base[label]), axis=0), np.median(np.array(mine[label]), axis=0)
            print(f"  {label:18s} step {b[0] / m[0]:8.1f}x   overhead {b[4] / max(m[4], 1e-9):8.1f}x")
    if "osqp" in backends:
        trees = [("this tree", None)]
        if args.baseline_tree:
            trees.append(("baseline tree", args.baseline_tree))
        print("\nOSQP on the MHE's windows (compiled solver object, warm started by OSQP):")
        for name, tree in trees:
            if tree is None:
                r = osqp_on_windows(args.samples)
            else:
                r = _on_tree(tree, args.samples, osqp_on_windows)
            print(
                f"  {name}: update + solve {r['update_solve']:.1f} us, solve {r['solve']:.1f} us;"
                f" MHE step {r['step']:.1f} us; MHE step / (update + solve) ="
                f" {r['step'] / r['update_solve']:.2f}, step / solve = {r['step'] / r['solve']:.2f}"
            )


if __name__ == "__main__":
    main()

"""Wall time of a sweep on one and two local workers and on a two-worker Dask LocalCluster.

The sweep is paper 001's Table II study (``experiments/paper001_horizon_sweep.toml``: the
active-flux observer and the MHE N = 1..5 on ``kkt-riccati``, sensorless) cut to ``--seeds``
seeds of ``--duration`` seconds: by default 2 seeds x 6 estimators = 12 one-second runs.

Each mode runs the sweep once untimed (the workers' fork server, or the Dask workers, start
and load their kernels; this process loads its own for ``--jobs 1``), then ``--repeats``
timed runs of :func:`~mhe_drive.experiments.runner.run_experiment` into a fresh folder; the
medians and the ratios ``jobs 1 / jobs 2`` and ``dask / jobs 2`` are printed, with the load
average before and after, and whether every mode gave the serial run's table (timing
metrics left out).

With other sessions running, the figures say little about the workers: Linux's autogroup
scheduler (``/proc/sys/kernel/sched_autogroup_enabled``) shares the cores between sessions,
so the main process and its workers, one session, get the same share with one worker or
two, while a Dask LocalCluster's worker processes get shares of their own. The ratios mean
what they say on an otherwise idle machine; the load average is printed for that reason.

``--cli`` also times fresh ``mhe-drive run`` processes (import and start-up included) with
``--jobs 1`` and ``--jobs 2``; ``--full`` times the full study (40 seeds x 5 s, 240 runs) once
per worker count through the CLI.

Usage::

    python -m benchmarks.sweep [--repeats 3] [--seeds 2] [--duration 1.0] [--cli] [--full]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mhe_drive.experiments.cases import is_timing_metric
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "experiments" / "paper001_horizon_sweep.toml"


def sweep_text(seeds: int, duration: float) -> str:
    """The study's file with ``seeds`` seeds of ``duration`` seconds."""
    text = STUDY.read_text()
    text = re.sub(r"(?m)^seeds = \d+$", f"seeds = {seeds}", text, count=1)
    return re.sub(r"(?m)^duration = [0-9.]+$", f"duration = {duration!r}", text, count=1)


def _table(results: Any) -> list[str]:
    """The long table's rows without the timing metrics, as text (NaN equal to NaN)."""
    table = results.assemble_table().to_pylist()
    return [repr(tuple(row.values())) for row in table if not is_timing_metric(row["metric"])]


def time_mode(text: str, repeats: int, **options: Any) -> tuple[float, list[str]]:
    """Median wall time [s] of ``repeats`` runs after one untimed run, and the table."""
    walls = []
    table: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats + 1):
            t0 = time.perf_counter()
            results, summary = run_experiment(
                parse_experiment(text), Path(tmp) / f"r{r}", progress=False, **options
            )
            wall = time.perf_counter() - t0
            if summary.failed:
                raise RuntimeError(f"{len(summary.failed)} runs failed: {summary.failed[0]}")
            if r > 0:
                walls.append(wall)
            table = _table(results)
    return statistics.median(walls), table


def time_dask(text: str, repeats: int) -> tuple[float, list[str]]:
    """:func:`time_mode` on a LocalCluster of two single-threaded worker processes."""
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        return time_mode(text, repeats, executor="dask", scheduler=cluster.scheduler_address)


def time_cli(path: Path, jobs: int, repeats: int) -> float:
    """Median wall time [s] of fresh ``mhe-drive run`` processes with ``--jobs``."""
    script = str(Path(sys.executable).with_name("mhe-drive"))
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            cmd = [script, "run", str(path), "--out", f"{tmp}/c{r}", "--jobs", str(jobs)]
            t0 = time.perf_counter()
            subprocess.run([*cmd, "--no-report", "--no-progress"], check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--cli", action="store_true", help="also time fresh mhe-drive processes")
    parser.add_argument("--full", action="store_true", help="time the full study through the CLI")
    parser.add_argument("--no-dask", action="store_true")
    args = parser.parse_args()
    text = sweep_text(args.seeds, args.duration)
    runs = len(parse_experiment(text).seeds) * 6
    print(f"sweep: {runs} runs of {args.duration:g} s, median of {args.repeats}; {_load()}")
    t1, table1 = time_mode(text, args.repeats, jobs=1)
    print(f"  jobs 1: {t1:.2f} s   ({_load()})")
    t2, table2 = time_mode(text, args.repeats, jobs=2)
    print(f"  jobs 2: {t2:.2f} s   ratio jobs 1 / jobs 2 = {t1 / t2:.2f}   same table: {table2 == table1}")
    if not args.no_dask:
        td, tabled = time_dask(text, args.repeats)
        print(f"  dask 2: {td:.2f} s   ratio dask / jobs 2 = {td / t2:.2f}   same table: {tabled == table1}")
    print(f"  ({_load()})")
    if args.cli or args.full:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "sweep.toml"
            path.write_text(text if not args.full else STUDY.read_text())
            label = "full study (240 runs of 5 s)" if args.full else "fresh processes"
            reps = 1 if args.full else args.repeats
            c1 = time_cli(path, 1, reps)
            c2 = time_cli(path, 2, reps)
            print(f"  CLI, {label}: jobs 1 {c1:.2f} s, jobs 2 {c2:.2f} s, ratio {c1 / c2:.2f}   ({_load()})")


if __name__ == "__main__":
    main()

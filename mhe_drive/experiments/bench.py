"""``mhe-drive bench``: per-sample turnaround of the estimators, against a baseline in the same process.

One run of a drive on its sensors (no estimator, the compiled loop) gives the measurement
sequence; every estimator configuration is then stepped through that same sequence (as in
``mhe-drive estimate``), each ``step`` call timed with ``time.perf_counter``. Printed per
configuration: the median over repeats of the per-sample median and 95th percentile [us],
and the ratio of the median to the baseline's (the active-flux observer, paper 001's
benchmark), timed in the same process, interleaved with the others.
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mhe_drive.drive.profiles import available_profiles, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Measurement
from mhe_drive.estimators.registry import available_estimators, estimator_entry, make_estimator
from mhe_drive.experiments.progress import progress_bar
from mhe_drive.experiments.simulation import RecordingEstimator, run_estimator
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.simulate import simulate

BASELINE = "af-observer"


@dataclass(frozen=True)
class BenchConfig:
    """One estimator configuration to time."""

    estimator: str
    options: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        opts = " ".join(f"{k}={v}" for k, v in self.options)
        return f"{self.estimator} {opts}".strip()


@dataclass(frozen=True)
class BenchResult:
    """One configuration's figures: per-sample step time [us], median over repeats."""

    config: BenchConfig
    median_us: float
    p95_us: float
    ratio: float


@dataclass(frozen=True)
class BenchReport:
    """What one ``mhe-drive bench`` measured, and on what."""

    results: list[BenchResult]
    drive: str
    profile: str
    samples: int
    repeats: int
    baseline: str = BASELINE

    def rows(self) -> list[dict[str, Any]]:
        """One row per configuration: its label, estimator, options and figures."""
        return [
            {
                "configuration": r.config.label,
                "estimator": r.config.estimator,
                "options": " ".join(f"{k}={v}" for k, v in r.config.options),
                "median_us": r.median_us,
                "p95_us": r.p95_us,
                "ratio": r.ratio,
            }
            for r in self.results
        ]

    def write_csv(self, path: str | Path) -> None:
        """CSV with a header row: ``configuration, estimator, options, median_us, p95_us, ratio``
        (ratio: the median over the baseline's, timed in the same process)."""
        rows = self.rows()
        with open(path, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)

    def write_json(self, path: str | Path) -> None:
        """JSON: the run's ``drive``, ``profile``, ``samples``, ``repeats``, ``baseline`` and
        ``results`` (the rows of :meth:`rows`, options as a table)."""
        results = [
            {**row, "options": {k: v for k, v in r.config.options}}
            for row, r in zip(self.rows(), self.results, strict=True)
        ]
        doc = {
            "drive": self.drive,
            "profile": self.profile,
            "samples": self.samples,
            "repeats": self.repeats,
            "baseline": self.baseline,
            "unit": "us per sample",
            "results": results,
        }
        Path(path).write_text(json.dumps(doc, indent=2) + "\n")


def recorded_measurements(drive_name: str, samples: int, seed: int = 0) -> tuple[list[Measurement], Any, str]:
    """The measurement sequence of one sensor-fed run of ``drive_name``'s first profile."""
    drive = drive_parameters(drive_name)
    profiles = [p for p in available_profiles() if get_profile(p).drive == drive_name]
    if not profiles:
        raise ConfigError(f"--drive {drive_name!r}: no profile is written for it")
    profile = get_profile(profiles[0])
    result = simulate(drive, profile, duration=samples * drive.Ts, seed=seed)
    log = RecordedLog(
        t=result.t,
        Ts=drive.Ts,
        v_ab=result.v_ab,
        i_abc=result.i_abc_meas,
        theta=result.theta_meas,
        omega=result.omega_meas,
    )
    return list(measurements(log)), drive, profile.name


def configurations(
    estimators: Sequence[str] | None, solvers: Sequence[str] | None, horizons: Sequence[int] | None
) -> list[BenchConfig]:
    """The cartesian product of estimators x solvers (those that take one) x MHE horizons."""
    names = list(estimators) if estimators else available_estimators()
    out = []
    for name in names:
        takes_solver = estimator_entry(name).takes_solver
        solver_values: list[str | None] = list(solvers) if solvers and takes_solver else [None]
        horizon_values: list[int | None] = list(horizons) if horizons and name == "mhe" else [None]
        for solver in solver_values:
            for N in horizon_values:
                opts: list[tuple[str, Any]] = []
                if N is not None:
                    opts.append(("N", N))
                if solver is not None:
                    opts.append(("solver", solver))
                out.append(BenchConfig(name, tuple(opts)))
    return out


def time_steps(config: BenchConfig, meas: Sequence[Measurement], drive: Any) -> np.ndarray:
    """Wall time [s] of each ``step`` of a fresh estimator over ``meas``, started at the first
    measurement's angle and speed."""
    estimator = make_estimator(config.estimator, drive.motor, drive.Ts, **dict(config.options))
    estimator.reset(meas[0].theta, meas[0].omega)
    recorder = RecordingEstimator(estimator, len(meas))
    run_estimator(recorder, meas, len(meas))
    return recorder.turnaround


def _time_all(
    configs: Sequence[BenchConfig], meas: Sequence[Measurement], drive: Any, repeats: int, progress: bool
) -> tuple[dict[BenchConfig, list[float]], dict[BenchConfig, list[float]]]:
    """Per-sample median and 95th percentile [us] of every configuration in every repeat,
    interleaved; a bar of the configurations x repeats on stderr when ``progress``."""
    medians: dict[BenchConfig, list[float]] = {c: [] for c in configs}
    p95s: dict[BenchConfig, list[float]] = {c: [] for c in configs}
    with progress_bar("bench", len(configs) * repeats, "run", progress) as bar:
        for _ in range(repeats):
            for config in configs:
                times = 1e6 * time_steps(config, meas, drive)
                medians[config].append(float(np.median(times)))
                p95s[config].append(float(np.percentile(times, 95)))
                bar.update(1)
    return medians, p95s


def _print_table(report: BenchReport, stream: TextIO) -> None:
    print(
        f"bench: drive {report.drive}, profile {report.profile}, {report.samples} samples x "
        f"{report.repeats} repeats; per-sample step time, median over repeats; ratio to "
        f"{report.baseline} in this process",
        file=stream,
    )
    width = max(len(r.config.label) for r in report.results)
    print(f"{'configuration':{width}s}  {'median_us':>10s}  {'p95_us':>10s}  {'ratio':>8s}", file=stream)
    for r in report.results:
        print(
            f"{r.config.label:{width}s}  {r.median_us:10.2f}  {r.p95_us:10.2f}  {r.ratio:8.2f}", file=stream
        )


def run_bench(
    *,
    estimators: Sequence[str] | None = None,
    solvers: Sequence[str] | None = None,
    horizons: Sequence[int] | None = None,
    samples: int = 2000,
    repeats: int = 3,
    drive: str = "andersson2018",
    stream: TextIO | None = None,
    progress: bool = False,
) -> BenchReport:
    """Time every configuration (see the module docstring) and print the table.

    ``progress``: a bar of the timed runs on stderr. Returns the figures, which
    :meth:`BenchReport.write_csv` and :meth:`BenchReport.write_json` write.
    """
    stream = sys.stdout if stream is None else stream
    if samples < 10:
        raise ConfigError(f"--samples {samples}: give at least 10")
    if repeats < 1:
        raise ConfigError(f"--repeats {repeats}: give at least 1")
    configs = configurations(estimators, solvers, horizons)
    baseline = BenchConfig(BASELINE)
    if baseline not in configs:
        configs.insert(0, baseline)
    meas, drive_params, profile = recorded_measurements(drive, samples)
    for config in configs:  # build each once first: option errors before any timing, and JIT warm-up
        time_steps(config, meas[:20], drive_params)
    medians, p95s = _time_all(configs, meas, drive_params, repeats, progress)
    base = float(np.median(medians[baseline]))
    results = [
        BenchResult(
            c, float(np.median(medians[c])), float(np.median(p95s[c])), float(np.median(medians[c])) / base
        )
        for c in configs
    ]
    report = BenchReport(results, drive, profile, len(meas), repeats)
    _print_table(report, stream)
    return report

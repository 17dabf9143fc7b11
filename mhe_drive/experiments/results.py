"""The results folder of one run, and the long-format table assembled from it.

Layout::

    experiment.toml        the experiment file as given
    config.json            the resolved configuration (quick form applied) and its cases, each
                           with its validated parameters
    metadata.json          package versions, git commit, seeds, creation time (no host names, no paths)
    cases/KEY-seedS.json   one file per finished (case, seed): its metrics and their SHA-256
                           checksum, renamed into place
    series/KEY-seedS.npz   per-sample series of a case (the first seed of each case; all with
                           --save-series)
    errors/KEY-seedS.txt   traceback of a case that raised (removed when it later succeeds)
    results.csv            the long table: case, sweep/parameter columns, seed, metric, unit, value
    results.parquet        the same table, without the unit column
    figures/*.png          figures (rebuilt by ``mhe-drive report``)
    report.md              the Markdown report
    run.lock               PID and host of the run or resume in progress (removed when it ends)

Each finished case is written atomically (temporary file, ``fsync``, ``os.replace``), so a
run killed at any instant leaves only whole case files, and the table is always assembled
from them in the experiment's case and seed order: a resumed run gives the same table as an
uninterrupted one. A case file that is truncated, not the schema or fails its checksum counts
as not finished (``--resume`` runs it again; reports name it): see
:mod:`mhe_drive.experiments.folder`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mhe_drive.errors import ConfigError
from mhe_drive.experiments.cases import CaseResult
from mhe_drive.experiments.config import Case, ExperimentConfig
from mhe_drive.experiments.folder import (
    LOCK_FILE,
    atomic_write_bytes,
    atomic_write_text,
    record_problem,
    seal,
)
from mhe_drive.experiments.units import unit_of

__all__ = ["CaseRecord", "ResultsDir", "atomic_write_bytes", "atomic_write_text", "table_to_csv"]

VERSIONED_PACKAGES = (
    "mhe-drive",
    "numpy",
    "scipy",
    "numba",
    "osqp",
    "clarabel",
    "qpsolvers",
    "cvxpy",
    "matplotlib",
    "pyarrow",
    "dask",
    "distributed",
    "tqdm",
)
TABLE_CSV = "results.csv"
TABLE_PARQUET = "results.parquet"


def git_commit() -> dict[str, Any]:
    """Commit of the package's source checkout (``None`` outside one) and whether it was modified."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return {"commit": None, "modified": None}
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "modified": None}
    return {"commit": commit, "modified": bool(status.strip())}


def package_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def run_metadata(config: ExperimentConfig, *, save_series: bool) -> dict[str, Any]:
    """Host-independent description of a run: versions, commit, seeds, options, creation time."""
    return {
        "experiment": config.name,
        "kind": config.kind,
        "quick": config.quick,
        "seeds": list(config.seeds),
        "save_series": save_series,
        "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "versions": package_versions(),
        "git": git_commit(),
    }


def _column_type(values: Sequence[Any]) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def _cell(value: Any, dtype: pa.DataType) -> Any:
    if dtype == pa.string():
        return value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)
    if dtype == pa.float64():
        return float(value)
    return value


@dataclass(frozen=True)
class CaseRecord:
    """A finished (case, seed) as stored in ``cases/``."""

    case_id: str
    key: str
    seed: int
    metrics: dict[str, float]


def _read_json(path: Path, what: str) -> Any:
    """A JSON file of a results folder, parsed; ConfigError naming it if missing or damaged."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(
            f"{what} is missing from {str(path.parent)!r}: the results folder is incomplete "
            "(restore the file, or run the experiment again into a new folder)"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(
            f"{str(path)!r} is damaged ({type(exc).__name__}: {' '.join(str(exc).split())}); "
            "this results folder cannot be read (run the experiment again into a new folder)"
        ) from None


class ResultsDir:
    """One run's folder (see the module docstring)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    # -- creation and reopening -------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | Path,
        config: ExperimentConfig,
        cases: Sequence[Case],
        *,
        save_series: bool,
        force: bool = False,
    ) -> ResultsDir:
        """Start a new results folder in ``path`` (created if missing).

        Refuses (:class:`ConfigError`) a folder that already holds a run, or that holds
        anything else, unless ``force``: then the entries a run writes are removed first
        (other files are left alone).
        """
        out = cls(path)
        out.check_new(force=force)
        out.path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out.path / "experiment.toml", config.source)
        payload = {
            "config": config.to_dict(),
            "cases": [
                {
                    "index": c.index,
                    "case": c.case_id,
                    "key": c.key,
                    "axes": dict(c.axes),
                    "params": dict(c.params),
                }
                for c in cases
            ],
        }
        atomic_write_text(out.config_file, json.dumps(payload, indent=2, default=str) + "\n")
        meta = run_metadata(config, save_series=save_series)
        atomic_write_text(out.path / "metadata.json", json.dumps(meta, indent=2) + "\n")
        return out

    def check_new(self, *, force: bool) -> None:
        """Refuse to start a run in a folder that is not empty (see :meth:`create`)."""
        from mhe_drive.experiments.folder import clear_results

        if self.path.exists() and not self.path.is_dir():
            raise ConfigError(f"--out {str(self.path)!r} is a file, not a folder")
        if not self.path.is_dir():
            return
        content = [n for n in os.listdir(self.path) if n != LOCK_FILE and not n.startswith(f".{LOCK_FILE}.")]
        if not content:
            return
        if not force:
            where = str(self.path)
            if self.config_file.exists():
                raise ConfigError(
                    f"--out {where!r} already holds a run; resume it with --resume {where}, "
                    "or --force overwrites it"
                )
            raise ConfigError(
                f"--out {where!r} is not empty and not a results folder; choose another folder, "
                "or --force overwrites it"
            )
        clear_results(self.path)

    @property
    def config_file(self) -> Path:
        return self.path / "config.json"

    def load_config(self) -> ExperimentConfig:
        """The stored configuration (raises :class:`ConfigError` if this is no results folder)."""
        if not self.config_file.is_file():
            raise ConfigError(f"{str(self.path)!r} is not a results folder (no config.json)")
        payload = self._stored()
        source_file = self.path / "experiment.toml"
        source = source_file.read_text() if source_file.is_file() else ""
        try:
            return ExperimentConfig.from_dict(payload["config"], source=source)
        except (KeyError, TypeError, ValueError) as exc:
            raise self._damaged(self.config_file, f"not a stored configuration ({exc})") from exc

    def stored_cases(self) -> list[dict[str, Any]]:
        cases = self._stored().get("cases")
        if not isinstance(cases, list) or not all(isinstance(c, dict) and "key" in c for c in cases):
            raise self._damaged(self.config_file, "its case list is missing or not a list of cases")
        return list(cases)

    def _stored(self) -> dict[str, Any]:
        """config.json, read and parsed (one line naming it if it is unreadable)."""
        payload = _read_json(self.config_file, "config.json")
        if not isinstance(payload, dict):
            raise self._damaged(self.config_file, "not a JSON object")
        return payload

    def _damaged(self, path: Path, problem: str) -> ConfigError:
        return ConfigError(
            f"{str(path)!r} is damaged: {problem}; this results folder cannot be read "
            "(run the experiment again into a new folder)"
        )

    def case_params(self) -> dict[str, dict[str, Any]]:
        """Case id -> that case's validated parameters, as stored (JSON: tuples read back as
        lists). A folder written without them has its stored configuration expanded again
        (and read back the same way)."""
        stored = self.stored_cases()
        if all("params" in entry for entry in stored):
            return {entry["case"]: dict(entry["params"]) for entry in stored}
        by_key = {
            case.key: json.loads(json.dumps(dict(case.params), default=str))
            for case in self.load_config().expand()
        }
        return {entry["case"]: by_key[entry["key"]] for entry in stored if entry["key"] in by_key}

    def load_metadata(self) -> dict[str, Any]:
        """metadata.json (versions, commit, seeds, time); raises ConfigError naming it if it is
        missing or damaged."""
        meta = _read_json(self.path / "metadata.json", "metadata.json")
        if not isinstance(meta, dict):
            raise self._damaged(self.path / "metadata.json", "not a JSON object")
        return meta

    # -- per-case files ---------------------------------------------------------------------

    def case_file(self, key: str, seed: int) -> Path:
        return self.path / "cases" / f"{key}-seed{seed}.json"

    def series_file(self, key: str, seed: int) -> Path:
        return self.path / "series" / f"{key}-seed{seed}.npz"

    def error_file(self, key: str, seed: int) -> Path:
        return self.path / "errors" / f"{key}-seed{seed}.txt"

    def case_problem(self, key: str, seed: int) -> str | None:
        """What is wrong with the case file of (``key``, ``seed``): ``"missing"``, ``"truncated
        or not JSON"``, ... (:func:`~mhe_drive.experiments.folder.record_problem`); ``None``
        if it is sound."""
        return record_problem(self.case_file(key, seed), key, seed)

    def is_done(self, key: str, seed: int) -> bool:
        """Whether (``key``, ``seed``) has a sound case file."""
        return self.case_problem(key, seed) is None

    def damaged_cases(self) -> list[tuple[str, int, Path, str]]:
        """``(case id, seed, file, problem)`` of every case file that exists but is not sound,
        in case then seed order."""
        config = self.load_config()
        damaged = []
        for entry in self.stored_cases():
            for seed in config.seeds:
                path = self.case_file(entry["key"], seed)
                if not (path.exists() or path.is_symlink()):
                    continue
                problem = self.case_problem(entry["key"], seed)
                if problem is not None:
                    damaged.append((str(entry["case"]), seed, path, problem))
        return damaged

    def write_case(self, case: Case, seed: int, result: CaseResult, *, keep_series: bool) -> None:
        """Store a finished case: series first, then the metrics file that marks it finished."""
        metrics = {str(name): float(value) for name, value in result.metrics.items()}
        if keep_series and result.series:
            buf = io.BytesIO()
            arrays = {name: np.asarray(v) for name, v in result.series.items()}
            np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy stubs take **kwds for allow_pickle
            atomic_write_bytes(self.series_file(case.key, seed), buf.getvalue())
        record = seal({"case": case.case_id, "key": case.key, "seed": seed, "metrics": metrics})
        atomic_write_text(self.case_file(case.key, seed), json.dumps(record) + "\n")
        self.error_file(case.key, seed).unlink(missing_ok=True)

    def write_error(self, case: Case, seed: int, text: str) -> Path:
        path = self.error_file(case.key, seed)
        atomic_write_text(path, f"case {case.case_id}, seed {seed}\n{text}")
        return path

    def errors(self) -> list[Path]:
        folder = self.path / "errors"
        return sorted(folder.glob("*.txt")) if folder.is_dir() else []

    def read_case(self, key: str, seed: int) -> CaseRecord:
        """The stored case; :class:`ConfigError` naming the file and its problem if it is not sound."""
        problem = self.case_problem(key, seed)
        if problem is not None:
            raise ConfigError(f"case file {str(self.case_file(key, seed))!r}: {problem}")
        data = json.loads(self.case_file(key, seed).read_text())
        return CaseRecord(data["case"], data["key"], int(data["seed"]), dict(data["metrics"]))

    def load_series(self, key: str, seed: int) -> dict[str, np.ndarray] | None:
        path = self.series_file(key, seed)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as npz:
                return {name: npz[name] for name in npz.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, AttributeError) as exc:
            # AttributeError: a file np.load reads as one bare array (no .files)
            raise ConfigError(
                f"series file {str(path)!r} is damaged ({type(exc).__name__}); delete it to report "
                "without the figures drawn from it, or run the experiment again with --save-series"
            ) from exc

    def series_by_case(self) -> dict[str, dict[str, np.ndarray]]:
        """Case id -> the series of that case's lowest seed that has them saved."""
        config = self.load_config()
        out: dict[str, dict[str, np.ndarray]] = {}
        for entry in self.stored_cases():
            for seed in sorted(config.seeds):
                series = self.load_series(entry["key"], seed)
                if series is not None:
                    out[entry["case"]] = series
                    break
        return out

    # -- the long table ---------------------------------------------------------------------

    def assemble_table(self) -> pa.Table:
        """The long table of every finished case, in case then seed order.

        Columns: ``case``, one per sweep axis and per scalar fixed parameter of the file,
        ``seed``, ``metric``, ``value``. Metrics are in the order the case kind returned them
        (filtered by the experiment's ``metrics`` list when it has one).
        """
        config = self.load_config()
        cases = self.stored_cases()
        axis_names = list(config.sweep)
        fixed = {k: v for k, v in config.parameters.items() if isinstance(v, str | int | float | bool)}
        columns: dict[str, list[Any]] = {"case": []}
        for name in axis_names + list(fixed):
            columns[name] = []
        columns.update({"seed": [], "metric": [], "value": []})
        wanted = set(config.metrics)
        for entry in cases:
            for seed in config.seeds:
                if not self.is_done(entry["key"], seed):
                    continue
                record = self.read_case(entry["key"], seed)
                for metric, value in record.metrics.items():
                    if wanted and metric not in wanted:
                        continue
                    columns["case"].append(entry["case"])
                    for name in axis_names:
                        columns[name].append(entry["axes"][name])
                    for name, v in fixed.items():
                        columns[name].append(v)
                    columns["seed"].append(seed)
                    columns["metric"].append(metric)
                    columns["value"].append(value)
        fields = [pa.field("case", pa.string())]
        for name in axis_names:
            fields.append(pa.field(name, _column_type(config.sweep[name])))
        for name, v in fixed.items():
            fields.append(pa.field(name, _column_type([v])))
        fields += [
            pa.field("seed", pa.int64()),
            pa.field("metric", pa.string()),
            pa.field("value", pa.float64()),
        ]
        schema = pa.schema(fields)
        arrays = [pa.array([_cell(v, f.type) for v in columns[f.name]], type=f.type) for f in schema]
        return pa.Table.from_arrays(arrays, schema=schema)

    def write_table(self, table: pa.Table) -> None:
        """``results.parquet`` and ``results.csv`` (floats written so that they read back exactly)."""
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf)
        atomic_write_bytes(self.path / TABLE_PARQUET, buf.getvalue().to_pybytes())
        atomic_write_text(self.path / TABLE_CSV, table_to_csv(table))

    def load_table(self) -> pa.Table:
        path = self.path / TABLE_PARQUET
        if not path.is_file():
            return self.assemble_table()
        return pq.read_table(path)


def _csv_cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return str(value)


def table_to_csv(table: pa.Table) -> str:
    """The long table as CSV, with a ``unit`` column after ``metric`` (each metric's unit,
    :func:`~mhe_drive.experiments.units.unit_of`; empty when unknown)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    names = list(table.column_names)
    columns = [table.column(name).to_pylist() for name in names]
    if "metric" in names:
        at = names.index("metric") + 1
        names.insert(at, "unit")
        columns.insert(at, [unit_of(str(m)) for m in table.column("metric").to_pylist()])
    writer.writerow(names)
    for row in zip(*columns):
        writer.writerow([_csv_cell(v) for v in row])
    return out.getvalue()

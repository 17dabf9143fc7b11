"""The Markdown report of a results folder, rebuilt from the folder alone (``mhe-drive report``).

Sections: what ran (kind, seeds, cases, versions, commit), the problems found in the cases
(flagged samples, lost lock, non-finite metrics, a turnaround above the sample period: see
:mod:`mhe_drive.experiments.problems`; "No problems found" and what was checked when there
are none), the fixed parameters and sweep
axes, one table per group of metrics (rows: cases; cells: mean over seeds, with the standard
deviation and the number of seeds when there are several; "not reported" where a case has no
value of that metric), the case kind's own sections (:attr:`CaseKind.report
<mhe_drive.experiments.cases.CaseKind.report>`), the figures, and the cases that failed or
have not run yet.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mhe_drive.experiments.figures import FigureInput, FigureSet, draw_all, ordered_unique, summarize
from mhe_drive.experiments.problems import CaseProblems, find_problems, problem_lines
from mhe_drive.experiments.results import ResultsDir
from mhe_drive.experiments.units import with_unit

if TYPE_CHECKING:
    import pyarrow as pa

    from mhe_drive.experiments.config import ExperimentConfig

METRICS_PER_TABLE = 6
NOT_REPORTED = "not reported"
IMAGE_SUFFIXES = (".png", ".svg", ".jpg", ".jpeg")


@dataclass(frozen=True)
class ReportOutcome:
    path: Path
    figures: FigureSet
    missing: int
    problems: list[CaseProblems]


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _cell(values: np.ndarray) -> str:
    if values.size == 0:
        return NOT_REPORTED
    if values.size == 1:
        return _fmt(float(values[0]))
    return f"{_fmt(float(np.mean(values)))} ± {_fmt(float(np.std(values, ddof=1)))} (n={values.size})"


def _value(v: Any) -> str:
    return f"`{v}`" if isinstance(v, str) else f"`{json.dumps(v, default=str)}`"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    def esc(text: str) -> str:
        return text.replace("|", "\\|")

    lines = ["| " + " | ".join(esc(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(esc(c) for c in row) + " |" for row in rows]
    return lines


def _summary_lines(results: ResultsDir, n_cases: int, missing: int) -> list[str]:
    """The title, description and what ran: kind, cases, seeds, creation, commit, versions."""
    config = results.load_config()
    meta = results.load_metadata()
    lines = [f"# {config.name}", ""]
    if config.description:
        lines += [config.description, ""]
    git = meta.get("git", {})
    commit = git.get("commit") or "unknown"
    if git.get("modified"):
        commit += " (with uncommitted changes)"
    seeds = list(config.seeds)
    seed_text = f"{len(seeds)} ({seeds[0]}..{seeds[-1]})" if seeds == list(range(len(seeds))) else str(seeds)
    return lines + [
        f"- case kind: `{config.kind}`" + (" (quick form)" if config.quick else ""),
        f"- cases: {n_cases}, seeds: {seed_text}, finished: {n_cases * len(seeds) - missing}"
        f" of {n_cases * len(seeds)}",
        f"- created: {meta.get('created_utc', 'unknown')}, commit: `{commit}`",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in meta.get("versions", {}).items() if v is not None),
        "",
    ]


def _configuration_lines(config: ExperimentConfig) -> list[str]:
    lines = ["## Configuration", ""]
    if config.parameters:
        lines += markdown_table(
            ["parameter", "value"], [[k, _value(v)] for k, v in config.parameters.items()]
        )
        lines.append("")
    if config.sweep:
        lines += markdown_table(
            ["sweep axis", "values"],
            [[k, ", ".join(_value(v) for v in vs)] for k, vs in config.sweep.items()],
        )
        lines.append("")
    return lines


def _results_lines(table: pa.Table) -> list[str]:
    """Tables of at most :data:`METRICS_PER_TABLE` metrics: one row per case, mean ± std (n)."""
    lines = ["## Results", ""]
    if table.num_rows == 0:
        return lines + ["No case has finished.", ""]
    groups = summarize(table)
    cases = ordered_unique(table.column("case").to_pylist())
    metrics = ordered_unique(table.column("metric").to_pylist())
    for start in range(0, len(metrics), METRICS_PER_TABLE):
        chunk = metrics[start : start + METRICS_PER_TABLE]
        rows = [[case] + [_cell(groups.get((case, m), np.array([]))) for m in chunk] for case in cases]
        lines += markdown_table(["case", *(with_unit(m) for m in chunk)], rows)
        lines.append("")
    return lines + [
        "Cells: mean ± sample standard deviation over seeds (n seeds); units in brackets (el. deg: "
        "electrical degrees, 0-1: fraction of samples, 0/1: yes or no). The full long table is "
        "`results.csv` / `results.parquet`.",
        "",
    ]


def _kind_lines(results: ResultsDir, config: ExperimentConfig) -> list[str]:
    """The case kind's own report sections; one that raises is named, not raised."""
    sections = config.case_kind().report
    if not sections:
        return []
    data = FigureInput(
        results.load_table().to_pandas(), results.series_by_case(), results.case_params(),
        results.path / "figures",
    )  # fmt: skip
    lines: list[str] = []
    for section in sections:
        try:
            lines += section(data)
        except Exception as exc:  # one broken section must not cost the report the rest
            name = getattr(section, "__name__", repr(section))
            lines += [f"Report section {name} failed: {type(exc).__name__}: {exc}", ""]
    return lines


def _figure_lines(figures: FigureSet) -> list[str]:
    lines: list[str] = []
    if figures.figures:
        lines += ["## Figures", ""]
        for title, path in figures.figures:
            caption = figures.captions.get(title, title)
            shown = f"![{caption}]" if path.suffix.lower() in IMAGE_SUFFIXES else f"[{path.name}]"
            lines += [f"### {title}", "", f"{shown}({path.as_posix()})", "", f"*{caption}*", ""]
    if figures.failures:
        lines += ["## Figures that failed", ""]
        lines += [f"- {name}: {message}" for name, message in figures.failures]
        lines.append("")
    return lines


def _unfinished_lines(results: ResultsDir, missing: int) -> list[str]:
    lines: list[str] = []
    errors = results.errors()
    if errors:
        lines += ["## Failed cases", ""]
        lines += [f"- {p.read_text().splitlines()[0]}: see `errors/{p.name}`" for p in errors]
        lines.append("")
    damaged = results.damaged_cases()
    if damaged:
        lines += ["## Damaged case files", ""]
        lines += [f"- case {c}, seed {s}: `cases/{p.name}` is {problem}" for c, s, p, problem in damaged]
        lines += ["", "They count as not finished; `mhe-drive run --resume <this folder>` runs them again."]
        lines.append("")
    if missing:
        lines += [
            "## Not finished",
            "",
            f"{missing} (case, seed) pairs have no result; `mhe-drive run --resume <this folder>` runs them.",
            "",
        ]
    return lines


def build_report(results: ResultsDir) -> ReportOutcome:
    """Draw the figures and write ``report.md``; returns what was drawn, how many tasks are
    missing and the cases' problems."""
    config = results.load_config()
    figures = draw_all(results)
    stored = results.stored_cases()
    missing = sum(1 for entry in stored for seed in config.seeds if not results.is_done(entry["key"], seed))
    table = results.load_table()
    problems = find_problems(table, results.case_params())
    lines = _summary_lines(results, len(stored), missing)
    lines += problem_lines(problems, len(set(table.column("case").to_pylist())))
    lines += _configuration_lines(config)
    lines += _results_lines(table)
    lines += _kind_lines(results, config)
    lines += _figure_lines(figures)
    lines += _unfinished_lines(results, missing)
    path = results.path / "report.md"
    path.write_text("\n".join(lines))
    return ReportOutcome(path, figures, missing, problems)

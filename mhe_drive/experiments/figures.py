"""Figures of a results folder, drawn from the folder alone (PNG, Agg canvas).

Every experiment gets the generic figures:

- ``metrics*.png``: every metric per case, mean over seeds with the min-max range; titles are
  readable labels with units (:func:`~mhe_drive.experiments.units.label_of`), the y axis is
  logarithmic where the values span more than two decades (:func:`use_log_axis`), and the
  x tick labels leave out what all case ids share (:func:`case_labels`).
- ``errors_time.png``: angle [electrical deg], speed [rad/s] and current [A] errors against
  time, one line per case (each case's first seed), every case drawn: one row of panels per
  quantity and group of at most :data:`MAX_LINES` cases.
- ``solve_time.png``: distribution of the per-sample solver time [us] per case.
- ``constraint_activity.png``: when each reported constraint was active, per case.

then the figures of its own case kind (:attr:`CaseKind.figures
<mhe_drive.experiments.cases.CaseKind.figures>`), each a :data:`FigureFunction` of one
:class:`FigureInput`. A figure function that raises is recorded in the report, not raised.

Series names understood here (per sample, all of one length): ``t`` [s], ``theta_err_deg``,
``omega_err`` [rad/s], ``i_err`` [A], ``solve_time`` [s], ``ok`` (bool), and
``active_<name>`` (bool: constraint ``<name>`` active at that sample). Other series are kept
for the case kinds' own figures.

matplotlib is imported on first use, so a module that declares figure functions costs
nothing to import when it only runs cases.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from mhe_drive.experiments.units import label_of

if TYPE_CHECKING:
    import pandas
    import pyarrow as pa
    from matplotlib.figure import Figure

    from mhe_drive.experiments.results import ResultsDir

MAX_LINES = 8  # cases drawn in one time-series axes (more cases: more rows of axes)
LOG_DECADES = 2.0  # a metric axis is logarithmic when its values span more decades than this
METRICS_PER_PAGE = 12
ERROR_SERIES = (
    ("theta_err_deg", "angle error [el. deg]"),
    ("omega_err", "speed error [el. rad/s]"),
    ("i_err", "current error [A]"),
)


@dataclass(frozen=True)
class FigureInput:
    """What a case kind's figure function draws from.

    Attributes
    ----------
    table
        The long results table (columns ``case``, the sweep axes and scalar fixed
        parameters, ``seed``, ``metric``, ``value``).
    series
        Case id -> that case's saved series (the first seed that has them).
    params
        Case id -> that case's validated parameters (the keyword arguments of ``run``).
    out_dir
        Folder the figures go to.
    """

    table: pandas.DataFrame
    series: Mapping[str, Mapping[str, np.ndarray]]
    params: Mapping[str, Mapping[str, Any]]
    out_dir: Path


#: a case kind's figure: the files it wrote (none when the results hold nothing it draws)
FigureFunction = Callable[[FigureInput], list[Path]]


def new_figure(
    rows: int,
    cols: int = 1,
    *,
    width: float = 7.0,
    height: float = 1.9,
    pad: float = 0.6,
    sharex: Literal["none", "all", "row", "col"] | bool = False,
) -> tuple[Any, Any]:
    """A constrained-layout figure of ``rows x cols`` panels (``width``, ``height`` per panel, inches)."""
    fig = _figure(figsize=(width * cols, height * rows + pad), layout="constrained")
    return fig, fig.subplots(rows, cols, sharex=sharex, squeeze=False)


def slug(case: str) -> str:
    """A case name as a file-name part: characters other than letters, digits, ``-`` and ``_``
    become ``_``, at most 80 of them."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in case)[:80]


def save_png(fig: Any, out_dir: Path, name: str) -> Path:
    """Write ``fig`` as ``out_dir/name.png`` and return the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    return path


@dataclass
class FigureSet:
    """Figures drawn (title, path relative to the results folder), what each shows (title ->
    caption) and the ones that failed."""

    figures: list[tuple[str, Path]] = field(default_factory=list)
    failures: list[tuple[str, str]] = field(default_factory=list)
    captions: dict[str, str] = field(default_factory=dict)


def _figure(**kwargs: Any) -> Figure:
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def summarize(table: pa.Table) -> dict[tuple[str, str], np.ndarray]:
    """(case, metric) -> the values over seeds, in table order."""
    groups: dict[tuple[str, str], list[float]] = {}
    cases = table.column("case").to_pylist()
    metrics = table.column("metric").to_pylist()
    values = table.column("value").to_pylist()
    for case, metric, value in zip(cases, metrics, values):
        groups.setdefault((case, metric), []).append(value)
    return {k: np.asarray(v, dtype=float) for k, v in groups.items()}


def ordered_unique(items: Sequence[Any]) -> list[Any]:
    return list(dict.fromkeys(items))


def _finite(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


_PART = re.compile(r",(?=[A-Za-z_][A-Za-z0-9_.]*=)")


def case_parts(case: str) -> list[str]:
    """The ``axis=value`` parts of a case id (commas inside values are kept)."""
    return _PART.split(case)


def case_labels(cases: Sequence[str]) -> list[str]:
    """Short x tick labels: each case id without the ``axis=value`` parts every case shares,
    and each axis named by its last dotted component where that stays unambiguous
    (``estimator_options.N=2`` -> ``N=2``). A single case keeps its (shortened) id."""
    parts = [case_parts(c) for c in cases]
    shared = set.intersection(*(set(p) for p in parts)) if len(parts) > 1 else set()
    kept = [[q for q in p if q not in shared] or p for p in parts]
    axes = {q.split("=", 1)[0] for p in kept for q in p if "=" in q}
    tails = [a.rsplit(".", 1)[-1] for a in axes]
    short = {a: a.rsplit(".", 1)[-1] for a in axes if tails.count(a.rsplit(".", 1)[-1]) == 1}

    def shorten(q: str) -> str:
        axis, eq, value = q.partition("=")
        return f"{short.get(axis, axis)}={value}" if eq else q

    labels = [",".join(shorten(q) for q in p) for p in kept]
    return labels if len(set(labels)) == len(labels) else list(cases)


def use_log_axis(values: np.ndarray) -> bool:
    """Whether values are drawn on a log axis: all finite ones positive, spanning more than
    :data:`LOG_DECADES` decades."""
    finite = _finite(np.asarray(values, dtype=float).ravel())
    if finite.size < 2 or np.any(finite <= 0):
        return False
    return bool(np.log10(finite.max() / finite.min()) > LOG_DECADES)


def metric_figures(table: pa.Table, out_dir: Path) -> list[tuple[str, Path]]:
    """One subplot per metric: mean over seeds per case, bars spanning min to max."""
    if table.num_rows == 0:
        return []
    groups = summarize(table)
    cases = ordered_unique(table.column("case").to_pylist())
    metrics = ordered_unique(table.column("metric").to_pylist())
    pages = [metrics[i : i + METRICS_PER_PAGE] for i in range(0, len(metrics), METRICS_PER_PAGE)]
    out = []
    for page_no, page in enumerate(pages, start=1):
        cols = min(3, len(page))
        rows = math.ceil(len(page) / cols)
        fig = _figure(figsize=(4.2 * cols, 2.2 + 2.4 * rows + 0.08 * max(len(c) for c in case_labels(cases))))
        axes = fig.subplots(rows, cols, squeeze=False)
        x = np.arange(len(cases))
        ticks = case_labels([str(c) for c in cases])
        for ax, metric in zip(axes.flat, page):
            # Infinite values (a time that never settled) cannot be drawn: each case shows
            # the mean and range of its finite seeds, nothing if it has none.
            stats = [_finite(groups.get((c, metric), np.array([]))) for c in cases]
            mean = np.array([np.mean(v) if v.size else np.nan for v in stats])
            low = np.array([np.min(v) if v.size else np.nan for v in stats])
            high = np.array([np.max(v) if v.size else np.nan for v in stats])
            # The mean of equal values can round a hair outside them: clip the bars at 0.
            yerr = np.clip(np.array([mean - low, high - mean]), 0.0, None)
            ax.errorbar(x, mean, yerr=yerr, fmt="o", capsize=3)
            if use_log_axis(np.concatenate([low, high])):
                ax.set_yscale("log")
            ax.set_title(label_of(metric), fontsize=9)
            ax.set_xticks(x, ticks, rotation=60, ha="right", fontsize=7)
            ax.grid(True, alpha=0.3, which="both")
        for ax in list(axes.flat)[len(page) :]:
            ax.set_visible(False)
        fig.tight_layout()
        name = "metrics.png" if len(pages) == 1 else f"metrics-{page_no}.png"
        title = "Metrics per case (mean, min-max over seeds)"
        out.append((title if len(pages) == 1 else f"{title}, page {page_no}", _save(fig, out_dir / name)))
    return out


def _time_axis(series: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    t = series.get("t")
    return np.asarray(t, dtype=float) if t is not None and len(t) == n else np.arange(n, dtype=float)


def draw_errors_time(series_by_case: Mapping[str, Mapping[str, np.ndarray]]) -> Figure | None:
    """The errors against time of every case: per group of at most :data:`MAX_LINES` cases, one
    row of axes per error series present (one line per case); ``None`` when there is none."""
    present = [(k, label) for k, label in ERROR_SERIES if any(k in s for s in series_by_case.values())]
    if not present:
        return None
    items = list(series_by_case.items())
    groups = [items[i : i + MAX_LINES] for i in range(0, len(items), MAX_LINES)]
    labels = dict(zip(series_by_case, case_labels(list(series_by_case))))
    fig = _figure(figsize=(9, 2.2 * len(present) * len(groups) + 0.6))
    axes = fig.subplots(len(present) * len(groups), 1, squeeze=False, sharex=True)[:, 0]
    for g, group in enumerate(groups):
        for r, (key, label) in enumerate(present):
            ax = axes[g * len(present) + r]
            for i, (case, series) in enumerate(group):
                if key in series:
                    y = np.asarray(series[key], dtype=float)
                    ax.plot(_time_axis(series, len(y)), y, lw=0.8, label=labels[case], color=f"C{i}")
            ax.set_ylabel(label, fontsize=8)
            ax.grid(True, alpha=0.3)
            if r == 0:
                ax.legend(fontsize=7, loc="upper right")
                if len(groups) > 1:
                    first = g * MAX_LINES + 1
                    ax.set_title(f"cases {first}-{first + len(group) - 1} of {len(items)}", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def error_figure(
    series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[tuple[str, Path]]:
    fig = draw_errors_time(series_by_case)
    if fig is None:
        return []
    return [
        ("Estimation errors against time (first seed of each case)", _save(fig, out_dir / "errors_time.png"))
    ]


def solve_time_figure(
    series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[tuple[str, Path]]:
    data = {
        case: 1e6 * np.asarray(s["solve_time"], dtype=float)
        for case, s in series_by_case.items()
        if "solve_time" in s and np.any(np.asarray(s["solve_time"]) > 0)
    }
    if not data:
        return []
    fig = _figure(figsize=(max(5.0, 0.9 * len(data) + 2), 4.2))
    ax = fig.subplots()
    ax.boxplot(list(data.values()), showfliers=True, whis=(5, 95))
    ax.set_xticks(np.arange(1, len(data) + 1), case_labels(list(data)), rotation=45, ha="right", fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("solver time per sample [us]")
    ax.set_title("whiskers 5-95 %", fontsize=8)
    ax.grid(True, alpha=0.3, which="both")
    fig.tight_layout()
    return [("Solver time per sample (first seed of each case)", _save(fig, out_dir / "solve_time.png"))]


def activity_figure(
    series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[tuple[str, Path]]:
    rows: list[tuple[str, np.ndarray, np.ndarray]] = []
    for case, series in series_by_case.items():
        for key in sorted(k for k in series if k.startswith("active_")):
            active = np.asarray(series[key], dtype=bool)
            rows.append((f"{case}: {key[len('active_') :]}", _time_axis(series, len(active)), active))
    if not rows:
        return []
    fig = _figure(figsize=(9, 1.0 + 0.35 * len(rows)))
    ax = fig.subplots()
    for y, (_, t, active) in enumerate(rows):
        ax.plot(t[active], np.full(int(active.sum()), y), "|", ms=8, color="C3")
    ax.set_yticks(np.arange(len(rows)), [r[0] for r in rows], fontsize=7)
    ax.set_ylim(-0.5, len(rows) - 0.5)
    ax.set_xlim(min(float(r[1][0]) for r in rows), max(float(r[1][-1]) for r in rows))
    ax.set_xlabel("t [s]")
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    return [
        (
            "Constraint activity (a mark where a bound is active)",
            _save(fig, out_dir / "constraint_activity.png"),
        )
    ]


def describe(function: Callable[..., Any]) -> str:
    """What a figure function draws: the first paragraph of its docstring, on one line (its
    name spelled out when it has none)."""
    doc = (getattr(function, "__doc__", None) or "").strip()
    if doc:
        return " ".join(doc.split("\n\n", 1)[0].split())
    name = getattr(function, "__name__", repr(function))
    return name.strip("_").removeprefix("figure_").replace("_", " ")


def kind_figures(functions: Sequence[FigureFunction], data: FigureInput) -> FigureSet:
    """The figures of the case kind, each one's failure recorded, not raised. Each file is
    titled by its name and captioned by :func:`describe` of its function."""
    done = FigureSet()
    for function in functions:
        name = getattr(function, "__name__", repr(function))
        try:
            paths = function(data)
        except Exception as exc:  # one broken figure must not cost the report the others
            done.failures.append((name, f"{type(exc).__name__}: {exc}"))
            continue
        for p in paths:
            title = Path(p).stem.replace("_", " ").replace("-", " ")
            done.figures.append((title, Path(p)))
            done.captions[title] = describe(function)
    return done


#: what each generic figure shows (title -> caption)
GENERIC_CAPTIONS = {
    "Metrics per case (mean, min-max over seeds)": (
        "Each metric of the results table, one panel per metric with its unit: a dot at the mean "
        "over seeds of each case, bars from the smallest to the largest seed. Log axes where the "
        "values span more than two decades; tick labels leave out what every case id shares."
    ),
    "Estimation errors against time (first seed of each case)": (
        "Angle, speed and current estimation error (estimate minus truth) against time, one line per "
        f"case, at most {MAX_LINES} cases per panel: every case that saved its series is drawn."
    ),
    "Solver time per sample (first seed of each case)": (
        "Distribution of the per-sample solver time [us] of each case on a log axis: box from the "
        "quartiles, whiskers from the 5th to the 95th percentile, the slower samples as dots."
    ),
    "Constraint activity (a mark where a bound is active)": (
        "For each case and constraint group, a mark at each sample where a bound of that group is active."
    ),
}


def generic_caption(title: str) -> str:
    """The caption of a generic figure (its pages share the first page's)."""
    return GENERIC_CAPTIONS.get(title.split(", page ")[0], title)


def draw_all(results: ResultsDir) -> FigureSet:
    """Every figure of a results folder into its ``figures/`` (paths returned relative to it):
    the generic ones, then those of the experiment's case kind."""
    out_dir = results.path / "figures"
    out_dir.mkdir(parents=True, exist_ok=True)
    config = results.load_config()
    table = results.load_table()
    series_by_case = results.series_by_case()
    figures = FigureSet()
    figures.figures += metric_figures(table, out_dir)
    figures.figures += error_figure(series_by_case, out_dir)
    figures.figures += solve_time_figure(series_by_case, out_dir)
    figures.figures += activity_figure(series_by_case, out_dir)
    figures.captions = {title: generic_caption(title) for title, _ in figures.figures}
    functions = config.case_kind().figures
    if functions:
        data = FigureInput(table.to_pandas(), series_by_case, results.case_params(), out_dir)
        own = kind_figures(functions, data)
        figures.figures += own.figures
        figures.failures += own.failures
        figures.captions.update(own.captions)
    base = results.path.resolve()
    figures.figures = [
        (title, p.resolve().relative_to(base) if p.resolve().is_relative_to(base) else p)
        for title, p in figures.figures
    ]
    return figures

"""The report section and the figure of the ``solvers.comparison`` kind.

Both group the cases by every sweep axis but ``solver`` (e.g. one group per horizon N) and
show one row, or one curve, per backend, named by the backend. The section's table
(:func:`comparison_section`) gives per backend: step, solve and overhead time (p50 / p95 /
max), iterations, the error against the exact KKT points, the angle difference from the
reference backend and the flagged samples; a value a backend does not report reads
"not reported". Below it, in words: the sample period, the backends too slow for it, the
backends with flagged samples above :data:`FLAGGED_LIMIT`, and those that missed the target
accuracy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.experiments.figures import FigureInput, new_figure, save_png

NOT_REPORTED = "not reported"
#: a backend flagging more than this fraction of its samples is named in the report
FLAGGED_LIMIT = 0.01
_TIMES = (("step_time", "step"), ("solve_time", "solve"), ("overhead", "overhead"))


def _groups(data: FigureInput) -> dict[str, list[str]]:
    """Group label (the sweep axes that vary, ``solver`` left out) -> its cases, in table order."""
    table = data.table
    first = table.drop_duplicates("case")
    axes = [c for c in first.columns if c not in ("case", "seed", "metric", "value", "solver")]
    varying = [c for c in axes if first[c].astype(str).nunique() > 1]
    if not varying:  # one group: name it by the dotted sweep axes (fixed parameters have no dots)
        varying = [c for c in axes if "." in c]
    groups: dict[str, list[str]] = {}
    for _, row in first.iterrows():
        label = ", ".join(f"{c} = {row[c]}" for c in varying) or "all cases"
        groups.setdefault(label, []).append(str(row["case"]))
    return groups


def _values(data: FigureInput) -> dict[str, dict[str, float]]:
    """Case -> metric -> mean over seeds."""
    means = data.table.groupby(["case", "metric"], sort=False)["value"].mean()
    out: dict[str, dict[str, float]] = {}
    for (case, metric), value in means.items():
        out.setdefault(str(case), {})[str(metric)] = float(value)
    return out


def _backend(data: FigureInput, case: str) -> str:
    return str(data.params.get(case, {}).get("solver", case))


def _num(value: float | None, fmt: str = ".3g") -> str:
    return NOT_REPORTED if value is None or not math.isfinite(value) else format(value, fmt)


def _triple(metrics: Mapping[str, float], prefix: str) -> str:
    keys = [f"{prefix}_{tag}_us" for tag in ("p50", "p95", "max")]
    if not any(k in metrics for k in keys):
        return NOT_REPORTED
    return " / ".join(_num(metrics.get(k), ".1f") for k in keys)


def _row(backend: str, m: Mapping[str, float]) -> list[str]:
    its = NOT_REPORTED
    if "iterations_p50" in m:
        its = f"{_num(m['iterations_p50'], '.0f')} / {_num(m.get('iterations_max'), '.0f')}"
    kkt = NOT_REPORTED
    if "kkt_error_max" in m:
        kkt = f"{_num(m['kkt_error_p50'], '.1e')} / {_num(m['kkt_error_max'], '.1e')}"
    windows = _num(m.get("kkt_windows"), ".0f")
    eps = _num(m.get("eps_abs"), ".0e")
    flagged = m.get("flagged_fraction")
    return [
        f"`{backend}`",
        eps,
        *(_triple(m, prefix) for prefix, _ in _TIMES),
        its,
        f"{kkt} ({windows})",
        _num(m.get("theta_diff_rms_deg"), ".2e"),
        NOT_REPORTED if flagged is None else f"{100 * flagged:.1f} %",
    ]


def _table(rows: list[list[str]], reference: str) -> list[str]:
    header = [
        "backend",
        "eps",
        "step p50 / p95 / max [us]",
        "solve p50 / p95 / max [us]",
        "overhead p50 / p95 / max [us]",
        "iterations p50 / max",
        "KKT error p50 / max (windows)",
        f"angle diff. from {reference}, RMS [deg]",
        "flagged",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _words(
    label: str, rows: Sequence[tuple[str, Mapping[str, float]]], period_us: float, target: float
) -> list[str]:
    """The findings of one group in sentences."""
    lines: list[str] = []
    slow = [(b, m["step_time_p50_us"]) for b, m in rows if m.get("step_time_p50_us", 0.0) > period_us]
    if slow:
        named = ", ".join(f"`{b}` ({t:.0f} us)" for b, t in slow)
        lines.append(
            f"- Too slow for this sample period ({label}): the median step time of {named} exceeds "
            f"Ts = {period_us:.1f} us; a controller sampling at this rate could not run them."
        )
    for b, m in rows:
        flagged = m.get("flagged_fraction", 0.0)
        if flagged > FLAGGED_LIMIT:
            lines.append(
                f"- `{b}` ({label}) flags {100 * flagged:.1f} % of its samples (`ok = False`: the solve "
                "failed and the estimate is the model's prediction); its times and errors describe a "
                "backend that mostly does not solve these windows."
            )
    missed = [(b, m["kkt_error_max"]) for b, m in rows if m.get("kkt_error_max", 0.0) > target]
    if missed:
        named = ", ".join(f"`{b}` ({e:.1e})" for b, e in missed)
        lines.append(f"- Missed the target accuracy {target:.0e} ({label}): {named}.")
    unchecked = [b for b, m in rows if "kkt_error_max" not in m]
    if unchecked:
        lines.append(
            f"- No window checked against its exact KKT point ({label}): "
            + ", ".join(f"`{b}`" for b in unchecked)
            + " (no solved window on the checked samples)."
        )
    return lines


def _common(data: FigureInput) -> tuple[Mapping[str, Any], float]:
    """Any case's parameters and the sample period [us] (the same for every case of a file)."""
    values = _values(data)
    periods = {v["sample_period_us"] for v in values.values() if "sample_period_us" in v}
    params = next(iter(data.params.values()), {})
    return params, min(periods) if periods else float("nan")


def comparison_section(data: FigureInput) -> list[str]:
    """The comparison's Markdown section (see the module docstring)."""
    if data.table.empty:
        return []
    values = _values(data)
    params, period = _common(data)
    reference = str(params.get("reference", "kkt-riccati"))
    target = float(params.get("target_error", 1e-6))
    every = int(params.get("kkt_every", 1))
    lines = [
        "## Backend comparison",
        "",
        f"Sample period Ts = {period:.1f} us ({1e3 / period:.3g} kHz). Times per sample over the samples "
        "on which the backend was called (the first, which includes its setup, left out): step = the "
        "estimator's whole `step()`, solve = the backend's own call (`Estimate.solve_time`), overhead = "
        "step - solve per sample. KKT error: `||z - z*||_inf / ||z*||_inf` over the window's variables "
        "against its exact KKT point (clarabel at eps 1e-12, cold), on "
        + ("every window" if every == 1 else f"every {every}-th window (`kkt_every = {every}`)")
        + f", median / max (windows checked). Angle difference: RMS of the estimate's difference from "
        f"the estimate on `{reference}` over the run, the same measurements. eps: eps_abs = eps_rel "
        f"of the backend, {'matched per backend' if params.get('matched_accuracy', True) else 'as given'} "
        f"(target: KKT error <= {target:.0e}).",
        "",
    ]
    loads = [v["load_average_1min"] for v in values.values() if "load_average_1min" in v]
    cpus = max((v.get("load_average_cpus", 0.0) for v in values.values()), default=0.0)
    if loads:
        lines += [
            f"Load average (1 min) of the machine after the timed runs: {min(loads):.1f} to "
            f"{max(loads):.1f} on {cpus:.0f} CPUs; above the CPU count the times include waits "
            "for a CPU and overstate what each backend costs (compare backends of one run).",
            "",
        ]
    for label, cases in _groups(data).items():
        rows = [(_backend(data, c), values.get(c, {})) for c in cases]
        lines += [f"### {label}", ""] if label != "all cases" else []
        lines += _table([_row(b, m) for b, m in rows], reference) + [""]
        lines += _words(label, rows, period, target) + [""]
    return lines


def draw_step_times(data: FigureInput) -> Any:
    """The figure of :func:`step_time_figure`, or ``None`` when no case has step times."""
    panels = [(label, [c for c in cases if c in data.series]) for label, cases in _groups(data).items()]
    panels = [(label, cases) for label, cases in panels if cases]
    if not panels:
        return None
    _, period = _common(data)
    fig, axes = new_figure(len(panels), width=8.0, height=4.2)
    for ax, (label, cases) in zip(axes[:, 0], panels):
        for i, case in enumerate(cases):
            series = data.series[case]
            t_us = np.sort(
                1e6 * np.asarray(series["step_time"], dtype=float)[np.asarray(series["timed"], bool)]
            )
            if t_us.size:
                fraction = np.arange(1, t_us.size + 1) / t_us.size
                style = ("-", "--", ":")[(i // 10) % 3]
                ax.step(
                    t_us, fraction, where="post", ls=style, color=f"C{i % 10}", label=_backend(data, case)
                )
        if math.isfinite(period):
            ax.axvline(period, color="k", lw=0.8, ls="-.", label=f"sample period {period:.0f} us")
        ax.set_xscale("log")
        ax.set_xlabel("step time per sample [us] (log scale)")
        ax.set_ylabel("fraction of samples <= time")
        ax.set_title(f"Estimator step time per sample, empirical CDF ({label})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return fig


def step_time_figure(data: FigureInput) -> list[Path]:
    """Empirical CDF of the per-sample step time, one curve per backend (named by the backend),
    one panel per group, the sample period marked; ``figures/step_time_cdf.png``."""
    fig = draw_step_times(data)
    return [] if fig is None else [save_png(fig, data.out_dir, "step_time_cdf")]

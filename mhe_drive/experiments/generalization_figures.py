"""Tables and figures of the family study (:mod:`mhe_drive.experiments.generalization`).

The goals (defaults only, RMS after the first 50 ms, on the family):

- ``mhe``, ``af-observer``: angle RMS <= 3 deg on 100 % of the motors for the torque and speed
  steps, <= 5 deg on >= 95 % through the reversal;
- ``direct``: angle RMS <= 5 deg on >= 95 % for every profile;
- ``virtual-flux``, ``linear-observer``: current error RMS <= 5 % of rated current on 100 %.

No case may end on ``theta + pi`` (``pi_lock``) or diverge. Cold start: locked (error < 5 deg
and staying) within 50 ms from every initial angle at 0.1, 0.3 and 1.0 pu speed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mhe_drive.experiments.figures import FigureInput, new_figure, save_png

if TYPE_CHECKING:
    import pandas

__all__ = ["Goal", "cold_table", "figure_cold_start", "figure_goals", "goal", "goal_table", "wide_frame"]

Goal = tuple[str, float, float]  # (metric, threshold, required fraction of the motors)
PARAM_COLUMNS = ("estimator", "profile", "start", "motor", "speed_pu", "theta0_index")


def goal(estimator: str, profile: str) -> Goal:
    """``(metric, threshold, required fraction)`` of ``estimator`` on ``profile`` (module docstring)."""
    if estimator in ("virtual-flux", "linear-observer"):
        return "i_err_rms_pct", 5.0, 1.0
    if estimator == "direct":
        return "theta_err_rms_deg", 5.0, 0.95
    if profile == "reversal":
        return "theta_err_rms_deg", 5.0, 0.95
    return "theta_err_rms_deg", 3.0, 1.0


def wide_frame(data: FigureInput) -> pandas.DataFrame:
    """One row per case and seed: the case's parameters of :data:`PARAM_COLUMNS` and its metrics."""
    wide = data.table.pivot_table(index=["case", "seed"], columns="metric", values="value", aggfunc="first")
    wide = wide.reset_index()
    for name in PARAM_COLUMNS:
        wide[name] = [data.params.get(case, {}).get(name) for case in wide["case"]]
    return wide


def goal_table(wide: pandas.DataFrame) -> pandas.DataFrame:
    """Per estimator, profile and start: runs, the goal's threshold and required fraction, the
    fraction of runs within it, median and worst of the goal metric, pi locks and divergences."""
    import pandas as pd

    rows = []
    for (est, prof, start), g in wide.groupby(["estimator", "profile", "start"], sort=False):
        metric, limit, need = goal(str(est), str(prof))
        values = g[metric].to_numpy(dtype=float) if metric in g else np.full(len(g), np.nan)
        within = np.nan_to_num(values, nan=np.inf) <= limit
        rows.append({
            "estimator": est, "profile": prof, "start": start, "runs": len(g), "metric": metric,
            "goal": limit, "required_fraction": need, "fraction_within": float(np.mean(within)),
            "median": float(np.nanmedian(values)) if np.isfinite(values).any() else math.nan,
            "worst": float(np.max(np.nan_to_num(values, nan=np.inf))),
            "pi_locks": int(np.nansum(g["pi_lock"])) if "pi_lock" in g else 0,
            "diverged": int(np.nansum(g["diverged"])) if "diverged" in g else 0,
            "met": bool(np.mean(within) >= need),
        })  # fmt: skip
    return pd.DataFrame(rows)


def cold_table(wide: pandas.DataFrame) -> pandas.DataFrame:
    """Per estimator and speed: starts, fraction locked within 50 ms, pi locks, median and
    worst lock time [ms], and over all speeds (``speed_pu = "all"``)."""
    import pandas as pd

    rows = []

    def row(est: Any, speed: Any, g: pandas.DataFrame) -> dict[str, Any]:
        t = g["lock_time_s"].to_numpy(dtype=float)
        return {
            "estimator": est, "speed_pu": speed, "starts": len(g),
            "fraction_locked_50ms": float(np.mean(g["locked_50ms"])), "pi_locks": int(np.sum(g["pi_lock"])),
            "never_locked": int(np.sum(~np.isfinite(t))),
            "lock_time_median_ms": 1e3 * float(np.median(t)), "lock_time_worst_ms": 1e3 * float(np.max(t)),
        }  # fmt: skip

    for est, g in wide.groupby("estimator", sort=False):
        for speed, gs in g.groupby("speed_pu"):
            rows.append(row(est, f"{speed:g}", gs))
        rows.append(row(est, "all", g))
    return pd.DataFrame(rows)


def _strip(ax: Any, groups: list[tuple[str, np.ndarray]], limits: list[float], ylabel: str) -> None:
    rng = np.random.default_rng(0)
    for j, (_, values) in enumerate(groups):
        v = np.nan_to_num(values, nan=1e4, posinf=1e4)
        ax.scatter(j + 0.15 * rng.standard_normal(v.size), np.clip(v, 1e-3, 1e4), s=8, alpha=0.6)
        ax.hlines(limits[j], j - 0.4, j + 0.4, colors="k", linestyles="--", linewidth=1)
    ax.set_yscale("log")
    ax.set_xticks(range(len(groups)), [label for label, _ in groups], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y", alpha=0.3)


def figure_goals(data: FigureInput) -> list[Path]:
    """``generalization_goals.csv`` (:func:`goal_table`) and ``generalization_goals.png``: the
    goal metric per estimator and profile, one point per motor, log axis, dashed goal lines;
    one panel per start."""
    if data.table.empty:
        return []
    wide = wide_frame(data)
    table = goal_table(wide)
    data.out_dir.mkdir(parents=True, exist_ok=True)
    csv = data.out_dir / "generalization_goals.csv"
    table.to_csv(csv, index=False)
    starts = list(dict.fromkeys(wide["start"]))
    fig, axes = new_figure(len(starts), 1, width=8.0, height=3.2, pad=0.8)
    for ax, start in zip(axes[:, 0], starts):
        groups, limits = [], []
        for (est, prof), g in wide[wide["start"] == start].groupby(["estimator", "profile"], sort=False):
            metric, limit, _ = goal(str(est), str(prof))
            if metric in g:
                groups.append((f"{est}\n{prof}", g[metric].to_numpy(dtype=float)))
                limits.append(limit)
        _strip(ax, groups, limits, "RMS error [deg | % rated]")
        ax.set_title(f"start = {start}", fontsize=9)
    return [csv, save_png(fig, data.out_dir, "generalization_goals")]


def figure_cold_start(data: FigureInput) -> list[Path]:
    """``cold_start.csv`` (:func:`cold_table`) and ``cold_start.png``: lock time against speed
    per estimator (never locked drawn at the top), the 50 ms goal dashed."""
    if data.table.empty:
        return []
    wide = wide_frame(data)
    table = cold_table(wide)
    data.out_dir.mkdir(parents=True, exist_ok=True)
    csv = data.out_dir / "cold_start.csv"
    table.to_csv(csv, index=False)
    estimators = list(dict.fromkeys(wide["estimator"]))
    fig, axes = new_figure(1, len(estimators), width=3.2, height=3.0, pad=0.6)
    rng = np.random.default_rng(0)
    for ax, est in zip(axes[0], estimators):
        g = wide[wide["estimator"] == est]
        t = 1e3 * np.nan_to_num(g["lock_time_s"].to_numpy(dtype=float), posinf=150.0)
        speed = g["speed_pu"].to_numpy(dtype=float)
        ax.scatter(
            speed * (1.0 + 0.05 * rng.standard_normal(speed.size)), np.minimum(t, 150.0), s=6, alpha=0.5
        )
        ax.axhline(50.0, color="k", linestyle="--", linewidth=1)
        ax.set_xscale("log")
        ax.set_xlabel("speed [pu]")
        ax.set_title(est, fontsize=9)
    axes[0, 0].set_ylabel("lock time [ms] (150: never)")
    return [csv, save_png(fig, data.out_dir, "cold_start")]

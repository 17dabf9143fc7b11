"""Paper 002's figures (analogues of Figs. 5-9), each a function of one
:class:`~mhe_drive.experiments.figures.FigureInput`; a function returns no path when the
results hold nothing it draws (no series of its kind, or no sweep of its axis)."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.experiments.figures import FigureInput, new_figure, save_png, slug
from mhe_drive.papers.options import option
from mhe_drive.papers.p002.measures import RESPONSE_WINDOW
from mhe_drive.papers.p002.reference import PAPER_FIR_PBW_KHZ

#: the panel layout of this module's figures
_figure = partial(new_figure, sharex="col")
_OPTIONS = "estimator_options."


def _with_axis(data: FigureInput, axis: str) -> Any:
    """The long table with a column ``axis``: each case's estimator option ``axis`` (its
    ``estimator_options`` entry or the ``direct`` estimator's default)."""
    table = data.table.copy()
    values = {case: option(p, axis, "direct") for case, p in data.params.items()}
    table[axis] = table["case"].map(values)
    return table


def _curves(
    table: Any, axis: str, metric: str, how: str = "mean"
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(label, x, y)`` of ``metric`` against the column ``axis``, aggregated over seeds, one
    curve per combination of the other columns that vary (e.g. the noise level)."""
    sub = table[table["metric"] == metric]
    if sub.empty or axis not in sub.columns:
        return []
    fixed = {"case", "seed", "metric", "value", axis, _OPTIONS + axis}
    others = [c for c in sub.columns if c not in fixed and sub[c].nunique() > 1]
    curves = []
    for key, group in sub.groupby(others) if others else [((), sub)]:
        grouped = group.groupby(axis)["value"]
        agg = grouped.max() if how == "max" else grouped.mean()
        values = key if isinstance(key, tuple) else (key,)
        label = ", ".join(f"{c.removeprefix(_OPTIONS)}={v}" for c, v in zip(others, values))
        curves.append((label, agg.index.to_numpy(dtype=float), agg.to_numpy(dtype=float)))
    return curves


def figure_speed_control(data: FigureInput) -> list[Path]:
    """002 Fig. 5 analogue, one figure per case: i_q, speed, angle, errors, rho against time."""
    paths = []
    for case, s in data.series.items():
        if "i_q_ref" not in s:
            continue
        t = 1e3 * np.asarray(s["t"])
        fig, ax = _figure(6)
        ax[0, 0].plot(t, s["i_q_ref"], lw=0.8, label="i_q,ref")
        ax[0, 0].plot(t, s["i_q"], lw=0.8, label="i_q")
        ax[0, 0].set_ylabel("i_q [A]")
        ax[1, 0].plot(t, s["omega_ref"], lw=0.8, label="reference")
        ax[1, 0].plot(t, s["omega"], lw=0.8, label="true")
        ax[1, 0].plot(t, s["omega_hat"], lw=0.6, label="estimate")
        ax[1, 0].set_ylabel("omega [rad/s]")
        ax[2, 0].plot(t, s["theta"], lw=0.6, label="true")
        ax[2, 0].plot(t, s["theta_hat"], lw=0.6, label="estimate")
        ax[2, 0].set_ylabel("theta [rad]")
        ax[3, 0].plot(t, s["omega_err"], lw=0.5)
        ax[3, 0].set_ylabel("speed err [rad/s]")
        ax[4, 0].plot(t, s["theta_err_deg"], lw=0.5)
        ax[4, 0].set_ylabel("angle err [deg]")
        ax[5, 0].plot(t, s["rho"], lw=0.5)
        ax[5, 0].set_ylabel("rho")
        ax[5, 0].set_xlabel("t [ms]")
        for a in ax[:3, 0]:
            a.legend(loc="upper right", fontsize=7)
        fig.suptitle(f"002 Fig. 5 analogue: {case}", fontsize=9)
        paths.append(save_png(fig, data.out_dir, f"fig5_{slug(case)}"))
    return paths


def figure_convergence(data: FigureInput) -> list[Path]:
    """002 Fig. 6 analogue: normalized error responses after the injections."""
    responses = {case: s for case, s in data.series.items() if "theta_response" in s}
    if not responses:
        return []
    fig, ax = _figure(2, 2, width=5.0, height=2.6)
    for case, s in responses.items():
        t = np.asarray(s["t"])
        Ts = float(t[1] - t[0])
        for col, (k_ms, label) in enumerate(((1.0, "position error at 1 ms"), (2.0, "speed error at 2 ms"))):
            k0 = int(round(k_ms * 1e-3 / Ts))
            m = np.arange(RESPONSE_WINDOW)
            ax[0, col].step(
                m, np.asarray(s["theta_response"])[k0 : k0 + RESPONSE_WINDOW], where="post", label=case
            )
            ax[1, col].step(
                m, np.asarray(s["omega_response"])[k0 : k0 + RESPONSE_WINDOW], where="post", label=case
            )
            ax[0, col].set_title(label, fontsize=9)
    for a in ax.ravel():
        a.axhline(0.1, color="k", lw=0.5, ls=":")
        a.axhline(0.9, color="k", lw=0.5, ls=":")
    ax[0, 0].set_ylabel("angle error / injected")
    ax[1, 0].set_ylabel("speed error / injected")
    ax[1, 0].set_xlabel("samples after the injection")
    ax[1, 1].set_xlabel("samples after the injection")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle("002 Fig. 6 analogue: convergence from injected errors (differential responses)", fontsize=9)
    return [save_png(fig, data.out_dir, "fig6_convergence")]


def figure_triangle(data: FigureInput) -> list[Path]:
    """002 Fig. 7 analogue: true and estimated speed, and the errors."""
    runs = {case: s for case, s in data.series.items() if "omega_hat" in s}
    if not runs:
        return []
    fig, ax = _figure(3, 1, height=2.3)
    first = True
    for case, s in runs.items():
        t = 1e3 * np.asarray(s["t"])
        if first:
            ax[0, 0].plot(t, s["omega"], color="k", lw=1.0, label="true")
            first = False
        ax[0, 0].plot(t, s["omega_hat"], lw=0.7, label=case)
        ax[1, 0].plot(t, s["omega_err"], lw=0.6, label=case)
        ax[2, 0].plot(t, s["theta_err_deg"], lw=0.6, label=case)
    ax[0, 0].set_ylabel("omega [rad/s]")
    ax[1, 0].set_ylabel("speed err [rad/s]")
    ax[2, 0].set_ylabel("angle err [deg]")
    ax[2, 0].set_xlabel("t [ms]")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle("002 Fig. 7 analogue: 1 kHz triangular speed at standstill", fontsize=9)
    return [save_png(fig, data.out_dir, "fig7_triangle")]


def _sweep_figure(data: FigureInput, axis: str, name: str, title: str, extra: list[str]) -> list[Path]:
    """Errors (and the ``extra`` metrics) against the estimator option ``axis``; nothing when
    the results do not sweep it."""
    table = _with_axis(data, axis)
    if table[axis].nunique() <= 1:
        return []
    panels = [(q, stat) for q in ("theta", "omega") for stat in ("mean", "max", "rms")]
    labels = {"theta": "angle error [% of pi]", "omega": "speed error [% of rated]"}
    fig, ax = _figure(len(panels) + len(extra), 1, height=1.8)
    for row, (q, stat) in enumerate(panels):
        how = "max" if stat == "max" else "mean"
        for label, x, y in _curves(table, axis, f"{q}_err_{stat}_pct", how):
            ax[row, 0].plot(x, np.abs(y) if stat == "mean" else y, "-o", ms=3, label=label or None)
        agg = {"mean": "|mean| (mean over seeds)", "max": "worst case (max over seeds)", "rms": "RMS"}[stat]
        ax[row, 0].set_ylabel(f"{q} {stat}", fontsize=8)
        ax[row, 0].set_title(f"{labels[q]}: {agg}", fontsize=8)
    for row, metric in enumerate(extra, start=len(panels)):
        for label, x, y in _curves(table, axis, metric):
            ax[row, 0].plot(x, y, "-o", ms=3, label=label or "this work")
        if metric == "pbw_omega_khz" and axis == "fir_N":
            ax[row, 0].plot(
                list(PAPER_FIR_PBW_KHZ), list(PAPER_FIR_PBW_KHZ.values()), "k--", label="paper (Fig. 9)"
            )
        ax[row, 0].set_ylabel(metric, fontsize=8)
    for a in ax[:, 0]:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=6)
    ax[-1, 0].set_xlabel(axis)
    fig.suptitle(title, fontsize=9)
    return [save_png(fig, data.out_dir, name)]


def figure_rho_sweep(data: FigureInput) -> list[Path]:
    """002 Fig. 8 analogue: mean, worst-case and RMS errors against rho_min at standstill."""
    return _sweep_figure(
        data, "rho_min", "fig8_rho_sweep", "002 Fig. 8 analogue: selective filter at standstill",
        ["rejected_frac", "rho_mean"],
    )  # fmt: skip


def figure_fir_sweep(data: FigureInput) -> list[Path]:
    """002 Fig. 9 analogue: errors and practical bandwidth against the FIR length at standstill."""
    return _sweep_figure(
        data, "fir_N", "fig9_fir_sweep", "002 Fig. 9 analogue: FIR length at standstill",
        ["pbw_omega_khz", "pbw_theta_khz"],
    )  # fmt: skip

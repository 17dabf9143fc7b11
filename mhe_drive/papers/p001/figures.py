"""Paper 001's Table II and figures (analogues of Figs. 6-17), each figure a function of one
:class:`~mhe_drive.experiments.figures.FigureInput`; a function returns no path when the
results hold nothing it draws.

A case's horizon is read from its parameters (:func:`horizon`): the MHE's
``estimator_options.N`` (or the MHE's default), 0 for the active-flux observer (the paper's
"N = 0").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.experiments.figures import FigureInput, new_figure, save_png
from mhe_drive.papers.inverter import inverter_label
from mhe_drive.papers.options import option
from mhe_drive.papers.p001.reference import PAPER_TABLE_II

#: the panel layout of this module's figures
_figure = partial(new_figure, width=6.5, height=2.2, pad=0.5, sharex="col")


def horizon(params: Mapping[str, Any]) -> int:
    """The case's horizon: ``estimator_options.N`` of the ``mhe`` (else its default), 0 for
    the ``af-observer``."""
    if params["estimator"] != "mhe":
        return 0
    return int(option(params, "N"))


def _label(params: Mapping[str, Any]) -> str:
    N = horizon(params)
    return "observer" if N == 0 else f"MHE N={N}"


def _cases(data: FigureInput) -> list[tuple[str, Mapping[str, Any]]]:
    """``(case id, parameters)`` of the cases of the table, in table order."""
    return [(case, data.params[case]) for case in dict.fromkeys(data.table["case"]) if case in data.params]


def _horizon_row(N: int, group: Any) -> dict[str, Any]:
    """One row of :func:`horizon_table`: the metrics of the cases of horizon ``N`` of one inverter."""
    g = group.groupby("metric")["value"]
    mean, std, med = g.mean(), g.std(ddof=1), g.median()
    paper = PAPER_TABLE_II.get(int(N), (math.nan,) * 3)
    row = {
        "N": int(N),
        "rms_mean_deg": mean.get("theta_err_rms_deg", math.nan),
        "rms_std_deg": std.get("theta_err_rms_deg", math.nan),
        "rms_nozc_mean_deg": mean.get("theta_err_rms_nozc_deg", math.nan),
        "turnaround_median_us": med.get("turnaround_median_us", math.nan),
        "paper_rms_deg": paper[0],
        "paper_std_deg": paper[1],
        "paper_tat_us": paper[2],
    }
    for metric in sorted(m for m in mean.index if str(m).startswith("active_fraction_")):
        row[f"{metric}_mean"] = mean[metric]
    return row


def horizon_table(table: Any, params: Mapping[str, Mapping[str, Any]]) -> Any:
    """Our Table II beside the paper's: per inverter (:func:`inverter_label`) and horizon ``N``
    (:func:`horizon` of each case's ``params``), mean and std over seeds of the RMS error (with
    and without the zero crossing), median turnaround, mean constraint activity
    (``active_fraction_<kind>_mean``, where the MHE records it) and the paper's values;
    relative columns against the observer (N = 0) of the same inverter."""
    import pandas as pd

    metrics = ["theta_err_rms_deg", "theta_err_rms_nozc_deg", "turnaround_median_us"]
    sub = table[table["metric"].isin(metrics) | table["metric"].str.startswith("active_fraction_")]
    sub = sub.assign(
        N=sub["case"].map({case: horizon(p) for case, p in params.items()}),
        inverter=sub["case"].map({case: inverter_label(p) for case, p in params.items()}),
    )
    frames = []
    for model, by_model in sub.groupby("inverter", sort=False):
        rows = [
            _horizon_row(int(N), group)
            for N, group in sorted(by_model.groupby("N"), key=lambda kv: (kv[0] != 0, kv[0]))
        ]
        frame = pd.DataFrame(rows)
        frame.insert(0, "inverter", model)
        ref = frame[frame["N"] == 0]
        if not ref.empty:
            frame["rms_vs_observer_pct"] = 100 * (frame["rms_mean_deg"] / ref["rms_mean_deg"].iloc[0] - 1)
            frame["paper_vs_observer_pct"] = 100 * (frame["paper_rms_deg"] / PAPER_TABLE_II[0][0] - 1)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def figure_horizon_sweep(data: FigureInput) -> list[Path]:
    """Table II / Figs. 6-7 analogue: mean RMS error +- one std vs N, ours (one set of curves
    per inverter model) and the paper's; turnaround; the table itself as ``table_ii.csv``."""
    if not (data.table["metric"] == "theta_err_rms_deg").any():
        return []
    frame = horizon_table(data.table, data.params)
    data.out_dir.mkdir(parents=True, exist_ok=True)
    frame.to_csv(data.out_dir / "table_ii.csv", index=False)
    models = list(dict.fromkeys(frame["inverter"]))
    fig, ax = _figure(1, 2, width=4.2, height=3.0)
    a, b = ax[0, 0], ax[0, 1]
    for j, model in enumerate(models):
        rows = frame[frame["inverter"] == model]
        mhe, obs = rows[rows["N"] > 0], rows[rows["N"] == 0]
        tag = f" ({model})" if len(models) > 1 else " (ours)"
        color = f"C{2 * j}"
        a.errorbar(
            mhe["N"], mhe["rms_mean_deg"], yerr=mhe["rms_std_deg"], marker="o", capsize=3,
            color=color, label="MHE" + tag,
        )  # fmt: skip
        a.plot(mhe["N"], mhe["rms_nozc_mean_deg"], "s--", color=color, label="MHE, no zero crossing" + tag)
        if not obs.empty:
            a.axhline(float(obs["rms_mean_deg"].iloc[0]), color=f"C{2 * j + 1}", label="observer" + tag)
        b.plot(mhe["N"], mhe["turnaround_median_us"], "o-", color=color, label="median" + tag)
    paper = frame[(frame["N"] > 0) & (frame["inverter"] == models[0])]
    a.plot(paper["N"], paper["paper_rms_deg"], "k^:", label="MHE (paper)")
    a.axhline(PAPER_TABLE_II[0][0], color="k", ls=":", lw=0.8, label="observer (paper)")
    a.set_xlabel("horizon N")
    a.set_ylabel("mean RMS angle error [el. deg]")
    a.legend(fontsize=6)
    b.plot(paper["N"], paper["paper_tat_us"], "k^:", label="paper")
    b.set_xlabel("horizon N")
    b.set_ylabel("turnaround [us]")
    b.legend(fontsize=7)
    return [save_png(fig, data.out_dir, "table_ii_horizon")]


def figure_pll_bandwidth(data: FigureInput) -> list[Path]:
    """Fig. 8 analogue: RMS angle error vs speed, one curve per (estimator, Q-PLL bandwidth), log scale."""
    sub = data.table[data.table["metric"] == "theta_err_rms_deg"]
    if sub.empty:
        return []
    settings = {
        case: (horizon(p), float(option(p, "pll_bandwidth")), float(p["rpm"]))
        for case, p in data.params.items()
    }
    sub = sub.assign(
        N=sub["case"].map({c: s[0] for c, s in settings.items()}),
        bandwidth=sub["case"].map({c: s[1] for c, s in settings.items()}),
        speed=sub["case"].map({c: s[2] for c, s in settings.items()}),
    )
    fig, ax = _figure(1, 1, width=6.0, height=3.5)
    a = ax[0, 0]
    for (N, bw), group in sub.groupby(["N", "bandwidth"]):
        agg = group.groupby("speed")["value"].mean()
        name = "observer" if N == 0 else f"MHE N={N}"
        a.semilogy(agg.index, agg.values, "-" if N else "--", marker="o", label=f"{name}, {bw:g} Hz")
    a.set_xlabel("speed [rpm]")
    a.set_ylabel("RMS angle error [el. deg]")
    a.legend(fontsize=7)
    return [save_png(fig, data.out_dir, "fig8_pll_bandwidth")]


def figure_sensitivity(data: FigureInput) -> list[Path]:
    """Figs. 9-12 analogue: angle error against time for each L_q / R factor (first seed)."""
    runs = [(c, p, data.series[c]) for c, p in _cases(data) if "theta_err_deg" in data.series.get(c, {})]
    if not runs:
        return []
    fig, ax = _figure(2, 1, width=7.0, height=2.3)
    for _, p, s in runs:
        lq, r = p.get("L_q_factor", 1.0), p.get("R_factor", 1.0)
        which = 0 if r == 1.0 else 1
        ax[which, 0].plot(s["t"], s["theta_err_deg"], lw=0.6, label=f"{_label(p)}, L_q x{lq:g}, R x{r:g}")
    for a, title in zip(ax[:, 0], ("L_q error (Figs. 9-11)", "R error (Fig. 12)")):
        a.set_ylabel("angle err [el. deg]")
        a.set_title(title, fontsize=8)
        if a.get_lines():
            a.legend(fontsize=6)
    ax[-1, 0].set_xlabel("t [s]")
    return [save_png(fig, data.out_dir, "fig9_12_sensitivity")]


def figure_torque_step(data: FigureInput) -> list[Path]:
    """Figs. 13-17 analogue: angle error, d/q current errors, speed and speed error."""
    runs = [(p, data.series[c]) for c, p in _cases(data) if c in data.series]
    if not runs:
        return []
    fig, ax = _figure(5, 1, width=7.0, height=1.6)
    keys = (
        ("theta_err_deg", "angle err [deg]"),
        ("i_d_err", "i_d err [A]"),
        ("omega_hat", "speed est. [rad/s]"),
        ("omega_err", "speed err [rad/s]"),
        ("i_q_err", "i_q err [A]"),
    )
    for p, s in runs:
        for a, (key, _) in zip(ax[:, 0], keys):
            if key in s:
                a.plot(s["t"], s[key], lw=0.6, label=_label(p))
    for a, (_, ylabel) in zip(ax[:, 0], keys):
        a.set_ylabel(ylabel, fontsize=7)
    ax[0, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("t [s]")
    return [save_png(fig, data.out_dir, "fig13_17_torque_step")]


def _activity_rows(ax: Any, s: Mapping[str, np.ndarray]) -> None:
    groups = sorted(k for k in s if k.startswith("active_"))
    for j, g in enumerate(groups):
        on = np.flatnonzero(np.asarray(s[g], dtype=bool))
        ax.plot(s["t"][on], np.full(on.size, j), "|", ms=4)
    ax.set_yticks(range(len(groups)), [g[len("active_") :] for g in groups], fontsize=6)


def _mark_injected(ax: Any, runs: list[tuple[Mapping[str, Any], Mapping[str, np.ndarray]]]) -> None:
    """Grey vertical lines at the samples whose currents were corrupted (spike or dropped
    frame) in both panels; the injection depends on the seed only, so the first run's
    ``corrupted`` series marks every case's instants."""
    s = next((s for _, s in runs if "corrupted" in s), None)
    if s is None:
        return
    hit = np.asarray(s["t"], dtype=float)[np.asarray(s["corrupted"], dtype=bool)]
    for panel in (ax[0, 0], ax[1, 0]):
        for k, t in enumerate(hit):
            panel.axvline(t, color="0.6", lw=0.4, zorder=0, label="injected outlier" if k == 0 else None)


def figure_outliers(data: FigureInput) -> list[Path]:
    """Angle error with injected current spikes and dropped frames (grey lines at the corrupted
    samples), constrained vs unconstrained MHE; below, when each bound group of the
    constrained MHE was active."""
    runs = [(p, data.series[c]) for c, p in _cases(data) if "theta_err_deg" in data.series.get(c, {})]
    if not runs:
        return []
    fig, ax = _figure(2, 1, width=7.0, height=2.4)
    for p, s in runs:
        mhe = horizon(p) > 0
        constrained = mhe and bool(option(p, "constrained"))
        name = _label(p) + ("" if not mhe else (" constrained" if constrained else " unconstrained"))
        ax[0, 0].plot(s["t"], s["theta_err_deg"], lw=0.6, label=name)
        if constrained:
            _activity_rows(ax[1, 0], s)
    _mark_injected(ax, runs)
    ax[0, 0].set_ylabel("angle err [el. deg]")
    ax[0, 0].legend(fontsize=6)
    ax[1, 0].set_ylabel("active bound")
    ax[1, 0].set_xlabel("t [s]")
    return [save_png(fig, data.out_dir, "outliers_activity")]

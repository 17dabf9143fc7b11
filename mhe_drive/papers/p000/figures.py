"""Paper 000's figures (analogues of Figs. 3-7 and Table II), each a function of one
:class:`~mhe_drive.experiments.figures.FigureInput`; a function returns no path when the
results hold nothing it draws."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from formulations.virtual_flux_analysis import singular_positions
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.experiments.figures import FigureInput, new_figure, save_png, slug
from mhe_drive.papers.inverter import inverter_label
from mhe_drive.papers.options import option
from mhe_drive.papers.p000.reference import DRIVE, PARAM_CASES, paper_ripple

PHASE_NAMES = ("a", "b", "c")


def _grid(s: Mapping[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    theta = np.asarray(s["theta"])
    omega = np.asarray(s["omega"])
    n_theta = int(np.argmax(np.diff(omega) != 0)) + 1 if np.any(np.diff(omega) != 0) else theta.size
    shape = (theta.size // n_theta, n_theta)
    return theta.reshape(shape), omega.reshape(shape), np.asarray(s[key]).reshape(shape)


def _grids(data: FigureInput, key: str) -> dict[str, Mapping[str, np.ndarray]]:
    return {case: s for case, s in data.series.items() if key in s}


def figure_det_jacobian(data: FigureInput) -> list[Path]:
    """000 Fig. 3 analogue: det J_h over (theta, omega) and its zero-level set with the eq. 21 zeros."""
    paths = []
    drive = drive_parameters(DRIVE)
    m = drive.motor
    for case, s in _grids(data, "det_J").items():
        TH, OM, D = _grid(s, "det_J")
        rpm = OM * 60.0 / (2.0 * math.pi * m.n_p)
        fig, ax = new_figure(1, 2, width=5.0, height=3.6)
        cs = ax[0, 0].contourf(TH, rpm, D, levels=30, cmap="RdBu_r")
        fig.colorbar(cs, ax=ax[0, 0], label="det J_h [1/H^2]")
        ax[0, 0].set_title("(a) det J_h", fontsize=9)
        ax[0, 1].contour(TH, rpm, D, levels=[0.0], colors="k", linewidths=0.8)
        phase = PHASE_NAMES.index(data.params.get(case, {}).get("phase", "a"))
        speeds = np.unique(OM[:, 0])
        zt, zr = [], []
        for w in speeds[:: max(1, speeds.size // 40)]:
            for z in singular_positions(float(w), L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=phase):
                zt.append(z)
                zr.append(w * 60.0 / (2.0 * math.pi * m.n_p))
        ax[0, 1].plot(zt, zr, "r.", ms=3, label="eq. 21")
        ax[0, 1].axhline(0.0, color="k", lw=0.8)
        ax[0, 1].set_title("(b) zero-level set (black) and eq. 21 (red)", fontsize=9)
        ax[0, 1].legend(fontsize=7, loc="upper right")
        for a in ax[0]:
            a.set_xlabel("theta [rad]")
            a.set_ylabel("speed [rpm]")
        fig.suptitle(f"000 Fig. 3 analogue ({case})", fontsize=9)
        paths.append(save_png(fig, data.out_dir, f"fig3_det_jacobian_{slug(case)}"))
    return paths


def figure_det_hessian(data: FigureInput) -> list[Path]:
    """000 Fig. 4 analogue: contours of det H with rho = 0 and rho > 0 (log scale)."""
    paths = []
    n_p = drive_parameters(DRIVE).motor.n_p
    for case, s in _grids(data, "det_H_rho").items():
        fig, ax = new_figure(1, 2, width=5.0, height=3.6)
        for j, (key, title) in enumerate((("det_H_rho0", "(a) rho = 0"), ("det_H_rho", "(b) rho > 0"))):
            TH, OM, D = _grid(s, key)
            rpm = OM * 60.0 / (2.0 * math.pi * n_p)
            cs = ax[0, j].contourf(TH, rpm, np.log10(np.maximum(D, 1e-12)), levels=30, cmap="viridis")
            fig.colorbar(cs, ax=ax[0, j], label="log10 det H")
            ax[0, j].set_title(f"{title}: min det H = {np.min(D):.3g}", fontsize=9)
            ax[0, j].set_xlabel("theta [rad]")
            ax[0, j].set_ylabel("speed [rpm]")
        fig.suptitle(f"000 Fig. 4 analogue ({case}); det H <= 1e-12 drawn at 1e-12", fontsize=9)
        paths.append(save_png(fig, data.out_dir, f"fig4_det_hessian_{slug(case)}"))
    return paths


def _event_time(s: Mapping[str, np.ndarray], event: str) -> float:
    """Time [s] of the first step of the i_q or speed reference, or of the feedback switch."""
    t = np.asarray(s["t"])
    if event == "switch":
        hit = np.flatnonzero(np.asarray(s["fb_from_observer"], dtype=bool))
    else:
        ref = np.asarray(s["i_q_ref" if event == "i_q" else "speed_ref_rpm"])
        hit = np.flatnonzero(np.abs(np.diff(ref)) > 0) + 1
    return float(t[hit[0]]) if hit.size else float(t[0])


def _trace_figure(case: str, s: Mapping[str, Any], title: str, speed: bool) -> Any:
    t = 1e3 * np.asarray(s["t"])
    fig, ax = new_figure(4 if speed else 3)
    ax[0, 0].plot(t, s["i_q_ref"], "k--", lw=0.7, label="reference")
    ax[0, 0].plot(t, s["i_q"], lw=0.7, label="measured (true)")
    ax[0, 0].plot(t, s["i_q_hat"], lw=0.6, label="estimated")
    ax[0, 0].set_ylabel("i_q [A]")
    ax[1, 0].plot(t, s["i_d_ref"], "k--", lw=0.7)
    ax[1, 0].plot(t, s["i_d"], lw=0.7)
    ax[1, 0].plot(t, s["i_d_hat"], lw=0.6)
    ax[1, 0].set_ylabel("i_d [A]")
    ax[2, 0].plot(t, s["T_e"], lw=0.7)
    ax[2, 0].set_ylabel("T_e [N m]")
    if speed:
        ax[3, 0].plot(t, s["speed_ref_rpm"], "k--", lw=0.7)
        ax[3, 0].plot(t, s["speed_rpm"], lw=0.7)
        ax[3, 0].set_ylabel("N [rpm]")
    ax[-1, 0].set_xlabel("t [ms]")
    ax[0, 0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{title}: {case}", fontsize=9)
    return fig


def _traces(data: FigureInput, name: str, title: str, speed: bool, focus: str | None = None) -> list[Path]:
    """Currents, torque (and speed) against time, one figure per case; ``focus`` zooms on
    10 ms before an event (:func:`_event_time`) to the end of the run."""
    paths = []
    for case, s_full in data.series.items():
        if "i_q_hat" not in s_full:
            continue
        s = dict(s_full)
        if focus is not None:
            keep = np.asarray(s["t"]) >= _event_time(s, focus) - 0.01
            s = {key: np.asarray(v)[keep] for key, v in s.items()}
        fig = _trace_figure(case, s, title, speed)
        paths.append(save_png(fig, data.out_dir, f"{name}_{slug(case)}"))
    return paths


def figure_torque_step(data: FigureInput) -> list[Path]:
    """000 Fig. 5 analogue, one figure per case: i_q, i_d (reference, true, estimated) and T_e."""
    return _traces(data, "fig5_torque_step", "000 Fig. 5 analogue", speed=False, focus="i_q")


def figure_low_speed(data: FigureInput) -> list[Path]:
    """000 Fig. 6 analogue: 10 A at 20 rpm."""
    return _traces(data, "fig6_low_speed", "000 Fig. 6 analogue", speed=False)


def figure_speed_step(data: FigureInput) -> list[Path]:
    """000 Fig. 7 analogue: speed step 600 -> 800 rpm with currents, torque and speed."""
    return _traces(data, "fig7_speed_step", "000 Fig. 7 analogue", speed=True, focus="speed")


def figure_sensor_loss(data: FigureInput) -> list[Path]:
    """Sensor-loss drive: currents and the control error around the switch to the observer."""
    return _traces(
        data, "sensor_loss", "two sensors lost, switch to the observer", speed=False, focus="switch"
    )


def _rho(value: Any) -> float:
    """A case's ``rho``; NaN where the case leaves it to the estimator's nameplate rule."""
    return math.nan if value is None else float(value)


def _settings(data: FigureInput, table: Any) -> Any:
    """``table`` with the columns ``estimator``, ``rho``, ``filter_metric`` (NaN for the linear
    observer), ``param_case`` and ``inverter`` (:func:`inverter_label`) of each case, read
    from its parameters."""
    rows: dict[str, dict[str, Any]] = {}
    for case, p in data.params.items():
        flux = p.get("estimator") == "virtual-flux"
        rows[case] = {
            "estimator": p.get("estimator"),
            "rho": _rho(option(p, "rho")) if flux else math.nan,
            "filter_metric": option(p, "filter_metric") if flux else "",
            "param_case": p.get("param_case"),
            "inverter": inverter_label(p),
        }
    out = table[[c for c in ("case", "seed", "metric", "value") if c in table.columns]].copy()
    for column in ("estimator", "rho", "filter_metric", "param_case", "inverter"):
        out[column] = out["case"].map({case: row[column] for case, row in rows.items()})
    return out


def ripple_table(sub: Any) -> Any:
    """Ripple rows of :func:`_settings` as Table II: per (inverter, estimator, rho,
    filter_metric, param_case) our mean and std over seeds [A], the paper's value and the ratio
    ours / paper."""
    keys = ["inverter", "estimator", "rho", "filter_metric", "param_case"]
    grouped = sub.groupby(keys, dropna=False, sort=False)["value"]
    frame = grouped.agg(ripple_mean="mean", ripple_std="std").reset_index()
    frame["paper"] = [
        paper_ripple(str(e), float(r) if math.isfinite(r) else 10.0, str(c))
        for e, r, c in zip(frame["estimator"], frame["rho"], frame["param_case"])
    ]
    frame["ratio_to_paper"] = frame["ripple_mean"] / frame["paper"]
    return frame


def figure_table_ii(data: FigureInput) -> list[Path]:
    """000 Table II analogue: ripple per parameter case, ours (mean over seeds) beside the paper's."""
    sub = _settings(data, data.table[data.table["metric"] == "ripple"])
    if sub.empty:
        return []
    cases = list(PARAM_CASES)
    others = [
        c for c in ("inverter", "estimator", "rho", "filter_metric") if sub[c].nunique(dropna=False) > 1
    ]
    fig, ax = new_figure(1, 1, width=8.0, height=3.6)
    groups = list(sub.groupby(others, dropna=False)) if others else [((), sub)]
    width = 0.8 / (len(groups) + 1)
    x = np.arange(len(cases))
    for j, (key, g) in enumerate(groups):
        means = g.groupby("param_case")["value"].mean()
        y = [float(means.get(c, np.nan)) for c in cases]
        values = key if isinstance(key, tuple) else (key,)
        label = ", ".join(f"{c}={v}" for c, v in zip(others, values)) or "this work"
        ax[0, 0].bar(x + j * width, y, width, label=label)
    for j, (_, g) in enumerate(groups):
        row = g.iloc[0]
        rho = float(row["rho"]) if math.isfinite(row["rho"]) else 10.0
        y = [paper_ripple(str(row["estimator"]), rho, c) for c in cases]
        ax[0, 0].plot(x + j * width, y, "k_", ms=10, mew=2, label="paper" if j == 0 else None)
    ax[0, 0].set_xticks(x + 0.4, cases, fontsize=8)
    ripple_table(sub).to_csv(data.out_dir / "table2_ripple.csv", index=False)
    ax[0, 0].set_yscale("log")  # unstable cases reach hundreds of amperes
    ax[0, 0].set_ylabel("RMS current ripple [A]")
    ax[0, 0].legend(fontsize=7)
    models = sub["inverter"].unique()
    inverter = f"{models[0]} inverter" if len(models) == 1 else "inverters in the legend"
    fig.suptitle(f"000 Table II analogue at 1400 rpm, 10 A (ours: sampled currents, {inverter})", fontsize=9)
    return [save_png(fig, data.out_dir, "table2_ripple")]


def figure_rho_sweep(data: FigureInput) -> list[Path]:
    """Ripple, estimation error and stability against rho (log axis), one curve per parameter
    case; drawn when the results take more than two values of rho."""
    table = _settings(data, data.table)
    if table["rho"].nunique() <= 2:
        return []
    fig, ax = new_figure(3, 1, height=2.0)
    for row, (metric, label) in enumerate(
        (("ripple", "ripple [A]"), ("est_err_rms", "estimation error RMS [A]"), ("stable", "stable (mean)"))
    ):
        sub = table[table["metric"] == metric]
        for case_name, g in sub.groupby("param_case"):
            agg = g.groupby("rho")["value"].mean()
            ax[row, 0].plot(agg.index.to_numpy(float), agg.to_numpy(float), "-o", ms=3, label=str(case_name))
        ax[row, 0].set_xscale("log")
        if metric != "stable":
            ax[row, 0].set_yscale("log")
        ax[row, 0].set_ylabel(label, fontsize=8)
    ax[0, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("rho [A^2/Wb^2] (flux metric)")
    fig.suptitle("rho sweep at 1400 rpm, 10 A, FOC on the observer's currents", fontsize=9)
    return [save_png(fig, data.out_dir, "rho_sweep")]

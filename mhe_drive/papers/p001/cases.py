r"""Paper 001 (Andersson & Thiringer 2018): the active-flux MHE against the active-flux observer.

Drive ``andersson2018`` (Table I motor, 8 kHz, V_dc 220 V), sensorless closed loop: the
controller takes angle and speed from the estimator. Every case kind takes ``N``: the MHE's
horizon (001 eq. 17), with ``N = 0`` meaning the benchmark active-flux observer (001 eq. 24);
both use the Q-PLL (001 eq. 8-9). By default both estimators add the drive's inverter
voltage error (dead time and on-state drop) to the commanded voltage (``inverter_comp``):
uncompensated, it acts at no load as a series resistance 130 times ``R`` and puts the
sensorless loop into a 10 Hz limit cycle.

Case kinds:

- ``horizon_sweep`` — Table II / Figs. 6-7: the 001 profile (``andersson2018-reversal``: speed
  imposed at 1000 rpm, torque control with 0.5 pu steps, a no-load reversal to -1000 rpm,
  then 0.5 pu again, generating),
  RMS angle error over the run, with and without the zero crossing (``|omega| < zc_rpm``),
  and the turnaround (wall time of the estimator's ``step``) per sample.
- ``pll_bandwidth`` — Fig. 8: no-load steady state at an imposed speed, RMS error against
  the Q-PLL bandwidth.
- ``sensitivity`` — Figs. 9-12: the estimator's ``L_q`` and ``R`` scaled by factors, on the
  001 profile (``profile = "reversal"``) or in steady state at an imposed speed and torque
  (``profile = "steady"``).
- ``torque_step`` — Figs. 13-17: torque step no load -> rated (65 Nm) at 1000 rpm imposed.
- ``outliers`` — where the bounds matter: the current measurements the estimator sees carry
  spikes (probability ``p_outlier`` per sample, ``outlier_amplitude`` on one random phase)
  and dropped frames (probability ``p_drop``: all three readings 0 A, an ADC frame lost to a
  stuck read); the controller runs on the clean sensors (the estimator alongside), so the
  constrained and unconstrained MHE see the same data. Reports the constraint activity per
  bound group.

The MHE's arrival cost (case parameters ``arrival_model``, ``window_speed``, ``prior``). The
default is the exact one: the Kalman covariance of the window's own model (Luenberger term
included, each stage at its own sample's speed), with which the unconstrained window is the
Kalman filter whatever ``N`` -- and the bounds seldom bind, so the horizon barely changes the
estimate. The paper's reading is available: eq. 20 as printed, on the plant's ``A_d``
(``arrival_model = "plant"``), and every stage at the latest speed estimate
(``window_speed = "latest"``); on this simulated drive it measured no horizon trend either
(the angle error is mostly a bias common to every ``N``, not noise the window could filter),
so the experiment files keep the exact arrival cost.

Where that bias comes from (``sensitivity`` kind, steady state, seed 0, 0.3-0.4 s after 0.2 s): the
inverter's voltage error after compensation. With an ideal inverter (``T_i = V_on = 0``) the
mean angle error is at most 0.004 deg for both estimators, at no load (1000 and 2000 rpm) and at
32.5 Nm. With the drive's inverter:

- At no load the mean error grows with speed and with ``dv / i_band``, the series resistance
  of the error's linear band. It is 0.36 / 0.71 / 1.07 deg at 1000 / 2000 / 3000 rpm, the same
  for the observer and the MHE; halving ``i_band`` doubles it. Our reading, which these
  scalings and the size fit but nothing proves: the compensation takes the sampled current,
  while the plant's error follows the current inside the sample, which the back-EMF's
  rotation bends.
- At 32.5 Nm the observer's mean is 0.03 deg and the MHE's 0.25 deg. The observer's
  ``u_comp`` pulls its flux to the current model's (which knows ``L_d`` and ``psi_f``) and
  absorbs the residual voltage error; the MHE's model knows only ``R`` and ``L_q`` and
  cannot. That is why, without the reversal, the MHE is about 21 % behind the observer at
  every ``N``.

Angle errors are estimate minus truth wrapped to [-180, 180) electrical degrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, Table, get_profile, rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Estimate, Estimator, Measurement
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.figure_tools import (
    FigureFunction,
    new_figure,
    only_with_metric,
    save_png,
)
from mhe_drive.experiments.simulation import RecordingEstimator, evaluate, wrap_to_pi
from mhe_drive.simulate import simulate
from solvers import available_solvers

DRIVE = "andersson2018"

#: 001 Table II: N -> (mean RMS error [deg], standard deviation [deg], turnaround [us]); N = 0 the observer
PAPER_TABLE_II = {
    1: (4.77, 0.177, 8.8),
    2: (3.67, 0.123, 20.8),
    3: (3.33, 0.120, 38.1),
    4: (3.23, 0.094, 61.3),
    5: (3.19, 0.088, 93.4),
    0: (3.91, 0.135, 0.4),
}


def _wrap_deg(angle: np.ndarray) -> np.ndarray:
    return np.degrees(wrap_to_pi(angle))


def _inverter_options(drive: DriveParameters) -> dict[str, float]:
    """The inverter's voltage error as both estimators compensate it (dead time and on-state drop)."""
    inv = drive.inverter
    return {"inverter_dv": inv.V_dc * inv.T_i / inv.T_sw + inv.V_on, "inverter_band": inv.i_band}


def _estimator(
    motor: MotorParameters, Ts: float, p: Mapping[str, Any], inverter: Mapping[str, float], **extra: Any
) -> Estimator:
    """The MHE with horizon ``p["N"]`` or, for ``N = 0``, the active-flux observer; both
    compensate the inverter's voltage error when ``p["inverter_comp"]``."""
    comp = dict(inverter) if p["inverter_comp"] else {}
    if p["N"] == 0:
        return make_estimator(
            "af-observer", motor, Ts, pll_bandwidth=p["pll_bandwidth"], pll_error=p["pll_error"], **comp
        )
    options = {
        **comp,
        "pll_error": p["pll_error"],
        "N": p["N"],
        "solver": p["solver"],
        "prior": p["prior"],
        "constrained": p["constrained"],
        "pll_bandwidth": p["pll_bandwidth"],
        "arrival_model": p["arrival_model"],
        "window_speed": p["window_speed"],
        **extra,
    }
    return make_estimator("mhe", motor, Ts, **options)


def _estimator_motor(drive: DriveParameters, p: Mapping[str, Any]) -> MotorParameters:
    m = drive.motor
    return replace(m, L_q=m.L_q * p.get("L_q_factor", 1.0), R=m.R * p.get("R_factor", 1.0))


def _closed_loop(
    drive: DriveParameters,
    profile: Profile,
    p: Mapping[str, Any],
    seed: int,
    duration: float,
    *,
    feedback: Feedback = Feedback.SENSORLESS,
    wrap: Callable[[Estimator], Estimator] | None = None,
    **extra: Any,
) -> tuple[CaseResult, Any]:
    est = _estimator(_estimator_motor(drive, p), drive.Ts, p, _inverter_options(drive), **extra)
    inner = wrap(est) if wrap is not None else est
    n = int(round(duration / drive.Ts))
    recorder = RecordingEstimator(inner, n)
    result = simulate(drive, profile, duration=duration, estimator=recorder, feedback=feedback, seed=seed)
    return evaluate(result, recorder, profile, p["skip"]), result


def _common(**extra: Param) -> dict[str, Param]:
    params = {
        "N": Param((int,), 5, "MHE horizon (001 eq. 17); 0: the active-flux observer", low=0, high=20),
        "solver": Param(
            (str,), "kkt-riccati", "the MHE's QP backend", choices=lambda: tuple(available_solvers())
        ),
        "prior": Param((str,), "window", "arrival-cost prior mean", choices=("window", "kalman")),
        "constrained": Param((bool,), True, "impose the MHE's bounds X, W"),
        "arrival_model": Param(
            (str,),
            "window",
            "model of the MHE's arrival-cost Kalman filter: 'window' (with the Luenberger term, exact) "
            "or 'plant' (001 eq. 20 as printed, A_d)",
            choices=("window", "plant"),
        ),
        "window_speed": Param(
            (str,),
            "sample",
            "speed of the MHE's stage transitions: 'sample' (each its own) or 'latest' (all at the newest)",
            choices=("sample", "latest"),
        ),
        "pll_bandwidth": Param((float,), 20.0, "Q-PLL bandwidth [Hz] (001: 20 Hz)", low=0.1, high=500.0),
        "pll_error": Param(
            (str,), "double", "Q-PLL error: 'double' (001 eq. 8) or 'single'", choices=("double", "single")
        ),
        "inverter_comp": Param(
            (bool,), True, "both estimators add the drive's inverter voltage error (dead time, on-state drop)"
        ),
        "skip": Param((float,), 0.05, "start-up interval left out of the metrics [s]", low=0.0),
    }
    params.update(extra)
    return params


# -- horizon sweep (Table II) ----------------------------------------------------------------


def run_horizon_sweep(*, seed: int, duration: float, zc_rpm: float, **p: Any) -> CaseResult:
    """001 Table II: the 001 profile sensorless; RMS angle error with and without the zero crossing."""
    drive = drive_parameters(DRIVE)
    profile = get_profile("andersson2018-reversal")
    extra = {"arrival_scale": p["arrival_scale"], "activity": p["activity"]} if p["N"] > 0 else {}
    case, result = _closed_loop(drive, profile, p, seed, duration, **extra)
    metrics = dict(case.metrics)
    keep = result.t >= p["skip"] - 1e-12
    far = keep & (np.abs(result.omega) >= rpm_to_omega(zc_rpm, drive.motor.n_p))
    err = _wrap_deg(result.theta_hat - result.theta)
    metrics["theta_err_rms_nozc_deg"] = float(np.sqrt(np.mean(err[far] ** 2))) if far.any() else math.nan
    return CaseResult(metrics=metrics, series=case.series)


# -- Q-PLL bandwidth (Fig. 8) ----------------------------------------------------------------


def _steady(drive: DriveParameters, rpm: float, duration: float, torque: float = 0.0) -> Profile:
    return Profile(
        name=f"andersson2018-steady-{rpm:g}rpm-{torque:g}Nm",
        description=f"steady state at {rpm:g} rpm imposed, torque reference {torque:g} N m",
        drive=DRIVE,
        duration=duration,
        mode="torque",
        torque_ref=Table.constant(torque),
        speed=Table.constant(rpm_to_omega(rpm, drive.motor.n_p)),
    )


def run_pll_bandwidth(*, seed: int, duration: float, rpm: float, **p: Any) -> CaseResult:
    """001 Fig. 8: no-load steady state at ``rpm`` imposed, sensorless."""
    drive = drive_parameters(DRIVE)
    case, _ = _closed_loop(drive, _steady(drive, rpm, duration), p, seed, duration)
    return CaseResult(metrics={**case.metrics, "speed_rpm": rpm}, series=case.series)


# -- parameter sensitivity (Figs. 9-12) ------------------------------------------------------


def run_sensitivity(
    *, seed: int, duration: float, profile: str, rpm: float, torque: float, **p: Any
) -> CaseResult:
    """001 Figs. 9-12: the estimator's ``L_q`` and ``R`` scaled by ``L_q_factor``, ``R_factor``."""
    drive = drive_parameters(DRIVE)
    prof = (
        get_profile("andersson2018-reversal")
        if profile == "reversal"
        else _steady(drive, rpm, duration, torque)
    )
    case, result = _closed_loop(drive, prof, p, seed, duration)
    metrics = dict(case.metrics)
    keep = result.t >= p["skip"] - 1e-12
    metrics["theta_err_mean_deg"] = float(np.mean(_wrap_deg(result.theta_hat - result.theta)[keep]))
    return CaseResult(metrics=metrics, series=case.series)


# -- torque step (Figs. 13-17) ---------------------------------------------------------------


def run_torque_step(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """001 Figs. 13-17: torque step no load -> 65 Nm at 0.1 s, 1000 rpm imposed, sensorless."""
    drive = drive_parameters(DRIVE)
    profile = get_profile("andersson2018-torque-step")
    case, result = _closed_loop(drive, profile, p, seed, duration)
    t = result.t
    err = _wrap_deg(result.theta_hat - result.theta)
    metrics = dict(case.metrics)
    before = (t >= p["skip"]) & (t < 0.1)
    after = t >= 0.15
    for name, sl in (("before", before), ("after", after)):
        if sl.any():
            metrics[f"theta_err_rms_{name}_deg"] = float(np.sqrt(np.mean(err[sl] ** 2)))
    step = (t >= 0.1) & (t < 0.15)
    if step.any():
        metrics["theta_err_max_step_deg"] = float(np.max(np.abs(err[step])))
    series = dict(case.series)
    series.update(
        i_d=result.i_dq[:, 0],
        i_q=result.i_dq[:, 1],
        i_d_ref=result.i_dq_ref[:, 0],
        i_q_ref=result.i_dq_ref[:, 1],
        # the controller's currents (sensed, in the estimated frame) minus the true dq currents
        i_d_err=result.i_dq_fb[:, 0] - result.i_dq[:, 0],
        i_q_err=result.i_dq_fb[:, 1] - result.i_dq[:, 1],
    )
    return CaseResult(metrics=metrics, series=series)


# -- outliers and dropped samples ------------------------------------------------------------


class CorruptedMeasurements:
    """Hands the estimator current readings with spikes and dropped frames (see the module docstring)."""

    def __init__(
        self, inner: Estimator, rng: np.random.Generator, p_outlier: float, amplitude: float, p_drop: float
    ):
        self.inner = inner
        self.provides = inner.provides
        self.rng = rng
        self.p_outlier = p_outlier
        self.amplitude = amplitude
        self.p_drop = p_drop
        self.corrupted: list[bool] = []
        self.activity_detail: list[dict[str, np.ndarray]] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.inner.reset(theta0, omega0)

    def step(self, meas: Measurement) -> Estimate:
        i_abc = np.array(meas.i_abc, dtype=float)
        hit = False
        if self.rng.random() < self.p_drop:
            i_abc[:] = 0.0
            hit = True
        elif self.rng.random() < self.p_outlier:
            i_abc[self.rng.integers(3)] += self.amplitude * self.rng.choice((-1.0, 1.0))
            hit = True
        self.corrupted.append(hit)
        est = self.inner.step(replace(meas, i_abc=i_abc))
        act = est.info.get("activity")
        self.activity_detail.append(act.groups() if act is not None else {})
        return est


def run_outliers(
    *, seed: int, duration: float, p_outlier: float, outlier_amplitude: float, p_drop: float, **p: Any
) -> CaseResult:
    """Spikes and dropped frames in the estimator's currents; estimator alongside clean-sensor control."""
    drive = drive_parameters(DRIVE)
    profile = get_profile("andersson2018-reversal")
    rng = np.random.default_rng([seed, 1])
    holder: list[CorruptedMeasurements] = []

    def wrap(est: Estimator) -> Estimator:
        holder.append(CorruptedMeasurements(est, rng, p_outlier, outlier_amplitude, p_drop))
        return holder[0]

    extra = {"activity": True} if p["N"] > 0 else {}
    case, result = _closed_loop(
        drive, profile, p, seed, duration, feedback=Feedback.SENSORS, wrap=wrap, **extra
    )
    corrupted = np.array(holder[0].corrupted, dtype=bool)
    metrics = dict(case.metrics)
    metrics["corrupted_fraction"] = float(corrupted.mean())
    series = dict(case.series)
    series["corrupted"] = corrupted
    detail = holder[0].activity_detail
    if p["N"] > 0 and detail:
        for group in detail[0] or detail[-1]:
            per_sample = np.array([bool(d[group].any()) if group in d else False for d in detail])
            metrics[f"active_fraction_{group}"] = float(per_sample.mean())
            series[f"active_{group}"] = per_sample
            newest = np.array([bool(d[group][-1]) if group in d else False for d in detail])
            metrics[f"active_newest_fraction_{group}"] = float(newest.mean())
    return CaseResult(metrics=metrics, series=series)


# -- the table of case kinds -----------------------------------------------------------------

CASE_KINDS: dict[str, CaseKind] = {
    "horizon_sweep": CaseKind(
        run=run_horizon_sweep,
        parameters=_common(
            duration=Param((float,), 5.0, "simulated time of the 001 profile [s] (5 s: all of it)", low=0.01),
            zc_rpm=Param(
                (float,), 300.0, "|speed| below which a sample belongs to the zero crossing [rpm]", low=0.0
            ),
            arrival_scale=Param(
                (float,), 1.0, "the MHE's arrival covariance over the Kalman one (1: eq. 20 exact)", low=1.0
            ),
            activity=Param((bool,), False, "report the MHE's constraint activity per bound group"),
        ),
        doc="001 Table II: RMS angle error and turnaround vs horizon N (N = 0: the observer), 001 profile",
    ),
    "pll_bandwidth": CaseKind(
        run=run_pll_bandwidth,
        parameters=_common(
            duration=Param((float,), 1.0, "simulated time [s]", low=0.01),
            rpm=Param((float,), 1000.0, "imposed speed [rpm]", low=0.0, high=6000.0),
        ),
        doc="001 Fig. 8: no-load RMS angle error vs speed and Q-PLL bandwidth",
    ),
    "sensitivity": CaseKind(
        run=run_sensitivity,
        parameters=_common(
            duration=Param((float,), 5.0, "simulated time [s]", low=0.01),
            profile=Param(
                (str,), "reversal", "the 001 profile or a steady state", choices=("reversal", "steady")
            ),
            rpm=Param((float,), 1000.0, "imposed speed for profile = steady [rpm]", low=0.0, high=6000.0),
            torque=Param((float,), 0.0, "torque reference for profile = steady [N m]", low=-65.0, high=65.0),
            L_q_factor=Param((float,), 1.0, "the estimator's L_q over the true one", low=0.5, high=1.5),
            R_factor=Param((float,), 1.0, "the estimator's R over the true one", low=0.0, high=3.0),
        ),
        doc="001 Figs. 9-12: angle error with +-20 % errors in the estimator's L_q and R",
    ),
    "torque_step": CaseKind(
        run=run_torque_step,
        parameters=_common(duration=Param((float,), 0.4, "simulated time [s] (step at 0.1 s)", low=0.11)),
        doc="001 Figs. 13-17: torque step no load -> rated at 1000 rpm, MHE and observer",
    ),
    "outliers": CaseKind(
        run=run_outliers,
        parameters=_common(
            duration=Param((float,), 1.0, "simulated time of the 001 profile [s]", low=0.01),
            p_outlier=Param((float,), 0.01, "probability of a current spike per sample", low=0.0, high=1.0),
            outlier_amplitude=Param((float,), 150.0, "spike amplitude on one phase [A]", low=0.0),
            p_drop=Param(
                (float,), 0.005, "probability of a dropped frame (all readings 0 A)", low=0.0, high=1.0
            ),
        ),
        doc="bounds at work: current spikes and dropped frames, constrained vs unconstrained MHE",
    ),
}


# -- figures ---------------------------------------------------------------------------------

#: the panel layout of this module's figures
_figure = partial(new_figure, width=6.5, height=2.2, pad=0.5, sharex="col")


def _label(N: Any) -> str:
    return "observer" if int(N) == 0 else f"MHE N={int(N)}"


def horizon_table(table: Any) -> Any:
    """Our Table II beside the paper's: per ``N``, mean and std over seeds of the RMS error
    (with and without the zero crossing), median turnaround, and the paper's values."""
    import pandas as pd

    rows = []
    sub = table[table["metric"].isin(["theta_err_rms_deg", "theta_err_rms_nozc_deg", "turnaround_median_us"])]
    ref = None
    for N, group in sorted(sub.groupby("N"), key=lambda kv: (kv[0] != 0, kv[0])):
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
        if int(N) == 0:
            ref = row
        rows.append(row)
    frame = pd.DataFrame(rows)
    if ref is not None:
        frame["rms_vs_observer_pct"] = 100 * (frame["rms_mean_deg"] / ref["rms_mean_deg"] - 1)
        frame["paper_vs_observer_pct"] = 100 * (frame["paper_rms_deg"] / PAPER_TABLE_II[0][0] - 1)
    return frame


def figure_horizon_sweep(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Table II / Figs. 6-7 analogue: mean RMS error +- one std vs N, ours and the paper's; turnaround."""
    frame = horizon_table(table)
    out_dir.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out_dir / "table_ii.csv", index=False)
    mhe = frame[frame["N"] > 0]
    obs = frame[frame["N"] == 0]
    fig, ax = _figure(1, 2, width=4.2, height=3.0)
    a = ax[0, 0]
    a.errorbar(
        mhe["N"], mhe["rms_mean_deg"], yerr=mhe["rms_std_deg"], marker="o", capsize=3, label="MHE (ours)"
    )
    a.plot(mhe["N"], mhe["rms_nozc_mean_deg"], "s--", label="MHE, no zero crossing")
    a.plot(mhe["N"], mhe["paper_rms_deg"], "k^:", label="MHE (paper)")
    if not obs.empty:
        a.axhline(float(obs["rms_mean_deg"].iloc[0]), color="C3", label="observer (ours)")
        a.axhline(PAPER_TABLE_II[0][0], color="C3", ls=":", label="observer (paper)")
    a.set_xlabel("horizon N")
    a.set_ylabel("mean RMS angle error [el. deg]")
    a.legend(fontsize=7)
    b = ax[0, 1]
    b.plot(mhe["N"], mhe["turnaround_median_us"], "o-", label="ours (median)")
    b.plot(mhe["N"], mhe["paper_tat_us"], "k^:", label="paper")
    b.set_xlabel("horizon N")
    b.set_ylabel("turnaround [us]")
    b.legend(fontsize=7)
    return [save_png(fig, out_dir, "table_ii_horizon")]


def figure_pll_bandwidth(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Fig. 8 analogue: RMS angle error vs speed, one curve per (estimator, bandwidth), log scale."""
    sub = table[table["metric"] == "theta_err_rms_deg"]
    fig, ax = _figure(1, 1, width=6.0, height=3.5)
    a = ax[0, 0]
    for (N, bw), group in sub.groupby(["N", "pll_bandwidth"]):
        agg = group.groupby("rpm")["value"].mean()
        a.semilogy(agg.index, agg.values, "-" if N else "--", marker="o", label=f"{_label(N)}, {bw:g} Hz")
    a.set_xlabel("speed [rpm]")
    a.set_ylabel("RMS angle error [el. deg]")
    a.legend(fontsize=7)
    return [save_png(fig, out_dir, "fig8_pll_bandwidth")]


def figure_sensitivity(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Figs. 9-12 analogue: angle error against time for each L_q / R factor (first seed)."""
    cases = table.drop_duplicates("case")
    fig, ax = _figure(2, 1, width=7.0, height=2.3)
    for _, row in cases.iterrows():
        s = series_by_case.get(row["case"])
        if s is None or "theta_err_deg" not in s:
            continue
        lq, r = row.get("L_q_factor", 1.0), row.get("R_factor", 1.0)
        which = 0 if r == 1.0 else 1
        ax[which, 0].plot(
            s["t"], s["theta_err_deg"], lw=0.6, label=f"{_label(row['N'])}, L_q x{lq:g}, R x{r:g}"
        )
    for a, title in zip(ax[:, 0], ("L_q error (Figs. 9-11)", "R error (Fig. 12)")):
        a.set_ylabel("angle err [el. deg]")
        a.set_title(title, fontsize=8)
        if a.get_lines():
            a.legend(fontsize=6)
    ax[-1, 0].set_xlabel("t [s]")
    return [save_png(fig, out_dir, "fig9_12_sensitivity")]


def figure_torque_step(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Figs. 13-17 analogue: angle error, d/q current errors, speed and speed error."""
    cases = table.drop_duplicates("case")
    fig, ax = _figure(5, 1, width=7.0, height=1.6)
    keys = (
        ("theta_err_deg", "angle err [deg]"),
        ("i_d_err", "i_d err [A]"),
        ("omega_hat", "speed est. [rad/s]"),
        ("omega_err", "speed err [rad/s]"),
        ("i_q_err", "i_q err [A]"),
    )
    for _, row in cases.iterrows():
        s = series_by_case.get(row["case"])
        if s is None:
            continue
        for a, (key, _) in zip(ax[:, 0], keys):
            if key in s:
                a.plot(s["t"], s[key], lw=0.6, label=_label(row["N"]))
    for a, (_, ylabel) in zip(ax[:, 0], keys):
        a.set_ylabel(ylabel, fontsize=7)
    ax[0, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("t [s]")
    return [save_png(fig, out_dir, "fig13_17_torque_step")]


def figure_outliers(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Angle error with spikes/dropped frames, constrained vs unconstrained; activity timeline."""
    cases = table.drop_duplicates("case")
    fig, ax = _figure(2, 1, width=7.0, height=2.4)
    for _, row in cases.iterrows():
        s = series_by_case.get(row["case"])
        if s is None:
            continue
        name = _label(row["N"]) + (
            "" if row["N"] == 0 else (" constrained" if row["constrained"] else " unconstrained")
        )
        ax[0, 0].plot(s["t"], s["theta_err_deg"], lw=0.6, label=name)
        if row["N"] and row["constrained"]:
            groups = sorted(k for k in s if k.startswith("active_"))
            for j, g in enumerate(groups):
                on = np.flatnonzero(np.asarray(s[g], dtype=bool))
                ax[1, 0].plot(s["t"][on], np.full(on.size, j), "|", ms=4)
            ax[1, 0].set_yticks(range(len(groups)), [g[len("active_") :] for g in groups], fontsize=6)
    ax[0, 0].set_ylabel("angle err [el. deg]")
    ax[0, 0].legend(fontsize=6)
    ax[1, 0].set_ylabel("active bound")
    ax[1, 0].set_xlabel("t [s]")
    return [save_png(fig, out_dir, "outliers_activity")]


FIGURES: dict[str, FigureFunction] = {
    "table_ii_horizon": only_with_metric("theta_err_rms_nozc_deg", figure_horizon_sweep),
    "fig8_pll_bandwidth": only_with_metric("speed_rpm", figure_pll_bandwidth),
    "fig9_12_sensitivity": only_with_metric("theta_err_mean_deg", figure_sensitivity),
    "fig13_17_torque_step": only_with_metric("theta_err_rms_before_deg", figure_torque_step),
    "outliers": only_with_metric("corrupted_fraction", figure_outliers),
}

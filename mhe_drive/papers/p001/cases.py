r"""Paper 001 (Andersson & Thiringer 2018): the active-flux MHE against the active-flux observer.

Drive ``andersson2018`` (Table I motor, 8 kHz, V_dc 220 V), sensorless closed loop: the
controller takes angle and speed from the estimator. Every case kind runs the ``estimator``
``mhe`` (001 eq. 17, horizon ``estimator_options.N``) or ``af-observer`` (the benchmark of
001 eq. 24; "N = 0" in the paper's Table II), both with the Q-PLL (001 eq. 8-9), with the
case's ``estimator_options``. With ``inverter_comp`` (the default) the case gives both
estimators the drive's inverter voltage error to add to the commanded voltage: ``inverter_dv
= (T_i / T_sw) V_dc + V_on`` (dead time and on-state drop) and its current band
``inverter_band``. ``inverter`` replaces fields of the drive's inverter
(:mod:`mhe_drive.papers.inverter`; e.g. the switching model).

Case kinds:

- ``horizon_sweep`` -- Table II / Figs. 6-7: the 001 profile (``andersson2018-reversal``: speed
  imposed at 1000 rpm, torque control with 0.5 pu steps, a no-load reversal to -1000 rpm,
  then 0.5 pu again, generating), RMS angle error over the run, with and without the zero
  crossing (``|omega| < zc_rpm``), and the turnaround (wall time of the estimator's ``step``)
  per sample.
- ``pll_bandwidth`` -- Fig. 8: no-load steady state at an imposed speed, RMS error against
  the Q-PLL bandwidth.
- ``sensitivity`` -- Figs. 9-12: the estimator's ``L_q`` and ``R`` scaled by factors, on the
  001 profile (``profile = "reversal"``) or in steady state at an imposed speed and torque
  (``profile = "steady"``); also the mean angle error.
- ``torque_step`` -- Figs. 13-17: torque step no load -> rated (65 Nm) at 1000 rpm imposed.
- ``outliers`` -- where the bounds matter: the current measurements the estimator sees carry
  spikes (probability ``p_outlier`` per sample, ``outlier_amplitude`` on one random phase)
  and dropped frames (probability ``p_drop``: all three readings 0 A, an ADC frame lost to a
  stuck read); the controller runs on the clean sensors (the estimator alongside), so the
  constrained and unconstrained MHE see the same data. The case sets the MHE's ``activity``
  and reports, per bound group, the fraction of samples with a bound active at any stage of
  the window and at the newest stage.

Angle errors are estimate minus truth wrapped to [-180, 180) electrical degrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, Table, get_profile, rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Estimate, Estimator, Measurement
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.simulation import RecordingEstimator, evaluate
from mhe_drive.papers.inverter import inverter_param, with_inverter
from mhe_drive.papers.options import build_estimator, estimator_params
from mhe_drive.papers.p001 import figures
from mhe_drive.papers.p001.reference import DRIVE
from mhe_drive.signals import max_abs, rms, wrap_to_pi
from mhe_drive.simulate import SimulationResult, simulate

ESTIMATORS = ("mhe", "af-observer")


def _wrap_deg(angle: np.ndarray) -> np.ndarray:
    return np.degrees(wrap_to_pi(angle))


def derived_options(drive: DriveParameters, p: Mapping[str, Any], activity: bool = False) -> dict[str, Any]:
    """The estimator options the case derives: with ``inverter_comp`` the inverter's voltage
    error ``inverter_dv`` [V] and its band ``inverter_band`` [A]; ``activity`` for the MHE of a
    case that reports the constraint activity."""
    options: dict[str, Any] = {}
    if p["inverter_comp"]:
        options.update(inverter_dv=drive.inverter.dv, inverter_band=drive.inverter.i_band)
    if activity and p["estimator"] == "mhe":
        options["activity"] = True
    return options


def _drive(p: Mapping[str, Any]) -> DriveParameters:
    """The drive set with the case's ``inverter`` overrides."""
    return with_inverter(drive_parameters(DRIVE), p["inverter"])


def _estimator_motor(drive: DriveParameters, p: Mapping[str, Any]) -> MotorParameters:
    m = drive.motor
    return replace(m, L_q=m.L_q * p.get("L_q_factor", 1.0), R=m.R * p.get("R_factor", 1.0))


def _estimator(drive: DriveParameters, p: Mapping[str, Any], activity: bool = False) -> Estimator:
    derived = derived_options(drive, p, activity)
    motor = _estimator_motor(drive, p)
    return build_estimator(p["estimator"], motor, drive.Ts, derived, p["estimator_options"])


def _check(p: Mapping[str, Any]) -> None:
    """Build the case's estimator once: a bad option is a ConfigError before anything runs."""
    _estimator(_drive(p), p)


def _check_outliers(p: Mapping[str, Any]) -> None:
    _estimator(_drive(p), p, activity=True)


def _closed_loop(
    drive: DriveParameters,
    profile: Profile,
    p: Mapping[str, Any],
    seed: int,
    duration: float,
    *,
    feedback: Feedback = Feedback.SENSORLESS,
    wrap: Callable[[Estimator], Estimator] | None = None,
    activity: bool = False,
) -> tuple[CaseResult, SimulationResult, RecordingEstimator]:
    est = _estimator(drive, p, activity)
    inner = wrap(est) if wrap is not None else est
    n = int(round(duration / drive.Ts))
    recorder = RecordingEstimator(inner, n)
    result = simulate(drive, profile, duration=duration, estimator=recorder, feedback=feedback, seed=seed)
    return evaluate(result, recorder, profile, p["skip"]), result, recorder


# -- horizon sweep (Table II) ----------------------------------------------------------------


def run_horizon_sweep(*, seed: int, duration: float, zc_rpm: float, **p: Any) -> CaseResult:
    """001 Table II: the 001 profile sensorless; RMS angle error with and without the zero crossing."""
    drive = _drive(p)
    profile = get_profile("andersson2018-reversal")
    case, result, _ = _closed_loop(drive, profile, p, seed, duration)
    metrics = dict(case.metrics)
    keep = result.t >= p["skip"] - 1e-12
    far = keep & (np.abs(result.omega) >= rpm_to_omega(zc_rpm, drive.motor.n_p))
    err = _wrap_deg(result.theta_hat - result.theta)
    metrics["theta_err_rms_nozc_deg"] = rms(err[far]) if far.any() else math.nan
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
    drive = _drive(p)
    case, _, _ = _closed_loop(drive, _steady(drive, rpm, duration), p, seed, duration)
    return case


# -- parameter sensitivity (Figs. 9-12) ------------------------------------------------------


def run_sensitivity(
    *, seed: int, duration: float, profile: str, rpm: float, torque: float, **p: Any
) -> CaseResult:
    """001 Figs. 9-12: the estimator's ``L_q`` and ``R`` scaled by ``L_q_factor``, ``R_factor``."""
    drive = _drive(p)
    prof = (
        get_profile("andersson2018-reversal")
        if profile == "reversal"
        else _steady(drive, rpm, duration, torque)
    )
    case, result, _ = _closed_loop(drive, prof, p, seed, duration)
    metrics = dict(case.metrics)
    keep = result.t >= p["skip"] - 1e-12
    metrics["theta_err_mean_deg"] = float(np.mean(_wrap_deg(result.theta_hat - result.theta)[keep]))
    return CaseResult(metrics=metrics, series=case.series)


# -- torque step (Figs. 13-17) ---------------------------------------------------------------


def run_torque_step(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """001 Figs. 13-17: torque step no load -> 65 Nm at 0.1 s, 1000 rpm imposed, sensorless:
    RMS angle error before (from ``skip``) and 50 ms after the step, largest error in between."""
    drive = _drive(p)
    profile = get_profile("andersson2018-torque-step")
    case, result, _ = _closed_loop(drive, profile, p, seed, duration)
    t = result.t
    err = _wrap_deg(result.theta_hat - result.theta)
    metrics = dict(case.metrics)
    before = (t >= p["skip"]) & (t < 0.1)
    after = t >= 0.15
    for name, sl in (("before", before), ("after", after)):
        if sl.any():
            metrics[f"theta_err_rms_{name}_deg"] = rms(err[sl])
    step = (t >= 0.1) & (t < 0.15)
    if step.any():
        metrics["theta_err_max_step_deg"] = max_abs(err[step])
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
    """Hands the estimator current readings with spikes and dropped frames: per sample, with
    probability ``p_drop`` every reading is 0 A, else with probability ``p_outlier`` one random
    phase is off by ``+-amplitude`` [A]; ``corrupted`` records the samples hit."""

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
        return self.inner.step(replace(meas, i_abc=i_abc))


def run_outliers(
    *, seed: int, duration: float, p_outlier: float, outlier_amplitude: float, p_drop: float, **p: Any
) -> CaseResult:
    """Spikes and dropped frames in the estimator's currents; estimator alongside clean-sensor
    control. Per bound group (over every sample): ``active_fraction_<group>`` (a bound active at
    any stage of the window), ``active_newest_fraction_<group>`` (at the newest stage)."""
    drive = _drive(p)
    profile = get_profile("andersson2018-reversal")
    rng = np.random.default_rng([seed, 1])
    holder: list[CorruptedMeasurements] = []

    def wrap(est: Estimator) -> Estimator:
        holder.append(CorruptedMeasurements(est, rng, p_outlier, outlier_amplitude, p_drop))
        return holder[0]

    case, _, recorder = _closed_loop(
        drive, profile, p, seed, duration, feedback=Feedback.SENSORS, wrap=wrap, activity=True
    )
    corrupted = np.array(holder[0].corrupted, dtype=bool)
    metrics = dict(case.metrics)
    metrics["corrupted_fraction"] = float(corrupted.mean())
    series = dict(case.series)
    series["corrupted"] = corrupted
    for group, active in recorder.active_any.items():
        metrics[f"active_fraction_{group}"] = float(active.mean())
        series[f"active_{group}"] = active
        metrics[f"active_newest_fraction_{group}"] = float(recorder.active_newest[group].mean())
    return CaseResult(metrics=metrics, series=series)


# -- the table of case kinds -----------------------------------------------------------------


def _params(**extra: Param) -> dict[str, Param]:
    params = {
        **estimator_params(ESTIMATORS),
        "inverter_comp": Param(
            (bool,),
            True,
            "the estimator adds the drive's inverter voltage error (dead time, on-state drop)",
        ),
        "skip": Param((float,), 0.05, "start-up interval left out of the metrics [s]", low=0.0),
        **inverter_param(),
    }
    params.update(extra)
    return params


def _kind(run: Any, doc: str, figure: Any, check: Any = _check, **extra: Param) -> CaseKind:
    return CaseKind(run=run, parameters=_params(**extra), doc=doc, check=check, figures=(figure,))


CASE_KINDS: dict[str, CaseKind] = {
    "horizon_sweep": _kind(
        run_horizon_sweep,
        "001 Table II: RMS angle error and turnaround vs horizon N (and the observer), 001 profile",
        figures.figure_horizon_sweep,
        duration=Param((float,), 5.0, "simulated time of the 001 profile [s] (5 s: all of it)", low=0.01),
        zc_rpm=Param(
            (float,), 300.0, "|speed| below which a sample belongs to the zero crossing [rpm]", low=0.0
        ),
    ),
    "pll_bandwidth": _kind(
        run_pll_bandwidth,
        "001 Fig. 8: no-load RMS angle error vs speed and Q-PLL bandwidth",
        figures.figure_pll_bandwidth,
        duration=Param((float,), 1.0, "simulated time [s]", low=0.01),
        rpm=Param((float,), 1000.0, "imposed speed [rpm]", low=0.0, high=6000.0),
    ),
    "sensitivity": _kind(
        run_sensitivity,
        "001 Figs. 9-12: angle error with +-20 % errors in the estimator's L_q and R",
        figures.figure_sensitivity,
        duration=Param((float,), 5.0, "simulated time [s]", low=0.01),
        profile=Param(
            (str,), "reversal", "the 001 profile or a steady state", choices=("reversal", "steady")
        ),
        rpm=Param((float,), 1000.0, "imposed speed for profile = steady [rpm]", low=0.0, high=6000.0),
        torque=Param((float,), 0.0, "torque reference for profile = steady [N m]", low=-65.0, high=65.0),
        L_q_factor=Param((float,), 1.0, "the estimator's L_q over the true one", low=0.5, high=1.5),
        R_factor=Param((float,), 1.0, "the estimator's R over the true one", low=0.0, high=3.0),
    ),
    "torque_step": _kind(
        run_torque_step,
        "001 Figs. 13-17: torque step no load -> rated at 1000 rpm, MHE and observer",
        figures.figure_torque_step,
        duration=Param((float,), 0.4, "simulated time [s] (step at 0.1 s)", low=0.11),
    ),
    "outliers": _kind(
        run_outliers,
        "bounds at work: current spikes and dropped frames, constrained vs unconstrained MHE",
        figures.figure_outliers,
        _check_outliers,
        duration=Param((float,), 1.0, "simulated time of the 001 profile [s]", low=0.01),
        p_outlier=Param((float,), 0.01, "probability of a current spike per sample", low=0.0, high=1.0),
        outlier_amplitude=Param((float,), 150.0, "spike amplitude on one phase [A]", low=0.0),
        p_drop=Param((float,), 0.005, "probability of a dropped frame (all readings 0 A)", low=0.0, high=1.0),
    ),
}

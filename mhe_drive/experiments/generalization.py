r"""Estimators on a family of drives nobody tuned them for (:mod:`mhe_drive.drive.family`).

Every case builds member ``motor`` of ``motor_family(family_size, family_seed)``, its scaled
drive (:func:`~mhe_drive.drive.family.scaled_drive`) and runs it open loop on its sensors
(``Feedback.SENSORS``), the estimator alongside with its defaults only: the factory gets the
nameplate motor and ``Ts``, no option, except, with ``inverter_data = "nameplate"``, the
compensation of the inverter's voltage error that its data give by the default rule (as
``mhe-drive estimate`` does for a motor file with an ``[inverter]`` table). The estimator sees its own sensors
(:class:`SensorView`): ``virtual-flux`` and ``linear-observer`` one phase current (phase a;
the other two readings hidden, while the drive still controls on its three sensors) and the
encoder; the position estimators the three currents and no encoder.

Case kinds:

- ``run``: profile ``torque_step``, ``speed_step`` or ``reversal``
  (:func:`~mhe_drive.drive.family.family_profile`); ``start = "warm"``: the estimator reset to
  the true initial angle and speed, ``"cold"``: ``reset(0, 0)`` (:class:`ColdStart`). Metrics
  after ``skip``: ``theta_err_rms_deg``, ``theta_err_max_deg`` [electrical deg],
  ``omega_err_rms_pu``, ``omega_err_max_pu`` [per unit of rated electrical speed],
  ``i_err_rms_pct``, ``i_err_max_pct`` [% of rated current, magnitude of the alpha-beta error]
  for the current observers, ``diverged`` (1 when an estimate after ``skip`` is non-finite or
  its current exceeds 10 pu), ``flagged_fraction`` (samples not ``ok``), ``locked_fraction``
  (samples with ``info["locked"]``, when the estimator reports it), ``resets`` (samples with
  ``info["reset"]``), ``pi_lock`` (:func:`pi_lock`), ``turnaround_median_us``, and the
  member's descriptors ``rated_power_kw``, ``n_p``, ``saliency``, ``r_pu_pct``, ``f_s_khz``.
- ``cold_start``: speed imposed at ``speed_pu``, true initial angle ``2 pi theta0_index / 12``,
  zero torque, 0.1 s (:func:`~mhe_drive.drive.family.cold_start_profile`); the estimator
  ``reset(0, 0)``. Metrics: ``lock_time_s`` (:func:`lock_time`), ``locked_50ms`` (1 when
  ``lock_time_s <= 0.05``), ``pi_lock``, ``final_err_deg`` (RMS error over the last 10 ms).

Both kinds report ``raised`` (1 when the estimator raised a numerical error from ``step``,
:data:`NUMERICAL_ERRORS`, which the contract forbids: the run then has only ``raised``,
``diverged`` (run) or ``lock_time_s = inf`` (cold start) and the descriptors, and counts as
outside every goal); a configuration error is raised as such.

Angle errors are estimate minus truth, wrapped to [-180, 180) electrical degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from functools import lru_cache
from typing import Any

import numpy as np

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.family import (
    FAMILY_PROFILES,
    FamilyMember,
    cold_start_profile,
    family_profile,
    motor_family,
    scaled_drive,
)
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimate, Estimator, Measurement
from mhe_drive.estimators.registry import estimator_entry, inverter_options, make_estimator
from mhe_drive.experiments import generalization_figures as figures
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.simulation import RecordingEstimator
from mhe_drive.signals import max_abs, rms, wrap_to_pi
from mhe_drive.simulate import SimulationResult, simulate
from solvers.errors import InvalidProblemError

__all__ = [
    "CASE_KINDS",
    "ESTIMATORS",
    "LOCK_TOLERANCE_DEG",
    "ONE_PHASE_ESTIMATORS",
    "ColdStart",
    "SensorView",
    "lock_time",
    "pi_lock",
]

ESTIMATORS = ("mhe", "af-observer", "direct", "virtual-flux", "linear-observer")
#: estimators that see one phase current (phase a) and the encoder
ONE_PHASE_ESTIMATORS = frozenset({"virtual-flux", "linear-observer"})
#: a cold start is locked once the angle error stays below this [deg]
LOCK_TOLERANCE_DEG = 5.0
#: an estimate whose current exceeds this many rated currents has diverged
DIVERGED_CURRENT_PU = 10.0
COLD_START_ANGLES = 12
#: numerical failures an estimator may raise from ``step``: the run is recorded as ``raised``
NUMERICAL_ERRORS = (InvalidProblemError, ArithmeticError, np.linalg.LinAlgError)
_DECIMATE_TO = 400


class SensorView:
    """Delegates to ``inner`` with the measurement reduced to the estimator's own sensors:
    with ``phase`` (0, 1, 2 for a, b, c) only that phase's current (the other readings NaN, as
    for phases without a sensor); without ``encoder`` no angle and speed (NaN)."""

    def __init__(self, inner: Estimator, *, phase: int | None = None, encoder: bool = True):
        self.inner = inner
        self.provides = inner.provides
        self.phase = phase
        self.encoder = encoder

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.inner.reset(theta0, omega0)

    def step(self, meas: Measurement) -> Estimate:
        changes: dict[str, Any] = {}
        if self.phase is not None:
            i_abc = np.full(3, np.nan)
            i_abc[self.phase] = meas.i_abc[self.phase]
            changes["i_abc"] = i_abc
        if not self.encoder:
            changes.update(theta=math.nan, omega=math.nan)
        return self.inner.step(replace(meas, **changes))


class ColdStart:
    """Delegates to ``inner``, but every reset is ``reset(0, 0)``: no knowledge of the angle
    and speed the simulator starts from."""

    def __init__(self, inner: Estimator):
        self.inner = inner
        self.provides = inner.provides

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.inner.reset(0.0, 0.0)

    def step(self, meas: Measurement) -> Estimate:
        return self.inner.step(meas)


def pi_lock(t: np.ndarray, err_deg: np.ndarray, tail: float = 0.2, band_deg: float = 20.0) -> float:
    """1.0 when the estimate sits on ``theta + pi``: the median of ``|err|`` over the last
    ``tail`` fraction of the run's time is within ``band_deg`` of 180 deg; else 0.0.

    ``err_deg`` is the wrapped angle error [deg] at the times ``t`` [s]; non-finite errors
    count as 0 (not a pi lock).
    """
    t = np.asarray(t, dtype=float)
    err = np.abs(np.nan_to_num(np.asarray(err_deg, dtype=float), nan=0.0, posinf=0.0, neginf=0.0))
    last = t >= t[0] + (1.0 - tail) * (t[-1] - t[0])
    return float(abs(np.median(err[last]) - 180.0) <= band_deg)


def lock_time(t: np.ndarray, err_deg: np.ndarray, tol_deg: float = LOCK_TOLERANCE_DEG) -> float:
    """The first time [s] from which ``|err| < tol_deg`` at every sample to the end of the run;
    ``inf`` when the last sample is not within it (non-finite errors are outside)."""
    inside = np.abs(np.nan_to_num(np.asarray(err_deg, dtype=float), nan=np.inf)) < tol_deg
    if not inside[-1]:
        return math.inf
    outside = np.flatnonzero(~inside)
    return float(t[0] if outside.size == 0 else t[outside[-1] + 1])


@lru_cache(maxsize=8)
def _family(size: int, seed: int) -> tuple[FamilyMember, ...]:
    return tuple(motor_family(size, seed))


def _member(p: Mapping[str, Any]) -> FamilyMember:
    return _family(p["family_size"], p["family_seed"])[p["motor"]]


def _estimator(name: str, drive: DriveParameters, cold: bool, inverter_data: str = "none") -> Estimator:
    """The registry's ``name`` on the nameplate motor and ``Ts`` with its defaults (and, for
    ``inverter_data = "nameplate"``, the compensation the inverter's data give by the default
    rule, :func:`~mhe_drive.estimators.registry.inverter_options`), seeing its own sensors
    (:class:`SensorView`: phase a alone for :data:`ONE_PHASE_ESTIMATORS`, the encoder only
    for an estimator that needs it), reset to ``(0, 0)`` when ``cold``."""
    inverter = drive.inverter if inverter_data == "nameplate" else None
    est: Estimator = SensorView(
        make_estimator(name, drive.motor, drive.Ts, **inverter_options(name, drive.motor, inverter)),
        phase=0 if name in ONE_PHASE_ESTIMATORS else None,
        encoder=estimator_entry(name).needs_position,
    )
    return ColdStart(est) if cold else est


def _info_flags(result: SimulationResult, key: str, keep: np.ndarray) -> np.ndarray | None:
    values = result.info.get(key)
    if values is None:
        return None
    return np.nan_to_num(values[keep], nan=0.0) > 0.5


def _decimated(series: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    n = next(iter(series.values())).size
    step = max(1, n // _DECIMATE_TO)
    return {k: np.asarray(v)[::step] for k, v in series.items()}


def descriptors(member: FamilyMember) -> dict[str, float]:
    """The member's descriptors for grouping tables."""
    return {
        "rated_power_kw": member.rated_power / 1e3,
        "n_p": float(member.motor.n_p),
        "saliency": member.saliency,
        "r_pu_pct": 100.0 * member.r_pu,
        "f_s_khz": member.f_s / 1e3,
    }


def _angle_metrics(result: SimulationResult, member: FamilyMember, keep: np.ndarray) -> dict[str, float]:
    err = np.degrees(wrap_to_pi(result.theta_hat - result.theta))
    w_err = (result.omega_hat - result.omega) / member.omega_rated
    return {
        "theta_err_rms_deg": rms(err[keep]),
        "theta_err_max_deg": max_abs(err[keep]),
        "omega_err_rms_pu": rms(w_err[keep]),
        "omega_err_max_pu": max_abs(w_err[keep]),
        "pi_lock": pi_lock(result.t, err),
    }


def run_metrics(
    result: SimulationResult, recorder: RecordingEstimator, member: FamilyMember, skip: float
) -> dict[str, float]:
    """The ``run`` kind's metrics of a finished run (module docstring)."""
    keep = result.t >= skip - 1e-12
    metrics: dict[str, float] = {}
    provides = recorder.provides
    bad = np.zeros(int(keep.sum()), dtype=bool)
    if "theta" in provides:
        metrics.update(_angle_metrics(result, member, keep))
        bad |= ~np.isfinite(result.theta_hat[keep]) | ~np.isfinite(result.omega_hat[keep])
    if "i_ab" in provides:
        i_err = 100.0 * np.linalg.norm(result.i_ab_hat - result.i_ab, axis=1) / member.rated_current
        metrics.update(i_err_rms_pct=rms(i_err[keep]), i_err_max_pct=max_abs(i_err[keep]))
        i_hat = np.linalg.norm(result.i_ab_hat[keep], axis=1)
        bad |= ~np.isfinite(i_hat) | (
            np.nan_to_num(i_hat, nan=np.inf) > DIVERGED_CURRENT_PU * member.rated_current
        )
    metrics["diverged"] = float(bad.any())
    metrics["raised"] = 0.0
    metrics["flagged_fraction"] = float(np.mean(~result.ok[keep]))
    locked = _info_flags(result, "locked", keep)
    if locked is not None:
        metrics["locked_fraction"] = float(np.mean(locked))
    resets = _info_flags(result, "reset", np.ones(result.t.size, dtype=bool))
    metrics["resets"] = float(resets.sum()) if resets is not None else 0.0
    metrics["turnaround_median_us"] = float(np.median(1e6 * recorder.turnaround))
    metrics.update(descriptors(member))
    return metrics


def run_family(*, seed: int, **p: Any) -> CaseResult:
    """One run of a family member's profile with the estimator alongside (module docstring)."""
    member = _member(p)
    drive = scaled_drive(member)
    profile = family_profile(member, p["profile"])
    n = int(round(profile.duration / drive.Ts))
    estimator = _estimator(p["estimator"], drive, p["start"] == "cold", p["inverter_data"])
    recorder = RecordingEstimator(estimator, n)
    try:
        result = simulate(drive, profile, estimator=recorder, feedback=Feedback.SENSORS, seed=seed)
    except NUMERICAL_ERRORS:
        return CaseResult(metrics={"raised": 1.0, "diverged": 1.0, **descriptors(member)})
    series: dict[str, np.ndarray] = {"t": result.t}
    if "theta" in recorder.provides:
        series["theta_err_deg"] = np.degrees(wrap_to_pi(result.theta_hat - result.theta))
    if "i_ab" in recorder.provides:
        series["i_err"] = np.linalg.norm(result.i_ab_hat - result.i_ab, axis=1)
    return CaseResult(metrics=run_metrics(result, recorder, member, p["skip"]), series=_decimated(series))


def run_cold_start(*, seed: int, **p: Any) -> CaseResult:
    """One cold start of a family member at an imposed speed (module docstring)."""
    member = _member(p)
    drive = scaled_drive(member)
    theta0 = 2.0 * math.pi * p["theta0_index"] / COLD_START_ANGLES
    profile = cold_start_profile(member, p["speed_pu"], theta0)
    estimator = _estimator(p["estimator"], drive, cold=True, inverter_data=p["inverter_data"])
    try:
        result = simulate(drive, profile, estimator=estimator, feedback=Feedback.SENSORS, seed=seed)
    except NUMERICAL_ERRORS:
        failed = {"lock_time_s": math.inf, "locked_50ms": 0.0, "pi_lock": 0.0, "raised": 1.0}
        return CaseResult(metrics={**failed, **descriptors(member)})
    err = np.degrees(wrap_to_pi(result.theta_hat - result.theta))
    t_lock = lock_time(result.t, err)
    last = result.t >= result.t[-1] - 0.01
    metrics = {
        "lock_time_s": t_lock,
        "locked_50ms": float(t_lock <= 0.05),
        "pi_lock": pi_lock(result.t, err),
        "final_err_deg": rms(np.nan_to_num(err[last], nan=180.0)),
        "raised": 0.0,
        **descriptors(member),
    }
    return CaseResult(metrics=metrics, series=_decimated({"t": result.t, "theta_err_deg": err}))


def _common() -> dict[str, Param]:
    return {
        "motor": Param((int,), 0, "index of the member in the family", low=0),
        "family_seed": Param((int,), 0, "seed of the family", low=0),
        "family_size": Param((int,), 40, "members of the family", low=1, high=1000),
        "inverter_data": Param(
            (str,),
            "none",
            "nameplate: the estimator knows the inverter's V_dc, f_sw, dead time and V_on "
            "(a motor file's [inverter]) and compensates dv by the default rule; none: it does not",
            choices=("none", "nameplate"),
        ),
    }


def _check_motor(p: Mapping[str, Any]) -> None:
    if p["motor"] >= p["family_size"]:
        raise ConfigError(
            f"motor = {p['motor']!r}: the family has {p['family_size']} members (0..{p['family_size'] - 1})"
        )


def _check_run(p: Mapping[str, Any]) -> None:
    _check_motor(p)
    duration = family_profile(_member(p), p["profile"]).duration
    if p["skip"] >= duration:
        raise ConfigError(f"skip = {p['skip']!r}: must be < the profile's duration {duration:.3g} s")


RUN_METRICS = (
    "theta_err_rms_deg", "theta_err_max_deg", "omega_err_rms_pu", "omega_err_max_pu", "pi_lock",
    "i_err_rms_pct", "i_err_max_pct", "diverged", "raised", "flagged_fraction", "locked_fraction", "resets",
    "turnaround_median_us", "rated_power_kw", "n_p", "saliency", "r_pu_pct", "f_s_khz",
)  # fmt: skip
COLD_METRICS = (
    "lock_time_s", "locked_50ms", "pi_lock", "final_err_deg", "raised",
    "rated_power_kw", "n_p", "saliency", "r_pu_pct", "f_s_khz",
)  # fmt: skip

CASE_KINDS: dict[str, CaseKind] = {
    "run": CaseKind(
        run=run_family,
        parameters={
            **_common(),
            "profile": Param((str,), "torque_step", "family profile", choices=FAMILY_PROFILES),
            "estimator": Param((str,), "mhe", "estimator (defaults only)", choices=ESTIMATORS),
            "start": Param(
                (str,), "warm", "warm: true initial state; cold: reset(0, 0)", choices=("warm", "cold")
            ),
            "skip": Param((float,), 0.05, "start-up interval left out of the metrics [s]", low=0.0),
        },
        doc="a family member's profile, open loop, estimator defaults -> angle/current errors, pi locks",
        check=_check_run,
        metrics=RUN_METRICS,
        figures=(figures.figure_goals,),
    ),
    "cold_start": CaseKind(
        run=run_cold_start,
        parameters={
            **_common(),
            "estimator": Param((str,), "mhe", "position estimator", choices=("mhe", "af-observer", "direct")),
            "speed_pu": Param((float,), 0.3, "imposed speed [pu of rated]", low=0.0, high=1.5),
            "theta0_index": Param(
                (int,), 0, "true initial angle 2 pi k / 12", low=0, high=COLD_START_ANGLES - 1
            ),
        },
        doc="estimator reset(0, 0) on a turning family member -> lock time, pi locks",
        check=_check_motor,
        metrics=COLD_METRICS,
        figures=(figures.figure_cold_start,),
    ),
}

r"""Generic case kinds: one simulated run of a drive with an estimator, and its error metrics.

``simulation.closed_loop``: the controller takes its feedback from the estimator (position,
currents or both); ``simulation.open_loop``: the drive runs on its sensors and the estimator
runs alongside. Parameters (all optional):

- ``drive``: a named parameter set (``andersson2018``, ``eull2020``, ``preindl2020``, ...;
  default: the profile's own), ``motor``: inline motor parameters replacing the set's
  (``{ n_p, R, L_d, L_q, psi_f }``, SI), ``plant``: plant options (``Ts``, ``n_sub``,
  ``ideal``, and tables ``inverter``, ``sensors``, ``mechanics`` of the drive's parameter
  classes), ``controller``: control options (``f_i``, ``f_w``, ``i_max``, ``mtpa``, ...);
- ``profile`` (a named test profile), ``duration`` [s] (0: the profile's);
- ``estimator`` (``none`` or a registry name), ``estimator_options`` (its factory's
  options), ``solver`` (its QP backend; empty: the estimator's default), ``estimator_errors``
  (factors on the estimator's copy of the motor parameters, e.g. ``{ L_q = 1.2 }``);
- ``feedback`` (closed loop: ``auto`` takes what the estimator provides), ``skip`` [s]: the
  start-up interval left out of the metrics.

Metrics (over the samples after ``skip``; a metric appears when the estimator provides its
quantity): ``theta_err_rms_deg``, ``theta_err_max_deg`` [electrical degrees] (error wrapped
to [-180, 180)), ``omega_err_rms``, ``omega_err_max`` [electrical rad/s], ``i_err_rms``,
``i_err_max`` [A] (magnitude of the alpha-beta current error), ``solve_time_median_us``,
``solve_time_p95_us`` (the estimator's solver time), ``turnaround_median_us``,
``turnaround_p95_us`` (wall time of the whole ``step`` call), ``sample_period_us`` (its
budget, Ts), ``iterations_mean``, ``flagged_fraction`` (flagged samples: a failed solve, a
non-finite state or input), ``locked_fraction`` (samples the estimator reports locked,
``Estimate.info["locked"]``) and ``resets`` (samples on which it re-initialized itself,
``info["reset"]``) when it reports them, ``active_fraction_<group>`` (samples with a bound of
that group active, when the estimator reports constraint activity), and the
drive's ``i_dq_track_rms`` [A] and, for speed control, ``omega_track_rms`` [electrical rad/s].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from formulations.mhe_activity import ConstraintActivity
from mhe_drive.drive.events import Feedback
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, available_profiles, get_profile
from mhe_drive.drive.sets import DRIVES, drive_parameters
from mhe_drive.errors import ConfigError, MheDriveError, ParameterError
from mhe_drive.estimators.base import Estimator
from mhe_drive.estimators.registry import ESTIMATORS, estimator_entry, make_estimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.inline_tables import (
    CONTROLLER_SCHEMA,
    ERRORS_SCHEMA,
    MOTOR_SCHEMA,
    PLANT_SCHEMA,
    check_table,
)
from mhe_drive.experiments.recording import (
    RecordingEstimator,
    activity_kind,
    lock_metrics,
    record_lock,
    run_estimator,
)
from mhe_drive.signals import max_abs, rms, wrap_to_pi
from mhe_drive.simulate import simulate
from mhe_drive.simulation_result import EstimatorTrace, SimulationResult

__all__ = [
    "CASE_KINDS",
    "METRICS",
    "RecordingEstimator",
    "activity_kind",
    "build_drive",
    "build_estimator",
    "estimator_metrics",
    "estimator_motor",
    "lock_metrics",
    "record_lock",
    "evaluate",
    "run_estimator",
    "with_solver",
]

FEEDBACKS = dict(position=Feedback.SENSORLESS, current=Feedback.CURRENT_OBSERVER, both=Feedback.ESTIMATOR)

#: kinds of bound of the MHE's activity report (its boolean fields, by prefix)
ACTIVITY_GROUPS = tuple(
    dict.fromkeys(
        f.name.split("_")[0] for f in dataclasses.fields(ConstraintActivity) if not f.name.startswith("y_")
    )
)
METRICS = (
    "theta_err_rms_deg",
    "theta_err_max_deg",
    "omega_err_rms",
    "omega_err_max",
    "i_err_rms",
    "i_err_max",
    "solve_time_median_us",
    "solve_time_p95_us",
    "turnaround_median_us",
    "turnaround_p95_us",
    "sample_period_us",
    "iterations_mean",
    "flagged_fraction",
    "locked_fraction",
    "resets",
    *(f"active_fraction_{group}" for group in ACTIVITY_GROUPS),
    "i_dq_track_rms",
    "omega_track_rms",
)


def build_drive(
    drive: str,
    profile: Profile,
    motor: Mapping[str, Any],
    plant: Mapping[str, Any],
    controller: Mapping[str, Any],
) -> DriveParameters:
    """The named set (default: the profile's) with the inline motor, plant and controller options."""
    base = drive_parameters(drive or profile.drive)
    motor = check_table("motor", motor, MOTOR_SCHEMA)
    plant = check_table("plant", plant, PLANT_SCHEMA)
    controller = check_table("controller", controller, CONTROLLER_SCHEMA)
    changes: dict[str, Any] = {}
    try:
        if motor:
            changes["motor"] = dataclasses.replace(base.motor, **motor)
        for group in ("inverter", "sensors", "mechanics"):
            if group in plant:
                changes[group] = dataclasses.replace(getattr(base, group), **plant[group])
        for key in ("Ts", "n_sub"):
            if key in plant:
                changes[key] = plant[key]
        if controller:
            changes["control"] = dataclasses.replace(base.control, **controller)
        out = dataclasses.replace(base, **changes)
    except ParameterError as exc:
        raise ConfigError(
            f"drive {base.name!r} with the inline motor/plant/controller options: {exc}"
        ) from exc
    return out.ideal() if plant.get("ideal", False) else out


def estimator_motor(motor: MotorParameters, errors: Mapping[str, Any]) -> MotorParameters:
    """The estimator's own copy of the motor, each named parameter multiplied by its factor."""
    factors = check_table("estimator_errors", errors, ERRORS_SCHEMA)
    try:
        return dataclasses.replace(motor, **{k: getattr(motor, k) * f for k, f in factors.items()})
    except ParameterError as exc:
        raise ConfigError(f"estimator_errors = {dict(errors)!r}: {exc}") from exc


def with_solver(name: str, options: Mapping[str, Any], solver: str) -> dict[str, Any]:
    """``options`` with ``solver`` (a QP backend name) as the option ``solver`` of estimator
    ``name`` (every estimator whose entry ``takes_solver``); unchanged for an empty ``solver``."""
    out = dict(options)
    if not solver:
        return out
    if not estimator_entry(name).takes_solver:
        raise ConfigError(f"solver = {solver!r}: estimator {name!r} solves no QP; leave solver empty")
    if "solver" in out:
        raise ConfigError(f"solver = {solver!r} and estimator_options.solver both set; keep one")
    out["solver"] = solver
    return out


def build_estimator(
    name: str, drive: DriveParameters, options: Mapping[str, Any], errors: Mapping[str, Any], solver: str
) -> Estimator | None:
    """``None`` for ``name == "none"``; else the registry's estimator with these options."""
    if name == "none":
        if options or errors or solver:
            raise ConfigError("estimator = 'none' takes no estimator_options, estimator_errors or solver")
        return None
    options = with_solver(name, options, solver)
    motor = estimator_motor(drive.motor, errors)
    try:
        return make_estimator(name, motor, drive.Ts, **options)
    except MheDriveError:
        raise
    except (TypeError, ValueError) as exc:  # a wrongly typed option reaching the factory
        raise ConfigError(f"estimator_options of {name!r}: {type(exc).__name__}: {exc}") from exc


def estimator_metrics(
    trace: EstimatorTrace | SimulationResult,
    keep: np.ndarray,
    *,
    theta: np.ndarray | None = None,
    omega: np.ndarray | None = None,
    i_ab: np.ndarray | None = None,
    turnaround: np.ndarray | None = None,
    lock_info: Mapping[str, np.ndarray] | None = None,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """The estimator's metrics over the samples ``keep`` (bool, per sample) and its error series.

    For each truth given (``theta`` [rad], ``omega`` [rad/s], ``i_ab`` (n, 2) [A]): the error
    of the estimate, its RMS and largest magnitude (``theta_err_rms_deg``,
    ``theta_err_max_deg`` in electrical degrees, wrapped to [-180, 180); ``omega_err_rms``,
    ``omega_err_max``; ``i_err_rms``, ``i_err_max`` of the alpha-beta error's magnitude) and
    the series ``theta_err_deg``, ``omega_err``, ``i_err``. Then the solver's
    ``solve_time_median_us``, ``solve_time_p95_us``, with ``turnaround`` [s] per sample
    ``turnaround_median_us``, ``turnaround_p95_us``, and ``iterations_mean``,
    ``flagged_fraction`` (flagged samples), and :func:`lock_metrics` of ``lock_info``
    (default: ``trace.info``; :attr:`RecordingEstimator.lock_info` keeps them whatever their type).
    """
    metrics: dict[str, float] = {}
    series: dict[str, np.ndarray] = {}
    if theta is not None:
        series["theta_err_deg"] = err = np.degrees(wrap_to_pi(trace.theta_hat - theta))
        metrics.update(theta_err_rms_deg=rms(err[keep]), theta_err_max_deg=max_abs(err[keep]))
    if omega is not None:
        series["omega_err"] = err = trace.omega_hat - omega
        metrics.update(omega_err_rms=rms(err[keep]), omega_err_max=max_abs(err[keep]))
    if i_ab is not None:
        series["i_err"] = err = np.linalg.norm(trace.i_ab_hat - i_ab, axis=1)
        metrics.update(i_err_rms=rms(err[keep]), i_err_max=max_abs(err[keep]))
    solve_us = 1e6 * trace.solve_time[keep]  # all 0: no solver, or none timed -> NaN, not reported
    timed = bool(np.any(solve_us != 0.0))
    metrics["solve_time_median_us"] = float(np.median(solve_us)) if timed else math.nan
    metrics["solve_time_p95_us"] = float(np.percentile(solve_us, 95)) if timed else math.nan
    if turnaround is not None:
        turn_us = 1e6 * turnaround[keep]
        metrics["turnaround_median_us"] = float(np.median(turn_us))
        metrics["turnaround_p95_us"] = float(np.percentile(turn_us, 95))
    iters = trace.iterations[keep]
    metrics["iterations_mean"] = float(np.mean(iters)) if np.any(iters != 0) else math.nan
    metrics["flagged_fraction"] = float(np.mean(~trace.ok[keep]))
    metrics.update(lock_metrics(trace.info if lock_info is None else lock_info, keep))
    return metrics, series


def evaluate(
    result: SimulationResult,
    recorder: RecordingEstimator | None,
    profile: Profile,
    skip: float,
) -> CaseResult:
    """Metrics and series of a run (see the module docstring)."""
    keep = result.t >= skip - 1e-12
    if not np.any(keep):
        raise ConfigError(f"skip = {skip!r}: leaves no sample of the {result.t.size} of the run")
    metrics: dict[str, float] = {}
    series: dict[str, np.ndarray] = {"t": result.t, "omega": result.omega, "T_e": result.T_e}
    if recorder is not None:
        provides = recorder.provides
        metrics, errors = estimator_metrics(
            result, keep,
            theta=result.theta if "theta" in provides else None,
            omega=result.omega if "omega" in provides else None,
            i_ab=result.i_ab if "i_ab" in provides else None,
            turnaround=recorder.turnaround,
            lock_info=recorder.lock_info,
        )  # fmt: skip
        if "theta" in provides:
            series.update(theta=result.theta, theta_hat=result.theta_hat)
        if "omega" in provides:
            series["omega_hat"] = result.omega_hat
        series.update(errors)
        metrics["sample_period_us"] = 1e6 * float(result.t[1] - result.t[0]) if result.t.size > 1 else 0.0
        for group, active in recorder.active_by_kind().items():
            metrics[f"active_fraction_{group}"] = float(np.mean(active[keep]))
            series[f"active_{group}"] = active
        series.update(solve_time=result.solve_time, turnaround=recorder.turnaround, ok=result.ok)
    metrics["i_dq_track_rms"] = rms(np.linalg.norm(result.i_dq_ref - result.i_dq, axis=1)[keep])
    if profile.mode == "speed":
        metrics["omega_track_rms"] = rms((result.omega_ref - result.omega)[keep])
        series["omega_ref"] = result.omega_ref
    return CaseResult(metrics=metrics, series=series)


def _feedback(name: str, estimator: Estimator | None, closed: bool) -> Feedback:
    if not closed or estimator is None:
        if closed:
            raise ConfigError(
                "simulation.closed_loop needs an estimator (estimator = 'none' is open loop only)"
            )
        return Feedback.SENSORS
    if name == "auto":
        return Feedback.SENSORLESS if {"theta", "omega"} <= estimator.provides else Feedback.CURRENT_OBSERVER
    fb = FEEDBACKS[name]
    if not fb.needs <= estimator.provides:
        raise ConfigError(
            f"feedback = {name!r} needs {sorted(fb.needs)} from the estimator; "
            f"it provides {sorted(estimator.provides)}"
        )
    return fb


def _setup(
    params: Mapping[str, Any], closed: bool
) -> tuple[DriveParameters, Profile, Estimator | None, Feedback]:
    profile = get_profile(params["profile"])
    drive = build_drive(params["drive"], profile, params["motor"], params["plant"], params["controller"])
    estimator = build_estimator(
        params["estimator"], drive, params["estimator_options"], params["estimator_errors"], params["solver"]
    )
    feedback = _feedback(params["feedback"], estimator, closed)
    return drive, profile, estimator, feedback


def _run(closed: bool, seed: int, params: Mapping[str, Any]) -> CaseResult:
    drive, profile, estimator, feedback = _setup(params, closed)
    duration = params["duration"] or profile.duration
    n = int(round(duration / drive.Ts))
    recorder = RecordingEstimator(estimator, n) if estimator is not None else None
    result = simulate(drive, profile, duration=duration, estimator=recorder, feedback=feedback, seed=seed)
    return evaluate(result, recorder, profile, params["skip"])


def run_closed_loop(*, seed: int, **params: Any) -> CaseResult:
    """One closed-loop run: the estimator's output is the controller's feedback."""
    return _run(True, seed, params)


def run_open_loop(*, seed: int, **params: Any) -> CaseResult:
    """One run on the sensors with the estimator alongside."""
    return _run(False, seed, params)


def _estimator_choices() -> tuple[str, ...]:
    return ("none", *ESTIMATORS)


def _parameters(closed: bool) -> dict[str, Param]:
    params = {
        "drive": Param((str,), "", "named drive parameter set; empty: the profile's", choices=("", *DRIVES)),
        "motor": Param((dict,), {}, "inline motor parameters {n_p, R [ohm], L_d, L_q [H], psi_f [Wb]}"),
        "plant": Param((dict,), {}, "plant options {Ts [s], n_sub, ideal, inverter, sensors, mechanics}"),
        "controller": Param((dict,), {}, "control options {f_i, f_w [Hz], i_max [A], mtpa, ...}"),
        "profile": Param(
            (str,),
            "andersson2018-noload-1000rpm",
            "named test profile",
            choices=lambda: tuple(available_profiles()),
        ),
        "duration": Param((float,), 0.0, "run length [s]; 0: the profile's", low=0.0, high=100.0),
        "estimator": Param((str,), "af-observer", "estimator name or 'none'", choices=_estimator_choices),
        "estimator_options": Param((dict,), {}, "options of the estimator's factory"),
        "estimator_errors": Param(
            (dict,), {}, "factors on the estimator's motor parameters {R, L_d, L_q, psi_f}"
        ),
        "solver": Param((str,), "", "QP backend of the estimator; empty: its default"),
        "skip": Param((float,), 0.0, "start-up interval left out of the metrics [s]", low=0.0),
    }
    if closed:
        params["feedback"] = Param(
            (str,), "auto", "what the estimator feeds back", choices=("auto", "position", "current", "both")
        )
    else:
        params["feedback"] = Param((str,), "sensors", "open loop: the sensors", choices=("sensors",))
    return params


def _check(closed: bool):
    def check(params: Mapping[str, Any]) -> None:
        drive, profile, _, feedback = _setup(params, closed)
        duration = params["duration"] or profile.duration
        if duration < drive.Ts:
            raise ConfigError(f"duration = {duration!r}: shorter than one sample (Ts = {drive.Ts!r} s)")
        if feedback.current == "sensor" and len(drive.sensors.phases) < 2:
            raise ConfigError(
                f"plant.sensors.phases = {list(drive.sensors.phases)}: sensor current feedback needs two "
                "phases; use feedback = 'current' with a current observer"
            )
        if feedback.position == "sensor" and not drive.sensors.encoder:
            raise ConfigError("plant.sensors.encoder = false: sensor position feedback needs the encoder")
        if params["skip"] >= duration:
            raise ConfigError(f"skip = {params['skip']!r}: must be < the run's duration {duration!r} s")

    return check


CASE_KINDS = {
    "closed_loop": CaseKind(
        run=run_closed_loop,
        parameters=_parameters(True),
        doc="closed-loop run with the estimator's feedback -> angle/speed/current errors, solver times",
        check=_check(True),
        metrics=METRICS,
    ),
    "open_loop": CaseKind(
        run=run_open_loop,
        parameters=_parameters(False),
        doc="run on the sensors with an estimator alongside -> angle/speed/current errors, solver times",
        check=_check(False),
        metrics=METRICS,
    ),
}

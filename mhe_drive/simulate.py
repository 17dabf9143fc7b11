r"""The closed-loop drive simulation: one function owns the sample loop.

At each sample ``k`` (``t_k = k Ts``, ``docs/conventions.md``):

1. the sensors read the plant at ``t_k`` (currents, encoder);
2. an estimator, if any, receives a :class:`~mhe_drive.estimators.base.Measurement`
   (currents at ``t_k``, ``v_ab_prev`` = command over ``[t_{k-1}, t_k)`` (zero at ``k = 0``),
   ``v_ab`` = command over ``[t_k, t_{k+1})``, encoder angle and speed) and returns an
   :class:`~mhe_drive.estimators.base.Estimate`;
3. the controller computes, from the selected feedback, the command for ``[t_{k+1}, t_{k+2})``;
4. the plant is integrated over ``[t_k, t_{k+1})`` with the command computed one sample earlier.

:func:`simulate` runs in four steps: the event schedule (:func:`_schedule`), the parameters
packed into the compiled code's records (:func:`_pack`), the sample loop, and the
:class:`~mhe_drive.simulation_result.SimulationResult` assembled from the columns of the
loop's record (:data:`~mhe_drive.simulation_result.COLUMNS`). Without an estimator the whole
loop runs in one compiled kernel; with one, a Python loop (:func:`_run_estimator`) calls the
compiled measurement and control/plant steps and ``estimator.step`` once per sample. Both
paths share the compiled steps and the pre-drawn sensor noise, so they give the same run.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mhe_drive.compiled_loop import run_compiled
from mhe_drive.drive.control import CONTROL_DTYPE, REF_ID, REF_IQ, REF_OMEGA, REF_T, X_W, pack_control
from mhe_drive.drive.events import EstimateOffset, Event, Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.kernels import (
    C_IAM,
    C_ICM,
    C_OMEGA,
    C_T,
    C_THETA,
    C_THM,
    C_WM,
    N_COL,
    N_WORK,
    act_sample,
    measure_sample,
    run_sensor_loop,
    sensed_i_ab,
)
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.plant import N_STATE, PLANT_DTYPE, initial_state, pack_plant, pack_table
from mhe_drive.drive.profiles import Profile
from mhe_drive.drive.pwm import N_PS, initial_switching_state
from mhe_drive.drive.sensors import SENSOR_DTYPE, encoder_angle, pack_sensors
from mhe_drive.errors import ConfigError, MheDriveError, ParameterError
from mhe_drive.estimators.base import Estimate, Estimator, Measurement
from mhe_drive.signals import inverse_park
from mhe_drive.simulation_result import COLUMNS, EstimatorTrace, SimulationResult

__all__ = ["EstimateOffset", "Feedback", "FeedbackSwitch", "SensorLoss", "SimulationResult", "simulate"]

#: The drive record of the compiled loop: plant, sensors, controller.
DRIVE_DTYPE = np.dtype([("pl", PLANT_DTYPE), ("se", SENSOR_DTYPE), ("cp", CONTROL_DTYPE)])
#: The loop's state record: plant state, controller integrators, the command in force [V], the
#: last encoder angle [rad], and scratch for the RK4 stages and the controller's outputs.
LOOP_DTYPE = np.dtype(
    [
        ("x", "f8", (N_STATE,)),
        ("x_c", "f8", (3,)),
        ("v_ab", "f8", (2,)),
        ("theta_enc", "f8"),
        ("work", "f8", (N_WORK, N_STATE)),
        ("ctrl", "f8", (7,)),
        ("ps", "f8", (N_PS,)),
        ("trace", "f8", (1, 4)),
    ]
)
#: One sample's inputs: references (columns ``REF_*``), standard normal sensor noise per phase,
#: and whether each phase is sensed (1) or not (0).
SAMPLE_DTYPE = np.dtype([("ref", "f8", (4,)), ("noise", "f8", (3,)), ("sensed", "i8", (3,))])


@dataclass(frozen=True)
class Schedule:
    """What happens when in a run of ``n`` samples.

    Attributes
    ----------
    n : int
        Samples, ``t_k = k Ts`` for ``k < n``.
    lost_k : (3,) int array
        Phase ``s`` is sensed for ``k < lost_k[s]`` (0 for a phase without sensor).
    position_estimated, current_estimated : (n,) bool arrays
        Whether the controller takes the angle and speed, and the currents, from the estimator.
    offsets : dict of int -> list of EstimateOffset
        The estimator resets before the step of each sample.
    """

    n: int
    lost_k: np.ndarray
    position_estimated: np.ndarray
    current_estimated: np.ndarray
    offsets: dict[int, list[EstimateOffset]]


@dataclass(frozen=True)
class Packed:
    """The compiled loop's arguments: ``dr`` (:data:`DRIVE_DTYPE`) and ``st`` (:data:`LOOP_DTYPE`)
    ``(1,)`` records, the ``(n,)`` :data:`SAMPLE_DTYPE` ``inputs``, the ``(load, speed)`` tables
    (:func:`~mhe_drive.drive.plant.pack_table`) and the ``(n, N_COL)`` record ``rec`` it fills."""

    dr: np.ndarray
    st: np.ndarray
    inputs: np.ndarray
    tables: tuple[np.ndarray, np.ndarray]
    rec: np.ndarray


def _event_sample(t: float, Ts: float) -> int:
    """First sample index with ``t_k >= t`` (to within 1e-9 Ts)."""
    return max(0, int(math.ceil(t / Ts - 1e-9)))


def _check_arguments(drive: object, profile: object, feedback: object, estimator: object) -> None:
    """Raise :class:`ConfigError` for arguments of :func:`simulate` of the wrong kind."""
    if not isinstance(drive, DriveParameters):
        raise ConfigError(f"drive must be a DriveParameters, got {type(drive).__name__}")
    if not isinstance(profile, Profile):
        raise ConfigError(f"profile must be a Profile, got {type(profile).__name__}")
    if not isinstance(feedback, Feedback):
        raise ConfigError(f"feedback must be a Feedback, got {feedback!r}")
    if estimator is not None and not isinstance(estimator, Estimator):
        raise ConfigError(f"estimator must implement the Estimator protocol, got {type(estimator).__name__}")


def _samples(Ts: float, profile: Profile, duration: float | None) -> int:
    """Samples of the run, ``round(duration / Ts)`` (``profile.duration`` by default)."""
    T_run = profile.duration if duration is None else duration
    if not (isinstance(T_run, int | float) and math.isfinite(T_run) and T_run > 0):
        raise ParameterError(f"simulate: duration must be a finite time > 0 [s], got {duration!r}")
    n = int(round(T_run / Ts))
    if n < 1:
        raise ParameterError(f"simulate: duration {T_run!r} s is shorter than one sample Ts = {Ts!r} s")
    return n


def _check_feedback(
    fb: Feedback, sensed: Iterable[int], has_encoder: bool, est: Estimator | None, when: str
) -> None:
    """Raise :class:`ConfigError` unless the estimator and the sensors present can give ``fb``."""
    if fb.needs and est is None:
        raise ConfigError(
            f"feedback {fb} {when} takes {sorted(fb.needs)} from an estimator, but estimator is None"
        )
    if est is not None and not fb.needs <= frozenset(est.provides):
        raise ConfigError(
            f"feedback {fb} {when} needs {sorted(fb.needs)} but the estimator provides {sorted(est.provides)}"
        )
    if fb.position == "sensor" and not has_encoder:
        raise ConfigError(
            f"feedback.position = 'sensor' {when} but the drive has no encoder (sensors.encoder)"
        )
    if fb.current == "sensor" and len(set(sensed)) < 2:
        raise ConfigError(
            f"feedback.current = 'sensor' {when} needs >= 2 sensed phases, sensed: {sorted(set(sensed))}"
        )


def _schedule(
    drive: DriveParameters,
    profile: Profile,
    duration: float | None,
    events: Iterable[Event],
    feedback: Feedback,
    estimator: Estimator | None,
) -> Schedule:
    """The sample of every event of ``profile`` and ``events``; checks that every feedback in
    force can be given by the estimator and the sensors present then."""
    Ts = drive.Ts
    n = _samples(Ts, profile, duration)
    all_events = tuple(profile.events) + tuple(events)
    for ev in all_events:
        if not isinstance(ev, SensorLoss | FeedbackSwitch | EstimateOffset):
            raise ConfigError(f"unknown event {ev!r}; allowed: SensorLoss, FeedbackSwitch, EstimateOffset")
    if estimator is None and any(isinstance(ev, EstimateOffset) for ev in all_events):
        raise ConfigError("EstimateOffset events need an estimator")
    lost_k = np.zeros(3, dtype=np.int64)
    lost_k[list(drive.sensors.phases)] = n + 1
    for ev in all_events:
        if isinstance(ev, SensorLoss):
            for s in ev.phases:
                lost_k[s] = min(lost_k[s], _event_sample(ev.t, Ts))
    switches = sorted(
        ((_event_sample(ev.t, Ts), ev.feedback) for ev in all_events if isinstance(ev, FeedbackSwitch)),
        key=lambda p: p[0],
    )
    offsets: dict[int, list[EstimateOffset]] = {}
    for ev in all_events:
        if isinstance(ev, EstimateOffset):
            offsets.setdefault(_event_sample(ev.t, Ts), []).append(ev)
    checkpoints = sorted({0, *(int(k) for k in lost_k if k < n), *(k for k, _ in switches if k < n)})
    for k0 in checkpoints:
        fb = feedback
        for ks, f in switches:
            if ks <= k0:
                fb = f
        sensed = [s for s in range(3) if k0 < lost_k[s]]
        _check_feedback(fb, sensed, drive.sensors.encoder, estimator, f"at t = {k0 * Ts:.6g} s")
    position = np.full(n, feedback.position == "estimator")
    current = np.full(n, feedback.current == "estimator")
    for ks, f in switches:  # in time order: a later switch overrides
        position[ks:] = f.position == "estimator"
        current[ks:] = f.current == "estimator"
    return Schedule(n, lost_k, position, current, offsets)


def _pack(drive: DriveParameters, profile: Profile, schedule: Schedule, seed: Any) -> Packed:
    """The records of the compiled loop for ``profile`` on ``drive`` (see :class:`Packed`).

    The controller's integrators start with the current PIs at zero (zero initial current, the
    decoupling holds the back-EMF) and the speed PI at the torque of the initial steady state
    (load and friction at ``omega0``); the command over ``[t_0, t_1)`` is the back-EMF
    ``P^T (0, omega0 psi_f)`` that keeps the initial (zero) current. ``seed`` gives the
    sensor noise, drawn last.
    """
    n, Ts, omega0, theta0 = schedule.n, drive.Ts, profile.initial_speed, profile.theta0
    dr = np.zeros(1, dtype=DRIVE_DTYPE)
    dr["pl"] = pack_plant(drive, profile.speed is not None)
    dr["se"] = pack_sensors(drive.sensors, drive.motor.n_p)
    dr["cp"] = pack_control(drive, profile.mode)
    st = np.zeros(1, dtype=LOOP_DTYPE)
    st["x"] = initial_state(drive, (0.0, 0.0), omega0, theta0)
    st["ps"] = initial_switching_state(drive.inverter, trace=False)
    if profile.mode == "speed":
        w_m0 = omega0 / drive.motor.n_p
        cp0 = dr["cp"][0]
        T_0 = (cp0["Kp_w"] - cp0["Kt_w"]) * w_m0 + float(profile.load(0.0)) + drive.mechanics.B * w_m0
        st["x_c"][0, X_W] = T_0
    th_mid = theta0 + (0.5 * omega0 * Ts if drive.control.delay_compensation else 0.0)
    st["v_ab"] = np.multiply(inverse_park(th_mid, 0.0, omega0), drive.controller_motor.psi_f)
    st["theta_enc"] = encoder_angle(dr["se"][0], theta0 - omega0 * Ts)
    t_eval = np.arange(n) * Ts + 1e-9 * Ts
    inputs = np.zeros(n, dtype=SAMPLE_DTYPE)
    ref = inputs["ref"]
    ref[:, REF_OMEGA] = profile.speed_ref(t_eval)
    ref[:, REF_T] = profile.torque_ref(t_eval)
    ref[:, REF_ID] = profile.i_d_ref(t_eval)
    ref[:, REF_IQ] = profile.i_q_ref(t_eval)
    inputs["sensed"] = np.arange(n)[:, None] < schedule.lost_k
    speed_t, speed_y = (np.zeros(1), np.zeros(1)) if profile.speed is None else profile.speed.arrays()
    tables = (pack_table(*profile.load.arrays()), pack_table(speed_t, speed_y))
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    inputs["noise"] = rng.standard_normal((n, 3))
    return Packed(dr, st, inputs, tables, np.zeros((n, N_COL)))


def _feedback(
    k: int, est: Estimate, trace: EstimatorTrace, row: np.ndarray, schedule: Schedule
) -> tuple[float, float, float, float]:
    """The controller's feedback ``(theta, omega, i_alpha, i_beta)`` at sample ``k``: from the
    estimate or the sensors (``row``) as scheduled; raises :class:`MheDriveError` if not finite."""
    if schedule.position_estimated[k]:
        th, w = est.theta, est.omega
    else:
        th, w = row[C_THM], row[C_WM]
    if schedule.current_estimated[k]:
        i_a, i_b = trace.i_ab_hat[k]
    else:
        i_a, i_b = sensed_i_ab(row)
    if not all(math.isfinite(v) for v in (th, w, i_a, i_b)):
        raise MheDriveError(
            f"non-finite feedback at k = {k} (theta {th!r}, omega {w!r}, i_ab ({i_a!r}, {i_b!r})); "
            "an estimator must return finite values for what it provides"
        )
    return float(th), float(w), float(i_a), float(i_b)


def _run_estimator(
    estimator: Estimator, p: Packed, schedule: Schedule, Ts: float, start: tuple[float, float]
) -> EstimatorTrace:
    """The sample loop with ``estimator``, reset first to ``start = (theta0, omega0)``: measure,
    apply the scheduled resets, step the estimator, then control and integrate."""
    trace = EstimatorTrace(schedule.n)
    estimator.reset(*start)
    v_cmd = p.st["v_ab"][0]  # a view: the command in force, updated by act_sample
    v_prev = np.zeros(2)
    for k in range(schedule.n):
        row = p.rec[k]
        measure_sample(k, p.dr, p.st, p.inputs, p.tables, p.rec)
        for ev in schedule.offsets.get(k, ()):
            estimator.reset(row[C_THETA] + ev.d_theta, row[C_OMEGA] + ev.d_omega)
        meas = Measurement(
            k=k,
            t=row[C_T],
            Ts=Ts,
            i_abc=row[C_IAM : C_ICM + 1].copy(),
            v_ab_prev=v_prev.copy(),
            v_ab=v_cmd.copy(),
            theta=float(row[C_THM]),
            omega=float(row[C_WM]),
        )
        est = estimator.step(meas)
        trace.record(k, est)
        fb = _feedback(k, est, trace, row, schedule)
        v_prev[:] = v_cmd
        act_sample(k, p.dr, p.st, p.inputs, p.tables, fb, p.rec)
    return trace


def _assemble(
    rec: np.ndarray,
    schedule: Schedule,
    trace: EstimatorTrace,
    drive: DriveParameters,
    profile: Profile,
    seed: Any,
) -> SimulationResult:
    """The :class:`SimulationResult` of the loop's record ``rec`` (by :data:`COLUMNS`), the
    feedback sources of ``schedule`` and the estimator's ``trace``."""
    result: dict[str, Any] = {name: rec[:, col].copy() for name, col in COLUMNS.items()}
    result.update(trace.arrays())
    return SimulationResult(
        **result,
        fb_position_estimated=schedule.position_estimated,
        fb_current_estimated=schedule.current_estimated,
        info=trace.info,
        Ts=drive.Ts,
        drive=drive.name,
        profile=profile.name,
        seed=seed if isinstance(seed, int) else -1,
    )


def simulate(
    drive: DriveParameters,
    profile: Profile,
    *,
    duration: float | None = None,
    estimator: Estimator | None = None,
    feedback: Feedback = Feedback.SENSORS,
    seed: int | np.random.Generator = 0,
    events: Iterable[Event] = (),
) -> SimulationResult:
    """Run ``profile`` on ``drive`` and return every signal per sample.

    Parameters
    ----------
    drive : DriveParameters
        The drive (e.g. :func:`mhe_drive.drive.sets.drive_parameters` ``("preindl2020")``).
    profile : Profile
        References, load or imposed speed, initial state and the profile's own events.
    duration : float, optional
        Run length [s]; default ``profile.duration``. ``n = round(duration / Ts)`` samples.
    estimator : Estimator, optional
        Reset to the true initial angle and speed, then stepped once per sample; fed back
        according to ``feedback`` or run alongside (``Feedback.SENSORS``).
    feedback : Feedback
        Initial feedback sources; :class:`FeedbackSwitch` events change them.
    seed : int or numpy.random.Generator
        Sensor noise source (``numpy.random.default_rng(seed)`` for an int).
    events : iterable of SensorLoss, FeedbackSwitch, EstimateOffset
        Added to ``profile.events``.
    """
    _check_arguments(drive, profile, feedback, estimator)
    schedule = _schedule(drive, profile, duration, events, feedback, estimator)
    packed = _pack(drive, profile, schedule, seed)
    if estimator is None:
        run_sensor_loop(packed.dr, packed.st, packed.inputs, packed.tables, packed.rec)
        trace = EstimatorTrace(schedule.n)
    else:
        start = (profile.theta0, profile.initial_speed)
        compiled = run_compiled(estimator, packed, schedule, drive.Ts, start)
        trace = _run_estimator(estimator, packed, schedule, drive.Ts, start) if compiled is None else compiled
    return _assemble(packed.rec, schedule, trace, drive, profile, seed)

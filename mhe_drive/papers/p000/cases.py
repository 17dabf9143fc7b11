r"""Paper 000 (Eull & Preindl): the one-phase-current-sensor virtual-flux observer.

Drive ``eull2020`` (Ts = 50 us, V_dc = 700 V, averaged inverter with 0.3 us dead time,
0.05 A current-sensor noise, ideal encoder). The observer (``estimator``: ``virtual-flux``,
000 eq. 18-23, or the ``linear-observer`` of its ref. [13], with the case's
``estimator_options``) runs with the position sensor and the current sensor of one phase
(``phase``); the field-oriented controller takes its currents from the observer
(``Feedback.CURRENT_OBSERVER``) unless a case says otherwise. The observer's model may carry
the Table I parameter errors (``R -100 %, L_d +20 %, L_q +40 %, psi +10 %``) or the Table II
cases (``param_case``); the plant and the controller keep the nominal parameters. The case
derives two of the observer's options: ``phase`` (the sensed phase) and, with
``dead_time_comp``, ``inverter_dv`` and ``inverter_band`` (the drive's inverter error,
``(T_i / T_sw) V_dc + V_on`` and its current band). Every simulating kind takes ``inverter``,
the drive's inverter field overrides (:mod:`mhe_drive.papers.inverter`; e.g. the switching
model).

Case kinds:

- ``identifiability`` -- 000 Theorem 1, Corollary 1, Theorem 5, Figs. 3-4
  (:mod:`mhe_drive.papers.p000.identifiability`).
- ``torque_step`` -- Fig. 5: ``i_q`` 0 -> 10 A at 1400 rpm (imposed), after a settling time
  at zero current in which the offset compensation converges.
- ``speed_step`` -- Fig. 7: speed control 600 -> 800 rpm, free mechanics, no load.
- ``low_speed`` -- Fig. 6: ``i_q = 10 A`` at 20 rpm (imposed).
- ``ripple`` -- Table II: steady-state RMS current ripple at 1400 rpm and 10 A for the
  parameter cases (:func:`mhe_drive.papers.p000.measures.ripple`, of the sampled currents);
  ``ripple_continuous`` the same RMS of the continuous current, PWM ripple included on the
  switching inverter (:func:`mhe_drive.papers.p000.measures.continuous_ripple`).
- ``sensor_loss`` -- the drive keeps three sensors and runs the observer alongside; at
  ``t_loss`` two sensors fail and the controller switches to the observer's currents.

Newton step (000 eq. 22-23): ``x+ = x + gamma dx`` until ``||dx||^2 / ||x||^2 < eps``; the
paper's setting is ``gamma = 1 / lambda_max(H)`` (``"1/lambda_max"``) and ``eps = 0.1``,
stated in the experiment files' ``estimator_options``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from mhe_drive.drive.events import Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.profiles import Profile, Table, rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.papers.inverter import inverter_param, with_inverter
from mhe_drive.papers.options import build_estimator, estimator_params
from mhe_drive.papers.p000 import figures
from mhe_drive.papers.p000.identifiability import PARAMETERS as IDENTIFIABILITY
from mhe_drive.papers.p000.identifiability import PHASE_NAMES, run_identifiability
from mhe_drive.papers.p000.measures import (
    common_metrics,
    continuous_ripple,
    estimated_dq,
    recovery_time,
    samples_between,
    settling_samples,
    stable,
    trace_series,
)
from mhe_drive.papers.p000.reference import DRIVE, OBSERVERS, PARAM_CASES, observer_motor
from mhe_drive.signals import rms_norm
from mhe_drive.simulate import SimulationResult, simulate


def _drive(phases: tuple[int, ...], inverter: Mapping[str, Any]) -> DriveParameters:
    """The drive set with the sensed ``phases`` and the case's ``inverter`` overrides."""
    d = with_inverter(drive_parameters(DRIVE), inverter)
    return replace(d, sensors=replace(d.sensors, phases=phases))


def derived_options(drive: DriveParameters, p: Mapping[str, Any]) -> dict[str, Any]:
    """The observer's options the case derives: ``phase``; with ``dead_time_comp`` the
    inverter's voltage error ``inverter_dv`` [V] and its band ``inverter_band`` [A]."""
    options: dict[str, Any] = {"phase": p["phase"]}
    if p["dead_time_comp"]:
        options.update(inverter_dv=drive.inverter.dv, inverter_band=drive.inverter.i_band)
    return options


def _observer(drive: DriveParameters, p: Mapping[str, Any]) -> Estimator:
    motor = observer_motor(drive.motor, p["param_case"])
    return build_estimator(p["estimator"], motor, drive.Ts, derived_options(drive, p), p["estimator_options"])


def _check(p: Mapping[str, Any]) -> None:
    """Build the case's observer once, so a bad option combination is a ConfigError before
    anything runs (e.g. a ``gamma`` string other than the rule's name)."""
    _observer(_drive((PHASE_NAMES.index(p["phase"]),), p["inverter"]), p)


def _check_sensor_loss(p: Mapping[str, Any]) -> None:
    """:func:`_check`, and ``lost`` leaves exactly the observer's phase."""
    kept = [c for c in PHASE_NAMES if c not in p["lost"]]
    if kept != [p["phase"]]:
        raise ConfigError(f"lost = {p['lost']!r} must leave exactly the observer's phase {p['phase']!r}")
    _check(p)


def _imposed_profile(name: str, rpm: float, i_q: Table, duration: float) -> Profile:
    n_p = drive_parameters(DRIVE).motor.n_p
    return Profile(
        name=name,
        description=f"paper 000: i_q profile at {rpm} rpm imposed",
        drive=DRIVE,
        duration=duration,
        mode="current",
        i_q_ref=i_q,
        speed=Table.constant(rpm_to_omega(rpm, n_p)),
    )


def _on_observer(
    drive: DriveParameters, profile: Profile, p: Mapping[str, Any], seed: int
) -> SimulationResult:
    """A run with the controller on the observer's currents."""
    return simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.CURRENT_OBSERVER, seed=seed
    )


def run_torque_step(
    *, seed: int, settle: float, after: float, speed_rpm: float, i_q_step: float, **p: Any
) -> CaseResult:
    """``i_q`` 0 -> ``i_q_step`` at ``settle`` [s] at ``speed_rpm`` imposed, currents from the
    observer: overshoot, 10-90 % rise time and 5 % settling time [samples] of ``i_q``."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),), p["inverter"])
    t_step = settle
    profile = _imposed_profile(
        "paper000-torque-step", speed_rpm, Table.steps(0.0, [(t_step, i_q_step)]), t_step + after
    )
    res = _on_observer(drive, profile, p, seed)
    ss = samples_between(res, t_step + 0.5 * after, t_step + after)
    metrics = common_metrics(res, ss)
    k0 = int(round(t_step / res.Ts))
    i_q = res.i_dq[k0:, 1]
    t = res.t[k0:] - t_step
    band = 0.05 * i_q_step
    outside = np.flatnonzero(np.abs(i_q - i_q_step) > band)
    metrics.update(
        stable=stable(res, ss, drive.control.i_max),
        overshoot_pct=float(100.0 * (np.max(i_q) - i_q_step) / i_q_step),
        rise_time_samples=float(np.argmax(i_q >= 0.9 * i_q_step) - np.argmax(i_q >= 0.1 * i_q_step)),
        settling_time_samples=settling_samples(outside, t.size),
        settled=float(outside.size == 0 or outside[-1] + 1 < t.size),
    )
    transient = slice(k0, k0 + int(round(0.01 / res.Ts)))
    metrics["est_err_transient_max"] = float(
        np.max(np.linalg.norm(estimated_dq(res)[transient] - res.i_dq[transient], axis=1))
    )
    return CaseResult(metrics, trace_series(res))


def run_speed_step(
    *, seed: int, settle: float, after: float, rpm_from: float, rpm_to: float, **p: Any
) -> CaseResult:
    """Speed control ``rpm_from`` -> ``rpm_to`` at ``settle`` [s], no load, currents from the
    observer: speed overshoot [% of the step], 2 % settling time [samples], final error [rpm]."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),), p["inverter"])
    n_p = drive.motor.n_p
    w0, w1 = rpm_to_omega(rpm_from, n_p), rpm_to_omega(rpm_to, n_p)
    profile = Profile(
        name="paper000-speed-step",
        description=f"paper 000 Fig. 7: speed {rpm_from} -> {rpm_to} rpm",
        drive=DRIVE,
        duration=settle + after,
        mode="speed",
        speed_ref=Table.steps(w0, [(settle, w1)]),
        omega0=w0,
    )
    res = _on_observer(drive, profile, p, seed)
    ss = samples_between(res, settle + 0.75 * after, settle + after)
    metrics = common_metrics(res, ss)
    k0 = int(round(settle / res.Ts))
    rpm = res.omega[k0:] * 60.0 / (2.0 * math.pi * n_p)
    step = rpm_to - rpm_from
    outside = np.flatnonzero(np.abs(rpm - rpm_to) > 0.02 * abs(step))
    speed_ok = abs(float(rpm[-int(0.25 * after / res.Ts) :].mean()) - rpm_to) <= 0.05 * abs(step)
    bounded = bool(np.all(np.linalg.norm(res.i_dq, axis=1) <= 2.0 * drive.control.i_max))
    metrics.update(
        stable=float(speed_ok and bounded),
        speed_overshoot_pct=float(100.0 * (np.max(rpm) - rpm_to) / step),
        speed_settling_time_samples=settling_samples(outside, rpm.size),
        settled=float(outside.size == 0 or outside[-1] + 1 < rpm.size),
        final_speed_err_rpm=float(rpm[-int(0.25 * after / res.Ts) :].mean() - rpm_to),
    )
    return CaseResult(metrics, trace_series(res))


def run_low_speed(*, seed: int, duration: float, speed_rpm: float, i_q: float, **p: Any) -> CaseResult:
    """``i_q`` constant at ``speed_rpm`` imposed (000 Fig. 6), currents from the observer."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),), p["inverter"])
    profile = _imposed_profile("paper000-low-speed", speed_rpm, Table.constant(i_q), duration)
    res = _on_observer(drive, profile, p, seed)
    ss = samples_between(res, 0.25 * duration, duration)
    metrics = common_metrics(res, ss)
    metrics["stable"] = stable(res, ss, drive.control.i_max)
    return CaseResult(metrics, trace_series(res))


def ripple_run(
    *, seed: int, settle: float, window: float, speed_rpm: float, i_q: float, **p: Any
) -> tuple[DriveParameters, SimulationResult]:
    """The drive and the closed-loop run of a ``ripple`` case (its validated parameters):
    ``i_q`` at ``speed_rpm`` imposed for ``settle + window`` [s], currents from the observer."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),), p["inverter"])
    profile = _imposed_profile("paper000-ripple", speed_rpm, Table.constant(i_q), settle + window)
    return drive, _on_observer(drive, profile, p, seed)


def run_ripple(
    *, seed: int, settle: float, window: float, speed_rpm: float, i_q: float, **p: Any
) -> CaseResult:
    """Steady-state RMS current ripple at ``speed_rpm`` and ``i_q`` (000 Table II)."""
    drive, res = ripple_run(seed=seed, settle=settle, window=window, speed_rpm=speed_rpm, i_q=i_q, **p)
    ss = samples_between(res, settle, settle + window)
    metrics = common_metrics(res, ss)
    metrics["stable"] = stable(res, ss, drive.control.i_max)
    metrics["ripple_continuous"] = continuous_ripple(res, ss)
    return CaseResult(metrics, trace_series(res))


def run_sensor_loss(
    *, seed: int, t_loss: float, after: float, speed_rpm: float, i_q: float, lost: str, **p: Any
) -> CaseResult:
    """Three sensors and the observer alongside; at ``t_loss`` the phases ``lost`` fail and the
    controller switches to the observer's currents without stopping: control-error ripple
    before and after, recovery time to within twice the steady ripple (1 ms rolling RMS)."""
    lost_idx = tuple(PHASE_NAMES.index(c) for c in lost)
    drive = _drive((0, 1, 2), p["inverter"])
    profile = _imposed_profile("paper000-sensor-loss", speed_rpm, Table.constant(i_q), t_loss + after)
    events = (SensorLoss(t_loss, lost_idx), FeedbackSwitch(t_loss, Feedback.CURRENT_OBSERVER))
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.SENSORS, seed=seed, events=events
    )
    k0 = int(round(t_loss / res.Ts))
    ctrl = res.i_dq - res.i_dq_ref
    before = samples_between(res, t_loss - min(0.02, 0.5 * t_loss), t_loss)
    steady = samples_between(res, t_loss + 0.5 * after, t_loss + after)
    ripple_after = rms_norm(ctrl[steady])
    rolling_window = max(1, int(round(1e-3 / res.Ts)))
    recovery = recovery_time(ctrl[k0:], res.Ts, 2.0 * ripple_after, rolling_window)
    metrics = common_metrics(res, steady)
    metrics.update(
        ripple_before=rms_norm(ctrl[before]),
        ripple_after=ripple_after,
        est_err_before=rms_norm((estimated_dq(res) - res.i_dq)[before]),
        recovery_ms=min(1e3 * recovery, 1e3 * after),
        recovered=float(math.isfinite(recovery)),
        ctrl_err_max_after=float(np.max(np.linalg.norm(ctrl[k0:], axis=1))),
        i_q_mean_after=float(res.i_dq[steady, 1].mean()),
        stable=stable(res, steady, drive.control.i_max),
    )
    # the 5 ms criterion on fixed windows: RMS over 5-10 ms after the switch against the steady
    # ripple, and how far the 1 ms rolling RMS strays above that ripple in steady state alone
    # (where recovery_ms picks up noise excursions that have nothing to do with the switch)
    late = samples_between(res, t_loss + 5e-3, t_loss + 10e-3)
    sq = np.sum(ctrl[steady] ** 2, axis=1)
    rolling = np.sqrt(np.convolve(sq, np.ones(rolling_window) / rolling_window, mode="valid"))
    metrics.update(
        err_rms_0_5ms=rms_norm(ctrl[samples_between(res, t_loss, t_loss + 5e-3)]),
        err_rms_5_10ms=rms_norm(ctrl[late]),
        ratio_5_10ms=rms_norm(ctrl[late]) / ripple_after,
        rolling_peak_steady_ratio=float(np.max(rolling)) / ripple_after,
    )
    return CaseResult(metrics, trace_series(res))


def _observer_params(**extra: Param) -> dict[str, Param]:
    """Parameters of the observer every simulation kind shares, then the kind's own."""
    params = {
        **estimator_params(OBSERVERS),
        "param_case": Param(
            (str,), "nominal", "observer parameter case (000 Table I/II)", tuple(PARAM_CASES)
        ),
        "phase": Param((str,), "a", "the phase whose current sensor is kept", PHASE_NAMES),
        "dead_time_comp": Param(
            (bool,), False, "the observer adds the inverter's dead-time voltage error (inverter_dv)"
        ),
        **inverter_param(),
    }
    params.update(extra)
    return params


def _kind(run: Any, doc: str, figure: Any, check: Any = _check, **extra: Param) -> CaseKind:
    return CaseKind(
        run=run, parameters=_observer_params(**extra), doc=doc, check=check, figures=tuple(figure)
    )


_SPEED = {"speed_rpm": Param((float,), 1400.0, "imposed speed [rpm]", low=0.0, high=3000.0)}
_I_Q = {"i_q": Param((float,), 10.0, "i_q reference [A]", low=0.0, high=10.0)}

CASE_KINDS: dict[str, CaseKind] = {
    "identifiability": CaseKind(
        run=run_identifiability,
        parameters=IDENTIFIABILITY,
        doc="000 Theorem 1, Corollary 1, Theorem 5, Figs. 3-4: det J_h, its zeros and conditioning, det H",
        figures=(figures.figure_det_jacobian, figures.figure_det_hessian),
    ),
    "torque_step": _kind(
        run_torque_step,
        "000 Fig. 5: torque step i_q 0 -> 10 A at 1400 rpm, FOC on the observer's currents",
        [figures.figure_torque_step],
        settle=Param((float,), 0.1, "time at zero current before the step [s]", low=1e-3),
        after=Param((float,), 0.05, "simulated time after the step [s]", low=1e-3),
        **_SPEED,
        i_q_step=Param((float,), 10.0, "i_q after the step [A]", low=0.1, high=10.0),
    ),
    "speed_step": _kind(
        run_speed_step,
        "000 Fig. 7: speed step 600 -> 800 rpm, speed PI and FOC on the observer's currents",
        [figures.figure_speed_step],
        settle=Param((float,), 0.1, "time at the first speed before the step [s]", low=1e-3),
        after=Param((float,), 0.1, "simulated time after the step [s]", low=1e-3),
        rpm_from=Param((float,), 600.0, "initial speed [rpm]", low=0.0, high=3000.0),
        rpm_to=Param((float,), 800.0, "speed after the step [rpm]", low=0.0, high=3000.0),
    ),
    "low_speed": _kind(
        run_low_speed,
        "000 Fig. 6: i_q = 10 A at 20 rpm (about 1 % of rated speed), FOC on the observer's currents",
        [figures.figure_low_speed],
        duration=Param(
            (float,), 0.6, "simulated time [s] (0.6 s: one electrical period at 20 rpm)", low=1e-3
        ),
        speed_rpm=Param((float,), 20.0, "imposed speed [rpm]", low=0.0, high=3000.0),
        **_I_Q,
    ),
    "ripple": _kind(
        run_ripple,
        "000 Table II: steady-state RMS current ripple at 1400 rpm for the parameter cases",
        [figures.figure_table_ii, figures.figure_rho_sweep],
        settle=Param((float,), 0.15, "settling time before the ripple window [s]", low=0.0),
        window=Param((float,), 0.05, "ripple window [s]", low=1e-3),
        **_SPEED,
        **_I_Q,
    ),
    "sensor_loss": _kind(
        run_sensor_loss,
        "sensor-fault drive: two of three current sensors fail, FOC switches to the observer",
        [figures.figure_sensor_loss],
        _check_sensor_loss,
        t_loss=Param((float,), 0.1, "time of the sensor loss and the feedback switch [s]", low=1e-3),
        after=Param((float,), 0.05, "simulated time after the loss [s]", low=5e-3),
        **_SPEED,
        **_I_Q,
        lost=Param((str,), "bc", "the phases whose sensors fail", ("ab", "ac", "bc")),
    ),
}

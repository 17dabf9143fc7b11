r"""Paper 002 (Preindl): direct position/speed estimation with selective and output filters.

Case kinds (drive ``preindl2020``, ``Ts = 50 us``, rotating 5 kHz injection of 120 V at
standstill, zero at 15 % of rated speed, in the controller):

- ``speed_control`` -- Fig. 5: the speed/load profile ``preindl2020-speed``, sensorless (the
  controller's angle and speed come from the estimator), any output filter and ``rho_min``.
- ``convergence`` -- Fig. 6: the estimator is set to a 10 % position error at 1 ms, a 10 %
  speed error at 2 ms and both at 3 ms; rise times and practical bandwidth ``0.34 / t_r``.
- ``triangle`` -- Fig. 7: an imposed zero-mean 1 kHz triangular speed of +-0.1 pu at standstill.
- ``rho_sweep`` -- Fig. 8: errors at standstill against the selective filter's ``rho_min``.
- ``fir_sweep`` -- Fig. 9: errors at standstill and practical bandwidth against the FIR ``N``.

Every kind runs the ``direct`` estimator with the case's ``estimator_options``; the case
derives from the drive the speed normalization ``omega_base`` (the rated electrical speed
``Omega``) and, by ``compensation``, the estimator's ``compensate_resistance`` and
``inverter_drop`` (the drive's ``(T_i / T_sw) V_dc + V_on``). Error measures and the rise
time: :mod:`mhe_drive.papers.p002.measures`. ``inverter`` replaces fields of the drive's
inverter (:mod:`mhe_drive.papers.inverter`; e.g. the switching model).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any, cast

import numpy as np

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.profiles import Profile, Table, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.direct import DirectEstimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.papers.inverter import inverter_param, with_inverter
from mhe_drive.papers.options import build_estimator, estimator_params
from mhe_drive.papers.p002 import figures
from mhe_drive.papers.p002.measures import (
    RESPONSE_WINDOW,
    error_metrics,
    practical_bandwidth_khz,
    rise_after,
    tone,
)
from mhe_drive.papers.p002.reference import DRIVE
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import SimulationResult, simulate

COMPENSATIONS = ("none", "resistance", "resistance+inverter")
FEEDBACKS = {"sensorless": Feedback.SENSORLESS, "sensor": Feedback.SENSORS}


class _Recorder:
    """Passes a :class:`DirectEstimator` to the simulator, keeps its per-sample diagnostics and
    injects estimation errors.

    ``injections`` maps a sample index to ``(d_theta, d_omega)``: after that sample's step the
    estimator's state (outputs, guess, output-filter state) is shifted by the error
    (:meth:`DirectEstimator.offset`) and the shifted outputs are returned, so the controller
    and the record see the full error at that sample (002 Fig. 6: "setting the estimator (and
    filters) to an erroneous estimate").
    """

    def __init__(
        self, est: DirectEstimator, injections: Mapping[int, tuple[float, float]] | None = None
    ) -> None:
        self.est = est
        self.provides = est.provides
        self.injections = dict(injections or {})
        self.rho: list[float] = []
        self.rejected: list[bool] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.est.reset(theta0, omega0)

    def step(self, meas: Measurement) -> Estimate:
        e = self.est.step(meas)
        self.rho.append(float(e.info.get("rho", math.nan)))
        self.rejected.append(bool(e.info.get("rejected", False)))
        if meas.k in self.injections:
            theta, omega = self.est.offset(*self.injections[meas.k])
            e = replace(e, theta=theta, omega=omega)
        return e


def _drive(noise_std: float, inverter: Mapping[str, Any]) -> DriveParameters:
    """The drive set with ``noise_std`` [A] on every current sensor and the case's ``inverter``
    overrides."""
    d = with_inverter(drive_parameters(DRIVE), inverter)
    return replace(d, sensors=replace(d.sensors, noise_std=(noise_std,) * 3))


def derived_options(drive: DriveParameters, compensation: str) -> dict[str, Any]:
    """The ``direct`` options a case derives: ``omega_base`` the drive's rated electrical speed
    [rad/s]; ``compensate_resistance`` unless ``compensation = "none"``; ``inverter_drop`` the
    inverter's ``dv`` [V] for ``"resistance+inverter"``, else 0."""
    return {
        "omega_base": drive.rated.omega(drive.motor.n_p),
        "compensate_resistance": compensation != "none",
        "inverter_drop": drive.inverter.dv if compensation == "resistance+inverter" else 0.0,
    }


def _estimator(drive: DriveParameters, p: Mapping[str, Any]) -> DirectEstimator:
    derived = derived_options(drive, p["compensation"])
    est = build_estimator("direct", drive.motor, drive.Ts, derived, p["estimator_options"])
    return cast(DirectEstimator, est)


def _check(p: Mapping[str, Any]) -> None:
    """Build the case's estimator once: a bad option is a ConfigError before anything runs."""
    _estimator(_drive(p["noise_std"], p["inverter"]), p)


def _run(
    drive: DriveParameters,
    profile: Profile,
    p: Mapping[str, Any],
    seed: int,
    injections: Mapping[int, tuple[float, float]] | None = None,
    **kw: Any,
) -> tuple[SimulationResult, _Recorder]:
    rec = _Recorder(_estimator(drive, p), injections)
    res = simulate(drive, profile, estimator=rec, feedback=FEEDBACKS[p["feedback"]], seed=seed, **kw)
    return res, rec


def _errors(res: SimulationResult) -> tuple[np.ndarray, np.ndarray]:
    """Angle error wrapped to [-pi, pi) [rad] and speed error [rad/s]."""
    e_theta = wrap_to_pi(res.theta_hat - res.theta)
    return e_theta, res.omega_hat - res.omega


def _diagnostics(res: SimulationResult, rec: _Recorder) -> dict[str, float]:
    rho = np.asarray(rec.rho)
    return {
        "rho_mean": float(np.nanmean(rho)),
        "rejected_frac": float(np.mean(rec.rejected)),
        "flagged_frac": float(np.mean(~res.ok)),
        "solve_time_median_us": 1e6 * float(np.median(res.solve_time[1:])),
    }


def _responses(
    drive: DriveParameters,
    profile: Profile,
    p: Mapping[str, Any],
    seed: int,
    injections: Mapping[int, tuple[float, float]],
) -> tuple[SimulationResult, SimulationResult, _Recorder, np.ndarray, np.ndarray]:
    """Runs with and without the injected errors; the differences of their errors (angle, speed)."""
    base = replace(profile, events=())
    ref, rec_ref = _run(drive, base, p, seed)
    hit, _ = _run(drive, base, p, seed, injections)
    e_ref, w_ref = _errors(ref)
    e_hit, w_hit = _errors(hit)
    d_theta = wrap_to_pi(e_hit - e_ref)
    return ref, hit, rec_ref, d_theta, w_hit - w_ref


def _error_series(res: SimulationResult, rec: _Recorder) -> dict[str, np.ndarray]:
    e_theta, e_omega = _errors(res)
    return {
        "t": res.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "rho": np.asarray(rec.rho),
        "ok": res.ok,
    }


# -- Fig. 5: speed control ------------------------------------------------------------------


def run_speed_control(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """Closed-loop speed control of the Fig. 5 profile with the estimator in the loop."""
    drive = _drive(p["noise_std"], p["inverter"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, get_profile("preindl2020-speed"), p, seed, duration=duration)
    e_theta, e_omega = _errors(res)
    metrics = error_metrics(e_theta[1:], e_omega[1:], Omega)
    low = np.abs(res.omega[1:]) < 0.15 * Omega  # where the injection is on
    if low.any():
        metrics.update(error_metrics(e_theta[1:][low], e_omega[1:][low], Omega, prefix="lowspeed_"))
    tail = res.t >= res.t[-1] - 0.01
    speed_track = np.abs(res.omega[tail] - res.omega_ref[tail]).max() / Omega
    metrics["final_speed_err_pct"] = 100.0 * float(speed_track)
    metrics["stable"] = float(np.max(np.abs(e_theta)) < math.pi / 2)
    metrics.update(_diagnostics(res, rec))
    series = _error_series(res, rec)
    series.update(
        omega=res.omega,
        omega_hat=res.omega_hat,
        omega_ref=res.omega_ref,
        theta=res.theta,
        theta_hat=res.theta_hat,
        i_q=res.i_dq[:, 1],
        i_q_ref=res.i_dq_ref[:, 1],
        solve_time=res.solve_time,
    )
    return CaseResult(metrics, series)


# -- Fig. 6: convergence from injected errors ----------------------------------------------


def run_convergence(*, seed: int, speed_pu: float, error_pct: float, **p: Any) -> CaseResult:
    """10 % position error at 1 ms, 10 % speed error at 2 ms, both at 3 ms (002 Fig. 6)."""
    drive = _drive(p["noise_std"], p["inverter"])
    Omega = drive.rated.omega(drive.motor.n_p)
    profile = replace(
        get_profile("preindl2020-convergence"),
        speed_ref=Table.constant(speed_pu * Omega),
        omega0=speed_pu * Omega,
        duration=4e-3,
    )
    d_theta, d_omega = error_pct / 100.0 * math.pi, error_pct / 100.0 * Omega
    k = [int(round(t / drive.Ts)) for t in (1e-3, 2e-3, 3e-3)]
    injections = {k[0]: (d_theta, 0.0), k[1]: (0.0, d_omega), k[2]: (d_theta, d_omega)}
    ref, hit, rec, r_theta, r_omega = _responses(drive, profile, p, seed, injections)
    metrics = {
        "rise_theta_samples": rise_after(r_theta, k[0]),
        "rise_omega_samples": rise_after(r_omega, k[1]),
        "rise_both_theta_samples": rise_after(r_theta, k[2]),
        "rise_both_omega_samples": rise_after(r_omega, k[2]),
    }
    for name in list(metrics):
        metrics[name.replace("rise_", "pbw_").replace("_samples", "_khz")] = practical_bandwidth_khz(
            metrics[name], drive.Ts
        )
    e_theta, e_omega = _errors(hit)
    series = {
        "t": hit.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "theta_response": r_theta / d_theta,
        "omega_response": r_omega / d_omega,
        "omega": hit.omega,
        "omega_hat": hit.omega_hat,
        "i_q": hit.i_dq[:, 1],
        "ok": hit.ok,
    }
    return CaseResult(metrics, series)


# -- Fig. 7: 1 kHz triangular speed at standstill -----------------------------------------


def run_triangle(
    *, seed: int, duration: float, amplitude_pu: float, frequency: float, **p: Any
) -> CaseResult:
    """Imposed zero-mean triangular speed at standstill (002 Fig. 7), estimator in the loop;
    gain and phase of the estimated speed's fundamental over the true one's."""
    drive = _drive(p["noise_std"], p["inverter"])
    Omega = drive.rated.omega(drive.motor.n_p)
    profile = replace(
        get_profile("preindl2020-triangle"),
        speed=Table.triangle(amplitude_pu * Omega, frequency, duration),
        duration=duration,
    )
    res, rec = _run(drive, profile, p, seed)
    e_theta, e_omega = _errors(res)
    metrics = error_metrics(e_theta[1:], e_omega[1:], Omega)
    settle = res.t >= 1.0 / frequency  # skip the first period (filter start-up)
    true = tone(res.omega[settle], res.t[settle], frequency)
    est = tone(res.omega_hat[settle], res.t[settle], frequency)
    ratio = est / true
    metrics["gain_fundamental"] = abs(ratio)
    metrics["phase_fundamental_deg"] = math.degrees(math.atan2(ratio.imag, ratio.real))
    metrics.update(_diagnostics(res, rec))
    series = _error_series(res, rec)
    series.update(omega=res.omega, omega_hat=res.omega_hat, theta=res.theta, theta_hat=res.theta_hat)
    return CaseResult(metrics, series)


# -- Figs. 8 and 9: standstill sweeps ------------------------------------------------------


def _standstill(duration: float) -> Profile:
    return replace(get_profile("preindl2020-standstill"), duration=duration)


def run_rho_sweep(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """Errors at standstill with the selective filter at ``rho_min`` (002 Fig. 8)."""
    drive = _drive(p["noise_std"], p["inverter"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, _standstill(duration), p, seed)
    e_theta, e_omega = _errors(res)
    metrics = error_metrics(e_theta[1:], e_omega[1:], Omega)
    metrics.update(_diagnostics(res, rec))
    return CaseResult(metrics, _error_series(res, rec))


def run_fir_sweep(
    *, seed: int, duration: float, error_pct: float, pbw_speed_pu: float, **p: Any
) -> CaseResult:
    """Errors at standstill and practical bandwidth of the FIR filter (002 Fig. 9).

    The errors come from a standstill run of ``duration`` with the chosen feedback. The
    bandwidth comes from a pair of short runs at the speed reference ``pbw_speed_pu`` (0: at
    standstill, as the paper) with the estimator alongside (sensor feedback, so that the
    plant is the same in both and the differential response is the filter's alone): a speed
    error injected at sample 60 and a position error 40 samples later.
    """
    drive = _drive(p["noise_std"], p["inverter"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, _standstill(duration), p, seed)
    e_theta, e_omega = _errors(res)
    metrics = error_metrics(e_theta[1:], e_omega[1:], Omega)
    k1 = 3 * RESPONSE_WINDOW
    k2 = k1 + 2 * RESPONSE_WINDOW
    d_theta, d_omega = error_pct / 100.0 * math.pi, error_pct / 100.0 * Omega
    injections = {k1: (0.0, d_omega), k2: (d_theta, 0.0)}
    W = pbw_speed_pu * Omega
    pair = replace(_standstill((k2 + 2 * RESPONSE_WINDOW) * drive.Ts), speed_ref=Table.constant(W), omega0=W)
    _, _, _, r_theta, r_omega = _responses(drive, pair, {**p, "feedback": "sensor"}, seed, injections)
    metrics["rise_omega_samples"] = rise_after(r_omega, k1)
    metrics["rise_theta_samples"] = rise_after(r_theta, k2)
    metrics["pbw_omega_khz"] = practical_bandwidth_khz(metrics["rise_omega_samples"], drive.Ts)
    metrics["pbw_theta_khz"] = practical_bandwidth_khz(metrics["rise_theta_samples"], drive.Ts)
    metrics.update(_diagnostics(res, rec))
    return CaseResult(metrics, _error_series(res, rec))


def _params(**extra: Param) -> dict[str, Param]:
    """The estimator and drive parameters every kind shares, then the kind's own."""
    common = {
        **estimator_params(("direct",)),
        "compensation": Param(
            (str,),
            "resistance",
            "voltage drops the estimator compensates (sets compensate_resistance, inverter_drop)",
            choices=COMPENSATIONS,
        ),
        "noise_std": Param(
            (float,), 0.05, "current-sensor noise std per phase [A] (drive set: 0.05)", low=0.0
        ),
        "feedback": Param(
            (str,), "sensorless", "controller feedback: estimator or sensors", choices=tuple(FEEDBACKS)
        ),
        **inverter_param(),
    }
    common.update(extra)
    return common


def _kind(run: Any, doc: str, figure: Any, **extra: Param) -> CaseKind:
    return CaseKind(run=run, parameters=_params(**extra), doc=doc, check=_check, figures=(figure,))


CASE_KINDS: dict[str, CaseKind] = {
    "speed_control": _kind(
        run_speed_control,
        "002 Fig. 5: sensorless speed control of the speed/load profile with the direct estimator",
        figures.figure_speed_control,
        duration=Param(
            (float,), 0.5, "simulated time [s] of the Fig. 5 profile (0.5 s: all of it)", low=1e-3
        ),
    ),
    "convergence": _kind(
        run_convergence,
        "002 Fig. 6: convergence from injected 10 % position/speed errors, rise time and pbw = 0.34/t_r",
        figures.figure_convergence,
        speed_pu=Param((float,), 0.5, "speed reference [pu of 1800 rpm]", low=-1.5, high=1.5),
        error_pct=Param(
            (float,), 10.0, "injected error [% of pi and of the rated speed]", low=0.1, high=50.0
        ),
    ),
    "triangle": _kind(
        run_triangle,
        "002 Fig. 7: imposed zero-mean 1 kHz triangular speed variation at standstill",
        figures.figure_triangle,
        duration=Param((float,), 5e-3, "simulated time [s]", low=2e-3),
        amplitude_pu=Param((float,), 0.1, "triangle amplitude [pu speed]", low=0.0, high=0.5),
        frequency=Param((float,), 1.0e3, "triangle frequency [Hz]", low=10.0, high=5e3),
    ),
    "rho_sweep": _kind(
        run_rho_sweep,
        "002 Fig. 8: errors at standstill against the selective filter's rho_min",
        figures.figure_rho_sweep,
        duration=Param((float,), 0.05, "simulated time at standstill [s]", low=1e-3),
    ),
    "fir_sweep": _kind(
        run_fir_sweep,
        "002 Fig. 9: errors at standstill and practical bandwidth against the FIR length N",
        figures.figure_fir_sweep,
        duration=Param((float,), 0.05, "simulated time at standstill for the error statistics [s]", low=2e-3),
        error_pct=Param((float,), 10.0, "injected error for the bandwidth [%]", low=0.1, high=50.0),
        pbw_speed_pu=Param(
            (float,), 0.0, "speed of the bandwidth runs [pu] (0: standstill)", low=-1.5, high=1.5
        ),
    ),
}

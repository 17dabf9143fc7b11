r"""Paper 002 (Preindl): direct position/speed estimation with selective and output filters.

Case kinds (drive ``preindl2020``, ``Ts = 50 us``, rotating 5 kHz injection of 120 V at
standstill, zero at 15 % of rated speed, in the controller):

- ``speed_control`` — Fig. 5: the speed/load profile ``preindl2020-speed``, sensorless (the
  controller's angle and speed come from the estimator), any output filter and ``rho_min``.
- ``convergence`` — Fig. 6: the estimator is set to a 10 % position error at 1 ms, a 10 %
  speed error at 2 ms and both at 3 ms; rise times and practical bandwidth ``0.34 / t_r``.
- ``triangle`` — Fig. 7: an imposed zero-mean 1 kHz triangular speed of +-0.1 pu at standstill.
- ``rho_sweep`` — Fig. 8: errors at standstill against the selective filter's ``rho_min``.
- ``fir_sweep`` — Fig. 9: errors at standstill and practical bandwidth against the FIR ``N``.

Errors are estimate minus truth, angle wrapped to ``[-pi, pi]``; in per cent they are relative
to the paper's normalization (``Theta = pi`` for the angle, the rated electrical speed
``Omega`` for the speed), ``_deg`` in electrical degrees.

Rise time (002 section IV-B, D): at the injection sample ``m = 0`` the estimator's state is
shifted by the error after its step, so the estimate carries the full error ``e_0``. The error
response ``e_m`` is the difference between that run and the same run (same seed, same sensor
noise) without the injection, so the noise cancels (exactly with sensor feedback, nearly in
closed loop, where the two plant trajectories differ a little). ``t_r = n_10 - p_90``
samples: ``n_10`` the first sample with ``|e_m| <= 0.1 |e_0|``, ``p_90`` the last sample
before it with ``|e_m| >= 0.9 |e_0|``; a one-sample correction counts one sample, as in the
paper (pbw 6.8 kHz at 20 kHz sampling).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from formulations.direct import HESSIANS
from mhe_drive.drive.events import Feedback
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.profiles import Profile, Table, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.direct import GUESSES, OUTPUT_FILTERS, DirectEstimator, make_estimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.figure_tools import (
    FigureFunction,
    new_figure,
    only_swept,
    only_with_metric,
    save_png,
    slug,
)
from mhe_drive.experiments.simulation import wrap_to_pi
from mhe_drive.simulate import SimulationResult, simulate

DRIVE = "preindl2020"
COMPENSATIONS = ("none", "resistance", "resistance+inverter")
FEEDBACKS = {"sensorless": Feedback.SENSORLESS, "sensor": Feedback.SENSORS}
RESPONSE_WINDOW = 20  #: samples after an injection in which the rise time is measured

#: paper 002's reported values (section IV-B, D)
PAPER_RISE_SAMPLES = {
    ("none", "theta"): 1,
    ("none", "omega"): 1,
    ("fir", "theta"): 8,
    ("fir", "omega"): 3,
    ("dual-pll", "theta"): 7,
    ("dual-pll", "omega"): 7,
}
PAPER_FIR_PBW_KHZ = {N: (6.8 if N <= 5 else 4.3 if N <= 8 else 2.3) for N in range(13)}


# -- shared machinery -----------------------------------------------------------------------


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


def _drive(noise_std: float) -> DriveParameters:
    d = drive_parameters(DRIVE)
    return replace(d, sensors=replace(d.sensors, noise_std=(noise_std,) * 3))


def _estimator(drive: DriveParameters, p: Mapping[str, Any]) -> DirectEstimator:
    inv = drive.inverter
    return make_estimator(
        drive.motor,
        drive.Ts,
        omega_base=drive.rated.omega(drive.motor.n_p),
        output_filter=p["output_filter"],
        guess=p["guess"],
        rho_min=p["rho_min"],
        fir_N=p["fir_N"],
        pll_bandwidth=p["pll_bandwidth"],
        theta_domain=p["theta_domain"],
        max_iter=p["max_iter"],
        hessian=p["hessian"],
        compensate_resistance=p["compensation"] != "none",
        inverter_drop=(inv.V_dc * inv.T_i / inv.T_sw + inv.V_on)
        if p["compensation"] == "resistance+inverter"
        else 0.0,
    )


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
    """Angle error wrapped to [-pi, pi] [rad] and speed error [rad/s]."""
    e_theta = wrap_to_pi(res.theta_hat - res.theta)
    return e_theta, res.omega_hat - res.omega


def _error_metrics(
    e_theta: np.ndarray, e_omega: np.ndarray, Omega: float, prefix: str = ""
) -> dict[str, float]:
    """Mean, worst-case and RMS errors in per cent of pi and of the rated speed, and in degrees."""
    out: dict[str, float] = {}
    for name, e, base in (("theta", e_theta, math.pi), ("omega", e_omega, Omega)):
        out[f"{prefix}{name}_err_mean_pct"] = 100.0 * float(np.mean(e)) / base
        out[f"{prefix}{name}_err_max_pct"] = 100.0 * float(np.max(np.abs(e))) / base
        out[f"{prefix}{name}_err_rms_pct"] = 100.0 * float(np.sqrt(np.mean(e * e))) / base
    out[f"{prefix}theta_err_rms_deg"] = math.degrees(float(np.sqrt(np.mean(e_theta**2))))
    out[f"{prefix}theta_err_max_deg"] = math.degrees(float(np.max(np.abs(e_theta))))
    return out


def _diagnostics(res: SimulationResult, rec: _Recorder) -> dict[str, float]:
    rho = np.asarray(rec.rho)
    return {
        "rho_mean": float(np.nanmean(rho)),
        "rejected_frac": float(np.mean(rec.rejected)),
        "flagged_frac": float(np.mean(~res.ok)),
        "solve_time_median_us": 1e6 * float(np.median(res.solve_time[1:])),
    }


def rise_time_samples(response: np.ndarray) -> float:
    """``t_r = n_10 - p_90`` [samples] of an error response ``e_m``, ``m = 0`` the injection sample.

    ``n_10``: first ``m`` with ``|e_m| <= 0.1 |e_0|``; ``p_90``: last ``m < n_10`` with
    ``|e_m| >= 0.9 |e_0|``. NaN when the error never falls below 10 % in the window.
    """
    e = np.asarray(response, dtype=float)
    if e.size == 0 or not math.isfinite(e[0]) or e[0] == 0.0:
        return math.nan
    r = np.abs(e / e[0])
    below = np.flatnonzero(r <= 0.1)
    if below.size == 0:
        return math.nan
    n10 = int(below[0])
    above = np.flatnonzero(r[:n10] >= 0.9)
    p90 = int(above[-1]) if above.size else 0
    return float(n10 - p90)


def practical_bandwidth_khz(t_r_samples: float, Ts: float) -> float:
    """``pbw = 0.34 / t_r`` (002 section IV-B) [kHz]."""
    return 0.34 / (t_r_samples * Ts) / 1e3 if t_r_samples > 0 else math.nan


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


def _rise(resp: np.ndarray, k0: int) -> float:
    return rise_time_samples(resp[k0 : k0 + RESPONSE_WINDOW])


def _params(**extra: Param) -> dict[str, Param]:
    """The estimator and drive parameters every kind shares, then the kind's own."""
    common = {
        "output_filter": Param((str,), "fir", "output filter (002 Fig. 3)", choices=OUTPUT_FILTERS),
        "rho_min": Param((float,), 50.0, "selective-filter threshold on rho (0: off)", low=0.0),
        "guess": Param(
            (str,), "filtered", "Newton guess: previous output or direct estimate", choices=GUESSES
        ),
        "fir_N": Param((int,), 10, "FIR window N (N + 1 estimates)", low=0, high=50),
        "pll_bandwidth": Param((float,), 1000.0, "dual-PLL position bandwidth f_bw [Hz]", low=1.0),
        "theta_domain": Param(
            (float,), math.pi / 4, "search domain around the guess [rad] (1e9: none)", low=1e-3
        ),
        "max_iter": Param((int,), 5, "Newton iteration cap M", low=1, high=50),
        "hessian": Param((str,), "hybrid", "Newton's Hessian (the paper: exact)", choices=HESSIANS),
        "compensation": Param(
            (str,),
            "resistance",
            "voltage drops compensated in the estimator (the paper: none)",
            choices=COMPENSATIONS,
        ),
        "noise_std": Param(
            (float,), 0.05, "current-sensor noise std per phase [A] (drive set: 0.05)", low=0.0
        ),
        "feedback": Param(
            (str,), "sensorless", "controller feedback: estimator or sensors", choices=tuple(FEEDBACKS)
        ),
    }
    common.update(extra)
    return common


# -- Fig. 5: speed control ------------------------------------------------------------------


def run_speed_control(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """Closed-loop speed control of the Fig. 5 profile with the estimator in the loop."""
    drive = _drive(p["noise_std"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, get_profile("preindl2020-speed"), p, seed, duration=duration)
    e_theta, e_omega = _errors(res)
    metrics = _error_metrics(e_theta[1:], e_omega[1:], Omega)
    low = np.abs(res.omega[1:]) < 0.15 * Omega  # where the injection is on
    if low.any():
        metrics.update(_error_metrics(e_theta[1:][low], e_omega[1:][low], Omega, prefix="lowspeed_"))
    tail = res.t >= res.t[-1] - 0.01
    speed_track = np.abs(res.omega[tail] - res.omega_ref[tail]).max() / Omega
    metrics["final_speed_err_pct"] = 100.0 * float(speed_track)
    metrics["stable"] = float(np.max(np.abs(e_theta)) < math.pi / 2)
    metrics.update(_diagnostics(res, rec))
    series = {
        "t": res.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "omega": res.omega,
        "omega_hat": res.omega_hat,
        "omega_ref": res.omega_ref,
        "theta": res.theta,
        "theta_hat": res.theta_hat,
        "i_q": res.i_dq[:, 1],
        "i_q_ref": res.i_dq_ref[:, 1],
        "rho": np.asarray(rec.rho),
        "ok": res.ok,
        "solve_time": res.solve_time,
    }
    return CaseResult(metrics, series)


# -- Fig. 6: convergence from injected errors ----------------------------------------------


def run_convergence(*, seed: int, speed_pu: float, error_pct: float, **p: Any) -> CaseResult:
    """10 % position error at 1 ms, 10 % speed error at 2 ms, both at 3 ms (002 Fig. 6)."""
    drive = _drive(p["noise_std"])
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
        "rise_theta_samples": _rise(r_theta, k[0]),
        "rise_omega_samples": _rise(r_omega, k[1]),
        "rise_both_theta_samples": _rise(r_theta, k[2]),
        "rise_both_omega_samples": _rise(r_omega, k[2]),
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


def _tone(x: np.ndarray, t: np.ndarray, f: float) -> complex:
    """Complex amplitude of the ``f`` [Hz] component of ``x(t)`` (least squares, with offset)."""
    w = 2 * math.pi * f
    A = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    c, s, _ = np.linalg.lstsq(A, x, rcond=None)[0]
    return complex(c, -s)


def run_triangle(
    *, seed: int, duration: float, amplitude_pu: float, frequency: float, **p: Any
) -> CaseResult:
    """Imposed zero-mean triangular speed at standstill (002 Fig. 7), estimator in the loop."""
    drive = _drive(p["noise_std"])
    Omega = drive.rated.omega(drive.motor.n_p)
    profile = replace(
        get_profile("preindl2020-triangle"),
        speed=Table.triangle(amplitude_pu * Omega, frequency, duration),
        duration=duration,
    )
    res, rec = _run(drive, profile, p, seed)
    e_theta, e_omega = _errors(res)
    metrics = _error_metrics(e_theta[1:], e_omega[1:], Omega)
    settle = res.t >= 1.0 / frequency  # skip the first period (filter start-up)
    true = _tone(res.omega[settle], res.t[settle], frequency)
    est = _tone(res.omega_hat[settle], res.t[settle], frequency)
    ratio = est / true
    metrics["gain_fundamental"] = abs(ratio)
    metrics["phase_fundamental_deg"] = math.degrees(math.atan2(ratio.imag, ratio.real))
    metrics.update(_diagnostics(res, rec))
    series = {
        "t": res.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "omega": res.omega,
        "omega_hat": res.omega_hat,
        "theta": res.theta,
        "theta_hat": res.theta_hat,
        "rho": np.asarray(rec.rho),
        "ok": res.ok,
    }
    return CaseResult(metrics, series)


# -- Figs. 8 and 9: standstill sweeps ------------------------------------------------------


def _standstill(drive: DriveParameters, duration: float) -> Profile:
    return replace(get_profile("preindl2020-standstill"), duration=duration)


def run_rho_sweep(*, seed: int, duration: float, **p: Any) -> CaseResult:
    """Errors at standstill with the selective filter at ``rho_min`` (002 Fig. 8)."""
    drive = _drive(p["noise_std"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, _standstill(drive, duration), p, seed)
    e_theta, e_omega = _errors(res)
    metrics = _error_metrics(e_theta[1:], e_omega[1:], Omega)
    metrics.update(_diagnostics(res, rec))
    series = {
        "t": res.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "rho": np.asarray(rec.rho),
        "ok": res.ok,
    }
    return CaseResult(metrics, series)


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
    drive = _drive(p["noise_std"])
    Omega = drive.rated.omega(drive.motor.n_p)
    res, rec = _run(drive, _standstill(drive, duration), p, seed)
    e_theta, e_omega = _errors(res)
    metrics = _error_metrics(e_theta[1:], e_omega[1:], Omega)
    k1 = 3 * RESPONSE_WINDOW
    k2 = k1 + 2 * RESPONSE_WINDOW
    d_theta, d_omega = error_pct / 100.0 * math.pi, error_pct / 100.0 * Omega
    injections = {k1: (0.0, d_omega), k2: (d_theta, 0.0)}
    W = pbw_speed_pu * Omega
    pair = replace(
        _standstill(drive, (k2 + 2 * RESPONSE_WINDOW) * drive.Ts), speed_ref=Table.constant(W), omega0=W
    )
    _, _, _, r_theta, r_omega = _responses(drive, pair, {**p, "feedback": "sensor"}, seed, injections)
    metrics["rise_omega_samples"] = _rise(r_omega, k1)
    metrics["rise_theta_samples"] = _rise(r_theta, k2)
    metrics["pbw_omega_khz"] = practical_bandwidth_khz(metrics["rise_omega_samples"], drive.Ts)
    metrics["pbw_theta_khz"] = practical_bandwidth_khz(metrics["rise_theta_samples"], drive.Ts)
    metrics.update(_diagnostics(res, rec))
    series = {
        "t": res.t,
        "theta_err_deg": np.degrees(e_theta),
        "omega_err": e_omega,
        "rho": np.asarray(rec.rho),
        "ok": res.ok,
    }
    return CaseResult(metrics, series)


CASE_KINDS: dict[str, CaseKind] = {
    "speed_control": CaseKind(
        run=run_speed_control,
        parameters=_params(
            duration=Param(
                (float,), 0.5, "simulated time [s] of the Fig. 5 profile (0.5 s: all of it)", low=1e-3
            ),
        ),
        doc="002 Fig. 5: sensorless speed control of the speed/load profile with the direct estimator",
    ),
    "convergence": CaseKind(
        run=run_convergence,
        parameters=_params(
            speed_pu=Param((float,), 0.5, "speed reference [pu of 1800 rpm]", low=-1.5, high=1.5),
            error_pct=Param(
                (float,), 10.0, "injected error [% of pi and of the rated speed]", low=0.1, high=50.0
            ),
        ),
        doc="002 Fig. 6: convergence from injected 10 % position/speed errors, rise time and pbw = 0.34/t_r",
    ),
    "triangle": CaseKind(
        run=run_triangle,
        parameters=_params(
            duration=Param((float,), 5e-3, "simulated time [s]", low=2e-3),
            amplitude_pu=Param((float,), 0.1, "triangle amplitude [pu speed]", low=0.0, high=0.5),
            frequency=Param((float,), 1.0e3, "triangle frequency [Hz]", low=10.0, high=5e3),
        ),
        doc="002 Fig. 7: imposed zero-mean 1 kHz triangular speed variation at standstill",
    ),
    "rho_sweep": CaseKind(
        run=run_rho_sweep,
        parameters=_params(
            duration=Param((float,), 0.05, "simulated time at standstill [s]", low=1e-3),
        ),
        doc="002 Fig. 8: errors at standstill against the selective filter's rho_min",
    ),
    "fir_sweep": CaseKind(
        run=run_fir_sweep,
        parameters=_params(
            duration=Param(
                (float,), 0.05, "simulated time at standstill for the error statistics [s]", low=2e-3
            ),
            error_pct=Param((float,), 10.0, "injected error for the bandwidth [%]", low=0.1, high=50.0),
            pbw_speed_pu=Param(
                (float,), 0.0, "speed of the bandwidth runs [pu] (0: standstill)", low=-1.5, high=1.5
            ),
        ),
        doc="002 Fig. 9: errors at standstill and practical bandwidth against the FIR length N",
    ),
}


# -- figures ---------------------------------------------------------------------------------

#: the panel layout of this module's figures
_figure = partial(new_figure, sharex="col")


def _curves(
    table: Any, axis: str, metric: str, how: str = "mean"
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(label, x, y)`` of ``metric`` against the column ``axis``, aggregated over seeds, one
    curve per combination of the other columns that vary (e.g. the noise level)."""
    sub = table[table["metric"] == metric]
    if sub.empty or axis not in sub.columns:
        return []
    fixed = {"case", "seed", "metric", "value", axis}
    others = [c for c in sub.columns if c not in fixed and sub[c].nunique() > 1]
    curves = []
    for key, group in sub.groupby(others) if others else [((), sub)]:
        grouped = group.groupby(axis)["value"]
        agg = grouped.max() if how == "max" else grouped.mean()
        values = key if isinstance(key, tuple) else (key,)
        label = ", ".join(f"{c}={v}" for c, v in zip(others, values))
        curves.append((label, agg.index.to_numpy(dtype=float), agg.to_numpy(dtype=float)))
    return curves


def figure_speed_control(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """002 Fig. 5 analogue, one figure per case: i_q, speed, angle, errors, rho against time."""
    paths = []
    for case, s in series_by_case.items():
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
        paths.append(save_png(fig, out_dir, f"fig5_{slug(case)}"))
    return paths


def figure_convergence(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """002 Fig. 6 analogue: normalized error responses after the injections."""
    fig, ax = _figure(2, 2, width=5.0, height=2.6)
    for case, s in series_by_case.items():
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
    return [save_png(fig, out_dir, "fig6_convergence")]


def figure_triangle(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """002 Fig. 7 analogue: true and estimated speed, and the errors."""
    fig, ax = _figure(3, 1, height=2.3)
    first = True
    for case, s in series_by_case.items():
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
    return [save_png(fig, out_dir, "fig7_triangle")]


def _sweep_figure(
    table: Any, axis: str, out_dir: Path, name: str, title: str, extra: list[str]
) -> list[Path]:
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
    return [save_png(fig, out_dir, name)]


def figure_rho_sweep(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """002 Fig. 8 analogue: mean, worst-case and RMS errors against rho_min at standstill."""
    return _sweep_figure(
        table, "rho_min", out_dir, "fig8_rho_sweep", "002 Fig. 8 analogue: selective filter at standstill",
        ["rejected_frac", "rho_mean"],
    )  # fmt: skip


def figure_fir_sweep(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """002 Fig. 9 analogue: errors and practical bandwidth against the FIR length at standstill."""
    return _sweep_figure(
        table, "fir_N", out_dir, "fig9_fir_sweep", "002 Fig. 9 analogue: FIR length at standstill",
        ["pbw_omega_khz", "pbw_theta_khz"],
    )  # fmt: skip


#: figure functions by name; each draws only for the kind (or sweep axis) it belongs to
FIGURES: dict[str, FigureFunction] = {
    "fig5_speed_control": only_with_metric("final_speed_err_pct", figure_speed_control),
    "fig6_convergence": only_with_metric("rise_both_theta_samples", figure_convergence),
    "fig7_triangle": only_with_metric("gain_fundamental", figure_triangle),
    "fig8_rho_sweep": only_swept("rho_min", figure_rho_sweep),
    "fig9_fir_sweep": only_swept("fir_N", figure_fir_sweep),
}

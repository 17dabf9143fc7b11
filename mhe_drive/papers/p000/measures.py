r"""Paper 000's measures of a closed-loop run: ripple, estimation error, stability, recovery.

Ripple (Table II): ``sqrt(mean |i_dq - mean(i_dq)|^2)`` of the true sampled currents over
the steady-state window [A]; :func:`continuous_ripple` is the same RMS of the continuous
current (with its PWM ripple, which regular sampling cancels to first order in the sampled
currents), from the simulation's per-sample statistics. Current errors are estimate minus
truth in the rotor frame [A]; RMS values of two-axis errors are
:func:`mhe_drive.signals.rms_norm` (the RMS of the vector norm). Times are counted in samples
(Ts = 50 us) so that equal values over seeds average exactly.
"""

from __future__ import annotations

import math

import numpy as np

from mhe_drive.drive.sets import drive_parameters
from mhe_drive.papers.p000.reference import DRIVE
from mhe_drive.signals import park, rms_norm
from mhe_drive.simulate import SimulationResult


def ripple(i_dq: np.ndarray) -> float:
    """``sqrt(mean |i_dq - mean(i_dq)|^2)`` [A] of currents ``i_dq`` (shape ``(n, 2)``)."""
    return rms_norm(i_dq - i_dq.mean(axis=0))


def continuous_ripple(res: SimulationResult, samples: slice) -> float:
    r"""RMS of the continuous ``i_dq(t)`` about its own mean over the window of ``samples`` [A]:
    ``sqrt((1/T) int |i_dq - mean(i_dq)|^2 dt)``, ``T`` the window's length.

    From the per-sample statistics of the result (``i_dq_mean``, ``i_dq_ripple_ms``; samples of
    equal length): the mean square about the window's mean is the samples' mean of each
    sample's mean square about its own mean plus ``|i_dq_mean_k - mean|^2``. On the switching
    inverter this holds the PWM ripple; on the averaged one, the smooth trajectory's variation.
    """
    mean_k = res.i_dq_mean[samples]
    spread = np.sum((mean_k - mean_k.mean(axis=0)) ** 2, axis=1)
    return float(math.sqrt(np.mean(res.i_dq_ripple_ms[samples] + spread)))


def recovery_time(err: np.ndarray, Ts: float, level: float, window: int) -> float:
    """Seconds after sample 0 from which the rolling RMS (``window`` samples) of ``err`` stays
    at or below ``level``: the end of the last window above it (0 if none is, inf if the last
    one is); conservative by up to one window."""
    sq = np.sum(np.atleast_2d(err.T).T ** 2, axis=-1)
    csum = np.concatenate([[0.0], np.cumsum(sq)])
    rolling = np.sqrt((csum[window:] - csum[:-window]) / window)  # rolling[j]: samples j..j+window-1
    above = np.flatnonzero(rolling > level)
    if above.size == 0:
        return 0.0
    if above[-1] == rolling.size - 1:
        return math.inf
    return float((above[-1] + window) * Ts)


def settling_samples(outside: np.ndarray, n: int) -> float:
    """Samples after which the signal stays in its band (``outside``: samples out of it); the
    record's length ``n`` when the last sample is still out (then ``settled`` is 0)."""
    if outside.size == 0:
        return 0.0
    return float(min(outside[-1] + 1, n))


def estimated_dq(res: SimulationResult) -> np.ndarray:
    """The observer's currents in the true rotor frame [A], shape (n, 2)."""
    i_d, i_q = park(res.theta, res.i_ab_hat[:, 0], res.i_ab_hat[:, 1])
    return np.column_stack([i_d, i_q])


def samples_between(res: SimulationResult, t0: float, t1: float) -> slice:
    """The samples of ``[t0, t1)`` [s], at least one."""
    k0 = int(round(t0 / res.Ts))
    k1 = int(round(t1 / res.Ts))
    return slice(max(0, k0), max(k0 + 1, min(k1, res.t.size)))


def common_metrics(res: SimulationResult, ss: slice) -> dict[str, float]:
    """Ripple, mean currents, control and estimation errors over the window ``ss``; the largest
    estimation error and current over the run; the fraction of failed solves."""
    i_hat = estimated_dq(res)
    err = i_hat - res.i_dq
    finite = np.isfinite(err).all(axis=1)
    return {
        "ripple": ripple(res.i_dq[ss]),
        "i_d_mean": float(res.i_dq[ss, 0].mean()),
        "i_q_mean": float(res.i_dq[ss, 1].mean()),
        "ctrl_err_rms": rms_norm(res.i_dq[ss] - res.i_dq_ref[ss]),
        "est_err_rms": rms_norm(err[ss][finite[ss]]),
        "est_bias": float(np.linalg.norm(err[ss][finite[ss]].mean(axis=0))),
        "est_err_max": float(np.max(np.linalg.norm(err[finite], axis=1))),
        "i_max": float(np.max(np.linalg.norm(res.i_dq, axis=1))),
        "flagged_frac": float(1.0 - res.ok.mean()),
        "solve_time_median_us": float(1e6 * np.median(res.solve_time)),
    }


def stable(res: SimulationResult, ss: slice, i_limit: float) -> float:
    """1.0 when the currents stayed bounded (``|i_dq| <= 2 i_limit``) and the final window tracks
    its reference within 10 % of ``i_limit`` on average, else 0.0."""
    bounded = bool(np.all(np.linalg.norm(res.i_dq, axis=1) <= 2.0 * i_limit))
    tracking = float(np.linalg.norm((res.i_dq[ss] - res.i_dq_ref[ss]).mean(axis=0))) <= 0.1 * i_limit
    return float(bounded and tracking)


def trace_series(res: SimulationResult) -> dict[str, np.ndarray]:
    """The per-sample series the figures draw: currents (true, reference, estimated), torque,
    speed [rpm], solver diagnostics and where the controller took the observer's currents."""
    i_hat = estimated_dq(res)
    n_p = drive_parameters(DRIVE).motor.n_p
    return {
        "t": res.t,
        "i_d": res.i_dq[:, 0],
        "i_q": res.i_dq[:, 1],
        "i_d_ref": res.i_dq_ref[:, 0],
        "i_q_ref": res.i_dq_ref[:, 1],
        "i_d_hat": i_hat[:, 0],
        "i_q_hat": i_hat[:, 1],
        "i_err": np.linalg.norm(i_hat - res.i_dq, axis=1),
        "T_e": res.T_e,
        "speed_rpm": res.omega * 60.0 / (2.0 * math.pi * n_p),
        "speed_ref_rpm": res.omega_ref * 60.0 / (2.0 * math.pi * n_p),
        "solve_time": res.solve_time,
        "ok": res.ok,
        "fb_from_observer": res.fb_current_estimated,
    }

r"""Paper 002's measures: error statistics, rise time and practical bandwidth, a tone's amplitude.

Errors are estimate minus truth, the angle wrapped to ``[-pi, pi)``; in per cent they are
relative to the paper's normalization (``Theta = pi`` for the angle, the rated electrical
speed ``Omega`` for the speed), ``_deg`` in electrical degrees.

Rise time (002 section IV-B, D): at the injection sample ``m = 0`` the estimator's state is
shifted by the error after its step, so the estimate carries the full error ``e_0``. The error
response ``e_m`` is the difference between that run and the same run (same seed, same sensor
noise) without the injection. ``t_r = n_10 - p_90`` samples: ``n_10`` the first sample with
``|e_m| <= 0.1 |e_0|``, ``p_90`` the last sample before it with ``|e_m| >= 0.9 |e_0|``; a
one-sample correction counts one sample, as in the paper (pbw 6.8 kHz at 20 kHz sampling).
"""

from __future__ import annotations

import math

import numpy as np

from mhe_drive.signals import max_abs, rms

RESPONSE_WINDOW = 20  #: samples after an injection in which the rise time is measured


def error_metrics(
    e_theta: np.ndarray, e_omega: np.ndarray, Omega: float, prefix: str = ""
) -> dict[str, float]:
    """Mean, worst-case and RMS errors in per cent of pi and of the rated speed ``Omega``
    [rad/s], and the angle's RMS and worst case in electrical degrees."""
    out: dict[str, float] = {}
    for name, e, base in (("theta", e_theta, math.pi), ("omega", e_omega, Omega)):
        out[f"{prefix}{name}_err_mean_pct"] = 100.0 * float(np.mean(e)) / base
        out[f"{prefix}{name}_err_max_pct"] = 100.0 * max_abs(e) / base
        out[f"{prefix}{name}_err_rms_pct"] = 100.0 * rms(e) / base
    out[f"{prefix}theta_err_rms_deg"] = math.degrees(rms(e_theta))
    out[f"{prefix}theta_err_max_deg"] = math.degrees(max_abs(e_theta))
    return out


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


def rise_after(response: np.ndarray, k0: int) -> float:
    """:func:`rise_time_samples` of the :data:`RESPONSE_WINDOW` samples from sample ``k0``."""
    return rise_time_samples(response[k0 : k0 + RESPONSE_WINDOW])


def practical_bandwidth_khz(t_r_samples: float, Ts: float) -> float:
    """``pbw = 0.34 / t_r`` (002 section IV-B) [kHz], ``t_r`` in samples of ``Ts`` [s]."""
    return 0.34 / (t_r_samples * Ts) / 1e3 if t_r_samples > 0 else math.nan


def tone(x: np.ndarray, t: np.ndarray, f: float) -> complex:
    """Complex amplitude of the ``f`` [Hz] component of ``x(t)`` (least squares, with offset)."""
    w = 2 * math.pi * f
    A = np.column_stack([np.cos(w * t), np.sin(w * t), np.ones_like(t)])
    c, s, _ = np.linalg.lstsq(A, x, rcond=None)[0]
    return complex(c, -s)

r"""The result of a run of :func:`mhe_drive.simulate.simulate`: every signal, one row per sample.

The compiled loop writes one row of floats per sample (columns ``C_*`` of
:mod:`mhe_drive.drive.kernels`); :data:`COLUMNS` names each field of :class:`SimulationResult`
that is a column (or a block of columns) of it. The estimator's outputs are kept per sample by
:class:`EstimatorTrace`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from mhe_drive.drive.kernels import (
    C_ECU,
    C_EIN,
    C_EMECH,
    C_IA,
    C_IAM,
    C_IAMN,
    C_IASQ,
    C_IC,
    C_ICM,
    C_ICMN,
    C_ICSQ,
    C_ID,
    C_IDFB,
    C_IDMN,
    C_IDREF,
    C_IDSQ,
    C_IQ,
    C_IQFB,
    C_IQMN,
    C_IQREF,
    C_IQSQ,
    C_OMEGA,
    C_T,
    C_TE,
    C_THETA,
    C_THFB,
    C_THM,
    C_TL,
    C_TREF,
    C_VA,
    C_VAA,
    C_VB,
    C_VBA,
    C_VDC,
    C_VQC,
    C_WFB,
    C_WM,
    C_WMAG,
    C_WREF,
)
from mhe_drive.errors import MheDriveError
from mhe_drive.estimators.base import Estimate
from mhe_drive.signals import clarke

__all__ = ["COLUMNS", "EstimatorTrace", "SimulationResult"]

#: Field of :class:`SimulationResult` -> its column (one-dimensional field) or block of columns
#: (``(n, m)`` field) in the per-sample record of the compiled loop.
COLUMNS: dict[str, int | slice] = {
    "t": C_T,
    "theta": C_THETA,
    "omega": C_OMEGA,
    "i_abc": slice(C_IA, C_IC + 1),
    "i_abc_meas": slice(C_IAM, C_ICM + 1),
    "i_dq": slice(C_ID, C_IQ + 1),
    "theta_meas": C_THM,
    "omega_meas": C_WM,
    "v_ab": slice(C_VA, C_VB + 1),
    "v_ab_applied": slice(C_VAA, C_VBA + 1),
    "v_dq_ctrl": slice(C_VDC, C_VQC + 1),
    "i_dq_ref": slice(C_IDREF, C_IQREF + 1),
    "omega_ref": C_WREF,
    "T_ref": C_TREF,
    "theta_fb": C_THFB,
    "omega_fb": C_WFB,
    "i_dq_fb": slice(C_IDFB, C_IQFB + 1),
    "T_e": C_TE,
    "T_L": C_TL,
    "E_in": C_EIN,
    "E_cu": C_ECU,
    "E_mech": C_EMECH,
    "W_mag": C_WMAG,
    "i_abc_mean": slice(C_IAMN, C_ICMN + 1),
    "i_dq_mean": slice(C_IDMN, C_IQMN + 1),
    "i_abc_ms": slice(C_IASQ, C_ICSQ + 1),
    "i_dq_ms": slice(C_IDSQ, C_IQSQ + 1),
}


@dataclass(frozen=True)
class SimulationResult:
    """Every signal of a run, one row per sample ``t_k = k Ts``.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    theta, omega : ndarray, shape (n,)
        True electrical angle (wrapped to ``[-pi, pi)``) [rad] and speed [rad/s].
    i_abc : ndarray, shape (n, 3)
        True phase currents at ``t_k`` [A].
    i_abc_meas : ndarray, shape (n, 3)
        Measured phase currents [A], NaN for unsensed or lost phases.
    i_dq : ndarray, shape (n, 2)
        True rotor-frame currents [A].
    theta_meas, omega_meas : ndarray, shape (n,)
        Encoder angle [rad] and speed [rad/s] (NaN without encoder).
    v_ab : ndarray, shape (n, 2)
        Commanded voltage, average over ``[t_k, t_{k+1})`` [V].
    v_ab_applied : ndarray, shape (n, 2)
        Applied voltage (after hexagon limit, dead time, on-state drop), averaged over
        ``[t_k, t_{k+1})`` [V].
    v_dq_ctrl : ndarray, shape (n, 2)
        The controller's dq output computed at ``t_k`` (applied over ``[t_{k+1}, t_{k+2})``,
        without HF injection) [V].
    i_dq_ref : ndarray, shape (n, 2)
        Current references [A].
    omega_ref, T_ref : ndarray, shape (n,)
        Speed [rad/s] and torque [N m] references.
    theta_fb, omega_fb : ndarray, shape (n,)
        Feedback angle [rad] and speed [rad/s] the controller used.
    i_dq_fb : ndarray, shape (n, 2)
        Feedback currents in the feedback frame [A].
    fb_position_estimated, fb_current_estimated : ndarray of bool, shape (n,)
        Whether the feedback came from the estimator.
    T_e, T_L : ndarray, shape (n,)
        Electromagnetic and load torque at ``t_k`` [N m].
    E_in, E_cu, E_mech : ndarray, shape (n,)
        Cumulative input, copper and electromechanical energy [J].
    W_mag : ndarray, shape (n,)
        Stored magnetic energy ``3/2 W(lambda)`` [J].
    i_abc_mean, i_dq_mean : ndarray, shape (n, 3), (n, 2)
        The continuous phase and rotor-frame currents averaged over ``[t_k, t_{k+1})`` [A].
    i_abc_ms, i_dq_ms : ndarray, shape (n, 3), (n, 2)
        Their mean squares over ``[t_k, t_{k+1})`` [A^2] (each phase, each axis). Switching
        inverter: of the current with its PWM ripple (exact integrals on the linear machine's
        exact path, RK4 with the states otherwise); averaged inverter: of its smooth
        trajectory (RK4 with the states). :attr:`i_dq_ripple_ms` is the ripple about the
        per-sample mean.
    theta_hat, omega_hat : ndarray, shape (n,)
        Estimator angle [rad] and speed [rad/s] (NaN if none).
    i_ab_hat : ndarray, shape (n, 2)
        Estimator currents [A] (NaN if none).
    ok : ndarray of bool, shape (n,)
        False where the estimator flagged the sample.
    solve_time : ndarray, shape (n,)
        The estimator's solver time per sample [s].
    iterations : ndarray of int, shape (n,)
        The estimator's solver iterations per sample.
    info : dict of str to ndarray, shape (n,)
        Every real scalar entry of ``Estimate.info`` by key (NaN in samples where the key was
        absent); other entries are not kept.
    Ts : float
        Sample period [s].
    drive, profile : str
        Names of the drive parameter set and the profile.
    seed : int
        Sensor-noise seed (-1 for a generator).
    """

    t: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    i_abc: np.ndarray
    i_abc_meas: np.ndarray
    i_dq: np.ndarray
    theta_meas: np.ndarray
    omega_meas: np.ndarray
    v_ab: np.ndarray
    v_ab_applied: np.ndarray
    v_dq_ctrl: np.ndarray
    i_dq_ref: np.ndarray
    omega_ref: np.ndarray
    T_ref: np.ndarray
    theta_fb: np.ndarray
    omega_fb: np.ndarray
    i_dq_fb: np.ndarray
    fb_position_estimated: np.ndarray
    fb_current_estimated: np.ndarray
    T_e: np.ndarray
    T_L: np.ndarray
    E_in: np.ndarray
    E_cu: np.ndarray
    E_mech: np.ndarray
    W_mag: np.ndarray
    i_abc_mean: np.ndarray
    i_dq_mean: np.ndarray
    i_abc_ms: np.ndarray
    i_dq_ms: np.ndarray
    theta_hat: np.ndarray
    omega_hat: np.ndarray
    i_ab_hat: np.ndarray
    ok: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    Ts: float
    drive: str
    profile: str
    seed: int
    info: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def i_ab(self) -> np.ndarray:
        """True alpha-beta currents at ``t_k`` [A], shape (n, 2) (:func:`~mhe_drive.signals.clarke`)."""
        return np.column_stack(clarke(*self.i_abc.T))

    @property
    def i_ab_mean(self) -> np.ndarray:
        """The continuous alpha-beta current averaged over each sample [A], shape (n, 2)."""
        return np.column_stack(clarke(*self.i_abc_mean.T))

    @property
    def i_dq_ripple_ms(self) -> np.ndarray:
        """Mean square of the continuous ``i_dq`` about its own mean over each sample,
        ``mean |i_dq - mean(i_dq)|^2`` [A^2], shape (n,) (clipped at 0 against round-off)."""
        return np.maximum(np.sum(self.i_dq_ms - self.i_dq_mean**2, axis=1), 0.0)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-sample arrays by field name, then the estimator's ``info`` entries as ``info_<key>``."""
        out = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if isinstance(getattr(self, f.name), np.ndarray)
        }
        out.update({f"info_{key}": arr for key, arr in self.info.items()})
        return out

    def save_npz(self, path: str | Path) -> None:
        """Write every array and the metadata (``Ts``, ``drive``, ``profile``, ``seed``) to ``path``."""
        data: dict[str, np.ndarray] = dict(self.arrays())
        data["Ts"] = np.array(self.Ts)
        data["drive"] = np.array(self.drive)
        data["profile"] = np.array(self.profile)
        data["seed"] = np.array(self.seed)
        np.savez(path, **data)  # type: ignore[arg-type]

    def columns(self) -> dict[str, np.ndarray]:
        """Flat one-dimensional columns.

        ``i_abc`` -> ``i_abc_a``, ``i_abc_b``, ``i_abc_c``; two-column arrays get ``_d``/``_q``
        (dq quantities) or ``_alpha``/``_beta``.
        """
        out: dict[str, np.ndarray] = {}
        for name, arr in self.arrays().items():
            if arr.ndim == 1:
                out[name] = arr
                continue
            suffixes = (
                ("a", "b", "c") if arr.shape[1] == 3 else (("d", "q") if "dq" in name else ("alpha", "beta"))
            )
            for j, s in enumerate(suffixes):
                out[f"{name}_{s}"] = arr[:, j]
        return out

    def save_csv(self, path: str | Path) -> None:
        """Write the flat columns as CSV (full precision, header row)."""
        cols = self.columns()
        names = list(cols)
        data = np.column_stack([np.asarray(cols[n], dtype=float) for n in names])
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            writer.writerows([[repr(float(v)) for v in row] for row in data])

    def to_log(self, path: str | Path) -> None:
        """Write the run in the recorded-log format (:mod:`mhe_drive.logs`; CSV or NPZ by suffix).

        Columns: ``t``, commanded ``v_alpha``, ``v_beta``, the measured currents of the phases
        sensed during the whole run (a phase lost mid-run is left out, the format has no
        NaN), and the encoder's ``theta``, ``omega`` when the drive has one.
        """
        from mhe_drive.logs import write_log

        i_abc = self.i_abc_meas.copy()
        i_abc[:, np.any(np.isnan(i_abc), axis=0)] = np.nan
        has_encoder = bool(np.all(np.isfinite(self.theta_meas)))
        write_log(
            path,
            t=self.t,
            v_ab=self.v_ab,
            i_abc=i_abc,
            theta=self.theta_meas if has_encoder else None,
            omega=self.omega_meas if has_encoder else None,
        )


class EstimatorTrace:
    """The estimator's outputs per sample, the fields ``theta_hat`` ... ``info`` of
    :class:`SimulationResult` (NaN, ``ok``, zero time and iterations where no estimate was made).

    Parameters
    ----------
    n : int
        Samples of the run.
    """

    def __init__(self, n: int) -> None:
        self.theta_hat = np.full(n, np.nan)
        self.omega_hat = np.full(n, np.nan)
        self.i_ab_hat = np.full((n, 2), np.nan)
        self.ok = np.ones(n, dtype=bool)
        self.solve_time = np.zeros(n)
        self.iterations = np.zeros(n, dtype=np.int64)
        self.info: dict[str, np.ndarray] = {}

    def record(self, k: int, est: object) -> None:
        """Keep the estimate ``est`` of sample ``k``; every real or boolean scalar entry of ``est.info`` goes
        to ``info[key][k]``. Raises :class:`MheDriveError` unless ``est`` is an :class:`Estimate`."""
        if not isinstance(est, Estimate):
            raise MheDriveError(
                f"estimator.step must return an Estimate, got {type(est).__name__} at k = {k}"
            )
        self.theta_hat[k] = est.theta
        self.omega_hat[k] = est.omega
        if est.i_ab is not None:
            self.i_ab_hat[k] = est.i_ab
        self.ok[k] = est.ok
        self.solve_time[k] = est.solve_time
        self.iterations[k] = est.iterations
        for key, value in est.info.items():
            if isinstance(value, int | float | np.integer | np.floating | np.bool_):
                if key not in self.info:
                    self.info[key] = np.full(self.theta_hat.size, np.nan)
                self.info[key][k] = value

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-sample fields by name (without ``info``)."""
        return {
            "theta_hat": self.theta_hat,
            "omega_hat": self.omega_hat,
            "i_ab_hat": self.i_ab_hat,
            "ok": self.ok,
            "solve_time": self.solve_time,
            "iterations": self.iterations,
        }

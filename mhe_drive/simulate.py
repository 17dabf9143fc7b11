r"""The closed-loop drive simulation: one function owns the sample loop.

At each sample ``k`` (``t_k = k Ts``, SPEC section 0):

1. the sensors read the plant at ``t_k`` (currents, encoder);
2. an estimator, if any, receives a :class:`~mhe_drive.estimators.base.Measurement`
   (currents at ``t_k``, ``v_ab_prev`` = command over ``[t_{k-1}, t_k)`` (zero at ``k = 0``),
   ``v_ab`` = command over ``[t_k, t_{k+1})``, encoder angle and speed) and returns an
   :class:`~mhe_drive.estimators.base.Estimate`;
3. the controller computes, from the selected feedback, the command for ``[t_{k+1}, t_{k+2})``;
4. the plant is integrated over ``[t_k, t_{k+1})`` with the command computed one sample earlier.

Without an estimator the whole loop runs in one compiled kernel; with one, a Python loop calls
the compiled measurement and control/plant steps and ``estimator.step`` once per sample. Both
paths share the compiled steps and the pre-drawn sensor noise, so they give the same run.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from mhe_drive.drive.control import REF_ID, REF_IQ, REF_OMEGA, REF_T, X_W, pack_control
from mhe_drive.drive.events import EstimateOffset, Event, Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.inverter import pack_inverter
from mhe_drive.drive.kernels import (
    C_ECU,
    C_EIN,
    C_EMECH,
    C_IA,
    C_IAM,
    C_IC,
    C_ICM,
    C_ID,
    C_IDFB,
    C_IDREF,
    C_IQ,
    C_IQFB,
    C_IQREF,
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
    N_COL,
    act_sample,
    measure_sample,
    run_sensor_loop,
    sensed_i_ab,
)
from mhe_drive.drive.magnetics import pack_flux
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.plant import N_STATE, initial_state, pack_plant
from mhe_drive.drive.profiles import Profile
from mhe_drive.drive.sensors import encoder_angle, pack_sensors
from mhe_drive.errors import ConfigError, MheDriveError, ParameterError
from mhe_drive.estimators.base import Estimate, Estimator, Measurement

__all__ = ["EstimateOffset", "Feedback", "FeedbackSwitch", "SensorLoss", "SimulationResult", "simulate"]

_SQRT3 = math.sqrt(3.0)


@dataclass(frozen=True)
class SimulationResult:
    """Every signal of a run, one row per sample ``t_k = k Ts``.

    Attributes
    ----------
    t : (n,) sample times [s].
    theta, omega : (n,) true electrical angle (wrapped to ``[-pi, pi)``) [rad] and speed [rad/s].
    i_abc : (n, 3) true phase currents at ``t_k`` [A].
    i_abc_meas : (n, 3) measured phase currents [A], NaN for unsensed or lost phases.
    i_dq : (n, 2) true rotor-frame currents [A].
    theta_meas, omega_meas : (n,) encoder angle [rad] and speed [rad/s] (NaN without encoder).
    v_ab : (n, 2) commanded voltage, average over ``[t_k, t_{k+1})`` [V].
    v_ab_applied : (n, 2) applied voltage (after hexagon limit, dead time, on-state drop),
        averaged over ``[t_k, t_{k+1})`` [V].
    v_dq_ctrl : (n, 2) the controller's dq output computed at ``t_k`` (applied over
        ``[t_{k+1}, t_{k+2})``, without HF injection) [V].
    i_dq_ref : (n, 2) current references [A]; omega_ref (n,) [rad/s]; T_ref (n,) [N m].
    theta_fb, omega_fb : (n,) feedback angle [rad] and speed [rad/s] the controller used.
    i_dq_fb : (n, 2) feedback currents in the feedback frame [A].
    fb_position_estimated, fb_current_estimated : (n,) bool, whether the feedback came from the estimator.
    T_e, T_L : (n,) electromagnetic and load torque at ``t_k`` [N m].
    E_in, E_cu, E_mech : (n,) cumulative input, copper and electromechanical energy [J].
    W_mag : (n,) stored magnetic energy ``3/2 W(lambda)`` [J].
    theta_hat, omega_hat : (n,) estimator angle [rad] and speed [rad/s] (NaN if none).
    i_ab_hat : (n, 2) estimator currents [A] (NaN if none).
    ok : (n,) bool, solve_time : (n,) [s], iterations : (n,) int — from the estimator.
    info : dict of (n,) float arrays — every real scalar entry of ``Estimate.info`` by key
        (NaN in samples where the key was absent); other entries are not kept.
    Ts : float; drive, profile : str names; seed : int.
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
        """True alpha-beta currents at ``t_k`` [A], shape (n, 2)."""
        a, b, c = self.i_abc.T
        return np.column_stack(((2.0 * a - b - c) / 3.0, (b - c) / _SQRT3))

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


def _event_sample(t: float, Ts: float) -> int:
    """First sample index with ``t_k >= t`` (to within 1e-9 Ts)."""
    return max(0, int(math.ceil(t / Ts - 1e-9)))


def _check_feedback(
    fb: Feedback, sensed: Iterable[int], has_encoder: bool, est: Estimator | None, when: str
) -> None:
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


def simulate(
    drive: DriveParameters,
    profile: Profile,
    *,
    duration: float | None = None,
    estimator: Estimator | None = None,
    feedback: Feedback = Feedback.SENSORS,
    seed: int | np.random.Generator = 0,
    events: Iterable[Event] = (),
    reset_estimator: bool = True,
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
        Stepped once per sample; fed back according to ``feedback`` or run alongside
        (``Feedback.SENSORS``).
    feedback : Feedback
        Initial feedback sources; :class:`FeedbackSwitch` events change them.
    seed : int or numpy.random.Generator
        Sensor noise source (``numpy.random.default_rng(seed)`` for an int).
    events : iterable of SensorLoss, FeedbackSwitch, EstimateOffset
        Added to ``profile.events``.
    reset_estimator : bool
        Call ``estimator.reset(theta0, omega0)`` with the true initial angle and speed first.
    """
    if not isinstance(drive, DriveParameters):
        raise ConfigError(f"drive must be a DriveParameters, got {type(drive).__name__}")
    if not isinstance(profile, Profile):
        raise ConfigError(f"profile must be a Profile, got {type(profile).__name__}")
    if not isinstance(feedback, Feedback):
        raise ConfigError(f"feedback must be a Feedback, got {feedback!r}")
    if estimator is not None and not isinstance(estimator, Estimator):
        raise ConfigError(f"estimator must implement the Estimator protocol, got {type(estimator).__name__}")
    T_run = profile.duration if duration is None else duration
    if not (isinstance(T_run, int | float) and math.isfinite(T_run) and T_run > 0):
        raise ParameterError(f"simulate: duration must be a finite time > 0 [s], got {duration!r}")
    Ts = drive.Ts
    n = int(round(T_run / Ts))
    if n < 1:
        raise ParameterError(f"simulate: duration {T_run!r} s is shorter than one sample Ts = {Ts!r} s")
    all_events = tuple(profile.events) + tuple(events)
    for ev in all_events:
        if not isinstance(ev, SensorLoss | FeedbackSwitch | EstimateOffset):
            raise ConfigError(f"unknown event {ev!r}; allowed: SensorLoss, FeedbackSwitch, EstimateOffset")
    if estimator is None and any(isinstance(ev, EstimateOffset) for ev in all_events):
        raise ConfigError("EstimateOffset events need an estimator")

    # sensor availability per phase: sensed for k < lost_k[s]
    lost_k = np.zeros(3, dtype=np.int64)
    for s in drive.sensors.phases:
        lost_k[s] = n + 1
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
    # every feedback in force must be feasible with the sensors present then
    checkpoints = sorted({0, *(int(k) for k in lost_k if k < n), *(k for k, _ in switches if k < n)})
    for k0 in checkpoints:
        fb = feedback
        for ks, f in switches:
            if ks <= k0:
                fb = f
        sensed = [s for s in range(3) if k0 < lost_k[s]]
        _check_feedback(fb, sensed, drive.sensors.encoder, estimator, f"at t = {k0 * Ts:.6g} s")

    # packed parameters
    imposed = profile.speed is not None
    # packed (1,) record arrays: cheap to pass to compiled code from Python, unlike record scalars
    pl_a = pack_plant(drive, imposed)
    fx_a = pack_flux(drive.motor, drive.saturation)
    se_a = pack_sensors(drive.sensors, drive.motor.n_p)
    inv_a = pack_inverter(drive.inverter)
    cp_a = pack_control(drive, profile.mode)
    omega0 = profile.initial_speed
    theta0 = profile.theta0
    x = initial_state(drive, (0.0, 0.0), omega0, theta0)
    # controller integrators: current PIs at zero (zero initial current, the decoupling holds the
    # back-EMF); the speed PI at the torque of the initial steady state (load and friction at omega0)
    xs = np.zeros(3)
    if profile.mode == "speed":
        w_m0 = omega0 / drive.motor.n_p
        cp0 = cp_a[0]
        xs[X_W] = (cp0["Kp_w"] - cp0["Kt_w"]) * w_m0 + float(profile.load(0.0)) + drive.mechanics.B * w_m0
    # the command over [t_0, t_1): the back-EMF that keeps the initial (zero) current
    m = drive.controller_motor
    th_mid = theta0 + (0.5 * omega0 * Ts if drive.control.delay_compensation else 0.0)
    vc = np.array([-math.sin(th_mid) * omega0 * m.psi_f, math.cos(th_mid) * omega0 * m.psi_f])
    enc = np.array([encoder_angle(se_a[0], theta0 - omega0 * Ts)])
    t_k = np.arange(n) * Ts
    t_eval = t_k + 1e-9 * Ts
    refs = np.zeros((n, 4))
    refs[:, REF_OMEGA] = profile.speed_ref(t_eval)
    refs[:, REF_T] = profile.torque_ref(t_eval)
    refs[:, REF_ID] = profile.i_d_ref(t_eval)
    refs[:, REF_IQ] = profile.i_q_ref(t_eval)
    tl_t, tl_y = profile.load.arrays()
    if profile.speed is not None:
        ws_t, ws_y = profile.speed.arrays()
    else:
        ws_t, ws_y = np.zeros(1), np.zeros(1)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    noise = rng.standard_normal((n, 3))
    rec = np.zeros((n, N_COL))

    theta_hat = np.full(n, np.nan)
    omega_hat = np.full(n, np.nan)
    i_ab_hat = np.full((n, 2), np.nan)
    ok = np.ones(n, dtype=bool)
    solve_time = np.zeros(n)
    iterations = np.zeros(n, dtype=np.int64)
    info: dict[str, np.ndarray] = {}
    fb_pos = np.zeros(n, dtype=bool)
    fb_cur = np.zeros(n, dtype=bool)

    if estimator is None:
        run_sensor_loop(
            Ts,
            drive.n_sub,
            pl_a[0],
            fx_a[0],
            se_a[0],
            inv_a[0],
            cp_a[0],
            x,
            xs,
            vc,
            enc,
            lost_k,
            noise,
            refs,
            tl_t,
            tl_y,
            ws_t,
            ws_y,
            rec,
        )
    else:
        if reset_estimator:
            estimator.reset(theta0, omega0)
        work = np.empty((5, N_STATE))
        out = np.empty(7)
        fb = feedback
        switch_at = dict(switches)
        v_prev = np.zeros(2)
        for k in range(n):
            row = rec[k]
            measure_sample(k, Ts, pl_a, fx_a, se_a, x, lost_k, noise, enc, tl_t, tl_y, rec)
            fb = switch_at.get(k, fb)
            for ev in offsets.get(k, ()):
                estimator.reset(row[C_THETA] + ev.d_theta, row[C_OMEGA] + ev.d_omega)
            meas = Measurement(
                k=k,
                t=row[C_T],
                Ts=Ts,
                i_abc=row[C_IAM : C_ICM + 1].copy(),
                v_ab_prev=v_prev.copy(),
                v_ab=vc.copy(),
                theta=float(row[C_THM]),
                omega=float(row[C_WM]),
            )
            est = estimator.step(meas)
            if not isinstance(est, Estimate):
                raise MheDriveError(
                    f"estimator.step must return an Estimate, got {type(est).__name__} at k = {k}"
                )
            theta_hat[k] = est.theta
            omega_hat[k] = est.omega
            if est.i_ab is not None:
                i_ab_hat[k] = est.i_ab
            ok[k] = est.ok
            solve_time[k] = est.solve_time
            iterations[k] = est.iterations
            for key, value in est.info.items():
                if isinstance(value, int | float | np.integer | np.floating) and not isinstance(
                    value, complex
                ):
                    if key not in info:
                        info[key] = np.full(n, np.nan)
                    info[key][k] = value
            if fb.position == "estimator":
                th, w = est.theta, est.omega
                fb_pos[k] = True
            else:
                th, w = row[C_THM], row[C_WM]
            if fb.current == "estimator":
                i_a, i_b = i_ab_hat[k]
                fb_cur[k] = True
            else:
                i_a, i_b = sensed_i_ab(row)
            if not all(math.isfinite(v) for v in (th, w, i_a, i_b)):
                raise MheDriveError(
                    f"non-finite feedback at k = {k} (theta {th!r}, omega {w!r}, i_ab ({i_a!r}, {i_b!r})); "
                    "an estimator must return finite values for what it provides"
                )
            v_prev[:] = vc
            act_sample(
                k, Ts, drive.n_sub, pl_a, fx_a, inv_a, cp_a, x, xs, vc, refs, th, w, i_a, i_b,
                tl_t, tl_y, ws_t, ws_y, work, out, rec,
            )  # fmt: skip

    return SimulationResult(
        t=rec[:, C_T].copy(),
        theta=rec[:, C_THETA].copy(),
        omega=rec[:, C_OMEGA].copy(),
        i_abc=rec[:, C_IA : C_IC + 1].copy(),
        i_abc_meas=rec[:, C_IAM : C_ICM + 1].copy(),
        i_dq=rec[:, C_ID : C_IQ + 1].copy(),
        theta_meas=rec[:, C_THM].copy(),
        omega_meas=rec[:, C_WM].copy(),
        v_ab=rec[:, C_VA : C_VB + 1].copy(),
        v_ab_applied=rec[:, C_VAA : C_VBA + 1].copy(),
        v_dq_ctrl=rec[:, C_VDC : C_VQC + 1].copy(),
        i_dq_ref=rec[:, C_IDREF : C_IQREF + 1].copy(),
        omega_ref=rec[:, C_WREF].copy(),
        T_ref=rec[:, C_TREF].copy(),
        theta_fb=rec[:, C_THFB].copy(),
        omega_fb=rec[:, C_WFB].copy(),
        i_dq_fb=rec[:, C_IDFB : C_IQFB + 1].copy(),
        fb_position_estimated=fb_pos,
        fb_current_estimated=fb_cur,
        T_e=rec[:, C_TE].copy(),
        T_L=rec[:, C_TL].copy(),
        E_in=rec[:, C_EIN].copy(),
        E_cu=rec[:, C_ECU].copy(),
        E_mech=rec[:, C_EMECH].copy(),
        W_mag=rec[:, C_WMAG].copy(),
        theta_hat=theta_hat,
        omega_hat=omega_hat,
        i_ab_hat=i_ab_hat,
        ok=ok,
        solve_time=solve_time,
        iterations=iterations,
        info=info,
        Ts=Ts,
        drive=drive.name,
        profile=profile.name,
        seed=seed if isinstance(seed, int) else -1,
    )

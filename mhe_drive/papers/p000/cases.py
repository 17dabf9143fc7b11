r"""Paper 000 (Eull & Preindl): the one-phase-current-sensor virtual-flux observer.

Drive ``eull2020`` (Ts = 50 us, V_dc = 700 V, averaged inverter with 0.3 us dead time,
0.05 A current-sensor noise, ideal encoder). The observer runs with the position sensor and
the current sensor of one phase; the field-oriented controller takes its currents from the
observer (``Feedback.CURRENT_OBSERVER``) unless a case says otherwise. The observer's model
may carry the Table I parameter errors (``R -100 %, L_d +20 %, L_q +40 %, psi +10 %``) or the
Table II cases; the plant and the controller keep the nominal parameters.

Case kinds:

- ``identifiability`` — 000 Theorem 1, Corollary 1, Theorem 5, Figs. 3-4: ``det J_h`` closed
  form against numeric (``J_h``'s rows in extended precision: float64 ``np.linalg.det`` is also
  reported, and loses relative accuracy near the zero set), its zeros against eq. 21, its
  condition number, and ``det`` of the Hessian over a ``(theta, omega)`` grid with ``rho = 0``
  and ``rho > 0``.
- ``torque_step`` — Fig. 5: ``i_q`` 0 -> 10 A at 1400 rpm (imposed), after a settling time
  at zero current in which the offset compensation converges.
- ``speed_step`` — Fig. 7: speed control 600 -> 800 rpm, free mechanics, no load.
- ``low_speed`` — Fig. 6: ``i_q = 10 A`` at 20 rpm (imposed).
- ``ripple`` — Table II: steady-state RMS current ripple at 1400 rpm and 10 A for the
  parameter cases, optimization-based or linear observer.
- ``sensor_loss`` — the drive keeps three sensors and runs the observer alongside; at
  ``t_loss`` two sensors fail and the controller switches to the observer's currents.

Newton step (000 eq. 22-23): the cases run the paper's iteration as printed, the step
multiplier ``gamma = 1 / lambda_max(H)`` (its "optimal value") and the threshold ``eps = 0.1``
(the paper's DSP setting), unless a case sets ``gamma`` / ``eps``. In SI units
``lambda_max(H) ~ 4 / L^2`` gives ``gamma ~ 3e-5``, the first step meets the threshold, and
the estimate is ``lambda_g + gamma (lambda* - lambda_g)``: the flux model, pulled towards the
two-sample minimizer ``lambda*`` by ``gamma`` per sample and corrected by the PI offset
compensation. This is why both ``rho`` are stable with the Table I errors and give the same
ripple to three digits (``rho`` only moves ``lambda*``). With ``gamma = 1`` (the minimizer
itself) ``rho = 0.01`` is not stable: 0.05 A of sensor noise is amplified by ``J_h^-1``, whose
condition number reaches 2000 at 1400 rpm (experiment ``paper000_newton_step``). The PI
compensation runs at 200 Hz in these cases (400 Hz destabilizes the speed step under the
damped step).

The damped step's observer is stable only when the controller uses its currents. The flux
model without ``R i`` integrates ``R i_true`` as an error, ``d_lambda+ = A d_lambda + Ts R i_true``;
with the loop closed on the estimate, ``i_true = i_hat - L^-1 d_lambda``, which adds the damping
``-Ts R L^-1 d_lambda`` to the slightly unstable Euler rotation ``|eig A| = sqrt(1 + (Ts omega)^2)``.
Run alongside a sensor-fed loop its error grows (2 A after 0.1 s, 30 A after 0.3 s at
1400 rpm) unless the model includes ``R i`` (``resistive_drop``). The ``sensor_loss`` case,
whose observer runs alongside until the sensors fail, therefore solves to the minimizer
(``gamma = 1``, 400 Hz compensation) in its experiment file.

Ripple (Table II): ``sqrt(mean |i_dq - mean(i_dq)|^2)`` of the true sampled currents over
the steady-state window [A]. The simulated inverter is averaged, so the sampled currents
carry no PWM switching ripple (the paper's measured ripple does); what is left is the
closed loop's response to sensor noise and dead time through the observer. Current errors
are estimate minus truth in the rotor frame [A].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

import solvers
from formulations.virtual_flux import (
    FILTER_METRICS,
    GAMMA_RULE,
    VirtualFluxModel,
    det_hessian,
    det_jacobian,
    det_jacobian_extended,
    jacobian_condition,
    jacobian_grid,
    min_hessian_eigenvalue,
    singular_positions,
)
from mhe_drive.drive.events import Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, Table, rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators import linear_observer, virtual_flux
from mhe_drive.estimators.base import Estimator
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.figure_tools import (
    FigureFunction,
    new_figure,
    only_swept,
    only_with_column,
    only_with_metric,
    save_png,
    slug,
)
from mhe_drive.simulate import SimulationResult, simulate

DRIVE = "eull2020"
OBSERVERS = ("optimization", "linear")
PHASE_NAMES = ("a", "b", "c")

#: Table II parameter cases: factors applied to the observer's model (R, L_d, L_q, psi_f)
PARAM_CASES: dict[str, tuple[float, float, float, float]] = {
    "nominal": (1.0, 1.0, 1.0, 1.0),
    "0.8Ld": (1.0, 0.8, 1.0, 1.0),
    "1.2Ld": (1.0, 1.2, 1.0, 1.0),
    "0.6Lq": (1.0, 1.0, 0.6, 1.0),
    "1.4Lq": (1.0, 1.0, 1.4, 1.0),
    "0.9psi": (1.0, 1.0, 1.0, 0.9),
    "1.1psi": (1.0, 1.0, 1.0, 1.1),
    "tableI": (0.0, 1.2, 1.4, 1.1),  # R -100 %, L_d +20 %, L_q +40 %, psi +10 %
}

#: 000 Table II, RMS current ripple [A] at 1400 rpm: (optimization rho=10, rho=0.01, linear)
PAPER_TABLE_II: dict[str, tuple[float, float, float]] = {
    "nominal": (0.271, 0.251, 0.279),
    "0.8Ld": (0.237, 0.216, 0.275),
    "1.2Ld": (0.340, 0.304, 0.275),
    "0.6Lq": (0.289, 0.392, 0.275),
    "1.4Lq": (0.233, 0.232, 0.275),
    "0.9psi": (0.305, 0.286, 0.275),
    "1.1psi": (0.304, 0.286, 0.275),
    "tableI": (0.272, 0.277, 0.266),
}


def observer_motor(motor: MotorParameters, param_case: str) -> MotorParameters:
    """The observer's own copy of ``motor`` with the factors of ``param_case`` (:data:`PARAM_CASES`)."""
    f_R, f_d, f_q, f_psi = PARAM_CASES[param_case]
    return replace(
        motor, R=f_R * motor.R, L_d=f_d * motor.L_d, L_q=f_q * motor.L_q, psi_f=f_psi * motor.psi_f
    )


def park(theta: np.ndarray) -> np.ndarray:
    """``P(theta)`` stacked over samples, shape ``(n, 2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


# -- shared machinery -----------------------------------------------------------------------


def _drive(phases: tuple[int, ...]) -> DriveParameters:
    d = drive_parameters(DRIVE)
    return replace(d, sensors=replace(d.sensors, phases=phases))


def _observer(drive: DriveParameters, p: Mapping[str, Any]) -> Estimator:
    motor = observer_motor(drive.motor, p["param_case"])
    phase = p["phase"]
    inv = drive.inverter
    dv = (inv.V_dc * inv.T_i / inv.T_sw + inv.V_on) if p["dead_time_comp"] else 0.0
    if p["observer"] == "linear":
        return linear_observer.make_estimator(
            motor,
            drive.Ts,
            phase=phase,
            bandwidth=p["linear_bandwidth"],
            comp_bandwidth=p["comp_bandwidth"],
            inverter_dv=dv,
            inverter_band=drive.inverter.i_band,
        )
    newton = {"gamma": p["gamma"], "eps": p["eps"]} if p["solver"] == virtual_flux.NEWTON else {}
    return virtual_flux.make_estimator(
        motor,
        drive.Ts,
        **newton,
        rho=p["rho"],
        filter_metric=p["filter_metric"],
        phase=phase,
        solver=p["solver"],
        resistive_drop=p["resistive_drop"],
        comp_bandwidth=p["comp_bandwidth"],
        inverter_dv=dv,
        inverter_band=drive.inverter.i_band,
    )


def _check_observer(p: Mapping[str, Any]) -> None:
    """Build the case's observer once, so a bad option combination is a ConfigError before
    anything runs (e.g. a ``gamma`` string other than the rule's name)."""
    _observer(_drive((PHASE_NAMES.index(p["phase"]),)), p)


def _estimated_dq(res: SimulationResult) -> np.ndarray:
    """The observer's currents in the true rotor frame [A], shape (n, 2)."""
    return np.einsum("nij,nj->ni", park(res.theta), res.i_ab_hat)


def _window(res: SimulationResult, t0: float, t1: float) -> slice:
    k0 = int(round(t0 / res.Ts))
    k1 = int(round(t1 / res.Ts))
    return slice(max(0, k0), max(k0 + 1, min(k1, res.t.size)))


def ripple(i_dq: np.ndarray) -> float:
    """``sqrt(mean |i_dq - mean(i_dq)|^2)`` [A] (the Table II measure, see the module docstring)."""
    dev = i_dq - i_dq.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(dev**2, axis=1))))


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(x.T).T ** 2, axis=-1)))) if x.size else math.nan


def _common_metrics(res: SimulationResult, ss: slice) -> dict[str, float]:
    i_hat = _estimated_dq(res)
    err = i_hat - res.i_dq
    finite = np.isfinite(err).all(axis=1)
    return {
        "ripple": ripple(res.i_dq[ss]),
        "i_d_mean": float(res.i_dq[ss, 0].mean()),
        "i_q_mean": float(res.i_dq[ss, 1].mean()),
        "ctrl_err_rms": _rms(res.i_dq[ss] - res.i_dq_ref[ss]),
        "est_err_rms": _rms(err[ss][finite[ss]]),
        "est_bias": float(np.linalg.norm(err[ss][finite[ss]].mean(axis=0))),
        "est_err_max": float(np.max(np.linalg.norm(err[finite], axis=1))),
        "i_max": float(np.max(np.linalg.norm(res.i_dq, axis=1))),
        "flagged_frac": float(1.0 - res.ok.mean()),
        "solve_time_median_us": float(1e6 * np.median(res.solve_time)),
    }


def _stable(res: SimulationResult, ss: slice, i_limit: float) -> float:
    """1.0 when the currents stayed bounded (``|i_dq| <= 2 i_limit``) and the final window tracks
    its reference within 10 % of ``i_limit`` on average, else 0.0."""
    bounded = bool(np.all(np.linalg.norm(res.i_dq, axis=1) <= 2.0 * i_limit))
    tracking = float(np.linalg.norm((res.i_dq[ss] - res.i_dq_ref[ss]).mean(axis=0))) <= 0.1 * i_limit
    return float(bounded and tracking)


def _series(res: SimulationResult) -> dict[str, np.ndarray]:
    i_hat = _estimated_dq(res)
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
        "speed_rpm": res.omega * 60.0 / (2.0 * math.pi * drive_parameters(DRIVE).motor.n_p),
        "speed_ref_rpm": res.omega_ref * 60.0 / (2.0 * math.pi * drive_parameters(DRIVE).motor.n_p),
        "solve_time": res.solve_time,
        "ok": res.ok,
        "fb_from_observer": res.fb_current_estimated,
    }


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


def _solver_names() -> tuple[str, ...]:
    return (virtual_flux.NEWTON, *solvers.available_solvers())


def _observer_params(**extra: Param) -> dict[str, Param]:
    """Parameters of the observer every simulation kind shares, then the kind's own."""
    params = {
        "observer": Param((str,), "optimization", "optimization-based (000) or linear observer", OBSERVERS),
        "rho": Param((float,), 10.0, "filter-term weight of 000 eq. 20", low=0.0),
        "filter_metric": Param(
            (str,),
            "flux",
            "filter term on the 'flux' (rho in A^2/Wb^2) or the 'current' (rho [-])",
            FILTER_METRICS,
        ),
        "param_case": Param(
            (str,), "nominal", "observer parameter case (000 Table I/II)", tuple(PARAM_CASES)
        ),
        "phase": Param((str,), "a", "the phase whose current sensor is kept", PHASE_NAMES),
        "solver": Param(
            (str,), "newton", "the observer's solver: 'newton' or a QP backend name", _solver_names
        ),
        "gamma": Param(
            (float, str),
            GAMMA_RULE,
            f"Newton step multiplier of 000 eq. 22 in (0, 1], or {GAMMA_RULE!r} (the paper's rule)",
            low=0.0,
            high=1.0,
        ),
        "eps": Param((float,), 0.1, "Newton threshold of 000 eq. 23 (the paper's 0.1)", low=1e-300),
        "resistive_drop": Param((bool,), False, "the observer subtracts R i (000 neglects it)"),
        "dead_time_comp": Param((bool,), False, "the observer adds the inverter's dead-time voltage error"),
        "comp_bandwidth": Param((float,), 200.0, "PI offset compensation bandwidth [Hz] (0: off)", low=0.0),
        "linear_bandwidth": Param(
            (float,), 1000.0, "linear observer's output-injection bandwidth [Hz]", low=1.0
        ),
    }
    params.update(extra)
    return params


# -- identifiability and convexity (000 section IV, Figs. 3-4) -------------------------------


def run_identifiability(
    *, seed: int, speed_rpm_max: float, n_theta: int, n_omega: int, rho: float, filter_metric: str, phase: str
) -> CaseResult:
    """``det J_h`` (closed form and numeric), its zeros, its condition number and ``det H`` on a grid.

    ``seed`` is unused: the analysis is deterministic.
    """
    del seed
    drive = drive_parameters(DRIVE)
    m = drive.motor
    s = PHASE_NAMES.index(phase)
    base = VirtualFluxModel(
        L_d=m.L_d, L_q=m.L_q, psi_f=m.psi_f, Ts=drive.Ts, phase=s, filter_metric=filter_metric
    )
    w_max = rpm_to_omega(speed_rpm_max, m.n_p)
    theta = np.linspace(0.0, 2.0 * np.pi, n_theta)
    omega = np.linspace(-w_max, w_max, n_omega)
    TH, OM = np.meshgrid(theta, omega)
    closed = det_jacobian(TH, OM, L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=s)
    # the reference: J_h's rows in extended precision; float64 np.linalg.det of float64 rows is
    # also reported, pointwise (limited near the zero set by the rows' rounding) and normwise
    numeric = det_jacobian_extended(base, TH, OM)
    Jh = jacobian_grid(base, TH, OM)
    det64 = np.linalg.det(Jh)
    big = np.abs(numeric) > 1e-6 * np.max(np.abs(numeric))
    rel = np.abs(closed[big] - numeric[big]) / np.abs(numeric[big])
    rel64 = np.abs(det64[big] - numeric[big]) / np.abs(numeric[big])
    row_scale = np.linalg.norm(Jh[..., 0, :], axis=-1) * np.linalg.norm(Jh[..., 1, :], axis=-1)
    det_H0 = det_hessian(base, TH, OM)
    with_rho = replace(base, rho=rho)
    det_Hr = det_hessian(with_rho, TH, OM)
    eig_r = min_hessian_eigenvalue(with_rho, TH, OM)
    # zeros per electrical period at 1400 rpm against eq. 21
    w_1400 = rpm_to_omega(1400.0, m.n_p)
    fine = np.linspace(0.0, 2.0 * np.pi, 100_001)
    det_fine = det_jacobian(fine, w_1400, L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=s)
    crossings = fine[:-1][np.sign(det_fine[:-1]) != np.sign(det_fine[1:])]
    zeros = singular_positions(w_1400, L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=s)
    zero_gap = float(np.max(np.abs(np.sort(crossings) - zeros))) if crossings.size == zeros.size else math.inf
    cond_1400 = jacobian_condition(base, theta, w_1400)
    L_iso = 0.5 * (m.L_d + m.L_q)
    cond_iso = jacobian_condition(replace(base, L_d=L_iso, L_q=L_iso), theta, w_1400)
    standstill = np.abs(omega) == np.min(np.abs(omega))
    metrics = {
        "det_rel_err_max": float(np.max(rel)),
        "det_float64_rel_err_max": float(np.max(rel64)),
        "det_float64_normwise_err_max": float(np.max(np.abs(det64 - numeric) / row_scale)),
        "det_standstill_max_abs": float(np.max(np.abs(closed[standstill]))),
        "zeros_per_period_1400rpm": float(crossings.size),
        "zeros_eq21_max_gap_rad": zero_gap,
        "cond_1400rpm_min": float(np.min(cond_1400)),
        "cond_1400rpm_median": float(np.median(cond_1400)),
        "cond_1400rpm_isotropic_median": float(np.median(cond_iso)),
        "det_H_rho0_min": float(np.min(det_H0)),
        "det_H_rho_min": float(np.min(det_Hr)),
        "eig_H_rho_min": float(np.min(eig_r)),
        "pd_fraction_rho0": float(np.mean(min_hessian_eigenvalue(base, TH, OM) > 1e-9 * np.max(eig_r))),
        "pd_fraction_rho": float(np.mean(eig_r > 0)),
    }
    series = {
        "theta": TH.ravel(),
        "omega": OM.ravel(),
        "det_J": closed.ravel(),
        "det_J_numeric": numeric.ravel(),
        "det_H_rho0": det_H0.ravel(),
        "det_H_rho": det_Hr.ravel(),
    }
    return CaseResult(metrics, series)


# -- closed loop ----------------------------------------------------------------------------


def _settling_samples(outside: np.ndarray, n: int) -> float:
    """Samples after which the signal stays in its band (``outside``: samples out of it); the
    record's length ``n`` when the last sample is still out (then ``settled`` is 0). Times are
    counted in samples (Ts = 50 us) so that equal values over seeds average exactly."""
    if outside.size == 0:
        return 0.0
    return float(min(outside[-1] + 1, n))


def run_torque_step(
    *, seed: int, settle: float, after: float, speed_rpm: float, i_q_step: float, **p: Any
) -> CaseResult:
    """``i_q`` 0 -> ``i_q_step`` at ``settle`` [s] at ``speed_rpm`` imposed, currents from the observer."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),))
    t_step = settle
    profile = _imposed_profile(
        "paper000-torque-step", speed_rpm, Table.steps(0.0, [(t_step, i_q_step)]), t_step + after
    )
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.CURRENT_OBSERVER, seed=seed
    )
    ss = _window(res, t_step + 0.5 * after, t_step + after)
    metrics = _common_metrics(res, ss)
    k0 = int(round(t_step / res.Ts))
    i_q = res.i_dq[k0:, 1]
    t = res.t[k0:] - t_step
    band = 0.05 * i_q_step
    outside = np.flatnonzero(np.abs(i_q - i_q_step) > band)
    metrics.update(
        stable=_stable(res, ss, drive.control.i_max),
        overshoot_pct=float(100.0 * (np.max(i_q) - i_q_step) / i_q_step),
        rise_time_samples=float(np.argmax(i_q >= 0.9 * i_q_step) - np.argmax(i_q >= 0.1 * i_q_step)),
        settling_time_samples=_settling_samples(outside, t.size),
        settled=float(outside.size == 0 or outside[-1] + 1 < t.size),
    )
    transient = slice(k0, k0 + int(round(0.01 / res.Ts)))
    metrics["est_err_transient_max"] = float(
        np.max(np.linalg.norm(_estimated_dq(res)[transient] - res.i_dq[transient], axis=1))
    )
    return CaseResult(metrics, _series(res))


def run_speed_step(
    *, seed: int, settle: float, after: float, rpm_from: float, rpm_to: float, **p: Any
) -> CaseResult:
    """Speed control ``rpm_from`` -> ``rpm_to`` at ``settle`` [s], no load, currents from the observer."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),))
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
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.CURRENT_OBSERVER, seed=seed
    )
    ss = _window(res, settle + 0.75 * after, settle + after)
    metrics = _common_metrics(res, ss)
    k0 = int(round(settle / res.Ts))
    rpm = res.omega[k0:] * 60.0 / (2.0 * math.pi * n_p)
    step = rpm_to - rpm_from
    outside = np.flatnonzero(np.abs(rpm - rpm_to) > 0.02 * abs(step))
    speed_ok = abs(float(rpm[-int(0.25 * after / res.Ts) :].mean()) - rpm_to) <= 0.05 * abs(step)
    bounded = bool(np.all(np.linalg.norm(res.i_dq, axis=1) <= 2.0 * drive.control.i_max))
    metrics.update(
        stable=float(speed_ok and bounded),
        speed_overshoot_pct=float(100.0 * (np.max(rpm) - rpm_to) / step),
        speed_settling_time_samples=_settling_samples(outside, rpm.size),
        settled=float(outside.size == 0 or outside[-1] + 1 < rpm.size),
        final_speed_err_rpm=float(rpm[-int(0.25 * after / res.Ts) :].mean() - rpm_to),
    )
    return CaseResult(metrics, _series(res))


def run_low_speed(*, seed: int, duration: float, speed_rpm: float, i_q: float, **p: Any) -> CaseResult:
    """``i_q`` constant at ``speed_rpm`` imposed (000 Fig. 6), currents from the observer."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),))
    profile = _imposed_profile("paper000-low-speed", speed_rpm, Table.constant(i_q), duration)
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.CURRENT_OBSERVER, seed=seed
    )
    ss = _window(res, 0.25 * duration, duration)
    metrics = _common_metrics(res, ss)
    metrics["stable"] = _stable(res, ss, drive.control.i_max)
    return CaseResult(metrics, _series(res))


def run_ripple(
    *, seed: int, settle: float, window: float, speed_rpm: float, i_q: float, **p: Any
) -> CaseResult:
    """Steady-state RMS current ripple at ``speed_rpm`` and ``i_q`` (000 Table II)."""
    drive = _drive((PHASE_NAMES.index(p["phase"]),))
    profile = _imposed_profile("paper000-ripple", speed_rpm, Table.constant(i_q), settle + window)
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.CURRENT_OBSERVER, seed=seed
    )
    ss = _window(res, settle, settle + window)
    metrics = _common_metrics(res, ss)
    metrics["stable"] = _stable(res, ss, drive.control.i_max)
    return CaseResult(metrics, _series(res))


def paper_ripple(observer: str, rho: float, param_case: str) -> float:
    """The paper's Table II value [A] for a case: the linear column, or the rho = 10 column for
    ``rho >= 1`` and the rho = 0.01 column below."""
    col = 2 if observer == "linear" else (0 if rho >= 1.0 else 1)
    return PAPER_TABLE_II[param_case][col]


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


def run_sensor_loss(
    *, seed: int, t_loss: float, after: float, speed_rpm: float, i_q: float, lost: str, **p: Any
) -> CaseResult:
    """Three sensors and the observer alongside; at ``t_loss`` the phases ``lost`` fail and the
    controller switches to the observer's currents without stopping."""
    lost_idx = tuple(PHASE_NAMES.index(c) for c in lost)
    kept = [s for s in range(3) if s not in lost_idx]
    if len(kept) != 1 or p["phase"] != PHASE_NAMES[kept[0]]:
        raise ConfigError(f"lost = {lost!r} must leave exactly the observer's phase {p['phase']!r}")
    drive = _drive((0, 1, 2))
    profile = _imposed_profile("paper000-sensor-loss", speed_rpm, Table.constant(i_q), t_loss + after)
    events = (SensorLoss(t_loss, lost_idx), FeedbackSwitch(t_loss, Feedback.CURRENT_OBSERVER))
    res = simulate(
        drive, profile, estimator=_observer(drive, p), feedback=Feedback.SENSORS, seed=seed, events=events
    )
    k0 = int(round(t_loss / res.Ts))
    ctrl = res.i_dq - res.i_dq_ref
    before = _window(res, t_loss - min(0.02, 0.5 * t_loss), t_loss)
    steady = _window(res, t_loss + 0.5 * after, t_loss + after)
    ripple_after = _rms(ctrl[steady])
    window = max(1, int(round(1e-3 / res.Ts)))
    metrics = _common_metrics(res, steady)
    metrics.update(
        ripple_before=_rms(ctrl[before]),
        ripple_after=ripple_after,
        est_err_before=_rms((_estimated_dq(res) - res.i_dq)[before]),
        recovery_ms=min(1e3 * recovery_time(ctrl[k0:], res.Ts, 2.0 * ripple_after, window), 1e3 * after),
        recovered=float(math.isfinite(recovery_time(ctrl[k0:], res.Ts, 2.0 * ripple_after, window))),
        ctrl_err_max_after=float(np.max(np.linalg.norm(ctrl[k0:], axis=1))),
        i_q_mean_after=float(res.i_dq[steady, 1].mean()),
        stable=_stable(res, steady, drive.control.i_max),
    )
    # the 5 ms criterion on fixed windows: RMS over 5-10 ms after the switch against the steady
    # ripple, and how far the 1 ms rolling RMS strays above that ripple in steady state alone
    # (where recovery_ms picks up noise excursions that have nothing to do with the switch)
    late = _window(res, t_loss + 5e-3, t_loss + 10e-3)
    sq = np.sum(ctrl[steady] ** 2, axis=1)
    rolling = np.sqrt(np.convolve(sq, np.ones(window) / window, mode="valid"))
    metrics.update(
        err_rms_0_5ms=_rms(ctrl[_window(res, t_loss, t_loss + 5e-3)]),
        err_rms_5_10ms=_rms(ctrl[late]),
        ratio_5_10ms=_rms(ctrl[late]) / ripple_after,
        rolling_peak_steady_ratio=float(np.max(rolling)) / ripple_after,
    )
    return CaseResult(metrics, _series(res))


CASE_KINDS: dict[str, CaseKind] = {
    "identifiability": CaseKind(
        run=run_identifiability,
        parameters={
            "speed_rpm_max": Param((float,), 1800.0, "grid speed range +- [rpm]", low=1.0),
            "n_theta": Param((int,), 181, "grid angles over one electrical period", low=8, high=2000),
            "n_omega": Param((int,), 121, "grid speeds (odd: includes standstill)", low=3, high=2000),
            "rho": Param((float,), 10.0, "filter-term weight of the rho > 0 Hessian", low=1e-12),
            "filter_metric": Param((str,), "flux", "filter-term metric", FILTER_METRICS),
            "phase": Param((str,), "a", "sensed phase", PHASE_NAMES),
        },
        doc="000 Theorem 1, Corollary 1, Theorem 5, Figs. 3-4: det J_h, its zeros and conditioning, det H",
    ),
    "torque_step": CaseKind(
        run=run_torque_step,
        parameters=_observer_params(
            settle=Param((float,), 0.1, "time at zero current before the step [s]", low=1e-3),
            after=Param((float,), 0.05, "simulated time after the step [s]", low=1e-3),
            speed_rpm=Param((float,), 1400.0, "imposed speed [rpm]", low=0.0, high=3000.0),
            i_q_step=Param((float,), 10.0, "i_q after the step [A]", low=0.1, high=10.0),
        ),
        doc="000 Fig. 5: torque step i_q 0 -> 10 A at 1400 rpm, FOC on the observer's currents",
        check=_check_observer,
    ),
    "speed_step": CaseKind(
        run=run_speed_step,
        parameters=_observer_params(
            settle=Param((float,), 0.1, "time at the first speed before the step [s]", low=1e-3),
            after=Param((float,), 0.1, "simulated time after the step [s]", low=1e-3),
            rpm_from=Param((float,), 600.0, "initial speed [rpm]", low=0.0, high=3000.0),
            rpm_to=Param((float,), 800.0, "speed after the step [rpm]", low=0.0, high=3000.0),
        ),
        doc="000 Fig. 7: speed step 600 -> 800 rpm, speed PI and FOC on the observer's currents",
        check=_check_observer,
    ),
    "low_speed": CaseKind(
        run=run_low_speed,
        parameters=_observer_params(
            duration=Param(
                (float,), 0.6, "simulated time [s] (0.6 s: one electrical period at 20 rpm)", low=1e-3
            ),
            speed_rpm=Param((float,), 20.0, "imposed speed [rpm]", low=0.0, high=3000.0),
            i_q=Param((float,), 10.0, "i_q reference [A]", low=0.0, high=10.0),
        ),
        doc="000 Fig. 6: i_q = 10 A at 20 rpm (about 1 % of rated speed), FOC on the observer's currents",
        check=_check_observer,
    ),
    "ripple": CaseKind(
        run=run_ripple,
        parameters=_observer_params(
            settle=Param((float,), 0.15, "settling time before the ripple window [s]", low=0.0),
            window=Param((float,), 0.05, "ripple window [s]", low=1e-3),
            speed_rpm=Param((float,), 1400.0, "imposed speed [rpm]", low=0.0, high=3000.0),
            i_q=Param((float,), 10.0, "i_q reference [A]", low=0.0, high=10.0),
        ),
        doc="000 Table II: steady-state RMS current ripple at 1400 rpm for the parameter cases",
        check=_check_observer,
    ),
    "sensor_loss": CaseKind(
        run=run_sensor_loss,
        parameters=_observer_params(
            t_loss=Param((float,), 0.1, "time of the sensor loss and the feedback switch [s]", low=1e-3),
            after=Param((float,), 0.05, "simulated time after the loss [s]", low=5e-3),
            speed_rpm=Param((float,), 1400.0, "imposed speed [rpm]", low=0.0, high=3000.0),
            i_q=Param((float,), 10.0, "i_q reference [A]", low=0.0, high=10.0),
            lost=Param((str,), "bc", "the phases whose sensors fail", ("ab", "ac", "bc")),
        ),
        doc="sensor-fault drive: two of three current sensors fail, FOC switches to the observer",
        check=_check_observer,
    ),
}


# -- figures ---------------------------------------------------------------------------------

#: the panel layout of this module's figures
_figure = partial(new_figure)


def _grid(s: Mapping[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    theta = np.asarray(s["theta"])
    omega = np.asarray(s["omega"])
    n_theta = int(np.argmax(np.diff(omega) != 0)) + 1 if np.any(np.diff(omega) != 0) else theta.size
    shape = (theta.size // n_theta, n_theta)
    return theta.reshape(shape), omega.reshape(shape), np.asarray(s[key]).reshape(shape)


def figure_det_jacobian(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Fig. 3 analogue: det J_h over (theta, omega) and its zero-level set with the eq. 21 zeros."""
    paths = []
    drive = drive_parameters(DRIVE)
    m = drive.motor
    for case, s in series_by_case.items():
        TH, OM, D = _grid(s, "det_J")
        rpm = OM * 60.0 / (2.0 * math.pi * m.n_p)
        fig, ax = _figure(1, 2, width=5.0, height=3.6)
        cs = ax[0, 0].contourf(TH, rpm, D, levels=30, cmap="RdBu_r")
        fig.colorbar(cs, ax=ax[0, 0], label="det J_h [1/H^2]")
        ax[0, 0].set_title("(a) det J_h", fontsize=9)
        ax[0, 1].contour(TH, rpm, D, levels=[0.0], colors="k", linewidths=0.8)
        rows = table[table["case"] == case]
        phase = PHASE_NAMES.index(rows["phase"].iloc[0]) if "phase" in rows.columns and len(rows) else 0
        speeds = np.unique(OM[:, 0])
        zt, zr = [], []
        for w in speeds[:: max(1, speeds.size // 40)]:
            for z in singular_positions(float(w), L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=phase):
                zt.append(z)
                zr.append(w * 60.0 / (2.0 * math.pi * m.n_p))
        ax[0, 1].plot(zt, zr, "r.", ms=3, label="eq. 21")
        ax[0, 1].axhline(0.0, color="k", lw=0.8)
        ax[0, 1].set_title("(b) zero-level set (black) and eq. 21 (red)", fontsize=9)
        ax[0, 1].legend(fontsize=7, loc="upper right")
        for a in ax[0]:
            a.set_xlabel("theta [rad]")
            a.set_ylabel("speed [rpm]")
        fig.suptitle(f"000 Fig. 3 analogue ({case})", fontsize=9)
        paths.append(save_png(fig, out_dir, f"fig3_det_jacobian_{slug(case)}"))
    return paths


def figure_det_hessian(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Fig. 4 analogue: contours of det H with rho = 0 and rho > 0 (log scale)."""
    paths = []
    n_p = drive_parameters(DRIVE).motor.n_p
    for case, s in series_by_case.items():
        fig, ax = _figure(1, 2, width=5.0, height=3.6)
        for j, (key, title) in enumerate((("det_H_rho0", "(a) rho = 0"), ("det_H_rho", "(b) rho > 0"))):
            TH, OM, D = _grid(s, key)
            rpm = OM * 60.0 / (2.0 * math.pi * n_p)
            cs = ax[0, j].contourf(TH, rpm, np.log10(np.maximum(D, 1e-12)), levels=30, cmap="viridis")
            fig.colorbar(cs, ax=ax[0, j], label="log10 det H")
            ax[0, j].set_title(f"{title}: min det H = {np.min(D):.3g}", fontsize=9)
            ax[0, j].set_xlabel("theta [rad]")
            ax[0, j].set_ylabel("speed [rpm]")
        fig.suptitle(f"000 Fig. 4 analogue ({case}); det H <= 1e-12 drawn at 1e-12", fontsize=9)
        paths.append(save_png(fig, out_dir, f"fig4_det_hessian_{slug(case)}"))
    return paths


def _event_time(s: Mapping[str, np.ndarray], event: str) -> float:
    """Time [s] of the first step of the i_q or speed reference, or of the feedback switch."""
    t = np.asarray(s["t"])
    if event == "switch":
        hit = np.flatnonzero(np.asarray(s["fb_from_observer"], dtype=bool))
    else:
        ref = np.asarray(s["i_q_ref" if event == "i_q" else "speed_ref_rpm"])
        hit = np.flatnonzero(np.abs(np.diff(ref)) > 0) + 1
    return float(t[hit[0]]) if hit.size else float(t[0])


def _traces(
    series_by_case: Mapping[str, Mapping[str, np.ndarray]],
    out_dir: Path,
    name: str,
    title: str,
    speed: bool,
    focus: str | None = None,
) -> list[Path]:
    """Currents, torque (and speed) against time; ``focus`` zooms on 10 ms before an event
    (:func:`_event_time`) to the end of the run."""
    paths = []
    for case, s_full in series_by_case.items():
        s = dict(s_full)
        if focus is not None:
            keep = np.asarray(s["t"]) >= _event_time(s, focus) - 0.01
            s = {key: np.asarray(v)[keep] for key, v in s.items()}
        t = 1e3 * np.asarray(s["t"])
        rows = 4 if speed else 3
        fig, ax = _figure(rows)
        ax[0, 0].plot(t, s["i_q_ref"], "k--", lw=0.7, label="reference")
        ax[0, 0].plot(t, s["i_q"], lw=0.7, label="measured (true)")
        ax[0, 0].plot(t, s["i_q_hat"], lw=0.6, label="estimated")
        ax[0, 0].set_ylabel("i_q [A]")
        ax[1, 0].plot(t, s["i_d_ref"], "k--", lw=0.7)
        ax[1, 0].plot(t, s["i_d"], lw=0.7)
        ax[1, 0].plot(t, s["i_d_hat"], lw=0.6)
        ax[1, 0].set_ylabel("i_d [A]")
        ax[2, 0].plot(t, s["T_e"], lw=0.7)
        ax[2, 0].set_ylabel("T_e [N m]")
        if speed:
            ax[3, 0].plot(t, s["speed_ref_rpm"], "k--", lw=0.7)
            ax[3, 0].plot(t, s["speed_rpm"], lw=0.7)
            ax[3, 0].set_ylabel("N [rpm]")
        ax[-1, 0].set_xlabel("t [ms]")
        ax[0, 0].legend(fontsize=7, loc="lower right")
        fig.suptitle(f"{title}: {case}", fontsize=9)
        paths.append(save_png(fig, out_dir, f"{name}_{slug(case)}"))
    return paths


def figure_torque_step(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Fig. 5 analogue, one figure per case: i_q, i_d (reference, true, estimated) and T_e."""
    return _traces(
        series_by_case, out_dir, "fig5_torque_step", "000 Fig. 5 analogue", speed=False, focus="i_q"
    )


def figure_low_speed(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Fig. 6 analogue: 10 A at 20 rpm."""
    return _traces(series_by_case, out_dir, "fig6_low_speed", "000 Fig. 6 analogue", speed=False)


def figure_speed_step(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Fig. 7 analogue: speed step 600 -> 800 rpm with currents, torque and speed."""
    return _traces(
        series_by_case, out_dir, "fig7_speed_step", "000 Fig. 7 analogue", speed=True, focus="speed"
    )


def figure_sensor_loss(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Sensor-loss drive: currents and the control error around the switch to the observer."""
    return _traces(
        series_by_case,
        out_dir,
        "sensor_loss",
        "two sensors lost, switch to the observer",
        speed=False,
        focus="switch",
    )


def figure_table_ii(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """000 Table II analogue: ripple per parameter case, ours (mean over seeds) beside the paper's."""
    sub = table[table["metric"] == "ripple"]
    cases = list(PARAM_CASES)
    others = [c for c in ("observer", "rho", "filter_metric") if c in sub.columns and sub[c].nunique() > 1]
    fig, ax = _figure(1, 1, width=8.0, height=3.6)
    groups = list(sub.groupby(others)) if others else [((), sub)]
    width = 0.8 / (len(groups) + 1)
    x = np.arange(len(cases))
    for j, (key, g) in enumerate(groups):
        means = g.groupby("param_case")["value"].mean()
        y = [float(means.get(c, np.nan)) for c in cases]
        values = key if isinstance(key, tuple) else (key,)
        label = ", ".join(f"{c}={v}" for c, v in zip(others, values)) or "this work"
        ax[0, 0].bar(x + j * width, y, width, label=label)
    for j, (_, g) in enumerate(groups):
        row = g.iloc[0]
        obs = str(row["observer"]) if "observer" in g.columns else "optimization"
        rho = float(row["rho"]) if "rho" in g.columns else 10.0
        y = [paper_ripple(obs, rho, c) for c in cases]
        ax[0, 0].plot(x + j * width, y, "k_", ms=10, mew=2, label="paper" if j == 0 else None)
    ax[0, 0].set_xticks(x + 0.4, cases, fontsize=8)
    ax[0, 0].set_yscale("log")  # unstable cases reach hundreds of amperes
    ax[0, 0].set_ylabel("RMS current ripple [A]")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(
        "000 Table II analogue at 1400 rpm, 10 A (ours: sampled currents, averaged inverter)", fontsize=9
    )
    return [save_png(fig, out_dir, "table2_ripple")]


def figure_rho_sweep(
    table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
) -> list[Path]:
    """Ripple, estimation error and stability against rho (log axis), one curve per parameter case."""
    fig, ax = _figure(3, 1, height=2.0)
    for row, (metric, label) in enumerate(
        (("ripple", "ripple [A]"), ("est_err_rms", "estimation error RMS [A]"), ("stable", "stable (mean)"))
    ):
        sub = table[table["metric"] == metric]
        for case_name, g in sub.groupby("param_case") if "param_case" in sub.columns else [("", sub)]:
            agg = g.groupby("rho")["value"].mean()
            ax[row, 0].plot(agg.index.to_numpy(float), agg.to_numpy(float), "-o", ms=3, label=str(case_name))
        ax[row, 0].set_xscale("log")
        if metric != "stable":
            ax[row, 0].set_yscale("log")
        ax[row, 0].set_ylabel(label, fontsize=8)
    ax[0, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("rho [A^2/Wb^2] (flux metric)")
    fig.suptitle("rho sweep at 1400 rpm, 10 A, FOC on the observer's currents", fontsize=9)
    return [save_png(fig, out_dir, "rho_sweep")]


#: figure functions by name; each draws only for the kind it belongs to
FIGURES: dict[str, FigureFunction] = {
    "fig3_det_jacobian": only_with_metric("det_rel_err_max", figure_det_jacobian),
    "fig4_det_hessian": only_with_metric("det_rel_err_max", figure_det_hessian),
    "fig5_torque_step": only_with_metric("overshoot_pct", figure_torque_step),
    "fig6_low_speed": only_with_column("duration", figure_low_speed),
    "fig7_speed_step": only_with_metric("speed_overshoot_pct", figure_speed_step),
    "table2_ripple": only_with_column("window", figure_table_ii),
    "rho_sweep": only_swept("rho", only_with_column("window", figure_rho_sweep), more_than=2),
    "sensor_loss": only_with_metric("recovery_ms", figure_sensor_loss),
}

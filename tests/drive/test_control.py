"""FOC in closed loop: steady state against closed forms, current-loop bandwidth, MTPA, HF injection."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import expm

from mhe_drive.drive.control import mtpa_d_current, mtpa_torque, pack_control
from mhe_drive.drive.profiles import Profile, Table, rpm_to_omega
from mhe_drive.drive.sets import andersson2018, eull2020, preindl2020
from mhe_drive.signals import inverse_park
from mhe_drive.simulate import simulate

J2 = np.array([[0.0, -1.0], [1.0, 0.0]])


def _steady_run(drive, rpm: float, i_dq: tuple[float, float], duration: float):
    omega = rpm_to_omega(rpm, drive.motor.n_p)
    profile = Profile(
        "steady",
        "fixed speed, constant i_dq",
        drive.name,
        duration,
        "current",
        i_d_ref=Table.constant(i_dq[0]),
        i_q_ref=Table.constant(i_dq[1]),
        speed=Table.constant(omega),
        theta0=0.3,
    )
    return omega, simulate(drive, profile)


def _zoh_steady_voltage(motor, omega: float, Ts: float, i_dq: np.ndarray) -> np.ndarray:
    """dq command whose zero-order-held, mid-interval-rotated image keeps ``i(t_k) = i_dq`` (exact)."""
    L = np.diag([motor.L_d, motor.L_q])
    psi_r = np.array([motor.psi_f, 0.0])
    A = -motor.R * np.linalg.inv(L) - omega * J2
    c = motor.R * np.linalg.inv(L) @ psi_r
    M = np.zeros((5, 5))
    M[:2, :2] = A
    M[:2, 2:4] = np.eye(2)
    M[:2, 4] = c
    M[2:4, 2:4] = -omega * J2
    Phi = expm(M * Ts)
    lam0 = L @ i_dq + psi_r
    rhs = (np.eye(2) - Phi[:2, :2]) @ lam0 - Phi[:2, 4]
    rot = expm(0.5 * omega * Ts * J2)
    return np.linalg.solve(Phi[:2, 2:4] @ rot, rhs)


def test_steady_state_matches_exact_sampled_solution_and_torque() -> None:
    drive = eull2020().ideal()
    m = drive.motor
    i_ref = np.array([-3.0, 8.0])
    omega, r = _steady_run(drive, 1400.0, (i_ref[0], i_ref[1]), 0.6)
    v_sim = r.v_dq_ctrl[-1]
    v_ref = _zoh_steady_voltage(m, omega, drive.Ts, i_ref)
    assert np.linalg.norm(v_sim - v_ref) <= 1e-6 * np.linalg.norm(v_ref)
    np.testing.assert_allclose(r.i_dq[-1], i_ref, rtol=1e-6)
    T_ref = 1.5 * m.n_p * (m.psi_f + (m.L_d - m.L_q) * i_ref[0]) * i_ref[1]
    assert abs(r.T_e[-1] - T_ref) <= 1e-6 * abs(T_ref)
    # the continuous-time steady state differs by the sampling only: O((omega Ts)^2)
    v_ct = m.R * i_ref + omega * J2 @ (np.diag([m.L_d, m.L_q]) @ i_ref + [m.psi_f, 0.0])
    assert np.linalg.norm(v_sim - v_ct) <= (omega * drive.Ts) ** 2 * np.linalg.norm(v_ct)


def test_steady_state_matches_continuous_equations_at_low_speed() -> None:
    drive = eull2020().ideal()
    m = drive.motor
    i_ref = np.array([0.0, 10.0])
    omega, r = _steady_run(drive, 20.0, (0.0, 10.0), 0.6)
    v_ct = m.R * i_ref + omega * J2 @ (np.diag([m.L_d, m.L_q]) @ i_ref + [m.psi_f, 0.0])
    assert np.linalg.norm(r.v_dq_ctrl[-1] - v_ct) <= 1e-6 * np.linalg.norm(v_ct)
    assert abs(r.T_e[-1] - 1.5 * m.n_p * m.psi_f * 10.0) <= 1e-6 * 26.2


@pytest.mark.parametrize("make", [andersson2018, preindl2020])
def test_current_step_rise_time_matches_design_bandwidth(make) -> None:
    drive = make().ideal()
    drive = replace(drive, control=replace(drive.control, V_hf=0.0))
    step = 0.05 * drive.control.i_max  # small: stays inside the voltage limit
    t_step = 20 * drive.Ts
    profile = Profile(
        "step",
        "q-current step at standstill",
        drive.name,
        t_step + 10.0 / drive.control.f_i,
        "current",
        i_q_ref=Table.steps(0.0, [(t_step, step)]),
        speed=Table.constant(0.0),
    )
    r = simulate(drive, profile)
    k0 = int(round(t_step / drive.Ts))
    y = r.i_dq[k0:, 1] / step
    t = r.t[k0:] - t_step
    k95 = int(np.argmax(y >= 0.95))  # the rise is monotone up to here
    assert np.all(np.diff(y[: k95 + 1]) >= 0)
    # 10 % and 90 % crossings, linearly interpolated between samples
    t_r = float(np.interp(0.9, y[: k95 + 1], t[: k95 + 1]) - np.interp(0.1, y[: k95 + 1], t[: k95 + 1]))
    t_r_design = math.log(9.0) / (2.0 * math.pi * drive.control.f_i)
    assert abs(t_r - t_r_design) <= 0.2 * t_r_design, (t_r, t_r_design)


def test_mtpa_point_maximizes_torque_per_ampere() -> None:
    m = andersson2018().motor
    for i_s in (20.0, 80.0, 150.0):
        i_d = mtpa_d_current(m.L_d, m.L_q, m.psi_f, i_s)
        beta = math.atan2(math.sqrt(i_s**2 - i_d**2), i_d)

        def T(b: float, i_s: float = i_s) -> float:
            d, q = i_s * math.cos(b), i_s * math.sin(b)
            return 1.5 * m.n_p * (m.psi_f + (m.L_d - m.L_q) * d) * q

        h = 1e-5
        assert abs(T(beta + h) - T(beta - h)) / (2 * h) <= 1e-6 * T(beta)
        assert T(beta) == pytest.approx(mtpa_torque(m.n_p, m.L_d, m.L_q, m.psi_f, i_s), rel=1e-12)


def test_torque_reference_is_reached_on_the_mtpa_curve() -> None:
    drive = andersson2018().ideal()
    profile = Profile(
        "torque",
        "MTPA torque step",
        drive.name,
        0.3,
        "torque",
        torque_ref=Table.steps(0.0, [(0.01, 40.0)]),
        speed=Table.constant(rpm_to_omega(500.0, 5)),
    )
    r = simulate(drive, profile)
    assert r.T_e[-1] == pytest.approx(40.0, rel=1e-5)
    m = drive.motor
    i_s = float(np.hypot(*r.i_dq_ref[-1]))
    assert r.i_dq_ref[-1, 0] == pytest.approx(mtpa_d_current(m.L_d, m.L_q, m.psi_f, i_s), rel=1e-9)
    assert pack_control(drive, "torque")["T_max"][0] == pytest.approx(
        mtpa_torque(m.n_p, m.L_d, m.L_q, m.psi_f, drive.control.i_max)
    )


def test_hf_injection_amplitude_scales_to_zero_at_fifteen_percent_speed() -> None:
    drive = preindl2020().ideal()
    W = drive.rated.omega(drive.motor.n_p)
    amplitudes = []
    for frac in (0.0, 0.075, 0.2):
        profile = Profile(
            "hf",
            "zero current at imposed speed",
            drive.name,
            0.1,
            "current",
            speed=Table.constant(frac * W),
        )
        r = simulate(drive, profile)
        n = 400  # 20 ms = 100 periods of the 5 kHz injection
        # commanded voltage minus its fundamental (the controller's dq output rotated back)
        th = r.theta_fb[-n - 1 : -1] + 1.5 * r.omega_fb[-n - 1 : -1] * drive.Ts
        v_dq = r.v_dq_ctrl[-n - 1 : -1]
        fund = np.column_stack(inverse_park(th, v_dq[:, 0], v_dq[:, 1]))
        hf = r.v_ab[-n:] - fund
        amplitudes.append(float(np.max(np.hypot(hf[:, 0], hf[:, 1]))))
    assert amplitudes[0] == pytest.approx(120.0, rel=1e-9)
    assert amplitudes[1] == pytest.approx(60.0, rel=1e-3)
    assert amplitudes[2] == pytest.approx(0.0, abs=1e-9)

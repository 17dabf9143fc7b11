"""The plant against scipy's solve_ivp, its step-size convergence, energy balance, and the flux maps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mhe_drive.drive.magnetics import FluxMap, saturation_from_targets
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.drive.plant import plant_response
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import eull2020, preindl2020, preindl2020_saturated
from mhe_drive.simulate import simulate


def _current(motor: MotorParameters, sat, lam: np.ndarray) -> np.ndarray:
    """i_dq = grad W(lambda), written out from the model's energy (independent of the package)."""
    x = lam[0] - motor.psi_f
    q = lam[1]
    i_d = x / motor.L_d
    i_q = q / motor.L_q
    if sat is not None:
        ax, aq = abs(x), abs(q)
        i_d += sat.a_dd * ax**sat.S * x + sat.a_dq / (sat.V + 2) * ax**sat.U * x * aq ** (sat.V + 2)
        i_q += sat.a_qq * aq**sat.T * q + sat.a_dq / (sat.U + 2) * ax ** (sat.U + 2) * aq**sat.V * q
    return np.array([i_d, i_q])


def _reference(drive, v_ab, x0, load_t, load_y):
    m = drive.motor
    J_m, B = drive.mechanics.J_m, drive.mechanics.B
    sat = drive.saturation

    def f(t, x, v):
        lam, omega, theta = x[:2], x[2], x[3]
        i = _current(m, sat, lam)
        c, s = np.cos(theta), np.sin(theta)
        v_dq = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])
        dlam = v_dq - m.R * i - omega * np.array([-lam[1], lam[0]])
        T_e = 1.5 * m.n_p * (lam[0] * i[1] - lam[1] * i[0])
        T_L = np.interp(t, load_t, load_y)
        return [dlam[0], dlam[1], m.n_p / J_m * (T_e - T_L - B * omega / m.n_p), omega]

    xs = [np.asarray(x0, float)]
    for k, v in enumerate(v_ab):
        sol = solve_ivp(
            f, (k * drive.Ts, (k + 1) * drive.Ts), xs[-1], args=(v,), method="DOP853", rtol=1e-12, atol=1e-12
        )
        xs.append(sol.y[:, -1])
    return np.array(xs)


@pytest.mark.parametrize("make", [eull2020, preindl2020_saturated])
def test_plant_agrees_with_solve_ivp_on_random_voltages(make) -> None:
    rng = np.random.default_rng(7)
    drive = replace(make().ideal(), n_sub=4)
    n = 150
    v_ab = rng.uniform(-250.0, 250.0, size=(n, 2))
    load_t = np.array([0.0, n * drive.Ts])
    load_y = np.array([0.0, 20.0])
    omega0, theta0, i0 = 400.0, 0.4, (-2.0, 6.0)
    resp = plant_response(drive, v_ab, i_dq0=i0, omega0=omega0, theta0=theta0, load=(load_t, load_y))
    fm = FluxMap(drive.motor, drive.saturation)
    lam0 = fm.flux(np.array(i0))
    ref = _reference(drive, v_ab, [lam0[0], lam0[1], omega0, theta0], load_t, load_y)
    i_ref = np.array([_current(drive.motor, drive.saturation, x[:2]) for x in ref])
    scale = np.max(np.abs(i_ref))
    assert np.max(np.abs(resp.i_dq - i_ref)) <= 1e-6 * scale
    assert np.max(np.abs(resp.omega - ref[:, 2])) <= 1e-6 * np.max(np.abs(ref[:, 2]))
    assert np.max(np.abs(resp.theta - ref[:, 3])) <= 1e-6 * np.max(np.abs(ref[:, 3]))


def test_imposed_speed_integrates_the_angle_exactly() -> None:
    drive = eull2020().ideal()
    n = 100
    t_b = np.array([0.0, 2e-3, 2e-3, 5e-3])
    w_b = np.array([100.0, 300.0, -50.0, 0.0])
    resp = plant_response(drive, np.zeros((n, 2)), omega0=100.0, speed=(t_b, w_b))
    t = resp.t
    # exact integral of the piecewise-linear speed (a step from 300 to -50 rad/s at 2 ms)
    s = t - 2e-3
    theta = np.where(t <= 2e-3, 100.0 * t + 5.0e4 * t**2, 0.4 - 50.0 * s + 50.0 / 6e-3 * s**2)
    np.testing.assert_allclose(resp.theta, theta, atol=1e-9)
    np.testing.assert_allclose(resp.omega[t > 2e-3], np.interp(t[t > 2e-3], t_b[2:], w_b[2:]), atol=1e-12)


@pytest.mark.parametrize("make", [eull2020, preindl2020_saturated])
def test_halving_the_integration_step_changes_currents_below_1e6(make) -> None:
    drive = make()  # with sensor noise and ADC quantization
    drive = replace(drive, inverter=drive.inverter.ideal())
    profile = get_profile("eull2020-torque-step")
    r4 = simulate(replace(drive, n_sub=4), profile, duration=0.1, seed=3)
    r8 = simulate(replace(drive, n_sub=8), profile, duration=0.1, seed=3)
    scale = np.max(np.abs(r8.i_abc))
    assert np.max(np.abs(r4.i_abc - r8.i_abc)) <= 1e-6 * scale


def test_dead_time_plant_converges_with_the_sub_step() -> None:
    # ideal sensors: a quantizer turns any tiny plant difference into a flipped LSB
    drive = eull2020()
    drive = replace(drive, sensors=drive.sensors.ideal())
    profile = get_profile("eull2020-torque-step")
    r = {n: simulate(replace(drive, n_sub=n), profile, duration=0.1, seed=3) for n in (4, 8, 16)}
    scale = np.max(np.abs(r[16].i_abc))
    d48 = np.max(np.abs(r[4].i_abc - r[8].i_abc)) / scale
    d816 = np.max(np.abs(r[8].i_abc - r[16].i_abc)) / scale
    assert d48 <= 2e-5
    assert d816 <= 0.5 * d48  # converging


@pytest.mark.parametrize("make", [preindl2020, preindl2020_saturated])
def test_energy_balance_over_a_transient(make) -> None:
    drive = make()  # with dead time, sensor noise and HF injection
    r = simulate(drive, get_profile("preindl2020-speed"), duration=0.12, seed=1)
    d_in = r.E_in[-1] - r.E_in[0]
    d_out = (r.E_cu[-1] - r.E_cu[0]) + (r.E_mech[-1] - r.E_mech[0]) + (r.W_mag[-1] - r.W_mag[0])
    assert abs(d_in) > 10.0  # a real transient
    assert abs(d_in - d_out) <= 1e-4 * abs(d_in)
    # the electromechanical energy went into kinetic energy and friction (no load before 0.2 s)
    J_m, B, n_p = drive.mechanics.J_m, drive.mechanics.B, drive.motor.n_p
    w_m = r.omega / n_p
    kinetic = 0.5 * J_m * (w_m[-1] ** 2 - w_m[0] ** 2)
    friction = np.trapezoid(B * w_m**2, r.t)
    assert np.all(r.T_L == 0.0)
    assert r.E_mech[-1] - r.E_mech[0] == pytest.approx(kinetic + friction, rel=1e-3)


def test_flux_map_inverse_and_gradient() -> None:
    motor = preindl2020().motor
    sat = saturation_from_targets(motor, i_ref=20.0, drop_d=0.1, drop_q=0.2, a_dq=1.0e3)
    fm = FluxMap(motor, sat)
    rng = np.random.default_rng(11)
    for i_dq in rng.uniform(-25.0, 25.0, size=(20, 2)):
        lam = fm.flux(i_dq)
        np.testing.assert_allclose(fm.current(lam), i_dq, atol=1e-10)
        h = 1e-7
        grad = [
            (fm.energy(lam + e) - fm.energy(lam - e)) / (2 * h) for e in (np.array([h, 0]), np.array([0, h]))
        ]
        np.testing.assert_allclose(grad, i_dq, rtol=1e-5, atol=1e-5)
    # the design targets: apparent inductance drops at 20 A
    assert (fm.flux(np.array([0.0, 20.0]))[1] / 20.0) == pytest.approx(0.8 * motor.L_q, rel=1e-3)
    assert ((fm.flux(np.array([20.0, 0.0]))[0] - motor.psi_f) / 20.0) == pytest.approx(
        0.9 * motor.L_d, rel=1e-3
    )
    # the linear map is the closed form
    lin = FluxMap(motor)
    np.testing.assert_allclose(
        lin.flux(np.array([3.0, 4.0])), [motor.psi_f + 3.0 * motor.L_d, 4.0 * motor.L_q]
    )

"""Sensors (noise, offset, gain, quantization, selection, encoder) and the inverter's dead time."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.inverter import applied_voltage, limit_hexagon, pack_inverter
from mhe_drive.drive.parameters import InverterParameters, SensorParameters
from mhe_drive.drive.profiles import Profile, Table
from mhe_drive.drive.sets import preindl2020
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import simulate


def _run(sensors: SensorParameters, seed: int = 0, rpm_omega: float = 200.0):
    d = preindl2020().ideal()
    d = replace(d, sensors=sensors, control=replace(d.control, V_hf=0.0))
    prof = Profile(
        "s", "s", d.name, 0.05, "current", i_q_ref=Table.constant(5.0), speed=Table.constant(rpm_omega)
    )
    return simulate(d, prof, seed=seed)


def test_noise_gain_offset_statistics_and_seeding() -> None:
    s = SensorParameters(gain=(1.02, 1.0, 0.98), offset=(0.1, -0.2, 0.0), noise_std=(0.05, 0.1, 0.0))
    r = _run(s, seed=5)
    err = r.i_abc_meas - r.i_abc * np.array([1.02, 1.0, 0.98]) - np.array([0.1, -0.2, 0.0])
    assert np.std(err[:, 0]) == pytest.approx(0.05, rel=0.05)
    assert np.std(err[:, 1]) == pytest.approx(0.1, rel=0.05)
    assert np.max(np.abs(err[:, 2])) <= 1e-12
    assert abs(np.mean(err[:, 0])) < 4 * 0.05 / math.sqrt(len(r.t))
    np.testing.assert_array_equal(_run(s, seed=5).i_abc_meas, r.i_abc_meas)
    assert not np.array_equal(_run(s, seed=6).i_abc_meas, r.i_abc_meas)


def test_adc_quantization_and_sensor_selection() -> None:
    s = SensorParameters(phases=(0, 2), adc_bits=10, adc_full_scale=20.0)
    r = _run(s)
    lsb = 40.0 / 1024
    assert np.all(np.isnan(r.i_abc_meas[:, 1]))
    q = r.i_abc_meas[:, [0, 2]] / lsb
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)
    assert np.max(np.abs(r.i_abc_meas[:, [0, 2]] - r.i_abc[:, [0, 2]])) <= 0.5 * lsb + 1e-12


def test_encoder_quantization_and_difference_speed() -> None:
    counts = 1024
    r = _run(SensorParameters(encoder_counts=counts), rpm_omega=200.0)
    step = 5 * 2 * math.pi / counts  # electrical angle per count (5 pole pairs)
    err = wrap_to_pi(r.theta - r.theta_meas)
    assert np.all(err >= -1e-9) and np.all(err < step + 1e-9)
    # mean of the differenced speed equals the true speed
    assert np.mean(r.omega_meas[1:]) == pytest.approx(200.0, rel=2 * step / (200.0 * r.t[-1]))


def test_dead_time_error_is_minus_ti_over_tsw_vdc_sign_i_per_phase() -> None:
    inv = pack_inverter(InverterParameters(V_dc=800.0, T_sw=100e-6, T_i=0.3e-6, V_on=1.0))[0]
    dv = 800.0 * 0.3e-6 / 100e-6 + 1.0
    i_abc = np.array([5.0, -2.0, -3.0])
    v_a, v_b = applied_voltage(inv, 100.0, 50.0, *i_abc)
    e = -dv * np.sign(i_abc)
    T = (2.0 / 3.0) * np.array([[1, -0.5, -0.5], [0, math.sqrt(3) / 2, -math.sqrt(3) / 2]])
    np.testing.assert_allclose([v_a - 100.0, v_b - 50.0], T @ e, rtol=1e-12, atol=1e-12)
    # the hexagon: a vector beyond it is scaled to the boundary, inside it is unchanged
    w_a, w_b = limit_hexagon(inv, 1000.0, 0.0)
    assert (w_a, w_b) == pytest.approx((800.0 * 2 / 3, 0.0))
    assert limit_hexagon(inv, 300.0, 100.0) == (300.0, 100.0)

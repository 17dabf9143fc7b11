"""The motor family: reproducible draws within the stated ranges, rated points inside the
inverter's voltage, drives that build and track their references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mhe_drive.drive.control import pack_control
from mhe_drive.drive.family import (
    FAMILY_PROFILES,
    SAMPLING_FREQUENCIES,
    cold_start_profile,
    family_profile,
    motor_family,
    scaled_drive,
)
from mhe_drive.errors import ConfigError
from mhe_drive.simulate import simulate

FAMILY = motor_family()


def test_reproducible_for_a_seed_and_independent_of_the_size():
    assert motor_family(40, 0) == FAMILY
    assert motor_family(5, 0) == FAMILY[:5]
    other = motor_family(40, 1)
    assert all(a.motor != b.motor for a, b in zip(FAMILY, other))


def test_ranges_as_specified():
    assert len(FAMILY) == 40
    assert {m.motor.n_p for m in FAMILY} <= set(range(2, 9))
    assert len({m.motor.n_p for m in FAMILY}) >= 5
    for m in FAMILY:
        assert 300.0 <= m.rated_power <= 50e3
        assert 1000.0 <= m.rated_speed_rpm <= 6000.0
        assert m.f_s in SAMPLING_FREQUENCIES
        assert 1.0 <= m.motor.L_q / m.motor.L_d <= 3.0
        r_pu = m.motor.R * m.rated_current / m.V_rated  # R over the base impedance V_r / I_r
        assert 0.005 <= r_pu <= 0.08
        x_q = m.rated_speed_rpm * 2 * math.pi / 60 * m.motor.n_p * m.motor.L_q * m.rated_current / m.V_rated
        assert 0.3 <= x_q <= 0.8
        assert math.isclose(m.rated_torque * m.rated_speed_rpm * 2 * math.pi / 60, m.rated_power)
    surface = [m for m in FAMILY if m.motor.L_q == m.motor.L_d]
    assert 5 <= len(surface) < 40
    assert max(m.saliency for m in FAMILY) > 2.5
    powers = np.log10([m.rated_power for m in FAMILY])
    assert powers.min() < 3.0 and powers.max() > 4.3  # spread over the decades


def _rated_point_independently(m):
    """Best current angle for rated torque at rated current (grid search over the torque
    equation), and the steady-state dq voltages there."""
    mp = m.motor
    beta = np.linspace(0.0, math.pi / 2, 200001)  # angle of the current from the q axis toward -d
    i_d, i_q = -m.rated_current * np.sin(beta), m.rated_current * np.cos(beta)
    torque = 1.5 * mp.n_p * (mp.psi_f * i_q + (mp.L_d - mp.L_q) * i_d * i_q)
    j = int(np.argmax(torque))
    w = m.omega_rated
    v_d = mp.R * i_d[j] - w * mp.L_q * i_q[j]
    v_q = mp.R * i_q[j] + w * (mp.L_d * i_d[j] + mp.psi_f)
    return torque[j], math.hypot(v_d, v_q)


@pytest.mark.parametrize("m", FAMILY, ids=lambda m: m.name)
def test_rated_point_within_the_voltage_limit(m):
    torque, v = _rated_point_independently(m)
    assert torque == pytest.approx(m.rated_torque, rel=1e-6)
    drive = scaled_drive(m)
    assert v <= 0.9 * drive.inverter.V_dc / math.sqrt(3.0)
    assert drive.control.i_max == pytest.approx(1.5 * m.rated_current)
    assert drive.Ts == drive.inverter.T_sw == pytest.approx(1.0 / m.f_s)
    assert 1e-6 <= drive.inverter.T_i <= 3e-6
    assert drive.control.mtpa == (m.saliency > 1.0)
    pack_control(drive, "speed")  # the current bandwidth is realizable at this Ts


def test_profiles_and_unknown_name():
    m = FAMILY[3]
    W = m.omega_rated
    for name in FAMILY_PROFILES:
        p = family_profile(m, name)
        assert 0.2 <= p.duration <= 0.6
    rev = family_profile(m, "reversal")
    assert rev.speed_ref(0.0) == pytest.approx(0.5 * W)
    assert rev.speed_ref(rev.duration) == pytest.approx(-0.5 * W)
    step = family_profile(m, "torque_step")
    assert step.speed is not None and step.speed(0.2) == pytest.approx(0.5 * W)
    assert step.torque_ref(0.2) == pytest.approx(m.rated_torque)
    with pytest.raises(ConfigError, match="unknown profile"):
        family_profile(m, "sprint")
    cold = cold_start_profile(m, 0.3, 1.0)
    assert cold.theta0 == 1.0 and cold.speed is not None and cold.speed(0.05) == pytest.approx(0.3 * W)


@pytest.mark.parametrize("index", [0, 9, 38])
def test_a_member_tracks_rated_torque_and_speed(index):
    m = FAMILY[index]
    drive = scaled_drive(m)
    p = family_profile(m, "torque_step")
    r = simulate(drive, p, seed=0)
    tail = r.t > p.duration - 0.05
    assert np.max(np.abs(r.T_e[tail] - m.rated_torque)) < 0.05 * m.rated_torque
    assert np.max(np.linalg.norm(r.i_dq[tail] - r.i_dq_ref[tail], axis=1)) < 0.1 * m.rated_current
    p = family_profile(m, "speed_step")
    r = simulate(drive, p, seed=0)
    tail = r.t > p.duration - 0.02
    assert np.max(np.abs(r.omega[tail] - 0.8 * m.omega_rated)) < 0.02 * m.omega_rated

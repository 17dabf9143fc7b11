"""Invalid parameters raise ParameterError / ConfigError naming the parameter; the named sets and profiles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.parameters import (
    ControlParameters,
    DriveParameters,
    InverterParameters,
    MechanicalParameters,
    MotorParameters,
    SensorParameters,
)
from mhe_drive.drive.profiles import Table, available_profiles, get_profile
from mhe_drive.drive.sets import DRIVES, drive_parameters, preindl2020
from mhe_drive.errors import ConfigError, ParameterError


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: MotorParameters(5, 0.4, 0.0, 12.9e-3, 0.35), "L_d"),
        (lambda: MotorParameters(5, 0.4, 10.5e-3, -1e-3, 0.35), "L_q"),
        (lambda: MechanicalParameters(J_m=0.0), "J_m"),
        (lambda: InverterParameters(V_dc=700.0, T_sw=0.0), "T_sw"),
        (lambda: InverterParameters(V_dc=700.0, T_sw=100e-6, T_i=200e-6), "T_i"),
        (lambda: SensorParameters(phases=(0, 3)), "phases"),
        (lambda: SensorParameters(noise_std=(0.1, -0.1, 0.0)), "noise_std"),
        (lambda: ControlParameters(f_i=-1.0, f_w=2.0, i_max=10.0), "f_i"),
        (lambda: replace(preindl2020(), Ts=0.0), "Ts"),
        (lambda: replace(preindl2020(), Ts=-5e-5), "Ts"),
        (lambda: replace(preindl2020(), n_sub=0), "n_sub"),
        (lambda: replace(preindl2020(), n_sub=2.0), "n_sub"),
    ],
)
def test_invalid_parameters_raise_naming_the_parameter(build, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        build()


def test_errors_subclass_value_error() -> None:
    with pytest.raises(ValueError):
        MechanicalParameters(J_m=-1.0)


def test_unknown_profile_and_drive_list_the_known_names() -> None:
    with pytest.raises(ConfigError, match="preindl2020-speed") as info:
        get_profile("no-such-profile")
    assert "no-such-profile" in str(info.value)
    with pytest.raises(ConfigError, match="andersson2018"):
        drive_parameters("nope")


def test_named_sets_follow_the_papers_tables() -> None:
    e, a, p = (drive_parameters(n) for n in ("eull2020", "andersson2018", "preindl2020"))
    assert (e.motor.R, e.motor.L_d, e.motor.L_q, e.motor.psi_f, e.inverter.V_dc) == (
        0.4,
        10.5e-3,
        12.9e-3,
        0.3491,
        700.0,
    )
    assert (a.motor.L_d, a.motor.L_q, a.motor.psi_f, a.motor.R, a.Ts) == (
        183e-6,
        416e-6,
        48.1e-3,
        13.2e-3,
        125e-6,
    )
    assert (a.control.f_i, a.control.f_w) == (200.0, 2.0)
    assert (p.inverter.V_dc, p.inverter.T_sw, p.inverter.T_i, p.Ts, p.control.f_i) == (
        800.0,
        100e-6,
        0.3e-6,
        50e-6,
        1e3,
    )
    assert (p.control.V_hf, p.control.f_hf, p.control.hf_speed_fraction) == (120.0, 5e3, 0.15)
    assert all(isinstance(DRIVES[n](), DriveParameters) for n in DRIVES)


def test_every_profile_builds_for_its_drive() -> None:
    for name in available_profiles():
        prof = get_profile(name)
        assert prof.name == name
        drive_parameters(prof.drive)


def test_preindl2020_speed_profile_steps() -> None:
    prof = get_profile("preindl2020-speed")
    d = drive_parameters("preindl2020")
    W = d.rated.omega(d.motor.n_p)
    T_r = d.rated.torque
    t = np.array([5e-3, 10e-3, 50e-3, 100e-3, 150e-3, 399e-3, 400e-3, 450e-3])
    np.testing.assert_allclose(prof.speed_ref(t) / W, [0, -0.6, -0.6, 0.6, 0.6, 0.6, 0.0, 0.0], atol=1e-12)
    t = np.array([150e-3, 200e-3, 249e-3, 250e-3, 300e-3, 350e-3])
    np.testing.assert_allclose(prof.load(t) / T_r, [0, 0.75, 0.75, -0.75, 0.0, 0.0], atol=1e-12)


def test_table_steps_ramps_and_triangle() -> None:
    tab = Table((0.0, 1.0, 1.0, 3.0), (0.0, 2.0, -1.0, 3.0))
    np.testing.assert_allclose(tab(np.array([-1.0, 0.5, 1.0, 2.0, 5.0])), [0.0, 1.0, -1.0, 1.0, 3.0])
    tri = Table.triangle(2.0, 1.0e3, 2e-3)
    t = np.linspace(0.0, 2e-3, 81)
    expected = 2.0 * (2.0 / np.pi) * np.arcsin(np.sin(2.0 * np.pi * 1.0e3 * t))
    np.testing.assert_allclose(tri(t), expected, atol=1e-9)
    with pytest.raises(ConfigError, match="non-decreasing"):
        Table((0.0, 2.0, 1.0), (0.0, 0.0, 0.0))


def test_too_high_current_bandwidth_is_rejected() -> None:
    from mhe_drive.drive.control import pack_control

    d = preindl2020()
    with pytest.raises(ParameterError, match="f_i"):
        pack_control(replace(d, control=replace(d.control, f_i=5e3)), "speed")

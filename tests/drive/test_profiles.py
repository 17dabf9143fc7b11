"""The papers' profiles run as described (sensor feedback)."""

from __future__ import annotations

import numpy as np
import pytest

from mhe_drive.drive.profiles import get_profile, rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.simulate import simulate


def _run(name: str):
    profile = get_profile(name)
    drive = drive_parameters(profile.drive)
    return drive, simulate(drive, profile, seed=0)


def test_andersson2018_reversal_at_no_load_then_generating() -> None:
    drive, r = _run("andersson2018-reversal")
    n_p = drive.motor.n_p
    crossings = np.flatnonzero((r.omega[:-1] > 0) != (r.omega[1:] > 0))
    assert crossings.size == 1
    t0 = r.t[crossings[0]]
    assert t0 == pytest.approx(2.5, abs=1.5 * r.Ts)  # the imposed ramp crosses zero at 2.5 s
    assert abs(r.T_e[crossings[0]]) < 0.5  # no load at the reversal
    motoring = (r.t > 1.0) & (r.t < 1.5)
    assert np.all(r.T_e[motoring] > 25.0) and np.all(r.omega[motoring] > 0.0)
    gen = (r.t > 4.0) & (r.t < 4.5)
    assert np.all(r.T_e[gen] > 25.0) and np.all(r.omega[gen] < 0.0)
    assert r.omega[-1] == pytest.approx(rpm_to_omega(-1000.0, n_p), rel=0.01)


def test_eull2020_torque_step_reaches_10_A() -> None:
    drive, r = _run("eull2020-torque-step")
    k = int(round(3.5e-3 / drive.Ts))
    # dead time and sensor noise leave a ripple of the order of paper 000 Table II (0.2-0.4 A)
    assert np.sqrt(np.mean((r.i_dq[k:] - [0.0, 10.0]) ** 2)) < 0.3
    assert np.mean(r.i_dq[k:, 1]) == pytest.approx(10.0, abs=0.05)
    assert np.mean(r.T_e[k:]) == pytest.approx(1.5 * 5 * 0.3491 * 10.0, rel=0.01)


def test_eull2020_speed_step_without_overshoot() -> None:
    drive, r = _run("eull2020-speed-step")
    w800 = rpm_to_omega(800.0, drive.motor.n_p)
    assert np.max(r.omega) <= 1.01 * w800
    assert r.omega[-1] == pytest.approx(w800, rel=2e-3)
    assert np.max(np.abs(r.i_dq[:, 1])) <= drive.control.i_max * 1.05

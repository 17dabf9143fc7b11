"""The active-flux observer (001 eq. 24), open loop on recorded data and closed loop."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.af_observer import make_estimator
from mhe_drive.estimators.mhe import make_estimator as make_mhe
from mhe_drive.estimators.registry import make_estimator as make_named
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import simulate

DRIVE = drive_parameters("andersson2018")
MOTOR = DRIVE.motor
Ts = DRIVE.Ts
#: paper 001's Q-PLL bandwidth: the tests on its drive check the observer as the paper runs it
#: (the nameplate default, 100 Hz at 8 kHz, passes more of the uncompensated inverter error's
#: angle ripple: up to 10 deg on these logs)
PAPER = {"pll_bandwidth": 20.0}


@pytest.fixture(scope="module")
def steady_log():
    """0.3 s at 1000 rpm, rated torque step at 0.1 s, sensor feedback."""
    run = simulate(DRIVE, get_profile("andersson2018-torque-step"), duration=0.3, seed=4)
    return run, RecordedLog(t=run.t, Ts=Ts, v_ab=run.v_ab, i_abc=run.i_abc_meas)


def angle_error_deg(est, run, log) -> np.ndarray:
    est.reset(float(run.theta[0]), float(run.omega[0]))
    theta = np.array([est.step(m).theta for m in measurements(log)])
    return np.degrees(np.abs(wrap_to_pi(theta - run.theta)))


def test_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="gain.*allowed"):
        make_estimator(MOTOR, Ts, gain=1.0)
    with pytest.raises(ConfigError, match="comp_bandwidth"):
        make_estimator(MOTOR, Ts, comp_bandwidth=-1.0)
    assert make_named("af-observer", MOTOR, Ts).provides == frozenset({"theta", "omega"})


def test_open_loop_on_a_log(steady_log) -> None:
    run, log = steady_log
    err = angle_error_deg(make_estimator(MOTOR, Ts, **PAPER), run, log)
    assert err[400:].max() < 8.0
    assert np.sqrt(np.mean(err[400:] ** 2)) < 4.0


def test_compensation_removes_a_voltage_offset(steady_log) -> None:
    """A 3 V offset on the recorded voltage: the integrator would drift by 3 V x t; the
    current-model compensation holds the flux, a much weaker one does not."""
    run, log = steady_log
    biased = replace(log, v_ab=log.v_ab + np.array([3.0, 0.0]))
    err_comp = angle_error_deg(make_estimator(MOTOR, Ts, comp_bandwidth=5.0, **PAPER), run, biased)
    err_weak = angle_error_deg(make_estimator(MOTOR, Ts, comp_bandwidth=0.05, **PAPER), run, biased)
    assert err_comp[-800:].max() < 10.0
    assert err_weak[-800:].max() > 2 * err_comp[-800:].max()


def test_flux_estimate_is_the_active_flux(steady_log) -> None:
    """|lambda_a| tracks psi_f + (L_d - L_q) i_d (001 eq. 1) in steady state."""
    run, log = steady_log
    est = make_estimator(MOTOR, Ts, **PAPER)
    est.reset(float(run.theta[0]), float(run.omega[0]))
    mag = np.array([np.hypot(*est.step(m).info["lambda_a"]) for m in measurements(log)])
    lam_a = MOTOR.psi_f + (MOTOR.L_d - MOTOR.L_q) * run.i_dq[:, 0]
    for sl in (slice(600, 800), slice(2000, 2400)):
        np.testing.assert_allclose(mag[sl], lam_a[sl], rtol=0.1)


def test_closed_loop_sensorless_short_run() -> None:
    est = make_estimator(MOTOR, Ts)
    run = simulate(
        DRIVE,
        get_profile("andersson2018-torque-step"),
        duration=0.3,
        estimator=est,
        feedback=Feedback.SENSORLESS,
    )
    err = np.degrees(np.abs(wrap_to_pi(run.theta_hat - run.theta)))
    assert err.max() < 12.0
    assert abs(run.T_e[-1] - 65.0) < 10.0


def test_inverter_error_is_added_at_the_mean_current() -> None:
    """The voltage integrated over ``[t_{k-1}, t_k)`` is ``v + dv_ab((i_{k-1} + i_k) / 2)``."""
    from mhe_drive.estimators._common import InverterModel
    from mhe_drive.estimators.base import Measurement
    from mhe_drive.signals import inverse_clarke

    dv, band = 2.56, 1.5
    i_ab = [np.array([0.5, 0.2]), np.array([0.7, -0.1])]
    v = np.array([2.0, 1.0])
    lam = {}
    for name, opts in (("plain", {}), ("comp", {"inverter_dv": dv, "inverter_band": band})):
        est = make_estimator(MOTOR, Ts, **opts)
        for k, i in enumerate(i_ab):
            i_abc = np.array(inverse_clarke(*i))
            est.step(Measurement(k=k, t=k * Ts, Ts=Ts, i_abc=i_abc, v_ab_prev=v, v_ab=v))
        lam[name] = est.lambda_s.copy()
    err = InverterModel(dv=dv, i_band=band).error_ab(0.5 * (i_ab[0] + i_ab[1]))
    np.testing.assert_allclose(lam["comp"] - lam["plain"], Ts * err, rtol=1e-9, atol=1e-15)
    with pytest.raises(ConfigError, match="inverter_dv"):
        make_estimator(MOTOR, Ts, inverter_dv=-0.5)


def test_pll_bandwidth_default_is_the_nameplate_rule() -> None:
    """``min(100 Hz, 1 / (40 Ts))``: 100 Hz at 8 kHz, 50 Hz at 2 kHz; an explicit value stays."""
    assert make_estimator(MOTOR, 1.0 / 8000.0).pll.bandwidth == pytest.approx(100.0)
    assert make_estimator(MOTOR, 1.0 / 2000.0).pll.bandwidth == pytest.approx(50.0)
    assert make_estimator(MOTOR, Ts, pll_bandwidth=20.0).pll.bandwidth == 20.0
    assert make_mhe(MOTOR, 1.0 / 8000.0).pll.bandwidth == pytest.approx(100.0)


def test_default_pll_follows_a_speed_ramp_that_20_hz_loses() -> None:
    """Family motor 2 (4 kHz): the 0.3 -> 0.8 pu speed ramp at rated torque. Paper 001's
    20 Hz Q-PLL lags by ``a / w_b^2`` (radians here); the default stays within 3 deg RMS."""
    from mhe_drive.drive.family import family_profile, motor_family, scaled_drive

    member = motor_family(40, 0)[2]
    drive = scaled_drive(member)
    profile = family_profile(member, "speed_step")
    rms = {}
    for label, options in (("20 Hz", {"pll_bandwidth": 20.0}), ("default", {})):
        est = make_estimator(drive.motor, drive.Ts, **options)
        run = simulate(drive, profile, estimator=est, feedback=Feedback.SENSORS, seed=0)
        err = np.degrees(wrap_to_pi(run.theta_hat - run.theta))[run.t >= 0.05]
        rms[label] = float(np.sqrt(np.mean(err**2)))
    assert rms["20 Hz"] > 30.0
    assert rms["default"] < 3.0

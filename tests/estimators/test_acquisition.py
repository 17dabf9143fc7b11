"""Flying start, lock status and no silent divergence of the active-flux estimators (mhe,
af-observer): started with no knowledge (``reset(0, 0)``) on a machine already turning, fed
absurd or non-finite samples, or a drive with one current sensor."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.profiles import Profile, Table
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimate
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import simulate

DRIVE = drive_parameters("andersson2018")
W_RATED = DRIVE.rated.omega(DRIVE.motor.n_p)
ESTIMATORS = ("mhe", "af-observer")


def turning(speed_pu: float, theta0: float, duration: float = 0.1, seed: int = 0):
    """A sensor-fed run at ``speed_pu`` (speed imposed, no torque) from ``theta0``, and its log
    without ground truth."""
    profile = Profile(
        name="turning", description="speed imposed, no torque", drive=DRIVE.name, duration=duration,
        mode="torque", speed=Table.constant(speed_pu * W_RATED), theta0=theta0,
    )  # fmt: skip
    run = simulate(DRIVE, profile, seed=seed)
    return run, RecordedLog(t=run.t, Ts=DRIVE.Ts, v_ab=run.v_ab, i_abc=run.i_abc_meas)


def cold(name: str, log: RecordedLog, **options) -> list[Estimate]:
    """The estimates of ``name`` started with no knowledge (``reset(0, 0)``) on ``log``."""
    est = make_estimator(name, DRIVE.motor, DRIVE.Ts, **options)
    est.reset(0.0, 0.0)
    return [est.step(m) for m in measurements(log)]


def angle_error_deg(estimates: list[Estimate], run) -> np.ndarray:
    theta = np.array([e.theta for e in estimates])
    return np.degrees(np.abs(wrap_to_pi(theta - run.theta)))


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize("speed_pu", [0.3, 1.0])
def test_cold_start_acquires_within_50_ms_and_never_on_theta_plus_pi(name: str, speed_pu: float) -> None:
    """From reset(0, 0) at four true angles (one of them opposite the start): within 5 deg from
    50 ms on; the lock status is False at the start and True at the end."""
    for j, theta0 in enumerate((math.pi - 0.2, -2.0, 0.7, 2.4)):
        run, log = turning(speed_pu, theta0, seed=j)
        est = cold(name, log)
        err = angle_error_deg(est, run)
        after = run.t >= 0.05
        assert err[after].max() < 5.0, (name, speed_pu, theta0, err[after].max())
        assert not est[0].info["locked"]
        assert all(e.info["locked"] for e in est[-100:])
        assert all(e.ok and math.isfinite(e.theta) and math.isfinite(e.omega) for e in est)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_paper_behaviour_without_acquisition_stays_available(name: str) -> None:
    """acquisition = false is the estimator as paper 001 prints it: from reset(0, 0) the MHE's
    flux states never turn (model speed 0) and the af-observer is not guaranteed the right
    half-turn; with acquisition both are within 5 deg (the test above)."""
    run, log = turning(1.0, math.pi - 0.2)
    err = angle_error_deg(cold(name, log, acquisition=False), run)
    assert np.median(err[run.t >= 0.05]) > 5.0


@pytest.mark.parametrize("name", ESTIMATORS)
def test_one_absurd_current_sample_is_flagged_and_the_run_stays_locked(name: str) -> None:
    """One current reading of 1e300 A (and one of NaN on every phase): the 1e300 sample is
    flagged, no output is NaN, and the estimate is within 5 deg and locked at the end."""
    run, log = turning(1.0, 1.0)
    i_abc = log.i_abc.copy()
    i_abc[400, 0] = 1e300
    i_abc[500, :] = np.nan
    est = cold(name, replace(log, i_abc=i_abc))
    assert not est[400].ok
    assert all(math.isfinite(e.theta) and math.isfinite(e.omega) for e in est)
    assert angle_error_deg(est, run)[-100:].max() < 5.0
    assert est[-1].info["locked"]


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize("bad", [1e300, math.nan])
def test_an_exploding_input_resets_and_reacquires(name: str, bad: float) -> None:
    """A voltage sample of 1e300 V or NaN drives the flux state out of bounds: that sample is
    flagged with info["reset"], every output stays finite, and the estimator re-acquires (within
    5 deg and locked at the end)."""
    run, log = turning(1.0, 1.0, duration=0.15)
    v_ab = log.v_ab.copy()
    v_ab[300, 0] = bad  # the voltage over [t_300, t_301): seen at samples 300 and 301
    est = cold(name, replace(log, v_ab=v_ab))
    resets = [k for k, e in enumerate(est) if e.info.get("reset")]
    assert resets and resets[0] in (300, 301, 302)
    assert all(not est[k].ok for k in resets)
    assert all(math.isfinite(e.theta) and math.isfinite(e.omega) for e in est)
    assert angle_error_deg(est, run)[-100:].max() < 5.0
    assert est[-1].info["locked"]


@pytest.mark.parametrize("name", ESTIMATORS)
def test_one_sensed_phase_is_refused(name: str) -> None:
    run, log = turning(0.3, 0.0, duration=0.01)
    i_abc = log.i_abc.copy()
    i_abc[:, 1:] = np.nan
    est = make_estimator(name, DRIVE.motor, DRIVE.Ts)
    with pytest.raises(ConfigError, match="needs at least 2 sensed phase currents"):
        for m in measurements(replace(log, i_abc=i_abc)):
            est.step(m)

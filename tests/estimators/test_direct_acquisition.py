"""The direct estimator from no knowledge: flying start, polarity, lock status, flagged samples.

The runs are the paper 002 drive (``preindl2020``) and a surface variant of it (``L_q = L_d``)
with the speed imposed by the load machine and the drive on its sensors; the estimator runs
alongside, reset to ``(0, 0)`` whatever the true state (``reset(0, 0)`` is "no knowledge").
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.profiles import Profile, Table
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.estimators.direct import make_estimator as make_direct
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.experiments.offline import estimate_log
from mhe_drive.experiments.simulation import run_estimator
from mhe_drive.logs import RecordedLog, measurements, write_log
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import SimulationResult, simulate

DRIVE = drive_parameters("preindl2020")
SURFACE = replace(DRIVE, motor=replace(DRIVE.motor, L_q=DRIVE.motor.L_d))
FIVE_DEG = math.radians(5.0)


class NoKnowledge:
    """The estimator, always reset to ``(0, 0)`` (the simulator resets it to the truth)."""

    def __init__(self, est) -> None:
        self.est = est
        self.provides = est.provides

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.est.reset(0.0, 0.0)

    def step(self, meas: Measurement) -> Estimate:
        return self.est.step(meas)


def turning(drive, speed_pu: float, theta0: float, duration: float = 0.08, i_q: float = 3.0) -> Profile:
    W = drive.rated.omega(drive.motor.n_p)
    return Profile(
        name="turning",
        description="speed imposed, i_q constant",
        drive=drive.name,
        duration=duration,
        mode="current",
        i_q_ref=Table.constant(i_q),
        speed=Table.constant(speed_pu * W),
        theta0=theta0,
    )


def cold_run(drive, speed_pu: float, theta0: float, **kw) -> tuple[SimulationResult, np.ndarray]:
    est = NoKnowledge(make_estimator("direct", drive.motor, drive.Ts))
    res = simulate(drive, turning(drive, speed_pu, theta0, **kw), estimator=est, feedback=Feedback.SENSORS)
    return res, wrap_to_pi(res.theta_hat - res.theta)


def settle_time(err: np.ndarray, Ts: float) -> float:
    """Time after which the error stays below 5 deg [s] (inf if it ends above)."""
    bad = np.flatnonzero(np.abs(err) >= FIVE_DEG)
    if bad.size == 0:
        return 0.0
    return math.inf if bad[-1] == err.size - 1 else (bad[-1] + 1) * Ts


@pytest.mark.parametrize("speed_pu", [0.3, 1.0])
@pytest.mark.parametrize("theta0", [-2.5, -0.9, 1.2, 2.9])
def test_cold_start_at_speed_locks_within_50_ms_not_on_theta_plus_pi(speed_pu: float, theta0: float) -> None:
    """Before: Newton from (0, 0) stayed at the guess or on theta + pi (about 150 deg off)."""
    res, err = cold_run(DRIVE, speed_pu, theta0)
    assert settle_time(err, DRIVE.Ts) <= 0.05
    assert np.abs(err[-400:]).max() < FIVE_DEG  # not theta + pi
    locked = res.info["locked"]
    assert locked[0] == 0.0 and locked[-1] == 1.0  # not locked before acquisition, locked after
    first = int(np.flatnonzero(locked > 0)[0])
    assert np.abs(err[first:]).max() < math.radians(20.0)  # never locked on a wrong angle


def test_a_log_without_ground_truth_runs(tmp_path) -> None:
    """Before: Newton stayed at the guess (0, 0), the estimate 3 rad off at the end (and on a
    family motor a zero determinant raised ZeroDivisionError: test_direct.py)."""
    res = simulate(SURFACE, turning(SURFACE, 0.3, 1.0, duration=0.04, i_q=0.0), feedback=Feedback.SENSORS)
    log = tmp_path / "log.csv"
    write_log(log, t=res.t, v_ab=res.v_ab, i_abc=res.i_abc_meas)
    run = estimate_log(log, SURFACE.motor, "direct", {})
    theta_hat = run.columns["theta_hat"]
    assert np.all(np.isfinite(theta_hat))
    assert np.abs(wrap_to_pi(theta_hat[-200:] - res.theta[-200:])).max() < FIVE_DEG


def _replay(est, res: SimulationResult, i_abc: np.ndarray, v_ab: np.ndarray):
    est.reset()
    log = RecordedLog(t=res.t, v_ab=v_ab, i_abc=i_abc, Ts=DRIVE.Ts)
    return run_estimator(est, measurements(log), len(log))


@pytest.fixture(scope="module")
def turning_run() -> SimulationResult:
    return simulate(DRIVE, turning(DRIVE, 1.0, 0.5, duration=0.06), feedback=Feedback.SENSORS)


def test_an_absurd_sample_is_flagged_and_the_run_goes_on(turning_run) -> None:
    """Before: a current of 1e300 went into Newton (flagged only by luck of the Hessian check)."""
    res = turning_run
    bad_k = 600
    i_abc = res.i_abc_meas.copy()
    i_abc[bad_k] = [1e300, -1e300, 0.0]
    i_abc[bad_k + 100, 1:] = np.nan  # one phase left for a sample
    i_abc[bad_k + 300 :, 2] = np.nan  # phase c lost for good: a and b serve
    v_ab = res.v_ab.copy()
    v_ab[bad_k + 200] = [np.inf, 0.0]
    trace = _replay(make_estimator("direct", DRIVE.motor, DRIVE.Ts), res, i_abc, v_ab)
    assert np.all(np.isfinite(trace.theta_hat)) and np.all(np.isfinite(trace.omega_hat))
    assert not trace.ok[bad_k] and not trace.ok[bad_k + 100] and not trace.ok[bad_k + 201]
    assert trace.ok[bad_k + 310 :].all()
    assert trace.info["locked"][bad_k - 1] == 1.0 and trace.info["locked"][-1] == 1.0
    err = wrap_to_pi(trace.theta_hat - res.theta)
    assert np.abs(err[bad_k + 250 :]).max() < FIVE_DEG


def test_an_exploding_state_reinitializes_and_reacquires(turning_run) -> None:
    """The state blown up mid-run (speed 1e300, as a numerical blow-up would leave it): the
    estimator flags the next sample, says ``reset``, and acquires again by the coarse search."""
    res = turning_run
    bad_k = 600
    log = RecordedLog(t=res.t, v_ab=res.v_ab, i_abc=res.i_abc_meas, Ts=DRIVE.Ts)
    est = make_direct(DRIVE.motor, DRIVE.Ts)
    ests = []
    for meas in measurements(log):
        ests.append(est.step(meas))
        if meas.k == bad_k:
            est.offset(0.0, 1e300)
    theta_hat = np.array([e.theta for e in ests])
    assert np.all(np.isfinite(theta_hat)) and all(math.isfinite(e.omega) for e in ests)
    reset = [k for k, e in enumerate(ests) if e.info["reset"]]
    assert reset == [bad_k + 1] and not ests[bad_k + 1].ok and not ests[bad_k + 1].info["locked"]
    err = wrap_to_pi(theta_hat - res.theta)
    assert settle_time(err, DRIVE.Ts) < (bad_k + 1) * DRIVE.Ts + 0.02
    assert ests[-1].info["locked"]


def test_one_sensed_phase_is_a_config_error() -> None:
    est = make_estimator("direct", DRIVE.motor, DRIVE.Ts)
    one_phase = np.array([1.0, np.nan, np.nan])
    meas = Measurement(k=0, t=0.0, Ts=DRIVE.Ts, i_abc=one_phase, v_ab_prev=np.zeros(2), v_ab=np.zeros(2))
    with pytest.raises(ConfigError, match="two or three sensed phase"):
        est.step(meas)


def test_surface_motor_at_standstill_is_not_locked() -> None:
    """No saliency: the HF injection carries no angle at standstill, so no lock is claimed."""
    res, _ = cold_run(SURFACE, 0.0, 1.0, duration=0.05, i_q=0.0)
    assert res.info["locked"].max() == 0.0


def test_standstill_with_injection_keeps_its_angle_and_decides_the_polarity_when_moving() -> None:
    """Salient motor from (0, 0) at standstill: the angle mod pi from the injection; no lock
    (the polarity is unknown) until the machine turns, then the right one."""
    W = DRIVE.rated.omega(DRIVE.motor.n_p)
    est = NoKnowledge(make_estimator("direct", DRIVE.motor, DRIVE.Ts))
    theta0 = 2.0
    profile = Profile(
        name="start",
        description="standstill, then a ramp to 0.3 pu",
        drive=DRIVE.name,
        duration=0.08,
        mode="current",
        speed=Table((0.0, 0.03, 0.05), (0.0, 0.0, 0.3 * W)),
        theta0=theta0,
    )
    res = simulate(DRIVE, profile, estimator=est, feedback=Feedback.SENSORS)
    err = wrap_to_pi(res.theta_hat - res.theta)
    standstill = slice(200, 500)
    mod_pi = np.abs(wrap_to_pi(2.0 * err[standstill])) / 2.0
    assert np.median(mod_pi) < math.radians(10.0)
    assert res.info["locked"][standstill].max() == 0.0
    assert np.abs(err[-200:]).max() < FIVE_DEG and res.info["locked"][-1] == 1.0

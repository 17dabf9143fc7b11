"""simulate(): compiled and Python loops agree, estimator feedback, events, the Measurement contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mhe_drive.drive.events import Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.signals import clarke, inverse_park, park
from mhe_drive.simulate import SimulationResult, simulate


class Recorder:
    """Runs alongside: records what it sees, estimates nothing."""

    provides: frozenset[str] = frozenset()

    def __init__(self) -> None:
        self.seen: list[Measurement] = []
        self.resets: list[tuple[float, float, int]] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.resets.append((theta0, omega0, len(self.seen)))

    def step(self, meas: Measurement) -> Estimate:
        self.seen.append(meas)
        return Estimate()


class SensorEcho(Recorder):
    """Returns the encoder and the sensed currents; with one sensor left, holds the last dq current."""

    provides = frozenset({"theta", "omega", "i_ab"})
    i_dq = np.zeros(2)

    def step(self, meas: Measurement) -> Estimate:
        self.seen.append(meas)
        a, b, c = meas.i_abc
        if int(meas.sensed.sum()) >= 2:
            b = -a - c if math.isnan(b) else b
            c = -a - b if math.isnan(c) else c
            i_ab = np.array(clarke(a, b, c))
            self.i_dq = np.array(park(meas.theta, *i_ab))
        else:
            i_ab = np.array(inverse_park(meas.theta, *self.i_dq))
        return Estimate(theta=meas.theta, omega=meas.omega, i_ab=i_ab, iterations=1, solve_time=1e-6)


@pytest.fixture(scope="module")
def drive():
    return drive_parameters("preindl2020")


@pytest.fixture(scope="module")
def profile():
    return get_profile("preindl2020-speed")


def test_compiled_and_python_loops_give_the_same_run(drive, profile) -> None:
    r_kernel = simulate(drive, profile, duration=0.03, seed=4)
    rec = Recorder()
    r_python = simulate(drive, profile, duration=0.03, seed=4, estimator=rec)
    for name, arr in r_kernel.arrays().items():
        if name in ("theta_hat", "omega_hat", "i_ab_hat", "iterations"):
            continue
        np.testing.assert_array_equal(arr, getattr(r_python, name), err_msg=name)
    assert len(rec.seen) == len(r_kernel.t)
    assert rec.resets == [(0.0, 0.0, 0)]


def test_estimator_feedback_equal_to_sensors_gives_the_sensor_run(drive, profile) -> None:
    r_sensors = simulate(drive, profile, duration=0.03, seed=2)
    echo = SensorEcho()
    r_est = simulate(drive, profile, duration=0.03, seed=2, estimator=echo, feedback=Feedback.ESTIMATOR)
    np.testing.assert_allclose(r_est.i_abc, r_sensors.i_abc, rtol=0, atol=1e-9)
    assert r_est.fb_position_estimated.all() and r_est.fb_current_estimated.all()
    assert not r_sensors.fb_position_estimated.any()
    np.testing.assert_array_equal(r_est.theta_hat, r_est.theta_meas)
    assert np.all(r_est.iterations == 1)


def test_measurement_contract(drive, profile) -> None:
    rec = Recorder()
    r = simulate(drive, profile, duration=0.01, seed=0, estimator=rec)
    for k, m in enumerate(rec.seen):
        assert m.k == k and m.t == r.t[k] and m.Ts == drive.Ts
        np.testing.assert_array_equal(m.i_abc, r.i_abc_meas[k])
        np.testing.assert_array_equal(m.v_ab, r.v_ab[k])
        np.testing.assert_array_equal(m.v_ab_prev, r.v_ab[k - 1] if k else np.zeros(2))
        assert m.theta == r.theta_meas[k] and m.omega == r.omega_meas[k]
    # the command over [t_k, t_k+1) was computed at t_{k-1}: the controller's output is one sample ahead
    th = r.theta_fb[:-1] + 1.5 * r.omega_fb[:-1] * drive.Ts
    v_dq = r.v_dq_ctrl[:-1]
    v_a, _ = inverse_park(th, v_dq[:, 0], v_dq[:, 1])
    hf = r.v_ab[1:, 0] - v_a  # what remains is the HF injection, at most 120 V
    assert np.max(np.abs(hf)) <= 120.0 + 1e-9


def test_sensor_loss_and_switch_to_estimated_currents_without_stopping(drive, profile) -> None:
    t_fault = 0.02
    echo = SensorEcho()
    r = simulate(
        drive,
        profile,
        duration=0.04,
        estimator=echo,
        feedback=Feedback.SENSORS,
        events=[SensorLoss(t_fault, (1, 2)), FeedbackSwitch(t_fault, Feedback.CURRENT_OBSERVER)],
    )
    k_f = int(round(t_fault / drive.Ts))
    assert not r.fb_current_estimated[:k_f].any() and r.fb_current_estimated[k_f:].all()
    assert np.all(np.isnan(r.i_abc_meas[k_f:, 1:])) and np.all(np.isfinite(r.i_abc_meas[:k_f]))
    assert np.all(np.isnan(echo.seen[k_f].i_abc[1:])) and echo.seen[k_f].sensed.tolist() == [
        True,
        False,
        False,
    ]
    assert len(r.t) == int(round(0.04 / drive.Ts)) and np.all(np.isfinite(r.i_abc))


def test_infeasible_feedback_is_a_config_error(drive, profile) -> None:
    with pytest.raises(ConfigError, match="sensed phases"):
        simulate(drive, profile, duration=0.01, events=[SensorLoss(0.005, (1, 2))])
    with pytest.raises(ConfigError, match="estimator"):
        simulate(drive, profile, duration=0.01, feedback=Feedback.SENSORLESS)
    with pytest.raises(ConfigError, match="provides"):
        simulate(drive, profile, duration=0.01, estimator=Recorder(), feedback=Feedback.SENSORLESS)
    with pytest.raises(ConfigError, match="position"):
        Feedback("encoder", "sensor")  # type: ignore[arg-type]


def test_estimate_offset_resets_the_estimator_to_truth_plus_error(drive) -> None:
    prof = get_profile("preindl2020-convergence")
    rec = Recorder()
    r = simulate(drive, prof, estimator=rec)
    W = drive.rated.omega(drive.motor.n_p)
    assert [k for *_, k in rec.resets] == [0, 20, 40, 60]
    for (th, w, k), (dth, dw) in zip(
        rec.resets[1:], [(0.1 * math.pi, 0), (0, 0.1 * W), (0.1 * math.pi, 0.1 * W)]
    ):
        assert th == pytest.approx(r.theta[k] + dth, abs=1e-12)
        assert w == pytest.approx(r.omega[k] + dw, abs=1e-9)


def test_save_npz_and_csv(tmp_path, drive, profile) -> None:
    r: SimulationResult = simulate(drive, profile, duration=0.005)
    r.save_npz(tmp_path / "run.npz")
    with np.load(tmp_path / "run.npz") as z:
        np.testing.assert_array_equal(z["i_abc"], r.i_abc)
        assert float(z["Ts"]) == drive.Ts and str(z["profile"]) == profile.name
    r.save_csv(tmp_path / "run.csv")
    data = np.genfromtxt(tmp_path / "run.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(data["i_abc_b"], r.i_abc[:, 1])
    np.testing.assert_array_equal(data["v_ab_beta"], r.v_ab[:, 1])


def test_preindl2020_speed_profile_is_followed_with_sensor_feedback(drive, profile) -> None:
    r = simulate(drive, profile, seed=0)
    W = drive.rated.omega(drive.motor.n_p)

    def at(t: float) -> int:
        return int(round(t / drive.Ts))

    assert r.omega[at(0.095)] / W == pytest.approx(-0.6, abs=0.02)
    assert r.omega[at(0.195)] / W == pytest.approx(0.6, abs=0.01)
    assert r.omega[at(0.395)] / W == pytest.approx(0.6, abs=0.01)
    # the speed loop rejects the load steps: the speed recovers and the torque balances the load
    for t in (0.245, 0.295):
        k = at(t)
        assert r.omega[k] / W == pytest.approx(0.6, abs=0.01)
        assert r.T_e[k] == pytest.approx(r.T_L[k], abs=1.0)
    assert np.max(np.abs(r.omega[at(0.2) : at(0.3)] / W - 0.6)) < 0.1
    assert np.max(np.hypot(*r.i_dq.T)) <= 1.1 * drive.control.i_max


def test_bad_duration_is_a_parameter_error(drive, profile) -> None:
    from mhe_drive.errors import ParameterError

    with pytest.raises(ParameterError, match="duration"):
        simulate(drive, profile, duration=-1.0)
    with pytest.raises(ParameterError, match="duration"):
        simulate(drive, profile, duration=1e-6)


def test_scalar_estimator_info_is_kept_per_sample(drive, profile, tmp_path) -> None:
    class WithInfo(Recorder):
        def step(self, meas: Measurement) -> Estimate:
            info = {"rho": 0.5 * meas.k, "active": [1, 2]}
            if meas.k % 2:
                info["odd"] = True
            return Estimate(info=info)

    r = simulate(drive, profile, duration=0.001, estimator=WithInfo())
    np.testing.assert_array_equal(r.info["rho"], 0.5 * np.arange(len(r.t)))
    assert "active" not in r.info
    assert np.isnan(r.info["odd"][0]) and r.info["odd"][1] == 1.0
    r.save_npz(tmp_path / "i.npz")
    with np.load(tmp_path / "i.npz") as z:
        np.testing.assert_array_equal(z["info_rho"], r.info["rho"])


def test_trace_keeps_numpy_and_python_booleans_of_info() -> None:
    from mhe_drive.estimators.base import Estimate
    from mhe_drive.simulation_result import EstimatorTrace

    trace = EstimatorTrace(3)
    trace.record(0, Estimate(info={"locked": np.True_, "reset": False}))
    trace.record(1, Estimate(info={"locked": np.False_, "reset": True}))
    assert list(trace.info["locked"][:2]) == [1.0, 0.0]
    assert list(trace.info["reset"][:2]) == [0.0, 1.0]
    assert np.isnan(trace.info["locked"][2])

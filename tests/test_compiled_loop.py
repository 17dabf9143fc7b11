"""The compiled closed loop (estimator inside the kernel) against the Python loop, the reference."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import math
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.compiled_loop import python_loop
from mhe_drive.drive.events import EstimateOffset, Feedback, FeedbackSwitch, SensorLoss
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.base import Measurement
from mhe_drive.estimators.compiled import compiled_step
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.experiments.cases import is_timing_metric
from mhe_drive.experiments.config import load_experiment
from mhe_drive.experiments.simulation import RecordingEstimator
from mhe_drive.simulate import SimulationResult, simulate

simulate_module = importlib.import_module("mhe_drive.simulate")  # the package exports the function
ROOT = Path(__file__).resolve().parents[1]
DRIVE = "andersson2018"
#: a sensorless start handed over from the encoder, an offset reset of the estimate, a lost phase
EVENTS = (
    FeedbackSwitch(0.01, Feedback.SENSORLESS),
    EstimateOffset(0.03, d_theta=0.4, d_omega=-20.0),
    EstimateOffset(0.03, d_theta=-0.1, d_omega=0.0),
    SensorLoss(0.05, (2,)),
    FeedbackSwitch(0.07, Feedback.SENSORS),
    EstimateOffset(0.08, d_theta=0.2, d_omega=10.0),
)


@pytest.fixture(scope="module")
def drive():
    return drive_parameters(DRIVE)


def af_observer(drive, **options):
    opts = dict(pll_bandwidth=20.0, acquisition=False, inverter_dv=drive.inverter.dv)
    return make_estimator("af-observer", drive.motor, drive.Ts, **{**opts, **options})


def _run(drive, estimator, *, python: bool, duration: float = 0.1, **kwargs) -> SimulationResult:
    profile = get_profile("andersson2018-reversal")
    if python:
        with python_loop():
            return simulate(drive, profile, duration=duration, estimator=estimator, seed=7, **kwargs)
    return simulate(drive, profile, duration=duration, estimator=estimator, seed=7, **kwargs)


def assert_same_run(a: SimulationResult, b: SimulationResult) -> None:
    """Every per-sample series equal to 1e-12 (relative to its scale), the info entries too."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape, f.name
            assert np.array_equal(np.isnan(x), np.isnan(y)) if x.dtype.kind == "f" else True, f.name
            finite = np.abs(x[np.isfinite(x)]) if x.dtype.kind == "f" else np.zeros(1)
            scale = max(1.0, float(finite.max())) if finite.size else 1.0
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * scale, err_msg=f.name)
        elif isinstance(x, dict):
            assert sorted(x) == sorted(y), f.name
            for key in x:
                np.testing.assert_array_equal(x[key], y[key], err_msg=f"{f.name}[{key}]")
        else:
            assert x == y, f.name


def test_the_compiled_af_observer_loop_gives_the_python_loop_with_events(drive, monkeypatch) -> None:
    reference = _run(drive, af_observer(drive), python=True, events=EVENTS)

    def no_python_loop(*args, **kwargs):
        raise AssertionError("the Python loop ran")

    monkeypatch.setattr(simulate_module, "_run_estimator", no_python_loop)
    compiled = _run(drive, af_observer(drive), python=False, events=EVENTS)
    assert_same_run(reference, compiled)
    # the run does what the events say: estimates feed the controller only in between
    assert not compiled.fb_position_estimated[0] and compiled.fb_position_estimated[int(0.02 / drive.Ts)]
    assert np.isnan(compiled.i_abc_meas[-1, 2]) and np.isfinite(reference.theta_hat).all()


def test_the_estimator_ends_where_the_python_loop_leaves_it(drive) -> None:
    est_py, est_c = af_observer(drive), af_observer(drive)
    _run(drive, est_py, python=True, duration=0.02)
    _run(drive, est_c, python=False, duration=0.02)
    for a, b in zip(compiled_step(est_py).arrays, compiled_step(est_c).arrays, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_recorder_gets_the_lock_entries_and_a_step_time_per_sample(drive) -> None:
    n = int(round(0.05 / drive.Ts))
    rec_py, rec_c = RecordingEstimator(af_observer(drive), n), RecordingEstimator(af_observer(drive), n)
    _run(drive, rec_py, python=True, duration=0.05, feedback=Feedback.SENSORLESS)
    _run(drive, rec_c, python=False, duration=0.05, feedback=Feedback.SENSORLESS)
    assert sorted(rec_c.lock_info) == sorted(rec_py.lock_info) == ["locked"]
    np.testing.assert_array_equal(rec_c.lock_info["locked"], rec_py.lock_info["locked"])
    assert rec_c.k == rec_py.k == n
    assert np.all(rec_c.turnaround >= 0.0) and np.any(rec_c.turnaround > 0.0)


def test_options_the_kernel_lacks_take_the_python_loop(drive) -> None:
    assert compiled_step(af_observer(drive)) is not None
    assert compiled_step(af_observer(drive, acquisition=True)) is None


def _quick_table(python: bool) -> dict[tuple[int, int, str], float]:
    config = load_experiment(ROOT / "experiments" / "paper001_horizon_sweep.toml", quick=True)
    kind = config.case_kind()
    table: dict[tuple[int, int, str], float] = {}
    with python_loop() if python else contextlib.nullcontext():
        for case in config.expand():
            for seed in config.seeds:
                for metric, value in kind.run(seed=seed, **case.params).metrics.items():
                    if not is_timing_metric(metric):
                        table[(case.index, seed, metric)] = float(value)
    return table


def test_the_table_ii_study_quick_form_gives_the_python_loop_table() -> None:
    compiled, python = _quick_table(False), _quick_table(True)
    assert sorted(compiled) == sorted(python) and len(python) > 60
    for key, value in python.items():
        assert compiled[key] == value or (math.isnan(value) and math.isnan(compiled[key])), key


# -- the mhe estimator ----------------------------------------------------------------------

#: paper 001's sweep variant (experiments/paper001_horizon_sweep.toml)
PAPER001 = {"solver": "kkt-riccati", "prior": "window", "arrival_model": "window", "window_speed": "sample"}
MHE_CONFIGS = {
    "paper001 N=5": {**PAPER001, "N": 5},
    "paper001 N=1": {**PAPER001, "N": 1},
    "defaults": {},
    "plant arrival, latest speeds, kalman prior": {
        "N": 3,
        "arrival_model": "plant",
        "window_speed": "latest",
        "prior": "kalman",
    },  # fmt: skip
    "flux lower bound, residual bound, pll speed": {
        "N": 4,
        "psi_min": 20.0,
        "v_max": 0.5,
        "model_speed": "pll",
    },  # fmt: skip
    "interior point, single error": {
        "N": 2,
        "pll_error": "single",
        "solver_settings": {"options": {"method": "ipm"}},
    },  # fmt: skip
}


def mhe(drive, **options):
    opts = dict(pll_bandwidth=20.0, acquisition=False, inverter_dv=drive.inverter.dv,
                inverter_band=drive.inverter.i_band)  # fmt: skip
    return make_estimator("mhe", drive.motor, drive.Ts, **{**opts, **options})


def assert_same_mhe_run(a: SimulationResult, b: SimulationResult) -> None:
    """:func:`assert_same_run` but for the solve times (each loop's own clock)."""
    assert a.solve_time.shape == b.solve_time.shape and np.all(b.solve_time >= 0.0)
    fields = {f.name: getattr(b, f.name) for f in dataclasses.fields(b)}
    assert_same_run(a, dataclasses.replace(b, **{**fields, "solve_time": a.solve_time}))


@pytest.mark.parametrize("label", list(MHE_CONFIGS))
def test_the_compiled_mhe_loop_gives_the_python_loop_with_events(drive, monkeypatch, label) -> None:
    options = MHE_CONFIGS[label]
    reference = _run(drive, mhe(drive, **options), python=True, events=EVENTS)

    def no_python_loop(*args, **kwargs):
        raise AssertionError("the Python loop ran")

    monkeypatch.setattr(simulate_module, "_run_estimator", no_python_loop)
    compiled = _run(drive, mhe(drive, **options), python=False, events=EVENTS)
    assert_same_mhe_run(reference, compiled)
    # the window was solved (iterations), the resets restarted it (the window not full)
    assert compiled.iterations.max() >= 1 and np.isnan(compiled.i_ab_hat).sum() == 0
    k_reset = int(round(0.03 / drive.Ts))
    assert compiled.info["full"][k_reset] == 0.0 and compiled.info["full"][k_reset - 1] == 1.0


def test_the_compiled_mhe_loop_feeds_back_its_currents_and_resets_after_a_divergence(drive) -> None:
    """Estimated currents in the feedback; a voltage beyond the absurd limit re-initializes
    the estimator on both paths alike (a ``reset`` sample)."""
    fb = Feedback(position="estimator", current="estimator")
    events = (FeedbackSwitch(0.01, fb), FeedbackSwitch(0.04, Feedback.SENSORS))
    est_py, est_c = mhe(drive, N=2), mhe(drive, N=2)
    est_py.v_limit = est_c.v_limit = 25.0  # [V]: the peaks of the command (about 25.3 V) exceed it
    reference = _run(drive, est_py, python=True, duration=0.05, events=events)
    compiled = _run(drive, est_c, python=False, duration=0.05, events=events)
    assert_same_mhe_run(reference, compiled)
    assert compiled.fb_current_estimated.any() and np.nansum(compiled.info["reset"]) >= 1


def test_the_mhe_ends_where_the_python_loop_leaves_it(drive) -> None:
    est_py, est_c = mhe(drive, N=3), mhe(drive, N=3)
    _run(drive, est_py, python=True, duration=0.02)
    _run(drive, est_c, python=False, duration=0.02)
    w_py, e_py, _, s_py = compiled_step(est_py).arrays
    w_c, e_c, _, s_c = compiled_step(est_c).arrays
    scratch = ("y", "x_T")  # work arrays of the step, not state
    for name in (*w_py._fields, *(f for f in e_py._fields if f not in scratch)):
        a = getattr(w_py, name) if name in w_py._fields else getattr(e_py, name)
        b = getattr(w_c, name) if name in w_c._fields else getattr(e_c, name)
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(s_py.x, s_c.x)
    np.testing.assert_array_equal(s_py.state, s_c.state)
    # and the Python step continues from there alike
    m = Measurement(k=0, t=0.0, Ts=drive.Ts, i_abc=np.array([1.0, -0.5, -0.5]), v_ab_prev=np.zeros(2),
                    v_ab=np.array([3.0, 1.0]))  # fmt: skip
    a, b = est_py.step(m), est_c.step(m)
    assert (a.theta, a.omega, a.iterations) == (b.theta, b.omega, b.iterations) and a.iterations >= 1


def test_mhe_options_the_kernel_lacks_take_the_python_loop(drive) -> None:
    assert compiled_step(mhe(drive)) is not None
    assert compiled_step(mhe(drive, acquisition=True)) is None
    assert compiled_step(mhe(drive, activity=True)) is None
    assert compiled_step(mhe(drive, solver="kkt")) is None

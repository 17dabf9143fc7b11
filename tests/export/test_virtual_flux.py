"""The exported virtual-flux observer against the Python one, sample by sample on recorded logs.

The observer reads one phase current and the encoder, so its logs are recorded with those
sensors only: each drive set's profile and members of the generalization family, simulated
sensor-fed and written with phase a's current, theta and omega (the one-phase estimators'
view in the generalization study), then read back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mhe_drive.drive.family import family_profile, motor_family, scaled_drive
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.export import export_estimator
from mhe_drive.export.harness import CRunner, Inputs, build, check_source, run_python
from mhe_drive.export.virtual_flux import FLOAT_TOLERANCE, condition_bound
from mhe_drive.logs import measurements, read_log, write_log
from mhe_drive.simulate import simulate

#: one profile per drive set and its length [s]
DRIVE_PROFILES = (("andersson2018-reversal", 0.2), ("eull2020-speed-step", 0.06), ("preindl2020-speed", 0.06))
#: family members (every fourth a surface motor) and their profile, 0.06 s each: the first two
#: in the default run, all in the slow one
FAMILY = ((0, "reversal"), (1, "torque_step"), (2, "speed_step"), (5, "reversal"))
#: the runs of the default test run: the drive sets and the first two family members
QUICK = len(DRIVE_PROFILES) + 2
#: the options of paper 000's files (its Newton step, raw rho) and the other branches of the step
PAPER = {"gamma": "1/lambda_max", "eps": 0.1, "resistive_drop": False, "transition": "euler", "rho": 10.0}
BRANCHES = {
    "filter_metric": "current", "inverter_dv": 2.0, "comp_bandwidth": 200.0, "gamma": 0.8, "max_iter": 40,
}  # fmt: skip
ESTIMATE = {"comp_error": "estimate", "phase": "a"}
#: the option sets besides the defaults
OTHERS = {"paper000": PAPER, "branches": BRANCHES, "estimate": ESTIMATE}


@dataclass(frozen=True)
class OnePhaseRun:
    """A one-phase log as the exported code reads it, with the nameplate and sample period."""

    label: str
    motor: MotorParameters
    Ts: float
    inputs: Inputs


def _record(
    label: str, drive: DriveParameters, profile: Profile, folder: Path, duration: float
) -> OnePhaseRun:
    result = simulate(drive, profile, duration=min(duration, profile.duration), seed=1)
    i_abc = result.i_abc_meas.copy()
    i_abc[:, 1:] = np.nan  # phase a's sensor only
    path = folder / f"{label}.npz"
    theta, omega = result.theta_meas, result.omega_meas
    write_log(path, t=result.t, v_ab=result.v_ab, i_abc=i_abc, theta=theta, omega=omega)
    log = read_log(path)
    assert log.sensed == (0,) and log.theta is not None
    return OnePhaseRun(label, drive.motor, log.Ts, Inputs.of(measurements(log)))


@pytest.fixture(scope="module")
def one_phase_runs(tmp_path_factory: pytest.TempPathFactory) -> list[OnePhaseRun]:
    folder = tmp_path_factory.mktemp("one_phase_logs")
    runs = []
    for name, duration in DRIVE_PROFILES:
        profile = get_profile(name)
        runs.append(_record(name, drive_parameters(profile.drive), profile, folder, duration))
    members = motor_family(max(k for k, _ in FAMILY) + 1)
    for k, prof in FAMILY:
        m = members[k]
        runs.append(_record(f"family{k}-{prof}", scaled_drive(m), family_profile(m, prof), folder, 0.06))
    return runs


_PYTHON: dict[tuple[str, str], np.ndarray] = {}


def _python(run: OnePhaseRun, options: dict[str, Any]) -> np.ndarray:
    """The Python observer's outputs on ``run`` (computed once per run and options)."""
    key = (run.label, repr(sorted(options.items())))
    if key not in _PYTHON:
        est = make_estimator("virtual-flux", run.motor, run.Ts, **options)
        _PYTHON[key], _ = run_python(est, run.inputs, run.Ts)
    return _PYTHON[key]


def _c(run: OnePhaseRun, options: dict[str, Any], precision: str, folder: Path) -> np.ndarray:
    lib = export_estimator("virtual-flux", run.motor, run.Ts, options, precision)
    assert check_source(lib) == []
    return CRunner(build(lib, folder), lib.name).run(run.inputs)


def _current_errors(c: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, float]:
    """``|i_ab C - i_ab Python|`` per sample and the run's current scale: the peak Python estimate."""
    err = np.hypot(c[:, 2] - py[:, 2], c[:, 3] - py[:, 3])
    return err, float(np.hypot(py[:, 2], py[:, 3]).max())


def _compare_double(
    runs: list[OnePhaseRun], options: dict[str, Any], folder: Path, tol: float = 1e-9
) -> None:
    for run in runs:
        py = _python(run, options)
        c = _c(run, options, "double", folder / run.label)
        err, scale = _current_errors(c, py)
        assert err.max() <= tol * scale, (run.label, err.max() / scale)
        assert np.array_equal(c[:, 4:], py[:, 4:]), run.label  # ok and locked, every sample
        assert np.all(np.isnan(c[:, :2]))  # no angle or speed: the encoder gives them


def _compare_float(runs: list[OnePhaseRun], options: dict[str, Any], folder: Path, tol: float) -> None:
    for run in runs:
        py = _python(run, options)
        c = _c(run, options, "float", folder / run.label)
        err, scale = _current_errors(c, py)
        # the current vector within tol of its peak, RMS (sin 0.05 deg: the angle bound as a vector error)
        assert math.sqrt(float(np.mean(err**2))) <= tol * scale, (run.label, err.max() / scale)
        assert np.array_equal(c[:, 4], py[:, 4]), run.label  # Newton converges where Python's does
        assert np.count_nonzero((py[:, 5] == 1) & (c[:, 5] != 1)) == 0, run.label  # never loses a lock


def test_double_equals_python(c_compiler, one_phase_runs, tmp_path):  # type: ignore[no-untyped-def]
    _compare_double(one_phase_runs[:QUICK], {}, tmp_path)
    for run in one_phase_runs[:QUICK]:
        assert _python(run, {})[:, 5].mean() > 0.9, run.label  # the comparison covers locked tracking


def test_float_within_its_tolerance(c_compiler, one_phase_runs, tmp_path):  # type: ignore[no-untyped-def]
    _compare_float(one_phase_runs[:QUICK], {}, tmp_path, FLOAT_TOLERANCE)


@pytest.mark.parametrize("options", list(OTHERS.values()), ids=list(OTHERS))
def test_double_equals_python_with_other_options(c_compiler, one_phase_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    _compare_double(one_phase_runs[2:3], options, tmp_path)


def test_float_keeps_an_ill_conditioned_newton_in_double(c_compiler, one_phase_runs, tmp_path):  # type: ignore[no-untyped-def]
    """With rho far below the rule (paper 000's raw 0.01) cond H reaches about 1e6: single
    precision would not meet eps = 1e-12, so the float library iterates in double, and its
    flags and locks stay Python's."""
    run = one_phase_runs[1]
    lib = export_estimator("virtual-flux", run.motor, run.Ts, {"rho": 0.01}, "float")
    assert "typedef double nreal;" in lib.source
    _compare_float([run], {"rho": 0.01}, tmp_path, FLOAT_TOLERANCE)


@pytest.mark.slow
@pytest.mark.parametrize("options", [{}, *OTHERS.values()], ids=["defaults", *OTHERS])
def test_every_run_and_option_set(c_compiler, one_phase_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    _compare_double(one_phase_runs, options, tmp_path / "double")
    _compare_float(one_phase_runs, options, tmp_path / "float", FLOAT_TOLERANCE)


@pytest.mark.slow
def test_every_run_with_an_ill_conditioned_newton(c_compiler, one_phase_runs, tmp_path):  # type: ignore[no-untyped-def]
    """rho = 0.01 on every run: cond H reaches about 1e6 on the family's surface motor and
    amplifies the last bits in which the C and numpy's matrix products and solve differ:
    double within 1e-7 of the current's peak (9.8e-9 measured), float within 10 sin(0.05 deg)
    (the float rounding of the problem's data, amplified alike); the flags and locks of
    Python in both."""
    _compare_double(one_phase_runs, {"rho": 0.01}, tmp_path / "double", tol=1e-7)
    _compare_float(one_phase_runs, {"rho": 0.01}, tmp_path / "float", 10.0 * FLOAT_TOLERANCE)


def _faults(inputs: Inputs, Ts: float, psi_f: float, L_d: float) -> Inputs:
    """The first 600 samples of ``inputs`` with readings the observer must reject or survive:
    a NaN encoder angle, a NaN voltage, an absurd and a missing current, and a voltage burst
    of ``50 psi_f / Ts`` that diverges the estimate."""
    n = 600
    i_abc, v_prev = inputs.i_abc[:n].copy(), inputs.v_ab_prev[:n].copy()
    theta = inputs.theta[:n].copy()
    theta[100] = math.nan
    v_prev[200, 1] = math.nan
    i_abc[300, 0] = 1e3 * psi_f / L_d
    i_abc[400, 0] = math.nan
    v_prev[500, 0] = 50.0 * psi_f / Ts
    return Inputs(i_abc, v_prev, inputs.v_ab[:n].copy(), theta, inputs.omega[:n].copy())


def test_faults_are_flagged_and_reset_as_in_python(c_compiler, one_phase_runs, tmp_path):  # type: ignore[no-untyped-def]
    run = one_phase_runs[2]
    faulty = _faults(run.inputs, run.Ts, run.motor.psi_f, run.motor.L_d)
    est = make_estimator("virtual-flux", run.motor, run.Ts)
    resets = [k for k, meas in enumerate(faulty.measurements(run.Ts)) if est.step(meas).info["reset"]]
    assert resets == [500]  # the burst diverged the Python estimate
    py, _ = run_python(est, faulty, run.Ts)
    for precision in ("double", "float"):
        lib = export_estimator("virtual-flux", run.motor, run.Ts, {}, precision)
        c = CRunner(build(lib, tmp_path / precision), lib.name).run(faulty)
        assert np.array_equal(c[:, 4:], py[:, 4:]), precision
        assert set(np.flatnonzero(c[:, 4] == 0)) == {100, 200, 300, 400, 500}
        if precision == "double":
            err, scale = _current_errors(c, py)
            assert err.max() <= 1e-9 * scale


def test_a_qp_backend_is_not_exported(one_phase_runs):  # type: ignore[no-untyped-def]
    run = one_phase_runs[0]
    with pytest.raises(ConfigError, match="solver = 'clarabel' is not exported"):
        export_estimator("virtual-flux", run.motor, run.Ts, {"solver": "clarabel"})
    bounds = {"current_bounds": ([-100.0, -100.0], [100.0, 100.0])}
    with pytest.raises(ConfigError, match="solver = 'clarabel' is not exported"):
        export_estimator("virtual-flux", run.motor, run.Ts, bounds)  # bounds need a QP backend


def test_exported_text_states_its_numbers(one_phase_runs):  # type: ignore[no-untyped-def]
    run = one_phase_runs[1]
    lib = export_estimator("virtual-flux", run.motor, run.Ts, {"comp_bandwidth": 150.0}, "float")
    assert "comp_bandwidth = 150.0 (given)" in lib.source
    assert "rho: default, 1 / (L_d L_q) [A^2/Wb^2] on the flux metric" in lib.source
    assert "typedef float mhed_virtual_flux_real;" in lib.header
    assert "#define R_SIN sinf" in lib.source and "typedef real nreal;" in lib.source
    est = make_estimator("virtual-flux", run.motor, run.Ts)
    L = sorted((run.motor.L_d, run.motor.L_q))
    assert condition_bound(est) == pytest.approx(2.0 * L[1] / L[0] + 1.0, rel=1e-12)

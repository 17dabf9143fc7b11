"""The exported mhe against the Python estimator, sample by sample on recorded logs (each drive
set's profile and members of the generalization family, tests/export/conftest.py)."""

from __future__ import annotations

import numpy as np
import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.export import export_estimator
from mhe_drive.export.harness import angle_difference, check_source, float_agreement, run_both


def _compare(run, options, precision, tmp_path):  # type: ignore[no-untyped-def]
    lib, c, py = run_both("mhe", run.motor, run.Ts, run.inputs, options, precision, tmp_path)
    assert check_source(lib) == []
    return c, py


def _differences(c: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Largest differences of two runs' outputs: angle [rad], speed and currents relative to
    their scale (at least 1)."""
    out = [float(angle_difference(c[:, 0], py[:, 0]).max())]
    for cols in (slice(1, 2), slice(2, 4)):
        scale = max(1.0, float(np.abs(py[:, cols]).max()))
        out.append(float(np.abs(c[:, cols] - py[:, cols]).max()) / scale)
    return np.array(out)


def _assert_double_equal(run, c: np.ndarray, py: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    """Angle to 1e-9 rad, speed and currents to 1e-9 of their scale, ok and locked equal, on
    every sample. Near zero speed the window turns an active-set decision on a 1e-14 change of
    its data (scaling the currents by ``1 + 1e-14`` moves the Python estimator by 3e-4 rad on
    the family's member 5 reversal), so this holds because the C computes the arrival cost's
    inverse and the flying start's fit with the Python code's operations in its order
    (``formulations._mhe_kernels.spd_inverse``, ``mhe_drive.estimators.pll.givens_row``)."""
    diff = _differences(c, py)
    assert np.all(diff <= 1e-9), (run.label, diff)
    # ok and locked on every sample: a window the Python solver gives to its interior point
    # would show here if the C did not solve it the same way
    assert np.array_equal(c[:, 4:], py[:, 4:]), run.label


def test_double_equals_python_with_the_defaults(c_compiler, recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs:
        c, py = _compare(run, {}, "double", tmp_path / run.label)
        _assert_double_equal(run, c, py)
        assert py[:, 5].mean() > 0.1, run.label  # each run locks (the comparison covers tracking)


@pytest.mark.slow
@pytest.mark.parametrize(
    "options",
    [
        {"acquisition": False, "pll_error": "single", "inverter_dv": 2.0, "model_speed": "pll", "N": 3},
        {"prior": "kalman", "w_sigmas": 1.0, "psi_min": 0.9, "n_polygon": 3},
        {"w_sigmas": 0.8, "v_max": 0.04, "arrival_scale": 2.0, "constrained": True},
        {"constrained": False, "sigma_i": 0.05},
    ],
    ids=["tracking-single-inverter-pll-N3", "kalman-prior-halfplanes", "residual-bounds", "unconstrained"],
)
def test_double_equals_python_with_other_options(c_compiler, recorded_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs[:3]:
        opts = dict(options)
        I_c = run.motor.psi_f / run.motor.L_q
        for key in ("psi_min", "v_max"):  # given per unit of I_c above
            if key in opts:
                opts[key] = opts[key] * I_c
        c, py = _compare(run, opts, "double", tmp_path / run.label)
        _assert_double_equal(run, c, py)


def test_float_within_its_tolerance(c_compiler, recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs:
        c, py = _compare(run, {}, "float", tmp_path / run.label)
        rms_deg, lost = float_agreement(c, py)
        assert rms_deg <= 0.05, run.label
        assert lost <= 0.002 * len(run.inputs), run.label  # never loses a lock Python keeps


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"solver": "quadprog"}, "solver"),
        ({"arrival_model": "plant"}, "arrival_model"),
        ({"window_speed": "latest"}, "window_speed"),
        ({"solver_settings": {"options": {"method": "ipm"}}}, "solver_settings"),
        ({"psi_min": 50.0, "v_max": 1.0}, "psi_min"),
    ],
)
def test_options_the_c_does_not_write_are_config_errors(recorded_runs, options, named):  # type: ignore[no-untyped-def]
    run = recorded_runs[0]
    with pytest.raises(ConfigError, match=named):
        export_estimator("mhe", run.motor, run.Ts, options, "double")


def test_exported_text_states_its_numbers(recorded_runs):  # type: ignore[no-untyped-def]
    run = recorded_runs[0]
    lib = export_estimator("mhe", run.motor, run.Ts, {"sigma_i": 0.25, "N": 4}, "float")
    assert "sigma_i = 0.25 (given)" in lib.source
    assert "sigma_v: default, R I_c" in lib.source
    assert "i_max: default, 1.5 psi_f / L_d" in lib.source
    assert "#define MHED_MHE_KR_N 4" in lib.header
    assert "typedef float mhed_mhe_real;" in lib.header
    assert "#define R_EXP expf" in lib.source

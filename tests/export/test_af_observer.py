"""The exported af-observer against the Python one, sample by sample on recorded logs."""

from __future__ import annotations

import numpy as np
import pytest

from mhe_drive.export import export_estimator
from mhe_drive.export.harness import angle_difference, check_source, float_agreement, run_both


def _compare(run, options, precision, tmp_path):  # type: ignore[no-untyped-def]
    lib, c, py = run_both("af-observer", run.motor, run.Ts, run.inputs, options, precision, tmp_path)
    assert check_source(lib) == []
    return c, py


@pytest.mark.parametrize(
    "options",
    [{}, {"acquisition": False, "pll_error": "single", "inverter_dv": 2.0, "pll_bandwidth": 50.0}],
    ids=["defaults", "tracking-single-inverter"],
)
def test_double_equals_python(c_compiler, recorded_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs:
        c, py = _compare(run, options, "double", tmp_path / run.label)
        assert angle_difference(c[:, 0], py[:, 0]).max() <= 1e-9, run.label
        scale = max(1.0, float(np.abs(py[:, 1]).max()))
        assert np.abs(c[:, 1] - py[:, 1]).max() <= 1e-9 * scale, run.label
        assert np.array_equal(c[:, 4:], py[:, 4:]), run.label  # ok and locked, every sample
        assert np.all(np.isnan(c[:, 2:4]))  # it estimates no currents


def test_float_within_its_tolerance(c_compiler, recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs:
        c, py = _compare(run, {}, "float", tmp_path / run.label)
        rms_deg, lost = float_agreement(c, py)
        assert rms_deg <= 0.05, run.label
        assert lost <= 0.002 * len(run.inputs), run.label  # never loses a lock Python keeps


def test_exported_text_states_its_numbers(c_compiler, recorded_runs):  # type: ignore[no-untyped-def]
    run = recorded_runs[0]
    lib = export_estimator("af-observer", run.motor, run.Ts, {"comp_bandwidth": 3.0}, "float")
    assert "comp_bandwidth = 3.0 (given)" in lib.source
    assert "pll_bandwidth: default, min(100 Hz, 1 / (40 Ts))" in lib.source
    assert "typedef float mhed_af_observer_real;" in lib.header
    assert "#define R_SIN sinf" in lib.source  # single-precision math on a float FPU

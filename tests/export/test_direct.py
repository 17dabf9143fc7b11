"""The exported direct estimator against the Python one, sample by sample on recorded logs."""

from __future__ import annotations

import shutil
import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.export import export_estimator
from mhe_drive.export.harness import (
    CRunner,
    Inputs,
    angle_difference,
    build,
    check_source,
    float_agreement,
    run_python,
)

#: the Cortex-M4F build (single-precision FPU) of the acceptance
M4_FLAGS = ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2", "-std=c99", "-Wall",
            "-Wextra", "-Werror", "-pedantic", "-Wvla", "-Wdouble-promotion")  # fmt: skip
#: what the float object may call: <math.h>'s single-precision functions
M4_CALLS = {"sinf", "cosf", "sqrtf", "fabsf", "atan2f", "hypotf", "fmodf", "expf", "logf", "floorf",
            "asinf", "remainderf", "rintf"}  # fmt: skip


def _python(run, options, theta0=0.0, omega0=0.0):  # type: ignore[no-untyped-def]
    est = make_estimator("direct", run.motor, run.Ts, **options)
    return run_python(est, run.inputs, run.Ts, theta0, omega0)[0]


def _c(run, options, precision, folder, theta0=0.0, omega0=0.0):  # type: ignore[no-untyped-def]
    lib = export_estimator("direct", run.motor, run.Ts, options, precision)
    assert check_source(lib) == []
    return CRunner(build(lib, folder), lib.name).run(run.inputs, theta0, omega0)


def _assert_equal(c: np.ndarray, py: np.ndarray, label: str) -> None:
    """Double precision: 1e-9 rad in angle, 1e-9 relative in speed, the same flags."""
    assert angle_difference(c[:, 0], py[:, 0]).max() <= 1e-9, label
    scale = max(1.0, float(np.abs(py[:, 1]).max()))
    assert np.abs(c[:, 1] - py[:, 1]).max() <= 1e-9 * scale, label
    assert np.array_equal(c[:, 4:], py[:, 4:]), label  # ok and locked, every sample
    assert np.all(np.isnan(c[:, 2:4]))  # it estimates no currents


@pytest.fixture(scope="module")
def python_defaults(recorded_runs):  # type: ignore[no-untyped-def]
    """The Python estimator's outputs with the default options, one array per recorded run."""
    return [_python(run, {}) for run in recorded_runs]


@pytest.fixture(scope="module")
def c_defaults(c_compiler, recorded_runs, tmp_path_factory):  # type: ignore[no-untyped-def]
    """The exported C's outputs with the default options: ``{precision: [one array per run]}``
    (the libraries compiled two at a time)."""
    folder = tmp_path_factory.mktemp("direct")
    jobs = [(p, k, run) for p in ("double", "float") for k, run in enumerate(recorded_runs)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        outs = list(pool.map(lambda job: _c(job[2], {}, job[0], folder / f"{job[0]}{job[1]}"), jobs))
    n = len(recorded_runs)
    return {"double": outs[:n], "float": outs[n:]}


def test_double_equals_python(recorded_runs, python_defaults, c_defaults):  # type: ignore[no-untyped-def]
    for run, py, c in zip(recorded_runs, python_defaults, c_defaults["double"], strict=True):
        _assert_equal(c, py, run.label)
        assert np.count_nonzero(py[:, 5] == 1) > 0.5 * len(run.inputs), run.label  # mostly locked


def test_float_within_its_tolerance(recorded_runs, python_defaults, c_defaults):  # type: ignore[no-untyped-def]
    for run, py, c in zip(recorded_runs, python_defaults, c_defaults["float"], strict=True):
        rms_deg, lost = float_agreement(c, py)
        assert rms_deg <= 0.05, run.label
        assert lost == 0, run.label  # never loses a lock Python keeps


#: options beside the defaults: the other output filters, guess, Hessians and compensations
OTHER_OPTIONS = [
    {"output_filter": "dual-pll", "guess": "raw", "inverter_drop": 2.0},
    {"output_filter": "none", "hessian": "exact", "rho_min": 5.0, "inverter_drop": 2.0,
     "inverter_band": 0.5, "speed_chord": False, "compensate_resistance": False},
    {"fir_N": 4, "hessian": "gauss-newton", "omega_domain": 500.0, "max_iter": 2},
    {"acquisition": False},
]  # fmt: skip
OTHER_IDS = ["dual-pll-raw-sign", "none-exact-selective-band", "short-fir-gauss-newton", "no-acquisition"]


@pytest.mark.parametrize("options", OTHER_OPTIONS, ids=OTHER_IDS)
def test_double_equals_python_other_options(c_compiler, recorded_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    run = recorded_runs[-1]  # a family member's reversal: searches and polarity flips
    _assert_equal(_c(run, options, "double", tmp_path), _python(run, options), run.label)


@pytest.mark.slow
@pytest.mark.parametrize("options", OTHER_OPTIONS, ids=OTHER_IDS)
def test_double_equals_python_other_options_every_run(c_compiler, recorded_runs, options, tmp_path):  # type: ignore[no-untyped-def]
    for run in recorded_runs:
        _assert_equal(_c(run, options, "double", tmp_path / run.label), _python(run, options), run.label)


def _perturbed(inputs: Inputs) -> Inputs:
    """``inputs`` with a lost phase, two lost phases, an absurd reading, a missing voltage and a
    voltage spike that drives the output beyond its limit."""
    i_abc, v_prev = inputs.i_abc.copy(), inputs.v_ab_prev.copy()
    i_abc[100:110, 0] = np.nan  # two phases still serve
    i_abc[200:203, :2] = np.nan  # one phase: flagged
    i_abc[300, 1] = 1e9  # beyond 100 short-circuit currents: flagged
    v_prev[400, 0] = np.nan  # no voltage: flagged
    v_prev[500:520] = 1e7  # a diverged output: reset
    return replace(inputs, i_abc=i_abc, v_ab_prev=v_prev)


def test_flagged_samples_and_a_known_start(c_compiler, recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    run = replace(recorded_runs[0], inputs=_perturbed(recorded_runs[0].inputs))
    options = {"speed_chord": False}  # the chord would bound the speed below its limit
    py = _python(run, options, 0.3, 50.0)
    assert np.all(py[[200, 300, 400], 4] == 0)  # the perturbed readings are flagged
    assert py[150, 5] == 1  # the known start is locked before them
    reset = (py[500:522, 0] == 0.0) & (py[500:522, 1] == 0.0) & (py[500:522, 4] == 0)
    assert np.any(reset) and np.all(py[500:522, 5] == 0)  # restarted from no knowledge
    _assert_equal(_c(run, options, "double", tmp_path, 0.3, 50.0), py, run.label)


def test_bounded_fir_is_not_exported(recorded_runs):  # type: ignore[no-untyped-def]
    run = recorded_runs[0]
    with pytest.raises(ConfigError, match="alpha_max"):
        export_estimator("direct", run.motor, run.Ts, {"alpha_max": 1e5})


def test_exported_text_states_its_numbers(recorded_runs):  # type: ignore[no-untyped-def]
    run = recorded_runs[0]
    lib = export_estimator("direct", run.motor, run.Ts, {"rho_min": 2.0}, "float")
    assert "rho_min = 2.0 (given)" in lib.source
    assert "fir_N: default, 10 (002)" in lib.source
    assert "sigma_v: default, 2 L_S (0.005 psi_f / L_q) / Ts" in lib.source
    assert "static const real FIR_PINV[2][32]" in lib.source  # N = 10: 3 N + 2 columns
    assert "#define MHED_DIRECT_FIR_LEN 11" in lib.header
    assert "typedef float mhed_direct_real;" in lib.header
    assert "#define R_ASIN asinf" in lib.source  # single-precision math on a float FPU
    pll = export_estimator("direct", run.motor, run.Ts, {"output_filter": "dual-pll"}, "double")
    assert "pll_bandwidth: default, 1 / (20 Ts)" in pll.source
    assert "static const real FIR_PINV" not in pll.source


def test_builds_for_cortex_m4f(recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    gcc, nm = shutil.which("arm-none-eabi-gcc"), shutil.which("arm-none-eabi-nm")
    if gcc is None or nm is None:
        pytest.skip("no arm-none-eabi-gcc: the Cortex-M4F build cannot be checked")
    run = recorded_runs[0]
    _, source = export_estimator("direct", run.motor, run.Ts, {}, "float").write(tmp_path)
    obj = tmp_path / "direct.o"
    proc = subprocess.run([gcc, *M4_FLAGS, "-c", str(source), "-o", str(obj)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    calls = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()
    assert set(calls[1::2]) <= M4_CALLS  # no double arithmetic, nothing beyond <math.h>

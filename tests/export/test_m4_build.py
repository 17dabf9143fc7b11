"""The exported af-observer built for the Cortex-M4F and run on the emulated board (the path of
``benchmarks/export.py``): it compiles cleanly, and its outputs are the host float build's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.m4 import firmware
from mhe_drive.export import export_estimator
from mhe_drive.export.harness import CRunner, Inputs, build

SAMPLES = 300
#: the warnings the exported code must be clean of, on the M4 too
STRICT = ("-Wall", "-Wextra", "-Werror", "-pedantic", "-Wvla")


@pytest.fixture(scope="module")
def m4_tools() -> None:
    missing = firmware.missing_tools()
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed ({firmware.INSTALL}): no Cortex-M4F build")


def _head(inputs: Inputs, n: int) -> Inputs:
    return Inputs(inputs.i_abc[:n], inputs.v_ab_prev[:n], inputs.v_ab[:n], inputs.theta[:n], inputs.omega[:n])


def test_af_observer_on_the_m4_equals_the_host_float_build(  # type: ignore[no-untyped-def]
    c_compiler, m4_tools, recorded_runs, tmp_path
):
    run = recorded_runs[0]
    lib = export_estimator("af-observer", run.motor, run.Ts, {}, "float")
    elf, obj = firmware.build_firmware(lib, run.inputs, tmp_path / "m4", SAMPLES, extra_flags=STRICT)
    sizes = firmware.object_sizes(obj)
    assert sizes.text > 0 and sizes.data + sizes.bss == 0  # the state is the caller's, no globals
    m4 = firmware.run_firmware(elf, timeout=60.0)
    assert abs(m4.calibration_error) < 0.5  # 1000 NOPs counted as 1000 instructions
    host = CRunner(build(lib, tmp_path / "host"), lib.name).run(_head(run.inputs, SAMPLES))
    assert m4.outputs.shape == host.shape == (SAMPLES, 6)
    err = np.abs(np.remainder(m4.outputs[:, 0] - host[:, 0] + math.pi, 2.0 * math.pi) - math.pi)
    assert err.max() <= 1e-4  # float: the two C libraries' sinf/cosf differ in the last bits
    scale = max(1.0, float(np.abs(host[:, 1]).max()))
    assert np.abs(m4.outputs[:, 1] - host[:, 1]).max() <= 1e-4 * scale
    assert np.array_equal(m4.outputs[:, 4:], host[:, 4:])  # ok and locked, every sample
    assert np.all(np.isnan(m4.outputs[:, 2:4]))
    assert np.any(host[:, 5] == 1)  # the log reaches the tracking observer, not only the flying start
    assert np.all(m4.instructions > 0) and m4.state_bytes > 0 and m4.stack_bytes > 0


def test_systick_counts_match_an_instruction_trace(c_compiler, m4_tools, recorded_runs, tmp_path):  # type: ignore[no-untyped-def]
    """Every step's SysTick count under -icount against the emulator's own log of executed
    instructions: they differ by the call sequence (loading the arguments, the bl), the same
    few instructions on every sample, flying start and tracking alike."""
    run = recorded_runs[0]
    lib = export_estimator("af-observer", run.motor, run.Ts, {}, "float")
    elf, _ = firmware.build_firmware(lib, run.inputs, tmp_path, 30)
    counted = firmware.run_firmware(elf, timeout=60.0).instructions
    traced = firmware.trace_step_counts(elf, f"{lib.name}_step", timeout=60.0)
    assert traced.shape == counted.shape == (30,)
    # both kinds of step are in the 30 samples: the flying start's, its hand-over (some seven
    # times a fit sample) and tracking
    assert traced.max() > 5 * traced.min()
    offset = counted - traced
    assert np.all(offset == offset[0]) and 1 <= offset[0] <= 8

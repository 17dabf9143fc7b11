r"""The exported C libraries (``mhe-drive export``): speed and size here and on a Cortex-M4F.

Per estimator of :data:`mhe_drive.export.EXPORTERS` (an estimator without an exporter on this
tree is named and skipped), on a recorded log of a drive set's profile (simulated sensor-fed,
written in the log format and read back, as the export tests record theirs):

1. This machine: ns per step of the exported C in double and in float (the test harness's
   driver: ``clock_gettime`` around each ``step`` call, so the reading's own cost, some 20 ns,
   is in the figure), the Python step (``perf_counter_ns`` around ``Estimator.step``) and,
   where the estimator has a compiled numba step, that step timed inside its kernel
   (:mod:`benchmarks._export_kernels`). Each is the median over the log's samples; the
   configurations run interleaved, ``--repeats`` times, and the median over the repeats is
   printed with its ratio to the C double figure of the same run.
2. The library's host object (``cc -O2``; ``size``: text, data, bss) and its state struct.
3. The library in float for the Cortex-M4F (``arm-none-eabi-gcc``, :data:`M4_FLAGS`): the
   sizes of its object alone, and the instructions per step counted on the emulated MPS2 AN386
   board over the first ``--m4-samples`` samples (:mod:`benchmarks.m4.firmware` says how they
   are counted): median, 95th percentile, maximum. Where the timed options are not the
   estimator's defaults, the defaults are run on the M4 too. ``--m4-profile N`` adds where the
   step spends its instructions, per function, from the emulator's execution log.

The export's targets are printed beside the figures: MHE N = 5 in double <= 4 us per step and
af-observer <= 0.5 us here; on the Cortex-M4F, MHE N = 5 in float <= 16,000 instructions per
step, code <= 32 KB, RAM <= 8 KB.

Usage (from the repository root, as a module, like the other benchmarks)::

    python -m benchmarks.export [--estimators af-observer mhe] [--repeats 5] [--m4-samples 1000]
                                [--no-m4] [--duration 0.4] [--m4-profile 40]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.export")

import argparse  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks._export_kernels import time_af_steps, time_mhe_steps_at  # noqa: E402
from benchmarks.m4 import firmware  # noqa: E402
from mhe_drive._loop_kernels import read_cycles  # noqa: E402
from mhe_drive.drive.parameters import MotorParameters  # noqa: E402
from mhe_drive.drive.profiles import get_profile  # noqa: E402
from mhe_drive.drive.sets import drive_parameters  # noqa: E402
from mhe_drive.errors import MheDriveError  # noqa: E402
from mhe_drive.estimators.compiled import AF_OBSERVER, MHE, CompiledOutputs, compiled_step  # noqa: E402
from mhe_drive.estimators.registry import estimator_entry, make_estimator  # noqa: E402
from mhe_drive.export import EXPORTERS, CLibrary, export_estimator  # noqa: E402
from mhe_drive.export.harness import CFLAGS, CRunner, Inputs, build, compiler, run_python  # noqa: E402
from mhe_drive.logs import measurements, read_log  # noqa: E402
from mhe_drive.simulate import simulate  # noqa: E402

M4_FLAGS = firmware.M4_FLAGS
#: the estimators in the order they are reported
ORDER = ("mhe", "af-observer", "virtual-flux", "direct")
#: the export's targets: (estimator, figure) -> (limit, unit)
TARGETS = {
    ("mhe", "C double"): (4000.0, "ns"),
    ("af-observer", "C double"): (500.0, "ns"),
    ("mhe", "m4 instructions"): (16_000.0, "instructions"),
    ("mhe", "m4 code"): (32 * 1024.0, "B"),
    ("mhe", "m4 ram"): (8 * 1024.0, "B"),
}


@dataclass(frozen=True)
class Case:
    """What an estimator is timed on: a profile (its drive set's), the options, and whether it
    starts from the log's first sensor reading (else from ``reset(0, 0)``, its own start)."""

    profile: str
    options: dict[str, Any] = field(default_factory=dict)
    from_sensor: bool = False
    note: str = "the options' defaults"


CASES = {
    "mhe": Case(
        "andersson2018-reversal",
        {"N": 5, "acquisition": False},
        from_sensor=True,
        note="N = 5, tracking from the first sensor reading, the step its numba kernel compiles",
    ),  # fmt: skip
    "af-observer": Case(
        "andersson2018-reversal",
        {"acquisition": False},
        from_sensor=True,
        note="tracking from the first sensor reading, the step its numba kernel compiles",
    ),  # fmt: skip
    "virtual-flux": Case("eull2020-speed-step"),
    "direct": Case("preindl2020-speed"),
}


@dataclass(frozen=True)
class Recorded:
    """A recorded log as the exported code reads it."""

    profile: str
    motor: MotorParameters
    Ts: float
    inputs: Inputs


def record(profile_name: str, duration: float, folder: Path) -> Recorded:
    """``duration`` [s] of ``profile_name`` simulated on its drive set's sensors (seed 1),
    written as a log and read back."""
    profile = get_profile(profile_name)
    drive = drive_parameters(profile.drive)
    result = simulate(drive, profile, duration=min(duration, profile.duration), seed=1)
    path = folder / f"{profile_name}.npz"
    result.to_log(path)
    log = read_log(path)
    return Recorded(profile_name, drive.motor, log.Ts, Inputs.of(measurements(log)))


def start_of(case: Case, inputs: Inputs) -> tuple[float, float]:
    """The reset point: the first sensor reading (``from_sensor``, where finite), else (0, 0)."""
    theta0, omega0 = float(inputs.theta[0]), float(inputs.omega[0])
    if case.from_sensor and math.isfinite(theta0) and math.isfinite(omega0):
        return theta0, omega0
    return 0.0, 0.0


def difference(out: np.ndarray, py: np.ndarray) -> str:
    """The largest difference of outputs ``out`` from Python's ``py`` (``(n, 6)`` arrays,
    :data:`~mhe_drive.export.harness.COLUMNS`, or ``(n,)`` angles): in the angle where Python
    estimates one, else in the alpha-beta currents."""
    theta = out if out.ndim == 1 else out[:, 0]
    if np.isfinite(py[:, 0]).any():
        err = np.abs(np.remainder(theta - py[:, 0] + math.pi, 2.0 * math.pi) - math.pi)
        return f"{float(np.nanmax(err)):.1e} rad"
    if out.ndim == 2 and np.isfinite(py[:, 2:4]).any():
        return f"{float(np.nanmax(np.abs(out[:, 2:4] - py[:, 2:4]))):.1e} A"
    return "-"


# ---- this machine ---------------------------------------------------------------------------


NumbaTimer = Callable[[], tuple[float, np.ndarray]]


def numba_timer(name: str, run: Recorded, case: Case) -> tuple[NumbaTimer | None, str]:
    """A function timing the estimator's compiled numba step over the log (median ns and the
    angles), or None and why not."""
    probe = make_estimator(name, run.motor, run.Ts, **case.options)
    step = compiled_step(probe)
    if step is None:
        return None, "no compiled numba step in this configuration"
    if step.kind not in (AF_OBSERVER, MHE):
        return None, f"no timing kernel for the compiled step {step.kind!r} yet"
    start = start_of(case, run.inputs)
    n = len(run.inputs)

    def once() -> tuple[float, np.ndarray]:
        est = make_estimator(name, run.motor, run.Ts, **case.options)
        est.reset(*start)
        s = compiled_step(est)
        if s is None:
            raise RuntimeError(f"{name}: the compiled step went away after reset")
        theta, counts = np.empty(n), np.zeros(n, dtype=np.uint64)
        ins = run.inputs
        c0, t0 = read_cycles(), time.perf_counter()
        if s.kind == MHE:
            time_mhe_steps_at(*s.arrays[3].dims)(ins.i_abc, ins.v_ab_prev, ins.v_ab, *s.arrays, theta, counts)
        else:
            time_af_steps(ins.i_abc, ins.v_ab_prev, *s.arrays, *s.flags, theta, counts)  # type: ignore[call-arg]
        wall, counted = time.perf_counter() - t0, read_cycles() - c0
        s.finish(CompiledOutputs(step_time=np.zeros(n), info={}))
        if counted <= 0:
            return math.nan, theta
        return float(np.median(counts)) * wall / counted * 1e9, theta

    once()  # compile
    return once, ""


def host_object(cc: str, lib: CLibrary, folder: Path) -> tuple[firmware.Sizes, int]:
    """The library compiled alone on this machine by ``cc`` (:data:`CFLAGS`): its ``size`` and
    the ``sizeof`` of its state struct (a two-line program prints it)."""
    folder.mkdir(parents=True, exist_ok=True)
    _, source = lib.write(folder)
    obj = folder / f"{lib.name}.o"
    subprocess.run([cc, *CFLAGS, "-c", "-o", str(obj), str(source)], check=True)
    probe = folder / "sizeof_state.c"
    probe.write_text(
        f'#include <stdio.h>\n#include "{lib.name}.h"\n'
        f'int main(void) {{ printf("%lu\\n", (unsigned long)sizeof({lib.name}_state)); return 0; }}\n'
    )
    exe = folder / "sizeof_state"
    subprocess.run([cc, "-std=c99", "-I", str(folder), "-o", str(exe), str(probe)], check=True)
    state = int(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)
    return firmware.object_sizes(obj, "size"), state


@dataclass(frozen=True)
class HostFigures:
    """This machine's figures of one estimator: median ns per step by path (``"C double"``,
    ``"C float"``, ``"numba"``, ``"Python"``), why there is no numba figure, each path's
    largest difference from Python (:func:`difference`), and per precision the host object's
    sizes with the state struct's size [bytes]."""

    median: dict[str, float]
    numba_note: str
    agreement: dict[str, str]
    objects: dict[str, tuple[firmware.Sizes, int]]


def time_here(cc: str, name: str, run: Recorded, case: Case, repeats: int, folder: Path) -> HostFigures:
    """C double, C float, numba (where there is one) and Python timed interleaved over
    ``repeats``, with their differences from Python and the host objects."""
    start = start_of(case, run.inputs)
    libs = {p: export_estimator(name, run.motor, run.Ts, case.options, p) for p in ("double", "float")}
    runners = {f"C {p}": CRunner(build(lib, folder / p), lib.name) for p, lib in libs.items()}
    numba_once, numba_note = numba_timer(name, run, case)
    times: dict[str, list[float]] = {key: [] for key in (*runners, "numba", "Python")}
    py_out = np.empty(0)
    numba_theta = np.empty(0)
    for _ in range(repeats):
        for key, runner in runners.items():
            times[key].append(float(np.median(runner.step_times(run.inputs, *start))))
        if numba_once is not None:
            ns, numba_theta = numba_once()
            times["numba"].append(ns)
        est = make_estimator(name, run.motor, run.Ts, **case.options)
        py_out, py_ns = run_python(est, run.inputs, run.Ts, *start)
        times["Python"].append(py_ns)
    agreement = {key: difference(r.run(run.inputs, *start), py_out) for key, r in runners.items()}
    if numba_once is not None:
        agreement["numba"] = difference(numba_theta, py_out)
    return HostFigures(
        median={key: float(np.median(v)) for key, v in times.items() if v},
        numba_note=numba_note,
        agreement=agreement,
        objects={p: host_object(cc, lib, folder / f"obj-{p}") for p, lib in libs.items()},
    )


# ---- Cortex-M4F -------------------------------------------------------------------------------


def m4_cases(name: str, case: Case) -> list[tuple[str, Case]]:
    """The configurations run on the M4: the timed one, and the defaults where it differs."""
    defaults = estimator_entry(name).options()
    rows = [("as timed", case)]
    if any(defaults.get(k) != v for k, v in case.options.items()):
        rows.append(("defaults", Case(case.profile, {}, from_sensor=False)))
    return rows


@dataclass(frozen=True)
class M4Figures:
    """One configuration on the M4: the library object's sizes, what the firmware links from
    the C runtime for it, and the firmware's run."""

    library: firmware.Sizes
    runtime: firmware.Sizes
    run: firmware.M4Run


def on_m4(name: str, run: Recorded, case: Case, samples: int, folder: Path) -> M4Figures:
    """The float library on the emulated Cortex-M4F."""
    lib = export_estimator(name, run.motor, run.Ts, case.options, "float")
    n = min(samples, len(run.inputs))
    elf, obj = firmware.build_firmware(lib, run.inputs, folder, n, start_of(case, run.inputs))
    return M4Figures(firmware.object_sizes(obj), firmware.runtime_sizes(elf), firmware.run_firmware(elf))


def print_profile(name: str, run: Recorded, case: Case, samples: int, folder: Path) -> None:
    """Where the float step spends its instructions on the M4, per function, over the second
    half of the first ``samples`` samples (the emulator's execution log: slow, hence short)."""
    lib = export_estimator(name, run.motor, run.Ts, case.options, "float")
    n = min(samples, len(run.inputs))
    elf, _ = firmware.build_firmware(lib, run.inputs, folder, n, start_of(case, run.inputs))
    profile = firmware.step_profile(elf, f"{lib.name}_step", n // 2)
    total = sum(v for _, v in profile)
    print(f"  M4F float, as timed: instructions per step by function, samples {n // 2} to {n - 1}")
    print(f"    (total {total:.0f}; from the execution log):")
    for function, count in profile[:8]:
        print(f"      {function:40s} {count:9.0f}  {100.0 * count / total:5.1f} %")


# ---- report -----------------------------------------------------------------------------------


def _target(name: str, figure: str, value: float) -> str:
    entry = TARGETS.get((name, figure))
    if entry is None:
        return ""
    limit, unit = entry
    verdict = "met" if value <= limit else "NOT met"
    return f"  [target <= {limit:,.0f} {unit}: {verdict}]"


def print_here(name: str, result: HostFigures) -> None:
    """The table of this machine's figures."""
    med = result.median
    base = med["C double"]
    print(f"  {'this machine':14s} {'median ns/step':>15s} {'x C double':>11s} {'max diff vs Python':>19s}")
    for key in ("C double", "C float", "numba", "Python"):
        if key not in med:
            print(f"  {key:14s} {'-':>15s} {'':>11s} {'':>19s}  ({result.numba_note})")
            continue
        target = _target(name, key, med[key])
        agree = result.agreement.get(key, "")
        print(f"  {key:14s} {med[key]:15.0f} {med[key] / base:11.2f} {agree:>19s}{target}")
    for precision, (sizes, state) in result.objects.items():
        print(
            f"  host object ({precision}, cc -O2): text {sizes.text} B, data {sizes.data} B, "
            f"bss {sizes.bss} B; state struct {state} B"
        )


def print_m4(name: str, label: str, fig: M4Figures) -> None:
    """The Cortex-M4F figures of one configuration."""
    lib, rt, m4 = fig.library, fig.runtime, fig.run
    ins = m4.instructions
    ram = lib.ram + m4.state_bytes
    print(f"  M4F float, {label}:")
    print(
        f"    library object: text {lib.text} B, data {lib.data} B, bss {lib.bss} B"
        f"{_target(name, 'm4 code', lib.text)}"
    )
    print(
        f"    RAM: static {lib.ram} B + state struct {m4.state_bytes} B = {ram} B; "
        f"stack used by the steps {m4.stack_bytes} B{_target(name, 'm4 ram', ram)}"
    )
    print(
        f"    linked from newlib/libgcc for it: text {rt.text} B, data {rt.data} B, bss {rt.bss} B"
        f" (library + runtime code {lib.text + rt.text} B)"
    )
    worst = int(np.argmax(ins))
    median = float(np.median(ins))
    print(
        f"    instructions/step over {len(ins)} samples: median {median:.0f}, "
        f"p95 {np.percentile(ins, 95):.0f}, max {ins.max()} (sample {worst})"
    )
    verdicts = [_target(name, "m4 instructions", v).strip() for v in (median, float(ins.max()))]
    if verdicts[0]:
        print(f"      median {verdicts[0]}, max {verdicts[1]}")
    if abs(m4.calibration_error) >= 0.5:
        print(f"    WARNING: the 1000-NOP calibration counted {1000 + m4.calibration_error:.2f}")


def bench(cc: str, name: str, args: argparse.Namespace, logs: dict[str, Recorded], folder: Path) -> None:
    """Every figure of one estimator."""
    case = CASES.get(name, Case(args.profile or "andersson2018-reversal"))
    profile = args.profile or case.profile
    if profile not in logs:
        logs[profile] = record(profile, args.duration, folder)
    run = logs[profile]
    start = start_of(case, run.inputs)
    print(f"\n{name}: {profile}, {len(run.inputs)} samples, Ts = {run.Ts * 1e6:g} us; {case.note};")
    print(f"  options {case.options or '{}'}, reset({start[0]:.4g}, {start[1]:.4g})")
    try:
        here = time_here(cc, name, run, case, args.repeats, folder / name)
    except MheDriveError as exc:
        print(f"  skipped: {exc}")
        return
    print_here(name, here)
    if args.no_m4:
        return
    missing = firmware.missing_tools()
    if missing:
        print(f"  M4F part skipped: {', '.join(missing)} not found; install with\n    {firmware.INSTALL}")
        return
    for label, m4_case in m4_cases(name, case):
        fig = on_m4(name, run, m4_case, args.m4_samples, folder / name / f"m4-{label.split()[0]}")
        theta0, omega0 = start_of(m4_case, run.inputs)
        print_m4(name, f"{label} (options {m4_case.options or '{}'}, reset({theta0:.4g}, {omega0:.4g}))", fig)
    if args.m4_profile > 0:
        print_profile(name, run, case, args.m4_profile, folder / name / "m4-profile")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--estimators", nargs="*", default=None, help="default: every exported one")
    parser.add_argument("--profile", default=None, help="one profile for all (default: each estimator's own)")
    parser.add_argument("--duration", type=float, default=0.4, help="seconds of the profile recorded")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--m4-samples", type=int, default=1000)
    parser.add_argument("--no-m4", action="store_true", help="skip the Cortex-M4F part")
    parser.add_argument(
        "--m4-profile", type=int, default=0, metavar="N",
        help="also the M4 instructions per function over the second half of N samples (slow: 0 = off)",
    )  # fmt: skip
    args = parser.parse_args()
    cc = compiler()
    if cc is None:
        sys.exit("no C compiler (cc, gcc or clang) on this machine: the exported C cannot be built")
    names = args.estimators or [n for n in ORDER if n in EXPORTERS] + sorted(set(EXPORTERS) - set(ORDER))
    skipped = [n for n in ORDER if n not in EXPORTERS and not args.estimators]
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; C flags {' '.join(CFLAGS)}")
    print(f"M4F flags {' '.join(M4_FLAGS)}; board mps2-an386, -icount shift={firmware.ICOUNT_SHIFT}")
    for n in skipped:
        print(f"{n}: no exporter on this tree (mhe_drive.export.EXPORTERS), skipped")
    logs: dict[str, Recorded] = {}
    with tempfile.TemporaryDirectory(prefix="export-bench-") as tmp:
        for name in names:
            if name not in EXPORTERS:
                print(f"\n{name}: no exporter on this tree, skipped")
                continue
            bench(cc, name, args, logs, Path(tmp))
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

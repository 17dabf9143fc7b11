r"""An exported library on an emulated Cortex-M4F: built, sized, run, its instructions counted.

The board is the emulator's MPS2 AN386 (``qemu-system-arm -M mps2-an386``: a Cortex-M4 with
the single-precision FPU). The firmware is this folder's start-up code (``startup.c``: vector
table, ``.data``/``.bss`` set-up, FPU on), its two semihosting calls (``semihosting.c``), its
linker script (``mps2_an386.ld``) and a main written from ``main.c.in`` for the library, with
the log as a ``const`` array (:func:`log_header`).

Counting instructions: the emulator does not model the DWT cycle counter (``DWT->CYCCNT``
reads 0), but with ``-icount shift=S`` its virtual clock advances exactly ``2**S`` ns per
executed instruction, and SysTick, clocked from the board's 25 MHz core clock, counts that
virtual time. The ticks between the two SysTick readings around a step are therefore
``2**S * 25e6 / 1e9`` (6.4 at ``S = 8``) per instruction; the reading's own cost (two
readings with nothing between them) is subtracted, and a block of 1000 NOPs measured the same
way checks the constant on every run (:attr:`M4Run.calibration_error`). The count is of
instructions, not cycles: a Cortex-M4 spends more than one cycle on loads, branches,
divisions and square roots.

The sizes (:func:`object_sizes`) are those of the library's object file alone
(``arm-none-eabi-size``: ``text`` the code and constants, ``data + bss`` its static RAM); the
state struct lives in the caller's RAM and is reported apart (``sizeof``, printed by the
firmware), as is the stack the steps used (painted and scanned). The C library's single
precision ``sinf``, ``cosf``, ``atan2f``, ... that the step calls are linked from newlib and
counted in the instructions, not in the library's size; :func:`runtime_sizes` says how much
the firmware links from the toolchain's libraries.

A second, independent count comes from the emulator's log of every executed instruction
(:func:`executed`: one instruction per translation block, ``-d exec,nochain``):
:func:`trace_step_counts` counts each step call in it (the test compares it with the SysTick
count), :func:`step_profile` charges each instruction to the function it lies in.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhe_drive.export.cwriter import real_literal
from mhe_drive.export.harness import COLUMNS, Inputs
from mhe_drive.export.library import CLibrary

#: the Cortex-M4F target: the FPU's single-precision registers, hard-float calling convention
M4_FLAGS = ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb", "-O2", "-std=c99")
#: the tools, and the Debian line that installs them
TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm")
INSTALL = "sudo apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
#: ``-icount shift``: 2**ICOUNT_SHIFT ns of virtual time per instruction
ICOUNT_SHIFT = 8
#: the SysTick clock of the emulated AN386 board [Hz]
SYSCLK_HZ = 25_000_000
#: SysTick ticks per executed instruction under ``-icount shift=ICOUNT_SHIFT``
TICKS_PER_INSTRUCTION = 2**ICOUNT_SHIFT * SYSCLK_HZ / 1e9
FOLDER = Path(__file__).resolve().parent
_FIRMWARE = ("startup.c", "semihosting.c")


def missing_tools() -> list[str]:
    """The tools of :data:`TOOLS` not on this machine's ``PATH``."""
    return [tool for tool in TOOLS if shutil.which(tool) is None]


def _run(cmd: Sequence[str], timeout: float = 120.0) -> str:
    proc = subprocess.run(list(cmd), capture_output=True, text=True, check=False, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}{proc.stdout}")
    return proc.stdout


def log_header(name: str, precision: str, inputs: Inputs, n: int, theta0: float, omega0: float) -> str:
    """``log_data.h``: the first ``n`` samples of ``inputs`` as ``log_rows[LOG_N][9]`` of the
    library's real type (rows ``i_abc, v_ab_prev, v_ab, theta, omega``; literals that read
    back exactly in ``precision``, as the host driver's conversions give them) and the reset
    point ``LOG_THETA0``, ``LOG_OMEGA0``."""
    if not 0 < n <= len(inputs):
        raise ValueError(f"n = {n}: the log has {len(inputs)} samples")
    rows = np.column_stack([inputs.i_abc, inputs.v_ab_prev, inputs.v_ab, inputs.theta, inputs.omega])[:n]
    body = ",\n".join("    {" + ", ".join(real_literal(x, precision) for x in row) + "}" for row in rows)
    return (
        "/* The log the benchmark firmware steps through (generated). */\n"
        "#include <math.h>\n\n"
        f"#define LOG_N {n}L\n"
        f"#define LOG_THETA0 {real_literal(theta0, precision)}\n"
        f"#define LOG_OMEGA0 {real_literal(omega0, precision)}\n\n"
        f"static const {name}_real log_rows[LOG_N][9] = {{\n{body}\n}};\n"
    )


@dataclass(frozen=True)
class Sizes:
    """Section sizes of an object file [bytes]: ``text`` (code and constants), ``data``, ``bss``."""

    text: int
    data: int
    bss: int

    @property
    def ram(self) -> int:
        """Static RAM: ``data + bss``."""
        return self.data + self.bss


def object_sizes(obj: str | Path, tool: str = "arm-none-eabi-size") -> Sizes:
    """The Berkeley ``size`` of ``obj`` (``size`` for a host object)."""
    lines = _run([tool, str(obj)]).splitlines()
    text, data, bss = (int(v) for v in lines[1].split()[:3])
    return Sizes(text, data, bss)


def compile_library(lib: CLibrary, folder: str | Path, extra_flags: Sequence[str] = ()) -> Path:
    """Write ``lib`` into ``folder`` and compile it alone for the Cortex-M4F (:data:`M4_FLAGS`
    and ``extra_flags``); returns the object file."""
    out = Path(folder)
    _, source = lib.write(out)
    obj = out / f"{lib.name}.o"
    _run(["arm-none-eabi-gcc", *M4_FLAGS, *extra_flags, "-c", "-o", str(obj), str(source)])
    return obj


def build_firmware(
    lib: CLibrary, inputs: Inputs, folder: str | Path, n: int, start: tuple[float, float] = (0.0, 0.0),
    extra_flags: Sequence[str] = (),
) -> tuple[Path, Path]:  # fmt: skip
    """The firmware that steps ``lib`` over the first ``n`` samples of ``inputs`` from
    ``reset(*start)``, built in ``folder``: returns the ELF file and the library's object."""
    out = Path(folder)
    obj = compile_library(lib, out, extra_flags)
    (out / "log_data.h").write_text(log_header(lib.name, lib.precision, inputs, n, *start))
    main = out / "main.c"
    main.write_text((FOLDER / "main.c.in").read_text().replace("@NAME@", lib.name))
    objects = [obj]
    for source in (main, *(FOLDER / f for f in _FIRMWARE)):
        objects.append(out / f"{source.stem}.o")
        _run(["arm-none-eabi-gcc", *M4_FLAGS, "-I", str(out), "-I", str(FOLDER), "-c", "-o", str(objects[-1]),
              str(source)])  # fmt: skip
    elf = out / "firmware.elf"
    _run([
        "arm-none-eabi-gcc", *M4_FLAGS, "-nostartfiles", "-T", str(FOLDER / "mps2_an386.ld"),
        "-Wl,--gc-sections", "-o", str(elf), *(str(o) for o in objects), "-lm", "-lc", "-lgcc", "-lnosys",
    ])  # fmt: skip
    return elf, obj


def _symbols(path: Path) -> list[tuple[str, str, int, int]]:
    """``(name, type, address, size)`` of the symbols ``path`` defines (``arm-none-eabi-nm``)."""
    out = []
    text = _run(["arm-none-eabi-nm", "--defined-only", "--print-size", "-t", "d", str(path)])
    for parts in (line.split() for line in text.splitlines()):
        if len(parts) == 4:
            out.append((parts[3], parts[2], int(parts[0]), int(parts[1])))
    return out


def _covered(ranges: list[tuple[int, int]]) -> int:
    """Bytes covered by the ``(address, size)`` ranges (aliases and overlaps counted once)."""
    total, end = 0, -1
    for start, size in sorted(ranges):
        stop = start + size
        if stop > end:
            total += stop - max(start, end)
            end = stop
    return total


def runtime_sizes(elf: str | Path) -> Sizes:
    """What the firmware ``elf`` (built by :func:`build_firmware`) links from the toolchain's
    libraries (newlib's ``libm`` and ``libc``, ``libgcc``): the symbols that none of the
    objects beside it defines, as code and constants (``text``), ``data`` and ``bss``. The
    library's step calls most of them (``sinf``, ``cosf``, ``atan2f``, ``fmodf``, the soft
    double arithmetic of a part computed in double, and the C library's ``errno`` state that
    a double ``sqrt`` may set), the firmware the rest (a ``memcpy`` a struct copy may emit)."""
    elf = Path(elf)
    own = {sym[0] for obj in elf.parent.glob("*.o") for sym in _symbols(obj)}
    ranges: dict[str, list[tuple[int, int]]] = {"text": [], "data": [], "bss": []}
    kinds = {"text": "TtWwRr", "data": "Dd", "bss": "Bb"}
    for name, kind, address, size in _symbols(elf):
        for section, letters in kinds.items():
            if name not in own and kind in letters:
                ranges[section].append((address, size))
    return Sizes(*(_covered(ranges[s]) for s in ("text", "data", "bss")))


@dataclass(frozen=True)
class M4Run:
    """What the firmware printed.

    Attributes
    ----------
    instructions : (n,) int array
        Instructions executed per step call (the call sequence included).
    outputs : (n, 6) float array
        The step's outputs, :data:`~mhe_drive.export.harness.COLUMNS`.
    state_bytes, stack_bytes : int
        ``sizeof`` of the state struct; the stack the steps used [bytes].
    calibration_error : float
        The count of the 1000-NOP block minus 1000, unrounded (within 0.5 the rounded counts
        are exact).
    """

    instructions: np.ndarray
    outputs: np.ndarray
    state_bytes: int
    stack_bytes: int
    calibration_error: float


def _real(word: str) -> float:
    return float(np.frombuffer(bytes.fromhex(word)[::-1], dtype="<f8")[0])


def parse_output(text: str) -> M4Run:
    """The :class:`M4Run` of the firmware's console text (``main.c.in``'s format)."""
    fields = {}
    rows = []
    for line in text.splitlines():
        parts = line.split()
        if parts and parts[0] == "sample":
            rows.append(parts[2:])
        elif parts:
            fields[parts[0]] = parts[1:]
    if "end" not in fields or "calibration" not in fields:
        raise RuntimeError(f"the firmware did not finish:\n{text[-2000:]}")
    empty, nops = (int(v) for v in fields["calibration"])
    ticks = np.array([int(r[0]) for r in rows], dtype=float)
    outputs = np.array([[_real(w) for w in r[1:5]] + [float(r[5]), float(r[6])] for r in rows])
    outputs = outputs.reshape(len(rows), len(COLUMNS))
    return M4Run(
        instructions=np.rint((ticks - empty) / TICKS_PER_INSTRUCTION).astype(np.int64),
        outputs=outputs,
        state_bytes=int(fields["state"][0]),
        stack_bytes=int(fields["stack"][0]),
        calibration_error=(nops - empty) / TICKS_PER_INSTRUCTION - 1000.0,
    )


def run_firmware(elf: str | Path, timeout: float = 300.0) -> M4Run:
    """Run ``elf`` on the emulated AN386 (``-icount shift=ICOUNT_SHIFT``; the semihosting
    console written to ``console.txt`` beside it) and parse what it printed."""
    console = Path(elf).with_name("console.txt")
    console.unlink(missing_ok=True)
    _run([
        "qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none",
        "-chardev", f"file,id=console,path={console}",
        "-semihosting-config", "enable=on,target=native,chardev=console",
        "-icount", f"shift={ICOUNT_SHIFT}", "-kernel", str(elf),
    ], timeout=timeout)  # fmt: skip
    return parse_output(console.read_text())


def _functions(elf: Path) -> tuple[np.ndarray, list[str]]:
    """Start addresses (ascending) and names of the functions of ``elf``."""
    rows = sorted((address & ~1, name) for name, kind, address, _ in _symbols(elf) if kind in "TtWw")
    return np.array([a for a, _ in rows], dtype=np.int64), [name for _, name in rows]


def executed(elf: str | Path, timeout: float = 120.0) -> np.ndarray:
    """The address of every instruction ``elf`` executes, in order: the emulator runs it one
    instruction per translation block and logs each (``-d exec,nochain``, no ``-icount``)."""
    elf = Path(elf)
    log = elf.with_name("exec.log")
    base = ["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none"]
    base += ["-semihosting-config", "enable=on,target=native", "-d", "exec,nochain", "-D", str(log)]
    try:
        _run([*base, "-singlestep", "-kernel", str(elf)], timeout=timeout)
    except RuntimeError:  # QEMU 8.1 on: the option became an accelerator property
        _run([*base, "-accel", "tcg,one-insn-per-tb=on", "-kernel", str(elf)], timeout=timeout)
    pcs = np.array([int(pc, 16) for pc in re.findall(r"\[[0-9a-f]+/([0-9a-f]+)/", log.read_text())])
    log.unlink()
    return pcs


def _calls(pcs: np.ndarray, entry: int) -> list[tuple[int, int]]:
    """``(first, end)`` indices into ``pcs`` of each call of the function at ``entry``: from
    its first instruction to the one after its ``bl`` (4 bytes past the call's address)."""
    spans = []
    for i in np.flatnonzero(pcs == entry):
        back = np.flatnonzero(pcs[i:] == pcs[i - 1] + 4)
        spans.append((int(i), int(i + back[0])))
    return spans


def trace_step_counts(elf: str | Path, symbol: str, timeout: float = 120.0) -> np.ndarray:
    """Instructions of each call of ``symbol`` counted from the execution log
    (:func:`executed`), independently of :func:`run_firmware`. For a check of the SysTick
    counts: these differ from :attr:`M4Run.instructions` by the call sequence alone, the same
    on every sample."""
    starts, names = _functions(Path(elf))
    pcs = executed(elf, timeout)
    return np.array(
        [end - first for first, end in _calls(pcs, int(starts[names.index(symbol)]))], dtype=np.int64
    )


def step_profile(elf: str | Path, symbol: str, skip: int, timeout: float = 300.0) -> list[tuple[str, float]]:
    """Where the calls of ``symbol`` after the first ``skip`` spend their instructions: per
    function of ``elf`` (the library's own and the C runtime's), the mean instructions per
    call, largest first (from :func:`executed`)."""
    starts, names = _functions(Path(elf))
    pcs = executed(elf, timeout)
    spans = _calls(pcs, int(starts[names.index(symbol)]))[skip:]
    totals = np.zeros(len(names))
    for first, end in spans:
        owner = np.searchsorted(starts, pcs[first:end], side="right") - 1
        totals += np.bincount(owner, minlength=len(names))
    order = np.argsort(-totals)
    return [(names[j], totals[j] / max(len(spans), 1)) for j in order if totals[j] > 0]

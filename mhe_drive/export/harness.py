r"""Compile an exported library with the system C compiler and run it beside the Python estimator.

:func:`build` writes the library and a driver (:func:`driver_source`) into a folder and
compiles them with ``cc -std=c99 -O2 -Wall -Wextra -Werror -pedantic -Wvla`` into a shared
object; :class:`CRunner` loads it with ``ctypes`` and steps it over arrays of inputs, one
sample after the other, as :func:`run_python` steps the Python estimator over the same
:class:`~mhe_drive.estimators.base.Measurement` sequence. Both return the outputs as an
``(n, 6)`` array ``[theta, omega, i_alpha, i_beta, ok, locked]`` (:data:`COLUMNS`).

:func:`check_source` is the static part of the export's promise: no dynamic memory, nothing
included beyond the library's header and ``<math.h>``; the compiler's ``-Wvla -Werror``
rejects a variable-length array.
"""

from __future__ import annotations

import ctypes
import math
import re
import shutil
import subprocess
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.export.library import CLibrary

#: the flags an exported library must compile cleanly with
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wvla")
#: the output columns of :meth:`CRunner.run` and :func:`run_python`
COLUMNS = ("theta", "omega", "i_alpha", "i_beta", "ok", "locked")
_FORBIDDEN = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")
_INCLUDE = re.compile(r'^\s*#\s*include\s*([<"][^>"]+[>"])', re.MULTILINE)


def compiler() -> str | None:
    """The system C compiler (``cc``, else ``gcc``, else ``clang``), or None."""
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path is not None:
            return path
    return None


def check_source(lib: CLibrary) -> list[str]:
    """The breaches of the export's static rules in ``lib`` (empty when clean): a call of a
    dynamic-memory function, an include other than ``<math.h>`` and the library's header."""
    problems = []
    for where, text in (("header", lib.header), ("source", lib.source)):
        for m in _FORBIDDEN.finditer(text):
            problems.append(f"{where}: calls {m.group(1)}")
        for m in _INCLUDE.finditer(text):
            if m.group(1) not in ("<math.h>", f'"{lib.name}.h"'):
                problems.append(f"{where}: includes {m.group(1)}")
    return problems


_DRIVER = """#define _POSIX_C_SOURCE 199309L
#include <time.h>
#include "{name}.h"

static {name}_state state;

static void load(long k, const double *i_abc, const double *v_prev, const double *v_ab,
                 const double *theta, const double *omega, {name}_inputs *in) {{
    int j;
    for (j = 0; j < 3; ++j) in->i_abc[j] = ({name}_real)i_abc[3 * k + j];
    for (j = 0; j < 2; ++j) {{
        in->v_ab_prev[j] = ({name}_real)v_prev[2 * k + j];
        in->v_ab[j] = ({name}_real)v_ab[2 * k + j];
    }}
    in->theta = ({name}_real)theta[k];
    in->omega = ({name}_real)omega[k];
}}

int {name}_run(long n, const double *i_abc, const double *v_prev, const double *v_ab,
               const double *theta, const double *omega, double theta0, double omega0, double *out) {{
    long k;
    {name}_inputs in;
    {name}_outputs o;
    {name}_init(&state);
    {name}_reset(&state, ({name}_real)theta0, ({name}_real)omega0);
    for (k = 0; k < n; ++k) {{
        load(k, i_abc, v_prev, v_ab, theta, omega, &in);
        {name}_step(&state, &in, &o);
        out[6 * k + 0] = o.theta;
        out[6 * k + 1] = o.omega;
        out[6 * k + 2] = o.i_ab[0];
        out[6 * k + 3] = o.i_ab[1];
        out[6 * k + 4] = o.ok;
        out[6 * k + 5] = o.locked;
    }}
    return 0;
}}

double {name}_time(long n, const double *i_abc, const double *v_prev, const double *v_ab,
                   const double *theta, const double *omega, double theta0, double omega0, double *out) {{
    long k;
    double ns = 0.0;
    struct timespec t0, t1;
    {name}_inputs in;
    {name}_outputs o;
    {name}_init(&state);
    {name}_reset(&state, ({name}_real)theta0, ({name}_real)omega0);
    for (k = 0; k < n; ++k) {{
        load(k, i_abc, v_prev, v_ab, theta, omega, &in);
        clock_gettime(CLOCK_MONOTONIC, &t0);
        {name}_step(&state, &in, &o);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        out[k] = 1e9 * (double)(t1.tv_sec - t0.tv_sec) + (double)(t1.tv_nsec - t0.tv_nsec);
        ns += out[k];
    }}
    return ns;
}}
"""


def driver_source(name: str) -> str:
    """A C file that steps library ``name`` over arrays (row-major, double):
    ``int NAME_run(long n, const double *i_abc, const double *v_ab_prev, const double *v_ab,
    const double *theta, const double *omega, double theta0, double omega0, double *out)``
    (``out`` ``(n, 6)``, :data:`COLUMNS`), and ``NAME_time`` the same returning the
    nanoseconds spent in ``NAME_step`` alone."""
    return _DRIVER.format(name=name)


def build(lib: CLibrary, folder: str | Path, extra_flags: Sequence[str] = ()) -> Path:
    """Write ``lib`` and its driver into ``folder`` and compile them into a shared object
    (:data:`CFLAGS`); returns its path. ``RuntimeError`` with the compiler's messages when
    the code does not compile cleanly."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (cc, gcc or clang) on this machine")
    out = Path(folder)
    _, source = lib.write(out)
    driver = out / f"{lib.name}_driver.c"
    driver.write_text(driver_source(lib.name))
    so = out / f"{lib.name}.so"
    cmd = [cc, *CFLAGS, *extra_flags, "-fPIC", "-shared", "-o", str(so), str(source), str(driver), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return so


@dataclass(frozen=True)
class Inputs:
    """A log as the C driver reads it: ``i_abc (n, 3)``, ``v_ab_prev (n, 2)``, ``v_ab (n, 2)``,
    ``theta (n,)``, ``omega (n,)`` (float64, C order)."""

    i_abc: np.ndarray
    v_ab_prev: np.ndarray
    v_ab: np.ndarray
    theta: np.ndarray
    omega: np.ndarray

    @classmethod
    def of(cls, measurements: Iterable[Measurement]) -> Inputs:
        """The arrays of a measurement sequence."""
        ms = list(measurements)

        def col(get: object) -> np.ndarray:
            return np.ascontiguousarray([get(m) for m in ms], dtype=float)  # type: ignore[operator]

        return cls(
            col(lambda m: m.i_abc), col(lambda m: m.v_ab_prev), col(lambda m: m.v_ab),
            col(lambda m: m.theta), col(lambda m: m.omega),
        )  # fmt: skip

    def __len__(self) -> int:
        return int(self.theta.shape[0])

    def measurements(self, Ts: float) -> list[Measurement]:
        """The :class:`Measurement` sequence of these arrays (``t_k = k Ts``)."""
        return [
            Measurement(k=k, t=k * Ts, Ts=Ts, i_abc=self.i_abc[k].copy(), v_ab_prev=self.v_ab_prev[k].copy(),
                        v_ab=self.v_ab[k].copy(), theta=float(self.theta[k]), omega=float(self.omega[k]))
            for k in range(len(self))
        ]  # fmt: skip


class CRunner:
    """A compiled library loaded with ``ctypes`` (:func:`build`)."""

    def __init__(self, so: str | Path, name: str) -> None:
        self._lib = ctypes.CDLL(str(so))
        ptr = ctypes.POINTER(ctypes.c_double)
        args = [ctypes.c_long, ptr, ptr, ptr, ptr, ptr, ctypes.c_double, ctypes.c_double, ptr]
        self._run = getattr(self._lib, f"{name}_run")
        self._run.argtypes, self._run.restype = args, ctypes.c_int
        self._time = getattr(self._lib, f"{name}_time")
        self._time.argtypes, self._time.restype = args, ctypes.c_double

    @staticmethod
    def _ptr(a: np.ndarray) -> ctypes._Pointer:
        return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # type: ignore[return-value]

    def _args(self, inputs: Inputs, out: np.ndarray) -> list[ctypes._Pointer]:
        arrays = (inputs.i_abc, inputs.v_ab_prev, inputs.v_ab, inputs.theta, inputs.omega)
        return [self._ptr(np.ascontiguousarray(a, dtype=float)) for a in arrays] + [self._ptr(out)]

    def run(self, inputs: Inputs, theta0: float = 0.0, omega0: float = 0.0) -> np.ndarray:
        """The ``(n, 6)`` outputs (:data:`COLUMNS`) from ``reset(theta0, omega0)`` on."""
        out = np.zeros((len(inputs), len(COLUMNS)))
        *ins, o = self._args(inputs, out)
        self._run(len(inputs), *ins, float(theta0), float(omega0), o)
        return out

    def step_times(self, inputs: Inputs, theta0: float = 0.0, omega0: float = 0.0) -> np.ndarray:
        """The time of each ``step`` call [ns] (``clock_gettime`` around it)."""
        out = np.zeros(len(inputs))
        *ins, o = self._args(inputs, out)
        self._time(len(inputs), *ins, float(theta0), float(omega0), o)
        return out


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``|a - b|`` of two angle series [rad], wrapped to ``[0, pi]``."""
    return np.abs(np.remainder(a - b + math.pi, 2.0 * math.pi) - math.pi)


def float_agreement(c: np.ndarray, py: np.ndarray) -> tuple[float, int]:
    """How far a float library's outputs ``c`` are from Python's ``py`` (both as
    :meth:`CRunner.run` gives them): the RMS angle difference [deg], and the samples where
    Python is locked and the C is not."""
    rms_deg = math.degrees(float(np.sqrt(np.mean(angle_difference(c[:, 0], py[:, 0]) ** 2))))
    return rms_deg, int(np.count_nonzero((py[:, 5] == 1) & (c[:, 5] != 1)))


def run_both(
    name: str, motor: MotorParameters, Ts: float, inputs: Inputs, options: dict[str, Any], precision: str,
    folder: str | Path,
) -> tuple[CLibrary, np.ndarray, np.ndarray]:  # fmt: skip
    """Estimator ``name`` exported (``precision``), built in ``folder`` and run over ``inputs``
    beside the Python estimator, both from ``reset(0, 0)``: ``(library, C outputs, Python
    outputs)``, the outputs as :meth:`CRunner.run` gives them."""
    from mhe_drive.estimators.registry import make_estimator
    from mhe_drive.export.library import export_estimator

    lib = export_estimator(name, motor, Ts, options, precision)
    c = CRunner(build(lib, folder), lib.name).run(inputs)
    py, _ = run_python(make_estimator(name, motor, Ts, **options), inputs, Ts)
    return lib, c, py


def run_python(
    estimator: Estimator, inputs: Inputs, Ts: float, theta0: float = 0.0, omega0: float = 0.0
) -> tuple[np.ndarray, float]:
    """The Python estimator stepped over ``inputs`` from ``reset(theta0, omega0)``: the
    ``(n, 6)`` outputs as :meth:`CRunner.run` gives them, and the median step time [ns]."""
    estimator.reset(theta0, omega0)
    out = np.full((len(inputs), len(COLUMNS)), math.nan)
    times = np.empty(len(inputs))
    for k, meas in enumerate(inputs.measurements(Ts)):
        t0 = time.perf_counter_ns()
        est = estimator.step(meas)
        times[k] = time.perf_counter_ns() - t0
        out[k, 0], out[k, 1] = est.theta, est.omega
        if est.i_ab is not None:
            out[k, 2:4] = est.i_ab
        out[k, 4] = 1.0 if est.ok else 0.0
        locked = est.info.get("locked")
        out[k, 5] = -1.0 if locked is None else float(bool(locked))
    return out, float(np.median(times))

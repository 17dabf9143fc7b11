r"""The text every exported library shares: its header, the source prelude, numbers with origins.

The header (:func:`header`) declares, for a library ``NAME``::

    typedef double NAME_real;                    /* or float */
    typedef struct { NAME_real i_abc[3], v_ab_prev[2], v_ab[2], theta, omega; } NAME_inputs;
    typedef struct { NAME_real theta, omega, i_ab[2]; int ok, locked; } NAME_outputs;
    typedef struct { ...the estimator's state... } NAME_state;
    void NAME_init(NAME_state *s);
    void NAME_reset(NAME_state *s, NAME_real theta0, NAME_real omega0);
    void NAME_step(NAME_state *s, const NAME_inputs *in, NAME_outputs *out);

The inputs are those of :class:`~mhe_drive.estimators.base.Measurement` (``NAN`` for a phase
without a sensor and for a missing position sensor), the outputs those of
:class:`~mhe_drive.estimators.base.Estimate` (``NAN`` for what the estimator does not
provide; ``locked`` is -1 where the estimator reports no lock status).

The source starts with the prelude (:func:`prelude`): ``real`` for the library's real type,
``R(x)`` a literal of that type and the math functions ``R_SQRT, R_FABS, R_SIN, R_COS,
R_ATAN2, R_HYPOT, R_FMOD, R_EXP, R_LOG, R_FLOOR, R_ASIN, R_REMAINDER, R_RINT`` of that
precision (``sqrtf`` ... for float, so that nothing is computed in double on a
single-precision FPU). The C fragments of
``mhe_drive/export/c/`` are written against these names (:func:`fragment`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from importlib import resources

import numpy as np

_MATH = ("SQRT", "FABS", "SIN", "COS", "ATAN2", "HYPOT", "FMOD", "EXP", "LOG", "FLOOR",
         "ASIN", "REMAINDER", "RINT")  # fmt: skip


def real_literal(value: float, precision: str) -> str:
    """``value`` as a C literal that reads back exactly in ``precision``, in the shortest such
    text (``INFINITY``/``NAN`` of ``<math.h>`` for the non-finite ones)."""
    v = float(value)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    if precision == "float":  # the shortest text that reads back as this float32 (and double)
        text = np.format_float_scientific(np.float32(v), unique=True, trim="-")
        suffix = "f"
    else:
        text = repr(v)
        suffix = ""
    if not any(ch in text for ch in ".en"):
        text += ".0"
    return text + suffix


def constant(name: str, value: float, precision: str, origin: str) -> str:
    """``static const real NAME = value; /* origin */`` (``double`` for a ``"double"`` constant
    of a float library: one that a part computed in double reads)."""
    ctype = "real" if precision == "float" else "double"
    return f"static const {ctype} {name} = {real_literal(value, precision)}; /* {origin} */\n"


def int_constant(name: str, value: int, origin: str) -> str:
    """``#define NAME value /* origin */`` for a size or a count."""
    return f"#define {name} {int(value)} /* {origin} */\n"


def array(name: str, values: Iterable[float] | np.ndarray, precision: str, origin: str) -> str:
    """``static const real NAME[d0][d1]... = {...}; /* origin */`` of an array of any rank."""
    arr = np.asarray(values, dtype=float)
    dims = "".join(f"[{d}]" for d in arr.shape)

    def nest(a: np.ndarray) -> str:
        if a.ndim == 1:
            return "{" + ", ".join(real_literal(x, precision) for x in a) + "}"
        return "{" + ", ".join(nest(sub) for sub in a) + "}"

    return f"/* {origin} */\nstatic const real {name}{dims} = {nest(arr)};\n"


def prelude(name: str, precision: str) -> str:
    """The first lines of a library's source: includes, ``real``, ``R()`` and the math macros."""
    suffix = "f" if precision == "float" else ""
    lines = [f'#include "{name}.h"', "", "#include <math.h>", "", f"typedef {name}_real real;"]
    lines.append("#define R(x) ((real)(x))")
    for fn in _MATH:
        lines.append(f"#define R_{fn} {fn.lower()}{suffix}")
    return "\n".join(lines) + "\n\n"


def header(name: str, precision: str, state_fields: str, description: str, types: str = "") -> str:
    """The library's header: include guard, the real type, the interface structs (module
    docstring), ``types`` (declarations the state needs) and ``state_fields`` (C
    declarations, one per line) as ``NAME_state``."""
    guard = name.upper() + "_H"
    fields = "\n".join("    " + line for line in state_fields.strip().splitlines())
    return f"""/* {name}: {description}
 * Exported by mhe-drive (mhe-drive export); real type: {precision}.
 * Call {name}_init once, {name}_reset to (re)start, {name}_step once per sample.
 */
#ifndef {guard}
#define {guard}

typedef {precision} {name}_real;

/* What the estimator reads at sample k (as mhe_drive.estimators.base.Measurement). */
typedef struct {{
    {name}_real i_abc[3];    /* phase currents at t_k [A]; NAN for a phase without a sensor */
    {name}_real v_ab_prev[2]; /* average alpha-beta voltage over [t_(k-1), t_k) [V] */
    {name}_real v_ab[2];     /* average alpha-beta voltage over [t_k, t_(k+1)) [V] */
    {name}_real theta;       /* position sensor [rad, electrical]; NAN without one */
    {name}_real omega;       /* speed sensor [rad/s, electrical]; NAN without one */
}} {name}_inputs;

/* The estimate at t_k (as mhe_drive.estimators.base.Estimate). */
typedef struct {{
    {name}_real theta;       /* electrical angle [rad]; NAN if not estimated */
    {name}_real omega;       /* electrical speed [rad/s]; NAN if not estimated */
    {name}_real i_ab[2];     /* alpha-beta currents [A]; NAN if not estimated */
    int ok;                  /* 0: a flagged sample (rejected reading, failed solve, reset) */
    int locked;              /* 1 locked, 0 not locked, -1 no lock status */
}} {name}_outputs;

{types}
typedef struct {{
{fields}
}} {name}_state;

void {name}_init({name}_state *s);
void {name}_reset({name}_state *s, {name}_real theta0, {name}_real omega0);
void {name}_step({name}_state *s, const {name}_inputs *in, {name}_outputs *out);

#endif /* {guard} */
"""


def fragment(filename: str) -> str:
    """The text of the C fragment ``mhe_drive/export/c/<filename>``."""
    return resources.files("mhe_drive.export").joinpath("c", filename).read_text()

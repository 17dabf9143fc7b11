r"""Signal conventions: Clarke and Park transforms, angle wrap, RMS measures, inverter voltage error.

The one home of each of these; every other module calls them (see ``docs/conventions.md``).

- Clarke, amplitude invariant: ``x_ab = T x_abc``,
  ``T = 2/3 [[1, -1/2, -1/2], [0, sqrt(3)/2, -sqrt(3)/2]]``; its right inverse
  ``x_abc = T^+ x_ab`` has no zero sequence.
- Park: ``x_dq = P(theta) x_ab``, ``P(theta) = [[cos, sin], [-sin, cos]]``, ``P^-1 = P^T``.
- Angle wrap to ``[-pi, pi)`` [rad].
- Inverter voltage error per phase ``-dv sat(i_s / i_band)`` with
  ``dv = (T_i / T_sw) V_dc + V_on`` (dead time and on-state drop; ``sign`` for ``i_band = 0``).

Every transform is written once, with numpy operators, so it takes floats or arrays alike
(elementwise); the ``*_jit`` twins are the same functions compiled by numba, for the compiled
kernels. Suffixes: ``_a, _b, _c`` phases, ``_alpha, _beta`` stationary frame, ``_d, _q`` rotor
frame.

numba's on-disk cache keys a kernel on its own file only: after an edit here, delete the
``__pycache__/*.nbi``/``*.nbc`` files of the modules whose kernels call the ``*_jit`` twins
(``drive/kernels.py``, ``estimators/mhe.py``, ``estimators/pll.py``), or they keep the old code.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

SQRT3 = math.sqrt(3.0)
TWO_PI = 2.0 * math.pi


def clarke(x_a: Any, x_b: Any, x_c: Any) -> tuple[Any, Any]:
    """Amplitude-invariant Clarke transform ``(x_alpha, x_beta) = T (x_a, x_b, x_c)``."""
    return (2.0 * x_a - x_b - x_c) / 3.0, (x_b - x_c) / SQRT3


def inverse_clarke(x_alpha: Any, x_beta: Any) -> tuple[Any, Any, Any]:
    """Phase quantities without zero sequence, ``(x_a, x_b, x_c) = T^+ (x_alpha, x_beta)``."""
    return (
        x_alpha,
        -0.5 * x_alpha + 0.5 * SQRT3 * x_beta,
        -0.5 * x_alpha - 0.5 * SQRT3 * x_beta,
    )


def park(theta: Any, x_alpha: Any, x_beta: Any) -> tuple[Any, Any]:
    """``(x_d, x_q) = P(theta) (x_alpha, x_beta)``, ``theta`` the electrical angle [rad]."""
    c, s = np.cos(theta), np.sin(theta)
    return c * x_alpha + s * x_beta, -s * x_alpha + c * x_beta


def inverse_park(theta: Any, x_d: Any, x_q: Any) -> tuple[Any, Any]:
    """``(x_alpha, x_beta) = P(theta)^T (x_d, x_q)``."""
    c, s = np.cos(theta), np.sin(theta)
    return c * x_d - s * x_q, s * x_d + c * x_q


def park_matrix(theta: Any) -> np.ndarray:
    """``P(theta)``: shape ``(2, 2)`` for a scalar angle, ``(n, 2, 2)`` for ``n`` angles."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def wrap_to_pi(angle: Any) -> Any:
    """Angle [rad] wrapped to ``[-pi, pi)``, elementwise, without rounding.

    ``r = fmod(angle, 2 pi)`` is exact, and so is the one shift by ``2 pi`` that brings ``r``
    into range (Sterbenz: both operands within a factor 2 of each other); an angle already in
    range comes back unchanged. The result equals ``math.remainder(angle, 2 pi)`` except at
    ``+pi``, which maps to ``-pi``.
    """
    r = np.fmod(angle, TWO_PI)
    return r - TWO_PI * (r >= math.pi) + TWO_PI * (r < -math.pi)


def inverter_dv(V_dc: float, T_i: float, T_sw: float, V_on: float) -> float:
    """Per-phase amplitude of the inverter's average voltage error ``(T_i / T_sw) V_dc + V_on`` [V]
    (dc-link voltage ``V_dc`` [V], interlock time ``T_i`` [s], switching period ``T_sw`` [s],
    on-state drop ``V_on`` [V])."""
    return V_dc * T_i / T_sw + V_on


def inverter_error_phase(i_s: Any, dv: float, i_band: float) -> Any:
    """Average voltage error of one phase ``-dv sat(i_s / i_band)`` [V] at the phase current
    ``i_s`` [A] (``-dv sign(i_s)`` for ``i_band = 0``)."""
    if i_band > 0.0:
        return -dv * np.minimum(np.maximum(i_s / i_band, -1.0), 1.0)
    return -dv * np.sign(i_s)


def rms(x: Any) -> float:
    """Elementwise RMS ``sqrt(mean(x^2))`` over every entry of ``x``; NaN when empty."""
    x = np.asarray(x)
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def rms_norm(x: Any) -> float:
    """RMS of the Euclidean norm of the rows of ``x`` (shape ``(n, m)``): ``sqrt(mean_k |x_k|^2)``,
    e.g. of a two-axis current error; NaN when empty."""
    x = np.asarray(x)
    return float(np.sqrt(np.mean(np.sum(np.square(x), axis=-1)))) if x.size else math.nan


def max_abs(x: Any) -> float:
    """``max |x|`` over every entry; NaN when empty."""
    x = np.asarray(x)
    return float(np.max(np.abs(x))) if x.size else math.nan


# The compiled twins: the same functions, for numba kernels (scalars or arrays).
clarke_jit = numba.njit(cache=True)(clarke)
inverse_clarke_jit = numba.njit(cache=True)(inverse_clarke)
park_jit = numba.njit(cache=True)(park)
inverse_park_jit = numba.njit(cache=True)(inverse_park)
wrap_to_pi_jit = numba.njit(cache=True)(wrap_to_pi)
inverter_error_phase_jit = numba.njit(cache=True)(inverter_error_phase)


@numba.njit(cache=True)
def inverter_error_ab(i_alpha: float, i_beta: float, dv: float, i_band: float) -> tuple[float, float]:
    """Alpha-beta image of the phase voltage errors at the currents ``i_ab`` [A] -> [V]: phases by
    :func:`inverse_clarke`, each :func:`inverter_error_phase`, back by :func:`clarke` (the zero
    sequence drops out). Compiled; callable from Python and from kernels, on floats or arrays."""
    i_a, i_b, i_c = inverse_clarke_jit(i_alpha, i_beta)
    return clarke_jit(
        inverter_error_phase_jit(i_a, dv, i_band),
        inverter_error_phase_jit(i_b, dv, i_band),
        inverter_error_phase_jit(i_c, dv, i_band),
    )

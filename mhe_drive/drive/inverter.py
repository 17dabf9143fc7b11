r"""Averaged two-level inverter: voltage hexagon, dead time and on-state drop (SPEC section 1).

The command is an alpha-beta voltage averaged over a sample. The phase references are its
zero-sequence-free image ``v_abc = T^+ v_ab``; the vector is scaled into the hexagon
``max(v_abc) - min(v_abc) <= V_dc`` (space-vector modulation). Each phase then loses
``dv sign(i_s)`` with ``dv = (T_i / T_sw) V_dc + V_on`` (dead time and on-state drop). The
zero-sequence part of the error does not drive current and vanishes in the Clarke transform.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mhe_drive.drive.parameters import InverterParameters

#: Packed inverter record for the compiled code.
INVERTER_DTYPE = np.dtype([("V_dc", "f8"), ("dv", "f8")])

_SQRT3 = math.sqrt(3.0)


def pack_inverter(inverter: InverterParameters) -> np.ndarray:
    """Pack ``inverter`` into a ``(1,)`` :data:`INVERTER_DTYPE` array."""
    rec = np.zeros(1, dtype=INVERTER_DTYPE)
    rec["V_dc"] = inverter.V_dc
    rec["dv"] = inverter.V_dc * inverter.T_i / inverter.T_sw + inverter.V_on
    return rec


@numba.njit(cache=True)
def limit_hexagon(inv, v_a: float, v_b: float) -> tuple[float, float]:
    """Scale the commanded ``v_ab`` [V] into the inverter's voltage hexagon (direction kept)."""
    p_a = v_a
    p_b = -0.5 * v_a + 0.5 * _SQRT3 * v_b
    p_c = -0.5 * v_a - 0.5 * _SQRT3 * v_b
    span = max(p_a, p_b, p_c) - min(p_a, p_b, p_c)
    if span > inv.V_dc:
        scale = inv.V_dc / span
        return v_a * scale, v_b * scale
    return v_a, v_b


@numba.njit(cache=True)
def applied_voltage(inv, v_a: float, v_b: float, i_a: float, i_b: float, i_c: float) -> tuple[float, float]:
    r"""Applied ``v_ab`` [V] for the (hexagon-limited) command and the phase currents [A].

    ``v_applied = v_ab + T e_abc``, ``e_s = -dv sign(i_s)``.
    """
    if inv.dv == 0.0:
        return v_a, v_b
    e_a = -inv.dv * np.sign(i_a)
    e_b = -inv.dv * np.sign(i_b)
    e_c = -inv.dv * np.sign(i_c)
    return v_a + (2.0 * e_a - e_b - e_c) / 3.0, v_b + (e_b - e_c) / _SQRT3

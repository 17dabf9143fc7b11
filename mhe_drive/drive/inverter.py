r"""Averaged two-level inverter: voltage hexagon, dead time and on-state drop (``docs/models.md``).

(The switching model, ``InverterParameters.model = "switching"``, is :mod:`mhe_drive.drive.pwm`;
both share the record :data:`INVERTER_DTYPE`.)

The command is an alpha-beta voltage averaged over a sample. The phase references are its
zero-sequence-free image ``v_abc = T^+ v_ab`` (:func:`mhe_drive.signals.inverse_clarke`);
the vector is scaled into the hexagon ``max(v_abc) - min(v_abc) <= V_dc`` (space-vector
modulation). Each phase then loses ``dv sat(i_s / i_band)``
(:func:`mhe_drive.signals.inverter_error_phase`) with ``dv = (T_i / T_sw) V_dc + V_on``
(dead time and on-state drop, :attr:`InverterParameters.dv`); the error falls linearly to
zero within ``+-i_band``, as the switches' output capacitance makes it do, and keeps the
plant's right-hand side continuous so RK4 converges. The zero-sequence part of the error
does not drive current and vanishes in the Clarke transform.
"""

from __future__ import annotations

import numpy as np

from mhe_drive.drive.kernels import applied_voltage, limit_hexagon
from mhe_drive.drive.parameters import InverterParameters

__all__ = ["INVERTER_DTYPE", "applied_voltage", "limit_hexagon", "pack_inverter"]

#: Packed inverter record for the compiled code.
INVERTER_DTYPE = np.dtype(
    [
        ("V_dc", "f8"),
        ("dv", "f8"),
        ("i_band", "f8"),
        ("model", "i8"),
        ("T_sw", "f8"),
        ("T_i", "f8"),
        ("V_on", "f8"),
        ("start_valley", "i8"),
        ("exact", "i8"),
        ("adc_delay", "f8"),
    ]
)


def pack_inverter(inverter: InverterParameters) -> np.ndarray:
    """Pack ``inverter`` into a ``(1,)`` :data:`INVERTER_DTYPE` array."""
    rec = np.zeros(1, dtype=INVERTER_DTYPE)
    rec["V_dc"] = inverter.V_dc
    rec["dv"] = inverter.dv
    rec["i_band"] = inverter.i_band
    rec["model"] = int(inverter.model == "switching")
    rec["T_sw"] = inverter.T_sw
    rec["T_i"] = inverter.T_i
    rec["V_on"] = inverter.V_on
    rec["start_valley"] = int(inverter.update == "single" and inverter.sample_at == "valley")
    rec["exact"] = int(inverter.integrator == "exact")
    rec["adc_delay"] = inverter.adc_delay
    return rec

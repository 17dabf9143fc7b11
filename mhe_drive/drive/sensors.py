r"""Phase-current sensors and the position encoder (``docs/models.md``).

A sensed phase reads ``q(gain_s i_s + offset_s + noise_std_s n_{k,s})``, ``n`` standard normal
numbers drawn beforehand from the run's seeded :class:`numpy.random.Generator` (so the
compiled loop and the Python loop see the same noise), ``q`` the ADC quantizer; an
unsensed (or lost) phase reads NaN. The encoder quantizes the mechanical angle to
``encoder_counts`` per revolution; its speed reading is then the backward difference of the
quantized angle, or the true speed for an ideal encoder.
"""

from __future__ import annotations

import numpy as np

from mhe_drive.drive.kernels import encoder_angle, measure_current
from mhe_drive.drive.parameters import SensorParameters

__all__ = ["SENSOR_DTYPE", "encoder_angle", "measure_current", "pack_sensors"]

#: Packed sensor record for the compiled code.
SENSOR_DTYPE = np.dtype(
    [
        ("gain", "f8", (3,)),
        ("offset", "f8", (3,)),
        ("noise_std", "f8", (3,)),
        ("lsb", "f8"),
        ("full_scale", "f8"),
        ("encoder", "i8"),
        ("counts", "f8"),
        ("n_p", "f8"),
    ]
)


def pack_sensors(sensors: SensorParameters, n_p: int) -> np.ndarray:
    """Pack ``sensors`` into a ``(1,)`` :data:`SENSOR_DTYPE` array."""
    rec = np.zeros(1, dtype=SENSOR_DTYPE)
    rec["gain"] = sensors.gain
    rec["offset"] = sensors.offset
    rec["noise_std"] = sensors.noise_std
    rec["lsb"] = 0.0 if sensors.adc_bits == 0 else 2.0 * sensors.adc_full_scale / 2.0**sensors.adc_bits
    rec["full_scale"] = sensors.adc_full_scale
    rec["encoder"] = int(sensors.encoder)
    rec["counts"] = float(sensors.encoder_counts)
    rec["n_p"] = float(n_p)
    return rec

"""The inline tables of the ``simulation`` kinds' parameters, and their check.

``motor``, ``plant``, ``controller`` and ``estimator_errors`` are TOML tables whose keys are
fields of the drive's parameter classes; each schema maps a key to its type: ``"float"``,
``"int"``, ``"bool"``, ``"str"``, ``"triple"`` (a number or a list of 3, phases a, b, c), ``"phases"``
(a non-empty list of phase indices 0, 1, 2) or a nested schema (a sub-table).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from mhe_drive.errors import ConfigError

MOTOR_SCHEMA: dict[str, Any] = {"n_p": "int", "R": "float", "L_d": "float", "L_q": "float", "psi_f": "float"}
PLANT_SCHEMA: dict[str, Any] = {
    "Ts": "float",
    "n_sub": "int",
    "ideal": "bool",
    "inverter": {
        "V_dc": "float",
        "T_sw": "float",
        "T_i": "float",
        "V_on": "float",
        "model": "str",
        "update": "str",
        "sample_at": "str",
        "integrator": "str",
        "adc_delay": "float",
    },
    "sensors": {
        "phases": "phases",
        "gain": "triple",
        "offset": "triple",
        "noise_std": "triple",
        "adc_bits": "int",
        "adc_full_scale": "float",
        "encoder": "bool",
        "encoder_counts": "int",
    },
    "mechanics": {"J_m": "float", "B": "float"},
}
CONTROLLER_SCHEMA: dict[str, Any] = {
    "f_i": "float",
    "f_w": "float",
    "i_max": "float",
    "mtpa": "bool",
    "decoupling": "bool",
    "delay_compensation": "bool",
    "V_hf": "float",
    "f_hf": "float",
    "hf_speed_fraction": "float",
}
ERRORS_SCHEMA: dict[str, Any] = {"R": "float", "L_d": "float", "L_q": "float", "psi_f": "float"}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def check_table(where: str, table: Mapping[str, Any], schema: Mapping[str, Any]) -> dict[str, Any]:
    """Check an inline table against ``schema``; returns it with numbers as floats where declared."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{where}.{key}"
        if key not in schema:
            raise ConfigError(f"unknown key {name!r}; allowed: {sorted(schema)}")
        spec = schema[key]
        if isinstance(spec, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{name} = {value!r}: expected a table with keys {sorted(spec)}")
            out[key] = check_table(name, value, spec)
        elif spec == "float":
            if not _is_number(value) or not math.isfinite(value):
                raise ConfigError(f"{name} = {value!r}: expected a finite number")
            out[key] = float(value)
        elif spec == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{name} = {value!r}: expected an int")
            out[key] = value
        elif spec == "str":
            if not isinstance(value, str):
                raise ConfigError(f"{name} = {value!r}: expected a string")
            out[key] = value
        elif spec == "bool":
            if not isinstance(value, bool):
                raise ConfigError(f"{name} = {value!r}: expected true or false")
            out[key] = value
        elif spec == "triple":
            if _is_number(value):
                value = [value] * 3
            if not (isinstance(value, list) and len(value) == 3 and all(_is_number(v) for v in value)):
                raise ConfigError(
                    f"{name} = {value!r}: expected a number or a list of 3 numbers (phases a, b, c)"
                )
            out[key] = tuple(float(v) for v in value)
        elif spec == "phases":
            if not (
                isinstance(value, list) and value and all(type(v) is int and v in (0, 1, 2) for v in value)
            ):
                raise ConfigError(f"{name} = {value!r}: expected a non-empty list of phases from [0, 1, 2]")
            out[key] = tuple(value)
    return out

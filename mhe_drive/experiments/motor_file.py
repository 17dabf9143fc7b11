"""The motor file: a machine's nameplate in TOML (SI units), read and checked.

``n_p`` (int), ``R`` [ohm], ``L_d``, ``L_q`` [H], ``psi_f`` [Wb], and optionally the
inverter's data in a table ``[inverter]``: ``V_dc`` [V], ``f_sw`` [Hz] (the PWM carrier
frequency), ``dead_time`` [s] (the interlock time) and ``V_on`` [V] (a device's on-state drop,
default 0). From the inverter's data the estimators' default compensation of its average
voltage error ``dv = dead_time f_sw V_dc + V_on`` follows (docs/defaults.md). Every value is
checked against the range of real machines, so that a unit slip (mH for H) or a typo is one
line naming the key instead of an overflow deep in an estimator's tuning.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from mhe_drive.drive.parameters import InverterParameters, MotorParameters
from mhe_drive.errors import ConfigError, ParameterError

MOTOR_KEYS = ("n_p", "R", "L_d", "L_q", "psi_f")
#: What a motor file may hold, wide enough for a micro-motor and a multi-megawatt direct-drive
#: generator; a value outside is a unit slip or a typo, not a machine: key -> (low, high, unit).
MOTOR_RANGES: dict[str, tuple[float, float, str]] = {
    "n_p": (1, 1000, ""),
    "R": (0.0, 1e4, " ohm"),
    "L_d": (1e-9, 100.0, " H"),
    "L_q": (1e-9, 100.0, " H"),
    "psi_f": (1e-6, 1e3, " Wb"),
}
#: The ``[inverter]`` table: key -> (low, high, unit, default; None: required).
INVERTER_RANGES: dict[str, tuple[float, float, str, float | None]] = {
    "V_dc": (1.0, 1e5, " V", None),
    "f_sw": (100.0, 1e6, " Hz", None),
    "dead_time": (0.0, 1e-4, " s", 0.0),
    "V_on": (0.0, 100.0, " V", 0.0),
}


def _read(path: Path) -> dict[str, Any]:
    """The motor file's TOML table."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read motor file {str(path)!r}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"motor file {str(path)!r} is not UTF-8 text") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"motor file {path.name!r} is not valid TOML: {exc}") from exc


def load_inverter(path: str | Path) -> InverterParameters | None:
    """The motor file's ``[inverter]`` table as :class:`InverterParameters` (``T_sw = 1/f_sw``,
    ``T_i = dead_time``); None when the file has none.

    Raises
    ------
    ConfigError
        As :func:`load_motor`, for the table's keys (``inverter.<key>`` named).
    """
    path = Path(path)
    data = _read(path).get("inverter")
    if data is None:
        return None
    if not isinstance(data, dict):
        raise ConfigError(f"motor file {path.name!r}: inverter must be a table [inverter]")
    unknown = [key for key in data if key not in INVERTER_RANGES]
    if unknown:
        raise ConfigError(
            f"motor file {path.name!r}: unknown key inverter.{unknown[0]}; allowed: {list(INVERTER_RANGES)}"
        )
    values: dict[str, float] = {}
    for key, (low, high, unit, default) in INVERTER_RANGES.items():
        value = data.get(key, default)
        if value is None:
            raise ConfigError(f"motor file {path.name!r}: [inverter] needs {key} ({unit.strip()})")
        if isinstance(value, bool) or not isinstance(value, int | float) or not low <= value <= high:
            raise ConfigError(
                f"motor file {path.name!r}: inverter.{key} = {value!r}: expected a number in "
                f"[{low:g}, {high:g}]{unit} (SI)"
            )
        values[key] = float(value)
    try:
        return InverterParameters(
            V_dc=values["V_dc"], T_sw=1.0 / values["f_sw"], T_i=values["dead_time"], V_on=values["V_on"]
        )
    except ParameterError as exc:
        raise ConfigError(f"motor file {path.name!r}: [inverter]: {exc}") from exc


def load_motor(path: str | Path) -> MotorParameters:
    """A motor file (TOML, SI units): ``n_p`` (int), ``R`` [ohm], ``L_d``, ``L_q`` [H], ``psi_f`` [Wb]
    (its ``[inverter]`` table: :func:`load_inverter`).

    Raises
    ------
    ConfigError
        Unreadable file, invalid TOML, a missing or unknown key, or a value of the wrong type
        or range (the message names the key).
    """
    path = Path(path)
    data = _read(path)
    unknown = [key for key in data if key not in (*MOTOR_KEYS, "inverter")]
    if unknown:
        raise ConfigError(
            f"motor file {path.name!r}: unknown key {unknown[0]!r}; allowed: {[*MOTOR_KEYS, '[inverter]']}"
        )
    missing = [key for key in MOTOR_KEYS if key not in data]
    if missing:
        raise ConfigError(f"motor file {path.name!r}: missing key {missing[0]!r} (needs {list(MOTOR_KEYS)})")
    values: dict[str, Any] = {}
    for key in MOTOR_KEYS:
        value = data[key]
        if key == "n_p":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"motor file {path.name!r}: n_p = {value!r}: expected an int >= 1")
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"motor file {path.name!r}: {key} = {value!r}: expected a number (SI units)")
        else:
            value = float(value)
        values[key] = value
    try:
        motor = MotorParameters(**values)
    except ParameterError as exc:
        raise ConfigError(f"motor file {path.name!r}: {exc}") from exc
    for key, (low, high, unit) in MOTOR_RANGES.items():
        if not low <= values[key] <= high:
            raise ConfigError(
                f"motor file {path.name!r}: {key} = {values[key]!r}{unit} is outside "
                f"[{low:g}, {high:g}]{unit}, the range of real PM machines; check the value and its unit (SI)"
            )
    return motor

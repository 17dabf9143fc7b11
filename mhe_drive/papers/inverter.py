"""The inverter model of the papers' case kinds.

Every paper case kind that simulates a drive takes a parameter ``inverter``: a table of
:class:`~mhe_drive.drive.parameters.InverterParameters` fields that replace those of the
drive set's inverter (``dataclasses.replace``), e.g. ``inverter = {model = "switching",
T_sw = 1.25e-4, update = "single"}`` for the switching (carrier-PWM) model
(:mod:`mhe_drive.drive.pwm`). The default, an empty table, leaves the drive set's inverter
(the averaged model) unchanged. A bad field name or value is a
:class:`~mhe_drive.errors.ConfigError` naming ``inverter.<key>``, raised before anything runs.

What a case derives from the inverter (the voltage error ``(T_i / T_sw) V_dc + V_on`` an
estimator compensates, its current band) follows the replaced inverter.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import fields, replace
from typing import Any

from mhe_drive.drive.parameters import DriveParameters, InverterParameters
from mhe_drive.errors import ConfigError, ParameterError
from mhe_drive.experiments.cases import Param

#: The fields an ``inverter`` table may set, in declaration order.
FIELDS: tuple[str, ...] = tuple(f.name for f in fields(InverterParameters))

#: Fields that are strings (the others are numbers), read from the dataclass's annotations.
_TEXT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(InverterParameters) if f.type in ("str", str))

#: The keys that decide whether the sample period fits the switching model's carrier.
_CARRIER_KEYS = ("T_sw", "update", "model")

_FIELD_IN_MESSAGE = re.compile(r"InverterParameters\.([A-Za-z_]+)")


def inverter_param() -> dict[str, Param]:
    """The parameter ``inverter`` (a table of field overrides, default empty)."""
    return {
        "inverter": Param(
            (dict,),
            {},
            "InverterParameters fields replacing the drive set's inverter, e.g. "
            '{model = "switching", T_sw = 1.25e-4, update = "single"}; empty: the drive set\'s',
        )
    }


def _check_types(overrides: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` for an unknown field or a value of the wrong type."""
    for key, value in overrides.items():
        if key not in FIELDS:
            raise ConfigError(f"inverter.{key}: unknown field; allowed: {list(FIELDS)}")
        if key in _TEXT_FIELDS:
            if not isinstance(value, str):
                raise ConfigError(f"inverter.{key} = {value!r}: expected str")
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"inverter.{key} = {value!r}: expected a number")


def _blamed(overrides: Mapping[str, Any]) -> str:
    """The key to name for a refused combination: the carrier's (``T_sw``, ``update``,
    ``model``) first, else the first key."""
    return next((k for k in _CARRIER_KEYS if k in overrides), next(iter(overrides)))


def with_inverter(drive: DriveParameters, overrides: Mapping[str, Any]) -> DriveParameters:
    """``drive`` with its inverter's fields replaced by ``overrides`` (unchanged when empty).

    Raises
    ------
    ConfigError
        One line naming ``inverter.<key>``: an unknown field, a wrongly typed value, a value
        :class:`InverterParameters` refuses, or a carrier the drive's ``Ts`` does not fit.
    """
    if not overrides:
        return drive
    _check_types(overrides)
    values: dict[str, Any] = {k: v if k in _TEXT_FIELDS else float(v) for k, v in overrides.items()}
    try:
        inverter = replace(drive.inverter, **values)
    except ParameterError as exc:
        found = _FIELD_IN_MESSAGE.search(str(exc))
        key = found.group(1) if found and found.group(1) in overrides else _blamed(overrides)
        raise ConfigError(f"inverter.{key}: {exc}") from exc
    try:
        return replace(drive, inverter=inverter)
    except ParameterError as exc:
        raise ConfigError(f"inverter.{_blamed(overrides)}: {exc}") from exc


def inverter_label(params: Mapping[str, Any]) -> str:
    """A case's inverter for tables and legends: the model (``"averaged"`` when the case sets
    none), with ``T_sw`` [us] when the case sets it, e.g. ``"switching, T_sw = 50 us"``."""
    overrides = params.get("inverter") or {}
    label = str(overrides.get("model", "averaged"))
    if "T_sw" in overrides:
        label += f", T_sw = {1e6 * float(overrides['T_sw']):g} us"
    return label

"""Estimator options of the papers' case kinds.

A paper case kind takes the estimator's options as any experiment does: a table
``estimator_options`` handed to :func:`mhe_drive.estimators.registry.make_estimator`, and,
where the kind chooses between estimators, a parameter ``estimator``. Some options a case
derives from its drive (e.g. the inverter voltage error the estimator compensates); those are
merged under the user's table, and a key set by both is a
:class:`~mhe_drive.errors.ConfigError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError, MheDriveError
from mhe_drive.estimators.base import Estimator
from mhe_drive.estimators.registry import estimator_entry, make_estimator
from mhe_drive.experiments.cases import Param


def estimator_params(choices: tuple[str, ...]) -> dict[str, Param]:
    """The parameters ``estimator`` (one of ``choices``, the first by default; left out for a
    single choice) and ``estimator_options`` (the factory's options)."""
    params = {
        "estimator_options": Param((dict,), {}, f"options of the estimator's factory ({', '.join(choices)})")
    }
    if len(choices) > 1:
        params = {"estimator": Param((str,), choices[0], "the estimator", choices=choices), **params}
    return params


def merged_options(derived: Mapping[str, Any], options: Mapping[str, Any]) -> dict[str, Any]:
    """``options`` (the case's ``estimator_options``) over the options the case derives
    (``derived``); a key in both raises :class:`ConfigError`."""
    both = sorted(set(derived) & set(options))
    if both:
        raise ConfigError(
            f"estimator_options.{both[0]}: this case derives it from its drive and switches; "
            "leave it out of estimator_options"
        )
    return {**derived, **options}


def build_estimator(
    name: str,
    motor: MotorParameters,
    Ts: float,
    derived: Mapping[str, Any],
    options: Mapping[str, Any],
) -> Estimator:
    """Estimator ``name`` of the registry with :func:`merged_options`; a wrongly typed option
    that reaches the factory is a :class:`ConfigError` naming the estimator."""
    merged = merged_options(derived, options)
    try:
        return make_estimator(name, motor, Ts, **merged)
    except MheDriveError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"estimator_options of {name!r}: {type(exc).__name__}: {exc}") from exc


def option_default(name: str, key: str) -> Any:
    """The default of option ``key`` of estimator ``name``, read from its registry entry."""
    return estimator_entry(name).options()[key]


def option(params: Mapping[str, Any], key: str, name: str | None = None) -> Any:
    """Option ``key`` of a case's estimator: its ``estimator_options`` entry, else the
    estimator's default (``name``: the estimator, when the case has no ``estimator``)."""
    options = params.get("estimator_options", {})
    if key in options:
        return options[key]
    return option_default(name or params["estimator"], key)

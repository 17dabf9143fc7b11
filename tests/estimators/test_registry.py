"""The estimator table: entries, their options and the lookups."""

from __future__ import annotations

import pytest

from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator
from mhe_drive.estimators.registry import (
    ESTIMATORS,
    EstimatorEntry,
    available_estimators,
    estimator_entry,
    make_estimator,
)


def test_unknown_name_is_a_config_error_naming_the_allowed_ones() -> None:
    with pytest.raises(ConfigError, match="allowed: .*'mhe'"):
        estimator_entry("no-such-estimator")
    with pytest.raises(ConfigError, match="allowed"):
        make_estimator("no-such-estimator", drive_parameters("eull2020").motor, 5e-5)


@pytest.mark.parametrize("name", sorted(ESTIMATORS))
def test_entry_defaults_build_the_estimator(name: str) -> None:
    """Every listed option default is a valid value: passing them all builds the estimator."""
    entry = estimator_entry(name)
    assert isinstance(entry, EstimatorEntry)
    options = entry.options()
    drive = drive_parameters("eull2020")
    est = make_estimator(name, drive.motor, drive.Ts, **options)
    assert isinstance(est, Estimator)


def test_capabilities() -> None:
    assert {n for n, e in ESTIMATORS.items() if e.takes_solver} == {"mhe", "virtual-flux", "direct"}
    assert {n for n, e in ESTIMATORS.items() if e.needs_position} == {"virtual-flux", "linear-observer"}
    assert set(available_estimators()) == set(ESTIMATORS)

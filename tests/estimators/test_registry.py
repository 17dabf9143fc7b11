"""The estimator table: entries, their options and the lookups."""

from __future__ import annotations

from typing import Any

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
    assert ("solver" in options and "solver_settings" in options) == entry.takes_solver
    drive = drive_parameters("eull2020")
    est = make_estimator(name, drive.motor, drive.Ts, **options)
    assert isinstance(est, Estimator)


def test_capabilities() -> None:
    assert {n for n, e in ESTIMATORS.items() if e.takes_solver} == {"mhe", "virtual-flux", "direct"}
    assert {n for n, e in ESTIMATORS.items() if e.needs_position} == {"virtual-flux", "linear-observer"}
    assert set(available_estimators()) == set(ESTIMATORS)


@pytest.mark.parametrize("name", ["mhe", "virtual-flux", "direct"])
def test_solver_settings_are_checked_by_key_and_value(name: str) -> None:
    drive = drive_parameters("eull2020")
    extra: dict[str, Any] = {"phase": "a", "solver": "clarabel"} if name == "virtual-flux" else {}
    if name == "direct":
        extra = {"omega_max": 500.0}
    with pytest.raises(ConfigError, match="unknown solver_settings key 'eps'.*'eps_abs'"):
        make_estimator(name, drive.motor, drive.Ts, solver_settings={"eps": 1e-6}, **extra)
    with pytest.raises(ConfigError, match="solver_settings.*max_iter"):
        make_estimator(name, drive.motor, drive.Ts, solver_settings={"max_iter": 0}, **extra)
    with pytest.raises(ConfigError, match="solver_settings.*no_such_option"):
        bad = {"options": {"no_such_option": 1}}
        make_estimator(name, drive.motor, drive.Ts, solver_settings=bad, **extra)
    with pytest.raises(ConfigError, match="solver_settings"):
        make_estimator(name, drive.motor, drive.Ts, solver_settings=[("eps_abs", 1e-6)], **extra)


def test_default_solver_settings() -> None:
    """The defaults of each estimator's QP backend, and a given key overriding only itself."""
    from mhe_drive.estimators import direct, mhe

    drive = drive_parameters("andersson2018")
    kkt = mhe.make_estimator(drive.motor, drive.Ts).solver.settings
    assert (kkt.eps_abs, kkt.eps_rel, kkt.max_iter, kkt.warm_start) == (1e-7, 1e-7, 100, True)
    assert dict(kkt.options) == {"method": "active-set"}
    osqp = mhe.make_estimator(drive.motor, drive.Ts, solver="osqp").solver.settings
    assert (osqp.eps_abs, osqp.max_iter, dict(osqp.options)) == (1e-7, 4000, {})
    given = mhe.make_estimator(drive.motor, drive.Ts, solver_settings={"eps_abs": 1e-9}).solver.settings
    assert (given.eps_abs, given.eps_rel, given.max_iter, dict(given.options)) == (
        1e-9,
        1e-7,
        100,
        {"method": "active-set"},
    )
    fir = direct.make_estimator(drive.motor, drive.Ts, omega_max=500.0).config.qp_settings()
    assert (fir.eps_abs, fir.eps_rel, fir.max_iter) == (1e-9, 1e-9, None)

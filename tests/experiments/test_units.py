"""Units and labels of metric names."""

from __future__ import annotations

import pytest

from mhe_drive.experiments.cases import all_case_kinds
from mhe_drive.experiments.units import UNITS, label_of, unit_of, with_unit


def test_every_metric_a_built_in_kind_declares_has_a_unit() -> None:
    declared = {m: kind for kind, k in all_case_kinds().items() for m in k.metrics}
    assert len(declared) > 40
    missing = {m: kind for m, kind in declared.items() if not unit_of(m)}
    assert missing == {}
    # the common ones carry the right unit, not merely some unit
    assert unit_of("omega_err_rms") == "el. rad/s" and unit_of("i_err_rms") == "A"
    assert unit_of("theta_err_rms_deg") == "el. deg" and unit_of("solve_time_p95_us") == "us"
    assert all(unit for unit in UNITS.values())


@pytest.mark.parametrize(
    ("name", "unit"),
    [
        ("theta_err_rms_nozc_deg", "el. deg"),  # paper 001, not declared
        ("active_newest_fraction_x", "0-1"),
        ("pbw_omega_khz", "kHz"),
        ("rise_theta_samples", "samples"),
        ("final_speed_err_pct", "%"),
        ("something_else", ""),
    ],
)
def test_undeclared_metrics_get_the_unit_of_their_suffix(name: str, unit: str) -> None:
    assert unit_of(name) == unit
    assert with_unit(name) == (f"{name} [{unit}]" if unit else name)


def test_labels_are_readable_and_carry_the_unit() -> None:
    assert label_of("omega_err_rms") == "speed error, RMS [el. rad/s]"
    assert label_of("solve_time_p95_us") == "solver time, 95th percentile [us]"
    assert label_of("pbw_omega_khz") == "pbw omega [kHz]"
    assert label_of("something_else") == "something else"

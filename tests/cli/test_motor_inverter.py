"""The motor file's optional ``[inverter]`` table and the compensation it gives by default:
read and checked (one line naming ``inverter.<key>`` for a bad value), written back by
``simulate --motor-out``, and turned into each estimator's compensation option by one rule
``dv = dead_time f_sw V_dc + V_on``."""

from __future__ import annotations

from pathlib import Path

import pytest

from mhe_drive.cli import main
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.registry import ESTIMATORS, inverter_options, make_estimator
from mhe_drive.experiments.make_log import write_motor
from mhe_drive.experiments.motor_file import load_inverter, load_motor

NAMEPLATE = 'n_p = 3\nR = 1.9\nL_d = 0.012\nL_q = 0.026\npsi_f = 0.23\n'


def _file(tmp_path: Path, inverter: str | None) -> Path:
    path = tmp_path / "motor.toml"
    path.write_text(NAMEPLATE + ("" if inverter is None else "[inverter]\n" + inverter))
    return path


def test_the_inverter_table_gives_the_inverter_and_its_voltage_error(tmp_path: Path) -> None:
    path = _file(tmp_path, "V_dc = 540.0\nf_sw = 8000\ndead_time = 2e-6\nV_on = 1.5\n")
    inverter = load_inverter(path)
    assert inverter is not None
    assert inverter.T_sw == pytest.approx(1.25e-4, rel=1e-15)
    # dv = T_i / T_sw * V_dc + V_on = 2e-6 * 8000 * 540 + 1.5 = 8.64 + 1.5
    assert inverter.dv == pytest.approx(10.14, rel=1e-12)
    assert load_motor(path).n_p == 3


def test_without_the_table_there_is_no_inverter_and_no_compensation(tmp_path: Path) -> None:
    path = _file(tmp_path, None)
    assert load_inverter(path) is None
    motor = load_motor(path)
    assert all(inverter_options(name, motor, None) == {} for name in ESTIMATORS)


@pytest.mark.parametrize(
    ("body", "named"),
    [
        ("V_dc = 540.0\n", "f_sw"),
        ("V_dc = 540.0\nf_sw = 8000\ndeadtime = 2e-6\n", "inverter.deadtime"),
        ("V_dc = 540.0\nf_sw = 8e9\n", "inverter.f_sw"),
        ("V_dc = -5\nf_sw = 8000\n", "inverter.V_dc"),
        ("V_dc = 540.0\nf_sw = 8000\ndead_time = 2\n", "inverter.dead_time"),
        ("V_dc = 540.0\nf_sw = 8000\ndead_time = true\n", "inverter.dead_time"),
    ],
)
def test_a_bad_inverter_entry_is_one_error_naming_it(tmp_path: Path, body: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        load_inverter(_file(tmp_path, body))


def test_a_dead_time_the_inverter_model_refuses_is_a_config_error(tmp_path: Path) -> None:
    # 60 us of interlock in a 50 us carrier period: within the key's range, but no inverter
    with pytest.raises(ConfigError, match=r"\[inverter\]"):
        load_inverter(_file(tmp_path, "V_dc = 540.0\nf_sw = 20000\ndead_time = 6e-5\n"))


def test_the_rule_names_each_estimators_own_option() -> None:
    drive = drive_parameters("preindl2020")
    motor, inverter = drive.motor, drive.inverter
    scale = motor.psi_f / motor.L_d
    expected = {
        "mhe": {"inverter_dv": inverter.dv, "inverter_band": 0.03 * scale},
        "af-observer": {"inverter_dv": inverter.dv, "inverter_band": 0.1 * scale},
        "virtual-flux": {"inverter_dv": inverter.dv},
        "linear-observer": {"inverter_dv": inverter.dv},
        "direct": {"inverter_drop": inverter.dv, "inverter_band": 0.03 * scale},
    }
    for name in ESTIMATORS:
        options = inverter_options(name, motor, inverter)
        assert options == pytest.approx(expected[name], rel=1e-15)
        # the factory takes the options it is given: no "unknown option" ConfigError
        make_estimator(name, motor, 1e-4, **options)


def test_simulate_writes_the_table_that_estimate_reads(tmp_path: Path) -> None:
    drive = drive_parameters("andersson2018")
    path = tmp_path / "m.toml"
    write_motor(path, drive.motor, drive.inverter)
    inverter = load_inverter(path)
    assert inverter is not None
    assert inverter.dv == pytest.approx(drive.inverter.dv, rel=1e-14)
    assert load_motor(path) == drive.motor


def test_estimate_compensates_from_the_table_and_set_overrides_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[dict[str, object]] = []
    import mhe_drive.experiments.offline as offline

    def spy(log, motor, name, options, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(dict(options))
        raise ConfigError("stop here")

    monkeypatch.setattr(offline, "estimate_log", spy)
    log = tmp_path / "log.csv"
    log.write_text("t,v_alpha,v_beta,i_a,i_b,i_c\n0,0,0,0,0,0\n1e-4,0,0,0,0,0\n")
    motor = _file(tmp_path, "V_dc = 540.0\nf_sw = 8000\ndead_time = 2e-6\n")
    out = str(tmp_path / "est.csv")
    base = ["estimate", str(log), "--motor", str(motor), "--out", out, "--no-progress"]
    assert main([*base, "--estimator", "af-observer"]) == 2
    assert main([*base, "--estimator", "direct", "--set", "inverter_drop=0"]) == 2
    # af-observer: dv = 2e-6 * 8000 * 540, band 0.1 psi_f / L_d of the nameplate above
    assert seen[0] == pytest.approx({"inverter_dv": 8.64, "inverter_band": 0.1 * 0.23 / 0.012}, rel=1e-12)
    assert seen[1] == pytest.approx({"inverter_drop": 0, "inverter_band": 0.03 * 0.23 / 0.012}, rel=1e-12)

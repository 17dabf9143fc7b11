"""The ``inverter`` parameter of the papers' simulating case kinds: applied to the drive a run
simulates, refused with one line naming ``inverter.<key>``, and the default leaving the drive
set's inverter as it is."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mhe_drive.cli import main
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.papers import inverter as inverter_module
from mhe_drive.papers.inverter import with_inverter
from mhe_drive.papers.p000 import cases as p000
from mhe_drive.papers.p001 import cases as p001
from mhe_drive.papers.p002 import cases as p002

MODULES = {"p000": p000, "p001": p001, "p002": p002}

#: every kind that simulates a drive: (module, kind, short parameters)
SIMULATING = [
    ("p000", "torque_step", {}),
    ("p000", "speed_step", {}),
    ("p000", "low_speed", {}),
    ("p000", "ripple", {}),
    ("p000", "sensor_loss", {}),
    ("p001", "horizon_sweep", {}),
    ("p001", "pll_bandwidth", {}),
    ("p001", "sensitivity", {}),
    ("p001", "torque_step", {}),
    ("p001", "outliers", {}),
    ("p002", "speed_control", {}),
    ("p002", "convergence", {}),
    ("p002", "triangle", {}),
    ("p002", "rho_sweep", {}),
    ("p002", "fir_sweep", {}),
]

#: a switching carrier each paper's drive accepts (its Ts a multiple of the update period)
SWITCHING = {
    "p000": {"model": "switching", "T_sw": 50e-6, "update": "single"},
    "p001": {"model": "switching", "T_sw": 125e-6, "update": "single"},
    "p002": {"model": "switching", "T_sw": 100e-6, "update": "double"},
}


@pytest.mark.parametrize(("module", "kind", "extra"), SIMULATING, ids=lambda v: str(v))
def test_every_simulating_kind_declares_inverter_with_an_empty_default(
    module: str, kind: str, extra: dict
) -> None:
    spec = MODULES[module].CASE_KINDS[kind].parameters["inverter"]
    assert spec.default == {}
    assert MODULES[module].CASE_KINDS[kind].validate(extra)["inverter"] == {}


def test_the_empty_table_leaves_the_drive_unchanged() -> None:
    drive = drive_parameters("eull2020")
    assert with_inverter(drive, {}) is drive


def test_overrides_replace_only_the_named_fields() -> None:
    drive = drive_parameters("preindl2020")
    out = with_inverter(drive, {"model": "switching", "update": "double", "T_i": 1e-6})
    assert out.inverter.model == "switching" and out.inverter.update == "double"
    assert out.inverter.T_i == 1e-6
    assert out.inverter.V_dc == drive.inverter.V_dc and out.inverter.T_sw == drive.inverter.T_sw
    assert out.motor == drive.motor and out.Ts == drive.Ts


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"modle": "switching"}, "inverter.modle"),
        ({"model": "pwm"}, "inverter.model"),
        ({"model": 1}, "inverter.model"),
        ({"T_sw": "fast"}, "inverter.T_sw"),
        ({"T_sw": True}, "inverter.T_sw"),
        ({"V_dc": -1.0}, "inverter.V_dc"),
        ({"update": "triple"}, "inverter.update"),
        # eull2020: Ts = 50 us is not a multiple of the single-update period T_sw = 100 us
        ({"model": "switching"}, "inverter.model"),
        ({"model": "switching", "T_sw": 80e-6, "update": "double"}, "inverter.T_sw"),
        # the dead time of 0.3 us is not below T_sw / 4 = 0.25 us
        ({"model": "switching", "T_sw": 1e-6}, "inverter.T_sw"),
    ],
)
def test_bad_keys_and_values_are_one_line_config_errors(overrides: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        with_inverter(drive_parameters("eull2020"), overrides)
    message = str(info.value)
    assert message.startswith(key) and "\n" not in message


@pytest.mark.parametrize("module", sorted(MODULES))
def test_a_bad_inverter_is_refused_before_anything_runs(module: str) -> None:
    kind = next(k for m, k, _ in SIMULATING if m == module)
    with pytest.raises(ConfigError, match=r"^inverter\.sample_at"):
        MODULES[module].CASE_KINDS[kind].validate({"inverter": {"sample_at": "middle"}})


def _capture(monkeypatch: pytest.MonkeyPatch, module: Any) -> list[Any]:
    """Record the drive of every simulation ``module`` runs."""
    drives: list[Any] = []
    original = module.simulate

    def recording(drive: Any, *args: Any, **kwargs: Any) -> Any:
        drives.append(drive)
        return original(drive, *args, **kwargs)

    monkeypatch.setattr(module, "simulate", recording)
    return drives


@pytest.mark.parametrize(
    ("module", "kind", "params"),
    [
        ("p000", "ripple", {"settle": 0.002, "window": 0.002}),
        ("p001", "pll_bandwidth", {"duration": 0.01, "skip": 0.0}),
        ("p002", "rho_sweep", {"duration": 0.002}),
    ],
)
def test_a_run_simulates_the_switching_model_it_is_given(
    monkeypatch: pytest.MonkeyPatch, module: str, kind: str, params: dict
) -> None:
    mod = MODULES[module]
    drives = _capture(monkeypatch, mod)
    case = mod.CASE_KINDS[kind]
    switching = case.run(seed=0, **case.validate({**params, "inverter": SWITCHING[module]}))
    averaged = case.run(seed=0, **case.validate(params))
    assert [d.inverter.model for d in drives] == ["switching", "averaged"]
    for field, value in SWITCHING[module].items():
        assert getattr(drives[0].inverter, field) == value
    assert drives[1].inverter == drive_parameters(mod.DRIVE).inverter
    # the switching model's carrier ripple and edges change the run
    assert switching.metrics != averaged.metrics


def test_the_command_line_reports_a_bad_inverter_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(
        '[experiment]\nname = "bad"\nkind = "paper002.rho_sweep"\n\n'
        '[parameters]\ninverter = { model = "switching", T_sw = 3e-5 }\n'
    )
    code = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert "inverter.T_sw" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_the_module_names_every_field_it_accepts() -> None:
    assert "model" in inverter_module.FIELDS and "sample_at" in inverter_module.FIELDS


def test_the_horizon_table_keeps_each_inverter_apart() -> None:
    """Two inverters with the same horizons: one row per (inverter, N), statistics and the
    relative column within each inverter, constraint activity averaged over seeds."""
    pd = pytest.importorskip("pandas")
    from mhe_drive.papers.p001.figures import horizon_table

    rows, params = [], {}
    for model, scale in (("switching", 2.0), ("averaged", 1.0)):
        for N in (0, 2):
            case = f"{model} N={N}"
            params[case] = {
                "estimator": "mhe" if N else "af-observer",
                "estimator_options": {"N": N} if N else {},
                "inverter": {"model": model},
            }
            for seed, v in enumerate((1.0, 3.0)):
                rows.append(
                    {"case": case, "seed": seed, "metric": "theta_err_rms_deg", "value": scale * v * (1 + N)}
                )
                if N:
                    rows.append(
                        {"case": case, "seed": seed, "metric": "active_fraction_x", "value": 0.1 * seed}
                    )
    t = horizon_table(pd.DataFrame(rows), params)
    assert list(zip(t["inverter"], t["N"])) == [
        ("switching", 0),
        ("switching", 2),
        ("averaged", 0),
        ("averaged", 2),
    ]
    assert list(t["rms_mean_deg"]) == [4.0, 12.0, 2.0, 6.0]
    assert list(t["rms_vs_observer_pct"]) == pytest.approx([0.0, 200.0, 0.0, 200.0])
    assert t.loc[t["N"] == 2, "active_fraction_x_mean"].tolist() == pytest.approx([0.05, 0.05])


def test_the_ripple_table_puts_the_papers_value_beside_ours() -> None:
    pd = pytest.importorskip("pandas")
    from mhe_drive.papers.p000.figures import ripple_table
    from mhe_drive.papers.p000.reference import PAPER_TABLE_II

    sub = pd.DataFrame(
        {
            "inverter": ["switching"] * 3,
            "estimator": ["virtual-flux"] * 3,
            "rho": [0.01, 0.01, 10.0],
            "filter_metric": ["flux"] * 3,
            "param_case": ["0.6Lq", "0.6Lq", "0.6Lq"],
            "value": [0.1, 0.3, 0.5],
        }
    )
    t = ripple_table(sub)
    assert t["ripple_mean"].tolist() == pytest.approx([0.2, 0.5])
    assert t["paper"].tolist() == [PAPER_TABLE_II["0.6Lq"][1], PAPER_TABLE_II["0.6Lq"][0]]
    assert t["ratio_to_paper"].tolist() == pytest.approx([0.2 / 0.392, 0.5 / 0.289])


def test_the_inverter_label_names_the_model_and_the_carrier() -> None:
    from mhe_drive.papers.inverter import inverter_label

    assert inverter_label({}) == "averaged" and inverter_label({"inverter": {}}) == "averaged"
    assert inverter_label({"inverter": {"model": "switching", "T_sw": 5e-5}}) == "switching, T_sw = 50 us"

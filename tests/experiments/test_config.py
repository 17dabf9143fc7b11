"""Experiment files: structure checks, the quick form, sweep expansion, validation messages."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.experiments import cases
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.config import load_experiment, parse_experiment

MODULE = "mhe_drive.experiments.cfgtest_kinds"


def _run(*, seed: int, gain: float, n: int, mode: str, opts: dict) -> CaseResult:
    return CaseResult({"y": gain * n + seed})


def _check(params) -> None:
    if params["mode"] == "b" and params["n"] > 3:
        raise ConfigError(f"n = {params['n']!r}: mode 'b' allows n <= 3")


KIND = CaseKind(
    run=_run,
    parameters={
        "gain": Param((float,), 1.0, "gain [-]", low=0.0),
        "n": Param((int,), 1, "count", low=1, high=10),
        "mode": Param((str,), "a", "mode", choices=("a", "b")),
        "opts": Param((dict,), {}, "options table"),
    },
    doc="test kind",
    check=_check,
    metrics=("y",),
)


@pytest.fixture(autouse=True)
def kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType(MODULE)
    module.CASE_KINDS = {"k": KIND}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, MODULE, module)
    monkeypatch.setitem(cases.KIND_MODULES, "cfgtest_kinds", MODULE)


BASE = """
[experiment]
name = "t"
kind = "cfgtest_kinds.k"
seeds = 3
[parameters]
gain = 2
[sweep]
n = [1, 2, 3]
mode = ["a", "b"]
[quick]
seeds = [7]
parameters = { n = 2 }
sweep = { gain = [0.5, 1.5] }
"""


def test_full_form_expands_in_file_order_last_axis_fastest() -> None:
    config = parse_experiment(BASE)
    assert config.seeds == (0, 1, 2)
    cases = config.expand()
    assert [c.case_id for c in cases] == [
        "n=1,mode=a",
        "n=1,mode=b",
        "n=2,mode=a",
        "n=2,mode=b",
        "n=3,mode=a",
        "n=3,mode=b",
    ]
    assert cases[3].params == {"gain": 2.0, "n": 2, "mode": "b", "opts": {}}
    assert isinstance(cases[3].params["gain"], float)  # int widened where float is declared
    assert len({c.key for c in cases}) == len(cases)


def test_quick_form_overrides() -> None:
    config = parse_experiment(BASE, quick=True)
    assert config.seeds == (7,)
    # quick.parameters fixes the n axis; quick.sweep turns the fixed gain into an axis
    assert dict(config.sweep) == {"mode": ("a", "b"), "gain": (0.5, 1.5)}
    assert dict(config.parameters) == {"n": 2}
    assert [c.case_id for c in config.expand()] == [
        "mode=a,gain=0.5",
        "mode=a,gain=1.5",
        "mode=b,gain=0.5",
        "mode=b,gain=1.5",
    ]


def test_case_keys_depend_on_parameters_only() -> None:
    full = {c.params["n"]: c.key for c in parse_experiment(BASE).expand() if c.params["mode"] == "a"}
    text = BASE.replace('mode = ["a", "b"]', "").replace("n = [1, 2, 3]", "n = [3, 1]")
    reordered = {c.params["n"]: c.key for c in parse_experiment(text).expand()}
    assert reordered == {3: full[3], 1: full[1]}


def test_dotted_axis_sets_a_key_of_a_table_parameter() -> None:
    text = BASE.replace("gain = 2", 'gain = 2\nopts = { x = 1, keep = "yes" }').replace(
        'mode = ["a", "b"]', '"opts.x" = [5, 6]'
    )
    config = parse_experiment(text)
    cases = config.expand()
    assert [c.params["opts"] for c in cases[:2]] == [{"x": 5, "keep": "yes"}, {"x": 6, "keep": "yes"}]
    assert config.parameters["opts"] == {"x": 1, "keep": "yes"}  # the base table is not mutated


def test_validation_names_key_value_and_allowed_values() -> None:
    with pytest.raises(ConfigError, match=r"mode = 'c': allowed values are \['a', 'b'\] \(case n=1,mode=c\)"):
        parse_experiment(BASE.replace('mode = ["a", "b"]', 'mode = ["a", "c"]')).expand()
    with pytest.raises(ConfigError, match=r"n = 11: must be <= 10"):
        parse_experiment(BASE.replace("n = [1, 2, 3]", "n = [1, 11]")).expand()
    with pytest.raises(ConfigError, match=r"gain = 'x': expected float"):
        parse_experiment(BASE.replace("gain = 2", 'gain = "x"')).expand()
    with pytest.raises(
        ConfigError, match=r"unknown parameter 'gian'; allowed: \['gain', 'mode', 'n', 'opts'\]"
    ):
        parse_experiment(BASE.replace("gain = 2", "gian = 2")).expand()
    with pytest.raises(ConfigError, match=r"mode 'b' allows n <= 3 \(case n=5,mode=b\)"):
        parse_experiment(BASE.replace("n = [1, 2, 3]", "n = [5]")).expand()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ("[sweep]", "[swep]"),
            r"unknown key 'swep'; allowed: \['experiment', 'parameters', 'sweep', 'quick'\]",
        ),
        (("seeds = 3", "seeds = 0"), r"experiment.seeds = 0: an int number of seeds must be in 1..100000"),
        (("seeds = 3", "seeds = true"), r"experiment.seeds = True: expected an int"),
        (("seeds = 3", "seeds = [1, 1]"), r"seeds must be distinct"),
        (("seeds = 3", "seeds = [-1]"), r"contains -1: seeds are ints >= 0"),
        (("seeds = 3", 'seeds = "3"'), r"expected an int \(number of seeds\) or a list of ints"),
        (('name = "t"', 'name = "a/b"'), r"experiment.name = 'a/b': expected 1-100 letters"),
        (('name = "t"', ""), r"missing key experiment.name"),
        (('kind = "cfgtest_kinds.k"', 'kind = "nosuchmodule.k"'), r"no experiment module 'nosuchmodule'"),
        (
            ('kind = "cfgtest_kinds.k"', 'kind = "cfgtest_kinds.z"'),
            r"allowed entries of 'cfgtest_kinds' are \['k'\]",
        ),
        (('kind = "cfgtest_kinds.k"', 'kind = "../x.k"'), r"expected 'module.entry'"),
        (("n = [1, 2, 3]", "n = []"), r"sweep.n = \[\]: expected a non-empty list"),
        (("n = [1, 2, 3]", "n = 3"), r"sweep.n = 3: expected a non-empty list"),
        (("n = [1, 2, 3]", "n = [1, 1]"), r"values must be distinct"),
        (("gain = 2", "n = 2"), r"'n' is both a fixed parameter and a sweep axis"),
        (("gain = 2", "seed = 2"), r"the names \['case', 'seed', 'metric', 'value'\] are reserved"),
        (
            ("seeds = 3", "seeds = 3\nmetrics = ['z']"),
            r"'z' is not a metric of 'cfgtest_kinds.k'; allowed: \['y'\]",
        ),
        (("seeds = [7]", "seed = [7]"), r"unknown key quick.'seed'"),
        (("[experiment]", "experiment = 3\n[x]"), r"unknown key 'x'"),
        (("[parameters]", "parameters = 3\n[other]"), r"unknown key 'other'"),
    ],
)
def test_structure_errors(edit: tuple[str, str], message: str) -> None:
    text = BASE.replace(*edit)
    assert text != BASE
    with pytest.raises(ConfigError, match=message):
        parse_experiment(text).expand()


def test_quick_table_is_checked_in_the_full_form_too() -> None:
    with pytest.raises(ConfigError, match=r"unknown key quick.'bogus'"):
        parse_experiment(BASE + "bogus = 1\n")


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"is not valid TOML: .*line 2"):
        parse_experiment("[experiment]\nname = \n")
    with pytest.raises(ConfigError, match=r"cannot read experiment file .*nope.toml"):
        load_experiment(tmp_path / "nope.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match=r"is not UTF-8 text"):
        load_experiment(binary)


def test_same_parameters_twice_is_an_error() -> None:
    with pytest.raises(ConfigError, match=r"cases 'gain=1' and 'gain=1.0' have the same parameters"):
        parse_experiment(
            BASE.replace("gain = 2\n", "")
            .replace("n = [1, 2, 3]", "gain = [1, 1.0]")
            .replace('mode = ["a", "b"]', "")
        ).expand()


def test_round_trip_through_dict() -> None:
    from mhe_drive.experiments.config import ExperimentConfig

    config = parse_experiment(BASE, quick=True)
    assert ExperimentConfig.from_dict(config.to_dict()) == config


BUNDLES = """
[experiment]
name = "b"
kind = "cfgtest_kinds.k"
[sweep]
variant = [{ label = "plain", mode = "a" }, { label = "b-n3", mode = "b", n = 3, "opts.x" = 1 }]
gain = [1, 2]
"""


def test_bundle_axis_sets_several_parameters_together() -> None:
    cases = parse_experiment(BUNDLES).expand()
    assert [c.case_id for c in cases] == [
        "variant=plain,gain=1",
        "variant=plain,gain=2",
        "variant=b-n3,gain=1",
        "variant=b-n3,gain=2",
    ]
    assert cases[0].params == {"gain": 1.0, "n": 1, "mode": "a", "opts": {}}
    assert cases[3].params == {"gain": 2.0, "n": 3, "mode": "b", "opts": {"x": 1}}
    assert cases[3].axes == {"variant": "b-n3", "gain": 2}


def test_bundle_axis_beside_a_plain_axis_of_another_key_of_the_same_table() -> None:
    text = BUNDLES.replace("gain = [1, 2]", '"opts.y" = [1, 2]')
    cases = parse_experiment(text).expand()
    assert cases[3].params["opts"] == {"x": 1, "y": 2}


@pytest.mark.parametrize(
    "axis",
    [
        '"opts.x" = [1, 2]',  # the same key
        "opts = [{}, { y = 1 }]",  # the table that holds it
        'other = [{ label = "p", "opts.x" = 2 }, { label = "q", gain = 1 }]',  # another bundle
    ],
)
def test_bundle_axis_key_set_by_another_axis_is_refused(axis: str) -> None:
    text = BUNDLES.replace("gain = [1, 2]", axis)
    clash = r"sets 'opts.x', which the sweep axis '(opts.x|opts|other)' also sets"
    with pytest.raises(ConfigError, match=clash):
        parse_experiment(text).expand()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            ('{ label = "plain", mode = "a" }', '"a"'),
            r"sweep axis 'variant' is not a parameter of 'cfgtest_kinds.k'",
        ),
        (('label = "plain", mode = "a"', 'label = "plain"'), r"every table sets at least one parameter"),
        (('label = "plain"', 'label = "b-n3"'), r"labels must be distinct"),
        (('label = "plain"', "label = 3"), r"label = 3: expected a string"),
        (('n = 3, "opts.x" = 1', "gain = 3"), r"sets 'gain', which the sweep axis 'gain' also sets"),
        (("n = 3,", "n = 30,"), r"n = 30: must be <= 10 \(case variant=b-n3,gain=1\)"),
    ],
)
def test_bundle_axis_errors(edit: tuple[str, str], message: str) -> None:
    text = BUNDLES.replace(*edit)
    assert text != BUNDLES
    with pytest.raises(ConfigError, match=message):
        parse_experiment(text).expand()

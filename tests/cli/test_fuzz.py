"""Fuzzed experiment files: each one either validates (and runs) or exits with code 2 and one line."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhe_drive.cli import main

ROOT = Path(__file__).resolve().parents[2]
BASE = tomllib.loads((ROOT / "experiments" / "quickstart.toml").read_text())

DOMAIN = st.sampled_from(
    [
        "mhe", "af-observer", "virtual-flux", "linear-observer", "direct", "none", "kalman",
        "andersson2018", "eull2020", "preindl2020", "andersson2018-torque-step", "preindl2020-speed",
        "simulation.closed_loop", "simulation.open_loop", "paper001.x", "nope.nope", "simulation",
        "osqp", "clarabel", "kkt", "kkt-riccati", "qpsolvers:daqp", "qpsolvers:none",
        "position", "current", "both", "auto", "sensors", "", "seed", "case",
    ]
)  # fmt: skip
SCALARS = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.booleans(),
    DOMAIN,
)
VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=3),
    st.dictionaries(st.one_of(DOMAIN, st.text(max_size=4)), SCALARS, max_size=2),
)
KEYS = st.one_of(
    st.sampled_from(
        [
            "name", "kind", "seeds", "description", "metrics", "parameters", "sweep", "experiment", "quick",
            "profile", "duration", "skip", "estimator", "estimator_options", "estimator_errors", "solver",
            "drive", "motor", "plant", "controller", "feedback", "N", "L_q", "R", "Ts", "n_sub", "sensors",
            "phases", "noise_std", "estimator_options.N", "plant.Ts", "f_i",
        ]
    ),
    st.text(min_size=1, max_size=5),
)  # fmt: skip


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML form for {value!r}")


def to_toml(data: dict[str, Any]) -> str:
    lines = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for name, table in data.items():
        if isinstance(table, dict):
            lines.append(f"[{json.dumps(name)}]")
            lines += [f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 3))):
        # a table (or the top level), then a key inside it, possibly one level deeper
        holder: dict[str, Any] = data
        table = draw(st.sampled_from([None, "experiment", "parameters", "parameters", "sweep", "quick"]))
        if table is not None and isinstance(data.get(table), dict):
            holder = data[table]
        if holder and draw(st.booleans()):
            key = draw(st.sampled_from(sorted(holder)))
            if isinstance(holder[key], dict) and holder[key] and draw(st.booleans()):
                holder = holder[key]
                key = draw(st.sampled_from(sorted(holder)))
        else:
            key = draw(KEYS)
        action = draw(st.sampled_from(["set", "set", "delete", "rename"]))
        if action == "delete":
            holder.pop(key, None)
        elif action == "rename" and key in holder:
            holder[draw(KEYS)] = holder.pop(key)
        else:
            holder[key] = draw(VALUES)
    return data


def check(capsys: pytest.CaptureFixture[str], path: Path, *extra: str) -> tuple[int, str, str]:
    code = main(["run", str(path), "--check", *extra])
    out, err = capsys.readouterr()
    assert code in (0, 2), (code, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("mhe-drive run: error: "), err
        assert "Traceback" not in err
    else:
        assert ": ok," in out
    return code, out, err


@settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=mutated(), quick=st.booleans())
def test_fuzzed_files_validate_or_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, data: dict[str, Any], quick: bool
) -> None:
    path = tmp_path / "fuzz.toml"
    path.write_text(to_toml(data))
    check(capsys, path, *(["--quick"] if quick else []))


@pytest.mark.parametrize("length", [0, 1, 17, 60, 200])
def test_truncated_files_exit_2_with_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, length: int
) -> None:
    text = (ROOT / "experiments" / "quickstart.toml").read_text()
    path = tmp_path / "cut.toml"
    path.write_text(text[:length])
    code, _, err = check(capsys, path)
    assert code == 2


MUTATIONS = [
    ("parameters", "estimator_errors", {"L_q": 1.2, "R": 0.8}),
    ("sweep", "variant", [{"estimator": "direct"}, {"estimator": "af-observer"}]),
    ("parameters", "plant", {"sensors": {"noise_std": 0.0}, "ideal": True}),
]


@pytest.mark.parametrize(("table", "key", "value"), MUTATIONS)
def test_some_mutated_files_that_validate_also_run(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, table: str, key: str, value: Any
) -> None:
    data = copy.deepcopy(BASE)
    data[table][key] = value
    data["quick"]["parameters"]["duration"] = 0.05
    path = tmp_path / "mutated.toml"
    path.write_text(to_toml(data))
    assert check(capsys, path, "--quick")[0] == 0
    code = main(["run", str(path), "--quick", "--out", str(tmp_path / "r"), "--no-progress", "--no-report"])
    _, err = capsys.readouterr()
    assert code == 0, err
    assert (tmp_path / "r" / "results.csv").read_text().count("\n") > 1

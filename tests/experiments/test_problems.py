"""The "Problems" section of report.md and the terminal warnings, on a toy case kind."""

from __future__ import annotations

import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.cli import main
from mhe_drive.experiments import cases
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.problems import case_problems, sample_period_us

MODULE = "mhe_drive.experiments.problemtest_kinds"
CLEAN = {
    "err_rms_deg": 1.0,
    "flagged_fraction": 0.0,
    "locked_fraction": 1.0,
    "resets": 0.0,
    "turnaround_median_us": 10.0,
    "sample_period_us": 125.0,
}
#: b -> the one change from CLEAN that makes case b=... a problem, and a word its warning must say
PROBLEMS = {
    2: ({"flagged_fraction": 0.05}, "5.0 % of samples flagged"),
    3: ({"locked_fraction": 0.5}, "locked only 50.0 %"),
    4: ({"resets": 2.0}, "lost lock (2 resets)"),
    5: ({"err_rms_deg": math.nan}, "non-finite err_rms_deg"),
    6: ({"turnaround_median_us": 1400.0}, "above Ts = 125 us"),
    7: ({"locked_fraction": 0.0}, "never locked"),
}


def _run(*, seed: int, b: int) -> CaseResult:
    change = PROBLEMS[b][0] if b in PROBLEMS else {}
    return CaseResult(metrics={**CLEAN, **change})


KIND = CaseKind(run=_run, parameters={"b": Param((int,), 1, "index")}, doc="problem test kind")


@pytest.fixture(autouse=True)
def _kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType(MODULE)
    module.CASE_KINDS = {"k": KIND}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, MODULE, module)
    monkeypatch.setitem(cases.KIND_MODULES, "problemtest_kinds", MODULE)


def _experiment(tmp_path: Path, bs: list[int]) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(
        f'[experiment]\nname = "problems"\nkind = "problemtest_kinds.k"\nseeds = 2\n[sweep]\nb = {bs}\n'
    )
    return path


def _section(report: str) -> str:
    start = report.index("## Problems")
    end = report.index("\n## ", start + 3)
    return report[start:end]


def test_each_problem_is_listed_at_the_top_and_warned_on_the_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    bs = [1, *PROBLEMS]
    assert main(["run", str(_experiment(tmp_path, bs)), "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err.splitlines()
    report = (out / "report.md").read_text()
    # the first section of the report
    assert report.index("## Problems") < report.index("## Configuration") < report.index("## Results")
    section = _section(report)
    assert "6 of 7 case(s) have problems" in section
    warnings = [line for line in err if line.startswith("warning: case ")]
    assert len(warnings) == len(PROBLEMS)  # one line per case with a problem, none for b=1
    for b, (_, words) in PROBLEMS.items():
        listed = [line for line in section.splitlines() if line.startswith(f"- `b={b}`")]
        assert len(listed) == 1 and words in listed[0], (b, section)
        assert [w for w in warnings if w.startswith(f"warning: case b={b}:")] == [
            w for w in warnings if words in w
        ]
    assert "`b=1`" not in section
    # `report` rebuilds the same section and warns the same way
    assert main(["report", str(out)]) == 0
    again = capsys.readouterr().err.splitlines()
    assert [line for line in again if line.startswith("warning: case ")] == warnings
    assert _section((out / "report.md").read_text()) == section


def test_a_clean_run_says_no_problems_found_and_what_was_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    assert main(["run", str(_experiment(tmp_path, [1])), "--out", str(out), "--no-progress"]) == 0
    assert "warning" not in capsys.readouterr().err
    section = _section((out / "report.md").read_text())
    assert "No problems found in 1 case(s)" in section
    assert "flagged_fraction" in section and "sample period Ts" in section and "non-finite" in section


def test_no_report_still_warns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r"
    args = ["run", str(_experiment(tmp_path, [1, 2])), "--out", str(out), "--no-progress", "--no-report"]
    assert main(args) == 0
    assert [line for line in capsys.readouterr().err.splitlines() if "warning: case" in line] == [
        "warning: case b=2: 5.0 % of samples flagged (limit 1 %)"
    ]


def test_sample_period_from_metrics_or_parameters() -> None:
    assert sample_period_us({"sample_period_us": np.array([125.0])}, {}) == 125.0
    assert sample_period_us({"f_s_khz": np.array([8.0])}, {}) == pytest.approx(125.0)
    assert sample_period_us({}, {"plant": {"Ts": 1e-4}}) == pytest.approx(100.0)
    assert sample_period_us({}, {}) is None
    # no Ts: a slow turnaround is not judged; a flagged fraction at the limit is not a problem
    slow = {"turnaround_median_us": np.array([1e6]), "flagged_fraction": np.array([0.01])}
    assert case_problems("c", slow, {}).problems == ()
    # any seed counts
    seeds = {"flagged_fraction": np.array([0.0, 0.2])}
    assert case_problems("c", seeds, {}).problems == ("20.0 % of samples flagged (limit 1 %)",)


def test_report_tables_and_results_csv_carry_units(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert main(["run", str(_experiment(tmp_path, [1])), "--out", str(out), "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    assert "| flagged_fraction [0-1] |" in report and "turnaround_median_us [us]" in report
    assert "err_rms_deg [el. deg]" in report and "resets [count]" in report
    rows = [line.split(",") for line in (out / "results.csv").read_text().splitlines()]
    assert rows[0] == ["case", "b", "seed", "metric", "unit", "value"]
    units = {row[3]: row[4] for row in rows[1:]}
    assert units == {
        "err_rms_deg": "el. deg",
        "flagged_fraction": "0-1",
        "locked_fraction": "0-1",
        "resets": "count",
        "turnaround_median_us": "us",
        "sample_period_us": "us",
    }


def test_figure_captions_say_what_the_figure_shows(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert main(["run", str(_experiment(tmp_path, [1, 2])), "--out", str(out), "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    assert "![Each metric of the results table, one panel per metric" in report
    assert "\n*Each metric of the results table" in report  # and as a caption line below it

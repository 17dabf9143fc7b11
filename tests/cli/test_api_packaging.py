"""The Python API, the version, the installed experiment files, progress bars, bench output and
``mhe-drive simulate``."""

from __future__ import annotations

import csv
import importlib
import json
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

import mhe_drive
from mhe_drive.cli import main
from mhe_drive.errors import ConfigError
from mhe_drive.experiments.catalog import experiment_files, resolve_experiment
from mhe_drive.logs import read_log

ROOT = Path(__file__).resolve().parents[2]


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse: --help, --version, usage errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


# -- the Python API and the version ---------------------------------------------------------


def test_version_is_the_distribution_metadata_and_pyproject(capsys: pytest.CaptureFixture[str]) -> None:
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert mhe_drive.__version__ == version("mhe-drive") == declared
    code, out, _ = run_cli(capsys, "--version")
    assert code == 0 and out.strip() == f"mhe-drive {declared}"


def test_every_exported_name_resolves_to_its_definition() -> None:
    assert set(mhe_drive.__all__) == {*mhe_drive._EXPORTS, "__version__"}
    for name, module in mhe_drive._EXPORTS.items():
        assert getattr(mhe_drive, name) is getattr(importlib.import_module(module), name), name
    with pytest.raises(AttributeError, match="no_such_name"):
        mhe_drive.no_such_name  # noqa: B018


def test_import_loads_no_numba_and_simulate_stays_the_function() -> None:
    code = (
        "import sys, mhe_drive\n"
        "heavy = sorted(m for m in ('numba', 'solvers', 'scipy', 'pandas') if m in sys.modules)\n"
        "import mhe_drive.experiments.runner\n"  # imports the submodule mhe_drive.simulate
        "import mhe_drive.simulate\n"
        "print(heavy, mhe_drive.simulate.__module__, callable(mhe_drive.simulate))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["[]", "mhe_drive.simulate", "True"]


def test_api_names_are_the_ones_the_cli_uses() -> None:
    from mhe_drive.estimators.registry import make_estimator
    from mhe_drive.logs import measurements, write_log
    from mhe_drive.simulate import simulate

    assert mhe_drive.make_estimator is make_estimator
    assert mhe_drive.measurements is measurements and mhe_drive.write_log is write_log
    assert mhe_drive.simulate is simulate


# -- experiment files from any directory ----------------------------------------------------


def test_list_from_another_directory_shows_the_experiments(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, _ = run_cli(capsys, "list")
    assert code == 0
    shown = out.split("\nexperiments in ")[1]
    assert "(none)" not in shown
    for path in sorted((ROOT / "experiments").glob("*.toml")):
        assert path.name in shown


@pytest.mark.parametrize("spec", ["quickstart", "quickstart.toml", "experiments/quickstart.toml"])
def test_run_resolves_an_installed_experiment_from_another_directory(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, spec: str
) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, "run", spec, "--check")
    assert code == 0, err
    assert out.startswith("quickstart: ok, ")


def test_a_file_given_by_path_wins_over_an_installed_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quickstart.toml").write_text("x")
    installed = {p.stem: p for p in experiment_files()}
    assert resolve_experiment("quickstart.toml") == Path("quickstart.toml")
    assert resolve_experiment("quickstart") == installed["quickstart"]
    assert installed["quickstart"].read_bytes() == (ROOT / "experiments" / "quickstart.toml").read_bytes()
    with pytest.raises(ConfigError, match="no_such_experiment.*installed: .*quickstart"):
        resolve_experiment("no_such_experiment")
    missing = Path("elsewhere/missing.toml")
    assert resolve_experiment(missing) == missing  # returned as given: the loader says why


# -- simulate -> estimate, with a progress bar ----------------------------------------------


@pytest.fixture(scope="module")
def saved_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("saved")
    code = main(
        [
            "simulate", "--duration", "0.05", "--seed", "3",
            "--out", str(folder / "log.csv"), "--truth", str(folder / "truth.csv"),
            "--motor-out", str(folder / "motor.toml"),
        ]
    )  # fmt: skip
    assert code == 0
    return folder


def test_simulate_writes_the_run_in_the_log_format(saved_log: Path) -> None:
    from mhe_drive import drive_parameters, read_truth
    from mhe_drive.experiments.make_log import default_profile, simulate_log

    log = read_log(saved_log / "log.csv")
    result = simulate_log("andersson2018", duration=0.05, seed=3)
    assert len(log) == result.t.size == 400 and log.Ts == drive_parameters("andersson2018").Ts
    np.testing.assert_array_equal(log.v_ab, result.v_ab)  # repr round-trips floats exactly
    np.testing.assert_array_equal(log.i_abc, result.i_abc_meas)
    np.testing.assert_array_equal(log.theta, result.theta_meas)
    theta, omega = read_truth(saved_log / "truth.csv", log.t)
    np.testing.assert_array_equal(theta, result.theta)
    assert result.profile == default_profile("andersson2018").name


def test_the_saved_log_feeds_estimate(capsys: pytest.CaptureFixture[str], saved_log: Path) -> None:
    out_csv = saved_log / "est.csv"
    code, out, err = run_cli(
        capsys, "estimate", str(saved_log / "log.csv"), "--motor", str(saved_log / "motor.toml"),
        "--estimator", "af-observer", "--truth", str(saved_log / "truth.csv"), "--init-from-truth",
        "--out", str(out_csv),
    )  # fmt: skip
    assert code == 0, err
    rms = float(out.split("theta_err_rms_deg = ")[1].split()[0])
    assert rms < 2.0  # the observer on the drive's own motor file tracks the true angle
    assert "sample" not in err  # stderr is not a terminal: no bar unless asked for
    with open(out_csv) as fh:
        assert sum(1 for _ in fh) == 401


def test_estimate_progress_bar_counts_every_sample(
    capsys: pytest.CaptureFixture[str], saved_log: Path
) -> None:
    code, _, err = run_cli(
        capsys, "estimate", str(saved_log / "log.csv"), "--motor", str(saved_log / "motor.toml"),
        "--estimator", "af-observer", "--out", str(saved_log / "est_p.csv"), "--progress",
    )  # fmt: skip
    assert code == 0
    assert "400/400" in err and "af-observer" in err


def test_simulate_refuses_a_bad_suffix_before_running(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, _, err = run_cli(capsys, "simulate", "--out", str(tmp_path / "log.txt"))
    assert code == 2 and "--out" in err and ".csv or .npz" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(capsys, "simulate", "--out", str(tmp_path / "no" / "log.csv"))
    assert code == 2 and "does not exist" in err


def test_simulate_without_encoder_leaves_theta_out(tmp_path: Path) -> None:
    assert main(["simulate", "--duration", "0.01", "--no-encoder", "--out", str(tmp_path / "l.npz")]) == 0
    log = read_log(tmp_path / "l.npz")
    assert log.theta is None and log.omega is None and len(log) == 80


# -- bench output ---------------------------------------------------------------------------


def test_bench_csv_and_json_hold_the_printed_table(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out, err = run_cli(
        capsys, "bench", "--estimator", "af-observer", "--estimator", "virtual-flux", "--samples", "40",
        "--repeats", "2", "--drive", "eull2020", "--csv", str(tmp_path / "b.csv"),
        "--json", str(tmp_path / "b.json"), "--progress",
    )  # fmt: skip
    assert code == 0, err
    with open(tmp_path / "b.csv") as fh:
        rows = list(csv.DictReader(fh))
    doc = json.loads((tmp_path / "b.json").read_text())
    assert [r["configuration"] for r in rows] == ["af-observer", "virtual-flux"]
    assert float(rows[0]["ratio"]) == 1.0  # the baseline against itself
    assert doc["samples"] == 40 and doc["repeats"] == 2 and doc["drive"] == "eull2020"
    assert doc["baseline"] == "af-observer"
    for row, res in zip(rows, doc["results"], strict=True):
        assert float(row["median_us"]) == res["median_us"]
        assert f"{res['median_us']:10.2f}" in out  # the same figure as the printed table
    assert "4/4" in err  # the bar: 2 configurations x 2 repeats


def test_bench_refuses_an_output_in_a_missing_folder_before_timing(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out, err = run_cli(capsys, "bench", "--csv", str(tmp_path / "no" / "b.csv"))
    assert code == 2 and "--csv" in err and out == ""


def test_a_bar_by_default_only_on_a_terminal() -> None:
    from mhe_drive.experiments.progress import wants_progress

    class Stream:
        def __init__(self, tty: bool) -> None:
            self.tty = tty

        def isatty(self) -> bool:
            return self.tty

    assert wants_progress(False, False, Stream(True))  # type: ignore[arg-type]
    assert not wants_progress(False, False, Stream(False))  # type: ignore[arg-type]
    assert wants_progress(True, False, Stream(False))  # type: ignore[arg-type]
    assert not wants_progress(False, True, Stream(True))  # type: ignore[arg-type]

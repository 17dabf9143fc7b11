"""The mhe-drive console script: help, user errors, list, run, report, estimate."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from mhe_drive.cli import main
from mhe_drive.commands import parse_assignment
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
EXPERIMENTS = ROOT / "experiments"


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse: --help, usage errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command", ["list", "run", "report", "estimate", "simulate", "bench"])
def test_help_of_every_subcommand_has_examples(capsys: pytest.CaptureFixture[str], command: str) -> None:
    code, out, _ = run_cli(capsys, command, "--help")
    assert code == 0
    assert "examples:" in out and f"mhe-drive {command}" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "experiments/quickstart.toml", "--jobs", "two"],
        ["frobnicate"],
        ["estimate", "log.csv"],
        ["run", "--executor", "ray", "x.toml"],
    ],
)
def test_usage_errors_are_one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    code, _, err = run_cli(capsys, *argv)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "error:" in err


def test_user_mistakes_are_one_line_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[experiment]\nname = "x"\nkind = "simulation.closed_loop"\n[parameters]\nestimator = "kalman"\n'
    )
    for argv in (
        ["run", str(tmp_path / "missing.toml"), "--check"],
        ["run", str(bad), "--check"],
        ["run", "--resume", str(tmp_path)],
        ["report", str(tmp_path)],
        ["run", str(EXPERIMENTS / "quickstart.toml"), "--executor", "dask"],
    ):
        code, _, err = run_cli(capsys, *argv)
        assert code == 2, argv
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    code, _, err = run_cli(capsys, "run", str(bad), "--check")
    assert "estimator = 'kalman': allowed values are ['none', 'mhe', 'af-observer'" in err


def test_list_names_estimators_solvers_kinds_and_experiments(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "list", "--experiments", str(EXPERIMENTS))
    assert code == 0
    for name in ("mhe", "af-observer", "virtual-flux", "direct", "clarabel", "osqp", "kkt-riccati"):
        assert name in out
    assert "simulation.closed_loop" in out and "simulation.open_loop" in out
    assert "quickstart.toml" in out and "solver_comparison.toml" in out


@pytest.mark.parametrize("name", ["quickstart.toml", "solver_comparison.toml"])
@pytest.mark.parametrize("quick", [False, True])
def test_shipped_experiments_validate(capsys: pytest.CaptureFixture[str], name: str, quick: bool) -> None:
    code, out, err = run_cli(
        capsys, "run", str(EXPERIMENTS / name), "--check", *(["--quick"] if quick else [])
    )
    assert code == 0, err
    assert ": ok," in out


def test_parse_assignment_reads_toml_values() -> None:
    assert parse_assignment("N=3") == ("N", 3)
    assert parse_assignment("rho = 0.01") == ("rho", 0.01)
    assert parse_assignment("output_filter=fir") == ("output_filter", "fir")
    assert parse_assignment("constrained=false") == ("constrained", False)
    assert parse_assignment("bounds=[1, 2]") == ("bounds", [1, 2])


def test_quickstart_console_script_end_to_end(tmp_path: Path) -> None:
    """The README's command (quick form), through the installed console script."""
    script = Path(sys.executable).with_name("mhe-drive")
    out = tmp_path / "qs"
    proc = subprocess.run(
        [str(script), "run", str(EXPERIMENTS / "quickstart.toml"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(out / "results.parquet").to_pylist()
    cases = {r["case"] for r in table}
    assert cases == {"variant=af-observer", "variant=mhe"}
    rms = {r["case"]: r["value"] for r in table if r["metric"] == "theta_err_rms_deg"}
    assert all(0 < v < 30 for v in rms.values())  # sensorless closed loop stays locked
    report = (out / "report.md").read_text()
    assert "![" in report and (out / "figures" / "errors_time.png").is_file()
    assert "%" in proc.stderr  # the progress bar went to stderr


def test_report_rebuilds_from_the_folder_alone(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    exp = tmp_path / "e.toml"
    exp.write_text(
        '[experiment]\nname = "rep"\nkind = "simulation.open_loop"\nseeds = 2\n'
        '[parameters]\nprofile = "andersson2018-noload-1000rpm"\nduration = 0.01\nestimator = "af-observer"\n'
    )
    out = tmp_path / "r"
    code, _, err = run_cli(capsys, "run", str(exp), "--out", str(out), "--no-progress")
    assert code == 0, err
    csv_before = (out / "results.csv").read_text()
    for path in [
        out / "report.md",
        out / "results.csv",
        out / "results.parquet",
        *(out / "figures").iterdir(),
    ]:
        path.unlink()
    code, out_text, err = run_cli(capsys, "report", str(out))
    assert code == 0, err
    assert (out / "results.csv").read_text() == csv_before
    assert (out / "report.md").is_file() and any((out / "figures").glob("*.png"))


# -- estimate: the round trip simulation -> log -> estimate ----------------------------------


def _motor_file(path: Path, drive_name: str) -> Path:
    m = drive_parameters(drive_name).motor
    path.write_text(f"n_p = {m.n_p}\nR = {m.R!r}\nL_d = {m.L_d!r}\nL_q = {m.L_q!r}\npsi_f = {m.psi_f!r}\n")
    return path


def _read_csv(path: Path) -> dict[str, list[str]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {name: [r[j] for r in rows[1:]] for j, name in enumerate(rows[0])}


@pytest.mark.parametrize(
    ("estimator", "options", "suffix"),
    [
        ("mhe", {"N": 3}, ".csv"),
        ("af-observer", {}, ".npz"),
        ("direct", {}, ".csv"),
        ("virtual-flux", {}, ".npz"),
    ],
)
def test_estimate_on_a_simulated_log_equals_the_estimator_in_the_simulation(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, estimator: str, options: dict, suffix: str
) -> None:
    drive = drive_parameters("andersson2018")
    profile = get_profile("andersson2018-torque-step")
    est = make_estimator(estimator, drive.motor, drive.Ts, **options)
    result = simulate(drive, profile, duration=0.03, estimator=est, seed=3)  # estimator alongside
    log = tmp_path / f"log{suffix}"
    result.to_log(log)
    out = tmp_path / "est.csv"
    sets = [f"--set={k}={v}" for k, v in options.items()]
    code, text, err = run_cli(
        capsys,
        "estimate", str(log), "--motor", str(_motor_file(tmp_path / "motor.toml", "andersson2018")),
        "--estimator", estimator, *sets, "--init-from-truth", "--out", str(out),
    )  # fmt: skip
    assert code == 0, err
    cols = _read_csv(out)
    expected = {
        "mhe": ["theta_hat", "omega_hat", "i_alpha_hat", "i_beta_hat"],
        "virtual-flux": ["i_alpha_hat", "i_beta_hat"],
    }.get(estimator, ["theta_hat", "omega_hat"])
    assert list(cols) == ["t", *expected, "status", "locked", "solve_time"]
    np.testing.assert_array_equal(np.array(cols["t"], dtype=float), result.t)
    assert cols["status"] == ["ok" if ok else "flagged" for ok in result.ok]
    if "i_alpha_hat" in cols:
        np.testing.assert_array_equal(np.array(cols["i_alpha_hat"], dtype=float), result.i_ab_hat[:, 0])
        np.testing.assert_array_equal(np.array(cols["i_beta_hat"], dtype=float), result.i_ab_hat[:, 1])
    if "theta_hat" in cols:
        np.testing.assert_array_equal(np.array(cols["theta_hat"], dtype=float), result.theta_hat)
        np.testing.assert_array_equal(np.array(cols["omega_hat"], dtype=float), result.omega_hat)
        # ground truth in the log: the printed RMS angle error is that of the simulation's estimates
        err_deg = np.degrees((result.theta_hat - result.theta_meas + np.pi) % (2 * np.pi) - np.pi)
        assert f"theta_err_rms_deg = {np.sqrt(np.mean(err_deg**2)):.6g}" in text


def test_estimate_user_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    motor = _motor_file(tmp_path / "motor.toml", "andersson2018")
    log = tmp_path / "log.csv"
    log.write_text("t,v_alpha,v_beta,i_a\n0,0,0,0\n0.001,0,0,0\n0.003,0,0,0\n")
    bad_motor = tmp_path / "bad.toml"
    bad_motor.write_text("n_p = 5\nR = 0.1\nL_d = -1e-3\nL_q = 1e-3\npsi_f = 0.1\n")
    cases = [
        ([str(log), "--motor", str(motor), "--estimator", "mhe"], "column 't' is not uniform"),
        ([str(tmp_path / "none.csv"), "--motor", str(motor), "--estimator", "mhe"], "does not exist"),
        ([str(log), "--motor", str(bad_motor), "--estimator", "mhe"], "L_d must be a finite number > 0"),
        ([str(log), "--motor", str(tmp_path / "x.toml"), "--estimator", "mhe"], "cannot read motor file"),
        ([str(log), "--motor", str(motor), "--estimator", "kalman"], "allowed values are"),
        ([str(log), "--motor", str(motor), "--estimator", "af-observer", "--solver", "osqp"], "solves no QP"),
    ]
    for argv, message in cases:
        code, _, err = run_cli(capsys, "estimate", *argv, "--out", str(tmp_path / "o.csv"))
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (argv, err)
    log.write_text("t,v_alpha,v_beta,i_a,i_b\n0,0,0,0,0\n0.001,0,0,0,0\n0.002,0,0,0,0\n")
    code, _, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(motor), "--estimator", "mhe", "--set", "bogus=1",
        "--out", str(tmp_path / "o.csv"),
    )  # fmt: skip
    assert code == 2 and "bogus" in err
    code, _, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(motor), "--estimator", "mhe", "--init-from-truth",
        "--out", str(tmp_path / "o.csv"),
    )  # fmt: skip
    assert code == 2 and "--init-from-truth needs the log's theta and omega" in err

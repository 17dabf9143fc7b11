"""``mhe-drive estimate`` as a user runs it: their own motor (examples/motor.toml, none of the
paper drives), a log with no ground truth, no --init-from-truth; and the failure modes that
must end in one line (a wrong sensor count, a missing position sensor, an estimator raising
mid-run) or in flagged rows (an absurd current sample), never in a traceback."""

from __future__ import annotations

import csv
import math
import shlex
from pathlib import Path

import numpy as np
import pytest

import mhe_drive.experiments.offline as offline
from mhe_drive.cli import main
from mhe_drive.estimators.base import Estimate, Measurement

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
MOTOR = EXAMPLES / "motor.toml"
README = ROOT / "README.md"


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        return header, [row for row in reader if row]


def _cut(src: Path, dst: Path, rows: int, drop: tuple[str, ...] = (), edit=None) -> Path:
    """The first ``rows`` samples of a CSV, without the columns ``drop``; ``edit(row_dict, k)``."""
    header, data = _rows(src)
    keep = [j for j, name in enumerate(header) if name not in drop]
    with open(dst, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow([header[j] for j in keep])
        for k, row in enumerate(data[:rows]):
            values = dict(zip(header, row, strict=True))
            if edit is not None:
                edit(values, k)
            writer.writerow([values[header[j]] for j in keep])
    return dst


def _columns(path: Path) -> dict[str, list[str]]:
    header, data = _rows(path)
    return {name: [row[j] for row in data] for j, name in enumerate(header)}


def _no_nan_marked_ok(cols: dict[str, list[str]]) -> None:
    estimates = [c for c in cols if c.endswith("_hat")]
    for k, status in enumerate(cols["status"]):
        if status == "ok":
            values = [cols[c][k] for c in estimates]
            assert all(math.isfinite(float(v)) for v in values), (k, values)


@pytest.fixture
def short_log(tmp_path: Path) -> tuple[Path, Path]:
    """The sample log's first 0.1 s (800 samples at 8 kHz), and its truth."""
    log = _cut(EXAMPLES / "sample_log.csv", tmp_path / "log.csv", 800)
    truth = _cut(EXAMPLES / "sample_truth.csv", tmp_path / "truth.csv", 800)
    return log, truth


def test_the_shipped_log_has_no_ground_truth_and_matches_its_truth_file() -> None:
    header, data = _rows(EXAMPLES / "sample_log.csv")
    assert header == ["t", "v_alpha", "v_beta", "i_a", "i_b", "i_c"]
    t_header, truth = _rows(EXAMPLES / "sample_truth.csv")
    assert t_header == ["t", "theta", "omega"] and len(truth) == len(data)
    assert (EXAMPLES / "README.md").exists() and (EXAMPLES / "make_sample_log.py").exists()


@pytest.mark.parametrize("estimator", ["mhe", "af-observer", "direct"])
def test_estimate_without_ground_truth_acquires_the_angle(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, short_log: tuple[Path, Path], estimator: str
) -> None:
    """No theta/omega in the log, no --init-from-truth: the estimate runs, reports its lock and
    is within 5 degrees of the truth file (which the estimator never sees) after 50 ms."""
    log, truth = short_log
    out = tmp_path / "est.csv"
    code, text, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", estimator,
        "--truth", str(truth), "--skip", "0.05", "--out", str(out),
    )  # fmt: skip
    assert code == 0, err
    assert "Traceback" not in err
    cols = _columns(out)
    assert list(cols)[-3:] == ["status", "locked", "solve_time"]
    assert len(cols["t"]) == 800
    assert set(cols["locked"]) <= {"0", "1"} and "1" in cols["locked"], "the estimator reports its lock"
    _no_nan_marked_ok(cols)
    rms = float(text.split("theta_err_rms_deg = ")[1].split()[0])
    assert rms < 5.0, text
    assert "locked_fraction = " in text and "resets = " in text


def test_an_absurd_current_sample_is_flagged_and_the_run_goes_on(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, short_log: tuple[Path, Path]
) -> None:
    def spike(values: dict[str, str], k: int) -> None:
        if k == 200:
            values["i_a"] = "1e300"

    log = _cut(short_log[0], tmp_path / "spike.csv", 800, edit=spike)
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", "af-observer", "--out", str(out)
    )
    assert code == 0, err
    cols = _columns(out)
    assert len(cols["t"]) == 800
    assert cols["status"][200] == "flagged"
    _no_nan_marked_ok(cols)
    tail = range(700, 800)  # re-acquired: finite estimates marked ok again
    assert all(cols["status"][k] == "ok" and math.isfinite(float(cols["theta_hat"][k])) for k in tail)


@pytest.mark.parametrize("estimator", ["mhe", "af-observer", "direct"])
def test_one_phase_for_a_two_phase_estimator_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, short_log: tuple[Path, Path], estimator: str
) -> None:
    log = _cut(short_log[0], tmp_path / "one.csv", 100, drop=("i_b", "i_c"))
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", estimator, "--out", str(out)
    )
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "needs at least 2 sensed phase currents" in err, err
    assert not out.exists()


def test_virtual_flux_without_the_encoder_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, short_log: tuple[Path, Path]
) -> None:
    log = _cut(short_log[0], tmp_path / "one.csv", 100, drop=("i_b", "i_c"))
    for estimator in ("virtual-flux", "linear-observer"):
        code, _, err = run_cli(
            capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", estimator,
            "--out", str(tmp_path / "est.csv"),
        )  # fmt: skip
        assert code == 2
        assert len(err.strip().splitlines()) == 1 and "needs columns theta and omega" in err, err


def test_a_phase_option_naming_an_unsensed_phase_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    src = tmp_path / "with_theta.csv"
    rows = ["t,v_alpha,v_beta,i_a,theta,omega"] + [f"{k * 1e-4!r},1,0,0.1,0,0" for k in range(20)]
    src.write_text("\n".join(rows) + "\n")
    code, _, err = run_cli(
        capsys, "estimate", str(src), "--motor", str(MOTOR), "--estimator", "virtual-flux",
        "--set", "phase='b'", "--out", str(tmp_path / "est.csv"),
    )  # fmt: skip
    assert code == 2 and len(err.strip().splitlines()) == 1 and "no column i_b" in err, err


class _RaisesAt:
    """An estimator that gives a plain estimate, then raises at sample ``k_fail``."""

    provides = frozenset({"theta", "omega"})

    def __init__(self, k_fail: int, exc: Exception):
        self.k_fail, self.exc = k_fail, exc

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        pass

    def step(self, meas: Measurement) -> Estimate:
        if meas.k == self.k_fail:
            raise self.exc
        return Estimate(theta=0.0, omega=0.0)


@pytest.mark.parametrize("exc", [FloatingPointError("overflow in the update"), ZeroDivisionError("division")])
def test_an_estimator_raising_mid_run_ends_with_one_line_and_the_rows_so_far(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    short_log: tuple[Path, Path],
    monkeypatch: pytest.MonkeyPatch,
    exc: Exception,
) -> None:
    monkeypatch.setattr(offline, "make_estimator", lambda *a, **k: _RaisesAt(123, exc))
    out = tmp_path / "est.csv"
    code, _, err = run_cli(
        capsys, "estimate", str(short_log[0]), "--motor", str(MOTOR), "--estimator", "af-observer",
        "--out", str(out),
    )  # fmt: skip
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "k = 123" in lines[0] and type(exc).__name__ in lines[0], err
    assert len(_columns(out)["t"]) == 123


def test_an_option_the_estimator_cannot_run_with_gives_no_traceback(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, short_log: tuple[Path, Path]
) -> None:
    """virtual-flux with rho = 0.01 on this motor (paper 000's value for its own drive)."""
    log = tmp_path / "with_theta.csv"
    truth = dict(zip(["t", "theta", "omega"], zip(*_rows(short_log[1])[1], strict=True), strict=True))
    header, data = _rows(short_log[0])
    with open(log, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow([*header, "theta", "omega"])
        for k, row in enumerate(data[:400]):
            writer.writerow([*row, truth["theta"][k], truth["omega"][k]])
    code, _, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", "virtual-flux",
        "--set", "rho=0.01", "--out", str(tmp_path / "est.csv"),
    )  # fmt: skip
    assert code in (0, 1, 2) and "Traceback" not in err
    assert len([line for line in err.splitlines() if "error" in line]) <= 1, err
    if code == 0:
        _no_nan_marked_ok(_columns(tmp_path / "est.csv"))


class _LockPattern:
    """Reports ``locked`` from sample 10 on, lost over 50..59, reset at sample 50."""

    provides = frozenset({"theta", "omega"})

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        pass

    def step(self, meas: Measurement) -> Estimate:
        locked = meas.k >= 10 and not 50 <= meas.k < 60
        return Estimate(theta=0.0, omega=0.0, ok=meas.k != 50, info={"locked": locked, "reset": meas.k == 50})


def test_lock_loss_is_one_warning_line_with_the_times(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    short_log: tuple[Path, Path],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(offline, "make_estimator", lambda *a, **k: _LockPattern())
    log = _cut(short_log[0], tmp_path / "log.csv", 100)
    out = tmp_path / "est.csv"
    code, text, err = run_cli(
        capsys, "estimate", str(log), "--motor", str(MOTOR), "--estimator", "af-observer", "--out", str(out)
    )
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    Ts = 125e-6
    assert lines[0].startswith(f"warning: not locked before t = {10 * Ts:.6g} s")
    assert f"lost lock at t = {50 * Ts:.6g} s (regained {60 * Ts:.6g} s)" in lines[0]
    assert "1 re-acquisition" in lines[0]
    cols = _columns(out)
    assert cols["locked"][:10] == ["0"] * 10 and cols["locked"][10] == "1" and cols["locked"][55] == "0"
    assert cols["status"][50] == "flagged"
    assert "locked_fraction = 0.8" in text and "resets = 1" in text


def _readme_example() -> list[str]:
    """The ``mhe-drive estimate`` command of the README's sample-log example, as argv."""
    text = README.read_text()
    block = text.split("<!-- sample-log example -->", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    command = " ".join(line.rstrip("\\").strip() for line in block.strip().splitlines())
    argv = shlex.split(command.split("#")[0])
    assert argv[:2] == ["mhe-drive", "estimate"], argv
    return argv[1:]


def test_the_readme_example_on_the_sample_log(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Run as written (from the repository root): < 3 degrees RMS after 50 ms, no --init-from-truth
    (the whole 0.5 s log: a few seconds)."""
    argv = _readme_example()
    assert "--init-from-truth" not in argv
    monkeypatch.chdir(ROOT)
    out = tmp_path / "est.csv"
    argv[argv.index("--out") + 1] = str(out)
    code, text, err = run_cli(capsys, *argv)
    assert code == 0, err
    rms = float(text.split("theta_err_rms_deg = ")[1].split()[0])
    assert rms < 3.0, text
    assert np.isfinite(rms)

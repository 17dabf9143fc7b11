"""Results folders: refusing a foreign --out, damaged case files, the run lock, a failed start."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.cli import main
from mhe_drive.errors import ConfigError
from mhe_drive.experiments import cases, runner
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.experiments.folder import (
    LOCK_FILE,
    FolderLockedError,
    RunLock,
    atomic_write_text,
    check_output_path,
    read_lock,
    record_problem,
    seal,
)
from mhe_drive.experiments.results import ResultsDir, table_to_csv
from mhe_drive.experiments.runner import run_experiment

MODULE = "mhe_drive.experiments.foldertest_kinds"
CALLS: list[tuple[int, int]] = []


def _run(*, seed: int, b: int) -> CaseResult:
    CALLS.append((b, seed))
    rng = np.random.default_rng(seed)
    return CaseResult(metrics={"y": b + float(rng.normal()), "z": float(rng.normal())})


def _run_bad(*, seed: int, b: int) -> CaseResult:
    if b == 3:
        raise ConfigError("b = 3: found only when running")
    return _run(seed=seed, b=b)


KIND = CaseKind(run=_run, parameters={"b": Param((int,), 1, "index")}, doc="test kind")
BAD = CaseKind(run=_run_bad, parameters={"b": Param((int,), 1, "index")}, doc="fails at b=3")

TEXT = """
[experiment]
name = "folder-test"
kind = "foldertest_kinds.k"
seeds = 3
[sweep]
b = [1, 2, 3, 4]
"""


def _register(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType(MODULE)
    module.CASE_KINDS = {"k": KIND, "bad": BAD}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, MODULE, module)
    monkeypatch.setitem(cases.KIND_MODULES, "foldertest_kinds", MODULE)


@pytest.fixture(autouse=True)
def kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    _register(monkeypatch)
    CALLS.clear()


@pytest.fixture
def experiment(tmp_path: Path) -> Path:
    path = tmp_path / "exp.toml"
    path.write_text(TEXT)
    return path


def _err_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _clean_csv(tmp_path: Path) -> str:
    results, _ = run_experiment(parse_experiment(TEXT), tmp_path / "clean", progress=False)
    return table_to_csv(results.assemble_table())


# -- refusing a foreign or used --out ------------------------------------------------------


def test_run_refuses_a_non_empty_folder_that_is_not_a_results_folder(
    experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my notes")
    (out / "results.csv").write_text("my,table\n")
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report"]) == 2
    line = _err_line(capsys)
    assert str(out) in line and "--force" in line and "not a results folder" in line
    assert sorted(os.listdir(out)) == ["report.md", "results.csv"] and CALLS == []
    assert (out / "report.md").read_text() == "my notes"
    (out / "other.txt").write_text("kept")
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--force"]) == 0
    assert (out / "other.txt").read_text() == "kept"  # --force replaces the run's own files only
    assert (out / "report.md").read_text().startswith("# folder-test")
    assert not (out / LOCK_FILE).exists()


def test_run_refuses_a_results_folder_and_force_overwrites_it(
    experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    other = tmp_path / "other.toml"
    other.write_text(TEXT.replace("b = [1, 2, 3, 4]", "b = [7]"))
    assert main(["run", str(other), "--out", str(out), "--no-progress", "--no-report"]) == 0
    capsys.readouterr()
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report"]) == 2
    line = _err_line(capsys)
    assert "already holds a run" in line and "--resume" in line and "--force" in line
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report", "--force"]) == 0
    assert len(list((out / "cases").glob("*.json"))) == 12  # b=7's 3 files are gone
    assert (out / "results.csv").read_text() == _clean_csv(tmp_path)


def test_run_refuses_an_out_that_is_a_file(experiment: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "file.txt"
    out.write_text("x")
    assert main(["run", str(experiment), "--out", str(out), "--no-progress"]) == 2
    assert "is a file" in _err_line(capsys) and out.read_text() == "x"


def test_force_is_not_for_resume(experiment: Path, tmp_path: Path, capsys) -> None:
    assert main(["run", "--resume", str(tmp_path), "--force"]) == 2
    assert "--force" in _err_line(capsys)


# -- estimate never writes over its inputs --------------------------------------------------


@pytest.mark.parametrize("which", ["log", "motor", "truth", "log-symlink"])
def test_estimate_refuses_out_equal_to_an_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], which: str
) -> None:
    log, motor, truth = tmp_path / "log.csv", tmp_path / "motor.toml", tmp_path / "truth.csv"
    log.write_text("t,v_alpha,v_beta,i_a,i_b\n0,0,0,0,0\n")
    motor.write_text("n_p = 5\nR = 0.4\nL_d = 10.5e-3\nL_q = 12.9e-3\npsi_f = 0.3491\n")
    truth.write_text("t,theta,omega\n0,0,0\n")
    before = {p: p.read_bytes() for p in (log, motor, truth)}
    out = {"log": log, "motor": motor, "truth": truth, "log-symlink": tmp_path / "link.csv"}[which]
    if which == "log-symlink":
        out.symlink_to(log)
    argv = ["estimate", str(log), "--motor", str(motor), "--truth", str(truth), "--estimator", "mhe"]
    assert main([*argv, "--out", str(out)]) == 2
    line = _err_line(capsys)
    assert str(out) in line and "overwrite" in line
    assert {p: p.read_bytes() for p in before} == before


def test_check_output_path_accepts_a_new_file(tmp_path: Path) -> None:
    (tmp_path / "log.csv").write_text("t\n")
    check_output_path(tmp_path / "est.csv", {"log": tmp_path / "log.csv", "--truth": None})
    with pytest.raises(ConfigError, match="is the log file"):
        check_output_path(tmp_path / "sub" / ".." / "log.csv", {"log": tmp_path / "log.csv"})


# -- damaged case files ----------------------------------------------------------------------


def _damage(results: ResultsDir) -> dict[str, str]:
    """Damage four case files in four ways; case id -> the problem the resume must name."""
    stored = results.stored_cases()
    files = {e["case"]: results.case_file(e["key"], 1) for e in stored}
    data = files["b=1"].read_bytes()
    files["b=1"].write_bytes(data[: len(data) // 2])  # truncated
    record = json.loads(files["b=2"].read_text())
    files["b=2"].write_text(json.dumps(seal({**record, "metrics": {}})))  # valid JSON, no metrics
    record = json.loads(files["b=3"].read_text())
    record["metrics"]["y"] += 1.0  # checksum no longer matches
    files["b=3"].write_text(json.dumps(record))
    files["b=4"].unlink()
    return {"b=1": "truncated", "b=2": "no metrics", "b=3": "failing its checksum"}


def test_record_problem_names_each_kind_of_damage(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    assert record_problem(path, "k", 0) == "missing"
    good = seal({"case": "c", "key": "k", "seed": 0, "metrics": {"y": 1.5, "z": float("nan")}})
    atomic_write_text(path, json.dumps(good))
    assert record_problem(path, "k", 0) is None
    assert record_problem(path, "k", 1) == "not the case schema: holds case k seed 0, not k seed 1"
    path.write_text(json.dumps({**good, "metrics": {"y": "1.5"}}))
    assert "not a number" in str(record_problem(path, "k", 0))
    unsealed = {k: v for k, v in good.items() if k != "sha256"}
    path.write_text(json.dumps(unsealed))  # a file of a run before checksums: the schema decides
    assert record_problem(path, "k", 0) is None
    path.write_bytes(b"\xff\xfe")
    assert record_problem(path, "k", 0) == "not UTF-8 text"


def test_resume_reruns_damaged_case_files_and_names_them(
    experiment: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report"]) == 0
    problems = _damage(ResultsDir(out))
    capsys.readouterr()
    assert main(["report", str(out)]) == 0  # the report names them and does not crash
    err = capsys.readouterr().err
    for case_id, problem in problems.items():
        assert any(f"case {case_id}, seed 1" in ln and problem in ln for ln in err.splitlines()), err
    report = (out / "report.md").read_text()
    assert "## Damaged case files" in report and "failing its checksum" in report
    assert "4 (case, seed) pairs have no result" in report
    CALLS.clear()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert sorted(CALLS) == [(1, 1), (2, 1), (3, 1), (4, 1)]
    for case_id, problem in problems.items():
        assert any(f"case {case_id}, seed 1" in ln and problem in ln for ln in err.splitlines()), err
    assert "8 of 12 runs finished; running 4 (3 damaged, 1 missing)" in err
    assert (out / "results.csv").read_text() == _clean_csv(tmp_path)
    assert "Damaged" not in (out / "report.md").read_text()


def test_assemble_table_leaves_damaged_files_out(tmp_path: Path) -> None:
    results, _ = run_experiment(parse_experiment(TEXT), tmp_path / "r", progress=False)
    _damage(results)
    rows = results.assemble_table().to_pylist()
    assert len(rows) == 2 * 8 and {(r["case"], r["seed"]) for r in rows if r["seed"] == 1} == set()
    with pytest.raises(ConfigError, match="truncated"):
        key = results.stored_cases()[0]["key"]
        results.read_case(key, 1)


# -- the run lock ----------------------------------------------------------------------------


@pytest.fixture
def live_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield proc.pid
    proc.kill()
    proc.wait()


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_lock(folder: Path, pid: int, host: str | None = None) -> None:
    lock = {"pid": pid, "host": host or socket.gethostname(), "started_utc": "2026-01-01T00:00:00Z"}
    (folder / LOCK_FILE).write_text(json.dumps(lock))


def test_a_live_lock_refuses_a_second_resume(
    live_pid: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    run_experiment(parse_experiment(TEXT.replace("seeds = 3", "seeds = 1")), out, progress=False)
    (out / "cases" / os.listdir(out / "cases")[0]).unlink()
    _write_lock(out, live_pid)
    CALLS.clear()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 2
    line = _err_line(capsys)
    assert f"PID {live_pid}" in line and str(out) in line and CALLS == []
    assert read_lock(out / LOCK_FILE).pid == live_pid  # not taken from its holder
    assert main(["run", str(tmp_path / "exp.toml"), "--out", str(out)]) == 2  # a new run neither


def test_a_lock_of_another_host_is_refused(tmp_path: Path) -> None:
    tmp_path.joinpath("r").mkdir()
    _write_lock(tmp_path / "r", 1, host="elsewhere.example")
    with pytest.raises(FolderLockedError, match="PID 1 on host 'elsewhere.example'"):
        RunLock(tmp_path / "r").acquire()


def test_a_stale_lock_is_taken_over_and_released(tmp_path: Path) -> None:
    out = tmp_path / "r"
    config = parse_experiment(TEXT)
    run_experiment(config, out, progress=False)
    for path in list((out / "cases").glob("*seed2.json")):
        path.unlink()
    _write_lock(out, _dead_pid())
    (out / "cases" / ".x-seed0.json.abc.tmp").write_text('{"case"')  # left by a killed writer
    CALLS.clear()
    results, summary = run_experiment(config, out, resume=True, progress=False)
    assert summary.ran == 4 and sorted(CALLS) == [(b, 2) for b in (1, 2, 3, 4)]
    assert not (out / LOCK_FILE).exists() and not list((out / "cases").glob(".*"))


def test_lock_is_held_during_the_run_and_released_on_interrupt(tmp_path: Path) -> None:
    out = tmp_path / "r"
    seen: list[int | None] = []

    def stop(case, seed) -> None:
        holder = read_lock(out / LOCK_FILE)
        seen.append(None if holder is None else holder.pid)
        if len(seen) == 2:
            raise KeyboardInterrupt

    _, summary = run_experiment(parse_experiment(TEXT), out, progress=False, on_result=stop)
    assert summary.interrupted and seen == [os.getpid(), os.getpid()]
    assert not (out / LOCK_FILE).exists()


def test_lock_is_released_and_results_kept_when_a_case_raises_a_config_error(tmp_path: Path) -> None:
    out = tmp_path / "r"
    with pytest.raises(ConfigError, match="found only when running"):
        run_experiment(parse_experiment(TEXT.replace(".k", ".bad")), out, progress=False)
    assert len(list((out / "cases").glob("*.json"))) == 6  # b=1, b=2 finished: not undone
    assert not (out / LOCK_FILE).exists()


# -- a failed start removes what it created -------------------------------------------------


def test_jobs_0_creates_nothing_and_the_retry_works(experiment: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "new" / "r"
    assert main(["run", str(experiment), "--out", str(out), "--jobs", "0", "--no-progress"]) == 2
    assert "--jobs 0" in _err_line(capsys) and not (tmp_path / "new").exists()
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report"]) == 0


def _broken_executor(*args: object, **kwargs: object):
    raise ConfigError("--scheduler 'tcp://nowhere:1': cannot connect to a Dask scheduler")
    yield  # a generator, like the real executors


@pytest.mark.parametrize("existed", [False, True], ids=["new-folder", "existing-empty-folder"])
def test_an_error_before_the_first_case_removes_what_the_run_created(
    experiment: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys, existed: bool
) -> None:
    out = tmp_path / "parent" / "r"
    if existed:
        out.mkdir(parents=True)
    monkeypatch.setattr(runner, "_local_outcomes", _broken_executor)
    assert main(["run", str(experiment), "--out", str(out), "--no-progress"]) == 2
    assert "cannot connect" in _err_line(capsys)
    assert (out.is_dir() and os.listdir(out) == []) if existed else not (tmp_path / "parent").exists()
    monkeypatch.undo()
    _register(monkeypatch)
    assert main(["run", str(experiment), "--out", str(out), "--no-progress", "--no-report"]) == 0


def test_a_failed_start_in_a_forced_folder_keeps_the_users_files(
    experiment: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    out = tmp_path / "r"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    monkeypatch.setattr(runner, "_local_outcomes", _broken_executor)
    assert main(["run", str(experiment), "--out", str(out), "--force", "--no-progress"]) == 2
    assert os.listdir(out) == ["notes.txt"] and (out / "notes.txt").read_text() == "mine"


def test_a_bad_dask_scheduler_removes_the_folder(experiment: Path, tmp_path: Path, capsys) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "r"
    argv = ["run", str(experiment), "--out", str(out), "--no-progress", "--executor", "dask"]
    assert main([*argv, "--scheduler", "not-an-address"]) == 2
    assert "--scheduler" in _err_line(capsys) and not out.exists()

"""kill -9 while a case file is half written: the folder holds no partial case file, the lock
of the dead run is taken over, and ``--resume`` finishes with the table of a clean run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mhe_drive.experiments.folder import LOCK_FILE, read_lock

EXPERIMENT = """
[experiment]
name = "kill-test"
kind = "killtest_kinds.k"
seeds = 3
[sweep]
b = [1, 2, 3, 4]
"""

# The console script with a fast, deterministic case kind. With PAUSE_AT = n, the n-th case
# file's temporary file is cut to half its bytes just before its fsync and the process waits
# there (touching READY) to be killed: a kill in the middle of writing that file.
DRIVER = """
import os, sys, time, types
from pathlib import Path
import numpy as np
from mhe_drive.experiments import cases
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param

def run(*, seed, b):
    rng = np.random.default_rng(seed)
    return CaseResult(metrics={"y": b + float(rng.normal()), "z": float(rng.normal())})

module = types.ModuleType("killtest_kinds")
module.CASE_KINDS = {"k": CaseKind(run=run, parameters={"b": Param((int,), 1, "b")}, doc="")}
sys.modules["killtest_kinds"] = module
cases.KIND_MODULES["killtest_kinds"] = "killtest_kinds"

pause_at = int(os.environ.get("PAUSE_AT", "0"))
written = 0
real_fsync = os.fsync

def fsync(fd):
    global written
    name = os.readlink(f"/proc/self/fd/{fd}")
    if "/cases/" in name and name.endswith(".tmp"):
        written += 1
        if written == pause_at:
            os.ftruncate(fd, os.fstat(fd).st_size // 2)
            Path(os.environ["READY"]).write_text(name)
            time.sleep(600)
    real_fsync(fd)

os.fsync = fsync
from mhe_drive.cli import main
sys.exit(main(sys.argv[1:]))
"""

pytestmark = pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")


def _driver(tmp_path: Path, *args: str, pause_at: int = 0) -> subprocess.Popen[str]:
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    env = {**os.environ, "PAUSE_AT": str(pause_at), "READY": str(tmp_path / "ready")}
    return subprocess.Popen(
        [sys.executable, str(script), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_kill_9_during_a_case_file_write_then_resume_equals_a_clean_run(tmp_path: Path) -> None:
    exp = tmp_path / "exp.toml"
    exp.write_text(EXPERIMENT)
    clean = _driver(
        tmp_path, "run", str(exp), "--out", str(tmp_path / "clean"), "--no-progress", "--no-report"
    )
    assert clean.wait(timeout=300) == 0, clean.communicate()[1]

    out = tmp_path / "killed"
    proc = _driver(tmp_path, "run", str(exp), "--out", str(out), "--no-progress", "--no-report", pause_at=6)
    deadline = time.monotonic() + 300
    while not (tmp_path / "ready").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert (tmp_path / "ready").exists(), proc.communicate()[1]
    half_written = Path((tmp_path / "ready").read_text())
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    proc.communicate()

    finished = sorted((out / "cases").glob("*.json"))
    assert len(finished) == 5  # the 6th never reached its name
    assert half_written.exists() and half_written.name.startswith(".")
    for path in finished:
        assert set(json.loads(path.read_text())) == {"case", "key", "seed", "metrics", "sha256"}
    holder = read_lock(out / LOCK_FILE)
    assert holder is not None and holder.pid == proc.pid  # the dead run's lock is still there

    resume = _driver(tmp_path, "run", "--resume", str(out), "--no-progress", "--no-report")
    _, err = resume.communicate(timeout=300)
    assert resume.returncode == 0, err
    assert "5 of 12 runs finished; running 7 (0 damaged, 7 missing)" in err
    assert (out / "results.csv").read_bytes() == (tmp_path / "clean" / "results.csv").read_bytes()
    assert not (out / LOCK_FILE).exists() and not half_written.exists()
    assert len(list((out / "cases").glob("*.json"))) == 12

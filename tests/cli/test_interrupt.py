"""Interrupt a sweep (SIGINT, SIGKILL) mid-way, resume it, and get the uninterrupted run's table."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mhe_drive.cli import main

SCRIPT = str(Path(sys.executable).with_name("mhe-drive"))
TASKS = 15
# wall-clock metrics are left out so that two runs give byte-identical tables
EXPERIMENT = """
[experiment]
name = "interrupt-test"
kind = "simulation.open_loop"
seeds = 3
metrics = ["theta_err_rms_deg", "theta_err_max_deg", "omega_err_rms", "i_err_rms", "iterations_mean"]
[parameters]
profile = "andersson2018-torque-step"
duration = 0.2
estimator = "mhe"
estimator_options = { N = 2 }
[sweep]
"estimator_errors.L_q" = [0.8, 0.9, 1.0, 1.1, 1.2]
"""


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=cwd)


def _finished(out: Path) -> list[Path]:
    folder = out / "cases"
    return sorted(folder.glob("*.json")) if folder.is_dir() else []


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt(exp: Path, out: Path, sig: signal.Signals, after: int) -> tuple[int, str]:
    proc = subprocess.Popen(
        [SCRIPT, "run", str(exp), "--out", str(out), "--no-report", "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=exp.parent,
        # as a foreground run at a terminal: a test runner started in the background by a
        # non-interactive shell has SIGINT ignored, and the child would inherit that
        preexec_fn=_default_sigint,
    )
    deadline = time.monotonic() + 300
    while len(_finished(out)) < after and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes]:
    folder = tmp_path_factory.mktemp("interrupt")
    exp = folder / "sweep.toml"
    exp.write_text(EXPERIMENT)
    # the uninterrupted run, in this process (the interrupted ones run as the console script)
    assert main(["run", str(exp), "--out", str(folder / "full"), "--no-report", "--no-progress"]) == 0
    return exp, (folder / "full" / "results.csv").read_bytes()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_interrupted_sweep_resumes_to_the_same_table(
    reference: tuple[Path, bytes], sig: signal.Signals
) -> None:
    exp, full_csv = reference
    out = exp.parent / f"part-{sig.name}"
    code, err = _interrupt(exp, out, sig, after=2)
    kept = _finished(out)
    assert 2 <= len(kept) < TASKS, "the run must be stopped mid-way"
    if sig == signal.SIGINT:
        assert code == 130 and "interrupted" in err and f"mhe-drive run --resume {out}" in err
    else:
        assert code == -signal.SIGKILL
    for path in kept:  # every kept case file is whole
        assert set(json.loads(path.read_text())) == {"case", "key", "seed", "metrics", "sha256"}
    before = {p.name: p.read_bytes() for p in kept}
    proc = _run("run", "--resume", str(out), "--no-report", cwd=exp.parent)
    assert proc.returncode == 0, proc.stderr
    assert f"{TASKS} of {TASKS} runs finished ({TASKS - len(kept)} now)" in proc.stdout
    assert (out / "results.csv").read_bytes() == full_csv
    assert {p.name: p.read_bytes() for p in kept} == before  # finished cases were not run again

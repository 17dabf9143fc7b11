"""The scripts of ``examples/`` run and say what they claim (short forms of each)."""

from __future__ import annotations

import runpy
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mhe_drive.logs import read_log

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def script_main(name: str) -> Callable[..., Any]:
    """The ``main(argv)`` of ``examples/<name>.py``, loaded without running it."""
    return runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name=f"example_{name}")["main"]


def test_estimate_log_tracks_the_true_angle(tmp_path: Path) -> None:
    error = script_main("estimate_log")([str(tmp_path), "--samples", "800"])
    rows = (tmp_path / "estimates.csv").read_text().splitlines()
    assert rows[0] == "t,theta_hat,omega_hat" and len(rows) == 801
    assert error < 3.0  # deg, from no knowledge of the angle, after 50 ms


def test_compare_backends_gives_the_same_estimates(tmp_path: Path) -> None:
    rows = script_main("compare_backends")([str(tmp_path), "--samples", "300"])
    assert [r["solver"] for r in rows] == ["kkt-riccati", "osqp"]
    assert rows[1]["max_diff_to_first_deg"] < 1e-3  # one QP per sample, two solvers
    assert rows[0]["theta_err_rms_deg"] == pytest.approx(rows[1]["theta_err_rms_deg"], abs=1e-3)
    assert (tmp_path / "backends.csv").read_text().startswith("solver,theta_err_rms_deg")


def test_closed_loop_draws_the_run_and_writes_its_log(tmp_path: Path) -> None:
    error = script_main("closed_loop")([str(tmp_path), "--duration", "0.02"])
    assert (tmp_path / "closed_loop.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    log = read_log(tmp_path / "closed_loop.csv")
    assert len(log) == 160 and log.theta is not None  # 0.02 s at 8 kHz, with the encoder
    assert error < 5.0  # deg: the MHE keeps the loop it feeds


def test_qp_solvers_agree_with_clarabel(tmp_path: Path) -> None:
    solutions = script_main("qp_solvers")([str(tmp_path), "--N", "4"])
    reference = solutions["clarabel"]
    bound = np.isclose(np.abs(reference.x), 1.0, atol=1e-6) | np.isclose(np.abs(reference.x), 0.5, atol=1e-6)
    assert bound.any()  # some state (|x| <= 1) or noise (|w| <= 0.5) bound binds
    solved = {name: sol for name, sol in solutions.items() if sol.status.name == "SOLVED"}
    assert {"clarabel", "osqp", "kkt", "kkt-riccati"} <= set(solved)
    for name, sol in solved.items():
        np.testing.assert_allclose(sol.x, reference.x, atol=1e-4, err_msg=name)
        assert sol.objective == pytest.approx(reference.objective, rel=1e-6), name


def test_an_example_runs_as_a_script(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / "qp_solvers.py"), str(tmp_path), "--N", "2"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert "clarabel" in out.stdout and (tmp_path / "qp_solvers.csv").is_file()


def test_the_readme_python_api_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's Python API block as written, the sample files by their absolute path, in a
    scratch folder (it writes ``run.csv``)."""
    readme = (EXAMPLES.parent / "README.md").read_text()
    block = readme.split("<!-- python-api example -->", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    code = block.replace('"examples/', f'"{EXAMPLES}/')
    namespace: dict[str, Any] = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102
    assert len(namespace["estimates"]) == 4000
    assert np.isfinite(namespace["estimates"][-1].theta)
    assert len(read_log(tmp_path / "run.csv")) == 400  # 0.05 s at 8 kHz


def test_paper000_ripple_replay_is_the_closed_loop_run() -> None:
    """The open-loop replay through the switching inverter gives the closed loop's samples, and
    the current between them carries the carrier's ripple: its RMS about the held samples is of
    the order of the triangle's, ``V_dc T_sw / (8 L)`` peak-to-peak over ``2 sqrt(3)`` per phase
    (0.107 A at 700 V, 50 us, 11.7 mH), not the zero of a current that only moves at the samples."""
    measure = runpy.run_path(str(EXAMPLES / "paper000_ripple_between_samples.py"), run_name="ex")["measure"]
    carrier = {"model": "switching", "T_sw": 50e-6, "update": "single"}
    m = measure(carrier, "nominal", 10.0, settle=0.01, window=0.005)
    assert m["replay_mismatch"] < 1e-9
    assert 0.3 * 0.107 < m["between"] < 3.0 * 0.107

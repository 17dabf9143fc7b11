"""Memory limits checked before anything runs: horizons, FIR windows, sweep sizes; and --solver
against --set solver."""

from __future__ import annotations

import sys
import tracemalloc
import types
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.cli import main
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.registry import make_estimator
from mhe_drive.experiments import cases
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.limits import GB, LimitError, Limits, check_estimator, direct_memory, mhe_memory

MOTOR = "n_p = 5\nR = 0.4\nL_d = 10.5e-3\nL_q = 12.9e-3\npsi_f = 0.3491\n"
HUGE = 10**12  # far above any machine: the old code fails at once (MemoryError), it is never run


@pytest.fixture
def inputs(tmp_path: Path) -> tuple[Path, Path]:
    (tmp_path / "motor.toml").write_text(MOTOR)
    return tmp_path / "absent_log.csv", tmp_path / "motor.toml"


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize(
    ("estimator", "option", "gb"),
    [("mhe", f"N={HUGE}", 16e6), ("direct", f"fir_N={HUGE}", 400e3), ("mhe", "N=1000000000", 16e3)],
)
def test_estimate_refuses_a_horizon_above_the_limit_before_reading_the_log(
    inputs: tuple[Path, Path], capsys: pytest.CaptureFixture[str], estimator: str, option: str, gb: float
) -> None:
    log, motor = inputs
    argv = ["estimate", str(log), "--motor", str(motor), "--estimator", estimator, "--set", option]
    assert main([*argv, "--out", str(log.with_name("est.csv"))]) == 2
    line = _one_line(capsys)
    key, value = option.split("=")
    assert f"{key} = {value}" in line and f"{gb:.3g} GB" in line
    assert "--max-memory" in line and "--no-limits" in line


def test_max_memory_lowers_the_limit_and_no_limits_lifts_it(
    inputs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    log, motor = inputs
    argv = ["estimate", str(log), "--motor", str(motor), "--estimator", "mhe", "--set", "N=100000"]
    out = ["--out", str(log.with_name("est.csv"))]
    assert main([*argv, *out, "--max-memory", "1"]) == 2
    assert "1.6 GB of memory, above the limit of 1 GB" in _one_line(capsys)
    assert main([*argv, *out, "--no-limits"]) == 2  # past the check: now the missing log is the error
    assert "absent_log.csv" in _one_line(capsys)
    assert main([*argv, *out, "--max-memory", "-1"]) == 2
    assert "--max-memory -1.0: expected a number of GB > 0" in _one_line(capsys)


def test_solver_and_set_solver_must_agree(
    inputs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    log, motor = inputs
    argv = [
        "estimate",
        str(log),
        "--motor",
        str(motor),
        "--estimator",
        "mhe",
        "--out",
        str(log.with_name("e.csv")),
    ]
    assert main([*argv, "--set", "solver='osqp'", "--solver", "clarabel"]) == 2
    line = _one_line(capsys)
    assert "--solver 'clarabel'" in line and "solver='osqp'" in line
    assert main([*argv, "--set", "solver=osqp", "--solver", "osqp"]) == 2  # agree: the log is next
    assert "absent_log.csv" in _one_line(capsys)


def test_limits_default_is_half_the_physical_memory() -> None:
    limits = Limits.default()
    assert limits.max_memory is not None and 0 < limits.max_memory < 1e15
    Limits(None).check(1e30, "anything")  # --no-limits
    with pytest.raises(LimitError, match="x needs about 2 GB of memory, above the limit of 1 GB"):
        Limits(1 * GB).check(2 * GB, "x")


def test_dense_backends_grow_with_the_square_of_the_horizon() -> None:
    sparse = [mhe_memory(N, "osqp") for N in (999, 1999)]
    dense = [mhe_memory(N, "qpsolvers:quadprog") for N in (999, 1999)]
    assert sparse[1] / sparse[0] == pytest.approx(2.0)
    assert dense[1] / dense[0] == pytest.approx(4.0, rel=0.01)
    with pytest.raises(LimitError, match="solver qpsolvers:quadprog"):
        check_estimator("mhe", {"N": 20000, "solver": "qpsolvers:quadprog"}, Limits.default())


def _traced_peak(build) -> int:
    build()  # once before tracing: compiled kernels and caches are not the estimator's memory
    tracemalloc.start()
    try:
        build()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_estimates_bound_the_memory_the_estimators_allocate() -> None:
    drive = drive_parameters("andersson2018")
    N, fir_N = 5000, 50000
    peak_mhe = _traced_peak(lambda: make_estimator("mhe", drive.motor, drive.Ts, N=N))
    peak_direct = _traced_peak(lambda: make_estimator("direct", drive.motor, drive.Ts, fir_N=fir_N))
    assert peak_mhe < mhe_memory(N, "kkt-riccati") < 100 * peak_mhe
    assert peak_direct < direct_memory(fir_N) < 10 * peak_direct


# -- sweeps ----------------------------------------------------------------------------------

MODULE = "mhe_drive.experiments.limittest_kinds"
VALIDATED: list[int] = []


def _check(params: dict) -> None:
    VALIDATED.append(params["b"])


KIND = CaseKind(
    run=lambda *, seed, b: CaseResult(metrics={"y": float(b)}),
    parameters={"b": Param((int,), 1, "index")},
    doc="test kind",
    check=_check,
)


@pytest.fixture(autouse=True)
def kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType(MODULE)
    module.CASE_KINDS = {"k": KIND}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, MODULE, module)
    monkeypatch.setitem(cases.KIND_MODULES, "limittest_kinds", MODULE)
    VALIDATED.clear()


def _sweep(n_cases: int, seeds: int) -> str:
    values = ", ".join(str(b) for b in range(n_cases))
    return (
        f'[experiment]\nname = "big"\nkind = "limittest_kinds.k"\nseeds = {seeds}\n[sweep]\nb = [{values}]\n'
    )


def test_a_sweep_too_large_is_refused_before_any_case_is_built(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = tmp_path / "big.toml"
    exp.write_text(_sweep(1000, 100000))
    assert main(["run", str(exp), "--check"]) == 2
    line = _one_line(capsys)
    assert "1000 cases x 100000 seeds = 100000000 runs needs about 200 GB" in line and "--no-limits" in line
    assert VALIDATED == []  # counted from the axis lengths, no case built
    assert main(["run", str(exp), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert not (tmp_path / "r").exists()


def test_a_sweep_within_the_limit_expands(capsys: pytest.CaptureFixture[str]) -> None:
    config = parse_experiment(_sweep(10, 100))
    assert len(config.expand()) == 10 and sorted(VALIDATED) == list(range(10))
    with pytest.raises(LimitError, match="10 cases x 100 seeds"):
        config.expand(Limits(1e5))


def test_a_case_estimator_above_the_limit_is_refused_naming_the_case(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = f"""
[experiment]
name = "horizon"
kind = "simulation.open_loop"
seeds = 1
[parameters]
profile = "andersson2018-torque-step"
duration = 0.01
estimator = "mhe"
[sweep]
"estimator_options.N" = [2, {HUGE}]
"""
    exp = tmp_path / "h.toml"
    exp.write_text(text)
    assert main(["run", str(exp), "--check"]) == 2
    line = _one_line(capsys)
    assert f"mhe option N = {HUGE}" in line and f"(case estimator_options.N={HUGE})" in line
    with pytest.raises(ConfigError, match="GB of memory"):
        parse_experiment(text).expand()
    assert np.isfinite(mhe_memory(HUGE, "kkt-riccati"))


EST = CaseKind(
    run=lambda *, seed, estimator, estimator_options: CaseResult(metrics={"y": 1.0}),
    parameters={
        "estimator": Param((str,), "mhe", "name"),
        "estimator_options": Param((dict,), {}, "options"),
    },
    doc="test kind with an estimator",
)


def test_local_jobs_multiply_the_estimator_memory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mhe_drive.experiments.runner import run_experiment

    monkeypatch.setitem(sys.modules[MODULE].CASE_KINDS, "est", EST)
    text = '[experiment]\nname = "j"\nkind = "limittest_kinds.est"\nseeds = 4\n'
    text += '[parameters]\nestimator = "mhe"\nestimator_options = { N = 99999 }\n'  # 1.6 GB each
    limits = Limits(2.5 * GB)
    with pytest.raises(
        LimitError, match=r"N = 99999 .*, 2 at once needs about 3.2 GB.*\(--jobs 2, case base\)"
    ):
        run_experiment(parse_experiment(text), tmp_path / "r", limits=limits, jobs=2, progress=False)
    assert not (tmp_path / "r").exists()
    _, summary = run_experiment(parse_experiment(text), tmp_path / "r", limits=limits, progress=False)
    assert summary.done == 4

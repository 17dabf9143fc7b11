"""The runner: tables in case/seed order, atomic per-case files, resume, failures, parallel runs."""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys
import types
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.experiments import cases
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param, is_timing_metric
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.experiments.figures import FigureInput, new_figure, save_png, slug
from mhe_drive.experiments.report import build_report
from mhe_drive.experiments.results import ResultsDir, table_to_csv
from mhe_drive.experiments.runner import run_experiment

MODULE = "mhe_drive.experiments.runnertest_kinds"
CALLS: list[tuple[int, int]] = []


def _run(*, seed: int, a: float, b: int, fail_on: int) -> CaseResult:
    CALLS.append((b, seed))
    if b == fail_on:
        raise RuntimeError(f"case b={b} is broken")
    if b < 0:
        raise ConfigError(f"b = {b}: found only when running")
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=50)
    t = np.arange(50) * 1e-3
    return CaseResult(
        metrics={"y": a * b + float(noise.mean()), "y_max": float(noise.max()), "solve_time_median_us": 1.0},
        series={"t": t, "theta_err_deg": noise, "solve_time": np.full(50, 1e-6), "active_bound": noise > 1},
    )


KIND = CaseKind(
    run=_run,
    parameters={
        "a": Param((float,), 1.0, "gain"),
        "b": Param((int,), 1, "index"),
        "fail_on": Param((int,), -99, "b value whose case raises"),
    },
    doc="test kind",
)

TEXT = """
[experiment]
name = "runner-test"
kind = "runnertest_kinds.k"
seeds = 3
[parameters]
a = 0.5
[sweep]
b = [1, 2, 3, 4]
"""


@pytest.fixture(autouse=True)
def kinds(monkeypatch: pytest.MonkeyPatch) -> None:
    module = types.ModuleType(MODULE)
    module.CASE_KINDS = {"k": KIND}  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, MODULE, module)
    monkeypatch.setitem(cases.KIND_MODULES, "runnertest_kinds", MODULE)
    CALLS.clear()


def test_table_is_long_format_in_case_then_seed_order(tmp_path: Path) -> None:
    config = parse_experiment(TEXT)
    results, summary = run_experiment(config, tmp_path / "r", progress=False)
    assert (summary.total, summary.done, summary.ran, summary.failed) == (12, 12, 12, [])
    table = results.assemble_table()
    assert table.column_names == ["case", "b", "a", "seed", "metric", "value"]
    rows = table.to_pylist()
    assert len(rows) == 4 * 3 * 3
    assert [(r["case"], r["seed"], r["metric"]) for r in rows[:4]] == [
        ("b=1", 0, "y"),
        ("b=1", 0, "y_max"),
        ("b=1", 0, "solve_time_median_us"),
        ("b=1", 1, "y"),
    ]
    # each value is what the kind computes from the case's parameters and seed
    expected = 0.5 * 3 + float(np.random.default_rng(2).normal(size=50).mean())
    assert [r["value"] for r in rows if r["case"] == "b=3" and r["seed"] == 2 and r["metric"] == "y"] == [
        expected
    ]
    results.write_table(table)
    assert pq.read_table(results.path / "results.parquet").equals(table)
    csv_rows = (results.path / "results.csv").read_text().splitlines()
    assert csv_rows[0] == "case,b,a,seed,metric,unit,value" and len(csv_rows) == 37  # unit of y, z: unknown
    assert float(csv_rows[1].split(",")[-1]) == rows[0]["value"]  # CSV floats read back exactly
    # series kept for each case's first seed only (figures); metadata is host-independent
    assert sorted(p.name.split("-")[1] for p in (results.path / "series").iterdir()) == ["seed0.npz"] * 4
    meta = json.loads((results.path / "metadata.json").read_text())
    assert meta["seeds"] == [0, 1, 2] and meta["versions"]["numpy"] == np.__version__
    assert str(tmp_path) not in (results.path / "metadata.json").read_text()


def test_interrupted_run_resumes_to_the_same_table(tmp_path: Path) -> None:
    config = parse_experiment(TEXT)
    full, _ = run_experiment(config, tmp_path / "full", progress=False)
    CALLS.clear()

    def stop_after_five(case, seed) -> None:
        if len(CALLS) == 5:
            raise KeyboardInterrupt

    part, summary = run_experiment(config, tmp_path / "part", progress=False, on_result=stop_after_five)
    assert summary.interrupted and summary.done == 5
    assert len(list((tmp_path / "part" / "cases").glob("*.json"))) == 5
    CALLS.clear()
    resumed, summary = run_experiment(config, tmp_path / "part", resume=True, progress=False)
    assert len(CALLS) == 7 and summary.ran == 7 and summary.done == 12
    assert resumed.assemble_table().equals(full.assemble_table())
    assert table_to_csv(resumed.assemble_table()) == table_to_csv(full.assemble_table())


def test_resume_refuses_another_configuration(tmp_path: Path) -> None:
    run_experiment(parse_experiment(TEXT), tmp_path / "r", progress=False)
    other = parse_experiment(TEXT.replace("a = 0.5", "a = 0.7"))
    with pytest.raises(ConfigError, match="holds a different configuration"):
        run_experiment(other, tmp_path / "r", resume=True, progress=False)
    with pytest.raises(ConfigError, match="already holds a run"):
        run_experiment(other, tmp_path / "r", progress=False)


def test_a_failing_case_is_recorded_and_retried_on_resume(tmp_path: Path) -> None:
    config = parse_experiment(TEXT.replace("a = 0.5", "a = 0.5\nfail_on = 2"))
    results, summary = run_experiment(config, tmp_path / "r", progress=False)
    assert summary.done == 9 and [(c, s) for c, s, _ in summary.failed] == [
        ("b=2", 0),
        ("b=2", 1),
        ("b=2", 2),
    ]
    assert "RuntimeError: case b=2 is broken" in summary.failed[0][2].read_text()
    report = build_report(results).path.read_text()
    assert "## Failed cases" in report and "## Not finished" in report
    assert {r["case"] for r in results.assemble_table().to_pylist()} == {"b=1", "b=3", "b=4"}
    CALLS.clear()
    _, summary = run_experiment(config, tmp_path / "r", resume=True, progress=False)
    assert sorted(CALLS) == [(2, 0), (2, 1), (2, 2)] and len(summary.failed) == 3


def test_config_error_found_while_running_stops_the_run(tmp_path: Path) -> None:
    config = parse_experiment(TEXT.replace("b = [1, 2, 3, 4]", "b = [1, -1, 2]"))
    with pytest.raises(ConfigError, match=r"b = -1: found only when running \(case b=-1, seed 0\)"):
        run_experiment(config, tmp_path / "r", progress=False)
    assert len(list((tmp_path / "r" / "cases").glob("*.json"))) == 3  # b=1's seeds are kept


def test_metrics_selection_and_report(tmp_path: Path) -> None:
    config = parse_experiment(TEXT.replace("seeds = 3", 'seeds = [4, 9]\nmetrics = ["y"]'))
    results, _ = run_experiment(config, tmp_path / "r", progress=False, save_series=True)
    table = results.assemble_table()
    assert set(table.column("metric").to_pylist()) == {"y"}
    assert len(list((results.path / "series").glob("*.npz"))) == 8
    outcome = build_report(results)
    text = outcome.path.read_text()
    assert "| b=1 |" in text and "(n=2)" in text
    names = {p.name for _, p in outcome.figures.figures}
    assert {"metrics.png", "errors_time.png", "solve_time.png", "constraint_activity.png"} <= names
    assert all((results.path / p).is_file() for _, p in outcome.figures.figures)


SEEN: list[FigureInput] = []


def _figure_b(data: FigureInput) -> list[Path]:
    SEEN.append(data)
    fig, _ = new_figure(1)
    return [save_png(fig, data.out_dir, "b_" + slug("b=1,x"))]


def _broken_figure(data: FigureInput) -> list[Path]:
    raise ValueError("nothing to draw")


def test_the_kind_draws_its_own_figures_and_a_broken_one_is_recorded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    kinds = {"k": KIND, "f": dataclasses.replace(KIND, figures=(_figure_b, _broken_figure))}
    monkeypatch.setattr(sys.modules[MODULE], "CASE_KINDS", kinds)
    SEEN.clear()
    plain, _ = run_experiment(parse_experiment(TEXT), tmp_path / "plain", progress=False)
    assert not build_report(plain).figures.failures and not SEEN  # kind "k" has no figures
    results, _ = run_experiment(
        parse_experiment(TEXT.replace('"runnertest_kinds.k"', '"runnertest_kinds.f"')),
        tmp_path / "r",
        progress=False,
    )
    outcome = build_report(results)
    assert ("b b 1 x", Path("figures/b_b_1_x.png")) in outcome.figures.figures  # titled by its file
    assert outcome.figures.captions["b b 1 x"] == "b"  # no docstring: the function's name
    assert outcome.figures.failures == [("_broken_figure", "ValueError: nothing to draw")]
    assert "_broken_figure: ValueError: nothing to draw" in outcome.path.read_text()
    (data,) = SEEN
    assert set(data.table["case"]) == {"b=1", "b=2", "b=3", "b=4"}
    assert data.params["b=3"] == {"a": 0.5, "b": 3, "fail_on": -99}
    assert set(data.series) == {"b=1", "b=2", "b=3", "b=4"} and "theta_err_deg" in data.series["b=1"]


def test_case_params_of_a_folder_written_without_them(tmp_path: Path) -> None:
    results, _ = run_experiment(parse_experiment(TEXT), tmp_path / "r", progress=False)
    stored = results.case_params()
    assert stored["b=2"] == {"a": 0.5, "b": 2, "fail_on": -99}
    payload = json.loads(results.config_file.read_text())
    for entry in payload["cases"]:
        del entry["params"]
    results.config_file.write_text(json.dumps(payload))
    assert results.case_params() == stored


def test_results_dir_reopens_and_rejects_non_results(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is not a results folder"):
        ResultsDir(tmp_path).load_config()


def test_timing_metric_names() -> None:
    assert is_timing_metric("solve_time_median_us") and is_timing_metric("turnaround_p95_us")
    assert not is_timing_metric("theta_err_rms_deg")


# -- parallel execution: local processes and a Dask cluster give the serial run's table ---------

PARALLEL = """
[experiment]
name = "parallel-test"
kind = "simulation.open_loop"
seeds = 2
metrics = ["theta_err_rms_deg", "omega_err_rms", "i_err_rms", "iterations_mean", "flagged_fraction"]
[parameters]
profile = "andersson2018-torque-step"
duration = 0.05
estimator = "mhe"
estimator_options = { N = 2 }
[sweep]
"estimator_errors.R" = [0.5, 1.0, 1.5]
"""


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory: pytest.TempPathFactory):
    results, summary = run_experiment(
        parse_experiment(PARALLEL), tmp_path_factory.mktemp("serial") / "r", progress=False
    )
    assert summary.done == 6 and not summary.failed
    return results.assemble_table()


def test_two_local_jobs_give_the_serial_table(serial_table, tmp_path: Path) -> None:
    results, summary = run_experiment(parse_experiment(PARALLEL), tmp_path / "r", progress=False, jobs=2)
    assert summary.done == 6 and not summary.failed
    assert results.assemble_table().equals(serial_table)


def test_dask_local_cluster_gives_the_serial_table(serial_table, tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster:
        results, summary = run_experiment(
            parse_experiment(PARALLEL),
            tmp_path / "r",
            progress=False,
            executor="dask",
            scheduler=cluster.scheduler_address,
        )
    assert summary.done == 6 and not summary.failed
    assert results.assemble_table().equals(serial_table)
    assert table_to_csv(results.assemble_table()) == table_to_csv(serial_table)


def test_dask_warm_plugin_runs_once_per_worker_over_runs() -> None:
    """Registering the runner's plugin again (the next run on the same cluster) does not run
    its setup again on the workers: it is idempotent."""
    distributed = pytest.importorskip("distributed")
    from mhe_drive.experiments._dask_plugin import WarmKernels

    class Counting(WarmKernels):
        def setup(self, worker) -> None:  # type: ignore[no-untyped-def]
            worker.warm_setups = getattr(worker, "warm_setups", 0) + 1

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None, processes=True
    ) as cluster, distributed.Client(cluster) as client:
        for _ in range(3):
            client.register_plugin(Counting([("af-observer", {})]))
        counts = client.run(lambda dask_worker: dask_worker.warm_setups)
    assert sorted(counts.values()) == [1, 1]


def test_dask_without_a_reachable_scheduler_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs --scheduler"):
        run_experiment(parse_experiment(TEXT), tmp_path / "a", progress=False, executor="dask")


# -- the generic simulation kinds ------------------------------------------------------------


def test_simulation_metrics_are_those_of_the_simulated_run() -> None:
    from mhe_drive.drive.profiles import get_profile
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.estimators.registry import make_estimator
    from mhe_drive.experiments.cases import find_case_kind
    from mhe_drive.simulate import simulate

    kind = find_case_kind("simulation.open_loop")
    params = kind.validate(
        {"profile": "andersson2018-torque-step", "duration": 0.03, "estimator": "af-observer", "skip": 0.01}
    )
    result = kind.run(seed=4, **params)
    drive = drive_parameters("andersson2018")
    est = make_estimator("af-observer", drive.motor, drive.Ts)
    sim = simulate(drive, get_profile("andersson2018-torque-step"), duration=0.03, estimator=est, seed=4)
    keep = sim.t >= 0.01
    err = np.degrees(np.angle(np.exp(1j * (sim.theta_hat - sim.theta))))[keep]
    assert result.metrics["theta_err_rms_deg"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    assert result.metrics["theta_err_max_deg"] == pytest.approx(np.max(np.abs(err)), rel=1e-12)
    w_err = (sim.omega_hat - sim.omega)[keep]
    assert result.metrics["omega_err_rms"] == pytest.approx(np.sqrt(np.mean(w_err**2)), rel=1e-12)
    assert "i_err_rms" not in result.metrics  # the observer gives no currents
    assert result.metrics["flagged_fraction"] == 0.0
    # the observer has no solver: its solver time and iterations are not reported (NaN), not 0
    assert np.isnan(result.metrics["solve_time_median_us"]) and np.isnan(result.metrics["iterations_mean"])
    assert result.metrics["turnaround_median_us"] > 0.0
    assert result.series["theta_err_deg"].shape == sim.t.shape


def test_simulation_reports_constraint_activity_of_the_mhe() -> None:
    from mhe_drive.experiments.cases import find_case_kind

    kind = find_case_kind("simulation.open_loop")
    params = kind.validate(
        {
            "profile": "andersson2018-torque-step",
            "duration": 0.15,
            "estimator": "mhe",
            "estimator_options": {"N": 2, "activity": True, "i_max": 60.0},
        }
    )
    result = kind.run(seed=0, **params)
    # the 65 Nm step at 0.1 s needs about 150 A: the 60 A current bound is active after it only
    active_x = result.series["active_x"]
    t = result.series["t"]
    assert not active_x[t < 0.09].any() and active_x[t > 0.11].mean() > 0.5
    assert result.metrics["active_fraction_x"] == pytest.approx(active_x.mean())


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"estimator": "af-observer", "solver": "osqp"}, "estimator 'af-observer' solves no QP"),
        ({"estimator": "af-observer", "feedback": "current"}, r"feedback = 'current' needs \['i_ab'\]"),
        ({"estimator": "none"}, "closed_loop needs an estimator"),
        ({"plant": {"sensors": {"phases": [0]}}}, "sensor current feedback needs two phases"),
        ({"plant": {"inverter": {"V_dc": -1.0}}}, "V_dc must be a finite number > 0"),
        ({"plant": {"inverter": {"adc_delay": -1e-6}}}, "adc_delay must be a finite number >= 0"),
        ({"plant": {"inverter": {"adc_delay": 1e-3}}}, r"adc_delay must be < Ts = 0.000125 s, got 0.001"),
        ({"plant": {"inverter": {"integrator": "euler"}}}, "integrator must be one of"),
        ({"plant": {"invertor": {}}}, r"unknown key 'plant.invertor'; allowed: \['Ts', 'ideal'"),
        ({"plant": {"sensors": {"noise_std": "big"}}}, "plant.sensors.noise_std = 'big': expected a number"),
        ({"motor": {"L_q": 0}}, "L_q must be a finite number > 0"),
        ({"estimator_errors": {"J_m": 2.0}}, r"unknown key 'estimator_errors.J_m'"),
        ({"estimator": "mhe", "estimator_options": {"N": "three"}}, "estimator_options|N"),
        ({"duration": 0.01, "skip": 0.02}, "skip = 0.02: must be < the run's duration"),
        ({"profile": "nope"}, r"profile = 'nope': allowed values are \["),
    ],
)
def test_simulation_kind_validation(params: dict, message: str) -> None:
    from mhe_drive.experiments.cases import find_case_kind

    with pytest.raises(ConfigError, match=message):
        find_case_kind("simulation.closed_loop").validate(params)


def test_every_kind_is_found_through_the_one_table() -> None:
    from mhe_drive.experiments.cases import KIND_MODULES, all_case_kinds, find_case_kind, kind_module

    kinds = all_case_kinds()
    assert {"simulation.closed_loop", "simulation.open_loop"} <= set(kinds)
    assert {name.split(".")[0] for name in kinds} == set(KIND_MODULES)
    for name, kind in kinds.items():
        assert find_case_kind(name) is kind
    assert kind_module("paper001.horizon_sweep") == "mhe_drive.papers.p001"
    with pytest.raises(ConfigError, match=r"no experiment module 'paper9'; allowed: \[.*'paper000', "):
        find_case_kind("paper9.x")


def test_bundle_axis_column_holds_the_labels(tmp_path: Path) -> None:
    text = TEXT.replace(
        "b = [1, 2, 3, 4]", 'variant = [{ label = "low", b = 1 }, { label = "high", b = 5, a = 2.0 }]'
    )
    results, _ = run_experiment(parse_experiment(text), tmp_path / "r", progress=False)
    rows = results.assemble_table().to_pylist()
    assert results.assemble_table().column_names == ["case", "variant", "a", "seed", "metric", "value"]
    assert {(r["case"], r["variant"]) for r in rows} == {("variant=low", "low"), ("variant=high", "high")}
    y = {r["variant"]: r["value"] for r in rows if r["metric"] == "y" and r["seed"] == 0}
    noise = float(np.random.default_rng(0).normal(size=50).mean())
    assert y == {"low": 0.5 * 1 + noise, "high": 2.0 * 5 + noise}


def test_recorder_keeps_any_stage_and_newest_stage_activity_per_group() -> None:
    from formulations.mhe_activity import ConstraintActivity
    from mhe_drive.estimators.base import Estimate, Measurement
    from mhe_drive.experiments.simulation import RecordingEstimator

    N = 2

    def activity(k: int) -> ConstraintActivity:
        none = {"x": np.zeros((N + 1, 4), bool), "w": np.zeros((N, 4), bool), "v": np.zeros((N + 1, 2), bool)}
        x_upper = none["x"].copy()
        x_upper[k % (N + 1), 1] = True  # x2 active at stage k mod 3: the newest at k = 2, 5
        return ConstraintActivity(
            x_lower=none["x"], x_upper=x_upper, w_lower=none["w"], w_upper=none["w"],
            v_lower=none["v"], v_upper=none["v"], poly=np.zeros((N + 1, 0), bool),
            psi=np.zeros(N + 1, bool), y_x=np.zeros((N + 1, 4)), y_w=np.zeros((N, 4)),
            y_v=np.zeros((N + 1, 2)), y_poly=np.zeros((N + 1, 0)), y_psi=np.zeros(N + 1),
        )  # fmt: skip

    class Reporting:
        provides = frozenset({"theta", "omega"})

        def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
            pass

        def step(self, meas: Measurement) -> Estimate:
            info = {"activity": activity(meas.k)} if meas.k > 0 else {}
            return Estimate(theta=0.0, omega=0.0, info=info)

    recorder = RecordingEstimator(Reporting(), 6)
    for k in range(7):  # one sample more than recorded: ignored
        recorder.step(Measurement(k, k * 1e-4, 1e-4, np.zeros(3), np.zeros(2), np.zeros(2)))
    groups = ["x1", "x2", "x3", "x4", "w1", "w2", "w3", "w4", "v1", "v2", "poly", "psi"]
    assert list(recorder.active_any) == groups
    assert recorder.active_any["x2"].tolist() == [False, True, True, True, True, True]
    assert recorder.active_newest["x2"].tolist() == [False, False, True, False, False, True]
    assert not recorder.active_any["x1"].any() and not recorder.active_newest["w1"].any()
    by_kind = recorder.active_by_kind()
    assert list(by_kind) == ["x", "w", "v", "poly", "psi"]
    assert by_kind["x"].tolist() == recorder.active_any["x2"].tolist() and not by_kind["w"].any()
    assert recorder.turnaround.shape == (6,) and recorder.k == 7


class _Locking:
    """Reports ``locked`` (a numpy bool) from sample 20 on and a reset (flagged) at sample 40."""

    provides = frozenset({"theta", "omega"})

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        pass

    def step(self, meas):
        from mhe_drive.estimators.base import Estimate

        return Estimate(
            theta=0.0,
            omega=0.0,
            ok=meas.k != 40,
            info={"locked": np.bool_(meas.k >= 20), "reset": meas.k == 40},
        )


def test_simulated_runs_count_locked_samples_resets_and_flagged_samples() -> None:
    from mhe_drive.drive.profiles import get_profile
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.experiments.simulation import RecordingEstimator, evaluate, lock_metrics
    from mhe_drive.simulate import simulate

    drive, profile = drive_parameters("andersson2018"), get_profile("andersson2018-torque-step")
    recorder = RecordingEstimator(_Locking(), 80)
    result = simulate(drive, profile, duration=80 * drive.Ts, estimator=recorder)
    metrics = evaluate(result, recorder, profile, skip=0.0).metrics
    assert metrics["locked_fraction"] == pytest.approx(60 / 80)
    assert metrics["resets"] == 1.0 and metrics["flagged_fraction"] == pytest.approx(1 / 80)
    late = evaluate(result, recorder, profile, skip=41 * drive.Ts).metrics
    assert late["locked_fraction"] == 1.0 and late["resets"] == 0.0
    # an estimator that reports neither has neither metric
    assert lock_metrics({}, np.ones(5, dtype=bool)) == {}
    # locked reported on some samples only: the fraction is over those
    partial = lock_metrics({"locked": np.array([np.nan, 1.0, 0.0, 1.0])}, np.ones(4, dtype=bool))
    assert partial == {"locked_fraction": pytest.approx(2 / 3), "resets": 0.0}


def test_warm_kernels_runs_each_estimator_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """A second warm-up of the same estimators (a worker forked from a server that warmed
    them) simulates nothing; one it has not seen, or one that failed, is run."""
    from mhe_drive.experiments import workers

    simulate_module = importlib.import_module("mhe_drive.simulate")

    calls: list[object] = []

    def counting(drive: object, profile: object, duration: float, estimator: object = None) -> None:
        calls.append(estimator)

    monkeypatch.setattr(workers, "_WARMED", set())
    monkeypatch.setattr(simulate_module, "simulate", counting)
    specs = [("af-observer", {}), ("no-such-estimator", {})]
    workers.warm_kernels(specs)
    assert len(calls) == 2  # the drive loop and the af-observer; the unknown one fails to build
    workers.warm_kernels(specs)
    assert len(calls) == 2
    workers.warm_kernels([("af-observer", {"acquisition": False})])
    assert len(calls) == 3

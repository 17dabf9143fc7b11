"""The backend comparison (kind ``solvers.comparison``): its time metrics from the recorded
arrays, the error against the exact KKT point, the "not reported" rendering and the words of
its report section, the figure's labels, and the sweep axis that takes every backend."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import solvers
from mhe_drive.errors import ConfigError
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.experiments.figures import FigureInput
from mhe_drive.experiments.report import _cell
from mhe_drive.experiments.solver_comparison import (
    CASE_KINDS,
    EXACT_EPS,
    kkt_errors,
    relative_error,
    timed_samples,
    timing_metrics,
)
from mhe_drive.experiments.solver_comparison_report import (
    NOT_REPORTED,
    comparison_section,
    draw_step_times,
)
from solvers import SolverSettings, StagedQP

KIND = CASE_KINDS["comparison"]
SHORT = {"profile": "andersson2018-torque-step", "duration": 0.004, "kkt_every": 1}


def run_case(**params: Any) -> dict[str, float]:
    return dict(KIND.run(seed=0, **KIND.validate({**SHORT, **params})).metrics)


# -- times and iterations from the recorded arrays ------------------------------------------


def test_overhead_is_step_minus_solve_per_sample_over_the_timed_samples() -> None:
    rng = np.random.default_rng(3)
    n = 200
    solve = rng.uniform(1e-5, 1e-4, n)
    solve[:4] = 0.0  # the window not full yet: no solver call
    step = solve + rng.uniform(1e-6, 5e-5, n)
    keep = np.arange(n) >= 10
    keep[0:4] = True
    timed = timed_samples(solve, keep)
    assert not timed[:4].any() and not timed[4]  # uncalled samples; sample 4 is the first call (setup)
    assert timed[10:].all() and not timed[5:10].any()  # keep decides the rest
    m = timing_metrics(solve, step, np.zeros(n, dtype=int), keep)
    over = 1e6 * (step - solve)[timed]
    assert m["overhead_p50_us"] == pytest.approx(np.median(over), rel=1e-12)
    assert m["overhead_p95_us"] == pytest.approx(np.percentile(over, 95), rel=1e-12)
    assert m["overhead_max_us"] == pytest.approx(over.max(), rel=1e-12)
    assert m["step_time_max_us"] == pytest.approx(1e6 * step[timed].max(), rel=1e-12)
    assert m["solve_time_p50_us"] == pytest.approx(1e6 * np.median(solve[timed]), rel=1e-12)
    # the overhead is not the difference of the medians
    assert m["overhead_p50_us"] != pytest.approx(m["step_time_p50_us"] - m["solve_time_p50_us"], rel=1e-9)


def test_iterations_absent_when_the_backend_reports_none() -> None:
    n = 50
    solve = np.full(n, 1e-5)
    keep = np.ones(n, dtype=bool)
    none = timing_metrics(solve, 2 * solve, np.zeros(n, dtype=int), keep)
    assert "iterations_p50" not in none and "iterations_max" not in none
    its = np.arange(n) % 7
    some = timing_metrics(solve, 2 * solve, its, keep)
    assert some["iterations_max"] == 6.0 and some["iterations_p50"] == float(np.median(its[1:]))


# -- the error against the exact KKT point ---------------------------------------------------


def _window() -> StagedQP:
    rng = np.random.default_rng(0)
    N, nx = 3, 2
    A = np.broadcast_to(np.array([[1.0, 0.1], [0.0, 1.0]]), (N, nx, nx))
    return StagedQP(
        A=A, B=np.broadcast_to(np.eye(nx), (N, nx, nx)), c=rng.normal(size=(N, nx)),
        Q=np.broadcast_to(np.eye(nx), (N + 1, nx, nx)), q=rng.normal(size=(N + 1, nx)),
        R=np.broadcast_to(10 * np.eye(nx), (N, nx, nx)), r=np.zeros((N, nx)), x_ub=0.3,
    )  # fmt: skip


def test_relative_error_is_the_inf_norm_ratio() -> None:
    assert relative_error(np.array([1.0, 2.2]), np.array([1.0, 2.0])) == pytest.approx(0.1)
    assert relative_error(np.array([1e-3]), np.array([0.0])) == pytest.approx(1e-3)


def test_kkt_error_of_the_exact_solve_is_zero_and_of_a_loose_one_is_not() -> None:
    p = _window()
    exact = solvers.solve(
        p, "clarabel", SolverSettings(eps_abs=EXACT_EPS, eps_rel=EXACT_EPS, warm_start=False)
    )
    assert kkt_errors([(p, exact.x)], 1)[0] < 1e-12
    loose = solvers.solve(p, "osqp", SolverSettings(eps_abs=1e-2, eps_rel=1e-2, options={"polishing": False}))
    assert kkt_errors([(p, loose.x)], 1)[0] > 1e-4
    assert kkt_errors([(p, None), (p, exact.x)], 2).size == 0  # unsolved windows are left out


def test_kkt_column_of_the_reference_backend_itself_is_zero() -> None:
    exact = {"eps_abs": EXACT_EPS, "eps_rel": EXACT_EPS, "warm_start": False, "max_iter": 400}
    m = run_case(
        solver="clarabel", matched_accuracy=False, estimator_options={"N": 2, "solver_settings": exact}
    )
    assert m["kkt_windows"] >= 25 and m["kkt_error_max"] < 1e-11
    assert m["eps_abs"] == EXACT_EPS


def test_kkt_column_is_positive_for_a_loose_eps() -> None:
    loose = {"eps_abs": 1e-2, "eps_rel": 1e-2}
    m = run_case(solver="kkt", matched_accuracy=False, estimator_options={"N": 2, "solver_settings": loose})
    assert m["kkt_error_max"] > 1e-5  # an interior point stopped at a 1e-2 gap
    assert m["theta_diff_rms_deg"] > 0  # its estimate differs from kkt-riccati's


def test_stage_wise_fast_path_is_followed_and_the_reference_differs_from_itself_by_zero() -> None:
    m = run_case(solver="kkt-riccati", estimator_options={"N": 2})
    assert m["kkt_error_max"] < 1e-9  # the captured windows are the ones the fast path solved
    assert m["theta_diff_rms_deg"] == 0.0
    assert m["sample_period_us"] == pytest.approx(125.0)
    assert m["overhead_p50_us"] > 0 and m["step_time_p50_us"] >= m["solve_time_p50_us"]


def test_matched_accuracy_and_own_settings_clash() -> None:
    with pytest.raises(ConfigError, match="matched_accuracy"):
        KIND.validate({**SHORT, "estimator_options": {"solver_settings": {"eps_abs": 1e-6}}})


# -- the report section and the figure -----------------------------------------------------


def _data(tmp_path: Path) -> FigureInput:
    rows: list[dict[str, Any]] = []
    metrics = {
        "fast": {"sample_period_us": 125.0, "step_time_p50_us": 20.0, "solve_time_p50_us": 10.0,
                 "iterations_p50": 3.0, "iterations_max": 5.0, "kkt_error_p50": 1e-12, "kkt_error_max": 2e-12,
                 "kkt_windows": 10.0, "flagged_fraction": 0.0, "theta_diff_rms_deg": 0.0},
        "slow": {"sample_period_us": 125.0, "step_time_p50_us": 900.0, "solve_time_p50_us": 100.0,
                 "kkt_windows": 0.0, "flagged_fraction": 0.975, "theta_diff_rms_deg": 1.5},
    }  # fmt: skip
    for backend, values in metrics.items():
        for metric, value in values.items():
            rows.append(
                {"case": f"solver={backend}", "solver": backend, "seed": 0, "metric": metric, "value": value}
            )
    n = 30
    series = {
        f"solver={b}": {"step_time": np.linspace(1, 2, n) * s, "timed": np.ones(n, dtype=bool)}
        for b, s in (("fast", 2e-5), ("slow", 9e-4))
    }
    params = {f"solver={b}": {"solver": b, "reference": "fast", "kkt_every": 1} for b in metrics}
    return FigureInput(pd.DataFrame(rows), series, params, tmp_path)


def test_section_reads_not_reported_and_says_the_findings_in_words(tmp_path: Path) -> None:
    text = "\n".join(comparison_section(_data(tmp_path)))
    slow_row = next(line for line in text.splitlines() if line.startswith("| `slow`"))
    cells = [c.strip() for c in slow_row.strip("|").split("|")]
    assert cells[5] == NOT_REPORTED  # iterations
    assert cells[6].startswith(NOT_REPORTED)  # no window checked
    assert "0" not in (cells[5], cells[6].split()[0])
    assert "Sample period Ts = 125.0 us" in text
    assert "`slow` (all cases) flags 97.5 % of its samples" in text
    assert "median step time of `slow` (900 us) exceeds Ts = 125.0 us" in text
    assert "`fast`" not in text.split("Too slow")[1].split("\n")[0]
    fast_row = next(line for line in text.splitlines() if line.startswith("| `fast`"))
    assert "3 / 5" in fast_row and "1.0e-12 / 2.0e-12 (10)" in fast_row


def test_generic_table_reads_not_reported_for_an_absent_metric() -> None:
    assert _cell(np.array([])) == NOT_REPORTED


def test_figure_has_one_curve_per_backend_named_by_the_backend(tmp_path: Path) -> None:
    fig = draw_step_times(_data(tmp_path))
    ax = fig.axes[0]
    _, labels = ax.get_legend_handles_labels()
    assert labels[:2] == ["fast", "slow"] and "sample period 125 us" in labels[2]
    assert ax.get_xscale() == "log"
    assert "[us]" in ax.get_xlabel() and ax.get_ylabel()


# -- every installed backend as a sweep axis -------------------------------------------------

TEXT = """
[experiment]
name = "c"
kind = "solvers.comparison"
[sweep]
{axis} = "all"
"""


def test_sweep_axis_all_takes_every_available_backend() -> None:
    config = parse_experiment(TEXT.format(axis="solver"))
    assert config.sweep["solver"] == tuple(solvers.available_solvers())


@pytest.mark.parametrize("axis", ["duration", '"estimator_options.N"'])
def test_sweep_axis_all_needs_a_parameter_with_declared_values(axis: str) -> None:
    with pytest.raises(ConfigError, match="declared list of allowed values"):
        parse_experiment(TEXT.format(axis=axis))

"""Generic figures draw whatever values the metrics take."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from mhe_drive.experiments.figures import metric_figures


def test_metric_figures_draw_infinite_and_equal_values(tmp_path: Path) -> None:
    # 0.1 three times has a mean that rounds above 0.1; a never-settled time is inf.
    rows = {
        "case": ["a", "a", "a", "b", "b", "c"],
        "seed": [0, 1, 2, 0, 1, 0],
        "metric": ["m", "m", "m", "m", "m", "m"],
        "value": [0.1, 0.1, 0.1, 1.0, np.inf, np.inf],
    }
    assert np.mean([0.1, 0.1, 0.1]) > 0.1
    out = metric_figures(pa.table(rows), tmp_path)
    assert out and all(path.exists() and path.stat().st_size > 0 for _, path in out)


def test_case_labels_leave_out_what_every_case_shares() -> None:
    from mhe_drive.experiments.figures import case_labels, case_parts

    cases = ["estimator_options.N=2,solver=osqp", "estimator_options.N=2,solver=clarabel"]
    assert case_labels(cases) == ["solver=osqp", "solver=clarabel"]
    assert case_labels(["estimator_options.N=2", "estimator_options.N=5"]) == ["N=2", "N=5"]
    # a comma inside a value is not a new part
    assert case_parts("a=[1, 2],b.c=3") == ["a=[1, 2]", "b.c=3"]
    # tails that would clash keep their dotted axis names
    clash = ["x.N=1,y.N=1", "x.N=2,y.N=1", "x.N=2,y.N=3"]
    assert case_labels(clash) == clash
    # one case keeps its (shortened) id
    assert case_labels(["estimator_options.N=2"]) == ["N=2"]
    assert case_labels(["base"]) == ["base"]


def test_log_axis_only_where_values_span_more_than_two_decades() -> None:
    from mhe_drive.experiments.figures import use_log_axis

    assert use_log_axis(np.array([7.6, 2519.0]))  # 2.5 decades
    assert not use_log_axis(np.array([7.6, 700.0]))  # < 2 decades
    assert not use_log_axis(np.array([0.0, 1.0, 1e6]))  # a zero cannot be drawn on a log axis
    assert not use_log_axis(np.array([-1.0, 1e6]))
    assert use_log_axis(np.array([np.nan, np.inf, 1e-3, 1.0]))  # non-finite values ignored


def test_metric_titles_are_readable_labels_and_ticks_are_short(tmp_path: Path) -> None:
    import matplotlib.image

    from mhe_drive.experiments import figures

    drawn: list = []
    monkey = figures._save

    def keep(fig, path):  # type: ignore[no-untyped-def]
        drawn.append(fig)
        return monkey(fig, path)

    figures._save = keep  # type: ignore[assignment]
    try:
        rows = {
            "case": ["estimator_options.N=2,solver=a", "estimator_options.N=2,solver=b"],
            "seed": [0, 0],
            "metric": ["solve_time_median_us", "solve_time_median_us"],
            "value": [7.6, 2519.0],
        }
        ((_, path),) = figures.metric_figures(pa.table(rows), tmp_path)
    finally:
        figures._save = monkey  # type: ignore[assignment]
    ax = drawn[0].axes[0]
    assert ax.get_title() == "solver time, median [us]"
    assert ax.get_yscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["solver=a", "solver=b"]
    assert matplotlib.image.imread(path).shape[0] > 100


def test_errors_time_draws_every_case() -> None:
    from mhe_drive.experiments.figures import MAX_LINES, draw_errors_time

    n = 2 * MAX_LINES + 3
    t = np.linspace(0.0, 0.01, 50)
    series = {
        f"estimator_options.N={k}": {"t": t, "theta_err_deg": np.full(50, k), "omega_err": np.zeros(50)}
        for k in range(n)
    }
    fig = draw_errors_time(series)
    assert fig is not None
    axes = fig.axes
    assert len(axes) == 3 * 2  # 3 groups of at most MAX_LINES cases x 2 quantities present
    lines = [line for ax in axes for line in ax.get_lines()]
    assert len(lines) == 2 * n  # every case, once per quantity
    angle_levels = sorted(float(line.get_ydata()[0]) for ax in axes[0::2] for line in ax.get_lines())
    assert angle_levels == [float(k) for k in range(n)]
    labels = {line.get_label() for line in lines}
    assert labels == {f"N={k}" for k in range(n)}
    assert draw_errors_time({"c": {"t": t}}) is None

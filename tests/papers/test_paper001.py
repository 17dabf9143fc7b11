"""Paper 001 case kinds, their figures and experiment files (quick forms)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.experiments.config import load_experiment
from mhe_drive.experiments.report import build_report
from mhe_drive.experiments.runner import run_experiment
from mhe_drive.papers.p001.cases import CASE_KINDS, CorruptedMeasurements
from mhe_drive.papers.p001.figures import horizon_table
from mhe_drive.papers.p001.reference import PAPER_TABLE_II

EXPERIMENTS = sorted((Path(__file__).parents[2] / "experiments").glob("paper001_*.toml"))


#: the settings the paper 001 experiment files state for both estimators: the paper's 20 Hz
#: Q-PLL, started from the true state (no flying start)
PAPER_OPTIONS = {"pll_bandwidth": 20.0, "acquisition": False}


def horizon(N: int) -> dict:
    """The parameters of horizon ``N`` with the paper's settings: the MHE, or for ``N = 0`` the
    active-flux observer."""
    if N == 0:
        return {"estimator": "af-observer", "estimator_options": dict(PAPER_OPTIONS)}
    return {"estimator": "mhe", "estimator_options": {**PAPER_OPTIONS, "N": N}}


def run_kind(kind: str, seed: int = 0, **params):
    k = CASE_KINDS[kind]
    return k.run(seed=seed, **k.validate(params))


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_experiment_files_validate_in_full_and_quick_form(path: Path) -> None:
    for quick in (False, True):
        config = load_experiment(path, quick=quick)
        assert config.kind.startswith("paper001.")
        assert config.expand()


def test_every_paper_experiment_exists() -> None:
    names = {p.stem for p in EXPERIMENTS}
    for kind in ("horizon_sweep", "pll_bandwidth", "sensitivity", "torque_step", "outliers", "turnaround"):
        assert f"paper001_{kind}" in names


def test_parameters_are_validated() -> None:
    with pytest.raises(ConfigError, match="N"):
        CASE_KINDS["horizon_sweep"].validate({"estimator_options": {"N": -1}})
    with pytest.raises(ConfigError, match="unknown parameter"):
        CASE_KINDS["torque_step"].validate({"horizon": 3})
    with pytest.raises(ConfigError, match="solver"):
        CASE_KINDS["horizon_sweep"].validate({"estimator_options": {"solver": "no-such-backend"}})


def test_quick_horizon_sweep_runs_and_draws_table_ii(tmp_path: Path) -> None:
    config = load_experiment(next(p for p in EXPERIMENTS if p.stem == "paper001_horizon_sweep"), quick=True)
    results, _ = run_experiment(config, tmp_path / "r", progress=False, save_series=True)
    report = build_report(results)
    figures = results.path / "figures"
    assert (figures / "table_ii_horizon.png").is_file()
    assert not report.figures.failures and report.missing == 0
    import pandas as pd

    table = pd.read_csv(figures / "table_ii.csv")
    assert sorted(table["N"]) == [0, 1, 2, 3, 4, 5]
    assert table.loc[table["N"] == 5, "paper_rms_deg"].item() == PAPER_TABLE_II[5][0]
    assert np.isfinite(table["rms_mean_deg"]).all()
    # the relative columns are against our own observer row (N = 0), 0 % there
    assert table.loc[table["N"] == 0, "rms_vs_observer_pct"].item() == pytest.approx(0.0)


def test_horizon_table_statistics() -> None:
    """Mean and sample standard deviation over seeds, per N; median turnaround."""
    pd = pytest.importorskip("pandas")
    rows = []
    for N, values in ((0, (4.0, 6.0)), (3, (2.0, 4.0))):
        for seed, v in enumerate(values):
            for metric, value in (
                ("theta_err_rms_deg", v),
                ("theta_err_rms_nozc_deg", v / 2),
                ("turnaround_median_us", 10.0 * (seed + 1)),
            ):
                rows.append({"case": f"N={N}", "seed": seed, "metric": metric, "value": value})
    t = horizon_table(pd.DataFrame(rows), {f"N={N}": horizon(N) for N in (0, 3)})
    row3 = t[t["N"] == 3].iloc[0]
    assert row3["rms_mean_deg"] == 3.0 and row3["rms_std_deg"] == pytest.approx(math.sqrt(2.0))
    assert row3["rms_vs_observer_pct"] == pytest.approx(-40.0)
    assert row3["turnaround_median_us"] == 15.0


@pytest.mark.parametrize("name", ["pll_bandwidth", "sensitivity", "torque_step", "outliers"])
def test_quick_forms_run_and_draw(tmp_path: Path, name: str) -> None:
    config = load_experiment(next(p for p in EXPERIMENTS if p.stem == f"paper001_{name}"), quick=True)
    results, _ = run_experiment(config, tmp_path / "r", progress=False, save_series=True)
    report = build_report(results)
    assert not report.figures.failures and report.missing == 0
    assert list((results.path / "figures").glob("*.png"))


def test_outlier_case_reports_activity_and_corruption() -> None:
    res = run_kind("outliers", duration=0.05, skip=0.0, **horizon(3), p_outlier=0.05, p_drop=0.02)
    m = res.metrics
    assert 0.02 < m["corrupted_fraction"] < 0.15
    assert "active_fraction_w1" in m and "active_newest_fraction_w1" in m
    assert res.series["corrupted"].sum() == round(m["corrupted_fraction"] * res.series["corrupted"].size)


def test_corruption_spikes_and_drops() -> None:
    """Probability one of a drop: every reading 0 A; of a spike: one phase off by the amplitude."""

    class Echo:
        provides = frozenset({"theta"})

        def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None: ...

        def step(self, meas):
            from mhe_drive.estimators.base import Estimate

            self.seen = meas.i_abc
            return Estimate(theta=0.0)

    from mhe_drive.estimators.base import Measurement

    meas = Measurement(
        k=0, t=0.0, Ts=1e-4, i_abc=np.array([1.0, 2.0, -3.0]), v_ab_prev=np.zeros(2), v_ab=np.zeros(2)
    )
    inner = Echo()
    CorruptedMeasurements(inner, np.random.default_rng(0), 0.0, 50.0, 1.0).step(meas)
    assert np.all(inner.seen == 0.0)
    CorruptedMeasurements(inner, np.random.default_rng(0), 1.0, 50.0, 0.0).step(meas)
    diff = inner.seen - meas.i_abc
    assert np.count_nonzero(diff) == 1 and abs(diff).max() == 50.0


def test_no_load_limit_cycle_needs_the_inverter_error_compensated() -> None:
    """No load at 1000 rpm imposed, sensorless, the observer (N = 0): with the inverter's
    voltage error compensated the angle error stays below 1.5 degrees RMS; without, the
    error is a 10 Hz limit cycle several times larger (the dead-time band acts as a series
    resistance 130 times R, so the no-load current loop and the estimator feed each other)."""
    rms = {}
    for comp in (True, False):
        r = run_kind("pll_bandwidth", **horizon(0), duration=0.6, skip=0.3, rpm=1000.0, inverter_comp=comp)
        rms[comp] = r.metrics["theta_err_rms_deg"]
    assert rms[True] < 1.5
    assert rms[False] > 3 * rms[True]


def test_arrival_model_and_window_speed_reach_the_mhe() -> None:
    """The case's estimator_options set the MHE's options; bad values are ConfigErrors naming them."""
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.papers.p001.cases import _estimator

    kind = CASE_KINDS["horizon_sweep"]
    for name in ("arrival_model", "window_speed"):
        with pytest.raises(ConfigError, match=name):
            kind.validate({"estimator_options": {name: "exact"}})
    drive = drive_parameters("andersson2018")
    options = {"N": 2, "arrival_model": "plant", "window_speed": "latest"}
    p = kind.validate({"estimator_options": options, "inverter_comp": False})
    est: Any = _estimator(drive, p)
    assert est.config.arrival_model == "plant" and est.config.window_speed == "latest"
    assert est.window.arrival_model == "plant"
    default: Any = _estimator(drive, kind.validate({"estimator_options": {"N": 2}, "inverter_comp": False}))
    assert default.config.arrival_model == "window" and default.config.window_speed == "sample"


def test_options_the_case_derives_are_not_estimator_options() -> None:
    """The inverter error (with inverter_comp) and the outlier case's activity come from the
    case; the same key in estimator_options is a ConfigError before anything runs."""
    with pytest.raises(ConfigError, match="inverter_band"):
        CASE_KINDS["torque_step"].validate({"estimator_options": {"inverter_band": 1.0}})
    CASE_KINDS["torque_step"].validate({"inverter_comp": False, "estimator_options": {"inverter_band": 1.0}})
    with pytest.raises(ConfigError, match="activity"):
        CASE_KINDS["outliers"].validate({"estimator_options": {"activity": False}})
    CASE_KINDS["horizon_sweep"].validate({"estimator_options": {"activity": True}})


def test_outliers_activity_marks_the_injected_instants(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pandas as pd

    from mhe_drive.experiments.figures import FigureInput
    from mhe_drive.papers.p001 import figures

    drawn: list[Any] = []
    monkeypatch.setattr(figures, "save_png", lambda fig, out, name: drawn.append(fig) or out / f"{name}.png")
    t = np.arange(20) * 1e-4
    corrupted = np.zeros(20, dtype=bool)
    corrupted[[3, 11, 17]] = True
    params = {"c": {"estimator": "mhe", "estimator_options": {"N": 3, "constrained": True}}}
    series = {"c": {"t": t, "theta_err_deg": np.zeros(20), "corrupted": corrupted, "active_w1": corrupted}}
    data = FigureInput(pd.DataFrame(), series, params, tmp_path)
    monkeypatch.setattr(figures, "_cases", lambda d: list(params.items()))
    assert figures.figure_outliers(data) == [tmp_path / "outliers_activity.png"]
    for ax in drawn[0].axes:
        marks = [line.get_xdata()[0] for line in ax.get_lines() if line.get_color() == "0.6"]
        assert marks == pytest.approx(list(t[corrupted]))

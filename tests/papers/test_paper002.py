"""Paper 002 case kinds, rise-time measure, figures and experiment files (quick forms)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mhe_drive.errors import ConfigError
from mhe_drive.experiments.config import load_experiment
from mhe_drive.experiments.figures import FigureInput
from mhe_drive.experiments.report import build_report
from mhe_drive.experiments.runner import run_experiment
from mhe_drive.papers.p002.cases import CASE_KINDS
from mhe_drive.papers.p002.measures import practical_bandwidth_khz, rise_time_samples
from mhe_drive.papers.p002.reference import PAPER_RISE_SAMPLES

Ts = 50e-6
EXPERIMENTS = sorted((Path(__file__).parents[2] / "experiments").glob("paper002_*.toml"))
#: the selective filter of the paper 002 experiment files (the paper's rho_min = 50)
PAPER_OPTIONS = {"rho_min": 50.0}


def run_kind(kind: str, seed: int = 0, options: dict | None = None, **params):
    """A case of ``kind`` with the experiment files' estimator options, ``options`` over them."""
    k = CASE_KINDS[kind]
    params["estimator_options"] = {**PAPER_OPTIONS, **(options or {})}
    return k.run(seed=seed, **k.validate(params))


# -- the rise-time measure ---------------------------------------------------------------------


def test_rise_time_of_closed_form_responses() -> None:
    assert rise_time_samples(np.array([1.0, 0.0, 0.0])) == 1.0  # corrected in one sample
    # FIR over N + 1 = 11 samples: the moving average (11 - m) / 11
    assert rise_time_samples(np.clip((11 - np.arange(15)) / 11, 0, None)) == 9.0
    # first-order ZOH loop at 1 kHz: e_m = q^m, q = exp(-2 pi 1000 Ts); below 10 % at m = 8
    q = math.exp(-2 * math.pi * 1e3 * Ts)
    assert rise_time_samples(q ** np.arange(20)) == float(math.ceil(math.log(0.1) / math.log(q)))
    assert math.isnan(rise_time_samples(np.full(10, 0.5)))  # never below 10 %
    assert practical_bandwidth_khz(1.0, Ts) == pytest.approx(6.8)
    assert practical_bandwidth_khz(8.0, Ts) == pytest.approx(0.85)


# -- Fig. 6: convergence (acceptance: 1 sample without filter, FIR 8 / 3, dual PLL 7, +-1) --------


@pytest.fixture(scope="module")
def convergence() -> dict[str, dict[str, float]]:
    return {
        f: dict(run_kind("convergence", options={"output_filter": f}, feedback="sensor").metrics)
        for f in ("none", "fir", "dual-pll")
    }


def test_no_output_filter_corrects_an_injected_error_in_one_sample(convergence) -> None:
    m = convergence["none"]
    for name in (
        "rise_theta_samples",
        "rise_omega_samples",
        "rise_both_theta_samples",
        "rise_both_omega_samples",
    ):
        assert m[name] == 1.0
    assert m["pbw_theta_khz"] == pytest.approx(6.8)


@pytest.mark.parametrize(
    ("output_filter", "quantity"), [("fir", "theta"), ("fir", "omega"), ("dual-pll", "theta")]
)
def test_rise_times_within_one_sample_of_the_paper(convergence, output_filter: str, quantity: str) -> None:
    measured = convergence[output_filter][f"rise_{quantity}_samples"]
    assert abs(measured - PAPER_RISE_SAMPLES[(output_filter, quantity)]) <= 1.0


def test_fir_speed_error_converges_faster_than_its_position_error(convergence) -> None:
    m = convergence["fir"]
    assert m["rise_omega_samples"] < m["rise_theta_samples"]


# -- Fig. 5: closed loop -------------------------------------------------------------------------


@pytest.mark.parametrize("output_filter", ["fir", "dual-pll"])
def test_sensorless_speed_control_through_standstill_and_the_first_step(output_filter: str) -> None:
    """Standstill start (injection on), then the -0.6 pu step at 10 ms: stays locked."""
    r = run_kind("speed_control", options={"output_filter": output_filter}, duration=0.03)
    assert r.metrics["stable"] == 1.0
    assert r.metrics["theta_err_max_pct"] < 25.0
    assert r.metrics["lowspeed_theta_err_rms_pct"] < 10.0
    omega, omega_ref = r.series["omega"], r.series["omega_ref"]
    assert omega[-1] < 0.3 * omega_ref[-1]  # accelerating towards -0.6 pu


# -- Figs. 8-9 at standstill ---------------------------------------------------------------------


def test_selective_filter_reduces_the_worst_case_error_at_standstill() -> None:
    """002 Fig. 8: some rho_min cuts worst-case and RMS errors; the mean error stays < 1 %.

    (The paper reports about 4x on the worst case. Here: 0.02 A current noise, resistive and
    dead-time drops compensated (without the dead-time compensation the mean angle error is
    about -1 %); two seeds.)
    """
    worst, rms = {}, {}
    for rho_min in (0.0, 50.0):
        metrics = [
            run_kind(
                "rho_sweep",
                seed=s,
                options={"rho_min": rho_min, "output_filter": "none"},
                noise_std=0.02,
                compensation="resistance+inverter",
            ).metrics
            for s in range(2)
        ]
        worst[rho_min] = max(m["theta_err_max_pct"] for m in metrics)
        rms[rho_min] = float(np.mean([m["theta_err_rms_pct"] for m in metrics]))
        if rho_min:
            assert all(abs(m["theta_err_mean_pct"]) < 1.0 for m in metrics)
            assert all(m["rejected_frac"] > 0.05 for m in metrics)
    assert worst[0.0] > 1.4 * worst[50.0]
    assert rms[0.0] > 1.8 * rms[50.0]


def test_fir_sweep_reports_bandwidth_and_less_noise_with_longer_windows() -> None:
    short = run_kind("fir_sweep", options={"fir_N": 0}, duration=0.02, noise_std=0.02).metrics
    long = run_kind("fir_sweep", options={"fir_N": 10}, duration=0.02, noise_std=0.02).metrics
    assert short["pbw_omega_khz"] == pytest.approx(6.8)
    assert long["pbw_omega_khz"] < short["pbw_omega_khz"]
    assert long["theta_err_rms_pct"] < 0.6 * short["theta_err_rms_pct"]
    assert long["omega_err_rms_pct"] < 0.6 * short["omega_err_rms_pct"]


# -- Fig. 7 --------------------------------------------------------------------------------------


def test_fir_tracks_the_1khz_speed_variation_better_than_the_dual_pll() -> None:
    """002 Fig. 7: at standstill the FIR follows the 1 kHz triangular speed, the dual PLL
    (1 kHz, with the selective filter's rejected samples coasting) much less."""
    gain = {}
    for f in ("fir", "dual-pll"):
        r = run_kind("triangle", options={"output_filter": f}, duration=0.01, noise_std=0.02)
        gain[f] = r.metrics["gain_fundamental"]
        assert set(r.series) >= {"t", "omega", "omega_hat", "theta_err_deg"}
    assert 0.7 < gain["fir"] < 1.5
    assert gain["dual-pll"] < 0.6 * gain["fir"]


# -- parameters, files and figures -------------------------------------------------------------


def test_parameters_are_validated() -> None:
    with pytest.raises(ConfigError, match="output_filter"):
        CASE_KINDS["speed_control"].validate({"estimator_options": {"output_filter": "kalman"}})
    with pytest.raises(ConfigError, match="unknown parameter 'rho'"):
        CASE_KINDS["rho_sweep"].validate({"rho": 1.0})
    with pytest.raises(ConfigError, match="compensation"):
        CASE_KINDS["convergence"].validate({"compensation": "all"})


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_experiment_files_validate_in_full_and_quick_form(path: Path) -> None:
    for quick in (False, True):
        config = load_experiment(path, quick=quick)
        assert config.kind.startswith("paper002.")
        assert config.expand()
    assert len(EXPERIMENTS) == 6  # five paper figures, Fig. 9 also on the switching inverter


def test_quick_rho_sweep_runs_and_draws_fig8(tmp_path: Path) -> None:
    config = load_experiment(next(p for p in EXPERIMENTS if "rho_sweep" in p.name), quick=True)
    results, _ = run_experiment(config, tmp_path / "r", progress=False, save_series=True)
    report = build_report(results)
    assert (results.path / "figures" / "fig8_rho_sweep.png").is_file()
    assert not report.figures.failures and report.missing == 0


def test_figures_draw_only_for_their_kind(tmp_path: Path) -> None:
    pd = pytest.importorskip("pandas")  # the report step's table type (optional dependency)
    rows = []
    params = {}
    for N in (0, 5, 10):
        params[f"fir_N={N}"] = CASE_KINDS["fir_sweep"].validate(
            {"estimator_options": {"fir_N": N, "rho_min": 50.0}}
        )
        for metric, value in (("theta_err_max_pct", 10.0 / (N + 1)), ("pbw_omega_khz", 6.8 / (N + 1))):
            rows.append(
                {
                    "case": f"fir_N={N}",
                    "fir_N": N,
                    "rho_min": 50.0,
                    "seed": 0,
                    "metric": metric,
                    "value": value,
                }
            )
    data = FigureInput(pd.DataFrame(rows), {}, params, tmp_path)
    drawn = {fig.__name__: fig(data) for kind in CASE_KINDS.values() for fig in kind.figures}
    assert [p.name for p in drawn["figure_fir_sweep"]] == ["fig9_fir_sweep.png"]
    assert all(not paths for name, paths in drawn.items() if name != "figure_fir_sweep")
    assert (tmp_path / "fig9_fir_sweep.png").stat().st_size > 1000


def test_options_the_case_derives_are_not_estimator_options() -> None:
    """omega_base, compensate_resistance and inverter_drop come from the drive and the case's
    compensation; the same key in estimator_options is a ConfigError before anything runs."""
    for key, value in (("omega_base", 100.0), ("compensate_resistance", False), ("inverter_drop", 1.0)):
        with pytest.raises(ConfigError, match=key):
            CASE_KINDS["rho_sweep"].validate({"estimator_options": {key: value}})

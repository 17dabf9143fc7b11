"""Paper 000 experiments: the case kinds' quick forms, their acceptance facts and figures."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.experiments.config import load_experiment
from mhe_drive.experiments.figures import FigureInput
from mhe_drive.papers.p000 import figures
from mhe_drive.papers.p000.cases import CASE_KINDS
from mhe_drive.papers.p000.measures import continuous_ripple, recovery_time, ripple
from mhe_drive.papers.p000.reference import PAPER_TABLE_II, PARAM_CASES, observer_motor, paper_ripple

ROOT = Path(__file__).resolve().parents[2]

#: the settings of the paper 000 experiment files: the paper's model (R i neglected, the Euler
#: transition of 000 eq. 18, rho = 10), its Newton step (000 eq. 22-23, gamma = 1/lambda_max(H),
#: eps = 0.1) and the 200 Hz PI offset compensation
PAPER_OPTIONS: dict[str, dict[str, Any]] = {
    "virtual-flux": {
        "rho": 10.0,
        "resistive_drop": False,
        "transition": "euler",
        "gamma": "1/lambda_max",
        "eps": 0.1,
        "comp_bandwidth": 200.0,
    },
    "linear-observer": {"bandwidth": 1000.0, "comp_bandwidth": 200.0},
}


def validated(kind: str, options: dict[str, Any] | None = None, **params: Any) -> dict[str, Any]:
    """The kind's validated parameters; a simulation kind's observer takes the experiment
    files' settings with ``options`` over them."""
    if kind != "identifiability":
        estimator = params.get("estimator", "virtual-flux")
        params["estimator_options"] = {**PAPER_OPTIONS[estimator], **(options or {})}
    return CASE_KINDS[kind].validate(params)


def run(kind: str, options: dict[str, Any] | None = None, seed: int = 0, **params: Any):
    return CASE_KINDS[kind].run(seed=seed, **validated(kind, options, **params))


def long_table(kind: str, results: dict[str, Any], axes: dict[str, dict[str, object]]) -> pd.DataFrame:
    rows = []
    for case, res in results.items():
        for metric, value in res.metrics.items():
            rows.append({"case": case, **axes[case], "seed": 0, "metric": metric, "value": value})
    return pd.DataFrame(rows)


def test_identifiability_meets_the_acceptance_facts() -> None:
    res = run("identifiability", n_theta=73, n_omega=41)
    m = res.metrics
    assert m["det_rel_err_max"] <= 1e-9  # closed form against np.linalg.det on the grid
    assert m["det_standstill_max_abs"] == 0.0  # zero at omega = 0 for every theta
    assert m["zeros_per_period_1400rpm"] == 4
    assert m["zeros_eq21_max_gap_rad"] < 1e-3  # the sign changes sit on eq. 21's angles
    assert m["pd_fraction_rho"] == 1.0 and m["eig_H_rho_min"] > 0  # Theorem 5
    assert m["pd_fraction_rho0"] < 1.0  # without rho it is not (standstill, eq. 21 angles)
    assert m["cond_1400rpm_isotropic_median"] > 100 * m["cond_1400rpm_median"]


def test_table_ii_cases_and_paper_values() -> None:
    assert list(PARAM_CASES) == list(PAPER_TABLE_II)
    motor = drive_parameters("eull2020").motor
    err = observer_motor(motor, "tableI")
    assert err.R == 0.0
    assert err.L_d == pytest.approx(1.2 * motor.L_d) and err.L_q == pytest.approx(1.4 * motor.L_q)
    assert err.psi_f == pytest.approx(1.1 * motor.psi_f)
    assert observer_motor(motor, "0.6Lq").L_q == pytest.approx(0.6 * motor.L_q)
    # Table II (docs/papers.md): optimization rho=10 0.233-0.340 A, rho=0.01 0.216-0.392 A,
    # linear 0.266-0.279 A
    cols = np.array(list(PAPER_TABLE_II.values()))
    # the rho = 10 column's smallest value is 1.4 L_q's 0.233 A, below 0.8 L_d's 0.237 A
    assert cols[:, 0].min() == 0.233 and cols[:, 0].max() == 0.340
    assert cols[:, 1].min() == 0.216 and cols[:, 1].max() == 0.392
    assert cols[:, 2].min() == 0.266 and cols[:, 2].max() == 0.279


def test_ripple_and_recovery_measures() -> None:
    t = np.arange(2000) * 50e-6
    i_dq = np.column_stack([0.1 * np.sin(2 * np.pi * 500 * t), 10 + 0.2 * np.cos(2 * np.pi * 700 * t)])
    # RMS of a sinusoid is amplitude / sqrt(2); the two axes add in squares
    assert ripple(i_dq) == pytest.approx(math.sqrt(0.1**2 / 2 + 0.2**2 / 2), rel=1e-3)
    err = np.full((400, 2), 0.01)
    err[:60] = 1.0  # a 3 ms transient at 50 us, then the floor
    # the last window holding a transient sample starts at sample 59 and ends at sample 78
    assert recovery_time(err, 50e-6, 0.05, window=20) == pytest.approx((59 + 20) * 50e-6)
    assert recovery_time(err[60:], 50e-6, 0.05, window=20) == 0.0
    assert math.isinf(recovery_time(np.ones((100, 2)), 50e-6, 0.05, window=20))


def test_continuous_ripple_from_per_sample_statistics() -> None:
    """``i_d = A cos(w t)``, ``i_q = B`` with 2.5 periods of ``w`` per sample (sampled at
    ``t_k`` the ripple would alias) over a whole number of periods: the RMS about the mean is
    ``A / sqrt(2)``, from the closed-form per-sample means and mean squares."""
    Ts, A, B, w = 50e-6, 0.7, 10.0, 2 * np.pi * 2.5 / 50e-6
    t = np.arange(401) * Ts
    s1, s2 = np.sin(w * t), np.sin(2 * w * t)
    mean_d = A * np.diff(s1) / (w * Ts)
    ms_d = 0.5 * A**2 * (1.0 + np.diff(s2) / (2 * w * Ts))
    mean = np.column_stack([mean_d, np.full(400, B)])
    ms = np.column_stack([ms_d, np.full(400, B * B)])

    class Stats:
        i_dq_mean = mean
        i_dq_ripple_ms = np.sum(ms - mean**2, axis=1)

    assert continuous_ripple(Stats(), slice(0, 400)) == pytest.approx(A / math.sqrt(2), rel=1e-12)
    assert continuous_ripple(Stats(), slice(0, 2)) == pytest.approx(A / math.sqrt(2), rel=1e-12)


def test_ripple_case_reports_the_continuous_ripple() -> None:
    """Averaged inverter: the continuous current is the smooth trajectory, its ripple the
    sampled one to 1 % (measured 0.1869 and 0.1877 A). Switching inverter (T_sw = Ts = 50 us,
    single update): the sampled ripple stays near the averaged model's (measured 0.181 A:
    regular sampling cancels the PWM ripple) while the continuous one holds the PWM ripple, a
    part ``sqrt(continuous^2 - sampled^2)`` of about 0.08 A (measured 0.083 A; a triangle of
    ``V_dc T_sw / (8 L) ~ 0.4 A`` peak to peak would give 0.12 A per phase at most)."""
    averaged = run("ripple", settle=0.02, window=0.005, inverter={"model": "averaged", "T_sw": 5e-5}).metrics
    inverter = {"model": "switching", "T_sw": 5e-5, "update": "single"}
    switching = run("ripple", settle=0.02, window=0.005, inverter=inverter).metrics
    assert averaged["ripple_continuous"] == pytest.approx(averaged["ripple"], rel=0.01)
    assert switching["ripple"] == pytest.approx(averaged["ripple"], rel=0.1)
    pwm = math.sqrt(switching["ripple_continuous"] ** 2 - switching["ripple"] ** 2)
    assert 0.05 < pwm < 0.12


def test_steps_with_table_i_errors_are_stable_for_both_rho() -> None:
    """The closed loop on the observer's currents with the Table I errors, both rho of the
    paper, eq. 20 as printed (flux metric) and the paper's Newton step (the cases' default),
    in quick forms: a torque step at 1400 rpm and a speed step 600 -> 800 rpm."""
    for rho in (10.0, 0.01):
        res = run("torque_step", {"rho": rho}, param_case="tableI", settle=0.03, after=0.015)
        m = res.metrics
        assert m["stable"] == 1.0, (rho, m)
        assert m["flagged_frac"] == 0.0
        assert m["i_max"] < 20.0
        assert set(res.series) >= {"t", "i_q", "i_q_hat", "i_q_ref", "T_e"}
        s = run("speed_step", {"rho": rho}, param_case="tableI", settle=0.03, after=0.05).metrics
        assert s["stable"] == 1.0 and abs(s["final_speed_err_rpm"]) < 2.0, (rho, s)


def test_flux_metric_rho_001_is_not_usable_at_the_minimizer() -> None:
    """The literal 000 eq. 20 in SI with rho = 0.01, solved to the minimizer (gamma = 1): sensor
    noise through the ill-conditioned J_h gives amperes of estimation error (reported, not
    hidden); the paper's damped step does not."""
    exact = run("ripple", {"rho": 0.01, "gamma": 1.0, "eps": 1e-12}, settle=0.02, window=0.01).metrics
    assert exact["est_err_rms"] > 1.0
    damped = run("ripple", {"rho": 0.01}, settle=0.02, window=0.01).metrics
    assert damped["est_err_rms"] < 0.5
    # the damped step moves the estimate by gamma ~ 3e-5 towards the minimizer: rho, which only
    # moves the minimizer, leaves the steady state unchanged to within a percent
    damped_10 = run("ripple", {"rho": 10.0}, settle=0.02, window=0.01).metrics
    assert damped_10["ripple"] == pytest.approx(damped["ripple"], rel=1e-2)


def test_bad_newton_options_are_config_errors_before_running() -> None:
    with pytest.raises(ConfigError, match="gamma"):
        CASE_KINDS["torque_step"].validate({"estimator_options": {"gamma": "1/lambda_min"}})
    with pytest.raises(ConfigError, match="gamma"):
        CASE_KINDS["ripple"].validate({"estimator_options": {"gamma": 1.5}})


def test_sensor_loss_recovers_within_5_ms() -> None:
    res = run("sensor_loss", {"gamma": 1.0, "eps": 1e-12, "comp_bandwidth": 400.0}, t_loss=0.04, after=0.02)
    m = res.metrics
    assert m["stable"] == 1.0 and abs(m["i_q_mean_after"] - 10.0) < 0.5  # no stop, torque kept
    assert m["recovery_ms"] <= 5.0
    assert m["ratio_5_10ms"] <= 2.0
    with pytest.raises(ConfigError, match="lost"):
        run("sensor_loss", t_loss=0.01, after=0.01, lost="ab", phase="a")


def test_damped_step_alone_drifts_unless_the_model_has_r_i() -> None:
    """Run alongside a sensor-fed loop (no feedback of its currents), the paper's damped step
    integrates the neglected R i_true with nothing to damp it; with R i in the model it holds."""
    bare = run("sensor_loss", t_loss=0.06, after=0.005).metrics
    with_r = run("sensor_loss", {"resistive_drop": True}, t_loss=0.06, after=0.005).metrics
    assert with_r["est_err_before"] < 0.2
    assert bare["est_err_before"] > 5 * with_r["est_err_before"]


def test_low_speed_needs_the_voltage_errors_modelled() -> None:
    """20 rpm, 20 ms: with R i and the dead-time voltage in the model the estimate holds; the
    paper's observer (neither) drifts, as the unmeasured direction is open loop there."""
    good = run("low_speed", {"resistive_drop": True}, duration=0.02, dead_time_comp=True).metrics
    bare = run("low_speed", duration=0.02).metrics
    assert good["est_err_rms"] < 0.1
    assert bare["est_err_rms"] > 2 * good["est_err_rms"]


def test_linear_observer_ripple_case() -> None:
    m = run("ripple", estimator="linear-observer", settle=0.02, window=0.01).metrics
    assert m["stable"] == 1.0
    assert paper_ripple("linear-observer", 0.0, "nominal") == PAPER_TABLE_II["nominal"][2]
    assert paper_ripple("virtual-flux", 10.0, "0.6Lq") == 0.289
    assert paper_ripple("virtual-flux", 0.01, "0.6Lq") == 0.392


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("paper000_*.toml")), ids=lambda p: p.stem)
def test_experiment_files_validate(path: Path) -> None:
    cfg = tomllib.loads(path.read_text())
    for quick in (False, True):
        config = load_experiment(path, quick=quick)
        assert config.kind.startswith("paper000.")
        assert config.expand()
    assert "quick" in cfg


def test_figures_draw_from_quick_results(tmp_path: Path) -> None:
    params = {"phase=a": validated("identifiability", n_theta=37, n_omega=21)}
    results = {"phase=a": CASE_KINDS["identifiability"].run(seed=0, **params["phase=a"])}
    table = long_table("identifiability", results, {"phase=a": {"phase": "a"}})
    series = {case: res.series for case, res in results.items()}
    data = FigureInput(table, series, params, tmp_path)
    drawn = [p for figure in (figures.figure_det_jacobian, figures.figure_det_hessian) for p in figure(data)]
    assert len(drawn) == 2 and all(p.stat().st_size > 10_000 for p in drawn)
    assert figures.figure_table_ii not in CASE_KINDS["identifiability"].figures  # not this kind's figure
    assert figures.figure_table_ii(data) == []  # and it draws nothing from these results
    cases = {f"param_case={c}": c for c in ("nominal", "tableI")}
    ripple_params = {
        case: validated("ripple", param_case=c, settle=0.01, window=0.005) for case, c in cases.items()
    }
    ripple_runs = {case: CASE_KINDS["ripple"].run(seed=0, **p) for case, p in ripple_params.items()}
    axes = {case: {"param_case": c, "window": 0.005} for case, c in cases.items()}
    table2 = long_table("ripple", ripple_runs, axes)
    [path] = figures.figure_table_ii(FigureInput(table2, {}, ripple_params, tmp_path))
    assert path.name == "table2_ripple.png" and path.stat().st_size > 10_000


def test_rho_sweep_figure(tmp_path: Path) -> None:
    params = {
        f"rho={r}": validated("ripple", {"rho": r}, settle=0.01, window=0.005) for r in (1.0, 10.0, 100.0)
    }
    runs = {case: CASE_KINDS["ripple"].run(seed=0, **p) for case, p in params.items()}
    axes = {f"rho={r}": {"rho": r, "param_case": "nominal", "window": 0.005} for r in (1.0, 10.0, 100.0)}
    table = long_table("ripple", runs, axes)
    [path] = figures.figure_rho_sweep(FigureInput(table, {}, params, tmp_path))
    assert path.name == "rho_sweep.png" and path.stat().st_size > 10_000
    two = FigureInput(table[table["rho"] != 100.0], {}, params, tmp_path)
    assert figures.figure_rho_sweep(two) == []  # two values: no sweep


def test_options_the_case_derives_are_not_estimator_options() -> None:
    """The sensed phase and, with dead_time_comp, the inverter error come from the drive; the
    same key in estimator_options is a ConfigError before anything runs."""
    kind = CASE_KINDS["ripple"]
    with pytest.raises(ConfigError, match="phase"):
        kind.validate({"estimator_options": {"phase": "b"}})
    with pytest.raises(ConfigError, match="inverter_dv"):
        kind.validate({"dead_time_comp": True, "estimator_options": {"inverter_dv": 1.0}})
    assert kind.validate({"estimator_options": {"inverter_dv": 1.0}})["dead_time_comp"] is False

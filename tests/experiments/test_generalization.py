"""The family study's case kinds: validation, a tiny run of each, the metric definitions on
constructed series, and the goal and lock tables against independent counts."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mhe_drive.drive.family import motor_family
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.experiments.cases import find_case_kind
from mhe_drive.experiments.figures import FigureInput
from mhe_drive.experiments.generalization import ColdStart, SensorView, lock_time, pi_lock
from mhe_drive.experiments.generalization_figures import cold_table, figure_goals, goal, goal_table

RUN = find_case_kind("generalization.run")
COLD = find_case_kind("generalization.cold_start")


def test_kinds_validate():
    p = RUN.validate(
        {"motor": 3, "family_size": 4, "profile": "reversal", "estimator": "direct", "start": "cold"}
    )
    assert p["family_seed"] == 0 and p["skip"] == 0.05
    with pytest.raises(ConfigError, match="motor = 4"):
        RUN.validate({"motor": 4, "family_size": 4})
    with pytest.raises(ConfigError, match="skip"):
        RUN.validate({"motor": 0, "family_size": 4, "skip": 1.0})
    with pytest.raises(ConfigError, match="allowed values"):
        COLD.validate({"estimator": "virtual-flux"})
    with pytest.raises(ConfigError, match="theta0_index"):
        COLD.validate({"theta0_index": 12})


def test_run_on_a_tiny_case():
    p = RUN.validate({"motor": 1, "family_size": 2, "estimator": "af-observer"})
    out = RUN.run(seed=0, **p)
    m = out.metrics
    member = motor_family(2, 0)[1]
    assert m["rated_power_kw"] == pytest.approx(member.rated_power / 1e3)
    assert m["saliency"] == pytest.approx(member.saliency)
    assert m["n_p"] == member.motor.n_p
    assert m["theta_err_max_deg"] >= m["theta_err_rms_deg"] >= 0.0
    assert m["pi_lock"] in (0.0, 1.0) and m["diverged"] in (0.0, 1.0) and m["raised"] == 0.0
    assert set(out.series) == {"t", "theta_err_deg"} and out.series["t"].size <= 1000


def test_one_phase_estimator_sees_phase_a_only():
    p = RUN.validate({"motor": 0, "family_size": 1, "estimator": "linear-observer"})
    m = RUN.run(seed=0, **p).metrics
    assert "i_err_rms_pct" in m and "theta_err_rms_deg" not in m


def test_cold_start_on_a_tiny_case():
    p = COLD.validate(
        {"motor": 0, "family_size": 1, "estimator": "af-observer", "speed_pu": 1.0, "theta0_index": 6}
    )
    m = COLD.run(seed=0, **p).metrics
    assert m["locked_50ms"] == float(m["lock_time_s"] <= 0.05)
    assert m["lock_time_s"] == math.inf or 0.0 <= m["lock_time_s"] <= 0.1


class _Probe:
    provides = frozenset({"i_ab"})

    def __init__(self) -> None:
        self.resets: list[tuple[float, float]] = []
        self.seen: list[Measurement] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.resets.append((theta0, omega0))

    def step(self, meas: Measurement) -> Estimate:
        self.seen.append(meas)
        return Estimate()


def test_wrappers_hide_phases_and_the_initial_state():
    probe = _Probe()
    est = ColdStart(SensorView(probe, phase=0, encoder=False))
    est.reset(1.0, 200.0)
    meas = Measurement(
        k=0, t=0.0, Ts=1e-4, i_abc=np.array([1.0, 2.0, -3.0]), v_ab_prev=np.zeros(2), v_ab=np.zeros(2),
        theta=0.5, omega=100.0,
    )  # fmt: skip
    est.step(meas)
    assert probe.resets == [(0.0, 0.0)]
    seen = probe.seen[0]
    assert seen.i_abc[0] == 1.0 and np.isnan(seen.i_abc[1:]).all()
    assert np.isnan(seen.theta) and np.isnan(seen.omega)
    assert meas.i_abc[1] == 2.0 and meas.theta == 0.5  # the drive's own measurement is untouched


def test_pi_lock_on_synthetic_errors():
    t = np.linspace(0.0, 1.0, 1001)
    rng = np.random.default_rng(0)
    assert pi_lock(t, 3.0 * rng.standard_normal(t.size)) == 0.0
    wrapped = np.where(rng.random(t.size) < 0.5, 178.0, -176.0)  # around +-180: on theta + pi
    assert pi_lock(t, np.where(t < 0.5, 0.0, wrapped)) == 1.0
    assert pi_lock(t, np.where(t < 0.9, 180.0, 0.0)) == 0.0  # it left theta + pi in the last 20 %
    assert pi_lock(t, np.full(t.size, 150.0)) == 0.0  # 30 deg away from 180
    assert pi_lock(t, np.full(t.size, np.nan)) == 0.0


def test_lock_time_on_synthetic_errors():
    t = np.arange(100) * 1e-3
    err = np.where(t < 0.02, 90.0, 1.0)
    err[40] = -6.0  # one sample outside after the first entry: the lock begins after it
    assert lock_time(t, err) == pytest.approx(t[41])
    assert lock_time(t, np.ones(100)) == 0.0
    err[-1] = 10.0
    assert lock_time(t, err) == math.inf
    assert lock_time(t, np.where(t < 0.05, np.nan, 0.0)) == pytest.approx(0.05)


def _wide(rows):
    return pd.DataFrame(rows)


def test_goal_table_by_an_independent_count():
    rng = np.random.default_rng(1)
    rows = []
    for est in ("mhe", "direct", "virtual-flux"):
        for prof in ("torque_step", "reversal"):
            for motor in range(20):
                value = float(rng.lognormal(1.0, 1.0))
                metric = "i_err_rms_pct" if est == "virtual-flux" else "theta_err_rms_deg"
                rows.append({"estimator": est, "profile": prof, "start": "warm", "motor": motor,
                             metric: value if motor != 7 else math.nan, "pi_lock": float(motor == 3),
                             "diverged": float(motor == 7)})  # fmt: skip
    wide = _wide(rows)
    table = goal_table(wide).set_index(["estimator", "profile"])
    for est, prof in [
        ("mhe", "torque_step"),
        ("mhe", "reversal"),
        ("direct", "reversal"),
        ("virtual-flux", "reversal"),
    ]:
        limit = {"mhe": 5.0 if prof == "reversal" else 3.0, "direct": 5.0, "virtual-flux": 5.0}[est]
        metric = "i_err_rms_pct" if est == "virtual-flux" else "theta_err_rms_deg"
        values = [r[metric] for r in rows if r["estimator"] == est and r["profile"] == prof]
        within = sum(1 for v in values if not math.isnan(v) and v <= limit)  # the NaN run counts outside
        row = table.loc[(est, prof)]
        assert row["runs"] == 20 and row["goal"] == limit
        assert row["fraction_within"] == pytest.approx(within / 20)
        assert row["median"] == pytest.approx(np.median([v for v in values if not math.isnan(v)]))
        assert row["worst"] == math.inf
        assert row["pi_locks"] == 1 and row["diverged"] == 1
        assert row["met"] == (within / 20 >= goal(est, prof)[2])


def test_cold_table_by_an_independent_count():
    t_lock = [0.01, 0.06, math.inf, 0.02, 0.03, math.inf]
    speeds = [0.1, 0.1, 0.1, 1.0, 1.0, 1.0]
    rows = [
        {
            "estimator": "mhe",
            "speed_pu": s,
            "lock_time_s": t,
            "locked_50ms": float(t <= 0.05),
            "pi_lock": float(j == 2),
        }
        for j, (s, t) in enumerate(zip(speeds, t_lock))
    ]
    wide = _wide(rows)
    table = cold_table(wide).set_index("speed_pu")
    assert table.loc["0.1", "fraction_locked_50ms"] == pytest.approx(1 / 3)
    assert table.loc["1", "fraction_locked_50ms"] == pytest.approx(2 / 3)
    assert table.loc["all", "fraction_locked_50ms"] == pytest.approx(3 / 6)
    assert table.loc["all", "pi_locks"] == 1 and table.loc["all", "never_locked"] == 2
    assert table.loc["0.1", "lock_time_median_ms"] == pytest.approx(60.0)


def test_goal_figure_writes_its_table(tmp_path):
    params = {
        f"c{k}": {"estimator": "mhe", "profile": "torque_step", "start": "warm", "motor": k} for k in range(3)
    }
    long = pd.DataFrame([{"case": c, "seed": 0, "metric": "theta_err_rms_deg", "value": v}
                         for c, v in zip(params, [1.0, 2.0, 4.0])])  # fmt: skip
    paths = figure_goals(FigureInput(table=long, series={}, params=params, out_dir=tmp_path))
    assert [p.name for p in paths] == ["generalization_goals.csv", "generalization_goals.png"]
    table = pd.read_csv(paths[0])
    assert table.loc[0, "fraction_within"] == pytest.approx(2 / 3) and table.loc[0, "worst"] == 4.0


@pytest.mark.parametrize(("name", "option"), [("af-observer", "inverter_dv"), ("direct", "inverter_drop")])
def test_nameplate_inverter_data_give_the_drives_compensation(name, option):
    from mhe_drive.drive.family import scaled_drive
    from mhe_drive.experiments.generalization import _estimator

    drive = scaled_drive(motor_family(2, 0)[1])
    assert drive.inverter.dv > 0.0
    given = _estimator(name, drive, cold=False, inverter_data="nameplate")
    none = _estimator(name, drive, cold=False, inverter_data="none")
    assert isinstance(given, SensorView) and isinstance(none, SensorView)
    assert getattr(given.inner.config, option) == pytest.approx(drive.inverter.dv, rel=1e-15)
    assert getattr(none.inner.config, option) == 0.0

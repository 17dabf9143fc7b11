"""The ``mhe`` estimator (paper 001) and its Q-PLL, open loop on recorded data and closed loop."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from mhe_drive.drive.events import Feedback
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import InverterModel, clarke_currents
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.estimators.mhe import make_estimator
from mhe_drive.estimators.pll import QuadraturePLL, pll_error
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.signals import wrap_to_pi
from mhe_drive.simulate import simulate
from solvers import available_solvers

DRIVE = drive_parameters("andersson2018")
MOTOR = DRIVE.motor
Ts = DRIVE.Ts
#: paper 001's Q-PLL bandwidth, for the tests of the estimator as the paper runs it on its drive
#: (with the nameplate default, 100 Hz at 8 kHz, the angle passes more flux-angle ripple near
#: a torque step and slips through a full turn near zero speed in the sensorless reversal)
PAPER = {"pll_bandwidth": 20.0}


@pytest.fixture(scope="module")
def torque_step_log():
    """0.2 s of the 001 torque-step profile with sensor feedback, as a recorded log."""
    run = simulate(DRIVE, get_profile("andersson2018-torque-step"), duration=0.2, seed=3)
    return run, RecordedLog(t=run.t, Ts=Ts, v_ab=run.v_ab, i_abc=run.i_abc_meas)


def run_log(est: Estimator, run, log) -> dict[str, np.ndarray]:
    est.reset(float(run.theta[0]), float(run.omega[0]))
    out: dict[str, list] = {"theta": [], "omega": [], "i_ab": [], "ok": []}
    for m in measurements(log):
        e = est.step(m)
        out["theta"].append(e.theta)
        out["omega"].append(e.omega)
        out["i_ab"].append(e.i_ab)
        out["ok"].append(e.ok)
    return {k: np.array(v) for k, v in out.items()}


# -- Q-PLL ---------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(
    mag=st.floats(1e-3, 1e3),
    theta=st.floats(-10, 10),
    theta_hat=st.floats(-10, 10),
)
def test_pll_error_is_sin_of_twice_the_angle_error(mag: float, theta: float, theta_hat: float) -> None:
    """001 eq. 8 with x_3^2 (not x_2^2): e = sin(2 (theta - theta_hat)), whatever the magnitude."""
    e = pll_error(mag * math.cos(theta), mag * math.sin(theta), theta_hat)
    assert e == pytest.approx(math.sin(2 * (theta - theta_hat)), abs=1e-9)


def test_pll_small_signal_response_is_eq_9() -> None:
    """A 2 degree angle step: the discrete PLL follows (s K_p + K_i) / (s^2 + s K_p + K_i)."""
    h, f_b = 1e-5, 20.0
    pll = QuadraturePLL(h, f_b)
    step = math.radians(2.0)
    pll.reset(0.0, 0.0)
    n = 8000
    th = np.array([pll.update(math.cos(step), math.sin(step))[0] for _ in range(n)])
    t = np.arange(n) * h
    _, y = scipy.signal.step(([pll.K_p, pll.K_i], [1.0, pll.K_p, pll.K_i]), T=t)
    np.testing.assert_allclose(th, step * y, atol=0.01 * step)
    assert pll.K_p == pytest.approx(math.sqrt(2) * 2 * math.pi * f_b)


def test_pll_tracks_a_reversal_through_zero_speed() -> None:
    """The double angle keeps the lock when the flux vector reverses its rotation; the lag is
    the type-2 loop's acceleration error alpha / K_i (no slip of pi)."""
    pll = QuadraturePLL(Ts, 20.0)
    t = np.arange(16000) * Ts
    omega = 300.0 * np.cos(2 * math.pi * 0.5 * t)
    theta = np.cumsum(omega) * Ts
    pll.reset(float(theta[0]), float(omega[0]))
    est = np.array([pll.update(math.cos(a), math.sin(a))[0] for a in theta])
    alpha_max = 300.0 * 2 * math.pi * 0.5
    assert np.abs(wrap_to_pi(est - theta)).max() < 1.05 * alpha_max / pll.K_i


# -- options -------------------------------------------------------------------------------


def test_unknown_and_bad_options_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="horizon.*allowed.*'N'"):
        make_estimator(MOTOR, Ts, horizon=3)
    with pytest.raises(ConfigError, match="N = 0"):
        make_estimator(MOTOR, Ts, N=0)
    with pytest.raises(ConfigError, match="solver = 'gurobi'"):
        make_estimator(MOTOR, Ts, solver="gurobi")
    with pytest.raises(ConfigError, match="prior"):
        make_estimator(MOTOR, Ts, prior="smooth")
    with pytest.raises(ConfigError, match="solver_settings"):
        make_estimator(MOTOR, Ts, solver="osqp", solver_settings={"options": {"no_such_option": 1}})
    with pytest.raises(ConfigError, match="sigma_v"):
        make_estimator(replace(MOTOR, R=0.0), Ts)


def test_clarke_completes_a_missing_phase() -> None:
    i_abc = np.array([3.0, -1.0, -2.0])
    full, ok = clarke_currents(i_abc)
    two, ok2 = clarke_currents(np.array([3.0, np.nan, -2.0]))
    assert ok and ok2
    np.testing.assert_allclose(two, full, atol=1e-12)
    np.testing.assert_allclose(full, [3.0, (-1.0 + 2.0) / math.sqrt(3)], atol=1e-12)
    assert not clarke_currents(np.array([3.0, np.nan, np.nan]))[1]


# -- open loop on a recorded log -----------------------------------------------------------


def test_open_loop_on_a_log_tracks_angle_and_current(torque_step_log) -> None:
    run, log = torque_step_log
    est = make_estimator(MOTOR, Ts, N=3, **PAPER)
    est.reset(float(run.theta[0]), float(run.omega[0]))
    psi, out_l = [], {"theta": [], "i_ab": [], "ok": []}
    for m in measurements(log):
        e = est.step(m)
        out_l["theta"].append(e.theta)
        out_l["i_ab"].append(e.i_ab)
        out_l["ok"].append(e.ok)
        psi.append(math.hypot(est._x[2], est._x[3]) * MOTOR.L_q)
    out = {k: np.array(v) for k, v in out_l.items()}
    err = np.degrees(np.abs(wrap_to_pi(out["theta"] - run.theta)))
    assert out["ok"].all()
    # active-flux magnitude (001 eq. 1) before and after the step (the commanded voltage
    # misses the inverter's dead-time and on-state drops: about 2.5 V of 33 V back-EMF)
    lam_a = MOTOR.psi_f + (MOTOR.L_d - MOTOR.L_q) * run.i_dq[:, 0]
    for sl in (slice(600, 800), slice(1400, 1600)):
        np.testing.assert_allclose(np.array(psi)[sl], lam_a[sl], rtol=0.15)
    assert err[400:].max() < 6.0  # 50 ms on: torque step at 0.1 s included
    assert np.sqrt(np.mean(err[400:] ** 2)) < 2.0
    # the current estimate is no worse than the 0.3 A-noise measurement
    i_err = out["i_ab"] - run.i_ab
    a, b, c = run.i_abc_meas.T
    i_meas_err = np.column_stack([(2 * a - b - c) / 3, (b - c) / math.sqrt(3)]) - run.i_ab
    assert np.std(i_err[400:]) < np.std(i_meas_err[400:])


def test_unconstrained_with_kalman_prior_is_the_kalman_filter(torque_step_log) -> None:
    """Estimator level: x_T of the unconstrained window equals the filter run alongside."""
    run, log = torque_step_log
    est = make_estimator(MOTOR, Ts, N=4, constrained=False, prior="kalman", solver="kkt-riccati")
    est.reset(float(run.theta[0]), float(run.omega[0]))
    for m in list(measurements(log))[:300]:
        e = est.step(m)
        np.testing.assert_allclose(e.i_ab, est.window.x_filt[:2], rtol=0, atol=1e-8)


BACKENDS = [s for s in available_solvers() if s != "qpsolvers:quadprog"]
FAST = {"kkt-riccati", "osqp", "clarabel"}  # the default run; the others with -m slow
FIRST_ORDER = ("osqp", "qpsolvers:osqp", "qpsolvers:scs")


@pytest.mark.parametrize(
    "backend",
    [
        b
        if b in FAST
        else pytest.param(
            b,
            marks=[pytest.mark.slow]
            + (
                [
                    pytest.mark.xfail(
                        reason="HiGHS through qpsolvers returns an error status on about 10 % of these"
                        " windows (the estimator flags those samples)"
                    )
                ]
                if b == "qpsolvers:highs"
                else []
            ),
        )
        for b in BACKENDS
    ],
)
def test_every_backend_gives_the_same_estimates(torque_step_log, backend: str) -> None:
    """0.2 s, N = 3, constrained: every backend's angle within its tolerance of kkt-riccati's."""
    run, log = torque_step_log
    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9}
    ref = run_log(make_estimator(MOTOR, Ts, N=3, solver_settings=tight), run, log)
    eps = 1e-6 if backend in FIRST_ORDER else 1e-8
    qp = {"eps_abs": eps, "eps_rel": eps}
    out = run_log(make_estimator(MOTOR, Ts, N=3, solver=backend, solver_settings=qp), run, log)
    assert out["ok"].all()
    tol = 1e-3 if backend in FIRST_ORDER else 1e-5  # rad
    assert np.abs(wrap_to_pi(out["theta"] - ref["theta"])).max() < tol
    np.testing.assert_allclose(out["i_ab"], ref["i_ab"], atol=50 * tol)


def test_quadprog_needs_a_definite_hessian_and_failures_are_flagged(torque_step_log) -> None:
    """quadprog rejects the window (its Hessian is only semidefinite): every sample is flagged,
    the estimate is the model prediction, and the run goes on."""
    run, log = torque_step_log
    if "qpsolvers:quadprog" not in available_solvers():
        pytest.skip("quadprog not installed")
    est = make_estimator(MOTOR, Ts, N=2, solver="qpsolvers:quadprog")
    est.reset(float(run.theta[0]), float(run.omega[0]))
    ms = list(measurements(log))[:50]
    for m in ms[:2]:  # the window (N + 1 = 3 samples) is not full yet: Kalman estimate
        e = est.step(m)
        assert e.ok and not e.info["full"]
    for m in ms[2:]:
        F, c, x_prev = est._F.copy(), est._c.copy(), est._x.copy()
        e = est.step(m)
        assert not e.ok and e.info["status"] != "solved"
        np.testing.assert_allclose(e.i_ab, (F @ x_prev + c)[:2], rtol=1e-12)


def test_missing_samples_keep_the_estimate_going(torque_step_log) -> None:
    """Dropped samples (NaN currents) are missing measurements, not errors."""
    run, log = torque_step_log
    i_abc = log.i_abc.copy()
    rng = np.random.default_rng(5)
    drop = rng.random(len(log)) < 0.05
    i_abc[drop] = np.nan
    out = run_log(make_estimator(MOTOR, Ts, N=3, **PAPER), run, replace(log, i_abc=i_abc))
    assert out["ok"].all()
    assert np.degrees(np.abs(wrap_to_pi(out["theta"] - run.theta)))[400:].max() < 8.0


def test_constraint_activity_is_reported(torque_step_log) -> None:
    """A 600 A spike on phase a: the w box binds at the newest transition (multiplier on the
    upper side), the flux states reach their bound, and the bounded window moves the
    estimate less than the unconstrained one."""
    run, log = torque_step_log
    i_abc = log.i_abc.copy()
    k_spike = 1000
    i_abc[k_spike, 0] += 600.0
    spiked = replace(log, i_abc=i_abc)
    errors = {}
    for constrained in (True, False):
        est = make_estimator(MOTOR, Ts, N=3, activity=True, constrained=constrained)
        est.reset(float(run.theta[0]), float(run.omega[0]))
        for k, m in enumerate(measurements(spiked)):
            e = est.step(m)
            if k == k_spike:
                errors[constrained] = float(np.abs(e.i_ab - run.i_ab[k]).max())
                if constrained:
                    act = e.info["activity"]
                    groups = act.groups()
                    assert groups["w1"][-1] and act.w_upper[-1, 0] and act.y_w[-1, 0] > 0
                    assert groups["x4"].any() or groups["poly"].any()
                    x = est._x
                    assert np.all(x <= est.bounds.x_ub + 1e-6) and np.all(x >= est.bounds.x_lb - 1e-6)
                else:
                    assert "activity" not in e.info or not e.info["activity"].is_active
                break
    assert errors[True] < errors[False]


def test_closed_loop_sensorless_short_run() -> None:
    """Sensorless FOC on the estimate: 0.3 s of the torque step at 1000 rpm stays locked."""
    est = make_estimator(MOTOR, Ts, N=2)
    run = simulate(
        DRIVE,
        get_profile("andersson2018-torque-step"),
        duration=0.3,
        estimator=est,
        feedback=Feedback.SENSORLESS,
    )
    err = np.degrees(np.abs(wrap_to_pi(run.theta_hat - run.theta)))
    assert run.ok.all()
    assert err.max() < 10.0
    assert abs(run.T_e[-1] - 65.0) < 10.0  # the torque reaches the reference


def test_measurement_protocol_fields() -> None:
    est = make_estimator(MOTOR, Ts)
    assert isinstance(est, Estimator)
    assert est.provides == frozenset({"theta", "omega", "i_ab"})
    m = Measurement(k=0, t=0.0, Ts=Ts, i_abc=np.zeros(3), v_ab_prev=np.zeros(2), v_ab=np.zeros(2))
    e = est.step(m)
    assert e.ok and e.theta == 0.0


def test_inverter_error_enters_the_model_input() -> None:
    """With ``inverter_dv`` the next transition's ``c = B_d u + L y`` takes
    ``u = v_ab + dv_ab(i_hat)``: the difference from an uncompensated estimator fed the same
    sample is ``B_d dv_ab`` (the same speed, the same estimate)."""
    from formulations.active_flux import discrete_model

    dv, band = 2.56, 1.5
    i_abc = np.array([0.6, -0.2, -0.4])
    m = Measurement(k=0, t=0.0, Ts=Ts, i_abc=i_abc, v_ab_prev=np.zeros(2), v_ab=np.array([3.0, -1.0]))
    # started at the given state (no flying start): the first sample forms the transition
    plain = make_estimator(MOTOR, Ts, N=2, acquisition=False)
    comp = make_estimator(MOTOR, Ts, N=2, inverter_dv=dv, inverter_band=band, acquisition=False)
    e_plain, e_comp = plain.step(m), comp.step(m)
    assert e_plain.omega == e_comp.omega
    np.testing.assert_array_equal(plain._x, comp._x)
    _, B_d, _ = discrete_model(e_comp.omega, MOTOR.R, MOTOR.L_q, Ts)
    err = InverterModel(dv=dv, i_band=band).error_ab(comp._x[:2])
    assert np.abs(err).max() > 0.1
    np.testing.assert_allclose(comp._c - plain._c, B_d @ err, rtol=1e-12, atol=1e-15)
    with pytest.raises(ConfigError, match="inverter_dv"):
        make_estimator(MOTOR, Ts, inverter_dv=-1.0)
    with pytest.raises(ConfigError, match="inverter_band"):
        make_estimator(MOTOR, Ts, inverter_band=0.0)


def test_compiled_inverter_error_is_the_inverter_model() -> None:
    from mhe_drive.signals import inverter_error_ab

    rng = np.random.default_rng(11)
    model = InverterModel(dv=2.56, i_band=1.5)
    for i_ab in rng.normal(scale=2.0, size=(50, 2)):
        out = np.array(inverter_error_ab(float(i_ab[0]), float(i_ab[1]), model.dv, model.i_band))
        np.testing.assert_allclose(out, model.error_ab(i_ab), rtol=1e-12, atol=1e-14)


def test_model_is_formed_at_the_pll_integrator_speed_by_default() -> None:
    """``model_speed = "integrator"``: the next transition ``F = A_d - L C`` is that of the
    Q-PLL's integrator ``omega_I``; ``"pll"``: of its output (which differs by ``K_p e``)."""
    from formulations.active_flux import luenberger_transition

    i_abc = np.array([0.0, 0.0, 0.0])
    m = Measurement(k=0, t=0.0, Ts=Ts, i_abc=i_abc, v_ab_prev=np.zeros(2), v_ab=np.array([1.0, 0.5]))
    for speed in ("integrator", "pll"):
        est = make_estimator(MOTOR, Ts, N=2, model_speed=speed)
        est.reset(theta0=0.3, omega0=200.0)
        est.window.x_filt[2:] = est.window.x_filt[2:] @ np.array(
            [[0.9, 0.2], [-0.2, 0.9]]
        )  # off the PLL angle
        e = est.step(m)
        omega = est.pll.omega_I if speed == "integrator" else e.omega
        assert abs(est.pll.omega_I - e.omega) > 1.0
        F, c = np.empty((4, 4)), np.empty(4)
        cfg = est.config
        y, valid = clarke_currents(i_abc)
        luenberger_transition(
            omega, MOTOR.R, MOTOR.L_q, Ts, cfg.terms, cfg.kappa, cfg.zeta, est._omega_c,
            np.array([1.0, 0.5]), y, valid, F, c,
        )  # fmt: skip
        np.testing.assert_allclose(est._F, F, rtol=1e-12, atol=1e-15)
    with pytest.raises(ConfigError, match="model_speed"):
        make_estimator(MOTOR, Ts, model_speed="filtered")


def _reversal_profile(rpm: float, ramp: float):
    """Speed imposed at ``rpm``, ramped to ``-rpm`` over ``[0.1, 0.1 + ramp]`` s, no load."""
    from mhe_drive.drive.profiles import Profile, Table, rpm_to_omega

    w = rpm_to_omega(rpm, MOTOR.n_p)
    return Profile(
        name="test-reversal",
        description="no-load reversal",
        drive="andersson2018",
        duration=0.2 + ramp,
        mode="torque",
        torque_ref=Table.constant(0.0),
        speed=Table((0.0, 0.1, 0.1 + ramp), (w, w, -w)),
    )


@pytest.mark.parametrize("seed", [5, 1])
def test_sensorless_no_load_reversal_keeps_the_angle(seed: int) -> None:
    """The 001 reversal's ramp (2000 rpm/s) from 300 to -300 rpm, sensorless, N = 5, the
    inverter error compensated: the estimate never slips by 90 degrees or more (where the
    double-angle Q-PLL would lock on theta + pi) and is back within 10 degrees after it.
    (With ``model_speed = "pll"`` seed 5 of this run locks on theta + pi.)"""
    inv = DRIVE.inverter
    est = make_estimator(
        MOTOR,
        Ts,
        N=5,
        inverter_dv=inv.V_dc * inv.T_i / inv.T_sw + inv.V_on,
        inverter_band=inv.i_band,
        **PAPER,
    )
    run = simulate(
        DRIVE, _reversal_profile(300.0, 0.3), estimator=est, feedback=Feedback.SENSORLESS, seed=seed
    )
    err = np.degrees(np.abs(wrap_to_pi(run.theta_hat - run.theta)))
    assert err[run.t > 0.02].max() < 90.0
    assert err[run.t > 0.45].max() < 10.0


# -- arrival model and window speed --------------------------------------------------------


def test_plant_arrival_model_runs_the_plant_kalman_filter(torque_step_log) -> None:
    """``arrival_model = "plant"``: the filter alongside predicts with ``A_d, B_d u`` at the
    model speed (no Luenberger term), and the unconstrained window with the "kalman" prior is
    no longer that filter (nor the exact one)."""
    from formulations.mhe import kalman_predict

    run, log = torque_step_log
    est = make_estimator(
        MOTOR, Ts, N=2, constrained=False, prior="kalman", arrival_model="plant", solver="kkt-riccati"
    )
    exact = make_estimator(MOTOR, Ts, N=2, constrained=False, prior="kalman", solver="kkt-riccati")
    est.reset(float(run.theta[0]), float(run.omega[0]))
    exact.reset(float(run.theta[0]), float(run.omega[0]))
    gap = 0.0
    for m in list(measurements(log))[:200]:
        A, b = est._A_plant.copy(), est._b_plant.copy()
        x_f, P_f = est.window.x_filt.copy(), est.window.P_filt.copy()
        e, e_exact = est.step(m), exact.step(m)
        if m.k > 0:
            xbar, Pi = kalman_predict(A, b, x_f, P_f, est.weights.Q_w)
            np.testing.assert_allclose(est.window.prior_x[-1], xbar, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(est.window.prior_P[-1], Pi, rtol=1e-12, atol=1e-15)
        # the plant transition is the window's without its Luenberger term (-L C)
        L = est._A_plant - est._F
        assert np.abs(L[:, 2:]).max() == 0.0 and np.abs(L[:, :2]).max() > 0.0
        if e.info["full"]:
            gap = max(gap, float(np.abs(e.i_ab - est.window.x_filt[:2]).max()))
            gap = max(gap, float(np.abs(e.i_ab - e_exact.i_ab).max()))
    assert gap > 1e-3


def test_latest_window_speed_forms_every_stage_at_the_newest_speed(torque_step_log) -> None:
    """``window_speed = "latest"``: after each step every stage is the transition at the model
    speed of the newest one (all stages equal where measured); ``"sample"`` keeps each stage's
    own speed (the stages differ as the speed estimate moves)."""
    run, log = torque_step_log
    ms = list(measurements(log))[:120]
    for window_speed in ("latest", "sample"):
        est = make_estimator(MOTOR, Ts, N=4, window_speed=window_speed)
        est.reset(float(run.theta[0]), float(run.omega[0]))
        for m in ms:
            est.step(m)
        A = est.window.A
        same = all(np.array_equal(A[k], A[-1]) for k in range(len(A) - 1))
        assert same == (window_speed == "latest")


def test_arrival_model_and_window_speed_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="arrival_model = 'exact'"):
        make_estimator(MOTOR, Ts, arrival_model="exact")
    with pytest.raises(ConfigError, match="window_speed = 'newest'"):
        make_estimator(MOTOR, Ts, window_speed="newest")

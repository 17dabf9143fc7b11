"""The stateful virtual-flux observer (paper 000) on synthetic drive data from a fine integration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators._common import CompensatorGains, InverterModel, OffsetCompensator
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.estimators.registry import make_estimator as make_named
from mhe_drive.estimators.virtual_flux import make_estimator

MOTOR = MotorParameters(n_p=5, R=0.4, L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491)  # 000 Table I
TS = 50e-6
OMEGA = 1400 * 2 * math.pi / 60 * 5  # 1400 rpm, electrical
TABLE_I_ERROR = replace(MOTOR, R=0.0, L_d=1.2 * MOTOR.L_d, L_q=1.4 * MOTOR.L_q, psi_f=1.1 * MOTOR.psi_f)


def park(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s], [-s, c]])


def synthetic_run(motor, *, n, omega, i_dq_ref, rng, noise=0.0, sensed=(0,), n_sub=20, theta0=0.3):
    """The plant ``d lambda_dq/dt = P(theta) v_ab - R i - omega J lambda`` integrated by RK4 with
    ``n_sub`` sub-steps per sample; voltage constant in alpha-beta over each sample, set open loop
    to the steady state of ``i_dq_ref(k)``. Yields ``(Measurement, i_dq_true)``."""
    L = np.diag([motor.L_d, motor.L_q])
    L_inv = np.linalg.inv(L)
    psi = np.array([motor.psi_f, 0.0])
    Jm = np.array([[0.0, -1.0], [1.0, 0.0]])
    lam = L @ np.asarray(i_dq_ref(0), dtype=float) + psi
    v_prev = np.zeros(2)
    h = TS / n_sub

    def f(lam, theta, v_ab):
        return park(theta) @ v_ab - motor.R * L_inv @ (lam - psi) - omega * Jm @ lam

    for k in range(n):
        theta = theta0 + omega * k * TS
        i_dq = L_inv @ (lam - psi)
        T_inv = np.array([[1.0, 0.0], [-0.5, math.sqrt(3) / 2], [-0.5, -math.sqrt(3) / 2]])
        i_abc = T_inv @ park(theta).T @ i_dq + noise * rng.normal(size=3)
        i_abc[[p for p in range(3) if p not in sensed]] = np.nan
        ref = np.asarray(i_dq_ref(k), dtype=float)
        v_dq = motor.R * ref + omega * Jm @ (L @ ref + psi)
        v_ab = park(theta + 0.5 * omega * TS).T @ v_dq
        meas = Measurement(
            k=k, t=k * TS, Ts=TS, i_abc=i_abc, v_ab_prev=v_prev, v_ab=v_ab, theta=theta, omega=omega
        )
        yield meas, i_dq
        for j in range(n_sub):
            t = theta + omega * j * h
            k1 = f(lam, t, v_ab)
            k2 = f(lam + 0.5 * h * k1, t + 0.5 * omega * h, v_ab)
            k3 = f(lam + 0.5 * h * k2, t + 0.5 * omega * h, v_ab)
            k4 = f(lam + h * k3, t + omega * h, v_ab)
            lam = lam + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        v_prev = v_ab


def run(est, motor=MOTOR, **kw):
    errors, oks, infos = [], [], []
    for meas, i_dq in synthetic_run(motor, **kw):
        e = est.step(meas)
        errors.append(park(meas.theta) @ e.i_ab - i_dq)
        oks.append(e.ok)
        infos.append(e.info)
    return np.array(errors), np.array(oks), infos


def step_ref(k: int) -> tuple[float, float]:
    return (0.0, 0.0) if k < 200 else (0.0, 10.0)


def test_tracks_the_currents_with_the_exact_model() -> None:
    """Exact model (R i included), noise-free: the estimate follows a 10 A step."""
    est = make_estimator(MOTOR, TS, rho=10.0, phase="a", resistive_drop=True, comp_bandwidth=0.0)
    err, ok, _ = run(est, n=1200, omega=OMEGA, i_dq_ref=step_ref, rng=np.random.default_rng(0))
    assert ok[1:].all()
    rms = np.sqrt(np.mean(err[800:] ** 2, axis=0))
    assert np.all(rms < 0.1), rms  # amperes; i_dq itself moves by 10 A


def test_small_rho_amplifies_sensor_noise() -> None:
    """With rho in A^2/Wb^2 (SI, the literal 000 eq. 20) the weak direction of J_h (condition
    number 1e2-1e3 at 1400 rpm) is held by rho only: 0.05 A of sensor noise becomes amperes of
    estimation error at rho = 0.01, a fraction of an ampere at rho = 10."""
    kw = {"n": 1500, "omega": OMEGA, "i_dq_ref": lambda k: (0.0, 10.0), "noise": 0.05}
    rms = {}
    for rho in (10.0, 0.01):
        est = make_estimator(MOTOR, TS, rho=rho, resistive_drop=True, comp_bandwidth=0.0)
        err, _, _ = run(est, rng=np.random.default_rng(11), **kw)
        rms[rho] = float(np.sqrt(np.mean(err[500:] ** 2)))
    assert rms[10.0] < 3 * 0.05
    assert rms[0.01] > 20 * 0.05
    # the current metric (rho on L^-1 d_lambda) puts rho = 0.01 where the flux metric's 70 is
    est = make_estimator(
        MOTOR, TS, rho=0.01, filter_metric="current", resistive_drop=True, comp_bandwidth=0.0
    )
    err, _, _ = run(est, rng=np.random.default_rng(11), **kw)
    assert float(np.sqrt(np.mean(err[500:] ** 2))) < rms[0.01] / 5


def test_compensation_removes_the_table_i_error_bias() -> None:
    """With the Table I parameter errors the uncompensated estimate is biased by amperes; the PI
    compensation brings the steady-state mean error down by an order of magnitude."""
    kw = {"n": 3000, "omega": OMEGA, "i_dq_ref": lambda k: (0.0, 10.0), "rng": np.random.default_rng(1)}
    bias = {}
    for f_c in (0.0, 100.0):
        est = make_estimator(TABLE_I_ERROR, TS, rho=10.0, comp_bandwidth=f_c)
        err, ok, _ = run(est, motor=MOTOR, **kw)
        assert ok[1:].all()
        bias[f_c] = np.linalg.norm(err[-500:].mean(axis=0))
    assert bias[0.0] > 1.0
    assert bias[100.0] < 0.1 * bias[0.0]


def test_newton_and_qp_backends_give_the_same_estimates() -> None:
    tight = {"eps_abs": 1e-10, "eps_rel": 1e-10}
    ests = {
        "newton": make_estimator(MOTOR, TS, rho=10.0),
        "osqp": make_estimator(MOTOR, TS, rho=10.0, solver="osqp", solver_settings=tight),
        "kkt-riccati": make_estimator(MOTOR, TS, rho=10.0, solver="kkt-riccati", solver_settings=tight),
    }
    out = {}
    for name, est in ests.items():
        rows = []
        gen = synthetic_run(MOTOR, n=300, omega=OMEGA, i_dq_ref=step_ref, rng=np.random.default_rng(2))
        for meas, _ in gen:
            rows.append(est.step(meas).i_ab)
        out[name] = np.array(rows)
    for name in ("osqp", "kkt-riccati"):
        np.testing.assert_allclose(out[name], out["newton"], atol=1e-6 * 10)  # 1e-6 of 10 A


def test_current_bounds_hold_and_change_nothing_while_inactive() -> None:
    kw = {"n": 500, "omega": OMEGA, "i_dq_ref": step_ref}
    free = make_estimator(MOTOR, TS, rho=10.0, comp_bandwidth=0.0)
    tight = {"eps_abs": 1e-10, "eps_rel": 1e-10}
    loose = make_estimator(
        MOTOR, TS, rho=10.0, comp_bandwidth=0.0, current_bounds=([-50, -50], [50, 50]), solver_settings=tight
    )
    capped = make_estimator(MOTOR, TS, rho=10.0, comp_bandwidth=0.0, current_bounds=([-20, -20], [20, 6]))
    out = {}
    for name, est in (("free", free), ("loose", loose), ("capped", capped)):
        err, ok, infos = run(est, rng=np.random.default_rng(3), **kw)
        assert ok[1:].all()
        out[name] = (err, np.array([info["i_dq"] for info in infos]))
    np.testing.assert_allclose(out["loose"][0], out["free"][0], atol=1e-4)  # 1e-5 of 10 A
    assert out["capped"][1][:, 1].max() <= 6.0 + 1e-6
    assert out["free"][1][:, 1].max() > 9.0  # the cap did bind


def test_failed_solve_keeps_the_prediction_and_flags_the_sample() -> None:
    """rho = 0 at standstill: the Hessian is singular (000 Theorem 3), Newton reports failure."""
    est = make_estimator(MOTOR, TS, rho=0.0, comp_bandwidth=0.0, resistive_drop=False)
    _, ok, infos = run(est, n=20, omega=0.0, i_dq_ref=lambda k: (0.0, 5.0), rng=np.random.default_rng(4))
    assert not ok[1:].any()
    lam = np.array([info["lambda_dq"] for info in infos])
    # the prediction from lambda = psi_r at standstill with v = R i: lambda advances by Ts R i_q per sample
    np.testing.assert_allclose(np.diff(lam[1:, 1]), TS * MOTOR.R * 5.0, rtol=1e-9)


def test_auto_phase_follows_the_sensor_that_is_left() -> None:
    est = make_estimator(MOTOR, TS, rho=10.0, resistive_drop=True, comp_bandwidth=0.0)
    kw = {"n": 1000, "omega": OMEGA, "i_dq_ref": lambda k: (0.0, 10.0), "sensed": (0, 1, 2)}
    used, errs = [], []
    for meas, i_dq in synthetic_run(MOTOR, rng=np.random.default_rng(5), **kw):
        if meas.k >= 600:  # phases a and b lost
            meas = replace(meas, i_abc=np.where([True, True, False], np.nan, meas.i_abc))
        e = est.step(meas)
        used.append(e.info["phase"])
        errs.append(park(meas.theta) @ e.i_ab - i_dq)
    assert used[500] == 0 and used[-1] == 2
    assert np.sqrt(np.mean(np.array(errs[500:600]) ** 2)) < 0.1
    assert np.sqrt(np.mean(np.array(errs[700:]) ** 2)) < 0.1


def test_compensator_integrates_the_projected_error() -> None:
    comp = OffsetCompensator(CompensatorGains(K_p=2.0, K_i=100.0), TS)
    c = np.array([math.cos(0.4), -math.sin(0.4)])
    u1 = comp.update(0.5, c)
    u2 = comp.update(0.5, c)
    np.testing.assert_allclose(u1, 2.0 * 0.5 * c + 100.0 * TS * 0.5 * c)
    np.testing.assert_allclose(u2, 2.0 * 0.5 * c + 100.0 * 2 * TS * 0.5 * c)
    g = CompensatorGains.from_bandwidth(0.0117, 20.0)
    w = 2 * math.pi * 20.0
    assert g.K_p == pytest.approx(4 * 0.0117 * w) and g.K_i == pytest.approx(2 * 0.0117 * w**2)


def test_protocol_registry_and_position_sensor() -> None:
    est = make_named("virtual-flux", MOTOR, TS)
    assert isinstance(est, Estimator) and est.provides == frozenset({"i_ab"})
    meas = Measurement(
        k=0, t=0.0, Ts=TS, i_abc=np.array([1.0, np.nan, np.nan]), v_ab_prev=np.zeros(2), v_ab=np.zeros(2)
    )
    with pytest.raises(ConfigError, match="encoder"):
        est.step(meas)
    fixed = make_estimator(MOTOR, TS, phase="b")
    with pytest.raises(ConfigError, match="'b'"):
        fixed.step(replace(meas, theta=0.0, omega=0.0))
    with pytest.raises(ConfigError, match="no phase is sensed"):
        est.step(replace(meas, theta=0.0, omega=0.0, i_abc=np.full(3, np.nan)))


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"roh": 1.0}, "unknown option 'roh'; allowed: .*'rho'"),
        ({"rho": -1.0}, "rho"),
        ({"rho": True}, "rho"),
        ({"phase": "d"}, "phase"),
        ({"solver": "nope"}, "solver = 'nope'"),
        ({"solver": "newton", "flux_bounds": ([0, -1], [1, 1])}, "newton"),
        ({"gamma": 0.0}, "gamma"),
        ({"gamma": "1/lambda_min"}, "gamma"),
        ({"solver": "clarabel", "gamma": "1/lambda_max"}, "gamma and eps set the Newton iteration"),
        ({"solver": "osqp", "eps": 0.1}, "gamma and eps set the Newton iteration"),
        ({"max_iter": 0}, "max_iter"),
        ({"transition": "rk4"}, "transition"),
        ({"comp_bandwidth": -1.0}, "comp_bandwidth"),
        ({"current_bounds": ([1, 1], [0, 0]), "solver": "osqp"}, "current_bounds"),
    ],
)
def test_bad_options_raise_config_error(options: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_estimator(MOTOR, TS, **options)


def test_reset_returns_to_the_initial_state() -> None:
    est = make_estimator(MOTOR, TS)
    gen = list(synthetic_run(MOTOR, n=50, omega=OMEGA, i_dq_ref=step_ref, rng=np.random.default_rng(6)))
    first = [est.step(m).i_ab for m, _ in gen]
    est.reset()
    again = [est.step(m).i_ab for m, _ in gen]
    np.testing.assert_array_equal(first, again)


def test_inverter_model_is_the_clarke_transform_of_the_phase_errors() -> None:
    inv = InverterModel(dv=2.1, i_band=0.1)
    # phase a positive, b and c negative and outside the band: e_abc = (-dv, +dv, +dv)
    np.testing.assert_allclose(inv.error_ab(np.array([10.0, 0.0])), [-4.0 / 3.0 * 2.1, 0.0], atol=1e-12)
    # inside the band the error is linear in the current, and an ideal inverter has none
    small = np.array([0.01, 0.0])
    np.testing.assert_allclose(inv.error_ab(small), -2.1 / 0.1 * small, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(InverterModel().error_ab(np.array([5.0, -3.0])), 0.0)
    with pytest.raises(ConfigError, match="inverter_band"):
        make_estimator(MOTOR, TS, inverter_dv=2.1, inverter_band=0.0)


# -- a motor nobody tuned the observer for ---------------------------------------------------------


def scaled_drive(R_pu: float, Ts: float, saliency: float | None = None):
    """The paper 000 drive with ``R`` at ``R_pu`` per unit (of ``omega_rated psi_f / I_rated``),
    sampled every ``Ts``, optionally with ``L_q = saliency L_d``."""
    from mhe_drive.drive.sets import drive_parameters

    d = drive_parameters("eull2020")
    m = d.motor
    w_r = d.rated.omega(m.n_p)
    motor = replace(m, R=R_pu * w_r * m.psi_f / d.rated.current, L_q=saliency * m.L_d if saliency else m.L_q)
    inverter = replace(d.inverter, T_sw=Ts)
    control = replace(d.control, f_i=min(1e3, 0.05 / Ts))
    return replace(d, motor=motor, Ts=Ts, inverter=inverter, control=control)


def open_loop(drive, estimator, *, duration: float = 0.15, speed_pu: float = 0.5):
    """``i_q`` 0 -> rated at 0.05 s, speed imposed; the observer alongside the sensor-fed drive."""
    from mhe_drive.drive.events import Feedback
    from mhe_drive.drive.profiles import Profile, Table
    from mhe_drive.simulate import simulate

    profile = Profile(
        name="step", description="", drive=drive.name, duration=duration, mode="current",
        i_q_ref=Table.steps(0.0, [(0.05, drive.rated.current)]),
        speed=Table.constant(speed_pu * drive.rated.omega(drive.motor.n_p)),
    )  # fmt: skip
    return simulate(drive, profile, estimator=estimator, feedback=Feedback.SENSORS, seed=0)


def current_error_pct(res, drive) -> np.ndarray:
    T = np.array([[1.0, -0.5, -0.5], [0.0, math.sqrt(3) / 2, -math.sqrt(3) / 2]]) * (2.0 / 3.0)
    i_ab = res.i_abc @ T.T
    return 100.0 * np.linalg.norm(res.i_ab_hat - i_ab, axis=1) / drive.rated.current


def test_high_resistance_motor_tracks_with_the_defaults() -> None:
    """R at 7 % per unit (the paper's motor has 1.2 %): the default model carries R i; the
    paper's neglect of it leaves a steady error of about a quarter of rated current."""
    drive = scaled_drive(0.07, 50e-6)
    est = make_named("virtual-flux", drive.motor, drive.Ts, phase="a")
    res = open_loop(drive, est)
    err = current_error_pct(res, drive)[res.t >= 0.1]
    assert np.isfinite(err).all() and np.sqrt(np.mean(err**2)) < 5.0
    assert not np.any(res.info["reset"])


@pytest.mark.parametrize("rho", [0.01, 10.0])
def test_a_diverging_combination_flags_and_resets_instead_of_raising(rho: float) -> None:
    """A salient motor at 8 kHz with the paper's Euler model and 400 Hz compensation diverged
    (to 1e100 A marked ok; with rho = 0.01 to inf, and the problem check raised)."""
    drive = scaled_drive(0.07, 125e-6, saliency=2.5)
    est = make_named(
        "virtual-flux", drive.motor, drive.Ts, phase="a", rho=rho, comp_bandwidth=400.0, transition="euler"
    )
    res = open_loop(drive, est, speed_pu=0.8)
    i_hat = np.linalg.norm(res.i_ab_hat, axis=1)
    assert np.isfinite(i_hat).all()
    assert i_hat.max() <= 5.0 * drive.motor.psi_f / drive.motor.L_d
    reset = np.asarray(res.info["reset"], dtype=bool)
    assert reset.any() and not res.ok[reset].any()


def test_an_absurd_current_sample_is_flagged_and_tracking_goes_on() -> None:
    est = make_estimator(MOTOR, TS, phase="a")
    out = []
    for meas, i_dq in synthetic_run(MOTOR, n=1500, omega=OMEGA, i_dq_ref=lambda k: (0.0, 10.0),
                                    rng=np.random.default_rng(7), noise=0.05):  # fmt: skip
        if meas.k == 1000:
            meas = replace(meas, i_abc=np.array([1e300, np.nan, np.nan]))
        e = est.step(meas)
        out.append((e.ok, np.linalg.norm(park(meas.theta) @ e.i_ab - i_dq), e.info["locked"]))
    ok, err, locked = (np.array(v) for v in zip(*out))
    assert not ok[1000] and np.isfinite(err).all()
    # the glitch moved nothing: the error keeps converging from where it was
    assert err[1000:1100].max() <= 1.05 * err[990:1000].max()
    assert err[-100:].mean() < 0.7 * err[990:1000].mean()
    assert not locked[:10].any() and locked[-100:].all()


def test_locked_once_the_estimate_matches_the_measured_phase() -> None:
    """Started at zero current with 10 A flowing: not locked until the estimate has converged."""
    est = make_estimator(MOTOR, TS, phase="a")
    locked, err = [], []
    for meas, i_dq in synthetic_run(MOTOR, n=2000, omega=OMEGA, i_dq_ref=lambda k: (0.0, 10.0),
                                    rng=np.random.default_rng(8), noise=0.05):  # fmt: skip
        e = est.step(meas)
        locked.append(e.info["locked"])
        err.append(np.linalg.norm(park(meas.theta) @ e.i_ab - i_dq))
    first = int(np.argmax(locked))
    assert not locked[0] and locked[first] and all(locked[first + 200 :])
    assert err[0] > 5.0 and np.mean(err[-200:]) < 0.5

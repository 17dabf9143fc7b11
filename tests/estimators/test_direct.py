"""Direct estimator with selective, FIR and dual-PLL filters (paper 002) on exact synthetic data.

The data come from the exact flux model: ``lambda_ab(t)`` from prescribed ``theta(t)`` and
``i_dq(t)``, the interval-average voltage ``v_k = (lambda(t_{k+1}) - lambda(t_k)) / Ts +
R mean(i)`` with the mean by a fine Simpson rule, so the estimator never sees its own
discretization as the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import simpson

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError, ParameterError
from mhe_drive.estimators._common import clarke_currents
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.estimators.direct import make_estimator
from mhe_drive.estimators.dual_pll import DualPLL, DualPLLParameters
from mhe_drive.estimators.registry import make_estimator as make_by_name

MOTOR = MotorParameters(n_p=5, R=0.4, L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491)
Ts = 50e-6
OMEGA_BASE = 5 * 2 * math.pi * 30  # 1800 rpm, electrical


def motion(t: np.ndarray, omega0: float, accel: float, theta0: float = 0.3):
    """Angle, speed and dq currents: i_q = 5 A plus a rotating 5 kHz 0.3 A component."""
    theta = theta0 + omega0 * t + 0.5 * accel * t**2
    omega = omega0 + accel * t
    w_hf = 2 * math.pi * 5e3
    i_dq = np.stack([0.3 * np.cos(w_hf * t), 5.0 + 0.3 * np.sin(w_hf * t)])
    return theta, omega, i_dq


def to_ab(theta: np.ndarray, x_dq: np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([c * x_dq[0] - s * x_dq[1], s * x_dq[0] + c * x_dq[1]])


def synthetic(n: int, omega0: float, accel: float = 0.0):
    t = np.arange(n + 1) * Ts
    theta, omega, i_dq = motion(t, omega0, accel)
    lam_dq = np.stack([MOTOR.L_d * i_dq[0] + MOTOR.psi_f, MOTOR.L_q * i_dq[1]])
    lam_ab = to_ab(theta, lam_dq)
    i_ab = to_ab(theta, i_dq)
    sub = np.linspace(0.0, Ts, 33)
    v_ab = np.empty((n, 2))
    for k in range(n):
        th_s, _, idq_s = motion(t[k] + sub, omega0, accel)
        mean_i = simpson(to_ab(th_s, idq_s), x=t[k] + sub, axis=1) / Ts
        v_ab[k] = (lam_ab[:, k + 1] - lam_ab[:, k]) / Ts + MOTOR.R * mean_i
    return t, theta, omega, i_ab.T, v_ab


def measurements(t, i_ab, v_ab, n):
    for k in range(n):
        ia = i_ab[k, 0]
        ib = -0.5 * i_ab[k, 0] + math.sqrt(3) / 2 * i_ab[k, 1]
        yield Measurement(
            k=k,
            t=float(t[k]),
            Ts=Ts,
            i_abc=np.array([ia, ib, -ia - ib]),
            v_ab_prev=v_ab[k - 1] if k else np.zeros(2),
            v_ab=v_ab[k],
        )


def run(est, data, n, *, offset_at: int | None = None, d_theta: float = 0.0, d_omega: float = 0.0):
    t, theta, omega, i_ab, v_ab = data
    est.reset(float(theta[0]), float(omega[0]))
    err = np.zeros((n, 2))
    ests = []
    for k, meas in enumerate(measurements(t, i_ab, v_ab, n)):
        if k == offset_at:
            est.reset(float(theta[k]) + d_theta, float(omega[k]) + d_omega)
        e = est.step(meas)
        ests.append(e)
        err[k] = math.remainder(e.theta - theta[k], 2 * math.pi), e.omega - omega[k]
    return err, ests


@pytest.fixture(scope="module")
def data_600():
    return synthetic(300, omega0=600.0, accel=2e4)


@pytest.mark.parametrize("output_filter", ["none", "fir", "dual-pll"])
def test_exact_data_are_tracked(data_600, output_filter: str) -> None:
    est = make_estimator(MOTOR, Ts, output_filter=output_filter, omega_base=OMEGA_BASE)
    assert isinstance(est, Estimator)
    err, ests = run(est, data_600, 300)
    # accelerating at 1 rad/s per sample from a reset that assumed constant speed. After the
    # filters' start-up: the raw speed is the mean speed of the last interval (half a sample,
    # 0.5 rad/s, behind), the PLL's speed low-pass lags by a further a/(k3 Ts)
    settled = err[40:]
    assert np.abs(err[1:, 0]).max() < 2e-3  # rad
    assert np.abs(settled[:, 1]).max() < {"none": 0.7, "fir": 1.0, "dual-pll": 4.0}[output_filter]  # rad/s
    assert all(e.ok for e in ests[1:])
    assert min(e.info["rho"] for e in ests[1:]) > 100.0


def test_registry_builds_it() -> None:
    est = make_by_name("direct", MOTOR, Ts, output_filter="none")
    assert est.provides == frozenset({"theta", "omega"})


def test_no_output_filter_removes_an_injected_error_in_one_sample(data_600) -> None:
    """002 section IV-B: without output filter a 10 % position or speed error lasts one sample."""
    est = make_estimator(MOTOR, Ts, output_filter="none", omega_base=OMEGA_BASE)
    for d_theta, d_omega in (
        (0.1 * math.pi, 0.0),
        (0.0, 0.1 * OMEGA_BASE),
        (0.1 * math.pi, 0.1 * OMEGA_BASE),
    ):
        err, _ = run(est, data_600, 120, offset_at=100, d_theta=d_theta, d_omega=d_omega)
        assert err[100, 0] == pytest.approx(d_theta, abs=1e-3)
        assert err[100, 1] == pytest.approx(d_omega, abs=0.5)
        assert abs(err[101, 0]) < 2e-3 * 0.1 * math.pi + 1e-3
        assert abs(err[101, 1]) < 1.0


def test_fir_removes_a_position_error_linearly(data_600) -> None:
    """FIR N = 10: the stored erroneous angles are replaced one per sample (a moving average)."""
    est = make_estimator(MOTOR, Ts, output_filter="fir", fir_N=10, omega_base=OMEGA_BASE)
    d = 0.1 * math.pi
    err, _ = run(est, data_600, 130, offset_at=100, d_theta=d)
    frac = err[100:113, 0] / d
    expected = np.clip((11 - np.arange(13)) / 11, 0, None)
    np.testing.assert_allclose(frac, expected, atol=0.01)


def test_dual_pll_position_error_decays_with_its_bandwidth(data_600) -> None:
    est = make_estimator(MOTOR, Ts, output_filter="dual-pll", pll_bandwidth=1000.0, omega_base=OMEGA_BASE)
    d = 0.1 * math.pi
    err, _ = run(est, data_600, 140, offset_at=100, d_theta=d)
    m = np.arange(20)
    expected = np.exp(-2 * math.pi * 1000.0 * Ts * m)  # ZOH-equivalent first-order loop
    np.testing.assert_allclose(err[100:120, 0] / d, expected, atol=0.02)


def test_dual_pll_filter_transfer_functions() -> None:
    """Noise on theta* is low-passed at k1 and noise on omega* at k3 (002 eq. 12-13)."""
    rng = np.random.default_rng(12)
    p = DualPLLParameters(f_bw=1000.0)
    pll = DualPLL(p, Ts)
    pll.reset(0.0, 0.0)
    n = 40000
    th_noise, om_noise = 0.01 * rng.normal(size=n), 10.0 * rng.normal(size=n)
    out = np.array([pll.update(a, b) for a, b in zip(th_noise, om_noise)])
    # a first-order ZOH low-pass with pole q = exp(-k Ts) has output variance (1 - q)/(1 + q) sigma^2
    q1, q3 = math.exp(-p.k1 * Ts), math.exp(-p.k3 * Ts)
    assert np.std(out[1000:, 0]) == pytest.approx(0.01 * math.sqrt((1 - q1) / (1 + q1)), rel=0.15)
    assert np.std(out[1000:, 1]) == pytest.approx(10.0 * math.sqrt((1 - q3) / (1 + q3)), rel=0.15)


def test_dual_pll_removes_a_speed_offset_with_the_slow_loop() -> None:
    """omega* biased by +20 rad/s relative to the angle increments: omega_f loses the bias at k2."""
    p = DualPLLParameters(f_bw=1000.0)
    pll = DualPLL(p, Ts)
    w = 300.0
    pll.reset(0.0, w)
    n = int(10 / p.k2 / Ts)  # ten slow time constants
    for k in range(1, n):
        th, om = pll.update(math.remainder(w * k * Ts, 2 * math.pi), w + 20.0)
    assert om == pytest.approx(w, abs=0.05)
    assert math.remainder(th - w * (n - 1) * Ts, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)


def test_selective_filter_replaces_weak_samples_by_the_guess(data_600) -> None:
    est = make_estimator(MOTOR, Ts, output_filter="none", rho_min=1e9, omega_base=OMEGA_BASE)
    t, theta, omega, _, _ = data_600
    err, ests = run(est, data_600, 20)
    assert all(e.info["rejected"] and not e.ok for e in ests[1:])
    # every sample is the extrapolated guess: constant speed omega[0], angle theta[0] + k Ts omega[0]
    k = np.arange(20)
    np.testing.assert_allclose([e.omega for e in ests], omega[0])
    np.testing.assert_allclose(
        np.remainder(np.array([e.theta for e in ests]) - theta[0] - k * Ts * omega[0] + 1, 2 * math.pi),
        1.0,
        atol=1e-9,
    )


def test_bounded_fir_agrees_with_closed_form_when_no_bound_is_active(data_600) -> None:
    closed = make_estimator(MOTOR, Ts, output_filter="fir", omega_base=OMEGA_BASE)
    bounded = make_estimator(
        MOTOR, Ts, output_filter="fir", omega_base=OMEGA_BASE, alpha_max=1e7, omega_max=1e4
    )
    e1, _ = run(closed, data_600, 60)
    e2, ests = run(bounded, data_600, 60)
    assert all(e.info["filter_ok"] for e in ests[1:])
    np.testing.assert_allclose(e2, e1, atol=1e-6)


def test_bounded_fir_holds_the_speed_bound(data_600) -> None:
    est = make_estimator(MOTOR, Ts, output_filter="fir", omega_base=OMEGA_BASE, omega_max=500.0)
    _, ests = run(est, data_600, 40)
    assert max(e.omega for e in ests[1:]) <= 500.0 + 1e-6  # ests[0] is the reset state


def test_two_sensed_phases_give_the_same_current() -> None:
    i_abc = np.array([3.0, -1.0, -2.0])
    est = make_estimator(MOTOR, Ts)
    ref, _ = clarke_currents(i_abc)
    for s in range(3):
        partial = i_abc.copy()
        partial[s] = np.nan
        est.reset()
        est._sensed = None
        meas = Measurement(k=0, t=0.0, Ts=Ts, i_abc=partial, v_ab_prev=np.zeros(2), v_ab=np.zeros(2))
        np.testing.assert_allclose(est._currents(meas), ref, rtol=1e-12)
        np.testing.assert_allclose(clarke_currents(partial)[0], ref, rtol=1e-12)


def test_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="'rho_mn'.*allowed.*rho_min"):
        make_estimator(MOTOR, Ts, rho_mn=3.0)
    with pytest.raises(ConfigError, match="output_filter"):
        make_estimator(MOTOR, Ts, output_filter="kalman")
    with pytest.raises(ConfigError, match="fir_N"):
        make_estimator(MOTOR, Ts, fir_N=-1)
    with pytest.raises(ConfigError, match="solver = 'nope'"):
        make_estimator(MOTOR, Ts, omega_max=100.0, solver="nope")
    with pytest.raises(ConfigError, match="rho_min"):
        make_estimator(MOTOR, Ts, rho_min=-1.0)
    with pytest.raises(ParameterError, match="Ts"):
        make_estimator(MOTOR, 0.0)


def test_inverter_drop_compensation_removes_the_dead_time_bias() -> None:
    """The plant gets the command plus the dead-time error ``-dv T sign(i_abc)``; the estimator
    sees the command. Compensating ``dv`` removes the resulting error."""
    from mhe_drive.signals import clarke, inverse_clarke

    dv = 2.4  # (T_i / T_sw) V_dc of preindl2020 [V]
    t, theta, omega, i_ab, v_applied = synthetic(200, omega0=200.0)
    v_cmd = v_applied.copy()
    for k in range(200):
        i_mean = 0.5 * (i_ab[k] + i_ab[k + 1])
        v_cmd[k] += dv * np.array(clarke(*np.sign(inverse_clarke(*i_mean))))  # what was commanded
    data = (t, theta, omega, i_ab, v_cmd)
    plain = make_estimator(MOTOR, Ts, output_filter="fir", omega_base=OMEGA_BASE)
    comp = make_estimator(MOTOR, Ts, output_filter="fir", omega_base=OMEGA_BASE, inverter_drop=dv)
    e_plain, _ = run(plain, data, 200)
    e_comp, _ = run(comp, data, 200)
    worst_plain = np.abs(e_plain[20:]).max(axis=0)
    worst_comp = np.abs(e_comp[20:]).max(axis=0)
    assert worst_plain[0] > 10 * worst_comp[0]
    assert worst_comp[0] < 2e-3 and worst_comp[1] < 1.0


def test_gauss_newton_option_tracks_exact_data(data_600) -> None:
    est = make_estimator(MOTOR, Ts, output_filter="none", hessian="gauss-newton", omega_base=OMEGA_BASE)
    err, ests = run(est, data_600, 100)
    assert np.abs(err[1:, 0]).max() < 1e-3 and all(e.ok for e in ests[1:])
    with pytest.raises(ConfigError, match="hessian"):
        make_estimator(MOTOR, Ts, hessian="bfgs")


def test_rejected_samples_are_extrapolated_with_either_guess(data_600) -> None:
    """Every sample rejected: with either guess the output is the reset state extrapolated at
    constant speed (the FIR's window then holds exactly that motion)."""
    for guess in ("filtered", "raw"):
        est = make_estimator(MOTOR, Ts, output_filter="fir", rho_min=1e9, guess=guess, omega_base=OMEGA_BASE)
        _, ests = run(est, data_600, 30)
        t, theta, omega, _, _ = data_600
        k = np.arange(30)
        np.testing.assert_allclose([e.omega for e in ests], omega[0], atol=1e-9)
        np.testing.assert_allclose(
            np.remainder(np.array([e.theta for e in ests]) - theta[0] - k * Ts * omega[0] + 1, 2 * math.pi),
            1.0,
            atol=1e-9,
        )
    with pytest.raises(ConfigError, match="guess"):
        make_estimator(MOTOR, Ts, guess="previous")


def test_nameplate_defaults_run_sensorless_through_standstill_and_a_speed_step() -> None:
    """Factory defaults (motor parameters only) in closed loop on the preindl2020 drive: the
    Fig. 5 profile's first 40 ms (standstill with injection, then -0.6 pu)."""
    from mhe_drive.drive.events import Feedback
    from mhe_drive.drive.profiles import get_profile
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.simulate import simulate

    drive = drive_parameters("preindl2020")
    est = make_by_name("direct", drive.motor, drive.Ts)
    res = simulate(
        drive, get_profile("preindl2020-speed"), estimator=est, feedback=Feedback.SENSORLESS, duration=0.04
    )
    err = np.remainder(res.theta_hat - res.theta + math.pi, 2 * math.pi) - math.pi
    assert np.abs(err).max() < 1.0  # rad: never losing lock (pi/2 and beyond)
    assert res.omega[-1] < -0.5 * drive.rated.omega(drive.motor.n_p) * 0.6  # following the step


def test_a_zero_newton_determinant_is_not_a_division_by_zero() -> None:
    """Before: ZeroDivisionError (a family motor at zero current from the guess (0, 0), a
    recorded log without ground truth): the closed-form eigenvalue was positive but the
    determinant rounded to zero. Now the sample is the guess, status not convex."""
    from formulations.direct import DirectModel, NewtonSettings, NewtonStatus, solve_newton

    model = DirectModel(
        L_d=0.0017801089385390484,
        L_q=0.0051855065311869645,
        psi_f=0.07946718393471443,
        Omega=785.3981633974482,
    )
    settings = NewtonSettings(hessian="hybrid", theta_domain=math.pi / 4)
    i_ab, di_ab = np.array([-3.469446951953614e-18, 0.0]), np.array([755.7732274781331, 0.0])
    v_bar = np.array([-53.476393282276035, -32.29215684577574])
    res = solve_newton(model, 0.0, 0.0, i_ab, di_ab, v_bar, settings)
    assert res.status is NewtonStatus.NOT_CONVEX and (res.theta, res.omega) == (0.0, 0.0)

"""The one-sensor linear Luenberger current observer (paper 000's baseline)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.estimators.linear_observer import error_lyapunov_exponent, error_transition, make_estimator
from mhe_drive.estimators.registry import make_estimator as make_named

MOTOR = MotorParameters(n_p=5, R=0.4, L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491)
TS = 50e-6
OMEGA = 1400 * 2 * math.pi / 60 * 5
T_INV = np.array([[1.0, 0.0], [-0.5, math.sqrt(3) / 2], [-0.5, -math.sqrt(3) / 2]])


def park(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s], [-s, c]])


def exact_run(motor, *, n, omega, i_q, noise, rng, theta0=0.2):
    """Steady state of the plant at ``i_dq = (0, i_q)`` and constant speed: the exact currents
    and the voltage that holds them (the average over each interval of the back-EMF-balancing
    dq voltage, constant in alpha-beta over the interval: the integral of P(theta)' v_dq)."""
    L = np.diag([motor.L_d, motor.L_q])
    psi = np.array([motor.psi_f, 0.0])
    Jm = np.array([[0.0, -1.0], [1.0, 0.0]])
    i_dq = np.array([0.0, i_q])
    v_dq = motor.R * i_dq + omega * Jm @ (L @ i_dq + psi)
    delta = omega * TS
    sinc = math.sin(delta / 2) / (delta / 2) if delta else 1.0
    v_prev = np.zeros(2)
    for k in range(n):
        theta = theta0 + omega * k * TS
        i_abc = T_INV @ park(theta).T @ i_dq + noise * rng.normal(size=3)
        i_abc[1:] = np.nan
        v_ab = sinc * park(theta + delta / 2).T @ v_dq
        yield Measurement(
            k=k, t=k * TS, Ts=TS, i_abc=i_abc, v_ab_prev=v_prev, v_ab=v_ab, theta=theta, omega=omega
        )
        v_prev = v_ab


@pytest.mark.parametrize("motor", [MOTOR, replace(MOTOR, L_d=11.7e-3, L_q=11.7e-3)], ids=["ipm", "isotropic"])
def test_error_dynamics_are_stable_over_the_speed_range(motor: MotorParameters) -> None:
    for omega in (0.0, 50.0, 400.0, OMEGA, 2 * OMEGA, 4 * OMEGA):
        for gain in (0.05, 0.27, 1.9):
            assert error_lyapunov_exponent(motor, TS, omega, gain, n=1500) < 0


def test_lyapunov_exponent_of_the_unmeasured_direction_at_standstill() -> None:
    """At standstill the measured direction is fixed: the other error direction decays only
    through R, with the L/R time constant (000 section I); the exponent is its log."""
    iso = replace(MOTOR, L_d=11.7e-3, L_q=11.7e-3)
    lam = error_lyapunov_exponent(iso, TS, 0.0, 0.27, n=4000)
    assert lam == pytest.approx(math.log(1 - TS * iso.R / iso.L_d), rel=1e-6)
    np.testing.assert_allclose(error_transition(iso, TS, 0.0), (1 - TS * iso.R / iso.L_d) * np.eye(2))


def test_converges_to_the_steady_state_currents() -> None:
    rng = np.random.default_rng(0)
    est = make_estimator(MOTOR, TS, comp_bandwidth=0.0)
    errs = []
    for meas in exact_run(MOTOR, n=4000, omega=OMEGA, i_q=10.0, noise=0.0, rng=rng):
        e = est.step(meas)
        errs.append(park(meas.theta) @ e.i_ab - np.array([0.0, 10.0]))
    errs = np.array(errs)
    assert np.linalg.norm(errs[0]) > 5  # starts from zero current
    assert np.sqrt(np.mean(errs[-500:] ** 2)) < 0.1
    # the slow direction decays with about the L/R time constant (26-32 ms): after 3 of them
    # the error is below 10 %, but not after one
    assert np.linalg.norm(errs[600]) > 0.2 * np.linalg.norm(errs[0])


def test_compensation_removes_a_parameter_error_bias() -> None:
    rng = np.random.default_rng(1)
    wrong = replace(MOTOR, psi_f=1.1 * MOTOR.psi_f, L_q=1.4 * MOTOR.L_q)
    bias = {}
    for f_c in (0.0, 100.0):
        est = make_estimator(wrong, TS, comp_bandwidth=f_c)
        errs = [
            park(m.theta) @ est.step(m).i_ab - np.array([0.0, 10.0])
            for m in exact_run(MOTOR, n=4000, omega=OMEGA, i_q=10.0, noise=0.0, rng=rng)
        ]
        bias[f_c] = float(np.linalg.norm(np.mean(errs[-500:], axis=0)))
    assert bias[0.0] > 1.0
    assert bias[100.0] < 0.1 * bias[0.0]


def test_protocol_and_registry() -> None:
    est = make_named("linear-observer", MOTOR, TS)
    assert isinstance(est, Estimator) and est.provides == frozenset({"i_ab"})
    meas = Measurement(
        k=0,
        t=0.0,
        Ts=TS,
        i_abc=np.full(3, np.nan),
        v_ab_prev=np.zeros(2),
        v_ab=np.zeros(2),
        theta=0.0,
        omega=0.0,
    )
    with pytest.raises(ConfigError, match="no phase is sensed"):
        est.step(meas)
    with pytest.raises(ConfigError, match="encoder"):
        est.step(replace(meas, theta=np.nan, i_abc=np.array([1.0, np.nan, np.nan])))


def test_absurd_sample_is_flagged_and_an_exploding_prediction_resets() -> None:
    est = make_named("linear-observer", MOTOR, TS, phase="a")
    base = Measurement(
        k=0, t=0.0, Ts=TS, i_abc=np.array([0.0, np.nan, np.nan]), v_ab_prev=np.zeros(2),
        v_ab=np.zeros(2), theta=0.0, omega=0.0,
    )  # fmt: skip
    assert est.step(base).ok and not est.step(base).info["locked"]
    glitch = est.step(replace(base, i_abc=np.array([1e300, np.nan, np.nan])))
    assert not glitch.ok and np.isfinite(glitch.i_ab).all() and not glitch.info["reset"]
    huge = est.step(replace(base, v_ab_prev=np.array([1e12, 0.0])))  # the prediction explodes
    assert not huge.ok and huge.info["reset"] and np.all(huge.i_ab == 0.0)
    states = [est.step(base) for _ in range(40)]
    assert all(e.ok for e in states) and states[-1].info["locked"]


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"bandwith": 10.0}, "unknown option 'bandwith'; allowed: .*'bandwidth'"),
        ({"gain": 2.0}, "gain"),
        ({"gain": 0.0}, "gain"),
        ({"bandwidth": -5.0}, "bandwidth"),
        ({"phase": 0}, "phase"),
        ({"comp_damping": 0.0}, "comp_damping"),
    ],
)
def test_bad_options(options: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        make_estimator(MOTOR, TS, **options)


def test_gain_from_bandwidth() -> None:
    est = make_estimator(MOTOR, TS, bandwidth=1000.0)
    assert est.gain == pytest.approx(1 - math.exp(-2 * math.pi * 1000.0 * TS))
    assert make_estimator(MOTOR, TS, gain=0.4).gain == 0.4

"""Direct estimation residual, derivatives, Newton and robustness factor (paper 002 eq. 2, 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formulations.direct import (
    DirectModel,
    NewtonSettings,
    NewtonStatus,
    cost_derivatives,
    lambda_min_2x2,
    residual,
    robustness_factor,
    solve_newton,
)
from mhe_drive.signals import park_matrix
from solvers.errors import InvalidProblemError

# preindl2020 (002 Table I); Omega = 1800 rpm electrical
MODEL = DirectModel(L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491, Omega=5 * 2 * math.pi * 30)


def flux_ab(model: DirectModel, theta: float, i_ab: np.ndarray) -> np.ndarray:
    """002 eq. 4 written with the Park transform, independently of the residual's algebra."""
    P_T = park_matrix(theta).T
    L = np.diag([model.L_d, model.L_q])
    return P_T @ (L @ (P_T.T @ i_ab) + np.array([model.psi_f, 0.0]))


def random_point(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    z = np.array([rng.uniform(-1, 1), rng.uniform(-1.2, 1.2)])
    i_ab = rng.normal(size=2) * 8.0
    di_ab = rng.normal(size=2) * 2e4
    v_bar = rng.normal(size=2) * 200.0
    return z, i_ab, di_ab, v_bar


def test_residual_is_flux_derivative_minus_voltage() -> None:
    """r + v_bar equals d lambda_ab/dt along theta = theta0 + omega t, i = i(t) (central differences)."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        theta0, omega = rng.uniform(-math.pi, math.pi), rng.uniform(-1500, 1500)
        a0, a1, a2 = rng.normal(size=(3, 2)) * np.array([5.0, 3e3, 4e6])[:, None]

        def i_of(t: float, a0: np.ndarray = a0, a1: np.ndarray = a1, a2: np.ndarray = a2) -> np.ndarray:
            return a0 + a1 * t + a2 * t * t

        t, h = 1e-4, 1e-7
        dlam = (flux_ab(MODEL, theta0 + omega * (t + h), i_of(t + h))
                - flux_ab(MODEL, theta0 + omega * (t - h), i_of(t - h))) / (2 * h)  # fmt: skip
        di = a1 + 2 * a2 * t
        v_bar = rng.normal(size=2) * 100
        r = residual(MODEL, theta0 + omega * t, omega, i_of(t), di, v_bar)
        np.testing.assert_allclose(r + v_bar, dlam, rtol=1e-7, atol=1e-9 * np.abs(dlam).max())


def test_gradient_and_hessian_match_finite_differences() -> None:
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(50):
        z, i_ab, di_ab, v_bar = random_point(rng)
        d = cost_derivatives(MODEL, z, i_ab, di_ab, v_bar)
        g_fd = np.empty(2)
        H_fd = np.empty((2, 2))
        for j, e in enumerate(np.eye(2)):
            plus = cost_derivatives(MODEL, z + h * e, i_ab, di_ab, v_bar)
            minus = cost_derivatives(MODEL, z - h * e, i_ab, di_ab, v_bar)
            g_fd[j] = (plus.cost - minus.cost) / (2 * h)
            H_fd[:, j] = (plus.grad - minus.grad) / (2 * h)
        np.testing.assert_allclose(d.grad, g_fd, rtol=1e-6, atol=1e-6 * np.abs(d.grad).max())
        np.testing.assert_allclose(d.hess, H_fd, rtol=1e-6, atol=1e-6 * np.abs(d.hess).max())
        # Jacobian of the residual, and the cost's definition
        J_fd = np.column_stack(
            [
                (
                    residual(MODEL, *MODEL.denormalize(*(z + h * e)), i_ab, di_ab, v_bar)
                    - residual(MODEL, *MODEL.denormalize(*(z - h * e)), i_ab, di_ab, v_bar)
                )
                / (2 * h)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(d.J, J_fd, rtol=1e-6, atol=1e-6 * np.abs(d.J).max())
        assert d.cost == pytest.approx(float(d.r @ d.r))


def test_hessian_is_symmetric_and_gauss_newton_at_zero_residual() -> None:
    """At an exact fit (r = 0) the Hessian is 2 J'J."""
    rng = np.random.default_rng(5)
    z, i_ab, di_ab, _ = random_point(rng)
    theta, omega = MODEL.denormalize(*z)
    v_bar = residual(MODEL, theta, omega, i_ab, di_ab, np.zeros(2))
    d = cost_derivatives(MODEL, z, i_ab, di_ab, v_bar)
    np.testing.assert_allclose(d.r, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.hess, 2 * d.J.T @ d.J, rtol=1e-12)


@given(
    h11=st.floats(-1e6, 1e6),
    h12=st.floats(-1e6, 1e6),
    h22=st.floats(-1e6, 1e6),
)
@settings(max_examples=200, deadline=None)
def test_lambda_min_closed_form_matches_eigvalsh(h11: float, h12: float, h22: float) -> None:
    ref = np.linalg.eigvalsh(np.array([[h11, h12], [h12, h22]]))[0]
    assert lambda_min_2x2(h11, h12, h22) == pytest.approx(ref, rel=1e-9, abs=1e-6)


def test_robustness_factor() -> None:
    H = np.array([[400.0**2 * 4, 0.0], [0.0, 1e7]])
    assert robustness_factor(H) == pytest.approx(400.0)
    assert robustness_factor(np.array([[1.0, 2.0], [2.0, 1.0]])) == 0.0  # indefinite
    with pytest.raises(InvalidProblemError):
        robustness_factor(np.eye(3))


@pytest.mark.parametrize("speed", [0.0, 50.0, 600.0, -900.0])
def test_newton_recovers_exact_position_and_speed(speed: float) -> None:
    """Exact data (r = 0 at the truth): Newton from a 10 % error returns the truth."""
    rng = np.random.default_rng(int(abs(speed)) + 1)
    for _ in range(10):
        theta = rng.uniform(-math.pi, math.pi)
        # rotating HF current derivative, as the injection produces at standstill
        phi = rng.uniform(0, 2 * math.pi)
        i_ab = rng.normal(size=2) * 5
        di_ab = 1e4 * np.array([math.cos(phi), math.sin(phi)])
        v_bar = residual(MODEL, theta, speed, i_ab, di_ab, np.zeros(2))
        res = solve_newton(
            MODEL,
            theta + 0.1 * math.pi,
            speed + 0.1 * MODEL.Omega,
            i_ab,
            di_ab,
            v_bar,
            NewtonSettings(max_iter=20, eps=1e-8),
        )
        if res.status is NewtonStatus.NOT_CONVEX:  # a point where the cost is not convex: guess kept
            assert res.theta == theta + 0.1 * math.pi and res.rho == 0.0
            continue
        assert res.status is NewtonStatus.CONVERGED
        assert math.remainder(res.theta - theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert res.omega == pytest.approx(speed, abs=1e-6)
        d = cost_derivatives(MODEL, np.array(MODEL.normalize(res.theta, res.omega)), i_ab, di_ab, v_bar)
        assert res.rho == pytest.approx(robustness_factor(d.hess), rel=1e-9)


def test_newton_quadratic_convergence_and_iteration_cap() -> None:
    rng = np.random.default_rng(2)
    theta, omega = 0.4, 700.0
    i_ab, di_ab = rng.normal(size=2) * 5, rng.normal(size=2) * 1e4
    v_bar = residual(MODEL, theta, omega, i_ab, di_ab, np.zeros(2))
    one = solve_newton(
        MODEL, theta + 0.2, omega + 60, i_ab, di_ab, v_bar, NewtonSettings(max_iter=1, eps=1e-12)
    )
    two = solve_newton(
        MODEL, theta + 0.2, omega + 60, i_ab, di_ab, v_bar, NewtonSettings(max_iter=2, eps=1e-12)
    )
    assert one.status is NewtonStatus.MAX_ITER and one.iterations == 1
    e1 = math.hypot(one.theta - theta, (one.omega - omega) / MODEL.Omega)
    e2 = math.hypot(two.theta - theta, (two.omega - omega) / MODEL.Omega)
    assert e2 < 10 * e1**2  # quadratic: e_{n+1} = O(e_n^2)
    assert e2 < e1 < 0.2


def test_newton_returns_guess_when_hessian_not_positive_definite() -> None:
    """Standstill without current or excitation: the cost does not depend on theta."""
    zero = np.zeros(2)
    res = solve_newton(MODEL, 1.0, 0.0, zero, zero, zero)
    assert res.status is NewtonStatus.NOT_CONVEX
    assert (res.theta, res.omega, res.rho, res.iterations) == (1.0, 0.0, 0.0, 0)


def test_newton_is_invariant_to_speed_normalization() -> None:
    rng = np.random.default_rng(9)
    i_ab, di_ab = rng.normal(size=2) * 5, rng.normal(size=2) * 1e4
    v_bar = residual(MODEL, 0.3, 400.0, i_ab, di_ab, np.zeros(2)) + rng.normal(size=2)
    other = DirectModel(MODEL.L_d, MODEL.L_q, MODEL.psi_f, Omega=100.0)
    s = NewtonSettings(max_iter=2, eps=1e-30)
    a = solve_newton(MODEL, 0.35, 420.0, i_ab, di_ab, v_bar, s)
    b = solve_newton(other, 0.35, 420.0, i_ab, di_ab, v_bar, s)
    assert a.theta == pytest.approx(b.theta, rel=1e-9)
    assert a.omega == pytest.approx(b.omega, rel=1e-9)
    assert a.rho / b.rho != pytest.approx(1.0)  # rho does carry the normalization's scale


def test_bad_parameters_raise() -> None:
    with pytest.raises(InvalidProblemError, match="L_d"):
        DirectModel(L_d=0.0, L_q=1e-3, psi_f=0.1, Omega=100.0)
    with pytest.raises(InvalidProblemError, match="Omega"):
        DirectModel(L_d=1e-3, L_q=1e-3, psi_f=0.1, Omega=math.nan)
    with pytest.raises(InvalidProblemError, match="max_iter"):
        NewtonSettings(max_iter=0)
    with pytest.raises(InvalidProblemError, match="step"):
        NewtonSettings(step=1.5)


def test_gauss_newton_hessian_is_two_jtj_and_reaches_the_same_minimum() -> None:
    rng = np.random.default_rng(13)
    z, i_ab, di_ab, v_bar = random_point(rng)
    d = cost_derivatives(MODEL, z, i_ab, di_ab, v_bar)
    np.testing.assert_allclose(d.hess_gn, 2 * d.J.T @ d.J, rtol=1e-12)
    theta, omega = 0.8, -500.0
    v_bar = residual(MODEL, theta, omega, i_ab, di_ab, np.zeros(2))
    s = NewtonSettings(max_iter=30, eps=1e-9, hessian="gauss-newton")
    res = solve_newton(MODEL, theta + 0.2, omega - 50.0, i_ab, di_ab, v_bar, s)
    assert res.status is NewtonStatus.CONVERGED
    assert res.theta == pytest.approx(theta, abs=1e-9) and res.omega == pytest.approx(omega, abs=1e-6)


def test_solution_outside_the_search_domain_returns_the_guess() -> None:
    rng = np.random.default_rng(21)
    theta, phi = 0.2, 0.7
    i_ab = rng.normal(size=2)
    di_ab = 1e4 * np.array([math.cos(phi), math.sin(phi)])
    v_bar = residual(MODEL, theta, 0.0, i_ab, di_ab, np.zeros(2))
    # at standstill theta + pi fits as well as theta (the reason for a domain narrower than pi/2)
    other = solve_newton(MODEL, theta + math.pi - 0.3, 0.0, i_ab, di_ab, v_bar, NewtonSettings(30, 1e-9))
    assert other.status is NewtonStatus.CONVERGED and other.cost < 1e-12
    assert other.theta == pytest.approx(theta + math.pi, abs=1e-9)
    narrow = solve_newton(
        MODEL, theta + 0.3, 0.0, i_ab, di_ab, v_bar, NewtonSettings(30, 1e-9, theta_domain=0.1)
    )
    assert narrow.status is NewtonStatus.OUT_OF_DOMAIN
    assert (narrow.theta, narrow.omega, narrow.rho) == (theta + 0.3, 0.0, 0.0)
    wide = solve_newton(
        MODEL, theta + 0.3, 0.0, i_ab, di_ab, v_bar, NewtonSettings(30, 1e-9, theta_domain=0.5)
    )
    assert wide.status is NewtonStatus.CONVERGED and wide.theta == pytest.approx(theta, abs=1e-9)


def test_hybrid_hessian_reaches_the_minimum_from_where_the_exact_one_gives_up() -> None:
    """A guess where the exact Hessian is indefinite: plain Newton returns it, the hybrid
    takes Gauss-Newton steps until the exact Hessian is positive definite and converges."""
    rng = np.random.default_rng(17)
    found = 0
    for _ in range(200):
        theta, omega = rng.uniform(-math.pi, math.pi), rng.uniform(-60.0, 60.0)
        phi = rng.uniform(0, 2 * math.pi)
        i_ab = rng.normal(size=2) * 10
        di_ab = 1e4 * np.array([math.cos(phi), math.sin(phi)])
        v_bar = residual(MODEL, theta, omega, i_ab, di_ab, np.zeros(2))
        guess = (theta + rng.uniform(-0.6, 0.6), omega + rng.uniform(-100, 100))
        exact = solve_newton(MODEL, *guess, i_ab, di_ab, v_bar, NewtonSettings(20, 1e-9))
        if exact.status is not NewtonStatus.NOT_CONVEX or exact.iterations:
            continue
        hybrid = solve_newton(MODEL, *guess, i_ab, di_ab, v_bar, NewtonSettings(20, 1e-9, hessian="hybrid"))
        if hybrid.status is NewtonStatus.CONVERGED and abs(hybrid.theta - theta) < 1.0:
            found += 1
            assert hybrid.theta == pytest.approx(theta, abs=1e-7)
            assert hybrid.omega == pytest.approx(omega, abs=1e-4)
            assert hybrid.rho > 0
    assert found >= 5

"""FIR least-squares output filter (paper 002 eq. 7-11), closed form and bounded QP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formulations.fir import BoundedFIRFilter, FIRFilter, fir_matrix, fir_rhs
from solvers import SolverSettings, available_solvers
from solvers.errors import InvalidProblemError

Ts = 50e-6


def window(rng: np.random.Generator, N: int, *, b: float, a: float, c: float, noise: float = 0.0):
    """Estimates of a motion with speed ``b - j a`` at sample ``k - j`` (newest first)."""
    j = np.arange(N + 1)
    omega = b - j * a + noise * rng.normal(size=N + 1)
    theta = c - Ts * (j * b - j * (j + 1) / 2 * a) + noise * 1e-3 * rng.normal(size=N + 1)
    return theta, omega


def test_matrix_rows_follow_the_equations() -> None:
    N = 3
    H = fir_matrix(N, Ts)
    assert H.shape == (3 * N + 2, 3)
    np.testing.assert_allclose(H[: N + 1], [[0, 1, 0], [-1, 1, 0], [-2, 1, 0], [-3, 1, 0]])
    np.testing.assert_allclose(H[N + 1 : 2 * N + 1], [[-Ts, Ts, 0], [-2 * Ts, Ts, 0], [-3 * Ts, Ts, 0]])
    np.testing.assert_allclose(
        H[2 * N + 1 :], [[0, 0, 1], [Ts, -Ts, 1], [3 * Ts, -2 * Ts, 1], [6 * Ts, -3 * Ts, 1]]
    )
    assert np.linalg.matrix_rank(fir_matrix(1, Ts)) == 3


@pytest.mark.parametrize("N", [1, 2, 5, 10, 20])
def test_exact_linear_speed_motion_is_reproduced(N: int) -> None:
    """Data that satisfy eq. 7-9 exactly are fitted with zero residual."""
    rng = np.random.default_rng(N)
    a, b, c = 3.0, 420.0, 0.7
    theta, omega = window(rng, N, b=b, a=a, c=c)
    xi = FIRFilter(N, Ts).fit(theta, omega)
    np.testing.assert_allclose(xi, [a, b, c], rtol=1e-9, atol=1e-9)


def test_n0_is_a_pass_through() -> None:
    xi = FIRFilter(0, Ts).fit(np.array([1.234]), np.array([-56.0]))
    assert xi[1] == pytest.approx(-56.0) and xi[2] == pytest.approx(1.234)


def test_closed_form_equals_lstsq_and_normal_equations() -> None:
    rng = np.random.default_rng(4)
    N = 10
    theta, omega = window(rng, N, b=300.0, a=-2.0, c=0.1, noise=5.0)
    f = FIRFilter(N, Ts)
    xi = f.fit(theta, omega)
    ref = np.linalg.lstsq(f.H, fir_rhs(theta, omega), rcond=None)[0]
    np.testing.assert_allclose(xi, ref, rtol=1e-9)
    np.testing.assert_allclose(f.H.T @ (f.H @ xi - fir_rhs(theta, omega)), 0.0, atol=1e-8)


def test_position_step_response_is_a_moving_average() -> None:
    """A position offset in the stored estimates is removed linearly over N + 1 samples."""
    N = 10
    f = FIRFilter(N, Ts)
    j = np.arange(N + 1)
    for m in range(N + 2):
        theta = np.where(j >= m, 0.1, 0.0)  # m new samples without the offset
        xi = f.fit(theta, np.zeros(N + 1))
        assert xi[2] == pytest.approx(0.1 * max(N + 1 - m, 0) / (N + 1), abs=1e-6)


def test_noise_is_reduced() -> None:
    rng = np.random.default_rng(8)
    N = 10
    f = FIRFilter(N, Ts)
    err = []
    for _ in range(400):
        theta, omega = window(rng, N, b=200.0, a=0.0, c=0.0, noise=10.0)
        err.append(f.fit(theta, omega)[1] - 200.0)
    # the intercept of a line fit to N + 1 points has variance 2(2N+1)/((N+1)(N+2)) sigma^2
    expected = 10.0 * math.sqrt(2 * (2 * N + 1) / ((N + 1) * (N + 2)))
    assert np.std(err) == pytest.approx(expected, rel=0.15)


SOLVERS = [s for s in ("clarabel", "osqp", "kkt", "qpsolvers:daqp") if s in available_solvers()]


@pytest.mark.parametrize("solver", SOLVERS)
def test_bounded_equals_closed_form_when_no_bound_is_active(solver: str) -> None:
    rng = np.random.default_rng(6)
    N = 10
    closed = FIRFilter(N, Ts)
    tight = SolverSettings(eps_abs=1e-9, eps_rel=1e-9)
    bounded = BoundedFIRFilter(N, Ts, alpha_max=1e7, omega_max=5e3, solver=solver, settings=tight)
    for _ in range(5):
        theta, omega = window(rng, N, b=rng.uniform(-900, 900), a=rng.uniform(-5, 5), c=0.2, noise=3.0)
        sol = bounded.solve(theta, omega)
        assert sol.status.ok
        assert abs(sol.x[0]) < 0.5 * 1e7 * Ts and abs(sol.x[1]) < 0.5 * 5e3  # far from the bounds
        xi = closed.fit(theta, omega)
        np.testing.assert_allclose(sol.x, xi, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_bounds_hold_and_match_a_reference_backend(solver: str) -> None:
    """With an active acceleration bound the fit saturates a; backends agree with each other."""
    rng = np.random.default_rng(7)
    N = 10
    theta, omega = window(rng, N, b=400.0, a=-20.0, c=0.0, noise=1.0)  # dw/dt = 4e5 rad/s^2
    alpha_max, omega_max = 1e5, 450.0
    sol = BoundedFIRFilter(N, Ts, alpha_max=alpha_max, omega_max=omega_max, solver=solver).solve(theta, omega)
    ref = BoundedFIRFilter(N, Ts, alpha_max=alpha_max, omega_max=omega_max, solver="clarabel").solve(
        theta, omega
    )
    assert sol.status.ok
    assert abs(sol.x[0]) <= alpha_max * Ts * (1 + 1e-6)
    assert sol.x[0] == pytest.approx(-alpha_max * Ts, rel=1e-5)
    assert sol.active_lower[0]
    np.testing.assert_allclose(sol.x, ref.x, rtol=1e-5, atol=1e-6)


def test_bad_input_raises() -> None:
    with pytest.raises(InvalidProblemError, match="N"):
        fir_matrix(-1, Ts)
    with pytest.raises(InvalidProblemError, match="Ts"):
        fir_matrix(3, 0.0)
    with pytest.raises(InvalidProblemError, match="equal length"):
        fir_rhs(np.zeros(3), np.zeros(4))
    with pytest.raises(InvalidProblemError, match="needs 11"):
        FIRFilter(10, Ts).fit(np.zeros(3), np.zeros(3))
    with pytest.raises(InvalidProblemError, match="alpha_max"):
        BoundedFIRFilter(3, Ts, alpha_max=-1.0)

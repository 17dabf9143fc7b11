"""Active-flux model (001 eq. 6-7), its discretization (eq. 14) and the Luenberger gain."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from formulations.active_flux import (
    active_flux_state,
    complex_to_real,
    continuous_model,
    discrete_model,
    discretize,
    luenberger_gain,
)

# andersson2018 (001 Table I)
R, L_d, L_q, psi_f = 13.2e-3, 183e-6, 416e-6, 48.1e-3
h = 125e-6  # 8 kHz
OMEGA_MAX = 4000 / 60 * 2 * math.pi * 5  # 4000 rpm, 5 pole pairs [rad/s electrical]


def test_model_matches_dq_machine_by_finite_differences() -> None:
    """With constant dq currents, x(t) from eq. 6 obeys dx/dt = A x + B v_ab (eq. 7)."""
    omega = 900.0
    i_dq = np.array([-40.0, 75.0])
    lam_dq = np.array([L_d * i_dq[0] + psi_f, L_q * i_dq[1]])
    v_dq = R * i_dq + omega * np.array([-lam_dq[1], lam_dq[0]])  # steady state: v = R i + omega J lambda

    def rot(th: float) -> np.ndarray:
        return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])

    def x_at(t: float) -> np.ndarray:
        th = 0.3 + omega * t
        return active_flux_state(th, rot(th) @ i_dq, i_dq[0], L_d, L_q, psi_f)

    t, dt = 1.7e-3, 1e-7
    dx = (x_at(t + dt) - x_at(t - dt)) / (2 * dt)
    A, B, _ = continuous_model(omega, R, L_q)
    v_ab = rot(0.3 + omega * t) @ v_dq
    np.testing.assert_allclose(dx, A @ x_at(t) + B @ v_ab, rtol=1e-6, atol=1e-3)


@pytest.mark.parametrize("omega", [0.0, 37.0, -512.0, 1500.0, OMEGA_MAX])
def test_closed_form_discretization_equals_series(omega: float) -> None:
    A, B, _ = continuous_model(omega, R, L_q)
    A_d, B_d = discretize(A, B, h, terms=3)
    A_d2, B_d2, C = discrete_model(omega, R, L_q, h, terms=3)
    np.testing.assert_allclose(A_d2, A_d, rtol=0, atol=1e-14)
    np.testing.assert_allclose(B_d2, B_d, rtol=1e-13)
    np.testing.assert_array_equal(C, np.hstack([np.eye(2), np.zeros((2, 2))]))


def test_series_converges_to_zero_order_hold() -> None:
    """Many terms reproduce expm; three terms have a local error O(h^4) (001 eq. 14)."""
    A, B, _ = continuous_model(OMEGA_MAX, R, L_q)
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4:] = A, B

    def zoh(step: float) -> tuple[np.ndarray, np.ndarray]:
        E = scipy.linalg.expm(M * step)
        return E[:4, :4], E[:4, 4:]

    A_ex, B_ex = zoh(h)
    A_d, B_d = discretize(A, B, h, terms=20)
    np.testing.assert_allclose(A_d, A_ex, atol=1e-13)
    np.testing.assert_allclose(B_d, B_ex, rtol=1e-12)
    errs = [np.abs(discretize(A, B, s, terms=3)[0] - zoh(s)[0]).max() for s in (h, h / 2)]
    assert 14 < errs[0] / errs[1] < 18  # 2^4


def test_complex_to_real_is_a_homomorphism() -> None:
    rng = np.random.default_rng(4)
    M1 = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
    M2 = rng.standard_normal((2, 2)) + 1j * rng.standard_normal((2, 2))
    np.testing.assert_allclose(
        complex_to_real(M1 @ M2), complex_to_real(M1) @ complex_to_real(M2), atol=1e-12
    )


def test_error_dynamics_stable_over_the_speed_range() -> None:
    """rho(A_d - L C) < 1 for every speed but zero, where the flux is unobservable (rho = 1)."""
    _, _, C = discrete_model(0.0, R, L_q, h)
    for omega in np.linspace(-OMEGA_MAX, OMEGA_MAX, 801):
        A_d, _, _ = discrete_model(omega, R, L_q, h)
        L = luenberger_gain(omega, R, L_q, h)
        rho = np.abs(np.linalg.eigvals(A_d - L @ C)).max()
        if omega == 0.0:
            assert rho == pytest.approx(1.0, abs=1e-12)
        else:
            assert rho < 1.0 - 1e-9, omega
    # with a speed-estimation error of +-30 % the error dynamics stay stable (001 Fig. 3)
    for omega in np.linspace(50.0, OMEGA_MAX, 60):
        L = luenberger_gain(omega, R, L_q, h)
        for err in (-0.3, 0.3):
            A_d, _, _ = discrete_model(omega * (1 + err), R, L_q, h)
            assert np.abs(np.linalg.eigvals(A_d - L @ C)).max() < 1.0


def test_gain_places_the_designed_poles() -> None:
    omega, kappa, zeta = 1200.0, 10.0, 0.5
    oc = kappa * R / L_q
    A_d, _, C = discrete_model(omega, R, L_q, h)
    L = luenberger_gain(omega, R, L_q, h, kappa=kappa, zeta=zeta)
    sigma = zeta * omega**2 / math.sqrt(omega**2 + oc**2)
    expected = [math.exp(-kappa * R / L_q * h), np.exp((1j * omega - sigma) * h)]
    eig = np.linalg.eigvals(A_d - L @ C)
    # the real 4x4 has each complex pole and its conjugate
    for z in expected:
        assert np.min(np.abs(eig - z)) < 1e-9
        assert np.min(np.abs(eig - np.conj(z))) < 1e-9


def test_gain_is_continuous_through_zero_speed() -> None:
    L0 = luenberger_gain(0.0, R, L_q, h)
    for w in (1e-3, -1e-3):
        np.testing.assert_allclose(luenberger_gain(w, R, L_q, h), L0, atol=1e-6)
    assert np.all(L0[2:] == 0.0)

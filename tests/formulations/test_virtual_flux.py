"""The virtual-flux observer problem (000 eq. 15-23) and its identifiability / convexity analysis."""

from __future__ import annotations

import math

import numpy as np
import pytest

import solvers
from formulations.virtual_flux import J, VirtualFluxModel, phase_row, transition_matrix
from formulations.virtual_flux_analysis import (
    det_hessian,
    det_jacobian,
    det_jacobian_extended,
    hessian_grid,
    jacobian_condition,
    jacobian_grid,
    min_hessian_eigenvalue,
    singular_positions,
)
from mhe_drive.signals import inverse_clarke, inverse_park, park_matrix
from solvers.errors import InvalidProblemError

L_D, L_Q, PSI_F, TS = 10.5e-3, 12.9e-3, 0.3491, 1e-4  # eull2020 (000 Table I)


def model(**kw) -> VirtualFluxModel:
    base = {"L_d": L_D, "L_q": L_Q, "psi_f": PSI_F, "Ts": TS}
    base.update(kw)
    return VirtualFluxModel(**base)


def random_step(rng: np.random.Generator, m: VirtualFluxModel):
    theta = rng.uniform(-np.pi, np.pi)
    omega = rng.uniform(-3000.0, 3000.0)
    return m.step(
        theta_prev=theta,
        theta=theta + m.Ts * omega,
        omega=omega,
        i_prev=rng.uniform(-15, 15),
        i=rng.uniform(-15, 15),
        u_dq=rng.uniform(-300, 300, 2),
        lambda_g=m.psi_r + rng.uniform(-0.1, 0.1, 2),
    )


def test_phase_row_is_inverse_park_then_inverse_clarke(rng_seed: int = 1) -> None:
    rng = np.random.default_rng(rng_seed)
    for _ in range(20):
        theta = rng.uniform(-10, 10)
        i_dq = rng.normal(size=2)
        i_abc = inverse_clarke(*inverse_park(theta, i_dq[0], i_dq[1]))
        for s in range(3):
            assert phase_row(theta, s) @ i_dq == pytest.approx(i_abc[s], abs=1e-12)


def test_transitions() -> None:
    A = transition_matrix(700.0, TS)
    np.testing.assert_allclose(A, np.eye(2) - TS * 700.0 * J)
    np.testing.assert_allclose(transition_matrix(700.0, TS, "exact"), park_matrix(TS * 700.0))
    with pytest.raises(InvalidProblemError, match="transition"):
        transition_matrix(1.0, TS, "rk4")


def residual_jacobian_fd(step, x0: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """Central differences of the residual function (exact up to rounding: h is affine)."""
    cols = []
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        cols.append((step.residuals(x0 + e) - step.residuals(x0 - e)) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("transition", ["euler", "exact"])
def test_extended_precision_det_is_the_float64_det_made_accurate_near_zeros(transition: str) -> None:
    m = model(phase=1, transition=transition)
    TH, OM = np.meshgrid(np.linspace(0, 2 * np.pi, 91), np.linspace(-3000.0, 3000.0, 31))
    Jh = jacobian_grid(m, TH, OM)
    scale = np.linalg.norm(Jh[..., 0, :], axis=-1) * np.linalg.norm(Jh[..., 1, :], axis=-1)
    ext = det_jacobian_extended(m, TH, OM)
    # the same determinant: float64 agrees to its rounding of the rows, normwise
    assert np.max(np.abs(ext - np.linalg.det(Jh)) / scale) < 1e-14
    if transition == "euler" and np.finfo(np.longdouble).eps < 1e-18:
        # and pointwise the closed form agrees with it far below float64's floor near zeros
        closed = det_jacobian(TH, OM, L_d=L_D, L_q=L_Q, Ts=TS, phase=1)
        big = np.abs(ext) > 1e-6 * np.max(np.abs(ext))
        assert np.max(np.abs(closed[big] - ext[big]) / np.abs(ext[big])) < 1e-10


@pytest.mark.parametrize("phase", [0, 1, 2])
def test_det_jacobian_closed_form_equals_numeric(phase: int) -> None:
    rng = np.random.default_rng(10 + phase)
    m = model(phase=phase)
    for _ in range(50):
        theta = rng.uniform(-np.pi, np.pi)
        omega = rng.choice([-1, 1]) * rng.uniform(50.0, 3000.0)
        step = m.step(
            theta_prev=theta,
            theta=theta + TS * omega,
            omega=omega,
            i_prev=0.0,
            i=0.0,
            u_dq=[0.0, 0.0],
            lambda_g=m.psi_r,
        )
        numeric = np.linalg.det(residual_jacobian_fd(step, m.psi_r))
        closed = det_jacobian(theta, omega, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase)
        assert closed == pytest.approx(numeric, rel=1e-9)
        # with respect to lambda_k = A lambda_{k-1} + Ts u: J_h A^-1 (the paper's printed form)
        numeric_next = np.linalg.det(residual_jacobian_fd(step, m.psi_r) @ np.linalg.inv(step.A))
        closed_next = det_jacobian(theta, omega, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase, variable="lambda_next")
        assert closed_next == pytest.approx(numeric_next, rel=1e-9)


def test_det_jacobian_is_zero_at_standstill_for_every_angle() -> None:
    theta = np.linspace(-np.pi, np.pi, 721)
    for phase in range(3):
        det = det_jacobian(theta, 0.0, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase)
        np.testing.assert_array_equal(det, 0.0)
        m = model(phase=phase)
        dets = [np.linalg.det(m.jacobian(t, t, 0.0)) for t in theta[::40]]
        np.testing.assert_allclose(dets, 0.0, atol=1e-9 * (1 / L_D) ** 2)


@pytest.mark.parametrize("phase", [0, 1, 2])
@pytest.mark.parametrize("omega", [-2500.0, -50.0, 10.0, 733.0, 3000.0])
def test_four_zeros_per_period_match_eq21(phase: int, omega: float) -> None:
    theta = np.linspace(0.0, 2 * np.pi, 200_001)
    det = det_jacobian(theta, omega, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase)
    crossings = theta[:-1][np.sign(det[:-1]) != np.sign(det[1:])]
    zeros = singular_positions(omega, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase)
    assert crossings.size == 4 and zeros.size == 4
    np.testing.assert_allclose(np.sort(crossings), zeros, atol=2 * theta[1])
    scale = np.max(np.abs(det))
    np.testing.assert_allclose(
        det_jacobian(zeros, omega, L_d=L_D, L_q=L_Q, Ts=TS, phase=phase), 0, atol=1e-12 * scale
    )
    # the same zeros make the numerically assembled Jacobian singular
    m = model(phase=phase)
    for z in zeros:
        Jh = m.jacobian(z, z + TS * omega, omega)
        assert abs(np.linalg.det(Jh)) <= 1e-10 * scale
        assert np.linalg.cond(Jh) > 1e8


def test_isotropic_machine_has_a_tiny_never_zero_determinant() -> None:
    L = 11.7e-3
    omega = np.concatenate([np.linspace(-3000, -100, 50), np.linspace(100, 3000, 50)])
    theta = np.linspace(0, 2 * np.pi, 37)
    TH, OM = np.meshgrid(theta, omega)
    det = det_jacobian(TH, OM, L_d=L, L_q=L, Ts=TS)
    delta = TS * OM
    np.testing.assert_allclose(det, (delta * np.cos(delta) - np.sin(delta)) / L**2, rtol=1e-9)
    assert np.all(det != 0)
    # even at 1 rad/s (delta = 1e-4) it is nonzero: about -delta^3 / (3 L^2)
    assert det_jacobian(0.3, 1.0, L_d=L, L_q=L, Ts=TS) == pytest.approx(-(TS**3) / (3 * L**2), rel=1e-3)
    assert singular_positions(733.0, L_d=L, L_q=L, Ts=TS).size == 0
    # tiny: at 1400 rpm (733 rad/s) the condition number is far above the anisotropic machine's
    iso = model(L_d=L, L_q=L)
    aniso = model()
    cond_iso = jacobian_condition(iso, theta, 733.0)
    cond_aniso_median = np.median(jacobian_condition(aniso, theta, 733.0))
    assert np.min(cond_iso) > 50 * cond_aniso_median
    # with the exact rotation the isotropic problem is not identifiable at all (no coupling of the
    # measured and unmeasured alpha-beta components): the Euler model's coupling is its own artefact
    exact = model(L_d=L, L_q=L, transition="exact")
    assert all(abs(np.linalg.det(exact.jacobian(t, t + TS * 733.0, 733.0))) < 1e-6 for t in theta)


def test_hessian_positive_definite_on_the_grid_with_rho() -> None:
    theta = np.linspace(0, 2 * np.pi, 73)
    omega = np.linspace(-3000, 3000, 61)  # contains 0
    TH, OM = np.meshgrid(theta, omega)
    for rho in (0.01, 10.0):
        m = model(rho=rho)
        assert np.all(min_hessian_eigenvalue(m, TH, OM) > 0)
        assert np.all(det_hessian(m, TH, OM) > 0)
    # rho = 0: det H = 4 det(N) det(J_h)^2 -> zero at standstill (000 Theorem 3, Corollary 2)
    m0 = model()
    detH = det_hessian(m0, TH, OM)
    detJ = det_jacobian(TH, OM, L_d=L_D, L_q=L_Q, Ts=TS)
    np.testing.assert_allclose(detH, 4 * detJ**2, rtol=1e-6, atol=1e-6 * np.max(detH))
    assert np.max(np.abs(detH[omega == 0])) <= 1e-9 * np.max(detH)


def test_newton_reaches_the_minimizer_and_gamma_damps() -> None:
    rng = np.random.default_rng(3)
    m = model(rho=0.01)
    for _ in range(20):
        step = random_step(rng, m)
        res = step.newton()
        x_star = np.linalg.solve(step.P, -step.q)
        assert res.converged and res.iterations == 2  # one step to the minimizer, one to confirm
        np.testing.assert_allclose(res.lambda_prev, x_star, rtol=1e-9)
        np.testing.assert_allclose(res.lambda_dq, step.A @ x_star + step.d, rtol=1e-9)
        np.testing.assert_allclose(step.gradient(res.lambda_prev), 0, atol=1e-9 * np.abs(step.q).max())
        damped = step.newton(gamma=0.5, eps=1e-20, max_iter=200)
        assert damped.converged and damped.iterations > 10
        np.testing.assert_allclose(damped.lambda_prev, x_star, rtol=1e-9)
        # cost decreases from the start point and the start point predicts lambda_g
        np.testing.assert_allclose(step.predict(step.start()), step.lambda_g, atol=1e-14)
        assert step.cost(res.lambda_prev) <= step.cost(step.start())


def test_paper_gamma_rule_is_one_damped_step_towards_the_minimizer() -> None:
    """000 eq. 22 with gamma = 1/lambda_max(H) and eq. 23 with eps = 0.1: in SI the first step
    already meets the threshold, so the estimate is lambda_g + gamma (lambda* - lambda_g)."""
    rng = np.random.default_rng(5)
    for rho in (10.0, 0.01):
        m = model(rho=rho)
        for _ in range(10):
            step = random_step(rng, m)
            gamma = 1.0 / np.linalg.eigvalsh(step.P)[1]
            assert 1e-6 < gamma < 1e-4  # ~ L^2 / 4 for the 000 motor's ~10 mH
            res = step.newton(gamma="1/lambda_max", eps=0.1)
            assert res.converged and res.iterations == 1 and res.gamma == pytest.approx(gamma, rel=1e-12)
            x_star = np.linalg.solve(step.P, -step.q)
            lam_star = step.A @ x_star + step.d
            np.testing.assert_allclose(
                res.lambda_dq, step.lambda_g + gamma * (lam_star - step.lambda_g), rtol=1e-12, atol=1e-15
            )
    # a Hessian whose largest eigenvalue is below 1 caps the rule at a full step
    small = model(rho=0.01, L_d=30.0, L_q=40.0)
    step = random_step(rng, small)
    assert np.linalg.eigvalsh(step.P)[1] < 1.0
    assert step.newton(gamma="1/lambda_max").gamma == 1.0


def test_newton_reports_a_singular_hessian() -> None:
    m = model(rho=0.0)
    step = m.step(theta_prev=0.2, theta=0.2, omega=0.0, i_prev=1.0, i=1.0, u_dq=[0, 0], lambda_g=m.psi_r)
    res = step.newton()
    assert not res.converged and res.iterations == 0
    np.testing.assert_allclose(res.lambda_dq, step.lambda_g)


def test_exact_data_are_recovered() -> None:
    """Synthetic exact trajectory (R = 0, voltage constant in alpha-beta over each interval:
    lambda_ab advances by Ts v_ab exactly); with the exact transition and rho = 0 the
    minimizer is the true flux; with rho > 0 and lambda_g the truth as well."""
    rng = np.random.default_rng(4)
    m_true = model(phase=2)
    for rho in (0.0, 10.0):
        m = model(phase=2, rho=rho, transition="exact")
        for _ in range(10):
            omega = rng.uniform(100, 3000) * rng.choice([-1, 1])
            theta_prev = rng.uniform(-np.pi, np.pi)
            theta = theta_prev + TS * omega
            lam_prev = m_true.flux(rng.uniform(-10, 10, 2))
            v_ab = rng.uniform(-300, 300, 2)
            lam_ab = park_matrix(theta_prev).T @ lam_prev + TS * v_ab
            lam = park_matrix(theta) @ lam_ab
            i_prev = phase_row(theta_prev, 2) @ m_true.current(lam_prev)
            i = phase_row(theta, 2) @ m_true.current(lam)
            step = m.step(
                theta_prev=theta_prev,
                theta=theta,
                omega=omega,
                i_prev=i_prev,
                i=i,
                u_dq=park_matrix(theta) @ v_ab,
                lambda_g=lam,
            )
            np.testing.assert_allclose(step.residuals(lam_prev), 0, atol=1e-10)
            res = step.newton()
            np.testing.assert_allclose(res.lambda_dq, lam, rtol=1e-8)


def _agreement_case(rng: np.random.Generator):
    free = model(rho=float(rng.choice([0.01, 10.0])), phase=int(rng.integers(3)))
    wide = VirtualFluxModel(
        **{k: getattr(free, k) for k in ("L_d", "L_q", "psi_f", "Ts", "phase", "rho")},
        current_bounds=([-1e3, -1e3], [1e3, 1e3]),
        flux_bounds=([-10, -10], [10, 10]),
    )
    kw = {
        "theta_prev": (th := rng.uniform(-np.pi, np.pi)),
        "theta": th + TS * (om := rng.uniform(200, 3000) * rng.choice([-1, 1])),
        "omega": om,
        "i_prev": rng.uniform(-15, 15),
        "i": rng.uniform(-15, 15),
        "u_dq": rng.uniform(-300, 300, 2),
        "lambda_g": free.psi_r + rng.uniform(-0.05, 0.05, 2),
    }
    return free.step(**kw), wide.step(**kw), wide, kw


def rel_err(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.linalg.norm(x - ref) / np.linalg.norm(ref))


TIGHT = solvers.SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=1000)


@pytest.mark.parametrize("name", solvers.available_solvers())
def test_every_backend_agrees_with_newton(name: str) -> None:
    """Inactive bounds (every backend gets rows to work on) vs the unconstrained Newton answer."""
    rng = np.random.default_rng(5)
    for _ in range(5):
        free, wide, _, _ = _agreement_case(rng)
        ref = free.newton(eps=1e-24)
        sol = solvers.solve(wide.staged(), solver=name, settings=TIGHT)
        assert sol.status.ok, sol.status
        assert rel_err(sol.x, ref.lambda_prev) <= 1e-6
        assert rel_err(wide.predict(sol.x), ref.lambda_dq) <= 1e-6


@pytest.mark.parametrize("name", solvers.available_solvers())
def test_every_backend_respects_an_active_current_bound(name: str) -> None:
    """Bound on i_q+ below the unconstrained optimum: the solution sits on it and equals the
    equality-constrained minimizer (closed form from the KKT system of that one row)."""
    rng = np.random.default_rng(6)
    m_free = model(rho=10.0)
    kw = {"theta_prev": 0.4, "theta": 0.4 + TS * 733, "omega": 733.0, "i_prev": 3.0, "i": 4.0}
    kw.update(u_dq=[-20.0, 260.0], lambda_g=m_free.flux([0.5, 6.0]))
    free = m_free.step(**kw)
    iq_free = free.model.current(free.newton().lambda_dq)[1]
    cap = iq_free - 1.0
    m = model(rho=10.0, current_bounds=([-20, -20], [20, cap]))
    step = m.step(**kw)
    a = (m.L_inv @ step.A)[1]
    rhs = cap - (m.L_inv @ (step.d - m.psi_r))[1]
    K = np.block([[step.P, a[:, None]], [a[None, :], np.zeros((1, 1))]])
    x_ref = np.linalg.solve(K, np.concatenate([-step.q, [rhs]]))[:2]
    sol = solvers.solve(step.staged(), solver=name, settings=TIGHT)
    assert sol.status.ok
    assert rel_err(sol.x, x_ref) <= 1e-6
    assert m.current(step.predict(sol.x))[1] == pytest.approx(cap, abs=1e-5)
    del rng


def test_qp_matches_cost() -> None:
    rng = np.random.default_rng(7)
    step = random_step(rng, model(rho=0.5, N=[[2.0, 0.3], [0.3, 1.0]]))
    qp = step.qp()
    x0 = rng.normal(size=2) * 0.1 + step.model.psi_r
    x1 = x0 + rng.normal(size=2) * 0.01
    # c(x) = 1/2 x'Px + q'x + const
    assert step.cost(x1) - step.cost(x0) == pytest.approx(qp.objective(x1) - qp.objective(x0), rel=1e-9)
    g_fd = np.array(
        [(step.cost(x0 + e) - step.cost(x0 - e)) / 2e-6 for e in (np.array([1e-6, 0]), np.array([0, 1e-6]))]
    )
    np.testing.assert_allclose(step.gradient(x0), g_fd, rtol=1e-5)
    # the pattern is full, so a persistent solver can take any later sample's data
    assert qp.P.nnz == 4
    # the one-stage form is the same problem
    bounded = VirtualFluxModel(L_d=L_D, L_q=L_Q, psi_f=PSI_F, Ts=TS, rho=0.5, flux_bounds=([0, -1], [1, 1]))
    step_b = random_step(rng, bounded)
    staged, plain = step_b.staged(), step_b.qp()
    canon = staged.canonical
    rows = staged.row_groups["C"].ravel()  # the other rows are the (infinite) x bounds
    np.testing.assert_allclose(canon.P_dense, plain.P_dense)
    np.testing.assert_allclose(canon.A_dense[rows], plain.A_dense)
    np.testing.assert_allclose(np.r_[canon.q, canon.l[rows], canon.u[rows]], np.r_[plain.q, plain.l, plain.u])
    assert np.all(np.isinf(np.delete(canon.l, rows))) and np.all(np.isinf(np.delete(canon.u, rows)))


def test_persistent_solver_over_samples_equals_fresh() -> None:
    rng = np.random.default_rng(8)
    m = model(rho=0.01, current_bounds=([-30, -30], [30, 30]))
    first = random_step(rng, m)
    s = solvers.make_solver("osqp", TIGHT)
    s.setup(first.qp())
    for _ in range(5):
        step = random_step(rng, m)
        s.update(**step.qp_data())
        sol = s.solve()
        fresh = solvers.solve(step.qp(), solver="osqp", settings=TIGHT)
        assert sol.status.ok
        np.testing.assert_allclose(sol.x, fresh.x, rtol=1e-9)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"phase": 3}, "phase"),
        ({"phase": True}, "phase"),
        ({"rho": -1.0}, "rho"),
        ({"L_d": 0.0}, "L_d"),
        ({"Ts": math.nan}, "Ts"),
        ({"N": [[1, 2], [2, 1]]}, "positive definite"),
        ({"N": [[1, 0.1], [0, 1]]}, "symmetric"),
        ({"current_bounds": ([0, 0], [-1, 1])}, "current_bounds"),
        ({"flux_bounds": [1, 2, 3]}, "flux_bounds"),
        ({"transition": "rk4"}, "transition"),
        ({"filter_metric": "energy"}, "filter_metric"),
    ],
)
def test_bad_parameters_are_named(kw: dict, match: str) -> None:
    with pytest.raises(InvalidProblemError, match=match):
        model(**kw)


def test_bad_step_data_and_newton_arguments() -> None:
    m = model()
    with pytest.raises(InvalidProblemError, match="omega"):
        m.step(theta_prev=0, theta=0, omega=math.nan, i_prev=0, i=0, u_dq=[0, 0], lambda_g=[0, 0])
    step = m.step(theta_prev=0, theta=0.07, omega=700, i_prev=0, i=0, u_dq=[0, 0], lambda_g=[0.35, 0])
    with pytest.raises(InvalidProblemError, match="gamma"):
        step.newton(gamma=1.5)
    with pytest.raises(InvalidProblemError, match="gamma"):
        step.newton(gamma="1/lambda_min")
    bounded = model(flux_bounds=([-1, -1], [1, 1]))
    with pytest.raises(InvalidProblemError, match="bounds"):
        bounded.step(
            theta_prev=0, theta=0.07, omega=700, i_prev=0, i=0, u_dq=[0, 0], lambda_g=[0.35, 0]
        ).newton()


def test_current_filter_metric_weights_the_implied_current() -> None:
    """filter_metric="current": rho ||L^-1 (lambda+ - lambda_g)||^2 — the cost, its Hessian and
    the grid analysis all carry W = L^-2."""
    rng = np.random.default_rng(9)
    m = model(rho=0.3, filter_metric="current")
    step = random_step(rng, m)
    x = m.psi_r + rng.normal(size=2) * 0.01
    h = step.residuals(x)
    di = m.L_inv @ (step.predict(x) - step.lambda_g)
    assert step.cost(x) == pytest.approx(h @ h + 0.3 * di @ di, rel=1e-12)
    np.testing.assert_allclose(step.P, 2 * (step.G.T @ step.G + 0.3 * step.A.T @ m.L_inv**2 @ step.A))
    theta, omega = 0.7, 733.0
    H = hessian_grid(m, theta, omega)
    Jh = m.jacobian(theta, theta + TS * omega, omega)
    A = transition_matrix(omega, TS)
    np.testing.assert_allclose(H, 2 * (Jh.T @ Jh + 0.3 * A.T @ m.L_inv**2 @ A), rtol=1e-12)

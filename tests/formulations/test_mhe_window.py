"""The MHE window (001 eq. 15-19) as a StagedQP and its Riccati arrival cost (eq. 20)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from formulations.active_flux import discrete_model, luenberger_gain, luenberger_transition
from formulations.mhe import MHEWindow, restage_at_speed
from formulations.mhe_activity import ConstraintActivity, summarize_activity
from formulations.mhe_parameters import MHEBounds, MHEWeights
from mhe_drive.signals import rms
from solvers import InvalidProblemError, SolverSettings, make_solver

R, L_q = 13.2e-3, 416e-6
h = 125e-6
C = np.hstack([np.eye(2), np.zeros((2, 2))])
WEIGHTS = MHEWeights.from_noise(sigma_i=0.5, sigma_w_i=0.2, sigma_w_psi=0.05, sigma0_i=5.0, sigma0_psi=20.0)


def transitions(rng: np.random.Generator, n: int, omega0: float = 800.0, missing: int | None = None):
    """Synthetic data on the MHE's own model: speeds, inputs, measurements and (F_k, c_k).

    Sample ``missing`` has no measurement (no Luenberger term in its transition)."""
    omega = omega0 + 300.0 * np.sin(np.arange(n) * 2e-3)
    x = np.array([3.0, -2.0, 110.0, 20.0])
    ys, Fs, cs = [], [], []
    for k in range(n):
        y = C @ x + 0.5 * rng.standard_normal(2)
        u = 15.0 * np.array([math.cos(omega[k] * k * h), math.sin(omega[k] * k * h)])
        A_d, B_d, _ = discrete_model(omega[k], R, L_q, h)
        L = luenberger_gain(omega[k] * 1.05, R, L_q, h)  # gain at a slightly wrong speed
        if k == missing:
            L = np.zeros((4, 2))
        Fs.append(A_d - L @ C)
        cs.append(B_d @ u + L @ y)
        ys.append(y)
        x = A_d @ x + B_d @ u + np.array([0.2, 0.2, 0.05, 0.05]) * rng.standard_normal(4)
    return np.array(ys), np.array(Fs), np.array(cs)


def reference_kalman(ys, Fs, cs, x0, P0, Q, Rv):
    """Textbook Kalman filter on x+ = F x + c + w, y = C x + v (filtered estimates)."""
    xp, Pp = x0.copy(), P0.copy()
    out = []
    for k in range(len(ys)):
        K = Pp @ C.T @ np.linalg.inv(C @ Pp @ C.T + Rv)
        xf = xp + K @ (ys[k] - C @ xp)
        Pf = (np.eye(4) - K @ C) @ Pp
        out.append(xf)
        xp, Pp = Fs[k] @ xf + cs[k], Fs[k] @ Pf @ Fs[k].T + Q
    return np.array(out)


def run_window(window: MHEWindow, ys, Fs, cs, solver_name: str, *, valid=None, settings=None):
    """Estimates x_T of each full window, solved by ``solver_name`` (persistent solver)."""
    solver = make_solver(solver_name, settings)
    est, sols = [], []
    set_up = False
    for k in range(len(ys)):
        ok = True if valid is None else bool(valid[k])
        window.advance(Fs[k - 1] if k else np.eye(4), cs[k - 1] if k else np.zeros(4), ys[k], ok)
        if not window.full:
            est.append(window.x_filt.copy())
            continue
        qp = window.staged()
        if set_up:
            solver.update_problem(qp)
        else:
            solver.setup(qp)
            set_up = True
        sol = solver.solve()
        assert sol.status.ok, sol.status
        xs, _ = qp.split(sol.x)
        window.record_solution(xs)
        est.append(xs[-1])
        sols.append(sol)
    return np.array(est), sols


@pytest.mark.parametrize("N", range(1, 11))
def test_unconstrained_mhe_with_kalman_prior_equals_kalman_filter(N: int) -> None:
    rng = np.random.default_rng(100 + N)
    ys, Fs, cs = transitions(rng, 60)
    x0 = np.array([0.0, 0.0, 100.0, 0.0])
    window = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman")
    window.reset(x0)
    est, _ = run_window(window, ys, Fs, cs, "kkt")
    ref = reference_kalman(ys, Fs, cs, x0, WEIGHTS.Pi_0, WEIGHTS.Q_w, WEIGHTS.R_v)
    np.testing.assert_allclose(est, ref, rtol=0, atol=1e-9)


def test_riccati_recursion_converges_to_the_dare() -> None:
    """Constant speed: the arrival-cost covariance tends to the stabilizing DARE solution."""
    omega = 1000.0
    A_d, B_d, _ = discrete_model(omega, R, L_q, h)
    F = A_d - luenberger_gain(omega, R, L_q, h) @ C
    window = MHEWindow(3, WEIGHTS, MHEBounds(), prior="kalman")
    for _ in range(20000):
        window.advance(F, np.zeros(4), np.zeros(2), True)
    P_dare = scipy.linalg.solve_discrete_are(F.T, C.T, WEIGHTS.Q_w, WEIGHTS.R_v)
    np.testing.assert_allclose(window.prior_P[-1], P_dare, rtol=1e-7, atol=1e-9)


def test_stage_data_follow_the_cost() -> None:
    """Stage 0 carries Pi^-1 and the prior; 'window' prior takes the previous window's stage 1."""
    rng = np.random.default_rng(7)
    ys, Fs, cs = transitions(rng, 12)
    for prior in ("kalman", "window"):
        window = MHEWindow(4, WEIGHTS, MHEBounds(), prior=prior)
        est, _ = run_window(window, ys[:-1], Fs, cs, "clarabel")
        prev = window.prev_solution
        window.advance(Fs[-2], cs[-2], ys[-1], True)
        R_inv = np.linalg.inv(WEIGHTS.R_v)
        Pi_inv = np.linalg.inv(window.prior_P[0])
        xbar = prev[1] if prior == "window" else window.prior_x[0]
        np.testing.assert_allclose(window.Q[0], C.T @ R_inv @ C + Pi_inv, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(window.q[0], -C.T @ R_inv @ ys[-5] - Pi_inv @ xbar, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(window.q[-1], -C.T @ R_inv @ ys[-1], rtol=1e-12)
        np.testing.assert_allclose(window.A, Fs[-5:-1], rtol=1e-15)


def test_missing_sample_drops_its_output_cost() -> None:
    rng = np.random.default_rng(8)
    ys, Fs, cs = transitions(rng, 30, missing=20)
    valid = np.ones(30, dtype=bool)
    valid[20] = False
    window = MHEWindow(3, WEIGHTS, MHEBounds(), prior="kalman")
    est, _ = run_window(window, ys[:22], Fs, cs, "kkt", valid=valid)
    assert np.all(window.Q[2] == 0.0) and np.all(window.q[2] == 0.0)  # sample 20 is stage 2 of 18..21
    ys2 = ys.copy()
    ys2[20] = 1e6  # whatever is there is ignored
    window2 = MHEWindow(3, WEIGHTS, MHEBounds(), prior="kalman")
    est2, _ = run_window(window2, ys2[:22], Fs, cs, "kkt", valid=valid)
    np.testing.assert_allclose(est2, est, atol=1e-9)


def test_bounds_hold_and_activity_is_reported() -> None:
    """A tight w box binds; two backends agree; the active groups and multiplier signs are right."""
    rng = np.random.default_rng(9)
    ys, Fs, cs = transitions(rng, 40)
    ys[25] += np.array([30.0, 0.0])  # an outlier: the unconstrained window would follow it
    w_max = np.array([0.3, 0.3, 0.08, 0.08])
    bounds = MHEBounds(
        w_lb=-w_max, w_ub=w_max, v_lb=-np.full(2, 40.0), v_ub=np.full(2, 40.0), psi_max=200.0, n_polygon=4
    )
    results = {}
    for name in ("clarabel", "kkt"):
        window = MHEWindow(4, WEIGHTS, bounds, prior="kalman")
        settings = SolverSettings(eps_abs=1e-10, eps_rel=1e-10)
        est, sols = run_window(window, ys, Fs, cs, name, settings=settings)
        results[name] = (est, sols, window)
    np.testing.assert_allclose(results["kkt"][0], results["clarabel"][0], rtol=1e-6, atol=1e-5)
    est, sols, window = results["kkt"]
    timeline: dict[str, list[np.ndarray]] = {}
    for sol in sols:
        qp = window.template
        x, w = qp.split(sol.x)
        assert np.all(np.abs(w) <= w_max + 1e-7)
        act = ConstraintActivity.of(window, sol)
        # an active upper bound has a nonnegative multiplier, an active lower one nonpositive
        assert np.all(act.y_w[act.w_upper & ~act.w_lower] >= -1e-8)
        assert np.all(act.y_w[act.w_lower & ~act.w_upper] <= 1e-8)
        at_ub = np.abs(w - w_max) < 1e-7
        assert np.all(act.w_upper[at_ub])
        for key, val in act.groups().items():
            timeline.setdefault(key, []).append(val)
    summary = summarize_activity({k: np.array(v) for k, v in timeline.items()})
    assert summary["w1"] > 0  # the outlier drives w against its bound
    assert summary["x1"] == 0 and summary["poly"] == 0  # these boxes are infinite / loose


def test_arrival_scale_inflates_the_arrival_covariance() -> None:
    """Unconstrained, prior "kalman", ``arrival_scale = s``: the window is the Kalman filter
    restarted at ``x_{T-N}`` from the prior ``(xbar_{T-N}, s Pi_{T-N})`` (a textbook filter
    over the window's samples); ``s = 1`` is the running filter itself."""
    rng = np.random.default_rng(5)
    ys, Fs, cs = transitions(rng, 30)
    N, s = 3, 25.0
    x0 = np.array([0.0, 0.0, 100.0, 0.0])
    window = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman", arrival_scale=s)
    window.reset(x0)
    est, _ = run_window(window, ys, Fs, cs, "kkt-riccati")
    plain = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman")
    plain.reset(x0)
    kf, _ = run_window(plain, ys, Fs, cs, "kkt-riccati")
    T = len(ys) - 1
    xbar, Pi = window.prior_x[0], window.prior_P[0]
    ref = reference_kalman(
        ys[T - N : T + 1], Fs[T - N : T + 1], cs[T - N : T + 1], xbar, s * Pi, WEIGHTS.Q_w, WEIGHTS.R_v
    )
    np.testing.assert_allclose(est[-1], ref[-1], rtol=1e-7, atol=1e-7)
    assert np.abs(est[-1] - kf[-1]).max() > 1e-3  # a different estimate from the exact arrival cost
    with pytest.raises(ValueError, match="arrival_scale"):
        MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman", arrival_scale=0.5)


# -- arrival cost on the plant's model (001 eq. 20 as printed) and stages at one speed ------


def plant_transitions(rng: np.random.Generator, n: int, omega0: float = 800.0):
    """As :func:`transitions`, with the plant's own transition ``(A_d,k, B_d,k u_k)`` as well."""
    omega = omega0 + 300.0 * np.sin(np.arange(n) * 2e-3)
    x = np.array([3.0, -2.0, 110.0, 20.0])
    ys, Fs, cs, As, bs = [], [], [], [], []
    for k in range(n):
        y = C @ x + 0.5 * rng.standard_normal(2)
        u = 15.0 * np.array([math.cos(omega[k] * k * h), math.sin(omega[k] * k * h)])
        A_d, B_d, _ = discrete_model(omega[k], R, L_q, h)
        L = luenberger_gain(omega[k] * 1.05, R, L_q, h)
        Fs.append(A_d - L @ C)
        cs.append(B_d @ u + L @ y)
        As.append(A_d)
        bs.append(B_d @ u)
        ys.append(y)
        x = A_d @ x + B_d @ u + np.array([0.2, 0.2, 0.05, 0.05]) * rng.standard_normal(4)
    return tuple(np.array(a) for a in (ys, Fs, cs, As, bs))


def run_plant_window(window: MHEWindow, ys, Fs, cs, As, bs) -> np.ndarray:
    """Estimates x_T (unconstrained, kkt), the plant transitions handed to ``advance``."""
    solver = make_solver("kkt")
    est = []
    for k in range(len(ys)):
        if k:
            window.advance(Fs[k - 1], cs[k - 1], ys[k], True, As[k - 1], bs[k - 1])
        else:
            window.advance(np.eye(4), np.zeros(4), ys[k], True, np.eye(4), np.zeros(4))
        if not window.full:
            est.append(window.x_filt.copy())
            continue
        qp = window.staged()
        solver.setup(qp)
        sol = solver.solve()
        assert sol.status.ok
        xs, _ = qp.split(sol.x)
        window.record_solution(xs)
        est.append(xs[-1])
    return np.array(est)


def test_plant_arrival_cost_is_the_plant_kalman_filter_restarting_the_window_model() -> None:
    """``arrival_model="plant"``, prior "kalman", unconstrained: the arrival pair is the
    textbook Kalman filter of the plant (eq. 20 with ``A_d``), and the window is the Kalman
    filter of the window's model (``F = A_d - L C``) restarted at ``T-N`` from that pair, so it
    is not the exact filter: for N = 1 its estimate differs from the exact one."""
    rng = np.random.default_rng(21)
    ys, Fs, cs, As, bs = plant_transitions(rng, 40)
    x0 = np.array([0.0, 0.0, 100.0, 0.0])
    for N in (1, 3):
        window = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman", arrival_model="plant")
        window.reset(x0)
        est = run_plant_window(window, ys, Fs, cs, As, bs)
        T = len(ys) - 1
        plant_kf = reference_kalman(ys, As, bs, x0, WEIGHTS.Pi_0, WEIGHTS.Q_w, WEIGHTS.R_v)
        np.testing.assert_allclose(est[:N], plant_kf[:N], atol=1e-9)  # before the window is full
        # the prior of x_{T-N}: the plant filter's prediction from its estimate at T-N-1
        P = WEIGHTS.Pi_0.copy()
        for k in range(T - N):
            K = P @ C.T @ np.linalg.inv(C @ P @ C.T + WEIGHTS.R_v)
            P = As[k] @ (np.eye(4) - K @ C) @ P @ As[k].T + WEIGHTS.Q_w
        xbar = As[T - N - 1] @ plant_kf[T - N - 1] + bs[T - N - 1]
        np.testing.assert_allclose(window.prior_x[0], xbar, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(window.prior_P[0], P, rtol=1e-9, atol=1e-12)
        ref = reference_kalman(ys[T - N :], Fs[T - N :], cs[T - N :], xbar, P, WEIGHTS.Q_w, WEIGHTS.R_v)
        np.testing.assert_allclose(est[-1], ref[-1], rtol=1e-8, atol=1e-8)
        if N == 1:
            exact = reference_kalman(ys, Fs, cs, x0, WEIGHTS.Pi_0, WEIGHTS.Q_w, WEIGHTS.R_v)
            assert np.abs(est[N + 1 :] - exact[N + 1 :]).max() > 1e-2


def test_plant_arrival_cost_difference_from_the_exact_one_shrinks_with_N() -> None:
    """The restarted filter forgets its start: the gap to the exact filter falls as N grows
    (slowly for the flux states, whose process noise is small against the current noise)."""
    rng = np.random.default_rng(3)
    ys, Fs, cs, As, bs = plant_transitions(rng, 240)
    x0 = np.array([0.0, 0.0, 100.0, 0.0])
    exact = reference_kalman(ys, Fs, cs, x0, WEIGHTS.Pi_0, WEIGHTS.Q_w, WEIGHTS.R_v)
    gaps = []
    for N in (1, 3, 10, 30):
        window = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman", arrival_model="plant")
        window.reset(x0)
        est = run_plant_window(window, ys, Fs, cs, As, bs)
        gaps.append(rms(est[40:] - exact[40:]))
    assert gaps[0] > 1e-2
    assert all(b < a for a, b in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 0.6 * gaps[0], gaps


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: MHEWeights(np.eye(3), np.eye(2), np.eye(4)), "Q_w must have shape"),
        (lambda: MHEWeights(np.eye(4), -np.eye(2), np.eye(4)), "R_v must be positive definite"),
        (lambda: MHEBounds(x_lb=np.ones(4), x_ub=np.zeros(4)), "x_lb <= MHEBounds.x_ub"),
        (lambda: MHEBounds(psi_max=0.0), "psi_max"),
        (lambda: MHEBounds(n_polygon=-1), "n_polygon"),
        (lambda: MHEBounds(psi_max=1.0, psi_min=2.0), "psi_min"),
        (lambda: MHEWindow(0, WEIGHTS, MHEBounds(), prior="kalman"), "N must be"),
        (lambda: MHEWindow(2, WEIGHTS, MHEBounds(), prior="kalmn"), "prior"),  # type: ignore[arg-type]
    ],
)
def test_bad_arguments_raise_the_problem_error(build, message: str) -> None:
    with pytest.raises(InvalidProblemError, match=message):
        build()
    assert issubclass(InvalidProblemError, ValueError)


def test_arrival_model_options_are_checked() -> None:
    with pytest.raises(ValueError, match="arrival_model"):
        MHEWindow(2, WEIGHTS, MHEBounds(), prior="kalman", arrival_model="plnt")  # type: ignore[arg-type]
    plant = MHEWindow(2, WEIGHTS, MHEBounds(), prior="kalman", arrival_model="plant")
    with pytest.raises(ValueError, match="A_prev"):
        plant.advance(np.eye(4), np.zeros(4), np.zeros(2), True)
    window = MHEWindow(2, WEIGHTS, MHEBounds(), prior="kalman")
    with pytest.raises(ValueError, match="A_prev"):
        window.advance(np.eye(4), np.zeros(4), np.zeros(2), True, np.eye(4), np.zeros(4))


def test_restage_at_the_stored_constant_speed_changes_nothing() -> None:
    """Stages formed at one constant speed, re-formed at that speed: bit for bit the same;
    at another speed every stage is the transition at that speed, a missing sample without
    its Luenberger term."""
    rng = np.random.default_rng(12)
    N, n = 4, 12
    omega, kappa, zeta, omega_c, terms = 900.0, 10.0, 0.5, 10.0 * R / L_q, 3
    us = 20.0 * rng.standard_normal((n, 2))
    ys = 5.0 * rng.standard_normal((n, 2))
    valid = np.ones(n, dtype=bool)
    valid[9] = False
    window = MHEWindow(N, WEIGHTS, MHEBounds(), prior="kalman")
    F, c = np.eye(4), np.zeros(4)
    for k in range(n):
        window.advance(F, c, ys[k], bool(valid[k]))
        F, c = np.zeros((4, 4)), np.zeros(4)
        luenberger_transition(
            omega, R, L_q, h, terms, kappa, zeta, omega_c, us[k], ys[k], bool(valid[k]), F, c
        )
    u_win = us[n - 1 - N : n - 1]
    A0, c0 = window.A.copy(), window.c.copy()

    def restage(speed: float) -> None:
        restage_at_speed(
            speed, R, L_q, h, terms, kappa, zeta, omega_c, u_win,
            window.y_win, window.valid_win, window.A, window.c,
        )  # fmt: skip

    restage(omega)
    assert np.array_equal(window.A, A0) and np.array_equal(window.c, c0)
    other = 1300.0
    restage(other)
    A_d, B_d, _ = discrete_model(other, R, L_q, h, terms)
    L = luenberger_gain(other, R, L_q, h, kappa=kappa, zeta=zeta, omega_c=omega_c)
    for k in range(N):
        Lk = L if valid[n - 1 - N + k] else np.zeros((4, 2))
        y_k = ys[n - 1 - N + k] if valid[n - 1 - N + k] else np.zeros(2)
        np.testing.assert_allclose(window.A[k], A_d - Lk @ C, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(window.c[k], B_d @ u_win[k] + Lk @ y_k, rtol=1e-12, atol=1e-9)
    assert not np.array_equal(window.A, A0)

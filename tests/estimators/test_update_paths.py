"""The estimators' per-sample ``update_stages`` path gives the estimates of the rebuild path.

The reference runs the same estimator with its solver's ``update_stages`` replaced by the
public rebuild path (``update_problem`` with the whole window as a ``StagedQP``), so the
backend sees a QP built and validated from scratch every sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from formulations.fir import BoundedFIRFilter, fir_rhs
from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.estimators import mhe as mhe_estimator
from mhe_drive.estimators import virtual_flux as vf_estimator
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.simulate import simulate
from solvers import QP, StagedQP, available_solvers, make_solver
from tests.estimators.test_virtual_flux import MOTOR as VF_MOTOR
from tests.estimators.test_virtual_flux import OMEGA, TS, step_ref, synthetic_run

BACKENDS = [b for b in ("osqp", "clarabel") if b in available_solvers()]
DRIVE = drive_parameters("andersson2018")


@pytest.fixture(scope="module")
def log():
    run = simulate(DRIVE, get_profile("andersson2018-torque-step"), duration=0.05, seed=4)
    return run, RecordedLog(t=run.t, Ts=DRIVE.Ts, v_ab=run.v_ab, i_abc=run.i_abc_meas)


def _mhe_run(backend: str, log, rebuild: bool) -> np.ndarray:
    run, rec = log
    est = mhe_estimator.make_estimator(DRIVE.motor, DRIVE.Ts, N=5, solver=backend)
    if rebuild:
        solver, window = est.solver, est.window

        def rebuild_path(**_: np.ndarray) -> None:
            solver.update_problem(window.staged())

        solver.update_stages = rebuild_path  # type: ignore[method-assign]
    est.reset(float(run.theta[0]), float(run.omega[0]))
    rows = []
    for m in measurements(rec):
        e = est.step(m)
        assert e.ok
        rows.append([e.theta, e.omega, *e.i_ab])
    return np.array(rows)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mhe_trajectory_equals_the_rebuild_path(log, backend: str) -> None:
    fast = _mhe_run(backend, log, rebuild=False)
    ref = _mhe_run(backend, log, rebuild=True)
    assert len(fast) > 300
    scale = 1.0 + np.max(np.abs(ref), axis=0)
    # the same data reach the backend either way: equal to rounding
    assert np.max(np.abs(fast - ref) / scale) <= 1e-9


class _RebuildObserver(vf_estimator.VirtualFluxObserver):
    """The virtual-flux observer with its QP built as a ``StagedQP`` every sample."""

    def _solve(self, step, s):  # type: ignore[no-untyped-def]
        qp_solver = self._qp_solvers.get(s)
        if qp_solver is None:
            qp_solver = make_solver(self.solver_name, self._settings)
            qp_solver.setup(step.staged())
            self._qp_solvers[s] = qp_solver
        else:
            qp_solver.update_problem(step.staged())
        sol = qp_solver.solve()
        return (step.predict(sol.x) if sol.status.ok else None), sol.iterations, sol.solve_time


@pytest.mark.parametrize("backend", BACKENDS)
def test_virtual_flux_trajectory_equals_the_rebuild_path(backend: str) -> None:
    options = {"rho": 10.0, "comp_bandwidth": 0.0, "solver": backend, "current_bounds": ([-20, -20], [20, 6])}
    fast = vf_estimator.make_estimator(VF_MOTOR, TS, **options)
    ref = vf_estimator.make_estimator(VF_MOTOR, TS, **options)
    ref.__class__ = _RebuildObserver
    out = []
    for est in (fast, ref):
        rows = []
        for meas, _ in synthetic_run(
            VF_MOTOR, n=400, omega=OMEGA, i_dq_ref=step_ref, rng=np.random.default_rng(3)
        ):
            e = est.step(meas)
            assert e.ok
            rows.append(e.info["i_dq"])
        out.append(np.array(rows[1:]))
    assert np.max(np.abs(out[0] - out[1])) <= 1e-9 * (1 + np.max(np.abs(out[1])))
    assert 6.0 - 1e-3 <= out[0][:, 1].max() <= 6.0 + 1e-6  # the bound binds on this run


@pytest.mark.parametrize("backend", BACKENDS)
def test_bounded_fir_equals_the_rebuild_path(backend: str) -> None:
    rng = np.random.default_rng(2)
    N, Ts = 8, 1e-4
    fir = BoundedFIRFilter(N, Ts, alpha_max=1e5, omega_max=450.0, solver=backend)
    ref = make_solver(backend)
    j = np.arange(N + 1)
    for k in range(20):
        omega = 400.0 - 20.0 * (k + j) + rng.standard_normal(N + 1)
        theta = np.cumsum(omega[::-1])[::-1] * Ts
        sol = fir.solve(theta, omega)
        qp = QP(P=fir._qp.P, q=-2.0 * fir.H.T @ fir_rhs(theta, omega), A=fir._qp.A, l=fir._qp.l, u=fir._qp.u)
        if k == 0:
            ref.setup(qp)
        else:
            ref.update_problem(qp)
        expect = ref.solve()
        assert sol.status.ok and expect.status.ok
        # OSQP sees the same data; Clarabel re-equilibrates after a full update (its default
        # tolerances, 1e-8, bound the difference)
        err = np.max(np.abs(sol.x - expect.x)) / (1.0 + np.max(np.abs(expect.x)))
        assert err <= (1e-9 if backend == "osqp" else 1e-7)


def test_a_window_staged_qp_is_what_update_stages_received(log) -> None:
    """After each MHE sample the solver's problem is the window (all 14 fields)."""
    run, rec = log
    est = mhe_estimator.make_estimator(DRIVE.motor, DRIVE.Ts, N=3, solver="osqp")
    est.reset(float(run.theta[0]), float(run.omega[0]))
    for k, m in enumerate(measurements(rec)):
        est.step(m)
        if k in (10, 40):
            window = est.window.staged()
            problem = est.solver.problem
            assert isinstance(problem, StagedQP)
            for name in (
                "A",
                "B",
                "c",
                "Q",
                "q",
                "R",
                "r",
                "x_lb",
                "x_ub",
                "w_lb",
                "w_ub",
                "C",
                "d_lb",
                "d_ub",
            ):
                assert np.array_equal(getattr(problem, name), getattr(window, name)), name
        if k > 40:
            break

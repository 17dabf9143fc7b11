"""The persistent native backends ``daqp``, ``piqp`` and ``proxsuite`` beyond the conformance suite.

Dual signs against a closed-form KKT point, a persistent solver carried through a sequence
of updates (values, a side turning infinite, a row becoming an equality) against fresh
solves, what each one's warm start does, settings reaching the native solver, and native
exceptions mapped to a status.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from solvers import QP, InvalidSettingsError, SolverSettings, SolveStatus, make_solver
from tests.solvers.conftest import REFERENCE_SETTINGS, run, spec
from tests.solvers.problems import random_feasible, staged_feasible
from tests.solvers.test_conformance import check_against

NATIVE = ["daqp", "piqp", "proxsuite"]
#: backends with a persistent native object counted in ``builds``
BUILDS = ["piqp", "proxsuite"]


def _closed_form_qp() -> QP:
    """``min 1/2|x|^2 + q'x`` with ``x0 <= 1`` and ``x1 >= -1`` active, ``x2 = 1/2``, an inactive
    two-sided row and a free row: ``x = (1, -1, 1/2)``, ``y = (1, -1, -1/2, 0, 0)`` from
    ``x + q + A'y = 0``."""
    A = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
        ]
    )
    inf = np.inf
    return QP(
        P=sp.eye(3, format="csc"),
        q=np.array([-2.0, 2.0, 0.0]),
        A=A,
        l=np.array([-inf, -1.0, 0.5, -10.0, -inf]),
        u=np.array([1.0, inf, 0.5, 10.0, inf]),
    )


@pytest.mark.parametrize("name", NATIVE)
def test_dual_sign_matches_the_kkt_conditions(name: str) -> None:
    """``y > 0`` at the active upper side, ``y < 0`` at the active lower side, the equality's
    multiplier from stationarity, zero on inactive and free rows."""
    sol = run(name, _closed_form_qp())
    assert sol.status == SolveStatus.SOLVED
    np.testing.assert_allclose(sol.x, [1.0, -1.0, 0.5], atol=1e-7)
    np.testing.assert_allclose(sol.y, [1.0, -1.0, -0.5, 0.0, 0.0], atol=1e-6)
    assert sol.dual_residual <= 1e-7


def _shifted(qp: QP, rng: np.random.Generator) -> dict[str, np.ndarray]:
    shift = 0.05 * rng.standard_normal(qp.m)
    A = qp.A.copy()
    A.data = A.data * (1 + 0.05 * rng.standard_normal(A.nnz))
    return {"q": qp.q + 0.2 * rng.standard_normal(qp.n), "l": qp.l + shift, "u": qp.u + shift, "A": A}


@pytest.mark.parametrize("name", NATIVE)
def test_updated_sequence_equals_fresh_solves(name: str) -> None:
    """One solver updated through a sequence (values; a finite side turned infinite; an
    inequality turned equality and back) equals a fresh solver on every problem."""
    rng = np.random.default_rng(31)
    qp = random_feasible(rng, 8, 10)
    solver = make_solver(name, spec(name).settings)
    solver.setup(qp)
    assert solver.solve().status.ok
    current = qp
    two_sided = int(np.flatnonzero(np.isfinite(qp.l) & np.isfinite(qp.u) & (qp.l < qp.u))[0])
    for step in range(5):
        values: dict[str, np.ndarray] = dict(_shifted(current, rng))
        if step == 2:  # the upper side of a two-sided row becomes infinite
            values["u"] = values["u"].copy()
            values["u"][two_sided] = np.inf
        if step == 3:  # ... and the row an equality at its (feasible) current value
            ref_x = run("clarabel", current, REFERENCE_SETTINGS).x
            value = float(current.A_dense[two_sided] @ ref_x)
            values["l"], values["u"] = values["l"].copy(), values["u"].copy()
            values["l"][two_sided] = values["u"][two_sided] = value
        solver.update(**values)
        current = current.with_values(**values)
        updated = solver.solve()
        assert updated.status.ok, f"{name} step {step}: {updated.status}"
        check_against(name, updated, run("clarabel", current, REFERENCE_SETTINGS), what=f"update step {step}")
        fresh = run(name, current)
        assert np.max(np.abs(updated.x - fresh.x)) <= 2 * spec(name).tol * (1 + np.max(np.abs(fresh.x)))


@pytest.mark.parametrize("name", BUILDS)
def test_values_update_in_place_and_a_new_layout_rebuilds(name: str) -> None:
    """Value updates keep the native object; a row changing block (side infinite) rebuilds it."""
    qp = random_feasible(np.random.default_rng(5), 5, 6)
    solver = make_solver(name, spec(name).settings)
    solver.setup(qp)
    solver.solve()
    solver.update(q=qp.q + 0.1, A=qp.A * 1.01, P=qp.P * 1.02, l=qp.l - 0.01, u=qp.u + 0.01)
    solver.solve()
    assert solver.builds == 1  # type: ignore[attr-defined]
    row = int(np.flatnonzero(np.isfinite(qp.l) & ~np.isfinite(qp.u))[0])
    l = qp.l.copy()
    l[row] = -np.inf  # both sides infinite: the row leaves the inequality block
    solver.update(l=l)
    sol = solver.solve()
    assert solver.builds == 2  # type: ignore[attr-defined]
    ref = run("clarabel", qp.with_values(q=qp.q + 0.1, A=qp.A * 1.01, P=qp.P * 1.02, l=l, u=qp.u + 0.01))
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * (1 + np.max(np.abs(ref.x)))


def _warm_problem() -> QP:
    """A feasible QP with several active rows, so that a cold start needs several iterations."""
    rng = np.random.default_rng(13)
    qp = random_feasible(rng, 12, 16)
    return qp.with_values(q=qp.q + 3.0 * rng.standard_normal(qp.n))


def _cold_and_warm(name: str) -> tuple[int, int, int]:
    """Iterations: a cold solve, a re-solve of the same problem, a solve from the answer as a guess."""
    qp = _warm_problem()
    settings = dataclasses.replace(spec(name).settings)
    solver = make_solver(name, settings)
    solver.setup(qp)
    cold = solver.solve()
    again = solver.solve()
    cold_solver = make_solver(name, dataclasses.replace(settings, warm_start=False))
    cold_solver.setup(qp)
    guessed = cold_solver.solve(warm_start=cold)
    for sol in (cold, again, guessed):
        assert sol.status.ok
        assert np.max(np.abs(sol.x - cold.x)) <= 1e-6 * (1 + np.max(np.abs(cold.x)))
    return cold.iterations, again.iterations, guessed.iterations


def test_daqp_warm_starts_from_its_working_set() -> None:
    """DAQP's kept working set, or one set from a guess's multipliers, is the optimal one:
    one iteration confirms it, where the cold start needs one per active row and more."""
    cold, again, guessed = _cold_and_warm("daqp")
    assert cold > 2 and again == 1 and guessed == 1, (cold, again, guessed)


def test_daqp_without_warm_start_starts_from_the_equalities() -> None:
    qp = _warm_problem()
    solver = make_solver("daqp", dataclasses.replace(spec("daqp").settings, warm_start=False))
    solver.setup(qp)
    first, second = solver.solve(), solver.solve()
    assert first.iterations == second.iterations > 1


def test_proxsuite_warm_starts_from_its_last_result() -> None:
    """Started at the solution, ProxQP stops within an iteration or two; cold it needs more."""
    cold, again, guessed = _cold_and_warm("proxsuite")
    assert again <= 1 and guessed <= 1 and cold > 2, (cold, again, guessed)


def test_piqp_has_no_warm_start() -> None:
    """PIQP (interior point) takes no guess: a re-solve repeats the same iterations."""
    cold, again, guessed = _cold_and_warm("piqp")
    assert cold == again == guessed > 2, (cold, again, guessed)


@pytest.mark.parametrize("name", NATIVE)
def test_max_iter_reaches_the_native_solver(name: str) -> None:
    qp = _warm_problem()
    solver = make_solver(name, dataclasses.replace(spec(name).settings, max_iter=1, warm_start=False))
    solver.setup(qp)
    sol = solver.solve()
    assert sol.status == SolveStatus.MAX_ITER
    assert np.isnan(sol.x).all()


@pytest.mark.parametrize("name", NATIVE)
def test_staged_windows_updated_in_place(name: str) -> None:
    """``update_problem`` with a new stage-wise window (all fields) equals a fresh solve."""
    rng = np.random.default_rng(41)
    first = staged_feasible(rng, 5, 3, 2, 1)
    second = dataclasses.replace(first, q=first.q + 0.3 * rng.standard_normal(first.q.shape))
    solver = make_solver(name, spec(name).settings)
    solver.setup(first)
    solver.solve()
    solver.update_problem(second)
    sol = solver.solve()
    assert sol.status.ok
    check_against(name, sol, run("clarabel", second.canonical, REFERENCE_SETTINGS), what="second window")


class _Raising:
    """Stands in for a native solver object whose every call raises."""

    def __getattr__(self, attr: str) -> object:
        def fail(*args: object, **kwargs: object) -> None:
            raise RuntimeError("native failure")

        return fail


NATIVE_OBJECT = [("daqp", "_model"), ("piqp", "_solver"), ("proxsuite", "_solver")]


@pytest.mark.parametrize(("name", "attr"), NATIVE_OBJECT)
def test_a_native_exception_is_a_status(name: str, attr: str) -> None:
    solver = make_solver(name, spec(name).settings)
    solver.setup(_closed_form_qp())
    setattr(solver, attr, _Raising())
    solver.update(q=np.array([-2.0, 2.0, 0.1]))
    sol = solver.solve()
    assert sol.status == SolveStatus.ERROR
    assert np.isnan(sol.x).all()


@pytest.mark.parametrize("name", NATIVE)
def test_unconstrained_qp(name: str) -> None:
    """No rows at all: ``x = -P^{-1} q``."""
    P = np.array([[2.0, 0.5], [0.5, 1.0]])
    q = np.array([1.0, -1.0])
    sol = run(name, QP(P=P, q=q))
    assert sol.status.ok
    np.testing.assert_allclose(sol.x, np.linalg.solve(P, -q), atol=1e-7)


ITERATION_OPTION = [("daqp", "iter_limit"), ("piqp", "max_iter"), ("proxsuite", "max_iter")]


@pytest.mark.parametrize(("name", "option"), ITERATION_OPTION)
def test_a_rejected_option_value_is_a_settings_error(name: str, option: str) -> None:
    with pytest.raises(InvalidSettingsError):
        make_solver(name, SolverSettings(options={option: "many"}))


def _native_settings(name: str, solver: object) -> dict[str, object]:
    if name == "daqp":
        return dict(solver._model.settings)  # type: ignore[attr-defined]
    native = solver._solver.settings  # type: ignore[attr-defined]
    return {k: getattr(native, k) for k in dir(native) if not k.startswith("_")}


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("daqp", {"primal_tol": 3e-9, "iter_limit": 77, "time_limit": 0.5}),
        ("piqp", {"eps_abs": 3e-9, "eps_duality_gap_abs": 3e-9, "eps_rel": 4e-9, "max_iter": 77}),
        ("proxsuite", {"eps_abs": 3e-9, "eps_rel": 4e-9, "max_iter": 77, "check_duality_gap": True}),
    ],
)
def test_settings_reach_the_native_solver(name: str, expected: dict[str, object]) -> None:
    settings = SolverSettings(eps_abs=3e-9, eps_rel=4e-9, max_iter=77, time_limit=0.5)
    solver = make_solver(name, settings)
    solver.setup(_closed_form_qp())
    native = _native_settings(name, solver)
    for key, value in expected.items():
        assert native[key] == pytest.approx(value), key

"""Backend traits: class attributes of the backends, and ``solver_traits`` that reads them
without constructing a solver."""

from __future__ import annotations

import pytest

import solvers.registry as registry
from solvers import (
    SolverTraits,
    SolverUnavailableError,
    UnknownSolverError,
    available_solvers,
    make_solver,
    solver_traits,
)
from tests.solvers.conftest import BACKENDS


def test_osqp_is_first_order() -> None:
    pytest.importorskip("osqp")
    expected = SolverTraits(first_order=True, fast_path=False, warm_starts_from_last=True)
    assert solver_traits("osqp") == expected


def test_clarabel_is_not_first_order() -> None:
    pytest.importorskip("clarabel")
    traits = solver_traits("clarabel")
    assert not traits.first_order
    assert not traits.fast_path


def test_kkt_riccati_has_the_fast_path() -> None:
    traits = solver_traits("kkt-riccati")
    assert traits.fast_path
    assert not traits.first_order
    assert not traits.warm_starts_from_last
    assert not solver_traits("kkt").fast_path


@pytest.mark.parametrize("inner", ["osqp", "scs", "proxqp"])
def test_qpsolvers_first_order_inner_solvers(inner: str) -> None:
    name = f"qpsolvers:{inner}"
    if name not in available_solvers():
        pytest.skip(f"{name} is not installed")
    assert solver_traits(name).first_order


@pytest.mark.parametrize("inner", ["clarabel", "daqp", "quadprog", "piqp", "highs"])
def test_qpsolvers_other_inner_solvers(inner: str) -> None:
    name = f"qpsolvers:{inner}"
    if name not in available_solvers():
        pytest.skip(f"{name} is not installed")
    assert not solver_traits(name).first_order


@pytest.mark.parametrize("name", ["nosuch", "qpsolvers:nosuch", 3])
def test_unknown_name_raises(name: object) -> None:
    with pytest.raises(UnknownSolverError):
        solver_traits(name)  # type: ignore[arg-type]
    with pytest.raises(UnknownSolverError):
        make_solver(name)  # type: ignore[arg-type]


def test_missing_package_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, "_importable", lambda module: False)
    with pytest.raises(SolverUnavailableError, match="pip install osqp"):
        solver_traits("osqp")


@pytest.mark.parametrize("name", BACKENDS)
def test_traits_agree_with_the_solver(name: str) -> None:
    solver = make_solver(name)
    assert solver_traits(name) == SolverTraits(
        first_order=solver.first_order,
        fast_path=solver.fast_path,
        warm_starts_from_last=solver.warm_starts_from_last,
    )
    assert solver.fast_path == (hasattr(solver, "update_stages") and hasattr(solver, "solve_fast"))

"""Statuses that never lie, over every installed backend (``solvers.available_solvers()``).

Cases: a non-convex ``P``, primal infeasible equalities and inequalities, an unbounded
(dual infeasible) QP, empty problems (``n = 0``) and huge data (1e300 in ``q`` and in the
bounds), each in canonical and (where one exists) stage-wise form. For every backend and
case: ``solve()`` does not raise; a usable status comes with a point that passes this
test's own KKT check (``conftest.kkt_residuals``, independent of ``solvers.verify``); the
status is in the case's class, or — for a backend that cannot detect it — one of the
statuses documented for it in the one table of ``docs/notes/solvers.md`` (read from there,
so the table and the code cannot drift). A backend missing from that table may answer
the case's own class or a failure (``ERROR`` class) only.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from solvers import QP, SolverSettings, SolveStatus, StagedQP, available_solvers, make_solver
from solvers.solution import StatusClass
from tests.solvers.conftest import kkt_residuals, spec

inf = np.inf
SETTINGS = SolverSettings(eps_abs=1e-8, eps_rel=1e-8)
#: ProxQP takes about 40 ms per iteration on data of size 1e300 and would run its own cap
#: for minutes; 100 iterations give the same status (MAX_ITER) in seconds.
_CAP = SolverSettings(eps_abs=1e-8, eps_rel=1e-8, max_iter=100)
CAPPED = {"qpsolvers:proxqp": _CAP, "proxsuite": _CAP}
DOC = Path(__file__).resolve().parents[2] / "docs" / "notes" / "solvers.md"
#: The test's own acceptance of a usable answer (scaled residuals; see kkt_residuals).
KKT_TOL = 1e-5


def _staged(**over: object) -> StagedQP:
    """``N = 1``, ``nx = nw = 1``: ``x_1 = x_0 + w_0``, unit weights, with replacements."""
    base: dict[str, object] = dict(
        A=[[[1.0]]], B=[[[1.0]]], c=[[0.0]], Q=np.ones((2, 1, 1)), q=np.zeros((2, 1)), R=[[[1.0]]], r=[[0.0]]
    )
    base.update(over)
    return StagedQP(**base)  # type: ignore[arg-type]


#: case -> (the class a detecting backend reports, canonical problem, staged problem or None)
CASES: dict[str, tuple[StatusClass, QP, StagedQP | None]] = {
    "non_convex": (
        StatusClass.NON_CONVEX,
        QP(P=[[-1.0]], q=[0.0], A=[[1.0]], l=[-1.0], u=[1.0]),
        _staged(Q=-np.ones((2, 1, 1)), x_lb=-1.0, x_ub=1.0),
    ),
    "infeasible_eq": (
        StatusClass.INFEASIBLE,
        QP(P=np.eye(2), q=[0.0, 0.0], A=[[1.0, 1.0], [1.0, 1.0]], l=[0.0, 1.0], u=[0.0, 1.0]),
        None,  # the dynamics rows of a window always have a solution
    ),
    "infeasible_ineq": (
        StatusClass.INFEASIBLE,
        QP(P=np.eye(2), q=[0.0, 0.0], A=[[1.0, 0.0], [1.0, 0.0]], l=[1.0, -inf], u=[inf, 0.0]),
        _staged(x_lb=[[1.0], [-5.0]], x_ub=[[2.0], [-4.0]], w_lb=-1.0, w_ub=1.0),
    ),
    "dual_infeasible": (
        StatusClass.UNBOUNDED,
        QP(P=np.diag([1.0, 0.0]), q=[0.0, -1.0], A=np.eye(2), l=[-1.0, 0.0], u=[1.0, inf]),
        _staged(Q=np.zeros((2, 1, 1)), q=[[0.0], [-1.0]], R=[[[0.0]]]),
    ),
    "empty": (StatusClass.OPTIMAL, QP(P=np.zeros((0, 0)), q=np.zeros(0)), None),
    "empty_rows": (
        StatusClass.OPTIMAL,
        QP(P=np.zeros((0, 0)), q=np.zeros(0), A=np.zeros((2, 0)), l=[-1.0, 0.0], u=[1.0, inf]),
        None,
    ),
    "empty_infeasible": (
        StatusClass.INFEASIBLE,
        QP(P=np.zeros((0, 0)), q=np.zeros(0), A=np.zeros((1, 0)), l=[1.0], u=[2.0]),
        None,
    ),
    "huge_q": (
        StatusClass.OPTIMAL,
        QP(P=[[1.0]], q=[1e300], A=[[1.0]], l=[-1.0], u=[1.0]),
        _staged(q=[[1e300], [0.0]], x_lb=-1.0, x_ub=1.0),
    ),
    "huge_bounds": (
        StatusClass.OPTIMAL,
        QP(P=[[1.0]], q=[1.0], A=[[1.0]], l=[-1e300], u=[1e300]),
        _staged(q=[[1.0], [0.0]], x_lb=-1e300, x_ub=1e300),
    ),
}


def documented() -> dict[str, dict[str, frozenset[SolveStatus]]]:
    """backend -> case -> statuses, from the table between the markers in the solver notes."""
    text = DOC.read_text()
    block = text.split("<!-- status-table -->")[1]
    lines = [ln for ln in block.splitlines() if ln.startswith("|")]
    header = [c.strip().strip("`") for c in lines[0].strip("|").split("|")]
    table: dict[str, dict[str, frozenset[SolveStatus]]] = {}
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        backend = cells[0].strip("`")
        row = {}
        for case, cell in zip(header[1:], cells[1:], strict=True):
            if cell == "n/a":  # the backend takes no form of this case
                continue
            after = cell.split("->")[-1]  # "before -> after": the statuses now
            names = re.findall(r"[A-Z_]{4,}", after)
            row[case] = frozenset(SolveStatus[n] for n in names)
        table[backend] = row
    return table


TABLE = documented()
BACKENDS = available_solvers()


def _staged_only(name: str) -> bool:
    return spec(name).staged_only


def _problems() -> list[tuple[str, str, str]]:
    out = []
    for name in BACKENDS:
        for case, (_, _qp, staged) in CASES.items():
            if not _staged_only(name):
                out.append((name, case, "canonical"))
            if staged is not None:
                out.append((name, case, "staged"))
    return out


@pytest.mark.parametrize(("name", "case", "form"), _problems())
def test_status(name: str, case: str, form: str) -> None:
    kind, qp, staged = CASES[case]
    problem = qp if form == "canonical" else staged
    assert problem is not None
    solver = make_solver(name, CAPPED.get(name, SETTINGS))
    solver.setup(problem)
    sol = solver.solve()  # must not raise
    if sol.status.ok:
        primal, dual, comp = kkt_residuals(sol)
        assert max(primal, dual, comp) <= KKT_TOL, (
            f"{name} {case}/{form}: {sol.status.name} with residuals {primal:.2e} {dual:.2e} {comp:.2e}"
        )
        assert kind is StatusClass.OPTIMAL, f"{name} {case}/{form}: {sol.status.name} on a {kind.value} case"
    else:
        assert np.all(np.isnan(sol.x)) and np.all(np.isnan(sol.y))
    if name in TABLE:
        allowed = TABLE[name][case]
        assert sol.status in allowed, (
            f"{name} {case}/{form}: {sol.status.name}, documented {sorted(s.name for s in allowed)}"
        )
    else:
        assert sol.status.kind in (kind, StatusClass.FAILURE), f"{name} {case}/{form}: {sol.status.name}"


@pytest.mark.parametrize("name", BACKENDS)
def test_table_row(name: str) -> None:
    """Every installed backend has its row, and a row lists a case's class or failures only."""
    assert name in TABLE, f"{name} is missing from the status table of {DOC.name}"
    for case, statuses in TABLE[name].items():
        kind = CASES[case][0]
        assert statuses, f"{name} {case}: empty cell"
        for status in statuses:
            assert status.kind in (kind, StatusClass.FAILURE, StatusClass.LIMIT), (name, case, status)


@pytest.mark.parametrize("case", ["non_convex", "empty", "empty_rows", "empty_infeasible"])
def test_layer_decides_the_same_for_all(case: str) -> None:
    """Cases the layer decides itself give one status on every backend."""
    kind, qp, staged = CASES[case]
    seen = set()
    for name in BACKENDS:
        problem = staged if _staged_only(name) else qp
        if problem is None:
            continue
        solver = make_solver(name, CAPPED.get(name, SETTINGS))
        solver.setup(problem)
        seen.add(solver.solve().status)
    assert len(seen) == 1 and next(iter(seen)).kind is kind, seen


@pytest.mark.parametrize("case", ["infeasible_eq", "infeasible_ineq", "dual_infeasible"])
def test_same_class_from_every_detecting_backend(case: str) -> None:
    """Backends that detect infeasibility or unboundedness agree on the class and status."""
    kind, qp, staged = CASES[case]
    detected = set()
    for name in BACKENDS:
        problem = staged if _staged_only(name) else qp
        if problem is None:
            continue
        solver = make_solver(name, CAPPED.get(name, SETTINGS))
        solver.setup(problem)
        status = solver.solve().status
        if status.kind is kind:
            detected.add(status)
    assert len(detected) == 1, detected


@pytest.mark.parametrize("name", [n for n in BACKENDS if n != "kkt-riccati"])
def test_update_stages_decides_convexity_block_by_block(name: str) -> None:
    """A window made non-convex by update_stages (one indefinite Q_k) is NON_CONVEX, and
    convex again once the block is restored; the same verdict as a fresh setup gives."""
    good = _staged(x_lb=-1.0, x_ub=1.0)
    solver = make_solver(name, CAPPED.get(name, SETTINGS))
    solver.setup(good)
    assert solver.solve().status.kind is StatusClass.OPTIMAL
    bad_Q = good.Q.copy()
    bad_Q[1, 0, 0] = -1.0
    solver.update_stages(Q=bad_Q)
    assert solver.solve().status is SolveStatus.NON_CONVEX
    fresh = make_solver(name, CAPPED.get(name, SETTINGS))
    fresh.setup(_staged(Q=bad_Q, x_lb=-1.0, x_ub=1.0))
    assert fresh.solve().status is SolveStatus.NON_CONVEX
    solver.update_stages(Q=good.Q)
    assert solver.solve().status.kind is StatusClass.OPTIMAL

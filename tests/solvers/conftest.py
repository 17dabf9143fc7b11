"""The one table of the conformance suite: backend -> settings, tolerances, allowed statuses.

Built from :func:`solvers.available_solvers`, so a backend whose module appears (``kkt``,
``kkt-riccati``) is tested as soon as it imports; a backend missing from ``TABLE`` runs
with ``DEFAULT``.

Every backend runs at ``eps_abs = eps_rel = 1e-10``. ``tol`` is the agreement with Clarabel
at 1e-12 (relative: ``max|x - x_ref| / (1 + max|x_ref|)`` and
``|f - f_ref| / (1 + |f_ref|)``):

* 1e-9 — OSQP (solution polishing lands on the active set's exact solution), DAQP and
  quadprog (active-set methods, exact on the final working set), SCS at 1e-10 (measured
  below 1e-9 on every family here) and qpsolvers' OSQP;
* 1e-7 — the interior-point methods (Clarabel itself and through qpsolvers and cvxpy, PIQP,
  and the project's ``kkt`` / ``kkt-riccati``) and ProxQP (duality-gap check on): they
  stop at a small but nonzero complementarity gap, and on degenerate or semidefinite
  problems the distance to the exact solution grows like the square root of the gap
  (measured up to 1e-8 at 1e-10);
  1e-7 is also the figure required of ``kkt`` and ``kkt-riccati``;
* 1e-5 — HiGHS through qpsolvers: its QP solver has no relative tolerance in qpsolvers'
  interface and stops with objective errors up to 5e-7 relative.

``extra`` lists statuses a backend may give on a family besides the family's own, each
with the reason; a status outside the allowed set fails the test.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from solvers import QP, QPSolution, SolverSettings, SolveStatus, StagedQP, available_solvers, make_solver
from tests.solvers.problems import FAMILIES

ERROR = SolveStatus.ERROR
PRIMAL_INFEASIBLE = SolveStatus.PRIMAL_INFEASIBLE

TEST_SETTINGS = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=20000)
#: Interior-point methods at 1e-10 stop up to 3e-7 from the exact x on near-degenerate
#: problems (a weakly active bound; see test_near_degenerate_staged); at 1e-11 within 4e-9.
IPM_SETTINGS = SolverSettings(eps_abs=1e-11, eps_rel=1e-11, max_iter=20000)
REFERENCE_SETTINGS = SolverSettings(eps_abs=1e-12, eps_rel=1e-12, max_iter=500)


@dataclass(frozen=True)
class Backend:
    """How one backend is tested."""

    tol: float
    #: family -> statuses allowed besides the family's own
    extra: dict[str, frozenset[SolveStatus]] = field(default_factory=dict)
    #: takes StagedQP only (runs on the stage-wise forms)
    staged_only: bool = False
    settings: SolverSettings = TEST_SETTINGS


_NO_CODE = {  # qpsolvers keeps no status code of these solvers: a failure is ERROR
    "primal_infeasible": frozenset({ERROR}),
    "dual_infeasible": frozenset({ERROR}),
}
_NEEDS_PD = {  # quadprog requires P positive definite; qpsolvers raises otherwise
    "semidefinite": frozenset({ERROR}),
    "degenerate": frozenset({ERROR}),
    "dual_infeasible": frozenset({ERROR}),
}

#: HiGHS's QP solver stops with stationarity residuals of 4e-8 to 2e-7 (relative to
#: max(|P x|, |q|, |A'y|)) on these families at eps 1e-10, above the layer's strict bound
#: (10 max(eps, 1e-10) = 1e-9 relative, solvers.verify): its answers are SOLVED_INACCURATE.
_HIGHS = {
    **_NO_CODE,
    **{
        fam: frozenset({SolveStatus.SOLVED_INACCURATE})
        for fam in ("feasible", "semidefinite", "equality", "bounds", "degenerate")
    },
}

TABLE: dict[str, Backend] = {
    "osqp": Backend(1e-9),
    "clarabel": Backend(1e-7, settings=IPM_SETTINGS),
    "cvxpy": Backend(1e-7, settings=IPM_SETTINGS),
    "kkt": Backend(1e-7, settings=IPM_SETTINGS),
    # at eps 1e-11 kkt-riccati stops with NUMERICAL_ERROR on a semidefinite staged problem
    "kkt-riccati": Backend(1e-7, staged_only=True),
    "daqp": Backend(1e-9),
    "piqp": Backend(1e-7, settings=IPM_SETTINGS),
    # ProxQP (as through qpsolvers) reports some problems with duplicate rows as primal infeasible.
    "proxsuite": Backend(1e-7, extra={"degenerate": frozenset({PRIMAL_INFEASIBLE})}, settings=IPM_SETTINGS),
    "qpsolvers:clarabel": Backend(1e-7, settings=IPM_SETTINGS),
    "qpsolvers:daqp": Backend(1e-9, extra=_NO_CODE),
    "qpsolvers:highs": Backend(1e-5, extra=_HIGHS),
    "qpsolvers:osqp": Backend(1e-9),
    "qpsolvers:piqp": Backend(1e-7, settings=IPM_SETTINGS),
    # ProxQP reports some problems with duplicate rows as primal infeasible.
    "qpsolvers:proxqp": Backend(
        1e-7, extra={"degenerate": frozenset({PRIMAL_INFEASIBLE})}, settings=IPM_SETTINGS
    ),
    "qpsolvers:quadprog": Backend(1e-9, extra=_NEEDS_PD),
    "qpsolvers:scs": Backend(1e-9),
}
DEFAULT = Backend(1e-6)

BACKENDS = available_solvers()
FORMS = ("canonical", "staged")


def spec(name: str) -> Backend:
    return TABLE.get(name, DEFAULT)


def allowed(name: str, family: str) -> frozenset[SolveStatus]:
    return frozenset({FAMILIES[family].status}) | spec(name).extra.get(family, frozenset())


def cases(forms: tuple[str, ...] = FORMS) -> list[tuple[str, str]]:
    """``(backend, form)`` pairs; stage-wise-only backends get the stage-wise form only."""
    return [(b, f) for b in BACKENDS for f in forms if f == "staged" or not spec(b).staged_only]


def run(name: str, problem: QP | StagedQP, settings: SolverSettings | None = None) -> QPSolution:
    solver = make_solver(name, spec(name).settings if settings is None else settings)
    solver.setup(problem)
    return solver.solve()


@functools.cache
def family_problem(family: str, form: str, seed: int) -> QP | StagedQP:
    rng = np.random.default_rng(seed)
    fam = FAMILIES[family]
    return fam.canonical(rng) if form == "canonical" else fam.staged(rng)


@functools.cache
def family_reference(family: str, form: str, seed: int) -> QPSolution:
    return run("clarabel", family_problem(family, form, seed), REFERENCE_SETTINGS)


def rel_error(sol: QPSolution, ref: QPSolution) -> tuple[float, float]:
    """Relative errors in ``x`` and in the objective."""
    ex = float(np.max(np.abs(sol.x - ref.x), initial=0.0) / (1.0 + np.max(np.abs(ref.x), initial=0.0)))
    eo = abs(sol.objective - ref.objective) / (1.0 + abs(ref.objective))
    return ex, eo


def kkt_residuals(sol: QPSolution) -> tuple[float, float, float]:
    """Scaled primal, dual and complementarity residuals of ``(x, y)``.

    Primal: distance of ``A x`` to ``[l, u]`` over ``1 + max|A x|``. Dual:
    ``||P x + q + A'y||_inf`` over ``1 + max(|q|, |P x|, |A'y|)``, and a positive multiplier
    on a row without a finite upper side (or a negative one without a finite lower side)
    over ``1 + max|y|``. Complementarity: ``max_i y_i^+ |u_i - A_i x| + y_i^- |A_i x - l_i|``
    over ``1 + max|y| (1 + max|A x|)``.
    """
    qp = sol.qp
    x, y = sol.x, sol.y
    Ax = qp.A @ x
    Px = qp.P @ x
    ATy = qp.A.T @ y
    amax = float(np.max(np.abs(Ax), initial=0.0))
    primal = sol.primal_residual / (1.0 + amax)
    scale = 1.0 + max(
        float(np.max(np.abs(qp.q), initial=0.0)),
        float(np.max(np.abs(Px), initial=0.0)),
        float(np.max(np.abs(ATy), initial=0.0)),
    )
    ymax = float(np.max(np.abs(y), initial=0.0))
    y_up, y_lo = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    up, lo = np.isfinite(qp.u), np.isfinite(qp.l)
    wrong_side = max(float(np.max(y_up[~up], initial=0.0)), float(np.max(y_lo[~lo], initial=0.0)))
    dual = max(sol.dual_residual / scale, wrong_side / (1.0 + ymax))
    gap_up = y_up[up] * np.abs(qp.u[up] - Ax[up])
    gap_lo = y_lo[lo] * np.abs(Ax[lo] - qp.l[lo])
    gap = max(float(np.max(gap_up, initial=0.0)), float(np.max(gap_lo, initial=0.0)))
    comp = gap / (1.0 + ymax * (1.0 + amax))
    return primal, dual, comp

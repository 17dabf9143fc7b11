r"""ProxQP through proxsuite's own Python API (``proxsuite.proxqp.dense.QP``) behind
:class:`~solvers.base.BaseSolver`.

ProxQP solves ``min 1/2 x'Hx + g'x  s.t.  A x = b,  l <= C x <= u``. At setup the rows of
``l <= A x <= u`` are split once (:class:`~solvers.backends._split.EqIneqSplit`): rows with
``l = u`` go to ``A x = b``, the others to the two-sided ``C`` (an infinite side passes as
``inf``), and rows with both sides infinite are left out. With ProxQP's
``H x + g + A'y + C'z = 0`` (``z > 0`` at an upper side, ``z < 0`` at a lower one) the
project's multiplier is ``y`` on an equality row and ``z`` on an inequality row, unchanged.

What persists: the ``dense.QP`` object (its workspace, preconditioner and last iterate) and
the dense ``H``, ``A_eq`` and ``C`` arrays (column-major) with the positions of every entry of
the canonical QP's ``P_upper.data`` (and its mirror) and ``A.data`` in them. :meth:`update`
scatters the changed values into those arrays (one indexed assignment per field) and marks
them; the next :meth:`solve` hands the marked ones to ProxQP's ``update`` (which refactors,
ProxQP's own work, so it is counted in ``solve_time``) and solves. ``P`` and ``A`` flagged
as changed but equal to the values last pushed are not pushed again. An update that moves a
row between the blocks rebuilds the ``QP`` object (its iterate is lost).

The dense interface is used because it is the faster one on the MHE window: at ``N = 5``
(n = 44, m = 64) a warm re-solve takes 5.7 us dense and 38 us sparse, a cold solve 88 us
dense and 94 us sparse (medians, same process, eps 1e-7).

Warm start: with ``warm_start`` on, a solve without a guess starts from ProxQP's own last
result, unless that solve failed: its primal and dual iterate, with the proximal parameters
reset (``InitialGuess.COLD_START_WITH_PREVIOUS_RESULT``). ``WARM_START_WITH_PREVIOUS_RESULT``,
which also keeps the proximal parameters of the end of the last solve, is not used: on the
MHE windows (``python -m benchmarks.solvers --N 5 --eps 1e-7``, 300 windows) it stopped
within its tolerances with ``x`` up to 1e-1 (relative) from the exact answer on 5 windows,
where the iterate alone, or a start from ProxQP's own initial guess, stayed within 2e-5. A
guess ``(x, y)`` given to ``solve`` is passed to ProxQP's ``solve(x, y_eq, z_in)``
(``InitialGuess.WARM_START``); otherwise ProxQP starts from its equality-constrained initial
guess. A warm-started solve that fails is repeated once from that initial guess (seen once
in the tests: a solve warm-started after ``update`` ran to its iteration limit on a problem
ProxQP solves cold in 14 iterations, and did not recur). The duality-gap check is on by
default (option ``check_duality_gap``): without it ProxQP may stop on small residuals alone.
ProxQP has no time limit. An exception raised by proxsuite is a failure of the solver: ``ERROR``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import proxsuite

from solvers.backends._common import SettingsTable, same, translate_settings
from solvers.backends._split import EqIneqSplit, LastValues, upper_positions
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

_proxqp = proxsuite.proxqp
_Out = _proxqp.QPSolverOutput
_Guess = _proxqp.InitialGuess

#: ProxQP status -> SolveStatus (anything else: ERROR). "Closest primal feasible" is the
#: solution of a relaxed problem that ProxQP solves when the problem is primal infeasible.
STATUS: dict[Any, SolveStatus] = {
    _Out.PROXQP_SOLVED: SolveStatus.SOLVED,
    _Out.PROXQP_MAX_ITER_REACHED: SolveStatus.MAX_ITER,
    _Out.PROXQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    _Out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    _Out.PROXQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    _Out.PROXQP_NOT_RUN: SolveStatus.ERROR,
}

#: SolverSettings field -> ProxQP settings. The tolerances set both the residual and the
#: duality-gap criteria; ``warm_start`` picks the initial guess (module docstring).
SETTINGS: SettingsTable = {
    "eps_abs": (("eps_abs", same), ("eps_duality_gap_abs", same)),
    "eps_rel": (("eps_rel", same), ("eps_duality_gap_rel", same)),
    "max_iter": (("max_iter", same),),
    "time_limit": (),
    "warm_start": (),
    "verbose": (("verbose", bool),),
}

#: Defaults of this backend that differ from ProxQP's own.
DEFAULTS: dict[str, Any] = {"check_duality_gap": True}

#: Exceptions proxsuite's bindings raise on data or a state they reject.
NATIVE_ERRORS = (RuntimeError, ValueError)


def _native_names() -> frozenset[str]:
    settings = _proxqp.dense.QP(1, 0, 0).settings
    return frozenset(k for k in dir(settings) if not k.startswith("_") and k != "initial_guess")


class ProxQPSolver(BaseSolver):
    """Persistent ProxQP solver, dense interface (see the module docstring)."""

    name: ClassVar[str] = "proxsuite"
    first_order: ClassVar[bool] = True  # proximal augmented Lagrangian: many cheap iterations
    warm_starts_from_last: ClassVar[bool] = False  # ProxQP keeps its own last result
    known_options: ClassVar[frozenset[str]] = _native_names()
    _split: EqIneqSplit  # set by _setup (BaseSolver calls nothing else before setup)

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        self._options = {**DEFAULTS, **translate_settings(self.settings, SETTINGS)}
        try:
            self._apply_options(_proxqp.dense.QP(1, 0, 0))
        except (TypeError, ValueError) as exc:
            raise InvalidSettingsError(f"proxsuite rejected the settings {self._options}: {exc}") from exc
        self._solver: Any = None
        self._dirty: set[str] = set()
        self._guess: tuple[np.ndarray, np.ndarray] | None = None
        self._last_ok = False
        #: How many times the solver was built (setup plus rebuilds); updates in place keep it.
        self.builds = 0
        self._setup_failure: SolveStatus | None = None

    def _apply_options(self, solver: Any) -> None:
        for key, value in self._options.items():
            setattr(solver.settings, key, value)

    def _setup(self, qp: QP) -> None:
        self.builds = 0
        self._build(qp)

    def _build(self, qp: QP) -> None:
        split = EqIneqSplit.of(qp)
        self._split = split
        n, n_eq, n_in = qp.n, int(split.eq.rows.size), int(split.ineq.rows.size)
        self._h = np.zeros(n * n)
        self._h_pos, self._h_mirror = upper_positions(qp.P_upper, "F")
        self._a = np.zeros(n_eq * n)
        self._a_pos = split.eq.dense_positions("F")
        self._c = np.zeros(n_in * n)
        self._c_pos = split.ineq.dense_positions("F")
        self._scatter_P(qp)
        self._scatter_A(qp)
        self._q = qp.q.copy()
        self._b = qp.u[split.eq.rows]
        self._l = qp.l[split.ineq.rows]
        self._u = qp.u[split.ineq.rows]
        self._last_values = LastValues(qp)
        self._dirty = set()
        self._last_ok = False
        self._setup_failure = None
        self._solver = _proxqp.dense.QP(n, n_eq, n_in)
        self._apply_options(self._solver)
        try:
            self._solver.init(
                self._dense(self._h, n),
                self._q,
                self._dense(self._a, n_eq) if n_eq else None,
                self._b if n_eq else None,
                self._dense(self._c, n_in) if n_in else None,
                self._l if n_in else None,
                self._u if n_in else None,
            )
        except NATIVE_ERRORS:
            self._setup_failure = SolveStatus.ERROR
        self.builds += 1

    def _dense(self, flat: np.ndarray, rows: int) -> np.ndarray:
        """The column-major ``rows x n`` view of a flat buffer."""
        return flat.reshape((rows, self.qp.n), order="F")

    def _scatter_P(self, qp: QP) -> None:
        data = qp.P_upper_data
        self._h[self._h_pos] = data
        self._h[self._h_mirror] = data

    def _scatter_A(self, qp: QP) -> None:
        split = self._split
        if split.eq.rows.size:
            self._a[self._a_pos] = qp.A_data[split.eq.src]
        if split.ineq.rows.size:
            self._c[self._c_pos] = qp.A_data[split.ineq.src]

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        split = self._split
        if self._setup_failure is not None or ((changed["l"] or changed["u"]) and not split.same_layout(qp)):
            self._build(qp)
            return
        if changed["P"] and self._last_values.new_P(qp):
            self._scatter_P(qp)
            self._dirty.add("H")
        if changed["A"] and self._last_values.new_A(qp):
            self._scatter_A(qp)
            self._dirty.add("A")
        if changed["q"]:
            self._q[:] = qp.q
            self._dirty.add("g")
        if changed["l"] or changed["u"]:
            self._b[:] = qp.u[split.eq.rows]
            self._l[:] = qp.l[split.ineq.rows]
            self._u[:] = qp.u[split.ineq.rows]
            self._dirty.add("b")

    def _push(self) -> None:
        """Hand the values changed since the last solve to ProxQP's ``update``."""
        dirty = self._dirty
        if not dirty:
            return
        n_eq, n_in = int(self._split.eq.rows.size), int(self._split.ineq.rows.size)
        kwargs: dict[str, Any] = {}
        if "H" in dirty:
            kwargs["H"] = self._dense(self._h, self.qp.n)
        if "g" in dirty:
            kwargs["g"] = self._q
        if "A" in dirty:
            if n_eq:
                kwargs["A"] = self._dense(self._a, n_eq)
            if n_in:
                kwargs["C"] = self._dense(self._c, n_in)
        if "b" in dirty:
            if n_eq:
                kwargs["b"] = self._b
            if n_in:
                kwargs["l"], kwargs["u"] = self._l, self._u
        self._dirty = set()
        if kwargs:
            self._solver.update(**kwargs)

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:
        self._guess = guess

    def _run(self) -> None:
        """One ProxQP solve from the initial guess the settings and ``_guess`` call for."""
        solver, guess = self._solver, self._guess
        if guess is not None:
            split = self._split
            solver.settings.initial_guess = _Guess.WARM_START
            solver.solve(guess[0], guess[1][split.eq.rows], guess[1][split.ineq.rows])
            return
        warm = self.settings.warm_start and self._last_ok
        solver.settings.initial_guess = (
            _Guess.COLD_START_WITH_PREVIOUS_RESULT if warm else _Guess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        )
        solver.solve()

    def _solve(self) -> RawResult:
        if self._setup_failure is not None:
            return RawResult(None, None, self._setup_failure)
        warm = self._guess is not None or (self.settings.warm_start and self._last_ok)
        try:
            self._push()
            self._run()
            res = self._solver.results
            status = STATUS.get(res.info.status, SolveStatus.ERROR)
            iterations = int(res.info.iter)
            if warm and not status.ok:  # retried once from ProxQP's own initial guess
                self._guess, self._last_ok = None, False
                self._run()
                res = self._solver.results
                status = STATUS.get(res.info.status, SolveStatus.ERROR)
                iterations += int(res.info.iter)
        except NATIVE_ERRORS:
            self._last_ok = False
            return RawResult(None, None, SolveStatus.ERROR)
        self._last_ok = status.ok
        if not status.ok:
            return RawResult(None, None, status, iterations)
        y = self._split.y(np.asarray(res.y, dtype=float), np.asarray(res.z, dtype=float), self.qp.m)
        return RawResult(np.array(res.x, dtype=float), y, status, iterations)

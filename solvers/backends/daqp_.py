r"""DAQP through its own Python API (``daqp.Model``) behind :class:`~solvers.base.BaseSolver`.

DAQP (a dual active-set method for dense problems) solves
``min 1/2 x'Hx + f'x  s.t.  blower <= A x <= bupper`` with the constraint types in
``sense`` (5: equality, 1: active upper side, 3: active lower side, 0: inactive). The
canonical QP maps onto it row by row: ``A`` dense (row-major), ``bupper = u``,
``blower = l`` (infinite sides pass as ``inf``, which DAQP treats as no bound), and rows with
``l = u`` marked as equalities. DAQP's multipliers ``lam`` already follow the project's
convention (``H x + f + A' lam = 0``, ``lam > 0`` at an upper side, ``< 0`` at a lower one).
DAQP's simple bounds (the first rows of ``bupper`` acting on a prefix of ``x``) are not
used: every row is a general one, so updates never change the layout.

What persists: the ``daqp.Model`` (its workspace, the factorization of ``H`` and the working
set of the last solve) and the dense ``H`` and ``A`` arrays with the positions of every entry
of the canonical QP's ``P_upper.data`` (and its mirror) and ``A.data`` in them, and the bound
and sense arrays. :meth:`update` scatters the changed values into those arrays (one indexed
assignment per field) and marks them; the next :meth:`solve` hands the marked ones to
``Model.update`` (which refactors ``H`` and forms DAQP's least-distance problem, DAQP's own
work, so it is counted in ``solve_time``) and solves. ``P`` and ``A`` flagged as changed
but equal to the values last pushed are not pushed again (no refactorization for a window
whose weights did not change).

Warm start: with ``warm_start`` on, a solve without a guess starts from the working set
DAQP kept from its last solve (``Model.update`` without ``sense`` keeps it). A guess
``(x, y)`` given to ``solve`` sets the working set from the signs of ``y`` (``sense`` 1 / 3
where ``y > 0`` / ``y < 0`` on a finite side); with ``warm_start`` off every solve starts
from the equalities alone. If a warm-started solve fails, it is repeated once from the
equalities alone (a working set carried over from another problem can be inconsistent).

A positive semidefinite ``H`` is handled by DAQP's automatic proximal regularization
(``eps_prox < 0``, its default). DAQP has a primal tolerance only (``eps_abs``; its dual
tolerance keeps DAQP's default) and no log (``verbose`` is ignored).
"""

from __future__ import annotations

from typing import Any, ClassVar

import daqp
import numpy as np

from solvers.backends._common import SettingsTable, same, translate_settings
from solvers.backends._split import LastValues, dense_positions, upper_positions
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

#: DAQP exit flag -> SolveStatus (anything else: ERROR). 2 (optimal with a soft constraint
#: violated) cannot occur without soft constraints; 4 is optimal found at DAQP's noise floor
#: with a constraint violated by more than ``primal_tol``. -5 means ``H`` could not be
#: factored, -6 inconsistent (or dependent) equalities in the initial working set.
#: Data magnitude above which DAQP's infeasibility verdict is read as an overflow.
OVERFLOW = 1e150

STATUS: dict[int, SolveStatus] = {
    1: SolveStatus.SOLVED,
    2: SolveStatus.SOLVED_INACCURATE,
    4: SolveStatus.SOLVED_INACCURATE,
    -1: SolveStatus.PRIMAL_INFEASIBLE,
    -2: SolveStatus.NUMERICAL_ERROR,  # cycling
    -3: SolveStatus.DUAL_INFEASIBLE,
    -4: SolveStatus.MAX_ITER,
    -5: SolveStatus.NUMERICAL_ERROR,
    -6: SolveStatus.NUMERICAL_ERROR,
    -7: SolveStatus.TIME_LIMIT,
}

#: SolverSettings field -> DAQP settings (time limit 0: none).
SETTINGS: SettingsTable = {
    "eps_abs": (("primal_tol", same),),
    "eps_rel": (),
    "max_iter": (("iter_limit", same),),
    "time_limit": (("time_limit", lambda t: 0.0 if t is None else float(t)),),
    "warm_start": (),
    "verbose": (),
}

EQUALITY, ACTIVE_UPPER, ACTIVE_LOWER = 5, 1, 3

#: Exceptions DAQP's bindings raise on data they reject.
NATIVE_ERRORS = (RuntimeError, ValueError)


def _native_names() -> frozenset[str]:
    return frozenset(daqp.Model().settings)


class DAQPSolver(BaseSolver):
    """Persistent DAQP solver (see the module docstring)."""

    name: ClassVar[str] = "daqp"
    warm_starts_from_last: ClassVar[bool] = False  # DAQP keeps its own working set
    known_options: ClassVar[frozenset[str]] = _native_names()

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        self._options = translate_settings(self.settings, SETTINGS)
        try:
            daqp.Model().settings = self._options
        except (TypeError, ValueError, KeyError) as exc:
            raise InvalidSettingsError(f"daqp rejected the settings {self._options}: {exc}") from exc
        self._model: Any = None
        self._dirty: set[str] = set()
        self._guess: tuple[np.ndarray, np.ndarray] | None = None
        self._last_ok = False
        self._setup_failure: SolveStatus | None = None

    def _setup(self, qp: QP) -> None:
        n, m = qp.n, qp.m
        # DAQP's update rejects empty constraint arrays: an unconstrained QP gets one free row.
        m_native = max(m, 1)
        self._H = np.zeros((n, n))
        self._h_pos, self._h_mirror = upper_positions(qp.P_upper, "C")
        self._A = np.zeros((m_native, n))
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(qp.A.indptr))
        self._a_pos = dense_positions(qp.A.indices.astype(np.int64), cols, (m_native, n), "C")
        self._scatter(qp, P=True, A=True)
        self._f = qp.q.copy()
        self._bu = np.full(m_native, np.inf)
        self._bl = np.full(m_native, -np.inf)
        self._bu[:m] = qp.u
        self._bl[:m] = qp.l
        self._base_sense = np.zeros(m_native, dtype=np.int32)
        eq = qp.l == qp.u
        self._eq_key = eq.tobytes()
        self._base_sense[:m] = np.where(eq, EQUALITY, 0)
        self._last_values = LastValues(qp)
        self._dirty = set()
        self._last_ok = False
        self._setup_failure = None
        self._model = daqp.Model()
        try:
            sense = self._base_sense.copy()
            code, _ = self._model.setup(self._H, self._f, self._A, self._bu, self._bl, sense)
            self._model.settings = self._options
        except NATIVE_ERRORS:
            code = -101
        if code < 0:
            self._setup_failure = STATUS.get(int(code), SolveStatus.ERROR)

    def _scatter(self, qp: QP, *, P: bool, A: bool) -> None:
        if P:
            H = self._H.reshape(-1)
            data = qp.P_upper_data
            H[self._h_pos] = data
            H[self._h_mirror] = data
        if A:
            self._A.reshape(-1)[self._a_pos] = qp.A_data

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        if self._setup_failure is not None:
            self._setup(qp)
            return
        if changed["P"] and self._last_values.new_P(qp):
            self._scatter(qp, P=True, A=False)
            self._dirty.add("H")
        if changed["A"] and self._last_values.new_A(qp):
            self._scatter(qp, P=False, A=True)
            self._dirty.add("A")
        if changed["q"]:
            self._f[:] = qp.q
            self._dirty.add("f")
        if changed["l"] or changed["u"]:
            m = qp.m
            self._bu[:m] = qp.u
            self._bl[:m] = qp.l
            self._dirty.add("b")
            eq = qp.l == qp.u
            if eq.tobytes() != self._eq_key:
                self._eq_key = eq.tobytes()
                self._base_sense[:m] = np.where(eq, EQUALITY, 0)
                self._dirty.add("sense")
                self._last_ok = False

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:
        self._guess = guess

    def _start_sense(self) -> np.ndarray | None:
        """The working set to start from, or None to keep DAQP's own from its last solve."""
        if self._guess is not None:
            y = self._guess[1]
            sense = self._base_sense.copy()
            free = sense != EQUALITY
            sense[free & (y > 0) & np.isfinite(self._bu)] = ACTIVE_UPPER
            sense[free & (y < 0) & np.isfinite(self._bl)] = ACTIVE_LOWER
            return sense
        if self.settings.warm_start and self._last_ok and "sense" not in self._dirty:
            return None
        return self._base_sense.copy()

    def _run(self, sense: np.ndarray | None) -> tuple[Any, int, dict[str, Any]]:
        """Push the marked data (and ``sense``) to the model and solve once."""
        dirty = self._dirty
        kwargs: dict[str, Any] = {}
        if "H" in dirty:
            kwargs["H"] = self._H
        if "f" in dirty:
            kwargs["f"] = self._f
        if "A" in dirty:
            kwargs["A"] = self._A
        if "b" in dirty:
            kwargs["bupper"], kwargs["blower"] = self._bu, self._bl
        if sense is not None:
            kwargs["sense"] = sense
        self._dirty = set()
        if kwargs:
            code = self._model.update(**kwargs)
            if code is not None and code < 0:
                return None, int(code), {}
        x, _, code, info = self._model.solve()
        return x, int(code), info

    def _solve(self) -> RawResult:
        if self._setup_failure is not None:
            return RawResult(None, None, self._setup_failure)
        sense = self._start_sense()
        warm = sense is None or self._guess is not None
        try:
            x, code, info = self._run(sense)
            iterations = int(info.get("iterations", 0))
            if code < 0 and warm:
                x, code, info = self._run(self._base_sense.copy())
                iterations += int(info.get("iterations", 0))
        except NATIVE_ERRORS:
            self._last_ok = False
            return RawResult(None, None, SolveStatus.ERROR)
        status = STATUS.get(code, SolveStatus.ERROR)
        if status is SolveStatus.PRIMAL_INFEASIBLE and self._overflows():
            # DAQP's products of data near 1e300 overflow and end in its infeasibility code
            # (seen with q = 1e300 on a feasible box): no certificate to trust
            status = SolveStatus.NUMERICAL_ERROR
        self._last_ok = status.ok
        if not status.ok:
            return RawResult(None, None, status, iterations)
        y = np.array(info["lam"][: self.qp.m], dtype=float)
        return RawResult(np.array(x, dtype=float), y, status, iterations)

    def _overflows(self) -> bool:
        """Whether some finite data is so large (above 1e150) that its square overflows."""
        qp = self.qp
        finite = [v[np.isfinite(v)] for v in (qp.q, qp.l, qp.u, qp.P_upper_data, qp.A_data)]
        return any(v.size and float(np.max(np.abs(v))) > OVERFLOW for v in finite)

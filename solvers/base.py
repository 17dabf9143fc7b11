"""The protocol every backend implements, and the base class that times and packages solves.

A persistent solver is made by :func:`solvers.make_solver`, then::

    solver.setup(qp)                 # QP or StagedQP; factorizations, caches, etc.
    solver.update(q=..., u=...)      # new values, same sparsity
    sol = solver.solve()             # warm-started from the previous solution if enabled

Set up with a :class:`~solvers.problem.StagedQP`, every backend also takes the per-sample
path ``solver.update_stages(A=..., q=...)``: the new stage arrays are scattered into the
canonical QP's native data through a :class:`~solvers.staged_layout.StagedLayout` computed at
setup, with no sparse matrix built or re-validated, and handed to the backend's ``_update``.

Backends subclass :class:`BaseSolver` and implement ``_setup``, ``_update`` and ``_solve``;
the base class validates input, measures ``setup_time`` and ``solve_time`` the same way for
every backend (``time.perf_counter`` around the backend's own call) and builds the
:class:`~solvers.solution.QPSolution`.

Statuses (the same rules for every backend, :class:`~solvers.solution.SolveStatus`):

* ``P`` is checked for convexity at setup (:func:`solvers.verify.convex`, again in
  ``solve`` when an update brought new values of ``P``); a non-convex problem is
  ``NON_CONVEX`` and the backend's solve is not called;
* a problem without variables (``n = 0``) is decided here: ``SOLVED`` (``x`` empty,
  ``y = 0``) when ``0`` lies in every ``[l_i, u_i]``, else ``PRIMAL_INFEASIBLE``;
* an exception raised inside the backend's setup or solve (other than this package's
  errors for bad input or usage) is a failure of that backend: ``NUMERICAL_ERROR`` for an
  arithmetic or linear-algebra error, ``ERROR`` otherwise (kept in ``last_error``);
* a reported optimum is checked against the problem (:func:`solvers.verify.checked_status`)
  and downgraded to ``SOLVED_INACCURATE`` or ``CHECK_FAILED`` when it fails.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from solvers import verify
from solvers._staged_kernels import CONVEX_Q, CONVEX_R
from solvers.errors import InvalidProblemError, SolversError, SolverUsageError
from solvers.problem import QP, Matrix, StagedQP
from solvers.settings import SolverSettings
from solvers.solution import QPSolution, SolveStatus
from solvers.staged_layout import FIELDS, StagedLayout


@dataclass(frozen=True)
class RawResult:
    """What a backend's ``_solve`` hands back to the base class."""

    x: np.ndarray | None
    y: np.ndarray | None
    status: SolveStatus
    iterations: int = 0


@runtime_checkable
class Solver(Protocol):
    """A persistent QP solver."""

    name: str
    settings: SolverSettings

    def setup(self, problem: QP | StagedQP) -> None: ...

    def update(
        self,
        *,
        q: np.ndarray | None = None,
        l: np.ndarray | None = None,
        u: np.ndarray | None = None,
        P: Matrix | None = None,
        A: Matrix | None = None,
    ) -> None: ...

    def update_problem(self, problem: QP | StagedQP) -> None: ...

    def solve(self, warm_start: QPSolution | tuple[np.ndarray, np.ndarray] | None = None) -> QPSolution: ...


class BaseSolver(abc.ABC):
    """Common machinery of the backends (see the module docstring)."""

    name: ClassVar[str] = "base"
    #: Whether ``solve()`` without a guess starts from this solver's previous solution
    #: (a backend that keeps its own iterate between solves sets this to False).
    warm_starts_from_last: ClassVar[bool] = True
    #: Whether its iterations are cheap first-order (ADMM-type) steps, so that it needs
    #: many more of them than an interior-point or active-set method.
    first_order: ClassVar[bool] = False
    #: Whether it has the stage-wise fast path ``update_stages(...)`` / ``solve_fast()``.
    fast_path: ClassVar[bool] = False
    #: Backend option names accepted in ``SolverSettings.options``.
    known_options: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, settings: SolverSettings | None = None) -> None:
        self.settings = SolverSettings() if settings is None else settings
        self.settings.check_options(self.name, self.known_options)
        self._qp: QP | None = None
        self._staged: StagedQP | None = None
        self._setup_time = 0.0
        self._update_time = 0.0
        self._last: QPSolution | None = None
        #: Stage layout of the set-up window and the native data of the current problem
        #: (None when not set up with a StagedQP, or after a non-stage-wise update).
        self._stage_layout: StagedLayout | None = None
        self._native: np.ndarray | None = None
        #: Whether the ``P`` last checked (``_checked_P``, or that of the problem ``_checked_qp``)
        #: is not positive semidefinite.
        self._non_convex = False
        self._checked_P: object = None
        self._checked_qp: object = None
        #: Convexity state of a window's stage blocks (:func:`solvers._staged_kernels.scatter_stages`).
        self._stage_state = np.array([0.0, 0.0, 1.0, 1.0])
        #: Exception raised inside the backend by the last setup or solve, if any.
        self.last_error: BaseException | None = None
        self._setup_error: BaseException | None = None

    # -- public API -----------------------------------------------------------------------

    @property
    def qp(self) -> QP:
        """The canonical problem currently set up."""
        if self._qp is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before using the solver")
        return self._qp

    @property
    def update_time(self) -> float:
        """Wall time [s] of the backend's own part of the last update (``time.perf_counter``
        around its ``_update`` hook: e.g. OSQP's refactorization, Clarabel's data update),
        0 before any update."""
        return self._update_time

    @property
    def problem(self) -> QP | StagedQP:
        """The problem as it was given (a ``StagedQP`` if one was set up or updated)."""
        return self._staged if self._staged is not None else self.qp

    def setup(self, problem: QP | StagedQP) -> None:
        """Set the solver up for ``problem`` (a :class:`QP` or a :class:`StagedQP`)."""
        if isinstance(problem, StagedQP):
            self._staged = problem
            qp = problem.canonical
        elif isinstance(problem, QP):
            self._staged = None
            qp = problem
        else:
            raise TypeError(f"setup expects a QP or StagedQP, got {type(problem).__name__}")
        self._qp = qp
        self._last = None
        self._update_time = 0.0
        self._stage_layout = self._native = None
        if self._staged is not None and type(self).update_stages is BaseSolver.update_stages:
            layout = StagedLayout(self._staged)
            self._stage_state = np.array([0.0, 0.0, 1.0, 1.0])
            blocks = {"Q": self._staged.Q, "R": self._staged.R}
            # compiles / loads the kernel and decides the convexity of the blocks
            layout.scatter_stages(
                layout.buffer.copy(), tuple(blocks.get(name) for name in FIELDS), self._stage_state,
                verify.CONVEXITY_RTOL,
            )  # fmt: skip
            self._stage_layout, self._native = layout, layout.buffer
        self._non_convex = not verify.convex(qp)
        self._checked_P = qp.P
        self._checked_qp = None
        self._setup_error = None
        t0 = time.perf_counter()
        try:
            self._setup(qp)
        except SolversError:
            raise
        except Exception as exc:  # noqa: BLE001 - the backend refused a valid problem: a status
            self._setup_error = exc
        self._setup_time = time.perf_counter() - t0

    def update(
        self,
        *,
        q: np.ndarray | None = None,
        l: np.ndarray | None = None,
        u: np.ndarray | None = None,
        P: Matrix | None = None,
        A: Matrix | None = None,
    ) -> None:
        """Replace problem data by new values; ``P`` and ``A`` must keep their sparsity."""
        new = self.qp.with_values(P=P, q=q, A=A, l=l, u=u)
        self._qp = new
        self._staged = None
        self._native = None  # the canonical data may no longer be stage-wise
        t0 = time.perf_counter()
        self._update(
            new,
            changed={
                "P": P is not None,
                "q": q is not None,
                "A": A is not None,
                "l": l is not None,
                "u": u is not None,
            },
        )
        self._update_time = time.perf_counter() - t0

    def update_problem(self, problem: QP | StagedQP) -> None:
        """Replace the whole problem by one of the same structure (same dimensions, pattern)."""
        old = self.qp
        if isinstance(problem, StagedQP):
            qp = problem.canonical
            staged: StagedQP | None = problem
        elif isinstance(problem, QP):
            qp, staged = problem, None
        else:
            raise TypeError(f"update_problem expects a QP or StagedQP, got {type(problem).__name__}")
        if qp.n != old.n or qp.m != old.m:
            raise InvalidProblemError(
                f"update_problem: dimensions changed from (n={old.n}, m={old.m}) to (n={qp.n}, m={qp.m});"
                " call setup() for a new structure"
            )
        self._qp = old.with_values(P=qp.P, q=qp.q, A=qp.A, l=qp.l, u=qp.u)
        self._staged = staged
        layout = self._stage_layout
        dims = None if staged is None else (staged.N, staged.nx, staged.nw, staged.nc)
        self._native = None  # stage-wise again only for a window of the set-up shape
        if layout is not None and dims == (layout.N, layout.nx, layout.nw, layout.nc):
            self._native = layout.pack(self._qp)
        t0 = time.perf_counter()
        self._update(self._qp, changed=dict.fromkeys(("P", "q", "A", "l", "u"), True))
        self._update_time = time.perf_counter() - t0

    def update_stages(
        self,
        A: np.ndarray | None = None,
        B: np.ndarray | None = None,
        c: np.ndarray | None = None,
        Q: np.ndarray | None = None,
        q: np.ndarray | None = None,
        R: np.ndarray | None = None,
        r: np.ndarray | None = None,
        x_lb: np.ndarray | None = None,
        x_ub: np.ndarray | None = None,
        w_lb: np.ndarray | None = None,
        w_ub: np.ndarray | None = None,
        C: np.ndarray | None = None,
        d_lb: np.ndarray | None = None,
        d_ub: np.ndarray | None = None,
    ) -> None:
        """New values of some stage arrays of the window set up (the per-sample path).

        Each given array must have exactly the stacked shape of the ``StagedQP`` field of
        the same name (``A (N, nx, nx)``, ``x_lb (N+1, nx)``, ...; no broadcasting); the
        others keep their values. The values are checked as a ``StagedQP`` checks them
        (finite, no NaN bound, symmetric ``Q_k``/``R_k``, ``lb <= ub``:
        :class:`~solvers.errors.InvalidProblemError`, the problem unchanged). They are
        scattered into the canonical QP's native data (:mod:`solvers.staged_layout`) and
        pushed to the backend; ``qp`` and ``problem`` then describe the new window.
        Needs a solver set up with a ``StagedQP`` (and no canonical ``update`` since).
        """
        layout, buf = self._stage_layout, self._native
        if layout is None or buf is None:
            raise SolverUsageError(
                f"{self.name}: update_stages needs a solver set up with a StagedQP (and updated only"
                " stage-wise or through update_problem(StagedQP) since)"
            )
        new = buf.copy()
        state = self._stage_state
        # One compiled call: the scatter, the checks of the values and the convexity of new
        # Q_k / R_k blocks (P is block diagonal in them, so it is convex when every block
        # is: one Cholesky per block instead of a factorization of the whole P).
        changed = layout.scatter_stages(
            new, (A, B, c, Q, q, R, r, x_lb, x_ub, w_lb, w_ub, C, d_lb, d_ub), state, verify.CONVEXITY_RTOL
        )
        self._non_convex = not (state[CONVEX_Q] and state[CONVEX_R])
        qp = layout.qp_of(new)  # lazy: matrices and vectors are made when read
        self._checked_qp = qp  # convexity decided for this problem: solve() need not factor P
        self._native = new
        self._qp = qp
        self._staged = layout.staged_of(new, qp)
        t0 = time.perf_counter()
        self._update(qp, changed)
        self._update_time = time.perf_counter() - t0

    def solve(self, warm_start: QPSolution | tuple[np.ndarray, np.ndarray] | None = None) -> QPSolution:
        """Solve the current problem; never raises for a solver failure (see ``status``).

        ``warm_start`` is a previous solution or an ``(x, y)`` pair; without it, and with
        ``settings.warm_start``, the previous solution of this solver is used.
        """
        problem = self.problem  # SolverUsageError before setup()
        qp = self.qp
        if qp is not self._checked_qp and qp.P is not self._checked_P:
            self._recheck_convexity(qp)
        guess = self._guess_from(warm_start)
        if not (self._non_convex or qp.n == 0 or self._setup_error is not None):
            self._warm_start(guess)
        t0 = time.perf_counter()
        raw = self._run_backend(qp)
        solve_time = time.perf_counter() - t0
        status, x, y = verify.checked(qp, raw.x, raw.y, raw.status, self.settings)
        if status.ok and x is not None and y is not None:  # checked: finite, of the right sizes
            sol = QPSolution.trusted(
                problem, x, y, status, iterations=raw.iterations, setup_time=self._setup_time,
                solve_time=solve_time, solver=self.name,
            )  # fmt: skip
        else:
            sol = QPSolution.build(
                problem, x, y, status, iterations=raw.iterations, setup_time=self._setup_time,
                solve_time=solve_time, solver=self.name,
            )  # fmt: skip
        self._last = sol
        return sol

    def _recheck_convexity(self, qp: QP) -> None:
        """The convexity flag for an updated ``P`` (the check runs only when values changed)."""
        old = self._checked_P
        same = (
            isinstance(old, type(qp.P))
            and old.nnz == qp.P.nnz  # type: ignore[attr-defined]
            and np.array_equal(old.data, qp.P.data)  # type: ignore[attr-defined]
            and np.array_equal(old.indices, qp.P.indices)  # type: ignore[attr-defined]
        )
        if not same:
            self._non_convex = not verify.convex(qp)
        self._checked_P = qp.P

    def _run_backend(self, qp: QP) -> RawResult:
        """The backend's ``_solve``, or the status decided without it (module docstring)."""
        self.last_error = self._setup_error
        if self._non_convex:
            return RawResult(None, None, SolveStatus.NON_CONVEX)
        if qp.n == 0:
            inside = bool(np.all(qp.l <= 0.0) and np.all(qp.u >= 0.0))
            status = SolveStatus.SOLVED if inside else SolveStatus.PRIMAL_INFEASIBLE
            return RawResult(np.zeros(0), np.zeros(qp.m), status)
        if self._setup_error is not None:
            return RawResult(None, None, SolveStatus.ERROR)
        try:
            return self._solve()
        except SolversError:
            raise
        except (ArithmeticError, np.linalg.LinAlgError) as exc:
            # A numerical breakdown inside the backend is a solver failure, not bad input:
            # the input was validated before this point.
            self.last_error = exc
            return RawResult(None, None, SolveStatus.NUMERICAL_ERROR)
        except Exception as exc:  # noqa: BLE001 - any other failure inside the backend
            self.last_error = exc
            return RawResult(None, None, SolveStatus.ERROR)

    def _guess_from(
        self, warm_start: QPSolution | tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The primal-dual guess for the next solve (see :meth:`solve`)."""
        if warm_start is None:
            last = self._last
            use_last = self.warm_starts_from_last and self.settings.warm_start
            return (last.x, last.y) if use_last and last is not None and last.status.ok else None
        if isinstance(warm_start, QPSolution):
            return (warm_start.x, warm_start.y) if warm_start.status.ok else None
        problem = self.problem
        x0, y0 = (np.asarray(v, dtype=float).reshape(-1) for v in warm_start)
        if x0.size != problem.n or y0.size != problem.m:
            raise InvalidProblemError(
                f"warm_start sizes ({x0.size}, {y0.size}) do not match (n={problem.n}, m={problem.m})"
            )
        return x0, y0

    # -- what a backend implements --------------------------------------------------------

    @abc.abstractmethod
    def _setup(self, qp: QP) -> None:
        """Build the backend's data for ``qp``."""

    @abc.abstractmethod
    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        """Push new values of ``qp`` (flags say which fields changed) to the backend.

        ``qp`` keeps the sparsity pattern of the setup, so ``qp.P_upper.data`` and
        ``qp.A.data`` line up with the arrays the backend was set up with. On the
        ``update_stages`` path it is built without re-validation and shares its pattern
        arrays with the setup's; it is called once per sample there, so read only what
        the flags say changed.
        """

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:  # noqa: B027
        """Hand a primal-dual guess to the backend before the timed solve (default: ignore)."""

    @abc.abstractmethod
    def _solve(self) -> RawResult:
        """Run the backend once on the current data (this call is what ``solve_time`` measures)."""

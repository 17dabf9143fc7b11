r"""The project's interior-point method for a :class:`~solvers.problem.StagedQP`: ``kkt-riccati``.

The same primal-dual interior-point method as ``kkt`` (Mehrotra's predictor-corrector;
stopping test and infeasibility certificates as documented in :mod:`solvers.kkt.dense`,
on the unscaled data), whose Newton systems are solved in O(N) by a Riccati recursion: the
barrier terms of the box and ``C_k`` bounds are condensed into the stage Hessians and the
resulting LQ problem is solved backward/forward (:mod:`solvers.kkt._riccati_kernels`
states the recursion). A window without finite bounds takes one Riccati solve.

Requirements: ``R_k + B_k' P_{k+1} B_k`` and ``P_0`` must be positive definite along the
iterations (``R_k`` positive definite and an arrival cost on ``x_0`` suffice); otherwise the
status is ``NUMERICAL_ERROR``.

Two ways to use it:

* the common protocol (``setup``, ``update_problem``, ``update``, ``solve``) with a
  ``StagedQP``; the returned :class:`~solvers.solution.QPSolution` is in the canonical
  ordering of ``StagedQP.canonical`` and its ``problem`` is the ``StagedQP``;
* the hot path of a per-sample estimator, which skips building a ``StagedQP`` and the
  canonical solution::

      solver.setup(first_window)                  # compiles / loads the kernels
      solver.update_stages(A=A_k, q=q_k, w_lb=..)  # copy new stage arrays into the buffers
      res = solver.solve_fast()                   # StagedResult: x (N+1, nx), w (N, nw), ...

  ``solve()`` after ``update_stages`` still returns the full ``QPSolution`` of the updated
  window (the ``StagedQP`` is rebuilt from the buffers then).

Warm start: with ``settings.warm_start`` the previous iterate (primal, multipliers, slacks)
is the starting point, slacks and duals floored at the option ``warm_start_margin``
(default 1e-3) to move it back inside the cone; a guess may also be given. When a warm
started solve fails, it is retried once from the cold starting point.

Option ``method="active-set"`` (default ``"ipm"``): a primal-dual active-set method for the
hot path of the MHE, where a window differs little from the previous one. Each pass is
one Riccati solve per newly held bound on one barrier-free Riccati factorization per
solve, plus a Schur complement of the size of the working set
(:func:`~solvers.kkt._riccati_kernels.active_set_staged`); it ends on an exact KKT point,
warm started from the previous solve's active set (or one given to ``solve_fast``). When
it cannot settle (more than ``max_active`` rows held, option, default 128; more than
``ACTIVE_SET_PASSES`` passes; a singular working set; a non-convex stage) the
interior-point method solves the window instead, and its active set seeds the next solve.
The ``iterations`` reported are active-set passes, plus interior-point iterations after a
fallback.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import numpy as np

from solvers import verify
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidProblemError, InvalidSettingsError, SolverUsageError
from solvers.kkt import _riccati_kernels as K
from solvers.kkt._riccati_fast_kernels import FastArrays
from solvers.kkt.dense import STATUS
from solvers.problem import QP, StagedQP
from solvers.settings import KKT_MAX_ITER, SolverSettings
from solvers.solution import SolveStatus

DEFAULT_WARM_START_MARGIN = 1e-3
DEFAULT_MAX_ACTIVE = 128
#: Passes of the active-set method before it hands the window to the interior point.
ACTIVE_SET_PASSES = 40
METHODS = ("ipm", "active-set")

_STAGE_FIELDS = ("A", "B", "c", "Q", "q", "R", "r", "C")
_BOUND_FIELDS = ("x_lb", "x_ub", "w_lb", "w_ub", "d_lb", "d_ub")
#: Argument order of ``update_stages``' compiled loader (``_riccati_kernels.load_stages``).
_LOAD_ORDER = ("A", "B", "c", "Q", "q", "R", "r", "C", "x_ub", "x_lb", "d_ub", "d_lb", "w_ub", "w_lb")
#: Stand-ins for the fields an update leaves unchanged (size 0: skipped by the loader).
_EMPTY2 = np.empty((0, 0))
_EMPTY3 = np.empty((0, 0, 0))
_LOAD_EMPTY = (_EMPTY3, _EMPTY3, _EMPTY2, _EMPTY3, _EMPTY2, _EMPTY3, _EMPTY2, _EMPTY3) + (_EMPTY2,) * 6


class StagedResult(NamedTuple):
    """What :meth:`RiccatiKKTSolver.solve_fast` returns.

    ``x (N+1, nx)``, ``w (N, nw)`` and the multipliers are copies (NaN-free only when
    ``status.ok``). Multipliers follow the canonical
    convention (``y >= 0`` at an upper bound): ``lam (N, nx)`` of the dynamics rows
    ``A_k x_k + B_k w_k - x_{k+1} = -c_k``, ``y_x (N+1, nx)``, ``y_w (N, nw)``,
    ``y_d (N+1, nc)`` of the bounds.
    """

    x: np.ndarray
    w: np.ndarray
    status: SolveStatus
    iterations: int
    lam: np.ndarray
    y_x: np.ndarray
    y_w: np.ndarray
    y_d: np.ndarray


class RiccatiKKTSolver(BaseSolver):
    """Stage-wise QP solver: interior point with Riccati Newton steps, or (option
    ``method="active-set"``) a warm-started active-set method on the same recursion; see
    the module docstring."""

    name: ClassVar[str] = "kkt-riccati"
    # it keeps its own iterate (primal, multipliers, slacks, active set) between solves
    warm_starts_from_last: ClassVar[bool] = False
    fast_path: ClassVar[bool] = True
    known_options: ClassVar[frozenset[str]] = frozenset({"warm_start_margin", "method", "max_active"})

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        margin = self.settings.options.get("warm_start_margin", DEFAULT_WARM_START_MARGIN)
        if not isinstance(margin, int | float) or not np.isfinite(margin) or margin <= 0:
            raise InvalidSettingsError(
                f"option warm_start_margin must be a finite number > 0, got {margin!r}"
            )
        self._margin = float(margin)
        method = self.settings.options.get("method", "ipm")
        if method not in METHODS:
            raise InvalidSettingsError(f"option method must be one of {METHODS}, got {method!r}")
        max_active = self.settings.options.get("max_active", DEFAULT_MAX_ACTIVE)
        if isinstance(max_active, bool) or not isinstance(max_active, int) or max_active < 1:
            raise InvalidSettingsError(f"option max_active must be an int >= 1, got {max_active!r}")
        self._active_set = method == "active-set"
        self._max_active = max_active
        self._dims: tuple[int, int, int, int] | None = None
        self._v: dict[str, np.ndarray] = {}
        self._have_iterate = False
        self._guess = False
        self._stale = False
        st = self.settings
        self._args = (float(st.eps_abs), float(st.eps_rel), st.max_iter_or(KKT_MAX_ITER))

    # -- protocol -----------------------------------------------------------------------

    @property
    def qp(self) -> QP:
        """The canonical problem (built from the stages on first access after an update)."""
        return self.problem.canonical  # type: ignore[union-attr]

    @property
    def problem(self) -> StagedQP:
        """The window currently set up (rebuilt from the buffers after ``update_stages``)."""
        if self._staged is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before using the solver")
        if self._stale:
            self._staged = self._stages_from_buffers()
            self._stale = False
        return self._staged

    def setup(self, problem: QP | StagedQP) -> None:
        """Set up for a ``StagedQP`` (a plain ``QP`` raises ``TypeError``); compiles the kernels."""
        # before the base class's setup: its _setup reads ``problem``, which must be the new
        # window, not the buffers of the last update_stages read back
        self._stale = False
        super().setup(_require_staged(problem, "setup"))

    def update_problem(self, problem: QP | StagedQP) -> None:
        """Replace the window by one of the same dimensions (``N, nx, nw, nc``)."""
        staged = _require_staged(problem, "update_problem")
        self._check_dims(staged)
        self._load(staged)
        self._staged = staged
        self._stale = False

    def _setup(self, qp: QP) -> None:
        staged = self.problem
        self._have_iterate = False
        self._guess = False
        self._allocate(staged)
        self._load(staged)
        # Compile (or load the cached machine code) and run once on a copy of the buffers,
        # so that the first timed solve is not a compile.
        N, nx, nw, nc = self._dims  # type: ignore[misc]
        K.ipm_staged(self._buf.copy(), self._off, N, nx, nw, nc, *self._args, False, self._margin)
        if self._active_set:
            K.active_set_staged(
                self._buf.copy(), self._off, N, nx, nw, nc, *self._args[:2], ACTIVE_SET_PASSES,
                self._cap, self._act.copy(), self._y.copy(), self._iw.copy(), self._fw.copy(),
            )  # fmt: skip

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        """Canonical ``update(q=, l=, u=, P=, A=)``: map the new values back to the stages."""
        staged = _stages_from_canonical(qp, self._template)
        self._load(staged)
        self._staged = staged
        self._stale = False

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:
        if guess is None:
            self._guess = False
            return
        staged = self.problem
        z, y = guess
        v = self._v
        v["x"][:], v["w"][:] = staged.split(z)
        groups = staged.row_groups
        v["lam"][:] = y[groups["dynamics"]]
        nx, nc = staged.nx, staged.nc
        for rows, zk, col, n in ((groups["x"], v["zx"], 0, nx), (groups["C"], v["zx"], 2 * nx, nc)):
            yy = y[rows]
            zk[:, col : col + n] = np.maximum(yy, 0.0)
            zk[:, col + n : col + 2 * n] = np.maximum(-yy, 0.0)
        yw = y[groups["w"]]
        nw = staged.nw
        v["zw"][:, :nw] = np.maximum(yw, 0.0)
        v["zw"][:, nw:] = np.maximum(-yw, 0.0)
        # the active-set method starts from the rows the guess holds (nonzero multipliers)
        y_bounds = np.concatenate([y[groups["x"]].reshape(-1), yw.reshape(-1), y[groups["C"]].reshape(-1)])
        self._act[:] = np.sign(y_bounds).astype(np.int64)
        self._guess = True

    def _solve(self) -> RawResult:
        status, iters = self._run(self._guess or (self.settings.warm_start and self._have_iterate))
        self._guess = False
        if not status.ok:
            return RawResult(None, None, status, iters)
        staged = self.problem
        v = self._v
        y = np.concatenate([v["lam"].reshape(-1), self._y])
        return RawResult(staged.join(v["x"], v["w"]), y, status, iters)

    # -- fast path ------------------------------------------------------------------------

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
        """Copy new stage arrays into the solver's buffers (the hot path's update).

        Each given array must have exactly the stacked shape of the ``StagedQP`` field of
        the same name (``A (N, nx, nx)``, ``x_lb (N+1, nx)``, ...; no broadcasting) and be
        float; bounds may hold ``-inf`` / ``+inf``. Only shapes are checked (the values are
        the caller's responsibility: symmetric ``Q_k``, ``R_k``, no NaN, ``lb <= ub``).
        Unchanged fields keep their values.
        """
        if self._dims is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before update_stages")
        K.load_stages(
            self._buf,
            self._off,
            *self._dims,
            *self._load_args(A, B, c, Q, q, R, r, C, x_ub, x_lb, d_ub, d_lb, w_ub, w_lb),
        )
        self._stale = True

    def solve_fast(
        self,
        x0: np.ndarray | None = None,
        w0: np.ndarray | None = None,
        lam0: np.ndarray | None = None,
        active: np.ndarray | None = None,
    ) -> StagedResult:
        """Solve the window in the buffers and return the stacked :class:`StagedResult`.

        ``x0 (N+1, nx)``, ``w0 (N, nw)``, ``lam0 (N, nx)`` are an optional initial guess of
        the interior point (e.g. the previous window shifted by one stage); multipliers of
        the bounds start from the previous solve's. ``active`` (int, one entry per bound
        row in the canonical order x, w, C rows: +1 upper, -1 lower, 0 free; see
        :attr:`active_set`) seeds the active-set method. Without a guess the previous
        iterate / active set is used when ``settings.warm_start`` (else a cold start).
        """
        if self._dims is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before solve_fast")
        v = self._v
        warm = self.settings.warm_start and self._have_iterate
        if x0 is not None or w0 is not None or lam0 is not None:
            for name, val in (("x", x0), ("w", w0), ("lam", lam0)):
                if val is not None:
                    if val.shape != v[name].shape:
                        raise InvalidProblemError(f"{name}0 has shape {val.shape}, expected {v[name].shape}")
                    v[name][...] = val
            warm = True
        if active is not None:
            if active.shape != self._act.shape:
                raise InvalidProblemError(f"active has shape {active.shape}, expected {self._act.shape}")
            self._act[:] = active
            warm = True
        status, iters = verify.run_staged(self._run, warm, self._v, self._y, self._non_convex, self.settings)
        return self._result(status, iters)

    def shift_active_set(self, steps: int = 1) -> None:
        """Shift the stored active set ``steps`` stages toward stage 0, for a window that
        moved forward by ``steps`` samples (the newest stages start free).

        The next warm-started ``solve_fast`` / ``solve`` of the active-set method starts
        from it. Costs one compiled call.
        """
        if self._dims is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before shift_active_set")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise InvalidProblemError(f"steps must be an int >= 0, got {steps!r}")
        K.shift_active(self._act, *self._dims, steps)

    def fast_arrays(self) -> FastArrays:
        """The solver's own arrays for compiled callers of :mod:`solvers.kkt._riccati_fast_kernels`
        (set up first); :meth:`adopt_fast_state` takes back the scalar state after them."""
        measure = None if self._dims is None else verify.packed_measure_args(self._v, self._y)
        if self._dims is None or measure is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before fast_arrays")
        v, st = self._v, self.settings
        return FastArrays(
            self._buf, self._off, self._dims, self._act, self._y, self._iw, self._fw,
            K.active_set_work(*self._dims, self._cap if self._active_set else 0)[0],
            (v["zx"], v["zw"], v["sx"], v["sw"]), (measure[0], measure[1], np.empty(verify.N_MEASURES)),
            v["x"], np.array([float(self._have_iterate), float(self._non_convex)]),
            (float(st.eps_abs), float(st.eps_rel)), self._args[2], self._margin, self._active_set,
            ACTIVE_SET_PASSES, self._cap, bool(st.warm_start),
        )  # fmt: skip

    def adopt_fast_state(self, state: np.ndarray) -> None:
        """Take back the scalar state ``[have_iterate, non_convex]`` of compiled calls on
        :meth:`fast_arrays`; the buffers hold their window (read back on the next access
        of :attr:`problem`)."""
        self._have_iterate = bool(state[0])
        self._non_convex = bool(state[1])
        self._guess = False
        self._stale = True

    @property
    def active_set(self) -> np.ndarray:
        """The last solve's active set (a copy): one int per bound row in the canonical
        order (x rows, w rows, C rows), +1 at the upper bound, -1 at the lower, 0 free."""
        return self._act.copy()

    # -- internals ------------------------------------------------------------------------

    def _run(self, warm: bool) -> tuple[SolveStatus, int]:
        iters = 0
        if self._active_set:
            if not warm:
                self._act[:] = 0
            N, nx, nw, nc = self._dims  # type: ignore[misc]
            eps_abs, eps_rel, _ = self._args
            code, iters = K.active_set_staged(
                self._buf, self._off, N, nx, nw, nc, eps_abs, eps_rel, ACTIVE_SET_PASSES,
                self._cap, self._act, self._y, self._iw, self._fw,
            )  # fmt: skip
            if code == K.SOLVED:
                self._have_iterate = True
                return SolveStatus.SOLVED, iters
        status, more = self._run_ipm(warm)
        return status, iters + more

    def _run_ipm(self, warm: bool) -> tuple[SolveStatus, int]:
        """The interior point on the buffers (retried cold when a warm start fails)."""
        N, nx, nw, nc = self._dims  # type: ignore[misc]
        code, iters = K.ipm_staged(self._buf, self._off, N, nx, nw, nc, *self._args, warm, self._margin)
        status = STATUS[code]
        if warm and not status.ok:
            code, more = K.ipm_staged(self._buf, self._off, N, nx, nw, nc, *self._args, False, self._margin)
            status = STATUS[code]
            iters += more
        self._have_iterate = status.ok
        if status.ok:
            self._multipliers_from_slacks()
        return status, iters

    def _result(self, status: SolveStatus, iters: int) -> StagedResult:
        """The :class:`StagedResult` of the buffers' solution (NaN when ``status`` is not ok)."""
        if status.ok:
            x, w, lam, y_x, y_w, y_d = self._out
            return StagedResult(
                x.copy(), w.copy(), status, iters, lam.copy(), y_x.copy(), y_w.copy(), y_d.copy()
            )
        nan = [np.full(a.shape, np.nan) for a in self._out]
        return StagedResult(nan[0], nan[1], status, iters, nan[2], nan[3], nan[4], nan[5])

    def _load_args(self, *fields: np.ndarray | None) -> list[np.ndarray]:
        """The loader's field arguments (in ``_LOAD_ORDER``), shapes checked, an empty
        array for each field left unchanged."""
        out = []
        for val, shape, empty, name in zip(fields, self._load_shapes, _LOAD_EMPTY, _LOAD_ORDER):
            if val is None:
                out.append(empty)
            elif val.shape != shape:
                raise InvalidProblemError(f"{name} has shape {val.shape}, expected {shape}")
            else:
                out.append(val)
        return out

    def _multipliers_from_slacks(self) -> None:
        """Bound multipliers ``y = z_upper - z_lower`` and the active set of an IPM answer."""
        v = self._v
        K.multipliers_from_slacks(v["zx"], v["zw"], v["sx"], v["sw"], self._dims[3], self._y, self._act)  # type: ignore[index]

    def _allocate(self, staged: StagedQP) -> None:
        dims = (staged.N, staged.nx, staged.nw, staged.nc)
        _, off = K.layout(*dims)
        self._dims = dims
        self._off = off
        self._buf = np.zeros(int(off[-1]))
        self._v = K.views(self._buf, *dims)
        N, nx, nw, nc = dims
        self._shapes: dict[str, tuple[int, ...]] = {name: self._v[name].shape for name in _STAGE_FIELDS}
        self._shapes.update(
            x_lb=(N + 1, nx), x_ub=(N + 1, nx), w_lb=(N, nw), w_ub=(N, nw), d_lb=(N + 1, nc), d_ub=(N + 1, nc)
        )
        self._load_shapes = tuple(self._shapes[name] for name in _LOAD_ORDER)
        self._template = staged
        n_rows = (N + 1) * nx + N * nw + (N + 1) * nc
        self._act = np.zeros(n_rows, dtype=np.int64)
        self._y = np.zeros(n_rows)
        self._cap = min(self._max_active, n_rows)
        # (the interior point alone needs no columns: room for none)
        self._iw, self._fw = K.active_set_work(N, nx, nw, nc, self._cap if self._active_set else 0)
        nX, nW = (N + 1) * nx, N * nw
        y = self._y
        self._out = (self._v["x"], self._v["w"], self._v["lam"], y[:nX].reshape(N + 1, nx),
                     y[nX : nX + nW].reshape(N, nw), y[nX + nW :].reshape(N + 1, nc))  # fmt: skip

    def _check_dims(self, staged: StagedQP) -> None:
        dims = (staged.N, staged.nx, staged.nw, staged.nc)
        if self._dims is None:
            raise SolverUsageError(f"{self.name}: call setup(problem) before update_problem")
        if dims != self._dims:
            raise InvalidProblemError(
                f"update_problem: dimensions (N, nx, nw, nc) changed from {self._dims} to {dims};"
                " call setup() for a new structure"
            )

    def _load(self, staged: StagedQP) -> None:
        fields: dict[str, Any] = {name: getattr(staged, name) for name in _STAGE_FIELDS + _BOUND_FIELDS}
        self.update_stages(**fields)
        self._stale = False

    def _stages_from_buffers(self) -> StagedQP:
        v = self._v
        nx, nw, nc = self._dims[1], self._dims[2], self._dims[3]  # type: ignore[index]
        hx, mx, hw, mw = v["hx"], v["mx"], v["hw"], v["mw"]

        def bound(h: np.ndarray, m: np.ndarray, col: int, n: int, sign: float) -> np.ndarray:
            mm = m[:, col : col + n] != 0
            return np.where(mm, sign * h[:, col : col + n], sign * np.inf)

        return StagedQP(
            **{name: v[name].copy() for name in _STAGE_FIELDS},
            x_ub=bound(hx, mx, 0, nx, 1.0),
            x_lb=bound(hx, mx, nx, nx, -1.0),
            d_ub=bound(hx, mx, 2 * nx, nc, 1.0),
            d_lb=bound(hx, mx, 2 * nx + nc, nc, -1.0),
            w_ub=bound(hw, mw, 0, nw, 1.0),
            w_lb=bound(hw, mw, nw, nw, -1.0),
        )


def _require_staged(problem: object, method: str) -> StagedQP:
    if isinstance(problem, StagedQP):
        return problem
    raise TypeError(
        f"kkt-riccati.{method} takes a StagedQP, got {type(problem).__name__};"
        " build the window as solvers.StagedQP(...) or use the dense solver 'kkt' for a plain QP"
    )


def _stages_from_canonical(qp: QP, template: StagedQP) -> StagedQP:
    """The ``StagedQP`` whose canonical form is ``qp`` (same structure as ``template``).

    Raises ``InvalidProblemError`` when ``qp`` is not such a conversion (e.g. a changed
    ``-1`` coefficient of ``x_{k+1}`` or an inequality on a dynamics row).
    """
    N, nw = template.N, template.nw
    xi, wi, groups = template.x_index, template.w_index, template.row_groups
    Pd, Ad = qp.P_dense, qp.A_dense
    dyn = groups["dynamics"]
    if not np.array_equal(qp.l[dyn], qp.u[dyn]):
        raise InvalidProblemError("update: the dynamics rows must stay equalities (l == u)")
    staged = StagedQP(
        A=np.array([Ad[np.ix_(dyn[k], xi[k])] for k in range(N)]).reshape(template.A.shape),
        B=np.array([Ad[np.ix_(dyn[k], wi[k])] for k in range(N)]).reshape(template.B.shape),
        c=-qp.l[dyn],
        Q=np.array([Pd[np.ix_(xi[k], xi[k])] for k in range(N + 1)]),
        q=qp.q[xi],
        R=np.array([Pd[np.ix_(wi[k], wi[k])] for k in range(N)]).reshape((N, nw, nw)),
        r=qp.q[wi],
        x_lb=qp.l[groups["x"]],
        x_ub=qp.u[groups["x"]],
        w_lb=qp.l[groups["w"]],
        w_ub=qp.u[groups["w"]],
        C=np.array([Ad[np.ix_(groups["C"][k], xi[k])] for k in range(N + 1)]).reshape(template.C.shape),
        d_lb=qp.l[groups["C"]],
        d_ub=qp.u[groups["C"]],
    )
    back = staged.canonical
    if abs(back.A - qp.A).max() > 0 or abs(back.P - qp.P).max() > 0:
        raise InvalidProblemError("update: the new P or A is not the canonical form of a staged window")
    return staged

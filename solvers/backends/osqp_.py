"""OSQP 1.x behind :class:`~solvers.base.BaseSolver`.

OSQP solves ``l <= A x <= u`` directly, with the project's dual convention
(``P x + q + A'y = 0``, ``y >= 0`` at upper bounds), so ``x`` and ``y`` pass through
unchanged. The solver is set up once; :meth:`update` pushes new ``q, l, u`` and the values
of ``P`` (upper triangle) and ``A`` on the sparsity pattern of the setup (OSQP's
``update(q, l, u, Px, Ax)``), which keeps the factorization's symbolic analysis. Infinite
bounds are clipped to OSQP's infinity (``OSQP_INFTY``, 1e30).

Per-sample calls go to the compiled solver object under the Python wrapper
(``OSQP._solver``: ``update_data_vec``, ``update_data_mat``, ``warm_start``, ``solve``,
``info``, ``solution``), which is what the wrapper's ``update`` and ``solve`` call; the
wrapper adds about 25 us per solve (it builds a namespace of every ``info`` field) and
keeps a cache for OSQP's derivatives, which this backend does not use. Without that
object (another OSQP version) the wrapper is called.

Warm start: the previous solution, or the ``(x, y)`` given to ``solve``, is handed to
``warm_start``; without a guess the iterate is reset to zero so that a solve never
depends on a hidden earlier iterate. Solution polishing is on by default (option
``polishing``); the line OSQP 1.x prints after a polish without an active set, verbose or not,
is dropped unless ``verbose`` (:func:`solvers.backends._common.quiet`).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import osqp

from solvers.backends._common import SettingsTable, quiet, same, translate_settings
from solvers.base import BaseSolver, RawResult
from solvers.errors import InvalidSettingsError
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus

_S = osqp.SolverStatus

#: OSQP status -> SolveStatus (anything else: ERROR). OSQP's own non-convexity flag is a
#: numerical failure here: the layer checks ``P`` at setup (``solvers.verify.convex``), and
#: OSQP raises the flag on convex problems with huge data too (``q = 1e300``).
STATUS: dict[int, SolveStatus] = {
    int(_S.OSQP_SOLVED): SolveStatus.SOLVED,
    int(_S.OSQP_SOLVED_INACCURATE): SolveStatus.SOLVED_INACCURATE,
    int(_S.OSQP_PRIMAL_INFEASIBLE): SolveStatus.PRIMAL_INFEASIBLE,
    int(_S.OSQP_PRIMAL_INFEASIBLE_INACCURATE): SolveStatus.PRIMAL_INFEASIBLE,
    int(_S.OSQP_DUAL_INFEASIBLE): SolveStatus.DUAL_INFEASIBLE,
    int(_S.OSQP_DUAL_INFEASIBLE_INACCURATE): SolveStatus.DUAL_INFEASIBLE,
    int(_S.OSQP_MAX_ITER_REACHED): SolveStatus.MAX_ITER,
    int(_S.OSQP_TIME_LIMIT_REACHED): SolveStatus.TIME_LIMIT,
    int(_S.OSQP_NON_CVX): SolveStatus.NUMERICAL_ERROR,
}

#: SolverSettings field -> OSQP option names (no time limit: OSQP's default, 1e10 s).
SETTINGS: SettingsTable = {
    "eps_abs": (("eps_abs", same),),
    "eps_rel": (("eps_rel", same),),
    "max_iter": (("max_iter", same),),
    "time_limit": (("time_limit", lambda t: None if t is None else float(t)),),
    "warm_start": (("warm_starting", bool),),
    "verbose": (("verbose", bool),),
}

_E = osqp.OSQP().ext.osqp_error_type

#: OSQP setup errors that are not bad settings -> SolveStatus of the following solves.
SETUP_ERRORS: dict[int, SolveStatus] = {
    int(_E.OSQP_NONCVX_ERROR): SolveStatus.NUMERICAL_ERROR,
    int(_E.OSQP_LINSYS_SOLVER_INIT_ERROR): SolveStatus.NUMERICAL_ERROR,
}

#: Defaults of this backend that differ from OSQP's own.
DEFAULTS: dict[str, Any] = {"polishing": True}

OSQP_INFTY = float(osqp.constant("OSQP_INFTY"))


def _native_names() -> frozenset[str]:
    settings_type = osqp.OSQP().ext.OSQPSettings
    return frozenset(k for k in dir(settings_type) if not k.startswith("_"))


class OSQPSolver(BaseSolver):
    """Persistent OSQP solver (see the module docstring)."""

    name: ClassVar[str] = "osqp"
    first_order: ClassVar[bool] = True  # ADMM
    known_options: ClassVar[frozenset[str]] = _native_names()

    def __init__(self, settings: SolverSettings | None = None) -> None:
        super().__init__(settings)
        self._options = {**DEFAULTS, **translate_settings(self.settings, SETTINGS)}
        self._solver: Any = None
        #: Status of a setup OSQP refused (e.g. P not positive semidefinite), else None.
        self._setup_failure: SolveStatus | None = None

    def _setup(self, qp: QP) -> None:
        self._solver = osqp.OSQP()
        self._setup_failure = None
        self._ext: Any = None
        self._zeros = (np.zeros(qp.n), np.zeros(qp.m))
        try:
            # OSQP 1.x keeps the arrays it is set up with and writes later updates into
            # them: hand it copies, or the caller's QP would change under its feet.
            self._solver.setup(
                P=qp.P_upper.copy(),
                q=qp.q.copy(),
                A=qp.A.copy(),
                l=np.maximum(qp.l, -OSQP_INFTY),
                u=np.minimum(qp.u, OSQP_INFTY),
                **self._options,
            )
        except osqp.OSQPException as exc:
            code = exc.args[0] if exc.args else None
            if code == int(_E.OSQP_SETTINGS_VALIDATION_ERROR):
                raise InvalidSettingsError(f"osqp rejected the settings {self._options}") from exc
            self._setup_failure = (
                SETUP_ERRORS.get(code, SolveStatus.ERROR) if isinstance(code, int) else SolveStatus.ERROR
            )
            return
        ext = getattr(self._solver, "_solver", None)
        if all(hasattr(ext, k) for k in ("update_data_vec", "update_data_mat", "solve", "info", "solution")):
            self._ext = ext

    def _update(self, qp: QP, changed: dict[str, bool]) -> None:
        if self._setup_failure is not None:
            self._setup(qp)
            return
        q = qp.q if changed["q"] else None
        l = u = None
        if changed["l"] or changed["u"]:
            # clipped copies (OSQP copies them in turn)
            l = np.maximum(qp.l, -OSQP_INFTY)
            u = np.minimum(qp.u, OSQP_INFTY)
        Px = qp.P_upper_data if changed["P"] else None
        Ax = qp.A_data if changed["A"] else None
        ext = self._ext
        if ext is None:
            kwargs = {
                k: v for k, v in (("q", q), ("l", l), ("u", u), ("Px", Px), ("Ax", Ax)) if v is not None
            }
            if kwargs:
                self._solver.update(**kwargs)
            return
        if q is not None or l is not None:
            ext.update_data_vec(q=q, l=l, u=u)
        if Px is not None or Ax is not None:
            ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)

    def _warm_start(self, guess: tuple[np.ndarray, np.ndarray] | None) -> None:
        if self._setup_failure is not None:
            return
        x, y = self._zeros if guess is None else guess
        (self._solver if self._ext is None else self._ext).warm_start(x=x, y=y)

    def _solve(self) -> RawResult:
        if self._setup_failure is not None:
            return RawResult(None, None, self._setup_failure)
        ext = self._ext
        with quiet(self.settings.verbose):
            if ext is None:
                res = self._solver.solve(raise_error=False)
                info, x, y = res.info, res.x, res.y
            else:
                ext.solve()
                info, sol = ext.info, ext.solution
                x, y = sol.x, sol.y  # fresh arrays on every access
        status = STATUS.get(int(info.status_val), SolveStatus.ERROR)
        return RawResult(x, y, status, int(info.iter))

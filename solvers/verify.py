r"""The layer's own check of every answer: a reported optimum must satisfy the KKT conditions.

After each solve, :class:`~solvers.base.BaseSolver` hands the backend's ``(x, y)`` and
status to :func:`checked_status` (and ``kkt-riccati``'s stage-wise fast path to
:func:`run_staged`). A status that is not ``ok`` passes unchanged; a reported optimum is
measured against the problem ``l <= A x <= u`` with the dual convention
``P x + q + A'y = 0`` of :mod:`solvers.problem`:

    r_p = max_i dist((A x)_i, [l_i, u_i])                  s_p = max(||A x||, ||l, u finite||)
    r_d = max(||P x + q + A'y||, max wrong-signed y_i)     s_d = max(||P x||, ||q||, ||A'y||)
    g   = sum_i y_i^+ (u_i - (A x)_i)^+ + y_i^- ((A x)_i - l_i)^+        s_f = max(|x'Px|, |q'x|, 1)

(infinity norms; a "wrong-signed" multiplier is ``y_i > 0`` on a row whose upper side is
``+inf``, or ``y_i < 0`` where the lower side is ``-inf``). These are the residuals OSQP and
the project's ``kkt`` stop on, with their scalings. With ``e_rel = max(eps_rel,
EPS_REL_FLOOR)`` the strict tolerances are

    t_p = SAFETY (eps_abs + e_rel s_p),   t_d = SAFETY (eps_abs + e_rel s_d),
    t_g = SAFETY (eps_abs + e_rel s_f) + t_p ||y||_1

(the last term is the complementarity an answer primal feasible to ``t_p`` may carry:
an ADMM iterate holds ``y_i != 0`` with ``(A x)_i`` within ``t_p`` of its bound).
``SAFETY = 10`` absorbs the differences between the backends' own criteria (Clarabel
scales by sums of norms and includes ``||x||``; the first-order methods test their scaled
problem) and ``EPS_REL_FLOOR = 1e-10`` the rounding of the backends' arithmetic on
ill-conditioned data. The outcome:

* every measure within its strict tolerance: the status stays (``SOLVED`` or
  ``SOLVED_INACCURATE``);
* within ``LOOSE = 1e3`` times the strict tolerances: ``SOLVED_INACCURATE``;
* otherwise, or a measure that overflows: ``CHECK_FAILED`` (not ``ok``: ``x`` and ``y`` are NaN);
* an answer with NaN or inf entries: ``NUMERICAL_ERROR``.

The measures are computed by one compiled pass (:mod:`solvers._verify_kernels`) over the
CSC arrays of ``P`` (full, as stored) and ``A`` and the vectors; no sparse matrix-vector
objects are made. The compiled entry point is called directly (no type dispatch per call):
the arguments are the validated float64 arrays of the :class:`~solvers.problem.QP`, one
entry point per index dtype pair. A problem on a stage layout's buffer
(:class:`~solvers.staged_layout.BufferQP`, the per-sample path) is measured on that buffer
and the layout's patterns (:func:`~solvers._verify_kernels.measure_buffer`), without making
its matrices.

Convexity (:func:`convex`, at setup): ``P`` is accepted when ``P + delta I`` has a
Cholesky factorization, ``delta = CONVEXITY_RTOL max(1, max|P_ij|)`` with
``CONVEXITY_RTOL = 1e-9`` (so a smallest eigenvalue above ``-delta`` passes, a
semidefinite ``P`` included); dense LAPACK for ``n <= DENSE_LIMIT``, above it a sparse LU
of ``P + delta I`` with diagonal pivoting in symmetric mode, whose pivots have the signs of
the eigenvalues (Sylvester's law of inertia). A negative diagonal entry decides at once.
``P`` must be positive semidefinite itself: a ``P`` convex only on the subspace of the
equality constraints is reported as non-convex, as OSQP and Clarabel require.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import types

from solvers._verify_kernels import (
    EPS_REL_FLOOR,
    FAIL,
    GAP,
    INACCURATE,
    LOOSE,
    N_MEASURES,
    NONFINITE,
    PASS,
    R_D,
    R_P,
    S_D,
    S_F,
    S_P,
    SAFETY,
    Y_1,
    blocks_positive_definite,
    measure_buffer,
    measure_packed,
    measure_qp,
    measure_staged,
)
from solvers.problem import QP
from solvers.settings import SolverSettings
from solvers.solution import SolveStatus
from solvers.staged_layout import BufferQP

__all__ = [
    "EPS_REL_FLOOR", "FAIL", "GAP", "INACCURATE", "LOOSE", "N_MEASURES", "NONFINITE", "PASS",
    "R_D", "R_P", "S_D", "S_F", "S_P", "SAFETY", "Y_1", "checked", "checked_status", "convex",
    "measure_buffer", "measure_packed", "measure_qp", "measure_staged", "measures", "packed_measure_args",
    "run_staged",
]  # fmt: skip

CONVEXITY_RTOL = 1e-9
DENSE_LIMIT = 500


_ENTRY: dict[tuple[Any, ...], Callable[..., int]] = {}


def _entry(P: sp.csc_matrix, A: sp.csc_matrix) -> Callable[..., int]:
    """The compiled entry point of :func:`measure_qp` for the index dtypes of ``P`` and ``A``.

    Compiled for arrays of any layout (numba's ``"A"``), so that only the dtypes decide
    the specialization; the float arrays are float64 by construction of the QP.
    """
    key = (P.indptr.dtype, P.indices.dtype, A.indptr.dtype, A.indices.dtype)
    fn = _ENTRY.get(key)
    if fn is None:
        vec = types.Array(types.float64, 1, "A")
        Pp, Pi, Ap, Ai = (types.Array(numba.from_dtype(d), 1, "A") for d in key)
        sig = (Pp, Pi, vec, Ap, Ai, vec, vec, vec, vec, vec, vec, types.float64, types.float64, vec)
        measure_qp.compile(sig)
        fn = measure_qp.overloads[sig].entry_point  # type: ignore[attr-defined]
        _ENTRY[key] = fn
    return fn


_BUFFER_ENTRY: dict[tuple[Any, ...], Callable[..., int]] = {}


def _buffer_entry(Pp: np.ndarray, Pi: np.ndarray, Ap: np.ndarray, Ai: np.ndarray) -> Callable[..., int]:
    """The compiled entry point of :func:`measure_buffer` for these pattern dtypes, on
    C-contiguous arrays (numba's any-layout arrays index about twice as slowly)."""
    key = (Pp.dtype, Pi.dtype, Ap.dtype, Ai.dtype)
    fn = _BUFFER_ENTRY.get(key)
    if fn is None:
        vec, i64 = types.Array(types.float64, 1, "C"), types.int64
        pattern = tuple(types.Array(numba.from_dtype(d), 1, "C") for d in key)
        sig = (vec, i64, i64, i64, i64, i64, *pattern, vec, vec, types.float64, types.float64, vec)
        measure_buffer.compile(sig)
        fn = measure_buffer.overloads[sig].entry_point  # type: ignore[attr-defined]
        _BUFFER_ENTRY[key] = fn
    return fn


def measures(qp: QP, x: np.ndarray, y: np.ndarray, settings: SolverSettings) -> tuple[int, np.ndarray]:
    """``(verdict, measures)`` of float64 vectors ``x (n,)``, ``y (m,)`` on ``qp`` (module
    docstring; positions ``R_P``, ``S_P``, ...)."""
    out = np.empty(N_MEASURES)
    if type(qp) is BufferQP:
        layout, buf = qp.native
        x, y = np.ascontiguousarray(x), np.ascontiguousarray(y)
        pattern = layout.measure_pattern
        fn = _buffer_entry(*pattern[5:])
        return int(fn(buf, *pattern, x, y, float(settings.eps_abs), float(settings.eps_rel), out)), out
    P, A = qp.P, qp.A
    args = (
        P.indptr, P.indices, P.data, A.indptr, A.indices, A.data,
        qp.q, qp.l, qp.u, x, y, float(settings.eps_abs), float(settings.eps_rel), out,
    )  # fmt: skip
    return int(_entry(P, A)(*args)), out


_OK = frozenset({SolveStatus.SOLVED, SolveStatus.SOLVED_INACCURATE})
_F64 = np.dtype(np.float64)


def checked_status(
    qp: QP, x: np.ndarray | None, y: np.ndarray | None, status: SolveStatus, settings: SolverSettings
) -> SolveStatus:
    """``status``, downgraded when the reported optimum ``(x, y)`` fails the check.

    A status that is not ``ok`` and a missing answer are returned unchanged
    (:meth:`~solvers.solution.QPSolution.build` reports the latter as ``NUMERICAL_ERROR``);
    an answer of the wrong size is ``ERROR``, one with NaN or inf entries ``NUMERICAL_ERROR``.
    """
    return checked(qp, x, y, status, settings)[0]


def checked(
    qp: QP, x: np.ndarray | None, y: np.ndarray | None, status: SolveStatus, settings: SolverSettings
) -> tuple[SolveStatus, np.ndarray | None, np.ndarray | None]:
    """:func:`checked_status` and the answer as checked: when the status returned is ``ok``,
    ``x`` and ``y`` are finite float64 vectors of sizes ``n`` and ``m``."""
    if status not in _OK or x is None or y is None:
        return status, x, y
    if type(x) is not np.ndarray or x.dtype != _F64 or x.ndim != 1:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
    if type(y) is not np.ndarray or y.dtype != _F64 or y.ndim != 1:
        y = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.size != qp.n or y.size != qp.m:
        return SolveStatus.ERROR, x, y
    verdict, _ = measures(qp, x, y, settings)
    return _downgrade(status, verdict), x, y


def _downgrade(status: SolveStatus, verdict: int) -> SolveStatus:
    if verdict == PASS:
        return status
    if verdict == INACCURATE:
        return SolveStatus.SOLVED_INACCURATE
    if verdict == NONFINITE:
        return SolveStatus.NUMERICAL_ERROR
    return SolveStatus.CHECK_FAILED


# -- convexity ----------------------------------------------------------------------------


def convex(qp: QP) -> bool:
    """Whether ``P + delta I`` is positive definite (module docstring: ``delta``, method)."""
    P = qp.P
    n = qp.n
    if n == 0 or P.nnz == 0:
        return True
    delta = CONVEXITY_RTOL * max(1.0, float(np.max(np.abs(P.data))))
    diag = P.diagonal()
    if np.any(diag < -delta):
        return False
    off = P.nnz - int(np.count_nonzero(diag))
    if off <= 0 and P.nnz == int(np.count_nonzero(diag)):
        return True  # diagonal P with nonnegative entries (up to delta)
    shifted = P + delta * sp.eye(n, format="csc")
    if n <= DENSE_LIMIT:
        try:
            scipy.linalg.cholesky(shifted.toarray(), lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return False
        return True
    try:
        lu = spla.splu(
            sp.csc_matrix(shifted),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
    except RuntimeError:  # exactly singular: not positive definite
        return False
    # symmetric permutation and diagonal pivots: U's diagonal has the eigenvalues' signs
    same = np.array_equal(lu.perm_r, lu.perm_c)
    pivots = lu.U.diagonal()
    return bool(same and np.all(pivots > 0.0) and math.isfinite(float(np.sum(pivots))))


def blocks_convex(blocks: np.ndarray, scale: float) -> bool:
    """:func:`convex` for the blocks ``(K, n, n)`` of a block-diagonal ``P`` (the ``Q_k`` or
    ``R_k`` of a window), compiled: each block plus ``delta I`` must have a Cholesky factor,
    with ``delta = CONVEXITY_RTOL max(1, scale)`` and ``scale`` the largest ``|P_ij|``."""
    if blocks.size == 0:
        return True
    return bool(blocks_positive_definite(blocks, CONVEXITY_RTOL * max(1.0, scale)))


# -- the stage-wise fast path of kkt-riccati ------------------------------------------------


_STAGED_FIELDS = ("A", "B", "c", "Q", "q", "R", "r", "C", "hx", "mx", "hw", "mw", "x", "w", "lam")


def run_staged(
    run: Callable[[bool], tuple[SolveStatus, int]],
    warm: bool,
    views: dict[str, np.ndarray],
    y: np.ndarray,
    non_convex: bool,
    settings: SolverSettings,
) -> tuple[SolveStatus, int]:
    """``run(warm)`` of the stage-wise fast path, checked like :func:`checked_status`.

    ``views`` are the solver's stage arrays by name (:data:`_STAGED_FIELDS`), ``y`` its
    bound multipliers; a window found non-convex at setup is not run (``NON_CONVEX``), an
    exception of the run is ``NUMERICAL_ERROR`` (arithmetic) or ``ERROR``.
    """
    if non_convex:
        return SolveStatus.NON_CONVEX, 0
    try:
        status, iters = run(warm)
    except (ArithmeticError, np.linalg.LinAlgError):
        return SolveStatus.NUMERICAL_ERROR, 0
    except Exception:  # noqa: BLE001 - a failure of the solver, reported as a status
        return SolveStatus.ERROR, 0
    if not status.ok:
        return status, iters
    args, fn = _staged_args(views, y, settings)
    return _downgrade(status, int(fn(*args))), iters


#: views dict of a solver -> (that dict, the kernel's arguments, the compiled entry point);
#: the last few solvers' arguments are kept so that a call does no dict lookups or typing.
_STAGED: dict[int, tuple[dict[str, np.ndarray], tuple[Any, ...], Callable[..., int]]] = {}
_STAGED_KEEP = 32


def _root(a: np.ndarray) -> np.ndarray:
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a


def _packed(views: dict[str, np.ndarray], y: np.ndarray, eps: tuple[float, float]) -> tuple[Any, ...] | None:
    """The arguments of :func:`measure_packed` when every field is a C-contiguous float64
    view of one 1-D buffer, else None."""
    fields = [views[name] for name in _STAGED_FIELDS]
    buf = _root(fields[0])
    if buf.ndim != 1 or buf.dtype != np.float64 or not buf.flags.c_contiguous:
        return None
    start = buf.__array_interface__["data"][0]
    off = np.empty(len(fields), dtype=np.int64)
    shp = np.ones((len(fields), 3), dtype=np.int64)
    for i, f in enumerate(fields):
        if _root(f) is not buf or f.dtype != np.float64 or not f.flags.c_contiguous:
            return None
        off[i] = (f.__array_interface__["data"][0] - start) // 8
        shp[i, : f.ndim] = f.shape
    return (buf, off, shp, y, *eps, np.empty(N_MEASURES))


def packed_measure_args(views: dict[str, np.ndarray], y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(off, shp)`` of :func:`measure_packed` for a solver's stage arrays ``views`` (all
    views of one buffer) and multipliers ``y``, for a compiled caller of the check that
    :func:`run_staged` makes; ``None`` when the arrays are not one buffer's views."""
    packed = _packed(views, y, (0.0, 0.0))
    return None if packed is None else (packed[1], packed[2])


def _staged_args(
    views: dict[str, np.ndarray], y: np.ndarray, settings: SolverSettings
) -> tuple[tuple[Any, ...], Callable[..., int]]:
    cached = _STAGED.get(id(views))
    if cached is not None and cached[0] is views and cached[1][3 if len(cached[1]) == 7 else 15] is y:
        return cached[1], cached[2]
    eps = (float(settings.eps_abs), float(settings.eps_rel))
    packed = _packed(views, y, eps)
    kernel = measure_packed if packed is not None else measure_staged
    args: tuple[Any, ...] = packed or (
        *[views[name] for name in _STAGED_FIELDS],
        y,
        *eps,
        np.empty(N_MEASURES),
    )
    kernel(*args)  # compiles (or loads) for these array types
    fn = kernel.overloads[tuple(numba.typeof(a) for a in args)].entry_point  # type: ignore[attr-defined]
    if len(_STAGED) >= _STAGED_KEEP:
        _STAGED.pop(next(iter(_STAGED)))
    _STAGED[id(views)] = (views, args, fn)
    return args, fn

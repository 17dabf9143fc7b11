r"""Where a :class:`~solvers.problem.StagedQP`'s stage arrays sit in its canonical QP's data.

:meth:`StagedQP.to_qp` stores every entry of the stage blocks, explicit zeros included, so
the sparsity of the canonical QP depends only on ``(N, nx, nw, nc)``. A
:class:`StagedLayout`, computed once from a first window, lists for every entry of every
stage field the position it takes in the *native data* of the canonical QP: the CSC
``data`` arrays of ``P``'s upper triangle (``qp.P_upper.data``, what OSQP and Clarabel
take), of ``P`` and of ``A``, and the ``q``, ``l``, ``u`` vectors. Those six arrays are
kept one after the other in one float vector, the *buffer*::

    [ P_upper.data | P.data | A.data | q | l | u ]

A per-sample update then writes the new stage values into a copy of the buffer with one
compiled call (:func:`solvers._staged_kernels.scatter`, which also checks what
``QP``/``StagedQP`` would: finite data, no NaN bound, symmetric ``Q_k``/``R_k``,
``l <= u``), and :meth:`StagedLayout.qp_of` wraps the buffer as a :class:`QP` that shares
the setup's sparsity pattern (``indices``/``indptr``: do not change them in place) without
building or validating sparse matrices again. :meth:`StagedLayout.staged_of` wraps the same buffer as
a ``StagedQP`` whose stage arrays are read back from it on first access. A buffer is never
written after it has been wrapped, so the problems handed out stay what they were.

Both wrappers are lazy (:class:`BufferQP`, :class:`BufferedStagedQP`): wrapping costs one
object, and a matrix or vector of the problem is made (a view of the buffer, a CSC matrix
on the shared pattern) only when it is read. The per-sample call
:meth:`StagedLayout.scatter_stages` also decides the convexity of new ``Q_k`` / ``R_k``
blocks in the same compiled call, which it enters directly (no type dispatch: the
arguments are checked float64 arrays of the fields' shapes).
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numba import types

from solvers import _staged_kernels as K
from solvers._problem_checks import _pattern_keys
from solvers.errors import InvalidProblemError
from solvers.problem import QP, SYMMETRY_RTOL, StagedQP

#: The stage fields, in the argument order of :meth:`StagedLayout.scatter` and of the kernel.
FIELDS = ("A", "B", "c", "Q", "q", "R", "r", "x_lb", "x_ub", "w_lb", "w_ub", "C", "d_lb", "d_ub")
#: Canonical data (the ``changed`` flags of a backend's ``_update``) each field writes.
CHANGES: dict[str, tuple[str, ...]] = {
    "A": ("A",), "B": ("A",), "c": ("l", "u"), "Q": ("P",), "q": ("q",), "R": ("P",), "r": ("q",),
    "x_lb": ("l",), "x_ub": ("u",), "w_lb": ("l",), "w_ub": ("u",), "C": ("A",), "d_lb": ("l",),
    "d_ub": ("u",),
}  # fmt: skip
_EMPTY = {3: np.empty((0, 0, 0)), 2: np.empty((0, 0))}
_ERRORS = {
    K.NAN: "contains NaN",
    K.NONFINITE: "must be finite",
    K.ASYMMETRIC: "must be symmetric for every stage",
    K.CROSSED: "l > u in some row (a lower bound above its upper bound)",
    K.EMPTY_SET: "l = +inf or u = -inf in some row: the constraint set is empty",
}


def csc_like(template: sp.csc_matrix, data: np.ndarray) -> sp.csc_matrix:
    """A CSC matrix with ``template``'s pattern (shared, not copied) and ``data`` as values.

    ``template`` is a validated matrix with sorted indices and ``data`` has its ``nnz``
    float entries; no check is made, which is what makes this cheap (about 1 us against
    about 20 us for scipy's constructor).
    """
    if "data" not in template.__dict__:  # a scipy that keeps its state elsewhere
        return sp.csc_matrix((data, template.indices, template.indptr), shape=template.shape)
    mat = object.__new__(type(template))
    mat.__dict__.update(template.__dict__)
    mat.data = data
    return mat


class StagedLayout:
    """Positions of every stage entry in the native data of the canonical QP (module docstring).

    Parameters
    ----------
    staged
        A window of the dimensions to lay out (its values only fill the first buffer).
    """

    def __init__(self, staged: StagedQP) -> None:
        qp = staged.canonical
        self.N, self.nx, self.nw, self.nc = staged.N, staged.nx, staged.nw, staged.nc
        self.n, self.m = qp.n, qp.m
        self.shapes = {name: getattr(staged, name).shape for name in FIELDS}
        self._shape_list = [self.shapes[name] for name in FIELDS]
        self._empty_args = [_EMPTY[len(self.shapes[name])] for name in FIELDS]
        self._changed: dict[int, dict[str, bool]] = {}  # flags by bit mask of the given fields
        mats = tuple(
            sp.csc_matrix((M.data.copy(), M.indices.copy(), M.indptr.copy()), shape=M.shape)
            for M in (qp.P_upper, qp.P, qp.A)
        )
        self.templates: tuple[sp.csc_matrix, sp.csc_matrix, sp.csc_matrix] = mats  # type: ignore[assignment]
        sizes = (mats[0].nnz, mats[1].nnz, mats[2].nnz, self.n, self.m, self.m)
        off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.segments = tuple(slice(int(off[i]), int(off[i + 1])) for i in range(6))
        self.size = int(off[-1])
        self.l0, self.u0 = int(off[4]), int(off[5])
        dests = self._destinations(staged, off)
        chunks, table, start = [], np.full((len(FIELDS), 3), -1, dtype=np.int64), 0
        self._gather: dict[str, tuple[np.ndarray, float]] = {}
        for f, name in enumerate(FIELDS):
            targets, neg = dests[name]
            for j, t in enumerate(targets):
                chunks.append(t.reshape(-1))
                table[f, j] = start
                start += t.size
            table[f, 2] = int(neg)
            # read back from the destination that holds every entry (for Q, R: the full P)
            self._gather[name] = (targets[-1] if name in ("Q", "R") else targets[0], -1.0 if neg else 1.0)
        self.pos = np.concatenate(chunks).astype(np.int64) if chunks else np.zeros(0, dtype=np.int64)
        self.table = table
        self.buffer = self.pack(qp)
        self._check(staged)

    def _check(self, staged: StagedQP) -> None:
        """The layout reproduces the window it was made from, both ways (a guard against a
        change of ``StagedQP.to_qp`` that this layout would not follow)."""
        blank = self.buffer.copy()
        blank[self.pos[self.pos >= 0]] = np.nan
        self.scatter(blank, tuple(getattr(staged, name) for name in FIELDS))
        same = np.array_equal(blank, self.buffer) and all(
            np.array_equal(self.gather(name, self.buffer), getattr(staged, name)) for name in FIELDS
        )
        if not same:
            raise InvalidProblemError("internal: the stage layout does not match StagedQP.to_qp")

    def _destinations(self, s: StagedQP, off: np.ndarray) -> dict[str, tuple[list[np.ndarray], bool]]:
        """Field -> (position arrays shaped like the field, one per destination; negated)."""
        N = self.N
        xi, wi, g = s.x_index, s.w_index, s.row_groups
        dyn, xr, wr, cr = g["dynamics"], g["x"], g["w"], g["C"]
        Pu, P, A = self.templates

        def entries(M: sp.csc_matrix, o: int, rows: np.ndarray, cols: np.ndarray, every: bool) -> np.ndarray:
            rows, cols = np.broadcast_arrays(rows, cols)
            keys = cols.astype(np.int64) * M.shape[0] + rows.astype(np.int64)
            have = _pattern_keys(M)
            p = np.searchsorted(have, keys)
            found = (
                (p < have.size) & (have[np.minimum(p, max(have.size - 1, 0))] == keys) if have.size else p < 0
            )
            if every and not found.all():
                raise InvalidProblemError("internal: a stage entry has no place in the canonical pattern")
            return np.where(found, o + p, -1)

        o_Pu, o_P, o_A, o_q, o_l, o_u = (int(v) for v in off[:6])
        return {
            "A": ([entries(A, o_A, dyn[:, :, None], xi[:N][:, None, :], True)], False),
            "B": ([entries(A, o_A, dyn[:, :, None], wi[:, None, :], True)], False),
            "c": ([o_l + dyn, o_u + dyn], True),
            "Q": ([entries(Pu, o_Pu, xi[:, :, None], xi[:, None, :], False),
                   entries(P, o_P, xi[:, :, None], xi[:, None, :], True)], False),
            "q": ([o_q + xi], False),
            "R": ([entries(Pu, o_Pu, wi[:, :, None], wi[:, None, :], False),
                   entries(P, o_P, wi[:, :, None], wi[:, None, :], True)], False),
            "r": ([o_q + wi], False),
            "x_lb": ([o_l + xr], False),
            "x_ub": ([o_u + xr], False),
            "w_lb": ([o_l + wr], False),
            "w_ub": ([o_u + wr], False),
            "C": ([entries(A, o_A, cr[:, :, None], xi[:, None, :], True)], False),
            "d_lb": ([o_l + cr], False),
            "d_ub": ([o_u + cr], False),
        }  # fmt: skip

    # -- buffers ---------------------------------------------------------------------------

    def pack(self, qp: QP) -> np.ndarray:
        """The buffer of a canonical QP of this layout's pattern (e.g. ``StagedQP.to_qp()``)."""
        parts = (qp.P_upper.data, qp.P.data, qp.A.data, qp.q, qp.l, qp.u)
        for part, seg in zip(parts, self.segments, strict=True):
            if part.size != seg.stop - seg.start:
                raise InvalidProblemError("the problem does not have this layout's sparsity pattern")
        return np.concatenate(parts).astype(float)

    def scatter(self, buf: np.ndarray, values: tuple[Any, ...]) -> dict[str, bool]:
        """Write ``values`` (one per :data:`FIELDS` entry, ``None``: unchanged) into ``buf``.

        Each given array must have exactly the field's stacked shape (no broadcasting).
        Returns the ``changed`` flags of ``P, q, A, l, u``; raises
        :class:`~solvers.errors.InvalidProblemError` for bad values (``buf`` is then partly
        written: scatter into a copy).
        """
        args, mask = self._args(values)
        code = K.scatter(buf, self.pos, self.table, self.l0, self.u0, self.m, SYMMETRY_RTOL, *args)
        return dict(self._outcome(code, mask))

    def scatter_stages(
        self, buf: np.ndarray, values: tuple[Any, ...], state: np.ndarray, convexity_rtol: float
    ) -> dict[str, bool]:
        """:meth:`scatter` into the C-contiguous float64 ``buf`` and, when it succeeds, the
        convexity ``state`` (float64, 4 entries) of the window after the new ``Q`` / ``R``
        blocks (:func:`solvers._staged_kernels.scatter_stages`). The ``changed`` flags
        returned are shared between calls: do not modify them."""
        args, mask = self._args(values)
        code = (_SCATTER_STAGES or _scatter_entry())(
            buf, self.pos, self.table, self.l0, self.u0, self.m, SYMMETRY_RTOL, convexity_rtol, state, *args
        )
        return self._outcome(code, mask)

    def _args(self, values: tuple[Any, ...]) -> tuple[list[np.ndarray], int]:
        """The kernel's field arguments (C-contiguous float64 arrays of the fields' shapes,
        size 0 for a field not given) and the bit mask of the given fields."""
        args = list(self._empty_args)
        shapes = self._shape_list
        mask = 0
        for i, v in enumerate(values):
            if v is None:
                continue
            if (
                type(v) is not np.ndarray
                or v.dtype.type is not np.float64
                or v.shape != shapes[i]
                or not v.flags.c_contiguous
            ):
                v = self._coerce(FIELDS[i], v)
            args[i] = v
            mask |= 1 << i
        return args, mask

    def _outcome(self, code: int, mask: int) -> dict[str, bool]:
        """The ``changed`` flags of the fields in ``mask``, or the error of a kernel ``code``."""
        if code:
            kind, f = divmod(int(code), 16)
            where = "the bounds" if f == K.BOUNDS_FIELD else FIELDS[f]
            raise InvalidProblemError(f"update_stages: {where} {_ERRORS[kind]}")
        changed = self._changed.get(mask)
        if changed is None:
            given = [name for i, name in enumerate(FIELDS) if mask >> i & 1]
            changed = {key: any(key in CHANGES[name] for name in given) for key in ("P", "q", "A", "l", "u")}
            self._changed[mask] = changed
        return changed

    def _coerce(self, name: str, v: Any) -> np.ndarray:
        try:
            arr = np.ascontiguousarray(v, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidProblemError(f"update_stages: {name} must be numeric: {exc}") from exc
        if arr.shape != self.shapes[name]:
            raise InvalidProblemError(
                f"update_stages: {name} has shape {arr.shape}, expected {self.shapes[name]} (no broadcasting)"
            )
        return arr

    def gather(self, name: str, buf: np.ndarray) -> np.ndarray:
        """Stage field ``name`` read back from ``buf`` (a new array of the field's shape)."""
        where, sign = self._gather[name]
        vals = buf[where]
        return -vals if sign < 0 else vals

    @cached_property
    def measure_pattern(self) -> tuple[Any, ...]:
        """Where the check of an answer (:func:`solvers._verify_kernels.measure_buffer`) reads
        a buffer: the offsets of ``P.data`` (full), ``A.data``, ``q``, ``l``, ``u`` and the
        patterns ``P.indptr, P.indices, A.indptr, A.indices``."""
        s, (_, P, A) = self.segments, self.templates
        offsets = tuple(s[i].start for i in (1, 2, 3, 4, 5))
        return (*offsets, P.indptr, P.indices, A.indptr, A.indices)

    # -- problems on a buffer --------------------------------------------------------------

    def qp_of(self, buf: np.ndarray) -> QP:
        """The canonical :class:`QP` whose data is ``buf`` (shared: never write ``buf`` again);
        its matrices and vectors are made on first access (:class:`BufferQP`)."""
        return BufferQP.of(self, buf)

    def staged_of(self, buf: np.ndarray, qp: QP | None = None) -> StagedQP:
        """The ``StagedQP`` whose canonical form is ``qp = qp_of(buf)`` (made on first access
        when not given); its stage arrays are read back from ``buf`` on first access."""
        return BufferedStagedQP.of(self, buf, qp)


def _scatter_entry() -> Any:
    """The compiled entry point of :func:`~solvers._staged_kernels.scatter_stages` for
    C-contiguous float64 field arrays (the fields' dimensions fixed by :data:`FIELDS`; an
    array of another layout is made contiguous first: numba's any-layout arrays index about
    twice as slowly)."""
    f64, i64 = types.float64, types.int64
    vec, c1 = types.Array(f64, 1, "C"), types.Array(i64, 1, "C")
    dims = (3, 3, 2, 3, 2, 3, 2, 2, 2, 2, 2, 3, 2, 2)  # A, B, c, Q, q, R, r, x_lb, ..., d_ub
    sig = (vec, c1, types.Array(i64, 2, "C"), i64, i64, i64, f64, f64, vec,
           *(types.Array(f64, d, "C") for d in dims))  # fmt: skip
    K.scatter_stages.compile(sig)
    global _SCATTER_STAGES
    _SCATTER_STAGES = K.scatter_stages.overloads[sig].entry_point  # type: ignore[attr-defined]
    return _SCATTER_STAGES


#: the entry point, compiled (or loaded from the cache) on first use
_SCATTER_STAGES: Any = None


def _segment(index: int) -> Any:
    def read(self: BufferQP) -> np.ndarray:
        return self._buf[self._layout.segments[index]]

    return cached_property(read)


def _matrix(index: int, name: str) -> Any:
    def read(self: BufferQP) -> sp.csc_matrix:
        return csc_like(self._layout.templates[index], self._buf[self._layout.segments[index]])

    read.__name__ = name
    return cached_property(read)


class BufferQP(QP):
    """The canonical :class:`QP` on a :class:`StagedLayout` buffer (values already checked when
    they were scattered), its fields made on first access. Build it with
    :meth:`StagedLayout.qp_of`; ``native`` is ``(layout, buffer)``."""

    _layout: StagedLayout
    _buf: np.ndarray

    P_upper = _matrix(0, "P_upper")
    P = _matrix(1, "P")
    A = _matrix(2, "A")
    q = _segment(3)
    l = _segment(4)
    u = _segment(5)

    @classmethod
    def of(cls, layout: StagedLayout, buf: np.ndarray) -> BufferQP:
        obj = object.__new__(cls)
        obj.__dict__.update(_layout=layout, _buf=buf)
        return obj

    @property
    def native(self) -> tuple[StagedLayout, np.ndarray]:
        return self._layout, self._buf

    @property
    def P_upper_data(self) -> np.ndarray:
        return self._buf[self._layout.segments[0]]

    @property
    def A_data(self) -> np.ndarray:
        return self._buf[self._layout.segments[2]]

    @property
    def n(self) -> int:
        return self._layout.n

    @property
    def m(self) -> int:
        return self._layout.m


def _field(name: str) -> Any:
    def read(self: BufferedStagedQP) -> np.ndarray:
        return self._layout.gather(name, self._buf)

    read.__name__ = name
    return cached_property(read)


class BufferedStagedQP(StagedQP):
    """A :class:`StagedQP` read lazily from a :class:`StagedLayout` buffer (values already
    checked when they were scattered); ``canonical`` is the buffer's QP. Build it with
    :meth:`StagedLayout.staged_of`."""

    _layout: StagedLayout
    _buf: np.ndarray

    A = _field("A")
    B = _field("B")
    c = _field("c")
    Q = _field("Q")
    q = _field("q")
    R = _field("R")
    r = _field("r")
    x_lb = _field("x_lb")
    x_ub = _field("x_ub")
    w_lb = _field("w_lb")
    w_ub = _field("w_ub")
    C = _field("C")
    d_lb = _field("d_lb")
    d_ub = _field("d_ub")

    @classmethod
    def of(cls, layout: StagedLayout, buf: np.ndarray, qp: QP | None = None) -> BufferedStagedQP:
        obj = object.__new__(cls)
        obj.__dict__.update(_layout=layout, _buf=buf)
        if qp is not None:
            obj.__dict__["canonical"] = qp
        return obj

    @cached_property
    def canonical(self) -> QP:
        return BufferQP.of(self._layout, self._buf)

    @property
    def N(self) -> int:
        return self._layout.N

    @property
    def nx(self) -> int:
        return self._layout.nx

    @property
    def nw(self) -> int:
        return self._layout.nw

    @property
    def nc(self) -> int:
        return self._layout.nc

    @property
    def n(self) -> int:
        return self._layout.n

    @property
    def m(self) -> int:
        return self._layout.m

"""The input checks of the canonical problems (:mod:`solvers.problem`): vectors, CSC matrices,
the bounds' consistency, values on a fixed sparsity pattern and stage arrays; each failure is
an :class:`~solvers.errors.InvalidProblemError` naming the input."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from solvers.errors import InvalidProblemError


def _as_vector(name: str, value: object, size: int, *, allow_inf: bool) -> np.ndarray:
    try:
        vec = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidProblemError(f"{name} must be a numeric vector: {exc}") from exc
    if vec.size != size:
        raise InvalidProblemError(f"{name} has {vec.size} entries, expected {size}")
    if np.isnan(vec).any():
        raise InvalidProblemError(f"{name} contains NaN at index {int(np.flatnonzero(np.isnan(vec))[0])}")
    if not allow_inf and not np.isfinite(vec).all():
        raise InvalidProblemError(f"{name} must be finite")
    return vec


def _as_csc(name: str, value: object, shape: tuple[int, int]) -> sp.csc_matrix:
    try:
        mat = sp.csc_matrix(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidProblemError(f"{name} must be a numeric matrix: {exc}") from exc
    if mat.shape != shape:
        raise InvalidProblemError(f"{name} has shape {mat.shape}, expected {shape}")
    if not np.isfinite(mat.data).all():
        raise InvalidProblemError(f"{name} must be finite (NaN or inf found)")
    mat.sort_indices()
    return mat


def _check_sides(l: np.ndarray, u: np.ndarray) -> None:
    bad = np.flatnonzero(l > u)
    if bad.size:
        i = int(bad[0])
        raise InvalidProblemError(f"l > u in row {i}: l = {l[i]:.6g} > u = {u[i]:.6g}")
    if np.any(l == np.inf) or np.any(u == -np.inf):
        raise InvalidProblemError("l = +inf or u = -inf: the constraint set is empty")


def _pattern_keys(mat: sp.csc_matrix) -> np.ndarray:
    """Column-major linear index ``j * nrows + i`` of every stored entry (sorted for sorted CSC)."""
    cols = np.repeat(np.arange(mat.shape[1], dtype=np.int64), np.diff(mat.indptr))
    return cols * mat.shape[0] + mat.indices.astype(np.int64)


def _on_pattern(name: str, old: sp.csc_matrix, new: sp.csc_matrix) -> sp.csc_matrix:
    """``new``'s values stored on ``old``'s pattern; nonzeros outside that pattern are an error."""
    if (
        new.nnz == old.nnz
        and np.array_equal(new.indptr, old.indptr)
        and np.array_equal(new.indices, old.indices)
    ):
        return new
    data = np.zeros(old.nnz)
    old_keys = _pattern_keys(old)
    new_keys = _pattern_keys(new)
    pos = np.searchsorted(old_keys, new_keys)
    pos_ok = np.minimum(pos, max(old.nnz - 1, 0))
    inside = (pos < old.nnz) & (old_keys[pos_ok] == new_keys) if old.nnz else np.zeros(new.nnz, dtype=bool)
    outside = ~inside & (new.data != 0)
    if outside.any():
        raise InvalidProblemError(
            f"{name} has {int(outside.sum())} nonzeros outside the sparsity pattern"
            " the solver was set up with"
        )
    data[pos[inside]] = new.data[inside]
    return sp.csc_matrix((data, old.indices.copy(), old.indptr.copy()), shape=old.shape)


def _stack(name: str, value: object, shape: tuple[int, ...], *, allow_inf: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidProblemError(f"{name} must be numeric: {exc}") from exc
    if arr.shape != shape:
        try:
            arr = np.broadcast_to(arr, shape).copy()
        except ValueError as exc:
            raise InvalidProblemError(f"{name} has shape {arr.shape}, expected {shape}") from exc
    if np.isnan(arr).any():
        raise InvalidProblemError(f"{name} contains NaN")
    if not allow_inf and not np.isfinite(arr).all():
        raise InvalidProblemError(f"{name} must be finite")
    return np.ascontiguousarray(arr)

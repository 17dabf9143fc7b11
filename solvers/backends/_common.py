"""Helpers shared by the backend modules: row classification and option translation."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from solvers.problem import QP
from solvers.settings import SolverSettings


@dataclass(frozen=True, eq=False)
class RowSides:
    """Which rows of ``l <= A x <= u`` are equalities and which have a finite upper / lower side.

    ``upper`` and ``lower`` exclude equality rows; a two-sided row is in both; a row with
    both sides infinite is in neither (it constrains nothing and is dropped by conic forms).
    """

    eq: np.ndarray
    upper: np.ndarray
    lower: np.ndarray

    @classmethod
    def of(cls, qp: QP) -> RowSides:
        eq = np.asarray(qp.l == qp.u)
        return cls(eq=eq, upper=np.isfinite(qp.u) & ~eq, lower=np.isfinite(qp.l) & ~eq)

    def match(self, l: np.ndarray, u: np.ndarray) -> bool:
        """Whether bounds ``l``, ``u`` have this row layout (one compiled pass)."""
        return bool(_same_sides(l, u, self.eq, self.upper, self.lower))

    def same_as(self, other: RowSides) -> bool:
        return (
            np.array_equal(self.eq, other.eq)
            and np.array_equal(self.upper, other.upper)
            and np.array_equal(self.lower, other.lower)
        )


@numba.njit(cache=True)
def _same_sides(l, u, eq, upper, lower):  # fmt: skip
    for i in range(l.size):
        e = l[i] == u[i]
        if (
            e != eq[i]
            or (np.isfinite(u[i]) and not e) != upper[i]
            or (np.isfinite(l[i]) and not e) != lower[i]
        ):
            return False
    return True


#: How a ``SolverSettings`` field becomes backend options: field -> list of
#: ``(native name, converter)``; the converter maps the field's value to the native value.
SettingsTable = Mapping[str, tuple[tuple[str, Callable[[Any], Any]], ...]]


def translate_settings(settings: SolverSettings, table: SettingsTable) -> dict[str, Any]:
    """Native options from ``settings`` through ``table``, then ``settings.options`` on top."""
    native: dict[str, Any] = {}
    for field_name, targets in table.items():
        value = getattr(settings, field_name)
        for native_name, convert in targets:
            converted = convert(value)
            if converted is not None:
                native[native_name] = converted
    native.update(settings.options)
    return native


def same(value: Any) -> Any:
    """Identity converter for settings tables."""
    return value


class _Discard(io.TextIOBase):
    """A text sink: what is written to it is dropped."""

    def write(self, text: str) -> int:
        return len(text)


def quiet(verbose: bool) -> contextlib.AbstractContextManager[Any]:
    """Python-level ``sys.stdout`` dropped for the duration unless ``verbose``.

    OSQP 1.x prints "Polishing not needed - no active set detected at optimal point" on every
    polished solve without an active set, whatever its ``verbose`` setting (the print in
    ``polish.c`` has no verbosity guard; osqp/osqp issue #785). Its Python wrapper prints
    through ``sys.stdout``, so redirecting that silences it; C code writing to file
    descriptor 1 directly is not affected. Not thread-safe (``sys.stdout`` is global), like
    :func:`contextlib.redirect_stdout`.
    """
    return _VERBOSE if verbose else _QUIET


# One instance of each, reused (``redirect_stdout`` keeps a stack of the streams it replaced,
# so nested or repeated use is safe; making a new one per solve cost about a microsecond).
_VERBOSE = contextlib.nullcontext()
_QUIET = contextlib.redirect_stdout(_Discard())

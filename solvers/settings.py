"""Solver settings: one vocabulary for every backend.

Each backend module translates these fields to its own option names in one table;
backend-specific extras go in ``options`` and are checked by the backend against the
names it knows (an unknown name raises :class:`~solvers.errors.InvalidSettingsError`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from solvers.errors import InvalidSettingsError

#: Interior-point iteration cap of the project's KKT solvers when ``max_iter`` is ``None``
#: (Clarabel's default too; their Mehrotra steps take 10-30 on well-posed problems).
KKT_MAX_ITER = 200


@dataclass(frozen=True)
class SolverSettings:
    """Settings shared by every backend.

    Parameters
    ----------
    eps_abs, eps_rel
        Absolute and relative stopping tolerances on the primal and dual residuals
        (and the duality gap for interior-point methods).
    max_iter
        Iteration cap, or ``None`` (the default) for each backend's own: the caps differ by
        orders of magnitude between methods (OSQP 4000 and SCS 100000 first-order
        iterations, Clarabel 200 interior-point ones), so one number for all would starve the
        first-order methods or let the interior-point ones run on. The project's KKT
        solvers take :data:`KKT_MAX_ITER` (see :meth:`max_iter_or`).
    time_limit
        Wall-time cap per solve in seconds, or ``None`` for no cap (ignored by backends
        that cannot enforce one).
    warm_start
        Whether a persistent solver starts from the previous solution (or the one given
        to ``solve(warm_start=...)``).
    verbose
        Let the backend print its log.
    options
        Backend-specific options under the backend's own names.
    """

    eps_abs: float = 1e-8
    eps_rel: float = 1e-8
    max_iter: int | None = None
    time_limit: float | None = None
    warm_start: bool = True
    verbose: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("eps_abs", "eps_rel"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise InvalidSettingsError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.max_iter is not None and (
            isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1
        ):
            raise InvalidSettingsError(f"max_iter must be an int >= 1 or None, got {self.max_iter!r}")
        if self.time_limit is not None and not (
            isinstance(self.time_limit, int | float) and self.time_limit > 0
        ):
            raise InvalidSettingsError(f"time_limit must be > 0 or None, got {self.time_limit!r}")
        if not isinstance(self.options, Mapping):
            raise InvalidSettingsError(f"options must be a mapping, got {type(self.options)}")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def max_iter_or(self, default: int) -> int:
        """``max_iter``, or ``default`` (the backend's own cap) when it is ``None``."""
        return default if self.max_iter is None else self.max_iter

    def check_options(self, backend: str, known: frozenset[str] | set[str]) -> None:
        """Raise :class:`InvalidSettingsError` for any option name not in ``known``."""
        unknown = sorted(set(self.options) - set(known))
        if unknown:
            raise InvalidSettingsError(
                f"unknown option(s) {unknown} for solver {backend!r}; known: {sorted(known)}"
            )

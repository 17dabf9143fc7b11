"""Argument checks shared by the formulations (they raise the solver layer's problem error)."""

from __future__ import annotations

import math

from solvers.errors import InvalidProblemError


def positive(name: str, value: object) -> float:
    """``value`` as a float if it is a finite number > 0, else :class:`InvalidProblemError`."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise InvalidProblemError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)

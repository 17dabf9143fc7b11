"""Argument checks shared by the formulations (they raise the solver layer's problem error)."""

from __future__ import annotations

import math

import numpy as np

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


def check_phase(s: object) -> None:
    """:class:`InvalidProblemError` unless ``s`` is a sensed-phase index 0, 1 or 2 (a, b, c)."""
    if isinstance(s, bool) or not isinstance(s, int | np.integer) or s not in (0, 1, 2):
        raise InvalidProblemError(f"phase must be 0, 1 or 2 (a, b, c), got {s!r}")

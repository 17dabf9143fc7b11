"""Frozen parameter objects of the drive.

Estimators receive their own (possibly erroneous) copy of :class:`MotorParameters`
through :func:`dataclasses.replace`; nothing mutates a parameter object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mhe_drive.errors import ParameterError


@dataclass(frozen=True)
class MotorParameters:
    """Linear PMSM model parameters (SI).

    Attributes
    ----------
    n_p : int
        Pole pairs; ``omega = n_p * omega_m``.
    R : float
        Stator resistance [ohm].
    L_d, L_q : float
        d- and q-axis inductances [H].
    psi_f : float
        Permanent-magnet flux linkage [Wb].
    """

    n_p: int
    R: float
    L_d: float
    L_q: float
    psi_f: float

    def __post_init__(self) -> None:
        if isinstance(self.n_p, bool) or not isinstance(self.n_p, int) or self.n_p < 1:
            raise ParameterError(f"MotorParameters.n_p must be an int >= 1, got {self.n_p!r}")
        for name in ("L_d", "L_q", "psi_f"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ParameterError(f"MotorParameters.{name} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.R, int | float) and math.isfinite(self.R) and self.R >= 0):
            raise ParameterError(f"MotorParameters.R must be a finite number >= 0, got {self.R!r}")

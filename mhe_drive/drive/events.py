"""Feedback selection and the timed events of a run.

:class:`Feedback` says where the controller takes its feedback from: ``position`` (angle and
speed) and ``current`` each come from the sensors or from the estimator. Events act at the
first sample ``t_k >= t``: a current sensor is lost, the feedback source changes, or the
estimator is set to an erroneous state (for convergence tests, 002 Fig. 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

from mhe_drive.errors import ConfigError

Source = Literal["sensor", "estimator"]
_SOURCES = ("sensor", "estimator")


def _time(owner: str, t: object) -> float:
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0:
        raise ConfigError(f"{owner}.t must be a finite time >= 0 [s], got {t!r}")
    return float(t)


@dataclass(frozen=True)
class Feedback:
    """Feedback sources of the controller.

    Attributes
    ----------
    position : {"sensor", "estimator"}
        Source of the angle and speed (encoder or :attr:`Estimate.theta`/``omega``).
    current : {"sensor", "estimator"}
        Source of the currents (sensed phases, >= 2 needed, or :attr:`Estimate.i_ab`).
    """

    position: Source = "sensor"
    current: Source = "sensor"

    SENSORS: ClassVar[Feedback]
    SENSORLESS: ClassVar[Feedback]
    CURRENT_OBSERVER: ClassVar[Feedback]
    ESTIMATOR: ClassVar[Feedback]

    def __post_init__(self) -> None:
        for name in ("position", "current"):
            if getattr(self, name) not in _SOURCES:
                raise ConfigError(f"Feedback.{name} must be one of {_SOURCES}, got {getattr(self, name)!r}")

    @property
    def needs(self) -> frozenset[str]:
        """What the estimator must provide for this feedback (a subset of ``{"theta", "omega", "i_ab"}``)."""
        out: set[str] = set()
        if self.position == "estimator":
            out |= {"theta", "omega"}
        if self.current == "estimator":
            out.add("i_ab")
        return frozenset(out)


Feedback.SENSORS = Feedback("sensor", "sensor")
Feedback.SENSORLESS = Feedback("estimator", "sensor")
Feedback.CURRENT_OBSERVER = Feedback("sensor", "estimator")
Feedback.ESTIMATOR = Feedback("estimator", "estimator")


@dataclass(frozen=True)
class SensorLoss:
    """The current sensors of ``phases`` (0, 1, 2 = a, b, c) read NaN from ``t`` [s] on."""

    t: float
    phases: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _time("SensorLoss", self.t))
        phases = tuple(self.phases)
        if not phases or not all(p in (0, 1, 2) for p in phases):
            raise ConfigError(f"SensorLoss.phases must be phase indices from (0, 1, 2), got {self.phases!r}")
        object.__setattr__(self, "phases", phases)


@dataclass(frozen=True)
class FeedbackSwitch:
    """From ``t`` [s] on, the controller uses ``feedback``."""

    t: float
    feedback: Feedback

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _time("FeedbackSwitch", self.t))
        if not isinstance(self.feedback, Feedback):
            raise ConfigError(f"FeedbackSwitch.feedback must be a Feedback, got {self.feedback!r}")


@dataclass(frozen=True)
class EstimateOffset:
    """At ``t`` [s] the estimator is reset to the true angle and speed plus an error.

    Calls ``estimator.reset(theta + d_theta, omega + d_omega)`` with the true values at the
    sample, before that sample's ``step``.

    Attributes
    ----------
    d_theta : float
        Angle error [rad, electrical].
    d_omega : float
        Speed error [rad/s, electrical].
    """

    t: float
    d_theta: float = 0.0
    d_omega: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _time("EstimateOffset", self.t))
        for name in ("d_theta", "d_omega"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"EstimateOffset.{name} must be finite, got {getattr(self, name)!r}")


Event = SensorLoss | FeedbackSwitch | EstimateOffset

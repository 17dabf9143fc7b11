r"""The one interface between the simulator (or a recorded log) and every estimator.

Timing (docs/conventions.md): currents are sampled at ``t_k = k Ts``; ``v_k`` is the average
voltage applied over ``[t_k, t_{k+1})``. At sample ``k`` an estimator receives a
:class:`Measurement` holding the currents sampled at ``t_k``, the voltage applied over the
interval that just ended (``v_ab_prev = v_{k-1}``) and the voltage that is being applied
over ``[t_k, t_{k+1})`` (``v_ab = v_k``, known because the controller computed it one sample
earlier). It returns an :class:`Estimate` of the quantities at ``t_k``.

A recorded log row ``k`` (``t``, ``v_alpha``, ``v_beta``, ``i_a``, ...) maps onto the same
fields: ``v_ab`` is row ``k``'s voltage, ``v_ab_prev`` row ``k-1``'s (zero at ``k = 0``).

Suffixes: ``_ab`` stationary alpha-beta frame, ``_dq`` rotor frame, ``_abc`` phase
quantities; angles are electrical [rad], speeds electrical [rad/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """What an estimator sees at sample ``k``.

    Attributes
    ----------
    k : int
        Sample index.
    t : float
        Sample time ``t_k`` [s].
    Ts : float
        Sample period [s].
    i_abc : ndarray, shape (3,)
        Measured phase currents at ``t_k`` [A]; NaN for a phase that has no sensor.
    v_ab_prev : ndarray, shape (2,)
        Average alpha-beta voltage over ``[t_{k-1}, t_k)`` [V].
    v_ab : ndarray, shape (2,)
        Average alpha-beta voltage over ``[t_k, t_{k+1})`` [V].
    theta : float
        Position sensor reading at ``t_k`` [rad, electrical], NaN without a sensor.
    omega : float
        Speed sensor reading (or encoder-derived speed) [rad/s, electrical], NaN without one.
    """

    k: int
    t: float
    Ts: float
    i_abc: np.ndarray
    v_ab_prev: np.ndarray
    v_ab: np.ndarray
    theta: float = math.nan
    omega: float = math.nan

    @property
    def sensed(self) -> np.ndarray:
        """Boolean ``(3,)``: which phases have a current sensor."""
        return ~np.isnan(self.i_abc)


@dataclass(frozen=True)
class Estimate:
    """What an estimator returns at sample ``k`` (quantities at ``t_k``).

    Attributes
    ----------
    theta, omega : float
        Electrical angle [rad] and speed [rad/s]; NaN if the estimator does not provide them.
    i_ab : ndarray or None
        Estimated alpha-beta currents [A], for current observers.
    ok : bool
        False when the solver failed and the estimate is the model prediction (flagged sample).
    solve_time : float
        Wall time of the solver call(s) this sample [s] (0 for closed-form estimators).
    iterations : int
        Solver (or Newton) iterations this sample.
    info : dict
        Estimator-specific diagnostics of this sample (e.g. robustness factor, active set).
    """

    theta: float = math.nan
    omega: float = math.nan
    i_ab: np.ndarray | None = None
    ok: bool = True
    solve_time: float = 0.0
    iterations: int = 0
    info: dict = field(default_factory=dict)


@runtime_checkable
class Estimator(Protocol):
    """A stateful estimator stepped once per sample.

    ``provides`` names what :class:`Estimate` fills in: a subset of
    ``{"theta", "omega", "i_ab"}``; the controller takes its feedback from those.
    """

    provides: frozenset[str]

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Return to the initial state, optionally starting from a known angle and speed."""
        ...

    def step(self, meas: Measurement) -> Estimate:
        """Process sample ``k`` and return the estimate at ``t_k``."""
        ...


r"""Test profiles of the papers as named, reusable definitions.

A :class:`Profile` gives the control mode, the references, the load torque or an imposed
(dynamometer) speed, the initial state and timed events. Signals are piecewise-linear
:class:`Table` s; a step is two breakpoints at the same time (right-continuous: the new value
holds from the step on). Speeds are electrical [rad/s] internally; the definitions below are
written in rpm and per unit of the paper's rated values.

Use :func:`get_profile` (``ConfigError`` listing the known names for an unknown one) and
:func:`available_profiles`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from mhe_drive.drive.events import EstimateOffset, Event
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError


def rpm_to_omega(rpm: float, n_p: int) -> float:
    """Electrical speed [rad/s] of a mechanical speed ``rpm`` [r/min]."""
    return rpm * 2.0 * math.pi / 60.0 * n_p


@dataclass(frozen=True)
class Table:
    """Piecewise-linear signal through ``(t[j], y[j])``, constant before and after.

    Attributes
    ----------
    t : tuple of float
        Non-decreasing breakpoints [s]; a repeated time is a step.
    y : tuple of float
        Values at the breakpoints.
    """

    t: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        t = tuple(float(v) for v in self.t)
        y = tuple(float(v) for v in self.y)
        if not t or len(t) != len(y):
            raise ConfigError(
                f"Table.t and Table.y must be non-empty and of equal length, got {len(t)}, {len(y)}"
            )
        if not all(math.isfinite(v) for v in t + y):
            raise ConfigError("Table.t and Table.y must be finite")
        if any(b < a for a, b in zip(t, t[1:])):
            raise ConfigError(f"Table.t must be non-decreasing, got {t}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "y", y)

    @classmethod
    def constant(cls, value: float) -> Table:
        """The constant ``value``."""
        return cls((0.0,), (value,))

    @classmethod
    def steps(cls, initial: float, steps: Sequence[tuple[float, float]]) -> Table:
        """``initial``, then the value ``v`` from each step time ``t`` on (``steps = [(t, v), ...]``)."""
        t: list[float] = [0.0]
        y: list[float] = [initial]
        for ts, value in steps:
            t += [ts, ts]
            y += [y[-1], value]
        return cls(tuple(t), tuple(y))

    @classmethod
    def triangle(cls, amplitude: float, frequency: float, duration: float) -> Table:
        """Zero-mean triangle ``+-amplitude`` of ``frequency`` [Hz], from 0 rising, over ``duration`` [s]."""
        if not frequency > 0 or not duration > 0:
            raise ConfigError(
                f"Table.triangle: frequency and duration must be > 0, got {frequency!r}, {duration!r}"
            )
        quarter = 0.25 / frequency
        n = int(math.ceil(duration / quarter))
        pattern = (0.0, amplitude, 0.0, -amplitude)
        return cls(tuple(j * quarter for j in range(n + 1)), tuple(pattern[j % 4] for j in range(n + 1)))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Breakpoints and values as float arrays (for the compiled plant)."""
        return np.array(self.t), np.array(self.y)

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Values at ``t`` [s] (right-continuous at steps)."""
        tt, yy = self.arrays()
        ts = np.asarray(t, dtype=float)
        j = np.searchsorted(tt, ts, side="right") - 1
        inside = (j >= 0) & (j < tt.size - 1)
        jc = np.clip(j, 0, max(tt.size - 2, 0))
        out = np.where(j < 0, yy[0], yy[-1]).astype(float)
        if tt.size > 1:
            span = tt[jc + 1] - tt[jc]
            frac = np.divide(ts - tt[jc], span, out=np.zeros_like(ts), where=span > 0)
            out = np.where(inside, yy[jc] + (yy[jc + 1] - yy[jc]) * frac, out)
        return out


@dataclass(frozen=True)
class Profile:
    """One test of a paper: references, load or imposed speed, initial state and events.

    Attributes
    ----------
    name, description : str
    drive : str
        Name of the parameter set the profile was written for (:func:`drive_parameters`).
    duration : float
        Length of the run [s].
    mode : {"current", "torque", "speed"}
        Control mode: dq current references, torque reference (MTPA or ``i_d = 0``), or speed PI.
    speed_ref : Table
        Electrical speed reference [rad/s] (speed mode).
    torque_ref : Table
        Torque reference [N m] (torque mode).
    i_d_ref, i_q_ref : Table
        Current references [A] (current mode).
    load : Table
        Load torque ``T_L`` [N m] (free mechanics).
    speed : Table or None
        Imposed electrical speed [rad/s] (dynamometer); None: free mechanics.
    omega0, theta0 : float
        Initial electrical speed [rad/s] (ignored when ``speed`` is imposed) and angle [rad].
    events : tuple
        Timed events of the profile (e.g. estimator error injections).
    """

    name: str
    description: str
    drive: str
    duration: float
    mode: str
    speed_ref: Table = field(default_factory=lambda: Table.constant(0.0))
    torque_ref: Table = field(default_factory=lambda: Table.constant(0.0))
    i_d_ref: Table = field(default_factory=lambda: Table.constant(0.0))
    i_q_ref: Table = field(default_factory=lambda: Table.constant(0.0))
    load: Table = field(default_factory=lambda: Table.constant(0.0))
    speed: Table | None = None
    omega0: float = 0.0
    theta0: float = 0.0
    events: tuple[Event, ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("current", "torque", "speed"):
            raise ConfigError(f"Profile.mode must be 'current', 'torque' or 'speed', got {self.mode!r}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"Profile.duration must be > 0 [s], got {self.duration!r}")

    @property
    def initial_speed(self) -> float:
        """Electrical speed at ``t = 0`` [rad/s]."""
        return float(self.speed(0.0)) if self.speed is not None else self.omega0


def _andersson2018_reversal() -> Profile:
    """Paper 001 Fig. 5 as run on its test bench: the dynamometer imposes the speed and the
    drive under test is torque controlled. "In the first half, both rotational speed and
    torque are positive, whereas in the second half the speed is reversed while the torque
    remains positive [...] The speed reversal appears during no load" (001 Section V).
    Levels and timing are chosen (the paper shows the profile only as a figure)."""
    n_p = drive_parameters("andersson2018").motor.n_p
    w = rpm_to_omega(1000.0, n_p)
    return Profile(
        name="andersson2018-reversal",
        description=(
            "paper 001 Fig. 5 (chosen timing): speed imposed 1000 rpm, torque 0 -> 32.5 Nm (0.5 pu) "
            "at 0.5 s and back at 1.5 s, no-load reversal 1000 -> -1000 rpm ramped over 2-3 s, "
            "torque 32.5 Nm again (generating) over 3.5-4.5 s"
        ),
        drive="andersson2018",
        duration=5.0,
        mode="torque",
        torque_ref=Table.steps(0.0, [(0.5, 32.5), (1.5, 0.0), (3.5, 32.5), (4.5, 0.0)]),
        speed=Table((0.0, 2.0, 3.0), (w, w, -w)),
    )


def _andersson2018_torque_step() -> Profile:
    n_p = drive_parameters("andersson2018").motor.n_p
    return Profile(
        name="andersson2018-torque-step",
        description="paper 001 Figs. 13-17: torque step no load -> 65 Nm (rated) at 0.1 s, 1000 rpm imposed",
        drive="andersson2018",
        duration=0.4,
        mode="torque",
        torque_ref=Table.steps(0.0, [(0.1, 65.0)]),
        speed=Table.constant(rpm_to_omega(1000.0, n_p)),
    )


def _andersson2018_steady(rpm: float) -> Profile:
    n_p = drive_parameters("andersson2018").motor.n_p
    return Profile(
        name=f"andersson2018-noload-{int(rpm)}rpm",
        description=f"paper 001 Fig. 8 point: no-load steady state at {rpm:g} rpm imposed (chosen: 0.5 s)",
        drive="andersson2018",
        duration=0.5,
        mode="torque",
        speed=Table.constant(rpm_to_omega(rpm, n_p)),
    )


def _eull2020_torque_step() -> Profile:
    n_p = drive_parameters("eull2020").motor.n_p
    return Profile(
        name="eull2020-torque-step",
        description="paper 000 Fig. 5: i_q 0 -> 10 A at 2.5 ms, i_d = 0, 1400 rpm imposed (chosen: 20 ms)",
        drive="eull2020",
        duration=20e-3,
        mode="current",
        i_q_ref=Table.steps(0.0, [(2.5e-3, 10.0)]),
        speed=Table.constant(rpm_to_omega(1400.0, n_p)),
    )


def _eull2020_speed_step() -> Profile:
    n_p = drive_parameters("eull2020").motor.n_p
    return Profile(
        name="eull2020-speed-step",
        description="paper 000 Fig. 7: speed control, 600 -> 800 rpm at 5 ms, no load (chosen length 60 ms)",
        drive="eull2020",
        duration=60e-3,
        mode="speed",
        speed_ref=Table.steps(rpm_to_omega(600.0, n_p), [(5e-3, rpm_to_omega(800.0, n_p))]),
        omega0=rpm_to_omega(600.0, n_p),
    )


def _eull2020_low_speed() -> Profile:
    n_p = drive_parameters("eull2020").motor.n_p
    return Profile(
        name="eull2020-low-speed",
        description="paper 000 Fig. 6: i_q = 10 A, i_d = 0 at 20 rpm imposed (0.6 s, one electrical period)",
        drive="eull2020",
        duration=0.6,
        mode="current",
        i_q_ref=Table.constant(10.0),
        speed=Table.constant(rpm_to_omega(20.0, n_p)),
    )


def _preindl2020_speed() -> Profile:
    d = drive_parameters("preindl2020")
    W = d.rated.omega(d.motor.n_p)
    T_r = d.rated.torque
    return Profile(
        name="preindl2020-speed",
        description=(
            "paper 002 Fig. 5: speed steps -0.6 pu at 10 ms, +1.2 pu at 100 ms, -0.6 pu to standstill "
            "at 400 ms; load +0.75 pu at 200 ms, -1.5 pu at 250 ms, +0.75 pu at 300 ms "
            "(1 pu = 1800 rpm, 29.7 Nm)"
        ),
        drive="preindl2020",
        duration=0.5,
        mode="speed",
        speed_ref=Table.steps(0.0, [(10e-3, -0.6 * W), (100e-3, 0.6 * W), (400e-3, 0.0)]),
        load=Table.steps(0.0, [(200e-3, 0.75 * T_r), (250e-3, -0.75 * T_r), (300e-3, 0.0)]),
    )


def _preindl2020_convergence() -> Profile:
    d = drive_parameters("preindl2020")
    W = d.rated.omega(d.motor.n_p)
    return Profile(
        name="preindl2020-convergence",
        description=(
            "paper 002 Fig. 6: speed control at 0.5 pu (chosen), no load; estimator set to a 10 % position "
            "error (0.1 pi rad, 10 % of the normalized angle theta/pi) at 1 ms, a 10 % speed error "
            "(0.1 pu) at 2 ms, both at 3 ms"
        ),
        drive="preindl2020",
        duration=4e-3,
        mode="speed",
        speed_ref=Table.constant(0.5 * W),
        omega0=0.5 * W,
        events=(
            EstimateOffset(1e-3, d_theta=0.1 * math.pi),
            EstimateOffset(2e-3, d_omega=0.1 * W),
            EstimateOffset(3e-3, d_theta=0.1 * math.pi, d_omega=0.1 * W),
        ),
    )


def _preindl2020_triangle() -> Profile:
    d = drive_parameters("preindl2020")
    W = d.rated.omega(d.motor.n_p)
    return Profile(
        name="preindl2020-triangle",
        description=(
            "paper 002 Fig. 7: zero-mean 1 kHz triangular speed +-0.1 pu imposed at standstill, "
            "speed control at 0 (chosen length 5 ms)"
        ),
        drive="preindl2020",
        duration=5e-3,
        mode="speed",
        speed=Table.triangle(0.1 * W, 1.0e3, 5e-3),
    )


def _preindl2020_standstill() -> Profile:
    return Profile(
        name="preindl2020-standstill",
        description="paper 002 Figs. 8-9: speed control at standstill with HF injection, no load (50 ms)",
        drive="preindl2020",
        duration=50e-3,
        mode="speed",
    )


#: name -> factory of the profile.
PROFILES: dict[str, Callable[[], Profile]] = {
    "andersson2018-reversal": _andersson2018_reversal,
    "andersson2018-torque-step": _andersson2018_torque_step,
    "andersson2018-noload-1000rpm": lambda: _andersson2018_steady(1000.0),
    "eull2020-torque-step": _eull2020_torque_step,
    "eull2020-speed-step": _eull2020_speed_step,
    "eull2020-low-speed": _eull2020_low_speed,
    "preindl2020-speed": _preindl2020_speed,
    "preindl2020-convergence": _preindl2020_convergence,
    "preindl2020-triangle": _preindl2020_triangle,
    "preindl2020-standstill": _preindl2020_standstill,
}


def available_profiles() -> list[str]:
    """Names of the registered profiles."""
    return sorted(PROFILES)


def get_profile(name: str) -> Profile:
    """The named profile; an unknown name raises :class:`ConfigError` listing the known ones."""
    factory = PROFILES.get(name)
    if factory is None:
        raise ConfigError(f"unknown profile {name!r}; known: {available_profiles()}")
    return factory()

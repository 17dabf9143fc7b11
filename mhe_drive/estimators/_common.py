r"""What more than one estimator uses: option checks, the solver settings, the inverter model,
the one-sensor observers' offset compensation, the sensor readings and the measured currents
in alpha-beta.

Suffixes: ``_ab`` stationary alpha-beta frame, ``_abc`` phase quantities (see
:mod:`mhe_drive.signals`); angles electrical [rad], speeds electrical [rad/s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np

import solvers
from formulations.virtual_flux import PHASES
from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError, MheDriveError, ParameterError
from mhe_drive.estimators.base import Measurement
from mhe_drive.signals import clarke, inverter_error_ab

T = TypeVar("T")

#: The keys an estimator's ``solver_settings`` option takes: the fields of
#: :class:`solvers.SolverSettings`.
SOLVER_SETTINGS_KEYS = tuple(f.name for f in fields(solvers.SolverSettings))


# -- options -------------------------------------------------------------------------------


def config_from_options(who: str, config_cls: type[T], options: Mapping[str, Any]) -> T:
    """``config_cls(**options)`` for an estimator configured by a frozen dataclass.

    An option that is not a field of ``config_cls`` raises
    :class:`~mhe_drive.errors.ConfigError` naming it and the allowed ones; the dataclass
    checks the values.
    """
    allowed = sorted(f.name for f in fields(config_cls))  # type: ignore[arg-type]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"unknown option {unknown[0]!r} for estimator {who!r}; allowed: {allowed}")
    return config_cls(**options)


def check_options(options: dict[str, Any], allowed: dict[str, tuple[Any, str]], who: str) -> dict[str, Any]:
    """Defaults filled in from a table ``name -> (default, description)``; an unknown option
    raises :class:`ConfigError` naming the allowed ones."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(f"{who}: unknown option {unknown[0]!r}; allowed: {sorted(allowed)}")
    return {key: options.get(key, default) for key, (default, _) in allowed.items()}


def check_number(
    who: str, key: str, value: Any, *, low: float, high: float = math.inf, strict: bool = False
) -> float:
    """A real number in ``[low, high]`` (``(low, high]`` when ``strict``), else :class:`ConfigError`."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > low if strict else value >= low) and value <= high
    if not ok:
        side = "(" if strict else "["
        raise ConfigError(f"{who}: {key} = {value!r}: expected a number in {side}{low}, {high}]")
    return float(value)


def check_choice(prefix: str, key: str, value: Any, allowed: Any) -> None:
    """:class:`ConfigError` ``"<prefix><key> = <value>: allowed values are [...]"`` unless
    ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ConfigError(f"{prefix}{key} = {value!r}: allowed values are {list(allowed)}")


def check_phase(who: str, value: Any) -> int | None:
    """The phase index of ``"a"``, ``"b"`` or ``"c"`` (``None`` stays ``None``)."""
    if value is None:
        return None
    if value not in PHASES:
        raise ConfigError(f"{who}: phase = {value!r}: allowed values are {list(PHASES)} or None")
    return PHASES[value]


def check_motor_and_Ts(who: str, motor: Any, Ts: Any, *, error: type[MheDriveError] = ConfigError) -> float:
    """``Ts`` as a float after checking that ``motor`` is :class:`MotorParameters` and ``Ts`` a
    finite number > 0 [s]; otherwise ``error`` with a message that starts with ``who``."""
    if not isinstance(motor, MotorParameters):
        raise error(f"{who}: motor must be MotorParameters, got {type(motor).__name__}")
    if isinstance(Ts, bool) or not isinstance(Ts, int | float) or not (math.isfinite(Ts) and Ts > 0):
        raise error(f"{who}: Ts = {Ts!r}: expected a finite number > 0 [s]")
    return float(Ts)


def check_motor(who: str, motor: Any, Ts: Any) -> float:
    """:func:`check_motor_and_Ts`, and ``Ts <= 1`` s."""
    return check_number(who, "Ts", check_motor_and_Ts(who, motor, Ts), low=0.0, high=1.0, strict=True)


# -- the QP layer ----------------------------------------------------------------------------


def solver_settings(
    prefix: str, given: Mapping[str, Any] | None, defaults: Mapping[str, Any]
) -> solvers.SolverSettings:
    """The :class:`solvers.SolverSettings` of an estimator's QP backend.

    ``given`` (the estimator's ``solver_settings`` option, keys :data:`SOLVER_SETTINGS_KEYS`)
    overrides the estimator's ``defaults`` key by key (``options`` as a whole). A key that is
    not a field or a value the settings refuse raises :class:`ConfigError` naming it, its
    message starting with ``prefix``.
    """
    if given is None:
        given = {}
    if not isinstance(given, Mapping):
        raise ConfigError(
            f"{prefix}solver_settings = {given!r}: expected a mapping with keys from"
            f" {list(SOLVER_SETTINGS_KEYS)}"
        )
    unknown = sorted(set(given) - set(SOLVER_SETTINGS_KEYS))
    if unknown:
        raise ConfigError(
            f"{prefix}unknown solver_settings key {unknown[0]!r}; allowed: {list(SOLVER_SETTINGS_KEYS)}"
        )
    try:
        return solvers.SolverSettings(**{**defaults, **given})
    except solvers.InvalidSettingsError as exc:
        raise ConfigError(f"{prefix}solver_settings: {exc}") from exc


def make_qp_solver(prefix: str, solver: str, settings: solvers.SolverSettings) -> solvers.BaseSolver:
    """A persistent solver of backend ``solver``; a backend option in ``settings.options`` that it
    does not know raises :class:`ConfigError` (message starting with ``prefix``)."""
    try:
        return solvers.make_solver(solver, settings)
    except solvers.InvalidSettingsError as exc:
        raise ConfigError(f"{prefix}solver_settings: {exc}") from exc


# -- the inverter ----------------------------------------------------------------------------


@dataclass(frozen=True)
class InverterModel:
    """The inverter's average voltage error as an estimator models it (docs/models.md).

    Per phase ``-dv sat(i_s / i_band)`` [V] with ``dv = (T_i / T_sw) V_dc + V_on`` (dead
    time and on-state drop), in alpha-beta through the Clarke transform (the zero sequence
    drops out): :func:`mhe_drive.signals.inverter_error_ab`. ``dv = 0`` models an ideal inverter.
    """

    dv: float = 0.0
    i_band: float = 0.1

    def error_ab(self, i_ab: np.ndarray) -> np.ndarray:
        """Average alpha-beta voltage error for the currents ``i_ab`` [A] -> [V]."""
        if self.dv == 0.0:
            return np.zeros(2)
        return np.array(inverter_error_ab(float(i_ab[0]), float(i_ab[1]), self.dv, self.i_band))


def check_inverter(who: str, o: Mapping[str, Any]) -> InverterModel:
    """The :class:`InverterModel` of the options ``inverter_dv`` [V] (>= 0) and
    ``inverter_band`` [A] (> 0)."""
    dv = check_number(who, "inverter_dv", o["inverter_dv"], low=0.0)
    band = check_number(who, "inverter_band", o["inverter_band"], low=0.0, strict=True)
    return InverterModel(dv=dv, i_band=band)


# -- the offset compensation of the one-sensor observers (paper 000) --------------------------


@dataclass(frozen=True)
class CompensatorGains:
    """Gains of the PI offset compensator ``u_comp = K_p e_dq + K_i int e_dq``.

    Attributes
    ----------
    K_p : float
        Proportional gain [V/A = ohm], >= 0.
    K_i : float
        Integral gain [V/(A s) = ohm/s], >= 0 (0 with ``K_p = 0`` disables compensation).
    """

    K_p: float
    K_i: float

    @classmethod
    def from_bandwidth(cls, L_sigma: float, f_c: float, zeta: float = 1.0) -> CompensatorGains:
        """``K_p = 4 zeta L_Sigma w_c``, ``K_i = 2 L_Sigma w_c^2`` with ``w_c = 2 pi f_c``: the
        loop's poles at ``w_c`` at standstill (:mod:`mhe_drive.estimators.virtual_flux`);
        ``L_sigma`` [H], ``f_c`` [Hz] (0: no compensation), ``zeta`` [-]."""
        w_c = 2.0 * math.pi * f_c
        return cls(K_p=4.0 * zeta * L_sigma * w_c, K_i=2.0 * L_sigma * w_c**2)


class OffsetCompensator:
    """PI offset compensation on the measured phase's error (000 section III-D).

    ``e_dq = c_s(theta) e`` [A], ``u_comp = K_p e_dq + K_i sum_k Ts e_dq`` [V].
    """

    def __init__(self, gains: CompensatorGains, Ts: float) -> None:
        self.gains = gains
        self.Ts = Ts
        self.integral = np.zeros(2)
        self.u_comp = np.zeros(2)

    def reset(self) -> None:
        self.integral = np.zeros(2)
        self.u_comp = np.zeros(2)

    def update(self, e: float, c_s: np.ndarray) -> np.ndarray:
        """Take the error ``e`` [A] of the phase with output row ``c_s``; return ``u_comp`` [V]."""
        e_dq = c_s * e
        self.integral = self.integral + self.Ts * e_dq
        self.u_comp = self.gains.K_p * e_dq + self.gains.K_i * self.integral
        return self.u_comp


# -- the sensors -----------------------------------------------------------------------------


def clarke_currents(i_abc: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(i_ab, valid)`` from phase currents with NaN for unsensed phases (:func:`~mhe_drive.signals.clarke`).

    Two sensed phases are completed by ``i_a + i_b + i_c = 0``; fewer give ``valid = False``
    (and ``i_ab = 0``).
    """
    a, b, c = float(i_abc[0]), float(i_abc[1]), float(i_abc[2])
    na, nb, nc = math.isnan(a), math.isnan(b), math.isnan(c)
    if na + nb + nc > 1:
        return np.zeros(2), False
    if na:
        a = -b - c
    elif nb:
        b = -a - c
    elif nc:
        c = -a - b
    return np.array(clarke(a, b, c)), True


def sensed_phase(meas: Measurement, phase: int | None) -> int | None:
    """The phase an observer uses at this sample: ``phase`` if fixed, else the lowest sensed one.

    A fixed phase whose reading is NaN is an error (the configuration does not match the
    drive); with no sensed phase at all the answer is ``None``.
    """
    if phase is not None:
        if math.isnan(float(meas.i_abc[phase])):
            raise ParameterError(
                f"phase {'abc'[phase]!r} was configured but its current sensor reads NaN at sample {meas.k}"
            )
        return phase
    sensed = np.flatnonzero(meas.sensed)
    return int(sensed[0]) if sensed.size else None


def position(meas: Measurement, who: str) -> tuple[float, float]:
    """``(theta, omega)`` of the position sensor; NaN is an error (the observer needs the sensor)."""
    if not (math.isfinite(meas.theta) and math.isfinite(meas.omega)):
        raise ParameterError(f"{who} needs the position sensor: theta/omega is NaN at sample {meas.k}")
    return float(meas.theta), float(meas.omega)


# -- sanity of the readings of the position estimators ---------------------------------------------


def short_circuit_current(motor: MotorParameters) -> float:
    """``psi_f / min(L_d, L_q)`` [A]: the largest current the magnet alone drives through the
    machine, the current scale against which a reading is judged absurd."""
    return motor.psi_f / min(motor.L_d, motor.L_q)


def currents_absurd(i_ab: np.ndarray, limit: float) -> bool:
    """Whether an alpha-beta current reading [A] is non-finite or beyond ``limit`` [A]."""
    a, b = float(i_ab[0]), float(i_ab[1])
    return not (abs(a) <= limit and abs(b) <= limit)


def check_phase_count(who: str, meas: Measurement, at_least: int = 2) -> None:
    """:class:`ConfigError` unless at least ``at_least`` phase currents are sensed at ``meas``
    (an estimator that needs them refuses a drive or log without them)."""
    n = int(np.count_nonzero(meas.sensed))
    if n < at_least:
        raise ConfigError(
            f"{who} needs at least {at_least} sensed phase currents; the first sample has {n}"
        )


# -- the one-sensor observers' health: sensor configuration, input checks, lock --------------


def one_phase_sensors(meas: Measurement, phase: int | None, who: str) -> None:
    """Check the first sample of a one-phase observer against its sensors.

    :class:`ConfigError` (one line naming ``who``) when the position sensor reads NaN
    (``theta``/``omega``: the observer needs the encoder) or no phase current is sensed (the
    configured ``phase``, or any phase when ``phase`` is None).
    """
    if not (math.isfinite(meas.theta) and math.isfinite(meas.omega)):
        raise ConfigError(f"{who} needs the encoder angle and speed: theta/omega is NaN at sample {meas.k}")
    if phase is not None and math.isnan(float(meas.i_abc[phase])):
        raise ConfigError(f"{who}: phase {'abc'[phase]!r} was configured but its current sensor reads NaN")
    if phase is None and not np.any(meas.sensed):
        raise ConfigError(f"{who} needs one phase current sensor; no phase is sensed")


def absurd_current(value: float, i_scale: float) -> bool:
    """A sensed current [A] that is not finite or beyond ``100 i_scale`` (no motor carries it)."""
    return not (math.isfinite(value) and abs(value) <= 100.0 * i_scale)


class ResidualLock:
    """Lock status of a current observer from its measured-phase residuals ``e`` [A].

    ``m_k = m_{k-1} + (e_k^2 - m_{k-1}) / n`` (the mean square over about ``n`` samples);
    locked when ``m_k <= tol^2`` and at least ``n`` residuals were taken since :meth:`reset`.
    """

    def __init__(self, tol: float, n: int = 16) -> None:
        self.tol2 = tol * tol
        self.n = n
        self.reset()

    def reset(self) -> None:
        self.mean_square = 0.0
        self.count = 0

    def update(self, e: float) -> bool:
        """Take the residual ``e`` of one sample; return the lock status."""
        self.count += 1
        self.mean_square += (e * e - self.mean_square) / min(self.count, self.n)
        return self.locked

    @property
    def locked(self) -> bool:
        return self.count >= self.n and self.mean_square <= self.tol2

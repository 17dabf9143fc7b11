"""The table of estimators, by the names the CLI and experiment files use.

Each :class:`EstimatorEntry` points to a factory ``make_estimator(motor, Ts, **options) ->
Estimator`` in its own module (imported lazily) and says what the estimator needs. A factory
validates its options and raises :class:`~mhe_drive.errors.ConfigError` naming an unknown
option and the allowed ones.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from mhe_drive.drive.parameters import InverterParameters, MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator


@dataclass(frozen=True)
class EstimatorEntry:
    """One estimator of the table.

    Attributes
    ----------
    module : str
        Module that holds the factory (imported on first use).
    factory : str
        Name of the factory ``(motor, Ts, **options) -> Estimator`` in ``module``.
    description : str
        One line for listings.
    config : str
        Name in ``module`` of what defines the options: a frozen config dataclass (its
        fields and their defaults) or an ``OPTIONS`` table ``name -> (default, description)``.
    takes_solver : bool
        The estimator solves QPs and takes the options ``solver`` (a backend name of
        :func:`solvers.available_solvers`) and ``solver_settings``.
    needs_position : bool
        The estimator needs the position sensor (``theta``, ``omega`` of every measurement).
    compensation : str or None
        The option that takes the inverter's average voltage error per phase
        ``dv = (T_i / T_sw) V_dc + V_on`` [V] (:func:`inverter_options`); None: the estimator
        models no inverter.
    compensation_band : float or None
        The band of that compensation, ``compensation_band psi_f / L_d`` [A] as the option
        ``inverter_band`` (:func:`inverter_options`); None: the estimator has no band option
        or its own default serves.
    """

    module: str
    factory: str
    description: str
    config: str
    takes_solver: bool = False
    needs_position: bool = False
    compensation: str | None = "inverter_dv"
    compensation_band: float | None = None

    def load(self) -> ModuleType:
        """The estimator's module, imported."""
        return importlib.import_module(self.module)

    def make(self) -> Callable[..., Estimator]:
        """The factory, imported."""
        factory: Callable[..., Estimator] = getattr(self.load(), self.factory)
        return factory

    def options(self) -> dict[str, Any]:
        """Option name -> default, read from the module's config dataclass or ``OPTIONS``
        table now (a default ``None`` means "derived from the motor" or "none")."""
        spec = getattr(self.load(), self.config)
        if dataclasses.is_dataclass(spec):
            return {f.name: _field_default(f) for f in dataclasses.fields(spec)}
        return {name: default for name, (default, _) in spec.items()}


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise ConfigError(f"estimator option {f.name!r} has no default")


ESTIMATORS: dict[str, EstimatorEntry] = {
    "mhe": EstimatorEntry(
        "mhe_drive.estimators.mhe",
        "make_estimator",
        "constrained active-flux MHE with Luenberger feedback and Q-PLL (paper 001)",
        config="MHEConfig",
        takes_solver=True,
        compensation_band=0.03,
    ),
    "af-observer": EstimatorEntry(
        "mhe_drive.estimators.af_observer",
        "make_estimator",
        "active-flux observer with Q-PLL, the MHE's benchmark (paper 001 eq. 24)",
        config="AFObserverConfig",
        compensation_band=0.1,
    ),
    "virtual-flux": EstimatorEntry(
        "mhe_drive.estimators.virtual_flux",
        "make_estimator",
        "one-phase-current-sensor virtual-flux observer with rho term and PI compensation (paper 000)",
        config="OPTIONS",
        takes_solver=True,
        needs_position=True,
    ),
    "linear-observer": EstimatorEntry(
        "mhe_drive.estimators.linear_observer",
        "make_estimator",
        "linear Luenberger current observer with one current sensor (paper 000 baseline)",
        config="OPTIONS",
        needs_position=True,
    ),
    "direct": EstimatorEntry(
        "mhe_drive.estimators.direct",
        "make_estimator",
        "direct position/speed estimation by Newton with selective, FIR and dual-PLL filters (paper 002)",
        config="DirectEstimatorConfig",
        takes_solver=True,
        compensation="inverter_drop",
        compensation_band=0.03,
    ),
}


def estimator_entry(name: str) -> EstimatorEntry:
    """The entry of estimator ``name``; :class:`ConfigError` naming the allowed ones otherwise."""
    entry = ESTIMATORS.get(name)
    if entry is None:
        raise ConfigError(f"unknown estimator {name!r}; allowed: {sorted(ESTIMATORS)}")
    return entry


def available_estimators() -> list[str]:
    """Names whose modules import here."""
    names = []
    for name, entry in ESTIMATORS.items():
        try:
            entry.load()
        except ImportError:
            continue
        names.append(name)
    return names


def inverter_options(
    name: str, motor: MotorParameters, inverter: InverterParameters | None
) -> dict[str, Any]:
    """The options of estimator ``name`` that compensate ``inverter``'s average voltage error
    ``dv = (T_i / T_sw) V_dc + V_on`` [V] on ``motor`` (docs/defaults.md): ``{option: dv}``, and
    ``inverter_band = compensation_band psi_f / L_d`` [A] where the entry gives a band; empty
    for no inverter data, an ideal inverter or an estimator that models none."""
    entry = estimator_entry(name)
    if inverter is None or entry.compensation is None or inverter.dv == 0.0:
        return {}
    options: dict[str, Any] = {entry.compensation: float(inverter.dv)}
    if entry.compensation_band is not None:
        options["inverter_band"] = entry.compensation_band * motor.psi_f / motor.L_d
    return options


def make_estimator(name: str, motor: MotorParameters, Ts: float, **options: Any) -> Estimator:
    """Build estimator ``name`` for ``motor`` sampled every ``Ts`` seconds."""
    return estimator_entry(name).make()(motor, Ts, **options)

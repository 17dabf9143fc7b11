"""Optimization-based state estimation for PMSM drives: the user-facing names in one place.

Run an estimator on a recorded log::

    import mhe_drive as md

    log = md.read_log("examples/sample_log.csv")
    motor = md.load_motor("examples/motor.toml")
    estimator = md.make_estimator("mhe", motor, log.Ts)
    theta_hat = [estimator.step(meas).theta for meas in md.measurements(log)]

Simulate a drive with an estimator in the loop and write the run as a log::

    drive = md.drive_parameters("andersson2018")
    estimator = md.make_estimator("af-observer", drive.motor, drive.Ts)
    result = md.simulate(drive, md.get_profile("andersson2018-torque-step"), duration=0.1,
                         estimator=estimator, feedback=md.Feedback.SENSORLESS)
    result.to_log("run.csv")

The names are imported on first use (``import mhe_drive`` loads neither numba nor the
solvers); ``mhe_drive.__version__`` is the installed distribution's version (the one in
``pyproject.toml``). The layers below are :mod:`formulations` (each estimator's problem) and
:mod:`solvers` (the canonical QP and its backends).
"""

from __future__ import annotations

import sys
import types

TYPE_CHECKING = False  # not typing's: importing typing would double the import time
if TYPE_CHECKING:  # the static view of the lazy names below, for type checkers and IDEs
    from typing import Any

    from mhe_drive.drive.events import EstimateOffset, Feedback, FeedbackSwitch, SensorLoss
    from mhe_drive.drive.parameters import DriveParameters, MotorParameters
    from mhe_drive.drive.profiles import Profile, Table, available_profiles, get_profile, rpm_to_omega
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.errors import ConfigError, LogFormatError, MheDriveError, ParameterError
    from mhe_drive.estimators.base import Estimate, Estimator, Measurement
    from mhe_drive.estimators.registry import (
        ESTIMATORS,
        EstimatorEntry,
        available_estimators,
        estimator_entry,
        inverter_options,
        make_estimator,
    )
    from mhe_drive.experiments.catalog import experiment_files
    from mhe_drive.experiments.config import ExperimentConfig, load_experiment
    from mhe_drive.experiments.motor_file import load_inverter, load_motor
    from mhe_drive.experiments.offline import OfflineRun, estimate_log, write_estimates
    from mhe_drive.experiments.runner import run_experiment
    from mhe_drive.logs import RecordedLog, measurements, read_log, read_truth, write_log
    from mhe_drive.simulate import simulate
    from mhe_drive.simulation_result import EstimatorTrace, SimulationResult

#: public name -> the module that defines it
_EXPORTS: dict[str, str] = {
    # drive: parameters, named sets, profiles, feedback and events
    "DriveParameters": "mhe_drive.drive.parameters",
    "MotorParameters": "mhe_drive.drive.parameters",
    "drive_parameters": "mhe_drive.drive.sets",
    "Profile": "mhe_drive.drive.profiles",
    "Table": "mhe_drive.drive.profiles",
    "available_profiles": "mhe_drive.drive.profiles",
    "get_profile": "mhe_drive.drive.profiles",
    "rpm_to_omega": "mhe_drive.drive.profiles",
    "Feedback": "mhe_drive.drive.events",
    "SensorLoss": "mhe_drive.drive.events",
    "FeedbackSwitch": "mhe_drive.drive.events",
    "EstimateOffset": "mhe_drive.drive.events",
    # estimators: the protocol and the registry
    "Measurement": "mhe_drive.estimators.base",
    "Estimate": "mhe_drive.estimators.base",
    "Estimator": "mhe_drive.estimators.base",
    "ESTIMATORS": "mhe_drive.estimators.registry",
    "EstimatorEntry": "mhe_drive.estimators.registry",
    "available_estimators": "mhe_drive.estimators.registry",
    "estimator_entry": "mhe_drive.estimators.registry",
    "make_estimator": "mhe_drive.estimators.registry",
    "inverter_options": "mhe_drive.estimators.registry",
    # simulation
    "simulate": "mhe_drive.simulate",
    "SimulationResult": "mhe_drive.simulation_result",
    "EstimatorTrace": "mhe_drive.simulation_result",
    # recorded logs
    "RecordedLog": "mhe_drive.logs",
    "read_log": "mhe_drive.logs",
    "write_log": "mhe_drive.logs",
    "read_truth": "mhe_drive.logs",
    "measurements": "mhe_drive.logs",
    # experiments and offline estimation
    "load_motor": "mhe_drive.experiments.motor_file",
    "load_inverter": "mhe_drive.experiments.motor_file",
    "load_experiment": "mhe_drive.experiments.config",
    "ExperimentConfig": "mhe_drive.experiments.config",
    "run_experiment": "mhe_drive.experiments.runner",
    "experiment_files": "mhe_drive.experiments.catalog",
    "estimate_log": "mhe_drive.experiments.offline",
    "write_estimates": "mhe_drive.experiments.offline",
    "OfflineRun": "mhe_drive.experiments.offline",
    # errors
    "MheDriveError": "mhe_drive.errors",
    "ConfigError": "mhe_drive.errors",
    "LogFormatError": "mhe_drive.errors",
    "ParameterError": "mhe_drive.errors",
}

__all__ = [
    "ConfigError",
    "DriveParameters",
    "ESTIMATORS",
    "Estimate",
    "EstimateOffset",
    "Estimator",
    "EstimatorEntry",
    "EstimatorTrace",
    "ExperimentConfig",
    "Feedback",
    "FeedbackSwitch",
    "LogFormatError",
    "Measurement",
    "MheDriveError",
    "MotorParameters",
    "OfflineRun",
    "ParameterError",
    "Profile",
    "RecordedLog",
    "SensorLoss",
    "SimulationResult",
    "Table",
    "__version__",
    "available_estimators",
    "available_profiles",
    "drive_parameters",
    "estimate_log",
    "estimator_entry",
    "experiment_files",
    "get_profile",
    "inverter_options",
    "load_experiment",
    "load_inverter",
    "load_motor",
    "make_estimator",
    "measurements",
    "read_log",
    "read_truth",
    "rpm_to_omega",
    "run_experiment",
    "simulate",
    "write_estimates",
    "write_log",
]


def _version() -> str:
    """The installed distribution's version (``pyproject.toml``), ``0+unknown`` when not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mhe-drive")
    except PackageNotFoundError:
        return "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        value = _version()
    elif name in _EXPORTS:
        __import__(_EXPORTS[name])
        value = getattr(sys.modules[_EXPORTS[name]], name)
    else:
        raise AttributeError(f"module 'mhe_drive' has no attribute {name!r}")
    globals()[name] = value  # looked up once
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS, "__version__"])


class _Package(types.ModuleType):
    """The package's module type: an exported function keeps its name when the submodule of
    the same name is imported (``mhe_drive.simulate`` is the function; the module stays
    importable by ``from mhe_drive.simulate import ...``)."""

    def __setattr__(self, name: str, value: Any) -> None:
        shadowing = isinstance(value, types.ModuleType) and value.__name__ == f"{__name__}.{name}"
        if shadowing and name in _EXPORTS:
            return  # the import system binding submodule ``name`` over the exported ``name``
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

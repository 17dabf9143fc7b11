"""The PMSM drive: parameters, plant, inverter, sensors, FOC and the papers' profiles.

Build a drive from a named parameter set and run a profile (see :mod:`mhe_drive.simulate`)::

    from mhe_drive.drive import drive_parameters, get_profile
    from mhe_drive.simulate import Feedback, simulate

    drive = drive_parameters("preindl2020")            # eull2020, andersson2018, preindl2020[-saturated]
    result = simulate(drive, get_profile("preindl2020-speed"), estimator=est, feedback=Feedback.SENSORLESS)

Modules: :mod:`~mhe_drive.drive.parameters` (frozen parameter dataclasses),
:mod:`~mhe_drive.drive.sets` (the named sets), :mod:`~mhe_drive.drive.profiles` (profiles and
their registry), :mod:`~mhe_drive.drive.events` (feedback sources and timed events),
:mod:`~mhe_drive.drive.magnetics`, :mod:`~mhe_drive.drive.plant`,
:mod:`~mhe_drive.drive.inverter`, :mod:`~mhe_drive.drive.pwm` (the switching inverter),
:mod:`~mhe_drive.drive.sensors`,
:mod:`~mhe_drive.drive.control` (the models), :mod:`~mhe_drive.drive.kernels` (their
compiled code). The names below are imported on first use, so importing
:mod:`mhe_drive.drive.parameters` alone does not load numba.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "DriveParameters": "mhe_drive.drive.parameters",
    "MotorParameters": "mhe_drive.drive.parameters",
    "MechanicalParameters": "mhe_drive.drive.parameters",
    "InverterParameters": "mhe_drive.drive.parameters",
    "SensorParameters": "mhe_drive.drive.parameters",
    "ControlParameters": "mhe_drive.drive.parameters",
    "RatedValues": "mhe_drive.drive.parameters",
    "SaturationParameters": "mhe_drive.drive.parameters",
    "DRIVES": "mhe_drive.drive.sets",
    "drive_parameters": "mhe_drive.drive.sets",
    "PROFILES": "mhe_drive.drive.profiles",
    "Profile": "mhe_drive.drive.profiles",
    "Table": "mhe_drive.drive.profiles",
    "available_profiles": "mhe_drive.drive.profiles",
    "get_profile": "mhe_drive.drive.profiles",
    "rpm_to_omega": "mhe_drive.drive.profiles",
    "Feedback": "mhe_drive.drive.events",
    "SensorLoss": "mhe_drive.drive.events",
    "FeedbackSwitch": "mhe_drive.drive.events",
    "EstimateOffset": "mhe_drive.drive.events",
    "FluxMap": "mhe_drive.drive.magnetics",
    "plant_response": "mhe_drive.drive.plant",
    "switching_response": "mhe_drive.drive.pwm",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mhe_drive.drive' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)

"""The table of estimators, by the names the CLI and experiment files use.

Each entry points to a factory ``make_estimator(motor, Ts, **options) -> Estimator`` in its
own module (imported lazily). A factory validates its options and raises
:class:`~mhe_drive.errors.ConfigError` naming an unknown option and the allowed ones.
"""

from __future__ import annotations

import importlib
from typing import Any

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator

#: name -> (module, factory, one-line description)
ESTIMATORS: dict[str, tuple[str, str, str]] = {
    "mhe": (
        "mhe_drive.estimators.mhe",
        "make_estimator",
        "constrained active-flux MHE with Luenberger feedback and Q-PLL (paper 001)",
    ),
    "af-observer": (
        "mhe_drive.estimators.af_observer",
        "make_estimator",
        "active-flux observer with Q-PLL, the MHE's benchmark (paper 001 eq. 24)",
    ),
    "virtual-flux": (
        "mhe_drive.estimators.virtual_flux",
        "make_estimator",
        "one-phase-current-sensor virtual-flux observer with rho term and PI compensation (paper 000)",
    ),
    "linear-observer": (
        "mhe_drive.estimators.linear_observer",
        "make_estimator",
        "linear Luenberger current observer with one current sensor (paper 000 baseline)",
    ),
    "direct": (
        "mhe_drive.estimators.direct",
        "make_estimator",
        "direct position/speed estimation by Newton with selective, FIR and dual-PLL filters (paper 002)",
    ),
}


def available_estimators() -> list[str]:
    """Names whose modules import here."""
    names = []
    for name, (module, _, _) in ESTIMATORS.items():
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        names.append(name)
    return names


def make_estimator(name: str, motor: MotorParameters, Ts: float, **options: Any) -> Estimator:
    """Build estimator ``name`` for ``motor`` sampled every ``Ts`` seconds."""
    entry = ESTIMATORS.get(name)
    if entry is None:
        raise ConfigError(f"unknown estimator {name!r}; allowed: {sorted(ESTIMATORS)}")
    module_name, factory_name, _ = entry
    module = importlib.import_module(module_name)
    factory = getattr(module, factory_name)
    return factory(motor, Ts, **options)

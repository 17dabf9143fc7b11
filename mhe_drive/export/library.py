r"""What an export is: the estimator's context and the C library written from it.

An exporter is a module ``mhe_drive.export.<name>`` with ``generate(estimator, ctx) ->
CLibrary``, listed in :data:`EXPORTERS` under the registry name of the estimator it writes.
It reads the tuned numbers from the estimator object the registry built (so the C code runs
on the numbers the Python step runs on) and writes each with its origin
(:meth:`ExportContext.origin`).

Every library has the same interface (:mod:`mhe_drive.export.cwriter`): ``<name>_inputs``
(phase currents, the two voltages, the position sensor), ``<name>_outputs`` (angle, speed,
currents, ``ok``, ``locked``), ``<name>_state``, and ``<name>_init(state*)``,
``<name>_reset(state*, theta0, omega0)``, ``<name>_step(state*, const inputs*, outputs*)``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError

#: the real type of an exported library: ``double`` or ``float`` (single precision, for an FPU
#: such as the Cortex-M4F's)
PRECISIONS = ("double", "float")

#: estimator name -> module of its exporter
EXPORTERS: dict[str, str] = {
    "af-observer": "mhe_drive.export.af_observer",
    "direct": "mhe_drive.export.direct",
    "mhe": "mhe_drive.export.mhe",
    "virtual-flux": "mhe_drive.export.virtual_flux",
}


@dataclass(frozen=True)
class ExportContext:
    """What an exporter needs besides the estimator object.

    Attributes
    ----------
    estimator : str
        Registry name (``"mhe"``, ``"af-observer"``, ...).
    motor : MotorParameters
        The nameplate the estimator was built from.
    Ts : float
        Sample period [s].
    options : mapping
        The options given (``--set``, the motor file's inverter data); the others are defaults.
    precision : str
        ``"double"`` or ``"float"``.
    rules : mapping
        Option -> the rule it was derived by, for options the caller derived rather than the
        user gave (the compensation of the motor file's ``[inverter]`` table).
    """

    estimator: str
    motor: MotorParameters
    Ts: float
    options: Mapping[str, Any] = field(default_factory=dict)
    precision: str = "double"
    rules: Mapping[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """File stem and symbol prefix of the library: ``mhed_`` and the estimator's name."""
        return "mhed_" + self.estimator.replace("-", "_")

    def origin(self, option: str, rule: str) -> str:
        """The comment of a tuned number: ``option`` as derived, as given, or its default ``rule``."""
        if option in self.rules:
            return f"{option} = {self.options[option]!r}: {self.rules[option]}"
        if option in self.options:
            return f"{option} = {self.options[option]!r} (given)"
        return f"{option}: default, {rule}"


@dataclass(frozen=True)
class CLibrary:
    """An exported C library: ``<name>.h`` and ``<name>.c``.

    Attributes
    ----------
    name : str
        File stem and symbol prefix.
    header, source : str
        The two files' text.
    precision : str
        The real type (``"double"`` or ``"float"``).
    """

    name: str
    header: str
    source: str
    precision: str

    def write(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<name>.h`` and ``<name>.c`` into ``out_dir`` (created); returns their paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        header, source = out / f"{self.name}.h", out / f"{self.name}.c"
        header.write_text(self.header)
        source.write_text(self.source)
        return header, source


def export_estimator(
    estimator: str,
    motor: MotorParameters,
    Ts: float,
    options: Mapping[str, Any] | None = None,
    precision: str = "double",
    rules: Mapping[str, str] | None = None,
) -> CLibrary:
    """The C library of ``estimator`` for ``motor`` at the sample period ``Ts`` [s] with
    ``options`` (validated by the estimator's own factory; ``rules`` says how those the caller
    derived were, :class:`ExportContext`); :class:`ConfigError` for an estimator without an
    exporter, a bad precision or an option the exporter does not write."""
    from mhe_drive.estimators.registry import ESTIMATORS, make_estimator

    if estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator {estimator!r}: allowed values are {sorted(EXPORTERS)}")
    if estimator not in EXPORTERS:
        raise ConfigError(f"--estimator {estimator!r}: no C export; exported are {sorted(EXPORTERS)}")
    if precision not in PRECISIONS:
        raise ConfigError(f"--precision {precision!r}: allowed values are {list(PRECISIONS)}")
    opts = dict(options or {})
    est = make_estimator(estimator, motor, Ts, **opts)
    ctx = ExportContext(estimator, motor, float(Ts), opts, precision, dict(rules or {}))
    module = importlib.import_module(EXPORTERS[estimator])
    library: CLibrary = module.generate(est, ctx)
    return library


def unsupported(ctx: ExportContext, name: str, value: Any, allowed: str) -> ConfigError:
    """The error of an option value the exporter does not write (``allowed`` says what it writes)."""
    return ConfigError(f"export of {ctx.estimator}: option {name} = {value!r} is not exported ({allowed})")


__all__ = ["EXPORTERS", "PRECISIONS", "CLibrary", "ExportContext", "export_estimator", "unsupported"]

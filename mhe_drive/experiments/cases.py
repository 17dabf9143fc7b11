"""What an experiment case is: its declared parameters and its result.

An experiment file (TOML) names a case kind (``kind = "paper001.horizon_sweep"``: prefix
``paper001``, whose module :data:`KIND_MODULES` names, and entry ``"horizon_sweep"`` of that
module's ``CASE_KINDS``), fixed parameters and sweep axes. The runner validates every
parameter against the kind's declaration *before anything runs*, expands the sweep into
cases, and calls ``kind.run(seed=..., **params)`` once per case and seed.

Metric names: wall-clock measurements (which differ from run to run) carry ``solve_time``,
``step_time``, ``overhead``, ``turnaround``, ``wall_time`` or ``load_average`` in their name (see
:func:`is_timing_metric`); every other metric is a deterministic function of the case's
parameters and seed.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from mhe_drive.errors import ConfigError

if TYPE_CHECKING:
    from mhe_drive.experiments.figures import FigureFunction, FigureInput

_KIND = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*")


@dataclass(frozen=True)
class Param:
    """Declaration of one case parameter.

    Attributes
    ----------
    types
        Accepted Python types (``bool`` is never accepted for ``int``/``float``; an ``int``
        is accepted where ``float`` is).
    default
        Value when the experiment file does not set it.
    choices
        Allowed values, or ``None`` for any value of the right type; may be a callable that
        returns them (e.g. the solvers installed here).
    low, high
        Inclusive numeric limits, or ``None``.
    doc
        One line, with the unit.
    """

    types: tuple[type, ...]
    default: Any
    doc: str
    choices: tuple[Any, ...] | Callable[[], tuple[Any, ...]] | None = None
    low: float | None = None
    high: float | None = None

    def allowed(self) -> tuple[Any, ...] | None:
        return self.choices() if callable(self.choices) else self.choices

    def check(self, key: str, value: Any) -> Any:
        """Return ``value`` (ints widened to float where float is expected) or raise ConfigError."""
        types = self.types
        ok_type = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok_type and float in types and isinstance(value, int) and not isinstance(value, bool):
            value, ok_type = float(value), True
        if not ok_type:
            names = " or ".join(t.__name__ for t in types)
            raise ConfigError(f"{key} = {value!r}: expected {names}")
        allowed = self.allowed()
        if allowed is not None and value not in allowed:
            raise ConfigError(f"{key} = {value!r}: allowed values are {list(allowed)}")
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not np.isfinite(value):
                raise ConfigError(f"{key} = {value!r}: must be finite")
            if self.low is not None and value < self.low:
                raise ConfigError(f"{key} = {value!r}: must be >= {self.low}")
            if self.high is not None and value > self.high:
                raise ConfigError(f"{key} = {value!r}: must be <= {self.high}")
        return value


@dataclass(frozen=True)
class CaseResult:
    """Outcome of one case: scalar metrics (one row each in the long table) and optional series.

    ``series`` are per-sample arrays (saved as NPZ on request, used by figures), all of one
    length, with ``t`` among them when present.
    """

    metrics: Mapping[str, float]
    series: Mapping[str, np.ndarray] = field(default_factory=dict)


TIMING_MARKERS = ("solve_time", "step_time", "overhead", "turnaround", "wall_time", "load_average")


def is_timing_metric(name: str) -> bool:
    """True for a wall-clock metric (its value changes from run to run)."""
    return any(marker in name for marker in TIMING_MARKERS)


@dataclass(frozen=True)
class CaseKind:
    """A named kind of case: the function that runs one, its declared parameters, its
    metrics and its figures.

    Attributes
    ----------
    run
        ``run(*, seed, **params) -> CaseResult``.
    parameters
        Declared parameters (name -> :class:`Param`).
    doc
        One paragraph shown by ``mhe-drive list``.
    check
        Optional cross-parameter check of a validated parameter set (e.g. that the estimator
        options are ones the estimator knows), called before anything runs; raises
        :class:`~mhe_drive.errors.ConfigError`. Must be cheap: no simulation.
    metrics
        Names of the metrics ``run`` returns, in table order, when known in advance (an
        experiment's ``metrics`` selection is then checked before anything runs).
    figures
        The kind's own figures (:data:`~mhe_drive.experiments.figures.FigureFunction`), drawn
        by the report of an experiment of this kind after the generic ones.
    report
        The kind's own report sections: each takes the same
        :class:`~mhe_drive.experiments.figures.FigureInput` as a figure function and returns
        Markdown lines, written after the generic results tables.
    """

    run: Callable[..., CaseResult]
    parameters: Mapping[str, Param]
    doc: str
    check: Callable[[Mapping[str, Any]], None] | None = None
    metrics: tuple[str, ...] = ()
    figures: tuple[FigureFunction, ...] = ()
    report: tuple[Callable[[FigureInput], list[str]], ...] = ()

    def validate(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Complete ``params`` with defaults and check each; unknown keys are errors."""
        unknown = sorted(set(params) - set(self.parameters))
        if unknown:
            raise ConfigError(f"unknown parameter {unknown[0]!r}; allowed: {sorted(self.parameters)}")
        out = {}
        for key, spec in self.parameters.items():
            out[key] = spec.check(key, params[key]) if key in params else spec.default
        if self.check is not None:
            self.check(out)
        return out


#: a kind's prefix -> the module whose ``CASE_KINDS`` holds its entries. The one place that
#: turns a kind string into a module. The names are data, imported by name when a kind is
#: looked up: the experiment layer does not import the paper packages that sit above it.
KIND_MODULES: dict[str, str] = {
    "simulation": "mhe_drive.experiments.simulation",
    "paper000": "mhe_drive.papers.p000",
    "paper001": "mhe_drive.papers.p001",
    "paper002": "mhe_drive.papers.p002",
    "generalization": "mhe_drive.experiments.generalization",
    "solvers": "mhe_drive.experiments.solver_comparison",
}


def _split(kind: str) -> tuple[str, str]:
    if not isinstance(kind, str) or not _KIND.fullmatch(kind):
        raise ConfigError(f"kind = {kind!r}: expected 'module.entry', e.g. 'paper001.horizon_sweep'")
    prefix, entry = kind.split(".")
    return prefix, entry


def kind_module(kind: str) -> str:
    """The name of the module that holds case kind ``kind`` (``"prefix.entry"``)."""
    prefix, _ = _split(kind)
    if prefix not in KIND_MODULES:
        raise ConfigError(
            f"kind = {kind!r}: no experiment module {prefix!r}; allowed: {sorted(KIND_MODULES)}"
        )
    return KIND_MODULES[prefix]


def _kinds_in(name: str) -> Mapping[str, CaseKind]:
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise  # the module exists but one of its own imports is missing
        raise ConfigError(f"experiment module {name!r} is not installed here") from exc
    kinds: Mapping[str, CaseKind] = getattr(module, "CASE_KINDS", {})
    return kinds


def case_kinds_of(prefix: str) -> Mapping[str, CaseKind]:
    """The ``CASE_KINDS`` (entry -> kind) of the module of ``prefix``, imported now."""
    if prefix not in KIND_MODULES:
        raise ConfigError(f"no experiment module {prefix!r}; allowed: {sorted(KIND_MODULES)}")
    return _kinds_in(KIND_MODULES[prefix])


def all_case_kinds() -> dict[str, CaseKind]:
    """Every case kind, ``"prefix.entry"`` -> kind, in :data:`KIND_MODULES` order."""
    return {
        f"{prefix}.{entry}": kind for prefix in KIND_MODULES for entry, kind in case_kinds_of(prefix).items()
    }


def find_case_kind(kind: str) -> CaseKind:
    """``"prefix.entry"`` -> the :class:`CaseKind` ``CASE_KINDS[entry]`` of the module of ``prefix``."""
    kinds = _kinds_in(kind_module(kind))
    prefix, entry = _split(kind)
    if entry not in kinds:
        raise ConfigError(f"kind = {kind!r}: allowed entries of {prefix!r} are {sorted(kinds)}")
    return kinds[entry]

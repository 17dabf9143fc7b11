"""Experiment files (TOML): loading, the quick form, sweep expansion and validation.

An experiment file has four tables::

    [experiment]
    name = "quickstart"              # letters, digits, '.', '_', '-'; names the results folder
    kind = "simulation.closed_loop"  # module.entry of CASE_KINDS (see mhe_drive.experiments.cases)
    description = "..."              # optional, one paragraph
    seeds = 3                        # int n (seeds 0..n-1) or a list of distinct ints >= 0
    metrics = ["theta_err_rms_deg"]  # optional: keep only these metrics in the table

    [parameters]                     # fixed keyword arguments of the kind's run()
    profile = "andersson2018.speed_ramp"

    [sweep]                          # axes -> lists of values, cartesian product, in file order
    estimator = ["af-observer", "mhe"]
    "estimator_options.N" = [1, 2]   # a dotted axis sets one key of a table parameter
    # solver = "all"                 # every allowed value of the parameter, as the kind
                                     # declares them when the file is read (e.g. every QP
                                     # backend installed here)

    [quick]                          # overrides of the quick form (mhe-drive run --quick)
    seeds = 1
    parameters = { duration = 0.05 }
    sweep = { "estimator_options.N" = [1] }

Quick-form rules: ``quick.seeds`` replaces ``seeds``; ``quick.parameters`` is merged over
``parameters`` (a key that is also a sweep axis fixes that axis: the axis is dropped);
``quick.sweep`` replaces the axes it names (an axis that is also a fixed parameter replaces
that parameter).

Everything is validated before anything runs: every case's parameters go through
:meth:`CaseKind.validate <mhe_drive.experiments.cases.CaseKind.validate>`; an error is a
:class:`~mhe_drive.errors.ConfigError` whose message names the key, the bad value and the
allowed values.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mhe_drive.errors import ConfigError, MheDriveError
from mhe_drive.experiments.cases import CaseKind, find_case_kind
from mhe_drive.limits import Limits, check_estimator, check_sweep
from solvers.errors import SolversError

#: columns of the long table that no parameter or sweep axis may be called
RESERVED_COLUMNS = ("case", "seed", "metric", "value")
TABLES = ("experiment", "parameters", "sweep", "quick")
EXPERIMENT_KEYS = ("name", "kind", "description", "seeds", "metrics")
QUICK_KEYS = ("seeds", "parameters", "sweep")
MAX_SEEDS = 100_000
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


@dataclass(frozen=True)
class Case:
    """One point of the sweep: validated parameters, a readable id and a stable file key.

    Attributes
    ----------
    index
        Position in the expansion order (file order of the axes, last axis fastest).
    case_id
        ``"axis=value,axis=value"`` (``"base"`` without a sweep): the table's ``case`` column.
    key
        Hash of the validated parameters: names the case's result files, so a resumed run
        recognises finished cases whatever their position.
    axes
        This case's value of every sweep axis.
    params
        The keyword arguments of ``run`` (defaults filled in).
    """

    index: int
    case_id: str
    key: str
    axes: Mapping[str, Any]
    params: Mapping[str, Any]


@dataclass(frozen=True)
class ExperimentConfig:
    """A loaded experiment file (in its full or quick form), not yet expanded."""

    name: str
    kind: str
    description: str
    seeds: tuple[int, ...]
    parameters: Mapping[str, Any]
    sweep: Mapping[str, tuple[Any, ...]]
    metrics: tuple[str, ...] = ()
    quick: bool = False
    source: str = field(default="", compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in a results folder; :meth:`from_dict` inverts it)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "description": self.description,
            "seeds": list(self.seeds),
            "parameters": dict(self.parameters),
            "sweep": {axis: list(values) for axis, values in self.sweep.items()},
            "metrics": list(self.metrics),
            "quick": self.quick,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "") -> ExperimentConfig:
        return cls(
            name=data["name"],
            kind=data["kind"],
            description=data["description"],
            seeds=tuple(data["seeds"]),
            parameters=dict(data["parameters"]),
            sweep={axis: tuple(values) for axis, values in data["sweep"].items()},
            metrics=tuple(data["metrics"]),
            quick=bool(data["quick"]),
            source=source,
        )

    def case_kind(self) -> CaseKind:
        return find_case_kind(self.kind)

    def expand(self, limits: Limits | None = None) -> list[Case]:
        """Every case of the sweep, validated (raises :class:`ConfigError`; :class:`LimitError`
        above the memory ``limits``, default :meth:`Limits.default <mhe_drive.limits.Limits.default>`)."""
        return expand_cases(self, limits)


def _type_name(value: Any) -> str:
    return type(value).__name__


def _expect_table(where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where} = {value!r}: expected a table, got {_type_name(value)}")
    return value


def _check_keys(where: str, table: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"unknown key {where}{key!r}; allowed: {list(allowed)}")


def _parse_seeds(where: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= MAX_SEEDS:
            raise ConfigError(f"{where} = {value!r}: an int number of seeds must be in 1..{MAX_SEEDS}")
        return tuple(range(value))
    if isinstance(value, list):
        if not value:
            raise ConfigError(f"{where} = []: give at least one seed")
        if len(value) > MAX_SEEDS:
            raise ConfigError(f"{where}: at most {MAX_SEEDS} seeds")
        for seed in value:
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
                raise ConfigError(f"{where} contains {seed!r}: seeds are ints >= 0")
        if len(set(value)) != len(value):
            raise ConfigError(f"{where} = {value!r}: seeds must be distinct")
        return tuple(value)
    raise ConfigError(f"{where} = {value!r}: expected an int (number of seeds) or a list of ints")


#: a sweep axis written as this string takes every allowed value of its parameter
ALL_VALUES = "all"


def _all_values(kind_name: str, where: str, axis: str) -> list[Any]:
    """The allowed values of the kind's parameter ``axis`` (a sweep axis written ``"all"``)."""
    param = find_case_kind(kind_name).parameters.get(axis)
    allowed = param.allowed() if param is not None else None
    if not allowed:
        raise ConfigError(
            f"{where}.{axis} = {ALL_VALUES!r}: only a parameter of {kind_name!r} with a declared list of "
            "allowed values can sweep all of them; give a list of values"
        )
    return list(allowed)


def _parse_sweep(where: str, value: Any, kind_name: str = "") -> dict[str, tuple[Any, ...]]:
    table = _expect_table(where, value)
    sweep: dict[str, tuple[Any, ...]] = {}
    for axis, values in table.items():
        if values == ALL_VALUES and kind_name:
            values = _all_values(kind_name, where, axis)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.{axis} = {values!r}: expected a non-empty list of values")
        encoded = [_canonical(v) for v in values]
        if len(set(encoded)) != len(encoded):
            raise ConfigError(f"{where}.{axis} = {values!r}: values must be distinct")
        sweep[axis] = tuple(values)
    return sweep


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def _parse_header(exp: Mapping[str, Any]) -> dict[str, Any]:
    """The checked keys of the ``[experiment]`` table: name, kind, description, seeds, metrics."""
    _check_keys("experiment.", exp, EXPERIMENT_KEYS)
    for key in ("name", "kind"):
        if key not in exp:
            raise ConfigError(f"missing key experiment.{key}")
    name = exp["name"]
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ConfigError(
            f"experiment.name = {name!r}: expected 1-100 letters, digits, '.', '_' or '-' "
            "(it names the results folder)"
        )
    kind = exp["kind"]
    if not isinstance(kind, str):
        raise ConfigError(f"experiment.kind = {kind!r}: expected a string 'module.entry'")
    description = exp.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"experiment.description = {description!r}: expected a string")
    seeds = _parse_seeds("experiment.seeds", exp.get("seeds", 1))
    metrics = exp.get("metrics", [])
    if not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics):
        raise ConfigError(f"experiment.metrics = {metrics!r}: expected a list of metric names")
    return {"name": name, "kind": kind, "description": description, "seeds": seeds, "metrics": tuple(metrics)}


def _apply_quick(
    data: Mapping[str, Any],
    quick: bool,
    header: dict[str, Any],
    parameters: dict[str, Any],
    sweep: dict[str, tuple[Any, ...]],
) -> None:
    """Check the ``[quick]`` table; with ``quick``, apply it (see the module docstring)."""
    if "quick" not in data:
        return
    q = _expect_table("quick", data["quick"])
    _check_keys("quick.", q, QUICK_KEYS)
    if not quick:
        return
    if "seeds" in q:
        header["seeds"] = _parse_seeds("quick.seeds", q["seeds"])
    for key, value in _expect_table("quick.parameters", q.get("parameters", {})).items():
        parameters[key] = value
        sweep.pop(key, None)
    for axis, values in _parse_sweep("quick.sweep", q.get("sweep", {}), header["kind"]).items():
        sweep[axis] = values
        parameters.pop(axis, None)


def _check_names(parameters: Mapping[str, Any], sweep: Mapping[str, tuple[Any, ...]]) -> None:
    """No reserved column name; no axis that is also a fixed parameter or sets a key of another axis."""
    for key in list(parameters) + list(sweep):
        if key in RESERVED_COLUMNS:
            raise ConfigError(
                f"parameter or sweep axis {key!r}: the names {list(RESERVED_COLUMNS)} are reserved"
            )
    for axis in sweep:
        if axis in parameters:
            raise ConfigError(f"{axis!r} is both a fixed parameter and a sweep axis; keep one")
        root = axis.split(".")[0]
        if "." in axis and root in sweep:
            raise ConfigError(f"sweep axis {axis!r} sets a key of the sweep axis {root!r}; keep one")


def parse_experiment(
    text: str, *, quick: bool = False, source_name: str = "experiment file"
) -> ExperimentConfig:
    """Parse and check the structure of an experiment file's text (see the module docstring).

    The parameters are not checked against the case kind here; :func:`expand_cases` does it.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source_name} is not valid TOML: {exc}") from exc
    _check_keys("", data, TABLES)
    if "experiment" not in data:
        raise ConfigError("missing table [experiment] (with name, kind and seeds)")
    header = _parse_header(_expect_table("experiment", data["experiment"]))
    parameters = dict(_expect_table("parameters", data.get("parameters", {})))
    sweep = _parse_sweep("sweep", data.get("sweep", {}), header["kind"])
    _apply_quick(data, quick, header, parameters, sweep)
    _check_names(parameters, sweep)
    return ExperimentConfig(**header, parameters=parameters, sweep=sweep, quick=quick, source=text)


def load_experiment(path: str | Path, *, quick: bool = False) -> ExperimentConfig:
    """Read an experiment file (see the module docstring); raises :class:`ConfigError`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read experiment file {str(path)!r}: {exc.strerror}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"experiment file {str(path)!r} is not UTF-8 text") from exc
    return parse_experiment(text, quick=quick, source_name=f"experiment file {path.name!r}")


def _set_dotted(params: dict[str, Any], axis: str, value: Any) -> None:
    """Set ``params['a']['b'] = value`` for the axis ``'a.b'`` (copying the tables it enters)."""
    parts = axis.split(".")
    if any(not part for part in parts):
        raise ConfigError(f"sweep axis {axis!r}: empty part in a dotted name")
    table = params
    for depth, part in enumerate(parts[:-1]):
        inner = table.get(part, {})
        if not isinstance(inner, dict):
            where = ".".join(parts[: depth + 1])
            raise ConfigError(f"sweep axis {axis!r}: {where} = {inner!r} is not a table")
        table[part] = inner = copy.deepcopy(inner)
        table = inner
    table[parts[-1]] = value


def _format_value(value: Any) -> str:
    return value if isinstance(value, str) else _canonical(value)


def _bundle_axes(config: ExperimentConfig, kind: CaseKind) -> set[str]:
    """Sweep axes that are not parameters of the kind: each value is a table of parameters.

    A bundle axis sets several parameters together, e.g. each estimator with its own
    options: ``variant = [{ label = "observer", estimator = "af-observer" },
    { label = "mhe-N3", estimator = "mhe", "estimator_options.N" = 3 }]``; the optional
    ``label`` is what the table's column and the case id show.
    """
    bundles: set[str] = set()
    for axis, values in config.sweep.items():
        if axis.split(".")[0] in kind.parameters:
            continue
        if not all(isinstance(v, dict) for v in values):
            raise ConfigError(
                f"sweep axis {axis!r} is not a parameter of {config.kind!r} "
                f"(allowed: {sorted(kind.parameters)}); an axis of another name takes tables of "
                "parameters, e.g. "
                f'{axis} = [{{ label = "a", estimator = "mhe" }}]'
            )
        labels = []
        for value in values:
            keys = [k for k in value if k != "label"]
            if not keys:
                raise ConfigError(f"sweep.{axis} = {list(values)!r}: every table sets at least one parameter")
            label = value.get("label")
            if label is not None and not isinstance(label, str):
                raise ConfigError(f"sweep.{axis}: label = {label!r}: expected a string")
            labels.append(label if label is not None else _canonical(value))
        if len(set(labels)) != len(labels):
            raise ConfigError(f"sweep.{axis}: labels must be distinct, got {labels}")
        bundles.add(axis)
    _check_bundle_keys(config, bundles)
    return bundles


def _overlap(a: str, b: str) -> bool:
    """Two dotted keys set the same value: equal, or one a table that holds the other."""
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


def _check_bundle_keys(config: ExperimentConfig, bundles: set[str]) -> None:
    """A key a bundle axis sets may be set by no other axis: not by a plain axis of the same or
    an enclosing/enclosed dotted name, nor by another bundle axis."""
    sets: dict[str, set[str]] = {
        axis: {k for value in values for k in value if k != "label"} if axis in bundles else {axis}
        for axis, values in config.sweep.items()
    }
    for axis in (a for a in config.sweep if a in bundles):  # file order: one message for one file
        for key in sorted(sets[axis]):
            clash = [a for a in config.sweep if a != axis and any(_overlap(key, k) for k in sets[a])]
            if clash:
                raise ConfigError(f"sweep.{axis} sets {key!r}, which the sweep axis {clash[0]!r} also sets")


def _check_case_limits(params: Mapping[str, Any], limits: Limits, case_id: str) -> None:
    """The memory estimate of a case's estimator (kinds with ``estimator``/``estimator_options``)."""
    name, options = params.get("estimator"), params.get("estimator_options", {})
    if isinstance(name, str) and isinstance(options, Mapping):
        try:
            check_estimator(name, options, limits)
        except ConfigError as exc:
            raise type(exc)(f"{exc} (case {case_id})" if case_id != "base" else str(exc)) from exc


def expand_cases(config: ExperimentConfig, limits: Limits | None = None) -> list[Case]:
    """The cartesian product of the sweep axes, each point validated by the case kind.

    The number of cases (the product of the axis lengths) times the seeds, and each case's
    estimator, are checked against the memory ``limits`` (default
    :meth:`Limits.default <mhe_drive.limits.Limits.default>`) before the case is built.

    Raises
    ------
    ConfigError
        Unknown kind, unknown or invalid parameter (the message names the case), an
        experiment ``metrics`` entry the kind does not produce, or two sweep points that
        validate to the same parameters.
    LimitError
        The sweep or a case's estimator needs more memory than ``limits`` allows.
    """
    limits = Limits.default() if limits is None else limits
    check_sweep(math.prod(len(values) for values in config.sweep.values()), len(config.seeds), limits)
    kind = config.case_kind()
    if kind.metrics:
        for metric in config.metrics:
            if metric not in kind.metrics:
                raise ConfigError(
                    f"experiment.metrics: {metric!r} is not a metric of {config.kind!r}; "
                    f"allowed: {list(kind.metrics)}"
                )
    axes = list(config.sweep)
    bundles = _bundle_axes(config, kind)
    cases: list[Case] = []
    seen: dict[str, str] = {}
    for index, point in enumerate(itertools.product(*(config.sweep[a] for a in axes))):
        params = copy.deepcopy(dict(config.parameters))
        shown: dict[str, Any] = {}
        for axis, value in zip(axes, point):
            if axis in bundles:
                for key, v in value.items():
                    if key != "label":
                        _set_dotted(params, key, v)
                shown[axis] = value.get("label", value)
            else:
                _set_dotted(params, axis, value)
                shown[axis] = value
        case_id = ",".join(f"{a}={_format_value(v)}" for a, v in shown.items()) or "base"
        _check_case_limits(params, limits, case_id)  # before validating: that builds the estimator
        try:
            validated = kind.validate(params)
        except ConfigError as exc:
            where = "" if case_id == "base" else f" (case {case_id})"
            raise ConfigError(f"{exc}{where}") from exc
        except (MheDriveError, SolversError) as exc:  # e.g. a ParameterError from the kind's check
            raise ConfigError(f"{exc} (case {case_id})") from exc
        canonical = _canonical(validated)
        if canonical in seen:
            raise ConfigError(f"cases {seen[canonical]!r} and {case_id!r} have the same parameters")
        seen[canonical] = case_id
        key = hashlib.sha256(f"{config.kind}\n{canonical}".encode()).hexdigest()[:16]
        cases.append(Case(index, case_id, key, shown, validated))
    return cases

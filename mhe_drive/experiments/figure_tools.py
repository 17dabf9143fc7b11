"""The figure wrappers of the old paper modules, kept until those declare their figures on
their case kinds (:attr:`CaseKind.figures <mhe_drive.experiments.cases.CaseKind.figures>`,
drawn for that kind's experiments only); ``new_figure``, ``slug`` and ``save_png`` are in
:mod:`mhe_drive.experiments.figures`."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.experiments.figures import new_figure, save_png, slug

__all__ = ["new_figure", "only_swept", "only_with_column", "only_with_metric", "save_png", "slug"]

FigureFunction = Callable[[Any, Mapping[str, Mapping[str, np.ndarray]], Path], list[Path]]


def _when(predicate: Callable[[Any], bool], draw: FigureFunction) -> FigureFunction:
    def figure(
        table: Any, series_by_case: Mapping[str, Mapping[str, np.ndarray]], out_dir: Path
    ) -> list[Path]:
        return draw(table, series_by_case, out_dir) if predicate(table) else []

    figure.__doc__ = draw.__doc__
    return figure


def only_with_metric(metric: str, draw: FigureFunction) -> FigureFunction:
    """``draw`` for tables that report ``metric`` (the kind it belongs to); nothing otherwise."""
    return _when(lambda table: bool((table["metric"] == metric).any()), draw)


def only_with_column(column: str, draw: FigureFunction) -> FigureFunction:
    """``draw`` for tables with the parameter column ``column`` (the kind that declares it)."""
    return _when(lambda table: column in table.columns, draw)


def only_swept(axis: str, draw: FigureFunction, *, more_than: int = 1) -> FigureFunction:
    """``draw`` when the table's column ``axis`` takes more than ``more_than`` values."""
    return _when(lambda table: axis in table.columns and table[axis].nunique() > more_than, draw)

"""Helpers that the paper modules' figure functions share.

A paper figure function is ``draw(table, series_by_case, out_dir) -> list[Path]``: ``table``
the long results table (a pandas DataFrame), ``series_by_case`` the saved time series by
case id. The report step calls every function of every paper module's ``FIGURES`` on every
results folder, so each is wrapped to draw only for the tables it belongs to.
matplotlib is imported on first use, so importing a paper module to run cases costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

FigureFunction = Callable[[Any, Mapping[str, Mapping[str, np.ndarray]], Path], list[Path]]


def new_figure(
    rows: int,
    cols: int = 1,
    *,
    width: float = 7.0,
    height: float = 1.9,
    pad: float = 0.6,
    sharex: Literal["none", "all", "row", "col"] | bool = False,
) -> tuple[Any, Any]:
    """A constrained-layout figure of ``rows x cols`` panels (``width``, ``height`` per panel, inches)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * cols, height * rows + pad), layout="constrained")
    return fig, fig.subplots(rows, cols, sharex=sharex, squeeze=False)


def slug(case: str) -> str:
    """A case name as a file-name part: characters other than letters, digits, ``-`` and ``_``
    become ``_``, at most 80 of them."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in case)[:80]


def save_png(fig: Any, out_dir: Path, name: str) -> Path:
    """Write ``fig`` as ``out_dir/name.png`` and return the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    return path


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

"""Progress bars of the long commands (``estimate``, ``bench``): tqdm on stderr, as ``run`` has.

A bar is drawn when it is asked for (``--progress``) or when stderr is a terminal, never when
it is turned off (``--no-progress``), so a redirected or captured stderr stays clean.
"""

from __future__ import annotations

import sys
from typing import TextIO

from tqdm import tqdm


def wants_progress(asked: bool, refused: bool, stream: TextIO | None = None) -> bool:
    """Whether to draw a bar: ``asked`` (``--progress``), else when ``stream`` (stderr) is a
    terminal; never when ``refused`` (``--no-progress``)."""
    if refused:
        return False
    stream = sys.stderr if stream is None else stream
    return asked or bool(getattr(stream, "isatty", lambda: False)())


def progress_bar(desc: str, total: int, unit: str, enabled: bool, stream: TextIO | None = None) -> tqdm:
    """A bar of ``total`` steps of ``unit`` with the rate and ETA on ``stream`` (stderr by default);
    a disabled bar costs nothing per update."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr if stream is None else stream,
        disable=not enabled,
        dynamic_ncols=True,
        mininterval=0.2,
    )


class SampleProgress:
    """``on_step(k, n)`` callback of :func:`mhe_drive.experiments.offline.estimate_log`: a bar
    of the ``n`` samples, made at the first sample (the log's length is known only then).

    Parameters
    ----------
    desc : str
        The bar's label.
    enabled : bool
        Draw it (see :func:`wants_progress`); a disabled one does nothing.
    stream : file, optional
        Where to draw (stderr by default).
    """

    def __init__(self, desc: str, enabled: bool, stream: TextIO | None = None) -> None:
        self.desc = desc
        self.enabled = enabled
        self.stream = stream
        self.bar: tqdm | None = None

    def __call__(self, k: int, n: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            self.bar = progress_bar(self.desc, n, "sample", True, self.stream)
        self.bar.update(1)

    def close(self) -> None:
        """End the bar (its line stays on the terminal)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None

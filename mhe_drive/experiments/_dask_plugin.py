"""The Dask worker plugin of the runner (imported only with ``--executor dask``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from mhe_drive.experiments.workers import WARM_ESTIMATORS, warm_kernels


class WarmKernels(WorkerPlugin):
    """:func:`~mhe_drive.experiments.workers.warm_kernels` of the common estimators and of the
    run's own (``specs``: name, options) once per worker, when it joins or when the plugin is
    registered; its ``name`` keeps one registration per set of estimators."""

    def __init__(self, specs: Sequence[tuple[str, Mapping[str, Any]]]):
        self.specs = [(name, dict(options)) for name, options in specs]
        self.name = "mhe-drive-warm-" + repr(self.specs)

    def setup(self, worker: Any) -> None:
        warm_kernels(WARM_ESTIMATORS)
        warm_kernels(self.specs)

"""The Dask worker plugin of the runner (imported only with ``--executor dask``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from mhe_drive.experiments.workers import WARM_ESTIMATORS, warm_kernels


class WarmKernels(WorkerPlugin):
    """:func:`~mhe_drive.experiments.workers.warm_kernels` of the common estimators and of the
    run's own (``specs``: name, options) once per worker, when it joins or when the plugin is
    registered; its ``name`` keeps one registration per set of estimators.

    ``idempotent``: a run that registers a plugin of the same name again (the next run of the
    same estimators on the same cluster) leaves the workers' plugin in place, instead of Dask
    running ``setup`` again on every worker (measured: 74 ms per run on two warm local
    workers, some 6 % of a sweep of twelve one-second runs).
    """

    idempotent = True

    def __init__(self, specs: Sequence[tuple[str, Mapping[str, Any]]]):
        self.specs = [(name, dict(options)) for name, options in specs]
        self.name = "mhe-drive-warm-" + repr(self.specs)

    def setup(self, worker: Any) -> None:
        warm_kernels(WARM_ESTIMATORS)
        warm_kernels(self.specs)

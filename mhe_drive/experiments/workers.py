"""Worker processes that start once per run and keep their compiled kernels.

A case's first call of each compiled (numba) function loads it from numba's on-disk cache,
about 0.5 s for the active-flux observer's kernels and 1 s for the MHE's on ``kkt-riccati``,
on top of the project's import (about 1 s). A worker that paid them for every case, or a
pool of fresh workers that each paid them, would spend on short sweeps more time starting
than running. Here:

- the local workers fork from a fork server that has imported the runner and the case kind's
  module and loaded the kernels of the run's estimators (:func:`warm_kernels`, run by the
  server's preload :mod:`mhe_drive.experiments._warm_preload`; those of
  :data:`WARM_ESTIMATORS` when it starts before the run is read); the server lives as long as
  the process that started it, so every pool of that process (one per run) forks warm
  workers in milliseconds. :func:`start_fork_server_early` starts it (``mhe-drive run
  --jobs N``) before the main process reads the experiment, so that the two imports overlap;
- each worker's initializer warms the estimators of the run's own cases
  (:func:`estimator_specs`) that the server has not (a worker inherits the server's record
  of what it warmed), so it takes no time when the server warmed them all;
- a Dask worker warms the same kernels once when it joins
  (:class:`~mhe_drive.experiments._dask_plugin.WarmKernels`, a worker plugin), not per task.

Tasks go to the workers one at a time (``imap_unordered`` with ``chunksize = 1``, the pool's
queue keeping every worker fed): a case takes 40 ms or more, against a fraction of a
millisecond of dispatch, and a finished case reaches the results folder at once, so an
interrupt loses only the cases still running.
"""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.context
import os
import signal
import time
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mhe_drive.experiments.cases import kind_module

#: (estimator name, options) whose kernels every worker loads at start-up.
WARM_ESTIMATORS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("af-observer", {}),
    ("af-observer", {"acquisition": False}),  # the compiled loop
    ("mhe", {"N": 2, "solver": "kkt-riccati"}),
    ("mhe", {"N": 2, "solver": "kkt-riccati", "acquisition": False}),  # the compiled loop
)
#: The samples of a warm-up run (enough for every kernel of the loop to be called once).
WARM_SAMPLES = 4
PRELOAD_MODULE = "mhe_drive.experiments._warm_preload"
#: how :func:`start_fork_server` hands the run's estimators to the server it starts
SPECS_VARIABLE = "MHE_DRIVE_WARM_ESTIMATORS"
#: one BLAS thread per worker (as Dask's workers have), unless the user set these: a worker's
#: matrices are small, and jobs x threads on the cores only oversubscribes them
BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


#: What :func:`warm_kernels` has loaded in this process (``None`` for the drive loop alone,
#: else an estimator's name and options as JSON); a worker forked from the fork server
#: starts with the server's set, so its initializer skips what the server already warmed.
_WARMED: set[tuple[str, str] | None] = set()


def _warm_key(name: str, options: Mapping[str, Any]) -> tuple[str, str]:
    return name, json.dumps(dict(options), sort_keys=True, default=repr)


def warm_kernels(estimators: Iterable[tuple[str, Mapping[str, Any]]] = WARM_ESTIMATORS) -> float:
    """Load the compiled kernels of the drive loop and of ``estimators`` (name, options): a
    closed loop of :data:`WARM_SAMPLES` samples of drive ``andersson2018`` with each, sensor
    fed, unless this process (or the server it was forked from) has run it already. An
    estimator that cannot be built or run here is skipped (warming is only an
    optimization). Returns the time it took [s]."""
    from mhe_drive.drive.profiles import get_profile
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.estimators.registry import make_estimator
    from mhe_drive.simulate import simulate

    t0 = time.perf_counter()
    todo = [(name, options) for name, options in estimators if _warm_key(name, options) not in _WARMED]
    if None in _WARMED and not todo:
        return time.perf_counter() - t0
    drive = drive_parameters("andersson2018")
    profile = get_profile("andersson2018-reversal")
    if None not in _WARMED:
        simulate(drive, profile, duration=WARM_SAMPLES * drive.Ts)
        _WARMED.add(None)
    for name, options in todo:
        try:
            estimator = make_estimator(name, drive.motor, drive.Ts, **dict(options))
            simulate(drive, profile, duration=WARM_SAMPLES * drive.Ts, estimator=estimator)
        except Exception:  # noqa: BLE001, S112 - a case that needs it reports its own error
            continue
        _WARMED.add(_warm_key(name, options))
    return time.perf_counter() - t0


def estimator_specs(params: Iterable[Mapping[str, Any]]) -> list[tuple[str, dict[str, Any]]]:
    """The distinct (``estimator``, ``estimator_options``) of cases' parameters, where both are
    given as a name and a table (the parameters of the ``simulation`` and paper kinds)."""
    specs: list[tuple[str, dict[str, Any]]] = []
    for p in params:
        name, options = p.get("estimator"), p.get("estimator_options", {})
        if isinstance(name, str) and isinstance(options, Mapping):
            spec = (name, dict(options))
            if spec not in specs:
                specs.append(spec)
    return specs


def init_worker(specs: Sequence[tuple[str, Mapping[str, Any]]]) -> None:
    """A local worker's start: leave Ctrl-C to the main process, load the run's kernels."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm_kernels(specs)


def start_fork_server(
    module: str, specs: Sequence[tuple[str, Mapping[str, Any]]] | None = None
) -> multiprocessing.context.ForkServerContext:
    """The fork server's context, the server started now if it is not running: it imports the
    runner, the case kind's ``module`` and :data:`PRELOAD_MODULE` (which warms the kernels of
    ``specs``, the run's estimators, or of :data:`WARM_ESTIMATORS` when they are not known
    yet) before it forks the first worker. A server already running (an earlier run of this
    process) is kept as it is."""
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["mhe_drive.experiments.runner", module, PRELOAD_MODULE])
    server_env = {SPECS_VARIABLE: json.dumps(None if specs is None else [list(spec) for spec in specs])}
    server_env.update({name: "1" for name in BLAS_THREADS if name not in os.environ})
    previous = {name: os.environ.get(name) for name in server_env}
    os.environ.update(server_env)
    try:
        forkserver.ensure_running()  # the server takes this process's environment
    finally:
        for name, value in previous.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    return ctx


def preload_specs() -> list[tuple[str, dict[str, Any]]]:
    """In the fork server: the estimators :func:`start_fork_server` was given (else
    :data:`WARM_ESTIMATORS`)."""
    try:
        given = json.loads(os.environ.get(SPECS_VARIABLE, "null"))
    except ValueError:
        given = None
    if not isinstance(given, list):
        return [(name, dict(options)) for name, options in WARM_ESTIMATORS]
    return [(str(name), dict(options)) for name, options in given]


def start_fork_server_early(experiment_file: Path) -> None:
    """:func:`start_fork_server` for the case kind of ``experiment_file`` (read for its
    ``kind`` alone), before this process imports it: the server's import and warm-up then
    overlap this process's. Does nothing when the file cannot be read (its loader reports it)."""
    try:
        kind = tomllib.loads(experiment_file.read_text())["experiment"]["kind"]
        start_fork_server(kind_module(str(kind)))
    except Exception:  # noqa: BLE001 - the run reports a bad file, this is only a head start
        return

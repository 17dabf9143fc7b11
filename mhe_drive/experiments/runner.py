"""Run an experiment's cases: in this process, in local worker processes, or on a Dask cluster.

A task is one (case, seed). Tasks whose result file already exists in the results folder (and
is sound: whole, the schema, its checksum) are skipped, which is all that resuming needs: every
finished task is written atomically the moment its result reaches this process (see
:mod:`mhe_drive.experiments.results`), so an interrupt (Ctrl-C, SIGTERM) or a kill loses only
the tasks still running.

Parallel runs give the same table as serial ones: a task's result depends only on its
parameters and seed, and the table is assembled in case and seed order, not completion order.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import traceback
from collections.abc import Callable, Generator, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

from mhe_drive.errors import ConfigError
from mhe_drive.experiments.cases import CaseResult, find_case_kind, kind_module
from mhe_drive.experiments.config import Case, ExperimentConfig
from mhe_drive.experiments.folder import FolderCreation, locked, remove_stale_temporaries
from mhe_drive.experiments.results import ResultsDir
from mhe_drive.experiments.workers import estimator_specs, init_worker, start_fork_server
from mhe_drive.limits import Limits, check_estimator

EXECUTORS = ("local", "dask")
MAX_DAMAGED_LINES = 20
#: (task index, case kind, parameters, seed, keep the series)
Payload = tuple[int, str, Mapping[str, Any], int, bool]


@dataclass(frozen=True)
class TaskOutcome:
    """What a worker sends back: a result, or the error it raised.

    ``config_error`` is the message of a :class:`ConfigError` (a user mistake found only when
    the case ran: the run stops); ``error`` is the traceback of any other exception (the task
    is recorded as failed and the run goes on).
    """

    index: int
    result: CaseResult | None = None
    config_error: str | None = None
    error: str | None = None


def execute_task(
    index: int, kind: str, params: Mapping[str, Any], seed: int, keep_series: bool
) -> TaskOutcome:
    """Run one (case, seed) of case kind ``kind`` (in whichever process or worker runs it)."""
    try:
        result = find_case_kind(kind).run(seed=seed, **params)
        if not isinstance(result, CaseResult):
            raise TypeError(f"case kind {kind!r} returned {type(result).__name__}, expected CaseResult")
    except ConfigError as exc:
        return TaskOutcome(index, config_error=str(exc))
    except Exception:  # a failing case must not stop the others; its traceback is kept
        return TaskOutcome(index, error=traceback.format_exc())
    if not keep_series:
        result = CaseResult(metrics=dict(result.metrics))
    return TaskOutcome(index, result=result)


def _execute_packed(args: Payload) -> TaskOutcome:
    return execute_task(*args)


@dataclass
class RunSummary:
    """Counts of a run: ``total`` tasks, ``done`` finished (before and now), ``ran`` now."""

    total: int
    done: int = 0
    ran: int = 0
    failed: list[tuple[str, int, Path]] = field(default_factory=list)
    interrupted: bool = False


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C while the run is in progress (main thread only)."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def pending_tasks(
    config: ExperimentConfig, cases: Sequence[Case], results: ResultsDir, *, save_series: bool
) -> list[tuple[Case, int, bool]]:
    """The (case, seed, keep_series) tasks without a result file, in case then seed order.

    Series are kept for every seed with ``save_series``, otherwise for each case's first seed
    (for the figures).
    """
    first = min(config.seeds)
    return [
        (case, seed, save_series or seed == first)
        for case in cases
        for seed in config.seeds
        if not results.is_done(case.key, seed)
    ]


def _local_outcomes(payloads: Sequence[Payload], jobs: int, kind: str) -> Generator[TaskOutcome, None, None]:
    """Serial in this process, or on ``jobs`` worker processes.

    Workers are forked from a fork server that has imported the kind's module and loaded the
    compiled kernels once (:mod:`mhe_drive.experiments.workers`), so each starts warm in
    milliseconds; a fork server, unlike a plain fork of this process, holds no threads when
    it forks.
    """
    if jobs == 1 or len(payloads) <= 1:
        for payload in payloads:
            yield _execute_packed(payload)
        return
    specs = estimator_specs(p[2] for p in payloads)
    ctx = start_fork_server(kind_module(kind), specs)
    with ctx.Pool(processes=min(jobs, len(payloads)), initializer=init_worker, initargs=(specs,)) as pool:
        yield from pool.imap_unordered(_execute_packed, payloads, chunksize=1)


def _dask_outcomes(payloads: Sequence[Payload], scheduler: str) -> Generator[TaskOutcome, None, None]:
    from distributed import Client, as_completed

    from mhe_drive.experiments._dask_plugin import WarmKernels

    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {scheduler!r}: cannot connect to a Dask scheduler ({exc})") from exc
    try:
        client.register_plugin(WarmKernels(estimator_specs(p[2] for p in payloads)))
        futures = [client.submit(_execute_packed, payload, pure=False) for payload in payloads]
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.close()


def _check_options(jobs: int, executor: str, scheduler: str | None) -> None:
    if executor not in EXECUTORS:
        raise ConfigError(f"--executor {executor!r}: allowed values are {list(EXECUTORS)}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"--jobs {jobs!r}: expected an int >= 1")
    if executor == "dask" and not scheduler:
        raise ConfigError("--executor dask needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")


def _progress_bar(name: str, total: int, done: int, stream: TextIO | None, progress: bool) -> tqdm:
    """Tasks finished of ``total`` with the ETA, on ``stream`` (stderr by default)."""
    return tqdm(
        total=total,
        initial=done,
        desc=name,
        unit="case",
        file=sys.stderr if stream is None else stream,
        disable=not progress,
        dynamic_ncols=True,
    )


def _outcomes(
    kind: str, tasks: Sequence[tuple[Case, int, bool]], jobs: int, executor: str, scheduler: str | None
) -> Generator[TaskOutcome, None, None]:
    """The outcome of every task, in completion order, from where ``executor`` runs them."""
    payloads = [(i, kind, dict(case.params), seed, keep) for i, (case, seed, keep) in enumerate(tasks)]
    if scheduler and executor == "dask":
        return _dask_outcomes(payloads, scheduler)
    return _local_outcomes(payloads, jobs, kind)


def _store(
    outcome: TaskOutcome,
    task: tuple[Case, int, bool],
    results: ResultsDir,
    summary: RunSummary,
    on_result: Callable[[Case, int], None] | None,
) -> None:
    """Write one task's result (or its traceback) and count it."""
    case, seed, keep = task
    if outcome.config_error is not None:
        raise ConfigError(f"{outcome.config_error} (case {case.case_id}, seed {seed})")
    if outcome.result is None:
        path = results.write_error(case, seed, outcome.error or "no result")
        summary.failed.append((case.case_id, seed, path))
        return
    results.write_case(case, seed, outcome.result, keep_series=keep)
    summary.done += 1
    summary.ran += 1
    if on_result is not None:
        on_result(case, seed)


def run_tasks(
    config: ExperimentConfig,
    cases: Sequence[Case],
    results: ResultsDir,
    *,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
    save_series: bool = False,
    progress: bool = True,
    stream: TextIO | None = None,
    on_result: Callable[[Case, int], None] | None = None,
) -> RunSummary:
    """Run every unfinished task and store each result as it arrives.

    Parameters
    ----------
    jobs
        Local worker processes (``executor="local"``); 1 runs in this process.
    executor
        ``"local"`` or ``"dask"`` (then ``scheduler`` is the scheduler's address,
        e.g. ``"tcp://127.0.0.1:8786"``).
    save_series
        Keep every seed's series, not only each case's first seed.
    progress
        Show a progress bar with ETA on ``stream`` (stderr by default).
    on_result
        Called after each stored result (tests use it to interrupt a run).

    Returns
    -------
    RunSummary
        ``interrupted`` is set when Ctrl-C or SIGTERM stopped the run; the tasks stored
        until then are kept.

    Raises
    ------
    ConfigError
        Bad ``jobs``/``executor``/``scheduler``, or a case raised ConfigError while running
        (the tasks finished before it are kept).
    """
    _check_options(jobs, executor, scheduler)
    tasks = pending_tasks(config, cases, results, save_series=save_series)
    total = len(cases) * len(config.seeds)
    summary = RunSummary(total=total, done=total - len(tasks))
    bar = _progress_bar(config.name, total, summary.done, stream, progress)
    outcomes = _outcomes(config.kind, tasks, jobs, executor, scheduler)
    try:
        with _sigterm_as_interrupt():
            for outcome in outcomes:
                _store(outcome, tasks[outcome.index], results, summary, on_result)
                if outcome.result is None:
                    bar.set_postfix(failed=len(summary.failed))
                bar.update(1)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        outcomes.close()
        bar.close()
    return summary


def _report_damaged(
    config: ExperimentConfig, cases: Sequence[Case], results: ResultsDir, stream: TextIO | None
) -> None:
    """Before a resume: one line per damaged case file (at most 20, then a count) and a line
    with what will run: the damaged and the missing (case, seed) pairs."""
    damaged = results.damaged_cases()
    out = sys.stderr if stream is None else stream
    for case_id, seed, path, problem in damaged[:MAX_DAMAGED_LINES]:
        print(f"case {case_id}, seed {seed}: {path.name} is {problem}; running it again", file=out)
    if len(damaged) > MAX_DAMAGED_LINES:
        print(f"... and {len(damaged) - MAX_DAMAGED_LINES} more damaged case files, running again", file=out)
    total = len(cases) * len(config.seeds)
    todo = sum(1 for case in cases for seed in config.seeds if not results.is_done(case.key, seed))
    print(
        f"resume {str(results.path)!r}: {total - todo} of {total} runs finished; running {todo} "
        f"({len(damaged)} damaged, {todo - len(damaged)} missing)",
        file=out,
    )


def _open_folder(
    config: ExperimentConfig,
    cases: Sequence[Case],
    results: ResultsDir,
    *,
    resume: bool,
    force: bool,
    save_series: bool,
) -> None:
    """Check (resume) or create (new run) the results folder; the caller holds its lock."""
    if resume:
        stored = results.load_config()
        if stored != config:
            raise ConfigError(f"--resume {str(results.path)!r}: that folder holds a different configuration")
        for sub in ("cases", "series", "errors"):
            remove_stale_temporaries(results.path / sub)
        return
    ResultsDir.create(results.path, config, cases, save_series=save_series, force=force)


def run_experiment(
    config: ExperimentConfig,
    out: str | Path,
    *,
    resume: bool = False,
    force: bool = False,
    limits: Limits | None = None,
    **options: Any,
) -> tuple[ResultsDir, RunSummary]:
    """Expand and validate ``config``, create (or reopen) the results folder and run.

    With ``resume`` the folder must hold a run of the same configuration; its damaged case
    files (truncated, not the schema, wrong checksum) are named on ``stream`` and run again.
    A new run refuses a non-empty folder unless ``force`` (:meth:`ResultsDir.create`). The
    folder is locked (:class:`~mhe_drive.experiments.folder.RunLock`) while the run goes on;
    a new run that fails before any case has finished removes what it created. The sweep and
    every case's estimator are checked against the memory ``limits`` first
    (:mod:`mhe_drive.limits`).
    """
    cases = config.expand(limits)
    jobs, executor = options.get("jobs", 1), options.get("executor", "local")
    _check_options(jobs, executor, options.get("scheduler"))
    if executor == "local" and jobs > 1:
        _check_parallel_memory(cases, min(jobs, len(cases) * len(config.seeds)), limits)
    results = ResultsDir(out)
    if resume and not results.config_file.is_file():
        results.load_config()  # the "not a results folder" error, before anything is written
    creation = None if resume else FolderCreation.begin(results.path)
    with locked(results.path):
        try:
            _open_folder(
                config,
                cases,
                results,
                resume=resume,
                force=force,
                save_series=bool(options.get("save_series")),
            )
            if resume:
                _report_damaged(config, cases, results, options.get("stream"))
            summary = run_tasks(config, cases, results, **options)
        except BaseException:
            if creation is not None and not _any_finished(results):
                creation.undo()
            raise
    return results, summary


def _check_parallel_memory(cases: Sequence[Case], copies: int, limits: Limits | None) -> None:
    """Each case's estimator memory times the ``copies`` that run at once on local workers."""
    limits = Limits.default() if limits is None else limits
    for case in cases:
        name, est_options = case.params.get("estimator"), case.params.get("estimator_options")
        if isinstance(name, str) and isinstance(est_options, Mapping):
            try:
                check_estimator(name, est_options, limits, copies=copies)
            except ConfigError as exc:
                raise type(exc)(f"{exc} (--jobs {copies}, case {case.case_id})") from exc


def _any_finished(results: ResultsDir) -> bool:
    """Whether a case file or a traceback of a case is in the folder (then nothing is undone)."""
    return any(
        (results.path / sub).is_dir() and any((results.path / sub).glob("*-seed*"))
        for sub in ("cases", "errors")
    )

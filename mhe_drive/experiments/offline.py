"""An estimator run offline on a recorded log (``mhe-drive estimate``).

The estimator sees exactly the :class:`~mhe_drive.estimators.base.Measurement` sequence it
would see in simulation (:func:`mhe_drive.logs.measurements`), stepped one sample after the
other; with ground truth (the log's ``theta``/``omega``, or a separate truth file that the
estimator never sees) the errors are those of
:func:`~mhe_drive.experiments.simulation.estimator_metrics`.

Before running, the log is checked against what the estimator needs (:func:`check_log`): the
position sensor for those whose registry entry ``needs_position``, at least two sensed
phases for the estimators that reconstruct the current vector (``MIN_PHASES``), the phase a
one-phase observer is told to read. During the run, a sample whose estimate is not finite
is flagged whatever the estimator says, and an exception other than a
:class:`~mhe_drive.errors.ConfigError` ends the run at that sample, keeping the rows before
it (:attr:`OfflineRun.failure`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError, MheDriveError
from mhe_drive.estimators.base import Estimate, Estimator
from mhe_drive.estimators.registry import ESTIMATORS, make_estimator
from mhe_drive.experiments.simulation import estimator_metrics, record_lock
from mhe_drive.logs import CURRENTS, RecordedLog, measurements, read_log, read_truth
from mhe_drive.signals import clarke
from mhe_drive.simulation_result import EstimatorTrace

#: the metrics of an offline run, in print order: name in estimator_metrics -> printed name
#: (the current error is against the measured currents, the log has no others)
OFFLINE_METRICS = {
    "theta_err_rms_deg": "theta_err_rms_deg",
    "theta_err_max_deg": "theta_err_max_deg",
    "omega_err_rms": "omega_err_rms",
    "i_err_rms": "i_err_rms_vs_measured",
    "flagged_fraction": "flagged_fraction",
    "locked_fraction": "locked_fraction",
    "resets": "resets",
    "solve_time_median_us": "solve_time_median_us",
}

#: sensed phases an estimator needs at least (the others take one phase, or one of several);
#: the position estimators rebuild the current vector from two or three phases
MIN_PHASES = {"mhe": 2, "af-observer": 2, "direct": 2}


@dataclass(frozen=True)
class RunFailure:
    """The exception that ended a run at sample ``k`` (time ``t`` [s]); rows ``0..k-1`` are kept."""

    k: int
    t: float
    error: str

    def message(self) -> str:
        return f"the estimator raised at sample k = {self.k} (t = {self.t:.6g} s): {self.error}"


@dataclass(frozen=True)
class LockSummary:
    """Lock events of a run from the estimator's own ``info["locked"]`` (never from truth).

    Attributes
    ----------
    first_lock : float or None
        Time of the first locked sample [s]; None if it never locked.
    losses : list of (float, float or None)
        Each loss of lock after the first lock: time lost, time regained (None: not again).
    resets : int
        Samples on which the estimator re-initialized itself (``info["reset"]``).
    """

    first_lock: float | None
    losses: list[tuple[float, float | None]]
    resets: int

    def warning(self, t0: float) -> str | None:
        """One line when the estimate never locked, lost lock or was reset; None otherwise."""
        parts = []
        if self.first_lock is None:
            parts.append("never locked")
        elif self.first_lock > t0:
            parts.append(f"not locked before t = {self.first_lock:.6g} s")
        shown = [
            f"lost lock at t = {lost:.6g} s "
            + (f"(regained {back:.6g} s)" if back is not None else "(not regained)")
            for lost, back in self.losses[:3]
        ]
        if len(self.losses) > 3:
            shown.append(f"and {len(self.losses) - 3} more losses")
        parts.extend(shown)
        if self.first_lock is not None and not self.losses and not self.resets:
            return None
        return "warning: " + "; ".join([*parts, f"{self.resets} re-acquisition(s) (estimator resets)"])


@dataclass(frozen=True)
class OfflineRun:
    """Estimates of one estimator over a recorded log, and error metrics against its truth.

    ``locked`` is the estimator's ``info["locked"]`` per sample (1.0, 0.0, NaN where not
    reported), None when it reports none; ``failure`` the exception that ended the run early
    (the arrays then hold only the samples before it).
    """

    t: np.ndarray
    columns: dict[str, np.ndarray]
    ok: np.ndarray
    solve_time: np.ndarray
    metrics: dict[str, float]
    locked: np.ndarray | None = None
    lock: LockSummary | None = None
    failure: RunFailure | None = None

    @property
    def n(self) -> int:
        return int(self.t.size)


def check_log(name: str, log: RecordedLog, options: dict[str, Any], init_from_truth: bool) -> None:
    """Raise :class:`ConfigError` (one line) when the log lacks what estimator ``name`` needs."""
    has_truth = log.theta is not None and log.omega is not None
    if ESTIMATORS[name].needs_position and not has_truth:
        raise ConfigError(
            f"--estimator {name!r} reads the position sensor (encoder angle): the log needs columns "
            "theta and omega"
        )
    if init_from_truth and not has_truth:
        raise ConfigError("--init-from-truth needs the log's theta and omega columns")
    sensed = [CURRENTS[s] for s in log.sensed]
    need = MIN_PHASES.get(name, 1)
    if len(sensed) < need:
        raise ConfigError(
            f"--estimator {name!r} needs at least {need} sensed phase currents, the log has {len(sensed)} "
            f"({', '.join(sensed)}); use virtual-flux or linear-observer for one phase"
        )
    phase = options.get("phase")
    if isinstance(phase, str) and phase in ("a", "b", "c") and f"i_{phase}" not in sensed:
        raise ConfigError(
            f"--set phase={phase!r}: the log has no column i_{phase} (sensed: {', '.join(sensed)})"
        )


def _build(name: str, motor: MotorParameters, Ts: float, options: dict[str, Any]) -> Estimator:
    try:
        return make_estimator(name, motor, Ts, **options)
    except MheDriveError:
        raise
    except (TypeError, ValueError) as exc:  # an option value the factory or its problem refuses
        raise ConfigError(
            f"--estimator {name!r} with options {options!r}: {type(exc).__name__}: {exc}"
        ) from exc
    except ArithmeticError as exc:  # defaults derived from the nameplate overflowed
        raise ConfigError(
            f"--estimator {name!r}: the motor's parameters {motor} give no finite tuning "
            f"({type(exc).__name__}); check the motor file's values and units (SI)"
        ) from exc


def _step_all(
    estimator: Estimator, log: RecordedLog, on_step: Callable[[int, int], None] | None = None
) -> tuple[EstimatorTrace, RunFailure | None]:
    """Step through the log; a non-finite estimate is flagged; an exception (not a
    :class:`ConfigError`) ends the run at its sample; ``on_step(k, n)`` after each sample ``k`` of ``n``."""
    trace = EstimatorTrace(len(log))
    for meas in measurements(log):
        try:
            est = estimator.step(meas)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - the estimator's failure ends the run, reported
            return trace, RunFailure(meas.k, meas.t, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
        trace.record(meas.k, est)
        record_lock(trace.info, meas.k, est.info, len(log))
        if not _finite(estimator.provides, est):
            trace.ok[meas.k] = False
        if on_step is not None:
            on_step(meas.k, len(log))
    return trace, None


def _finite(provides: frozenset[str], est: Estimate) -> bool:
    """Whether every quantity the estimator provides is finite in ``est``."""
    values = [getattr(est, name) for name in ("theta", "omega") if name in provides]
    if "i_ab" in provides:
        values.extend([math.nan, math.nan] if est.i_ab is None else [float(v) for v in est.i_ab])
    return all(math.isfinite(v) for v in values)


def lock_summary(t: np.ndarray, trace: EstimatorTrace) -> LockSummary | None:
    """The lock events of ``trace`` (None when the estimator reports no ``info["locked"]``)."""
    if "locked" not in trace.info:
        return None
    reported = trace.info["locked"][: t.size]
    locked = np.where(np.isnan(reported), 0.0, reported) > 0.5
    reset = trace.info.get("reset")
    resets = int(np.sum(reset[: t.size] > 0.5)) if reset is not None else 0
    if not locked.any():
        return LockSummary(None, [], resets)
    first = int(np.argmax(locked))
    edges = np.flatnonzero(np.diff(locked[first:].astype(np.int8))) + first + 1
    losses: list[tuple[float, float | None]] = []
    for j in range(0, edges.size, 2):  # falling edge, then the next rising edge
        back = float(t[edges[j + 1]]) if j + 1 < edges.size else None
        losses.append((float(t[edges[j]]), back))
    return LockSummary(float(t[first]), losses, resets)


def _truth(
    log: RecordedLog, truth_path: str | Path | None, provides: frozenset[str]
) -> dict[str, np.ndarray]:
    """Ground truth for the metrics: the truth file's, else the log's theta/omega, and the
    measured currents when all three phases are sensed."""
    truth: dict[str, np.ndarray] = {}
    theta, omega = (log.theta, log.omega) if truth_path is None else read_truth(truth_path, log.t)
    if {"theta", "omega"} <= provides and theta is not None and omega is not None:
        truth.update(theta=theta, omega=omega)
    if "i_ab" in provides and len(log.sensed) == 3:
        truth["i_ab"] = np.column_stack(clarke(*log.i_abc.T))
    return truth


def estimate_log(
    log_path: str | Path,
    motor: MotorParameters,
    name: str,
    options: dict[str, Any],
    *,
    init_from_truth: bool = False,
    truth: str | Path | None = None,
    skip: float = 0.0,
    on_step: Callable[[int, int], None] | None = None,
) -> OfflineRun:
    """Run estimator ``name`` on a recorded log (:mod:`mhe_drive.logs`), sample by sample.

    With ``init_from_truth`` it starts from the log's first ``theta``/``omega``; otherwise
    from its own default state (no knowledge). ``truth``: a file of ``t, theta, omega``
    (:func:`mhe_drive.logs.read_truth`) the metrics use instead of the log's own columns (the
    estimator never sees it); ``skip`` [s]: the start-up interval left out of the metrics;
    ``on_step(k, n)``: called after each sample ``k`` of the log's ``n`` (the CLI's progress bar).
    Columns: ``theta_hat``, ``omega_hat`` [rad, rad/s] and/or ``i_alpha_hat``,
    ``i_beta_hat`` [A], as the estimator provides them.
    """
    if name not in ESTIMATORS:
        raise ConfigError(f"--estimator {name!r}: allowed values are {sorted(ESTIMATORS)}")
    if not (math.isfinite(skip) and skip >= 0):
        raise ConfigError(f"--skip {skip!r}: must be a time >= 0 [s]")
    log = read_log(log_path)
    check_log(name, log, options, init_from_truth)
    estimator = _build(name, motor, log.Ts, options)
    truth_columns = _truth(log, truth, estimator.provides)
    if init_from_truth and log.theta is not None and log.omega is not None:
        estimator.reset(float(log.theta[0]), float(log.omega[0]))
    trace, failure = _step_all(estimator, log, on_step)
    n = len(log) if failure is None else failure.k
    columns: dict[str, np.ndarray] = {}
    if {"theta", "omega"} <= estimator.provides:
        columns.update(theta_hat=trace.theta_hat[:n], omega_hat=trace.omega_hat[:n])
    if "i_ab" in estimator.provides:
        columns.update(i_alpha_hat=trace.i_ab_hat[:n, 0], i_beta_hat=trace.i_ab_hat[:n, 1])
    metrics: dict[str, float] = {}
    keep = (log.t >= log.t[0] + skip - 1e-12) & (np.arange(len(log)) < n)
    if keep.any():
        everything, _ = estimator_metrics(
            trace,
            keep,
            theta=truth_columns.get("theta"),
            omega=truth_columns.get("omega"),
            i_ab=truth_columns.get("i_ab"),
        )
        metrics = {shown: everything[key] for key, shown in OFFLINE_METRICS.items() if key in everything}
    locked = trace.info["locked"][:n] if "locked" in trace.info else None
    return OfflineRun(
        log.t[:n], columns, trace.ok[:n], trace.solve_time[:n], metrics, locked,
        lock_summary(log.t[:n], trace), failure,
    )  # fmt: skip


def write_estimates(path: str | Path, run: OfflineRun) -> None:
    """CSV: ``t``, the estimates, ``status`` (``ok`` or ``flagged``), ``locked`` (1, 0, or empty
    where the estimator does not report it), ``solve_time`` [s]."""
    names = ["t", *run.columns, "status", "locked", "solve_time"]
    locked = run.locked if run.locked is not None else np.full(run.n, np.nan)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(names)
        for k in range(run.n):
            row = [repr(float(run.t[k]))] + [repr(float(col[k])) for col in run.columns.values()]
            flag = "" if math.isnan(locked[k]) else str(int(locked[k] > 0.5))
            writer.writerow([*row, "ok" if run.ok[k] else "flagged", flag, repr(float(run.solve_time[k]))])

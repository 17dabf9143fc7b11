"""An estimator run offline on a recorded log (``mhe-drive estimate``).

The estimator sees exactly the :class:`~mhe_drive.estimators.base.Measurement` sequence it
would see in simulation (:func:`mhe_drive.logs.measurements`), stepped by the loop of
:func:`~mhe_drive.experiments.simulation.run_estimator`; with ground truth in the log, the
errors are those of :func:`~mhe_drive.experiments.simulation.estimator_metrics`.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mhe_drive.drive.parameters import MotorParameters
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.registry import ESTIMATORS, make_estimator
from mhe_drive.experiments.simulation import estimator_metrics, run_estimator
from mhe_drive.logs import RecordedLog, measurements, read_log
from mhe_drive.signals import clarke

#: the metrics of an offline run, in print order: name in estimator_metrics -> printed name
#: (the current error is against the measured currents, the log has no others)
OFFLINE_METRICS = {
    "theta_err_rms_deg": "theta_err_rms_deg",
    "theta_err_max_deg": "theta_err_max_deg",
    "omega_err_rms": "omega_err_rms",
    "i_err_rms": "i_err_rms_vs_measured",
    "flagged_fraction": "flagged_fraction",
    "solve_time_median_us": "solve_time_median_us",
}


@dataclass(frozen=True)
class OfflineRun:
    """Estimates of one estimator over a recorded log, and error metrics against its truth."""

    t: np.ndarray
    columns: dict[str, np.ndarray]
    ok: np.ndarray
    solve_time: np.ndarray
    metrics: dict[str, float]

    @property
    def n(self) -> int:
        return int(self.t.size)


def _check_log(name: str, log: RecordedLog, init_from_truth: bool) -> None:
    has_truth = log.theta is not None and log.omega is not None
    if ESTIMATORS[name].needs_position and not has_truth:
        raise ConfigError(
            f"--estimator {name!r} reads the position sensor: the log needs columns theta and omega"
        )
    if init_from_truth and not has_truth:
        raise ConfigError("--init-from-truth needs the log's theta and omega columns")


def estimate_log(
    log_path: str | Path,
    motor: MotorParameters,
    name: str,
    options: dict[str, Any],
    *,
    init_from_truth: bool = False,
) -> OfflineRun:
    """Run estimator ``name`` on a recorded log (:mod:`mhe_drive.logs`), sample by sample.

    With ``init_from_truth`` it starts from the log's first ``theta``/``omega``; otherwise
    from its own default state. Columns: ``theta_hat``, ``omega_hat`` [rad, rad/s] and/or
    ``i_alpha_hat``, ``i_beta_hat`` [A], as the estimator provides them.
    """
    if name not in ESTIMATORS:
        raise ConfigError(f"--estimator {name!r}: allowed values are {sorted(ESTIMATORS)}")
    log = read_log(log_path)
    _check_log(name, log, init_from_truth)
    estimator = make_estimator(name, motor, log.Ts, **options)
    if init_from_truth and log.theta is not None and log.omega is not None:
        estimator.reset(float(log.theta[0]), float(log.omega[0]))
    trace = run_estimator(estimator, measurements(log), len(log))
    columns: dict[str, np.ndarray] = {}
    truth: dict[str, np.ndarray] = {}
    if {"theta", "omega"} <= estimator.provides:
        columns.update(theta_hat=trace.theta_hat, omega_hat=trace.omega_hat)
        if log.theta is not None and log.omega is not None:
            truth.update(theta=log.theta, omega=log.omega)
    if "i_ab" in estimator.provides:
        columns.update(i_alpha_hat=trace.i_ab_hat[:, 0], i_beta_hat=trace.i_ab_hat[:, 1])
        if len(log.sensed) == 3:
            truth["i_ab"] = np.column_stack(clarke(*log.i_abc.T))
    everything, _ = estimator_metrics(trace, np.ones(len(log), dtype=bool), **truth)
    metrics = {shown: everything[key] for key, shown in OFFLINE_METRICS.items() if key in everything}
    return OfflineRun(log.t, columns, trace.ok, trace.solve_time, metrics)


def write_estimates(path: str | Path, run: OfflineRun) -> None:
    """CSV: ``t``, the estimates, ``status`` (``ok`` or ``flagged``), ``solve_time`` [s]."""
    names = ["t", *run.columns, "status", "solve_time"]
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(names)
        for k in range(run.n):
            row = [repr(float(run.t[k]))] + [repr(float(col[k])) for col in run.columns.values()]
            writer.writerow([*row, "ok" if run.ok[k] else "flagged", repr(float(run.solve_time[k]))])

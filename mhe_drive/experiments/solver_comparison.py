r"""Case kind ``solvers.comparison``: one estimator on one QP backend, timed, checked against
the exact KKT point of every window it solved, and compared with the estimate on a reference
backend, all on the same recorded measurements.

One case runs:

1. the drive on its sensors with no estimator (:func:`~mhe_drive.simulate.simulate`, the seed
   sets the noise): the recorded log whose measurement sequence every backend sees. The
   estimate does not act on the drive (open loop), so every backend of a sweep solves windows
   built from the same measurements;
2. a warm-up: a throwaway estimator over the first :data:`WARMUP` samples (compiled kernels
   loaded, imports done), so that no first-call cost lands in the timed pass;
3. the timed pass: a fresh estimator stepped through the log (:func:`~mhe_drive.experiments.
   simulation.run_estimator` in a :class:`~mhe_drive.experiments.simulation.RecordingEstimator`),
   recording per sample the backend's own call (``Estimate.solve_time``), the wall time of the
   whole ``step()`` and their difference, the overhead;
4. the accuracy pass: the same estimator again on the same log with its solver wrapped in a
   :class:`WindowCapture`, which keeps each window the backend solved and the backend's answer.
   Every ``kkt_every``-th window is solved again by the reference exact solve
   (:data:`EXACT_BACKEND` at ``eps_abs = eps_rel =`` :data:`EXACT_EPS`, cold): the error is
   ``||z - z*||_inf / ||z*||_inf`` over the window's variables ``z`` (states and process noises);
5. the reference estimate: the estimator on backend ``reference`` (default ``kkt-riccati``),
   same log, same settings rule.

Settings: with ``matched_accuracy`` (the default) each backend takes
:func:`matched_settings` (:data:`MATCHED`), eps and options chosen so that every backend's
answers are within ``target_error`` of the exact KKT points (the ``kkt_error_max`` column
verifies it, and the report names a backend that misses it); without it, the estimator's own
defaults or ``estimator_options.solver_settings``. The reference estimate always takes its
matched settings.

Metrics (samples after ``skip``; times over the samples on which the backend was called,
except the first, which includes its setup): ``sample_period_us``; ``solve_time_p50_us``,
``solve_time_p95_us``, ``solve_time_max_us``; ``step_time_*``; ``overhead_*`` (percentiles
of the per-sample ``step - solve``); ``iterations_p50``, ``iterations_max`` (absent when the
backend reports none: it reports 0 on every solved sample); ``kkt_error_p50``,
``kkt_error_max``, ``kkt_windows`` (windows checked); ``theta_diff_rms_deg`` (RMS of the
wrapped angle difference from the reference backend's estimate [electrical deg]);
``flagged_fraction`` (``Estimate.ok`` false); the errors against the simulated truth
``theta_err_rms_deg``, ``omega_err_rms``, ``i_err_rms``; and ``load_average_1min``, the
machine's load after the timed pass (times on a loaded machine include waits for a CPU).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import solvers
from mhe_drive.drive.events import EstimateOffset
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.drive.profiles import Profile, get_profile
from mhe_drive.errors import ConfigError
from mhe_drive.estimators.base import Estimator, Measurement
from mhe_drive.estimators.registry import ESTIMATORS, estimator_entry
from mhe_drive.experiments.cases import CaseKind, CaseResult, Param
from mhe_drive.experiments.simulation import CASE_KINDS as SIMULATION_KINDS
from mhe_drive.experiments.simulation import (
    RecordingEstimator,
    build_drive,
    build_estimator,
    estimator_metrics,
    run_estimator,
)
from mhe_drive.experiments.solver_comparison_report import comparison_section, step_time_figure
from mhe_drive.logs import RecordedLog, measurements
from mhe_drive.signals import rms, wrap_to_pi
from mhe_drive.simulate import simulate
from mhe_drive.simulation_result import EstimatorTrace, SimulationResult
from solvers import QP, SolverSettings, StagedQP

#: the exact KKT point of a window: this backend at this eps, cold (cross-checked against the
#: project's ``kkt`` at the same eps: within 1.4e-13 relative on the MHE windows, docs/qp.md)
EXACT_BACKEND = "clarabel"
EXACT_EPS = 1e-12
EXACT_SETTINGS = SolverSettings(eps_abs=EXACT_EPS, eps_rel=EXACT_EPS, max_iter=400, warm_start=False)
#: samples of the warm-up run before the timed pass
WARMUP = 40
STAGED_FIELDS = ("A", "B", "c", "Q", "q", "R", "r", "x_lb", "x_ub", "w_lb", "w_ub", "C", "d_lb", "d_ub")
QUANTILES = (("p50", 50.0), ("p95", 95.0), ("max", 100.0))

#: ``solver_settings`` per backend with ``matched_accuracy``: eps_abs = eps_rel and any option
#: that accuracy needs. A backend not listed takes :data:`EPS_DEFAULT` (every kind of method
#: reached the target at it on the MHE windows). Chosen by measurement (docs/qp.md, "Comparing
#: backends"): at the MHE's default 1e-7, interior-point and first-order backends were up to
#: 5e-5 from the exact KKT points over a 0.15 s run; at 1e-9 within 4.3e-7.
MATCHED: dict[str, dict[str, Any]] = {
    # active-set methods: exact up to rounding at their default eps
    "kkt-riccati": {"eps_abs": 1e-7, "eps_rel": 1e-7},  # the MHE's default: its active-set method
    "qpsolvers:daqp": {"eps_abs": 1e-7, "eps_rel": 1e-7},
    "qpsolvers:quadprog": {"eps_abs": 1e-7, "eps_rel": 1e-7},
    # HiGHS regularizes its QP by 1e-7 by default: 4e-5 from the exact points at any eps
    "qpsolvers:highs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "options": {"qp_regularization_value": 1e-12}},
}
EPS_DEFAULT = 1e-9


def matched_settings(backend: str) -> dict[str, Any]:
    """The ``solver_settings`` of ``backend`` with ``matched_accuracy`` (see :data:`MATCHED`)."""
    return dict(MATCHED.get(backend, {"eps_abs": EPS_DEFAULT, "eps_rel": EPS_DEFAULT}))


def copy_problem(problem: QP | StagedQP) -> QP | StagedQP:
    """A copy of a problem sharing no array with it (the estimator rewrites its own in place)."""
    if isinstance(problem, StagedQP):
        return StagedQP(**{k: np.array(getattr(problem, k)) for k in STAGED_FIELDS})
    p = problem
    return QP(P=p.P.copy(), q=p.q.copy(), A=p.A.copy(), l=p.l.copy(), u=p.u.copy())


class WindowCapture:
    """Wraps an estimator's persistent solver and keeps, per solve, the problem it solved and
    its answer in the problem's canonical variables (``None`` when the status was not ok).

    Everything else is delegated, so the estimator runs as it would on the bare solver. The
    stage-wise fast path (``update_stages`` / ``solve_fast``) is followed through a copy of the
    staged problem updated the same way.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.windows: list[tuple[QP | StagedQP, np.ndarray | None]] = []
        self._staged: StagedQP | None = None  # the fast path's problem, followed
        self._given: QP | StagedQP | None = None  # the problem last given whole

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (e.g. while being copied)
            raise AttributeError(name)
        return getattr(self.inner, name)

    def setup(self, problem: QP | StagedQP) -> None:
        self.inner.setup(problem)
        self._given = problem
        self._staged = None
        if isinstance(problem, StagedQP):
            self._staged = StagedQP(**{k: np.array(getattr(problem, k)) for k in STAGED_FIELDS})

    def _staged_problem(self) -> StagedQP:
        if self._staged is None:
            raise ConfigError("the stage-wise fast path before setup(StagedQP): nothing to follow")
        return self._staged

    def update_problem(self, problem: QP | StagedQP) -> None:
        self.inner.update_problem(problem)
        self._given = problem

    def update(self, **values: Any) -> None:
        self.inner.update(**values)
        self._given = None  # the canonical problem changed in place: read it back at the solve

    def update_stages(self, **stages: np.ndarray) -> None:
        self.inner.update_stages(**stages)
        staged = self._staged_problem()
        arrays = {k: np.array(getattr(staged, k)) for k in STAGED_FIELDS}
        arrays.update({k: np.array(v) for k, v in stages.items()})
        self._staged = StagedQP(**arrays)

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        sol = self.inner.solve(*args, **kwargs)
        solved = self._given if self._given is not None else self.inner.problem
        self.windows.append((copy_problem(solved), sol.x.copy() if sol.status.ok else None))
        return sol

    def solve_fast(self, *args: Any, **kwargs: Any) -> Any:
        res = self.inner.solve_fast(*args, **kwargs)
        staged = self._staged_problem()
        self.windows.append((staged, staged.join(res.x, res.w) if res.status.ok else None))
        return res


def capture_solvers(estimator: Estimator) -> list[WindowCapture]:
    """Wrap every persistent QP solver the estimator holds as an attribute in a
    :class:`WindowCapture` (in place) and return the wrappers."""
    out = []
    for name, value in list(vars(estimator).items()):
        if isinstance(value, solvers.BaseSolver):
            capture = WindowCapture(value)
            setattr(estimator, name, capture)
            out.append(capture)
    return out


def relative_error(z: np.ndarray, exact: np.ndarray) -> float:
    """``||z - z*||_inf / ||z*||_inf`` (``||z - z*||_inf`` when ``z* = 0``)."""
    scale = float(np.max(np.abs(exact))) if exact.size else 0.0
    return float(np.max(np.abs(z - exact))) / (scale if scale > 0 else 1.0)


def kkt_errors(
    windows: Sequence[tuple[QP | StagedQP, np.ndarray | None]],
    every: int,
    settings: SolverSettings = EXACT_SETTINGS,
) -> np.ndarray:
    """The relative error of each ``every``-th solved window's answer against its exact KKT point
    (:data:`EXACT_BACKEND` with ``settings``); windows the backend did not solve, or the exact
    solve did not solve to SOLVED, are left out."""
    out = []
    for problem, z in windows[::every]:
        if z is None:
            continue
        exact = solvers.solve(problem, EXACT_BACKEND, settings)
        if exact.status is solvers.SolveStatus.SOLVED:
            out.append(relative_error(z, exact.x))
    return np.asarray(out)


def quantile_metrics(prefix: str, values_us: np.ndarray) -> dict[str, float]:
    """``<prefix>_p50_us``, ``_p95_us``, ``_max_us`` of ``values_us`` (none when empty)."""
    if values_us.size == 0:
        return {}
    return {f"{prefix}_{tag}_us": float(np.percentile(values_us, q)) for tag, q in QUANTILES}


def timed_samples(solve_time: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """The samples of ``keep`` on which the backend was called (``solve_time > 0``), except the
    first call of the run (it includes the backend's setup)."""
    called = solve_time > 0
    if called.any():
        called[int(np.argmax(called))] = False
    return keep & called


def timing_metrics(
    solve_time: np.ndarray, step_time: np.ndarray, iterations: np.ndarray, keep: np.ndarray
) -> dict[str, float]:
    """Solve, step and overhead (``step - solve``, per sample) times [us] and iterations over
    :func:`timed_samples`. Iterations: absent when every timed sample reports 0 (a backend that
    does not report them, :attr:`solvers.QPSolution.iterations`)."""
    timed = timed_samples(solve_time, keep)
    solve_us, step_us = 1e6 * solve_time[timed], 1e6 * step_time[timed]
    metrics = quantile_metrics("solve_time", solve_us)
    metrics |= quantile_metrics("step_time", step_us)
    metrics |= quantile_metrics("overhead", step_us - solve_us)
    its = iterations[timed]
    if its.size and np.any(its > 0):
        metrics.update(iterations_p50=float(np.median(its)), iterations_max=float(np.max(its)))
    return metrics


@dataclass(frozen=True)
class Replay:
    """A case's drive, profile, sensor-fed run (no estimator) and its measurement sequence."""

    drive: DriveParameters
    profile: Profile
    result: SimulationResult
    meas: list[Measurement]

    @classmethod
    def of(cls, params: Mapping[str, Any], seed: int) -> Replay:
        profile = get_profile(params["profile"])
        drive = build_drive(params["drive"], profile, params["motor"], params["plant"], params["controller"])
        result = simulate(drive, profile, duration=params["duration"] or profile.duration, seed=seed)
        log = RecordedLog(
            t=result.t, Ts=drive.Ts, v_ab=result.v_ab, i_abc=result.i_abc_meas,
            theta=result.theta_meas, omega=result.omega_meas,
        )  # fmt: skip
        return cls(drive, profile, result, list(measurements(log)))

    def run(self, estimator: Estimator, samples: int | None = None) -> EstimatorTrace:
        """Step ``estimator`` through the first ``samples`` measurements (default: all), started
        as the simulator starts it: at the profile's initial angle and speed."""
        estimator.reset(self.profile.theta0, self.profile.initial_speed)
        meas = self.meas if samples is None else self.meas[:samples]
        return run_estimator(estimator, meas, len(self.meas))


def estimator_options(params: Mapping[str, Any], backend: str, reference: bool = False) -> dict[str, Any]:
    """The estimator's options on ``backend``: with ``matched_accuracy``, or for the ``reference``
    estimate, ``solver_settings`` = :func:`matched_settings`; else as given."""
    options = dict(params["estimator_options"])
    if "solver" in options:
        raise ConfigError("estimator_options.solver: the backend is the parameter solver; leave it out")
    if params["matched_accuracy"] and "solver_settings" in options:
        raise ConfigError(
            "estimator_options.solver_settings and matched_accuracy = true both set the backend's "
            "settings; keep one (matched_accuracy = false to give your own)"
        )
    if params["matched_accuracy"] or reference:
        options["solver_settings"] = matched_settings(backend)
    return options


def make(
    params: Mapping[str, Any], drive: DriveParameters, backend: str, reference: bool = False
) -> Estimator:
    """The case's estimator on ``backend`` (see :func:`estimator_options`)."""
    options = estimator_options(params, backend, reference)
    estimator = build_estimator(params["estimator"], drive, options, params["estimator_errors"], backend)
    if estimator is None:  # the parameter's choices exclude "none"
        raise ConfigError("solvers.comparison needs an estimator that solves a QP")
    return estimator


def _timed_pass(params: Mapping[str, Any], replay: Replay) -> tuple[EstimatorTrace, np.ndarray, Estimator]:
    """Warm-up, then the timed run: the trace, the step times [s] and the estimator."""
    replay.run(make(params, replay.drive, params["solver"]), WARMUP)
    estimator = make(params, replay.drive, params["solver"])
    recorder = RecordingEstimator(estimator, len(replay.meas))
    trace = replay.run(recorder)
    return trace, recorder.turnaround, estimator


def solver_eps(estimator: Estimator) -> dict[str, float]:
    """``eps_abs``, ``eps_rel`` of the estimator's QP solver (its first, when it holds several)."""
    for value in vars(estimator).values():
        if isinstance(value, solvers.BaseSolver):
            return {"eps_abs": value.settings.eps_abs, "eps_rel": value.settings.eps_rel}
    return {}


def _accuracy_pass(params: Mapping[str, Any], replay: Replay) -> dict[str, float]:
    """``kkt_error_p50``, ``kkt_error_max`` (when a window was checked) and ``kkt_windows``."""
    estimator = make(params, replay.drive, params["solver"])
    captures = capture_solvers(estimator)
    replay.run(estimator)
    errors = kkt_errors([w for capture in captures for w in capture.windows], params["kkt_every"])
    metrics = {"kkt_windows": float(errors.size)}
    if errors.size:
        metrics.update(kkt_error_p50=float(np.median(errors)), kkt_error_max=float(np.max(errors)))
    return metrics


def load_average() -> dict[str, float]:
    """``load_average_1min``, the machine's 1-minute load average (Unix; nothing elsewhere), and
    ``load_average_cpus``, its CPU count: the times of a loaded machine include waits for a CPU."""
    try:
        load = float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return {}
    return {"load_average_1min": load, "load_average_cpus": float(os.cpu_count() or 0)}


def run_comparison(*, seed: int, **params: Any) -> CaseResult:
    """One case (see the module docstring)."""
    replay = Replay.of(params, seed)
    result = replay.result
    keep = result.t >= params["skip"] - 1e-12
    trace, step_time, estimator = _timed_pass(params, replay)
    provides = estimator.provides
    truth, errors = estimator_metrics(
        trace, keep, theta=result.theta if "theta" in provides else None,
        omega=result.omega if "omega" in provides else None, i_ab=result.i_ab if "i_ab" in provides else None,
    )  # fmt: skip
    metrics = {"sample_period_us": 1e6 * replay.drive.Ts, **solver_eps(estimator)}
    metrics |= timing_metrics(trace.solve_time, step_time, trace.iterations, keep) | load_average()
    metrics |= _accuracy_pass(params, replay)
    series = {"t": result.t, "solve_time": trace.solve_time, "step_time": step_time,
              "timed": timed_samples(trace.solve_time, keep), "ok": trace.ok}  # fmt: skip
    if "theta" in provides:
        reference = replay.run(make(params, replay.drive, params["reference"], reference=True))
        diff = np.degrees(wrap_to_pi(trace.theta_hat - reference.theta_hat))
        metrics["theta_diff_rms_deg"] = rms(diff[keep])
        series.update(theta_diff_deg=diff, theta_err_deg=errors["theta_err_deg"])
    metrics["flagged_fraction"] = truth["flagged_fraction"]
    metrics |= {k: truth[k] for k in ("theta_err_rms_deg", "omega_err_rms", "i_err_rms") if k in truth}
    return CaseResult(metrics=metrics, series=series)


METRICS = (
    "sample_period_us",
    "eps_abs",
    "eps_rel",
    *(f"{what}_{tag}_us" for what in ("solve_time", "step_time", "overhead") for tag, _ in QUANTILES),
    "load_average_1min",
    "load_average_cpus",
    "iterations_p50",
    "iterations_max",
    "kkt_windows",
    "kkt_error_p50",
    "kkt_error_max",
    "theta_diff_rms_deg",
    "flagged_fraction",
    "theta_err_rms_deg",
    "omega_err_rms",
    "i_err_rms",
)


def _qp_estimators() -> tuple[str, ...]:
    return tuple(name for name in ESTIMATORS if estimator_entry(name).takes_solver)


def _backends() -> tuple[str, ...]:
    return tuple(solvers.available_solvers())


def _parameters() -> dict[str, Param]:
    """The open-loop simulation's parameters (no feedback), the backend and the comparison's own."""
    params = {k: v for k, v in SIMULATION_KINDS["open_loop"].parameters.items() if k != "feedback"}
    params["estimator"] = Param((str,), "mhe", "estimator that solves a QP", choices=_qp_estimators)
    params["solver"] = Param((str,), "kkt-riccati", "QP backend compared", choices=_backends)
    params["reference"] = Param(
        (str,), "kkt-riccati", "backend whose estimate the others are compared with", choices=_backends
    )
    params["matched_accuracy"] = Param(
        (bool,), True, "per-backend eps of matched_settings (false: the estimator's or solver_settings)"
    )
    params["kkt_every"] = Param(
        (int,), 1, "check every k-th window against its exact KKT point", low=1, high=1_000_000
    )
    params["target_error"] = Param(
        (float,), 1e-6, "relative error against the exact KKT point the report asks of every backend",
        low=0.0, high=1.0,
    )  # fmt: skip
    return params


def _check(params: Mapping[str, Any]) -> None:
    """Option errors, and a duration and skip that leave samples, before anything runs."""
    profile = get_profile(params["profile"])
    drive = build_drive(params["drive"], profile, params["motor"], params["plant"], params["controller"])
    duration = params["duration"] or profile.duration
    if duration < drive.Ts:
        raise ConfigError(f"duration = {duration!r}: shorter than one sample (Ts = {drive.Ts!r} s)")
    if params["skip"] >= duration:
        raise ConfigError(f"skip = {params['skip']!r}: must be < the run's duration {duration!r} s")
    if any(isinstance(event, EstimateOffset) for event in profile.events):
        raise ConfigError(
            f"profile = {params['profile']!r} resets the estimator mid-run (EstimateOffset); the comparison "
            "replays a recorded run and supports none"
        )
    make(params, drive, params["solver"])
    make(params, drive, params["reference"], reference=True)


CASE_KINDS = {
    "comparison": CaseKind(
        run=run_comparison,
        parameters=_parameters(),
        doc="one QP backend in the estimator on a sensor-fed log -> solve/step/overhead times, "
        "iterations, error against the exact KKT points, difference from the reference backend",
        check=_check,
        metrics=METRICS,
        figures=(step_time_figure,),
        report=(comparison_section,),
    ),
}

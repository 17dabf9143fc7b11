"""The problems of a run's cases: what the top of ``report.md`` and the terminal warn about.

Checked per case, over all of its finished seeds (a problem in any seed counts):

- flagged samples: ``flagged_fraction`` above :data:`FLAGGED_LIMIT`;
- lost or never gained lock: ``locked_fraction < 1``, ``resets > 0``, ``locked_50ms = 0`` or an
  infinite ``lock_time_s``, where the case kind reports them;
- non-finite metrics (NaN or infinite values);
- a turnaround above the sample period: the median per-sample time (the first of
  :data:`TIME_METRICS` the case has) above ``Ts``, where both are known. ``Ts`` comes from
  the metric ``sample_period_us``, else ``f_s_khz``, else the case parameter ``plant.Ts`` or
  ``Ts`` [s].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

#: a case flagging more than this fraction of its samples is a problem
FLAGGED_LIMIT = 0.01
#: per-sample time medians [us], most telling first: the turnaround compared with Ts
TIME_METRICS = (
    "turnaround_median_us",
    "step_time_p50_us",
    "step_time_median_us",
    "solve_time_median_us",
    "solve_time_p50_us",
)
#: what is checked, as the report says it when nothing is found
CHECKS = (
    f"flagged samples (`flagged_fraction` above {100 * FLAGGED_LIMIT:g} %)",
    "lost or never gained lock (`locked_fraction` < 1, `resets` > 0, `locked_50ms` = 0, "
    "infinite `lock_time_s`)",
    "non-finite metric values",
    "a per-sample turnaround (step or solve time median) above the sample period Ts",
)


@dataclass(frozen=True)
class CaseProblems:
    """The problems of one case, each one short phrase."""

    case: str
    problems: tuple[str, ...]

    def line(self) -> str:
        """The one terminal line for this case."""
        return f"warning: case {self.case}: " + "; ".join(self.problems)


def sample_period_us(metrics: Mapping[str, np.ndarray], params: Mapping[str, Any]) -> float | None:
    """The case's sample period [us], or ``None`` when neither its metrics nor its parameters say."""
    for name, scale in (("sample_period_us", 1.0), ("f_s_khz", None)):
        values = metrics.get(name)
        if values is not None and values.size and np.all(np.isfinite(values)):
            value = float(np.median(values))
            if value <= 0:
                return None
            return 1e3 / value if scale is None else value * scale
    plant = params.get("plant")
    for source in (plant if isinstance(plant, Mapping) else {}, params):
        ts = source.get("Ts")
        if isinstance(ts, int | float) and not isinstance(ts, bool) and ts > 0:
            return 1e6 * float(ts)
    return None


def _lock_problems(m: Mapping[str, np.ndarray]) -> list[str]:
    out = []
    locked = m.get("locked_fraction")
    if locked is not None and locked.size and float(np.nanmin(locked)) < 1.0:
        low = float(np.nanmin(locked))
        out.append("never locked" if low == 0.0 else f"locked only {100 * low:.1f} % of the time")
    resets = m.get("resets")
    if resets is not None and resets.size and float(np.nanmax(resets)) > 0:
        out.append(f"lost lock ({float(np.nanmax(resets)):.0f} resets)")
    early = m.get("locked_50ms")
    if early is not None and early.size and float(np.nanmin(early)) == 0.0:
        out.append("not locked within 50 ms")
    lock_time = m.get("lock_time_s")
    if lock_time is not None and np.any(np.isinf(lock_time)):
        out.append("never locked (lock_time_s = inf)")
    return out


def _time_problem(m: Mapping[str, np.ndarray], period: float | None) -> list[str]:
    if period is None:
        return []
    for name in TIME_METRICS:
        values = m.get(name)
        if values is None or not values.size or not np.all(np.isfinite(values)):
            continue
        median = float(np.median(values))
        if median > period:
            return [f"{name} = {median:.4g} us above Ts = {period:.4g} us ({median / period:.3g}x)"]
        return []
    return []


def case_problems(case: str, m: Mapping[str, np.ndarray], params: Mapping[str, Any]) -> CaseProblems:
    """The problems of ``case`` from its metrics (name -> values over seeds) and parameters."""
    found: list[str] = []
    flagged = m.get("flagged_fraction")
    if flagged is not None and flagged.size and np.any(np.isfinite(flagged)):
        worst = float(np.nanmax(flagged))
        if worst > FLAGGED_LIMIT:
            found.append(f"{100 * worst:.1f} % of samples flagged (limit {100 * FLAGGED_LIMIT:g} %)")
    found += _lock_problems(m)
    bad = [name for name, values in m.items() if not np.all(np.isfinite(values))]
    if bad:
        found.append("non-finite " + ", ".join(bad))
    found += _time_problem(m, sample_period_us(m, params))
    return CaseProblems(case, tuple(found))


def find_problems(table: pa.Table, params: Mapping[str, Mapping[str, Any]]) -> list[CaseProblems]:
    """The cases of the long ``table`` that have problems, in table order."""
    by_case: dict[str, dict[str, list[float]]] = {}
    columns = [table.column(name).to_pylist() for name in ("case", "metric", "value")]
    for case, metric, value in zip(*columns):
        by_case.setdefault(case, {}).setdefault(metric, []).append(math.nan if value is None else value)
    out = []
    for case, metrics in by_case.items():
        arrays = {name: np.asarray(v, dtype=float) for name, v in metrics.items()}
        found = case_problems(case, arrays, params.get(case, {}))
        if found.problems:
            out.append(found)
    return out


def problem_lines(problems: list[CaseProblems], n_cases: int) -> list[str]:
    """The report's "Problems" section."""
    lines = ["## Problems", ""]
    if not problems:
        lines += [f"No problems found in {n_cases} case(s). Checked:", ""]
        return lines + [f"- {check}" for check in CHECKS] + [""]
    lines += [f"{len(problems)} of {n_cases} case(s) have problems:", ""]
    lines += [f"- `{p.case}`: " + "; ".join(p.problems) for p in problems]
    return lines + ["", "Checked: " + "; ".join(CHECKS) + ".", ""]

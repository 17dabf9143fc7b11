"""Units and readable labels of metric names, for report tables, ``results.csv`` and figures.

:data:`UNITS` names the unit of every metric a built-in case kind declares; :func:`unit_of`
falls back on the name's suffix (``_us``, ``_deg``, ``_pct``, ``_khz``, ``_s``, ``_fraction``,
...) for metrics a kind computes without declaring them, and returns ``""`` when it cannot
tell. Angles are electrical degrees, speeds electrical rad/s. ``-`` marks a dimensionless
number, ``0-1`` a fraction of samples, ``0/1`` a yes/no flag.
"""

from __future__ import annotations

DEG = "el. deg"
RAD_S = "el. rad/s"
US = "us"
FRACTION = "0-1"
FLAG = "0/1"

UNITS: dict[str, str] = {
    "theta_err_rms_deg": DEG,
    "theta_err_max_deg": DEG,
    "theta_diff_rms_deg": DEG,
    "final_err_deg": DEG,
    "omega_err_rms": RAD_S,
    "omega_err_max": RAD_S,
    "omega_track_rms": RAD_S,
    "omega_err_rms_pu": "pu",
    "omega_err_max_pu": "pu",
    "i_err_rms": "A",
    "i_err_max": "A",
    "i_dq_track_rms": "A",
    "i_err_rms_pct": "% of rated",
    "i_err_max_pct": "% of rated",
    "r_pu_pct": "% (pu)",
    "sample_period_us": US,
    "solve_time_median_us": US,
    "solve_time_p50_us": US,
    "solve_time_p95_us": US,
    "solve_time_max_us": US,
    "step_time_p50_us": US,
    "step_time_p95_us": US,
    "step_time_max_us": US,
    "overhead_p50_us": US,
    "overhead_p95_us": US,
    "overhead_max_us": US,
    "turnaround_median_us": US,
    "turnaround_p95_us": US,
    "iterations_mean": "iterations",
    "iterations_p50": "iterations",
    "iterations_max": "iterations",
    "flagged_fraction": FRACTION,
    "locked_fraction": FRACTION,
    "resets": "count",
    "kkt_windows": "count",
    "kkt_error_p50": "-",
    "kkt_error_max": "-",
    "eps_abs": "-",
    "eps_rel": "-",
    "load_average_1min": "processes",
    "load_average_cpus": "CPUs",
    "lock_time_s": "s",
    "locked_50ms": FLAG,
    "pi_lock": FLAG,
    "raised": FLAG,
    "diverged": FLAG,
    "stable": FLAG,
    "rated_power_kw": "kW",
    "n_p": "pole pairs",
    "saliency": "L_q/L_d",
    "f_s_khz": "kHz",
}

#: name suffix -> unit, for metrics not in :data:`UNITS` (first match wins)
SUFFIX_UNITS: tuple[tuple[str, str], ...] = (
    ("_us", US),
    ("_deg", DEG),
    ("_pct", "%"),
    ("_khz", "kHz"),
    ("_kw", "kW"),
    ("_pu", "pu"),
    ("_samples", "samples"),
    ("_s", "s"),
    ("_fraction", FRACTION),
)
#: name prefix -> unit, for metrics not in :data:`UNITS` nor matched by a suffix
PREFIX_UNITS: tuple[tuple[str, str], ...] = (
    ("active_fraction_", FRACTION),
    ("active_newest_fraction_", FRACTION),
    ("omega_", RAD_S),
    ("i_", "A"),
)

#: readable titles of the common metrics (others: :func:`label_of` spells the name out)
LABELS: dict[str, str] = {
    "theta_err_rms_deg": "angle error, RMS",
    "theta_err_max_deg": "angle error, max",
    "theta_diff_rms_deg": "angle difference from the reference backend, RMS",
    "omega_err_rms": "speed error, RMS",
    "omega_err_max": "speed error, max",
    "i_err_rms": "current error, RMS",
    "i_err_max": "current error, max",
    "i_dq_track_rms": "current tracking error, RMS",
    "omega_track_rms": "speed tracking error, RMS",
    "solve_time_median_us": "solver time, median",
    "solve_time_p50_us": "solver time, median",
    "solve_time_p95_us": "solver time, 95th percentile",
    "solve_time_max_us": "solver time, max",
    "step_time_p50_us": "step time, median",
    "step_time_p95_us": "step time, 95th percentile",
    "step_time_max_us": "step time, max",
    "overhead_p50_us": "step time outside the solver, median",
    "overhead_p95_us": "step time outside the solver, 95th percentile",
    "overhead_max_us": "step time outside the solver, max",
    "turnaround_median_us": "turnaround per sample, median",
    "turnaround_p95_us": "turnaround per sample, 95th percentile",
    "iterations_mean": "solver iterations, mean",
    "iterations_p50": "solver iterations, median",
    "iterations_max": "solver iterations, max",
    "flagged_fraction": "flagged samples",
    "locked_fraction": "samples locked",
    "resets": "resets (lock lost)",
    "sample_period_us": "sample period Ts",
    "kkt_error_p50": "error against the exact KKT point, median",
    "kkt_error_max": "error against the exact KKT point, max",
    "lock_time_s": "time to lock",
    "pi_lock": "locked on theta + pi",
}


def unit_of(name: str) -> str:
    """The unit of metric ``name`` (``""`` when unknown)."""
    if name in UNITS:
        return UNITS[name]
    for suffix, unit in SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    for prefix, unit in PREFIX_UNITS:
        if name.startswith(prefix):
            return unit
    return ""


def with_unit(name: str) -> str:
    """``name [unit]`` (the name alone when the unit is unknown): a table column header."""
    unit = unit_of(name)
    return f"{name} [{unit}]" if unit else name


def label_of(name: str) -> str:
    """A readable title of metric ``name`` with its unit, e.g. ``"speed error, RMS [el. rad/s]"``."""
    label = LABELS.get(name)
    if label is None:
        label = name.replace("_", " ")
        for suffix in (" us", " deg", " pct", " khz", " kw", " s"):
            if label.endswith(suffix) and unit_of(name):
                label = label[: -len(suffix)]
                break
    unit = unit_of(name)
    return f"{label} [{unit}]" if unit else label

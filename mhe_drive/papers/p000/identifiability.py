r"""Paper 000's identifiability and convexity analysis (section IV, Theorem 1, Corollary 1,
Theorem 5, Figs. 3-4) on a ``(theta, omega)`` grid; no simulation.

- ``det J_h`` of the two-sample output map: closed form (Theorem 1) against a numeric
  reference (``J_h``'s rows in extended precision; float64 ``np.linalg.det`` is also reported,
  pointwise and normwise, and loses relative accuracy near the zero set), its value at
  standstill (zero, Corollary 1), its zeros per electrical period at 1400 rpm against eq. 21,
  and its condition number at 1400 rpm (also for an isotropic machine, ``L_d = L_q``).
- ``det H`` of the Hessian of 000 eq. 20 with ``rho = 0`` and ``rho > 0`` (Theorem 5:
  positive definite for ``rho > 0``), its smallest eigenvalue and the positive-definite
  fraction of the grid.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from formulations.virtual_flux import FILTER_METRICS, VirtualFluxModel
from formulations.virtual_flux_analysis import (
    det_hessian,
    det_jacobian,
    det_jacobian_extended,
    jacobian_condition,
    jacobian_grid,
    min_hessian_eigenvalue,
    singular_positions,
)
from mhe_drive.drive.profiles import rpm_to_omega
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.experiments.cases import CaseResult, Param
from mhe_drive.papers.p000.reference import DRIVE

PHASE_NAMES = ("a", "b", "c")

PARAMETERS = {
    "speed_rpm_max": Param((float,), 1800.0, "grid speed range +- [rpm]", low=1.0),
    "n_theta": Param((int,), 181, "grid angles over one electrical period", low=8, high=2000),
    "n_omega": Param((int,), 121, "grid speeds (odd: includes standstill)", low=3, high=2000),
    "rho": Param((float,), 10.0, "filter-term weight of the rho > 0 Hessian", low=1e-12),
    "filter_metric": Param((str,), "flux", "filter-term metric", FILTER_METRICS),
    "phase": Param((str,), "a", "sensed phase", PHASE_NAMES),
}


def _jacobian_metrics(
    base: VirtualFluxModel, closed: np.ndarray, TH: np.ndarray, OM: np.ndarray
) -> tuple[dict[str, float], np.ndarray]:
    """Relative error of the closed form (and of float64 ``det``) against the extended-precision
    reference, where the reference is not tiny; the reference itself."""
    numeric = det_jacobian_extended(base, TH, OM)
    Jh = jacobian_grid(base, TH, OM)
    det64 = np.linalg.det(Jh)
    big = np.abs(numeric) > 1e-6 * np.max(np.abs(numeric))
    rel = np.abs(closed[big] - numeric[big]) / np.abs(numeric[big])
    rel64 = np.abs(det64[big] - numeric[big]) / np.abs(numeric[big])
    row_scale = np.linalg.norm(Jh[..., 0, :], axis=-1) * np.linalg.norm(Jh[..., 1, :], axis=-1)
    metrics = {
        "det_rel_err_max": float(np.max(rel)),
        "det_float64_rel_err_max": float(np.max(rel64)),
        "det_float64_normwise_err_max": float(np.max(np.abs(det64 - numeric) / row_scale)),
    }
    return metrics, numeric


def _zeros_at_1400rpm(base: VirtualFluxModel, theta: np.ndarray, n_p: int) -> dict[str, float]:
    """Sign changes of ``det J_h`` over one period at 1400 rpm against eq. 21's angles, and the
    condition number of ``J_h`` there (also with ``L_d = L_q``)."""
    w_1400 = rpm_to_omega(1400.0, n_p)
    fine = np.linspace(0.0, 2.0 * np.pi, 100_001)
    det_fine = det_jacobian(fine, w_1400, L_d=base.L_d, L_q=base.L_q, Ts=base.Ts, phase=base.phase)
    crossings = fine[:-1][np.sign(det_fine[:-1]) != np.sign(det_fine[1:])]
    zeros = singular_positions(w_1400, L_d=base.L_d, L_q=base.L_q, Ts=base.Ts, phase=base.phase)
    zero_gap = float(np.max(np.abs(np.sort(crossings) - zeros))) if crossings.size == zeros.size else math.inf
    cond_1400 = jacobian_condition(base, theta, w_1400)
    L_iso = 0.5 * (base.L_d + base.L_q)
    cond_iso = jacobian_condition(replace(base, L_d=L_iso, L_q=L_iso), theta, w_1400)
    return {
        "zeros_per_period_1400rpm": float(crossings.size),
        "zeros_eq21_max_gap_rad": zero_gap,
        "cond_1400rpm_min": float(np.min(cond_1400)),
        "cond_1400rpm_median": float(np.median(cond_1400)),
        "cond_1400rpm_isotropic_median": float(np.median(cond_iso)),
    }


def run_identifiability(
    *, seed: int, speed_rpm_max: float, n_theta: int, n_omega: int, rho: float, filter_metric: str, phase: str
) -> CaseResult:
    """``det J_h`` (closed form and numeric), its zeros, its condition number and ``det H`` on a grid.

    ``seed`` is unused: the analysis is deterministic.
    """
    del seed
    drive = drive_parameters(DRIVE)
    m = drive.motor
    s = PHASE_NAMES.index(phase)
    base = VirtualFluxModel(
        L_d=m.L_d, L_q=m.L_q, psi_f=m.psi_f, Ts=drive.Ts, phase=s, filter_metric=filter_metric
    )
    w_max = rpm_to_omega(speed_rpm_max, m.n_p)
    theta = np.linspace(0.0, 2.0 * np.pi, n_theta)
    omega = np.linspace(-w_max, w_max, n_omega)
    TH, OM = np.meshgrid(theta, omega)
    closed = det_jacobian(TH, OM, L_d=m.L_d, L_q=m.L_q, Ts=drive.Ts, phase=s)
    metrics, numeric = _jacobian_metrics(base, closed, TH, OM)
    det_H0 = det_hessian(base, TH, OM)
    with_rho = replace(base, rho=rho)
    det_Hr = det_hessian(with_rho, TH, OM)
    eig_r = min_hessian_eigenvalue(with_rho, TH, OM)
    standstill = np.abs(omega) == np.min(np.abs(omega))
    metrics["det_standstill_max_abs"] = float(np.max(np.abs(closed[standstill])))
    metrics.update(_zeros_at_1400rpm(base, theta, m.n_p))
    metrics.update(
        det_H_rho0_min=float(np.min(det_H0)),
        det_H_rho_min=float(np.min(det_Hr)),
        eig_H_rho_min=float(np.min(eig_r)),
        pd_fraction_rho0=float(np.mean(min_hessian_eigenvalue(base, TH, OM) > 1e-9 * np.max(eig_r))),
        pd_fraction_rho=float(np.mean(eig_r > 0)),
    )
    series = {
        "theta": TH.ravel(),
        "omega": OM.ravel(),
        "det_J": closed.ravel(),
        "det_J_numeric": numeric.ravel(),
        "det_H_rho0": det_H0.ravel(),
        "det_H_rho": det_Hr.ravel(),
    }
    return CaseResult(metrics, series)

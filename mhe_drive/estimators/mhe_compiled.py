r"""The ``mhe`` estimator's compiled step (:mod:`mhe_drive.estimators.compiled`): its state as the
arrays :func:`mhe_drive._mhe_loop_kernels.run_mhe_loop` takes.

:func:`compiled_step` gathers :class:`~mhe_drive.estimators.mhe.MHEEstimator`'s own arrays
(views, updated in place by the kernel: the window's stage arrays and Kalman filter, the
transitions, the Q-PLL, the lock monitor, the scalar state) into :class:`WindowArrays`,
:class:`StepArrays`, the constants :class:`StepParameters` and ``kkt-riccati``'s
:class:`~solvers.kkt._riccati_fast_kernels.FastArrays`; after the run a hook hands the solver its scalar
state back. The compiled step covers the configurations on ``kkt-riccati`` without
``activity`` and without ``acquisition``; for the others it is ``None`` and the Python
:meth:`~mhe_drive.estimators.mhe.MHEEstimator.step` runs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mhe_drive.estimators._common import check_phase_count
from mhe_drive.estimators.base import Measurement
from mhe_drive.estimators.compiled import MHE, CompiledOutputs, CompiledStep
from solvers import verify
from solvers.errors import SolverUsageError
from solvers.kkt.riccati import RiccatiKKTSolver

if TYPE_CHECKING:
    from mhe_drive.estimators.mhe import MHEEstimator


class WindowArrays(NamedTuple):
    """The window's arrays (:class:`formulations.mhe.MHEWindow`) and constants, empty
    stand-ins for the stage fields a load leaves unchanged, and the advance's scratch."""

    flags: np.ndarray
    x_filt: np.ndarray
    P_filt: np.ndarray
    prior_x: np.ndarray
    prior_P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    Q: np.ndarray
    q: np.ndarray
    R: np.ndarray
    r: np.ndarray
    C: np.ndarray
    d_lb: np.ndarray
    d_ub: np.ndarray
    x_lb: np.ndarray
    x_ub: np.ndarray
    w_lb: np.ndarray
    w_ub: np.ndarray
    y_win: np.ndarray
    valid_win: np.ndarray
    prev: np.ndarray
    Q_w: np.ndarray
    R_v: np.ndarray
    R_inv: np.ndarray
    v_lb: np.ndarray
    v_ub: np.ndarray
    Pi_0: np.ndarray
    zero_x: np.ndarray
    zero_y: np.ndarray
    zero_win: np.ndarray
    empty2: np.ndarray
    empty3: np.ndarray
    work: np.ndarray


class StepArrays(NamedTuple):
    """The estimator's arrays: scalar state (``S_K`` ...), transitions ``F, c`` and the
    plant's ``A_d, B_d u``, input ``u``, the window's inputs, the estimate ``x``, the Q-PLL
    and lock monitor states, ``lam_nom``, and scratch for ``y`` and ``x_T``."""

    s: np.ndarray
    F: np.ndarray
    cF: np.ndarray
    A_plant: np.ndarray
    b_plant: np.ndarray
    u: np.ndarray
    u_win: np.ndarray
    x: np.ndarray
    pll: np.ndarray
    mon: np.ndarray
    mon_par: np.ndarray
    lam_nom: np.ndarray
    y: np.ndarray
    x_T: np.ndarray


class StepParameters(NamedTuple):
    """The constants of the step (units as in :mod:`mhe_drive.estimators.mhe`)."""

    N: int
    terms: int
    Ts: float
    R: float
    L_q: float
    kappa: float
    zeta: float
    omega_c: float
    dv: float
    band: float
    i_limit: float
    v_limit: float
    x_limit: float
    I_c: float
    omega_low: float
    K_p: float
    K_i: float
    arrival_scale: float
    psi_min: float
    delta_rtol: float
    single: bool
    integrator_speed: bool
    plant: bool
    prior_window: bool
    has_v: bool
    n_psi: bool
    latest: bool
    acquisition: bool


def _window_arrays(est: MHEEstimator) -> WindowArrays:
    win, wts, bnd = est.window, est.window.weights, est.window.bounds
    N = win.N
    return WindowArrays(
        win.flags, win.x_filt, win.P_filt, win.prior_x, win.prior_P, win.A, win.B, win.c, win.Q, win.q,
        win.R, win.r, win.C, win.d_lb, win.d_ub, win.x_lb, win.x_ub, win.w_lb, win.w_ub, win.y_win,
        win.valid_win, win.prev_buffer, np.asarray(wts.Q_w, dtype=float), np.asarray(wts.R_v, dtype=float),
        win.R_inv, np.asarray(bnd.v_lb, dtype=float), np.asarray(bnd.v_ub, dtype=float),
        np.asarray(wts.Pi_0, dtype=float), np.zeros(4), np.zeros(2), np.zeros((N + 1, 4)),
        np.empty((0, 0)), np.empty((0, 0, 0)), win.work,
    )  # fmt: skip


def _parameters(est: MHEEstimator) -> StepParameters:
    cfg, m, win = est.config, est.motor, est.window
    return StepParameters(
        cfg.N, cfg.terms, est.Ts, m.R, m.L_q, cfg.kappa, cfg.zeta, est._omega_c, float(cfg.inverter_dv),
        float(cfg.inverter_band), est.i_limit, est.v_limit, est.x_limit, m.psi_f / m.L_q, est.omega_low,
        est.pll.K_p, est.pll.K_i, win.arrival_scale, float(win.bounds.psi_min), verify.CONVEXITY_RTOL,
        est._single, est._integrator_speed, est._plant, win.prior == "window", win.n_v > 0,
        win.n_psi > 0, cfg.window_speed == "latest", cfg.acquisition,
    )  # fmt: skip


def compiled_step(est: MHEEstimator) -> CompiledStep | None:
    """The step of ``est`` over its own arrays for :func:`~mhe_drive._mhe_loop_kernels.
    run_mhe_loop`, or ``None`` for a configuration it does not cover (module docstring)."""
    cfg = est.config
    solver = est.solver
    if not isinstance(solver, RiccatiKKTSolver) or cfg.activity or cfg.acquisition or est.acquiring:
        return None
    try:
        sol = solver.fast_arrays()
    except SolverUsageError:  # not set up: allocate the buffers (set up again at the first full window)
        solver.setup(est.window.staged())
        sol = solver.fast_arrays()
    e = StepArrays(
        est._s, est._F, est._c, est._A_plant, est._b_plant, est._u, est._u_win, est._x, est.pll.state,
        est.monitor.state, est.monitor.par, est._lam_nom, np.empty(2), np.empty(4),
    )  # fmt: skip

    def check_first(meas: Measurement) -> None:
        if est.k == 0:
            check_phase_count("mhe", meas)

    def adopt(outputs: CompiledOutputs) -> None:
        solver.adopt_fast_state(sol.state)

    return CompiledStep(
        MHE, (_window_arrays(est), e, _parameters(est), sol), check_first=check_first, hooks=(adopt,)
    )

r"""The active-flux MHE window as a stage-wise QP, with its Kalman arrival cost (paper 001).

Model (001 eq. 15), for the window ``k = T-N .. T``::

    x_{k+1} = A_d,k x_k + B_d,k u_k + w_k + L_k (y_k - C x_k) = F_k x_k + w_k + c_k
    F_k = A_d,k - L_k C,      c_k = B_d,k u_k + L_k y_k,      v_k = y_k - C x_k

with ``A_d, B_d, L`` from :mod:`formulations.active_flux` at the speed estimate of sample
``k``. Cost (001 eq. 19, halved, which leaves the minimizer unchanged)::

    1/2 ||x_{T-N} - xbar||^2_{Pi^-1} + 1/2 sum_{k=T-N}^{T} ||y_k - C x_k||^2_{R_v^-1}
                                     + 1/2 sum_{k=T-N}^{T-1} ||w_k||^2_{Q_w^-1}

subject to boxes ``x_lb <= x_k <= x_ub``, ``w_lb <= w_k <= w_ub`` and ``v_lb <= v_k <= v_ub``,
the last written as bounds on ``C x_k``: ``y_k - v_ub <= C x_k <= y_k - v_lb``; optionally a
polygon bound on the active-flux states, ``|cos(phi_j) x_3 + sin(phi_j) x_4| <= psi_max``
for ``phi_j = pi j / M`` (a ``2M``-gon around the circle of radius ``psi_max``); and
optionally a lower bound on the active-flux magnitude, ``|(x_3, x_4)| >= psi_min``, which is
not convex: it is imposed on its tangent half-plane ``cos(phi_k) x_3 + sin(phi_k) x_4 >= psi_min``
at a direction ``phi_k`` per stage given by the caller (the previous window's estimate of
that sample, see :meth:`MHEWindow.set_flux_halfplanes`).

As a :class:`~solvers.problem.StagedQP` (stages ``0..N`` are samples ``T-N..T``):
``A_k = F_k``, ``B_k = I``, ``c_k``, ``Q_k = C' R_v^-1 C`` (plus ``Pi^-1`` at stage 0),
``q_k = -C' R_v^-1 y_k`` (plus ``-Pi^-1 xbar`` at stage 0), ``R_k = Q_w^-1``, ``r_k = 0``;
the rows of ``C_k`` are ``[C (if a residual bound); polygon; flux half-plane (if psi_min)]``.

Arrival cost (001 eq. 20): ``Pi`` is the Kalman prior covariance of ``x_{T-N}``,

    Pi_{k+1} = Q_w + M Pi_k M' - M Pi_k C' (R_v + C Pi_k C')^-1 C Pi_k M',

from a Kalman filter run alongside on the model chosen by ``arrival_model``:

- ``"window"`` (the default): ``M = F_k``, the window's own model, Luenberger term included.
  This is the exact arrival cost of the unconstrained problem (Rao and Rawlings): with the
  filter's prediction as the prior mean the unconstrained window returns the Kalman filter's
  estimate exactly, whatever ``N``.
- ``"plant"``: ``M = A_d,k``, eq. 20 as printed (``A``, the plant without the Luenberger term).
  The filter alongside is then the textbook Kalman filter of the plant,
  ``x_{k+1} = A_d,k x_k + B_d,k u_k + w_k``, ``y_k = C x_k + v_k``, with the same ``Q_w, R_v``;
  its prediction ``xbar_{T-N}`` and covariance ``Pi_{T-N}`` summarize the samples before the
  window for a model without the feedback ``L_k (y_k - C x_k)``. The window's model has it:
  its dynamics use ``y_k`` as an input besides weighing it as a measurement, so the data
  before ``T-N`` are not summarized exactly. The unconstrained window is then the Kalman
  filter of the window's model restarted at ``T-N`` from the plant filter's
  ``(xbar_{T-N}, Pi_{T-N})``; it differs from the exact one by how much that filter still
  remembers of its start after ``N`` samples, which decays as ``N`` grows.

The prior mean ``xbar`` is either that filter's prediction of ``x_{T-N}``
(``prior="kalman"``) or the previous window's estimate of ``x_{T-N}`` (``prior="window"``,
the usual practical choice; the filter's prediction is used when the previous window failed
or did not exist yet). Before the window is full the estimate is the filter's.

A sample without a measurement (``valid = False``) has no output cost, no residual bound
and no Luenberger term at that stage (``L_k = 0``), and the Kalman filter skips its update.

The covariances and constraint sets are :mod:`formulations.mhe_parameters`, the activity of
a window solution's bounds :mod:`formulations.mhe_activity`; the compiled kernels (Kalman
filter, window shift, restaging) :mod:`formulations._mhe_kernels`.

Units: currents and flux states in A, ``w`` in A per sample, weights in 1/A^2.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from formulations._mhe_kernels import (
    advance_window,
    flux_halfplanes,
    kalman_predict,
    kalman_update,
    restage_at_speed,
)
from formulations.mhe_parameters import NW, NX, NY, MHEBounds, MHEWeights
from solvers import StagedQP
from solvers.errors import InvalidProblemError

__all__ = [
    "ARRIVAL_MODELS",
    "C_OUT",
    "PRIORS",
    "MHEWindow",
    "kalman_predict",
    "kalman_update",
    "restage_at_speed",
]

PRIORS = ("kalman", "window")
ARRIVAL_MODELS = ("window", "plant")
C_OUT = np.hstack([np.eye(NY), np.zeros((NY, NX - NY))])


class MHEWindow:
    r"""The MHE window of 001 eq. 15-20 kept as preallocated stage arrays, with its Kalman filter.

    Per sample ``T`` the caller hands the transition of the previous step and the new
    measurement to :meth:`advance`; the stage arrays (``A, c, Q, q, d_lb, d_ub``; ``B, R, r``
    and the boxes are constant) are shifted and rewritten in place by a compiled kernel.
    Until ``N + 1`` samples have been seen the window is not ``full`` and the estimate is
    the Kalman filter's (the unconstrained MHE over the samples seen so far).

    Parameters
    ----------
    N
        Horizon: decisions ``x_{T-N..T}``, ``w_{T-N..T-1}`` (``N >= 1``).
    weights
        :class:`MHEWeights`.
    bounds
        :class:`MHEBounds`.
    prior
        ``"kalman"`` or ``"window"`` (see the module docstring).
    arrival_scale
        The arrival cost's covariance is ``arrival_scale Pi`` (``>= 1``): 1 is the
        Kalman covariance of eq. 20; larger values make it an approximate, less informative
        one, which leaves more of the estimate to the window's own data.
    arrival_model
        ``"window"`` or ``"plant"``: the model the Kalman filter alongside runs on (see the
        module docstring); with ``"plant"`` :meth:`advance` needs the plant's transition.
    """

    def __init__(
        self,
        N: int,
        weights: MHEWeights,
        bounds: MHEBounds,
        prior: Literal["kalman", "window"],
        arrival_scale: float = 1.0,
        arrival_model: Literal["window", "plant"] = "window",
    ):
        _check_window_options(N, prior, arrival_model, arrival_scale)
        self.N = N
        self.weights = weights
        self.bounds = bounds
        self.prior = prior
        self.arrival_model = arrival_model
        self.arrival_scale = float(arrival_scale)
        self.R_inv = np.linalg.inv(weights.R_v)
        self.n_v = NY if bounds.has_v else 0
        self.n_poly = bounds.n_poly_rows
        self.n_psi = 1 if bounds.psi_min > 0 else 0
        self.nc = self.n_v + self.n_poly + self.n_psi
        self.C, self.d_lb, self.d_ub = _constraint_rows(N, bounds, self.n_v, self.n_poly, self.n_psi)
        self.A = np.zeros((N, NX, NX))
        self.B = np.broadcast_to(np.eye(NX), (N, NX, NW)).copy()
        self.c = np.zeros((N, NX))
        self.Q = np.zeros((N + 1, NX, NX))
        self.q = np.zeros((N + 1, NX))
        self.R = np.broadcast_to(np.linalg.inv(weights.Q_w), (N, NW, NW)).copy()
        self.R = 0.5 * (self.R + self.R.transpose(0, 2, 1))
        self.r = np.zeros((N, NW))
        self.x_lb = np.broadcast_to(bounds.x_lb, (N + 1, NX)).copy()
        self.x_ub = np.broadcast_to(bounds.x_ub, (N + 1, NX)).copy()
        self.w_lb = np.broadcast_to(bounds.w_lb, (N, NW)).copy()
        self.w_ub = np.broadcast_to(bounds.w_ub, (N, NW)).copy()
        self.y_win = np.zeros((N + 1, NY))
        self.valid_win = np.zeros(N + 1, dtype=np.bool_)
        self._zero_x = np.zeros(NX)
        self._zero_y = np.zeros(NY)
        self._zero_win = np.zeros((N + 1, NX))
        self._template = self.staged()
        #: the state a compiled step shares (updated in place): ``[count, first, has_prev]``
        self.flags = np.zeros(3)
        self.x_filt = np.zeros(NX)
        self.P_filt = np.zeros((NX, NX))
        # Kalman priors (xbar_k, Pi_k) of the samples in the window, oldest first.
        self.prior_x = np.zeros((N + 1, NX))
        self.prior_P = np.zeros((N + 1, NX, NX))
        #: the last window solution (:attr:`prev_solution` while ``flags[2]``)
        self.prev_buffer = np.zeros((N + 1, NX))
        #: scratch of the compiled advance (:func:`~formulations._mhe_kernels.advance_window`)
        self.work = np.zeros((4, NX, NX))
        self.reset(np.zeros(NX))

    # -- state ---------------------------------------------------------------------------

    def reset(self, x0: np.ndarray, Pi_0: np.ndarray | None = None) -> None:
        """Start over from the prior ``x0`` [A] with covariance ``Pi_0`` (default ``weights.Pi_0``)."""
        self.flags[:] = (0.0, 1.0, 0.0)
        self.x_filt[:] = np.asarray(x0, dtype=float)
        self.P_filt[:] = np.asarray(self.weights.Pi_0 if Pi_0 is None else Pi_0, dtype=float)
        self.prior_x[:] = 0.0
        self.prior_P[:] = 0.0
        self.valid_win[:] = False
        self.A[:] = 0.0
        self.c[:] = 0.0

    @property
    def count(self) -> int:
        """Samples seen since the last reset."""
        return int(self.flags[0])

    @property
    def prev_solution(self) -> np.ndarray | None:
        """The last window solution ``(N+1, 4)`` (:meth:`record_solution`; a view, rewritten
        by the next one), ``None`` when the last solve failed or none was made yet."""
        return self.prev_buffer if self.flags[2] else None

    @property
    def full(self) -> bool:
        """Whether ``N + 1`` samples have been seen (the window QP is defined)."""
        return self.count >= self.N + 1

    def advance(
        self,
        F_prev: np.ndarray,
        c_prev: np.ndarray,
        y: np.ndarray,
        valid: bool,
        A_prev: np.ndarray | None = None,
        b_prev: np.ndarray | None = None,
    ) -> None:
        """Move to the next sample.

        Parameters
        ----------
        F_prev, c_prev
            Transition ``x_T = F x_{T-1} + c + w`` of the step just ended, ``(4, 4)`` and
            ``(4,)`` float arrays (ignored at the first sample, whose prior is the initial state).
        y
            Measurement ``i_ab`` at ``t_T`` [A] (ignored if not ``valid``).
        valid
            Whether ``y`` is a measurement.
        A_prev, b_prev
            With ``arrival_model = "plant"`` (and only then): the plant's transition
            ``x_T = A_d x_{T-1} + B_d u_{T-1} + w`` of the same step, ``A_d`` and ``B_d u``.
        """
        M_prev, m_prev = self._arrival_transition(F_prev, c_prev, A_prev, b_prev)
        self.flags[0] += 1.0
        use_prev1 = self.prior == "window" and bool(self.flags[2])
        advance_window(
            F_prev,
            c_prev,
            M_prev,
            m_prev,
            y if valid else self._zero_y,
            bool(valid),
            bool(self.flags[1]),
            self.weights.Q_w,
            self.weights.R_v,
            self.R_inv,
            self.x_filt,
            self.P_filt,
            self.prior_x,
            self.prior_P,
            self.A,
            self.c,
            self.Q,
            self.q,
            self.d_lb,
            self.d_ub,
            self.y_win,
            self.valid_win,
            self.bounds.v_lb,
            self.bounds.v_ub,
            self.n_v > 0,
            self.count >= self.N + 1,
            self.prev_buffer[1] if use_prev1 else self._zero_x,
            use_prev1,
            self.arrival_scale,
            self.work,
            self.N,
            NX,
        )
        self.flags[1] = 0.0

    def _arrival_transition(
        self, F_prev: np.ndarray, c_prev: np.ndarray, A_prev: np.ndarray | None, b_prev: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(M, m)`` of the arrival model ``x_T = M x_{T-1} + m`` for the filter alongside:
        the window's transition, or the plant's with ``arrival_model = "plant"``."""
        if self.arrival_model == "plant":
            if A_prev is None or b_prev is None:
                raise InvalidProblemError('arrival_model "plant": advance needs A_prev and b_prev')
            return A_prev, b_prev
        if A_prev is not None or b_prev is not None:
            raise InvalidProblemError('A_prev and b_prev are only taken with arrival_model "plant"')
        return F_prev, c_prev

    def set_flux_halfplanes(self, F_prev: np.ndarray, c_prev: np.ndarray, x_prev: np.ndarray) -> None:
        """Tangent half-planes of the flux lower bound for the current window (no effect
        without ``bounds.psi_min``).

        Stage ``k`` takes the direction of the previous window's estimate of the same sample,
        the newest stage that of the prediction ``F_prev x_prev + c_prev`` (``x_prev`` the
        previous estimate [A]); without a previous window every stage takes the Kalman
        estimate's direction.
        """
        if not self.n_psi:
            return
        prev = self.prev_solution
        flux_halfplanes(
            prev if prev is not None else self._zero_win,
            prev is not None,
            F_prev,
            c_prev,
            x_prev,
            self.x_filt,
            self.C,
            self.d_lb,
            self.bounds.psi_min,
        )

    def record_solution(self, x: np.ndarray | None) -> None:
        """Remember this sample's window states ``(N+1, 4)`` (``None`` when the solve failed)."""
        if x is None:
            self.flags[2] = 0.0
        else:
            self.prev_buffer[:] = x
            self.flags[2] = 1.0

    # -- views of the QP -----------------------------------------------------------------

    def staged(self) -> StagedQP:
        """The current window as a :class:`StagedQP` (copies of the stage arrays)."""
        return StagedQP(
            A=self.A,
            B=self.B,
            c=self.c,
            Q=self.Q,
            q=self.q,
            R=self.R,
            r=self.r,
            x_lb=self.x_lb,
            x_ub=self.x_ub,
            w_lb=self.w_lb,
            w_ub=self.w_ub,
            C=self.C,
            d_lb=self.d_lb,
            d_ub=self.d_ub,
        )

    @property
    def row_groups(self) -> dict[str, np.ndarray]:
        """Canonical row indices by group (``StagedQP.row_groups`` of this window's shape)."""
        return self._template.row_groups

    @property
    def template(self) -> StagedQP:
        """A window of this shape (for index maps)."""
        return self._template


def _check_window_options(N: object, prior: object, arrival_model: object, arrival_scale: object) -> None:
    """The checks of :class:`MHEWindow`'s arguments (:class:`InvalidProblemError`)."""
    if isinstance(N, bool) or not isinstance(N, int) or N < 1:
        raise InvalidProblemError(f"N must be an int >= 1, got {N!r}")
    if prior not in PRIORS:
        raise InvalidProblemError(f"prior must be one of {PRIORS}, got {prior!r}")
    if arrival_model not in ARRIVAL_MODELS:
        raise InvalidProblemError(f"arrival_model must be one of {ARRIVAL_MODELS}, got {arrival_model!r}")
    a = arrival_scale
    if isinstance(a, bool) or not isinstance(a, int | float) or not (math.isfinite(a) and a >= 1):
        raise InvalidProblemError(f"arrival_scale must be a finite number >= 1, got {arrival_scale!r}")


def _constraint_rows(
    N: int, bounds: MHEBounds, nv: int, M: int, n_psi: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``C_k (N+1, nc, 4)`` and its bounds ``d_lb, d_ub (N+1, nc)``: the rows ``[C (nv = 2
    if a residual bound, else 0); polygon (M rows); flux half-plane (n_psi = 1 or 0)]`` of
    the module docstring. The ``C x`` rows get their bounds from the data in
    :meth:`MHEWindow.advance`; the half-plane row starts inactive (no direction known yet)."""
    nc = nv + M + n_psi
    C = np.zeros((N + 1, nc, NX))
    if nv:
        C[:, :NY, :NY] = np.eye(NY)
    phi = np.pi * np.arange(M) / max(M, 1)
    C[:, nv : nv + M, 2] = np.cos(phi)
    C[:, nv : nv + M, 3] = np.sin(phi)
    d_lb = np.zeros((N + 1, nc))
    d_ub = np.zeros((N + 1, nc))
    d_lb[:, nv : nv + M] = -bounds.psi_max
    d_ub[:, nv : nv + M] = bounds.psi_max
    if n_psi:
        C[:, -1, 2] = 1.0
        d_lb[:, -1] = -np.inf
        d_ub[:, -1] = np.inf
    return C, d_lb, d_ub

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

Units: currents and flux states in A, ``w`` in A per sample, weights in 1/A^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np

from formulations.active_flux import luenberger_transition
from solvers import ACTIVE_TOL, QPSolution, StagedQP

NX = 4
NW = 4
NY = 2
PRIORS = ("kalman", "window")
ARRIVAL_MODELS = ("window", "plant")
C_OUT = np.hstack([np.eye(NY), np.zeros((NY, NX - NY))])


@dataclass(frozen=True, eq=False)
class MHEWeights:
    """Covariances of the MHE (001 eq. 16-20).

    Attributes
    ----------
    Q_w : ndarray (4, 4)
        Process-noise covariance of ``w_k`` [A^2].
    R_v : ndarray (2, 2)
        Measurement-noise covariance of ``v_k`` [A^2].
    Pi_0 : ndarray (4, 4)
        Covariance of the initial state [A^2].
    """

    Q_w: np.ndarray
    R_v: np.ndarray
    Pi_0: np.ndarray

    def __post_init__(self) -> None:
        for name, n in (("Q_w", NX), ("R_v", NY), ("Pi_0", NX)):
            M = np.array(getattr(self, name), dtype=float)
            if M.shape != (n, n):
                raise ValueError(f"MHEWeights.{name} must have shape ({n}, {n}), got {M.shape}")
            if not np.all(np.isfinite(M)) or np.max(np.abs(M - M.T)) > 1e-12 * max(1.0, np.max(np.abs(M))):
                raise ValueError(f"MHEWeights.{name} must be finite and symmetric")
            if np.min(np.linalg.eigvalsh(M)) <= 0:
                raise ValueError(f"MHEWeights.{name} must be positive definite")
            M.setflags(write=False)
            object.__setattr__(self, name, M)

    @classmethod
    def from_noise(
        cls, sigma_i: float, sigma_w_i: float, sigma_w_psi: float, sigma0_i: float, sigma0_psi: float
    ) -> MHEWeights:
        """Diagonal covariances from standard deviations [A]: sensor noise ``sigma_i``, process
        noise of the current and flux states per sample ``sigma_w_i, sigma_w_psi``, initial
        uncertainty ``sigma0_i, sigma0_psi``."""
        return cls(
            Q_w=np.diag([sigma_w_i**2, sigma_w_i**2, sigma_w_psi**2, sigma_w_psi**2]),
            R_v=np.eye(NY) * sigma_i**2,
            Pi_0=np.diag([sigma0_i**2, sigma0_i**2, sigma0_psi**2, sigma0_psi**2]),
        )


@dataclass(frozen=True, eq=False)
class MHEBounds:
    """Constraint sets X, W, V of 001 eq. 15 (boxes; ``inf`` for no bound).

    Attributes
    ----------
    x_lb, x_ub : ndarray (4,)
        State box [A].
    w_lb, w_ub : ndarray (4,)
        Process-noise box [A per sample].
    v_lb, v_ub : ndarray (2,)
        Residual box ``v = y - C x`` [A].
    psi_max : float
        Radius of the polygon bound on ``(x_3, x_4)`` [A] (``inf``: none).
    n_polygon : int
        ``M``: the polygon has ``2M`` sides (``0``: none).
    psi_min : float
        Lower bound of the flux-state magnitude [A] on a tangent half-plane (``0``: none).
    """

    x_lb: np.ndarray = field(default_factory=lambda: np.full(NX, -np.inf))
    x_ub: np.ndarray = field(default_factory=lambda: np.full(NX, np.inf))
    w_lb: np.ndarray = field(default_factory=lambda: np.full(NW, -np.inf))
    w_ub: np.ndarray = field(default_factory=lambda: np.full(NW, np.inf))
    v_lb: np.ndarray = field(default_factory=lambda: np.full(NY, -np.inf))
    v_ub: np.ndarray = field(default_factory=lambda: np.full(NY, np.inf))
    psi_max: float = np.inf
    n_polygon: int = 0
    psi_min: float = 0.0

    def __post_init__(self) -> None:
        for lo, hi, n in (("x_lb", "x_ub", NX), ("w_lb", "w_ub", NW), ("v_lb", "v_ub", NY)):
            a = np.broadcast_to(np.asarray(getattr(self, lo), dtype=float), (n,)).copy()
            b = np.broadcast_to(np.asarray(getattr(self, hi), dtype=float), (n,)).copy()
            if np.isnan(a).any() or np.isnan(b).any() or np.any(a > b) or np.any(a == np.inf):
                raise ValueError(f"MHEBounds.{lo} <= MHEBounds.{hi} must hold (no NaN), got {a}, {b}")
            a.setflags(write=False)
            b.setflags(write=False)
            object.__setattr__(self, lo, a)
            object.__setattr__(self, hi, b)
        if not (self.psi_max > 0):
            raise ValueError(f"MHEBounds.psi_max must be > 0, got {self.psi_max!r}")
        if isinstance(self.n_polygon, bool) or not isinstance(self.n_polygon, int) or self.n_polygon < 0:
            raise ValueError(f"MHEBounds.n_polygon must be an int >= 0, got {self.n_polygon!r}")
        if not (np.isfinite(self.psi_min) and 0 <= self.psi_min < self.psi_max):
            raise ValueError(f"MHEBounds.psi_min must be finite, >= 0 and < psi_max, got {self.psi_min!r}")

    @property
    def has_v(self) -> bool:
        """Whether any residual bound is finite (then ``C_k`` carries the two output rows)."""
        return bool(np.isfinite(self.v_lb).any() or np.isfinite(self.v_ub).any())

    @property
    def n_poly_rows(self) -> int:
        return self.n_polygon if np.isfinite(self.psi_max) else 0

    @property
    def constrained(self) -> bool:
        return bool(
            np.isfinite(self.x_lb).any()
            or np.isfinite(self.x_ub).any()
            or np.isfinite(self.w_lb).any()
            or np.isfinite(self.w_ub).any()
            or self.has_v
            or self.n_poly_rows > 0
            or self.psi_min > 0
        )


# -- compiled kernels ------------------------------------------------------------------------


@numba.njit(cache=True)
def kalman_predict(F: np.ndarray, c: np.ndarray, x: np.ndarray, P: np.ndarray, Q_w: np.ndarray) -> tuple:
    """``(F x + c, F P F' + Q_w)``: with ``(x, P)`` the filtered pair this is 001 eq. 20.

    Written as loops over the 4x4 entries: at this size a BLAS call costs more than the
    arithmetic it does.
    """
    n = F.shape[0]
    xn = c.copy()
    FP = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            xn[i] += F[i, j] * x[j]
            for k in range(n):
                FP[i, j] += F[i, k] * P[k, j]
    Pn = Q_w.copy()
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += FP[i, k] * F[j, k]
            Pn[i, j] += acc
            if j > i:
                Pn[j, i] = Pn[i, j]
    return xn, Pn


@numba.njit(cache=True)
def kalman_update(xbar: np.ndarray, Pi: np.ndarray, y: np.ndarray, R_v: np.ndarray) -> tuple:
    """Measurement update with ``C = [I_2, 0]``: ``K = Pi C' S^-1``, ``S = C Pi C' + R_v``.

    ``S`` is 2x2 and symmetric: its inverse is ``[[s22, -s12], [-s12, s11]] / det S``.
    """
    n = Pi.shape[0]
    s11 = Pi[0, 0] + R_v[0, 0]
    s12 = 0.5 * (Pi[0, 1] + Pi[1, 0] + R_v[0, 1] + R_v[1, 0])
    s22 = Pi[1, 1] + R_v[1, 1]
    det = s11 * s22 - s12 * s12
    i11, i12, i22 = s22 / det, -s12 / det, s11 / det
    K = np.empty((n, 2))
    for r in range(n):  # K = Pi C' S^-1, Pi C' the first two columns of Pi
        K[r, 0] = Pi[r, 0] * i11 + Pi[r, 1] * i12
        K[r, 1] = Pi[r, 0] * i12 + Pi[r, 1] * i22
    e0, e1 = y[0] - xbar[0], y[1] - xbar[1]
    x = xbar.copy()
    P = Pi.copy()
    for r in range(n):
        x[r] += K[r, 0] * e0 + K[r, 1] * e1
    for r in range(n):  # P = Pi - K C Pi, symmetrized
        for j in range(r, n):
            a = Pi[r, j] - K[r, 0] * Pi[0, j] - K[r, 1] * Pi[1, j]
            b = Pi[j, r] - K[j, 0] * Pi[0, r] - K[j, 1] * Pi[1, r]
            P[r, j] = 0.5 * (a + b)
            P[j, r] = P[r, j]
    return x, P


@numba.njit(cache=True)
def _advance(
    F_prev, c_prev, M_prev, m_prev, y, valid, first, Q_w, R_v, R_inv, x_filt, P_filt, prior_x, prior_P,
    A, c, Q, q, d_lb, d_ub, y_win, valid_win, v_lb, v_ub, has_v, full, prev1, use_prev1, arrival_scale,
):  # fmt: skip
    """One sample of :meth:`MHEWindow.advance`, in place: Kalman prediction on the arrival
    model ``x_T = M x_{T-1} + m`` and update (the arrival cost, 001 eq. 20), shift of the
    window (stage transition ``F_prev, c_prev``) and rewrite of its sample-dependent data."""
    if first:
        xbar = x_filt.copy()
        Pi = P_filt.copy()
    else:
        xbar, Pi = kalman_predict(M_prev, m_prev, x_filt, P_filt, Q_w)
    N = A.shape[0]
    for k in range(N):
        prior_x[k] = prior_x[k + 1]
        prior_P[k] = prior_P[k + 1]
    prior_x[N] = xbar
    prior_P[N] = Pi
    if valid:
        xf, Pf = kalman_update(xbar, Pi, y, R_v)
        x_filt[:] = xf
        P_filt[:] = Pf
    else:
        x_filt[:] = xbar
        P_filt[:] = Pi
    for k in range(N - 1):
        A[k] = A[k + 1]
        c[k] = c[k + 1]
    A[N - 1] = F_prev
    c[N - 1] = c_prev
    for k in range(N):
        y_win[k] = y_win[k + 1]
        valid_win[k] = valid_win[k + 1]
    y_win[N] = y
    valid_win[N] = valid
    for k in range(N + 1):
        Q[k] = 0.0
        q[k] = 0.0
        if valid_win[k]:
            for i in range(2):
                for j in range(2):
                    Q[k, i, j] = R_inv[i, j]
                q[k, i] = -(R_inv[i, 0] * y_win[k, 0] + R_inv[i, 1] * y_win[k, 1])
        if has_v:
            for j in range(2):
                if valid_win[k]:
                    d_lb[k, j] = y_win[k, j] - v_ub[j]
                    d_ub[k, j] = y_win[k, j] - v_lb[j]
                else:
                    d_lb[k, j] = -np.inf
                    d_ub[k, j] = np.inf
    if full:
        Pi_inv = np.linalg.inv(prior_P[0]) / arrival_scale
        mean = prev1 if use_prev1 else prior_x[0]
        n = Pi_inv.shape[0]
        for i in range(n):
            for j in range(n):
                Q[0, i, j] += 0.5 * (Pi_inv[i, j] + Pi_inv[j, i])
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += 0.5 * (Pi_inv[i, j] + Pi_inv[j, i]) * mean[j]
            q[0, i] -= acc


@numba.njit(cache=True)
def restage_at_speed(
    omega, R, L_q, h, terms, kappa, zeta, omega_c, u_win, y_win, valid_win, A, c,
):  # fmt: skip
    """Every stage transition of the window at one speed ``omega`` [rad/s], in place.

    Stage ``k`` (sample ``T-N+k``, ``k = 0..N-1``) becomes ``A_k = A_d - L_k C``,
    ``c_k = B_d u_k + L_k y_k`` (001 eq. 15) with ``A_d, B_d`` (001 eq. 14) and the Luenberger
    gain at ``omega`` for every stage (``L_k = 0`` where ``valid_win[k]`` is False), instead of
    at the speed stored with each sample; ``u_win (N, 2)`` [V], ``y_win (N+1, 2)`` [A],
    ``valid_win (N+1,)``, the model parameters as in
    :func:`formulations.active_flux.luenberger_transition`.
    """
    for k in range(A.shape[0]):
        luenberger_transition(
            omega, R, L_q, h, terms, kappa, zeta, omega_c, u_win[k], y_win[k], valid_win[k], A[k], c[k]
        )


@numba.njit(cache=True)
def _halfplanes(prev, have_prev, F_prev, c_prev, x_prev, x_filt, C, d_lb, psi_min):  # fmt: skip
    """Rows ``cos(phi_k) x_3 + sin(phi_k) x_4 >= psi_min`` (last row of each ``C_k``), in place."""
    N1 = C.shape[0]
    for k in range(N1):
        if have_prev and k < N1 - 1:
            a, b = prev[k + 1, 2], prev[k + 1, 3]
        elif have_prev:
            a = c_prev[2]
            b = c_prev[3]
            for j in range(4):
                a += F_prev[2, j] * x_prev[j]
                b += F_prev[3, j] * x_prev[j]
        else:
            a, b = x_filt[2], x_filt[3]
        mag = np.sqrt(a * a + b * b)
        if mag > 0.0:
            C[k, -1, 2] = a / mag
            C[k, -1, 3] = b / mag
            d_lb[k, -1] = psi_min
        else:
            d_lb[k, -1] = -np.inf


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
        if isinstance(N, bool) or not isinstance(N, int) or N < 1:
            raise ValueError(f"N must be an int >= 1, got {N!r}")
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if arrival_model not in ARRIVAL_MODELS:
            raise ValueError(f"arrival_model must be one of {ARRIVAL_MODELS}, got {arrival_model!r}")
        self.N = N
        self.weights = weights
        self.bounds = bounds
        self.prior = prior
        self.arrival_model = arrival_model
        a = arrival_scale
        if isinstance(a, bool) or not isinstance(a, int | float) or not (math.isfinite(a) and a >= 1):
            raise ValueError(f"arrival_scale must be a finite number >= 1, got {arrival_scale!r}")
        self.arrival_scale = float(arrival_scale)
        self.R_inv = np.linalg.inv(weights.R_v)
        nv = NY if bounds.has_v else 0
        M = bounds.n_poly_rows
        self.n_psi = 1 if bounds.psi_min > 0 else 0
        self.nc = nv + M + self.n_psi
        self.n_v = nv
        self.n_poly = M
        C = np.zeros((N + 1, self.nc, NX))
        if nv:
            C[:, :NY, :NY] = np.eye(NY)
        phi = np.pi * np.arange(M) / max(M, 1)
        C[:, nv : nv + M, 2] = np.cos(phi)
        C[:, nv : nv + M, 3] = np.sin(phi)
        self.C = C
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
        self.d_lb = np.zeros((N + 1, self.nc))
        self.d_ub = np.zeros((N + 1, self.nc))
        self.d_lb[:, nv : nv + M] = -bounds.psi_max
        self.d_ub[:, nv : nv + M] = bounds.psi_max
        if self.n_psi:  # the half-plane rows start inactive (no direction known yet)
            C[:, -1, 2] = 1.0
            self.d_lb[:, -1] = -np.inf
            self.d_ub[:, -1] = np.inf
        self.y_win = np.zeros((N + 1, NY))
        self.valid_win = np.zeros(N + 1, dtype=np.bool_)
        self._zero_x = np.zeros(NX)
        self._zero_y = np.zeros(NY)
        self._zero_win = np.zeros((N + 1, NX))
        self._template = self.staged()
        self.reset(np.zeros(NX))

    # -- state ---------------------------------------------------------------------------

    def reset(self, x0: np.ndarray, Pi_0: np.ndarray | None = None) -> None:
        """Start over from the prior ``x0`` [A] with covariance ``Pi_0`` (default ``weights.Pi_0``)."""
        self.count = 0
        self.x_filt = np.asarray(x0, dtype=float).copy()
        self.P_filt = np.array(self.weights.Pi_0 if Pi_0 is None else Pi_0, dtype=float)
        self._first = True
        # Kalman priors (xbar_k, Pi_k) of the samples in the window, oldest first.
        self.prior_x = np.zeros((self.N + 1, NX))
        self.prior_P = np.zeros((self.N + 1, NX, NX))
        self.prev_solution: np.ndarray | None = None
        self.valid_win[:] = False
        self.A[:] = 0.0
        self.c[:] = 0.0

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
        if self.arrival_model == "plant":
            if A_prev is None or b_prev is None:
                raise ValueError('arrival_model "plant": advance needs A_prev and b_prev')
            M_prev, m_prev = A_prev, b_prev
        elif A_prev is not None or b_prev is not None:
            raise ValueError('A_prev and b_prev are only taken with arrival_model "plant"')
        else:
            M_prev, m_prev = F_prev, c_prev
        self.count += 1
        use_prev1 = self.prior == "window" and self.prev_solution is not None
        _advance(
            F_prev,
            c_prev,
            M_prev,
            m_prev,
            y if valid else self._zero_y,
            bool(valid),
            self._first,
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
            self.prev_solution[1] if use_prev1 else self._zero_x,  # type: ignore[index]
            use_prev1,
            self.arrival_scale,
        )
        self._first = False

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
        _halfplanes(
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
        self.prev_solution = None if x is None else np.ascontiguousarray(x, dtype=float)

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


@dataclass(frozen=True, eq=False)
class ConstraintActivity:
    """Which bounds of one window solution are active, with their multipliers.

    Boolean arrays by stage: ``x_lower/x_upper (N+1, 4)``, ``w_lower/w_upper (N, 4)``,
    ``v_lower/v_upper (N+1, 2)`` (``v = y - C x`` at its lower / upper bound, i.e. the row
    ``C x`` at its upper / lower bound), ``poly (N+1, M)``, ``psi (N+1,)`` (the flux lower
    bound); multipliers in the convention of :mod:`solvers.problem` (``y >= 0`` at an upper
    bound of the row): ``y_x, y_w, y_v`` (the multiplier of the ``C x`` row), ``y_poly``,
    ``y_psi``.
    """

    x_lower: np.ndarray
    x_upper: np.ndarray
    w_lower: np.ndarray
    w_upper: np.ndarray
    v_lower: np.ndarray
    v_upper: np.ndarray
    poly: np.ndarray
    psi: np.ndarray
    y_x: np.ndarray
    y_w: np.ndarray
    y_v: np.ndarray
    y_poly: np.ndarray
    y_psi: np.ndarray

    @classmethod
    def of(cls, window: MHEWindow, sol: QPSolution) -> ConstraintActivity:
        """Activity of ``sol`` (a solution of ``window``'s QP, canonical row ordering)."""
        g = window.row_groups
        lo, up, y = sol.active_lower, sol.active_upper, sol.y
        nv = window.n_v
        gc = g["C"]
        gv = gc[:, :nv]
        M = window.n_poly
        gp = gc[:, nv : nv + M]
        gs = gc[:, nv + M :]
        N = window.N
        if nv:
            v_lower, v_upper, y_v = up[gv], lo[gv], y[gv]
        else:
            v_lower = v_upper = np.zeros((N + 1, NY), dtype=bool)
            y_v = np.zeros((N + 1, NY))
        return cls(
            x_lower=lo[g["x"]],
            x_upper=up[g["x"]],
            w_lower=lo[g["w"]],
            w_upper=up[g["w"]],
            v_lower=v_lower,
            v_upper=v_upper,
            poly=lo[gp] | up[gp],
            psi=(lo[gs] | up[gs]).any(axis=1),
            y_x=y[g["x"]],
            y_w=y[g["w"]],
            y_v=y_v,
            y_poly=y[gp],
            y_psi=y[gs].sum(axis=1),
        )

    @classmethod
    def from_stages(
        cls,
        window: MHEWindow,
        x: np.ndarray,
        w: np.ndarray,
        y_x: np.ndarray,
        y_w: np.ndarray,
        y_d: np.ndarray,
    ) -> ConstraintActivity:
        """Activity from stage-wise values (``x (N+1, 4)``, ``w (N, 4)``, multipliers of the x,
        w and ``C x`` bounds), decided by the rule of :mod:`solvers.solution`."""
        ymax = max(float(np.max(np.abs(a), initial=0.0)) for a in (y_x, y_w, y_d))
        big = ACTIVE_TOL * (1 + ymax)

        def sides(
            val: np.ndarray, lb: np.ndarray, ub: np.ndarray, y: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray]:
            with np.errstate(invalid="ignore"):
                near_u = (ub - val) <= ACTIVE_TOL * (1 + np.abs(ub))
                near_l = (val - lb) <= ACTIVE_TOL * (1 + np.abs(lb))
            return np.isfinite(lb) & (near_l | (y < -big)), np.isfinite(ub) & (near_u | (y > big))

        xl, xu = sides(x, window.x_lb, window.x_ub, y_x)
        wl, wu = sides(w, window.w_lb, window.w_ub, y_w)
        dl, du = sides(np.einsum("kij,kj->ki", window.C, x), window.d_lb, window.d_ub, y_d)
        nv, M = window.n_v, window.n_poly
        if nv:
            v_lower, v_upper, y_v = du[:, :nv], dl[:, :nv], y_d[:, :nv]
        else:
            v_lower = v_upper = np.zeros((window.N + 1, NY), dtype=bool)
            y_v = np.zeros((window.N + 1, NY))
        return cls(
            x_lower=xl,
            x_upper=xu,
            w_lower=wl,
            w_upper=wu,
            v_lower=v_lower,
            v_upper=v_upper,
            poly=dl[:, nv : nv + M] | du[:, nv : nv + M],
            psi=(dl[:, nv + M :] | du[:, nv + M :]).any(axis=1),
            y_x=y_x,
            y_w=y_w,
            y_v=y_v,
            y_poly=y_d[:, nv : nv + M],
            y_psi=y_d[:, nv + M :].sum(axis=1),
        )

    def groups(self) -> dict[str, np.ndarray]:
        """Per bound group and state (summed over sides), a bool ``(stages,)`` array.

        Keys ``x1..x4``, ``w1..w4``, ``v1, v2``, ``poly``, ``psi``; entry ``k`` says whether that
        group is active at stage ``k`` of the window (``N`` is the newest sample).
        """
        out: dict[str, np.ndarray] = {}
        for j in range(NX):
            out[f"x{j + 1}"] = self.x_lower[:, j] | self.x_upper[:, j]
        for j in range(NW):
            out[f"w{j + 1}"] = self.w_lower[:, j] | self.w_upper[:, j]
        for j in range(NY):
            out[f"v{j + 1}"] = self.v_lower[:, j] | self.v_upper[:, j]
        out["poly"] = np.asarray(self.poly.any(axis=1))
        out["psi"] = np.asarray(self.psi)
        return out

    @property
    def is_active(self) -> bool:
        """Whether any bound of the window is active."""
        return bool(np.any([a.any() for a in self.groups().values()]))


def summarize_activity(timeline: dict[str, np.ndarray]) -> dict[str, float]:
    """Fraction of samples at which each group is active anywhere in the window.

    ``timeline[group]`` is a bool ``(samples, stages)`` array (one row per sample, as
    stacked from :meth:`ConstraintActivity.groups`).
    """
    return {name: float(np.mean(a.any(axis=1))) if a.size else 0.0 for name, a in timeline.items()}

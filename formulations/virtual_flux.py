r"""The one-phase-current-sensor virtual-flux observer problem (paper 000) and its analysis.

Notation (SPEC section 0 and 4): ``_dq`` rotor frame, angles electrical [rad], speeds
electrical [rad/s], fluxes [Wb], currents [A], voltages [V]. ``J = [[0, -1], [1, 0]]``,
``L = diag(L_d, L_q)``, ``psi_r = [psi_f, 0]``, the sensed phase ``s`` in {0, 1, 2} (a, b, c)
with output row (000 eq. 12)

    c_s(theta) = [cos(theta - s 2pi/3), -sin(theta - s 2pi/3)].

One sample of the observer (000 eq. 15-20). The decision is the flux ``lambda`` at the
previous sample ``k-1``; the model (000 eq. 18, first-order discretization, R i neglected or
passed in through ``u``)

    lambda+ = A lambda + Ts u,        A = I - Ts omega J,

gives the flux at sample ``k``. With the two measurements ``i_{k-1}`` and ``i_k`` of phase s,
the residuals are

    h1 = c_s(theta_{k-1})' L^-1 (lambda  - psi_r) - i_{k-1}
    h2 = c_s(theta_k)'     L^-1 (lambda+ - psi_r) - i_k,

i.e. ``h = G lambda - b`` with ``G = J_h = [c_s(theta_{k-1})' L^-1 ; c_s(theta_k)' L^-1 A]``,
and the cost (000 eq. 20) is

    c(lambda) = h' N h + rho ||S (lambda+ - lambda_g)||^2,

``lambda_g`` the model prediction from the previous estimate, ``S = I`` (the literal eq. 20,
flux metric, ``rho`` in A^2/Wb^2) or ``S = L^-1`` (``filter_metric="current"``: the filter term
on the current the flux change implies, ``rho`` dimensionless; the paper does not state the
units, and in SI the two differ by ``1/L^2``, about 7e3 for its motor). With ``W = S'S``, as
the QP ``1/2 x'Px + q'x`` (x = lambda):

    P = 2 (G' N G + rho A'WA),   q = -2 (G' N b + rho A'W (lambda_g - Ts u)).

Optional bounds are rows on ``x``: a box on the flux ``lambda+`` (rows ``A``) and a box on
the current ``i_dq+ = L^-1 (lambda+ - psi_r)`` (rows ``L^-1 A``).

The paper's solver (000 eq. 22-23) is the damped Newton iteration of :meth:`ObserverStep.newton`.
The analysis functions (:func:`det_jacobian`, :func:`singular_positions`,
:func:`jacobian_condition`, :func:`det_hessian`) study identifiability and convexity
(000 Theorems 1-5, Corollary 1, eq. 21).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from formulations._checks import positive
from solvers.errors import InvalidProblemError
from solvers.problem import QP, StagedQP

#: Rotation by +90 degrees.
J = np.array([[0.0, -1.0], [1.0, 0.0]])
#: Phase letter -> index s.
PHASES: dict[str, int] = {"a": 0, "b": 1, "c": 2}
#: Names of the two discretizations of the dq flux model.
TRANSITIONS = ("euler", "exact")
#: ``gamma`` of 000 eq. 22 by the paper's rule: the inverse of the Hessian's largest eigenvalue.
GAMMA_RULE = "1/lambda_max"
#: Largest condition number of the Hessian the Newton iteration accepts (about 1e4 / eps).
MAX_CONDITION = 1e12
#: Metrics of the filter term: on the flux (000 eq. 20 as printed) or on the implied current.
FILTER_METRICS = ("flux", "current")


def phase_row(theta: ArrayLike, s: int) -> np.ndarray:
    r"""Output row ``c_s(theta) = [cos(theta - s 2pi/3), -sin(theta - s 2pi/3)]`` (000 eq. 12).

    ``i_s = c_s(theta)' i_dq`` is phase s's current for the amplitude-invariant Clarke and
    Park transforms. Vectorized over ``theta`` [rad]; returns shape ``theta.shape + (2,)``.
    """
    _check_phase(s)
    phi = np.asarray(theta, dtype=float) - s * 2.0 * np.pi / 3.0
    return np.stack([np.cos(phi), -np.sin(phi)], axis=-1)


def transition_matrix(omega: float, Ts: float, kind: str = "euler") -> np.ndarray:
    r"""Flux transition ``A`` of ``lambda_dq+ = A lambda_dq + Ts u_dq``.

    ``"euler"``: ``A = I - Ts omega J`` (000 eq. 18, the first-order discretization).
    ``"exact"``: ``A = P(Ts omega)``, the rotation that the alpha-beta model
    ``lambda_ab+ = lambda_ab + Ts u_ab`` (000 eq. 13a) becomes in the rotor frame when
    ``u_dq = P(theta_k) u_ab`` (then the model is exact for R = 0 and constant ``u_ab``).
    ``omega`` [rad/s], ``Ts`` [s].
    """
    delta = Ts * omega
    if kind == "euler":
        return np.array([[1.0, delta], [-delta, 1.0]])
    if kind == "exact":
        c, s = math.cos(delta), math.sin(delta)
        return np.array([[c, s], [-s, c]])
    raise InvalidProblemError(f"transition = {kind!r}: allowed values are {list(TRANSITIONS)}")


def _check_phase(s: object) -> None:
    if isinstance(s, bool) or not isinstance(s, int | np.integer) or s not in (0, 1, 2):
        raise InvalidProblemError(f"phase must be 0, 1 or 2 (a, b, c), got {s!r}")


def _box(name: str, value: object) -> tuple[np.ndarray, np.ndarray] | None:
    if value is None:
        return None
    try:
        lb, ub = (np.asarray(v, dtype=float).reshape(2) for v in value)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as exc:
        raise InvalidProblemError(f"{name} must be a pair (lower[2], upper[2]): {exc}") from exc
    if np.isnan(lb).any() or np.isnan(ub).any():
        raise InvalidProblemError(f"{name} contains NaN")
    if np.any(lb > ub):
        raise InvalidProblemError(f"{name}: lower bound above upper bound ({lb} > {ub})")
    lb.flags.writeable = False
    ub.flags.writeable = False
    return lb, ub


@dataclass(frozen=True, eq=False)
class VirtualFluxModel:
    """The observer's model, weights and bounds (000 eq. 15-20).

    Attributes
    ----------
    L_d, L_q : float
        Model inductances [H].
    psi_f : float
        Model permanent-magnet flux [Wb].
    Ts : float
        Sample period [s].
    phase : int
        Sensed phase s (0, 1, 2 = a, b, c).
    rho : float
        Filter-term weight (000 eq. 20), >= 0: [A^2/Wb^2] with the flux metric, [-] with the
        current metric.
    N : array_like, shape (2, 2)
        Symmetric positive definite weight of the residuals (000 eq. 3); identity by default.
    flux_bounds : (lower[2], upper[2]) or None
        Box on ``lambda_dq+`` [Wb].
    current_bounds : (lower[2], upper[2]) or None
        Box on ``i_dq+ = L^-1 (lambda_dq+ - psi_r)`` [A].
    transition : str
        ``"euler"`` (000 eq. 18) or ``"exact"`` (see :func:`transition_matrix`).
    filter_metric : str
        ``"flux"`` (``S = I``) or ``"current"`` (``S = L^-1``) in the filter term (module docstring).
    """

    L_d: float
    L_q: float
    psi_f: float
    Ts: float
    phase: int = 0
    rho: float = 0.0
    N: ArrayLike = field(default_factory=lambda: np.eye(2))
    # (lower, upper) array-likes on input; a pair of read-only (2,) arrays after construction
    flux_bounds: Any = None
    current_bounds: Any = None
    transition: str = "euler"
    filter_metric: str = "flux"

    def __post_init__(self) -> None:
        for name in ("L_d", "L_q", "psi_f", "Ts"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))
        _check_phase(self.phase)
        object.__setattr__(self, "phase", int(self.phase))
        rho = self.rho
        if isinstance(rho, bool) or not isinstance(rho, int | float) or not math.isfinite(rho) or rho < 0:
            raise InvalidProblemError(f"rho must be a finite number >= 0, got {rho!r}")
        object.__setattr__(self, "rho", float(rho))
        try:
            N = np.array(self.N, dtype=float).reshape(2, 2)
        except (TypeError, ValueError) as exc:
            raise InvalidProblemError(f"N must be a 2 x 2 matrix: {exc}") from exc
        if not np.isfinite(N).all() or not np.allclose(N, N.T, rtol=1e-12, atol=0.0):
            raise InvalidProblemError(f"N must be a finite symmetric 2 x 2 matrix, got {N.tolist()}")
        if np.linalg.eigvalsh(N)[0] <= 0:
            raise InvalidProblemError(f"N must be positive definite, got eigenvalues {np.linalg.eigvalsh(N)}")
        N.flags.writeable = False
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "flux_bounds", _box("flux_bounds", self.flux_bounds))
        object.__setattr__(self, "current_bounds", _box("current_bounds", self.current_bounds))
        if self.filter_metric not in FILTER_METRICS:
            raise InvalidProblemError(
                f"filter_metric = {self.filter_metric!r}: allowed values are {list(FILTER_METRICS)}"
            )
        if self.transition not in TRANSITIONS:
            raise InvalidProblemError(
                f"transition = {self.transition!r}: allowed values are {list(TRANSITIONS)}"
            )

    @cached_property
    def W(self) -> np.ndarray:
        """Filter-term metric ``S'S``: ``I`` [-] or ``L^-2`` [1/H^2] (read-only)."""
        if self.filter_metric == "current":
            return _read_only(np.diag([self.L_d**-2, self.L_q**-2]))
        return _read_only(np.eye(2))

    @cached_property
    def L_inv(self) -> np.ndarray:
        """``L^-1 = diag(1/L_d, 1/L_q)`` [1/H] (read-only)."""
        return _read_only(np.diag([1.0 / self.L_d, 1.0 / self.L_q]))

    @cached_property
    def psi_r(self) -> np.ndarray:
        """``[psi_f, 0]`` [Wb] (read-only)."""
        return _read_only(np.array([self.psi_f, 0.0]))

    @property
    def bounded(self) -> bool:
        """Whether the problem has constraint rows (then it needs a QP solver)."""
        return self.flux_bounds is not None or self.current_bounds is not None

    @property
    def n_rows(self) -> int:
        """Number of constraint rows of :meth:`ObserverStep.qp`."""
        return 2 * (self.flux_bounds is not None) + 2 * (self.current_bounds is not None)

    def current(self, lambda_dq: np.ndarray) -> np.ndarray:
        """``i_dq = L^-1 (lambda_dq - psi_r)`` (000 eq. 17) [A]."""
        return self.L_inv @ (np.asarray(lambda_dq, dtype=float) - self.psi_r)

    def flux(self, i_dq: np.ndarray) -> np.ndarray:
        """``lambda_dq = L i_dq + psi_r`` (000 eq. 17) [Wb]."""
        return np.diag([self.L_d, self.L_q]) @ np.asarray(i_dq, dtype=float) + self.psi_r

    def jacobian(self, theta_prev: float, theta: float, omega: float) -> np.ndarray:
        r"""``J_h = [c_s(theta_prev)' L^-1 ; c_s(theta)' L^-1 A(omega)]``, ``dh/dlambda`` [1/H]:
        the ``G`` of :meth:`step`, which does not depend on the currents or the input."""
        G, _, _, _ = _step_arrays(
            float(theta_prev), float(theta), float(omega), 0.0, 0.0, _NO_INPUT,
            self.Ts, self.phase, self.L_d, self.L_q, self.psi_f, self.transition == "exact",
        )  # fmt: skip
        return G

    def step(
        self,
        *,
        theta_prev: float,
        theta: float,
        omega: float,
        i_prev: float,
        i: float,
        u_dq: ArrayLike,
        lambda_g: ArrayLike,
    ) -> ObserverStep:
        """The problem of one sample (see the module docstring).

        Parameters
        ----------
        theta_prev, theta : float
            Electrical angles at samples k-1 and k [rad].
        omega : float
            Electrical speed over the interval [rad/s].
        i_prev, i : float
            Measured phase-s currents at k-1 and k [A].
        u_dq : array_like, shape (2,)
            Model input over the interval [V]: ``v_dq`` (000 eq. 18 with R i neglected),
            or ``v_dq - R i_dq`` and any compensation.
        lambda_g : array_like, shape (2,)
            Model prediction of ``lambda_dq`` at k from the previous estimate [Wb].
        """
        u = np.asarray(u_dq, dtype=float).reshape(2)
        lam_g = np.asarray(lambda_g, dtype=float).reshape(2)
        scalars = {"theta_prev": theta_prev, "theta": theta, "omega": omega, "i_prev": i_prev, "i": i}
        for name, value in scalars.items():
            if not math.isfinite(value):
                raise InvalidProblemError(f"{name} must be finite, got {value!r}")
        if not (np.isfinite(u).all() and np.isfinite(lam_g).all()):
            raise InvalidProblemError("u_dq and lambda_g must be finite")
        G, b, A, d = _step_arrays(
            float(theta_prev), float(theta), float(omega), float(i_prev), float(i), u,
            self.Ts, self.phase, self.L_d, self.L_q, self.psi_f, self.transition == "exact",
        )  # fmt: skip
        return ObserverStep(model=self, G=G, b=b, A=A, d=d, lambda_g=lam_g)


@numba.njit(cache=True)
def _step_arrays(theta_prev, theta, omega, i_prev, i, u, Ts, phase, L_d, L_q, psi_f, exact):  # fmt: skip
    """``(G, b, A, d)`` of :meth:`VirtualFluxModel.step`, compiled: ``A`` of
    :func:`transition_matrix`, ``c = c_s(theta)' L^-1`` from :func:`phase_row`,
    ``G = [c_prev; c_now A]``, ``b = [i_prev + c_prev psi_r; i + c_now (psi_r - d)]``, ``d = Ts u``."""
    delta = Ts * omega
    A = np.empty((2, 2))
    if exact:
        A[0, 0], A[0, 1], A[1, 0], A[1, 1] = (
            math.cos(delta),
            math.sin(delta),
            -math.sin(delta),
            math.cos(delta),
        )
    else:
        A[0, 0], A[0, 1], A[1, 0], A[1, 1] = 1.0, delta, -delta, 1.0
    shift = phase * 2.0 * math.pi / 3.0
    p0, p1 = math.cos(theta_prev - shift) / L_d, -math.sin(theta_prev - shift) / L_q
    c0, c1 = math.cos(theta - shift) / L_d, -math.sin(theta - shift) / L_q
    d = Ts * u
    G = np.empty((2, 2))
    G[0, 0], G[0, 1] = p0, p1
    G[1, 0], G[1, 1] = c0 * A[0, 0] + c1 * A[1, 0], c0 * A[0, 1] + c1 * A[1, 1]
    b = np.empty(2)
    b[0] = i_prev + p0 * psi_f
    b[1] = i + c0 * (psi_f - d[0]) - c1 * d[1]
    return G, b, A, d


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of :meth:`ObserverStep.newton`.

    ``lambda_prev`` is the decision ``lambda_{k-1}``, ``lambda_dq`` the estimate ``lambda_k``
    [Wb]; ``converged`` is False when the Hessian is not positive definite (the iterate is
    then the start point) or the threshold was not met within ``max_iter``; ``gamma`` is the
    step multiplier used (the rule's value for ``gamma = "1/lambda_max"``).
    """

    lambda_prev: np.ndarray
    lambda_dq: np.ndarray
    iterations: int
    converged: bool
    gamma: float


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _full_csc(M: np.ndarray) -> sp.csc_matrix:
    """Dense ``M`` as CSC with every entry stored (explicit zeros kept), so the pattern is fixed."""
    m, n = M.shape
    indptr = np.arange(0, m * n + 1, m)
    indices = np.tile(np.arange(m), n)
    return sp.csc_matrix((M.ravel(order="F"), indices, indptr), shape=(m, n))


@dataclass(frozen=True, eq=False)
class ObserverStep:
    """One sample's problem ``min (G x - b)' N (G x - b) + rho ||A x + d - lambda_g||^2``.

    ``x = lambda_{k-1}`` [Wb], ``G = J_h`` [1/H], ``b`` [A], ``d = Ts u`` [Wb]; the estimate
    is ``lambda_k = A x + d``. Built by :meth:`VirtualFluxModel.step`.
    """

    model: VirtualFluxModel
    G: np.ndarray
    b: np.ndarray
    A: np.ndarray
    d: np.ndarray
    lambda_g: np.ndarray

    def residuals(self, x: ArrayLike) -> np.ndarray:
        """``h = G x - b`` = estimated minus measured phase currents at k-1 and k [A]."""
        return self.G @ np.asarray(x, dtype=float) - self.b

    def cost(self, x: ArrayLike) -> float:
        """``h' N h + rho ||lambda+ - lambda_g||^2`` (000 eq. 20)."""
        x = np.asarray(x, dtype=float)
        h = self.residuals(x)
        e = self.predict(x) - self.lambda_g
        return float(h @ self.model.N @ h + self.model.rho * (e @ self.model.W @ e))

    def gradient(self, x: ArrayLike) -> np.ndarray:
        """``grad c = P x + q``."""
        return self.P @ np.asarray(x, dtype=float) + self.q

    @property
    def P(self) -> np.ndarray:
        """Hessian ``2 (G' N G + rho A'WA)`` (000 eq. 6 plus the filter term's)."""
        m = self.model
        return 2.0 * (self.G.T @ m.N @ self.G + m.rho * self.A.T @ m.W @ self.A)

    @property
    def q(self) -> np.ndarray:
        """Linear term ``-2 (G' N b + rho A'W (lambda_g - d))``."""
        m = self.model
        return -2.0 * (self.G.T @ m.N @ self.b + m.rho * self.A.T @ m.W @ (self.lambda_g - self.d))

    def predict(self, x: ArrayLike) -> np.ndarray:
        """``lambda_k = A x + d`` [Wb]."""
        return self.A @ np.asarray(x, dtype=float) + self.d

    def start(self) -> np.ndarray:
        """The decision whose prediction is ``lambda_g``: ``A^-1 (lambda_g - d)`` (A is invertible:
        ``det A = 1 + Ts^2 omega^2`` or 1)."""
        return np.linalg.solve(self.A, self.lambda_g - self.d)

    def constraints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows ``(C, l, u)`` of ``l <= C x <= u``: flux box on ``lambda+``, current box on ``i_dq+``."""
        m = self.model
        rows, lo, hi = [], [], []
        if m.flux_bounds is not None:
            lb, ub = m.flux_bounds
            rows.append(self.A)
            lo.append(lb - self.d)
            hi.append(ub - self.d)
        if m.current_bounds is not None:
            lb, ub = m.current_bounds
            offset = m.L_inv @ (self.d - m.psi_r)
            rows.append(m.L_inv @ self.A)
            lo.append(lb - offset)
            hi.append(ub - offset)
        if not rows:
            return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
        return np.vstack(rows), np.concatenate(lo), np.concatenate(hi)

    def qp(self) -> QP:
        """The canonical :class:`~solvers.problem.QP`; ``P`` and ``A`` store every entry, so
        every sample's QP has the same sparsity pattern (a persistent solver is set up once)."""
        C, lo, hi = self.constraints()
        if C.shape[0] == 0:
            return QP(P=_full_csc(self.P), q=self.q)
        return QP(P=_full_csc(self.P), q=self.q, A=_full_csc(C), l=lo, u=hi)

    def staged(self) -> StagedQP:
        """The same problem as a one-stage :class:`~solvers.problem.StagedQP` (``N = 0``,
        ``x_0 = lambda_{k-1}``, ``Q_0 = P``, ``q_0 = q``, the bounds as ``C_0`` rows), which every
        backend takes, the Riccati one included; its canonical form equals :meth:`qp`."""
        C, lo, hi = self.constraints()
        return StagedQP(
            A=np.zeros((0, 2, 2)),
            B=np.zeros((0, 2, 1)),
            c=np.zeros((0, 2)),
            Q=self.P[None],
            q=self.q[None],
            R=np.zeros((0, 1, 1)),
            r=np.zeros((0, 1)),
            C=C[None],
            d_lb=lo[None],
            d_ub=hi[None],
        )

    def qp_data(self) -> dict[str, object]:
        """Keyword arguments of a persistent solver's ``update`` for this sample."""
        C, lo, hi = self.constraints()
        data: dict[str, object] = {"P": _full_csc(self.P), "q": self.q}
        if C.shape[0]:
            data.update(A=_full_csc(C), l=lo, u=hi)
        return data

    def newton(
        self,
        x0: ArrayLike | None = None,
        *,
        gamma: float | str = 1.0,
        eps: float = 1e-12,
        max_iter: int = 20,
    ) -> NewtonResult:
        r"""The paper's Newton iteration (000 eq. 22-23) for the unconstrained problem.

        ``x_{j+1} = x_j - gamma H^-1 grad c(x_j)`` from ``x0`` (default :meth:`start`, whose
        prediction is ``lambda_g``), stopped when ``||x_{j+1} - x_j||^2 / ||x_j||^2 <= eps``
        (eq. 23, read as the squared relative step; fluxes never vanish near ``psi_f``).

        The cost is quadratic, so ``gamma = 1`` reaches the minimizer ``x*`` in one step and
        the second confirms it; ``0 < gamma < 1`` contracts the error by ``1 - gamma`` per
        step: ``x_j - x* = (1 - gamma)^j (x0 - x*)``. ``gamma = "1/lambda_max"`` is the
        paper's "optimal value", ``1 / lambda_max(H)`` (capped at 1). That value depends on
        the units: in SI, ``H ~ 2 J_h' J_h ~ 4 / L^2``, so ``gamma ~ L^2 / 4`` (about 3e-5 for
        the 000 motor). With the paper's threshold ``eps = 0.1`` the first step then meets
        eq. 23 and the iteration returns ``lambda_g + gamma (lambda* - lambda_g)``: a
        first-order filter of the two-sample minimizer ``lambda*`` with gain ``gamma`` per
        sample, which is what keeps the ill-conditioned inversion's noise out of the
        estimate.

        A Hessian that is not positive definite to working precision (condition number above
        :data:`MAX_CONDITION`: ``rho = 0`` at ``omega = 0`` or on the positions of eq. 21) is
        reported as ``converged = False`` at the start point.
        """
        if self.model.bounded:
            raise InvalidProblemError("newton solves the unconstrained problem; this model has bounds")
        if gamma != GAMMA_RULE and not (
            isinstance(gamma, int | float) and not isinstance(gamma, bool) and 0 < gamma <= 1
        ):
            raise InvalidProblemError(f"gamma must be in (0, 1] or {GAMMA_RULE!r}, got {gamma!r}")
        if not (isinstance(eps, int | float) and eps > 0):
            raise InvalidProblemError(f"eps must be > 0, got {eps!r}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise InvalidProblemError(f"max_iter must be an int >= 1, got {max_iter!r}")
        from_start = x0 is None
        x = _NO_START if from_start else np.asarray(x0, dtype=float).reshape(2).copy()
        m = self.model
        rule = gamma == GAMMA_RULE
        x, lam, iterations, converged, g_step = _newton_kernel(
            self.G, self.b, self.A, self.d, self.lambda_g, m.N, m.W, float(m.rho), x, from_start,
            1.0 if rule else float(gamma), rule, float(eps), max_iter, MAX_CONDITION,
        )  # fmt: skip
        return NewtonResult(x, lam, iterations, converged, g_step)


#: The zero input of :meth:`VirtualFluxModel.jacobian`'s call to :func:`_step_arrays`.
_NO_INPUT = np.zeros(2)
#: Placeholder start point of :func:`_newton_kernel` when it computes the start itself.
_NO_START = np.zeros(2)


@numba.njit(cache=True)
def _newton_kernel(
    G, b, A, d, lambda_g, N, W, rho, x, from_start, gamma, rule, eps, max_iter, max_condition
):  # fmt: skip
    """The iteration of :meth:`ObserverStep.newton`, compiled: ``H = P``, ``grad = P x + q``
    with ``P``, ``q`` of :attr:`ObserverStep.P` / :attr:`ObserverStep.q`, the 2x2 Cholesky
    factor and eigenvalues written out; ``from_start``: ``x`` is :meth:`ObserverStep.start`.
    Returns ``(x, A x + d, iterations, converged, gamma)``."""
    if from_start:
        x = np.linalg.solve(A, lambda_g - d)
    GtN = G.T @ N
    AtW = A.T @ W
    P = 2.0 * (GtN @ G + rho * (AtW @ A))
    q = -2.0 * (GtN @ b + rho * (AtW @ (lambda_g - d)))
    p11, p12, p22 = P[0, 0], 0.5 * (P[0, 1] + P[1, 0]), P[1, 1]
    mean = 0.5 * (p11 + p22)
    rad = math.hypot(0.5 * (p11 - p22), p12)
    eig_max = mean + rad
    eig_min = (p11 * p22 - p12 * p12) / eig_max if eig_max > 0.0 else mean - rad
    g_step = min(1.0, 1.0 / eig_max) if rule else gamma
    if not (eig_max > 0.0 and eig_min > eig_max / max_condition):
        return x, A @ x + d, 0, False, g_step
    l11 = math.sqrt(p11)
    l21 = p12 / l11
    l22 = math.sqrt(p22 - l21 * l21)
    tiny = np.finfo(np.float64).tiny
    for j in range(1, max_iter + 1):
        g1 = P[0, 0] * x[0] + P[0, 1] * x[1] + q[0]
        g2 = P[1, 0] * x[0] + P[1, 1] * x[1] + q[1]
        z1 = g1 / l11  # L z = g, then L' s = z
        z2 = (g2 - l21 * z1) / l22
        s2 = z2 / l22
        s1 = (z1 - l21 * s2) / l11
        s1 *= g_step
        s2 *= g_step
        small = s1 * s1 + s2 * s2 <= eps * max(x[0] * x[0] + x[1] * x[1], tiny)
        x = np.array([x[0] - s1, x[1] - s2])
        if small:
            return x, A @ x + d, j, True, g_step
    return x, A @ x + d, max_iter, False, g_step


# -- identifiability and convexity analysis (000 section IV) -------------------------------


def det_jacobian(
    theta: ArrayLike,
    omega: ArrayLike,
    *,
    L_d: float,
    L_q: float,
    Ts: float,
    phase: int = 0,
    variable: str = "lambda",
) -> np.ndarray:
    r"""Closed form of ``det J_h`` for the Euler model (000 Theorem 1), vectorized.

    ``theta`` is the angle of the first sample and ``theta+ = theta + Ts omega`` that of the
    second. With ``phi = theta - s 2pi/3``, ``delta = Ts omega`` and ``A = I - delta J =
    [[1, delta], [-delta, 1]]``, the rows of ``J_h = dh/dlambda`` are

        r1 = [cos(phi)/L_d, -sin(phi)/L_q]
        r2 = c_s(theta+)' L^-1 A = [cos(phi+)/L_d + delta sin(phi+)/L_q,
                                    delta cos(phi+)/L_d - sin(phi+)/L_q],   phi+ = phi + delta,

    so that

        det J_h = delta (cos phi cos phi+ / L_d^2 + sin phi sin phi+ / L_q^2)
                  + (sin phi cos phi+ - cos phi sin phi+) / (L_d L_q)
                = delta (cos phi cos phi+ / L_d^2 + sin phi sin phi+ / L_q^2) - sin(delta) / (L_d L_q).

    With ``cos phi cos phi+ = (cos delta + cos(2 phi + delta))/2`` and
    ``sin phi sin phi+ = (cos delta - cos(2 phi + delta))/2``:

        det J_h = [ delta (L_d^2 + L_q^2) cos(delta) - 2 L_d L_q sin(delta)
                    - delta (L_d^2 - L_q^2) cos(2 theta - s 4pi/3 + delta) ] / (2 L_d^2 L_q^2),

    which is 000 Theorem 1's numerator (``a cos x - b sin x = c cos(x + alpha)`` with
    ``a = (L_d^2 + L_q^2) delta``, ``b = 2 L_d L_q``). ``variable = "lambda"`` is the
    derivative with respect to ``lambda_{k-1}`` (this module's decision). With respect to
    ``lambda_k = A lambda_{k-1} + Ts u`` (``variable = "lambda_next"``) the Jacobian is
    ``J_h A^-1`` and the determinant is divided by ``det A = 1 + delta^2`` — the factor
    ``(Ts^2 omega^2 + 1)`` in the paper's printed denominator. Either way it is zero for
    ``omega = 0`` at every angle; for ``L_d = L_q = L`` it is ``(delta cos delta - sin delta)/L^2``
    (divided by ``1 + delta^2``), about ``-delta^3 / (3 L^2)``.
    """
    _check_phase(phase)
    th = np.asarray(theta, dtype=float)
    delta = Ts * np.asarray(omega, dtype=float)
    num = (
        delta * (L_d**2 + L_q**2) * np.cos(delta)
        - 2.0 * L_d * L_q * np.sin(delta)
        - delta * (L_d**2 - L_q**2) * np.cos(2.0 * th - phase * 4.0 * np.pi / 3.0 + delta)
    )
    det = num / (2.0 * L_d**2 * L_q**2)
    if variable == "lambda":
        return det
    if variable == "lambda_next":
        return det / (1.0 + delta**2)
    raise InvalidProblemError(f"variable = {variable!r}: allowed values are ['lambda', 'lambda_next']")


def singular_positions(omega: float, *, L_d: float, L_q: float, Ts: float, phase: int = 0) -> np.ndarray:
    r"""The four angles per electrical period where ``det J_h = 0`` (000 Corollary 1, eq. 21).

    ``theta_1 = (arccos x + s 4pi/3 - Ts omega)/2``, ``theta_2 = theta_1 + pi``,
    ``theta_3 = (2pi - arccos x + s 4pi/3 - Ts omega)/2``, ``theta_4 = theta_3 + pi``, with
    ``x = [(L_d^2 + L_q^2) delta cos delta - 2 L_d L_q sin delta] / ((L_d^2 - L_q^2) delta)``
    (the paper's ``c_SigmaDelta cos(Ts omega + alpha) / (2 L_Sigma L_Delta Ts omega)``),
    returned sorted in ``[0, 2pi)`` [rad]. Empty when ``omega = 0`` (every angle is singular),
    when ``L_d = L_q`` (none is) or when ``|x| > 1`` (none is).
    """
    _check_phase(phase)
    delta = Ts * omega
    if delta == 0.0 or L_d == L_q:
        return np.zeros(0)
    x = ((L_d**2 + L_q**2) * delta * math.cos(delta) - 2.0 * L_d * L_q * math.sin(delta)) / (
        (L_d**2 - L_q**2) * delta
    )
    if abs(x) > 1.0:
        return np.zeros(0)
    a = math.acos(x)
    t1 = 0.5 * (a + phase * 4.0 * math.pi / 3.0 - delta)
    t3 = 0.5 * (2.0 * math.pi - a + phase * 4.0 * math.pi / 3.0 - delta)
    return np.sort(np.mod([t1, t1 + math.pi, t3, t3 + math.pi], 2.0 * math.pi))


def jacobian_grid(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``J_h`` of ``model`` (its transition) at every ``(theta, omega)`` pair of the broadcast
    grid, with ``theta+ = theta + Ts omega``; shape ``broadcast.shape + (2, 2)`` [1/H]."""
    th, om = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(omega, dtype=float))
    out = np.empty(th.shape + (2, 2))
    for idx in np.ndindex(th.shape):
        t, w = float(th[idx]), float(om[idx])
        out[idx] = model.jacobian(t, t + model.Ts * w, w)
    return out


def det_jacobian_extended(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``det J_h`` of ``model`` on the grid from its rows (:meth:`VirtualFluxModel.jacobian`)
    evaluated in ``np.longdouble``, as an independent reference for :func:`det_jacobian`.

    Near the zero set the float64 determinant of float64 rows loses about
    ``eps |r1| |r2| / |det J_h|`` relative accuracy (the rows' rounding alone, before any
    cancellation in the determinant); extended precision (64-bit mantissa on x86-64; equal to
    float64 on platforms without it) moves that floor three decades down. [1/H^2]
    """
    ld = np.longdouble
    th, om = np.broadcast_arrays(np.asarray(theta, dtype=ld), np.asarray(omega, dtype=ld))
    delta = ld(model.Ts) * om
    phi = th - ld(model.phase) * ld(2.0) * ld(np.pi) / ld(3.0)
    inv_d, inv_q = ld(1.0) / ld(model.L_d), ld(1.0) / ld(model.L_q)
    a1, b1 = np.cos(phi) * inv_d, -np.sin(phi) * inv_q  # c_s(theta)' L^-1
    c0, c1 = np.cos(phi + delta) * inv_d, -np.sin(phi + delta) * inv_q  # c_s(theta+)' L^-1
    if model.transition == "euler":  # A = [[1, delta], [-delta, 1]]
        a2, b2 = c0 - delta * c1, delta * c0 + c1
    else:  # A = [[cos delta, sin delta], [-sin delta, cos delta]]
        cd, sd = np.cos(delta), np.sin(delta)
        a2, b2 = c0 * cd - c1 * sd, c0 * sd + c1 * cd
    return np.asarray(a1 * b2 - b1 * a2, dtype=float)


def jacobian_condition(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """2-norm condition number of ``J_h`` on the grid (``inf`` where it is singular)."""
    return np.linalg.cond(jacobian_grid(model, theta, omega))


def hessian_grid(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """Hessian ``2 (J_h' N J_h + rho A'WA)`` of the cost (000 eq. 6, 20) on the grid."""
    Jh = jacobian_grid(model, theta, omega)
    om = np.broadcast_to(np.asarray(omega, dtype=float), Jh.shape[:-2])
    A = np.empty(Jh.shape)
    for idx in np.ndindex(om.shape):
        A[idx] = transition_matrix(float(om[idx]), model.Ts, model.transition)
    AtWA = np.swapaxes(A, -1, -2) @ model.W @ A
    return 2.0 * (np.swapaxes(Jh, -1, -2) @ model.N @ Jh + model.rho * AtWA)


def det_hessian(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """``det`` of the cost's Hessian on the grid (000 Fig. 4) [1/H^4]."""
    return np.linalg.det(hessian_grid(model, theta, omega))


def min_hessian_eigenvalue(model: VirtualFluxModel, theta: ArrayLike, omega: ArrayLike) -> np.ndarray:
    """Smallest eigenvalue of the Hessian on the grid: ``> 0`` means strictly convex (000 Theorem 5)."""
    return np.linalg.eigvalsh(hessian_grid(model, theta, omega))[..., 0]

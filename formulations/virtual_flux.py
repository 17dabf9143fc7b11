r"""The one-phase-current-sensor virtual-flux observer problem (paper 000).

Notation (docs/conventions.md, docs/estimators.md): ``_dq`` rotor frame, angles electrical
[rad], speeds electrical [rad/s], fluxes [Wb], currents [A], voltages [V].
``J = [[0, -1], [1, 0]]``, ``L = diag(L_d, L_q)``, ``psi_r = [psi_f, 0]``, the sensed phase
``s`` in {0, 1, 2} (a, b, c) with output row (000 eq. 12)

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

The paper's solver (000 eq. 22-23) is the damped Newton iteration of :meth:`ObserverStep.newton`
(compiled in :mod:`formulations._virtual_flux_kernels`). The identifiability and convexity
analysis (000 Theorems 1-5, Corollary 1, eq. 21) is :mod:`formulations.virtual_flux_analysis`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from formulations._checks import check_phase, positive
from formulations._virtual_flux_kernels import newton_kernel, stage_arrays, step_arrays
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
    check_phase(s)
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
        check_phase(self.phase)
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
        G, _, _, _ = step_arrays(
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
        G, b, A, d = step_arrays(
            float(theta_prev), float(theta), float(omega), float(i_prev), float(i), u,
            self.Ts, self.phase, self.L_d, self.L_q, self.psi_f, self.transition == "exact",
        )  # fmt: skip
        return ObserverStep(model=self, G=G, b=b, A=A, d=d, lambda_g=lam_g)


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

    def stage_update(self) -> dict[str, np.ndarray]:
        """The changing arrays of :meth:`staged` (``Q, q, C, d_lb, d_ub``, computed in one
        compiled call), as keyword arguments of a solver's ``update_stages`` for a solver set
        up with an earlier sample's :meth:`staged`."""
        m = self.model
        fb, cb = m.flux_bounds, m.current_bounds
        Q, q, C, d_lb, d_ub = stage_arrays(
            self.G, self.b, self.A, self.d, self.lambda_g, m.N, m.W, m.rho, m.L_inv, m.psi_r,
            _NO_BOX if fb is None else fb[0], _NO_BOX if fb is None else fb[1], fb is not None,
            _NO_BOX if cb is None else cb[0], _NO_BOX if cb is None else cb[1], cb is not None,
        )  # fmt: skip
        return {"Q": Q, "q": q, "C": C, "d_lb": d_lb, "d_ub": d_ub}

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
        x, lam, iterations, converged, g_step = newton_kernel(
            self.G, self.b, self.A, self.d, self.lambda_g, m.N, m.W, float(m.rho), x, from_start,
            1.0 if rule else float(gamma), rule, float(eps), max_iter, MAX_CONDITION,
        )  # fmt: skip
        return NewtonResult(x, lam, iterations, converged, g_step)


#: The zero input of :meth:`VirtualFluxModel.jacobian`'s call to the compiled ``step_arrays``.
_NO_INPUT = np.zeros(2)
#: Stand-in bound of :meth:`ObserverStep.stage_update`'s compiled call for a box not given.
_NO_BOX = np.zeros(2)
#: Placeholder start point of the compiled ``newton_kernel`` when it computes the start itself.
_NO_START = np.zeros(2)

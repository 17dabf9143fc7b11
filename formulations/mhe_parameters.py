"""The tuning of the active-flux MHE (paper 001): its covariances and its constraint sets.

:class:`MHEWeights` holds ``Q_w, R_v, Pi_0`` (001 eq. 16-20), :class:`MHEBounds` the boxes X,
W, V of 001 eq. 15 and the optional bounds on the flux states (polygon, lower bound on the
magnitude) that :mod:`formulations.mhe` writes as rows of the window's ``C_k``.
``NX, NW, NY`` are the dimensions of the state ``x = (i_ab, psi_ab)``, of ``w`` and of the
measurement ``y = i_ab``.

Units: currents and flux states in A, ``w`` in A per sample, covariances in A^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solvers.errors import InvalidProblemError

NX = 4
NW = 4
NY = 2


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
                raise InvalidProblemError(f"MHEWeights.{name} must have shape ({n}, {n}), got {M.shape}")
            if not np.all(np.isfinite(M)) or np.max(np.abs(M - M.T)) > 1e-12 * max(1.0, np.max(np.abs(M))):
                raise InvalidProblemError(f"MHEWeights.{name} must be finite and symmetric")
            if np.min(np.linalg.eigvalsh(M)) <= 0:
                raise InvalidProblemError(f"MHEWeights.{name} must be positive definite")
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
                raise InvalidProblemError(
                    f"MHEBounds.{lo} <= MHEBounds.{hi} must hold (no NaN), got {a}, {b}"
                )
            a.setflags(write=False)
            b.setflags(write=False)
            object.__setattr__(self, lo, a)
            object.__setattr__(self, hi, b)
        if not (self.psi_max > 0):
            raise InvalidProblemError(f"MHEBounds.psi_max must be > 0, got {self.psi_max!r}")
        if isinstance(self.n_polygon, bool) or not isinstance(self.n_polygon, int) or self.n_polygon < 0:
            raise InvalidProblemError(f"MHEBounds.n_polygon must be an int >= 0, got {self.n_polygon!r}")
        if not (np.isfinite(self.psi_min) and 0 <= self.psi_min < self.psi_max):
            raise InvalidProblemError(
                f"MHEBounds.psi_min must be finite, >= 0 and < psi_max, got {self.psi_min!r}"
            )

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

r"""FIR least-squares output filter of direct estimates (paper 002 eq. 7-11).

Over the last ``N + 1`` raw estimates ``(theta_{k-j}, omega_{k-j})``, ``j = 0..N`` (angles
unwrapped), the unknowns ``xi = [a, b, c]`` (speed decrement per sample [rad/s], filtered
speed [rad/s], filtered angle [rad]) fit, in the least-squares sense::

    omega_{k-j}                 = b - j a                            j = 0..N      (7)
    theta_{k-j} - theta_{k-j-1} = Ts (b - (j+1) a)                   j = 0..N-1    (8)
    theta_{k-j}                 = c - Ts (j b - j (j+1)/2 a)         j = 0..N      (9)

i.e. ``H xi = F`` (eq. 10) with the rows of ``H`` (eq. 11, whose printed form is garbled)
built from these equations: ``[-j, 1, 0]``, ``[-(j+1) Ts, Ts, 0]``, ``[Ts j(j+1)/2, -Ts j, 1]``.
``H`` is constant, so the unconstrained fit is ``xi = H^+ F`` with the pseudo-inverse computed
once (:class:`FIRFilter`). :class:`BoundedFIRFilter` solves the same least squares as a QP
through the solver layer, with bounds on the acceleration ``|a| <= Ts alpha_max`` and the
speed ``|b| <= omega_max``::

    minimize 1/2 xi' (2 H'H) xi - (2 H'F)' xi   s.t.   -Ts alpha_max <= a <= Ts alpha_max,
                                                      -omega_max    <= b <= omega_max

For ``N = 0`` the fit returns the raw estimate (``b = omega_k``, ``c = theta_k``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from solvers import QP, QPSolution, SolverSettings, make_solver
from solvers.base import BaseSolver
from solvers.errors import InvalidProblemError


def fir_matrix(N: int, Ts: float) -> np.ndarray:
    """``H`` of 002 eq. 10-11, shape ``(3N + 2, 3)``, rows ordered as eq. 7, 8, 9.

    Parameters
    ----------
    N : int
        Window length (``N + 1`` estimates), ``N >= 0``.
    Ts : float
        Sample period [s].
    """
    if isinstance(N, bool) or not isinstance(N, int) or N < 0:
        raise InvalidProblemError(f"N must be an int >= 0, got {N!r}")
    if not (isinstance(Ts, int | float) and math.isfinite(Ts) and Ts > 0):
        raise InvalidProblemError(f"Ts must be a finite number > 0, got {Ts!r}")
    j = np.arange(N + 1, dtype=float)
    speed = np.column_stack([-j, np.ones(N + 1), np.zeros(N + 1)])
    jd = np.arange(1, N + 1, dtype=float)
    increment = np.column_stack([-jd * Ts, np.full(N, Ts), np.zeros(N)])
    position = np.column_stack([Ts * j * (j + 1) / 2, -Ts * j, np.ones(N + 1)])
    return np.vstack([speed, increment, position])


def fir_rhs(theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``F`` of 002 eq. 10 from the window, newest first.

    Parameters
    ----------
    theta : ndarray, shape (N + 1,)
        ``theta_k, theta_{k-1}, ..., theta_{k-N}``, unwrapped [rad].
    omega : ndarray, shape (N + 1,)
        ``omega_k, ..., omega_{k-N}`` [rad/s].
    """
    th = np.asarray(theta, dtype=float)
    om = np.asarray(omega, dtype=float)
    if th.ndim != 1 or th.shape != om.shape or th.size < 1:
        raise InvalidProblemError(
            f"theta and omega must be 1-D of equal length N + 1 >= 1, got {th.shape} and {om.shape}"
        )
    return np.concatenate([om, th[:-1] - th[1:], th])


@dataclass(frozen=True)
class FIRFilter:
    """Unconstrained FIR least squares ``xi = H^+ F`` (002 eq. 10), ``H^+`` precomputed.

    Attributes
    ----------
    N : int
        Window length (``N + 1`` estimates).
    Ts : float
        Sample period [s].
    """

    N: int
    Ts: float
    H: np.ndarray = field(init=False, repr=False)
    H_pinv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        H = fir_matrix(self.N, self.Ts)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "H_pinv", np.linalg.pinv(H))

    def fit(self, theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """``xi = [a, b, c]`` for the window (newest first, angles unwrapped)."""
        F = fir_rhs(theta, omega)
        if F.size != self.H.shape[0]:
            raise InvalidProblemError(f"window has {len(theta)} estimates, the filter needs {self.N + 1}")
        return self.H_pinv @ F


class BoundedFIRFilter:
    """FIR least squares with acceleration and speed bounds, as a QP (persistent solver).

    Set up once (``P = 2 H'H`` and the bound rows are constant); each :meth:`fit` updates
    ``q = -2 H'F`` and solves, warm-started from the previous solution.

    Parameters
    ----------
    N : int
        Window length (``N + 1`` estimates).
    Ts : float
        Sample period [s].
    alpha_max : float
        Bound on the electrical acceleration ``|a| / Ts`` [rad/s^2] (``inf``: none).
    omega_max : float
        Bound on the filtered speed ``|b|`` [rad/s] (``inf``: none).
    solver : str
        Backend name of the solver layer.
    settings : SolverSettings, optional
        Backend settings.
    """

    def __init__(
        self,
        N: int,
        Ts: float,
        *,
        alpha_max: float = math.inf,
        omega_max: float = math.inf,
        solver: str = "clarabel",
        settings: SolverSettings | None = None,
    ) -> None:
        for name, value in (("alpha_max", alpha_max), ("omega_max", omega_max)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise InvalidProblemError(f"{name} must be a number > 0 (inf for no bound), got {value!r}")
        self.N = N
        self.Ts = Ts
        self.alpha_max = float(alpha_max)
        self.omega_max = float(omega_max)
        self.H = fir_matrix(N, Ts)
        bound = np.array([self.alpha_max * Ts, self.omega_max])
        self._qp = QP(
            P=2.0 * self.H.T @ self.H,
            q=np.zeros(3),
            A=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
            l=-bound,
            u=bound,
        )
        self._solver: BaseSolver = make_solver(solver, settings)
        self._solver.setup(self._qp)

    def solve(self, theta: np.ndarray, omega: np.ndarray) -> QPSolution:
        """Solve the bounded fit for the window (newest first, angles unwrapped).

        Returns the solver layer's :class:`~solvers.QPSolution`; ``x = [a, b, c]`` when its
        status is ok (a failed solve is a status, never an exception).
        """
        F = fir_rhs(theta, omega)
        if F.size != self.H.shape[0]:
            raise InvalidProblemError(f"window has {len(theta)} estimates, the filter needs {self.N + 1}")
        self._solver.update(q=-2.0 * self.H.T @ F)
        return self._solver.solve()

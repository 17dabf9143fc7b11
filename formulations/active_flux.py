r"""Active-flux model of a PMSM in the stationary frame, its discretization and Luenberger gain.

Paper 001 (Andersson & Thiringer 2018), eq. 1-7, 10 and 14. The active flux
``lambda_a = psi_f + (L_d - L_q) i_d`` [Wb] lies on the rotor d axis; with the state
(001 eq. 6)

    x = [i_a, i_b, lambda_a cos(theta) / L_q, lambda_a sin(theta) / L_q]     [A]

the machine reads ``dx/dt = A(omega) x + B u``, ``y = C x`` (001 eq. 7) with ``u = v_ab``
[V], ``y = i_ab`` [A]:

    A = [[-R/L_q, 0, 0, omega], [0, -R/L_q, -omega, 0], [0, 0, 0, -omega], [0, 0, omega, 0]]
    B = [[1/L_q, 0], [0, 1/L_q], [0, 0], [0, 0]],   C = [I_2, 0]

(``d lambda_a / dt`` is neglected, as in the paper). Only ``R`` [ohm] and ``L_q`` [H]
appear; ``omega`` [rad/s, electrical] is the latest speed estimate.

Complex form. Every 2x2 block of ``A`` is ``c_r I + c_i J`` (``J`` the +90 degree rotation),
i.e. a complex scalar acting on ``i = i_a + j i_b`` and ``psi = x_3 + j x_4``:

    di/dt = -(R/L_q) i - j omega psi + u / L_q,     dpsi/dt = j omega psi.

Sums and products keep this structure, so the discrete model and the Luenberger gain are
2x2 complex matrices, computed in closed form; :func:`complex_to_real` maps them to the
real 4x4 / 4x2 arrays.

Discretization (001 eq. 14): ``S = sum_{n=0}^{terms-1} A^n h^{n+1} / (n+1)!``,
``A_d = I + A S``, ``B_d = S B``; the paper uses three terms (local error O(h^4)).

Luenberger feedback (001 eq. 10, 15): ``x_{k+1} = A_d x_k + B_d u_k + L (y_k - C x_k)``, so
the error obeys ``e_{k+1} = (A_d - L C) e_k``. The gain places the two complex
eigenvalues of ``A_d - L C`` at ``z = exp(p h)`` for the speed-scheduled continuous poles

    p_1 = -kappa R / L_q                                   (current error, kappa ~ 10)
    p_2 = j omega - zeta omega^2 / sqrt(omega^2 + omega_c^2)   (flux error)

The plant's own poles are ``-R/L_q`` and ``+-j omega``: ``p_1`` is ``kappa`` times faster and
``p_2`` moves the flux pole off the imaginary axis with a damping that grows like
``zeta |omega|`` above ``omega_c`` (and like ``omega^2`` below it, which keeps the gain
continuous through zero speed). At ``omega = 0`` the flux is not observable and its
eigenvalue stays at 1 whatever the gain (001 section III-B); the gain is then zero on the
flux rows.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Default pole placement: current error ``kappa`` times faster than ``R/L_q`` (001 III-B).
KAPPA = 10.0
#: Default damping of the flux error pole at high speed.
ZETA = 0.5

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def continuous_model(omega: float, R: float, L_q: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A (4, 4), B (4, 2), C (2, 4))`` of the active-flux model, 001 eq. 7.

    Parameters
    ----------
    omega
        Electrical speed [rad/s].
    R
        Stator resistance [ohm].
    L_q
        q-axis inductance [H].
    """
    a = R / L_q
    A = np.array(
        [
            [-a, 0.0, 0.0, omega],
            [0.0, -a, -omega, 0.0],
            [0.0, 0.0, 0.0, -omega],
            [0.0, 0.0, omega, 0.0],
        ]
    )
    B = np.zeros((4, 2))
    B[0, 0] = B[1, 1] = 1.0 / L_q
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    return A, B, C


def discretize(A: np.ndarray, B: np.ndarray, h: float, terms: int = 3) -> tuple[np.ndarray, np.ndarray]:
    r"""Truncated zero-order-hold discretization, 001 eq. 14.

    ``S = sum_{n=0}^{terms-1} A^n h^{n+1} / (n+1)!``, ``A_d = I + A S``, ``B_d = S B``.
    ``terms = 1`` is forward Euler; as ``terms`` grows ``A_d -> expm(A h)``.

    Parameters
    ----------
    A, B
        Continuous-time matrices, ``(n, n)`` and ``(n, m)``.
    h
        Step [s].
    terms
        Number of terms of the series ``S`` (the paper uses 3).
    """
    n = A.shape[0]
    S = np.zeros((n, n))
    term = np.eye(n) * h
    for k in range(terms):
        S += term
        term = term @ A * (h / (k + 2))
    return np.eye(n) + A @ S, S @ B


def complex_to_real(M: np.ndarray) -> np.ndarray:
    """Real matrix of a complex one acting on ``[x_1 + j x_2, x_3 + j x_4, ...]``.

    Entry ``c`` becomes the 2x2 block ``Re(c) I + Im(c) J``.
    """
    M = np.atleast_2d(M)
    out = np.kron(M.real, np.eye(2)) + np.kron(M.imag, _J)
    return out


@numba.njit(cache=True)
def af_discrete_complex(omega: float, R: float, L_q: float, h: float, terms: int) -> tuple:
    """Complex form of ``A_d`` and ``B_d`` (eq. 14 applied to eq. 7).

    Returns ``(a11, a12, a22, b1)``: ``A_d = [[a11, a12], [0, a22]]`` on ``[i, psi]`` and
    ``B_d = [b1, 0]`` (a real multiple of the complex input ``u_a + j u_b``).
    """
    al = -R / L_q + 0.0j
    be = -1.0j * omega
    ga = 1.0j * omega
    # S = sum_n A^n h^{n+1}/(n+1)!; A^n = [[al^n, beta_n], [0, ga^n]] with
    # beta_{n+1} = al beta_n + be ga^n.
    s11 = 0.0j
    s12 = 0.0j
    s22 = 0.0j
    p11 = 1.0 + 0.0j
    p12 = 0.0j
    p22 = 1.0 + 0.0j
    coef = h
    for n in range(terms):
        s11 += coef * p11
        s12 += coef * p12
        s22 += coef * p22
        p12 = al * p12 + be * p22
        p11 = al * p11
        p22 = ga * p22
        coef = coef * h / (n + 2)
    a11 = 1.0 + al * s11
    a12 = al * s12 + be * s22
    a22 = 1.0 + ga * s22
    b1 = s11 / L_q
    return a11, a12, a22, b1


@numba.njit(cache=True)
def af_gain_complex(
    omega: float,
    R: float,
    a11: complex,
    a12: complex,
    a22: complex,
    L_q: float,
    h: float,
    kappa: float,
    zeta: float,
    omega_c: float,
) -> tuple:
    """Complex Luenberger gain ``(l1, l2)`` placing ``eig(A_d - L C)`` at ``exp(p_1 h), exp(p_2 h)``.

    With ``A_d = [[a11, a12], [0, a22]]`` and ``L = [l1, l2]``, the characteristic polynomial
    of ``A_d - L C`` is ``z^2 - (a11 - l1 + a22) z + (a11 - l1) a22 + a12 l2``; matching it to
    ``(z - z1)(z - z2)`` gives ``l1 = a11 + a22 - z1 - z2`` and
    ``l2 = (z1 - a22)(z2 - a22) / a12``.
    """
    p1 = -kappa * R / L_q
    sigma = zeta * omega * omega / math.sqrt(omega * omega + omega_c * omega_c)
    z1 = math.exp(p1 * h) + 0.0j
    z2 = math.exp(-sigma * h) * (math.cos(omega * h) + 1.0j * math.sin(omega * h))
    l1 = a11 + a22 - z1 - z2
    if abs(a12) < 1e-300:
        l2 = 0.0j
    else:
        l2 = (z1 - a22) * (z2 - a22) / a12
    return l1, l2


@numba.njit(cache=True)
def fill_real_model(
    a11: complex, a12: complex, a22: complex, b1: complex, l1: complex, l2: complex,
    A_d: np.ndarray, B_d: np.ndarray, L: np.ndarray,
) -> None:  # fmt: skip
    """Write the real ``A_d (4, 4)``, ``B_d (4, 2)``, ``L (4, 2)`` of the complex blocks in place."""
    A_d[:] = 0.0
    B_d[:] = 0.0
    for r, c, v in ((0, 0, a11), (0, 1, a12), (1, 1, a22)):
        A_d[2 * r, 2 * c] = v.real
        A_d[2 * r, 2 * c + 1] = -v.imag
        A_d[2 * r + 1, 2 * c] = v.imag
        A_d[2 * r + 1, 2 * c + 1] = v.real
    B_d[0, 0] = b1.real
    B_d[0, 1] = -b1.imag
    B_d[1, 0] = b1.imag
    B_d[1, 1] = b1.real
    for r, v in ((0, l1), (1, l2)):
        L[2 * r, 0] = v.real
        L[2 * r, 1] = -v.imag
        L[2 * r + 1, 0] = v.imag
        L[2 * r + 1, 1] = v.real


@numba.njit(cache=True)
def luenberger_transition(
    omega: float, R: float, L_q: float, h: float, terms: int, kappa: float, zeta: float, omega_c: float,
    u: np.ndarray, y: np.ndarray, feedback: bool, F: np.ndarray, c: np.ndarray,
) -> None:  # fmt: skip
    """The MHE's transition ``x_{k+1} = F x_k + c + w_k`` (001 eq. 15), written into ``F (4, 4)``, ``c (4,)``.

    ``F = A_d - L C``, ``c = B_d u + L y`` with ``A_d, B_d`` of eq. 14 at speed ``omega``
    [rad/s] and the speed-scheduled gain ``L`` (``L = 0`` when ``feedback`` is False, e.g. for
    a sample without a measurement); ``u`` [V], ``y`` [A].
    """
    a11, a12, a22, b1 = af_discrete_complex(omega, R, L_q, h, terms)
    if feedback:
        l1, l2 = af_gain_complex(omega, R, a11, a12, a22, L_q, h, kappa, zeta, omega_c)
    else:
        l1 = 0.0j
        l2 = 0.0j
    B_d = np.empty((4, 2))
    L = np.empty((4, 2))
    fill_real_model(a11, a12, a22, b1, l1, l2, F, B_d, L)
    for i in range(4):
        F[i, 0] -= L[i, 0]
        F[i, 1] -= L[i, 1]
        c[i] = B_d[i, 0] * u[0] + B_d[i, 1] * u[1] + L[i, 0] * y[0] + L[i, 1] * y[1]


def discrete_model(
    omega: float, R: float, L_q: float, h: float, terms: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A_d (4, 4), B_d (4, 2), C (2, 4))`` of the active-flux model (001 eq. 7 and 14).

    Parameters
    ----------
    omega
        Electrical speed [rad/s].
    R, L_q
        Stator resistance [ohm], q-axis inductance [H].
    h
        Sample period [s].
    terms
        Number of terms of the series ``S`` (001 uses 3).
    """
    a11, a12, a22, b1 = af_discrete_complex(float(omega), float(R), float(L_q), float(h), int(terms))
    A_d = np.empty((4, 4))
    B_d = np.empty((4, 2))
    L = np.empty((4, 2))
    fill_real_model(a11, a12, a22, b1, 0j, 0j, A_d, B_d, L)
    return A_d, B_d, np.hstack([np.eye(2), np.zeros((2, 2))])


def luenberger_gain(
    omega: float,
    R: float,
    L_q: float,
    h: float,
    *,
    terms: int = 3,
    kappa: float = KAPPA,
    zeta: float = ZETA,
    omega_c: float | None = None,
) -> np.ndarray:
    """Speed-scheduled Luenberger gain ``L (4, 2)`` of 001 eq. 10 / 15 (see the module docstring).

    Parameters
    ----------
    omega
        Electrical speed the gain is scheduled at [rad/s].
    R, L_q
        Stator resistance [ohm], q-axis inductance [H].
    h
        Sample period [s].
    terms
        Terms of the discretization series (as for :func:`discrete_model`).
    kappa
        Current-error pole at ``-kappa R / L_q``.
    zeta
        Flux-error damping at high speed: ``Re p_2 -> -zeta |omega|``.
    omega_c
        Speed [rad/s] below which the flux damping falls off like ``omega^2``; default
        ``kappa R / L_q``.
    """
    oc = kappa * R / L_q if omega_c is None else omega_c
    a11, a12, a22, b1 = af_discrete_complex(float(omega), float(R), float(L_q), float(h), int(terms))
    l1, l2 = af_gain_complex(float(omega), float(R), a11, a12, a22, float(L_q), float(h), kappa, zeta, oc)
    A_d = np.empty((4, 4))
    B_d = np.empty((4, 2))
    L = np.empty((4, 2))
    fill_real_model(a11, a12, a22, b1, l1, l2, A_d, B_d, L)
    return L


def active_flux_state(
    theta: float, i_ab: np.ndarray, i_d: float, L_d: float, L_q: float, psi_f: float
) -> np.ndarray:
    """The state ``x`` of 001 eq. 6 [A] from the rotor angle and currents.

    ``lambda_a = psi_f + (L_d - L_q) i_d`` (001 eq. 1), ``x = [i_ab, lambda_a [cos, sin](theta) / L_q]``.
    """
    lam_a = psi_f + (L_d - L_q) * i_d
    return np.array([i_ab[0], i_ab[1], lam_a * math.cos(theta) / L_q, lam_a * math.sin(theta) / L_q])

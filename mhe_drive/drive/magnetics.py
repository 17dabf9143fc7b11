r"""Flux maps of the plant: current from flux (closed form) and flux from current (Newton).

The plant integrates the flux linkage ``lambda_dq`` and needs ``i_dq = l^{-1}(lambda_dq)`` at
every stage; the linear map ``lambda_dq = L i_dq + psi_r`` is the special case of the
saturated one (:class:`~mhe_drive.drive.parameters.SaturationParameters`) with zero
saturation coefficients. Both derive from one magnetic energy ``W(lambda_dq)`` with
``i_dq = grad W``, so the energy balance
``3/2 v^T i = 3/2 R |i|^2 + T_e omega_m + 3/2 dW/dt`` holds exactly (SPEC section 1).

The compiled functions take the packed record of :data:`FLUX_DTYPE` built by :func:`pack_flux`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mhe_drive.drive.parameters import MotorParameters, SaturationParameters
from mhe_drive.errors import ParameterError

#: Packed flux-map record for the compiled code.
FLUX_DTYPE = np.dtype(
    [
        ("psi_f", "f8"),
        ("a_d0", "f8"),
        ("a_q0", "f8"),
        ("a_dd", "f8"),
        ("a_qq", "f8"),
        ("a_dq", "f8"),
        ("S", "f8"),
        ("T", "f8"),
        ("U", "f8"),
        ("V", "f8"),
        ("saturated", "i8"),
    ]
)


def pack_flux(motor: MotorParameters, saturation: SaturationParameters | None = None) -> np.ndarray:
    """Pack the flux map of ``motor`` (and its saturation) into a ``(1,)`` :data:`FLUX_DTYPE` array."""
    rec = np.zeros(1, dtype=FLUX_DTYPE)
    rec["psi_f"] = motor.psi_f
    rec["a_d0"] = 1.0 / motor.L_d
    rec["a_q0"] = 1.0 / motor.L_q
    if saturation is not None:
        for name in ("a_dd", "a_qq", "a_dq", "S", "T", "U", "V"):
            rec[name] = getattr(saturation, name)
        rec["saturated"] = int(saturation.a_dd > 0 or saturation.a_qq > 0 or saturation.a_dq > 0)
    return rec


def saturation_from_targets(
    motor: MotorParameters,
    i_ref: float,
    drop_d: float,
    drop_q: float,
    a_dq: float = 0.0,
    *,
    S: float = 4.0,
    T: float = 4.0,
    U: float = 1.0,
    V: float = 0.0,
) -> SaturationParameters:
    r"""Saturation coefficients giving chosen apparent-inductance drops at a current ``i_ref``.

    Without cross-saturation, ``i_q = a_q0 lambda_q + a_qq |lambda_q|^T lambda_q``; requiring
    ``lambda_q = (1 - drop_q) L_q i_ref`` at ``i_q = i_ref`` gives
    ``a_qq = (i_ref - lambda_q / L_q) / |lambda_q|^(T+1)``, likewise for d.

    Parameters
    ----------
    motor : MotorParameters
        Unsaturated inductances.
    i_ref : float
        Current at which the drops are specified [A], > 0.
    drop_d, drop_q : float
        Relative drop of ``(lambda - psi_r)/i`` at ``i_ref`` on each axis, in ``[0, 1)``.
    a_dq : float
        Cross-saturation coefficient, >= 0.
    S, T, U, V : float
        Exponents of :class:`SaturationParameters`.
    """
    if not (math.isfinite(i_ref) and i_ref > 0):
        raise ParameterError(f"saturation_from_targets: i_ref must be > 0, got {i_ref!r}")
    for name, drop in (("drop_d", drop_d), ("drop_q", drop_q)):
        if not (0.0 <= drop < 1.0):
            raise ParameterError(f"saturation_from_targets: {name} must be in [0, 1), got {drop!r}")
    lam_d = (1.0 - drop_d) * motor.L_d * i_ref
    lam_q = (1.0 - drop_q) * motor.L_q * i_ref
    a_dd = (i_ref - lam_d / motor.L_d) / lam_d ** (S + 1.0)
    a_qq = (i_ref - lam_q / motor.L_q) / lam_q ** (T + 1.0)
    return SaturationParameters(a_dd=a_dd, a_qq=a_qq, a_dq=a_dq, S=S, T=T, U=U, V=V)


@numba.njit(cache=True)
def current_from_flux(fx, lam_d: float, lam_q: float) -> tuple[float, float]:
    r"""``i_dq = grad W(lambda_dq)`` [A] for the packed flux map ``fx`` (a :data:`FLUX_DTYPE` record).

    Linear: ``i_d = (lambda_d - psi_f)/L_d``, ``i_q = lambda_q/L_q``.
    """
    x = lam_d - fx.psi_f
    if fx.saturated == 0:
        return fx.a_d0 * x, fx.a_q0 * lam_q
    ax = abs(x)
    aq = abs(lam_q)
    g_d = fx.a_d0 + fx.a_dd * ax**fx.S + fx.a_dq / (fx.V + 2.0) * ax**fx.U * aq ** (fx.V + 2.0)
    g_q = fx.a_q0 + fx.a_qq * aq**fx.T + fx.a_dq / (fx.U + 2.0) * ax ** (fx.U + 2.0) * aq**fx.V
    return g_d * x, g_q * lam_q


@numba.njit(cache=True)
def magnetic_energy(fx, lam_d: float, lam_q: float) -> float:
    r"""Magnetic energy ``W(lambda_dq)`` per (amplitude-invariant) dq unit [J]; stored energy is ``3/2 W``.

    Linear: ``W = (lambda - psi_r)^T L^{-1} (lambda - psi_r) / 2``.
    """
    x = lam_d - fx.psi_f
    w = 0.5 * fx.a_d0 * x * x + 0.5 * fx.a_q0 * lam_q * lam_q
    if fx.saturated == 0:
        return w
    ax = abs(x)
    aq = abs(lam_q)
    w += fx.a_dd / (fx.S + 2.0) * ax ** (fx.S + 2.0) + fx.a_qq / (fx.T + 2.0) * aq ** (fx.T + 2.0)
    w += fx.a_dq / ((fx.U + 2.0) * (fx.V + 2.0)) * ax ** (fx.U + 2.0) * aq ** (fx.V + 2.0)
    return w


@numba.njit(cache=True)
def _hessian(fx, lam_d: float, lam_q: float) -> tuple[float, float, float]:
    """Second derivatives ``(W_dd, W_dq, W_qq)`` of the magnetic energy (incremental inverse inductances)."""
    x = lam_d - fx.psi_f
    if fx.saturated == 0:
        return fx.a_d0, 0.0, fx.a_q0
    ax = abs(x)
    aq = abs(lam_q)
    S, T, U, V = fx.S, fx.T, fx.U, fx.V
    c = fx.a_dq / ((U + 2.0) * (V + 2.0))
    W_dd = fx.a_d0 + fx.a_dd * (S + 1.0) * ax**S + c * (U + 2.0) * (U + 1.0) * ax**U * aq ** (V + 2.0)
    W_qq = fx.a_q0 + fx.a_qq * (T + 1.0) * aq**T + c * (V + 2.0) * (V + 1.0) * ax ** (U + 2.0) * aq**V
    W_dq = c * (U + 2.0) * (V + 2.0) * ax ** (U + 1.0) * aq ** (V + 1.0) * np.sign(x) * np.sign(lam_q)
    return W_dd, W_dq, W_qq


@numba.njit(cache=True)
def flux_from_current(fx, i_d: float, i_q: float) -> tuple[float, float]:
    r"""Inverse map ``lambda_dq = l(i_dq)`` [Wb]: the minimizer of the convex ``W(lambda) - i^T lambda``.

    Closed form for the linear map; damped Newton otherwise (converges to round-off).
    """
    lam_d = fx.psi_f + i_d / fx.a_d0
    lam_q = i_q / fx.a_q0
    if fx.saturated == 0:
        return lam_d, lam_q
    for _ in range(100):
        c_d, c_q = current_from_flux(fx, lam_d, lam_q)
        r_d = c_d - i_d
        r_q = c_q - i_q
        W_dd, W_dq, W_qq = _hessian(fx, lam_d, lam_q)
        det = W_dd * W_qq - W_dq * W_dq
        s_d = (W_qq * r_d - W_dq * r_q) / det
        s_q = (W_dd * r_q - W_dq * r_d) / det
        lam_d -= s_d
        lam_q -= s_q
        if abs(s_d) + abs(s_q) <= 1e-15 * (abs(lam_d) + abs(lam_q) + 1e-300):
            break
    return lam_d, lam_q


class FluxMap:
    """Python view of a plant flux map (for tests, references and the controller's set-up).

    Parameters
    ----------
    motor : MotorParameters
    saturation : SaturationParameters or None
    """

    def __init__(self, motor: MotorParameters, saturation: SaturationParameters | None = None) -> None:
        self.motor = motor
        self.saturation = saturation
        self.packed = pack_flux(motor, saturation)

    def current(self, lam_dq: np.ndarray) -> np.ndarray:
        """``i_dq`` [A] from ``lambda_dq`` [Wb]."""
        i_d, i_q = current_from_flux(self.packed[0], float(lam_dq[0]), float(lam_dq[1]))
        return np.array([i_d, i_q])

    def flux(self, i_dq: np.ndarray) -> np.ndarray:
        """``lambda_dq`` [Wb] from ``i_dq`` [A] (the inverse map)."""
        lam_d, lam_q = flux_from_current(self.packed[0], float(i_dq[0]), float(i_dq[1]))
        return np.array([lam_d, lam_q])

    def energy(self, lam_dq: np.ndarray) -> float:
        """Magnetic energy ``W(lambda_dq)`` per dq unit [J] (the machine stores ``3/2 W``)."""
        return float(magnetic_energy(self.packed[0], float(lam_dq[0]), float(lam_dq[1])))

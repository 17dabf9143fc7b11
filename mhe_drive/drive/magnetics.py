r"""Flux maps of the plant: current from flux (closed form) and flux from current (Newton).

The plant integrates the flux linkage ``lambda_dq`` and needs ``i_dq = l^{-1}(lambda_dq)`` at
every stage; the linear map ``lambda_dq = L i_dq + psi_r`` is the special case of the
saturated one (:class:`~mhe_drive.drive.parameters.SaturationParameters`) with zero
saturation coefficients. Both derive from one magnetic energy ``W(lambda_dq)`` with
``i_dq = grad W``, so the energy balance
``3/2 v^T i = 3/2 R |i|^2 + T_e omega_m + 3/2 dW/dt`` holds exactly (``docs/models.md``).

The compiled functions take the packed record of :data:`FLUX_DTYPE` built by :func:`pack_flux`.
"""

from __future__ import annotations

import math

import numpy as np

from mhe_drive.drive.kernels import current_from_flux, flux_from_current, magnetic_energy
from mhe_drive.drive.parameters import MotorParameters, SaturationParameters
from mhe_drive.errors import ParameterError

__all__ = [
    "FLUX_DTYPE",
    "FluxMap",
    "current_from_flux",
    "flux_from_current",
    "magnetic_energy",
    "pack_flux",
    "saturation_from_targets",
]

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

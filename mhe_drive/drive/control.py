r"""Field-oriented control: speed PI, MTPA references, dq current PI, HF injection (``docs/models.md``).

Computed at ``t_k`` from the feedback ``(theta, omega, i_ab)`` (sensors or an estimator), the
output is applied over ``[t_{k+1}, t_{k+2})`` (one-sample computation delay, ``docs/conventions.md``),
so the dq command is rotated to the middle of that interval, ``theta + 1.5 omega Ts``.

- Two-degree-of-freedom speed PI on ``omega_m`` [rad/s]:
  ``T = k_t w_ref - k_p w + k_i int(w_ref - w)``, ``k_t = a J_m``, ``k_p = 2 a J_m``,
  ``k_i = a^2 J_m``, ``a = 2 pi f_w``: the reference response is ``a / (s + a)`` (no overshoot)
  and a load step is rejected with a double pole at ``-a``. Clamped to ``+-T_max`` (the MTPA
  torque at ``i_max``), anti-windup by the realizable reference (``(T_sat - T)/k_t``).
- References: MTPA ``i_d = (psi_f - sqrt(psi_f^2 + 8 (L_q - L_d)^2 i_s^2)) / (4 (L_q - L_d))``
  with ``i_s`` solving ``T(i_s) = T_ref``, or ``i_d = 0``, ``i_q = T_ref / (3/2 n_p psi_f)``.
- Current PI, internal model control designed for the one-sample delay: per axis
  ``K_p = (L/Ts) z_1 (1 - z_1)`` with ``z_1 = exp(-2 pi f_i Ts)`` and ``K_i = K_p R / L``. The
  delayed P loop ``i_{k+1} = i_k + (K_p Ts / L)(i_ref - i_{k-1})`` then has its dominant pole
  at ``z_1`` (the design bandwidth) and a fast one at ``1 - z_1``; as ``Ts -> 0`` the gains
  tend to the continuous IMC ``K_p = 2 pi f_i L``, ``K_i = 2 pi f_i R``. Decoupling
  ``v_d += -omega L_q i_q``, ``v_q += omega (L_d i_d + psi_f)``, vector limit
  ``V_dc/sqrt(3) - V_hf(omega)``, anti-windup by the realizable reference: the integrators
  integrate ``e + (v_sat - v)/K_p`` (likewise the speed PI with ``(T_sat - T)/K_p``).
- Rotating HF injection ``V_hf(omega) [cos w_hf t, sin w_hf t]`` with
  ``V_hf(omega) = V_hf max(0, 1 - |omega| / (hf_speed_fraction omega_rated))`` (002 section IV),
  evaluated at the middle of the interval it is applied in.
"""

from __future__ import annotations

import math

import numpy as np

from mhe_drive.drive.kernels import (
    MODE_CURRENT,
    MODE_SPEED,
    MODE_TORQUE,
    REF_ID,
    REF_IQ,
    REF_OMEGA,
    REF_T,
    X_D,
    X_Q,
    X_W,
    control_step,
    current_reference,
    mtpa_d_current,
    mtpa_torque,
)
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.errors import ConfigError, ParameterError

__all__ = [
    "CONTROL_DTYPE",
    "MODES",
    "REF_ID",
    "REF_IQ",
    "REF_OMEGA",
    "REF_T",
    "X_D",
    "X_Q",
    "X_W",
    "control_step",
    "current_reference",
    "mtpa_d_current",
    "mtpa_torque",
    "pack_control",
]

MODES = {"current": MODE_CURRENT, "torque": MODE_TORQUE, "speed": MODE_SPEED}

#: Packed controller record for the compiled code.
CONTROL_DTYPE = np.dtype(
    [
        ("Ts", "f8"),
        ("n_p", "f8"),
        ("L_d", "f8"),
        ("L_q", "f8"),
        ("psi_f", "f8"),
        ("Kp_d", "f8"),
        ("Ki_d", "f8"),
        ("Kp_q", "f8"),
        ("Ki_q", "f8"),
        ("Kt_w", "f8"),
        ("Kp_w", "f8"),
        ("Ki_w", "f8"),
        ("i_max", "f8"),
        ("T_max", "f8"),
        ("V_max", "f8"),
        ("V_hf", "f8"),
        ("w_hf", "f8"),
        ("omega_hf0", "f8"),
        ("mtpa", "i8"),
        ("mode", "i8"),
        ("decoupling", "i8"),
        ("delay", "i8"),
    ]
)


def pack_control(drive: DriveParameters, mode: str) -> np.ndarray:
    """Design the controller of ``drive`` (gains from the bandwidths) for ``mode``.

    Parameters
    ----------
    drive : DriveParameters
        Uses ``drive.controller_motor``, ``drive.control``, ``drive.mechanics.J_m``,
        ``drive.inverter.V_max``, ``drive.rated`` and ``drive.Ts``.
    mode : {"current", "torque", "speed"}
    """
    if mode not in MODES:
        raise ConfigError(f"control mode {mode!r} unknown; allowed: {sorted(MODES)}")
    m = drive.controller_motor
    c = drive.control
    if 2.0 * math.pi * c.f_i * drive.Ts >= math.log(2.0):
        raise ParameterError(
            f"ControlParameters.f_i = {c.f_i!r} Hz is too high for Ts = {drive.Ts!r} s: the delayed current "
            f"loop needs 2 pi f_i Ts < ln 2 (f_i < {math.log(2.0) / (2.0 * math.pi * drive.Ts):.6g} Hz)"
        )
    z_1 = math.exp(-2.0 * math.pi * c.f_i * drive.Ts)
    g = z_1 * (1.0 - z_1) / drive.Ts
    w_w = 2.0 * math.pi * c.f_w
    rec = np.zeros(1, dtype=CONTROL_DTYPE)
    rec["Ts"] = drive.Ts
    rec["n_p"] = m.n_p
    rec["L_d"] = m.L_d
    rec["L_q"] = m.L_q
    rec["psi_f"] = m.psi_f
    rec["Kp_d"] = g * m.L_d
    rec["Ki_d"] = g * m.R
    rec["Kp_q"] = g * m.L_q
    rec["Ki_q"] = g * m.R
    rec["Kt_w"] = w_w * drive.mechanics.J_m
    rec["Kp_w"] = 2.0 * w_w * drive.mechanics.J_m
    rec["Ki_w"] = w_w * w_w * drive.mechanics.J_m
    rec["i_max"] = c.i_max
    if c.mtpa:
        rec["T_max"] = mtpa_torque(m.n_p, m.L_d, m.L_q, m.psi_f, c.i_max)
    else:
        rec["T_max"] = 1.5 * m.n_p * m.psi_f * c.i_max
    rec["V_max"] = drive.inverter.V_max
    rec["V_hf"] = c.V_hf
    rec["w_hf"] = 2.0 * math.pi * c.f_hf
    rec["omega_hf0"] = c.hf_speed_fraction * drive.rated.omega(m.n_p)
    rec["mtpa"] = int(c.mtpa)
    rec["mode"] = MODES[mode]
    rec["decoupling"] = int(c.decoupling)
    rec["delay"] = int(c.delay_compensation)
    return rec

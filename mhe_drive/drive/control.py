r"""Field-oriented control: speed PI, MTPA references, dq current PI, HF injection (SPEC section 2).

Computed at ``t_k`` from the feedback ``(theta, omega, i_ab)`` (sensors or an estimator), the
output is applied over ``[t_{k+1}, t_{k+2})`` (one-sample computation delay, SPEC section 0),
so the dq command is rotated to the middle of that interval, ``theta + 1.5 omega Ts``.

- Speed PI on ``omega_m`` [rad/s] -> torque reference, clamped to ``+-T_max`` (the MTPA torque
  at ``i_max``).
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

import numba
import numpy as np

from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.errors import ConfigError, ParameterError

MODE_CURRENT, MODE_TORQUE, MODE_SPEED = 0, 1, 2
MODES = {"current": MODE_CURRENT, "torque": MODE_TORQUE, "speed": MODE_SPEED}

#: Reference columns: electrical speed [rad/s], torque [N m], i_d, i_q [A].
REF_OMEGA, REF_T, REF_ID, REF_IQ = range(4)
#: Controller state: the current and speed PI integrators.
X_D, X_Q, X_W = range(3)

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


@numba.njit(cache=True)
def mtpa_d_current(L_d: float, L_q: float, psi_f: float, i_s: float) -> float:
    """MTPA d current [A] for the current magnitude ``i_s`` [A] (linear machine)."""
    dL = L_q - L_d
    if abs(dL) < 1e-12 * (L_d + L_q):
        return 0.0
    return (psi_f - math.sqrt(psi_f * psi_f + 8.0 * dL * dL * i_s * i_s)) / (4.0 * dL)


@numba.njit(cache=True)
def mtpa_torque(n_p: float, L_d: float, L_q: float, psi_f: float, i_s: float) -> float:
    """Torque [N m] on the MTPA curve at current magnitude ``i_s`` [A]."""
    i_d = mtpa_d_current(L_d, L_q, psi_f, i_s)
    i_q = math.sqrt(max(i_s * i_s - i_d * i_d, 0.0))
    return 1.5 * n_p * (psi_f + (L_d - L_q) * i_d) * i_q


@numba.njit(cache=True)
def current_reference(cp, T_ref: float) -> tuple[float, float]:
    """``(i_d, i_q)`` [A] producing ``T_ref`` [N m] (MTPA by bisection on ``i_s``, or ``i_d = 0``)."""
    if cp.mtpa == 0:
        i_q = T_ref / (1.5 * cp.n_p * cp.psi_f)
        return 0.0, min(max(i_q, -cp.i_max), cp.i_max)
    target = abs(T_ref)
    lo = 0.0
    hi = cp.i_max
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mtpa_torque(cp.n_p, cp.L_d, cp.L_q, cp.psi_f, mid) < target:
            lo = mid
        else:
            hi = mid
    i_s = 0.5 * (lo + hi)
    i_d = mtpa_d_current(cp.L_d, cp.L_q, cp.psi_f, i_s)
    i_q = math.sqrt(max(i_s * i_s - i_d * i_d, 0.0))
    return i_d, i_q if T_ref >= 0.0 else -i_q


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
    rec["Kp_w"] = w_w * drive.mechanics.J_m
    rec["Ki_w"] = w_w * drive.mechanics.J_m * w_w / 4.0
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


@numba.njit(cache=True)
def control_step(cp, xs, t_k, theta, omega, i_a, i_b, ref, out) -> tuple[float, float]:
    """One FOC computation at ``t_k`` [s]; returns ``v_ab`` [V] to apply over ``[t_{k+1}, t_{k+2})``.

    ``xs`` holds the integrators (updated in place); ``ref`` is the reference row of this
    sample; ``out`` receives ``(i_d_ref, i_q_ref, T_ref, v_d, v_q, i_d_fb, i_q_fb)``.
    """
    if cp.mode == MODE_SPEED:
        e_w = (ref[REF_OMEGA] - omega) / cp.n_p
        T_u = cp.Kp_w * e_w + xs[X_W]
        T_ref = min(max(T_u, -cp.T_max), cp.T_max)
        xs[X_W] += cp.Ki_w * cp.Ts * (e_w + (T_ref - T_u) / cp.Kp_w)
        i_d_ref, i_q_ref = current_reference(cp, T_ref)
    elif cp.mode == MODE_TORQUE:
        T_ref = min(max(ref[REF_T], -cp.T_max), cp.T_max)
        i_d_ref, i_q_ref = current_reference(cp, T_ref)
    else:
        i_d_ref = ref[REF_ID]
        i_q_ref = ref[REF_IQ]
        mag = math.hypot(i_d_ref, i_q_ref)
        if mag > cp.i_max:
            i_d_ref *= cp.i_max / mag
            i_q_ref *= cp.i_max / mag
        T_ref = 1.5 * cp.n_p * (cp.psi_f + (cp.L_d - cp.L_q) * i_d_ref) * i_q_ref
    c = math.cos(theta)
    s = math.sin(theta)
    i_d = c * i_a + s * i_b
    i_q = -s * i_a + c * i_b
    e_d = i_d_ref - i_d
    e_q = i_q_ref - i_q
    v_d = cp.Kp_d * e_d + xs[X_D]
    v_q = cp.Kp_q * e_q + xs[X_Q]
    if cp.decoupling:
        v_d -= omega * cp.L_q * i_q
        v_q += omega * (cp.L_d * i_d + cp.psi_f)
    V_hf = 0.0
    if cp.V_hf > 0.0:
        V_hf = cp.V_hf * max(0.0, 1.0 - abs(omega) / cp.omega_hf0)
    V_lim = max(cp.V_max - V_hf, 0.0)
    mag = math.hypot(v_d, v_q)
    v_d_s = v_d
    v_q_s = v_q
    if mag > V_lim:
        v_d_s = v_d * V_lim / mag
        v_q_s = v_q * V_lim / mag
    xs[X_D] += cp.Ki_d * cp.Ts * (e_d + (v_d_s - v_d) / cp.Kp_d)
    xs[X_Q] += cp.Ki_q * cp.Ts * (e_q + (v_q_s - v_q) / cp.Kp_q)
    th = theta + 1.5 * omega * cp.Ts if cp.delay else theta
    c = math.cos(th)
    s = math.sin(th)
    v_a = c * v_d_s - s * v_q_s
    v_b = s * v_d_s + c * v_q_s
    if V_hf > 0.0:
        t_mid = t_k + 1.5 * cp.Ts
        v_a += V_hf * math.cos(cp.w_hf * t_mid)
        v_b += V_hf * math.sin(cp.w_hf * t_mid)
    out[0] = i_d_ref
    out[1] = i_q_ref
    out[2] = T_ref
    out[3] = v_d_s
    out[4] = v_q_s
    out[5] = i_d
    out[6] = i_q
    return v_a, v_b

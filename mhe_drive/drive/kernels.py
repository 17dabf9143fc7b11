r"""Every compiled (numba) function of the drive and the sample loop, in one module.

numba's on-disk cache is invalidated per source file, so the simulator's compiled code lives
here, with one exception: the signal conventions it calls, the ``*_jit`` functions of
:mod:`mhe_drive.signals` (see ``docs/notes/drive.md`` for what that means for the cache). The
per-concept modules (:mod:`~mhe_drive.drive.magnetics`, :mod:`~mhe_drive.drive.inverter`,
:mod:`~mhe_drive.drive.plant`, :mod:`~mhe_drive.drive.sensors`,
:mod:`~mhe_drive.drive.control`, :mod:`mhe_drive.simulate`) document the models, pack their
parameters into the records these functions take, and re-export them.

Records are elements of the structured arrays built by the ``pack_*`` functions:

- ``fx`` flux map (``pack_flux``), ``inv`` inverter (``pack_inverter``), ``se`` sensors
  (``pack_sensors``), ``cp`` controller (``pack_control``);
- ``pl`` plant (``pack_plant``): mechanics, ``Ts``, ``n_sub`` and the nested ``pl.fx``,
  ``pl.inv``;
- ``dr`` drive (``simulate``): the nested ``dr.pl``, ``dr.se``, ``dr.cp``;
- ``st`` loop state (``simulate``): plant state ``st.x``, controller integrators ``st.x_c``,
  the command in force ``st.v_ab`` [V], the last encoder angle ``st.theta_enc`` [rad] and
  the scratch ``st.work`` (RK4 stages) and ``st.ctrl`` (controller outputs), and for the
  switching inverter its state ``st.ps`` and the (unused, full) trace ``st.trace``;
- ``u`` one sample's inputs (``simulate``): references ``u.ref``, standard normal sensor
  noise ``u.noise`` and the sensed phases ``u.sensed`` (0 or 1).

A piecewise-linear table is a ``(2, m)`` array, breakpoints [s] over values; ``tables`` is
the pair ``(load, speed)`` of the load torque [N m] and the imposed speed [rad/s].
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mhe_drive.signals import (
    TWO_PI,
    clarke_jit,
    inverse_clarke_jit,
    inverse_park_jit,
    inverter_error_phase_jit,
    park_jit,
    wrap_to_pi_jit,
)

#: Plant state indices: flux [Wb], electrical speed [rad/s], unwrapped angle [rad], energies [J],
#: time integral of the applied voltage [V s]; then the time integrals of the phase and dq
#: currents [A s] and of their squares [A^2 s] over the sample being integrated (set to zero at
#: its start: the continuous current's statistics, ``Q_*`` and ``S_*``).
LAM_D, LAM_Q, OMEGA, THETA, E_IN, E_CU, E_MECH, U_A, U_B = range(9)
Q_A, Q_B, Q_C, Q_D, Q_Q, S_A, S_B, S_C, S_D, S_Q = range(9, 19)
N_STATE = 19
#: Rows of the scratch array ``work`` (RK4 stages and a stage state).
N_WORK = 5

#: Control modes.
MODE_CURRENT, MODE_TORQUE, MODE_SPEED = 0, 1, 2
#: Reference columns: electrical speed [rad/s], torque [N m], i_d, i_q [A].
REF_OMEGA, REF_T, REF_ID, REF_IQ = range(4)
#: Controller state: the current and speed PI integrators.
X_D, X_Q, X_W = range(3)

#: Columns of the per-sample record written by :func:`measure_sample` and :func:`act_sample`.
(
    C_T,
    C_THETA,
    C_OMEGA,
    C_IA,
    C_IB,
    C_IC,
    C_IAM,
    C_IBM,
    C_ICM,
    C_ID,
    C_IQ,
    C_VA,
    C_VB,
    C_VAA,
    C_VBA,
    C_IDREF,
    C_IQREF,
    C_WREF,
    C_TREF,
    C_TE,
    C_TL,
    C_EIN,
    C_ECU,
    C_EMECH,
    C_WMAG,
    C_THM,
    C_WM,
    C_VDC,
    C_VQC,
    C_THFB,
    C_WFB,
    C_IDFB,
    C_IQFB,
    C_IAMN,
    C_IBMN,
    C_ICMN,
    C_IDMN,
    C_IQMN,
    C_IASQ,
    C_IBSQ,
    C_ICSQ,
    C_IDSQ,
    C_IQSQ,
) = range(43)
N_COL = 43


# ---- magnetics -----------------------------------------------------------------------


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


# ---- inverter ------------------------------------------------------------------------


@numba.njit(cache=True)
def limit_hexagon(inv, v_a: float, v_b: float) -> tuple[float, float]:
    """Scale the commanded ``v_ab`` [V] into the inverter's voltage hexagon (direction kept)."""
    p_a, p_b, p_c = inverse_clarke_jit(v_a, v_b)
    span = max(p_a, p_b, p_c) - min(p_a, p_b, p_c)
    if span > inv.V_dc:
        scale = inv.V_dc / span
        return v_a * scale, v_b * scale
    return v_a, v_b


@numba.njit(cache=True)
def applied_voltage(inv, v_a: float, v_b: float, i_a: float, i_b: float, i_c: float) -> tuple[float, float]:
    r"""Applied ``v_ab`` [V] for the (hexagon-limited) command and the phase currents [A].

    ``v_applied = v_ab + T e_abc``, ``e_s = -dv sat(i_s / i_band)`` (``sign`` for ``i_band = 0``).
    """
    if inv.dv == 0.0:
        return v_a, v_b
    e_a, e_b = clarke_jit(
        inverter_error_phase_jit(i_a, inv.dv, inv.i_band),
        inverter_error_phase_jit(i_b, inv.dv, inv.i_band),
        inverter_error_phase_jit(i_c, inv.dv, inv.i_band),
    )
    return v_a + e_a, v_b + e_b


# ---- plant ---------------------------------------------------------------------------


@numba.njit(cache=True)
def table_segment(tab: np.ndarray, t: float) -> int:
    """Index ``j`` with ``tab[0, j] <= t < tab[0, j+1]`` (``-1`` before the first breakpoint)."""
    return int(np.searchsorted(tab[0], t, side="right")) - 1


@numba.njit(cache=True)
def table_value(tab: np.ndarray, j: int, t: float) -> float:
    """Value at ``t`` of the linear piece ``j`` of the table ``tab`` (constant outside)."""
    tt = tab[0]
    yy = tab[1]
    if j < 0:
        return yy[0]
    if j >= tt.size - 1:
        return yy[-1]
    return yy[j] + (yy[j + 1] - yy[j]) * (t - tt[j]) / (tt[j + 1] - tt[j])


@numba.njit(cache=True)
def phase_currents(fx, x: np.ndarray) -> tuple[float, float, float, float, float]:
    """``(i_d, i_q, i_a, i_b, i_c)`` [A] of the plant state ``x``."""
    i_d, i_q = current_from_flux(fx, x[LAM_D], x[LAM_Q])
    i_a, i_b, i_c = inverse_clarke_jit(*inverse_park_jit(x[THETA], i_d, i_q))
    return i_d, i_q, i_a, i_b, i_c


@numba.njit(cache=True)
def electromagnetic_torque(n_p: float, lam_d: float, lam_q: float, i_d: float, i_q: float) -> float:
    """``T_e = 3/2 n_p (lambda_d i_q - lambda_q i_d)`` [N m] (000 eq. 19)."""
    return 1.5 * n_p * (lam_d * i_q - lam_q * i_d)


@numba.njit(cache=True)
def torque(pl, x: np.ndarray) -> float:
    """Electromagnetic torque [N m] of the plant state ``x`` (:func:`electromagnetic_torque`)."""
    i_d, i_q = current_from_flux(pl.fx, x[LAM_D], x[LAM_Q])
    return electromagnetic_torque(pl.n_p, x[LAM_D], x[LAM_Q], i_d, i_q)


@numba.njit(cache=True)
def machine_rates(pl, x, v_a, v_b, v_d, v_q, i_d, i_q, i_abc, omega_imp, T_L, out) -> None:
    """``out = dx/dt`` of the machine for the voltage applied to it (``v_ab`` and its Park image
    ``v_dq`` [V]) at the currents ``i_dq`` and ``i_abc`` (a triple) [A] of its flux state: the
    flux, speed and angle rates, the energy rates, the applied voltage's integrals and the
    current statistics' integrands (module :mod:`mhe_drive.drive.plant`); one definition for
    the averaged and the switching inverter."""
    omega = omega_imp if pl.imposed else x[OMEGA]
    T_e = electromagnetic_torque(pl.n_p, x[LAM_D], x[LAM_Q], i_d, i_q)
    out[LAM_D] = v_d - pl.R * i_d + omega * x[LAM_Q]
    out[LAM_Q] = v_q - pl.R * i_q - omega * x[LAM_D]
    if pl.imposed:
        out[OMEGA] = 0.0
    else:
        out[OMEGA] = pl.n_p / pl.J_m * (T_e - T_L - pl.B * omega / pl.n_p)
    out[THETA] = omega
    out[E_IN] = 1.5 * (v_d * i_d + v_q * i_q)
    out[E_CU] = 1.5 * pl.R * (i_d * i_d + i_q * i_q)
    out[E_MECH] = T_e * omega / pl.n_p
    out[U_A] = v_a
    out[U_B] = v_b
    i_a, i_b, i_c = i_abc
    out[Q_A] = i_a
    out[Q_B] = i_b
    out[Q_C] = i_c
    out[Q_D] = i_d
    out[Q_Q] = i_q
    out[S_A] = i_a * i_a
    out[S_B] = i_b * i_b
    out[S_C] = i_c * i_c
    out[S_D] = i_d * i_d
    out[S_Q] = i_q * i_q


@numba.njit(cache=True)
def reset_statistics(x) -> None:
    """Zero the current statistics ``x[Q_A:]`` at the start of a sample."""
    for m in range(Q_A, N_STATE):
        x[m] = 0.0


@numba.njit(cache=True)
def _derivative(pl, x, v_cmd_a, v_cmd_b, omega_imp, T_L, out) -> None:
    """``out = dx/dt`` of the plant (module :mod:`mhe_drive.drive.plant`) for the command ``v_cmd``."""
    theta = x[THETA]
    # phase_currents, spelled out so that its cos/sin and park_jit's compile to one evaluation
    i_d, i_q = current_from_flux(pl.fx, x[LAM_D], x[LAM_Q])
    i_a, i_b, i_c = inverse_clarke_jit(*inverse_park_jit(theta, i_d, i_q))
    v_a, v_b = applied_voltage(pl.inv, v_cmd_a, v_cmd_b, i_a, i_b, i_c)
    v_d, v_q = park_jit(theta, v_a, v_b)
    machine_rates(pl, x, v_a, v_b, v_d, v_q, i_d, i_q, (i_a, i_b, i_c), omega_imp, T_L, out)


@numba.njit(cache=True)
def advance(pl, x, v_a, v_b, t0, tables, work) -> tuple[float, float]:
    """Integrate ``x`` in place over ``[t0, t0 + Ts)`` for the command ``v_ab`` [V].

    ``pl.n_sub`` RK4 sub-steps; the inverter's error is evaluated at every RK stage
    (continuous for ``i_band > 0``). The current statistics ``x[Q_A:]`` restart from zero and
    are integrated with the other states (RK4 on the stage currents). Returns the applied
    alpha-beta voltage averaged over the interval [V]. ``work`` is a ``(N_WORK, N_STATE)``
    scratch array.
    """
    reset_statistics(x)
    return advance_span(pl, x, v_a, v_b, t0, pl.Ts, tables, work)


@numba.njit(cache=True)
def advance_span(pl, x, v_a, v_b, t0, Ts, tables, work) -> tuple[float, float]:
    """:func:`advance` over ``[t0, t0 + Ts)`` for any span ``Ts`` [s] (``pl.n_sub`` RK4 steps),
    the statistics not reset."""
    load, speed = tables
    n_sub = pl.n_sub
    u_a, u_b = limit_hexagon(pl.inv, v_a, v_b)
    h = Ts / n_sub
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    U_a0 = x[U_A]
    U_b0 = x[U_B]
    for j in range(n_sub):
        ts = t0 + j * h
        tm = ts + 0.5 * h
        te = ts + h
        jl = table_segment(load, tm)
        jw = table_segment(speed, tm)
        TL0 = table_value(load, jl, ts)
        TLm = table_value(load, jl, tm)
        TL1 = table_value(load, jl, te)
        w0 = table_value(speed, jw, ts)
        wm = table_value(speed, jw, tm)
        w1 = table_value(speed, jw, te)
        _derivative(pl, x, u_a, u_b, w0, TL0, k1)
        for n in range(N_STATE):
            xs[n] = x[n] + 0.5 * h * k1[n]
        _derivative(pl, xs, u_a, u_b, wm, TLm, k2)
        for n in range(N_STATE):
            xs[n] = x[n] + 0.5 * h * k2[n]
        _derivative(pl, xs, u_a, u_b, wm, TLm, k3)
        for n in range(N_STATE):
            xs[n] = x[n] + h * k3[n]
        _derivative(pl, xs, u_a, u_b, w1, TL1, k4)
        for n in range(N_STATE):
            x[n] += h / 6.0 * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])
        if pl.imposed:
            x[OMEGA] = w1
    return (x[U_A] - U_a0) / Ts, (x[U_B] - U_b0) / Ts


@numba.njit(cache=True)
def open_loop(pl, x, v_ab, tables, states, v_applied) -> None:
    """Apply the commands ``v_ab[k]`` in turn; record the states at ``t_k`` and the applied voltages."""
    work = np.empty((N_WORK, N_STATE))
    for k in range(v_ab.shape[0]):
        states[k] = x
        va, vb = advance(pl, x, v_ab[k, 0], v_ab[k, 1], k * pl.Ts, tables, work)
        v_applied[k, 0] = va
        v_applied[k, 1] = vb
    states[v_ab.shape[0]] = x


# ---- sensors -------------------------------------------------------------------------


@numba.njit(cache=True)
def measure_current(se, s: int, i_true: float, sensed: bool, noise: float) -> float:
    """Reading [A] of phase ``s`` for the true current ``i_true`` [A] and a standard normal ``noise``."""
    if not sensed:
        return math.nan
    y = se.gain[s] * i_true + se.offset[s] + se.noise_std[s] * noise
    if se.lsb > 0.0:
        y = se.lsb * math.floor(y / se.lsb + 0.5)
        y = min(max(y, -se.full_scale), se.full_scale)
    return y


@numba.njit(cache=True)
def encoder_angle(se, theta: float) -> float:
    """Unwrapped electrical angle [rad] as the encoder resolves it (``theta`` unwrapped)."""
    if se.counts == 0.0:
        return theta
    step = TWO_PI / se.counts
    return se.n_p * step * math.floor(theta / se.n_p / step)


# ---- control -------------------------------------------------------------------------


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


@numba.njit(cache=True)
def control_step(cp, xs, t_k, theta, omega, i_a, i_b, ref, out) -> tuple[float, float]:
    """One FOC computation at ``t_k`` [s]; returns ``v_ab`` [V] to apply over ``[t_{k+1}, t_{k+2})``.

    ``xs`` holds the integrators (updated in place); ``ref`` is the reference row of this
    sample; ``out`` receives ``(i_d_ref, i_q_ref, T_ref, v_d, v_q, i_d_fb, i_q_fb)``.
    """
    if cp.mode == MODE_SPEED:
        w_ref = ref[REF_OMEGA] / cp.n_p
        w_m = omega / cp.n_p
        T_u = cp.Kt_w * w_ref - cp.Kp_w * w_m + xs[X_W]
        T_ref = min(max(T_u, -cp.T_max), cp.T_max)
        xs[X_W] += cp.Ki_w * cp.Ts * (w_ref - w_m + (T_ref - T_u) / cp.Kt_w)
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
    i_d, i_q = park_jit(theta, i_a, i_b)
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
    v_a, v_b = inverse_park_jit(th, v_d_s, v_q_s)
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


# ---- simulate ------------------------------------------------------------------------

# The switching inverter's kernels use the functions above; numba resolves this name when
# ``_act`` first compiles. Its cache does not see edits of that file: after one, delete this
# module's cache files too (``docs/notes/drive.md``).
from mhe_drive.drive._pwm_kernels import PS_NTRACE, advance_switching, switching_span  # noqa: E402

#: ``inv.model`` of the switching inverter (0: averaged).
INVERTER_SWITCHING = 1


@numba.njit(cache=True)
def _delayed_currents(k, pl, st, tables) -> tuple[float, float, float]:
    """Phase currents [A] at ``t_k + adc_delay``: a copy of the plant (and switching) state
    integrated ahead with the command in force ``st.v_ab``; the run's own state is untouched."""
    xd = st.x.copy()
    t = k * pl.Ts
    vc = st.v_ab
    if pl.inv.model == INVERTER_SWITCHING:
        psd = st.ps.copy()
        psd[PS_NTRACE] = 1.0e300  # the look-ahead writes no trace rows
        switching_span(pl, xd, vc[0], vc[1], t, k, tables, st.work, psd, st.trace, pl.inv.adc_delay)
    else:
        advance_span(pl, xd, vc[0], vc[1], t, pl.inv.adc_delay, tables, st.work)
    _, _, i_a, i_b, i_c = phase_currents(pl.fx, xd)
    return i_a, i_b, i_c


@numba.njit(cache=True)
def _measure(k, dr, st, u, tables, row) -> None:
    """Record the plant at ``t_k`` and the sensor readings into ``row``."""
    pl = dr.pl
    se = dr.se
    x = st.x
    load = tables[0]
    t = k * pl.Ts
    i_d, i_q, i_a, i_b, i_c = phase_currents(pl.fx, x)
    row[C_T] = t
    row[C_THETA] = wrap_to_pi_jit(x[THETA])
    row[C_OMEGA] = x[OMEGA]
    row[C_IA] = i_a
    row[C_IB] = i_b
    row[C_IC] = i_c
    row[C_ID] = i_d
    row[C_IQ] = i_q
    if pl.inv.adc_delay > 0.0:
        i_a, i_b, i_c = _delayed_currents(k, pl, st, tables)
    row[C_IAM] = measure_current(se, 0, i_a, u.sensed[0] != 0, u.noise[0])
    row[C_IBM] = measure_current(se, 1, i_b, u.sensed[1] != 0, u.noise[1])
    row[C_ICM] = measure_current(se, 2, i_c, u.sensed[2] != 0, u.noise[2])
    if se.encoder:
        th = encoder_angle(se, x[THETA])
        if se.counts == 0.0:
            w = x[OMEGA]
        else:
            w = (th - st.theta_enc) / pl.Ts
        st.theta_enc = th
        row[C_THM] = wrap_to_pi_jit(th)
        row[C_WM] = w
    else:
        row[C_THM] = math.nan
        row[C_WM] = math.nan
    row[C_TE] = torque(pl, x)
    row[C_TL] = table_value(load, table_segment(load, t), t)
    row[C_EIN] = x[E_IN]
    row[C_ECU] = x[E_CU]
    row[C_EMECH] = x[E_MECH]
    row[C_WMAG] = 1.5 * magnetic_energy(pl.fx, x[LAM_D], x[LAM_Q])


@numba.njit(cache=True)
def sensed_i_ab(row) -> tuple[float, float]:
    """Alpha-beta current from the sensed phases (the third from ``i_a + i_b + i_c = 0``)."""
    a = row[C_IAM]
    b = row[C_IBM]
    c = row[C_ICM]
    if math.isnan(a):
        a = -b - c
    elif math.isnan(b):
        b = -a - c
    elif math.isnan(c):
        c = -a - b
    return clarke_jit(a, b, c)


@numba.njit(cache=True)
def _act(k, dr, st, u, tables, fb, row) -> None:
    """Control at ``t_k`` from the feedback ``fb = (theta, omega, i_alpha, i_beta)``, then
    integrate the plant over ``[t_k, t_{k+1})`` with the command in force ``st.v_ab``."""
    th, w, i_a, i_b = fb
    t = k * dr.pl.Ts
    vc = st.v_ab
    out = st.ctrl
    v_a, v_b = control_step(dr.cp, st.x_c, t, th, w, i_a, i_b, u.ref, out)
    row[C_VA] = vc[0]
    row[C_VB] = vc[1]
    row[C_IDREF] = out[0]
    row[C_IQREF] = out[1]
    row[C_WREF] = u.ref[REF_OMEGA]
    row[C_TREF] = out[2]
    row[C_VDC] = out[3]
    row[C_VQC] = out[4]
    row[C_THFB] = th
    row[C_WFB] = w
    row[C_IDFB] = out[5]
    row[C_IQFB] = out[6]
    if dr.pl.inv.model == INVERTER_SWITCHING:
        ua, ub = advance_switching(dr.pl, st.x, vc[0], vc[1], t, k, tables, st.work, st.ps, st.trace)
    else:
        ua, ub = advance(dr.pl, st.x, vc[0], vc[1], t, tables, st.work)
    row[C_VAA] = ua
    row[C_VBA] = ub
    x = st.x
    for m in range(Q_A, N_STATE):
        row[C_IAMN + m - Q_A] = x[m] / dr.pl.Ts
    vc[0] = v_a
    vc[1] = v_b


@numba.njit(cache=True)
def run_sensor_loop(dr_a, st_a, inputs, tables, rec) -> None:
    """The whole run with sensor feedback, compiled: sample ``k`` takes ``inputs[k]`` and
    writes ``rec[k]``; the drive and loop-state records as ``(1,)`` arrays."""
    dr = dr_a[0]
    st = st_a[0]
    for k in range(rec.shape[0]):
        row = rec[k]
        _measure(k, dr, st, inputs[k], tables, row)
        i_a, i_b = sensed_i_ab(row)
        _act(k, dr, st, inputs[k], tables, (row[C_THM], row[C_WM], i_a, i_b), row)


@numba.njit(cache=True)
def measure_sample(k, dr_a, st_a, inputs, tables, rec) -> None:
    """:func:`_measure` for sample ``k`` as called from Python: the drive and loop-state
    records as ``(1,)`` arrays, ``inputs`` and ``rec`` whole."""
    _measure(k, dr_a[0], st_a[0], inputs[k], tables, rec[k])


@numba.njit(cache=True)
def act_sample(k, dr_a, st_a, inputs, tables, fb, rec) -> None:
    """:func:`_act` for sample ``k`` as called from Python (see :func:`measure_sample`)."""
    _act(k, dr_a[0], st_a[0], inputs[k], tables, fb, rec[k])

r"""The compiled switching (carrier-PWM) inverter and the plant integrated between its events.

Kept apart from :mod:`mhe_drive.drive.kernels` (numba's cache keys on the source file); the
model is documented in :mod:`mhe_drive.drive.pwm` and ``docs/models.md``.

The switching state ``ps`` is a float array of :data:`N_PS` entries: the gate state of each
phase leg (1 upper switch on, 0 lower), the cumulative dc-link energy ``E_dc`` and on-state
loss ``E_on`` [J], the magnetic energy removed by the zero-current clamp ``E_clamp`` [J]
(``PS_ECL``), the cumulative integral of each pole voltage [V s], the number of trace
rows written, and scratch (see the ``PS_*`` indices).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mhe_drive.drive.kernels import (
    E_IN,
    E_MECH,
    LAM_D,
    LAM_Q,
    N_STATE,
    N_WORK,
    OMEGA,
    Q_A,
    THETA,
    U_A,
    U_B,
    current_from_flux,
    electromagnetic_torque,
    flux_from_current,
    limit_hexagon,
    machine_rates,
    magnetic_energy,
    reset_statistics,
    table_segment,
    table_value,
)
from mhe_drive.signals import clarke_jit, inverse_clarke_jit, inverse_park_jit, park_jit

#: Entries of the switching state ``ps``.
PS_GATE = 0
PS_EDC = 3
PS_EON = 4
PS_POLE = 5
PS_NTRACE = 8
PS_TAU = 9
PS_EDGE = 12
PS_S = 15
PS_G = 18
PS_DEAD = 21
PS_D = 24
PS_ECL = 27
N_PS = 28
#: Intervals shorter than ``SHORT`` times the step bound take one midpoint step instead of RK4.
SHORT = 0.05
#: Largest ``rho dt`` of one step of the exact path between its quadrature nodes (``rho`` the
#: machine's fastest rate, ``|omega| + R / min(L_d, L_q)``); intervals with ``rho h`` up to
#: ``SIMPSON_SPAN`` (the dead intervals) take two steps and Simpson's rule.
NODE_SPAN = 0.05
SIMPSON_SPAN = 2.0e-3


@numba.njit(cache=True)
def _stage(pl, x, v_a, v_b, S_ab, g_ab, omega_imp, T_L, out) -> tuple[float, float]:
    """``out = dx/dt`` for the applied ``v_ab`` [V]; returns the dc-link power ``V_dc sum S_s i_s``
    and the on-state loss ``V_on sum g_s i_s`` [W], written ``3/2 V (S_ab . i_ab)`` with ``S_ab``,
    ``g_ab`` the Clarke images of the gate states and current signs (``sum i_s = 0``)."""
    theta = x[THETA]
    c = math.cos(theta)
    s = math.sin(theta)
    i_d, i_q = current_from_flux(pl.fx, x[LAM_D], x[LAM_Q])
    i_al = c * i_d - s * i_q
    i_be = s * i_d + c * i_q
    v_d = c * v_a + s * v_b
    v_q = -s * v_a + c * v_b
    machine_rates(pl, x, v_a, v_b, v_d, v_q, i_d, i_q, inverse_clarke_jit(i_al, i_be), omega_imp, T_L, out)
    p_dc = 1.5 * pl.inv.V_dc * (S_ab[0] * i_al + S_ab[1] * i_be)
    p_on = 1.5 * pl.inv.V_on * (g_ab[0] * i_al + g_ab[1] * i_be)
    return p_dc, p_on


@numba.njit(cache=True)
def _midpoint(pl, x, v_a, v_b, S, g, t0, h, tables, work, ps) -> None:
    """One explicit-midpoint step of length ``h`` (intervals shorter than ``SHORT`` times the
    step bound, the dead intervals: its error ``O((h/tau)^3)`` is far below RK4's on the long
    ones)."""
    load, speed = tables
    tm = t0 + 0.5 * h
    jl = table_segment(load, tm)
    jw = table_segment(speed, tm)
    k1 = work[0]
    k2 = work[1]
    xs = work[4]
    a1, b1 = _stage(pl, x, v_a, v_b, S, g, table_value(speed, jw, t0), table_value(load, jl, t0), k1)
    for m in range(N_STATE):
        xs[m] = x[m] + 0.5 * h * k1[m]
    a2, b2 = _stage(pl, xs, v_a, v_b, S, g, table_value(speed, jw, tm), table_value(load, jl, tm), k2)
    for m in range(N_STATE):
        x[m] += h * k2[m]
    ps[PS_EDC] += h * a2
    ps[PS_EON] += h * b2
    if pl.imposed:
        x[OMEGA] = table_value(speed, jw, t0 + h)


@numba.njit(cache=True)
def _held_speed(pl, x, t0, h, tables) -> tuple[float, float, float]:
    """The speed [rad/s] held over an interval of ``h`` [s] on the exact path, the load torque
    [N m] there and the acceleration at the start [rad/s^2]: an imposed speed's value at the
    midpoint (its mean on a linear piece; acceleration 0: the held frame is the rotor's); a free
    shaft's speed predicted at the midpoint, ``omega + (h/2) domega/dt``, from the torques at
    the start. The load is its midpoint value (its mean on a linear piece)."""
    load, speed = tables
    tm = t0 + 0.5 * h
    jl = table_segment(load, tm)
    T_L = table_value(load, jl, tm)
    if pl.imposed:
        return table_value(speed, table_segment(speed, tm), tm), T_L, 0.0
    i_d, i_q = current_from_flux(pl.fx, x[LAM_D], x[LAM_Q])
    T_e = electromagnetic_torque(pl.n_p, x[LAM_D], x[LAM_Q], i_d, i_q)
    w0 = x[OMEGA]
    rate = pl.n_p / pl.J_m * (T_e - table_value(load, jl, t0)) - pl.B / pl.J_m * w0
    return w0 + 0.5 * h * rate, T_L, rate


@numba.njit(cache=True)
def _speed_after(pl, w0, w, int_rate, t0, h, tables) -> float:
    """The speed [rad/s] at the end of an interval of the exact path: an imposed speed's table
    value; a free shaft's ``J_m domega_m/dt = T_e - T_L - B omega_m`` solved exactly with the
    interval's mean torques held (``int_rate``: the integral of ``domega/dt`` at the held speed
    ``w`` over the interval, whose mean gives them), from ``w0``."""
    if pl.imposed:
        speed = tables[1]
        return table_value(speed, table_segment(speed, t0 + h), t0 + h)
    b = pl.B / pl.J_m
    a = int_rate / h + b * w  # n_p / J_m (mean T_e - mean T_L)
    phi = h if b == 0.0 else -math.expm1(-b * h) / b
    return w0 + (a - b * w0) * phi


@numba.njit(cache=True)
def _taylor_terms(rho_dt: float) -> int:
    """Terms of the exponential's Taylor series for a step with ``rho dt`` (``rho`` the fastest
    rate): the first dropped term is below ``1e-18`` of the state."""
    term = 1.0
    n = 0
    while n < 40:
        n += 1
        term *= rho_dt / n
        if term * rho_dt / (n + 1) < 1.0e-18:
            break
    return n


@numba.njit(cache=True)
def _propagator(w, r_d, r_q, w_psi, dt, K) -> tuple[float, ...]:
    r"""The flux rows of ``e^{M dt}`` for ``z = (lambda_d - psi_f, lambda_q, v_d, v_q, 1)`` of the
    linear machine in the rotor frame with the speed ``w`` [rad/s] held and the stationary
    voltage constant (``dv_dq/dt = -w J v_dq``): ``K`` terms of its Taylor series, ``T <- T M dt/n``
    on the two rows (``r_d = R/L_d``, ``r_q = R/L_q`` [1/s], ``w_psi = w psi_f`` [V]). Returns
    ``(a0..a4, b0..b4)``, the rows of ``lambda_d - psi_f`` and ``lambda_q``."""
    a0, a1, a2, a3, a4 = 1.0, 0.0, 0.0, 0.0, 0.0
    b0, b1, b2, b3, b4 = 0.0, 1.0, 0.0, 0.0, 0.0
    A0, A1, A2, A3, A4 = a0, a1, a2, a3, a4
    B0, B1, B2, B3, B4 = b0, b1, b2, b3, b4
    for n in range(1, K + 1):
        f = dt / n
        a0, a1, a2, a3, a4 = (
            f * (-r_d * a0 - w * a1),
            f * (w * a0 - r_q * a1),
            f * (a0 - w * a3),
            f * (a1 + w * a2),
            f * (-w_psi * a1),
        )
        b0, b1, b2, b3, b4 = (
            f * (-r_d * b0 - w * b1),
            f * (w * b0 - r_q * b1),
            f * (b0 - w * b3),
            f * (b1 + w * b2),
            f * (-w_psi * b1),
        )
        A0 += a0
        A1 += a1
        A2 += a2
        A3 += a3
        A4 += a4
        B0 += b0
        B1 += b1
        B2 += b2
        B3 += b3
        B4 += b4
    return A0, A1, A2, A3, A4, B0, B1, B2, B3, B4


@numba.njit(cache=True)
def _node_weight(j: int, n: int, dt: float) -> float:
    """Weight of node ``j`` of ``n + 1`` equally spaced by ``dt`` [s]: Simpson's rule for
    ``n = 2``, composite Boole's rule for ``n`` a multiple of 4."""
    if n == 2:
        return (4.0 if j == 1 else 1.0) * dt / 3.0
    if j == 0 or j == n:
        u = 7.0
    elif j % 4 == 0:
        u = 14.0
    else:
        u = 32.0 if j % 2 == 1 else 12.0
    return u * 2.0 * dt / 45.0


@numba.njit(cache=True)
def _interval_end(pl, x, lam_d, lam_q, w, h, th2, acc, t0, tables) -> None:
    """The end of an interval ``h`` [s] of the exact path from the flux ``lambda_dq`` [Wb] found
    in the frame turning at the held speed ``w``, the quadratures ``acc`` (energies, statistics)
    and ``th2 = int_0^h (h - t) domega/dt dt``: the speed by :func:`_speed_after`; an imposed
    speed's angle advances by ``w h`` (exact on a linear piece); a free shaft's by its speed's
    own integral ``omega_0 h + th2``, the stationary flux kept (``lambda_dq`` turned into the
    frame of that angle, ``delta`` from the held one's) and the work ``T_e delta / n_p`` of
    that turn added to ``E_mech``."""
    for m in range(E_IN, E_MECH + 1):
        x[m] += acc[m]
    for m in range(Q_A, N_STATE):
        x[m] += acc[m]
    delta = 0.0 if pl.imposed else (x[OMEGA] - w) * h + th2
    if delta != 0.0:
        i_d, i_q = current_from_flux(pl.fx, lam_d, lam_q)
        x[E_MECH] += electromagnetic_torque(pl.n_p, lam_d, lam_q, i_d, i_q) * delta / pl.n_p
        lam_d, lam_q = park_jit(delta, lam_d, lam_q)
    x[LAM_D] = lam_d
    x[LAM_Q] = lam_q
    x[THETA] += w * h + delta
    x[OMEGA] = _speed_after(pl, x[OMEGA], w, acc[OMEGA], t0, h, tables)


@numba.njit(cache=True)
def _node_rates(pl, xs, lam_d, lam_q, c, s, eps, v_a, v_b, w, T_L, rates) -> tuple[float, float]:
    """``rates = dx/dt`` at a point of the exact path whose flux ``lambda_dq`` [Wb] is in the held
    frame (angle cosine and sine ``c``, ``s``) and whose rotor lags that frame by ``eps`` [rad]
    (small): the flux turned into the rotor's frame, then :func:`machine_rates` (``xs``
    carries the speed); returns the alpha-beta current [A]."""
    ce = 1.0 - 0.5 * eps * eps
    xs[LAM_D] = ce * lam_d - eps * lam_q
    xs[LAM_Q] = ce * lam_q + eps * lam_d
    c_r = ce * c + eps * s
    s_r = ce * s - eps * c
    i_d, i_q = current_from_flux(pl.fx, xs[LAM_D], xs[LAM_Q])
    i_al = c_r * i_d - s_r * i_q
    i_be = s_r * i_d + c_r * i_q
    v_d = c_r * v_a + s_r * v_b
    v_q = -s_r * v_a + c_r * v_b
    machine_rates(pl, xs, v_a, v_b, v_d, v_q, i_d, i_q, inverse_clarke_jit(i_al, i_be), w, T_L, rates)
    return i_al, i_be


@numba.njit(cache=True)
def _exact_interval(pl, x, v_a, v_b, S_ab, g_ab, t0, h, tables, work, ps) -> None:
    """The linear machine over ``[t0, t0 + h)`` with the stationary voltage ``v_ab`` [V] constant
    and the speed held (:func:`_held_speed`; a free shaft's rotor read at its predicted angle,
    ``eps`` behind the held frame): the flux by the matrix exponential (:func:`_propagator`)
    at ``n`` equal steps (``n`` a multiple of 4, each with ``rho dt <= NODE_SPAN``; 2 for
    ``rho h <= SIMPSON_SPAN``), the energy and statistics integrands at the ``n + 1`` nodes by
    composite Boole's rule (exact to degree 5; Simpson's, degree 3, on the short intervals),
    the angle and the speed by :func:`_interval_end`. ``S_ab``, ``g_ab``: Clarke images of the
    pole states and current signs (dc-link power and on-state loss)."""
    fx = pl.fx
    w, T_L, wdot0 = _held_speed(pl, x, t0, h, tables)
    r_d = pl.R * fx.a_d0
    r_q = pl.R * fx.a_q0
    rho = abs(w) + max(r_d, r_q)
    n = 2 if rho * h <= SIMPSON_SPAN else 4 * max(1, int(math.ceil(rho * h / (4.0 * NODE_SPAN))))
    dt = h / n
    E = _propagator(w, r_d, r_q, w * fx.psi_f, dt, _taylor_terms(rho * dt))
    cr = math.cos(w * dt)
    sr = math.sin(w * dt)
    c = math.cos(x[THETA])
    s = math.sin(x[THETA])
    y_d = x[LAM_D] - fx.psi_f
    l_q = x[LAM_Q]
    rates = work[0]
    acc = work[1]
    xs = work[4]
    for m in range(OMEGA, N_STATE):
        acc[m] = 0.0
    w0 = x[OMEGA]
    p_dc = 0.0
    p_on = 0.0
    th2 = 0.0
    for j in range(n + 1):
        wgt = _node_weight(j, n, dt)
        u_d = c * v_a + s * v_b
        u_q = -s * v_a + c * v_b
        # a free shaft's rotor lags the held frame by eps = wdot0 t (h - t) / 2
        eps = 0.5 * wdot0 * j * dt * (h - j * dt)
        xs[OMEGA] = w0 + wdot0 * j * dt  # a free shaft's speed there (E_mech, friction)
        i_al, i_be = _node_rates(pl, xs, y_d + fx.psi_f, l_q, c, s, eps, v_a, v_b, w, T_L, rates)
        for m in range(OMEGA, N_STATE):
            acc[m] += wgt * rates[m]
        p_dc += wgt * (S_ab[0] * i_al + S_ab[1] * i_be)
        p_on += wgt * (g_ab[0] * i_al + g_ab[1] * i_be)
        th2 += wgt * (h - j * dt) * rates[OMEGA]
        if j < n:
            y_d, l_q = (
                E[0] * y_d + E[1] * l_q + E[2] * u_d + E[3] * u_q + E[4],
                E[5] * y_d + E[6] * l_q + E[7] * u_d + E[8] * u_q + E[9],
            )
            c, s = c * cr - s * sr, s * cr + c * sr
    _interval_end(pl, x, y_d + fx.psi_f, l_q, w, h, th2, acc, t0, tables)
    x[U_A] += v_a * h
    x[U_B] += v_b * h
    ps[PS_EDC] += 1.5 * pl.inv.V_dc * p_dc
    ps[PS_EON] += 1.5 * pl.inv.V_on * p_on


@numba.njit(cache=True)
def _interval(pl, x, S, g, t0, dt, tables, work, ps) -> None:
    """Integrate ``x`` over ``[t0, t0 + dt)`` with the pole states ``S`` and current signs ``g``
    constant; pole voltage ``S_s V_dc - V_on g_s``. The linear flux map with
    ``integrator = "exact"``: :func:`_exact_interval`. Otherwise RK4 in steps no longer than
    ``Ts / n_sub`` for the saturated flux map, one step per interval for the linear one (one
    midpoint step when shorter than ``SHORT`` times that bound)."""
    inv = pl.inv
    p_a = S[0] * inv.V_dc - inv.V_on * g[0]
    p_b = S[1] * inv.V_dc - inv.V_on * g[1]
    p_c = S[2] * inv.V_dc - inv.V_on * g[2]
    v_a, v_b = clarke_jit(p_a, p_b, p_c)
    S = clarke_jit(S[0], S[1], S[2])
    g = clarke_jit(g[0], g[1], g[2])
    ps[PS_POLE] += p_a * dt
    ps[PS_POLE + 1] += p_b * dt
    ps[PS_POLE + 2] += p_c * dt
    if inv.exact and pl.fx.saturated == 0:
        _exact_interval(pl, x, v_a, v_b, S, g, t0, dt, tables, work, ps)
        return
    load, speed = tables
    h_max = pl.Ts / pl.n_sub if pl.fx.saturated else inv.T_sw
    if dt <= SHORT * h_max:
        _midpoint(pl, x, v_a, v_b, S, g, t0, dt, tables, work, ps)
        return
    n = max(1, int(math.ceil(dt / h_max - 1e-9)))
    h = dt / n
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    for j in range(n):
        ts = t0 + j * h
        tm = ts + 0.5 * h
        te = ts + h
        jl = table_segment(load, tm)
        jw = table_segment(speed, tm)
        TLm = table_value(load, jl, tm)
        wm = table_value(speed, jw, tm)
        w1 = table_value(speed, jw, te)
        a1, b1 = _stage(pl, x, v_a, v_b, S, g, table_value(speed, jw, ts), table_value(load, jl, ts), k1)
        for m in range(N_STATE):
            xs[m] = x[m] + 0.5 * h * k1[m]
        a2, b2 = _stage(pl, xs, v_a, v_b, S, g, wm, TLm, k2)
        for m in range(N_STATE):
            xs[m] = x[m] + 0.5 * h * k2[m]
        a3, b3 = _stage(pl, xs, v_a, v_b, S, g, wm, TLm, k3)
        for m in range(N_STATE):
            xs[m] = x[m] + h * k3[m]
        a4, b4 = _stage(pl, xs, v_a, v_b, S, g, w1, table_value(load, jl, te), k4)
        for m in range(N_STATE):
            x[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
        ps[PS_EDC] += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        ps[PS_EON] += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        if pl.imposed:
            x[OMEGA] = w1


@numba.njit(cache=True)
def _phase_abc(pl, x) -> tuple[float, float, float]:
    """Phase currents [A] of the plant state ``x``."""
    i_d, i_q = current_from_flux(pl.fx, x[LAM_D], x[LAM_Q])
    return inverse_clarke_jit(*inverse_park_jit(x[THETA], i_d, i_q))


@numba.njit(cache=True)
def _clamp(pl, x, s: int, ps) -> None:
    """Set the current of phase ``s`` to zero (the other two share its value; sum kept zero);
    the magnetic energy this removes is added to ``ps[PS_ECL]``."""
    w0 = magnetic_energy(pl.fx, x[LAM_D], x[LAM_Q])
    i_a, i_b, i_c = _phase_abc(pl, x)
    i3 = np.array([i_a, i_b, i_c])
    half = 0.5 * i3[s]
    i3 += half
    i3[s] = 0.0
    i_d, i_q = park_jit(x[THETA], *clarke_jit(i3[0], i3[1], i3[2]))
    x[LAM_D], x[LAM_Q] = flux_from_current(pl.fx, i_d, i_q)
    ps[PS_ECL] += 1.5 * (w0 - magnetic_energy(pl.fx, x[LAM_D], x[LAM_Q]))


@numba.njit(cache=True)
def _sign(v: float) -> float:
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@numba.njit(cache=True)
def _trace(x, ps, t, trace, pl) -> None:
    """Append ``(t, i_a, i_b, i_c)`` to ``trace`` while it has room."""
    if ps[PS_NTRACE] < trace.shape[0]:
        n = int(ps[PS_NTRACE])
        i_a, i_b, i_c = _phase_abc(pl, x)
        trace[n, 0] = t
        trace[n, 1] = i_a
        trace[n, 2] = i_b
        trace[n, 3] = i_c
        ps[PS_NTRACE] = n + 1


@numba.njit(cache=True)
def _half_period(pl, x, d, falling, t0, end, tables, work, ps, trace) -> None:
    """One half carrier period from ``t0``: falling (peak to valley, legs switch on at
    ``(1 - d) T_sw/2``) or rising (valley to peak, legs switch off at ``d T_sw/2``), integrated
    up to ``t0 + end`` (``end = T_sw/2``: the whole half period).

    An edge turns the conducting switch off; the other turns on ``T_i`` later, and in between
    the current's sign picks the diode (``i > 0``: lower, ``i < 0``: upper, ``i = 0``: the pole
    at ``V_dc/2``). An edge whose dead interval would cross the half-period end is dropped;
    the leg then takes the comparator's state at the next half period's start without dead time.
    """
    inv = pl.inv
    T2 = 0.5 * inv.T_sw
    Ti = inv.T_i
    target = 1.0 if falling else 0.0
    tau = ps[PS_TAU : PS_TAU + 3]
    edge = ps[PS_EDGE : PS_EDGE + 3]
    for s in range(3):
        # the comparator at the half period's start (peak: on only for d = 1; valley: off only
        # for d = 0); a leg left in the other state by a dropped edge follows at once
        if falling:
            ps[PS_GATE + s] = 1.0 if d[s] >= 1.0 else 0.0
        else:
            ps[PS_GATE + s] = 1.0 if d[s] > 0.0 else 0.0
        tau[s] = (1.0 - d[s]) * T2 if falling else d[s] * T2
        edge[s] = 1.0 if (ps[PS_GATE + s] != target and tau[s] + Ti < T2) else 0.0
    S = ps[PS_S : PS_S + 3]
    g = ps[PS_G : PS_G + 3]
    dead = ps[PS_DEAD : PS_DEAD + 3]
    cur = 0.0
    i3 = _phase_abc(pl, x)
    while cur < end:
        nxt = end
        for s in range(3):
            if edge[s] != 0.0:
                if tau[s] > cur and tau[s] < nxt:
                    nxt = tau[s]
                if tau[s] + Ti > cur and tau[s] + Ti < nxt:
                    nxt = tau[s] + Ti
        for s in range(3):
            g[s] = _sign(i3[s])
            dead[s] = 0.0
            if edge[s] == 0.0 or cur < tau[s]:
                S[s] = ps[PS_GATE + s]
            elif cur < tau[s] + Ti:
                dead[s] = 1.0
                S[s] = 0.0 if g[s] > 0.0 else (1.0 if g[s] < 0.0 else 0.5)
            else:
                S[s] = target
        _interval(pl, x, S, g, t0 + cur, nxt - cur, tables, work, ps)
        i3 = _phase_abc(pl, x)
        if Ti > 0.0:
            for s in range(3):
                if dead[s] != 0.0 and g[s] != 0.0 and _sign(i3[s]) != g[s]:
                    _clamp(pl, x, s, ps)
                    i3 = _phase_abc(pl, x)
        cur = nxt
        _trace(x, ps, t0 + cur, trace, pl)
    for s in range(3):
        if edge[s] != 0.0:
            ps[PS_GATE + s] = target


@numba.njit(cache=True)
def duty_cycles(inv, v_a: float, v_b: float) -> tuple[float, float, float]:
    """Duty cycles of the legs for the hexagon-limited command ``v_ab`` [V]: phase references
    ``T^+ v_ab`` plus the min-max zero sequence (space-vector equivalent), ``d = 1/2 + v/V_dc``."""
    u_a, u_b = limit_hexagon(inv, v_a, v_b)
    p_a, p_b, p_c = inverse_clarke_jit(u_a, u_b)
    z = -0.5 * (max(p_a, p_b, p_c) + min(p_a, p_b, p_c))
    d_a = min(max(0.5 + (p_a + z) / inv.V_dc, 0.0), 1.0)
    d_b = min(max(0.5 + (p_b + z) / inv.V_dc, 0.0), 1.0)
    d_c = min(max(0.5 + (p_c + z) / inv.V_dc, 0.0), 1.0)
    return d_a, d_b, d_c


@numba.njit(cache=True)
def advance_switching(pl, x, v_a, v_b, t0, k, tables, work, ps, trace) -> tuple[float, float]:
    """Integrate ``x`` over sample ``k``, ``[t0, t0 + Ts)``, through the switching inverter for the
    command ``v_ab`` [V] (duties held over the sample's half periods); the current statistics
    ``x[Q_A:]`` restart from zero. Returns the applied alpha-beta voltage averaged over the
    sample [V]."""
    reset_statistics(x)
    U_a0 = x[U_A]
    U_b0 = x[U_B]
    switching_span(pl, x, v_a, v_b, t0, k, tables, work, ps, trace, 0.0)
    return (x[U_A] - U_a0) / pl.Ts, (x[U_B] - U_b0) / pl.Ts


@numba.njit(cache=True)
def switching_span(pl, x, v_a, v_b, t0, k, tables, work, ps, trace, span) -> None:
    """:func:`advance_switching` over ``[t0, t0 + span)`` of sample ``k`` (``span`` [s] in
    ``(0, Ts)``; ``span <= 0``: the whole sample), the statistics not reset."""
    inv = pl.inv
    T2 = 0.5 * inv.T_sw
    n_half = int(round(pl.Ts / T2))
    d = ps[PS_D : PS_D + 3]
    d[0], d[1], d[2] = duty_cycles(inv, v_a, v_b)
    for j in range(n_half):
        end = T2
        if span > 0.0:
            if j * T2 >= span:
                break
            end = min(T2, span - j * T2)
        falling = (k * n_half + j + inv.start_valley) % 2 == 0
        _half_period(pl, x, d, falling, t0 + j * T2, end, tables, work, ps, trace)


@numba.njit(cache=True)
def open_loop_switching(pl, x, ps, v_ab, tables, states, v_applied, pwm, trace) -> None:
    """:func:`advance_switching` over the commands ``v_ab[k]``: the states at ``t_k``, the applied
    averages and the switching state ``pwm[k] = ps`` at ``t_k`` recorded."""
    work = np.empty((N_WORK, N_STATE))
    for k in range(v_ab.shape[0]):
        states[k] = x
        pwm[k] = ps
        va, vb = advance_switching(pl, x, v_ab[k, 0], v_ab[k, 1], k * pl.Ts, k, tables, work, ps, trace)
        v_applied[k, 0] = va
        v_applied[k, 1] = vb
    states[v_ab.shape[0]] = x
    pwm[v_ab.shape[0]] = ps

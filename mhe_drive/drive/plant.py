r"""The PMSM plant integrated in flux states with RK4 sub-steps (SPEC section 1).

State ``x = [lambda_d, lambda_q, omega, theta, E_in, E_cu, E_mech]``:

.. math::

    \dot\lambda_{dq} = P(\theta) v_{\alpha\beta} - R i_{dq} - \omega J \lambda_{dq},\quad
    i_{dq} = l^{-1}(\lambda_{dq}),\quad
    T_e = \tfrac32 n_p (\lambda_d i_q - \lambda_q i_d)\ \text{(000 eq. 19)},

    J_m \dot\omega_m = T_e - T_L(t) - B\omega_m,\ \omega = n_p\omega_m
    \ \text{(or } \omega(t) \text{ imposed by a dynamometer)},\quad \dot\theta = \omega,

and the energy integrals ``E_in = int 3/2 v^T i``, ``E_cu = int 3/2 R |i|^2``,
``E_mech = int T_e omega_m`` [J]. ``theta`` is kept unwrapped. The applied voltage is constant
over each sub-step (the inverter error uses the currents at the sub-step's start); the load
torque and an imposed speed are piecewise-linear tables evaluated at each RK stage on the
segment that contains the sub-step's midpoint, so breakpoints on the sub-step grid are exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from mhe_drive.drive.inverter import applied_voltage, limit_hexagon, pack_inverter
from mhe_drive.drive.magnetics import current_from_flux, flux_from_current, magnetic_energy, pack_flux
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.errors import ParameterError

#: State indices.
LAM_D, LAM_Q, OMEGA, THETA, E_IN, E_CU, E_MECH = range(7)
N_STATE = 7

#: Packed plant record for the compiled code.
PLANT_DTYPE = np.dtype([("n_p", "f8"), ("R", "f8"), ("J_m", "f8"), ("B", "f8"), ("imposed", "i8")])

_SQRT3 = math.sqrt(3.0)


def pack_plant(drive: DriveParameters, imposed_speed: bool) -> np.ndarray:
    """Pack the plant's electrical and mechanical constants into a ``(1,)`` :data:`PLANT_DTYPE` array."""
    rec = np.zeros(1, dtype=PLANT_DTYPE)
    rec["n_p"] = drive.motor.n_p
    rec["R"] = drive.motor.R
    rec["J_m"] = drive.mechanics.J_m
    rec["B"] = drive.mechanics.B
    rec["imposed"] = int(imposed_speed)
    return rec


@numba.njit(cache=True)
def table_segment(tt: np.ndarray, t: float) -> int:
    """Index ``j`` with ``tt[j] <= t < tt[j+1]`` (``-1`` before the first breakpoint)."""
    return int(np.searchsorted(tt, t, side="right")) - 1


@numba.njit(cache=True)
def table_value(tt: np.ndarray, yy: np.ndarray, j: int, t: float) -> float:
    """Value at ``t`` of the linear piece ``j`` of a piecewise-linear table (constant outside)."""
    if j < 0:
        return yy[0]
    if j >= tt.size - 1:
        return yy[-1]
    return yy[j] + (yy[j + 1] - yy[j]) * (t - tt[j]) / (tt[j + 1] - tt[j])


@numba.njit(cache=True)
def phase_currents(fx, x: np.ndarray) -> tuple[float, float, float, float, float]:
    """``(i_d, i_q, i_a, i_b, i_c)`` [A] of the plant state ``x``."""
    i_d, i_q = current_from_flux(fx, x[LAM_D], x[LAM_Q])
    c = math.cos(x[THETA])
    s = math.sin(x[THETA])
    i_al = c * i_d - s * i_q
    i_be = s * i_d + c * i_q
    return i_d, i_q, i_al, -0.5 * i_al + 0.5 * _SQRT3 * i_be, -0.5 * i_al - 0.5 * _SQRT3 * i_be


@numba.njit(cache=True)
def torque(pl, fx, x: np.ndarray) -> float:
    """Electromagnetic torque ``T_e = 3/2 n_p (lambda_d i_q - lambda_q i_d)`` [N m] (000 eq. 19)."""
    i_d, i_q = current_from_flux(fx, x[LAM_D], x[LAM_Q])
    return 1.5 * pl.n_p * (x[LAM_D] * i_q - x[LAM_Q] * i_d)


@numba.njit(cache=True)
def _derivative(pl, fx, x, v_a, v_b, omega_imp, T_L, out) -> None:
    i_d, i_q = current_from_flux(fx, x[LAM_D], x[LAM_Q])
    c = math.cos(x[THETA])
    s = math.sin(x[THETA])
    v_d = c * v_a + s * v_b
    v_q = -s * v_a + c * v_b
    omega = omega_imp if pl.imposed else x[OMEGA]
    T_e = 1.5 * pl.n_p * (x[LAM_D] * i_q - x[LAM_Q] * i_d)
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


@numba.njit(cache=True)
def advance(pl, fx, inv, x, v_a, v_b, t0, Ts, n_sub, tl_t, tl_y, ws_t, ws_y, work) -> tuple[float, float]:
    """Integrate ``x`` in place over ``[t0, t0 + Ts)`` for the command ``v_ab`` [V].

    Returns the applied alpha-beta voltage averaged over the interval [V]. ``work`` is a
    ``(5, N_STATE)`` scratch array.
    """
    v_a, v_b = limit_hexagon(inv, v_a, v_b)
    h = Ts / n_sub
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    xs = work[4]
    sum_a = 0.0
    sum_b = 0.0
    for j in range(n_sub):
        ts = t0 + j * h
        tm = ts + 0.5 * h
        te = ts + h
        _, _, i_a, i_b, i_c = phase_currents(fx, x)
        u_a, u_b = applied_voltage(inv, v_a, v_b, i_a, i_b, i_c)
        sum_a += u_a
        sum_b += u_b
        jl = table_segment(tl_t, tm)
        jw = table_segment(ws_t, tm)
        TL0 = table_value(tl_t, tl_y, jl, ts)
        TLm = table_value(tl_t, tl_y, jl, tm)
        TL1 = table_value(tl_t, tl_y, jl, te)
        w0 = table_value(ws_t, ws_y, jw, ts)
        wm = table_value(ws_t, ws_y, jw, tm)
        w1 = table_value(ws_t, ws_y, jw, te)
        _derivative(pl, fx, x, u_a, u_b, w0, TL0, k1)
        for n in range(N_STATE):
            xs[n] = x[n] + 0.5 * h * k1[n]
        _derivative(pl, fx, xs, u_a, u_b, wm, TLm, k2)
        for n in range(N_STATE):
            xs[n] = x[n] + 0.5 * h * k2[n]
        _derivative(pl, fx, xs, u_a, u_b, wm, TLm, k3)
        for n in range(N_STATE):
            xs[n] = x[n] + h * k3[n]
        _derivative(pl, fx, xs, u_a, u_b, w1, TL1, k4)
        for n in range(N_STATE):
            x[n] += h / 6.0 * (k1[n] + 2.0 * k2[n] + 2.0 * k3[n] + k4[n])
        if pl.imposed:
            x[OMEGA] = w1
    return sum_a / n_sub, sum_b / n_sub


@numba.njit(cache=True)
def _open_loop(pl, fx, inv, x, v_ab, Ts, n_sub, tl_t, tl_y, ws_t, ws_y, states, v_applied) -> None:
    work = np.empty((5, N_STATE))
    for k in range(v_ab.shape[0]):
        states[k] = x
        va, vb = advance(
            pl, fx, inv, x, v_ab[k, 0], v_ab[k, 1], k * Ts, Ts, n_sub, tl_t, tl_y, ws_t, ws_y, work
        )
        v_applied[k, 0] = va
        v_applied[k, 1] = vb
    states[v_ab.shape[0]] = x


@dataclass(frozen=True)
class PlantResponse:
    """States of an open-loop plant run at the sample instants ``t_k = k Ts``, ``k = 0..n``.

    Attributes
    ----------
    t : ndarray, shape (n+1,)
    lambda_dq, i_dq, i_abc : ndarray
        Flux [Wb], currents [A] at ``t_k``.
    omega, theta : ndarray
        Electrical speed [rad/s] and unwrapped angle [rad].
    T_e : ndarray
        Torque [N m].
    E_in, E_cu, E_mech, W_mag : ndarray
        Cumulative input, copper and mechanical energies and the stored magnetic energy [J].
    v_ab_applied : ndarray, shape (n, 2)
        Applied voltage averaged over each sample [V].
    """

    t: np.ndarray
    lambda_dq: np.ndarray
    i_dq: np.ndarray
    i_abc: np.ndarray
    omega: np.ndarray
    theta: np.ndarray
    T_e: np.ndarray
    E_in: np.ndarray
    E_cu: np.ndarray
    E_mech: np.ndarray
    W_mag: np.ndarray
    v_ab_applied: np.ndarray


def initial_state(
    drive: DriveParameters, i_dq0: tuple[float, float], omega0: float, theta0: float
) -> np.ndarray:
    """Plant state with currents ``i_dq0`` [A], speed ``omega0`` [rad/s] and angle ``theta0`` [rad]."""
    fx = pack_flux(drive.motor, drive.saturation)[0]
    lam_d, lam_q = flux_from_current(fx, float(i_dq0[0]), float(i_dq0[1]))
    x = np.zeros(N_STATE)
    x[LAM_D], x[LAM_Q], x[OMEGA], x[THETA] = lam_d, lam_q, omega0, theta0
    return x


def plant_response(
    drive: DriveParameters,
    v_ab: np.ndarray,
    *,
    i_dq0: tuple[float, float] = (0.0, 0.0),
    omega0: float = 0.0,
    theta0: float = 0.0,
    load: tuple[np.ndarray, np.ndarray] | None = None,
    speed: tuple[np.ndarray, np.ndarray] | None = None,
) -> PlantResponse:
    """Open-loop response of the plant (with the drive's inverter) to voltage commands.

    Parameters
    ----------
    drive : DriveParameters
        Motor, flux map, mechanics, inverter, ``Ts`` and ``n_sub``.
    v_ab : ndarray, shape (n, 2)
        Commanded alpha-beta voltage over ``[t_k, t_{k+1})`` [V].
    i_dq0, omega0, theta0
        Initial currents [A], electrical speed [rad/s] and angle [rad].
    load : (t, T_L) arrays or None
        Piecewise-linear load torque [s], [N m]; None: no load.
    speed : (t, omega) arrays or None
        Imposed electrical speed [s], [rad/s] (dynamometer); None: free mechanics.
    """
    v_ab = np.ascontiguousarray(v_ab, dtype=float)
    if v_ab.ndim != 2 or v_ab.shape[1] != 2 or not np.all(np.isfinite(v_ab)):
        raise ParameterError(f"plant_response: v_ab must be a finite (n, 2) array, got shape {v_ab.shape}")
    tl_t, tl_y = (
        (np.zeros(1), np.zeros(1))
        if load is None
        else (np.asarray(load[0], float), np.asarray(load[1], float))
    )
    if speed is None:
        ws_t, ws_y = np.zeros(1), np.array([float(omega0)])
    else:
        ws_t, ws_y = np.asarray(speed[0], float), np.asarray(speed[1], float)
    pl = pack_plant(drive, speed is not None)
    fx = pack_flux(drive.motor, drive.saturation)
    inv = pack_inverter(drive.inverter)
    x = initial_state(drive, i_dq0, omega0, theta0)
    n = v_ab.shape[0]
    states = np.empty((n + 1, N_STATE))
    v_applied = np.empty((n, 2))
    _open_loop(
        pl[0], fx[0], inv[0], x, v_ab, drive.Ts, drive.n_sub, tl_t, tl_y, ws_t, ws_y, states, v_applied
    )
    f = fx[0]
    cur = np.array([phase_currents(f, s) for s in states])
    return PlantResponse(
        t=np.arange(n + 1) * drive.Ts,
        lambda_dq=states[:, [LAM_D, LAM_Q]].copy(),
        i_dq=cur[:, :2].copy(),
        i_abc=cur[:, 2:].copy(),
        omega=states[:, OMEGA].copy(),
        theta=states[:, THETA].copy(),
        T_e=np.array([torque(pl[0], f, s) for s in states]),
        E_in=states[:, E_IN].copy(),
        E_cu=states[:, E_CU].copy(),
        E_mech=states[:, E_MECH].copy(),
        W_mag=np.array([1.5 * magnetic_energy(f, s[LAM_D], s[LAM_Q]) for s in states]),
        v_ab_applied=v_applied,
    )

r"""The PMSM plant integrated in flux states with RK4 sub-steps (``docs/models.md``).

State ``x = [lambda_d, lambda_q, omega, theta, E_in, E_cu, E_mech, U_a, U_b]``:

.. math::

    \dot\lambda_{dq} = P(\theta) v_{\alpha\beta} - R i_{dq} - \omega J \lambda_{dq},\quad
    i_{dq} = l^{-1}(\lambda_{dq}),\quad
    T_e = \tfrac32 n_p (\lambda_d i_q - \lambda_q i_d)\ \text{(000 eq. 19)},

    J_m \dot\omega_m = T_e - T_L(t) - B\omega_m,\ \omega = n_p\omega_m
    \ \text{(or } \omega(t) \text{ imposed by a dynamometer)},\quad \dot\theta = \omega,

and the energy integrals ``E_in = int 3/2 v^T i``, ``E_cu = int 3/2 R |i|^2``,
``E_mech = int T_e omega_m`` [J], and ``U_ab = int v_applied dt`` [V s] (its increment over a
sample gives the averaged applied voltage). ``theta`` is kept unwrapped. The command is
constant over the sample; the inverter's error is evaluated at every RK stage from the
stage's currents (continuous in them for ``i_band > 0``, so RK4 converges). The load
torque and an imposed speed are piecewise-linear tables (:func:`pack_table`) evaluated at each
RK stage on the segment that contains the sub-step's midpoint, so breakpoints on the sub-step
grid are exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mhe_drive.drive.inverter import INVERTER_DTYPE, pack_inverter
from mhe_drive.drive.kernels import (
    E_CU,
    E_IN,
    E_MECH,
    LAM_D,
    LAM_Q,
    N_STATE,
    OMEGA,
    THETA,
    advance,
    open_loop,
    phase_currents,
    table_segment,
    table_value,
    torque,
)
from mhe_drive.drive.magnetics import FLUX_DTYPE, flux_from_current, magnetic_energy, pack_flux
from mhe_drive.drive.parameters import DriveParameters
from mhe_drive.errors import ParameterError

__all__ = [
    "E_CU",
    "E_IN",
    "E_MECH",
    "LAM_D",
    "LAM_Q",
    "N_STATE",
    "OMEGA",
    "PLANT_DTYPE",
    "THETA",
    "PlantResponse",
    "advance",
    "initial_state",
    "pack_plant",
    "pack_table",
    "phase_currents",
    "plant_response",
    "table_segment",
    "table_value",
    "torque",
]

#: Packed plant record for the compiled code: mechanics, the sample period ``Ts`` [s] and the
#: RK4 sub-steps ``n_sub`` per sample, the flux map ``fx`` and the inverter ``inv``.
PLANT_DTYPE = np.dtype(
    [
        ("n_p", "f8"),
        ("R", "f8"),
        ("J_m", "f8"),
        ("B", "f8"),
        ("imposed", "i8"),
        ("Ts", "f8"),
        ("n_sub", "i8"),
        ("fx", FLUX_DTYPE),
        ("inv", INVERTER_DTYPE),
    ]
)


def pack_plant(drive: DriveParameters, imposed_speed: bool) -> np.ndarray:
    """Pack the plant of ``drive`` (motor, flux map, mechanics, inverter, ``Ts``, ``n_sub``) into a
    ``(1,)`` :data:`PLANT_DTYPE` array; ``imposed_speed``: the speed follows a table (dynamometer)."""
    rec = np.zeros(1, dtype=PLANT_DTYPE)
    rec["n_p"] = drive.motor.n_p
    rec["R"] = drive.motor.R
    rec["J_m"] = drive.mechanics.J_m
    rec["B"] = drive.mechanics.B
    rec["imposed"] = int(imposed_speed)
    rec["Ts"] = drive.Ts
    rec["n_sub"] = drive.n_sub
    rec["fx"] = pack_flux(drive.motor, drive.saturation)
    rec["inv"] = pack_inverter(drive.inverter)
    return rec


def pack_table(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A piecewise-linear table for the compiled code: the ``(2, m)`` array of the breakpoints
    ``t`` [s] over the values ``y`` (constant before the first and after the last)."""
    return np.array([np.asarray(t, dtype=float), np.asarray(y, dtype=float)])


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
    v_ab, tables, pl, x = open_loop_inputs(drive, v_ab, i_dq0, omega0, theta0, load, speed)
    n = v_ab.shape[0]
    states = np.empty((n + 1, N_STATE))
    v_applied = np.empty((n, 2))
    if drive.inverter.model == "switching":
        from mhe_drive.drive.pwm import switching_response

        return switching_response(
            drive, v_ab, i_dq0=i_dq0, omega0=omega0, theta0=theta0, load=load, speed=speed
        ).plant
    open_loop(pl, x, v_ab, tables, states, v_applied)
    return response_from_states(drive, pl, states, v_applied)


def open_loop_inputs(
    drive: DriveParameters,
    v_ab: np.ndarray,
    i_dq0: tuple[float, float],
    omega0: float,
    theta0: float,
    load: tuple[np.ndarray, np.ndarray] | None,
    speed: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], Any, np.ndarray]:
    """Checked commands, packed tables, plant record and initial state of an open-loop run
    (arguments of :func:`plant_response`)."""
    v_ab = np.ascontiguousarray(v_ab, dtype=float)
    if v_ab.ndim != 2 or v_ab.shape[1] != 2 or not np.all(np.isfinite(v_ab)):
        raise ParameterError(f"plant_response: v_ab must be a finite (n, 2) array, got shape {v_ab.shape}")
    tables = (
        pack_table(np.zeros(1), np.zeros(1)) if load is None else pack_table(*load),
        pack_table(np.zeros(1), np.array([float(omega0)])) if speed is None else pack_table(*speed),
    )
    pl = pack_plant(drive, speed is not None)[0]
    x = initial_state(drive, i_dq0, omega0, theta0)
    return v_ab, tables, pl, x


def response_from_states(
    drive: DriveParameters, pl: Any, states: np.ndarray, v_applied: np.ndarray
) -> PlantResponse:
    """The :class:`PlantResponse` of the plant states ``states[k]`` at ``t_k``."""
    n = v_applied.shape[0]
    fx = pl["fx"]
    cur = np.array([phase_currents(fx, s) for s in states])
    return PlantResponse(
        t=np.arange(n + 1) * drive.Ts,
        lambda_dq=states[:, [LAM_D, LAM_Q]].copy(),
        i_dq=cur[:, :2].copy(),
        i_abc=cur[:, 2:].copy(),
        omega=states[:, OMEGA].copy(),
        theta=states[:, THETA].copy(),
        T_e=np.array([torque(pl, s) for s in states]),
        E_in=states[:, E_IN].copy(),
        E_cu=states[:, E_CU].copy(),
        E_mech=states[:, E_MECH].copy(),
        W_mag=np.array([1.5 * magnetic_energy(fx, s[LAM_D], s[LAM_Q]) for s in states]),
        v_ab_applied=v_applied,
    )

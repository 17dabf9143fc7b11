r"""Switching two-level inverter: carrier PWM, dead time, on-state drop (``docs/models.md``).

``InverterParameters.model = "switching"``. A symmetric triangular carrier of period ``T_sw``
(peak at ``t = 0``; with single update and ``sample_at = "valley"`` the valley) is compared with
each leg's duty cycle ``d_s = 1/2 + (v_s + v_0)/V_dc`` (the hexagon-limited command's phase
references ``T^+ v_ab`` plus the min-max zero sequence ``v_0``), held over the sample. In a
falling half period a leg switches on at ``(1 - d_s) T_sw/2``, in a rising one off at
``d_s T_sw/2``, so the pulses are centred on the valley and the samples ``t_k = k Ts`` fall on
peaks (and valleys, double update): regular sampling, synchronous with the carrier.

At each edge the conducting switch turns off and the complementary one turns on ``T_i`` later;
in between the current's sign picks the conducting diode (``i_s > 0``: lower, pole at 0;
``i_s < 0``: upper, pole at ``V_dc``). The pole voltage is ``S_s V_dc - V_on sign(i_s)``
(``S_s`` the conducting side). The machine sees the alpha-beta image of the three pole
voltages (their zero sequence drops out of a star-connected machine) and is integrated
between consecutive events (edges and dead-time ends) with the voltage constant, by RK4 in
steps no longer than ``Ts/n_sub`` (the same integrator and flux states as the averaged plant,
so the saturated flux map works unchanged).

Approximations, stated: the current signs that choose the dead-time diode and the on-state
drop are those at the start of each inter-event interval; the zero-current clamp sets a
phase current to zero at the end of a dead interval in which it changed sign (the other two
phases share its value) instead of holding it at zero from the crossing on, an error of at
most ``|di/dt| T_i``; a phase with exactly zero current in a dead interval has its pole at
``V_dc/2``; an edge whose dead interval would cross the half-period end is dropped (duties
within ``2 T_i/T_sw`` of 0 or 1 round to it, a minimum pulse width), and the leg takes the
comparator's state at the next half period's start at once, without dead time (an edge at a
peak or valley, only after such a drop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mhe_drive.drive._pwm_kernels import (
    N_PS,
    PS_ECL,
    PS_EDC,
    PS_EON,
    PS_GATE,
    PS_NTRACE,
    PS_POLE,
    advance_switching,
    duty_cycles,
    open_loop_switching,
)
from mhe_drive.drive.kernels import N_STATE, Q_A, Q_C, Q_D, Q_Q, S_A, S_C, S_D, S_Q
from mhe_drive.drive.parameters import DriveParameters, InverterParameters
from mhe_drive.drive.plant import PlantResponse, open_loop_inputs, response_from_states
from mhe_drive.errors import ParameterError

__all__ = [
    "N_PS",
    "SwitchingResponse",
    "advance_switching",
    "duty_cycles",
    "initial_switching_state",
    "switching_response",
]


def initial_switching_state(inverter: InverterParameters, *, trace: bool) -> np.ndarray:
    """The switching state at ``t = 0``: every leg off at a carrier peak, on at a valley.

    ``trace``: whether a trace array will receive the events (else its counter starts full).
    """
    ps = np.zeros(N_PS)
    valley = inverter.update == "single" and inverter.sample_at == "valley"
    ps[PS_GATE : PS_GATE + 3] = 1.0 if valley else 0.0
    ps[PS_NTRACE] = 0.0 if trace else 1.0e300
    return ps


@dataclass(frozen=True)
class SwitchingResponse:
    """An open-loop run of the plant through the switching inverter.

    Attributes
    ----------
    plant : PlantResponse
        States at the sample instants, as for the averaged model.
    E_dc, E_on, E_clamp : ndarray, shape (n+1,)
        Cumulative energy drawn from the dc link, lost in the conducting devices, and removed
        by the zero-current clamp [J].
    pole_mean : ndarray, shape (n, 3)
        Each leg's pole voltage averaged over each sample [V].
    duty : ndarray, shape (n, 3)
        The legs' duty cycles over each sample.
    trace : ndarray, shape (m, 4)
        ``(t, i_a, i_b, i_c)`` at every switching event and half-period end, in order.
    i_abc_mean, i_dq_mean, i_abc_ms, i_dq_ms : ndarray, shape (n, 3), (n, 2), (n, 3), (n, 2)
        The continuous phase and rotor-frame currents' means [A] and mean squares [A^2] over
        each sample (as :class:`~mhe_drive.simulation_result.SimulationResult`'s).
    """

    plant: PlantResponse
    E_dc: np.ndarray
    E_on: np.ndarray
    E_clamp: np.ndarray
    pole_mean: np.ndarray
    duty: np.ndarray
    trace: np.ndarray
    i_abc_mean: np.ndarray
    i_dq_mean: np.ndarray
    i_abc_ms: np.ndarray
    i_dq_ms: np.ndarray


def switching_response(
    drive: DriveParameters,
    v_ab: np.ndarray,
    *,
    i_dq0: tuple[float, float] = (0.0, 0.0),
    omega0: float = 0.0,
    theta0: float = 0.0,
    load: tuple[np.ndarray, np.ndarray] | None = None,
    speed: tuple[np.ndarray, np.ndarray] | None = None,
    trace_rows: int = 0,
) -> SwitchingResponse:
    """Open-loop response through the switching inverter (arguments of
    :func:`mhe_drive.drive.plant.plant_response`); ``trace_rows`` events are recorded."""
    if drive.inverter.model != "switching":
        raise ParameterError("switching_response: the drive's inverter.model must be 'switching'")
    v_ab, tables, pl, x = open_loop_inputs(drive, v_ab, i_dq0, omega0, theta0, load, speed)
    n = v_ab.shape[0]
    states = np.empty((n + 1, N_STATE))
    v_applied = np.empty((n, 2))
    pwm = np.empty((n + 1, N_PS))
    trace = np.full((max(int(trace_rows), 0), 4), np.nan)
    ps = initial_switching_state(drive.inverter, trace=True)
    open_loop_switching(pl, x, ps, v_ab, tables, states, v_applied, pwm, trace)
    inv = pl["inv"]
    duty = np.array([duty_cycles(inv, a, b) for a, b in v_ab])
    pole = np.diff(pwm[:, PS_POLE : PS_POLE + 3], axis=0) / drive.Ts
    m = min(int(ps[PS_NTRACE]), trace.shape[0])
    return SwitchingResponse(
        plant=response_from_states(drive, pl, states, v_applied),
        E_dc=pwm[:, PS_EDC].copy(),
        E_on=pwm[:, PS_EON].copy(),
        E_clamp=pwm[:, PS_ECL].copy(),
        pole_mean=pole,
        duty=duty,
        trace=trace[:m],
        i_abc_mean=states[1:, Q_A : Q_C + 1] / drive.Ts,
        i_dq_mean=states[1:, Q_D : Q_Q + 1] / drive.Ts,
        i_abc_ms=states[1:, S_A : S_C + 1] / drive.Ts,
        i_dq_ms=states[1:, S_D : S_Q + 1] / drive.Ts,
    )

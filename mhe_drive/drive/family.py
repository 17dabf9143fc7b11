r"""A seeded family of PMSM drives for validating estimators on motors nobody tuned them for.

:func:`motor_family` draws ``n`` motors from a :func:`numpy.random.default_rng` ``(seed)``
(member ``k`` from its own stream ``default_rng([seed, k])``, so a member does not depend on
``n``); :func:`scaled_drive` builds each one's drive by fixed per-unit rules;
:func:`family_profile` and :func:`cold_start_profile` give its test profiles.

Drawn per member (ranges inclusive):

- pole pairs ``n_p`` in 2..8; rated power ``P_r`` log-uniform in 0.3..50 kW; rated speed
  ``n_r`` uniform in 1000..6000 rpm; sampling (= PWM) frequency ``f_s`` from
  {4, 8, 10, 16, 20} kHz;
- saliency ``L_q / L_d``: exactly 1 (surface PMSM) for every fourth member (``index % 4 == 0``),
  else uniform in 1..3;
- per-unit resistance ``r`` log-uniform in 0.5..8 % of the base impedance ``Z_b = V_r / I_r``;
- back-EMF ratio ``e`` uniform in 0.70..0.85, per-unit q reactance ``x_q`` uniform in 0.3..0.8,
  modulation fraction ``m`` uniform in 0.85..0.95, mechanical time constant ``tau_m`` uniform in
  0.05..0.3 s, dead time ``T_i`` uniform in 1..3 us (at most 3 % of the PWM period).

Derived (the rule, in this order):

- ``V_dc`` by power class: 325 V below 2 kW (230 V single-phase rectified), 565 V up to 20 kW
  (400 V three-phase rectified), 700 V above; ``V_max = V_dc / sqrt(3)``;
- rated phase-voltage amplitude ``V_r = m V_max``; rated electrical speed
  ``omega_r = n_p 2 pi n_r / 60``; rated torque ``T_r = P_r / (2 pi n_r / 60)``;
- magnet flux from the back-EMF at rated speed: ``psi_f = e V_r / omega_r``;
- with the inductances in per unit of the (yet unknown) rated current,
  ``L_q = x_q V_r / (omega_r I_r)``, ``L_d = L_q / saliency``, the MTPA current angle and the
  torque per ampere ``tau = T(I_r) / I_r`` do not depend on ``I_r`` (torque equation
  ``T = 3/2 n_p (psi_f i_q + (L_d - L_q) i_d i_q)``, MTPA
  ``i_d = (psi_f - sqrt(psi_f^2 + 8 (L_q - L_d)^2 I^2)) / (4 (L_q - L_d))``; ``i_d = 0`` for a
  surface motor), so ``I_r = T_r / tau`` (peak), then ``L_q``, ``L_d`` and ``R = r V_r / I_r``;
- acceptance: the steady-state voltage of the rated point
  ``v_d = R i_d - omega_r L_q i_q``, ``v_q = R i_q + omega_r (L_d i_d + psi_f)`` must satisfy
  ``|v| <= 0.9 V_max`` (margin for the dead-time error and the current controller); otherwise
  ``e``, ``x_q`` and ``m`` are redrawn from the member's stream (deterministic).

The drive (:func:`scaled_drive`): ``Ts = T_sw = 1 / f_s`` (control synchronous with the PWM),
``i_max = 1.5 I_r``, ``J_m = tau_m T_r / omega_mr`` (rated torque accelerates it to rated speed in
``tau_m``), friction ``B = 0.01 T_r / omega_mr`` (1 % of rated torque at rated speed), dead-time
band ``0.01 I_r``, three current sensors with noise ``0.005 I_r`` and a 12-bit ADC at
``+-4 I_r``, an ideal encoder, current bandwidth ``f_i = min(1 kHz, f_s / 10)``, speed bandwidth
``f_w = f_i / 50``, MTPA for salient members (``i_d = 0`` for surface ones), rotating HF
injection at ``f_hf = f_s / 4`` (paper 002: 5 kHz at 20 kHz sampling) with the amplitude that
drives an HF current of 3 % of rated current through the mean inductance,
``V_hf = 0.03 I_r 2 pi f_hf (L_d + L_q) / 2``, capped at ``0.15 V_dc`` (paper 002: 120 V at
800 V, 3.3 % of rated current).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mhe_drive.drive.parameters import (
    ControlParameters,
    DriveParameters,
    InverterParameters,
    MechanicalParameters,
    MotorParameters,
    RatedValues,
    SensorParameters,
)
from mhe_drive.drive.profiles import Profile, Table
from mhe_drive.errors import ConfigError

__all__ = [
    "FAMILY_PROFILES",
    "SAMPLING_FREQUENCIES",
    "VOLTAGE_MARGIN",
    "FamilyMember",
    "cold_start_profile",
    "family_profile",
    "motor_family",
    "rated_operating_point",
    "scaled_drive",
]

#: sampling (= PWM) frequencies the family draws from [Hz]
SAMPLING_FREQUENCIES = (4.0e3, 8.0e3, 10.0e3, 16.0e3, 20.0e3)
#: the rated point's voltage must be within this fraction of ``V_dc / sqrt(3)``
VOLTAGE_MARGIN = 0.9
#: names accepted by :func:`family_profile`
FAMILY_PROFILES = ("torque_step", "speed_step", "reversal")
_MAX_DRAWS = 1000


@dataclass(frozen=True)
class FamilyMember:
    """One motor of the family with its rated values and drive descriptors.

    Attributes
    ----------
    index, seed : int
        Position in the family and the family's seed.
    motor : MotorParameters
        The plant's (and the nameplate's) motor.
    rated_power : float
        Rated mechanical power [W].
    rated_speed_rpm : float
        Rated mechanical speed [rpm].
    rated_torque : float
        Rated torque ``P_r / omega_mr`` [N m].
    rated_current : float
        Rated current amplitude (peak, MTPA or ``i_d = 0``) producing ``rated_torque`` [A].
    f_s : float
        Sampling = PWM frequency [Hz].
    V_dc : float
        DC-link voltage [V].
    r_pu, x_q_pu, emf_pu : float
        ``R``, ``omega_r L_q`` (both per unit of ``V_r / I_r``) and the back-EMF at rated speed per
        unit of ``V_r``.
    V_rated : float
        Rated phase-voltage amplitude ``V_r`` [V] (the impedance base with ``rated_current``).
    tau_m : float
        Mechanical time constant: time to rated speed at rated torque [s].
    dead_time : float
        Inverter interlock time [s].
    """

    index: int
    seed: int
    motor: MotorParameters
    rated_power: float
    rated_speed_rpm: float
    rated_torque: float
    rated_current: float
    f_s: float
    V_dc: float
    r_pu: float
    x_q_pu: float
    emf_pu: float
    V_rated: float
    tau_m: float
    dead_time: float

    @property
    def name(self) -> str:
        """``family<seed>-<index>``, the drive's and the profiles' name."""
        return f"family{self.seed}-{self.index:02d}"

    @property
    def saliency(self) -> float:
        """``L_q / L_d`` [-]."""
        return self.motor.L_q / self.motor.L_d

    @property
    def Ts(self) -> float:
        """Sample period ``1 / f_s`` [s]."""
        return 1.0 / self.f_s

    @property
    def omega_rated(self) -> float:
        """Rated electrical speed [rad/s]."""
        return self.motor.n_p * self.rated_speed_rpm * 2.0 * math.pi / 60.0

    @property
    def salient(self) -> bool:
        """Whether ``L_q > L_d`` (MTPA and a saliency for HF injection)."""
        return self.motor.L_q > self.motor.L_d


def _dc_voltage(power: float) -> float:
    """DC-link voltage by power class [V]."""
    if power < 2.0e3:
        return 325.0
    return 565.0 if power <= 20.0e3 else 700.0


def _mtpa_direction(psi_f: float, l_d: float, l_q: float) -> tuple[float, float]:
    """Unit MTPA current ``(u_d, u_q)`` for the fluxes ``l_d, l_q`` at 1 A-equivalent (``L I``)."""
    dl = l_q - l_d
    if dl <= 0.0:
        return 0.0, 1.0
    u_d = (psi_f - math.sqrt(psi_f * psi_f + 8.0 * dl * dl)) / (4.0 * dl)
    return u_d, math.sqrt(1.0 - u_d * u_d)


def rated_operating_point(member: FamilyMember) -> tuple[float, float, float, float]:
    """Steady-state ``(i_d, i_q, v_d, v_q)`` [A, V] of the rated point (rated torque and speed).

    ``i_dq`` from MTPA (``i_d = 0`` for a surface motor) at ``rated_current``;
    ``v_d = R i_d - omega_r L_q i_q``, ``v_q = R i_q + omega_r (L_d i_d + psi_f)``.
    """
    m = member.motor
    u_d, u_q = _mtpa_direction(m.psi_f, m.L_d * member.rated_current, m.L_q * member.rated_current)
    i_d, i_q = u_d * member.rated_current, u_q * member.rated_current
    w = member.omega_rated
    return i_d, i_q, m.R * i_d - w * m.L_q * i_q, m.R * i_q + w * (m.L_d * i_d + m.psi_f)


def _draw_member(index: int, seed: int) -> FamilyMember:
    """Member ``index`` from its own stream ``default_rng([seed, index])`` (module docstring)."""
    rng = np.random.default_rng([seed, index])
    n_p = int(rng.integers(2, 9))
    power = float(math.exp(rng.uniform(math.log(300.0), math.log(50.0e3))))
    speed_rpm = float(rng.uniform(1000.0, 6000.0))
    f_s = float(SAMPLING_FREQUENCIES[int(rng.integers(0, len(SAMPLING_FREQUENCIES)))])
    saliency = 1.0 if index % 4 == 0 else float(rng.uniform(1.0, 3.0))
    r_pu = float(math.exp(rng.uniform(math.log(0.005), math.log(0.08))))
    tau_m = float(rng.uniform(0.05, 0.3))
    dead_time = min(float(rng.uniform(1.0e-6, 3.0e-6)), 0.03 / f_s)
    V_dc = _dc_voltage(power)
    omega_r = n_p * speed_rpm * 2.0 * math.pi / 60.0
    torque = power / (speed_rpm * 2.0 * math.pi / 60.0)
    for _ in range(_MAX_DRAWS):
        emf, x_q, mod = rng.uniform(0.70, 0.85), rng.uniform(0.3, 0.8), rng.uniform(0.85, 0.95)
        V_r = float(mod * V_dc / math.sqrt(3.0))
        psi_f = float(emf * V_r / omega_r)
        l_q = float(x_q * V_r / omega_r)
        l_d = l_q / saliency
        u_d, u_q = _mtpa_direction(psi_f, l_d, l_q)
        current = torque / (1.5 * n_p * (psi_f * u_q + (l_d - l_q) * u_d * u_q))
        motor = MotorParameters(
            n_p=n_p, R=r_pu * V_r / current, L_d=l_d / current, L_q=l_q / current, psi_f=psi_f
        )
        member = FamilyMember(
            index=index, seed=seed, motor=motor, rated_power=power, rated_speed_rpm=speed_rpm,
            rated_torque=torque, rated_current=current, f_s=f_s, V_dc=V_dc, r_pu=r_pu,
            x_q_pu=float(x_q), emf_pu=float(emf), V_rated=V_r, tau_m=tau_m, dead_time=dead_time,
        )  # fmt: skip
        _, _, v_d, v_q = rated_operating_point(member)
        if math.hypot(v_d, v_q) <= VOLTAGE_MARGIN * V_dc / math.sqrt(3.0):
            return member
    raise ConfigError(
        f"motor_family: member {index} of seed {seed} found no rated point within the voltage limit"
    )


def motor_family(n: int = 40, seed: int = 0) -> list[FamilyMember]:
    """The first ``n`` members of the family of ``seed`` (module docstring for the rules)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"motor_family: n must be an int >= 1, got {n!r}")
    return [_draw_member(k, int(seed)) for k in range(n)]


def scaled_drive(member: FamilyMember) -> DriveParameters:
    """The member's drive by the per-unit rules of the module docstring."""
    I_r, T_r = member.rated_current, member.rated_torque
    omega_mr = member.rated_speed_rpm * 2.0 * math.pi / 60.0
    m = member.motor
    f_i = min(1.0e3, member.f_s / 10.0)
    f_hf = member.f_s / 4.0
    V_hf = min(0.03 * I_r * 2.0 * math.pi * f_hf * 0.5 * (m.L_d + m.L_q), 0.15 * member.V_dc)
    noise = 0.005 * I_r
    return DriveParameters(
        name=member.name,
        motor=m,
        mechanics=MechanicalParameters(J_m=member.tau_m * T_r / omega_mr, B=0.01 * T_r / omega_mr),
        inverter=InverterParameters(
            V_dc=member.V_dc, T_sw=member.Ts, T_i=member.dead_time, i_band=0.01 * I_r
        ),
        sensors=SensorParameters(noise_std=(noise, noise, noise), adc_bits=12, adc_full_scale=4.0 * I_r),
        control=ControlParameters(
            f_i=f_i, f_w=f_i / 50.0, i_max=1.5 * I_r, mtpa=member.salient, V_hf=V_hf, f_hf=f_hf
        ),
        rated=RatedValues(speed_rpm=member.rated_speed_rpm, torque=T_r, current=I_r),
        Ts=member.Ts,
    )


def family_profile(member: FamilyMember, name: str) -> Profile:
    r"""The member's test profile ``name`` (1 pu: rated speed and torque).

    - ``"torque_step"``: speed imposed at 0.5 pu, torque control, 0 -> 1 pu at 0.1 s; 0.3 s.
    - ``"speed_step"``: speed control from 0.3 pu, reference ramped to 0.8 pu from 0.05 s at
      the rate rated torque gives the inertia (``1 pu / tau_m``), no load; ramp + 0.15 s.
    - ``"reversal"``: speed control from +0.5 pu, reference ramped to -0.5 pu through zero from
      0.05 s at ``1 pu / tau_m`` (rated torque), then held; ramp + 0.15 s.
    """
    W = member.omega_rated
    T_r = member.rated_torque
    if name == "torque_step":
        return Profile(
            name=f"{member.name}-torque_step",
            description="speed imposed at 0.5 pu, torque 0 -> 1 pu at 0.1 s",
            drive=member.name, duration=0.3, mode="torque",
            torque_ref=Table.steps(0.0, [(0.1, T_r)]), speed=Table.constant(0.5 * W),
        )  # fmt: skip
    levels = {"speed_step": (0.3, 0.8), "reversal": (0.5, -0.5)}
    if name not in levels:
        raise ConfigError(f"family_profile: unknown profile {name!r}; known: {list(FAMILY_PROFILES)}")
    w0, w1 = levels[name]
    ramp = abs(w1 - w0) * member.tau_m
    return Profile(
        name=f"{member.name}-{name}",
        description=f"speed control {w0:+g} -> {w1:+g} pu, ramp {ramp * 1e3:.0f} ms from 0.05 s, no load",
        drive=member.name, duration=0.05 + ramp + 0.15, mode="speed",
        speed_ref=Table((0.0, 0.05, 0.05 + ramp), (w0 * W, w0 * W, w1 * W)), omega0=w0 * W,
    )  # fmt: skip


def cold_start_profile(member: FamilyMember, speed_pu: float, theta0: float) -> Profile:
    """Speed imposed at ``speed_pu`` (rated = 1), initial angle ``theta0`` [rad], zero torque; 0.1 s."""
    if not math.isfinite(speed_pu) or not math.isfinite(theta0):
        raise ConfigError(
            f"cold_start_profile: speed_pu and theta0 must be finite, got {speed_pu!r}, {theta0!r}"
        )
    return Profile(
        name=f"{member.name}-cold-{speed_pu:g}pu",
        description=f"speed imposed at {speed_pu:g} pu, theta0 = {theta0:.4g} rad, zero torque",
        drive=member.name, duration=0.1, mode="torque",
        speed=Table.constant(speed_pu * member.omega_rated), theta0=float(theta0),
    )  # fmt: skip

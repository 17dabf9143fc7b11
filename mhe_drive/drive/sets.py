"""The papers' drives as named parameter sets (``docs/models.md``, the papers' Table I).

Values a paper does not give are chosen and marked *chosen* in each docstring. Every set
is a frozen :class:`DriveParameters`; derive variants with :func:`dataclasses.replace`.
"""

from __future__ import annotations

from collections.abc import Callable

from mhe_drive.drive.magnetics import saturation_from_targets
from mhe_drive.drive.parameters import (
    ControlParameters,
    DriveParameters,
    InverterParameters,
    MechanicalParameters,
    MotorParameters,
    RatedValues,
    SensorParameters,
)
from mhe_drive.errors import ConfigError


def eull2020() -> DriveParameters:
    """Paper 000 (Eull & Preindl): 5 pole pairs, 0.4 ohm, 10.5/12.9 mH, 0.3491 Wb, V_dc 700 V.

    Given: motor (Table I), V_dc = 700 V, rated 1800 rpm, ``i_q = 10 A`` -> 26 Nm, ``i_d = 0``
    control. *Chosen* (the paper is silent; same laboratory and DSP as paper 002):
    Ts = 50 us, T_sw = 100 us, T_i = 0.3 us (dead-time band 0.1 A), current bandwidth 1 kHz, speed bandwidth
    20 Hz, i_max = 10 A, inertia 0.008 kg m^2 (rotor and coupling; small enough for the
    profiles' speed steps at the current limit), friction 5e-3 N m s, three current sensors
    with 0.5 % (0.05 A) noise and a 12-bit +-25 A ADC, an ideal encoder.
    """
    motor = MotorParameters(n_p=5, R=0.4, L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491)
    return DriveParameters(
        name="eull2020",
        motor=motor,
        mechanics=MechanicalParameters(J_m=0.008, B=5e-3),
        inverter=InverterParameters(V_dc=700.0, T_sw=100e-6, T_i=0.3e-6, i_band=0.1),
        sensors=SensorParameters(noise_std=(0.05, 0.05, 0.05), adc_bits=12, adc_full_scale=25.0),
        control=ControlParameters(f_i=1.0e3, f_w=20.0, i_max=10.0, mtpa=False),
        rated=RatedValues(speed_rpm=1800.0, torque=26.0, current=10.0),
        Ts=50e-6,
    )


def andersson2018() -> DriveParameters:
    """Paper 001 (Andersson & Thiringer): automotive IPMSM, 183/416 uH, 13.2 mohm, 48.1 mWb.

    Given: motor (Table I), control synchronous with the 8 kHz PWM (Ts = T_sw = 125 us),
    V_dc = 220 V, peak current 150 A, 3700 rpm, 65 Nm, current bandwidth 200 Hz, speed
    bandwidth 2 Hz, MTPA. *Chosen*: T_i = 1 us, V_on = 0.8 V, dead-time band 1.5 A, inertia
    0.1 kg m^2 (rear-axle drive unit and dc load machine), friction 0.01 N m s, three current
    sensors with 0.3 A noise and a 12-bit +-300 A ADC, an ideal resolver.
    """
    motor = MotorParameters(n_p=5, R=13.2e-3, L_d=183e-6, L_q=416e-6, psi_f=48.1e-3)
    return DriveParameters(
        name="andersson2018",
        motor=motor,
        mechanics=MechanicalParameters(J_m=0.1, B=0.01),
        inverter=InverterParameters(V_dc=220.0, T_sw=125e-6, T_i=1e-6, V_on=0.8, i_band=1.5),
        sensors=SensorParameters(noise_std=(0.3, 0.3, 0.3), adc_bits=12, adc_full_scale=300.0),
        control=ControlParameters(f_i=200.0, f_w=2.0, i_max=150.0, mtpa=True),
        rated=RatedValues(speed_rpm=3700.0, torque=65.0, current=150.0),
        Ts=125e-6,
    )


def preindl2020() -> DriveParameters:
    """Paper 002 (Preindl): the paper 000 motor at V_dc = 800 V, Ts = 50 us (Table I).

    Given: motor, V_dc = 800 V, T_sw = 100 us, Ts = 50 us (peak and valley sampling),
    T_i = 0.3 us, sensor noise 0.5 % (of the 10 A rated current: 0.05 A), base speed
    1800 rpm, 29.7 Nm, 10 A, current bandwidth 1 kHz, ``i_d = 0``, rotating injection 120 V
    at 5 kHz scaled to zero at 15 % of rated speed. *Chosen*: dead-time band 0.1 A (1 % of rated
    current), speed bandwidth 20 Hz,
    i_max = 15 A (1.5 pu, for the +-0.75 pu load steps with speed transients), inertia
    0.008 kg m^2 (the 1.2 pu reversal then takes about 46 ms at the current limit, within
    the profile's 90 ms), friction 5e-3 N m s, a 12-bit +-25 A ADC, an ideal encoder.
    """
    motor = MotorParameters(n_p=5, R=0.4, L_d=10.5e-3, L_q=12.9e-3, psi_f=0.3491)
    return DriveParameters(
        name="preindl2020",
        motor=motor,
        mechanics=MechanicalParameters(J_m=0.008, B=5e-3),
        inverter=InverterParameters(V_dc=800.0, T_sw=100e-6, T_i=0.3e-6, i_band=0.1),
        sensors=SensorParameters(noise_std=(0.05, 0.05, 0.05), adc_bits=12, adc_full_scale=25.0),
        control=ControlParameters(f_i=1.0e3, f_w=20.0, i_max=15.0, mtpa=False, V_hf=120.0, f_hf=5.0e3),
        rated=RatedValues(speed_rpm=1800.0, torque=29.7, current=10.0),
        Ts=50e-6,
    )


def preindl2020_saturated() -> DriveParameters:
    """:func:`preindl2020` with a saturated plant (002's software-in-the-loop uses flux maps).

    *Chosen* saturation: apparent ``L_d`` 10 % and ``L_q`` 20 % lower at 20 A (2 pu), and
    cross-saturation ``a_dq = 1e3`` (:func:`~mhe_drive.drive.magnetics.saturation_from_targets`).
    The controller keeps the unsaturated inductances.
    """
    base = preindl2020()
    sat = saturation_from_targets(base.motor, i_ref=20.0, drop_d=0.1, drop_q=0.2, a_dq=1.0e3)
    return DriveParameters(
        name="preindl2020-saturated",
        motor=base.motor,
        mechanics=base.mechanics,
        inverter=base.inverter,
        sensors=base.sensors,
        control=base.control,
        rated=base.rated,
        Ts=base.Ts,
        n_sub=base.n_sub,
        saturation=sat,
    )


#: name -> factory of the parameter set.
DRIVES: dict[str, Callable[[], DriveParameters]] = {
    "eull2020": eull2020,
    "andersson2018": andersson2018,
    "preindl2020": preindl2020,
    "preindl2020-saturated": preindl2020_saturated,
}


def drive_parameters(name: str) -> DriveParameters:
    """The named parameter set; unknown names raise :class:`ConfigError` listing the known ones."""
    factory = DRIVES.get(name)
    if factory is None:
        raise ConfigError(f"unknown drive parameter set {name!r}; known: {sorted(DRIVES)}")
    return factory()

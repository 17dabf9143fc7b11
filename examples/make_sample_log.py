"""Make the sample log of ``examples/``: a 2.2 kW salient IPMSM that is none of the paper drives.

Run from the repository root (``python examples/make_sample_log.py``); it writes

- ``examples/motor.toml``: the motor's nameplate (``n_p, R, L_d, L_q, psi_f``, SI), what
  ``mhe-drive estimate --motor`` reads;
- ``examples/sample_log.csv``: the recorded log (:mod:`mhe_drive.logs`) of a simulated run,
  *without* ``theta``/``omega`` columns (what a bench without a position sensor records);
- ``examples/sample_truth.csv``: the true angle and speed (``t, theta, omega``) of the same
  run, for ``mhe-drive estimate --truth``, which reports the errors against it.

The drive (chosen, a typical 400 V industrial servo): 3 pole pairs, rated 3000 rpm,
7 N m, 7 A peak; R = 1.9 ohm (about 6 % per unit of ``Z_b = psi_f omega_r / i_r``),
L_d = 12 mH, L_q = 26 mH (saliency 2.2), psi_f = 0.23 Wb; V_dc = 540 V, 8 kHz PWM and
sampling, dead time 2 us with a 1 V on-state drop, three current sensors with 0.5 % of
rated current noise and a 12-bit +-20 A ADC; inertia 4e-3 kg m^2. The profile: speed
control, turning at 0.4 pu (1200 rpm) from ``t = 0``, a step to 0.8 pu at 0.15 s, a load
step to 0.7 pu torque at 0.35 s; 0.5 s in all (4000 samples). The voltages are rounded
to 1 mV (a logger's resolution) to keep the file small.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mhe_drive.drive.parameters import (
    ControlParameters,
    InverterParameters,
    MechanicalParameters,
    MotorParameters,
    RatedValues,
    SensorParameters,
)
from mhe_drive.drive.profiles import Profile, Table, rpm_to_omega
from mhe_drive.drive.sets import andersson2018
from mhe_drive.simulate import simulate

HERE = Path(__file__).resolve().parent
SEED = 11
MOTOR = MotorParameters(n_p=3, R=1.9, L_d=12e-3, L_q=26e-3, psi_f=0.23)
RATED = RatedValues(speed_rpm=3000.0, torque=7.0, current=7.0)


def sample_drive():
    """The 2.2 kW IPMSM drive, built as a :func:`dataclasses.replace` of a paper set."""
    return dataclasses.replace(
        andersson2018(),
        name="sample-2.2kW",
        motor=MOTOR,
        mechanics=MechanicalParameters(J_m=4e-3, B=1e-3),
        inverter=InverterParameters(V_dc=540.0, T_sw=125e-6, T_i=2e-6, V_on=1.0, i_band=0.07),
        sensors=SensorParameters(noise_std=(0.035, 0.035, 0.035), adc_bits=12, adc_full_scale=20.0),
        control=ControlParameters(f_i=400.0, f_w=10.0, i_max=10.5, mtpa=True),
        rated=RATED,
        Ts=125e-6,
    )


def sample_profile() -> Profile:
    """Speed control: 0.4 pu from the start, 0.8 pu from 0.15 s, 0.7 pu load from 0.35 s."""
    w_r = rpm_to_omega(RATED.speed_rpm, MOTOR.n_p)
    return Profile(
        name="sample-speed-change",
        description="0.4 -> 0.8 pu speed step at 0.15 s, 0.7 pu load step at 0.35 s",
        drive="andersson2018",
        duration=0.5,
        mode="speed",
        speed_ref=Table.steps(0.4 * w_r, [(0.15, 0.8 * w_r)]),
        load=Table.steps(0.0, [(0.35, 0.7 * RATED.torque)]),
        omega0=0.4 * w_r,
        theta0=1.0,
    )


def write_motor(path: Path, motor: MotorParameters) -> None:
    lines = [
        "# Nameplate of the sample motor (SI): 2.2 kW IPMSM, 3000 rpm, 7 N m, 7 A peak",
        f"n_p = {motor.n_p}",
        f"R = {motor.R!r}",
        f"L_d = {motor.L_d!r}",
        f"L_q = {motor.L_q!r}",
        f"psi_f = {motor.psi_f!r}",
    ]
    path.write_text("\n".join(lines) + "\n")


def main() -> None:
    result = simulate(sample_drive(), sample_profile(), seed=SEED)
    write_motor(HERE / "motor.toml", MOTOR)
    no_encoder = np.full(result.t.size, np.nan)
    logged = dataclasses.replace(
        result, v_ab=np.round(result.v_ab, 3), theta_meas=no_encoder, omega_meas=no_encoder
    )
    logged.to_log(HERE / "sample_log.csv")
    with open(HERE / "sample_truth.csv", "w") as fh:
        fh.write("t,theta,omega\n")
        for t, th, om in zip(result.t, result.theta, result.omega, strict=True):
            fh.write(f"{t:.7g},{th:.6f},{om:.4f}\n")
    print(f"{result.t.size} samples, speed {result.omega.min():.0f}..{result.omega.max():.0f} rad/s")


if __name__ == "__main__":
    main()

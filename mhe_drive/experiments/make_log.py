"""``mhe-drive simulate``: one simulated run of a drive written as a recorded log.

The drive runs a profile on its own sensors (no estimator; :func:`mhe_drive.simulate.simulate`)
and the run is written in the log format of :mod:`mhe_drive.logs` (``SimulationResult.to_log``),
so that ``mhe-drive estimate`` can be tried on it. Optionally alongside: the true angle and
speed (``t, theta, omega``, the truth file ``mhe-drive estimate --truth`` reads) and the motor
file (``n_p, R, L_d, L_q, psi_f``, what ``--motor`` reads).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np

from mhe_drive.drive.parameters import InverterParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, available_profiles, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import ConfigError
from mhe_drive.simulate import simulate
from mhe_drive.simulation_result import SimulationResult

LOG_SUFFIXES = (".csv", ".npz")


def default_profile(drive: str) -> Profile:
    """The first profile written for ``drive`` (what ``mhe-drive bench`` runs too)."""
    names = [p for p in available_profiles() if get_profile(p).drive == drive]
    if not names:
        raise ConfigError(f"--drive {drive!r}: no profile is written for it; give --profile")
    return get_profile(names[0])


def check_suffix(option: str, path: str | Path) -> None:
    """A log or truth file is ``.csv`` or ``.npz`` (checked before anything runs)."""
    suffix = Path(path).suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise ConfigError(f"{option} {str(path)!r}: suffix must be .csv or .npz, got {suffix!r}")


def simulate_log(
    drive: str,
    profile: str | None = None,
    *,
    duration: float | None = None,
    seed: int = 0,
    encoder: bool = True,
) -> SimulationResult:
    """Run ``profile`` (default: the drive's first) on the named drive set, sensor-fed.

    Parameters
    ----------
    drive : str
        A named drive parameter set (:func:`mhe_drive.drive.sets.drive_parameters`).
    profile : str, optional
        A named profile (:func:`mhe_drive.drive.profiles.get_profile`).
    duration : float, optional
        Run length [s]; default: the profile's.
    seed : int
        Sensor-noise seed.
    encoder : bool
        Keep the encoder's ``theta``/``omega`` in the log; without it the log holds what a
        bench without a position sensor records.
    """
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration {duration!r}: must be a time > 0 [s]")
    params = drive_parameters(drive)
    prof = default_profile(drive) if profile is None else get_profile(profile)
    result = simulate(params, prof, duration=duration, seed=seed)
    if encoder:
        return result
    no_encoder = np.full(result.t.size, np.nan)
    return dataclasses.replace(result, theta_meas=no_encoder, omega_meas=no_encoder)


def write_truth(path: str | Path, result: SimulationResult) -> None:
    """The true electrical angle [rad] and speed [rad/s] per sample: ``t, theta, omega``
    (CSV with a header row, or NPZ, by the suffix; :func:`mhe_drive.logs.read_truth` reads it)."""
    path = Path(path)
    cols = {"t": result.t, "theta": result.theta, "omega": result.omega}
    if path.suffix.lower() == ".npz":
        np.savez(path, **cols)  # type: ignore[arg-type]
        return
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(list(cols))
        writer.writerows([[repr(float(v)) for v in row] for row in np.column_stack(list(cols.values()))])


def write_motor(path: str | Path, motor: MotorParameters, inverter: InverterParameters | None = None) -> None:
    """The motor file ``mhe-drive estimate --motor`` reads (TOML, SI units), with the
    inverter's data as its ``[inverter]`` table when given."""
    values = {"n_p": int(motor.n_p), "R": motor.R, "L_d": motor.L_d, "L_q": motor.L_q, "psi_f": motor.psi_f}
    lines = [f"{name} = {value if name == 'n_p' else float(value)!r}" for name, value in values.items()]
    if inverter is not None:
        lines += [
            "",
            "# the inverter (SI): dc link V, carrier frequency Hz, interlock time s, on-state drop V",
            "[inverter]",
            f"V_dc = {float(inverter.V_dc)!r}",
            f"f_sw = {1.0 / inverter.T_sw!r}",
            f"dead_time = {float(inverter.T_i)!r}",
            f"V_on = {float(inverter.V_on)!r}",
        ]
    Path(path).write_text("# motor parameters (SI): pole pairs, ohm, H, H, Wb\n" + "\n".join(lines) + "\n")

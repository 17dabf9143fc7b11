"""Recorded logs for the export tests: each drive set's profiles and members of the
generalization family, simulated sensor-fed, written in the log format and read back, so the
exported C and the Python estimator see a bench's log, sample for sample."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from mhe_drive.drive.family import family_profile, motor_family, scaled_drive
from mhe_drive.drive.parameters import DriveParameters, MotorParameters
from mhe_drive.drive.profiles import Profile, get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.export.harness import Inputs, compiler
from mhe_drive.logs import measurements, read_log
from mhe_drive.simulate import simulate

#: one profile per drive set (the hardest each has: a reversal, a speed step, a speed run)
DRIVE_PROFILES = ("andersson2018-reversal", "eull2020-speed-step", "preindl2020-speed")
#: family members (every fourth a surface motor) and their profile
FAMILY = ((0, "reversal"), (1, "torque_step"), (2, "speed_step"), (5, "reversal"))


@dataclass(frozen=True)
class RecordedRun:
    """A log as the exported code reads it, with the nameplate and sample period."""

    label: str
    motor: MotorParameters
    Ts: float
    inputs: Inputs


def _record(
    label: str, drive: DriveParameters, profile: Profile, folder: Path, duration: float
) -> RecordedRun:
    result = simulate(drive, profile, duration=min(duration, profile.duration), seed=1)
    path = folder / f"{label}.npz"
    result.to_log(path)
    log = read_log(path)
    return RecordedRun(label, drive.motor, log.Ts, Inputs.of(measurements(log)))


@pytest.fixture(scope="session")
def c_compiler() -> str:
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler (cc, gcc or clang): the exported C cannot be built")
    return cc


@pytest.fixture(scope="session")
def recorded_runs(tmp_path_factory: pytest.TempPathFactory) -> list[RecordedRun]:
    """0.4 s of each drive set's profile and 0.25 s of four family members."""
    folder = tmp_path_factory.mktemp("logs")
    runs = []
    for name in DRIVE_PROFILES:
        profile = get_profile(name)
        runs.append(_record(name, drive_parameters(profile.drive), profile, folder, 0.4))
    members = motor_family(max(k for k, _ in FAMILY) + 1)
    for k, prof in FAMILY:
        m = members[k]
        runs.append(_record(f"family{k}-{prof}", scaled_drive(m), family_profile(m, prof), folder, 0.25))
    return runs

"""The recorded-log format: exact round trip through the Measurement generator, and validation."""

from __future__ import annotations

import numpy as np
import pytest

from mhe_drive.drive.profiles import get_profile
from mhe_drive.drive.sets import drive_parameters
from mhe_drive.errors import LogFormatError
from mhe_drive.estimators.base import Estimate, Measurement
from mhe_drive.logs import measurements, read_log, write_log
from mhe_drive.simulate import simulate


class Recorder:
    provides: frozenset[str] = frozenset()

    def __init__(self) -> None:
        self.seen: list[Measurement] = []

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        self.seen = []

    def step(self, meas: Measurement) -> Estimate:
        self.seen.append(meas)
        return Estimate()


def _same(a: Measurement, b: Measurement) -> bool:
    return (
        a.k == b.k
        and a.t == b.t
        and a.Ts == b.Ts
        and np.array_equal(a.i_abc, b.i_abc, equal_nan=True)
        and np.array_equal(a.v_ab_prev, b.v_ab_prev)
        and np.array_equal(a.v_ab, b.v_ab)
        and np.array_equal(a.theta, b.theta, equal_nan=True)
        and np.array_equal(a.omega, b.omega, equal_nan=True)
    )


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@pytest.mark.parametrize("name", ["preindl2020", "andersson2018"])
def test_round_trip_gives_the_same_measurements(tmp_path, suffix: str, name: str) -> None:
    from dataclasses import replace

    drive = drive_parameters(name)
    if name == "andersson2018":  # two current sensors: a missing column
        drive = replace(drive, sensors=replace(drive.sensors, phases=(0, 1)))
        prof = get_profile("andersson2018-torque-step")
    else:
        prof = get_profile("preindl2020-speed")
    rec = Recorder()
    r = simulate(drive, prof, duration=0.02, estimator=rec, seed=9)
    path = tmp_path / f"run{suffix}"
    r.to_log(path)
    log = read_log(path)
    replayed = list(measurements(log))
    assert len(replayed) == len(rec.seen)
    assert all(_same(a, b) for a, b in zip(rec.seen, replayed))
    assert log.sensed == drive.sensors.phases


def _cols(n: int = 5) -> dict[str, np.ndarray]:
    t = np.arange(n) * 1e-4
    return {"t": t, "v_alpha": np.ones(n), "v_beta": np.zeros(n), "i_a": np.ones(n)}


def _write_csv(path, cols: dict[str, np.ndarray]) -> None:
    names = list(cols)
    rows = np.column_stack([cols[c] for c in names])
    path.write_text(
        ",".join(names) + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in rows) + "\n"
    )


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda c: c.pop("t"), "'t'"),
        (lambda c: c.pop("v_beta"), "'v_beta'"),
        (lambda c: c.pop("i_a"), "no current column"),
        (lambda c: c["t"].__setitem__(3, 3.5e-4), "row 3"),
        (lambda c: c["i_a"].__setitem__(2, np.nan), "'i_a'.*row 2"),
        (lambda c: c.__setitem__("i_x", np.ones(5)), "unknown column"),
    ],
)
@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_invalid_logs_raise_naming_the_column_or_row(tmp_path, edit, match: str, suffix: str) -> None:
    cols = _cols()
    edit(cols)
    path = tmp_path / f"bad{suffix}"
    if suffix == ".csv":
        _write_csv(path, cols)
    else:
        np.savez(path, **cols)
    with pytest.raises(LogFormatError, match=match):
        read_log(path)


def test_write_log_leaves_out_unsensed_phases(tmp_path) -> None:
    n = 4
    i_abc = np.column_stack((np.arange(n, dtype=float), np.full(n, np.nan), -np.arange(n, dtype=float)))
    write_log(tmp_path / "x.csv", t=np.arange(n) * 5e-5, v_ab=np.zeros((n, 2)), i_abc=i_abc)
    header = (tmp_path / "x.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "v_alpha", "v_beta", "i_a", "i_c"]
    log = read_log(tmp_path / "x.csv")
    assert log.sensed == (0, 2) and log.Ts == 5e-5 and log.theta is None
    m = list(measurements(log))
    assert np.isnan(m[1].i_abc[1]) and m[1].i_abc[2] == -1.0


def test_read_truth_checks_rows_and_times(tmp_path) -> None:
    from mhe_drive.logs import read_truth

    t = np.arange(4) * 1e-4
    good = tmp_path / "truth.csv"
    good.write_text("t,theta,omega\n" + "".join(f"{float(v)!r},{0.1 * k},5.0\n" for k, v in enumerate(t)))
    theta, omega = read_truth(good, t)
    np.testing.assert_allclose(theta, [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(omega, 5.0)
    with pytest.raises(LogFormatError, match="4 rows, the log has 5"):
        read_truth(good, np.arange(5) * 1e-4)
    with pytest.raises(LogFormatError, match=r"t\[1\] = 0.0001 differs"):
        read_truth(good, np.arange(4) * 2e-4)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,theta\n0,0\n0.0001,0\n")
    with pytest.raises(LogFormatError, match="'omega' is missing"):
        read_truth(bad, t[:2])

"""A user's bad log or motor file ends `estimate` with exit code 2 and one line naming the file.

Each case below was a traceback (or a silently wrong read) before the readers checked it; the
fuzz tests then throw random bytes, columns and values at the log reader and the motor reader,
through the command line, and count tracebacks.
"""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhe_drive.cli import main
from mhe_drive.errors import LogFormatError
from mhe_drive.logs import read_log

ROOT = Path(__file__).resolve().parents[2]
MOTOR = ROOT / "examples" / "motor.toml"
MOTOR_TEXT = MOTOR.read_text()
N_ROWS = 40
TS = 1.25e-4


def _columns(n: int = N_ROWS) -> dict[str, np.ndarray]:
    """A valid three-phase log's columns: a slow rotating current, zero voltage."""
    t = np.arange(n) * TS
    phase = 2 * np.pi * 50 * t
    return {
        "t": t,
        "v_alpha": np.zeros(n),
        "v_beta": np.zeros(n),
        "i_a": np.cos(phase),
        "i_b": np.cos(phase - 2 * np.pi / 3),
        "i_c": np.cos(phase + 2 * np.pi / 3),
    }


def _csv_text(cols: dict[str, np.ndarray]) -> str:
    names = list(cols)
    rows = [",".join(names)] + [
        ",".join(repr(float(cols[c][k])) for c in names) for k in range(len(cols["t"]))
    ]
    return "\n".join(rows) + "\n"


def _npz_bytes(cols: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **cols)  # type: ignore[arg-type]
    return buf.getvalue()


def _estimate(
    capsys: pytest.CaptureFixture[str], log: Path, motor: Path, out: Path, estimator: str = "af-observer"
):
    code = main(["estimate", str(log), "--motor", str(motor), "--estimator", estimator, "--out", str(out)])
    _, err = capsys.readouterr()
    return code, err


def _assert_one_line(code: int, err: str, name: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mhe-drive estimate: error: "), err
    assert name in lines[0], err


def _bad_logs(tmp: Path) -> dict[str, Path]:
    """File name -> a log file a user could hand over by mistake."""
    good = _columns()
    files: dict[str, bytes] = {
        "binary.csv": bytes(range(256)) * 4,
        "latin1.csv": "t,v_alpha,v_beta,i_a\n0,0,0,1\n1e-4,0,0,caf\xe9\n".encode("latin-1"),
        "nul.csv": b"t,v_alpha,v_beta,i_a\n0,0\x00,0,1\n",
        "empty.npz": b"",
        "corrupt.npz": b"PK\x03\x04" + b"\x00" * 60,
        "string.npz": _npz_bytes({**good, "i_a": np.array(["x"] * N_ROWS)}),
        "complex.npz": _npz_bytes({**good, "v_alpha": good["v_alpha"] + 1j}),
        "twod.npz": _npz_bytes({**good, "v_alpha": np.zeros((N_ROWS // 2, 2))}),
    }
    paths = {}
    for name, data in files.items():
        (tmp / name).write_bytes(data)
        paths[name] = tmp / name
    npy = tmp / "array.npy"
    np.save(npy, np.zeros(N_ROWS))
    paths["renamed.npz"] = npy.rename(tmp / "renamed.npz")
    (tmp / "folder.csv").mkdir()
    paths["folder.csv"] = tmp / "folder.csv"
    return paths


BAD_LOGS = [
    "binary.csv",
    "latin1.csv",
    "nul.csv",
    "empty.npz",
    "corrupt.npz",
    "string.npz",
    "complex.npz",
    "twod.npz",
    "renamed.npz",
    "folder.csv",
]


@pytest.mark.parametrize("name", BAD_LOGS)
def test_a_bad_log_is_exit_2_and_one_line(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _bad_logs(tmp_path)[name]
    code, err = _estimate(capsys, path, MOTOR, tmp_path / "est.csv")
    _assert_one_line(code, err, name)
    assert not (tmp_path / "est.csv").exists()


def test_complex_and_2d_columns_are_refused_not_truncated(tmp_path: Path) -> None:
    paths = _bad_logs(tmp_path)
    with pytest.raises(LogFormatError, match="'v_alpha' is complex"):
        read_log(paths["complex.npz"])
    with pytest.raises(LogFormatError, match=r"'v_alpha' has shape \(20, 2\)"):
        read_log(paths["twod.npz"])


def test_a_byte_order_mark_is_not_part_of_the_first_column_name(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + _csv_text(_columns()).encode())
    log = read_log(path)
    np.testing.assert_array_equal(log.t, _columns()["t"])
    assert log.Ts == TS


@pytest.mark.parametrize(
    ("key", "value"), [("psi_f", "1e300"), ("L_d", "1e-300"), ("n_p", "100000"), ("R", "1e9")]
)
def test_a_motor_value_no_machine_has_is_exit_2_naming_it(
    key: str, value: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "log.csv"
    log.write_text(_csv_text(_columns()))
    motor = tmp_path / "motor.toml"
    lines = [f"{key} = {value}" if line.startswith(f"{key} =") else line for line in MOTOR_TEXT.splitlines()]
    motor.write_text("\n".join(lines) + "\n")
    code, err = _estimate(capsys, log, motor, tmp_path / "est.csv", estimator="mhe")
    _assert_one_line(code, err, "motor.toml")
    assert f"{key} = " in err and "SI" in err


# -- fuzz ----------------------------------------------------------------------------------

FIELDS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.text(max_size=4),
    st.sampled_from(["", "nan", "inf", "-inf", "1e400", "0x10", "1,2", '"3"', "\x00", "\ufeff"]),
)
NAMES = st.sampled_from(["t", "v_alpha", "v_beta", "i_a", "i_b", "i_c", "theta", "omega", "x", "", "T", "t "])


@st.composite
def csv_logs(draw: st.DrawFn) -> bytes:
    """A valid CSV log with a few things broken: fields, names, rows, encoding, bytes."""
    cols = _columns(draw(st.integers(0, 6)))
    if draw(st.booleans()):
        cols.pop(draw(st.sampled_from(sorted(cols))))
    names = [draw(NAMES) if draw(st.integers(0, 9)) == 0 else name for name in cols]
    rows = [[repr(float(cols[c][k])) for c in cols] for k in range(len(cols["t"]) if "t" in cols else 0)]
    for _ in range(draw(st.integers(0, 3))):
        if rows:
            row = rows[draw(st.integers(0, len(rows) - 1))]
            if row and draw(st.booleans()):
                row[draw(st.integers(0, len(row) - 1))] = draw(FIELDS)
            elif draw(st.booleans()):
                row.append(draw(FIELDS))
            else:
                row.clear()
    text = "\n".join(",".join(line) for line in [names, *rows]) + "\n"
    data = text.encode(draw(st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1"])), errors="replace")
    if draw(st.integers(0, 4)) == 0:
        data = draw(st.binary(max_size=200))
    return data


@st.composite
def npz_logs(draw: st.DrawFn) -> bytes:
    """A valid NPZ log with a column of another kind, shape or length; or damaged bytes."""
    cols: dict[str, np.ndarray] = dict(_columns(draw(st.integers(0, 6))))
    n = len(cols["t"])
    name = draw(st.sampled_from(sorted(cols) + ["x", "theta"]))
    cols[name] = draw(
        st.sampled_from(
            [
                np.zeros(n),
                np.full(n, np.nan),
                np.full(n, 1e308),
                np.zeros(n + 1),
                np.zeros((n, 2)),
                np.zeros(n, dtype=complex),
                np.array(["a"] * n),
                np.zeros(n, dtype=bool),
                np.arange(n, dtype=np.int64),
                np.zeros(0),
            ]
        )
    )
    data = _npz_bytes(cols)
    cut = draw(st.sampled_from([None, 0, 10, len(data) // 2, len(data) - 1]))
    return data if cut is None else data[:cut]


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(csv_logs(), npz_logs()), suffix=st.sampled_from([".csv", ".npz"]))
def test_fuzzed_logs_run_or_exit_2_with_one_line(
    data: bytes, suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / f"fuzz{suffix}"
    log.write_bytes(data)
    code, err = _estimate(capsys, log, MOTOR, tmp_path / "est.csv")
    assert "Traceback" not in err
    if code == 2:  # a log that reads but an estimator refuses (e.g. Ts = 1 s) need not name the file
        _assert_one_line(code, err, "fuzz" if "fuzz" in err else "")
    else:
        assert code == 0, err


MOTOR_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(lambda v: "nan" if math.isnan(v) else repr(v)),
    st.integers(-(10**20), 10**20).map(str),
    st.sampled_from(['"3"', "true", "[1]", "{}", "1e-12", "1e12", "0", "-1", "1000", "1e-9"]),
)
MOTOR_KEYS = st.sampled_from(["n_p", "R", "L_d", "L_q", "psi_f", "J", "r", ""])


@st.composite
def motor_files(draw: st.DrawFn) -> bytes:
    """The sample motor file with keys set, dropped or added; or other bytes."""
    values = dict(line.split(" = ") for line in MOTOR_TEXT.splitlines() if " = " in line)
    for _ in range(draw(st.integers(1, 3))):
        key = draw(MOTOR_KEYS)
        if draw(st.integers(0, 3)) == 0:
            values.pop(key, None)
        else:
            values[key] = draw(MOTOR_VALUES)
    text = "\n".join(f"{k} = {v}" if k else f"= {v}" for k, v in values.items()) + "\n"
    return draw(st.binary(max_size=80)) if draw(st.integers(0, 9)) == 0 else text.encode()


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "log.csv"
    path.write_text(_csv_text(_columns()))
    return path


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=motor_files(), estimator=st.sampled_from(["mhe", "af-observer", "direct"]))
def test_fuzzed_motor_files_run_or_exit_2_with_one_line(
    data: bytes, estimator: str, small_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    motor = tmp_path / "fuzz_motor.toml"
    motor.write_bytes(data)
    code, err = _estimate(capsys, small_log, motor, tmp_path / "est.csv", estimator=estimator)
    assert "Traceback" not in err
    if code == 2:  # an estimator's own refusal (e.g. mhe with R = 0 and no noise levels) need not name it
        _assert_one_line(code, err, "fuzz_motor.toml" if "fuzz_motor.toml" in err else "")
    else:
        assert code == 0, err


def test_the_fuzz_generators_make_valid_logs_too() -> None:
    """The fuzz is worth something only if some of its logs are valid ones (checked directly)."""
    assert read_log_bytes(_csv_text(_columns()).encode(), ".csv").Ts == TS
    assert read_log_bytes(_npz_bytes(_columns()), ".npz").Ts == TS
    with pytest.raises(LogFormatError):
        read_log_bytes(_npz_bytes(_columns())[:-1], ".npz")
    assert zipfile.is_zipfile(io.BytesIO(_npz_bytes(_columns())))


def read_log_bytes(data: bytes, suffix: str):
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"log{suffix}"
        path.write_bytes(data)
        return read_log(path)

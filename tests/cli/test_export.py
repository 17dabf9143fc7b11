"""``mhe-drive export``: the two files written from a motor file, the compensation its
``[inverter]`` table gives stated as derived, and every user mistake one line with exit code 2."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from mhe_drive.cli import main
from mhe_drive.export.harness import CFLAGS, compiler

MOTOR = "n_p = 3\nR = 1.9\nL_d = 0.012\nL_q = 0.026\npsi_f = 0.23\n"
INVERTER = "[inverter]\nV_dc = 540.0\nf_sw = 8000\ndead_time = 2e-6\nV_on = 1.5\n"


def _motor(tmp_path: Path, text: str = MOTOR + INVERTER) -> str:
    path = tmp_path / "motor.toml"
    path.write_text(text)
    return str(path)


def test_export_writes_a_header_and_a_source_that_compile(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "lib"
    args = ["export", "--estimator", "af-observer", "--motor", _motor(tmp_path), "--Ts", "1.25e-4"]
    assert main([*args, "--set", "comp_bandwidth=3.0", "--out", str(out)]) == 0
    header, source = out / "mhed_af_observer.h", out / "mhed_af_observer.c"
    assert header.is_file() and source.is_file()
    text = source.read_text()
    # dv = 2e-6 * 8000 * 540 + 1.5 = 10.14 V, derived from the table (not given, not a default)
    assert "inverter_dv = 10.14: the motor file's [inverter]" in text
    assert "comp_bandwidth = 3.0 (given)" in text
    assert "static const double AF_TS = 0.000125;" in text
    assert str(out) in capsys.readouterr().out
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler to build the exported files")
    obj = tmp_path / "lib.o"
    proc = subprocess.run([cc, *CFLAGS, "-c", str(source), "-o", str(obj)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--estimator", "linear-observer"], "exported are"),
        (["--estimator", "af-observer", "--Ts", "-1"], "--Ts -1.0: must be a sample period > 0"),
        (["--estimator", "af-observer", "--precision", "half"], "--precision 'half'"),
        (["--estimator", "af-observer", "--set", "bogus=1"], "unknown option 'bogus'"),
        (
            ["--estimator", "af-observer", "--set", "pll_bandwidth=1e6"],
            "bandwidth = 1000000.0 Hz is too high",
        ),
    ],
)
def test_user_mistakes_are_one_line(tmp_path: Path, capsys, extra, message) -> None:  # type: ignore[no-untyped-def]
    argv = ["export", "--motor", _motor(tmp_path), "--Ts", "1e-4", "--out", str(tmp_path / "lib")]
    # a later --Ts replaces the first one
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "lib").exists()


def test_existing_files_are_kept_without_force(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    argv = ["export", "--estimator", "af-observer", "--motor", _motor(tmp_path), "--Ts", "1e-4"]
    out = tmp_path / "lib"
    assert main([*argv, "--out", str(out)]) == 0
    (out / "mhed_af_observer.c").write_text("edited by hand")
    assert main([*argv, "--out", str(out)]) == 2
    assert "give --force" in capsys.readouterr().err
    assert (out / "mhed_af_observer.c").read_text() == "edited by hand"
    assert main([*argv, "--out", str(out), "--force"]) == 0
    assert (out / "mhed_af_observer.c").read_text() != "edited by hand"

"""A results folder whose config.json, metadata.json or a series file is damaged or missing:
`report` and `run --resume` end with exit code 2 and one line naming the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from mhe_drive.cli import main
from mhe_drive.errors import ConfigError
from mhe_drive.experiments.config import parse_experiment
from mhe_drive.experiments.results import ResultsDir
from mhe_drive.experiments.runner import run_experiment
from tests.experiments.test_folder import TEXT, _register


@pytest.fixture
def folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    _register(monkeypatch)
    results, _ = run_experiment(parse_experiment(TEXT), tmp_path / "run", progress=False)
    return results.path


DAMAGE = {
    "config-not-json": ("config.json", b'{"config": {'),
    "config-not-an-object": ("config.json", b"[1, 2]"),
    "config-no-cases": ("config.json", b'{"config": {}}'),
    "metadata-not-utf8": ("metadata.json", b"\xff\xfe\x00"),
    "metadata-missing": ("metadata.json", None),
}


@pytest.mark.parametrize("case", list(DAMAGE))
@pytest.mark.parametrize("command", ["report", "resume"])
def test_a_damaged_folder_file_is_exit_2_and_one_line(
    case: str, command: str, folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name, data = DAMAGE[case]
    if data is None:
        (folder / name).unlink()
    else:
        (folder / name).write_bytes(data)
    capsys.readouterr()
    argv = (
        ["report", str(folder)] if command == "report" else ["run", "--resume", str(folder), "--no-progress"]
    )
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in "".join(err)
    # report: the one line; resume: its resume summary may come first, the error is the last line
    assert len(err) == 1 if command == "report" else len(err) <= 2, err
    assert name in err[-1] and err[-1].startswith(f"mhe-drive {argv[0]}: error: "), err


def test_a_damaged_series_file_names_itself(folder: Path) -> None:
    results = ResultsDir(folder)
    key = results.stored_cases()[0]["key"]
    path = results.series_file(key, 0)
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(b"PK\x03\x04 not an archive")
    with pytest.raises(ConfigError, match=r"series file .*is damaged"):
        results.load_series(key, 0)
    path.unlink()
    assert results.load_series(key, 0) is None  # a missing series is no error: none was saved

"""What an install carries: every package, the experiment files, py.typed, the licence."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
TYPED = ("mhe_drive", "formulations", "solvers")
DATA_PACKAGE = "mhe_drive.experiments.files"


def source_packages() -> set[str]:
    """Every package of the three layers in the source tree (a folder with ``__init__.py``)."""
    return {
        ".".join(init.parent.relative_to(ROOT).parts)
        for top in TYPED
        for init in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in init.parts
    }


def test_the_listed_packages_are_every_package_and_the_experiment_files() -> None:
    assert set(SETUPTOOLS["packages"]) == source_packages() | {DATA_PACKAGE}
    assert SETUPTOOLS["package-dir"] == {DATA_PACKAGE: "experiments"}
    assert SETUPTOOLS["package-data"][DATA_PACKAGE] == ["*.toml"]


def data_files() -> list[Path]:
    """Every file of the three layers' packages that is not Python source (the tracked ones:
    caches and build products are not shipped)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", *TYPED], cwd=ROOT, check=True, capture_output=True, text=True
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("the tracked files are read with git: not a git checkout")
    return [ROOT / name for name in listed if not name.endswith(".py")]


def test_every_data_file_of_the_packages_is_listed_as_package_data() -> None:
    """A file a package reads at run time (the export's C fragments, the typing markers)
    reaches a wheel only through ``package-data``; one missing there works from a checkout
    and fails after ``pip install``."""
    for path in data_files():
        package = ".".join(path.parent.relative_to(ROOT).parts)
        while package not in SETUPTOOLS["packages"]:
            assert package, f"{path.relative_to(ROOT)} is in no listed package"
            package = package.rpartition(".")[0]
        base = ROOT.joinpath(*package.split("."))
        patterns = SETUPTOOLS["package-data"].get(package, [])
        name = path.relative_to(ROOT)
        assert any(path.relative_to(base).match(p) for p in patterns), f"{name} not in package-data"


def test_the_three_packages_are_typed_and_ship_the_marker() -> None:
    for name in TYPED:
        assert (ROOT / name / "py.typed").is_file()
        assert "py.typed" in SETUPTOOLS["package-data"][name]


def test_licence_and_changelog() -> None:
    assert PYPROJECT["project"]["license"] == {"text": "MIT"}
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert f"## {PYPROJECT['project']['version']}" in changelog


@pytest.mark.slow
def test_the_wheel_holds_the_experiment_files_and_markers(tmp_path: Path) -> None:
    # built from a copy without the checkout's build products: setuptools' build/ folder
    # would hand the wheel files that the configuration no longer lists
    source = tmp_path / "source"
    skip = shutil.ignore_patterns("build", "*.egg-info", ".*", "__pycache__", "results", "site")
    shutil.copytree(ROOT, source, ignore=skip)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(source), "-w", str(tmp_path), "--no-deps", "-q"],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("mhe_drive-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in sorted((ROOT / "experiments").glob("*.toml")):
        assert f"mhe_drive/experiments/files/{path.name}" in names
    for name in TYPED:
        assert f"{name}/py.typed" in names
    for path in data_files():
        assert path.relative_to(ROOT).as_posix() in names
    assert any(n.endswith("licenses/LICENSE") or n.endswith("/LICENSE") for n in names)

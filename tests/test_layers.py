"""The three layers import downward only: mhe_drive -> formulations -> solvers."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# package -> the top-level project packages it must not import
FORBIDDEN = {
    "solvers": {"formulations", "mhe_drive"},
    "formulations": {"mhe_drive"},
}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_down(package: str) -> None:
    offending = {
        str(path.relative_to(ROOT)): sorted(imported_top_levels(path) & FORBIDDEN[package])
        for path in (ROOT / package).rglob("*.py")
    }
    offending = {k: v for k, v in offending.items() if v}
    assert not offending, f"upward imports: {offending}"


def test_checker_sees_an_upward_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("from mhe_drive.drive import parameters\nimport formulations.mhe\n")
    assert imported_top_levels(bad) == {"mhe_drive", "formulations"}


def test_plant_does_not_import_estimators() -> None:
    drive = ROOT / "mhe_drive" / "drive"
    for path in drive.rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith("mhe_drive.estimators.") or node.module == (
                    "mhe_drive.estimators.base"
                ), f"{path.name} imports {node.module}"

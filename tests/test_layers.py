"""Imports point down only.

The three top-level layers: ``mhe_drive -> formulations -> solvers``. Inside ``mhe_drive``:
``papers -> experiments -> estimators / drive (with simulate, logs) -> signals, errors``;
``cli`` (with its ``commands``) may import anything. Every import statement counts, at module level
or inside a function. The only way up is by name: ``experiments.cases.KIND_MODULES`` names the paper
packages as data, imported when a kind is looked up, which is no import statement.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("mhe_drive", "formulations", "solvers")
ABOVE_DRIVE = ("mhe_drive.experiments", "mhe_drive.papers", "mhe_drive.cli", "mhe_drive.commands")

#: package or module -> the modules (with everything below them) it must not import
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "solvers": ("formulations", "mhe_drive"),
    "formulations": ("mhe_drive",),
    "mhe_drive.signals": PROJECT,
    "mhe_drive.errors": PROJECT,
    "mhe_drive.drive": (*ABOVE_DRIVE, "mhe_drive.estimators"),
    "mhe_drive.estimators": ABOVE_DRIVE,
    "mhe_drive.simulate": ABOVE_DRIVE,
    "mhe_drive.simulation_result": ABOVE_DRIVE,
    "mhe_drive.logs": ABOVE_DRIVE,
    "mhe_drive.experiments": ("mhe_drive.papers", "mhe_drive.cli", "mhe_drive.commands"),
    "mhe_drive.papers": ("mhe_drive.cli", "mhe_drive.commands"),
}
#: imports allowed although a rule above forbids them: the plant knows estimators only
#: through their protocol
ALLOWED: dict[str, tuple[str, ...]] = {"mhe_drive.drive": ("mhe_drive.estimators.base",)}


def module_name(path: Path) -> str:
    """``ROOT/mhe_drive/drive/plant.py`` -> ``mhe_drive.drive.plant`` (a package: its name)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.is_dir() or path.with_suffix(".py").is_file()


def imported_modules(path: Path, name: str | None = None) -> set[str]:
    """Every module a file imports, by full name: ``from a.b import c`` gives ``a.b``, and
    ``a.b.c`` when that is a module of the project; relative imports are resolved against the
    file's package (``name``: the file's module name, from its path by default)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    name = module_name(path) if name is None else name
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(m for alias in node.names if _is_module(m := f"{base}.{alias.name}"))
    return out


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def violations(path: Path, rule: str, name: str | None = None) -> list[str]:
    """The imports of ``path`` that the rule of package ``rule`` forbids (a package above an
    allowed module is allowed: importing the module imports it)."""
    allowed = ALLOWED.get(rule, ())
    return sorted(
        module
        for module in imported_modules(path, name)
        if any(_within(module, bad) for bad in FORBIDDEN[rule])
        and not any(_within(module, ok) or _within(ok, module) for ok in allowed)
    )


def _files(rule: str) -> list[Path]:
    path = ROOT.joinpath(*rule.split("."))
    return sorted(path.rglob("*.py")) if path.is_dir() else [path.with_suffix(".py")]


@pytest.mark.parametrize("rule", sorted(FORBIDDEN))
def test_imports_point_down(rule: str) -> None:
    files = _files(rule)
    assert files and all(f.is_file() for f in files), f"nothing to check for {rule}"
    offending = {str(f.relative_to(ROOT)): bad for f in files if (bad := violations(f, rule))}
    assert not offending, f"upward imports: {offending}"


UPWARD = [
    ("mhe_drive.drive", "from mhe_drive.estimators import base, mhe\n", ["mhe_drive.estimators.mhe"]),
    ("mhe_drive.drive", "from mhe_drive.estimators.base import Estimator\n", []),
    ("mhe_drive.drive", "from ..estimators.registry import ESTIMATORS\n", ["mhe_drive.estimators.registry"]),
    ("mhe_drive.drive", "from . import kernels\nfrom ..simulate import simulate\n", []),
    ("mhe_drive.experiments", "def f():\n    import mhe_drive.papers.p001\n", ["mhe_drive.papers.p001"]),
    ("mhe_drive.experiments", "from mhe_drive import papers\n", ["mhe_drive.papers"]),
    ("mhe_drive.estimators", "from mhe_drive.experiments import simulation\n", [
        "mhe_drive.experiments", "mhe_drive.experiments.simulation"]),
    ("mhe_drive.estimators", "import mhe_drive.cli\n", ["mhe_drive.cli"]),
    ("mhe_drive.papers", "from mhe_drive.cli import main\n", ["mhe_drive.cli"]),
    ("mhe_drive.signals", "from mhe_drive.errors import ConfigError\n", ["mhe_drive.errors"]),
    ("formulations", "import solvers\nfrom mhe_drive.drive import parameters\n", [
        "mhe_drive.drive", "mhe_drive.drive.parameters"]),
    ("solvers", "import formulations.mhe\n", ["formulations.mhe"]),
]  # fmt: skip


@pytest.mark.parametrize(("rule", "source", "expected"), UPWARD)
def test_checker_sees_an_upward_import(tmp_path: Path, rule: str, source: str, expected: list[str]) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text(source)
    assert violations(bad, rule, name=f"{rule}.bad") == expected

"""Where the experiment files are: the ones installed with the package, found from any directory.

The files of the repository's ``experiments/`` folder are installed as the data package
``mhe_drive.experiments.files`` (``pyproject.toml``); in a source checkout (an editable
install, or the tree on ``PYTHONPATH``) they are read from ``experiments/`` next to the
package. :func:`resolve_experiment` turns what a user types after ``mhe-drive run`` into a
file: a path that exists is taken as given; otherwise a bare name (``quickstart``,
``quickstart.toml``) or ``experiments/NAME.toml`` names an installed file.
"""

from __future__ import annotations

from pathlib import Path

from mhe_drive.errors import ConfigError

_PACKAGE = Path(__file__).resolve().parent


def experiments_dir() -> Path | None:
    """The folder of the installed experiment files (None when neither location exists)."""
    for folder in (_PACKAGE / "files", _PACKAGE.parents[1] / "experiments"):
        if folder.is_dir():
            return folder
    return None


def experiment_files() -> list[Path]:
    """The installed experiment files (TOML), sorted by name."""
    folder = experiments_dir()
    return sorted(folder.glob("*.toml")) if folder is not None else []


def resolve_experiment(spec: str | Path) -> Path:
    """The experiment file ``spec`` names.

    Parameters
    ----------
    spec : str or Path
        A path to a TOML file (taken as given when it exists), or the name of an installed
        experiment with or without ``.toml`` and with or without a leading ``experiments/``.

    Returns
    -------
    Path
        The file to load; a path that names no file is returned as given (its loader
        reports it).

    Raises
    ------
    ConfigError
        A bare name (no suffix, no folder) that is neither a file nor an installed
        experiment; the message lists the installed names.
    """
    path = Path(spec)
    if path.exists():
        return path
    parts = path.parts
    if len(parts) == 1 or (len(parts) == 2 and parts[0] == "experiments"):
        name = path.name if path.suffix == ".toml" else f"{path.name}.toml"
        for candidate in experiment_files():
            if candidate.name == name:
                return candidate
    if len(parts) != 1 or path.suffix:
        return path  # a path: the loader says it cannot be read
    names = [p.stem for p in experiment_files()]
    shown = ", ".join(names) if names else "(none installed)"
    raise ConfigError(f"experiment {str(spec)!r}: no such file or installed experiment; installed: {shown}")

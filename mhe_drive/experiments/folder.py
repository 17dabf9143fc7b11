"""Safe writing of a results folder: atomic files, checksummed case records, the run lock and
the clean-up of a failed start.

- :func:`atomic_write_bytes` writes a temporary file in the target's folder, ``fsync``\\ s it,
  renames it into place (``os.replace``) and ``fsync``\\ s the folder: a process killed at any
  instant leaves the old file or none, never part of one.
- :func:`seal` adds a SHA-256 checksum to a case record and :func:`record_problem` says what
  is wrong with a stored one (missing, truncated, not the schema, checksum mismatch), so
  that ``--resume`` runs such a case again and reports name it.
- :class:`RunLock` is the file ``run.lock`` (PID, host name, start time) that refuses a second
  run or resume on the same folder; the lock of a process that no longer exists on this host
  is taken over.
- :class:`FolderCreation` records what a new run created, so that a start that fails before
  any case has finished removes exactly that and the retry works.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import socket
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mhe_drive.errors import ConfigError

LOCK_FILE = "run.lock"
CHECKSUM_KEY = "sha256"
#: the files and folders a run writes (what ``--force`` removes before a new run)
RESULTS_ENTRIES = (
    "experiment.toml",
    "config.json",
    "metadata.json",
    "cases",
    "series",
    "errors",
    "figures",
    "results.csv",
    "results.parquet",
    "report.md",
)


class FolderLockedError(ConfigError):
    """Another live process holds the run lock of a results folder."""


# -- atomic files --------------------------------------------------------------------------


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system opens folders
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file, or nothing, or the
    whole new file (temporary file in the same folder, ``fsync``, ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temporaries(folder: Path) -> int:
    """Remove the temporary files a killed writer left in ``folder`` (call under the lock)."""
    if not folder.is_dir():
        return 0
    stale = list(folder.glob(".*.tmp"))
    for path in stale:
        path.unlink(missing_ok=True)
    return len(stale)


# -- checksummed case records --------------------------------------------------------------


def _digest(record: Mapping[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode("utf-8")).hexdigest()


def seal(record: Mapping[str, Any]) -> dict[str, Any]:
    """``record`` with its checksum (SHA-256 of its canonical JSON) under ``"sha256"``."""
    return {**record, CHECKSUM_KEY: _digest(record)}


def _schema_problem(data: Any, key: str, seed: int) -> str | None:
    """What in a parsed case record does not follow the schema (None: nothing)."""
    if not isinstance(data, dict):
        return "not a JSON object"
    for name, kind in (("case", str), ("key", str), ("seed", int), ("metrics", dict)):
        if not isinstance(data.get(name), kind) or isinstance(data.get(name), bool):
            return f"{name!r} missing or not a {kind.__name__}"
    if data["key"] != key or data["seed"] != seed:
        return f"holds case {data['key']} seed {data['seed']}, not {key} seed {seed}"
    metrics = data["metrics"]
    if not metrics:
        return "no metrics"
    for name, value in metrics.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"metric {name!r} = {value!r} is not a number"
    return None


def record_problem(path: Path, key: str, seed: int) -> str | None:
    """What is wrong with the case file ``path`` of (``key``, ``seed``); ``None`` if it is sound.

    Returns one of "missing", "unreadable (...)", "truncated or not JSON", "not the case
    schema: ...", "failing its checksum". A file written before checksums existed is checked
    against the schema alone.
    """
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        return "missing"
    except IsADirectoryError:
        return "not a file"
    except OSError as exc:
        return f"unreadable ({exc.strerror})"
    except UnicodeDecodeError:
        return "not UTF-8 text"
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        return "truncated or not JSON"
    problem = _schema_problem(data, key, seed)
    if problem is not None:
        return f"not the case schema: {problem}"
    stored = data.get(CHECKSUM_KEY)
    if stored is not None and stored != _digest(data):
        return "failing its checksum"
    return None


# -- the run lock --------------------------------------------------------------------------


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this host (``os.kill(pid, 0)``)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@dataclass(frozen=True)
class LockHolder:
    """What ``run.lock`` says: the process that holds the folder."""

    pid: int
    host: str
    started_utc: str

    def describe(self) -> str:
        return f"PID {self.pid} on {self.host} (since {self.started_utc})"


def read_lock(path: Path) -> LockHolder | None:
    """The holder written in lock file ``path``; ``None`` if it is missing or unreadable."""
    try:
        data = json.loads(path.read_text())
        return LockHolder(int(data["pid"]), str(data["host"]), str(data.get("started_utc", "?")))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


class RunLock:
    """The lock file ``run.lock`` of a results folder (a context manager).

    Acquiring writes this process's PID, host name and start time to a temporary file and
    hard-links it to ``run.lock`` (atomic, and it fails if the lock exists), so the lock file
    is always whole. A lock held by a live process refuses with :class:`FolderLockedError`
    naming the PID; one whose process is gone from this host is taken over; one written on
    another host is refused (its process cannot be checked from here).
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self.me = LockHolder(os.getpid(), socket.gethostname(), _now())
        self.held = False

    def _try_create(self) -> bool:
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{LOCK_FILE}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump({"pid": self.me.pid, "host": self.me.host, "started_utc": self.me.started_utc}, fh)
                fh.flush()
                os.fsync(fh.fileno())
            os.link(tmp, self.path)
        except FileExistsError:
            return False
        finally:
            Path(tmp).unlink(missing_ok=True)
        return True

    def _take_over(self, stale: LockHolder | None) -> None:
        """Move a stale lock aside, unless another process replaced it in the meantime."""
        aside = self.folder / f".{LOCK_FILE}.stale-{self.me.pid}"
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return
        if read_lock(aside) != stale:  # a live lock taken in between: put it back
            with contextlib.suppress(FileExistsError):
                os.link(aside, self.path)
        aside.unlink(missing_ok=True)

    def _refusal(self, holder: LockHolder) -> FolderLockedError | None:
        where = str(self.folder)
        if holder.host != self.me.host:
            return FolderLockedError(
                f"{where!r} is locked by PID {holder.pid} on host {holder.host!r} ({LOCK_FILE}); "
                f"if that run is gone, delete {str(self.path)!r}"
            )
        if holder.pid != self.me.pid and pid_alive(holder.pid):
            return FolderLockedError(
                f"{where!r} is in use by a run of PID {holder.pid} on {holder.host} since "
                f"{holder.started_utc} ({LOCK_FILE}); wait for it to finish"
            )
        return None

    def acquire(self) -> RunLock:
        """Take the lock (see the class docstring); returns ``self``."""
        for _ in range(5):
            if self._try_create():
                self.held = True
                return self
            holder = read_lock(self.path)
            if holder is not None:
                refusal = self._refusal(holder)
                if refusal is not None:
                    raise refusal
            self._take_over(holder)  # a dead process's lock, or an unreadable one
        raise FolderLockedError(f"{str(self.folder)!r}: could not take {LOCK_FILE} (contended)")

    def release(self) -> None:
        """Remove the lock file if it is still this process's."""
        if self.held and read_lock(self.path) == self.me:
            self.path.unlink(missing_ok=True)
        self.held = False

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# -- clean-up of a failed start ------------------------------------------------------------


def _first_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself included) that does not exist yet."""
    missing = None
    for folder in (path, *path.parents):
        if folder.exists():
            break
        missing = folder
    return missing


@dataclass(frozen=True)
class FolderCreation:
    """What a new run found at its results folder, to undo what it added if the start fails.

    ``created`` is the outermost folder the run created (``None`` if the results folder
    existed); ``before`` the names the results folder held then.
    """

    path: Path
    created: Path | None
    before: frozenset[str]

    @classmethod
    def begin(cls, path: str | Path) -> FolderCreation:
        """Record the state of ``path`` and create it (with its parents)."""
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise ConfigError(f"--out {str(path)!r} is a file, not a folder")
        created = _first_missing(path)
        before = frozenset(os.listdir(path)) if created is None else frozenset()
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {str(path)!r}: cannot create the folder ({exc.strerror})") from exc
        return cls(path, created, before)

    def undo(self) -> None:
        """Remove what the run added: the folders it created, or the new entries of a folder
        that existed (what was there before is left alone)."""
        if self.created is not None:
            shutil.rmtree(self.created, ignore_errors=True)
            return
        for name in set(os.listdir(self.path)) - self.before:
            entry = self.path / name
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


def clear_results(path: Path) -> None:
    """Remove the entries a run writes (:data:`RESULTS_ENTRIES`) from ``path`` (``--force``)."""
    for name in RESULTS_ENTRIES:
        entry = path / name
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        elif entry.exists() or entry.is_symlink():
            entry.unlink()


@contextlib.contextmanager
def locked(folder: str | Path) -> Iterator[RunLock]:
    """``with locked(folder):`` the run lock, released on any exit (KeyboardInterrupt included)."""
    lock = RunLock(folder).acquire()
    try:
        yield lock
    finally:
        lock.release()


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (or cannot be read): compare the names
        return a.resolve() == b.resolve()


def check_output_path(out: str | Path, inputs: Mapping[str, str | Path | None]) -> None:
    """Refuse an output file that is one of the ``inputs`` (option name -> path; ``None``
    skipped): the same file by :func:`os.path.samefile` (links included) or the same resolved
    path. Raises :class:`ConfigError` naming both."""
    out = Path(out)
    for option, given in inputs.items():
        if given is None:
            continue
        if _same_file(out, Path(given)):
            raise ConfigError(
                f"--out {str(out)!r} is the {option} file {str(given)!r}: writing would overwrite it; "
                "choose another output file"
            )

r"""The recorded-log format: a test bench's (or a simulation's) samples, CSV or NPZ.

Columns (one row per sample ``k``):

- ``t`` [s], uniform;
- ``v_alpha``, ``v_beta`` [V]: average voltage commanded over ``[t_k, t_{k+1})``;
- ``i_a``, ``i_b``, ``i_c`` [A]: currents measured at ``t_k``; a missing column means the
  phase is not sensed (at least one is required);
- optional ``theta`` [rad, electrical] and ``omega`` [rad/s, electrical] from a position sensor.

CSV has a header row with these names; NPZ holds one array per name. :func:`measurements`
turns a log into the :class:`~mhe_drive.estimators.base.Measurement` sequence an estimator
sees in simulation: row ``k``'s voltage is ``v_ab``, row ``k-1``'s is ``v_ab_prev`` (zero at
``k = 0``), unsensed phases are NaN.
"""

from __future__ import annotations

import csv
import io
import math
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhe_drive.errors import LogFormatError
from mhe_drive.estimators.base import Measurement

REQUIRED = ("t", "v_alpha", "v_beta")
CURRENTS = ("i_a", "i_b", "i_c")
OPTIONAL = ("theta", "omega")
COLUMNS = REQUIRED + CURRENTS + OPTIONAL

#: Relative tolerance on the spacing of ``t``.
UNIFORM_RTOL = 1e-6


@dataclass(frozen=True)
class RecordedLog:
    """A validated log.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Sample times [s].
    Ts : float
        Sample period [s]: the mean spacing of ``t`` rounded to 12 significant digits.
    v_ab : ndarray, shape (n, 2)
        Commanded voltage over ``[t_k, t_{k+1})`` [V].
    i_abc : ndarray, shape (n, 3)
        Measured currents [A]; NaN columns for unsensed phases.
    theta, omega : ndarray or None
        Position-sensor angle [rad] and speed [rad/s], if recorded.
    """

    t: np.ndarray
    Ts: float
    v_ab: np.ndarray
    i_abc: np.ndarray
    theta: np.ndarray | None = None
    omega: np.ndarray | None = None

    @property
    def sensed(self) -> tuple[int, ...]:
        """Sensed phases (0, 1, 2 = a, b, c)."""
        return tuple(int(s) for s in np.flatnonzero(~np.isnan(self.i_abc[0])))

    def __len__(self) -> int:
        return int(self.t.size)


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".npz"):
        raise LogFormatError(f"log file {path.name!r}: suffix must be .csv or .npz, got {suffix!r}")
    return suffix[1:]


def write_log(
    path: str | Path,
    *,
    t: np.ndarray,
    v_ab: np.ndarray,
    i_abc: np.ndarray,
    theta: np.ndarray | None = None,
    omega: np.ndarray | None = None,
) -> None:
    """Write a log (CSV or NPZ by the suffix of ``path``).

    Parameters
    ----------
    path : str or Path
        The file to write, ``.csv`` (a header row) or ``.npz`` (one array per column).
    t : ndarray, shape (n,)
        Sample times [s].
    v_ab : ndarray, shape (n, 2)
        Commanded voltage [V].
    i_abc : ndarray, shape (n, 3)
        Measured currents [A]; a column that is entirely NaN is not written (phase not
        sensed); NaN elsewhere is an error.
    theta, omega : ndarray, shape (n,), optional
        Position-sensor readings [rad], [rad/s].

    Raises
    ------
    LogFormatError
        A wrong suffix or shape, or columns that :func:`read_log` would refuse.
    """
    path = Path(path)
    kind = _format(path)
    t = np.asarray(t, dtype=float)
    v_ab = np.asarray(v_ab, dtype=float)
    i_abc = np.asarray(i_abc, dtype=float)
    n = t.size
    if v_ab.shape != (n, 2):
        raise LogFormatError(f"write_log: v_ab must have shape ({n}, 2), got {v_ab.shape}")
    if i_abc.shape != (n, 3):
        raise LogFormatError(f"write_log: i_abc must have shape ({n}, 3), got {i_abc.shape}")
    cols: dict[str, np.ndarray] = {"t": t, "v_alpha": v_ab[:, 0], "v_beta": v_ab[:, 1]}
    for s, name in enumerate(CURRENTS):
        if not np.all(np.isnan(i_abc[:, s])):
            cols[name] = i_abc[:, s]
    for name, arr in (("theta", theta), ("omega", omega)):
        if arr is not None:
            a = np.asarray(arr, dtype=float)
            if a.shape != (n,):
                raise LogFormatError(f"write_log: {name} must have shape ({n},), got {a.shape}")
            cols[name] = a
    _validate(cols, path.name)
    if kind == "npz":
        np.savez(path, **cols)  # type: ignore[arg-type]
        return
    names = list(cols)
    data = np.column_stack([cols[c] for c in names])
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        writer.writerows([[repr(float(v)) for v in row] for row in data])


def _validate(cols: dict[str, np.ndarray], where: str) -> None:
    for name in REQUIRED:
        if name not in cols:
            raise LogFormatError(f"{where}: required column {name!r} is missing (columns: {sorted(cols)})")
    unknown = sorted(set(cols) - set(COLUMNS))
    if unknown:
        raise LogFormatError(f"{where}: unknown column(s) {unknown}; allowed: {list(COLUMNS)}")
    if not any(c in cols for c in CURRENTS):
        raise LogFormatError(f"{where}: no current column; at least one of {list(CURRENTS)} is required")
    n = cols["t"].size
    if n < 2:
        raise LogFormatError(f"{where}: column 't' needs at least 2 rows, got {n}")
    for name, arr in cols.items():
        if arr.shape != (n,):
            raise LogFormatError(f"{where}: column {name!r} has {arr.size} rows, 't' has {n}")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise LogFormatError(f"{where}: column {name!r} is not finite (NaN/inf) at row {int(bad[0])}")
    t = cols["t"]
    dt = np.diff(t)
    Ts = (t[-1] - t[0]) / (n - 1)
    if not Ts > 0:
        raise LogFormatError(f"{where}: column 't' must increase, got t[0] = {t[0]!r}, t[-1] = {t[-1]!r}")
    off = np.flatnonzero(np.abs(dt - Ts) > UNIFORM_RTOL * Ts)
    if off.size:
        r = int(off[0]) + 1
        raise LogFormatError(
            f"{where}: column 't' is not uniform at row {r} "
            f"(t[{r}] - t[{r - 1}] = {dt[r - 1]!r}, mean spacing {Ts!r})"
        )


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    """The columns of a CSV log: UTF-8 text (a byte-order mark is allowed), a header row."""
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LogFormatError(
            f"{path.name}: not UTF-8 text (byte {exc.start}): a binary file, or text in another "
            "encoding (save it as UTF-8)"
        ) from None
    if "\x00" in text:
        raise LogFormatError(f"{path.name}: contains NUL bytes: a binary file, not a CSV log")
    try:
        return _parse_csv(path, text)
    except csv.Error as exc:
        raise LogFormatError(f"{path.name}: not a valid CSV file: {exc}") from None


def _parse_csv(path: Path, text: str) -> dict[str, np.ndarray]:
    with io.StringIO(text, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise LogFormatError(f"{path.name}: empty file, expected a header row") from None
        if len(set(header)) != len(header):
            raise LogFormatError(f"{path.name}: duplicate column names in header {header}")
        rows = []
        for r, line in enumerate(reader, start=1):
            if not line:
                continue
            if len(line) != len(header):
                raise LogFormatError(
                    f"{path.name}: row {r - 1} has {len(line)} fields, header has {len(header)}"
                )
            try:
                rows.append([float(v) for v in line])
            except ValueError as exc:
                raise LogFormatError(f"{path.name}: row {r - 1} has a non-numeric field: {exc}") from exc
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: data[:, j].copy() for j, name in enumerate(header)}


def _read_columns(path: Path, what: str) -> dict[str, np.ndarray]:
    """The columns of a CSV or NPZ file (``what`` names it in the error of a missing file)."""
    kind = _format(path)
    if not path.exists():
        raise LogFormatError(f"{what} file {path.name!r} does not exist")
    if path.is_dir():
        raise LogFormatError(f"{what} file {path.name!r} is a directory, not a file")
    try:
        return _read_npz(path) if kind == "npz" else _read_csv(path)
    except OSError as exc:
        raise LogFormatError(f"cannot read {what} file {path.name!r}: {exc.strerror or exc}") from None


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The columns of an NPZ log: one real, one-dimensional numeric array per name."""
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, zipfile.BadZipFile) as exc:
        reason = "empty file" if path.stat().st_size == 0 else _one_line(exc)
        raise LogFormatError(f"{path.name}: not a readable NPZ archive ({reason})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise LogFormatError(
            f"{path.name}: a single .npy array, not an NPZ archive of named columns "
            "(write one with numpy.savez(path, t=..., v_alpha=..., ...))"
        )
    with z:
        try:
            return {name: _npz_column(path, name, z[name]) for name in z.files}
        except LogFormatError:
            raise
        except (ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise LogFormatError(f"{path.name}: a damaged NPZ archive ({_one_line(exc)})") from None


def _npz_column(path: Path, name: str, arr: np.ndarray) -> np.ndarray:
    """One NPZ column as float, refusing what a cast would silently change."""
    if arr.dtype.kind not in "biuf":
        kind = "complex" if arr.dtype.kind == "c" else f"non-numeric ({arr.dtype})"
        raise LogFormatError(f"{path.name}: column {name!r} is {kind}; columns must be real numbers")
    if arr.ndim != 1:
        raise LogFormatError(f"{path.name}: column {name!r} has shape {arr.shape}; columns must be 1-D")
    return np.asarray(arr, dtype=float)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def read_log(path: str | Path) -> RecordedLog:
    """Read and validate a log.

    Raises
    ------
    LogFormatError
        Missing ``t`` / ``v_alpha`` / ``v_beta``, no current column, an unknown column, a
        non-uniform ``t`` (names the row), a NaN or infinite value (names the column and row).
    """
    path = Path(path)
    cols = _read_columns(path, "log")
    _validate(cols, path.name)
    t = cols["t"]
    n = t.size
    Ts = float(f"{(t[-1] - t[0]) / (n - 1):.12g}")
    i_abc = np.full((n, 3), np.nan)
    for s, name in enumerate(CURRENTS):
        if name in cols:
            i_abc[:, s] = cols[name]
    return RecordedLog(
        t=t,
        Ts=Ts,
        v_ab=np.column_stack((cols["v_alpha"], cols["v_beta"])),
        i_abc=i_abc,
        theta=cols.get("theta"),
        omega=cols.get("omega"),
    )


def measurements(log: RecordedLog) -> Iterator[Measurement]:
    """The :class:`Measurement` of each row, as an estimator sees it in simulation."""
    zero = np.zeros(2)
    for k in range(len(log)):
        yield Measurement(
            k=k,
            t=float(log.t[k]),
            Ts=log.Ts,
            i_abc=log.i_abc[k].copy(),
            v_ab_prev=log.v_ab[k - 1].copy() if k > 0 else zero.copy(),
            v_ab=log.v_ab[k].copy(),
            theta=float(log.theta[k]) if log.theta is not None else math.nan,
            omega=float(log.omega[k]) if log.omega is not None else math.nan,
        )


def read_truth(path: str | Path, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Read a ground-truth file for a log sampled at ``t`` [s]: CSV (header row) or NPZ with
    columns ``t``, ``theta`` [rad, electrical], ``omega`` [rad/s, electrical], one row per row
    of the log, at the same times (to within a thousandth of a sample period).

    Raises
    ------
    LogFormatError
        A missing column, another row count, times that differ from the log's, a non-finite value.
    """
    path = Path(path)
    cols = _read_columns(path, "truth")
    for name in ("t", "theta", "omega"):
        if name not in cols:
            raise LogFormatError(f"{path.name}: truth needs columns t, theta, omega; {name!r} is missing")
        bad = np.flatnonzero(~np.isfinite(cols[name]))
        if bad.size:
            raise LogFormatError(f"{path.name}: column {name!r} is not finite (NaN/inf) at row {int(bad[0])}")
    if cols["t"].size != t.size:
        raise LogFormatError(f"{path.name}: {cols['t'].size} rows, the log has {t.size}")
    Ts = (t[-1] - t[0]) / max(t.size - 1, 1)
    off = np.flatnonzero(np.abs(cols["t"] - t) > 1e-3 * Ts)
    if off.size:
        r = int(off[0])
        raise LogFormatError(
            f"{path.name}: t[{r}] = {float(cols['t'][r])!r} differs from the log's {float(t[r])!r}"
        )
    return cols["theta"], cols["omega"]

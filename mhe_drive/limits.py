"""Memory estimates checked before anything runs: estimator horizons and windows, sweep sizes.

An option that sizes memory (the MHE horizon ``N``, the FIR window ``fir_N`` of ``direct``,
the number of cases and seeds of a sweep) is checked against an estimate of the memory it
takes; above the limit the run stops before it starts with a :class:`LimitError` that says
the estimate and how to override it (``--max-memory GB`` or ``--no-limits``). The default
limit is half the machine's physical memory.

The estimates are upper-bound style models, each written next to its constants:

- ``mhe``: per horizon stage ``MHE_STAGE_BYTES`` (the window's buffers and the sparse QP with
  its factorization, 10 variables and ``16 + 2 n_polygon`` constraint rows a stage); a
  backend that works on dense matrices needs ``8 (n^2 + m n)`` bytes and as much again for
  its factorization (``n = 10 (N + 1)`` variables, ``m`` rows).
- ``direct``: ``FIR_SAMPLE_BYTES`` per sample of the FIR window (the fit matrix, its
  pseudo-inverse, the window and the right-hand side).
- a sweep: ``CASE_BYTES`` per case (its parameters, stored config entry) and ``TASK_BYTES``
  per (case, seed) (the task, its payload, its rows in the table), counted from the axis
  lengths before any case is built.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from mhe_drive.errors import ConfigError

GB = 1e9
#: one MHE horizon stage with a sparse backend [bytes] (measured: 1.3 kB of buffers at set-up,
#: the rest the sparse QP and its factorization)
MHE_STAGE_BYTES = 16_000
#: variables of one MHE stage (x: 4, w: 4, v: 2) and its constraint rows without the polygon
MHE_STAGE_VARIABLES = 10
MHE_STAGE_ROWS = 16
#: backends that handle the MHE window as sparse matrices (the others are costed dense)
SPARSE_BACKENDS = frozenset(
    {
        "kkt-riccati",
        "osqp",
        "clarabel",
        "qpsolvers:osqp",
        "qpsolvers:clarabel",
        "qpsolvers:scs",
        "qpsolvers:highs",
        "qpsolvers:piqp",
    }
)
#: one sample of the FIR window of ``direct`` [bytes] (measured: 290 B at set-up)
FIR_SAMPLE_BYTES = 400
#: bookkeeping of one case and of one (case, seed) task of a sweep [bytes]
CASE_BYTES = 20_000
TASK_BYTES = 2_000
OVERRIDE = "--max-memory GB raises the limit, --no-limits turns the check off"


class LimitError(ConfigError):
    """An option would need more memory than the limit (the message says the estimate)."""


def physical_memory() -> float | None:
    """The machine's physical memory [bytes] (``None`` where it cannot be read)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


@dataclass(frozen=True)
class Limits:
    """The memory limit of a run [bytes]; ``None`` turns the checks off (``--no-limits``)."""

    max_memory: float | None

    @classmethod
    def default(cls) -> Limits:
        """Half the physical memory (4 GB where it cannot be read)."""
        total = physical_memory()
        return cls(0.5 * total if total else 4 * GB)

    @classmethod
    def from_options(cls, max_memory_gb: float | None, no_limits: bool) -> Limits:
        """The limit of ``--max-memory GB`` / ``--no-limits`` (neither: :meth:`default`)."""
        if no_limits:
            return cls(None)
        if max_memory_gb is None:
            return cls.default()
        if isinstance(max_memory_gb, bool) or not math.isfinite(max_memory_gb) or max_memory_gb <= 0:
            raise ConfigError(f"--max-memory {max_memory_gb!r}: expected a number of GB > 0")
        return cls(max_memory_gb * GB)

    def check(self, need: float, what: str) -> None:
        """:class:`LimitError` if ``need`` bytes are above the limit; ``what`` names the option."""
        if self.max_memory is None or need <= self.max_memory:
            return
        raise LimitError(
            f"{what} needs about {need / GB:.3g} GB of memory, above the limit of "
            f"{self.max_memory / GB:.3g} GB; {OVERRIDE}"
        )


def mhe_memory(N: int, solver: str, n_polygon: int = 4) -> float:
    """Estimated memory of the ``mhe`` estimator with horizon ``N`` on backend ``solver`` [bytes]."""
    stages = N + 1
    if solver in SPARSE_BACKENDS:
        return float(MHE_STAGE_BYTES) * stages
    n = float(MHE_STAGE_VARIABLES) * stages
    m = float(MHE_STAGE_ROWS + 2 * n_polygon) * stages
    return 2.0 * 8.0 * (n * n + m * n) + float(MHE_STAGE_BYTES) * stages


def direct_memory(fir_N: int) -> float:
    """Estimated memory of the ``direct`` estimator's FIR window of ``fir_N + 1`` samples [bytes]."""
    return float(FIR_SAMPLE_BYTES) * (fir_N + 1)


def _int_option(options: Mapping[str, Any], key: str, default: int) -> int | None:
    """The option as an int (``None`` if it is not one: the estimator's own check names it)."""
    value = options.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        return None
    return value


def estimator_memory(name: str, options: Mapping[str, Any]) -> tuple[float, str] | None:
    """``(bytes, the option that sizes them)`` of estimator ``name`` with ``options``; ``None``
    for an estimator whose memory does not grow with an option."""
    if name == "mhe":
        N = _int_option(options, "N", 5)
        n_polygon = _int_option(options, "n_polygon", 4)
        solver = options.get("solver", "kkt-riccati")
        if N is None or n_polygon is None or N < 1 or not isinstance(solver, str):
            return None
        return mhe_memory(N, solver, max(n_polygon, 0)), f"mhe option N = {N} (solver {solver})"
    if name == "direct":
        fir_N = _int_option(options, "fir_N", 10)
        if fir_N is None or fir_N < 0:
            return None
        return direct_memory(fir_N), f"direct option fir_N = {fir_N}"
    return None


def check_estimator(name: str, options: Mapping[str, Any], limits: Limits, *, copies: int = 1) -> None:
    """:class:`LimitError` if estimator ``name`` (``copies`` of it at once) needs more than the limit."""
    estimate = estimator_memory(name, options)
    if estimate is None:
        return
    need, what = estimate
    limits.check(need * copies, what if copies == 1 else f"{what}, {copies} at once")


def check_sweep(n_cases: int, n_seeds: int, limits: Limits) -> None:
    """:class:`LimitError` if a sweep of ``n_cases`` cases x ``n_seeds`` seeds is too large to
    hold (counted from the axis lengths: call it before building the cases)."""
    need = float(CASE_BYTES) * n_cases + float(TASK_BYTES) * n_cases * n_seeds
    limits.check(need, f"the sweep of {n_cases} cases x {n_seeds} seeds = {n_cases * n_seeds} runs")

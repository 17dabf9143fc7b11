"""Maros-Meszaros QP test set: how many problems each backend solves, against Clarabel.

Usage (from the repository root, as a module: run as a script, the sibling
``benchmarks/solvers.py`` would shadow the ``solvers`` package)::

    python -m benchmarks.maros_meszaros --data DIR [--verbose] [--backends a,b] [--eps 1e-9]

``DIR`` (default: the environment variable ``MAROS_MESZAROS_DIR``) holds the problems as
``.mat`` files in the OSQP form ``min 1/2 x'Px + q'x + r  s.t.  l <= A x <= u`` (keys ``P``,
``q``, ``r``, ``A``, ``l``, ``u``); ``|value| >= 1e20`` means infinite. Each problem is
solved by Clarabel at eps 1e-10 (the reference), then by every available backend at
``--eps``; a backend solves a problem when its status is usable and its objective
``f = 1/2 x'Px + q'x`` is within ``--tol`` (default 1e-6) of the reference relative to
``max(1, |f_ref|)``. The constant ``r`` is left out of the comparison: where ``f + r`` almost
cancels, a tiny relative error of ``f`` would be a large one of ``f + r``
(docs/notes/solvers.md). Printed per backend: solved /
total, failures by status, median solve time. ``--verbose`` adds the per-problem table.
``kkt-riccati`` takes stage-wise problems only and is skipped.
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.maros_meszaros")

import argparse  # noqa: E402
import os  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.io as sio  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from solvers import QP, QPSolution, SolverSettings, SolveStatus, available_solvers, make_solver  # noqa: E402

INFINITY = 1e20
STAGED_ONLY = {"kkt-riccati"}


@dataclass(frozen=True)
class Problem:
    name: str
    qp: QP
    r: float


def load(path: Path) -> Problem:
    """One ``.mat`` file as a :class:`QP` (infinite bounds restored) and its constant ``r``."""
    d = sio.loadmat(path)
    P = sp.csc_matrix(d["P"], dtype=float)
    if abs(P - P.T).max() > 0:  # stored as one triangle: mirror it
        P = sp.csc_matrix(P + P.T - sp.diags(P.diagonal()))
    l = np.asarray(d["l"], dtype=float).reshape(-1)
    u = np.asarray(d["u"], dtype=float).reshape(-1)
    l[l <= -INFINITY] = -np.inf
    u[u >= INFINITY] = np.inf
    qp = QP(
        P=P,
        q=np.asarray(d["q"], dtype=float).reshape(-1),
        A=sp.csc_matrix(d["A"], dtype=float),
        l=l,
        u=u,
    )
    r = float(np.asarray(d["r"]).reshape(-1)[0]) if "r" in d else 0.0
    return Problem(path.stem, qp, r)


def solve(name: str, qp: QP, settings: SolverSettings) -> QPSolution:
    solver = make_solver(name, settings)
    solver.setup(qp)
    return solver.solve()


#: One problem's result: backend, problem, status, relative objective error, solve time [s].
ResultRow = tuple[str, str, str, float, float]
#: One backend's summary: name, solved, total, failures by status, median solve time [s].
SummaryRow = tuple[str, int, int, dict[str, int], float]


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, list[Problem]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=os.environ.get("MAROS_MESZAROS_DIR"), help="folder of .mat files")
    parser.add_argument("--backends", default=None, help="comma-separated backend names (default: all)")
    parser.add_argument("--eps", type=float, default=1e-9, help="eps_abs = eps_rel of the backends")
    parser.add_argument("--max-iter", type=int, default=100_000, help="iteration cap of the backends")
    parser.add_argument("--tol", type=float, default=1e-6, help="relative objective tolerance vs Clarabel")
    parser.add_argument("--verbose", action="store_true", help="print the per-problem table")
    args = parser.parse_args(argv)
    if not args.data:
        parser.error("give --data DIR or set MAROS_MESZAROS_DIR")
    files = sorted(Path(args.data).glob("*.mat"))
    if not files:
        parser.error(f"no .mat files in {args.data}")
    return args, [load(f) for f in files]


def reference_objectives(problems: list[Problem]) -> dict[str, float]:
    """Clarabel's objective at eps 1e-10 for every problem it solves."""
    ref_settings = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=1000)
    refs: dict[str, float] = {}
    for p in problems:
        ref = solve("clarabel", p.qp, ref_settings)
        if ref.status == SolveStatus.SOLVED:
            refs[p.name] = ref.objective
        else:
            print(f"reference: Clarabel gives {ref.status.name} on {p.name}; problem left out")
    return refs


def run_backend(
    name: str, problems: list[Problem], refs: dict[str, float], settings: SolverSettings, tol: float
) -> tuple[SummaryRow, list[ResultRow]]:
    """Every referenced problem solved by backend ``name``: its summary and per-problem rows."""
    solved = 0
    fails: Counter[str] = Counter()
    times = []
    rows: list[ResultRow] = []
    for p in problems:
        if p.name not in refs:
            continue
        sol = solve(name, p.qp, settings)
        times.append(sol.solve_time)
        f_ref = refs[p.name]
        err = abs(sol.objective - f_ref) / max(1.0, abs(f_ref)) if sol.status.ok else float("nan")
        good = sol.status.ok and err <= tol
        solved += good
        if not good:
            fails["WRONG_OBJECTIVE" if sol.status.ok else sol.status.name] += 1
        rows.append((name, p.name, sol.status.name, err, sol.solve_time))
    median = float(np.median(times)) if times else float("nan")
    return (name, solved, len(refs), dict(fails), median), rows


def main(argv: list[str] | None = None) -> int:
    args, problems = parse_args(argv)
    refs = reference_objectives(problems)
    names = available_solvers() if args.backends is None else args.backends.split(",")
    settings = SolverSettings(eps_abs=args.eps, eps_rel=args.eps, max_iter=args.max_iter)
    print(f"{len(refs)} of {len(problems)} problems with a Clarabel reference (eps 1e-10)")
    print(f"backends at eps {args.eps:g}, max_iter {args.max_iter}; solved = usable status and")
    print(f"|f - f_ref| <= {args.tol:g} max(1, |f_ref|), f = 1/2 x'Px + q'x\n")

    rows: list[ResultRow] = []
    summary: list[SummaryRow] = []
    for name in names:
        if name in STAGED_ONLY:
            print(f"{name}: skipped (takes StagedQP only)")
            continue
        backend_summary, backend_rows = run_backend(name, problems, refs, settings, args.tol)
        summary.append(backend_summary)
        rows.extend(backend_rows)

    print(f"{'backend':22s} {'solved':>9s} {'median solve [ms]':>18s}  failures")
    for name, solved, total, by_status, med in summary:
        print(f"{name:22s} {solved:4d} / {total:<3d} {1e3 * med:18.3f}  {by_status if by_status else ''}")
    if args.verbose:
        print(
            f"\n{'backend':22s} {'problem':10s} {'status':18s} {'rel. obj. error':>16s} {'solve [ms]':>11s}"
        )
        for name, prob, status, err, t in rows:
            print(f"{name:22s} {prob:10s} {status:18s} {err:16.2e} {1e3 * t:11.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

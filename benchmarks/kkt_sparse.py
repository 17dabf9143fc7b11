r"""The general ``kkt`` backend against Clarabel on sparse QPs of 100-2000 variables.

Problems, per size class (``n`` variables):

* ``random``: sparse analogues of the conformance family ``feasible``
  (``tests/solvers/problems.py``): ``P = M'M / 4 + 0.1 I`` with ``M`` of 4 nonzeros per
  row, ``A`` of 4 nonzeros per row, ``m = n`` rows of every kind (equality, two-sided,
  one-sided, free) around a feasible point, ``n`` = 100, 300, 1000, 2000;
* ``mhe``: the window of a random stage-wise problem (``staged_feasible`` of the
  conformance problems: ``nx = 4``, ``nw = 4``, one ``C`` row, bounds) as a canonical QP,
  ``N`` = 25, 50, 200 (``n`` = 204, 404, 1604);
* ``maros``: the Maros-Meszaros problems of 100-2000 variables in ``--data`` (default the
  environment variable ``MAROS_MESZAROS_DIR``; skipped when neither is given).

Each problem is solved by Clarabel at eps 1e-10 (the reference), then, timed in the same
process and interleaved, by Clarabel and by ``kkt`` at ``--eps`` (default 1e-8): the time
is the wall time of ``solve`` (setup and solve; the median of ``--repeats`` runs). A
backend solves a problem when its status is usable and its objective is within 1e-6 of
the reference's relative to ``max(1, |f_ref|)``. Printed: per problem the two times and
their ratio, per class the medians and solved counts, and overall.

``--factor`` instead times one numeric refactorization of the two Newton matrices
(unreduced quasi-definite, reduced) of a few problems by QDLDL (pattern analysed once)
and by scipy's SuperLU (``splu``, which analyses on every call), the measurement behind
the choices in ``solvers/kkt/sparse.py``.

Usage (from the repository root, as a module)::

    python -m benchmarks.kkt_sparse [--data DIR] [--eps 1e-8] [--repeats 3] [--factor]
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.kkt_sparse")

import argparse  # noqa: E402
import os  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as sla  # noqa: E402

from benchmarks.maros_meszaros import load  # noqa: E402
from solvers import QP, SolverSettings, solve  # noqa: E402
from solvers.kkt.sparse import ReducedKKT, UnreducedKKT  # noqa: E402
from solvers.kkt.sparse_data import split_scaled  # noqa: E402
from tests.solvers.problems import staged_feasible  # noqa: E402

TOL = 1e-6


def random_sparse(rng: np.random.Generator, n: int) -> QP:
    """A sparse ``feasible``-family QP (see the module docstring)."""
    M = sp.random(n, n, density=2.0 / n, random_state=rng, data_rvs=rng.standard_normal)
    P = (M.T @ M / 2.0 + 0.1 * sp.eye(n)).tocsc()
    A = sp.random(n, n, density=3.0 / n, random_state=rng, data_rvs=rng.standard_normal).tocsc()
    Ax = A @ rng.standard_normal(n)
    kinds = rng.choice(5, size=n, p=[0.1, 0.4, 0.2, 0.2, 0.1])
    lo = Ax - rng.uniform(0.1, 1.0, n)
    hi = Ax + rng.uniform(0.1, 1.0, n)
    l = np.where(kinds == 0, Ax, np.where((kinds == 2) | (kinds == 4), -np.inf, lo))
    u = np.where(kinds == 0, Ax, np.where((kinds == 3) | (kinds == 4), np.inf, hi))
    return QP(P=P, q=2.0 * rng.standard_normal(n), A=A, l=l, u=u)


def problems(data: str | None) -> list[tuple[str, str, QP]]:
    """``(class, name, qp)`` of every problem of the module docstring."""
    rng = np.random.default_rng(0)
    out = [
        ("random", f"random n={n} #{i}", random_sparse(rng, n))
        for n in (100, 300, 1000, 2000)
        for i in range(2)
    ]
    for N in (25, 50, 200):
        staged = staged_feasible(np.random.default_rng(N), N=N, nx=4, nw=4, nc=1)
        out.append(("mhe", f"mhe N={N}", staged.to_qp()))
    if data:
        for f in sorted(Path(data).glob("*.mat")):
            qp = load(f).qp
            if 100 <= qp.n <= 2000:
                out.append(("maros", f.stem, qp))
    return out


def timed(qp: QP, backend: str, eps: float, repeats: int) -> tuple[float, float, bool]:
    """Median wall time [s] of ``solve``, the objective and whether the status is usable."""
    st = SolverSettings(eps_abs=eps, eps_rel=eps, max_iter=300)
    times, sol = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve(qp, backend, st)
        times.append(time.perf_counter() - t0)
    assert sol is not None
    return float(np.median(times)), float(sol.objective) if sol.status.ok else np.nan, sol.status.ok


def compare(data: str | None, eps: float, repeats: int) -> None:
    probs = problems(data)
    solve(probs[0][2], "kkt", SolverSettings())  # compile / load the kernels
    print(
        f"eps {eps:g}, {repeats} repeats, wall time of solve (setup + solve), reference Clarabel at 1e-10\n"
    )
    print(
        f"{'class':7s} {'problem':18s} {'n':>5s} {'m':>5s} {'kkt ms':>9s} {'clarabel ms':>12s}"
        f" {'ratio':>7s} {'kkt':>4s} {'cl':>4s}"
    )
    rows = []
    for cls, name, qp in probs:
        ref = solve(qp, "clarabel", SolverSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500))
        f_ref = ref.objective if ref.status.ok else np.nan
        t_k, f_k, ok_k = timed(qp, "kkt", eps, repeats)
        t_c, f_c, ok_c = timed(qp, "clarabel", eps, repeats)
        scale = max(1.0, abs(f_ref))
        good_k = ok_k and abs(f_k - f_ref) <= TOL * scale
        good_c = ok_c and abs(f_c - f_ref) <= TOL * scale
        rows.append((cls, t_k, t_c, good_k, good_c))
        print(f"{cls:7s} {name:18s} {qp.n:5d} {qp.m:5d} {t_k * 1e3:9.2f} {t_c * 1e3:12.2f} {t_k / t_c:7.2f}"
              f" {'yes' if good_k else 'NO':>4s} {'yes' if good_c else 'NO':>4s}")  # fmt: skip
    print()
    for cls in ("random", "mhe", "maros", "all"):
        sel = [r for r in rows if cls in ("all", r[0])]
        if not sel:
            continue
        ratios = [r[1] / r[2] for r in sel]
        both = sum(r[3] and r[4] for r in sel)
        t_k = np.median([r[1] for r in sel]) * 1e3
        t_c = np.median([r[2] for r in sel]) * 1e3
        missed = sum(r[4] and not r[3] for r in sel)
        print(f"{cls:7s} {len(sel):3d} problems: median kkt {t_k:8.2f} ms, clarabel {t_c:8.2f} ms,"
              f" median ratio {np.median(ratios):5.2f}, solved kkt {sum(r[3] for r in sel)},"
              f" clarabel {sum(r[4] for r in sel)}, clarabel only {missed} (both {both})")  # fmt: skip


def factor_times(data: str | None) -> None:
    """One refactorization by QDLDL and by SuperLU of the two Newton matrices (unreduced
    quasi-definite, reduced) of a few problems."""
    names = ("mhe N=200", "random n=1000 #0", "QSCTAP1", "QSHIP04S", "QSCSD6", "QSCTAP2")
    print(f"{'problem':18s} {'matrix':10s} {'size':>6s} {'qdldl ms':>9s} {'splu ms':>8s} {'ratio':>6s}")
    for _, name, qp in [p for p in problems(data) if p[1] in names]:
        split, _, _ = split_scaled(qp, 10)
        W = np.random.default_rng(0).uniform(1e-3, 1e3, split.h.size)
        for label, kkt in (
            ("unreduced", UnreducedKKT(split, 1e-9, 1e-9)),
            ("reduced", ReducedKKT(split, 1e-9, 1e-9)),
        ):
            tq, ts = [], []
            for _ in range(5):
                t0 = time.perf_counter()
                kkt.factor(W)
                tq.append(time.perf_counter() - t0)
                full = (kkt.K + sp.triu(kkt.K, 1).T).tocsc()
                t0 = time.perf_counter()
                sla.splu(full)
                ts.append(time.perf_counter() - t0)
            q, s = np.median(tq) * 1e3, np.median(ts) * 1e3
            print(f"{name:18s} {label:10s} {full.shape[0]:6d} {q:9.2f} {s:8.2f} {q / s:6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=os.environ.get("MAROS_MESZAROS_DIR"))
    parser.add_argument("--eps", type=float, default=1e-8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--factor", action="store_true")
    args = parser.parse_args()
    if args.factor:
        factor_times(args.data)
    else:
        compare(args.data, args.eps, args.repeats)


if __name__ == "__main__":
    main()

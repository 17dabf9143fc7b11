"""One estimation-window QP, every backend installed here: the same minimizer, each one's own time.

    python examples/qp_solvers.py OUT_DIR [--N 10] [--seed 0]

A random stage-wise QP of the shape an MHE window has (:class:`solvers.StagedQP`: states
``x_0..x_N`` with ``x_{k+1} = A_k x_k + B_k w_k + c_k``, quadratic stage costs, box bounds on
the states and the noise), solved by :func:`solvers.solve` on each backend of
:func:`solvers.available_solvers` (``kkt-riccati`` solves it stage-wise; the others solve its
dense form ``StagedQP.to_qp()``). Printed per backend: status, objective, the distance of its
``x`` from Clarabel's and the solve time; ``OUT_DIR/qp_solvers.csv`` holds the same.
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from solvers import QPSolution, SolverSettings, StagedQP, available_solvers, solve


def random_window(N: int, rng: np.random.Generator, nx: int = 4, nw: int = 4) -> StagedQP:
    """A strictly convex window of ``N`` stages: near-identity dynamics, a cost that pulls
    the states outside their box ``|x| <= 1`` (so bounds are active) and ``|w| <= 0.5``."""
    A = np.eye(nx) + 0.05 * rng.standard_normal((N, nx, nx))
    B = np.broadcast_to(np.eye(nx, nw), (N, nx, nw)).copy()
    M = rng.standard_normal((N + 1, nx, nx))
    Q = M @ M.transpose(0, 2, 1) + np.eye(nx)
    return StagedQP(
        A=A, B=B, c=np.zeros((N, nx)), Q=Q, q=3.0 * rng.standard_normal((N + 1, nx)),
        R=np.broadcast_to(np.eye(nw), (N, nw, nw)).copy(), r=np.zeros((N, nw)),
        x_lb=-1.0, x_ub=1.0, w_lb=-0.5, w_ub=0.5,
    )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> dict[str, QPSolution]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--N", type=int, default=10, help="stages (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    qp = random_window(args.N, np.random.default_rng(args.seed))
    settings = SolverSettings(eps_abs=1e-8, eps_rel=1e-8)
    solutions = {name: solve(qp, solver=name, settings=settings) for name in available_solvers()}
    reference = solutions["clarabel"].x
    rows = []
    for name, sol in solutions.items():
        row = {
            "solver": name,
            "status": sol.status.name,
            "objective": float(sol.objective) if sol.x is not None else float("nan"),
            "x_err_inf": float(np.max(np.abs(sol.x - reference))) if sol.x is not None else float("nan"),
            "solve_time_us": 1e6 * float(sol.solve_time) if sol.solve_time is not None else float("nan"),
        }
        rows.append(row)
        print(f"{name:24s} {row['status']:10s} objective {row['objective']:.9g}  "
              f"|x - x_clarabel| {row['x_err_inf']:.1e}  {row['solve_time_us']:.0f} us")  # fmt: skip
    with open(args.out_dir / "qp_solvers.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return solutions


if __name__ == "__main__":
    main()

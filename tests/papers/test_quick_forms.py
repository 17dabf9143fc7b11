"""Every paper experiment's quick form gives the table it gave before the estimators' defaults
followed the nameplate.

``data/quick_forms.csv`` holds the non-timing metrics of each paper file's quick form (case in
sweep order, seed, metric) as the code computed them before that change; the paper files state
the papers' own settings explicitly, so a default that changes for other motors must leave
these numbers alone. Metrics added since are not compared. The numbers are reproducible bit
for bit on one platform; on another (a different libm or BLAS), the chaotic case of
``paper000_newton_step`` (gamma = 1, rho = 0.01, the unstable configuration that file shows)
can move by its own size, and the other cases by rounding.
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from mhe_drive.experiments.config import load_experiment

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = pd.read_csv(Path(__file__).parent / "data" / "quick_forms.csv")


#: Backends whose cases may move beyond rounding, with the relative agreement asked of them.
#: SCS (through qpsolvers, at the MHE's default eps) is only as exact as its stopping test, and
#: its iterates moved when the solver layer stopped rebuilding each window's QP: measured up
#: to 1.35e-4 in the angle error (and its iteration counts changed). Every other backend of
#: paper001_turnaround gave the stored table bit for bit after that change.
MOVED_RTOL = {"qpsolvers:scs": 2e-4}
#: Files whose metrics moved by rounding when the MHE's arrival cost was inverted by its
#: Cholesky factor (``formulations._mhe_kernels.spd_inverse``, the exported C's operations)
#: instead of LAPACK: paper001_sensitivity's case 1 ``i_err_max`` by 8e-12 relative, every
#: other metric of every file within 1e-12.
ROUNDING_RTOL = {"paper001_sensitivity": 1e-10}


def _tolerance(params: dict) -> float:
    """1e-12 (rounding), or the backend's entry of MOVED_RTOL."""
    solver = dict(params.get("estimator_options") or {}).get("solver") or params.get("solver")
    return MOVED_RTOL.get(solver, 1e-12) if isinstance(solver, str) else 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("stem", sorted(REFERENCE["file"].unique()))
def test_paper_quick_form_gives_the_stored_table(stem: str) -> None:
    config = load_experiment(ROOT / "experiments" / f"{stem}.toml", quick=True)
    kind = config.case_kind()
    got: dict[tuple[int, int, str], float] = {}
    rel: dict[int, float] = {}
    for case in config.expand():
        rel[case.index] = _tolerance(case.params)
        for seed in config.seeds:
            for metric, value in kind.run(seed=seed, **case.params).metrics.items():
                got[(case.index, seed, metric)] = float(value)
    ref = REFERENCE[REFERENCE["file"] == stem]
    for row in ref.itertuples():
        key = (int(row.case), int(row.seed), str(row.metric))
        assert key in got, f"{stem}: no {key}"
        if rel[key[0]] != 1e-12 and key[2] == "iterations_mean":
            continue  # an iterative method's count follows its iterates, not the answer
        want, have = float(row.value), got[key]
        if math.isnan(want):
            assert math.isnan(have), f"{stem} {key}: {have} instead of NaN"
        else:
            tol = max(rel[key[0]], ROUNDING_RTOL.get(stem, 0.0))
            assert have == pytest.approx(want, rel=tol, abs=1e-300), f"{stem} {key}"

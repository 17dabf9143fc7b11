r"""Solve time of every QP backend on MHE-shaped windows along a drive trajectory.

The windows are those of the active-flux MHE (docs/estimators.md, paper 001): state
``x = [i_a, i_b, lambda_a cos(theta)/L_q, lambda_a sin(theta)/L_q]``, the continuous model of
001 eq. 7 at the speed of each sample, discretized by the three-term series of 001 eq. 14
(``S = h I + A h^2/2 + A^2 h^3/6``, ``A_d = I + A S``, ``B_d = S B``) with a Luenberger term
(001 eq. 15), so stage ``k`` reads::

    x_{k+1} = (A_d(omega_k) - L C) x_k + w_k + B_d(omega_k) v_k + L y_k

Cost (001 eq. 19): ``||x_0 - xbar||^2_{Pi^-1} + sum ||y_k - C x_k||^2_{R_v^-1} + sum ||w_k||^2_{Q_w^-1}``
with ``xbar`` the previous window's estimate; bounds: a box on ``w`` (active when a current
spike hits the measurements) and a current limit ``|i_ab| <= i_max`` (active near the peaks).
Drive data: parameter set ``andersson2018`` (R = 13.2 mohm, L_q = 416 uH, psi_f = 48.1 mWb,
8 kHz), the speed following a ramp-and-sine trajectory up to 3700 rpm.

Every available backend is set up once per N and kept (persistent, warm-started):
``update_problem(window)`` then ``solve()`` per sample, timed by the solution's
``solve_time`` (the backend's own call). ``kkt-riccati[fast]`` is the hot path
``update_stages(...)`` + ``solve_fast()`` of the interior-point method and
``kkt-riccati[fast,active-set]`` the same with ``options={"method": "active-set"}``, its
working set shifted one stage per sample (``shift_active_set(1)``): their
``median``/``p95`` columns time ``solve_fast`` alone and ``step`` the update and the solve
together. Errors are relative in ``x``, ``max_k ||x - x_ref||_inf / ||x_ref||_inf`` over the
windows, against Clarabel at eps 1e-10 and against the exact KKT point of the window (the
active-set method of ``kkt-riccati`` at eps 1e-10, cold); benchmarks/README.md says how to
read them.

Then the MHE in the loop (``--part loop``; kind ``solvers.comparison``,
:mod:`mhe_drive.experiments.solver_comparison`, the same code as
``experiments/solver_comparison.toml``): per backend and N, on one sensor-fed run of the
``andersson2018`` torque step that every backend sees the same, the backend's solve time
(``Estimate.solve_time``), the estimator's whole ``step()`` time and their difference, the
overhead (p50 / p95 / max), iterations, the error against the exact KKT point of each window
(Clarabel at eps 1e-12, cold) and the angle difference from the estimate on ``kkt-riccati``,
each backend at the eps that gives it the same accuracy (``matched_settings``). Printed as the
experiment report's section, with the sample period and the backends too slow for it, or
flagging more than 1 % of their samples, named in words.

Usage::

    python -m benchmarks.solvers [--quick] [--N 5 50] [--backends kkt-riccati osqp]
                                 [--samples 300] [--eps 1e-6] [--part windows|loop|both]

(run from the repository root as a module: as a script, this file's name would shadow the
``solvers`` package).
"""

from __future__ import annotations

import sys

if not __package__:
    sys.exit("run this benchmark as a module from the repository root: python -m benchmarks.solvers")

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from dataclasses import dataclass, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import solvers  # noqa: E402
from mhe_drive.experiments.figures import FigureInput  # noqa: E402
from mhe_drive.experiments.solver_comparison import CASE_KINDS  # noqa: E402
from mhe_drive.experiments.solver_comparison_report import comparison_section  # noqa: E402
from mhe_drive.signals import inverse_park  # noqa: E402
from solvers import SolverSettings, StagedQP  # noqa: E402
from solvers.kkt.riccati import RiccatiKKTSolver  # noqa: E402

FAST = "kkt-riccati[fast]"
FAST_AS = "kkt-riccati[fast,active-set]"
HORIZONS = (1, 2, 5, 10, 20, 50)
LOOP_HORIZONS = (1, 5)  # the MHE in the loop (N = 2 with --quick)
LOOP_PROFILE = "andersson2018-torque-step"
LOOP_TS = 1.0 / 8000.0  # s, the andersson2018 drive's sample period
_FIELDS = ("A", "B", "c", "Q", "q", "R", "r", "x_lb", "x_ub", "w_lb", "w_ub", "C", "d_lb", "d_ub")


@dataclass(frozen=True)
class DriveData:
    """Parameters of the windows (``andersson2018`` drive, SI units)."""

    R_s: float = 13.2e-3  # ohm
    L_q: float = 416e-6  # H
    L_d: float = 183e-6  # H
    psi_f: float = 48.1e-3  # Wb
    n_p: int = 5
    T_s: float = 1.0 / 8000.0  # s
    omega_max: float = 3700.0 / 60.0 * 2.0 * np.pi * 5  # rad/s (electrical)
    i_peak: float = 150.0  # A, amplitude of the current trajectory
    i_max: float = 151.0  # A, the bound (active when noise pushes the estimate over it)
    sigma_v: float = 1.0  # A, measurement noise
    sigma_w: tuple[float, float, float, float] = (0.5, 0.5, 0.05, 0.05)  # process noise
    w_sigmas: float = 6.0  # box on w: +- w_sigmas * sigma_w (active on the current spikes)
    spike: float = 12.0  # A, current spikes in the measurements every ~40 samples
    L_gain: float = 0.3  # Luenberger gain on the current rows


def model(omega: float, d: DriveData) -> tuple[np.ndarray, np.ndarray]:
    r"""``(A_d, B_d)`` of 001 eq. 7 discretized by 001 eq. 14 at electrical speed ``omega`` (rad/s)."""
    a = -d.R_s / d.L_q
    Ac = np.array(
        [[a, 0.0, 0.0, omega], [0.0, a, -omega, 0.0], [0.0, 0.0, 0.0, -omega], [0.0, 0.0, omega, 0.0]]
    )
    Bc = np.zeros((4, 2))
    Bc[0, 0] = Bc[1, 1] = 1.0 / d.L_q
    h = d.T_s
    S = h * np.eye(4) + Ac * h**2 / 2 + Ac @ Ac * h**3 / 6
    return np.eye(4) + Ac @ S, S @ Bc


def trajectory(samples: int, d: DriveData, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Speed, true states, voltages and measurements along ``samples`` samples."""
    t = np.arange(samples) * d.T_s
    frac = np.arange(samples) / max(samples - 1, 1)
    omega = d.omega_max * (0.2 + 0.8 * frac) * (1.0 + 0.1 * np.sin(2 * np.pi * 3 * frac))
    theta = np.concatenate([[0.0], np.cumsum(omega[:-1] * d.T_s)])
    i_dq = np.stack([-0.3 * np.ones(samples), np.ones(samples)], axis=1) * (d.i_peak / np.sqrt(1.09))
    lam_a = d.psi_f + (d.L_d - d.L_q) * i_dq[:, 0]
    cos, sin = np.cos(theta), np.sin(theta)
    i_ab = np.stack(inverse_park(theta, i_dq[:, 0], i_dq[:, 1]), axis=1)
    x = np.concatenate([i_ab, np.stack([cos, sin], axis=1) * (lam_a / d.L_q)[:, None]], axis=1)
    v = np.zeros((samples, 2))
    for k in range(samples - 1):
        A_d, B_d = model(omega[k], d)
        v[k] = np.linalg.lstsq(B_d, x[k + 1] - A_d @ x[k], rcond=None)[0]
    y = i_ab + d.sigma_v * rng.standard_normal((samples, 2))
    spikes = rng.random(samples) < 1.0 / 40.0
    y[spikes] += d.spike * rng.choice([-1.0, 1.0], size=(int(spikes.sum()), 2))
    return {"t": t, "omega": omega, "x": x, "v": v, "y": y}


def windows(N: int, samples: int, d: DriveData, rng: np.random.Generator) -> Iterator[dict[str, np.ndarray]]:
    """Stage arrays of the window ending at each sample ``T = N .. samples-1``.

    ``xbar`` is the true state plus noise (a stand-in for the previous window's estimate,
    so that every backend solves the same sequence of problems).
    """
    tr = trajectory(samples, d, rng)
    Cm = np.zeros((2, 4))
    Cm[0, 0] = Cm[1, 1] = 1.0
    Lg = d.L_gain * Cm.T
    Rv_inv = np.eye(2) / d.sigma_v**2
    Qw_inv = np.diag(1.0 / np.square(d.sigma_w))
    Pi_inv = np.diag([1.0, 1.0, 10.0, 10.0])
    CtRC = Cm.T @ Rv_inv @ Cm
    w_max = d.w_sigmas * np.asarray(d.sigma_w)
    for T in range(N, samples):
        ks = np.arange(T - N, T + 1)
        A = np.empty((N, 4, 4))
        c = np.empty((N, 4))
        for j, k in enumerate(ks[:-1]):
            A_d, B_d = model(tr["omega"][k], d)
            A[j] = A_d - Lg @ Cm
            c[j] = B_d @ tr["v"][k] + Lg @ tr["y"][k]
        Q = np.broadcast_to(CtRC, (N + 1, 4, 4)).copy()
        q = -(tr["y"][ks] @ Rv_inv @ Cm)
        xbar = tr["x"][ks[0]] + np.array([0.5, 0.5, 0.2, 0.2]) * rng.standard_normal(4)
        Q[0] += Pi_inv
        q[0] -= Pi_inv @ xbar
        i_max = d.i_max * (1.0 + 0.02 * np.sin(2 * np.pi * T / 97.0))
        x_ub = np.full((N + 1, 4), np.inf)
        x_ub[:, :2] = i_max
        yield {
            "A": A,
            "B": np.broadcast_to(np.eye(4), (N, 4, 4)).copy(),
            "c": c,
            "Q": Q,
            "q": q,
            "R": np.broadcast_to(Qw_inv, (N, 4, 4)).copy(),
            "r": np.zeros((N, 4)),
            "x_lb": -x_ub,
            "x_ub": x_ub,
            "w_lb": np.broadcast_to(-w_max, (N, 4)).copy(),
            "w_ub": np.broadcast_to(w_max, (N, 4)).copy(),
        }


def _bounds_active(p: StagedQP, z: np.ndarray) -> bool:
    """Does the solution ``z`` of window ``p`` touch one of its bounds?"""
    x, w = p.split(z)
    tol = 1e-6
    with np.errstate(invalid="ignore"):  # inf - inf on the free sides compares False
        return bool(
            np.any(x >= p.x_ub - tol * (1 + np.abs(p.x_ub)))
            or np.any(x <= p.x_lb + tol * (1 + np.abs(p.x_lb)))
            or np.any(w >= p.w_ub - tol * (1 + np.abs(p.w_ub)))
            or np.any(w <= p.w_lb + tol * (1 + np.abs(p.w_lb)))
        )


@dataclass
class Row:
    backend: str
    N: int
    solve_us: np.ndarray
    step_us: np.ndarray | None
    iterations: np.ndarray
    error: float
    error_exact: float
    failures: int


def rel_x_error(x: np.ndarray, ref: np.ndarray) -> float:
    """``||x - x_ref||_inf / ||x_ref||_inf`` (the windows' states are tens to hundreds of A)."""
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def private_copy(p: StagedQP) -> StagedQP:
    """A copy of window ``p`` sharing no array with it: a backend set up on it may keep and
    write into its arrays (OSQP 1.x writes later ``update(Ax=...)`` values into the matrix
    given to ``setup``) without changing the windows every backend solves."""
    return StagedQP(**{k: np.array(getattr(p, k)) for k in _FIELDS})


def run_backend(
    name: str,
    N: int,
    problems: list[StagedQP],
    refs: list[np.ndarray],
    exact: list[np.ndarray],
    settings: SolverSettings,
) -> Row:
    """Solve the sequence with one persistent, warm-started solver."""
    times, steps, iters, errs, errs_exact = [], [], [], [], []
    failures = 0
    if name in (FAST, FAST_AS):
        opts = {"method": "active-set"} if name == FAST_AS else {}
        s = RiccatiKKTSolver(replace(settings, options=opts))
        s.setup(private_copy(problems[0]))
        names = ("A", "B", "c", "Q", "q", "R", "r", "x_lb", "x_ub", "w_lb", "w_ub")
        for p, ref, ex in zip(problems, refs, exact):
            data = {k: getattr(p, k) for k in names}
            t0 = time.perf_counter()
            s.update_stages(**data)
            s.shift_active_set(1)  # the window moved one sample forward
            t1 = time.perf_counter()
            res = s.solve_fast()
            t2 = time.perf_counter()
            times.append(t2 - t1)
            steps.append(t2 - t0)
            iters.append(res.iterations)
            if not res.status.ok:
                failures += 1
                continue
            z = p.join(res.x, res.w)
            errs.append(rel_x_error(z, ref))
            errs_exact.append(rel_x_error(z, ex))
    else:
        s = solvers.make_solver(name, settings)
        s.setup(private_copy(problems[0]))
        for p, ref, ex in zip(problems, refs, exact):
            s.update_problem(p)
            sol = s.solve()
            times.append(sol.solve_time)
            iters.append(sol.iterations)
            if not sol.status.ok:
                failures += 1
                continue
            errs.append(rel_x_error(sol.x, ref))
            errs_exact.append(rel_x_error(sol.x, ex))
    return Row(
        name,
        N,
        1e6 * np.asarray(times),
        None if not steps else 1e6 * np.asarray(steps),
        np.asarray(iters),
        max(errs) if errs else float("nan"),
        max(errs_exact) if errs_exact else float("nan"),
        failures,
    )


def exact_references(N: int, problems: list[StagedQP], settings: SolverSettings) -> list[np.ndarray]:
    """The exact KKT point of every window: the active-set method of ``kkt-riccati``, cold."""
    exact_solver = RiccatiKKTSolver(settings)
    exact_solver.setup(private_copy(problems[0]))
    exact = []
    for p in problems:
        exact_solver.update_problem(p)
        sol = exact_solver.solve()
        if not sol.status.ok:
            sys.exit(f"N = {N}: the exact reference failed ({sol.status.value})")
        exact.append(sol.x)
    return exact


def print_table(rows: list[Row], horizons: tuple[int, ...]) -> None:
    """One block per ``N``, the backends sorted by median solve time."""
    header = (
        f"{'backend':24s} {'N':>3s} {'median us':>10s} {'p95 us':>9s} {'step us':>8s}"
        f" {'iters':>12s} {'err clar':>8s} {'err kkt':>8s} {'fail':>4s} {'x fastest':>9s}"
    )
    print(header)
    print("-" * len(header))
    for N in horizons:
        group = [r for r in rows if r.N == N]
        if not group:
            continue
        best = min(float(np.median(r.solve_us)) for r in group)
        for r in sorted(group, key=lambda r: float(np.median(r.solve_us))):
            med = float(np.median(r.solve_us))
            step = f"{np.median(r.step_us):8.1f}" if r.step_us is not None else f"{'':8s}"
            its = f"{np.median(r.iterations):12.0f}" if np.any(r.iterations > 0) else f"{'not reported':>12s}"
            print(
                f"{r.backend:24s} {N:3d} {med:10.1f} {np.percentile(r.solve_us, 95):9.1f} {step}"
                f" {its} {r.error:8.1e} {r.error_exact:8.1e} {r.failures:4d}"
                f" {med / best:9.2f}"
            )
        print()


def print_ratios(rows: list[Row]) -> None:
    """The hot paths against OSQP and DAQP at N = 5, and their growth from N = 5 to 50."""
    for hot in (FAST, FAST_AS):
        fast = {r.N: float(np.median(r.solve_us)) for r in rows if r.backend == hot}
        if 5 in fast:
            for other in ("osqp", "qpsolvers:daqp"):
                o = [float(np.median(r.solve_us)) for r in rows if r.backend == other and r.N == 5]
                if o:
                    print(f"N = 5: median {other} / {hot} = {o[0] / fast[5]:.1f}")
            if 50 in fast:
                print(f"{hot}: median time(N=50) / time(N=5) = {fast[50] / fast[5]:.2f}")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run: 60 samples, N in {1, 5, 50}")
    ap.add_argument("--N", type=int, nargs="+", help="horizons (default 1 2 5 10 20 50)")
    ap.add_argument("--backends", nargs="+", help="backend names (default: every available one)")
    ap.add_argument("--samples", type=int, help="samples along the trajectory (default 300)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--eps", type=float, default=1e-6, help="eps_abs = eps_rel of every backend (default 1e-6)"
    )
    ap.add_argument(
        "--part",
        choices=("windows", "loop", "both"),
        default="both",
        help="the backends on the windows alone, the MHE in the loop, or both (default)",
    )
    return ap.parse_args(argv)


def loop_comparison(backends: list[str], horizons: tuple[int, ...], samples: int, seed: int) -> list[str]:
    """The MHE in the loop on every backend and N (see the module docstring): the report section."""
    kind = CASE_KINDS["comparison"]
    rows: list[dict[str, object]] = []
    params: dict[str, dict[str, object]] = {}
    for N in horizons:
        for name in backends:
            case = f"solver={name},N={N}"
            p = kind.validate(
                {"profile": LOOP_PROFILE, "duration": samples * LOOP_TS, "solver": name,
                 "estimator_options": {"N": N}, "kkt_every": 1 if samples <= 100 else 5}
            )  # fmt: skip
            metrics = kind.run(seed=seed, **p).metrics
            params[case] = p
            axes = {"case": case, "solver": name, "estimator_options.N": N, "seed": seed}
            rows += [{**axes, "metric": k, "value": v} for k, v in metrics.items()]
            print(
                f"  {name}, N = {N}: step p50 {metrics.get('step_time_p50_us', float('nan')):.1f} us",
                flush=True,
            )
    return comparison_section(FigureInput(pd.DataFrame(rows), {}, params, out_dir=Path(".")))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    samples = args.samples or (60 if args.quick else 300)
    if args.part in ("windows", "both"):
        horizons = tuple(args.N or ((1, 5, 50) if args.quick else HORIZONS))
        windows_table(
            args, horizons, samples, args.backends or (solvers.available_solvers() + [FAST, FAST_AS])
        )
    if args.part in ("loop", "both"):
        horizons = tuple(args.N or ((2,) if args.quick else LOOP_HORIZONS))
        backends = [b for b in (args.backends or solvers.available_solvers()) if b not in (FAST, FAST_AS)]
        print(f"\nMHE in the loop, {samples} samples of {LOOP_PROFILE}:", flush=True)
        print("\n".join(loop_comparison(backends, horizons, samples, args.seed)))


def windows_table(
    args: argparse.Namespace, horizons: tuple[int, ...], samples: int, backends: list[str]
) -> None:
    """Every backend on the MHE-shaped windows alone (the first part of the module docstring)."""
    settings = SolverSettings(eps_abs=args.eps, eps_rel=args.eps, max_iter=200, warm_start=True)
    ref_settings = SolverSettings(eps_abs=1e-10, eps_rel=1e-10, warm_start=False)
    exact_settings = replace(ref_settings, options={"method": "active-set"})
    d = DriveData()
    rows: list[Row] = []
    skipped: dict[str, str] = {}
    for N in horizons:
        rng = np.random.default_rng(args.seed)
        problems = [StagedQP(**w) for w in windows(N, samples + N, d, rng)]
        refs = [solvers.solve(p, "clarabel", ref_settings).x for p in problems]
        exact = exact_references(N, problems, exact_settings)
        ref_gap = max(rel_x_error(r, e) for r, e in zip(refs, exact))
        active = np.mean([_bounds_active(p, r) for p, r in zip(problems, refs)])
        print(
            f"N = {N}: {len(problems)} windows, bounds active in {100 * active:.0f} % of them,"
            f" Clarabel at 1e-10 within {ref_gap:.1e} of the exact KKT points",
            flush=True,
        )
        for name in backends:
            try:
                row = run_backend(name, N, problems, refs, exact, settings)
            except ImportError as exc:  # backend listed but its module or package is missing
                skipped[name] = str(exc)
                continue
            rows.append(row)
            print(f"  {name}: median {np.median(row.solve_us):.1f} us", flush=True)
    print()
    print_table(rows, horizons)
    print_ratios(rows)
    for name, why in skipped.items():
        print(f"skipped {name}: {why}")


if __name__ == "__main__":
    main()

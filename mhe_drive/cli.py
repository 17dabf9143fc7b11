"""The ``mhe-drive`` console script: list, run, report, estimate, simulate, bench, export.

Every user mistake (a bad experiment file, option, log or motor file) ends with exit code 2
and one line on stderr; a run whose cases raised ends with 1 (their tracebacks are kept in
the results folder); an interrupted run ends with 130 and can be resumed.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from mhe_drive.commands import (
    EXIT_FAILED,
    add_limit_flags,
    add_progress_flags,
    add_simulate,
    check_writable,
    cmd_estimate,
    cmd_simulate,
    limits_of,
    version_line,
    write_bench_outputs,
)
from mhe_drive.errors import MheDriveError
from mhe_drive.export.command import add_export, cmd_export
from solvers.errors import InvalidSettingsError, SolverUnavailableError, UnknownSolverError

if TYPE_CHECKING:
    from mhe_drive.experiments.config import ExperimentConfig
    from mhe_drive.experiments.results import ResultsDir

#: errors that are the user's mistake: one line, exit code 2
USER_ERRORS: tuple[type[Exception], ...] = (
    MheDriveError,
    UnknownSolverError,
    SolverUnavailableError,
    InvalidSettingsError,
)
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (and exit code 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


RUN_EXAMPLES = """\
examples:
  mhe-drive run experiments/quickstart.toml
  mhe-drive run quickstart                          # an installed experiment, from any directory
  mhe-drive run experiments/solver_comparison.toml --quick --jobs 2
  mhe-drive run experiments/paper001_horizon_sweep.toml --check
  mhe-drive run experiments/paper001_horizon_sweep.toml --out results/horizon --save-series
  mhe-drive run --resume results/horizon            # after Ctrl-C or a kill: only the missing cases
  mhe-drive run experiments/quickstart.toml --executor dask --scheduler tcp://10.0.0.5:8786
"""

ESTIMATE_EXAMPLES = """\
examples:
  mhe-drive estimate bench_log.csv --motor motor.toml --estimator mhe --out est.csv
  mhe-drive estimate examples/sample_log.csv --motor examples/motor.toml --estimator mhe \\
      --truth examples/sample_truth.csv --skip 0.05 --out est.csv
  mhe-drive estimate run.npz --motor motor.toml --estimator mhe --solver osqp --set N=3 --out est.csv
  mhe-drive estimate run.csv --motor motor.toml --estimator direct --init-from-truth --out est.csv

log (CSV or NPZ): t [s, uniform], v_alpha, v_beta [V, average over [t_k, t_k+1)],
  i_a, i_b, i_c [A at t_k; leave out the column of a phase without a sensor],
  optional theta [rad, electrical] and omega [rad/s, electrical] (ground truth).
motor file (TOML): n_p = 5, R = 0.4, L_d = 10.5e-3, L_q = 12.9e-3, psi_f = 0.3491 (SI).
output CSV: t, the estimates, status (ok/flagged), locked (1/0, empty if not reported), solve_time.
exit codes: 0 done (a warning line on stderr if the estimate never locked or lost lock),
  1 the estimator raised mid-run (rows up to that sample written), 2 a user mistake.
"""

REPORT_EXAMPLES = """\
examples:
  mhe-drive report results/quickstart-20260101-120000
"""

LIST_EXAMPLES = """\
examples:
  mhe-drive list
  mhe-drive list --experiments path/to/experiments
"""

BENCH_EXAMPLES = """\
examples:
  mhe-drive bench                       # every available estimator, default solvers
  mhe-drive bench --estimator mhe --solver osqp --solver clarabel --N 1 3 5
  mhe-drive bench --samples 4000 --repeats 5
  mhe-drive bench --estimator mhe --solver osqp --csv bench.csv --json bench.json
"""


def _add_list(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="estimators, solvers and experiments available here",
        epilog=LIST_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--experiments",
        help="folder of experiment files (default: ./experiments if there is one, else the installed files)",
    )


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run an experiment file (sweeps, seeds, parallel, resumable)",
        description="Run every case and seed of an experiment file and write a results folder: "
        "config, metadata, the long table (CSV, Parquet), figures and a Markdown report.",
        epilog=RUN_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "experiment",
        nargs="?",
        help="experiment file (TOML), or the name of an installed one (see mhe-drive list); "
        "optional with --resume",
    )
    p.add_argument("--quick", action="store_true", help="the file's quick form ([quick] overrides)")
    p.add_argument("--check", action="store_true", help="validate every case and exit, run nothing")
    p.add_argument("--out", help="results folder (default: results/<name>-<UTC timestamp>)")
    p.add_argument(
        "--force", action="store_true", help="overwrite a non-empty --out (the run's own files in it)"
    )
    p.add_argument(
        "--resume", metavar="DIR", help="finish an interrupted run in DIR (only missing cases run)"
    )
    p.add_argument("--jobs", type=int, default=1, help="local worker processes (default: %(default)s)")
    p.add_argument("--executor", choices=("local", "dask"), default="local", help="where cases run")
    p.add_argument("--scheduler", help="Dask scheduler address for --executor dask, e.g. tcp://host:8786")
    p.add_argument("--save-series", action="store_true", help="keep every seed's time series (NPZ)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true", help="write the table but no figures or report")
    add_limit_flags(p)


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="rebuild the table, figures and report of a results folder",
        epilog=REPORT_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("results", help="results folder written by mhe-drive run")


def _add_estimate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimate",
        help="run an estimator on a recorded log",
        description="Run an estimator offline on a recorded log and write its estimates as CSV "
        "(t, theta_hat, omega_hat or i_alpha_hat, i_beta_hat, status, solve_time); with ground "
        "truth in the log, print the error metrics.",
        epilog=ESTIMATE_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="recorded log, .csv or .npz")
    p.add_argument("--motor", required=True, help="motor parameters (TOML: n_p, R, L_d, L_q, psi_f)")
    p.add_argument(
        "--estimator", required=True, help="mhe, af-observer, virtual-flux, linear-observer, direct"
    )
    p.add_argument("--solver", help="QP backend for optimization-based estimators (see mhe-drive list)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="estimator option (TOML value: N=3, rho=0.01, mode='fir'); repeatable",
    )
    p.add_argument("--init-from-truth", action="store_true", help="start from the log's first theta/omega")
    p.add_argument(
        "--truth",
        metavar="FILE",
        help="ground truth for the metrics only (CSV/NPZ: t, theta, omega); the estimator never sees it",
    )
    p.add_argument(
        "--skip", type=float, default=0.0, help="start-up interval left out of the metrics [s] (default: 0)"
    )
    p.add_argument("--out", required=True, help="output CSV")
    add_limit_flags(p)
    add_progress_flags(p)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="per-sample turnaround of the estimators and solvers",
        description="Time each estimator's step on one simulated run (open loop, sensor feedback), "
        "median and 95th percentile per sample, and the ratio to the active-flux observer timed in "
        "the same process.",
        epilog=BENCH_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--estimator", action="append", help="estimator to time (repeatable; default: all available)"
    )
    p.add_argument("--solver", action="append", help="QP backend (repeatable; default: the estimator's own)")
    p.add_argument("--N", type=int, nargs="*", help="MHE horizons (default: the MHE's default)")
    p.add_argument("--samples", type=int, default=2000, help="samples per run (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="runs per configuration (default: %(default)s)")
    p.add_argument("--drive", default="andersson2018", help="drive parameter set (default: %(default)s)")
    p.add_argument("--csv", metavar="FILE", help="also write the table as CSV (one row per configuration)")
    p.add_argument("--json", metavar="FILE", help="also write the table and the run's settings as JSON")
    add_progress_flags(p)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand (usage errors: one line, exit code 2)."""
    parser = _Parser(
        prog="mhe-drive",
        description="Optimization-based state estimation for PMSM drives: experiments, offline "
        "estimation on recorded logs, benchmarks.",
    )
    parser.add_argument("--version", action="version", version=version_line())
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_add_list, _add_run, _add_report, _add_estimate, add_simulate, _add_bench, add_export):
        add(sub)
    return parser


# -- list ----------------------------------------------------------------------------------


def cmd_list(args: argparse.Namespace) -> int:
    from mhe_drive.estimators.registry import ESTIMATORS, available_estimators
    from mhe_drive.experiments import config as config_module
    from mhe_drive.experiments.cases import KIND_MODULES, case_kinds_of
    from solvers import available_solvers

    print("estimators:")
    available = set(available_estimators())
    for name, entry in ESTIMATORS.items():
        state = "" if name in available else "  [not available in this checkout]"
        print(f"  {name:16s} {entry.description}{state}")
    print("\nsolvers available here:")
    print("  " + ", ".join(available_solvers()))
    print("\ncase kinds:")
    for prefix in KIND_MODULES:
        try:
            kinds = case_kinds_of(prefix)
        except (ImportError, MheDriveError) as exc:  # a module that cannot import here is listed
            print(f"  {prefix}.*  [does not import: {_one_line(exc)}]")
            continue
        for kind_name, kind in kinds.items():
            first = kind.doc.strip().splitlines()[0] if kind.doc.strip() else ""
            print(f"  {prefix + '.' + kind_name:32s} {first}")
    folder = _list_folder(args.experiments)
    print(f"\nexperiments in {folder}/:")
    files = sorted(folder.glob("*.toml")) if folder.is_dir() else []
    if not files:
        print("  (none)")
    for path in files:
        try:
            cfg = config_module.load_experiment(path)
        except MheDriveError as exc:
            print(f"  {path.name:32s} [invalid: {_one_line(exc)}]")
            continue
        text = cfg.description.split(": ")[0]
        print(f"  {path.name:32s} {cfg.kind:28s} {text if len(text) <= 72 else text[:69] + '...'}")
    return 0


def _list_folder(given: str | None) -> Path:
    """``--experiments``, else ``./experiments``, else the experiment files installed with the package."""
    from mhe_drive.experiments.catalog import experiments_dir

    if given is not None:
        return Path(given)
    here = Path("experiments")
    installed = experiments_dir()
    return here if here.is_dir() or installed is None else installed


# -- run and report ------------------------------------------------------------------------


def _default_out(name: str, quick: bool) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    return Path("results") / f"{name}{'-quick' if quick else ''}-{stamp}"


def _run_config(args: argparse.Namespace) -> ExperimentConfig:
    """The configuration to run: the experiment file's, or the one stored in ``--resume DIR``."""
    from mhe_drive.errors import ConfigError
    from mhe_drive.experiments.catalog import resolve_experiment
    from mhe_drive.experiments.config import load_experiment
    from mhe_drive.experiments.results import ResultsDir

    if args.experiment is None and args.resume is None:
        raise ConfigError("give an experiment file, or --resume DIR")
    if args.resume is not None and args.out is not None:
        raise ConfigError("--resume DIR writes into DIR; leave out --out")
    if args.resume is not None and args.force:
        raise ConfigError("--force overwrites a folder for a new run; --resume keeps DIR's results")
    if args.experiment is not None:
        return load_experiment(resolve_experiment(args.experiment), quick=args.quick)
    config = ResultsDir(args.resume).load_config()
    if args.quick and not config.quick:
        raise ConfigError(f"--quick: the run in {args.resume!r} is the full form")
    return config


def _print_figure_failures(failures: Sequence[tuple[str, str]]) -> None:
    for name, message in failures:
        print(f"warning: figure {name!r} failed: {message}", file=sys.stderr)


def _print_problems(results: ResultsDir) -> None:
    """One warning line per case with a problem (flagged samples, lost lock, ...)."""
    from mhe_drive.experiments.problems import find_problems

    for found in find_problems(results.load_table(), results.case_params()):
        print(found.line(), file=sys.stderr)


def cmd_run(args: argparse.Namespace) -> int:
    if args.jobs > 1 and args.executor == "local" and args.experiment is not None and not args.check:
        from mhe_drive.experiments.catalog import resolve_experiment
        from mhe_drive.experiments.workers import start_fork_server_early

        start_fork_server_early(resolve_experiment(args.experiment))
    from mhe_drive.experiments.runner import run_experiment

    config = _run_config(args)
    limits = limits_of(args)
    if args.check:
        cases = config.expand(limits)
        print(
            f"{config.name}: ok, {len(cases)} case(s) x {len(config.seeds)} seed(s) = "
            f"{len(cases) * len(config.seeds)} run(s) of {config.kind}"
        )
        return 0
    resume = args.resume is not None
    out = Path(args.resume) if resume else Path(args.out or _default_out(config.name, config.quick))
    results, summary = run_experiment(
        config,
        out,
        resume=resume,
        force=args.force,
        limits=limits,
        jobs=args.jobs,
        executor=args.executor,
        scheduler=args.scheduler,
        save_series=args.save_series,
        progress=not args.no_progress,
    )
    results.write_table(results.assemble_table())
    if summary.interrupted:
        print(
            f"interrupted: {summary.done} of {summary.total} runs finished and kept in {out}; "
            f"finish with: mhe-drive run --resume {out}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if not args.no_report:
        from mhe_drive.experiments.report import build_report  # matplotlib only when drawing

        outcome = build_report(results)
        _print_figure_failures(outcome.figures.failures)
        for found in outcome.problems:
            print(found.line(), file=sys.stderr)
    else:
        _print_problems(results)
    print(f"{config.name}: {summary.done} of {summary.total} runs finished ({summary.ran} now) -> {out}")
    print(f"  table: {out / 'results.csv'}, {out / 'results.parquet'}")
    if not args.no_report:
        print(f"  report: {out / 'report.md'}")
    for case_id, seed, path in summary.failed:
        print(f"failed: case {case_id}, seed {seed}: traceback in {path}", file=sys.stderr)
    return EXIT_FAILED if summary.failed else 0


def cmd_report(args: argparse.Namespace) -> int:
    from mhe_drive.experiments.report import build_report
    from mhe_drive.experiments.results import ResultsDir

    results = ResultsDir(args.results)
    results.load_config()  # a clear error if this is not a results folder
    for case_id, seed, path, problem in results.damaged_cases():
        print(f"warning: case {case_id}, seed {seed}: {path} is {problem}; left out", file=sys.stderr)
    results.write_table(results.assemble_table())
    outcome = build_report(results)
    _print_figure_failures(outcome.figures.failures)
    for found in outcome.problems:
        print(found.line(), file=sys.stderr)
    print(f"{outcome.path} ({len(outcome.figures.figures)} figures, {outcome.missing} runs missing)")
    return EXIT_FAILED if outcome.figures.failures else 0


# -- bench ---------------------------------------------------------------------------------


def cmd_bench(args: argparse.Namespace) -> int:
    from mhe_drive.experiments.bench import run_bench
    from mhe_drive.experiments.progress import wants_progress

    check_writable("--csv", args.csv)
    check_writable("--json", args.json)
    report = run_bench(
        estimators=args.estimator,
        solvers=args.solver,
        horizons=args.N,
        samples=args.samples,
        repeats=args.repeats,
        drive=args.drive,
        stream=sys.stdout,
        progress=wants_progress(args.progress, args.no_progress),
    )
    write_bench_outputs(args, report)
    return 0


COMMANDS = {
    "list": cmd_list,
    "run": cmd_run,
    "report": cmd_report,
    "estimate": cmd_estimate,
    "simulate": cmd_simulate,
    "bench": cmd_bench,
    "export": cmd_export,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except USER_ERRORS as exc:
        print(f"mhe-drive {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"mhe-drive {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError as exc:  # only past the limits of mhe_drive.limits (--max-memory, --no-limits)
        print(f"mhe-drive {args.command}: error: out of memory ({_one_line(exc)})", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())

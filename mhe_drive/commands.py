"""Parts of the ``mhe-drive`` console script beside its core commands: the ``simulate``
subcommand (a recorded log from the CLI), the files ``bench --csv/--json`` writes, and options
shared by several subcommands (``--progress``/``--no-progress``, outputs checked before any
work, ``--version``). :mod:`mhe_drive.cli` builds the parser and dispatches.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mhe_drive.drive.parameters import MotorParameters
    from mhe_drive.experiments.bench import BenchReport
    from mhe_drive.experiments.progress import SampleProgress
    from mhe_drive.limits import Limits

#: exit status of a command whose work failed (a user error is 2, argparse's)
EXIT_FAILED = 1

SIMULATE_EXAMPLES = """\
examples:
  mhe-drive simulate --out run.csv --truth truth.csv --motor-out motor.toml
  mhe-drive simulate --drive preindl2020 --profile preindl2020-speed --duration 0.5 --out run.npz
  mhe-drive simulate --no-encoder --out bench.csv --truth truth.csv --motor-out motor.toml
  mhe-drive estimate bench.csv --motor motor.toml --estimator mhe --truth truth.csv --out est.csv

The log has the columns of mhe-drive estimate (see mhe-drive estimate --help): t, v_alpha,
  v_beta, the sensed phase currents, and the encoder's theta, omega (unless --no-encoder).
"""


def add_limit_flags(p: argparse.ArgumentParser) -> None:
    """``--max-memory GB`` and ``--no-limits`` of the commands that size memory by their options."""
    p.add_argument(
        "--max-memory",
        type=float,
        metavar="GB",
        help="memory limit of the estimate checked before running (default: half the machine's)",
    )
    p.add_argument("--no-limits", action="store_true", help="do not check horizons and sweep sizes")


def limits_of(args: argparse.Namespace) -> Limits:
    """The :class:`~mhe_drive.limits.Limits` the flags of :func:`add_limit_flags` ask for."""
    from mhe_drive.limits import Limits

    return Limits.from_options(args.max_memory, args.no_limits)


def add_progress_flags(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress``: a bar on stderr, drawn by default only on a terminal."""
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--progress", action="store_true", help="progress bar on stderr even if it is not a terminal"
    )
    group.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a drive on its sensors and write the run as a recorded log",
        description="Run a profile on a named drive (sensor-fed control, no estimator) and write "
        "the run in the log format that mhe-drive estimate reads; optionally the true angle and "
        "speed and the motor file beside it.",
        epilog=SIMULATE_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--drive", default="andersson2018", help="drive parameter set (default: %(default)s)")
    p.add_argument("--profile", help="test profile (default: the drive's first; see mhe-drive list)")
    p.add_argument("--duration", type=float, help="run length [s] (default: the profile's)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default: %(default)s)")
    p.add_argument("--no-encoder", action="store_true", help="leave theta and omega out of the log")
    p.add_argument("--out", required=True, help="the log, .csv or .npz")
    p.add_argument("--truth", metavar="FILE", help="also write t, theta, omega (.csv or .npz) for --truth")
    p.add_argument("--motor-out", metavar="FILE", help="also write the drive's motor file (TOML) for --motor")


def version_line() -> str:
    """``mhe-drive X.Y.Z`` from the installed distribution's metadata."""
    import mhe_drive

    return f"mhe-drive {mhe_drive.__version__}"


def sample_progress(args: argparse.Namespace) -> SampleProgress:
    from mhe_drive.experiments.progress import SampleProgress, wants_progress

    return SampleProgress(args.estimator, wants_progress(args.progress, args.no_progress))


def check_writable(option: str, path: str | None) -> None:
    """A file ``path`` can be made where it is asked for (its folder exists), before any work."""
    from mhe_drive.errors import ConfigError

    if path is not None and not Path(path).resolve().parent.is_dir():
        raise ConfigError(f"{option} {path!r}: folder {str(Path(path).parent)!r} does not exist")


def write_bench_outputs(args: argparse.Namespace, report: BenchReport) -> None:
    """``bench --csv FILE`` and ``--json FILE``: the table in machine-readable form."""
    from mhe_drive.errors import ConfigError

    outputs = (("--csv", args.csv, report.write_csv), ("--json", args.json, report.write_json))
    for option, path, write in outputs:
        if path is None:
            continue
        try:
            write(path)
        except OSError as exc:
            raise ConfigError(f"{option} {path!r}: cannot write ({exc.strerror})") from exc


def cmd_simulate(args: argparse.Namespace) -> int:
    from mhe_drive.drive.sets import drive_parameters
    from mhe_drive.errors import ConfigError
    from mhe_drive.experiments.make_log import check_suffix, simulate_log, write_motor, write_truth

    check_suffix("--out", args.out)
    if args.truth is not None:
        check_suffix("--truth", args.truth)
    for option, path in (("--out", args.out), ("--truth", args.truth), ("--motor-out", args.motor_out)):
        check_writable(option, path)
    drive = drive_parameters(args.drive)
    result = simulate_log(
        args.drive, args.profile, duration=args.duration, seed=args.seed, encoder=not args.no_encoder
    )
    writes: list[tuple[str, str | None, Callable[[str], None]]] = [
        ("--out", args.out, result.to_log),
        ("--truth", args.truth, lambda path: write_truth(path, result)),
        ("--motor-out", args.motor_out, lambda path: write_motor(path, drive.motor, drive.inverter)),
    ]
    for option, target, write in writes:
        if target is None:
            continue
        try:
            write(target)
        except OSError as exc:
            raise ConfigError(f"{option} {target!r}: cannot write ({exc.strerror})") from exc
    print(f"{result.drive}, {result.profile}: {result.t.size} samples, Ts = {result.Ts:g} s -> {args.out}")
    return 0


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"key=value"`` -> ``(key, value)``; the value is read as TOML, else kept as a string."""
    from mhe_drive.errors import ConfigError

    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def estimate_options(args: argparse.Namespace, motor: MotorParameters) -> dict[str, Any]:
    """The options of ``estimate``'s estimator: the compensation of the inverter's voltage error
    the motor file's ``[inverter]`` gives (:func:`~mhe_drive.estimators.registry.inverter_options`),
    under the ``--set KEY=VALUE`` options."""
    from mhe_drive.errors import ConfigError
    from mhe_drive.estimators.registry import ESTIMATORS, inverter_options
    from mhe_drive.experiments.motor_file import load_inverter

    if args.estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator {args.estimator!r}: allowed values are {sorted(ESTIMATORS)}")
    options = dict(parse_assignment(item) for item in args.set)
    return {**inverter_options(args.estimator, motor, load_inverter(args.motor)), **options}


def cmd_estimate(args: argparse.Namespace) -> int:
    """``mhe-drive estimate``: an estimator run on a recorded log (:mod:`mhe_drive.experiments.offline`)."""
    from mhe_drive.errors import ConfigError
    from mhe_drive.estimators.registry import ESTIMATORS
    from mhe_drive.experiments.folder import check_output_path
    from mhe_drive.experiments.motor_file import load_motor
    from mhe_drive.experiments.offline import estimate_log, write_estimates
    from mhe_drive.limits import check_estimator

    check_output_path(args.out, {"log": args.log, "--motor": args.motor, "--truth": args.truth})
    motor = load_motor(args.motor)
    options = estimate_options(args, motor)
    if args.solver is not None:
        if args.estimator in ESTIMATORS and not ESTIMATORS[args.estimator].takes_solver:
            raise ConfigError(f"--solver: estimator {args.estimator!r} solves no QP")
        if "solver" in options and options["solver"] != args.solver:
            raise ConfigError(
                f"--solver {args.solver!r} and --set solver={options['solver']!r} disagree; give one"
            )
        options["solver"] = args.solver
    check_estimator(args.estimator, options, limits_of(args))
    progress = sample_progress(args)
    run = estimate_log(
        args.log,
        motor,
        args.estimator,
        options,
        init_from_truth=args.init_from_truth,
        truth=args.truth,
        skip=args.skip,
        on_step=progress,
    )
    progress.close()
    try:
        write_estimates(args.out, run)
    except OSError as exc:
        raise ConfigError(f"--out {args.out!r}: cannot write ({exc.strerror})") from exc
    if run.failure is not None:
        print(
            f"mhe-drive estimate: error: {run.failure.message()}; {run.n} rows written to {args.out}",
            file=sys.stderr,
        )
        return EXIT_FAILED
    print(f"{args.estimator} on {Path(args.log).name}: {run.n} samples -> {args.out}")
    for name, value in run.metrics.items():
        print(f"  {name} = {value:.6g}" if value == value else f"  {name} = not reported")
    warning = run.lock.warning(float(run.t[0])) if run.lock is not None and run.n else None
    if warning is not None:
        print(warning, file=sys.stderr)
    return 0

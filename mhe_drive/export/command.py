"""``mhe-drive export``: a tuned estimator written as a C99 library (:mod:`mhe_drive.export`).

The estimator is built as ``mhe-drive estimate`` builds it: the motor file's nameplate, the
compensation its ``[inverter]`` table gives, then the ``--set`` options; ``--Ts`` is the
controller's sample period. The two files go into ``--out`` (created); files already there
are only replaced with ``--force``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

EXPORT_EXAMPLES = """\
examples:
  mhe-drive export --estimator af-observer --motor motor.toml --Ts 1e-4 --out c_export
  mhe-drive export --estimator mhe --motor motor.toml --Ts 125e-6 --set N=5 --precision float --out fw/mhe
  mhe-drive export --estimator mhe --motor motor.toml --Ts 1e-4 --set pll_bandwidth=50.0 --out lib --force

writes DIR/mhed_<estimator>.h (state, inputs and outputs structs; init, reset, step) and
  DIR/mhed_<estimator>.c: C99, no dynamic memory, only <math.h>; every tuned number commented
  with its origin (the option given, or the default's rule).
"""


#: how ``inverter_options`` derives its options from the motor file's ``[inverter]`` table
_INVERTER_RULES = {
    "inverter_dv": "the motor file's [inverter]: dead_time f_sw V_dc + V_on",
    "inverter_drop": "the motor file's [inverter]: dead_time f_sw V_dc + V_on",
    "inverter_band": "compensation_band psi_f / L_d with the motor file's [inverter] (docs/defaults.md)",
}


def add_export(sub: argparse._SubParsersAction) -> None:
    """The ``export`` subcommand's parser."""
    p = sub.add_parser(
        "export",
        help="write a tuned estimator as a C99 library for a drive controller",
        description="Build an estimator from a motor file and options, as mhe-drive estimate does, "
        "and write its step as a self-contained C99 library (one header, one source file).",
        epilog=EXPORT_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--estimator", required=True, help="estimator to export (see mhe-drive list)")
    p.add_argument("--motor", required=True, help="motor parameters (TOML: n_p, R, L_d, L_q, psi_f)")
    p.add_argument("--Ts", required=True, type=float, help="sample period of the controller [s]")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="estimator option (TOML value: N=5, pll_bandwidth=50.0); repeatable",
    )
    p.add_argument("--precision", default="double", help="real type: double or float (default: %(default)s)")
    p.add_argument("--out", required=True, help="folder for the two files (created)")
    p.add_argument("--force", action="store_true", help="replace the library's files already in --out")


def cmd_export(args: argparse.Namespace) -> int:
    """Write the library; one line per file on stdout."""
    from mhe_drive.commands import parse_assignment
    from mhe_drive.errors import ConfigError
    from mhe_drive.estimators.registry import inverter_options
    from mhe_drive.experiments.motor_file import load_inverter, load_motor
    from mhe_drive.export import EXPORTERS, export_estimator

    if args.estimator not in EXPORTERS:
        raise ConfigError(f"--estimator {args.estimator!r}: exported are {sorted(EXPORTERS)}")
    if not (math.isfinite(args.Ts) and args.Ts > 0):
        raise ConfigError(f"--Ts {args.Ts!r}: must be a sample period > 0 [s]")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out!r}: exists and is not a folder")
    motor = load_motor(args.motor)
    given = dict(parse_assignment(item) for item in args.set)
    derived = inverter_options(args.estimator, motor, load_inverter(args.motor))
    rules = {name: _INVERTER_RULES[name] for name in derived if name not in given}
    options = {**derived, **given}
    lib = export_estimator(args.estimator, motor, args.Ts, options, args.precision, rules)
    targets = [out / f"{lib.name}.h", out / f"{lib.name}.c"]
    present = [str(t) for t in targets if t.exists()]
    if present and not args.force:
        raise ConfigError(f"--out {args.out!r}: {', '.join(present)} exist; give --force to replace them")
    try:
        written = lib.write(out)
    except OSError as exc:
        raise ConfigError(f"--out {args.out!r}: cannot write ({exc.strerror})") from exc
    for path in written:
        print(f"{path} ({path.stat().st_size} bytes)")
    print(f"{args.estimator}, {lib.precision}, Ts = {args.Ts:g} s: call {lib.name}_init once, "
          f"{lib.name}_step once per sample (see {written[0].name})")  # fmt: skip
    return 0

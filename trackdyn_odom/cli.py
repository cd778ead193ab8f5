"""The ``trackdyn-odom`` command: one console script with subcommands.

``trackdyn-odom simulate`` runs both models offline on a track-speed CSV; ``trackdyn-odom bench``
prints benchmark figures as JSON. Errors in the user's input exit with status 2 and one line on
stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

PROG = "trackdyn-odom"


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _add_params_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="YAML",
                   help="parameter file (default: the bundled config/sand.yaml, paper Table 1)")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a parameter by its dotted name, e.g. "
                        "terrain.lateral_shear_ratio=0.4 (repeatable)")


def load_params(args: argparse.Namespace):
    """Model parameters from --params/--set (bundled sand.yaml by default); node parameters
    in the same file are accepted and returned, so one file serves the node and the tools."""
    from .parameters import NODE_KEYS, load, parse_assignments, validate_node_values
    from .resources import config_path

    path = args.params if args.params else config_path("sand.yaml")
    params, extras = load(path, parse_assignments(args.set), NODE_KEYS)
    return params, validate_node_values(extras)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .resources import data_path
    from .simulate import read_inputs_csv, simulate, summary, write_trajectories_csv

    if args.rate <= 0 or args.rate != args.rate:
        raise CliError(f"--rate {args.rate:g}: must be a positive number of Hz")
    params, _ = load_params(args)
    source = args.input if args.input else data_path("example_drive.csv")
    t, ul, ur = read_inputs_csv(sys.stdin if str(source) == "-" else source)
    traj = simulate(params, t, ul, ur, args.rate)
    if args.output == "-":
        write_trajectories_csv(traj, sys.stdout)
        print(summary(traj), file=sys.stderr)
        return 0
    if args.output:
        try:
            write_trajectories_csv(traj, args.output)
        except OSError as exc:
            raise CliError(f"cannot write {args.output}: {exc.strerror}") from None
    print(summary(traj) + (f" -> {args.output}" if args.output else ""))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_benchmarks

    import json

    report = run_benchmarks(hours=args.hours, accuracy_runs=not args.no_accuracy,
                            node_seconds=args.node_seconds)
    text = json.dumps(report, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Tracked-vehicle odometry from sprocket speeds with a steering "
                               "dynamics model (Jia et al. 2024), and its kinematic baseline.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("simulate", help="run both models offline on a track-speed CSV",
                       description="Run the dynamics model and the kinematic baseline on held "
                                   "track speeds from a CSV (header t,u_l,u_r in s and m/s). "
                                   "Without --input, a bundled 90 s example drive is used.")
    _add_params_args(p)
    p.add_argument("--input", metavar="CSV", help="input CSV, '-' for stdin "
                                                  "(default: the bundled example drive)")
    p.add_argument("--output", metavar="CSV", help="output CSV ('-' for stdout): t,dyn_x,dyn_y,"
                   "dyn_theta,dyn_vx,dyn_vy,dyn_omega,kin_x,kin_y,kin_theta")
    p.add_argument("--rate", type=float, default=100.0, help="model rate [Hz] (default 100)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="benchmark the models and print JSON",
                       description="Dynamics vs kinematic steps/s over 100 Hz random inputs, "
                                   "cold and warm start, and the integrator's accuracy.")
    p.add_argument("--hours", type=float, default=1.0,
                   help="length of the random drive in hours (default 1)")
    p.add_argument("--no-accuracy", action="store_true",
                   help="skip the accuracy runs (50x finer reference)")
    p.add_argument("--node-seconds", type=float, default=20.0,
                   help="length of the node CPU/latency measurement (0 skips it; default 20)")
    p.add_argument("--output", metavar="JSON", help="also write the report here")
    p.set_defaults(func=cmd_bench)

    sub.add_parser("node", help="run the ROS 2 odometry node (what `ros2 run trackdyn_odom node` "
                                "runs): trackdyn-odom node [--ros-args ...]", add_help=False)
    for extra in EXTRA_COMMANDS:
        extra(sub)
    return parser


#: Functions adding more subcommands (node, bag replay, ...), registered by later modules.
EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def main(argv: Sequence[str] | None = None) -> int:
    from .parameters import ParameterError
    from .simulate import InputError

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["node"]:
        # everything after `node` belongs to ROS (--ros-args ...), not to argparse
        from .node import main as node_main

        return node_main([f"{PROG} node", *argv[1:]])
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ParameterError, InputError) as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())

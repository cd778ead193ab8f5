"""The ``trackdyn-odom`` command: one console script with subcommands.

``trackdyn-odom simulate`` runs both models offline on a track-speed CSV; ``trackdyn-odom bench``
prints benchmark figures as JSON. Errors in the user's input exit with status 2 and one line on
stderr, never a traceback.

One module per subcommand, each with ``HELP`` and ``DESCRIPTION`` (its line in the command list
and its ``--help`` text), ``add_arguments(parser)`` and ``main(args) -> int``; ``common.py``
holds what they share, ``pinning.py`` the re-start with pinned maths. This module builds the
parser from them and runs a command.
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from . import (bench, calibrate, demo, evaluate, node, params, play, record, replay, scenario,
               simulate, warmup)
from .common import PROG, CliError, _check_outputs_are_not_inputs, load_params, _one_line
from .pinning import PINNED_GLIBC_TUNABLE, PINNED_MATH_ENV, pinned_math_env, reexec_pinned

__all__ = ["COMMANDS", "PROG", "CliError", "build_parser", "load_params", "main", "warmup_main",
           "PINNED_GLIBC_TUNABLE", "PINNED_MATH_ENV", "pinned_math_env"]

#: the subcommands in the order of ``--help``'s list, each a module of this package
COMMANDS = {"simulate": simulate, "bench": bench, "scenario": scenario, "replay": replay,
            "calibrate": calibrate, "evaluate": evaluate, "play": play, "record": record,
            "demo": demo, "warmup": warmup, "node": node, "params": params}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="Tracked-vehicle odometry from sprocket speeds with a steering "
                               "dynamics model (Jia et al. 2024), and its kinematic baseline.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.HELP, description=command.DESCRIPTION,
                           add_help=getattr(command, "ADD_HELP", True))
        command.add_arguments(p)
        p.set_defaults(func=command.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    if argv is None:
        reexec_pinned()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["node"]:
        # everything after `node` belongs to ROS (--ros-args ...), not to argparse; first, so
        # that the node's signal handlers are in place before anything heavy is imported
        return node.run(argv[1:])
    import signal

    from ..model.parameters import ParameterError
    from ..tools.io.bagio import BagError
    from ..tools.simulation.simulate import InputError

    if hasattr(signal, "SIGXFSZ"):
        # past a file-size limit (ulimit -f) a write then fails with EFBIG, which the atomic
        # writers clean up after, instead of the signal killing the process mid-file
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command not in BLOCK_BUFFERED:
        _line_buffered(sys.stdout)
    try:
        _check_outputs_are_not_inputs(args)
        return args.func(args)
    except (CliError, ParameterError, InputError, BagError) as exc:
        print(f"{PROG} {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if isinstance(exc, BrokenPipeError):
            return _broken_pipe()
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"{PROG} {args.command}: error: {_one_line((exc.strerror or str(exc)) + where)}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as exc:
        if not (exc.name or "").startswith(ROS_MODULES):
            raise
        from ..ros.node import NO_RCLPY

        print(f"{PROG} {args.command}: error: {NO_RCLPY} (no module {exc.name})",
              file=sys.stderr)
        return 2


def warmup_main() -> int:
    """``ros2 run trackdyn_odom warmup`` (colcon installs it beside ``node``)."""
    return main(["warmup", *sys.argv[1:]])


#: commands whose stdout stays block-buffered: ``simulate -o -`` writes its CSV there (data,
#: not lines for a reader to follow; a flush per row would cost a system call each)
BLOCK_BUFFERED = ("simulate",)


def _line_buffered(stream) -> None:
    """Each line a command prints flushed at once, also into a pipe or a file, which Python
    buffers by blocks otherwise: ``calibrate`` on 1000 bags printed nothing for minutes, then
    everything at its end."""
    reconfigure = getattr(stream, "reconfigure", None)
    if reconfigure is None:
        return
    try:
        reconfigure(line_buffering=True)
    except (ValueError, OSError):        # a closed or detached stream: leave it as it is
        pass


#: top-level modules of rclpy and the message packages the ROS commands import
ROS_MODULES = ("rclpy", "rcl_interfaces", "rosgraph_msgs", "std_msgs", "nav_msgs",
               "sensor_msgs", "diagnostic_msgs", "geometry_msgs", "std_srvs",
               "builtin_interfaces")


def _broken_pipe() -> int:
    """The reader of our stdout went away (``| head``): exit quietly, without Python's
    'Exception ignored' message when it flushes stdout at exit."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except OSError:
        pass
    return 0


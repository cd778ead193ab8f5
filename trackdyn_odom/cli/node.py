"""``trackdyn-odom node [--ros-args ...]``: the ROS 2 odometry node, as ``ros2 run trackdyn_odom
node`` runs it. Its arguments are ROS's, not argparse's: the command line hands everything after
``node`` to :func:`run` before it parses anything (see ``main`` in ``__init__.py``); the
subparser is there for the command list and ``--help``'s summary."""
from __future__ import annotations

import argparse
from typing import Sequence

from .common import PROG

HELP = ("run the ROS 2 odometry node (what `ros2 run trackdyn_odom node` runs): trackdyn-odom "
        "node [--ros-args ...]")
DESCRIPTION = None
#: the node prints its own --help (its parameters, from the spec): argparse's would hide it
ADD_HELP = False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """No options of argparse's: the node's arguments go after --ros-args."""


def run(argv: Sequence[str]) -> int:
    """The node with ``argv``, the arguments after ``node``."""
    from ..ros.node import main as node_main

    return node_main([f"{PROG} node", *argv])


def main(args: argparse.Namespace) -> int:
    return run([])

"""``trackdyn-odom demo``: calibrate on a bundled bag, run the real node on another."""
from __future__ import annotations

import argparse

from .common import _bounded, _check_held_out, _output_dir

HELP = "calibrate on a bundled bag, run the real node on another"
DESCRIPTION = ("Calibrates both models on a train bag (default: the bundled tracked-simulator run "
               "'general'), plays a held-out test bag (default: 'turn_v1.5_R4') through the real "
               "node on simulated time, records its odometry and compares the uncalibrated and "
               "calibrated kinematic models and the dynamics model with the test bag's truth.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--output", default="trackdyn_demo", metavar="DIR",
                        help="where the parameters, recording, report and plots go (default "
                             "./trackdyn_demo)")
    parser.add_argument("--train", metavar="BAG", help="train bag (default: bundled)")
    parser.add_argument("--test", metavar="BAG", help="held-out test bag (default: bundled)")
    parser.add_argument("--params", metavar="YAML", help="starting parameters (default: the "
                        "bundled config/peer_tracked.yaml)")
    parser.add_argument("--rate", type=float, default=2.0, help="playback speed (default 2)")


def main(args: argparse.Namespace) -> int:
    from ..ros.tools.demo import DEFAULT_TEST, DEFAULT_TRAIN, run_demo
    from ..tools.io.resources import bag_path

    _bounded("--rate", args.rate, 0.0, 100.0, low_open=True)
    _output_dir(args.output)
    try:
        bags = [args.train or str(bag_path(DEFAULT_TRAIN)),
                args.test or str(bag_path(DEFAULT_TEST))]
    except FileNotFoundError:
        bags = []                           # no bundled bags: the demo says so itself
    if bags:
        _check_held_out(bags[:1], bags[1:])  # its table is the held-out comparison too
    return run_demo(args.output, args.rate, args.train, args.test, args.params)


"""``trackdyn-odom record``: record topics to a new bag (raw, mcap by default)."""
from __future__ import annotations

import argparse

from .common import CliError, _bounded, _new_bag, _one_line, _ros_init

HELP = "record topics to a new bag (raw, mcap by default)"
DESCRIPTION = None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag")
    parser.add_argument("--topics", nargs="+", default=["odom", "odom_kinematic"],
                        metavar="TOPIC[:TYPE]", help="default type nav_msgs/msg/Odometry")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (wall)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--wall-clock", action="store_true",
                        help="log time from the wall clock instead of /clock")


def main(args: argparse.Namespace) -> int:
    topics = {}
    for item in args.topics:
        topic, _, msgtype = item.partition(":")
        if not topic.strip("/"):
            raise CliError(f"--topics {_one_line(repr(item))}: expected TOPIC[:TYPE]")
        topics[topic] = msgtype or "nav_msgs/msg/Odometry"
    if args.duration is not None:
        _bounded("--duration", args.duration, 0.0, 1e7, low_open=True)
    _new_bag(args.bag)
    stop = _ros_init()
    import rclpy

    from ..ros.tools.player import record

    try:
        n = record(args.bag, topics, args.duration, args.storage, not args.wall_clock,
                   stop=lambda: stop.requested)
    finally:
        rclpy.try_shutdown()
    print(f"recorded {n} messages to {args.bag}")
    return 0


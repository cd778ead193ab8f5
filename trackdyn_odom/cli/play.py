"""``trackdyn-odom play``: publish a bag with rclpy, with /clock (no ros2 bag here)."""
from __future__ import annotations

import argparse

from .common import _ros_init

HELP = "publish a bag with rclpy, with /clock (no ros2 bag here)"
DESCRIPTION = ("Publish a bag's messages at their times (scaled by --rate) and /clock at "
               "--clock-hz (the bag's own /clock is dropped).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed (default 1)")
    parser.add_argument("--clock-hz", type=float, default=40.0,
                        help="/clock rate in bag time (default 40, as ros2 bag play; 0: none)")
    parser.add_argument("--topics", nargs="*", help="only these topics")
    parser.add_argument("--wait-for", metavar="TOPIC",
                        help="start when this topic has a subscriber (e.g. left_sprocket_speed)")
    parser.add_argument("--max-gap", type=float, metavar="S",
                        help="shorten gaps in the bag longer than S seconds to S (the clock jumps "
                             "over the rest); default: wait them out, as ros2 bag play")


def main(args: argparse.Namespace) -> int:
    stop = _ros_init()
    import rclpy

    from ..ros.tools.player import play

    try:
        info = play(args.bag, args.rate, args.clock_hz, args.topics or None, args.wait_for,
                    max_gap_s=args.max_gap, stop=lambda: stop.requested)
    finally:
        rclpy.try_shutdown()
    extra = "".join([f", {info['skipped']} undecodable skipped" if info["skipped"] else "",
                     f", topics skipped: {', '.join(info['skipped_topics'])}"
                     if info["skipped_topics"] else "",
                     " (interrupted)" if info["interrupted"] else ""])
    print(f"played {info['messages']} messages, {info['duration_s']:.1f} s of bag in "
          f"{info['wall_s']:.1f} s{extra}")
    return 0


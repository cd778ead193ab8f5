"""``trackdyn-odom bench``: benchmark the models and print JSON."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import CliError, _bounded, _output_file, _write

HELP = "benchmark the models and print JSON"
DESCRIPTION = ("Dynamics vs kinematic steps/s over 100 Hz random inputs, cold and warm start, and "
               "the integrator's accuracy.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hours", type=float, default=1.0,
                        help="length of the random drive in hours (default 1)")
    parser.add_argument("--no-accuracy", action="store_true",
                        help="skip the accuracy runs (50x finer reference)")
    parser.add_argument("--adapt-seconds", type=float, default=60.0,
                        help="length of the node-with-adaptation comparison (0 skips it; "
                             "default 60)")
    parser.add_argument("--gyro-seconds", type=float, default=30.0,
                        help="length of the node-with-a-200-Hz-gyro comparison (0 skips it; "
                             "default 30)")
    parser.add_argument("--terrain-seconds", type=float, default=20.0,
                        help="seconds of 100 Hz stepping over which terrain_select auto's extra "
                             "CPU per library size is measured (0: skip; JSON 'terrain_auto')")
    parser.add_argument("--node-seconds", type=float, default=20.0,
                        help="length of the node CPU/latency measurement, a bare rclpy node "
                             "measured beside it at the same time (0 skips them; default 20)")
    parser.add_argument("--against", metavar="DIR",
                        help="also time the dynamics model of the source tree DIR (an earlier "
                             "checkout) in the same run, alternately with this one; prints the "
                             "ratio")
    parser.add_argument("--output", metavar="JSON", help="also write the report here")


def main(args: argparse.Namespace) -> int:
    from ..ros.tools.bench import imu_subscriber_floor, node_against_bare, node_load
    from ..tools.evaluation.bench import MAX_HOURS, MAX_NODE_SECONDS, run_benchmarks
    from ..tools.io.files import json_text

    _bounded("--hours", args.hours, 0.0, MAX_HOURS, low_open=True)
    _bounded("--node-seconds", args.node_seconds, 0.0, MAX_NODE_SECONDS)
    _bounded("--adapt-seconds", args.adapt_seconds, 0.0, MAX_NODE_SECONDS)
    _bounded("--gyro-seconds", args.gyro_seconds, 0.0, MAX_NODE_SECONDS)
    _bounded("--terrain-seconds", args.terrain_seconds, 0.0, MAX_NODE_SECONDS)
    if args.output:
        _output_file(args.output)
    if args.against is not None and not (Path(args.against) / "trackdyn_odom" / "model"
                                         / "models.py").is_file():
        raise CliError(f"--against {args.against}: no trackdyn_odom source tree there")
    report = run_benchmarks(hours=args.hours, accuracy_runs=not args.no_accuracy,
                            against=None if args.against is None else Path(args.against))
    if args.node_seconds > 0:
        # the node and a bare rclpy node with its topics and timers, side by side
        report["node"] = node_against_bare(args.node_seconds)
    if args.terrain_seconds > 0:
        from ..tools.evaluation.terrain_bench import terrain_cost

        report["terrain_auto"] = terrain_cost(args.terrain_seconds)
    if args.adapt_seconds > 0:
        # the same run: the node without and with online adaptation, over the same time
        plain, adapting = node_load(args.adapt_seconds), node_load(args.adapt_seconds,
                                                                     adapt=True)
        report["node_adapt"] = {
            "without": plain, "with": adapting,
            "extra_cpu_percent_of_one_core": round(
                adapting["node_cpu_percent_of_one_core"]
                - plain["node_cpu_percent_of_one_core"], 2),
            "extra_latency_p99_ms": round(adapting["input_to_odom_latency_ms"]["p99"]
                                          - plain["input_to_odom_latency_ms"]["p99"], 2)}
    if args.gyro_seconds > 0:
        # the same run: the node without and with a 200 Hz gyro for its heading
        plain, gyro = node_load(args.gyro_seconds), node_load(args.gyro_seconds, gyro_hz=200.0)
        report["node_gyro"] = {
            "without": plain, "with": gyro,
            "extra_cpu_percent_of_one_core": round(
                gyro["node_cpu_percent_of_one_core"] - plain["node_cpu_percent_of_one_core"], 2),
            "extra_latency_p99_ms": round(gyro["input_to_odom_latency_ms"]["p99"]
                                          - plain["input_to_odom_latency_ms"]["p99"], 2),
            # what receiving the 200 Hz topic costs a Python process by itself, same run
            "bare_rclpy_imu_subscriber": imu_subscriber_floor(min(20.0, args.gyro_seconds))}
    text = json_text(report)
    print(text)
    if args.output:
        _write(args.output, text + "\n")
    return 0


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
    from .model.parameters import NODE_KEYS, NodeSettings
    from .tools.paramfile import load, parse_assignments
    from .tools.resources import config_path

    path = args.params if args.params else config_path("sand.yaml")
    params, extras = load(path, parse_assignments(args.set), NODE_KEYS)
    return params, NodeSettings.from_values(extras)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .tools.resources import data_path
    from .tools.simulate import read_inputs_csv, simulate, summary, write_trajectories_csv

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
    from .ros.bench import node_load
    from .tools.bench import run_benchmarks

    import json

    report = run_benchmarks(hours=args.hours, accuracy_runs=not args.no_accuracy)
    if args.node_seconds > 0:
        report["node"] = node_load(args.node_seconds)
    text = json.dumps(report, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n")
    return 0


def cmd_scenario(args: argparse.Namespace) -> int:
    from .tools.bagio import BagError
    from .tools.paramfile import apply_overrides, load, parse_assignments
    from .tools.scenario_bags import Noise, write_scenario_bag

    params, _ = load_params(args)
    truth = params
    if args.truth_params:
        truth, _ = load(args.truth_params, parse_assignments(args.truth_set))
    elif args.truth_set:
        truth = apply_overrides(params, parse_assignments(args.truth_set))
    try:
        info = write_scenario_bag(args.name, args.output, truth, args.storage,
                                  Noise.parse(args.noise))
    except BagError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {info['bag']}: {info['scenario']}, {info['duration_s']} s, "
          f"{info['truth_distance_m']} m at a mean {info['mean_speed_mps']} m/s, "
          f"{info['samples_per_side']} samples per side ({info['dropped']} dropped)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    import json

    from .tools.evaluation import replay, report, write_plots

    params, node_cfg = load_params(args)
    data, delay = _read_bag(args, args.bag, params, node_cfg, progress=True)
    result = replay(data, params, node_cfg.rate_hz, node_cfg.input_timeout_s,
                    node_cfg.max_track_speed_mps)
    rep = report(data, result, str(args.params or "bundled sand.yaml"),
                 args.truth_topic if data.truth is not None else None, node_cfg.rate_hz)
    rep.update(delay)
    if args.plots:
        rep["plots"] = [str(p) for p in write_plots(data, result, args.plots)]
    text = json.dumps(rep, indent=2)
    if args.output:
        _write(args.output, text + "\n")
    print(text if not args.output else _table(rep))
    return 0


def _write(path: str, text: str) -> None:
    from .tools.files import write_text_atomic

    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror}") from None


def _read_args(args: argparse.Namespace, params, node_cfg) -> dict:
    """read_bag's arguments as the node would read the bag (--input-topics, --truth-topic, the
    node's joint names and input unit)."""
    return {"input_topics": tuple(args.input_topics), "truth_topic": args.truth_topic,
            "joints": (node_cfg.left_joint, node_cfg.right_joint),
            "sprocket_radius_m": params.vehicle.sprocket_radius_m,
            "input_unit": node_cfg.input_unit}


def _truth_delay(args: argparse.Namespace):
    from .tools.latency import parse_truth_delay

    try:
        return parse_truth_delay(args.truth_delay)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _read_bag(args: argparse.Namespace, bag: str, params, node_cfg, progress: bool = False):
    """A bag read as the node would read it, its truth shifted by --truth-delay; returns
    (BagData, {truth_delay_s, truth_delay_source}). Bag errors become CliError."""
    from .tools.bagio import BagError, read_bag
    from .tools.latency import resolve_truth_delay

    try:
        data = read_bag(bag, progress=progress, **_read_args(args, params, node_cfg))
    except BagError as exc:
        raise CliError(str(exc)) from None
    return resolve_truth_delay(data, _truth_delay(args))


def _add_objective_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objective", choices=("rates", "trajectory"), default="rates",
                   help="residuals the fit minimises: 'rates' (yaw rate, speed, 5 s window "
                        "drift; default) or 'trajectory' (20 s window drift and heading "
                        "change; for truth with noisy rates, e.g. lidar/ICP)")


def _add_bag_input_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--truth-topic", default="/ground_truth/odom",
                   help="nav_msgs/Odometry or geometry_msgs/PoseStamped (default "
                        "/ground_truth/odom)")
    p.add_argument("--input-topics", nargs=2, metavar=("LEFT", "RIGHT"),
                   default=("left_sprocket_speed", "right_sprocket_speed"),
                   help="Float64 topics, or the same JointState topic twice")
    p.add_argument("--truth-delay", default="0", metavar="S|auto",
                   help="the truth's lag behind the sprocket speeds [s], removed before "
                        "residuals and metrics; 'auto' estimates it per bag by aligning the "
                        "truth yaw rate with the kinematic one (for lidar/ICP or GNSS/INS "
                        "truth; default 0)")


def _table(rep: dict) -> str:
    """Side-by-side summary of a replay report."""
    from .tools.evaluation import comparison_table

    models = rep["models"]
    if "mean_position_error_m" not in models["dynamics"]:
        return (f"{rep['bag']}: {rep['duration_s']} s, no ground truth; dynamics path "
                f"{models['dynamics']['distance_m']} m, "
                f"kinematic {models['kinematic']['distance_m']} m")
    return "\n".join([f"{rep['bag']}: {rep['duration_s']} s, {rep['distance_m']} m of ground "
                      "truth"] + comparison_table(models))


def cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from .tools.bagio import BagError
    from .tools.calibration import DEFAULT_FIT
    from .tools.evaluate import EvalOptions, evaluate, public, stderr_progress, table, write_plots

    params, node_cfg = load_params(args)
    fit = DEFAULT_FIT
    if args.fit is not None:
        fit = tuple(n.strip() for n in args.fit.split(",") if n.strip())
        if not fit or any(n.startswith("kinematic.") for n in fit):
            raise CliError(f"--fit {args.fit!r}: give dynamics parameter names (the kinematic "
                           "baselines always fit their own)")
    if args.jobs is not None and args.jobs < 1:
        raise CliError(f"--jobs {args.jobs}: must be at least 1")
    opts = EvalOptions(rate_hz=node_cfg.rate_hz, settle_s=args.settle_s,
                       truth_delay_s=_truth_delay(args), dynamics_fit=fit,
                       objective=args.objective, read_args=_read_args(args, params, node_cfg))
    try:
        rep = evaluate(args.train, args.test, params, opts, args.jobs or 0, stderr_progress)
    except BagError as exc:
        raise CliError(str(exc)) from None
    if args.plots:
        rep["plots"] = [str(p) for p in write_plots(rep, args.plots)]
    out = public(rep)
    print(table(rep))
    if args.output:
        _write(args.output, json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.output}")
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    import rclpy

    from .tools.bagio import BagError
    from .ros.player import play

    rclpy.init()
    try:
        info = play(args.bag, args.rate, args.clock_hz, args.topics or None, args.wait_for)
    except BagError as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        return 130
    finally:
        rclpy.try_shutdown()
    print(f"played {info['messages']} messages, {info['duration_s']:.1f} s of bag in "
          f"{info['wall_s']:.1f} s")
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    import rclpy

    from .tools.bagio import BagError
    from .ros.player import record

    topics = {}
    for item in args.topics:
        topic, _, msgtype = item.partition(":")
        topics[topic] = msgtype or "nav_msgs/msg/Odometry"
    rclpy.init()
    try:
        n = record(args.bag, topics, args.duration, args.storage, not args.wall_clock)
    except BagError as exc:
        raise CliError(str(exc)) from None
    finally:
        rclpy.try_shutdown()
    print(f"recorded {n} messages to {args.bag}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .ros.demo import run_demo

    if not (args.rate > 0 and args.rate <= 100):
        raise CliError(f"--rate {args.rate:g}: must be in (0, 100]")
    return run_demo(args.output, args.rate, args.train, args.test, args.params)


def cmd_calibrate(args: argparse.Namespace) -> int:
    import time

    from .tools.bagio import BagError
    from .tools.calibration import calibrate_models, models_report, prepare
    from .tools.paramfile import write_parameter_file

    t0 = time.monotonic()
    params, node_cfg = load_params(args)
    fit = None
    if args.fit is not None:
        fit = [n.strip() for n in args.fit.split(",") if n.strip()]
        if not fit:
            raise CliError(f"--fit {args.fit!r}: no parameter names")
    runs, delays = [], []
    for bag in args.bags:
        data, delay = _read_bag(args, bag, params, node_cfg)
        delays.append(f"  {bag}: truth delay {delay['truth_delay_s']} s "
                      f"({delay['truth_delay_source']})")
        try:
            runs.append(prepare(data, node_cfg.rate_hz, args.settle_s))
        except BagError as exc:
            raise CliError(str(exc)) from None
    fitted, fits = calibrate_models(runs, params, fit, node_cfg.rate_hz, args.objective)
    report = "\n".join(delays + [models_report(fits)])
    print(report)
    header = (f"Fitted by trackdyn-odom calibrate on {len(runs)} bag(s):\n"
              + "".join(f"  {b}\n" for b in args.bags)
              + f"base parameters: {args.params or 'bundled sand.yaml'}\n" + report)
    extras = {k: v for k, v in node_cfg.as_dict().items() if k not in ("input",)} \
        if args.keep_node else None
    try:
        write_parameter_file(args.output, fitted, header, extras)
    except OSError as exc:
        raise CliError(f"cannot write {args.output}: {exc.strerror}") from None
    print(f"wrote {args.output} ({time.monotonic() - t0:.1f} s)")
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

    from .tools.scenarios import DRIVES

    p = sub.add_parser("scenario", help="write a synthetic driving scenario as a rosbag2 bag",
                       description="Write a scenario bag: /clock (100 Hz), left/right_sprocket_"
                       "speed (std_msgs/Float64, 50 Hz, with optional noise, quantisation and "
                       "dropouts) and /ground_truth/odom (nav_msgs/Odometry, 20 Hz). The ground "
                       "truth is made by the dynamics model itself with the truth parameters, "
                       "so these bags test plumbing and robustness, not accuracy.")
    p.add_argument("name", choices=sorted(DRIVES))
    _add_params_args(p)
    p.add_argument("--truth-params", metavar="YAML", help="parameters of the model that makes "
                   "the ground truth (default: --params)")
    p.add_argument("--truth-set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a truth parameter (repeatable)")
    p.add_argument("--output", required=True, metavar="BAG", help="bag directory to create")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--noise", default="", metavar="SPEC",
                   help="sensor faults, e.g. sigma=0.02,quantum=0.005,dropout=0.01,seed=1 "
                        "(m/s, m/s, probability; default none)")
    p.set_defaults(func=cmd_scenario)

    p = sub.add_parser("replay", help="run both models offline over a bag and evaluate them",
                       description="Replay a bag's sprocket speeds through both models with the "
                       "node's stepping code; with ground truth, report the paper's metrics.")
    p.add_argument("bag")
    _add_params_args(p)
    p.add_argument("--output", metavar="JSON", help="write the report here (and print a table)")
    p.add_argument("--plots", metavar="DIR", help="write PNG figures here")
    _add_bag_input_args(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("calibrate", help="fit both models to drives with ground truth",
                       description="Bounded least squares of the dynamics model's and the "
                       "kinematic baseline's parameters against the bags' ground truth (yaw "
                       "rate, body speed, 5 s position drift), the same residuals for both; "
                       "prints both models' residuals side by side and writes a complete "
                       "parameter file with both fitted sets.")
    p.add_argument("bags", nargs="+", metavar="BAG")
    _add_params_args(p)
    p.add_argument("--output", required=True, metavar="YAML")
    p.add_argument("--fit", metavar="NAMES", help="comma-separated dotted names; kinematic.* "
                   "names fit the kinematic baseline, others the dynamics model (default: "
                   "terrain.shear_modulus_m,terrain.lateral_shear_ratio,"
                   "terrain.rolling_resistance,terrain.friction_angle_deg and the baseline's "
                   "multipliers, or its ICR positions with kinematic.model: icr)")
    _add_bag_input_args(p)
    p.add_argument("--settle-s", type=float, default=5.0,
                   help="ignore the first seconds of each bag (the model starts at rest)")
    p.add_argument("--keep-node", action="store_true",
                   help="also write the node parameters of --params into the output")
    _add_objective_arg(p)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("evaluate", help="calibrate every model on train bags, compare them on "
                       "test bags", description="Fits the dynamics model, diff_drive_controller's "
                       "kinematic model (tread and left/right multipliers) and ICR kinematics on "
                       "the train bags with the same residuals, replays each test bag through "
                       "them and the uncalibrated kinematic model, and prints one table of "
                       "held-out errors.")
    p.add_argument("--train", nargs="+", required=True, metavar="BAG")
    p.add_argument("--test", nargs="+", required=True, metavar="BAG")
    _add_params_args(p)
    p.add_argument("--output", metavar="JSON", help="write the full report here")
    p.add_argument("--plots", metavar="DIR", help="a trajectory figure per test bag")
    p.add_argument("--jobs", type=int, help="processes (default: the machine's cores)")
    p.add_argument("--fit", metavar="NAMES", help="the dynamics model's fitted parameters "
                   "(default as calibrate)")
    p.add_argument("--settle-s", type=float, default=5.0,
                   help="ignore the first seconds of each train bag in the fit")
    _add_objective_arg(p)
    _add_bag_input_args(p)
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("play", help="publish a bag with rclpy, with /clock (no ros2 bag here)",
                       description="Publish a bag's messages at their times (scaled by --rate) "
                       "and /clock at --clock-hz (the bag's own /clock is dropped).")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed (default 1)")
    p.add_argument("--clock-hz", type=float, default=40.0,
                   help="/clock rate in bag time (default 40, as ros2 bag play; 0: none)")
    p.add_argument("--topics", nargs="*", help="only these topics")
    p.add_argument("--wait-for", metavar="TOPIC",
                   help="start when this topic has a subscriber (e.g. left_sprocket_speed)")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("record", help="record topics to a new bag (raw, mcap by default)")
    p.add_argument("bag")
    p.add_argument("--topics", nargs="+", default=["odom", "odom_kinematic"],
                   metavar="TOPIC[:TYPE]", help="default type nav_msgs/msg/Odometry")
    p.add_argument("--duration", type=float, help="stop after this many seconds (wall)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    p.add_argument("--wall-clock", action="store_true",
                   help="log time from the wall clock instead of /clock")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("demo", help="calibrate on a bundled bag, run the real node on another",
                       description="Calibrates both models on a train bag (default: the "
                       "bundled tracked-simulator run 'general'), plays a held-out test bag "
                       "(default: 'turn_v1.5_R4') through the real node on simulated time, "
                       "records its odometry and compares the uncalibrated and calibrated "
                       "kinematic models and the dynamics model with the test bag's truth.")
    p.add_argument("--output", default="trackdyn_demo", metavar="DIR",
                   help="where the parameters, recording, report and plots go (default "
                        "./trackdyn_demo)")
    p.add_argument("--train", metavar="BAG", help="train bag (default: bundled)")
    p.add_argument("--test", metavar="BAG", help="held-out test bag (default: bundled)")
    p.add_argument("--params", metavar="YAML", help="starting parameters (default: the "
                   "bundled config/peer_tracked.yaml)")
    p.add_argument("--rate", type=float, default=2.0, help="playback speed (default 2)")
    p.set_defaults(func=cmd_demo)

    sub.add_parser("node", help="run the ROS 2 odometry node (what `ros2 run trackdyn_odom node` "
                                "runs): trackdyn-odom node [--ros-args ...]", add_help=False)
    for extra in EXTRA_COMMANDS:
        extra(sub)
    return parser


#: Functions adding more subcommands (node, bag replay, ...), registered by later modules.
EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def main(argv: Sequence[str] | None = None) -> int:
    from .model.parameters import ParameterError
    from .tools.simulate import InputError

    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["node"]:
        # everything after `node` belongs to ROS (--ros-args ...), not to argparse
        from .ros.node import main as node_main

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

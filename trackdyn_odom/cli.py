"""The ``trackdyn-odom`` command: one console script with subcommands.

``trackdyn-odom simulate`` runs both models offline on a track-speed CSV; ``trackdyn-odom bench``
prints benchmark figures as JSON. Errors in the user's input exit with status 2 and one line on
stderr, never a traceback.
"""
from __future__ import annotations

import argparse
import io
import os
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence

PROG = "trackdyn-odom"


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


#: longest error line printed [characters]: a hostile input must not flood the terminal
MAX_ERROR_CHARS = 300


def _one_line(text: object) -> str:
    """``text`` (a message or an exception) as one line of at most MAX_ERROR_CHARS
    characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= MAX_ERROR_CHARS else line[:MAX_ERROR_CHARS - 3] + "..."


def _bounded(option: str, value: float, low: float, high: float, low_open: bool = False) -> float:
    """``value`` of a numeric option, checked to lie in [low, high] (or (low, high]) before
    any work is done; raises CliError naming the option."""
    ok = value == value and value <= high and (value > low if low_open else value >= low)
    if not ok:
        raise CliError(f"{option} {value:g}: must be {'>' if low_open else '>='} {low:g} and "
                       f"<= {high:g}")
    return value


def _output_file(path: str) -> str:
    """An output file checked before the work starts (a long run must not end in 'cannot
    write'): its directory writable, or a device or FIFO to write through; the file itself is
    written atomically later (tools/io/files.py)."""
    from .tools.io.files import check_output_file

    if path == "-":
        return path
    try:
        check_output_file(path)
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


#: argparse attributes that name a command's input files or bags ('bag' is record's output)
_INPUT_ATTRS = ("bag", "bags", "train", "test", "params", "truth_params", "input", "terrains")
#: what ``demo --output DIR`` replaces in DIR, each as a whole
_DEMO_OUTPUTS = ("calibrated.yaml", "recorded", "plots", "report.json")


def _check_outputs_are_not_inputs(args: argparse.Namespace) -> None:
    """The one check, for every command, that no output would overwrite an input (``replay
    BAG --output BAG/BAG.mcap`` used to turn the bag's data into JSON): before any work."""
    from .tools.io.files import input_clash

    def given(*names: str) -> list[str]:
        found: list[str] = []
        for name in names:
            value = getattr(args, name, None)
            if value:
                found += [str(v) for v in (value if isinstance(value, (list, tuple))
                                           else [value])]
        return [p for p in found if p != "-"]

    record = args.command == "record"
    inputs = given(*(a for a in _INPUT_ATTRS if not (record and a == "bag")))
    outputs = [(p, False) for p in given("output", "plots", *(["bag"] if record else []))]
    if args.command == "demo":
        outputs = [(str(Path(args.output) / name), True) for name in _DEMO_OUTPUTS]
    for out, replaces in outputs:
        why = input_clash(out, inputs, replaces)
        if why is not None:
            raise CliError(f"refusing to write {out}: {why}")


def _output_dir(path: str) -> Path:
    """An output directory checked writable (or creatable) before the work starts; the writer
    makes it when it writes."""
    from .tools.io.files import check_output_dir

    try:
        return check_output_dir(path, may_create=True)
    except OSError as exc:
        raise CliError(f"cannot write to {path}: {exc.strerror or exc}") from None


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
    from .tools.io.paramfile import load, parse_assignments
    from .tools.io.resources import config_path
    from .tools.io.rosnames import without_ros_names

    path = args.params if args.params else config_path("sand.yaml")
    params, extras = load(path, parse_assignments(args.set), NODE_KEYS)
    return params, NodeSettings.from_values(without_ros_names(extras))


def _rate_hz(option: str, value: float) -> float:
    """A model rate [Hz] from the command line, within the node's ``rate_hz`` bounds."""
    from .model.parameters import NODE_SPEC_BY_NAME

    from .model.parameters import ParameterError

    spec = NODE_SPEC_BY_NAME["rate_hz"]
    try:
        return spec.coerce(value)
    except ParameterError:
        raise CliError(f"{option} {value:g}: must be a positive rate in Hz, {spec.bounds_text()} "
                       "(the node's rate_hz)") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from .tools.io.files import atomic_file
    from .tools.io.resources import data_path
    from .tools.simulation.simulate import check_steps, read_inputs_csv, simulate_to_csv, summary

    rate = _rate_hz("--rate", args.rate)
    if args.output:
        _output_file(args.output)
    params, node_cfg = load_params(args)
    source = args.input if args.input else data_path("example_drive.csv")
    t, ul, ur = read_inputs_csv(sys.stdin if str(source) == "-" else source,
                                node_cfg.max_track_speed_mps)
    check_steps(t, rate, str(source))
    if args.output == "-":
        print(summary(simulate_to_csv(params, t, ul, ur, rate, sys.stdout)), file=sys.stderr)
        return 0
    if not args.output:
        print(summary(simulate_to_csv(params, t, ul, ur, rate, _Discard())))
        return 0
    try:
        with atomic_file(args.output) as tmp, open(tmp, "w", newline="") as f:
            run = simulate_to_csv(params, t, ul, ur, rate, f)
    except OSError as exc:
        raise CliError(f"cannot write {args.output}: {exc.strerror or exc}") from None
    print(summary(run) + f" -> {args.output}")
    return 0


class _Discard(io.StringIO):
    """A text sink that keeps nothing (simulate without --output prints only the summary)."""

    def write(self, text: str) -> int:
        return len(text)


def cmd_bench(args: argparse.Namespace) -> int:
    from .ros.tools.bench import imu_subscriber_floor, node_load
    from .tools.evaluation.bench import MAX_HOURS, MAX_NODE_SECONDS, run_benchmarks
    from .tools.io.files import json_text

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
        report["node"] = node_load(args.node_seconds)
    if args.terrain_seconds > 0:
        from .tools.evaluation.terrain_bench import terrain_cost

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


def cmd_scenario(args: argparse.Namespace) -> int:
    from .tools.io.bagio import BagError
    from .tools.io.paramfile import apply_overrides, load, parse_assignments
    from .tools.simulation.scenario_bags import Noise, write_scenario_bag

    _new_bag(args.output)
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


def _new_bag(path: str) -> None:
    """A bag to be written: it must not exist (rosbag2 writes new bags) and its directory must
    be writable, checked before the work starts."""
    if Path(path).exists() or Path(path).is_symlink():
        raise CliError(f"{path} exists already (rosbag2 writes a new directory)")
    parent = Path(path).parent
    _output_dir(str(parent) if str(parent) else ".")


def _add_terrain_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--terrains", nargs="+", metavar="FILE",
                   help="a terrain library: parameter files as `calibrate` writes them, one per "
                        "terrain (named by the file's stem; its vehicle.* must be --params'); "
                        "the models run on the active one, as the node's terrain_files")
    p.add_argument("--terrain", metavar="NAME",
                   help="with --terrains: the (starting) terrain (default: the first)")
    p.add_argument("--terrain-select", choices=("auto",),
                   help="with --terrains: the odometry chooses the terrain itself from the "
                        "bag's gyro (--imu-topic), as the node's terrain_select auto")
    p.add_argument("--terrain-topic", metavar="TOPIC",
                   help="with --terrains: switch to the names of this std_msgs/String topic "
                        "of the bag at their log times, as the node's terrain_select topic")


def _terrain_setup(args: argparse.Namespace, params, node_cfg):
    """(make, node settings) for a replay with --terrains: ``make(cfg)`` a fresh
    ReplayTerrain for one replay with settings ``cfg``; None without --terrains. Every
    refusal is one line (CliError)."""
    import dataclasses

    from .model.parameters import ParameterError
    from .model.terrain_auto import AutoTerrain
    from .model.terrains import TerrainSelector, TerrainSwitcher
    from .tools.io.bagio import BagError
    from .tools.io.terrainfile import load_library, read_terrain_topic
    from .tools.metrics.replay import ReplayTerrain

    if not args.terrains:
        for opt, value in (("--terrain", args.terrain), ("--terrain-select",
                                                         args.terrain_select),
                           ("--terrain-topic", args.terrain_topic)):
            if value:
                raise CliError(f"{opt} needs --terrains FILE [FILE ...] (the library)")
        return None
    if not (args.terrain or args.terrain_select or args.terrain_topic):
        raise CliError("--terrains needs --terrain NAME, --terrain-select auto or "
                       "--terrain-topic TOPIC (what chooses the terrain)")
    if args.terrain_select and args.terrain_topic:
        raise CliError("--terrain-select auto and --terrain-topic: one of them")
    if getattr(args, "outage", None) is not None:
        raise CliError("--terrains with --outage: not supported (give --params the terrain's "
                       "file instead)")
    try:
        library = load_library(args.terrains, params)
        if args.terrain:
            library.get(args.terrain)
    except ParameterError as exc:
        raise CliError(str(exc)) from None
    mode = "auto" if args.terrain_select else "topic" if args.terrain_topic else "fixed"
    node_cfg = dataclasses.replace(node_cfg, terrain_select=mode,
                                   terrain_files=tuple(str(f) for f in args.terrains),
                                   terrain=args.terrain)
    topics: dict[str, list] = {}

    def make(cfg, bag: str):
        if mode == "topic" and bag not in topics:
            try:
                topics[bag] = read_terrain_topic(bag, args.terrain_topic)
            except BagError as exc:
                raise CliError(str(exc)) from None
        sel = TerrainSelector(library, args.terrain, mode)
        auto = AutoTerrain(library, params, cfg, sel) if mode == "auto" else None
        return ReplayTerrain(TerrainSwitcher(sel, params, cfg, auto), topics.get(bag, []))

    return make, node_cfg


def _replay_with(data, params, node_cfg, make, bag: str = ""):
    """One replay of ``data`` (read from ``bag``): on the terrain library of ``make``
    (:func:`_terrain_setup`) when given, else on ``params``; BagError becomes CliError."""
    from .tools.io.bagio import BagError
    from .tools.metrics.replay import replay

    terrain = make(node_cfg, bag) if make is not None else None
    run_params, run_cfg = (terrain.switcher.start_values() if terrain is not None
                           else (params, node_cfg))
    try:
        return replay(data, run_params, node_cfg.rate_hz, node_cfg.input_timeout_s,
                      node_cfg.max_track_speed_mps, run_cfg, terrain)
    except BagError as exc:
        raise CliError(str(exc)) from None


def _terrain_report(args: argparse.Namespace, data, result, terrain) -> dict:
    """The JSON keys of a replay on a terrain library: the library, how it was switched and
    the timeline of the active terrain (seconds from the bag's first sample)."""
    from .tools.metrics.replay import timeline_json

    start = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    sel = terrain.switcher.selector
    return {"terrains": {name: str(f) for name, f in zip(sel.library.names, args.terrains)},
            "terrain_select": sel.mode, "terrain_timeline": timeline_json(result, start)}


def _evaluate_terrains(args: argparse.Namespace, params, node_cfg, make) -> dict:
    """evaluate's rows of the terrain library (calibrated beforehand, not by this run) on
    each test bag: the models' metrics (and the gyro-aided rows where the bag has a gyro) and
    the timeline, as ``replay --terrains`` gives them; prints one line per bag and model."""
    import dataclasses

    from .tools.metrics.replay import metrics

    out = {}
    for bag in args.test:
        data, _ = _read_bag(args, bag, params, node_cfg)
        if data.truth is None:
            continue
        result = _replay_with(data, params, node_cfg, make, bag)
        row = {"models": metrics(data, result)["models"]}
        if data.gyro is not None:
            imu = _replay_with(data, params, dataclasses.replace(node_cfg,
                                                                 heading_source="imu"),
                               make, bag)
            row["models"].update({f"{k}_imu": v for k, v in
                                  metrics(data, imu)["models"].items()})
        row.update(_terrain_report(args, data, result, make(node_cfg, bag)))
        out[bag] = row
        switches = ", ".join(f"{e['name']} at {e['time_s']:g} s ({e['why']})"
                             for e in row["terrain_timeline"])
        for model, m in row["models"].items():
            print(f"terrain library on {bag}: {model} mean position error "
                  f"{m['mean_position_error_m']} m ({m['mean_position_error_pct']} % of "
                  f"distance); terrains: {switches}")
    return out


def cmd_replay(args: argparse.Namespace) -> int:
    from .tools.metrics.replay import input_warnings, report, write_plots
    from .tools.io.files import json_text

    outage = _outage_span(args)           # before the bag is read and replayed
    if args.output:
        _output_file(args.output)
    if args.plots:
        _output_dir(args.plots)
    params, node_cfg = load_params(args)
    setup = _terrain_setup(args, params, node_cfg)
    make = None
    if setup is not None:
        make, node_cfg = setup
    if make is not None:
        make(node_cfg, args.bag)          # the terrain topic read (and refused) first
    data, delay = _read_bag(args, args.bag, params, node_cfg, progress=True)
    result = _replay_with(data, params, node_cfg, make, args.bag)
    for line in input_warnings(data, result, node_cfg.max_track_speed_mps,
                               node_cfg.input_timeout_s, node_cfg.rate_hz):
        print(f"{PROG} replay: warning: {line}", file=sys.stderr)
    for line in result.terrain_warnings or []:
        print(f"{PROG} replay: warning: {line}", file=sys.stderr)
    rep = report(data, result, str(args.params or "bundled sand.yaml"),
                 args.truth_topic if data.truth is not None else None, node_cfg.rate_hz)
    rep.update(delay)
    if make is not None:
        rep.update(_terrain_report(args, data, result, make(node_cfg, args.bag)))
    if data.gyro is not None and data.truth is not None and node_cfg.heading_source == "model":
        import dataclasses

        from .tools.metrics.replay import metrics

        # the gyro-aided rows: the node's stepping with heading_source imu
        imu = _replay_with(data, params, dataclasses.replace(node_cfg, heading_source="imu"),
                           make, args.bag)
        for name, row in metrics(data, imu)["models"].items():
            rep["models"][f"{name}_imu"] = row
    if outage is not None:
        rep["outage"] = _outage(args, outage, data, params, node_cfg)
    if args.plots:
        # the legends name the values the models ran with: the parameter file's
        source = _params_source(args)
        rep["plots"] = [str(p) for p in _plots(write_plots, data, result, args.plots,
                                                f"kinematic ({source})",
                                                f"dynamics ({source})")]
    text = json_text(rep)
    if args.output:
        _write(args.output, text + "\n")
    print(text if not args.output else _table(rep, _params_source(args)))
    return 0


def _params_source(args: argparse.Namespace) -> str:
    """The values a replay ran with, for its labels: the parameter file (and --set)."""
    source = Path(args.params).name if args.params else "bundled sand.yaml"
    return source + (" with --set" if getattr(args, "set", None) else "")


def _plots(write, *args) -> list:
    """Run a plot writer; a file it cannot write becomes one line (each figure is atomic)."""
    try:
        return write(*args)
    except OSError as exc:
        raise CliError(f"cannot write the plots: {exc.strerror or exc}") from None


def _outage_span(args: argparse.Namespace):
    """replay's --outage START_S[:END_S] and --adapt, checked before any work: (start, end or
    None), or None without --outage."""
    from .tools.adaptation.adapt import parse_outage

    if args.outage is None:
        if args.adapt:
            raise CliError("--adapt needs --outage START_S[:END_S] (the reference is the bag's "
                           "truth until START_S)")
        return None
    try:
        return parse_outage(args.outage)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _outage(args: argparse.Namespace, span, data, params, node_cfg) -> dict:
    """replay's ``outage`` block over ``span`` (:func:`_outage_span`), with --adapt the
    adaptive rows."""
    from .tools.adaptation.adapt import AdaptSettings, outage_report
    from .tools.io.bagio import BagError

    if data.truth is None:
        raise CliError(f"{args.bag}: no ground truth: --outage needs a reference")
    try:
        out = outage_report(data, params, node_cfg.rate_hz, AdaptSettings.from_node(node_cfg),
                            span[0], span[1], args.adapt)
    except (ValueError, BagError) as exc:
        raise CliError(str(exc)) from None
    for line in out.get("adaptation", {}).get("warnings", []):   # the node's WARN, offline
        print(f"{PROG} replay: warning: {line}", file=sys.stderr)
    return out


def _write(path: str, text: str) -> None:
    from .tools.io.files import write_text_atomic

    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None


def _read_args(args: argparse.Namespace, params, node_cfg) -> dict:
    """read_bag's arguments as the node would read the bag (--input-topics, --truth-topic, the
    node's joint names and input unit)."""
    return {"input_topics": tuple(args.input_topics), "truth_topic": args.truth_topic,
            "joints": (node_cfg.left_joint, node_cfg.right_joint),
            "sprocket_radius_m": params.vehicle.sprocket_radius_m,
            "input_unit": node_cfg.input_unit,
            "truth_stamp": getattr(args, "truth_stamp", "header"),
            "imu_topic": getattr(args, "imu_topic", "/imu/data"),
            "imu_yaw_axis": node_cfg.imu_yaw_axis,
            "max_speed_mps": node_cfg.max_track_speed_mps}     # truth jumps beyond: dropped


def _truth_delay(args: argparse.Namespace):
    from .tools.fitting.latency import parse_truth_delay

    try:
        return parse_truth_delay(args.truth_delay)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _read_bag(args: argparse.Namespace, bag: str, params, node_cfg, progress: bool = False):
    """A bag read as the node would read it, its truth shifted by --truth-delay; returns
    (BagData, {truth_delay_s, truth_delay_source}). Bag errors become CliError."""
    from .tools.io.bagio import BagError, read_bag
    from .tools.fitting.latency import resolve_truth_delay

    try:
        data = read_bag(bag, progress=progress, **_read_args(args, params, node_cfg))
    except BagError as exc:
        raise CliError(str(exc)) from None
    return resolve_truth_delay(data, _truth_delay(args), node_cfg)


def _add_objective_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--objective", choices=("auto", "rates", "trajectory"), default="auto",
                   help="residuals the fit minimises: 'rates' (yaw rate, speed, 5 s window "
                        "drift) or 'trajectory' (20 s window drift and heading change; for "
                        "truth with noisy rates, e.g. lidar/ICP); 'auto' (default) chooses "
                        "between them by cross-validation over the train bags. Either way the "
                        "shrinkage towards the start values is cross-validated and a fit that "
                        "is significantly worse than the start on held-out bags is refused "
                        "(see --accept-fit)")
    p.add_argument("--accept-fit", nargs="?", type=float, const=1.0, default=None,
                   metavar="SHRINK",
                   help="skip the cross-validation: accept the fit on all train bags (with "
                        "--objective, default rates), shrunk towards the start values by "
                        "SHRINK (start + SHRINK (fit - start); default 1: the fit itself, 0: "
                        "the start). Nothing is refused, and the twist noise and every figure "
                        "measured on the train bags are then in-sample (a warning says so)")


def _accept_shrink(args: argparse.Namespace) -> Optional[float]:
    """--accept-fit's shrinkage, checked, with the warning that the figures are in-sample;
    None without the flag."""
    import math

    from .tools.fitting.crossval import IN_SAMPLE_WARNING

    s = args.accept_fit
    if s is None:
        return None
    if not (math.isfinite(s) and 0.0 <= s <= 1.0):
        raise CliError(f"--accept-fit {s:g}: a shrinkage in [0, 1] (1: the fit itself)")
    if args.objective == "auto":
        args.objective = "rates"
    print(f"{PROG} {args.command}: {IN_SAMPLE_WARNING}", file=sys.stderr)
    return float(s)


def _add_bag_input_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--truth-topic", default="/ground_truth/odom",
                   help="nav_msgs/Odometry or geometry_msgs/PoseStamped (default "
                        "/ground_truth/odom)")
    p.add_argument("--input-topics", nargs=2, metavar=("LEFT", "RIGHT"),
                   default=("left_sprocket_speed", "right_sprocket_speed"),
                   help="Float64 topics, or the same JointState topic twice")
    p.add_argument("--truth-stamp", choices=("header", "log"), default="header",
                   help="time of a truth pose: its header.stamp where set (default), or its "
                        "log time")
    p.add_argument("--truth-delay", default="auto", metavar="S|auto|kinematic",
                   help="the truth's lag behind the sprocket speeds [s], removed before "
                        "residuals and metrics; 'auto' (default) estimates it per bag from the "
                        "bag's gyro (--imu-topic), which measures the truth's latency alone, "
                        "and uses 0 in a bag without one; 'kinematic' aligns the truth yaw "
                        "rate with the kinematic one (latency plus the vehicle's response)")
    p.add_argument("--imu-topic", default="/imu/data",
                   help="sensor_msgs/Imu topic of the bag's gyro, used where the bag has it "
                        "(default /imu/data)")


def _table(rep: dict, source: str) -> str:
    """Side-by-side summary of a replay report; ``source``: the values the models ran with
    (:func:`_params_source`)."""
    from .tools.metrics.replay import comparison_table

    models = rep["models"]
    if "mean_position_error_m" not in models["dynamics"]:
        return (f"{rep['bag']}: {rep['duration_s']} s, no ground truth; dynamics path "
                f"{models['dynamics']['distance_m']} m, "
                f"kinematic {models['kinematic']['distance_m']} m (parameters: {source})")
    return "\n".join([f"{rep['bag']}: {rep['duration_s']} s, {rep['distance_m']} m of ground "
                      f"truth; parameters: {source}"] + comparison_table(models))


#: most worker processes of evaluate (each holds its bags and a numba runtime)
MAX_JOBS = 64
#: longest --settle-s [s]
MAX_SETTLE_S = 3600.0


def _check_held_out(train: Sequence[str], test: Sequence[str]) -> None:
    """Refuse a test bag that is also a train bag (the same path through symlinks or hard
    links, or a copy with the same content): its figures would be in-sample, printed as the
    held-out comparison. Refused rather than warned: a warning on stderr is lost once the
    table or the JSON is copied (neither would say it), and every figure of ``evaluate`` is
    defined as held out; ``calibrate`` prints the in-sample fit for who wants it."""
    from .tools.io.files import same_inputs

    shared = same_inputs(train, test)
    if shared:
        b, a, how = shared[0]
        more = f" (and {len(shared) - 1} more)" if len(shared) > 1 else ""
        raise CliError(f"test bag {b} is the train bag {a} ({how}){more}: its figures would "
                       "be in-sample, not held out; give test bags the fit never saw "
                       "(`calibrate` prints the in-sample fit)")


def cmd_evaluate(args: argparse.Namespace) -> int:
    from .tools.io.bagio import BagError
    from .tools.fitting.calibration import DEFAULT_FIT
    from .tools.adaptation.adapt import AdaptSettings
    from .tools.evaluation.evaluate import (EvalOptions, evaluate, public, table,
                                            write_plots)
    from .tools.io.progress import Progress
    from .tools.io.files import json_text

    _bounded("--settle-s", args.settle_s, 0.0, MAX_SETTLE_S)
    if args.output:
        _output_file(args.output)
    if args.plots:
        _output_dir(args.plots)
    params, node_cfg = load_params(args)
    fit = DEFAULT_FIT
    if args.fit is not None:
        fit = tuple(n.strip() for n in args.fit.split(",") if n.strip())
        if not fit or any(n.startswith("kinematic.") for n in fit):
            raise CliError(f"--fit {_one_line(repr(args.fit))}: give dynamics parameter names "
                           "(the kinematic baselines always fit their own)")
        from .tools.fitting.calibration import _check_fit_names

        _check_fit_names(fit)               # before the bags are read
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise CliError(f"--jobs {args.jobs}: must be at least 1 and at most {MAX_JOBS}")
    if args.outage is not None and not 0.0 < args.outage < 1.0:
        raise CliError(f"--outage {args.outage:g}: a fraction of each test bag, in (0, 1)")
    _check_held_out(args.train, args.test)
    setup = _terrain_setup(args, params, node_cfg)       # refusals before any work
    accept = _accept_shrink(args)
    opts = EvalOptions(accept_shrink=accept, rate_hz=node_cfg.rate_hz, settle_s=args.settle_s,
                       truth_delay_s=_truth_delay(args), dynamics_fit=fit,
                       objective=args.objective, outage_fraction=args.outage,
                       adapt=AdaptSettings.from_node(node_cfg),
                       read_args=_read_args(args, params, node_cfg), settings=node_cfg)
    # stage lines on stderr, flushed (also into a pipe); on a terminal also a status line:
    # bags read, fits done, time left
    meter = Progress(f"{PROG} evaluate")
    try:
        rep = evaluate(args.train, args.test, params, opts, args.jobs or 0,
                       lambda text: meter.line(f"evaluate: {text}"), meter)
    except BagError as exc:
        raise CliError(str(exc)) from None
    finally:
        meter.close()
    if args.plots:
        rep["plots"] = [str(p) for p in _plots(write_plots, rep, args.plots)]
    out = public(rep)
    print(table(rep))
    if setup is not None:
        make, terrain_cfg = setup
        out["terrain_library"] = _evaluate_terrains(args, params, terrain_cfg, make)
    if args.output:
        _write(args.output, json_text(out) + "\n")
        print(f"wrote {args.output}")
    return 0


def _ros_init():
    """SIGINT/SIGTERM as a stop flag (before rclpy is imported), then rclpy without its own
    handlers (they would shut the context down under a publishing loop); returns the flag."""
    from .ros.shutdown import StopRequest

    stop = StopRequest.install()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return stop


def cmd_play(args: argparse.Namespace) -> int:
    stop = _ros_init()
    import rclpy

    from .ros.tools.player import play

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


def cmd_record(args: argparse.Namespace) -> int:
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

    from .ros.tools.player import record

    try:
        n = record(args.bag, topics, args.duration, args.storage, not args.wall_clock,
                   stop=lambda: stop.requested)
    finally:
        rclpy.try_shutdown()
    print(f"recorded {n} messages to {args.bag}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .ros.tools.demo import DEFAULT_TEST, DEFAULT_TRAIN, run_demo
    from .tools.io.resources import bag_path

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


def cmd_warmup(args: argparse.Namespace) -> int:
    """Build the numba cache now (after an install, or in a deployment step), so that the
    node's and the demo's first start loads the kernels instead of compiling them."""
    from .model._numba_cache import PROBLEM, compile_notice, effective_cache_dir
    from .model.stepping import warm_up_kernels

    if PROBLEM:                  # compiling into a temporary directory would warm nothing up
        raise CliError(PROBLEM[0])
    with compile_notice(lambda text: print(text, file=sys.stderr, flush=True)) as compiled:
        seconds = warm_up_kernels()
    state = "compiled" if compiled else "already cached, loaded"
    print(f"model kernels {state} in {seconds:.1f} s ({effective_cache_dir()})")
    return 0


def warmup_main() -> int:
    """``ros2 run trackdyn_odom warmup`` (colcon installs it beside ``node``)."""
    return main(["warmup", *sys.argv[1:]])


#: least ground-truth motion [m] the calibration bags must hold together (see cmd_calibrate):
#: the path, plus half the tread times the turning (what a track travels in a pivot)
MIN_CALIBRATION_PATH_M = 1.0


def cmd_calibrate(args: argparse.Namespace) -> int:
    import time

    from .tools.fitting.calibration import _check_fit_names
    from .tools.io.progress import Progress

    t0 = time.monotonic()
    _bounded("--settle-s", args.settle_s, 0.0, MAX_SETTLE_S)
    _output_file(args.output)
    params, node_cfg = load_params(args)
    fit = None
    if args.fit is not None:
        fit = [n.strip() for n in args.fit.split(",") if n.strip()]
        if not fit:
            raise CliError(f"--fit {_one_line(repr(args.fit))}: no parameter names")
        _check_fit_names(fit)               # before the bags are read
    accept = _accept_shrink(args)
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise CliError(f"--jobs {args.jobs}: must be at least 1 and at most {MAX_JOBS}")
    # a status line on a terminal (bags read, fits done, time left); each line of the report
    # is printed (and flushed) when it is known, so a pipe or a log follows the work too
    meter = Progress(f"{PROG} calibrate")
    try:
        return _calibrate(args, params, node_cfg, fit, accept, meter, t0)
    finally:
        meter.close()


def _calibrate(args: argparse.Namespace, params, node_cfg, fit, accept: Optional[float],
               meter, t0: float) -> int:
    import time

    import numpy as np

    from .tools.io.bagio import BagError
    from .tools.fitting.calibration import prepare
    from .tools.fitting.crossval import calibration_report, noise_parameters
    from .tools.metrics.replay import input_warnings
    from .tools.io.paramfile import write_parameter_file

    datas, delays, paths_m, turns_rad = [], [], [], []
    meter.start("bags read", len(args.bags))
    for bag in args.bags:
        data, delay = _read_bag(args, bag, params, node_cfg)
        delays.append(f"  {bag}: truth delay {delay['truth_delay_s']} s "
                      f"({delay['truth_delay_source']})")
        try:
            run = prepare(data, node_cfg.rate_hz, args.settle_s, node_cfg)  # one line if unusable
        except BagError as exc:
            raise CliError(str(exc)) from None
        datas.append(data)
        paths_m.append(float(np.hypot(np.diff(run.x), np.diff(run.y)).sum()))
        turns_rad.append(float(np.abs(np.diff(run.yaw)).sum()))      # yaw is unwrapped
        meter.line(delays[-1], sys.stdout)
        for line in input_warnings(data, None, node_cfg.max_track_speed_mps):
            meter.line(f"{PROG} calibrate: warning: {bag}: {line}")
        meter.advance()
    # turning in place is motion (a pivot is the best drive for the tread): counted as the
    # distance each track travels in it, half the tread times the heading change
    half_tread_m = 0.5 * params.vehicle.tread_m
    if sum(paths_m) + half_tread_m * sum(turns_rad) < MIN_CALIBRATION_PATH_M:
        # standing still, every model is exact: the fit, its errors in % of distance (inf)
        # and a twist noise of ~0 (a file that claims near-perfect twist) would say nothing
        raise CliError(f"the bags' ground truth moves {sum(paths_m):.2f} m and turns "
                       f"{sum(turns_rad):.2f} rad in all (under {MIN_CALIBRATION_PATH_M:g} m "
                       "of track travel): they do not move, nothing to calibrate on; record a "
                       "drive")
    for bag, path_m, turn_rad in zip(args.bags, paths_m, turns_rad):
        if path_m + half_tread_m * turn_rad < MIN_CALIBRATION_PATH_M:
            meter.line(f"{PROG} calibrate: warning: {bag}: its ground truth moves "
                       f"{path_m:.2f} m and turns {turn_rad:.2f} rad: it does not move (it "
                       "counts, as standstill, in the fit and the noise)")
    if sum(paths_m) < MIN_CALIBRATION_PATH_M:
        meter.line(f"{PROG} calibrate: warning: the bags' ground truth moves "
                   f"{sum(paths_m):.2f} m in all and only turns ({sum(turns_rad):.2f} rad): "
                   "the fit and the twist noise know nothing of driving along (the speed's "
                   "noise is sized on turning in place)")
    import os
    from concurrent.futures import ProcessPoolExecutor

    from .tools.fitting.crossval import calibrate_bags

    jobs = args.jobs or os.cpu_count() or 1
    # the fits (and scorings) in a pool of ``jobs`` processes; a fit that runs alone (the
    # final one) evaluates its Jacobian's columns in ``jobs`` processes of its own
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        fitted, choices = calibrate_bags(datas, params, fit, node_cfg.rate_hz, args.settle_s,
                                         node_cfg, args.objective,
                                         pool.map if jobs > 1 else map, accept, meter, jobs)
    noise = noise_parameters(choices)
    gyro_lines = []
    if all(d.gyro is not None for d in datas):
        from .tools.fitting.gyroaid import gyro_scale_of

        meter.start("fitting the gyro scale", 0)
        noise["imu_yaw_scale"] = gyro_scale_of(datas, node_cfg.rate_hz, args.settle_s,
                                               node_cfg)
        gyro_lines.append(f"gyro ({args.imu_topic}): imu_yaw_scale {noise['imu_yaw_scale']:g}, "
                          "fitted against the truth heading over 20 s windows")
    meter.close()
    body = calibration_report(datas, choices, gyro_lines)
    report = "\n".join(delays + [body])
    print(body)                          # the delays were printed as the bags were read
    header = (f"Fitted by trackdyn-odom calibrate on {len(datas)} bag(s):\n"
              + "".join(f"  {b}\n" for b in args.bags)
              + f"base parameters: {args.params or 'bundled sand.yaml'}\n" + report)
    extras = {k: v for k, v in node_cfg.as_dict().items()
              if k not in ("input",) and v is not None} if args.keep_node else {}
    extras.update(noise)                 # the twist noise of the calibrated models, always
    try:
        write_parameter_file(args.output, fitted, header, extras)
    except OSError as exc:
        raise CliError(f"cannot write {args.output}: {exc.strerror or exc}") from None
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
    p.add_argument("--adapt-seconds", type=float, default=60.0,
                   help="length of the node-with-adaptation comparison (0 skips it; default 60)")
    p.add_argument("--gyro-seconds", type=float, default=30.0,
                   help="length of the node-with-a-200-Hz-gyro comparison (0 skips it; "
                        "default 30)")
    p.add_argument("--terrain-seconds", type=float, default=20.0,
                   help="seconds of 100 Hz stepping over which terrain_select auto's extra CPU "
                        "per library size is measured (0: skip; JSON 'terrain_auto')")
    p.add_argument("--node-seconds", type=float, default=20.0,
                   help="length of the node CPU/latency measurement (0 skips it; default 20)")
    p.add_argument("--against", metavar="DIR",
                   help="also time the dynamics model of the source tree DIR (an earlier "
                        "checkout) in the same run, alternately with this one; prints the ratio")
    p.add_argument("--output", metavar="JSON", help="also write the report here")
    p.set_defaults(func=cmd_bench)

    from .tools.simulation.scenarios import DRIVES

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
    p.add_argument("--outage", metavar="START_S[:END_S]", help="GNSS-outage protocol: the "
                   "truth is the reference until START_S (seconds from the first sample), then "
                   "withheld; errors over the outage, every model re-anchored on the truth pose "
                   "at START_S (JSON 'outage')")
    p.add_argument("--adapt", action="store_true", help="with --outage: also the adaptive "
                   "models, re-fitted online on the reference before the outage")
    _add_terrain_args(p)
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
    p.add_argument("--jobs", type=int, help="processes (default: the machine's cores)")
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
    p.add_argument("--outage", type=float, metavar="FRACTION", help="also the GNSS-outage "
                   "protocol per test bag: the truth is the reference for the first FRACTION "
                   "of the bag (e.g. 0.5), then withheld; fixed and adaptive models compared "
                   "over the rest")
    _add_objective_arg(p)
    _add_terrain_args(p)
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
    p.add_argument("--max-gap", type=float, metavar="S",
                   help="shorten gaps in the bag longer than S seconds to S (the clock jumps "
                        "over the rest); default: wait them out, as ros2 bag play")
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

    p = sub.add_parser("warmup", help="compile the model kernels into the numba cache once "
                       "(after an install), so that the node's first start is warm")
    p.set_defaults(func=cmd_warmup)

    sub.add_parser("node", help="run the ROS 2 odometry node (what `ros2 run trackdyn_odom node` "
                                "runs): trackdyn-odom node [--ros-args ...]", add_help=False)
    for extra in EXTRA_COMMANDS:
        extra(sub)
    return parser


#: Functions adding more subcommands (node, bag replay, ...), registered by later modules.
EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = []


def cmd_params(args: argparse.Namespace) -> int:
    """Print (or write) a document generated from the parameter spec."""
    from .tools.io import paramdoc

    text = paramdoc.markdown() if args.markdown else paramdoc.example_yaml()
    if args.output:
        _write(args.output, text)
    else:
        sys.stdout.write(text)
    return 0


def _add_params_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="print the parameter reference generated from the "
                       "parameter spec (doc/parameters.md, config/node_example.yaml)",
                       description="Print every model and node parameter with its unit, "
                                   "default, range and meaning, as Markdown (doc/parameters.md) "
                                   "or as a fully commented parameter file "
                                   "(config/node_example.yaml).")
    kind = p.add_mutually_exclusive_group(required=True)
    kind.add_argument("--markdown", action="store_true", help="the Markdown reference")
    kind.add_argument("--example-yaml", action="store_true",
                      help="the commented example parameter file")
    p.add_argument("--output", metavar="FILE", help="write it here instead of printing it")
    p.set_defaults(func=cmd_params)


EXTRA_COMMANDS.append(_add_params_command)


#: The libraries under numpy and scipy choose their code by the CPU they load on: glibc's libm
#: an FMA build of exp, log, sin, cos, atan2, pow (numpy's float64 loops and Python's math call
#: it), OpenBLAS a kernel per CPU family (dot, @, lstsq, SVD, hence scipy's least_squares), and
#: numpy SIMD loops (tanh). Each rounds differently, and the fits' flat valleys turned those
#: last bits into different fitted parameters and figures on different machines (issue 22
#: item 4). The command line pins all three to their baseline code, which every x86-64 runs, so
#: the same command prints the same figures everywhere (the model kernels do not need it: they
#: use model/detmath.py). Set before the libraries load, so main() starts the process again
#: with them when they are missing; TRACKDYN_ODOM_NATIVE_MATH=1 keeps the CPU's own code.
PINNED_MATH_ENV = {
    "OPENBLAS_CORETYPE": "Prescott",
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4",
}
PINNED_GLIBC_TUNABLE = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX,-FMA4,-AVX512F"


def pinned_math_env(environ: dict[str, str]) -> dict[str, str] | None:
    """The environment with the CPU dispatch of libm, OpenBLAS and numpy pinned, or None where
    ``environ`` has it already (or asks for the native code, or this is no x86-64 Linux)."""
    import platform

    if (environ.get("TRACKDYN_ODOM_NATIVE_MATH") == "1" or not sys.platform.startswith("linux")
            or platform.machine().lower() not in ("x86_64", "amd64")):
        return None
    env = dict(environ)
    env.update(PINNED_MATH_ENV)
    tunables = env.get("GLIBC_TUNABLES", "")
    if PINNED_GLIBC_TUNABLE not in tunables.split(":"):
        # appended: the last setting of a tunable wins, the user's other tunables stay
        env["GLIBC_TUNABLES"] = f"{tunables}:{PINNED_GLIBC_TUNABLE}" if tunables \
            else PINNED_GLIBC_TUNABLE
    return None if env == dict(environ) else env


def main(argv: Sequence[str] | None = None) -> int:
    if argv is None:
        env = pinned_math_env(dict(os.environ))
        if env is not None:
            # the same command again, with the pinned maths (see PINNED_MATH_ENV)
            sys.stdout.flush()
            os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["node"]:
        # everything after `node` belongs to ROS (--ros-args ...), not to argparse; first, so
        # that the node's signal handlers are in place before anything heavy is imported
        from .ros.node import main as node_main

        return node_main([f"{PROG} node", *argv[1:]])
    import signal

    from .model.parameters import ParameterError
    from .tools.io.bagio import BagError
    from .tools.simulation.simulate import InputError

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
        from .ros.node import NO_RCLPY

        print(f"{PROG} {args.command}: error: {NO_RCLPY} (no module {exc.name})",
              file=sys.stderr)
        return 2


#: commands whose stdout stays block-buffered: ``simulate -o -`` writes its CSV there (data,
#: not lines for a reader to follow; a flush per row would cost a system call each)
BLOCK_BUFFERED = ("simulate",)


def _line_buffered(stream) -> None:
    """Each line a command prints flushed at once, also into a pipe or a file, which Python
    buffers by blocks otherwise: ``calibrate`` on 1000 bags printed nothing for minutes, then
    everything at its end (issue 23 item 10)."""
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


if __name__ == "__main__":
    sys.exit(main())

"""What the commands share: the one-line error, the checks of options and outputs made before any
work, the argument groups and the parameter and bag reading."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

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
    from ..tools.io.files import check_output_file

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
    from ..tools.io.files import input_clash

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
    from ..tools.io.files import check_output_dir

    try:
        return check_output_dir(path, may_create=True)
    except OSError as exc:
        raise CliError(f"cannot write to {path}: {exc.strerror or exc}") from None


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
                        "bag's gyro (--imu-topic) and, with --outage, from the truth before "
                        "the outage as its reference, as the node's terrain_select auto")
    p.add_argument("--terrain-topic", metavar="TOPIC",
                   help="with --terrains: switch to the names of this std_msgs/String topic "
                        "of the bag at their log times, as the node's terrain_select topic")


def _terrain_setup(args: argparse.Namespace, params, node_cfg):
    """(make, node settings) for a replay with --terrains: ``make(cfg)`` a fresh
    ReplayTerrain for one replay with settings ``cfg``; None without --terrains. Every
    refusal is one line (CliError)."""
    import dataclasses

    from ..model.parameters import ParameterError
    from ..model.terrain_auto import AutoTerrain
    from ..model.terrains import TerrainSelector, TerrainSwitcher
    from ..tools.io.bagio import BagError
    from ..tools.io.terrainfile import load_library, read_terrain_topic
    from ..tools.metrics.replay import ReplayTerrain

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
    if getattr(args, "adapt", False):
        raise CliError("--adapt with --terrains: not both (an online fit would replace the "
                       "library's terrain values)")
    if getattr(args, "outage", None) is not None and not args.terrain_select:
        raise CliError("--terrains with --outage needs --terrain-select auto (the truth before "
                       "the outage is the automatic choice's reference)")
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


def _terrain_reference(terrain, data, until_s, cfg) -> None:
    """With the automatic choice and a reference span (``until_s``: seconds from the bag's
    first sample, the start of the outage; None: no reference), the bag's truth before it
    becomes ``terrain``'s reference, judged by the adaptation's checks."""
    import numpy as np

    from ..tools.adaptation.reference import ReferenceCheck
    from ..tools.io.bagio import NS

    tr = data.truth
    if until_s is None or terrain.switcher.auto is None or tr is None:
        return
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    k = tr.t_ns < first + int(round(until_s * NS))
    terrain.reference = (tr.t_ns[k], tr.x_m[k], tr.y_m[k], np.asarray(tr.yaw_rad)[k])
    terrain.check = ReferenceCheck(cfg)


def _reference_until_s(args: argparse.Namespace, data) -> Optional[float]:
    """Where the reference of the automatic choice ends [s from the first sample]: replay's
    ``--outage START_S[:END_S]`` start, evaluate's ``--outage FRACTION`` of the bag; None
    without --outage."""
    outage = getattr(args, "outage", None)
    if outage is None:
        return None
    if isinstance(outage, str):
        from ..tools.adaptation.adapt import parse_outage

        return parse_outage(outage)[0]
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    return float(outage) * (data.end_ns - first) / 1e9


def _replay_with(data, params, node_cfg, make, bag: str = "",
                 reference_until_s: Optional[float] = None):
    """One replay of ``data`` (read from ``bag``): on the terrain library of ``make``
    (:func:`_terrain_setup`) when given, else on ``params``; with the automatic choice the
    truth before ``reference_until_s`` is its reference. BagError becomes CliError."""
    from ..tools.io.bagio import BagError
    from ..tools.metrics.replay import replay

    terrain = make(node_cfg, bag) if make is not None else None
    if terrain is not None:
        _terrain_reference(terrain, data, reference_until_s, node_cfg)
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
    from ..tools.metrics.replay import timeline_json

    start = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    sel = terrain.switcher.selector
    out = {"terrains": {name: str(f) for name, f in zip(sel.library.names, args.terrains)},
           "terrain_select": sel.mode, "terrain_timeline": timeline_json(result, start)}
    if sel.mode == "auto":
        until = _reference_until_s(args, data)
        out["terrain_reference_until_s"] = None if until is None else round(until, 3)
    return out


def _write(path: str, text: str) -> None:
    from ..tools.io.files import write_text_atomic

    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None


def _plots(write, *args) -> list:
    """Run a plot writer; a file it cannot write becomes one line (each figure is atomic)."""
    try:
        return write(*args)
    except OSError as exc:
        raise CliError(f"cannot write the plots: {exc.strerror or exc}") from None


def _add_params_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="YAML",
                   help="parameter file (default: the bundled config/sand.yaml, paper Table 1)")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override a parameter by its dotted name, e.g. "
                        "terrain.lateral_shear_ratio=0.4 (repeatable)")


def load_params(args: argparse.Namespace):
    """Model parameters from --params/--set (bundled sand.yaml by default); node parameters
    in the same file are accepted and returned, so one file serves the node and the tools."""
    from ..model.parameters import NODE_KEYS, NodeSettings
    from ..tools.io.paramfile import load, parse_assignments
    from ..tools.io.resources import config_path
    from ..tools.io.rosnames import without_ros_names

    path = args.params if args.params else config_path("sand.yaml")
    params, extras = load(path, parse_assignments(args.set), NODE_KEYS)
    return params, NodeSettings.from_values(without_ros_names(extras))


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
    from ..tools.fitting.latency import parse_truth_delay

    try:
        return parse_truth_delay(args.truth_delay)
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _read_bag(args: argparse.Namespace, bag: str, params, node_cfg, progress: bool = False):
    """A bag read as the node would read it, its truth shifted by --truth-delay; returns
    (BagData, {truth_delay_s, truth_delay_source}). Bag errors become CliError."""
    from ..tools.io.bagio import BagError, read_bag
    from ..tools.fitting.latency import resolve_truth_delay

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

    from ..tools.fitting.crossval import IN_SAMPLE_WARNING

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


#: most worker processes of evaluate and calibrate (each holds its bags and a numba runtime)
MAX_JOBS = 64
#: longest --settle-s [s]
MAX_SETTLE_S = 3600.0


def _check_held_out(train: Sequence[str], test: Sequence[str]) -> None:
    """Refuse a test bag that is also a train bag (the same path through symlinks or hard
    links, or a copy with the same content): its figures would be in-sample, printed as the
    held-out comparison. Refused rather than warned: a warning on stderr is lost once the
    table or the JSON is copied (neither would say it), and every figure of ``evaluate`` is
    defined as held out; ``calibrate`` prints the in-sample fit for who wants it."""
    from ..tools.io.files import same_inputs

    shared = same_inputs(train, test)
    if shared:
        b, a, how = shared[0]
        more = f" (and {len(shared) - 1} more)" if len(shared) > 1 else ""
        raise CliError(f"test bag {b} is the train bag {a} ({how}){more}: its figures would "
                       "be in-sample, not held out; give test bags the fit never saw "
                       "(`calibrate` prints the in-sample fit)")


def _ros_init():
    """SIGINT/SIGTERM as a stop flag (before rclpy is imported), then rclpy without its own
    handlers (they would shut the context down under a publishing loop); returns the flag."""
    from ..ros.shutdown import StopRequest

    stop = StopRequest.install()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    return stop


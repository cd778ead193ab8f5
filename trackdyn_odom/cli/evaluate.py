"""``trackdyn-odom evaluate``: calibrate every model on train bags, compare them on test bags."""
from __future__ import annotations

import argparse
import sys

from .common import (MAX_JOBS, MAX_SETTLE_S, PROG, CliError, _accept_shrink,
                    _add_bag_input_args, _add_objective_arg, _add_params_args, _add_terrain_args,
                    _bounded, _check_held_out, load_params, _one_line, _output_dir, _output_file,
                    _plots, _read_args, _read_bag, _reference_until_s, _replay_with,
                    _terrain_report, _terrain_setup, _truth_delay, _write)

HELP = "calibrate every model on train bags, compare them on test bags"
DESCRIPTION = ("Fits the dynamics model, diff_drive_controller's kinematic model (tread and "
               "left/right multipliers) and ICR kinematics on the train bags with the same "
               "residuals, replays each test bag through them and the uncalibrated kinematic "
               "model, and prints one table of held-out errors.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--train", nargs="+", required=True, metavar="BAG")
    parser.add_argument("--test", nargs="+", required=True, metavar="BAG")
    _add_params_args(parser)
    parser.add_argument("--output", metavar="JSON", help="write the full report here")
    parser.add_argument("--plots", metavar="DIR", help="a trajectory figure per test bag")
    parser.add_argument("--jobs", type=int, help="processes (default: the machine's cores)")
    parser.add_argument("--fit", metavar="NAMES", help="the dynamics model's fitted parameters "
                        "(default as calibrate)")
    parser.add_argument("--settle-s", type=float, default=5.0,
                        help="ignore the first seconds of each train bag in the fit")
    parser.add_argument("--outage", type=float, metavar="FRACTION", help="also the GNSS-outage "
                        "protocol per test bag: the truth is the reference for the first FRACTION "
                        "of the bag (e.g. 0.5), then withheld; fixed and adaptive models compared "
                        "over the rest; with --terrains --terrain-select auto also the "
                        "automatic choice's reference")
    _add_objective_arg(parser)
    _add_terrain_args(parser)
    _add_bag_input_args(parser)


def main(args: argparse.Namespace) -> int:
    from ..tools.io.bagio import BagError
    from ..tools.fitting.calibration import DEFAULT_FIT
    from ..tools.adaptation.adapt import AdaptSettings
    from ..tools.evaluation.evaluate import (EvalOptions, evaluate, public, table,
                                            write_plots)
    from ..tools.io.progress import Progress
    from ..tools.io.files import json_text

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
        from ..tools.fitting.calibration import _check_fit_names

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


def _evaluate_terrains(args: argparse.Namespace, params, node_cfg, make) -> dict:
    """evaluate's rows of the terrain library (calibrated beforehand, not by this run) on
    each test bag: the models' metrics (and the gyro-aided rows where the bag has a gyro) and
    the timeline, as ``replay --terrains`` gives them; prints one line per bag and model."""
    import dataclasses

    from ..tools.metrics.replay import metrics

    out = {}
    for bag in args.test:
        data, _ = _read_bag(args, bag, params, node_cfg)
        if data.truth is None:
            continue
        until_s = _reference_until_s(args, data)
        result = _replay_with(data, params, node_cfg, make, bag, until_s)
        row = {"models": metrics(data, result)["models"]}
        for line in result.terrain_warnings or []:
            print(f"{PROG} evaluate: warning: {bag}: {line}", file=sys.stderr)
        if data.gyro is not None:
            imu = _replay_with(data, params, dataclasses.replace(node_cfg,
                                                                 heading_source="imu"),
                               make, bag, until_s)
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


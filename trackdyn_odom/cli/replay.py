"""``trackdyn-odom replay``: run both models offline over a bag and evaluate them."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import (PROG, CliError, _add_bag_input_args, _add_params_args, _add_terrain_args,
                    load_params, _output_dir, _output_file, _plots, _read_bag, _replay_with,
                    _terrain_report, _terrain_setup, _write)

HELP = "run both models offline over a bag and evaluate them"
DESCRIPTION = ("Replay a bag's sprocket speeds through both models with the node's stepping "
               "code; with ground truth, report the paper's metrics.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag")
    _add_params_args(parser)
    parser.add_argument("--output", metavar="JSON",
                        help="write the report here (and print a table)")
    parser.add_argument("--plots", metavar="DIR", help="write PNG figures here")
    parser.add_argument("--outage", metavar="START_S[:END_S]",
                        help="GNSS-outage protocol: the truth is the reference until START_S "
                             "(seconds from the first sample), then withheld; errors over the "
                             "outage, every model re-anchored on the truth pose at START_S (JSON "
                             "'outage'); with --terrains --terrain-select auto the truth before "
                             "START_S is the automatic choice's reference")
    parser.add_argument("--adapt", action="store_true", help="with --outage: also the adaptive "
                        "models, re-fitted online on the reference before the outage")
    _add_terrain_args(parser)
    _add_bag_input_args(parser)


def main(args: argparse.Namespace) -> int:
    from ..tools.metrics.replay import input_warnings, report, write_plots
    from ..tools.io.files import json_text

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
    if outage is not None and data.truth is None:
        raise CliError(f"{args.bag}: no ground truth: --outage needs a reference")
    until_s = outage[0] if outage is not None else None
    result = _replay_with(data, params, node_cfg, make, args.bag, until_s)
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

        from ..tools.metrics.replay import metrics

        # the gyro-aided rows: the node's stepping with heading_source imu
        imu = _replay_with(data, params, dataclasses.replace(node_cfg, heading_source="imu"),
                           make, args.bag, until_s)
        for name, row in metrics(data, imu)["models"].items():
            rep["models"][f"{name}_imu"] = row
    if outage is not None and make is None:
        # with a library the outage is the end of the automatic choice's reference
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



def _outage_span(args: argparse.Namespace):
    """replay's --outage START_S[:END_S] and --adapt, checked before any work: (start, end or
    None), or None without --outage."""
    from ..tools.adaptation.adapt import parse_outage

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
    from ..tools.adaptation.adapt import AdaptSettings, outage_report
    from ..tools.io.bagio import BagError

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



def _table(rep: dict, source: str) -> str:
    """Side-by-side summary of a replay report; ``source``: the values the models ran with
    (:func:`_params_source`)."""
    from ..tools.metrics.replay import comparison_table

    models = rep["models"]
    if "mean_position_error_m" not in models["dynamics"]:
        return (f"{rep['bag']}: {rep['duration_s']} s, no ground truth; dynamics path "
                f"{models['dynamics']['distance_m']} m, "
                f"kinematic {models['kinematic']['distance_m']} m (parameters: {source})")
    return "\n".join([f"{rep['bag']}: {rep['duration_s']} s, {rep['distance_m']} m of ground "
                      f"truth; parameters: {source}"] + comparison_table(models))


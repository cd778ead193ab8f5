"""``trackdyn-odom scenario``: write a synthetic driving scenario as a rosbag2 bag."""
from __future__ import annotations

import argparse

from .common import CliError, _add_params_args, load_params, _new_bag

HELP = "write a synthetic driving scenario as a rosbag2 bag"
DESCRIPTION = ("Write a scenario bag: /clock (100 Hz), left/right_sprocket_speed "
               "(std_msgs/Float64, 50 Hz, with optional noise, quantisation and dropouts) and "
               "/ground_truth/odom (nav_msgs/Odometry, 20 Hz). The ground truth is made by the "
               "dynamics model itself with the truth parameters, so these bags test plumbing and "
               "robustness, not accuracy.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..tools.simulation.scenarios import DRIVES

    parser.add_argument("name", choices=sorted(DRIVES))
    _add_params_args(parser)
    parser.add_argument("--truth-params", metavar="YAML", help="parameters of the model that makes "
                        "the ground truth (default: --params)")
    parser.add_argument("--truth-set", metavar="KEY=VALUE", action="append", default=[],
                        help="override a truth parameter (repeatable)")
    parser.add_argument("--output", required=True, metavar="BAG", help="bag directory to create")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--noise", default="", metavar="SPEC",
                        help="sensor faults, e.g. sigma=0.02,quantum=0.005,dropout=0.01,seed=1 "
                             "(m/s, m/s, probability; default none)")


def main(args: argparse.Namespace) -> int:
    from ..tools.io.bagio import BagError
    from ..tools.io.paramfile import apply_overrides, load, parse_assignments
    from ..tools.simulation.scenario_bags import Noise, write_scenario_bag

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


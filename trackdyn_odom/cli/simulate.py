"""``trackdyn-odom simulate``: run both models offline on a track-speed CSV."""
from __future__ import annotations

import argparse
import io
import sys

from .common import CliError, _add_params_args, load_params, _output_file

HELP = "run both models offline on a track-speed CSV"
DESCRIPTION = ("Run the dynamics model and the kinematic baseline on held track speeds from a CSV "
               "(header t,u_l,u_r in s and m/s). Without --input, a bundled 90 s example drive is "
               "used.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _add_params_args(parser)
    parser.add_argument("--input", metavar="CSV", help="input CSV, '-' for stdin "
                                                       "(default: the bundled example drive)")
    parser.add_argument("--output", metavar="CSV", help="output CSV ('-' for stdout): "
                        "t,dyn_x,dyn_y,dyn_theta,dyn_vx,dyn_vy,dyn_omega,kin_x,kin_y,kin_theta")
    parser.add_argument("--rate", type=float, default=100.0, help="model rate [Hz] (default 100)")


def main(args: argparse.Namespace) -> int:
    from ..tools.io.files import atomic_file
    from ..tools.io.resources import data_path
    from ..tools.simulation.simulate import check_steps, read_inputs_csv, simulate_to_csv, summary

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



def _rate_hz(option: str, value: float) -> float:
    """A model rate [Hz] from the command line, within the node's ``rate_hz`` bounds."""
    from ..model.parameters import NODE_SPEC_BY_NAME

    from ..model.parameters import ParameterError

    spec = NODE_SPEC_BY_NAME["rate_hz"]
    try:
        return spec.coerce(value)
    except ParameterError:
        raise CliError(f"{option} {value:g}: must be a positive rate in Hz, {spec.bounds_text()} "
                       "(the node's rate_hz)") from None



class _Discard(io.StringIO):
    """A text sink that keeps nothing (simulate without --output prints only the summary)."""

    def write(self, text: str) -> int:
        return len(text)


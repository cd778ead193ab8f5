"""``trackdyn-odom calibrate``: fit both models to drives with ground truth."""
from __future__ import annotations

import argparse
import sys
from typing import Optional

from .common import (MAX_JOBS, MAX_SETTLE_S, PROG, CliError, _accept_shrink,
                    _add_bag_input_args, _add_objective_arg, _add_params_args, _bounded,
                    load_params, _one_line, _output_file, _read_bag)

HELP = "fit both models to drives with ground truth"
DESCRIPTION = ("Bounded least squares of the dynamics model's and the kinematic baseline's "
               "parameters against the bags' ground truth (yaw rate, body speed, 5 s position "
               "drift), the same residuals for both; prints both models' residuals side by side "
               "and writes a complete parameter file with both fitted sets.")

#: least ground-truth motion [m] the calibration bags must hold together (see main):
#: the path, plus half the tread times the turning (what a track travels in a pivot)
MIN_CALIBRATION_PATH_M = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG")
    _add_params_args(parser)
    parser.add_argument("--output", required=True, metavar="YAML")
    parser.add_argument("--fit", metavar="NAMES", help="comma-separated dotted names; kinematic.* "
                        "names fit the kinematic baseline, others the dynamics model (default: "
                        "terrain.shear_modulus_m,terrain.lateral_shear_ratio,"
                        "terrain.rolling_resistance,terrain.friction_angle_deg and the baseline's "
                        "multipliers, or its ICR positions with kinematic.model: icr)")
    _add_bag_input_args(parser)
    parser.add_argument("--settle-s", type=float, default=5.0,
                        help="ignore the first seconds of each bag (the model starts at rest)")
    parser.add_argument("--keep-node", action="store_true",
                        help="also write the node parameters of --params into the output")
    parser.add_argument("--jobs", type=int, help="processes (default: the machine's cores)")
    _add_objective_arg(parser)


def main(args: argparse.Namespace) -> int:
    import time

    from ..tools.fitting.calibration import _check_fit_names
    from ..tools.io.progress import Progress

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



def _load_bag(job: tuple):
    """One bag read as the node reads it and prepared for fitting (in a worker process):
    (BagData, truth delay, Run); CliError with one line for a bag that cannot be used."""
    from ..tools.io.bagio import BagError
    from ..tools.fitting.calibration import prepare

    args, bag, params, node_cfg = job
    data, delay = _read_bag(args, bag, params, node_cfg)
    try:
        run = prepare(data, node_cfg.rate_hz, args.settle_s, node_cfg)  # one line if unusable
    except BagError as exc:
        raise CliError(str(exc)) from None
    return data, delay, run


def _calibrate(args: argparse.Namespace, params, node_cfg, fit, accept: Optional[float],
               meter, t0: float) -> int:
    import os
    from concurrent.futures import ProcessPoolExecutor

    jobs = args.jobs or os.cpu_count() or 1
    # the bags read, the fits and the scorings in a pool of ``jobs`` processes; a dynamics
    # fit evaluates its Jacobian's columns in ``jobs`` processes of its own
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return _calibrate_in(args, params, node_cfg, fit, accept, meter, t0, jobs,
                             pool.map if jobs > 1 else map)


def _calibrate_in(args: argparse.Namespace, params, node_cfg, fit, accept: Optional[float],
                  meter, t0: float, jobs: int, map_fn) -> int:
    import time

    import numpy as np

    from ..tools.fitting.crossval import calibrate_bags, calibration_report, noise_parameters
    from ..tools.metrics.replay import input_warnings
    from ..tools.io.paramfile import write_parameter_file

    datas, runs, delays, paths_m, turns_rad = [], [], [], [], []
    meter.start("bags read", len(args.bags))
    for bag, (data, delay, run) in zip(args.bags, map_fn(
            _load_bag, [(args, bag, params, node_cfg) for bag in args.bags])):
        delays.append(f"  {bag}: truth delay {delay['truth_delay_s']} s "
                      f"({delay['truth_delay_source']})")
        datas.append(data)
        runs.append(run)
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
    fitted, choices = calibrate_bags(datas, params, fit, node_cfg.rate_hz, args.settle_s,
                                     node_cfg, args.objective, map_fn, accept, meter, jobs,
                                     runs)
    noise = noise_parameters(choices)
    gyro_lines = []
    if all(d.gyro is not None for d in datas):
        from ..tools.fitting.gyroaid import gyro_scale_of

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


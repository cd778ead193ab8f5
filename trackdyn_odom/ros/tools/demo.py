"""``trackdyn-odom demo``: calibrate on one bundled bag, run the real node on another.

The bundled bags come from an independent tracked-vehicle simulator (test/data/README.md), so
the ground truth is not made by this project's model. The demo

1. calibrates both models on the train bag (``calibrate``: the dynamics model's terrain, the
   kinematic baseline's diff_drive_controller multipliers) and writes the parameter file;
2. plays the held-out test bag through the node process on simulated time (/clock at 40 Hz, as
   ``ros2 bag play``), records ``odom`` (dynamics) and ``odom_kinematic`` (the baseline) to
   ``<out>/recorded`` (mcap);
3. prints the three models against the test bag's truth: the uncalibrated kinematic model
   (offline replay), the kinematic baseline and the dynamics model (both from the node), and
   writes ``<out>/report.json`` and the plots.

Every label (table, legends, topic lines, ``report.json``'s ``values`` and ``topics``) names
the values each model ran with, as the calibration decided: calibrated, the start values kept
where the cross-validation refused the fit, or uncalibrated.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Optional

import numpy as np

from ...tools.io.bagio import NS, BagError, iter_raw, read_bag, typestore
from ...tools.fitting.crossval import (UNCALIBRATED, calibrate_bags, calibration_report,
                                      noise_parameters)
from ...tools.metrics.replay import (ReplayResult, TruthTrack, replay, trajectory_metrics,
                                write_plots)
from ...tools.evaluation.evaluate import model_parameters
from ...tools.io.files import json_text, replace_dir, write_text_atomic
from ...model._numba_cache import compile_notice
from ...model.stepping import warm_up_kernels
from ...tools.io.paramfile import load, write_parameter_file
from ...tools.io.resources import bag_path, config_path

DEFAULT_TRAIN = "peer_tracked/general"
DEFAULT_TEST = "peer_tracked/turn_v1.5_R4"
DEFAULT_PARAMS = "peer_tracked.yaml"
TABLE = (("mean position error [m]", "mean_position_error_m"),
         ("mean position error [% of distance]", "mean_position_error_pct"),
         ("final position error [m]", "final_position_error_m"),
         ("mean yaw-rate error [deg/s]", "mean_yaw_rate_error_deg_s"),
         ("max heading error [deg]", "max_heading_error_deg"))
#: the table's models, in column order
KEYS = ("kinematic_uncalibrated", "kinematic", "dynamics")
#: a column's width: room for the longest label of the values a model ran with
COLUMN_WIDTH = 20


def recorded_trajectories(bag: Path, query_ns: np.ndarray) -> ReplayResult:
    """The node's odom / odom_kinematic at the query times (last message at or before)."""
    ts = typestore()
    rows: dict[str, list] = {"/odom": [], "/odom_kinematic": []}
    for topic, msgtype, _, raw in iter_raw(bag, rows):
        m = ts.deserialize_cdr(raw, msgtype)
        stamp = m.header.stamp.sec * NS + m.header.stamp.nanosec
        q = m.pose.pose.orientation
        rows[topic].append((stamp, m.pose.pose.position.x, m.pose.pose.position.y,
                            2.0 * np.arctan2(q.z, q.w), m.twist.twist.linear.x,
                            m.twist.twist.linear.y, m.twist.twist.angular.z))
    out = []
    for topic in ("/odom", "/odom_kinematic"):
        a = np.array(sorted(rows[topic]))
        if a.size == 0:
            raise BagError(f"the node published nothing on {topic}")
        idx = np.clip(np.searchsorted(a[:, 0], query_ns, side="right") - 1, 0, len(a) - 1)
        sel = a[idx]
        sel[:, 3] = np.unwrap(sel[:, 3])
        out.append(sel[:, 1:])
    return ReplayResult(query_ns.copy(), out[0], out[1], 0, 0)


def run_through_node(bag: Path, recorded: Path, params_file: Path, rate: float,
                     domain_id: int) -> dict:
    """Play ``bag`` through a node process; record its odometry to ``recorded``."""
    import rclpy

    from .player import Recorder, play

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    # played faster than real time: a queue deep enough for 1 s of the node being busy
    depth = min(10000, max(10, int(100 * rate)))
    node = subprocess.Popen([sys.executable, "-m", "trackdyn_odom.cli", "node", "--ros-args",
                             "--params-file", str(params_file), "-p", "use_sim_time:=true",
                             "-p", f"input_queue_size:={depth}"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    rec = Recorder(recorded, {"odom": "nav_msgs/msg/Odometry",
                              "odom_kinematic": "nav_msgs/msg/Odometry"}, context=ctx)
    stop = threading.Event()
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(rec.node)

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        # the recorder matched to the node's publishers before the first message is played
        deadline = time.monotonic() + 120.0
        while not all(rec.node.count_publishers(t) > 0 for t in ("/odom", "/odom_kinematic")):
            if node.poll() is not None or time.monotonic() > deadline:
                break                  # play() reports a dead node; a slow one records late
            time.sleep(0.05)
        # a node that dies (bad parameters) ends the playback at once, not after the timeout
        info = play(bag, rate=rate, clock_hz=40.0, wait_for="/left_sprocket_speed",
                    wait_timeout_s=120.0, context=ctx, stop=lambda: node.poll() is not None)
        time.sleep(1.0)                      # the last odometry messages
    finally:
        stop.set()
        thread.join(timeout=5)
        executor.shutdown()
        rec.close()
        rclpy.shutdown(context=ctx)
        node.send_signal(signal.SIGINT)
        try:
            _, err = node.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            node.kill()
            err = ""
    if info["interrupted"]:
        tail = err.strip().splitlines()[-1] if err and err.strip() else "no message"
        raise BagError(f"the node exited with status {node.returncode} during the demo: {tail}")
    info["recorded_messages"] = rec.count
    info["node_exit"] = node.returncode
    info["node_stderr_tail"] = err.strip().splitlines()[-3:] if err else []
    return info


def demo_table(models: dict[str, dict], values: dict[str, str]) -> list[str]:
    """The three models side by side, each headed by the values it ran with (``values``:
    calibrated, the start kept where the fit was refused, uncalibrated)."""
    w = COLUMN_WIDTH
    lines = ["  " + " " * 38 + "".join(f"{k.split('_')[0]:>{w}s}" for k in KEYS),
             "  " + " " * 38 + "".join(f"{values[k]:>{w}s}" for k in KEYS)]
    for label, key in TABLE:
        lines.append(f"  {label:38s}" + "".join(f"{models[k][key]:>{w}}" for k in KEYS))
    return lines


def values_of(choices: dict) -> dict[str, str]:
    """The values each of the demo's models ran with: the calibration's choice for the node's
    two (a refused fit runs the start values), the plain kinematic model uncalibrated."""
    return {"kinematic_uncalibrated": UNCALIBRATED,
            **{m: choices[m].values if m in choices else UNCALIBRATED
               for m in ("kinematic", "dynamics")}}


def run_demo(out_dir: str, rate: float = 2.0, train: Optional[str] = None,
             test: Optional[str] = None, params_file: Optional[str] = None) -> int:
    """The demo; its outputs (``calibrated.yaml``, ``recorded/``, ``plots/``, ``report.json``)
    are written under temporary names in ``out_dir`` and put in place together at the end, so
    a failed or interrupted demo leaves the previous ones untouched."""
    import rclpy  # noqa: F401  (without it, fail now, not after the calibration)

    t_start = time.monotonic()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".demo.", suffix=".tmp", dir=out))
    try:
        return _run_demo(out, work, rate, train, test, params_file, t_start)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run_demo(out: Path, work: Path, rate: float, train: Optional[str], test: Optional[str],
              params_file: Optional[str], t_start: float) -> int:
    train_bag = Path(train) if train else bag_path(DEFAULT_TRAIN)
    test_bag = Path(test) if test else bag_path(DEFAULT_TEST)
    base_file = Path(params_file) if params_file else config_path(DEFAULT_PARAMS)
    base, _ = load(base_file)
    data = read_bag(test_bag)
    if data.truth is None:
        raise BagError(f"{test_bag}: no ground truth: the demo compares the node with it")
    with compile_notice(lambda text: print(text, flush=True)):
        warm_up_kernels()          # a cold cache compiles here, and says so, once
    print(f"1/3 calibrating both models on {train_bag.name} ({base_file.name} as the start)...")
    train_data = read_bag(train_bag)
    # what `calibrate` does, with its default of one process per core
    jobs = os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        fitted, choices = calibrate_bags([train_data], base,
                                         map_fn=pool.map if jobs > 1 else map, jobs=jobs)
    calibrated = work / "calibrated.yaml"
    report = calibration_report([train_data], choices)
    noise = noise_parameters(choices)
    write_parameter_file(calibrated, fitted, f"trackdyn-odom demo: calibrated on {train_bag}\n"
                         + report, noise)
    print("\n".join("    " + line for line in report.splitlines()[:5]))
    values = values_of(choices)
    topics = {"/odom": f"dynamics model, {values['dynamics']}",
              "/odom_kinematic": f"kinematic baseline, {values['kinematic']}"}
    print(f"2/3 playing the held-out {test_bag.name} at {rate:g}x through the node "
          "(simulated time, /clock at 40 Hz), recording "
          + ", ".join(f"{t} ({d})" for t, d in topics.items()) + "...")
    run = run_through_node(test_bag, work / "recorded", calibrated, rate,
                           150 + os.getpid() % 80)
    node = recorded_trajectories(work / "recorded", data.truth.t_ns)
    plain = replay(data, model_parameters(fitted)["kinematic_uncalibrated"])
    tr = data.truth
    truth = TruthTrack.of(tr.x_m, tr.y_m, tr.yaw_rad, tr.yaw_rate_radps())
    models = {"kinematic_uncalibrated": trajectory_metrics(truth, plain.kinematic),
              "kinematic": trajectory_metrics(truth, node.kinematic),
              "dynamics": trajectory_metrics(truth, node.dynamics)}
    plots = [out / "plots" / p.name for p in write_plots(
        data, node, work / "plots", f"kinematic ({values['kinematic']})",
        f"dynamics ({values['dynamics']})")]
    rep = {"train": str(train_bag), "test": str(test_bag), "params": str(out / calibrated.name),
           "recorded": str(out / "recorded"), "distance_m": round(truth.distance_m, 2),
           "models": models, "values": values, "topics": topics,
           "note": "calibrated on the train bag, run on the held-out test bag; both bags come "
                   "from an independent tracked-vehicle simulator (not this project's model)",
           "plots": [str(p) for p in plots]}
    write_text_atomic(work / "report.json", json_text(rep) + "\n")
    for name in ("recorded", "plots"):                 # everything complete: put it in place
        replace_dir(work / name, out / name)
    for name in ("calibrated.yaml", "report.json"):
        os.replace(work / name, out / name)
    print(f"3/3 the node's odometry against {test_bag.name}'s ground truth "
          f"({rep['distance_m']} m, held out):")
    print("\n".join(demo_table(models, values)))
    print(f"report {out / 'report.json'}, plots in {out / 'plots'} "
          f"({time.monotonic() - t_start:.0f} s)")
    return 0 if run["node_exit"] == 0 else 1

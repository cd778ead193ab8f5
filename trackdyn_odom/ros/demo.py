"""``trackdyn-odom demo``: a scenario bag played through the real node, against ground truth.

Writes ``<out>/scenario`` (bag), starts the node as a process on simulated time, plays the bag
with /clock at 40 Hz, records ``odom`` and ``odom_kinematic`` to ``<out>/recorded`` (mcap),
then prints a side-by-side table and writes ``<out>/report.json`` and the plots.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..tools.bagio import NS, iter_raw, read_bag, typestore
from ..tools.evaluation import ReplayResult, comparison_table, metrics, write_plots
from ..tools.paramfile import load
from ..tools.resources import config_path
from ..tools.scenario_bags import Noise, write_scenario_bag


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
            raise RuntimeError(f"the node published nothing on {topic}")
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
    node = subprocess.Popen([sys.executable, "-m", "trackdyn_odom.cli", "node", "--ros-args",
                             "--params-file", str(params_file), "-p", "use_sim_time:=true"],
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
        info = play(bag, rate=rate, clock_hz=40.0, wait_for="/left_sprocket_speed",
                    wait_timeout_s=120.0, context=ctx)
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
    info["recorded_messages"] = rec.count
    info["node_exit"] = node.returncode
    info["node_stderr_tail"] = err.strip().splitlines()[-3:] if err else []
    return info


def run_demo(out_dir: str, scenario: str = "general", rate: float = 4.0) -> int:
    t_start = time.monotonic()
    out = Path(out_dir)
    for sub in ("scenario", "recorded", "plots"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    out.mkdir(parents=True, exist_ok=True)
    params_file = config_path("sand.yaml")
    params, _ = load(params_file)
    bag = out / "scenario"
    info = write_scenario_bag(scenario, bag, params, "mcap",
                              Noise(sigma_mps=0.01, dropout=0.005, seed=1))
    print(f"1/3 wrote the {scenario} scenario: {info['duration_s']} s, "
          f"{info['truth_distance_m']} m ({bag})")
    print(f"2/3 playing it at {rate:g}x through the node (simulated time, /clock at 40 Hz)...")
    run = run_through_node(bag, out / "recorded", params_file, rate,
                           150 + os.getpid() % 80)
    data = read_bag(bag)
    result = recorded_trajectories(out / "recorded", data.truth.t_ns)
    rep = {"bag": str(bag), "recorded": str(out / "recorded"),
           "duration_s": info["duration_s"], **metrics(data, result),
           "note": "ground truth made by the dynamics model with the same parameters on clean "
                   "speeds; the bag's speeds carry noise (0.01 m/s) and dropouts (0.5 %): this "
                   "shows the node's plumbing and the kinematic model's drift, not the model's "
                   "accuracy on a real vehicle",
           "plots": [str(p) for p in write_plots(data, result, out / "plots")]}
    (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    print(f"3/3 the node's odometry against ground truth ({rep['distance_m']} m):")
    print("\n".join(comparison_table(rep["models"], indent="  ")))
    print(f"report {out / 'report.json'}, plots in {out / 'plots'} "
          f"({time.monotonic() - t_start:.0f} s)")
    return 0 if run["node_exit"] == 0 else 1

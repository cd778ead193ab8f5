"""Rosbag replay: scenario bags, offline replay and metrics, and the real node replayed from bags
(player -> node on sim time -> recorder), decoded by a reader we did not write (mcap-ros2)."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.io.bagio import Truth, read_bag
from trackdyn_odom.tools.metrics.replay import replay, report
from trackdyn_odom.tools.simulation.scenario_bags import Noise, write_scenario_bag

REPO = Path(__file__).resolve().parents[1]
SAND = REPO / "config" / "sand.yaml"


def cli(cli_cmd, *args, timeout=600):
    return subprocess.run([*cli_cmd, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def bags(tmp_path_factory, sand):
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for name, storage in (("circle", "mcap"), ("general", "sqlite3"), ("braked_turn", "mcap")):
        out[name] = root / name
        write_scenario_bag(name, out[name], sand, storage,
                           Noise(sigma_mps=0.01, quantum_mps=0.001, dropout=0.005, seed=2))
    return out


def test_scenario_command_writes_the_described_bag(cli_cmd, tmp_path):
    bag = tmp_path / "general"
    res = cli(cli_cmd, "scenario", "general", "--params", str(SAND), "--output", str(bag),
              "--storage", "sqlite3", "--noise", "sigma=0.02,dropout=0.01,seed=4")
    assert res.returncode == 0, res.stderr
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        topics = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        duration = (reader.end_time - reader.start_time) / 1e9
    assert topics["/left_sprocket_speed"][0] == "std_msgs/msg/Float64"
    assert topics["/ground_truth/odom"][0] == "nav_msgs/msg/Odometry"
    assert topics["/clock"][0] == "rosgraph_msgs/msg/Clock"
    assert 106 < duration < 108
    assert 0.97 * 50 * duration < topics["/left_sprocket_speed"][1] < 50 * duration  # dropouts
    assert abs(topics["/ground_truth/odom"][1] - 20 * duration) < 3
    data = read_bag(bag)
    dist = np.hypot(*np.diff(np.c_[data.truth.x_m, data.truth.y_m], axis=0).T).sum()
    assert 450 < dist < 530                     # the paper's drive: ~490 m at ~4.6 m/s


def test_replay_with_truth_parameters_and_clean_inputs_is_exact(tmp_path, sand):
    """Plumbing: the same model on the same samples reproduces the truth."""
    bag = tmp_path / "clean"
    write_scenario_bag("stop_and_go", bag, sand, "mcap")
    data = read_bag(bag)
    rep = report(data, replay(data, sand))
    assert rep["models"]["dynamics"]["max_position_error_m"] < 1e-6
    assert rep["models"]["dynamics"]["max_heading_error_deg"] < 1e-6
    assert rep["models"]["kinematic"]["max_position_error_m"] > 1.0


def test_replay_command_report_and_plots(cli_cmd, bags, tmp_path):
    out = tmp_path / "report.json"
    res = cli(cli_cmd, "replay", str(bags["general"]), "--params", str(SAND), "--output",
              str(out), "--plots", str(tmp_path / "plots"))
    assert res.returncode == 0, res.stderr
    rep = json.loads(out.read_text())
    for key in ("bag", "duration_s", "distance_m", "models"):
        assert key in rep
    for model in ("dynamics", "kinematic"):
        for key in ("mean_position_error_m", "max_position_error_m", "mean_position_error_pct",
                    "mean_yaw_rate_error_deg_s", "max_heading_error_deg"):
            assert np.isfinite(rep["models"][model][key])
    d, k = rep["models"]["dynamics"], rep["models"]["kinematic"]
    assert d["mean_position_error_m"] < 0.1 * k["mean_position_error_m"]
    assert "kinematic" in res.stdout and "dynamics" in res.stdout
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == ["errors.png", "heading.png", "speeds.png", "trajectory.png", "yaw_rate.png"]
    assert all((tmp_path / "plots" / p).stat().st_size > 10_000 for p in pngs)


def test_replay_without_truth_reports_summaries(cli_cmd, bags, tmp_path):
    res = cli(cli_cmd, "replay", str(bags["circle"]), "--truth-topic", "/nope", "--output",
              str(tmp_path / "r.json"))
    assert res.returncode == 0, res.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["truth_topic"] is None and rep["models"]["dynamics"]["distance_m"] > 100


def _corrupt(path: Path) -> None:
    for f in path.iterdir():
        if f.suffix in (".mcap", ".db3"):
            f.write_bytes(f.read_bytes()[:300])


@pytest.mark.parametrize("kind", ["missing", "empty_dir", "corrupt", "truncated", "no_topics",
                                  "not_a_bag"])
def test_bad_bags_exit_2_with_one_line(cli_cmd, bags, tmp_path, kind):
    target = tmp_path / kind
    if kind == "empty_dir":
        target.mkdir()
    elif kind == "corrupt":
        shutil.copytree(bags["circle"], target)
        _corrupt(target)
    elif kind == "truncated":
        shutil.copytree(bags["general"], target)
        db = next(target.glob("*.db3"))
        db.write_bytes(db.read_bytes()[: db.stat().st_size // 3])
    elif kind == "no_topics":
        from trackdyn_odom.tools.io.bagio import BagWriter, clock

        with BagWriter(target) as w:
            w.write("/clock", "rosgraph_msgs/msg/Clock", 1, clock(1))
    elif kind == "not_a_bag":
        target.write_text("hello")
    res = cli(cli_cmd, "replay", str(target))
    assert res.returncode == 2, res.stdout + res.stderr
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.stderr, res.stderr
    assert str(target.name) in err


# -- the live node, replayed from bags -------------------------------------------------------

TIMEOUT_S = 2.0


def _wait_subscribed(context, counts: dict[str, int], procs, timeout_s: float = 120.0) -> None:
    """Until the graph shows ``counts[topic]`` subscribers of each topic: the node and the
    recorder are up (their start-up is CPU-heavy) before the player starts at 5x."""
    from rclpy.node import Node

    probe = Node("bag_test_probe", context=context)
    try:
        deadline = time.monotonic() + timeout_s
        while not all(probe.count_subscribers(t) >= n for t, n in counts.items()):
            assert all(p.poll() is None for p in procs), "a process exited during start-up"
            assert time.monotonic() < deadline, {t: probe.count_subscribers(t) for t in counts}
            time.sleep(0.05)
    finally:
        probe.destroy_node()


def _play_through_node(cli_cmd, bag: Path, out: Path, rate: float, context) -> None:
    """Node process on sim time, recorder process, player process."""
    domain = os.environ["ROS_DOMAIN_ID"]
    env = dict(os.environ, ROS_DOMAIN_ID=domain)
    # input_timeout_s: 0.5 s of bag time is 0.1 s of wall time at 5x, which a loaded 2-core
    # machine can stall the node for: a stall is not an input outage in this plumbing test;
    # and a queue deep enough that the inputs of such a stall wait instead of being lost
    node = subprocess.Popen([*cli_cmd, "node", "--ros-args", "--params-file", str(SAND), "-p",
                             "use_sim_time:=true", "-p", f"input_timeout_s:={TIMEOUT_S}",
                             "-p", "input_queue_size:=2000"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rec = subprocess.Popen([*cli_cmd, "record", str(out), "--topics", "odom", "odom_kinematic"],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # node: /clock, both sprockets; recorder: /clock, odom, odom_kinematic
        _wait_subscribed(context, {"/clock": 2, "/left_sprocket_speed": 1,
                                   "/right_sprocket_speed": 1, "/odom": 1,
                                   "/odom_kinematic": 1}, (node, rec))
        play = subprocess.run([*cli_cmd, "play", str(bag), "--rate", str(rate),
                               "--wait-for", "left_sprocket_speed"], env=env,
                              capture_output=True, text=True, timeout=900)
        assert play.returncode == 0, play.stderr
        time.sleep(2.0)
    finally:
        for p in (rec, node):
            p.send_signal(signal.SIGINT)
        rec_out, rec_err = rec.communicate(timeout=30)
        node_out, node_err = node.communicate(timeout=30)
    assert rec.returncode == 0, rec_err
    assert node.returncode == 0 and "Traceback" not in node_err, node_err


def _mcap_odometry(bag: Path, topic: str) -> np.ndarray:
    """(stamp_s, x, y, yaw) rows decoded with the mcap / mcap-ros2-support readers."""
    from mcap_ros2.reader import read_ros2_messages

    files = sorted(bag.glob("*.mcap"))
    assert files, f"no mcap file in {bag}"
    rows = []
    for m in read_ros2_messages(str(files[0]), topics=[topic]):
        msg = m.ros_msg
        q = msg.pose.pose.orientation
        rows.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                     msg.pose.pose.position.x, msg.pose.pose.position.y,
                     2 * np.arctan2(q.z, q.w)))
    return np.array(sorted(rows))


# 3x bag time: the deterministic kernels step at about half the fastmath ones' rate, and at
# 5-6x a loaded 2-core CI machine let the node fall behind the player (braked_turn failed)
# general and braked_turn take 49 s and 94 s here (2 cores, 2-3x that on the CI machine):
# `slow`, so that the default run stays under 25 minutes and CI under its 90; circle replays a
# bag through the node in both
@pytest.mark.parametrize("name, rate", [("circle", 3.0),
                                        pytest.param("general", 3.0, marks=pytest.mark.slow),
                                        pytest.param("braked_turn", 3.0,
                                                     marks=pytest.mark.slow)])
def test_node_replayed_from_bag_agrees_with_offline_replay(cli_cmd, bags, tmp_path, sand,
                                                           name, rate, context):
    out = tmp_path / f"{name}_recorded"
    _play_through_node(cli_cmd, bags[name], out, rate, context)
    data = read_bag(bags[name])
    duration_s = (data.end_ns - data.start_ns) / 1e9
    for topic, model in (("/odom", "dynamics"), ("/odom_kinematic", "kinematic")):
        live = _mcap_odometry(out, topic)
        # one message per /clock tick the node's timer sees (40 Hz of bag time); under load
        # two ticks can land in one executor wake-up and give one message: most, not all
        assert len(live) > 0.5 * 40 * duration_s, (topic, len(live))
        # the offline replay queried at the node's own stamps: every message is compared
        stamps = np.round(live[:, 0] * 1e9).astype(np.int64)
        assert stamps[-1] > data.end_ns - 1_000_000_000      # it ran to the end of the bag
        z = np.zeros(stamps.size)
        off = replay(dataclasses.replace(data, truth=Truth(stamps, z, z, z, None)), sand,
                     input_timeout_s=TIMEOUT_S)
        assert np.array_equal(off.t_ns, stamps)          # the node steps on the same grid
        ref = getattr(off, model)
        dist = np.hypot(*np.diff(ref[:, :2], axis=0).T).sum()
        err = np.hypot(*(live[:, 1:3] - ref[:, :2]).T)
        assert err.max() < 0.01 * dist, (name, topic, err.max(), dist)


def test_demo_runs_the_node_and_reports(demo_run):
    res, out = demo_run
    assert res.returncode == 0, res.stdout + res.stderr
    assert "kinematic" in res.stdout and "dynamics" in res.stdout
    rep = json.loads((out / "report.json").read_text())
    # calibrated on one bundled simulator bag, run on another (held out): the demo's figures
    assert Path(rep["train"]).name == "general" and Path(rep["test"]).name == "turn_v1.5_R4"
    m = rep["models"]
    d, k, u = m["dynamics"], m["kinematic"], m["kinematic_uncalibrated"]
    # both fits kept by the cross-validation (refused only where the start is better
    # by the paired test); the node's recording differs from the offline replay by the
    # stepping's timing on a loaded machine, hence the tolerances
    assert "fit refused" not in res.stdout and "chosen by cross-validation" in res.stdout
    assert k["mean_position_error_pct"] <= 1.01 * u["mean_position_error_pct"]
    assert d["mean_position_error_pct"] < k["mean_position_error_pct"] / 3.0
    assert d["mean_position_error_pct"] == pytest.approx(0.42, abs=0.1)
    # the kinematic figure moves most with the timing (6.35 seen under a loaded CI machine)
    assert k["mean_position_error_pct"] == pytest.approx(5.66, rel=0.15)
    assert (out / "plots" / "trajectory.png").stat().st_size > 10_000

"""The odometry node with the real rclpy and DDS: in-process on sim time, and as a process."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from roshelpers import SimHarness, pose_of
from trackdyn_odom.tools.simulation.simulate import simulate

REPO = Path(__file__).resolve().parents[1]


def smooth_circle(seconds=20.0, hz=50.0):
    t = np.arange(int(seconds * hz)) / hz
    v = np.minimum(t / 3.0, 1.0) * 2.5
    d = 0.5 + 0.2 * np.sin(0.4 * t)
    return t, v - d / 2, v + d / 2


def drive_with_stops(seconds=24.0, hz=50.0):
    t = np.arange(int(seconds * hz)) / hz
    v = np.select([t < 1, t < 7, t < 10, t < 17, t < 19], [0.0, 3.0, 0.0, 2.0, 0.0], 0.0)
    d = np.where((t > 12) & (t < 16), -0.8, 0.0)
    return t, v - d / 2, v + d / 2


def path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


@pytest.mark.parametrize("make_inputs", [smooth_circle, drive_with_stops])
def test_node_agrees_with_simulate(harness, sand, make_inputs):
    t, ul, ur = make_inputs()
    h = harness()
    h.drive(t, ul, ur, clock_hz=100.0, until_s=t[-1] + 0.02)
    h.settle()
    assert h.got.odom and h.got.odom_kinematic
    node_pose = np.array(pose_of(h.got.odom[-1]))
    node_kin = np.array(pose_of(h.got.odom_kinematic[-1]))
    stamp = h.got.odom[-1].header.stamp
    end = stamp.sec + stamp.nanosec * 1e-9
    traj = simulate(sand, np.r_[t, end], np.r_[ul, ul[-1]], np.r_[ur, ur[-1]])
    dist = traj.distance_m()
    assert dist > 20.0
    assert np.hypot(*(node_pose[:2] - traj.dynamics[-1, :2])) < 0.01 * dist
    assert np.hypot(*(node_kin[:2] - traj.kinematic[-1, :2])) < 0.01 * dist
    assert abs(math.remainder(node_pose[2] - traj.dynamics[-1, 2], 2 * math.pi)) < 0.02


def test_frames_covariance_and_one_message_per_clock_tick(harness):
    t, ul, ur = smooth_circle(4.0)
    h = harness(odom_frame="odom_test", base_frame="chassis")
    h.drive(t, ul, ur, clock_hz=100.0)
    h.settle()
    for msgs in (h.got.odom, h.got.odom_kinematic):
        assert len(msgs) >= 0.9 * 4.0 * 100
        m = msgs[-1]
        assert m.header.frame_id == "odom_test" and m.child_frame_id == "chassis"
        cov = np.array(m.pose.covariance).reshape(6, 6)
        assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)
        planar = cov[np.ix_([0, 1, 5], [0, 1, 5])]
        assert np.all(np.linalg.eigvalsh(planar) > 0)          # a covariance: positive definite
        assert np.diag(cov)[2:5].tolist() == [1e6] * 3         # z, roll, pitch unobserved
        off = cov.copy()
        off[np.ix_([0, 1, 5], [0, 1, 5])] = 0.0
        assert np.count_nonzero(off - np.diag(np.diag(off))) == 0   # only the planar block
        assert np.all(np.diag(np.array(m.twist.covariance).reshape(6, 6)) > 0)
        stamps = [s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in msgs[-100:]]
        assert np.all(np.diff(stamps) > 0)
        assert all(np.all(np.isfinite(pose_of(s))) for s in msgs)


def test_pose_does_not_depend_on_clock_rate(harness):
    """Played in real time, as `ros2 bag play` does (with /clock at 40 Hz by default)."""
    t, ul, ur = smooth_circle(10.0)
    poses = []
    for hz in (40.0, 200.0):
        h = harness(interpolate_sim_time=True)
        h.drive(t, ul, ur, clock_hz=hz, until_s=10.0, realtime=True)
        h.settle()
        last = h.got.odom[-1]
        assert last.header.stamp.sec == 10 and last.header.stamp.nanosec == 0
        poses.append(np.array(pose_of(last)))
        h.close()
    assert np.hypot(*(poses[0][:2] - poses[1][:2])) < 0.01
    assert abs(poses[0][2] - poses[1][2]) < 1e-3
    assert np.hypot(*poses[0][:2]) > 15.0


def test_stale_input_holds_pose_and_inflates_covariance(harness):
    h = harness(input_timeout_s=0.5, stale_covariance_factor=1000.0)
    t, ul, ur = smooth_circle(3.0)
    h.drive(t, ul, ur, clock_hz=100.0)
    h.settle()
    running = h.got.odom[-1]
    assert running.twist.twist.linear.x > 0.5
    # no inputs for 2 s, the clock goes on
    n0 = len(h.got.odom)
    for k in range(1, 201):
        h.set_clock(int((t[-1] + 0.01 * k) * 1e9))
    h.settle()
    held = h.got.odom[-1]
    assert pose_of(held) == pose_of(h.got.odom[-50])          # pose held
    assert held.twist.twist.linear.x == 0.0 and held.twist.twist.angular.z == 0.0
    # the last fresh message before the outage: the held covariance is it, inflated
    fresh = [m for m in h.got.odom[n0 - 5:] if m.twist.covariance[0] < 1e6][-1]
    assert held.pose.covariance[0] == pytest.approx(1000.0 * fresh.pose.covariance[0])
    assert held.pose.covariance[35] == pytest.approx(1000.0 * fresh.pose.covariance[35])
    # twist zero, but with the variance of an unobserved axis: no filter takes it for "stopped"
    assert list(np.diag(np.array(held.twist.covariance).reshape(6, 6))) == [1e6] * 6
    x_held = held.pose.pose.position.x
    # inputs come back: the pose advances again and the covariance is not inflated, it grows on
    t2 = t[-1] + 2.0 + np.arange(100) / 50.0
    h.drive(t2, np.full(100, 2.0), np.full(100, 2.0), clock_hz=100.0, until_s=t2[-1],
            since_s=h.now_ns / 1e9)
    h.settle()
    back = h.got.odom[-1]
    assert fresh.pose.covariance[0] < back.pose.covariance[0] < held.pose.covariance[0]
    assert back.twist.covariance[0] == running.twist.covariance[0]
    assert abs(back.pose.pose.position.x - x_held) > 0.5
    h.diagnostics_when(lambda d: d.get("left_input_age_s", "never") != "never"
                       and float(d["left_input_age_s"]) < 0.5)


def test_nan_inf_and_implausible_inputs_are_dropped(harness):
    h = harness(max_track_speed_mps=30.0)
    t, ul, ur = smooth_circle(2.0)
    h.drive(t, ul, ur, clock_hz=100.0)
    for bad in (float("nan"), float("inf"), -float("inf"), 31.0):
        h.send(bad, bad)
    h.drive(t[-1] + 0.02 + np.arange(25) / 50.0, np.full(25, 1.0), np.full(25, 1.0),
            clock_hz=100.0, until_s=t[-1] + 0.55)
    h.settle()
    assert h.node._dropped == 8
    assert all(np.all(np.isfinite(pose_of(m))) and math.isfinite(m.twist.twist.linear.x)
               for m in h.got.odom + h.got.odom_kinematic)
    assert not h.node.stepper.stale


def test_backward_clock_jump_resets_both_models(harness):
    h = harness()
    t, ul, ur = smooth_circle(5.0)
    h.drive(t, ul, ur, clock_hz=100.0)
    h.settle()
    assert h.got.odom[-1].pose.pose.position.x > 3.0
    n_before = len(h.got.odom)
    # the bag is played again from 1 s
    h.drive(1.0 + np.arange(10) / 50.0, np.full(10, 0.0), np.full(10, 0.0), clock_hz=100.0,
            until_s=0.0)
    h.set_clock(int(1.0e9))
    h.send(0.0, 0.0)
    h.set_clock(int(1.2e9))
    h.settle()
    after = h.got.odom[n_before:]
    assert after, "no odometry after the jump"
    assert abs(after[-1].pose.pose.position.x) < 0.05
    assert abs(h.got.odom_kinematic[-1].pose.pose.position.x) < 0.05


def test_reset_service(harness):
    h = harness()
    t, ul, ur = smooth_circle(3.0)
    h.drive(t, ul, ur, clock_hz=100.0)
    client = h.tester.create_client(Trigger, "/trackdyn_odom/reset")
    h.spin_until(lambda: client.service_is_ready(), what="reset service")
    future = client.call_async(Trigger.Request())
    h.spin_until(future.done, what="reset response")
    assert future.result().success
    assert h.node.stepper.dynamics.pose == (0.0, 0.0, 0.0)
    assert h.node.stepper.kinematic.pose == (0.0, 0.0, 0.0)
    assert h.node.stepper.dynamics.twist == (0.0, 0.0, 0.0)


def test_joint_states_input_in_rad_per_s(context, sand):
    from roshelpers import SimHarness

    r = sand.vehicle.sprocket_radius_m
    h = SimHarness(context, {"input": "joint_states", "left_joint": "sprocket_l",
                             "right_joint": "sprocket_r"}, name="joint_tester")
    try:
        pub = h.tester.create_publisher(JointState, "joint_states", 10)
        h.spin_until(lambda: pub.get_subscription_count() > 0, what="joint_states discovery")
        t, ul, ur = smooth_circle(4.0)
        for ti, a, b in zip(t, ul, ur):
            h.set_clock(int(round(ti * 1e9)))
            msg = JointState(name=["other", "sprocket_r", "sprocket_l"],
                             velocity=[9.0, b / r, a / r])
            n0 = sum(h.node._received)
            pub.publish(msg)
            h.spin_until(lambda: sum(h.node._received) >= n0 + 2, what="joint sample")
        h.set_clock(int(4.0e9))
        h.settle()
        traj = simulate(sand, np.r_[t, 4.0], np.r_[ul, ul[-1]], np.r_[ur, ur[-1]])
        pose = np.array(pose_of(h.got.odom[-1]))
        assert np.hypot(*(pose[:2] - traj.dynamics[-1, :2])) < 0.01 * traj.distance_m()
    finally:
        h.close()


def test_radps_unit_and_best_effort_publishers(context, sand):
    r = sand.vehicle.sprocket_radius_m
    h = SimHarness(context, {"input_unit": "radps"}, name="radps_tester")
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        left = h.tester.create_publisher(Float64, "left_sprocket_speed", qos)
        h.spin_until(lambda: left.get_subscription_count() > 0, what="best-effort discovery")
        for k in range(100):
            h.set_clock(k * 20_000_000)
            n0 = sum(h.node._received)
            left.publish(Float64(data=2.0 / r))          # best effort
            h.right.publish(Float64(data=2.0 / r))       # reliable
            h.spin_until(lambda: sum(h.node._received) >= n0 + 2, what="samples")
        h.set_clock(2_000_000_000)
        h.settle()
        kin = h.got.odom_kinematic[-1]
        assert kin.twist.twist.linear.x == pytest.approx(2.0, rel=1e-9)
    finally:
        h.close()


# -- the node as a process ------------------------------------------------------------------

def node_cmd(cli_cmd):
    return [*cli_cmd, "node"]


class Listener:
    def __init__(self, context, name="listener", namespace=None):
        self.node = Node(name, context=context, namespace=namespace)
        self.odom, self.kin = [], []
        self.node.create_subscription(Odometry, "odom", self.odom.append, 100)
        self.node.create_subscription(Odometry, "odom_kinematic", self.kin.append, 100)
        self.left = self.node.create_publisher(Float64, "left_sprocket_speed", 10)
        self.right = self.node.create_publisher(Float64, "right_sprocket_speed", 10)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def run(self, seconds: float, speeds=(2.0, 2.4), input_hz=50.0):
        t0 = time.monotonic()
        last = -1.0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if speeds is not None and now - last >= 1.0 / input_hz:
                self.left.publish(Float64(data=speeds[0]))
                self.right.publish(Float64(data=speeds[1]))
                last = now
            self.executor.spin_once(timeout_sec=0.002)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def wait_started(listener: Listener, proc, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while listener.left.get_subscription_count() == 0:
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "node did not start"
        listener.executor.spin_once(timeout_sec=0.05)


@pytest.mark.parametrize("executor", ["events", "single"])
def test_node_process_publishes_at_rate(context, cli_cmd, executor):
    proc = subprocess.Popen(node_cmd(cli_cmd) + ["--ros-args", "--params-file",
                                                 str(REPO / "config/sand.yaml")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, TRACKDYN_ODOM_EXECUTOR=executor))
    listener = Listener(context, f"process_listener_{executor}")
    try:
        wait_started(listener, proc)
        listener.run(4.0)
        n0 = len(listener.odom)
        t0 = time.monotonic()
        listener.run(2.0)
        got = listener.odom[n0:]
        rate = len(got) / (time.monotonic() - t0)
        # one message per 10 ms step at the 100 Hz timer: consecutive stamps one step apart
        # (a starved process skips timer periods, which a count over wall time would take
        # for a slower timer; the stamps' spacing is the timer's own)
        gaps = np.diff([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                        for m in got])
        assert np.median(gaps) == 10_000_000 and np.all(gaps > 0), np.unique(gaps)
        assert 40.0 < rate < 120.0, rate
        last = listener.odom[-1]
        assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
        assert last.twist.twist.linear.x > 1.5 and last.twist.twist.angular.z > 0.0
        assert listener.kin[-1].twist.twist.angular.z == pytest.approx(0.4 / 1.64)
        # inputs stop: the node warns once and holds the pose
        listener.run(1.5, speeds=None)
        held = listener.odom[-1]
        assert held.twist.twist.linear.x == 0.0
    finally:
        listener.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert err.count("stale") + out.count("stale") == 1


@pytest.mark.parametrize("args, words", [
    (["-p", "rate_hz:=-5.0"], ["rate_hz", "-5.0"]),
    (["-p", "vehicle.mass_kg:=-1.0"], ["vehicle.mass_kg", "-1.0"]),
    (["-p", "input_unit:=furlongs"], ["input_unit", "furlongs"]),
    (["-p", "pose_covariance_diagonal:=[0.0,0.0,0.0,0.0,0.0,0.0]"],
     ["pose_covariance_diagonal"]),
    (["-p", "vehicle.road_wheels:=1"], ["vehicle.road_wheels", "1"]),
])
def test_invalid_parameters_exit_with_one_error_line(cli_cmd, args, words):
    res = subprocess.run(node_cmd(cli_cmd) + ["--ros-args", "--params-file",
                                              str(REPO / "config/sand.yaml"), *args],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    errors = [line for line in res.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, res.stderr
    for w in words:
        assert w in errors[0], (w, errors[0])


def test_integer_yaml_values_are_accepted(tmp_path, cli_cmd, context):
    path = tmp_path / "ints.yaml"
    path.write_text((REPO / "config/sand.yaml").read_text().replace("13000.0", "13000")
                    .replace("rolling_resistance: 0.065", "rolling_resistance: 0.065\n"))
    proc = subprocess.Popen(node_cmd(cli_cmd) + ["--ros-args", "--params-file", str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    listener = Listener(context, "int_listener")
    try:
        wait_started(listener, proc)
        listener.run(1.0)
        assert listener.odom
    finally:
        listener.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "Traceback" not in err, err


def test_parameters_are_declared_from_the_spec_with_real_types(context):
    """Arrays are DOUBLE_ARRAY (also the computed-default road-wheel layout), whole numbers
    are accepted for doubles, and every descriptor carries the spec's description."""
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter

    from trackdyn_odom.model.parameters import MODEL_SPECS, NODE_SPECS
    from trackdyn_odom.ros.node import OdometryNode

    node = OdometryNode(context=context, parameter_overrides=[
        Parameter("vehicle.road_wheel_x_m", value=[1.2, 0.4, -0.4, -1.2]),
        Parameter("vehicle.mass_kg", value=9000)])
    try:
        assert node.params.road_wheel_x() == (1.2, 0.4, -0.4, -1.2)
        assert node.params.vehicle.mass_kg == 9000.0
        d = node.describe_parameter("vehicle.road_wheel_x_m")
        assert d.type == ParameterType.PARAMETER_DOUBLE_ARRAY and d.read_only
        assert node.describe_parameter("vehicle.mass_kg").type == ParameterType.PARAMETER_DOUBLE
        for spec in MODEL_SPECS + NODE_SPECS:
            assert node.describe_parameter(spec.name).description == spec.description()
    finally:
        node.destroy_node()
    plain = OdometryNode(context=context)
    try:
        # declared typed but unset: the computed default (evenly spaced) applies
        assert plain.describe_parameter("vehicle.road_wheel_x_m").type == \
            ParameterType.PARAMETER_DOUBLE_ARRAY
        assert plain.params.road_wheel_x() == pytest.approx((1.33, 1.33 / 3, -1.33 / 3, -1.33))
    finally:
        plain.destroy_node()


@pytest.mark.parametrize("overrides", [
    {"kinematic.tread_multiplier": 1.875},
    {"kinematic.model": "icr", "kinematic.icr_left_m": 1.4, "kinematic.icr_right_m": -1.0,
     "kinematic.icr_longitudinal_m": 0.2},
])
def test_odom_kinematic_is_the_configured_baseline(harness, sand, overrides):
    """odom_kinematic publishes the baseline the parameters configure, as simulate runs it."""
    t, ul, ur = smooth_circle(6.0)
    h = harness(**overrides)
    h.drive(t, ul, ur, clock_hz=100.0, until_s=t[-1] + 0.02)
    h.settle()
    params = sand.replace(overrides)
    stamp = h.got.odom_kinematic[-1].header.stamp
    end = stamp.sec + stamp.nanosec * 1e-9
    traj = simulate(params, np.r_[t, end], np.r_[ul, ul[-1]], np.r_[ur, ur[-1]])
    node_kin = np.array(pose_of(h.got.odom_kinematic[-1]))
    assert np.hypot(*(node_kin[:2] - traj.kinematic[-1, :2])) < 0.01 * traj.distance_m()
    plain = simulate(sand, np.r_[t, end], np.r_[ul, ul[-1]], np.r_[ur, ur[-1]])
    assert abs(node_kin[2] - plain.kinematic[-1, 2]) > 0.05     # it is not the plain baseline


def test_input_queue_size_sets_the_depth_of_the_input_subscriptions(harness):
    h = harness(input_queue_size=123)
    subs = {s.topic_name: s.qos_profile for s in h.node.subscriptions}
    for topic in ("/left_sprocket_speed", "/right_sprocket_speed"):
        assert subs[topic].depth == 123
        assert subs[topic].reliability == ReliabilityPolicy.BEST_EFFORT     # any publisher


def test_a_covariance_not_finite_resets_and_a_huge_finite_one_is_published(harness):
    """The finiteness test of what is published: an infinite covariance entry resets both
    models and publishes nothing; entries whose sum overflows but are each finite are sent."""
    h = harness()
    t = np.arange(100) / 50.0
    h.drive(t, np.full(100, 1.0), np.full(100, 1.2), clock_hz=100.0)
    h.settle()
    st, out = h.node.stepper, h.node.outputs
    assert st.dynamics.pose[0] > 0.5
    st.kinematic_cov.matrix[:] = 1e308                     # finite, their sum is not
    out.last_published_ns = None
    out.publish(st)
    assert out.last_published_ns == st.time_ns and st.kinematic.pose[0] > 0.5  # sent
    st.dynamics_cov.matrix[1, 1] = math.inf
    out.last_published_ns = None
    out.publish(st)
    assert out.last_published_ns is None                   # nothing sent
    assert st.dynamics.pose == (0.0, 0.0, 0.0) and st.kinematic.pose == (0.0, 0.0, 0.0)

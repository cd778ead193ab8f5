"""diff_drive_controller parity and per-instance diagnostics, on the live node (sim time)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from roshelpers import SimHarness, pose_of
from trackdyn_odom.tools.simulation.simulate import simulate

NS = 1_000_000_000


def joint_publisher(h: SimHarness):
    pub = h.tester.create_publisher(JointState, "joint_states", 10)
    h.spin_until(lambda: pub.get_subscription_count() > 0, what="joint_states discovery")
    return pub


def send_joints(h: SimHarness, pub, stamp_ns: int = 0, velocity=None, position=None) -> None:
    msg = JointState(name=["sprocket_l", "sprocket_r"])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), NS)
    if velocity is not None:
        msg.velocity = [float(v) for v in velocity]
    if position is not None:
        msg.position = [float(p) for p in position]
    n0 = h.node.joint_messages
    pub.publish(msg)
    h.spin_until(lambda: h.node.joint_messages > n0, what="joint_states message")


JOINTS = {"input": "joint_states", "left_joint": "sprocket_l", "right_joint": "sprocket_r"}


def test_two_namespaced_nodes_have_their_own_diagnostics(harness):
    a = harness(namespace="/ugv1", name="tester1", hardware_id="warthog-17",
             expected_input_rate_hz=50.0, diagnostics_period_s=0.2)
    b = harness(namespace="/ugv2", name="tester2", diagnostics_period_s=0.2)

    def spin_both(seconds):
        for _ in range(int(seconds / 0.02)):
            a.executor.spin_once(timeout_sec=0.01)
            b.executor.spin_once(timeout_sec=0.01)

    def statuses():
        out = {}
        for d in a.got.diagnostics:
            for s in d.status:
                out[s.name] = s
        return out

    spin_both(0.6)
    st = statuses()
    assert set(st) >= {"/ugv1/trackdyn_odom: odometry", "/ugv2/trackdyn_odom: odometry"}
    assert st["/ugv1/trackdyn_odom: odometry"].hardware_id == "warthog-17"
    assert st["/ugv2/trackdyn_odom: odometry"].hardware_id == "/ugv2/trackdyn_odom"
    for s in st.values():
        assert s.level == DiagnosticStatus.ERROR and "never received" in s.message
    # ugv1 gets its inputs at the expected 50 Hz: OK, ugv2 still never received
    t = np.arange(100) / 50.0
    a.drive(t, np.full(100, 1.0), np.full(100, 1.0), clock_hz=100.0, until_s=2.0)
    a.got.diagnostics.clear()
    a.drive(2.0 + t, np.full(100, 1.0), np.full(100, 1.0), clock_hz=100.0, until_s=4.0,
            since_s=2.0)
    spin_both(0.3)
    st = statuses()
    ugv1 = st["/ugv1/trackdyn_odom: odometry"]
    assert ugv1.level == DiagnosticStatus.OK, ugv1.message
    assert st["/ugv2/trackdyn_odom: odometry"].level == DiagnosticStatus.ERROR
    values = {kv.key: kv.value for kv in ugv1.values}
    assert 40.0 < float(values["left_input_rate_hz"]) < 60.0
    # 10 Hz instead of 50 and a NaN: WARN, with both reasons
    t10 = 4.0 + np.arange(20) / 10.0
    a.got.diagnostics.clear()
    a.send(float("nan"), 1.0)
    a.drive(t10, np.full(20, 1.0), np.full(20, 1.0), clock_hz=100.0, until_s=6.0, since_s=4.0)
    spin_both(0.3)
    warned = [s for d in a.got.diagnostics for s in d.status
              if s.name.startswith("/ugv1") and s.level == DiagnosticStatus.WARN]
    assert any("expected 50 Hz" in s.message for s in warned)
    assert any("dropped" in s.message for s in warned)


def test_header_stamps_time_joint_states(harness, sand):
    """use_header_stamp: a sample acts from its stamp, not from its arrival; stamps further
    than input_timeout_s from the node clock are dropped."""
    r = sand.vehicle.sprocket_radius_m
    results = {}
    for use in (True, False):
        h = harness(use_header_stamp=use, **JOINTS, name=f"stamp_tester_{use}")
        pub = joint_publisher(h)
        for k in range(51):                       # standing, fresh, up to 1.0 s
            h.set_clock(k * 20_000_000)
            send_joints(h, pub, k * 20_000_000, velocity=(0.0, 0.0))
        send_joints(h, pub, 1_300_000_000, velocity=(2.0 / r, 2.0 / r))   # stamped 0.3 s ahead
        for k in range(1, 51):
            h.set_clock(1_000_000_000 + k * 10_000_000)
        h.settle()
        results[use] = h.got.odom_kinematic[-1].pose.pose.position.x
        if use:
            n = h.node._dropped
            send_joints(h, pub, 9 * NS, velocity=(1.0, 1.0))     # 7.5 s ahead: dropped
            assert h.node._dropped == n + 1
        h.close()
    assert results[True] == pytest.approx(2.0 * 0.2, abs=1e-6)       # from 1.3 s to 1.5 s
    assert results[False] == pytest.approx(2.0 * 0.5, abs=0.03)      # from arrival at 1.0 s


def test_positions_are_differentiated_through_wraps_and_a_reset(harness, sand):
    """input_field: position: the left driver wraps into ±π, the right one counts up and is
    reset to 0 once; the odometry is that of the speeds, less the one interval of the reset."""
    r = sand.vehicle.sprocket_radius_m
    h = harness(input_field="position", **JOINTS, name="position_tester")
    pub = joint_publisher(h)
    hz, seconds = 50.0, 4.0
    t = np.arange(int(seconds * hz) + 1) / hz
    wl = np.full(t.size, 9.0)                     # rad/s: about 1.5 turns a second
    wr = 9.0 + 3.0 * np.sin(t)
    pl = np.concatenate([[0.0], np.cumsum(wl[:-1] / hz)])
    pr = np.concatenate([[0.0], np.cumsum(wr[:-1] / hz)])
    reset_at = 120
    pr_seen = np.where(np.arange(t.size) >= reset_at, pr - pr[reset_at], pr)
    wrapped = np.remainder(pl + math.pi, 2 * math.pi) - math.pi
    for k, tk in enumerate(t):
        h.set_clock(int(round(tk * NS)))
        send_joints(h, pub, position=(wrapped[k], pr_seen[k]))
    h.set_clock(int(round((seconds + 0.02) * NS)))
    h.settle()
    # the speed over each interval, timed at its end; the reset interval lost on the right
    ul, ur = wl * r, wr * r
    traj = simulate(sand, np.r_[t[1:], seconds + 0.02], np.r_[ul[:-1], ul[-2]],
                    np.r_[ur[:-1], ur[-2]])
    kin = np.array(pose_of(h.got.odom_kinematic[-1]))
    assert np.hypot(*(kin[:2] - traj.kinematic[-1, :2])) < 0.02 * traj.distance_m()
    assert h.node._dropped == 0


def test_mirrored_motor_sign_and_publish_rate(harness):
    """right_sign: -1 takes a mirrored motor's negative speed as forward; publish_rate_hz
    publishes 4x less often with the same trajectory."""
    poses, counts = [], []
    for sign, rate in ((1, None), (-1, 25.0)):
        extra = {"right_sign": sign} | ({"publish_rate_hz": rate} if rate else {})
        h = harness(name=f"sign_tester_{sign + 1}", **extra)
        t = np.arange(150) / 50.0
        h.drive(t, np.full(150, 1.0), np.full(150, 1.2 * sign), clock_hz=100.0, until_s=3.0)
        h.settle()
        poses.append(np.array(pose_of(h.got.odom[-1])))
        counts.append(len(h.got.odom))
        h.close()
    assert np.allclose(poses[0], poses[1], atol=1e-9)
    assert poses[0][2] > 0.05                      # it turned left: the right track is faster
    assert counts[1] == pytest.approx(counts[0] / 4, abs=3)

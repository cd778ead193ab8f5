"""The gyro in the live node (heading_source imu), with the real rclpy and DDS: the heading
follows the gyro, the bias is learnt at standstill, a silent or bad gyro falls back to the
models' heading with a WARN and a continuous pose, and the covariance says whose heading it is.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import Imu

from roshelpers import pose_of


def _imu(w: float, axis: str = "z") -> Imu:
    msg = Imu()
    setattr(msg.angular_velocity, axis, float(w))
    return msg


def _drive(h, imu_pub, t0_s, seconds, ul, ur, w, gyro=True, clock_hz=50.0):
    """Speeds and (optionally) gyro readings at 50 Hz, /clock at the same ticks."""
    for k in range(1, int(seconds * clock_hz) + 1):
        t = t0_s + k / clock_hz
        h.set_clock(int(round(t * 1e9)))
        h.send(ul, ur)
        if gyro:
            n = h.node.inputs[-1].messages
            imu_pub.publish(_imu(w() if callable(w) else w))
            h.spin_until(lambda: h.node.inputs[-1].messages > n, what="imu")
    return t0_s + seconds


@pytest.fixture
def gyro_node(harness):
    h = harness(heading_source="imu", imu_topic="imu/data", input_timeout_s=0.5,
                imu_timeout_s=0.2)
    pub = h.tester.create_publisher(Imu, "imu/data", 10)
    h.wait_for(lambda: pub.get_subscription_count() > 0, what="imu discovery")
    return h, pub


def test_the_heading_follows_the_gyro_and_the_bias_is_learnt_at_standstill(gyro_node):
    h, pub = gyro_node
    rng = np.random.default_rng(2)
    # 2 s standing still: the gyro reads its bias (0.02 rad/s) with a little noise
    t = _drive(h, pub, 0.0, 2.0, 0.0, 0.0, lambda: 0.02 + 0.002 * rng.standard_normal())
    vals = h.diagnostics_when(lambda v: v.get("imu_bias_estimated") == "yes")
    assert float(vals["imu_bias_radps"]) == pytest.approx(0.02, abs=0.003)
    # straight on the tracks, but the gyro says the hull turns at 0.3 rad/s (+ its bias)
    _drive(h, pub, t, 4.0, 1.0, 1.0, 0.32)
    h.settle()
    x, y, th = pose_of(h.got.odom[-1])
    xk, yk, thk = pose_of(h.got.odom_kinematic[-1])
    assert th == pytest.approx(0.3 * 4.0, abs=0.05) and thk == pytest.approx(th, abs=0.02)
    assert h.got.odom[-1].twist.twist.angular.z == pytest.approx(0.3, abs=0.01)
    # the position integrates the body velocity along the gyro's heading: an arc
    assert math.hypot(xk, yk) == pytest.approx(2 * (4.0 / 1.2) * math.sin(0.6), rel=0.03)
    vals = h.diagnostics_when(lambda v: v.get("heading_from") == "imu")
    assert vals["imu_refused_not_finite"] == "0"
    cov = h.got.odom[-1].twist.covariance
    assert cov[35] == pytest.approx(h.node.cfg.imu_yaw_rate_variance)   # the gyro's ω


def test_a_silent_or_bad_gyro_falls_back_with_a_warn_and_a_continuous_pose(gyro_node):
    from diagnostic_msgs.msg import DiagnosticStatus

    h, pub = gyro_node
    t = _drive(h, pub, 0.0, 1.0, 1.0, 1.2, 0.5)
    t = _drive(h, pub, t, 1.0, 1.0, 1.2, 0.0, gyro=False)      # the gyro falls silent
    h.settle()
    vals = h.diagnostics_when(lambda v: v.get("heading_from") == "model")
    status = h.got.diagnostics[-1].status[0]
    assert status.level == DiagnosticStatus.WARN and "gyro stale" in status.message
    # NaN, saturated and jumping readings are refused and counted, never published
    for w in (float("nan"), 100.0, 0.5, 9.0):
        n = h.node.inputs[-1].messages
        pub.publish(_imu(w))
        h.spin_until(lambda: h.node.inputs[-1].messages > n, what="imu")
    _drive(h, pub, t, 1.0, 1.0, 1.2, 0.5)
    h.settle()
    vals = h.diagnostics_when(lambda v: v.get("imu_refused_jump") == "1")
    assert vals["imu_refused_not_finite"] == "1" and vals["imu_refused_saturated"] == "1"
    poses = np.array([pose_of(m) for m in h.got.odom])
    assert np.all(np.isfinite(poses))
    step = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    assert step.max() < 0.1 and np.abs(np.diff(poses[:, 2])).max() < 0.05     # continuous


def test_a_model_heading_node_has_no_gyro_input(harness):
    """Without heading_source imu the node subscribes to no gyro (and publishes its models'
    own heading, as before)."""
    h = harness()
    assert not any(type(i).__name__ == "ImuInput" for i in h.node.inputs)
    assert h.node.stepper.gyro is None


def test_gyro_only_adaptation_runs_without_a_reference_and_freezes_with_the_gyro(harness):
    """adapt_reference gyro: no reference topic at all, the window fills with the gyro; a
    silent gyro freezes it."""
    h = harness(heading_source="imu", imu_topic="imu/data", adapt=True,
                adapt_reference="gyro", adapt_window_s=10.0, adapt_period_s=1.0)
    pub = h.tester.create_publisher(Imu, "imu/data", 10)
    h.wait_for(lambda: pub.get_subscription_count() > 0, what="imu discovery")
    assert h.node.count_subscribers("reference/odom") == 0 and \
        not h.node.get_subscriptions_info_by_topic("reference/odom")
    t = _drive(h, pub, 0.0, 2.0, 1.0, 1.4, 0.5)
    vals = h.diagnostics_when(lambda v: v.get("adapt_state") == "adapting")
    assert vals["adapt_reference"] == "gyro"
    assert h.node._adapt is not None and h.node._adapt.adapter.buffer.reference_span_s() > 1.5
    _drive(h, pub, t, 1.0, 1.0, 1.4, 0.0, gyro=False)
    h.diagnostics_when(lambda v: v.get("adapt_state", "").startswith("frozen"))


def test_gyro_adaptation_needs_the_gyro_subscription():
    from trackdyn_odom.model.parameters import NodeSettings, ParameterError

    with pytest.raises(ParameterError, match="heading_source = imu"):
        NodeSettings(adapt=True, adapt_reference="gyro")


# -- no bias before the speeds are known, glitches never a baseline ------------------------------

def test_a_turn_before_the_speed_driver_is_up_is_no_bias(gyro_node):
    """Before: with no track speed received yet the speeds counted as standstill, so 3 s of a
    steady 0.5 rad/s turn became a 0.5 rad/s bias and the straight drive after it was
    published spinning at -0.5 rad/s with diagnostics OK."""
    from diagnostic_msgs.msg import DiagnosticStatus

    h, pub = gyro_node
    t = _drive(h, pub, 0.0, 3.0, None, None, 0.5)          # gyro only, no track speeds
    t = _drive(h, pub, t, 2.0, 1.0, 1.0, 0.0)              # straight, the gyro says straight
    h.settle()
    vals = h.diagnostics_when(lambda v: v.get("heading_from") == "imu")
    assert vals["imu_bias_estimated"].startswith("no") and float(vals["imu_bias_radps"]) == 0
    assert abs(h.got.odom[-1].twist.twist.angular.z) < 1e-6
    assert abs(pose_of(h.got.odom[-1])[2]) < 1e-6
    # tracks measured still while the gyro reads a steady 0.5 rad/s: no bias, and a WARN
    _drive(h, pub, t, 2.0, 0.0, 0.0, 0.5)
    status = None

    def warned(v):
        nonlocal status
        status = h.got.diagnostics[-1].status[0]
        return v.get("imu_bias_refused", "0") != "0"
    vals = h.diagnostics_when(warned)
    assert vals["imu_bias_estimated"].startswith("no")
    assert status.level == DiagnosticStatus.WARN and "not taken as its bias" in status.message


def test_a_two_reading_glitch_or_an_alternating_level_never_reaches_the_heading(gyro_node):
    """Before: the jump filter dropped its baseline on a refusal: the second 15 rad/s reading
    was taken and the good 0.8 after it refused; 0.8/6.5 alternating integrated 6.5."""
    h, pub = gyro_node
    t = _drive(h, pub, 0.0, 1.0, 1.0, 1.2, 0.8)
    seq = iter([15.0, 15.0] + [6.5, 0.8] * 50)
    t = _drive(h, pub, t, 2.0, 1.0, 1.2, lambda: next(seq, 0.8))
    h.settle()
    # 100 readings in 2 s: the two 15s and the 49 6.5s refused, 49 0.8s taken (and 50 before)
    vals = h.diagnostics_when(lambda v: v.get("imu_refused_jump") == "51")
    assert vals["imu_readings"] == "99"
    assert h.got.odom[-1].twist.twist.angular.z == pytest.approx(0.8, abs=1e-6)
    assert pose_of(h.got.odom[-1])[2] == pytest.approx(0.8 * 3.0, abs=0.05)

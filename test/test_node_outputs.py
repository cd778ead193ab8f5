"""The node's odometry kept serialized: the bytes it publishes read back, field for field and bit
for bit, as the message it stands for, for any values and frame names (rclpy's serializer leaves
the alignment padding unset, so the comparison is of the fields, not of the padding)."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from trackdyn_odom.ros.publishing import MessageOdometry, SerializedOdometry

FRAMES = [("odom", "base_link"), ("map_x", "robot_7/base_footprint"), ("", "b"),
          ("o" * 63, "odom_frame_with_a_long_name")]


def _message(frames: tuple[str, str], sec: int, nanosec: int, vals: list[float],
             pose_cov: np.ndarray, twist_cov: np.ndarray) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frames
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    p.x, p.y, q.z, q.w, tw.linear.x, tw.linear.y, tw.angular.z = vals
    msg.pose.covariance, msg.twist.covariance = pose_cov, twist_cov
    return msg


def _fields(msg: Odometry) -> tuple:
    """Every field of ``msg``, floats as their bits."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    scalars = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y, tw.linear.z,
               tw.angular.x, tw.angular.y, tw.angular.z)
    return (msg.header.frame_id, msg.child_frame_id, msg.header.stamp.sec,
            msg.header.stamp.nanosec, struct.pack("<13d", *scalars),
            np.asarray(msg.pose.covariance, dtype="<f8").tobytes(),
            np.asarray(msg.twist.covariance, dtype="<f8").tobytes())


@pytest.mark.parametrize("frames", FRAMES, ids=[f"{a!r}-{b!r}" for a, b in FRAMES])
def test_the_serialized_odometry_is_rclpys_serialization_of_the_same_message(frames):
    template = Odometry()
    template.header.frame_id, template.child_frame_id = frames
    raw = SerializedOdometry.of(template)
    assert raw is not None                          # little-endian CDR: the layout is read
    twin = MessageOdometry(_message(frames, 0, 0, [0.0] * 7, np.zeros(36), np.zeros(36)))
    rng = np.random.default_rng(len(frames[0]) + 7 * len(frames[1]))
    specials = [0.0, -0.0, 1e300, -5e-324, math.pi, 1.0]
    for case in range(40):
        sec = int(rng.choice([0, 1, 1_735_000_000, 2**31 - 1, int(rng.integers(0, 2**31))]))
        nanosec = int(rng.choice([0, 999_999_999, int(rng.integers(0, 10**9))]))
        vals = [float(v) for v in rng.normal(0.0, 10.0 ** rng.integers(-3, 4), 7)]
        if case % 5 == 0:
            vals = [specials[(case + k) % len(specials)] for k in range(7)]
        pose_cov = rng.normal(size=36)
        twist_cov = np.diag(rng.uniform(0, 1e6, 6)).ravel()
        for out in (raw, twin):
            out.write(sec, nanosec, *vals)
            out.pose_covariance[:] = pose_cov
            out.twist_covariance[:] = twist_cov
        expected = _fields(_message(frames, sec, nanosec, vals, pose_cov, twist_cov))
        data = raw.data()
        assert len(data) == len(serialize_message(twin.data()))
        assert _fields(deserialize_message(data, Odometry)) == expected, case
        assert _fields(deserialize_message(serialize_message(twin.data()), Odometry)) == \
            expected, case


def test_the_covariance_views_write_the_bytes_and_nothing_else():
    template = Odometry()
    template.header.frame_id, template.child_frame_id = "odom", "base_link"
    raw = SerializedOdometry.of(template)
    assert raw is not None
    before = raw.data()
    raw.pose_covariance[35] = 2.5
    after = raw.data()
    changed = [i for i, (a, b) in enumerate(zip(before, after)) if a != b]
    assert changed and max(changed) - min(changed) < 8          # one float64's bytes
    assert deserialize_message(after, Odometry).pose.covariance[35] == 2.5

"""The node's outputs: both models' nav_msgs/Odometry with their covariances, and /tf."""
from __future__ import annotations

import math
import struct
from typing import Optional, Sequence

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.serialization import serialize_message

from ..model.covariance import STALE_TWIST_VARIANCE, twist_covariance_6x6
from ..model.parameters import NodeSettings
from ..model.stepping import NS, FixedRateStepper
from .params import StartupError

#: indices of (x, y, yaw) in the row-major 6x6 Odometry covariance
_PLANAR = np.array([0, 1, 5, 6, 7, 11, 30, 31, 35], dtype=np.intp)


def quaternion_z(theta: float) -> tuple[float, float]:
    return math.sin(0.5 * theta), math.cos(0.5 * theta)


def publisher_options() -> dict:
    """No QoS-event handlers (each one is polled in every executor wake-up); QoS overrides
    (qos_overrides./topic.publisher.<policy>) as rclpy reads them."""
    return {"event_callbacks": PublisherEventCallbacks(use_default_callbacks=False),
            "qos_overriding_options": QoSOverridingOptions.with_default_policies()}


class SerializedOdometry:
    """One nav_msgs/Odometry kept as rclpy serializes it (CDR), its changing fields written
    into those bytes in place and sent with ``Publisher.publish(bytes)``: rclpy's conversion of
    the message into its C struct and the serialization are skipped at every publication
    (about half the CPU of publishing the message: doc/performance.md).

    Where each field lies is read from rclpy's own serialization of a message that carries a
    distinct value in every field written here; the frames' names and every other field are
    those of ``template``. So the bytes are what ``serialize_message`` gives for the same
    values (test_node_outputs.py). :meth:`of` returns None where the layout cannot be read
    (the node then publishes messages)."""

    _SEC, _NANOSEC = 0x5A3C1E0F, 0x3B2D4C1A

    def __init__(self, data: bytes, offsets: dict[str, int]) -> None:
        self._buf = bytearray(data)
        self._stamp = offsets["sec"]
        self._xy = offsets["x"]
        self._zw = offsets["qz"]
        self._vxy = offsets["vx"]
        self._wz = offsets["wz"]
        #: the pose and twist covariances (row-major 6x6), views of the bytes
        self.pose_covariance = np.frombuffer(self._buf, "<f8", 36, offsets["pose_cov"])
        self.twist_covariance = np.frombuffer(self._buf, "<f8", 36, offsets["twist_cov"])

    @classmethod
    def of(cls, template: Odometry) -> Optional["SerializedOdometry"]:
        probe = Odometry()
        probe.header.frame_id, probe.child_frame_id = template.header.frame_id, \
            template.child_frame_id
        probe.header.stamp.sec, probe.header.stamp.nanosec = cls._SEC, cls._NANOSEC
        mark = [math.ldexp(1.0 + k / 128.0, -900) for k in range(79)]   # no field holds these
        p, q, tw = probe.pose.pose.position, probe.pose.pose.orientation, probe.twist.twist
        p.x, p.y, q.z, q.w, tw.linear.x, tw.linear.y, tw.angular.z = mark[:7]
        probe.pose.covariance = np.array(mark[7:43])
        probe.twist.covariance = np.array(mark[43:79])
        data = serialize_message(probe)

        def at(value: bytes) -> int:
            return data.find(value) if data.count(value) == 1 else -1

        offsets = {"sec": at(struct.pack("<iI", cls._SEC, cls._NANOSEC))}
        for name, k in (("x", 0), ("qz", 2), ("vx", 4), ("pose_cov", 7), ("twist_cov", 43)):
            offsets[name] = at(struct.pack("<2d", *mark[k:k + 2]))
        offsets["wz"] = at(struct.pack("<d", mark[6]))
        if min(offsets.values()) < 0 or \
                at(struct.pack("<36d", *mark[7:43])) != offsets["pose_cov"] or \
                at(struct.pack("<36d", *mark[43:79])) != offsets["twist_cov"]:
            return None                 # not the little-endian CDR this reads
        return cls(serialize_message(template), offsets)

    def write(self, sec: int, nanosec: int, x: float, y: float, qz: float, qw: float,
              vx: float, vy: float, wz: float) -> None:
        buf = self._buf
        struct.pack_into("<iI", buf, self._stamp, sec, nanosec)
        struct.pack_into("<2d", buf, self._xy, x, y)
        struct.pack_into("<2d", buf, self._zw, qz, qw)
        struct.pack_into("<2d", buf, self._vxy, vx, vy)
        struct.pack_into("<d", buf, self._wz, wz)

    def data(self) -> bytes:
        """The serialized message as it stands."""
        return bytes(self._buf)


class MessageOdometry:
    """:class:`SerializedOdometry`'s interface over the message itself (published as a message:
    where the serialized layout cannot be read)."""

    def __init__(self, msg: Odometry) -> None:
        self._msg = msg
        self._stamp, self._position = msg.header.stamp, msg.pose.pose.position
        self._orientation, self._twist = msg.pose.pose.orientation, msg.twist.twist
        self.pose_covariance = msg.pose.covariance        # numpy float64[36], written in place
        self.twist_covariance = msg.twist.covariance

    def write(self, sec: int, nanosec: int, x: float, y: float, qz: float, qw: float,
              vx: float, vy: float, wz: float) -> None:
        self._stamp.sec, self._stamp.nanosec = sec, nanosec
        self._position.x, self._position.y = x, y
        self._orientation.z, self._orientation.w = qz, qw
        self._twist.linear.x, self._twist.linear.y, self._twist.angular.z = vx, vy, wz

    def data(self) -> Odometry:
        return self._msg


class TfBroadcaster:
    """``odom_frame`` -> ``base_frame`` on /tf from one model's pose (``tf_model``)."""

    def __init__(self, node: Node, cfg: NodeSettings) -> None:
        try:
            from geometry_msgs.msg import TransformStamped
            from tf2_msgs.msg import TFMessage
        except ImportError as exc:
            raise StartupError(
                f"publish_tf is true but the message package tf2_msgs is missing ({exc}): "
                "install it (ros-jazzy-tf2-msgs) or set publish_tf:=false") from None
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        # tf2's broadcaster QoS: reliable, volatile, depth 100
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self._pub = node.create_publisher(TFMessage, "/tf", qos, **publisher_options())
        tf = TransformStamped()
        tf.header.frame_id = cfg.odom_frame
        tf.child_frame_id = cfg.base_frame
        self._msg = TFMessage(transforms=[tf])
        self.model_index = 0 if cfg.tf_model == "dynamics" else 1

    def publish(self, sec: int, nanosec: int, pose: Sequence[float]) -> None:
        x, y, th = pose[:3]
        tf = self._msg.transforms[0]
        tf.header.stamp.sec = sec
        tf.header.stamp.nanosec = nanosec
        tf.transform.translation.x = x
        tf.transform.translation.y = y
        tf.transform.rotation.z, tf.transform.rotation.w = quaternion_z(th)
        self._pub.publish(self._msg)


class OdometryOutputs:
    """``odom`` (dynamics model) and ``odom_kinematic`` (baseline) with the propagated pose
    covariance (inflated while the inputs are stale), and /tf with ``publish_tf``."""

    def __init__(self, node: Node, cfg: NodeSettings) -> None:
        self._node = node
        self._stale_factor = cfg.stale_covariance_factor
        # each model's message kept serialized, its fields written in place (or the message
        # itself where the serialized layout cannot be read)
        self._out: tuple[SerializedOdometry | MessageOdometry, ...] = tuple(
            SerializedOdometry.of(m) or MessageOdometry(m)
            for m in (self._template(cfg) for _ in range(2)))
        self._pubs = tuple(node.create_publisher(Odometry, topic, 10, **publisher_options())
                           for topic in ("odom", "odom_kinematic"))
        self._twist_state: dict[int, bool] = {}
        self.set_twist_noise(cfg)
        self._pose_other = [cfg.pose_covariance_diagonal[k] for k in (2, 3, 4)]
        #: the factor each message's z, roll and pitch variances were last written with
        self._pose_factor = [math.nan, math.nan]
        self._tf = TfBroadcaster(node, cfg) if cfg.publish_tf else None
        self.last_published_ns: Optional[int] = None     # stamp of the last odometry sent

    def set_twist_noise(self, cfg: NodeSettings) -> None:
        """The twist covariances published from now on: ``cfg``'s (a terrain's twist noise)."""
        twist = [list(cfg.twist_covariance_diagonal),
                 list(cfg.kinematic_twist_covariance_diagonal)]
        if cfg.heading_source == "imu":
            for t in twist:                 # ω is the gyro's: so is its variance
                t[5] = cfg.imu_yaw_rate_variance
        self._twist_cov = {False: (twist_covariance_6x6(twist[0]), twist_covariance_6x6(twist[1])),
                           True: (twist_covariance_6x6([STALE_TWIST_VARIANCE] * 6),) * 2}
        self._twist_state.clear()          # written into the messages again at the next one

    @staticmethod
    def _template(cfg: NodeSettings) -> Odometry:
        msg = Odometry()
        msg.header.frame_id = cfg.odom_frame
        msg.child_frame_id = cfg.base_frame
        return msg

    def publish(self, st: FixedRateStepper) -> None:
        """Both models' state at the stepper's time (nothing before the first step; a state
        that is not finite resets both models instead)."""
        if not self._node.context.ok():       # shutting down: nothing to publish to
            return
        if st.time_ns is None:
            return
        sec, nanosec = divmod(st.time_ns, NS)
        stale = st.stale
        factor = self._stale_factor if stale else 1.0
        covs = (st.dynamics_cov, st.kinematic_cov)
        states = []
        for name, cov in zip(("dynamics", "kinematic"), covs):
            state = st.state_of(name)           # with the gyro: its heading
            # a finite sum: every entry finite (the exact test only when it is not)
            if not (math.isfinite(sum(state)) and (math.isfinite(sum(cov.matrix.ravel().tolist()))
                                                   or np.all(np.isfinite(cov.matrix)))):
                self._node.get_logger().error("model state is not finite: both models reset")
                st.reset()
                return
            states.append(state)
        for k, (out, pub) in enumerate(zip(self._out, self._pubs)):
            x, y, th, vx, vy, om = states[k]
            qz, qw = quaternion_z(th)
            out.write(sec, nanosec, x, y, qz, qw, vx, vy, om)
            pose_cov = out.pose_covariance
            if stale:
                pose_cov[_PLANAR] = covs[k].matrix.ravel() * factor
            else:                     # a factor of 1 (x * 1.0 is x): no product to make
                pose_cov[_PLANAR] = covs[k].matrix.ravel()
            if self._pose_factor[k] != factor:      # z, roll, pitch: only when it changes
                pose_cov[14] = self._pose_other[0] * factor
                pose_cov[21] = self._pose_other[1] * factor
                pose_cov[28] = self._pose_other[2] * factor
                self._pose_factor[k] = factor
            if self._twist_state.get(k) is not stale:     # only when staleness changes
                out.twist_covariance[:] = self._twist_cov[stale][k]
                self._twist_state[k] = stale
            pub.publish(out.data())
        if self._tf is not None:
            self._tf.publish(sec, nanosec, states[self._tf.model_index])
        self.last_published_ns = st.time_ns

"""The node's inputs: the clock samples are stamped with, and the track-speed inputs.

Every input is a :class:`NodeInput`: it creates its subscriptions, turns messages into samples
and hands them on; the node keeps a list of them (``OdometryNode.inputs``) and resets them all
on ``~/reset``. Track speeds, from :class:`SprocketSpeedInput` (two Float64) or
:class:`JointStateInput`, all end in one :class:`TrackSpeedSink` (scaled, checked, queued in
the stepper and the adaptation). The gyro (:class:`ImuInput`, ``heading_source: imu``) stamps
its readings with the same :class:`InputClock` and hands them to the stepper, which checks
them; the position reference is :mod:`.adaptation`'s.
"""
from __future__ import annotations

import math
import time
from typing import Callable, Optional

from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64

from ..model.gyro import yaw_rate_of
from ..model.parameters import NodeSettings
from ..model.stepping import NS, FixedRateStepper, PositionDifferentiator

#: A clock that advances more than this many times faster than the steady clock, by more than
#: input_timeout_s at once, jumped (a stepped system clock, a bag skipped ahead); a stalled
#: process advances both clocks alike and is a silence, not a jump.
JUMP_SPEEDUP = 100.0
SIDES = ("left", "right")


class InputClock:
    """The node-clock time of samples, and forward jumps of simulated time.

    Simulated time advances in /clock ticks (40 Hz from ``ros2 bag play``): with
    ``interpolate_sim_time`` a sample received between ticks is stamped with the steady time
    since the last tick, at most one tick interval ahead. A tick that leaps past
    ``input_timeout_s`` faster than :data:`JUMP_SPEEDUP` times the steady clock is a jump, seen
    at that tick (:meth:`take_jump`), whatever samples arrive before the timer handles it.
    """

    def __init__(self, node: Node, sim: bool, interpolate: bool, timeout_ns: int) -> None:
        self._clock = node.get_clock()
        self._interpolate = interpolate
        self._timeout_ns = timeout_ns
        self._tick_ros_ns: Optional[int] = None
        self._tick_wall_s = 0.0
        self._tick_interval_ns = 0
        self._tick_ratio = 1.0
        self._jumped_from: Optional[int] = None
        if sim:
            self._jump_handle = self._clock.create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1),
                              min_backward=Duration(nanoseconds=-1), on_clock_change=True),
                post_callback=self._on_tick)

    def now_ns(self) -> int:
        return self._clock.now().nanoseconds

    def _on_tick(self, jump) -> None:
        now = self.now_ns()
        wall = time.monotonic()
        interval = now - self._tick_ros_ns if self._tick_ros_ns is not None else 0
        if interval > self._timeout_ns and \
                interval > JUMP_SPEEDUP * (wall - self._tick_wall_s) * NS:
            # one tick leapt past input_timeout_s (a bag skipped ahead, `play --max-gap`);
            # ticks that stalled with the process (dropped from /clock's depth-1 queue)
            # advance with the steady clock
            if self._jumped_from is None:          # the first of several: its start
                self._jumped_from = self._tick_ros_ns
        if 0 < interval <= self._timeout_ns:
            self._tick_interval_ns = interval
            # simulated seconds per steady second (a bag played at --rate 5 gives 5)
            self._tick_ratio = min(JUMP_SPEEDUP, max(0.01, interval / NS
                                                     / max(wall - self._tick_wall_s, 1e-6)))
        else:
            # first tick, time going back, or a jump: nothing to interpolate across
            self._tick_interval_ns = 0
            self._tick_ratio = 1.0
        self._tick_ros_ns = now
        self._tick_wall_s = wall

    def take_jump(self) -> Optional[int]:
        """The node-clock time [ns] a forward jump of simulated time started at, once."""
        jumped, self._jumped_from = self._jumped_from, None
        return jumped

    def sample_time_ns(self) -> int:
        """Node-clock time of a sample received now."""
        now = self.now_ns()
        if not self._interpolate or self._tick_ros_ns is None or now != self._tick_ros_ns:
            return now
        ahead = int((time.monotonic() - self._tick_wall_s) * self._tick_ratio * NS)
        return now + max(0, min(ahead, self._tick_interval_ns - 1))


class InputStats:
    """Samples received per side and messages dropped: totals and per diagnostics window."""

    def __init__(self, logger) -> None:
        self._logger = logger
        self.received = [0, 0]
        self.received_window = [0, 0]
        self.dropped = 0
        self.dropped_window = 0

    def drop(self, what: str) -> None:
        self.dropped += 1
        self.dropped_window += 1
        self._logger.warning(f"dropped {what} ({self.dropped} dropped so far)",
                             throttle_duration_sec=5.0)

    def new_window(self) -> None:
        self.received_window = [0, 0]
        self.dropped_window = 0


class TrackSpeedSink:
    """Where every track-speed input ends: scaled to m/s, checked, stamped, queued."""

    def __init__(self, stepper: FixedRateStepper, clock: InputClock, stats: InputStats,
                 gain: tuple[float, float], max_speed_mps: float,
                 on_sample: Optional[Callable[[int, int, float], None]] = None) -> None:
        self._stepper = stepper
        self._clock = clock
        self._stats = stats
        self._gain = gain
        self._max_speed = max_speed_mps
        self._on_sample = on_sample

    def put(self, side: int, value: float, t_ns: Optional[int] = None) -> None:
        """A raw input value of ``side`` (0 left, 1 right), at ``t_ns`` or received now."""
        u = float(value) * self._gain[side]
        if not math.isfinite(u) or abs(u) > self._max_speed:
            self._stats.drop(f"{SIDES[side]} track speed {value!r}: "
                             + ("not finite" if not math.isfinite(u)
                                else "above max_track_speed_mps"))
            return
        if t_ns is None:
            t_ns = self._clock.sample_time_ns()
        if not self._stepper.add_sample(t_ns, side, u):
            self._stats.drop(f"{SIDES[side]} track speed: {self._stepper.pending_samples} "
                             "samples are waiting for the clock (has /clock stopped?)")
            return
        self._stats.received[side] += 1
        self._stats.received_window[side] += 1
        if self._on_sample is not None:
            self._on_sample(t_ns, side, u)


class NodeInput:
    """One input of the node: its subscriptions, made in ``__init__``."""

    def describe(self) -> str:
        """What it reads, for the start-up line."""
        raise NotImplementedError

    def reset(self) -> None:
        """``~/reset``: forget what the input holds (nothing by default)."""


def input_qos(cfg: NodeSettings) -> QoSProfile:
    """The sensor-data profile (best effort, volatile) with the configured depth, so that
    reliable and best-effort publishers both connect."""
    sensor = qos_profile_sensor_data
    return QoSProfile(history=sensor.history, depth=cfg.input_queue_size,
                      reliability=sensor.reliability, durability=sensor.durability)


def _subscription_options() -> dict:
    # no QoS-event handlers (each one is polled in every executor wake-up); QoS overrides
    # (qos_overrides./topic.subscription.<policy>) as rclpy reads them
    return {"event_callbacks": SubscriptionEventCallbacks(use_default_callbacks=False),
            "qos_overriding_options": QoSOverridingOptions.with_default_policies()}


class SprocketSpeedInput(NodeInput):
    """``left_sprocket_speed`` and ``right_sprocket_speed``, std_msgs/Float64."""

    def __init__(self, node: Node, cfg: NodeSettings, sink: TrackSpeedSink) -> None:
        self._unit = cfg.input_unit
        self._sink = sink
        node.create_subscription(Float64, "left_sprocket_speed", self._on_left, input_qos(cfg),
                                 **_subscription_options())
        node.create_subscription(Float64, "right_sprocket_speed", self._on_right,
                                 input_qos(cfg), **_subscription_options())

    def _on_left(self, msg: Float64) -> None:
        self._sink.put(0, msg.data)

    def _on_right(self, msg: Float64) -> None:
        self._sink.put(1, msg.data)

    def describe(self) -> str:
        return f"left/right_sprocket_speed in {self._unit}"


class JointStateInput(NodeInput):
    """``joint_states``, sensor_msgs/JointState: velocities [rad/s], or positions [rad]
    differentiated between messages (wrap and reset safe)."""

    def __init__(self, node: Node, cfg: NodeSettings, sink: TrackSpeedSink,
                 clock: InputClock, stats: InputStats, max_speed_radps: float,
                 timeout_ns: int) -> None:
        self._cfg = cfg
        self._sink = sink
        self._clock = clock
        self._stats = stats
        self._logger = node.get_logger()
        self._timeout_ns = timeout_ns
        self._diff = tuple(PositionDifferentiator(max_speed_radps, timeout_ns)
                           for _ in range(2))
        self.messages = 0                   # JointState messages received
        node.create_subscription(JointState, "joint_states", self._on_joints, input_qos(cfg),
                                 **_subscription_options())

    def describe(self) -> str:
        return f"joint_states {self._cfg.input_field}"

    def reset(self) -> None:
        for d in self._diff:
            d.reset()

    def _header_time_ns(self, msg: JointState) -> Optional[int]:
        """The stamp of ``msg`` [ns] when it is set and plausible; else None (use the arrival
        time). Returns -1 for a stamp to drop."""
        stamp = msg.header.stamp
        t = int(stamp.sec) * NS + int(stamp.nanosec)
        if t == 0:
            return None
        now = self._clock.now_ns()
        if abs(t - now) > self._timeout_ns:
            self._stats.drop(f"joint_states stamped {(t - now) / NS:+.3f} s from the node "
                             "clock (more than input_timeout_s)")
            return -1
        return t

    def _on_joints(self, msg: JointState) -> None:
        self.messages += 1
        cfg = self._cfg
        names = list(msg.name)
        try:
            idx = (names.index(cfg.left_joint), names.index(cfg.right_joint))
        except ValueError:
            self._stats.drop(f"joint_states without {cfg.left_joint!r} and "
                             f"{cfg.right_joint!r} (names: {names[:8]})")
            return
        field = msg.position if cfg.input_field == "position" else msg.velocity
        if len(field) <= max(idx):
            self._stats.drop(f"joint_states without {cfg.input_field}s for the sprocket "
                             "joints")
            return
        t_ns = self._header_time_ns(msg) if cfg.use_header_stamp else None
        if t_ns == -1:
            return
        if cfg.input_field == "velocity":
            for side, i in enumerate(idx):
                self._sink.put(side, field[i], t_ns)
            return
        if t_ns is None:
            t_ns = self._clock.sample_time_ns()
        for side, i in enumerate(idx):
            position = float(field[i])
            if not math.isfinite(position):
                self._stats.drop(f"{SIDES[side]} joint position {position!r}: not finite")
                continue
            speed, why = self._diff[side].update(t_ns, position)
            if speed is not None:
                self._sink.put(side, speed, t_ns)
            elif why == "jump":
                self._logger.warning(f"{SIDES[side]} joint position jumped to {position:g} "
                                     "rad (encoder reset?): new baseline",
                                     throttle_duration_sec=5.0)


class ImuInput(NodeInput):
    """``imu_topic``, sensor_msgs/Imu: the angular velocity about ``imu_yaw_axis`` (the
    vehicle's +z) as the heading's rate, stamped on arrival like the track speeds. The stepper
    refuses readings that are not finite, saturated or jump (counted there, diagnosed by
    :class:`~.health.GyroTask`); orientation and acceleration are not read."""

    def __init__(self, node: Node, cfg: NodeSettings, stepper: FixedRateStepper,
                 clock: InputClock,
                 on_reading: Optional[Callable[[int, float], None]] = None) -> None:
        self._on_reading = on_reading        # good, bias-corrected readings (the adaptation)
        self._topic = cfg.imu_topic
        self._axis = cfg.imu_yaw_axis
        self._stepper = stepper
        self._clock = clock
        self._logger = node.get_logger()
        self.messages = 0                   # Imu messages received
        node.create_subscription(Imu, cfg.imu_topic, self._on_imu, input_qos(cfg),
                                 **_subscription_options())

    def describe(self) -> str:
        return f"{self._topic} ({self._axis}) for the heading"

    def _on_imu(self, msg: Imu) -> None:
        self.messages += 1
        av = msg.angular_velocity
        w = yaw_rate_of(float(av.x), float(av.y), float(av.z), self._axis)
        t_ns = self._clock.sample_time_ns()
        why = self._stepper.add_gyro(t_ns, w)
        if not why and self._on_reading is not None and self._stepper.gyro is not None:
            self._on_reading(t_ns, self._stepper.gyro.corrected(w))
        if why:
            self._logger.warning(f"gyro reading {w!r} rad/s refused ({why.replace('_', ' ')}): "
                                 "heading from the models while no good reading is fresh",
                                 throttle_duration_sec=5.0)


def track_speed_input(node: Node, cfg: NodeSettings, sink: TrackSpeedSink, clock: InputClock,
                      stats: InputStats, sprocket_radius_m: float,
                      timeout_ns: int) -> NodeInput:
    """The configured track-speed input (``input``)."""
    if cfg.input == "joint_states":
        return JointStateInput(node, cfg, sink, clock, stats,
                               cfg.max_track_speed_mps / sprocket_radius_m, timeout_ns)
    return SprocketSpeedInput(node, cfg, sink)

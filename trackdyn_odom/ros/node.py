"""The rclpy odometry node: sprocket speeds in, dynamics and kinematic nav_msgs/Odometry out.

``ros2 run trackdyn_odom node --ros-args --params-file config/sand.yaml`` (a pip install runs
the same as ``trackdyn-odom node --ros-args ...``). A thin shell around
:class:`trackdyn_odom.model.stepping.FixedRateStepper`, which holds the models and the timing rules.

Topics (REP-103/105; pose in ``odom_frame``, twist in ``base_frame``):

* in: ``left_sprocket_speed``, ``right_sprocket_speed`` (std_msgs/Float64, ``input_unit`` m/s
  or rad/s) or, with ``input: joint_states``, ``joint_states`` (sensor_msgs/JointState, joints
  ``left_joint``/``right_joint``, velocity in rad/s); sensor-data QoS, so reliable and
  best-effort publishers both connect;
* out: ``odom`` (dynamics model), ``odom_kinematic`` (baseline), nav_msgs/Odometry;
  ``/diagnostics`` (diagnostic_msgs/DiagnosticArray);
* service ``~/reset`` (std_srvs/Trigger): both models back to the origin, at rest.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any, Optional, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from ..model.parameters import NODE_NAME, NodeSettings, ParameterError, Parameters
from ..model.stepping import NS, FixedRateStepper
from .params import declare_all


class StartupError(Exception):
    """Invalid configuration at start-up: one line, non-zero exit."""


def _quaternion_z(theta: float) -> tuple[float, float]:
    return math.sin(0.5 * theta), math.cos(0.5 * theta)


class OdometryNode(Node):
    """Publishes the dynamics-model odometry and the kinematic baseline at ``rate_hz``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        try:
            model_values, node_values = declare_all(self)
            self.params = Parameters().replace(model_values)
            self.cfg = NodeSettings.from_values(node_values)
        except ParameterError as exc:
            raise StartupError(str(exc)) from None
        cfg = self.cfg
        self.stepper = FixedRateStepper(self.params, cfg.rate_hz, cfg.input_timeout_s)
        self.stepper.warm_up()      # kernels loaded before the first cycle, not during it
        self._scale = self.params.vehicle.sprocket_radius_m if cfg.input_unit == "radps" \
            else 1.0
        self._max_speed = cfg.max_track_speed_mps
        self._dropped = 0
        self._received = [0, 0]
        self._received_window = [0, 0]
        self._step_time_s = 0.0
        self._step_count_window = 0
        self._covariances = {stale: tuple(self._covariance(key, stale) for key in
                                          ("pose_covariance_diagonal", "twist_covariance_diagonal"))
                             for stale in (False, True)}
        self._cov_state: dict[int, bool] = {}
        self._waiting_logged = False
        # simulated time advances in /clock ticks (40 Hz from `ros2 bag play`): samples are
        # stamped between ticks with the steady clock, at most one tick interval ahead
        self._tick_ros_ns: Optional[int] = None
        self._tick_wall_s = 0.0
        self._tick_interval_ns = 0
        self._tick_ratio = 1.0
        if self.get_parameter("use_sim_time").value and cfg.interpolate_sim_time:
            from rclpy.clock import JumpThreshold
            from rclpy.duration import Duration

            self._jump_handle = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1),
                              min_backward=Duration(nanoseconds=-1), on_clock_change=True),
                post_callback=self._on_clock_tick)

        self._odom_dyn = self._template()
        self._odom_kin = self._template()
        # no QoS-event handlers: each one is polled in every executor wake-up (100s per second)
        pub_events = PublisherEventCallbacks(use_default_callbacks=False)
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._pub_dyn = self.create_publisher(Odometry, "odom", 10, event_callbacks=pub_events)
        self._pub_kin = self.create_publisher(Odometry, "odom_kinematic", 10,
                                              event_callbacks=pub_events)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10,
                                               event_callbacks=pub_events)
        if cfg.input == "joint_states":
            self._joint_index: Optional[tuple[int, int]] = None
            self.create_subscription(JointState, "joint_states", self._on_joints,
                                     qos_profile_sensor_data, event_callbacks=sub_events)
            self._scale = self.params.vehicle.sprocket_radius_m   # JointState is rad/s
        else:
            self.create_subscription(Float64, "left_sprocket_speed",
                                     lambda m: self._on_speed(0, m.data), qos_profile_sensor_data,
                                     event_callbacks=sub_events)
            self.create_subscription(Float64, "right_sprocket_speed",
                                     lambda m: self._on_speed(1, m.data), qos_profile_sensor_data,
                                     event_callbacks=sub_events)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._timer = self.create_timer(1.0 / cfg.rate_hz, self._on_timer)
        self.create_timer(cfg.diagnostics_period_s, self._on_diagnostics)
        self.get_logger().info(
            f"stepping both models at {cfg.rate_hz:g} Hz; inputs: "
            + ("joint_states" if cfg.input == "joint_states"
               else f"left/right_sprocket_speed in {cfg.input_unit}")
            + f"; publishing odom and odom_kinematic in {cfg.odom_frame}")

    def _covariance(self, key: str, stale: bool):
        import numpy as np

        factor = self.cfg.stale_covariance_factor if stale else 1.0
        return np.diag(np.asarray(getattr(self.cfg, key), dtype=float) * factor).ravel()

    def _template(self) -> Odometry:
        msg = Odometry()
        msg.header.frame_id = self.cfg.odom_frame
        msg.child_frame_id = self.cfg.base_frame
        return msg

    # -- inputs --------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_clock_tick(self, jump) -> None:
        now = self.get_clock().now().nanoseconds
        wall = time.monotonic()
        if self._tick_ros_ns is not None and now > self._tick_ros_ns:
            self._tick_interval_ns = now - self._tick_ros_ns
            # simulated seconds per steady second (a bag played at --rate 5 gives 5)
            self._tick_ratio = min(100.0, max(0.01, self._tick_interval_ns / NS
                                              / max(wall - self._tick_wall_s, 1e-6)))
        else:
            self._tick_interval_ns = 0
            self._tick_ratio = 1.0
        self._tick_ros_ns = now
        self._tick_wall_s = wall

    def _sample_time_ns(self) -> int:
        """Node-clock time of a sample received now (see _on_clock_tick)."""
        now = self._now_ns()
        if self._tick_ros_ns is None or now != self._tick_ros_ns:
            return now
        ahead = int((time.monotonic() - self._tick_wall_s) * self._tick_ratio * NS)
        return now + max(0, min(ahead, self._tick_interval_ns - 1))

    def _on_speed(self, side: int, value: float) -> None:
        u = float(value) * self._scale
        if not math.isfinite(u) or abs(u) > self._max_speed:
            self._dropped += 1
            self.get_logger().warning(
                f"dropped {'left' if side == 0 else 'right'} track speed {value!r}: "
                f"{'not finite' if not math.isfinite(u) else 'above max_track_speed_mps'} "
                f"({self._dropped} dropped so far)", throttle_duration_sec=5.0)
            return
        self._received[side] += 1
        self._received_window[side] += 1
        self.stepper.add_sample(self._sample_time_ns(), side, u)

    def _on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            idx = (names.index(self.cfg.left_joint), names.index(self.cfg.right_joint))
        except ValueError:
            self._dropped += 1
            self.get_logger().warning(
                f"joint_states without {self.cfg.left_joint!r} and "
                f"{self.cfg.right_joint!r} (names: {names}); dropped",
                throttle_duration_sec=5.0)
            return
        if len(msg.velocity) <= max(idx):
            self._dropped += 1
            self.get_logger().warning("joint_states without velocities for the sprocket "
                                      "joints; dropped", throttle_duration_sec=5.0)
            return
        for side, i in enumerate(idx):
            self._on_speed(side, msg.velocity[i])

    # -- stepping and publishing ---------------------------------------------------------
    def _on_timer(self) -> None:
        now = self._now_ns()
        t0 = time.perf_counter()
        res = self.stepper.advance_to(now)
        if res.steps:
            self._step_time_s += time.perf_counter() - t0
            self._step_count_window += res.steps
        log = self.get_logger()
        if res.clock_jumped_back:
            log.warning(f"clock jumped back to {now / NS:.3f} s: both models reset to the origin")
        if res.became_stale:
            ages = self.stepper.input_age_s(now)
            log.warning("sprocket speeds stale (ages: "
                        + ", ".join("never" if a is None else f"{a:.2f} s" for a in ages)
                        + f" > input_timeout_s = {self.cfg.input_timeout_s:g}): "
                          "holding the pose, twist zero")
        if res.became_fresh:
            log.info("sprocket speeds received: odometry running")
        elif self.stepper.stale and not self._waiting_logged and self.stepper.total_steps == 0:
            self._waiting_logged = True
            log.info("waiting for sprocket speeds")
        if res.steps or res.stale_steps or res.clock_jumped_back:
            self._publish()

    def _publish(self) -> None:
        sec, nanosec = divmod(self.stepper.time_ns, NS)
        stale = self.stepper.stale
        for msg, model, pub in ((self._odom_dyn, self.stepper.dynamics, self._pub_dyn),
                                (self._odom_kin, self.stepper.kinematic, self._pub_kin)):
            x, y, th = model.pose
            vx, vy, om = model.twist
            if not math.isfinite(x + y + th + vx + vy + om):
                self.get_logger().error("model state is not finite: both models reset")
                self.stepper.reset()
                return
            msg.header.stamp.sec = sec
            msg.header.stamp.nanosec = nanosec
            position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
            position.x = x
            position.y = y
            orientation.z, orientation.w = _quaternion_z(th)
            msg.twist.twist.linear.x = vx
            msg.twist.twist.linear.y = vy
            msg.twist.twist.angular.z = om
            if self._cov_state.get(id(msg)) is not stale:     # only when staleness changes
                pose_cov, twist_cov = self._covariances[stale]
                msg.pose.covariance = pose_cov
                msg.twist.covariance = twist_cov
                self._cov_state[id(msg)] = stale
            pub.publish(msg)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self.stepper.reset()
        self.get_logger().info("reset: both models back to the origin, at rest")
        response.success = True
        response.message = "both models reset to the origin, at rest"
        return response

    def _on_diagnostics(self) -> None:
        period = self.cfg.diagnostics_period_s
        ages = self.stepper.input_age_s(self._now_ns())
        status = DiagnosticStatus(name=f"{NODE_NAME}: odometry", hardware_id=NODE_NAME)
        status.level = DiagnosticStatus.WARN if self.stepper.stale else DiagnosticStatus.OK
        status.message = "inputs stale: pose held" if self.stepper.stale else "running"
        step_us = (1e6 * self._step_time_s / self._step_count_window
                   if self._step_count_window else 0.0)
        values = {
            "left_input_age_s": "never" if ages[0] is None else f"{ages[0]:.3f}",
            "right_input_age_s": "never" if ages[1] is None else f"{ages[1]:.3f}",
            "left_input_rate_hz": f"{self._received_window[0] / period:.1f}",
            "right_input_rate_hz": f"{self._received_window[1] / period:.1f}",
            "dropped_messages": str(self._dropped),
            "model_step_time_us": f"{step_us:.2f}",
            "model_steps": str(self.stepper.total_steps),
        }
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self._received_window = [0, 0]
        self._step_time_s = 0.0
        self._step_count_window = 0
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(msg)


def _executor():
    """rclpy's EventsExecutor (3.7 % of a core at 100 Hz with 50 Hz inputs here, against 9.7 %
    for the SingleThreadedExecutor, whose wait-set rebuilds dominate); it is experimental in
    Jazzy, so TRACKDYN_ODOM_EXECUTOR=single selects the SingleThreadedExecutor."""
    import os

    if os.environ.get("TRACKDYN_ODOM_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:
            pass
    return SingleThreadedExecutor()


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ros2 run trackdyn_odom node`` and ``trackdyn-odom node``."""
    rclpy.init(args=list(args) if args is not None else sys.argv)
    try:
        node = OdometryNode()
    except StartupError as exc:
        print(f"[{NODE_NAME}] error: invalid parameter {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()
        return 0
    except Exception:
        if not rclpy.ok():       # a signal shut the context down while starting (compiling)
            return 0
        raise
    executor = _executor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The odometry node class (see :mod:`.node` for the entry point and the topics).

Kept apart from :mod:`.node` so that the entry point installs its signal handlers before rclpy,
numpy and numba are imported.
"""
from __future__ import annotations

import math
import time
from typing import Any, Optional, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from .adaptation import OnlineAdaptation
from ..model._numba_cache import compile_notice
from ..model.covariance import STALE_TWIST_VARIANCE, twist_covariance_6x6
from ..model.models import OdometryModel
from ..model.parameters import (MODEL_SPEC_BY_NAME, NODE_NAME, NodeSettings, ParameterError,
                                Parameters)
from ..model.stepping import NS, FixedRateStepper, PositionDifferentiator
from ..tools.paramfile import (foreign_names, key_matches, merge_sections, no_entry_message,
                               parameter_sections, resolve)
from .params import declare_all, params_files as ros_params_files, refuse_unknown


class StartupError(Exception):
    """Configuration the node cannot honour: one line, exit status 2."""


#: A clock that advances more than this many times faster than the steady clock, by more than
#: input_timeout_s between two timer calls, jumped (a stepped system clock, a bag skipped
#: ahead); a stalled process advances both clocks alike and is a silence, not a jump.
JUMP_SPEEDUP = 100.0
#: indices of (x, y, yaw) in the row-major 6x6 Odometry covariance
_PLANAR = [0, 1, 5, 6, 7, 11, 30, 31, 35]


def _quaternion_z(theta: float) -> tuple[float, float]:
    return math.sin(0.5 * theta), math.cos(0.5 * theta)


class OdometryNode(Node):
    """Publishes the dynamics-model odometry and the kinematic baseline."""

    def __init__(self, params_files: Sequence[str] = (), **kwargs: Any) -> None:
        """``params_files``: the ``--params-file`` paths of the process's ROS arguments (those of
        ``cli_args`` are found here), read as rcl reads them to know which names came from a
        shared key and to refuse a file without an entry for this node."""
        # every name given by -p or a params file becomes visible (refuse_unknown)
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(NODE_NAME, **kwargs)
        try:
            foreign = self._read_params_files(
                list(params_files) + ros_params_files(kwargs.get("cli_args") or []))
        except ParameterError as exc:
            raise StartupError(str(exc)) from None
        try:
            given = refuse_unknown(self, foreign)
            if foreign:
                self.get_logger().info(
                    f"ignoring {len(foreign)} parameters of other nodes under shared keys of "
                    f"the params files: {', '.join(sorted(foreign)[:6])}"
                    + (", ..." if len(foreign) > 6 else ""))
            if not any(n in MODEL_SPEC_BY_NAME for n in given):
                self.get_logger().warning(
                    "no vehicle or terrain parameters given: running the paper's Table 1 "
                    "vehicle (13 t on sand); pass --params-file with your vehicle's file "
                    "(config/, or one written by `trackdyn-odom calibrate`)")
            model_values, node_values = declare_all(self)
            self.params = Parameters().replace(model_values)
            self.cfg = NodeSettings.from_values(node_values)
        except ParameterError as exc:
            raise StartupError(f"invalid parameter {exc}") from None
        cfg = self.cfg
        self._sim = bool(self.get_parameter("use_sim_time").value)
        self.stepper = FixedRateStepper(self.params, cfg.rate_hz, cfg.input_timeout_s, cfg)
        # kernels loaded before the first cycle, not during it; a cold cache says so
        with compile_notice(self.get_logger().warning) as compiled:
            self.stepper.warm_up()
        if compiled:
            self.get_logger().info(f"model kernels compiled in {compiled[0]:.1f} s (cached "
                                   "for the next start)")
        self._adapt: Optional[OnlineAdaptation] = None
        if cfg.adapt:
            self._adapt = OnlineAdaptation(self, self.params, cfg, self.stepper, self._now_ns)
        radius = self.params.vehicle.sprocket_radius_m
        scale = radius if (cfg.input_unit == "radps" or cfg.input == "joint_states") else 1.0
        self._gain = (cfg.left_sign * scale, cfg.right_sign * scale)
        self._max_speed = cfg.max_track_speed_mps
        self._timeout_ns = self.stepper.input_timeout_ns
        self._twist_cov = {False: (twist_covariance_6x6(cfg.twist_covariance_diagonal),
                                   twist_covariance_6x6(
                                       cfg.kinematic_twist_covariance_diagonal)),
                           True: (twist_covariance_6x6([STALE_TWIST_VARIANCE] * 6),) * 2}
        self._pose_other = [cfg.pose_covariance_diagonal[k] for k in (2, 3, 4)]
        self._twist_state: dict[int, bool] = {}
        # counters: totals and per diagnostics window
        self._dropped = 0
        self._dropped_window = 0
        self._received = [0, 0]
        self._received_window = [0, 0]
        self._step_time_s = 0.0
        self._step_count_window = 0
        self._cycle_max_window_s = 0.0
        self.max_cycle_s = 0.0             # longest timer callback so far (diagnostics)
        self.last_published_ns: Optional[int] = None     # stamp of the last odometry sent
        self.jumps = 0                     # clock jumps seen (diagnostics)
        self.joint_messages = 0            # JointState messages received
        self._waiting_logged = False
        self._no_clock_logged = False
        self._last_timer: Optional[tuple[int, float]] = None    # (ros ns, steady s)
        self._diag_last: Optional[tuple[int, float]] = None
        self._clock_still_s = 0.0
        self._fqn = self.get_fully_qualified_name()
        self._hardware_id = cfg.hardware_id or self._fqn
        # simulated time advances in /clock ticks (40 Hz from `ros2 bag play`): samples
        # are stamped between ticks with the steady clock, at most one tick interval ahead
        self._tick_ros_ns: Optional[int] = None
        self._tick_wall_s = 0.0
        self._tick_interval_ns = 0
        self._tick_ratio = 1.0
        # a forward jump of simulated time, seen at the /clock tick that makes it (ros ns
        # before it), handled by the next timer call (_on_timer)
        self._jumped_from: Optional[int] = None
        if self._sim:
            self._jump_handle = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1),
                              min_backward=Duration(nanoseconds=-1), on_clock_change=True),
                post_callback=self._on_clock_tick)

        self._odom = (self._template(), self._template())
        # no QoS-event handlers: each one is polled in every executor wake-up
        pub_events = PublisherEventCallbacks(use_default_callbacks=False)
        # qos_overrides./topic.publisher.<policy> params, as rclpy reads them (read-only)
        qos_opts = QoSOverridingOptions.with_default_policies()
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._pubs = (self.create_publisher(Odometry, "odom", 10,
                                            event_callbacks=pub_events,
                                            qos_overriding_options=qos_opts),
                      self.create_publisher(Odometry, "odom_kinematic", 10,
                                            event_callbacks=pub_events,
                                            qos_overriding_options=qos_opts))
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10,
                                               event_callbacks=pub_events,
                                               qos_overriding_options=qos_opts)
        self._pub_tf: Optional[Publisher] = None
        if cfg.publish_tf:
            self._setup_tf(pub_events, qos_opts)
        # the sensor-data profile (best effort, volatile) with the configured depth
        sensor = qos_profile_sensor_data
        input_qos = QoSProfile(history=sensor.history, depth=cfg.input_queue_size,
                               reliability=sensor.reliability, durability=sensor.durability)
        if cfg.input == "joint_states":
            self._diff = tuple(PositionDifferentiator(self._max_speed / radius,
                                                      self._timeout_ns) for _ in range(2))
            self.create_subscription(JointState, "joint_states", self._on_joints,
                                     input_qos, event_callbacks=sub_events,
                                     qos_overriding_options=qos_opts)
        else:
            self.create_subscription(Float64, "left_sprocket_speed", self._on_left,
                                     input_qos, event_callbacks=sub_events,
                                     qos_overriding_options=qos_opts)
            self.create_subscription(Float64, "right_sprocket_speed", self._on_right,
                                     input_qos, event_callbacks=sub_events,
                                     qos_overriding_options=qos_opts)
        unused = sorted(n for n in given if n.startswith("qos_overrides.")
                        and not self.has_parameter(n))
        if unused:
            self.get_logger().warning(
                f"{len(unused)} qos_overrides for no publisher or subscription of this node "
                f"(ignored): {', '.join(unused[:4])}" + (", ..." if len(unused) > 4 else ""))
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._timer = self.create_timer(1.0 / cfg.publish_hz, self._on_timer)
        # steady clock: diagnostics (and the /clock watch) go on when simulated time stops
        self.create_timer(cfg.diagnostics_period_s, self._on_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"stepping both models at {cfg.rate_hz:g} Hz, publishing at "
            f"{cfg.publish_hz:g} Hz; inputs: "
            + (f"joint_states {cfg.input_field}" if cfg.input == "joint_states"
               else f"left/right_sprocket_speed in {cfg.input_unit}")
            + f"; odom and odom_kinematic in {cfg.odom_frame}"
            + (f", tf {cfg.odom_frame} -> {cfg.base_frame} from the {cfg.tf_model} model"
               if cfg.publish_tf else ""))

    def _read_params_files(self, files: Sequence[str]) -> frozenset[str]:
        """Names of other nodes that shared keys of ``files`` give (ignored); raises
        ParameterError for a file without an entry for this node."""
        fqn = self.get_fully_qualified_name()
        per_file = [(f, parameter_sections(f)) for f in files]
        for f, sections in per_file:
            if not any(key_matches(k, fqn) for k in sections):
                raise ParameterError(no_entry_message(f, sections, fqn))
        resolved = resolve(merge_sections(s for _, s in per_file), fqn)
        return foreign_names(resolved.shared_only, ())

    def _setup_tf(self, pub_events, qos_opts) -> None:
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
        self._pub_tf = self.create_publisher(TFMessage, "/tf", qos,
                                             event_callbacks=pub_events,
                                             qos_overriding_options=qos_opts)
        tf = TransformStamped()
        tf.header.frame_id = self.cfg.odom_frame
        tf.child_frame_id = self.cfg.base_frame
        self._tf_msg = TFMessage(transforms=[tf])
        self._tf_index = 0 if self.cfg.tf_model == "dynamics" else 1

    def _template(self) -> Odometry:
        msg = Odometry()
        msg.header.frame_id = self.cfg.odom_frame
        msg.child_frame_id = self.cfg.base_frame
        return msg

    # -- inputs ------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_clock_tick(self, jump) -> None:
        now = self.get_clock().now().nanoseconds
        wall = time.monotonic()
        interval = now - self._tick_ros_ns if self._tick_ros_ns is not None else 0
        if interval > self._timeout_ns and \
                interval > JUMP_SPEEDUP * (wall - self._tick_wall_s) * NS:
            # one tick leapt past input_timeout_s (a bag skipped ahead, `play --max-gap`): a
            # jump, whatever samples arrive before the timer sees it; ticks that stalled with
            # the process (dropped from /clock's depth-1 queue) advance with the steady clock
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

    def _sample_time_ns(self) -> int:
        """Node-clock time of a sample received now (see _on_clock_tick)."""
        now = self._now_ns()
        if not self.cfg.interpolate_sim_time or self._tick_ros_ns is None or \
                now != self._tick_ros_ns:
            return now
        ahead = int((time.monotonic() - self._tick_wall_s) * self._tick_ratio * NS)
        return now + max(0, min(ahead, self._tick_interval_ns - 1))

    def _drop(self, what: str) -> None:
        self._dropped += 1
        self._dropped_window += 1
        self.get_logger().warning(f"dropped {what} ({self._dropped} dropped so far)",
                                  throttle_duration_sec=5.0)

    def _on_left(self, msg: Float64) -> None:
        self._on_speed(0, msg.data)

    def _on_right(self, msg: Float64) -> None:
        self._on_speed(1, msg.data)

    def _on_speed(self, side: int, value: float, t_ns: Optional[int] = None) -> None:
        name = "left" if side == 0 else "right"
        u = float(value) * self._gain[side]
        if not math.isfinite(u) or abs(u) > self._max_speed:
            self._drop(f"{name} track speed {value!r}: "
                       + ("not finite" if not math.isfinite(u)
                          else "above max_track_speed_mps"))
            return
        if t_ns is None:
            t_ns = self._sample_time_ns()
        if not self.stepper.add_sample(t_ns, side, u):
            self._drop(f"{name} track speed: {self.stepper.pending_samples} samples are "
                       "waiting for the clock (has /clock stopped?)")
            return
        self._received[side] += 1
        self._received_window[side] += 1
        if self._adapt is not None:
            self._adapt.on_sample(t_ns, side, u)

    def _header_time_ns(self, msg: JointState) -> Optional[int]:
        """The stamp of ``msg`` [ns] when use_header_stamp and it is set and plausible;
        else None (use the arrival time). Returns -1 for a stamp to drop."""
        stamp = msg.header.stamp
        t = int(stamp.sec) * NS + int(stamp.nanosec)
        if t == 0:
            return None
        now = self._now_ns()
        if abs(t - now) > self._timeout_ns:
            self._drop(f"joint_states stamped {(t - now) / NS:+.3f} s from the node clock "
                       "(more than input_timeout_s)")
            return -1
        return t

    def _on_joints(self, msg: JointState) -> None:
        self.joint_messages += 1
        cfg = self.cfg
        names = list(msg.name)
        try:
            idx = (names.index(cfg.left_joint), names.index(cfg.right_joint))
        except ValueError:
            self._drop(f"joint_states without {cfg.left_joint!r} and {cfg.right_joint!r} "
                       f"(names: {names[:8]})")
            return
        field = msg.position if cfg.input_field == "position" else msg.velocity
        if len(field) <= max(idx):
            self._drop(f"joint_states without {cfg.input_field}s for the sprocket joints")
            return
        t_ns = self._header_time_ns(msg) if cfg.use_header_stamp else None
        if t_ns == -1:
            return
        if cfg.input_field == "velocity":
            for side, i in enumerate(idx):
                self._on_speed(side, field[i], t_ns)
            return
        if t_ns is None:
            t_ns = self._sample_time_ns()
        for side, i in enumerate(idx):
            position = float(field[i])
            if not math.isfinite(position):
                self._drop(f"{'left' if side == 0 else 'right'} joint position "
                           f"{position!r}: not finite")
                continue
            speed, why = self._diff[side].update(t_ns, position)
            if speed is not None:
                self._on_speed(side, speed, t_ns)
            elif why == "jump":
                self.get_logger().warning(
                    f"{'left' if side == 0 else 'right'} joint position jumped to "
                    f"{position:g} rad (encoder reset?): new baseline",
                    throttle_duration_sec=5.0)

    # -- stepping and publishing -------------------------------------------------------
    def _on_timer(self) -> None:
        t_start = time.perf_counter()
        now = self._now_ns()
        log = self.get_logger()
        wall = time.monotonic()
        last = self._last_timer
        self._last_timer = (now, wall)
        jumped_from, self._jumped_from = self._jumped_from, None
        # on the system clock (no jump callbacks): a jump, not a burst of late timer calls
        # under load, when no sample was stamped inside the gap
        if jumped_from is None and not self._sim and last is not None and \
                now - last[0] > self._timeout_ns and \
                now - last[0] > JUMP_SPEEDUP * (wall - last[1]) * NS and \
                not self.stepper.has_samples_between(last[0], now - self._timeout_ns):
            jumped_from = last[0]
        if jumped_from is not None and jumped_from < now:
            self.jumps += 1
            # the samples from before the jump up to its start, then no time in the gap
            before = self.stepper.advance_to(jumped_from)
            res = self.stepper.jump_forward(now)
            res.steps += before.steps
            log.warning(f"clock jumped forward by {(now - jumped_from) / NS:.3f} s: "
                        + ("both models reset to the origin" if self.stepper.reset_on_time_jump
                           else "pose held over the gap (reset_on_time_jump false)"))
        else:
            res = self.stepper.advance_to(now)
        if res.steps:
            self._step_time_s += time.perf_counter() - t_start
            self._step_count_window += res.steps
        if res.clock_jumped_back:
            self.jumps += 1
            log.warning(f"clock jumped back to {now / NS:.3f} s: "
                        + ("both models reset to the origin"
                           if self.stepper.reset_on_time_jump
                           else "pose kept (reset_on_time_jump false)"))
        if res.became_stale:
            ages = self.stepper.input_age_s(now)
            log.warning("sprocket speeds stale (ages: "
                        + ", ".join("never" if a is None else f"{a:.2f} s" for a in ages)
                        + f" > input_timeout_s = {self.cfg.input_timeout_s:g}): "
                          "holding the pose, twist zero with variance "
                          f"{STALE_TWIST_VARIANCE:g}")
        if res.became_fresh:
            log.info("sprocket speeds received: odometry running")
        elif self.stepper.stale and not self._waiting_logged and \
                self.stepper.total_steps == 0:
            self._waiting_logged = True
            log.info("waiting for sprocket speeds")
        if res.steps or res.stale_steps or res.clock_jumped_back:
            self._publish()
        if self._adapt is not None:
            self._adapt.step(now)     # hands over windows and switches finished fits in
        cycle = time.perf_counter() - t_start
        self._cycle_max_window_s = max(self._cycle_max_window_s, cycle)
        self.max_cycle_s = max(self.max_cycle_s, cycle)

    def _publish(self) -> None:
        if not self.context.ok():            # shutting down: nothing to publish to
            return
        st = self.stepper
        if st.time_ns is None:
            return
        sec, nanosec = divmod(st.time_ns, NS)
        stale = st.stale
        factor = self.cfg.stale_covariance_factor if stale else 1.0
        models: tuple[OdometryModel, OdometryModel] = (st.dynamics, st.kinematic)
        covs = (st.dynamics_cov, st.kinematic_cov)
        states = []
        for model, cov in zip(models, covs):
            state = model.pose + model.twist
            if not (math.isfinite(sum(state)) and np.all(np.isfinite(cov.matrix))):
                self.get_logger().error("model state is not finite: both models reset")
                st.reset()
                return
            states.append(state)
        for k, (msg, pub) in enumerate(zip(self._odom, self._pubs)):
            x, y, th, vx, vy, om = states[k]
            msg.header.stamp.sec = sec
            msg.header.stamp.nanosec = nanosec
            position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
            position.x = x
            position.y = y
            orientation.z, orientation.w = _quaternion_z(th)
            msg.twist.twist.linear.x = vx
            msg.twist.twist.linear.y = vy
            msg.twist.twist.angular.z = om
            pose_cov = msg.pose.covariance       # numpy float64[36]: written in place
            pose_cov[_PLANAR] = covs[k].matrix.ravel() * factor
            pose_cov[14] = self._pose_other[0] * factor
            pose_cov[21] = self._pose_other[1] * factor
            pose_cov[28] = self._pose_other[2] * factor
            if self._twist_state.get(k) is not stale:     # only when staleness changes
                msg.twist.covariance = self._twist_cov[stale][k]
                self._twist_state[k] = stale
            pub.publish(msg)
        if self._pub_tf is not None:
            x, y, th = states[self._tf_index][:3]
            tf = self._tf_msg.transforms[0]
            tf.header.stamp.sec = sec
            tf.header.stamp.nanosec = nanosec
            tf.transform.translation.x = x
            tf.transform.translation.y = y
            tf.transform.rotation.z, tf.transform.rotation.w = _quaternion_z(th)
            self._pub_tf.publish(self._tf_msg)
        self.last_published_ns = st.time_ns

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self.stepper.reset()
        if self.cfg.input == "joint_states":
            for d in self._diff:
                d.reset()
        self.get_logger().info("reset: both models back to the origin, at rest")
        response.success = True
        response.message = "both models reset to the origin, at rest"
        return response

    # -- diagnostics -------------------------------------------------------------------
    def destroy_node(self) -> None:
        if self._adapt is not None:
            self._adapt.close()           # the fit worker process goes with the node
        super().destroy_node()

    def _on_diagnostics(self) -> None:
        cfg = self.cfg
        now = self._now_ns()
        wall = time.monotonic()
        window_s = None
        if self._diag_last is not None:
            d_ros = (now - self._diag_last[0]) / NS
            if self._sim and d_ros == 0:
                self._clock_still_s += wall - self._diag_last[1]
            else:
                self._clock_still_s = 0.0
            if d_ros > 0:
                window_s = d_ros
        self._diag_last = (now, wall)
        last = self._last_timer
        if not self._sim and last is not None and \
                now < last[0] - int(2 * NS / self.cfg.publish_hz):
            # the system clock was stepped back: rcl would not call the timer until the clock
            # is back where it was (rcl sees jumps of simulated time only), so restart it
            self._timer.reset()
            self._on_timer()
        errors: list[str] = []
        warns: list[str] = []
        ages = self.stepper.input_age_s(now)
        if self._sim and now == 0:
            errors.append("use_sim_time is true and no /clock received")
            if not self._no_clock_logged:
                self._no_clock_logged = True
                self.get_logger().warning("use_sim_time is true and no /clock has been "
                                          "received: odometry waits for it")
        elif self._sim and self._clock_still_s >= cfg.diagnostics_period_s:
            warns.append(f"/clock stopped {self._clock_still_s:.0f} s ago")
            self.get_logger().warning(
                f"use_sim_time is true and /clock has not advanced for "
                f"{self._clock_still_s:.1f} s (at {now / NS:.3f} s): odometry paused, "
                f"{self.stepper.pending_samples} samples waiting",
                throttle_duration_sec=10.0)
        for side, name in ((0, "left"), (1, "right")):
            if ages[side] is None:
                errors.append(f"{name} input never received")
        if self.stepper.stale and all(a is not None for a in ages):
            errors.append("inputs stale: pose held")
        rates: list[Optional[float]] = [None, None]
        if window_s is not None:
            rates = [n / window_s for n in self._received_window]
        if cfg.expected_input_rate_hz > 0 and window_s is not None:
            lo = cfg.expected_input_rate_hz * (1.0 - cfg.input_rate_tolerance)
            hi = cfg.expected_input_rate_hz * (1.0 + cfg.input_rate_tolerance)
            for side, name in ((0, "left"), (1, "right")):
                r = rates[side]
                if r is not None and ages[side] is not None and not lo <= r <= hi:
                    warns.append(f"{name} input at {r:.1f} Hz, expected "
                                 f"{cfg.expected_input_rate_hz:g} Hz")
        if self._dropped_window:
            warns.append(f"{self._dropped_window} messages dropped")
        status = DiagnosticStatus(name=f"{self._fqn}: odometry",
                                  hardware_id=self._hardware_id)
        if errors:
            status.level = DiagnosticStatus.ERROR
        elif warns:
            status.level = DiagnosticStatus.WARN
        else:
            status.level = DiagnosticStatus.OK
        status.message = "; ".join(errors + warns) or "running"
        step_us = (1e6 * self._step_time_s / self._step_count_window
                   if self._step_count_window else 0.0)
        values = {
            "left_input_age_s": "never" if ages[0] is None else f"{ages[0]:.3f}",
            "right_input_age_s": "never" if ages[1] is None else f"{ages[1]:.3f}",
            "left_input_rate_hz": "n/a" if rates[0] is None else f"{rates[0]:.1f}",
            "right_input_rate_hz": "n/a" if rates[1] is None else f"{rates[1]:.1f}",
            "expected_input_rate_hz": f"{cfg.expected_input_rate_hz:g}",
            "dropped_messages": str(self._dropped),
            "dropped_in_period": str(self._dropped_window),
            "pending_samples": str(self.stepper.pending_samples),
            "model_step_time_us": f"{step_us:.2f}",
            "max_cycle_ms": f"{1e3 * self._cycle_max_window_s:.2f}",
            "model_steps": str(self.stepper.total_steps),
            "clock_jumps": str(self.jumps),
        }
        if self._adapt is not None:
            values.update(self._adapt.diagnostics(self._now_ns()))
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        self._received_window = [0, 0]
        self._dropped_window = 0
        self._step_time_s = 0.0
        self._step_count_window = 0
        self._cycle_max_window_s = 0.0
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        if self.context.ok():
            self._pub_diag.publish(msg)

"""The odometry node class (see :mod:`.node` for the entry point and the topics).

The node is the wiring of its parts: the parameters (:mod:`.params`), the inputs
(:mod:`.inputs`: the clock samples are stamped with, the track-speed input), the stepper that
holds both models (:class:`~trackdyn_odom.model.stepping.FixedRateStepper`), the outputs
(:mod:`.publishing`: odometry, covariance, /tf), the health tasks (:mod:`.health`) and the
online adaptation (:mod:`.adaptation`). Kept apart from :mod:`.node` so that the entry point
installs its signal handlers before rclpy, numpy and numba are imported.
"""
from __future__ import annotations

import time
from typing import Any, Optional, Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_srvs.srv import Trigger

from .adaptation import OnlineAdaptation
from .health import CycleStats, Diagnostics, GyroTask, HealthTask, SimClockTask, \
    SteppingTask, TrackSpeedTask, ValuesTask
from .inputs import JUMP_SPEEDUP, ImuInput, InputClock, InputStats, JointStateInput, \
    NodeInput, TrackSpeedSink, track_speed_input
from .params import StartupError, declare_all, params_files as ros_params_files, \
    refuse_unknown
from .publishing import OdometryOutputs
from .terrain import NodeTerrain, load_node_library
from ..model._numba_cache import PROBLEM as CACHE_PROBLEM, compile_notice
from ..model.covariance import STALE_TWIST_VARIANCE
from ..model.parameters import MODEL_SPEC_BY_NAME, NODE_NAME, NodeSettings, ParameterError, \
    Parameters
from ..model.stepping import NS, AdvanceResult, FixedRateStepper
from ..tools.io.paramfile import foreign_names, key_matches, merge_sections, no_entry_in_any, \
    parameter_sections, resolve, skipped_file_message

__all__ = ["OdometryNode", "StartupError", "JUMP_SPEEDUP"]


class OdometryNode(Node):
    """Publishes the dynamics-model odometry and the kinematic baseline."""

    params: Parameters           # the model's values in force (the active terrain's)
    cfg: NodeSettings            # the node's settings as given

    def __init__(self, params_files: Sequence[str] = (), **kwargs: Any) -> None:
        """``params_files``: the ``--params-file`` paths of the process's ROS arguments (those of
        ``cli_args`` are found here), read as rcl reads them to know which names came from a
        shared key and to refuse a file without an entry for this node."""
        files = list(params_files) + ros_params_files(kwargs.get("cli_args") or [])
        try:        # read (and hostile ones refused) before rcl parses cli_args' files
            sections = [(f, parameter_sections(f)) for f in files]
        except ParameterError as exc:
            raise StartupError(str(exc)) from None
        # every name given by -p or a params file becomes visible (refuse_unknown)
        kwargs.setdefault("automatically_declare_parameters_from_overrides", True)
        super().__init__(NODE_NAME, **kwargs)
        given = self._configure(sections)
        cfg = self.cfg
        self._sim = bool(self.get_parameter("use_sim_time").value)
        try:
            library = load_node_library(self.params, cfg)
        except ParameterError as exc:
            raise StartupError(f"invalid parameter {exc}") from None
        # the node's own vehicle and settings; the active terrain's soil and twist noise
        base_params = self.params
        run_cfg = cfg
        if library is not None:
            entry = library[1].entry
            self.params, run_cfg = entry.parameters(base_params), entry.settings(cfg)
        self.stepper = FixedRateStepper(self.params, cfg.rate_hz, cfg.input_timeout_s, run_cfg)
        self._load_kernels()
        self.clock = InputClock(self, self._sim, cfg.interpolate_sim_time,
                                self.stepper.input_timeout_ns)
        self._adapt: Optional[OnlineAdaptation] = None
        if cfg.adapt:
            self._adapt = OnlineAdaptation(self, self.params, cfg, self.stepper,
                                           self.clock.now_ns)
        lib, sel = library if library is not None else (None, None)
        self.terrain = NodeTerrain(self, base_params, cfg, self.stepper, lib, sel,
                                   now_ns=self.clock.now_ns)
        self.stats = InputStats(self.get_logger())
        self.inputs: list[NodeInput] = [self._track_speed_input()]
        if cfg.heading_source == "imu" or cfg.terrain_select == "auto":
            self.inputs.append(ImuInput(self, cfg, self.stepper, self.clock,
                                        self._adapt.on_gyro if self._adapt else None))
        self._gyro_used = False
        self.outputs = OdometryOutputs(self, run_cfg)
        self.cycle = CycleStats()
        self.health = Diagnostics(self, cfg, self._health_tasks())
        self._warn_unused_qos_overrides(given)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._waiting_logged = False
        self._last_timer: Optional[tuple[int, float]] = None    # (ros ns, steady s)
        self._timer = self.create_timer(1.0 / cfg.publish_hz, self._on_timer)
        # steady clock: diagnostics (and the system-clock watch) go on when sim time stops
        self.create_timer(cfg.diagnostics_period_s, self._on_steady_timer,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"stepping both models at {cfg.rate_hz:g} Hz, publishing at "
            f"{cfg.publish_hz:g} Hz; inputs: " + ", ".join(i.describe() for i in self.inputs)
            + f"; odom and odom_kinematic in {cfg.odom_frame}"
            + (f", tf {cfg.odom_frame} -> {cfg.base_frame} from the {cfg.tf_model} model"
               if cfg.publish_tf else "")
            + (f"; {self.terrain.describe()}" if library is not None else ""))
        self.terrain.accept_runtime_changes()

    # -- configuration -----------------------------------------------------------------------
    def _configure(self, sections: list[tuple[str, dict[str, dict[str, Any]]]]) -> dict[str, Any]:
        """``self.params`` and ``self.cfg`` from the declared parameters; returns the names
        given. Raises StartupError (one line) for anything the node cannot honour."""
        try:
            foreign = self._foreign_names(sections)
        except ParameterError as exc:
            raise StartupError(str(exc)) from None
        log = self.get_logger()
        try:
            given = refuse_unknown(self, foreign)
            if foreign:
                log.info(f"ignoring {len(foreign)} parameters of other nodes under shared keys "
                         f"of the params files: {', '.join(sorted(foreign)[:6])}"
                         + (", ..." if len(foreign) > 6 else ""))
            if not any(n in MODEL_SPEC_BY_NAME for n in given):
                log.warning("no vehicle or terrain parameters given: running the paper's "
                            "Table 1 vehicle (13 t on sand); pass --params-file with your "
                            "vehicle's file (config/, or one written by `trackdyn-odom "
                            "calibrate`)")
            model_values, node_values = declare_all(self)
            self.params = Parameters().replace(model_values)
            self.cfg = NodeSettings.from_values(node_values)
        except ParameterError as exc:
            raise StartupError(f"invalid parameter {exc}") from None
        return given

    def _foreign_names(self, per_file: list[tuple[str, dict[str, dict[str, Any]]]]
                       ) -> frozenset[str]:
        """Names of other nodes that shared keys of the params files give (ignored). A file
        without an entry for this node is skipped with one INFO line, as rcl skips it (a
        bringup's SetParametersFromFile hands every node of a group the same file); raises
        ParameterError when none of the files has one (the node would run on defaults)."""
        fqn = self.get_fully_qualified_name()
        without = [(f, s) for f, s in per_file if not any(key_matches(k, fqn) for k in s)]
        if without and len(without) == len(per_file):
            raise ParameterError(no_entry_in_any(without, fqn))
        for f, sections in without:
            self.get_logger().info(skipped_file_message(f, sections, fqn))
        resolved = resolve(merge_sections(s for _, s in per_file), fqn)
        return foreign_names(resolved.shared_only, ())

    def _warn_unused_qos_overrides(self, given: dict[str, Any]) -> None:
        unused = sorted(n for n in given if n.startswith("qos_overrides.")
                        and not self.has_parameter(n))
        if unused:
            self.get_logger().warning(
                f"{len(unused)} qos_overrides for no publisher or subscription of this node "
                f"(ignored): {', '.join(unused[:4])}" + (", ..." if len(unused) > 4 else ""))

    def _load_kernels(self) -> None:
        """Every kernel loaded before the first cycle, not during it; a cold cache says so."""
        if CACHE_PROBLEM:
            self.get_logger().warning(CACHE_PROBLEM[0])
        with compile_notice(self.get_logger().warning) as compiled:
            self.stepper.warm_up()
        if compiled:
            where = "not cached: a temporary directory" if CACHE_PROBLEM else \
                "cached for the next start"
            self.get_logger().info(f"model kernels compiled in {compiled[0]:.1f} s ({where})")

    def _track_speed_input(self) -> NodeInput:
        cfg, radius = self.cfg, self.params.vehicle.sprocket_radius_m
        scale = radius if (cfg.input_unit == "radps" or cfg.input == "joint_states") else 1.0
        sink = TrackSpeedSink(self.stepper, self.clock, self.stats,
                              (cfg.left_sign * scale, cfg.right_sign * scale),
                              cfg.max_track_speed_mps,
                              self._adapt.on_sample if self._adapt is not None
                              else self.terrain.on_sample)
        return track_speed_input(self, cfg, sink, self.clock, self.stats, radius,
                                 self.stepper.input_timeout_ns)

    def _health_tasks(self) -> list[HealthTask]:
        cfg, st = self.cfg, self.stepper
        tasks: list[HealthTask] = [SimClockTask(self, cfg, st)] if self._sim else []
        tasks += [TrackSpeedTask(cfg, st, self.stats), SteppingTask(st, self.cycle)]
        if st.gyro is not None:
            tasks.append(GyroTask(cfg, st))
        if self._adapt is not None:
            tasks.append(ValuesTask(self._adapt.diagnostics, self._adapt.warnings))
        terrain = self.terrain.task()
        if terrain is not None:
            tasks.append(terrain)
        return tasks

    # -- what tests and tools read -----------------------------------------------------------
    @property
    def _received(self) -> list[int]:
        return self.stats.received

    @property
    def _dropped(self) -> int:
        return self.stats.dropped

    @property
    def jumps(self) -> int:
        """Clock jumps seen."""
        return self.cycle.jumps

    @property
    def max_cycle_s(self) -> float:
        """The longest timer callback so far [s]."""
        return self.cycle.max_cycle_s

    @max_cycle_s.setter
    def max_cycle_s(self, value: float) -> None:
        self.cycle.max_cycle_s = value

    @property
    def last_published_ns(self) -> Optional[int]:
        """Stamp of the last odometry sent."""
        return self.outputs.last_published_ns

    @property
    def joint_messages(self) -> int:
        """JointState messages received."""
        return sum(i.messages for i in self.inputs if isinstance(i, JointStateInput))

    # -- stepping ----------------------------------------------------------------------------
    def _on_timer(self) -> None:
        t_start = time.perf_counter()
        now = self.clock.now_ns()
        if self.terrain.before_steps() is not None:
            entry = self.terrain.selector.entry          # type: ignore[union-attr]
            self.outputs.set_twist_noise(entry.settings(self.cfg))
        res = self._advance(now)
        self.terrain.after_steps(now)
        if res.steps:
            self.cycle.stepped(res.steps, time.perf_counter() - t_start)
        self._log_changes(now, res)
        if res.steps or res.stale_steps or res.clock_jumped_back:
            self.outputs.publish(self.stepper)
        if self._adapt is not None:
            self._adapt.step(now)     # hands over windows and switches finished fits in
        self.cycle.cycle(time.perf_counter() - t_start)

    def _advance(self, now: int) -> AdvanceResult:
        """Step both models up to ``now``, across a forward jump without time in the gap."""
        wall = time.monotonic()
        last, self._last_timer = self._last_timer, (now, wall)
        jumped_from = self.clock.take_jump()
        # on the system clock (no jump callbacks): a jump, not a burst of late timer calls
        # under load, when no sample was stamped inside the gap
        if jumped_from is None and not self._sim and last is not None and \
                now - last[0] > self.stepper.input_timeout_ns and \
                now - last[0] > JUMP_SPEEDUP * (wall - last[1]) * NS and \
                not self.stepper.has_samples_between(last[0],
                                                     now - self.stepper.input_timeout_ns):
            jumped_from = last[0]
        if jumped_from is None or jumped_from >= now:
            return self.stepper.advance_to(now)
        self.cycle.jumps += 1
        # the samples from before the jump up to its start, then no time in the gap
        before = self.stepper.advance_to(jumped_from)
        res = self.stepper.jump_forward(now)
        res.steps += before.steps
        self.get_logger().warning(
            f"clock jumped forward by {(now - jumped_from) / NS:.3f} s: "
            + ("both models reset to the origin" if self.stepper.reset_on_time_jump
               else "pose held over the gap (reset_on_time_jump false)"))
        return res

    def _log_changes(self, now: int, res: AdvanceResult) -> None:
        log, st = self.get_logger(), self.stepper
        if res.clock_jumped_back:
            self.cycle.jumps += 1
            log.warning(f"clock jumped back to {now / NS:.3f} s: "
                        + ("both models reset to the origin" if st.reset_on_time_jump
                           else "pose kept (reset_on_time_jump false)"))
        if res.became_stale:
            ages = st.input_age_s(now)
            log.warning("sprocket speeds stale (ages: "
                        + ", ".join("never" if a is None else f"{a:.2f} s" for a in ages)
                        + f" > input_timeout_s = {self.cfg.input_timeout_s:g}): "
                          "holding the pose, twist zero with variance "
                          f"{STALE_TWIST_VARIANCE:g}")
        if st.gyro is not None and res.steps and st.gyro_used != self._gyro_used:
            self._gyro_used = st.gyro_used
            if st.gyro_used:
                log.info(f"heading from the gyro ({self.cfg.imu_topic})")
            else:
                log.warning(f"no fresh good gyro reading on {self.cfg.imu_topic} (within "
                            f"imu_timeout_s = {self.cfg.imu_timeout_s:g} s): heading from the "
                            "models' own yaw rate, pose continuous")
        if res.became_fresh:
            log.info("sprocket speeds received: odometry running")
        elif st.stale and not self._waiting_logged and st.total_steps == 0:
            self._waiting_logged = True
            log.info("waiting for sprocket speeds")

    def _on_steady_timer(self) -> None:
        now = self.clock.now_ns()
        last = self._last_timer
        if not self._sim and last is not None and \
                now < last[0] - int(2 * NS / self.cfg.publish_hz):
            # the system clock was stepped back: rcl would not call the timer until the clock
            # is back where it was (rcl sees jumps of simulated time only), so restart it
            self._timer.reset()
            self._on_timer()
        self.health.update(now)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response):
        self.stepper.reset()
        for i in self.inputs:
            i.reset()
        self.get_logger().info("reset: both models back to the origin, at rest")
        response.success = True
        response.message = "both models reset to the origin, at rest"
        return response

    def destroy_node(self) -> None:
        if self._adapt is not None:
            self._adapt.close()           # the fit worker process goes with the node
        self.terrain.close()
        super().destroy_node()

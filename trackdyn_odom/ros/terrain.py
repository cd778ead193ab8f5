"""The node's terrain library: switching while driving by a parameter, a topic or by itself.

* ``terrain`` is the one parameter writable at runtime (SetParameters and
  SetParametersAtomically, i.e. ``ros2 param set /trackdyn_odom terrain grip``): a name of the
  library is accepted and both models switch at the next step boundary; an unknown name is
  refused (``successful=false``, the reason lists the library). Every other parameter is
  refused too, saying it is read-only: rclpy refuses the read-only ones itself, and this
  callback refuses the ROS-defined ones that are not (``use_sim_time``: switching the clock
  under a running node would reset its pose).
* ``terrain_select: topic``: std_msgs/String names on ``terrain_topic`` switch it; an unknown
  name is a WARN once per name and is ignored.
* ``terrain_select: auto``: :class:`~trackdyn_odom.model.terrain_auto.AutoTerrain` compares
  every terrain's model with the gyro and with the motion of the reference on
  ``reference_topic`` (nav_msgs/Odometry, as the adaptation takes it; subscribed without
  ``adapt``) over windows, and asks for a switch (the same code as the replay's). The
  reference is judged by the adaptation's checks
  (:class:`~trackdyn_odom.tools.adaptation.reference.ReferenceCheck`, once an
  ``adapt_period_s``, judged in a worker process): one judged unusable gives no evidence,
  with a WARN line and ``terrain_reference`` on /diagnostics saying why.

Which terrain is active and the switches themselves are the pure
:class:`~trackdyn_odom.model.terrains.TerrainSelector` and
:meth:`~trackdyn_odom.model.stepping.FixedRateStepper.switch_terrain`.
"""
from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Callable, Optional

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos_overriding_options import QoSOverridingOptions
from std_msgs.msg import String

from ..model.parameters import NodeSettings, ParameterError, Parameters
from ..model.stepping import NS, FixedRateStepper
from ..model.terrain_auto import AutoTerrain
from ..model.terrains import Switch, TerrainLibrary, TerrainSelector, TerrainSwitcher
from ..tools.adaptation.reference import ReferenceCheck, judge
from ..tools.io.terrainfile import load_library
from .adaptation import reference_yaw, worker_process
from .health import HealthTask, Report
from .inputs import input_qos

#: ROS-defined parameters rclpy declares writable; refused here like every other one
#: reference poses waiting for the stepping timer, at most (a flood is bounded)
MAX_QUEUED_REFERENCES = 1000
RUNTIME_REFUSED = {"use_sim_time": "use_sim_time is read-only at runtime: set it at start-up "
                   "(switching the clock under a running node would reset its pose)"}


def load_node_library(params: Parameters, cfg: NodeSettings
                      ) -> Optional[tuple[TerrainLibrary, TerrainSelector]]:
    """The library of ``cfg.terrain_files`` and its selector (None without files); raises
    ParameterError with one line for a file the library refuses."""
    if not cfg.terrain_files:
        return None
    library = load_library(cfg.terrain_files, params)
    return library, TerrainSelector(library, cfg.terrain, cfg.terrain_select)


class NodeTerrain:
    """The node's side of the terrain library: the parameter callback, the topic, the switch
    at the next step boundary, and the diagnostics."""

    def __init__(self, node: Node, params: Parameters, cfg: NodeSettings,
                 stepper: FixedRateStepper, library: Optional[TerrainLibrary],
                 selector: Optional[TerrainSelector],
                 now_ns: Optional[Callable[[], int]] = None) -> None:
        """``now_ns``: the samples' clock, which stamps the reference poses on arrival."""
        self._node = node
        self._log = node.get_logger()
        self._base_params = params
        self._base_cfg = cfg
        self._stepper = stepper
        self.library = library
        self.selector = selector
        self.auto: Optional[AutoTerrain] = None
        self._own_set = False
        self._switcher: Optional[TerrainSwitcher] = None
        self._check: Optional[ReferenceCheck] = None
        self._now_ns: Callable[[], int] = lambda: 0
        self._refs: deque = deque(maxlen=MAX_QUEUED_REFERENCES)
        self._pool: Optional[ProcessPoolExecutor] = None
        self._future: Optional[Future] = None
        self.references = 0              # reference poses taken
        self.last_reference_ns: Optional[int] = None
        if selector is not None and library is not None:
            if cfg.terrain_select == "topic":
                node.create_subscription(String, cfg.terrain_topic, self._on_topic,
                                         input_qos(cfg))
            if cfg.terrain_select == "auto":
                self.auto = AutoTerrain(library, params, cfg, selector)
                stepper.observer = self.auto.observe
                if now_ns is not None:
                    self._check = ReferenceCheck(cfg)
                    self._now_ns = now_ns
                    node.create_subscription(Odometry, cfg.reference_topic, self._on_reference,
                                             10, qos_overriding_options=QoSOverridingOptions
                                             .with_default_policies())
            self._switcher = TerrainSwitcher(selector, params, cfg, self.auto)

    def accept_runtime_changes(self) -> None:
        """From now on (after every declaration: rclpy runs this callback for those too),
        runtime parameter changes go through :meth:`_on_set_parameters`; the ``terrain``
        parameter says the active terrain."""
        self._node.add_on_set_parameters_callback(self._on_set_parameters)
        if self.selector is not None:
            self._set_own_parameter(self.selector.active)

    def describe(self) -> str:
        """For the start-up line."""
        if self.selector is None or self.library is None:
            return ""
        how = {"fixed": "the terrain parameter", "topic": f"the terrain parameter and "
               f"{self._base_cfg.terrain_topic}", "auto": "the terrain parameter, the gyro and "
               f"the reference on {self._base_cfg.reference_topic} (auto)"}[self.selector.mode]
        return (f"terrain {self.selector.active} of {len(self.library)} ("
                f"{self.library.listing()}), switched by {how}")

    # -- requests -------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Refuses every runtime change but ``terrain`` to a name of the library; nothing is
        applied unless all of them are accepted (SetParametersAtomically)."""
        if self._own_set:
            return SetParametersResult(successful=True)
        for p in params:
            if p.name in RUNTIME_REFUSED:
                return SetParametersResult(successful=False, reason=RUNTIME_REFUSED[p.name])
            if p.name != "terrain":
                return SetParametersResult(successful=False,
                                           reason=f"{p.name} is read-only (set at start-up)")
        for p in params:
            if self.selector is None:
                return SetParametersResult(successful=False, reason=(
                    "terrain: no terrain library (terrain_files is empty at start-up)"))
            if p.type_ != Parameter.Type.STRING:
                return SetParametersResult(successful=False, reason=(
                    f"terrain = {p.value!r}: expected a name of the library "
                    f"({self.selector.library.listing()})"))
            try:
                self.selector.library.get(p.value)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            assert self.selector is not None
            self.selector.request(p.value, "parameter")
        return SetParametersResult(successful=True)

    def _on_topic(self, msg: String) -> None:
        assert self.selector is not None
        verdict = self.selector.on_message(msg.data)
        if verdict == "unknown":
            self._log.warning(f"terrain {msg.data[:80]!r} on {self._base_cfg.terrain_topic} is "
                              f"not in the library ({self.selector.library.listing()}): "
                              "ignored (said once per name)")

    @property
    def on_sample(self) -> Optional[Callable[[int, int, float], None]]:
        """Where the track-speed samples go besides the stepper (the reference checks'
        window), or None."""
        return self._check.add_sample if self._check is not None else None

    def _on_reference(self, msg: Odometry) -> None:
        assert self._check is not None
        t_ns = self._now_ns()      # the samples' clock: a reference's own stamps may differ
        p = msg.pose.pose
        x, y, yaw = p.position.x, p.position.y, reference_yaw(p.orientation)
        if self._check.add_reference(t_ns, x, y, yaw):
            self._refs.append((t_ns, x, y, yaw))
            self.references += 1
            self.last_reference_ns = t_ns

    def after_steps(self, now_ns: int) -> None:
        """After the stepping timer's advance: the models' poses for the reference's windows,
        the reference poses that came since, and (once a period) the reference's checks."""
        auto = self.auto
        if auto is None:
            return
        t_ns = self._stepper.time_ns
        if t_ns is not None:
            auto.mark(t_ns)
        while self._refs:
            auto.observe_reference(*self._refs.popleft())
        check, switcher = self._check, self._switcher
        if check is None or switcher is None:
            return
        if self._future is not None:
            if not self._future.done():
                return
            future, self._future = self._future, None
            try:
                check.apply(future.result())
            except Exception as exc:         # a failed worker: the last verdict stands
                self._log.warning(f"reference check failed: {exc}")
                return
            if check.fault is not None and check.fault != auto.reference_fault:
                self._log.warning(f"the reference on {self._base_cfg.reference_topic} gives "
                                  f"the automatic terrain choice no evidence: {check.fault}")
            auto.reference_verdict(check.fault, check.lag_s)
        window = check.take_window(now_ns)
        if window is None:
            return
        if self._pool is None:
            self._pool = worker_process()
        self._future = self._pool.submit(judge, window, switcher.start_values()[0],
                                         check.rate_hz, check.settings)

    @property
    def check_ready(self) -> bool:
        """No judgement of the reference is running in the worker (or it has finished)."""
        return self._future is None or self._future.done()

    def close(self) -> None:
        """The reference checks' worker process goes with the node."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _set_own_parameter(self, name: str) -> None:
        """The ``terrain`` parameter says the active terrain (after a topic or auto switch)."""
        self._own_set = True
        try:
            self._node.set_parameters([Parameter("terrain", Parameter.Type.STRING, name)])
        finally:
            self._own_set = False

    # -- the switch, at a step boundary ---------------------------------------------------
    def before_steps(self) -> Optional[Switch]:
        """Apply a waiting switch at the stepper's current step boundary (call before
        advancing); returns it."""
        if self._switcher is None:
            return None
        done = self._switcher.apply(self._stepper)
        if done is None:
            return None
        before, switch = done
        self._log.info(f"terrain {before} -> {switch.name} ({switch.why}) at "
                       f"{switch.t_ns / NS:.3f} s: both models switched, pose carries on")
        if switch.why != "parameter":
            self._set_own_parameter(switch.name)
        return switch

    def task(self) -> Optional[HealthTask]:
        return TerrainTask(self) if self.selector is not None else None


class TerrainTask(HealthTask):
    """The active terrain and since when; with ``auto`` each terrain's evidence."""

    def __init__(self, terrain: NodeTerrain) -> None:
        self._terrain = terrain

    def run(self, report: Report) -> None:
        sel = self._terrain.selector
        assert sel is not None
        since = sel.since_ns
        report.values.update({
            "terrain": sel.active,
            "terrain_since_s": "start" if since is None else f"{since / NS:.3f}",
            "terrain_select": sel.mode,
            "terrain_switches": str(max(0, len(sel.timeline) - 1)),
            "terrain_library": sel.library.listing(),
        })
        auto = self._terrain.auto
        if auto is not None:
            report.values.update(auto.diagnostics())
            last = self._terrain.last_reference_ns
            report.values["terrain_references"] = str(self._terrain.references)
            report.values["terrain_reference_age_s"] = "never" if last is None else \
                f"{(report.now_ns - last) / NS:.1f}"

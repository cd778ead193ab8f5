"""Helpers for tests with the real rclpy and DDS: a simulated-time driver and collectors."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from trackdyn_odom.ros.node import OdometryNode


@dataclass
class Collected:
    odom: list = field(default_factory=list)
    odom_kinematic: list = field(default_factory=list)
    diagnostics: list = field(default_factory=list)


def pose_of(msg: Odometry) -> tuple[float, float, float]:
    q = msg.pose.pose.orientation
    return (msg.pose.pose.position.x, msg.pose.pose.position.y,
            2.0 * np.arctan2(q.z, q.w))


class SimHarness:
    """One OdometryNode on simulated time, and a tester node that owns /clock and the inputs.

    Every message is published and then waited for until the odometry node has seen it, so the
    node stamps inputs deterministically with the clock value published before them.
    """

    def __init__(self, context, overrides: Optional[dict] = None, name: str = "tester",
                 start_clock: bool = True, namespace: Optional[str] = None) -> None:
        # published as fast as the node takes them: stamp with the last tick (deterministic)
        overrides = {"interpolate_sim_time": False, **(overrides or {})}
        params = [Parameter("use_sim_time", value=True)]
        params += [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        self.node = OdometryNode(context=context, parameter_overrides=params,
                                 namespace=namespace)
        self.tester = Node(name, context=context, namespace=namespace)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.tester)
        self.clock_pub = self.tester.create_publisher(Clock, "/clock", 10)
        self.left = self.tester.create_publisher(Float64, "left_sprocket_speed", 10)
        self.right = self.tester.create_publisher(Float64, "right_sprocket_speed", 10)
        self.got = Collected()
        self.tester.create_subscription(Odometry, "odom", self.got.odom.append, 100)
        self.tester.create_subscription(Odometry, "odom_kinematic",
                                        self.got.odom_kinematic.append, 100)
        from diagnostic_msgs.msg import DiagnosticArray

        self.tester.create_subscription(DiagnosticArray, "/diagnostics",
                                        self.got.diagnostics.append, 10)
        self.now_ns = 0
        sprockets = self.node.cfg.input == "sprockets"
        self.wait_for(lambda: self.clock_pub.get_subscription_count() > 0 and (
            not sprockets or (self.left.get_subscription_count() > 0
                              and self.right.get_subscription_count() > 0)), what="discovery")
        if start_clock:
            self.set_clock(0)

    def spin_until(self, cond: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    wait_for = spin_until

    def set_clock(self, t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self.clock_pub.publish(msg)
        self.now_ns = int(t_ns)
        self.spin_until(lambda: self.node.get_clock().now().nanoseconds == t_ns, what="clock")
        # let the timer run for this clock value
        for _ in range(3):
            self.executor.spin_once(timeout_sec=0.0)

    def send(self, ul: Optional[float], ur: Optional[float]) -> None:
        before = list(self.node._received), self.node._dropped
        count = 0
        if ul is not None:
            self.left.publish(Float64(data=float(ul)))
            count += 1
        if ur is not None:
            self.right.publish(Float64(data=float(ur)))
            count += 1
        self.spin_until(lambda: sum(self.node._received) + self.node._dropped
                        >= sum(before[0]) + before[1] + count, what="inputs")

    def drive(self, t_s: np.ndarray, ul: np.ndarray, ur: np.ndarray, clock_hz: float,
              until_s: Optional[float] = None, realtime: bool = False,
              since_s: float = 0.0) -> None:
        """Publish samples (t_s, ul, ur) and /clock ticks at clock_hz after since_s, in time
        order; with realtime, each at its own time on the steady clock, as a bag player does."""
        end = float(t_s[-1] if until_s is None else until_s)
        ticks = np.arange(int(np.floor(since_s * clock_hz + 1e-9)) + 1,
                          int(np.floor(end * clock_hz + 1e-9)) + 1) / clock_hz
        events = [(float(t), 0, i) for i, t in enumerate(t_s)] + [(float(t), -1, 0)
                                                                    for t in ticks]
        events.sort(key=lambda e: (e[0], e[1]))      # at equal times the clock goes first
        start = time.monotonic() - (events[0][0] if events else 0.0)
        for t, kind, i in events:
            if realtime:
                while time.monotonic() - start < t:
                    self.executor.spin_once(timeout_sec=max(0.0, t - (time.monotonic() - start)))
            if kind == -1:
                self.set_clock(int(round(t * 1e9)))
            else:
                self.send(ul[i], ur[i])

    def diagnostics_values(self) -> dict[str, str]:
        """The key/values of the node's last diagnostic status."""
        return {kv.key: kv.value for kv in self.got.diagnostics[-1].status[0].values}

    def diagnostics_when(self, cond: Callable[[dict[str, str]], bool],
                         timeout_s: float = 5.0) -> dict[str, str]:
        """The key/values of the newest diagnostic status once it satisfies ``cond``:
        diagnostics run on the steady clock, so the newest one may predate what a test just
        did. Raises TimeoutError with the last values seen."""
        deadline = time.monotonic() + timeout_s
        while not (self.got.diagnostics and cond(self.diagnostics_values())):
            if time.monotonic() > deadline:
                last = self.diagnostics_values() if self.got.diagnostics else None
                raise TimeoutError(f"no diagnostic status satisfied the condition; last: {last}")
            self.executor.spin_once(timeout_sec=0.01)
        return self.diagnostics_values()

    def settle(self, timeout_s: float = 5.0) -> None:
        """Let the last odometry messages arrive: until the newest ones received carry the
        stamp the node published last (TimeoutError after ``timeout_s``)."""
        def arrived() -> bool:
            t = self.node.last_published_ns
            if t is None:
                return True
            for msgs in (self.got.odom, self.got.odom_kinematic):
                if not msgs:
                    return False
                s = msgs[-1].header.stamp
                if s.sec * 1_000_000_000 + s.nanosec != t:
                    return False
            return True
        for _ in range(2):          # a timer call during the first wait publishes once more
            self.spin_until(arrived, timeout_s, what="the node's last odometry")
            for _ in range(5):
                self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.tester.destroy_node()


def new_context(domain_id: int):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    return ctx

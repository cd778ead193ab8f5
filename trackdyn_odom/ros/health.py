"""The node's health on /diagnostics: one task per concern, merged into one status.

As diagnostic_updater's composite task: each :class:`HealthTask` adds its errors, warnings and
key/values to a :class:`Report`; :class:`Diagnostics` runs them in order on the steady clock
(so that they go on when simulated time stops) and publishes one DiagnosticStatus named after
the node — ERROR if any task has an error, else WARN if any warns, else OK.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from ..model.parameters import NodeSettings
from ..model.stepping import NS, FixedRateStepper
from .inputs import SIDES, InputStats
from .publishing import publisher_options


@dataclass
class Report:
    """What the tasks of one diagnostics period found."""

    now_ns: int
    window_s: Optional[float]           # node-clock seconds since the last period (None: first)
    errors: list[str] = field(default_factory=list)
    warns: list[str] = field(default_factory=list)
    values: dict[str, str] = field(default_factory=dict)


class HealthTask:
    """One concern of the node's health."""

    def run(self, report: Report) -> None:
        raise NotImplementedError


class SimClockTask(HealthTask):
    """On simulated time: no /clock yet, or a /clock that stopped (odometry paused)."""

    def __init__(self, node: Node, cfg: NodeSettings, stepper: FixedRateStepper) -> None:
        self._logger = node.get_logger()
        self._period_s = cfg.diagnostics_period_s
        self._stepper = stepper
        self._last: Optional[tuple[int, float]] = None     # (ros ns, steady s)
        self._still_s = 0.0
        self._no_clock_logged = False

    def run(self, report: Report) -> None:
        now, wall = report.now_ns, time.monotonic()
        if self._last is not None:
            self._still_s = self._still_s + wall - self._last[1] if now == self._last[0] else 0.0
        self._last = (now, wall)
        if now == 0:
            report.errors.append("use_sim_time is true and no /clock received")
            if not self._no_clock_logged:
                self._no_clock_logged = True
                self._logger.warning("use_sim_time is true and no /clock has been received: "
                                     "odometry waits for it")
        elif self._still_s >= self._period_s:
            report.warns.append(f"/clock stopped {self._still_s:.0f} s ago")
            self._logger.warning(
                f"use_sim_time is true and /clock has not advanced for {self._still_s:.1f} s "
                f"(at {now / NS:.3f} s): odometry paused, {self._stepper.pending_samples} "
                "samples waiting", throttle_duration_sec=10.0)


class TrackSpeedTask(HealthTask):
    """The two track-speed inputs: never received, stale, rate, dropped messages."""

    def __init__(self, cfg: NodeSettings, stepper: FixedRateStepper, stats: InputStats) -> None:
        self._expected_hz = cfg.expected_input_rate_hz
        self._tolerance = cfg.input_rate_tolerance
        self._stepper = stepper
        self._stats = stats

    def run(self, report: Report) -> None:
        st, stats = self._stepper, self._stats
        ages = st.input_age_s(report.now_ns)
        for side, name in enumerate(SIDES):
            if ages[side] is None:
                report.errors.append(f"{name} input never received")
        if st.stale and all(a is not None for a in ages):
            report.errors.append("inputs stale: pose held")
        rates: list[Optional[float]] = [None, None]
        if report.window_s is not None:
            rates = [n / report.window_s for n in stats.received_window]
            if self._expected_hz > 0:
                lo = self._expected_hz * (1.0 - self._tolerance)
                hi = self._expected_hz * (1.0 + self._tolerance)
                for side, name in enumerate(SIDES):
                    r = rates[side]
                    if r is not None and ages[side] is not None and not lo <= r <= hi:
                        report.warns.append(f"{name} input at {r:.1f} Hz, expected "
                                            f"{self._expected_hz:g} Hz")
        if stats.dropped_window:
            report.warns.append(f"{stats.dropped_window} messages dropped")
        report.values.update({
            "left_input_age_s": "never" if ages[0] is None else f"{ages[0]:.3f}",
            "right_input_age_s": "never" if ages[1] is None else f"{ages[1]:.3f}",
            "left_input_rate_hz": "n/a" if rates[0] is None else f"{rates[0]:.1f}",
            "right_input_rate_hz": "n/a" if rates[1] is None else f"{rates[1]:.1f}",
            "expected_input_rate_hz": f"{self._expected_hz:g}",
            "dropped_messages": str(stats.dropped),
            "dropped_in_period": str(stats.dropped_window),
            "pending_samples": str(st.pending_samples),
        })
        stats.new_window()


class GyroTask(HealthTask):
    """The gyro (``heading_source: imu``): never received, stale, refused readings — each a
    WARN, since the heading then comes from the models (the pose stays continuous) — and its
    bias estimate."""

    def __init__(self, cfg: NodeSettings, stepper: FixedRateStepper) -> None:
        self._topic = cfg.imu_topic
        self._timeout_s = cfg.imu_timeout_s
        self._stepper = stepper
        self._refused_before: dict[str, int] = {}
        self._implausible_before = 0
        self._max_bias_radps = cfg.imu_max_bias_radps

    def run(self, report: Report) -> None:
        st = self._stepper
        g = st.gyro
        assert g is not None
        last = g.last_ns
        age = None if last is None else max(0.0, (report.now_ns - last) / NS)
        if age is None:
            report.warns.append(f"gyro ({self._topic}) never received: heading from the models")
        elif age > self._timeout_s:
            report.warns.append(f"gyro stale ({age:.2f} s): heading from the models")
        new = {k: v - self._refused_before.get(k, 0) for k, v in g.refused.items()}
        self._refused_before = dict(g.refused)
        if any(new.values()):
            report.warns.append("gyro readings refused (" + ", ".join(
                f"{n} {k.replace('_', ' ')}" for k, n in new.items() if n) + ")")
        implausible = g.bias.implausible - self._implausible_before
        self._implausible_before = g.bias.implausible
        if implausible:
            report.warns.append(
                f"gyro reads a steady turn while the tracks stand still: not taken as its "
                f"bias (beyond imu_max_bias_radps {self._max_bias_radps:g} rad/s)")
        report.values.update({
            "heading_from": "imu" if st.gyro_used else "model",
            "imu_age_s": "never" if age is None else f"{age:.3f}",
            "imu_bias_radps": f"{g.bias.bias_radps:.5f}",
            "imu_bias_estimated": "yes" if g.bias.known else "no (no standstill yet)",
            "imu_bias_refused": str(g.bias.implausible),
            "imu_readings": str(g.accepted),
            **{f"imu_refused_{k}": str(v) for k, v in g.refused.items()},
        })


class CycleStats:
    """The stepping timer's cost: model step time and the longest cycle, per period and in
    all; clock jumps seen."""

    def __init__(self) -> None:
        self.step_time_s = 0.0
        self.steps_window = 0
        self.cycle_max_window_s = 0.0
        self.max_cycle_s = 0.0             # longest timer callback so far
        self.jumps = 0

    def stepped(self, steps: int, seconds: float) -> None:
        self.step_time_s += seconds
        self.steps_window += steps

    def cycle(self, seconds: float) -> None:
        self.cycle_max_window_s = max(self.cycle_max_window_s, seconds)
        self.max_cycle_s = max(self.max_cycle_s, seconds)


class SteppingTask(HealthTask):
    """Model step time, the longest timer cycle, steps and clock jumps."""

    def __init__(self, stepper: FixedRateStepper, cycle: CycleStats) -> None:
        self._stepper = stepper
        self._cycle = cycle

    def run(self, report: Report) -> None:
        c = self._cycle
        step_us = 1e6 * c.step_time_s / c.steps_window if c.steps_window else 0.0
        report.values.update({
            "model_step_time_us": f"{step_us:.2f}",
            "max_cycle_ms": f"{1e3 * c.cycle_max_window_s:.2f}",
            "model_steps": str(self._stepper.total_steps),
            "clock_jumps": str(c.jumps),
        })
        c.step_time_s = 0.0
        c.steps_window = 0
        c.cycle_max_window_s = 0.0


class ValuesTask(HealthTask):
    """Key/values, and WARN lines, of another part (the online adaptation's)."""

    def __init__(self, values: Callable[[int], dict[str, str]],
                 warns: Optional[Callable[[int], list[str]]] = None) -> None:
        self._values = values
        self._warns = warns

    def run(self, report: Report) -> None:
        report.values.update(self._values(report.now_ns))
        if self._warns is not None:
            report.warns.extend(self._warns(report.now_ns))


class Diagnostics:
    """Runs the tasks and publishes one status on /diagnostics."""

    def __init__(self, node: Node, cfg: NodeSettings, tasks: Sequence[HealthTask]) -> None:
        self._node = node
        self._tasks = list(tasks)
        fqn = node.get_fully_qualified_name()
        self._name = f"{fqn}: odometry"
        self._hardware_id = cfg.hardware_id or fqn
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10,
                                          **publisher_options())
        self._last_ns: Optional[int] = None

    def update(self, now_ns: int) -> None:
        window_s = None
        if self._last_ns is not None and now_ns > self._last_ns:
            window_s = (now_ns - self._last_ns) / NS
        self._last_ns = now_ns
        report = Report(now_ns, window_s)
        for task in self._tasks:
            task.run(report)
        status = DiagnosticStatus(name=self._name, hardware_id=self._hardware_id)
        status.level = (DiagnosticStatus.ERROR if report.errors else
                        DiagnosticStatus.WARN if report.warns else DiagnosticStatus.OK)
        status.message = "; ".join(report.errors + report.warns) or "running"
        status.values = [KeyValue(key=k, value=v) for k, v in report.values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        if self._node.context.ok():
            self._pub.publish(msg)

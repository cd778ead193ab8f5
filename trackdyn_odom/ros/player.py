"""A rosbag2 player and recorder on rclpy and rosbags (this machine has no ``ros2 bag``).

``play`` publishes a bag's messages as raw CDR at their log times (scaled by ``rate``) and
publishes /clock at ``clock_hz`` (40 Hz, as ``ros2 bag play --clock`` does), dropping the bag's
own /clock. ``record`` subscribes raw to topics and writes them to a new bag, log time = the
recorder's clock (use_sim_time follows the player's /clock).
"""
from __future__ import annotations

import importlib
import time
from pathlib import Path
from typing import Iterable, Optional

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..tools.bagio import NS, BagError, BagWriter, iter_raw


def msg_class(msgtype: str):
    """rclpy message class of 'pkg/msg/Name'."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def play(bag: str | Path, rate: float = 1.0, clock_hz: float = 40.0,
         topics: Optional[Iterable[str]] = None, wait_for: Optional[str] = None,
         wait_timeout_s: float = 60.0, context=None) -> dict:
    """Publish a bag in (scaled) real time; returns counts. ``wait_for``: a topic that must
    have a subscriber before playback starts."""
    if not rate > 0:
        raise BagError(f"--rate {rate!r}: must be > 0")
    messages = list(iter_raw(bag, topics))
    if not messages:
        raise BagError(f"{bag}: no messages to play")
    node = Node("trackdyn_player", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {}
    for topic, msgtype, _, _ in messages:
        if topic not in pubs and not (topic == "/clock" and clock_hz > 0):
            pubs[topic] = node.create_publisher(msg_class(msgtype), topic, qos)
    clock_pub = node.create_publisher(Clock, "/clock", qos) if clock_hz > 0 else None
    try:
        if wait_for:
            deadline = time.monotonic() + wait_timeout_s
            target = wait_for if wait_for.startswith("/") else "/" + wait_for
            while target not in pubs or pubs[target].get_subscription_count() == 0:
                if time.monotonic() > deadline:
                    raise BagError(f"nobody subscribed to {target} within {wait_timeout_s:g} s")
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.5)             # let discovery of the other topics settle
        t0 = messages[0][2]
        tick = int(NS / clock_hz) if clock_hz > 0 else 0
        next_clock = t0
        start = time.monotonic()
        sent = 0
        for topic, _, t_ns, raw in messages:
            if clock_pub is not None:
                while next_clock <= t_ns:
                    _wait_until(start + (next_clock - t0) / NS / rate)
                    msg = Clock()
                    msg.clock.sec, msg.clock.nanosec = divmod(next_clock, NS)
                    clock_pub.publish(msg)
                    next_clock += tick
            if topic in pubs:
                _wait_until(start + (t_ns - t0) / NS / rate)
                pubs[topic].publish(raw)
                sent += 1
        if clock_pub is not None:                 # one last tick past the end
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(next_clock, NS)
            clock_pub.publish(msg)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        return {"messages": sent, "duration_s": (messages[-1][2] - t0) / NS,
                "wall_s": time.monotonic() - start}
    finally:
        executor.shutdown()
        node.destroy_node()


def _wait_until(t: float) -> None:
    delay = t - time.monotonic()
    if delay > 0:
        time.sleep(delay)


class Recorder:
    """Records topics (raw) to a new bag until :meth:`close`."""

    def __init__(self, bag: str | Path, topics: dict[str, str], storage: str = "mcap",
                 use_sim_time: bool = True, context=None) -> None:
        self.writer = BagWriter(bag, storage)
        self.node = Node("trackdyn_recorder", context=context,
                         parameter_overrides=[Parameter("use_sim_time", value=use_sim_time)])
        self.count = 0
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        for topic, msgtype in topics.items():
            self.writer.connection(topic if topic.startswith("/") else "/" + topic, msgtype)
            self.node.create_subscription(
                msg_class(msgtype), topic,
                lambda raw, t=topic, m=msgtype: self._on(t, m, raw), qos, raw=True)

    def _on(self, topic: str, msgtype: str, raw: bytes) -> None:
        t = self.node.get_clock().now().nanoseconds
        self.writer.write_raw(topic if topic.startswith("/") else "/" + topic, msgtype, t, raw)
        self.count += 1

    def close(self) -> None:
        self.node.destroy_node()
        self.writer.close()


def record(bag: str | Path, topics: dict[str, str], duration_s: Optional[float] = None,
           storage: str = "mcap", use_sim_time: bool = True) -> int:
    """Record until ``duration_s`` (wall) or Ctrl-C / SIGTERM; returns the message count."""
    from rclpy.executors import ExternalShutdownException

    rec = Recorder(bag, topics, storage, use_sim_time)
    executor = SingleThreadedExecutor()
    executor.add_node(rec.node)
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while rclpy.ok() and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        rec.close()
    return rec.count

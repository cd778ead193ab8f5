"""A rosbag2 player and recorder on rclpy and rosbags (this machine has no ``ros2 bag``).

``play`` publishes a bag's messages as raw CDR at their log times (scaled by ``rate``) and
publishes /clock at ``clock_hz`` (40 Hz, as ``ros2 bag play --clock`` does), dropping the bag's
own /clock. ``record`` subscribes raw to topics and writes them to a new bag, log time = the
recorder's clock (use_sim_time follows the player's /clock).

Hostile bags and signals:

* the bag is streamed (constant memory whatever its size); rates are bounded
  (:data:`MAX_RATE`, :data:`MAX_CLOCK_HZ`); a requested topic the bag does not have is an error;
* a payload that does not decode as its type is skipped and counted, a topic whose type this
  ROS installation does not know is skipped with a warning;
* a gap in the bag is waited out in real time, as ``ros2 bag play`` does, unless ``max_gap_s``
  shortens it (the clock then jumps forward over the rest of the gap);
* SIGINT and SIGTERM stop playback or recording between two messages: the recorder finishes
  its bag (it appears at its path only complete, :class:`~trackdyn_odom.tools.io.bagio.BagWriter`)
  and both exit with status 0.
"""
from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path
from typing import Callable, Iterable, Optional

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ...tools.io.bagio import NS, BagError, BagWriter, _norm, _open_reader, messages, typestore

#: fastest playback speed (x real time)
MAX_RATE = 1000.0
#: fastest /clock [Hz of bag time] (ros2 bag play's default is 40; one tick per ms at most)
MAX_CLOCK_HZ = 1000.0
#: a gap in the bag longer than this [s of bag time] is announced on stderr
GAP_NOTICE_S = 60.0


def msg_class(msgtype: str):
    """rclpy message class of 'pkg/msg/Name'; raises BagError for a type this installation
    does not have."""
    parts = msgtype.split("/")
    try:
        if len(parts) != 3 or not all(p.isidentifier() for p in parts):
            raise ValueError(msgtype)
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError, ValueError):
        raise BagError(f"unknown message type {msgtype!r} (not installed here; expected "
                       "pkg/msg/Name)") from None


def _never() -> bool:
    return False


def play(bag: str | Path, rate: float = 1.0, clock_hz: float = 40.0,
         topics: Optional[Iterable[str]] = None, wait_for: Optional[str] = None,
         wait_timeout_s: float = 60.0, context=None, max_gap_s: Optional[float] = None,
         stop: Callable[[], bool] = _never) -> dict:
    """Publish a bag in (scaled) real time; returns counts (``messages`` published,
    ``skipped`` undecodable payloads, ``skipped_topics``, ``interrupted``). ``wait_for``: a
    topic that must have a subscriber before playback starts; ``stop``: polled between
    messages (a signal flag). Raises BagError with one line."""
    if not 0.0 < rate <= MAX_RATE:
        raise BagError(f"--rate {rate:g}: must be > 0 and <= {MAX_RATE:g}")
    if not (clock_hz == 0.0 or 1.0 <= clock_hz <= MAX_CLOCK_HZ):
        raise BagError(f"--clock-hz {clock_hz:g}: must be 0 (no /clock) or between 1 and "
                       f"{MAX_CLOCK_HZ:g}")
    if max_gap_s is not None and not 0.0 < max_gap_s <= 1e6:
        raise BagError(f"--max-gap {max_gap_s:g}: must be > 0 s")
    path = Path(bag)
    reader = _open_reader(path)
    try:
        return _play(reader, path, rate, clock_hz, topics, wait_for, wait_timeout_s, context,
                     max_gap_s, stop)
    finally:
        try:
            reader.close()
        except Exception:
            pass


def _play(reader, path, rate, clock_hz, topics, wait_for, wait_timeout_s, context, max_gap_s,
          stop) -> dict:
    available = {c.topic: c.msgtype for c in reader.connections}
    if topics is not None:
        wanted = {_norm(t) for t in topics}
        missing = sorted(wanted - set(available))
        if missing:
            raise BagError(f"{path}: no topic {', '.join(missing)} in the bag (topics: "
                           f"{', '.join(sorted(available)) or 'none'})")
    else:
        wanted = set(available)
    if clock_hz > 0:
        wanted.discard("/clock")                 # replaced by our own /clock
    ts = typestore()
    classes, skipped_topics = {}, []
    for topic in sorted(wanted):
        try:
            classes[topic] = msg_class(available[topic])
        except BagError:
            skipped_topics.append(topic)
            print(f"play: warning: {topic}: type {available[topic]} is not installed here; "
                  "skipped", file=sys.stderr)
    conns = [c for c in reader.connections if c.topic in classes]
    if not conns and clock_hz == 0:
        raise BagError(f"{path}: no messages to play")
    node = Node("trackdyn_player", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in classes.items()}
    clock_pub = node.create_publisher(Clock, "/clock", qos) if clock_hz > 0 else None
    sent = skipped = 0
    interrupted = False
    start = time.monotonic()
    first_ns: Optional[int] = None
    last_ns = 0
    try:
        if wait_for:
            target = _norm(wait_for)
            if target not in pubs:
                raise BagError(f"--wait-for {wait_for}: not a topic this playback publishes")
            deadline = time.monotonic() + wait_timeout_s
            while pubs[target].get_subscription_count() == 0:
                if stop():
                    return _counts(0, 0, skipped_topics, 0.0, start, True)
                if time.monotonic() > deadline:
                    raise BagError(f"nobody subscribed to {target} within {wait_timeout_s:g} s")
                executor.spin_once(timeout_sec=0.05)
            time.sleep(0.5)             # let discovery of the other topics settle
        tick = int(NS / clock_hz) if clock_hz > 0 else 0
        start = time.monotonic()
        shift = 0            # bag time skipped by max_gap_s so far [ns]
        next_clock = 0
        for conn, t_ns, raw in messages(reader, path, conns) if conns else ():
            if first_ns is None:
                first_ns = next_clock = t_ns
            gap_s = (t_ns - last_ns) / NS if last_ns else 0.0
            if max_gap_s is not None and gap_s > max_gap_s:
                shift += (t_ns - last_ns) - int(max_gap_s * NS)    # the clock jumps over it
                next_clock = t_ns
            elif gap_s > GAP_NOTICE_S:
                print(f"play: a gap of {gap_s:g} s in the bag: waiting {gap_s / rate:g} s "
                      "(--max-gap shortens gaps)", file=sys.stderr)
            last_ns = t_ns
            while clock_pub is not None and next_clock <= t_ns and not interrupted:
                interrupted = not _wait_until(start + (next_clock - first_ns - shift) / NS
                                              / rate, stop)
                if not interrupted:
                    clock_pub.publish(_clock(next_clock))
                    next_clock += tick
            if interrupted or not _wait_until(start + (t_ns - first_ns - shift) / NS / rate,
                                              stop):
                interrupted = True
                break
            if _decodes(ts, raw, conn.msgtype):
                pubs[conn.topic].publish(bytes(raw))
                sent += 1
            else:
                skipped += 1
        if clock_pub is not None and first_ns is not None and not interrupted:
            clock_pub.publish(_clock(next_clock))        # one last tick past the end
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        return _counts(sent, skipped, skipped_topics,
                       (last_ns - (first_ns or last_ns)) / NS, start, interrupted)
    finally:
        executor.shutdown()
        node.destroy_node()


def _counts(sent: int, skipped: int, skipped_topics: list, duration_s: float, start: float,
            interrupted: bool) -> dict:
    return {"messages": sent, "skipped": skipped, "skipped_topics": skipped_topics,
            "duration_s": duration_s, "wall_s": time.monotonic() - start,
            "interrupted": interrupted}


def _clock(t_ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), NS)
    return msg


def _decodes(ts, raw, msgtype: str) -> bool:
    """Whether a payload decodes as its type (types rosbags does not know pass unchecked)."""
    if msgtype not in ts.types:
        return True
    try:
        ts.deserialize_cdr(raw, msgtype)
        return True
    except Exception:        # rosbags raises several types for garbage
        return False


def _wait_until(t: float, stop: Callable[[], bool]) -> bool:
    """Sleep until monotonic time ``t`` in short slices; False as soon as ``stop()``."""
    while True:
        if stop():
            return False
        delay = t - time.monotonic()
        if delay <= 0:
            return True
        time.sleep(min(delay, 0.05))


class Recorder:
    """Records topics (raw) to a new bag until :meth:`close`. Every type is resolved before
    the bag is created, so an unknown one leaves nothing behind."""

    def __init__(self, bag: str | Path, topics: dict[str, str], storage: str = "mcap",
                 use_sim_time: bool = True, context=None) -> None:
        ts = typestore()
        classes = {}
        for topic, msgtype in topics.items():
            if msgtype not in ts.types:
                raise BagError(f"{topic}: unknown message type {msgtype!r} (expected e.g. "
                               "nav_msgs/msg/Odometry)")
            classes[_norm(topic)] = (msg_class(msgtype), msgtype)
        self.writer = BagWriter(bag, storage)
        try:
            self.node = Node("trackdyn_recorder", context=context,
                             parameter_overrides=[Parameter("use_sim_time",
                                                            value=use_sim_time)])
            self.count = 0
            qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
            for topic, (cls, msgtype) in classes.items():
                self.writer.connection(topic, msgtype)
                self.node.create_subscription(cls, topic, self._callback(topic, msgtype), qos,
                                              raw=True)
        except BaseException:
            self.writer.abort()
            raise

    def _callback(self, topic: str, msgtype: str) -> Callable[[bytes], None]:
        return lambda raw: self._on(topic, msgtype, raw)

    def _on(self, topic: str, msgtype: str, raw: bytes) -> None:
        t = self.node.get_clock().now().nanoseconds
        self.writer.write_raw(topic, msgtype, t, raw)
        self.count += 1

    def close(self) -> None:
        """Stop recording and finish the bag (it then appears at its path)."""
        self.node.destroy_node()
        self.writer.close()

    def abort(self) -> None:
        """Stop recording and drop the bag."""
        self.node.destroy_node()
        self.writer.abort()


#: longest --duration of record [s]
MAX_RECORD_S = 1.0e7


def record(bag: str | Path, topics: dict[str, str], duration_s: Optional[float] = None,
           storage: str = "mcap", use_sim_time: bool = True,
           stop: Callable[[], bool] = _never) -> int:
    """Record until ``duration_s`` (wall), ``stop()`` (a signal flag), or rclpy shutting down;
    the bag is finished in every case. Returns the message count."""
    from rclpy.executors import ExternalShutdownException

    if duration_s is not None and not 0.0 < duration_s <= MAX_RECORD_S:
        raise BagError(f"--duration {duration_s:g}: must be > 0 and <= {MAX_RECORD_S:g} s")
    rec = Recorder(bag, topics, storage, use_sim_time)
    executor = SingleThreadedExecutor()
    executor.add_node(rec.node)
    end = None if duration_s is None else time.monotonic() + duration_s
    try:
        while rclpy.ok() and not stop() and (end is None or time.monotonic() < end):
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BaseException:
        executor.shutdown()
        rec.abort()
        raise
    executor.shutdown()
    rec.close()
    return rec.count

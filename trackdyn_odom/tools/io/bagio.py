"""rosbag2 I/O with rosbags (Jazzy typestore): scenario bags out, sprocket speeds and truth in.

No ROS runtime is needed here; :mod:`trackdyn_odom.ros.tools.player` publishes bags with rclpy.
"""
from __future__ import annotations

import math
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from ...model.gyro import yaw_rate_of

NS = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be used: missing, corrupt, truncated, empty, or without the topics."""


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


_TS = None


def _ts():
    global _TS
    if _TS is None:
        _TS = typestore()
    return _TS


def _time(t_ns: int):
    T = _ts().types["builtin_interfaces/msg/Time"]
    sec, nanosec = divmod(int(t_ns), NS)
    return T(sec=sec, nanosec=nanosec)


class BagWriter:
    """Write messages to a new rosbag2 bag (``storage`` 'mcap' or 'sqlite3'), atomically: the
    bag is written to a hidden directory beside ``path`` and moved there by :meth:`close`;
    :meth:`abort` (or leaving a ``with`` block by an exception) removes it, so a failure leaves
    no partial bag and a rerun works. Raises BagError with one line."""

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        from .files import new_bag_dir

        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
        if plugin is None:
            raise BagError(f"--storage {storage!r}: must be mcap or sqlite3")
        self.path = Path(path)
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f"{self.path} exists already (rosbag2 writes a new directory)")
        try:
            self._holder, inner = new_bag_dir(self.path)
        except OSError as exc:
            raise BagError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        try:
            self._writer = Writer(inner, version=9, storage_plugin=plugin)
            self._writer.open()
        except Exception as exc:
            self.abort()
            raise BagError(f"cannot write {self.path}: {_one_line(exc)}") from None
        self._inner = inner
        self._connections: dict[str, object] = {}
        self._closed = False

    def connection(self, topic: str, msgtype: str):
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype,
                                                                   typestore=_ts())
        return self._connections[topic]

    def write(self, topic: str, msgtype: str, t_ns: int, msg) -> None:
        self.write_raw(topic, msgtype, t_ns, bytes(_ts().serialize_cdr(msg, msgtype)))

    def write_raw(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        try:
            self._writer.write(self.connection(topic, msgtype), int(t_ns), data)
        except OSError as exc:           # full disk, file-size limit: one line, no partial bag
            self.abort()
            raise BagError(f"cannot write {self.path}: {exc.strerror or exc}") from None

    def close(self) -> None:
        """Finish the bag and move it to its path (once; later calls do nothing)."""
        from .files import commit_bag_dir

        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
            commit_bag_dir(self._holder, self._inner, self.path)
        except Exception as exc:
            self.abort()
            raise BagError(f"cannot write {self.path}: {_one_line(exc)}") from None

    def abort(self) -> None:
        """Drop the unfinished bag (nothing is left at its path)."""
        from .files import discard_bag_dir

        self._closed = True
        writer = getattr(self, "_writer", None)
        if writer is not None:
            try:
                writer.close()
            except Exception:
                pass
        discard_bag_dir(self._holder)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def float64(value: float):
    return _ts().types["std_msgs/msg/Float64"](data=float(value))


def clock(t_ns: int):
    return _ts().types["rosgraph_msgs/msg/Clock"](clock=_time(t_ns))


def odometry(t_ns: int, x: float, y: float, theta: float, vx: float, vy: float, omega: float,
             frame_id: str = "odom", child_frame_id: str = "base_link"):
    t = _ts().types
    header = t["std_msgs/msg/Header"](stamp=_time(t_ns), frame_id=frame_id)
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2),
                                                      w=math.cos(theta / 2)))
    twist = t["geometry_msgs/msg/Twist"](
        linear=t["geometry_msgs/msg/Vector3"](x=float(vx), y=float(vy), z=0.0),
        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=float(omega)))
    cov = np.zeros(36)
    cov[::7] = 1e-4
    return t["nav_msgs/msg/Odometry"](
        header=header, child_frame_id=child_frame_id,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov.copy()))


# -- reading ----------------------------------------------------------------------------------

@dataclass
class Samples:
    """Track-speed samples of one side: receive (log) times [ns] and speeds [m/s]."""

    t_ns: np.ndarray
    u_mps: np.ndarray

    def held(self, at_ns: np.ndarray, timeout_ns: Optional[int] = None) -> np.ndarray:
        """Zero-order hold: the newest speed [m/s] at or before each of ``at_ns`` [ns] (n,).

        Without ``timeout_ns`` a time before the first sample gets the first speed; with it,
        NaN where no sample is fresh (none yet, or the newest older than ``timeout_ns``): the
        node's rule for the speeds the gyro's bias is learned against. No samples: NaN."""
        if self.u_mps.size == 0:
            return np.full(np.shape(at_ns), np.nan)
        i = np.searchsorted(self.t_ns, at_ns, side="right") - 1
        ic = np.clip(i, 0, self.u_mps.size - 1)
        if timeout_ns is None:
            return self.u_mps[ic]
        fresh = (i >= 0) & (at_ns - self.t_ns[ic] <= timeout_ns)
        return np.where(fresh, self.u_mps[ic], np.nan)


@dataclass
class Truth:
    """Ground-truth poses [m, rad] at their log times [ns]; yaw rate [rad/s] if the bag has it."""

    t_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    omega_radps: Optional[np.ndarray]
    #: poses dropped by :func:`drop_jumps` (teleports), and the first one's (t_ns, x_m, y_m)
    dropped_jumps: int = 0
    first_jump: Optional[tuple[int, float, float]] = None
    #: truth times (header stamps) earlier than the one logged before them, while the log
    #: time ran forwards: the track was sorted by them (a stamp on another or a wrong clock
    #: makes it another trajectory); 0 with log times
    stamps_backwards: int = 0

    def yaw_rate_radps(self) -> np.ndarray:
        """The recorded yaw rate, or the derivative of the unwrapped heading without one."""
        if self.omega_radps is not None:
            return self.omega_radps
        # relative times: epoch nanoseconds (~1.7e18) do not fit a float64
        return np.gradient(np.unwrap(self.yaw_rad), (self.t_ns - self.t_ns[0]) / NS)


@dataclass
class BagData:
    path: Path
    left: Samples
    right: Samples
    truth: Optional[Truth]
    topics: dict[str, str]
    start_ns: int
    end_ns: int
    skipped_messages: int = 0      # payloads that could not be decoded (skipped)
    #: the gyro's yaw rate [rad/s] about the vehicle's z axis as logged (sensor_msgs/Imu
    #: angular velocity about ``imu_yaw_axis``, finite samples only, not bias-corrected) at
    #: its log times, if the bag has the IMU topic
    gyro: Optional[Samples] = None

    def merged_samples(self, max_speed_mps: float = math.inf):
        """Both tracks' samples in time order (left first at equal times), without the ones
        the node drops (not finite, or faster than ``max_speed_mps``): (t_ns, side, u_mps)."""
        t = np.concatenate([self.left.t_ns, self.right.t_ns])
        side = np.concatenate([np.zeros(self.left.t_ns.size, np.int64),
                               np.ones(self.right.t_ns.size, np.int64)])
        u = np.concatenate([self.left.u_mps, self.right.u_mps])
        order = np.argsort(t, kind="stable")
        t, side, u = t[order], side[order], u[order]
        keep = np.isfinite(u) & (np.abs(u) <= max_speed_mps)
        return t[keep], side[keep], u[keep]

    def usable_samples(self, max_speed_mps: float = math.inf):
        """:meth:`merged_samples`, refusing a side without one usable sample (a side that is
        all NaN would otherwise run as 0 m/s): raises BagError with one line. Returns
        (t_ns, side, u_mps, dropped) with the count of samples the node would drop."""
        t, side, u = self.merged_samples(max_speed_mps)
        for s, name, samples in ((0, "left", self.left), (1, "right", self.right)):
            if not np.any(side == s):
                raise BagError(f"{self.path}: no usable {name} sprocket speed: all "
                               f"{samples.u_mps.size} samples are NaN, infinite or faster "
                               f"than {max_speed_mps:g} m/s (max_track_speed_mps)")
        return t, side, u, self.left.u_mps.size + self.right.u_mps.size - t.size


def _open_reader(path: Path):
    from rosbags.rosbag2 import Reader

    from .paramfile import YamlRefused, read_yaml_file

    if not path.exists():
        raise BagError(f"{path}: no such bag")
    meta = path / "metadata.yaml"
    if path.is_dir() and meta.is_file():
        # rosbags parses it without limits: an alias bomb or a huge file would cost minutes
        try:
            read_yaml_file(meta, "bag's metadata.yaml")
        except YamlRefused as exc:
            raise BagError(f"{meta}: {exc}") from None
        except OSError as exc:
            raise BagError(f"{meta}: cannot read it ({exc.strerror})") from None
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:   # rosbags raises several types for broken bags
        raise BagError(f"{path}: not a readable rosbag2 bag ({_one_line(exc)})") from None
    return reader


def messages(reader, path: Path, connections):
    """``reader.messages(connections=...)`` with any failure of the storage plugin (a corrupt
    or truncated file: rosbags raises OverflowError, struct.error, ValueError, ...) as one
    BagError line; every reader of bag messages here (replay, calibrate, play) goes through
    it. Exceptions of the caller's loop body are not touched."""
    it = iter(reader.messages(connections=connections))
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:
            raise BagError(f"{path}: cannot read the bag ({_one_line(exc)}); it may be corrupt "
                           "or truncated") from None
        yield item


def _one_line(exc: BaseException, limit: int = 200) -> str:
    """The first line of an exception's message, at most ``limit`` characters."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc).strip().splitlines()
    line = text[0] if text else type(exc).__name__
    return line if len(line) <= limit else line[:limit] + "..."


def quaternion_yaw(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Yaw [rad] of quaternions ``q`` (k, 4) as (x, y, z, w), normalised first (a recorder
    that does not normalise them skewed the heading), and a mask of the zero ones (no
    orientation at all: their yaw is NaN, never silently 0)."""
    scale = np.max(np.abs(q), axis=1)                 # against overflow of the squares
    zero = ~(scale > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = q / np.where(zero, 1.0, scale)[:, None]
        u = u / np.linalg.norm(u, axis=1)[:, None]
    x, y, z, w = u.T
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.where(zero, np.nan, yaw), zero


#: slack of the teleport rule [m] (position noise of the reference between two samples)
JUMP_SLACK_M = 0.5


def teleport(dt_s: float, distance_m: float, max_speed_mps: float) -> bool:
    """The one rule for a reference pose that cannot be true: not later than the last
    accepted pose, or farther from it than the vehicle can drive in the time (at
    ``max_speed_mps``, the node's max_track_speed_mps, plus :data:`JUMP_SLACK_M`). Used by
    the bag reader (:func:`drop_jumps`) and by online adaptation's reference window."""
    return not dt_s > 0 or distance_m > max_speed_mps * dt_s + JUMP_SLACK_M


def drop_jumps(t_ns: np.ndarray, x_m: np.ndarray, y_m: np.ndarray,
               max_speed_mps: float) -> np.ndarray:
    """Mask of the poses to keep: each compared with the last kept one by :func:`teleport`,
    starting from the first pose whose next step is plausible (so a first pose that is the
    outlier does not drop all the others). Linear; vectorised when nothing jumps."""
    n = t_ns.size
    dt_s = np.diff(t_ns) / NS
    step_m = np.hypot(np.diff(x_m), np.diff(y_m))
    bad = ~(dt_s > 0) | (step_m > max_speed_mps * dt_s + JUMP_SLACK_M)
    keep = np.ones(n, dtype=bool)
    if not bad.any():
        return keep
    good = np.flatnonzero(~bad)
    bad_steps = np.flatnonzero(bad)
    start = int(good[0]) if good.size else 0
    keep[:start] = False
    last, i = start, start + 1
    while i < n:
        if last == i - 1:
            # from a kept pose, plausible consecutive steps keep theirs: on to the next bad one
            at = int(np.searchsorted(bad_steps, i - 1))
            k = int(bad_steps[at]) if at < bad_steps.size else n - 1
            if k > i - 1:
                last, i = k, k + 1
                continue
        if teleport((int(t_ns[i]) - int(t_ns[last])) / NS,
                    math.hypot(x_m[i] - x_m[last], y_m[i] - y_m[last]), max_speed_mps):
            keep[i] = False
        else:
            last = i
        i += 1
    return keep


def _norm(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def read_bag(path: str | Path, input_topics: tuple[str, str] = ("left_sprocket_speed",
                                                                 "right_sprocket_speed"),
             truth_topic: Optional[str] = "/ground_truth/odom", joints: tuple[str, str] = (
                 "left_sprocket_joint", "right_sprocket_joint"),
             sprocket_radius_m: float = 1.0, input_unit: str = "mps",
             progress: bool = False, truth_stamp: str = "header",
             max_speed_mps: Optional[float] = None, imu_topic: Optional[str] = "/imu/data",
             imu_yaw_axis: str = "z") -> BagData:
    """Read the sprocket speeds (Float64 topics, or one JointState topic for both sides) and the
    ground truth (nav_msgs/Odometry or geometry_msgs/PoseStamped) of a bag.

    Float64 values are scaled by ``sprocket_radius_m`` when ``input_unit`` is 'radps';
    JointState velocities are rad/s and always scaled. ``truth_stamp`` 'header' times a truth
    message by its ``header.stamp`` when that is set (the time the pose refers to), 'log' by its
    log time. Truth poses that jump faster than ``max_speed_mps`` (default: the node's
    max_track_speed_mps) are dropped and counted (:func:`drop_jumps`). ``imu_topic``
    (sensor_msgs/Imu) is read where the bag has it: the angular velocity about its
    ``imu_yaw_axis`` (:attr:`BagData.gyro`, log times, like the speeds). Raises BagError with
    one line.
    """
    if max_speed_mps is None:
        from ...model.parameters import NODE_SPEC_BY_NAME

        max_speed_mps = float(NODE_SPEC_BY_NAME["max_track_speed_mps"].default)
    if truth_stamp not in ("header", "log"):
        raise BagError(f"--truth-stamp {truth_stamp!r}: must be header or log")
    path = Path(path)
    reader = _open_reader(path)
    try:
        return _read(reader, path, input_topics, truth_topic, joints, sprocket_radius_m,
                     input_unit, progress, truth_stamp == "header", max_speed_mps, imu_topic,
                     imu_yaw_axis)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f"{path}: cannot read the bag ({_one_line(exc)}); it may be corrupt or "
                       "truncated") from None
    finally:
        try:
            reader.close()
        except Exception:
            pass


def _read(reader, path, input_topics, truth_topic, joints, radius, input_unit, progress,
          header_stamps=True, max_speed_mps=30.0, imu_topic=None, imu_yaw_axis="z"):
    topics = {c.topic: c.msgtype for c in reader.connections}
    if not topics or reader.message_count == 0:
        raise BagError(f"{path}: the bag is empty")
    lt, rt = (_norm(t) for t in input_topics)
    if not (lt == rt and topics.get(lt) == "sensor_msgs/msg/JointState"):
        for topic, want in ((lt, "left"), (rt, "right")):
            if topic not in topics:
                raise BagError(f"{path}: no {want} input topic {topic} (topics: "
                               f"{', '.join(sorted(topics))})")
            if topics[topic] not in ("std_msgs/msg/Float64", "sensor_msgs/msg/JointState"):
                raise BagError(f"{path}: {topic} is {topics[topic]}, expected "
                               "std_msgs/msg/Float64 or sensor_msgs/msg/JointState")
    tt = _norm(truth_topic) if truth_topic else None
    if tt is not None and tt not in topics:
        tt = None
    if tt is not None and topics[tt] not in ("nav_msgs/msg/Odometry",
                                             "geometry_msgs/msg/PoseStamped"):
        raise BagError(f"{path}: truth topic {tt} is {topics[tt]}, expected "
                       "nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped")
    it = _norm(imu_topic) if imu_topic else None
    if it is not None and topics.get(it) != "sensor_msgs/msg/Imu":
        it = None                   # no gyro in this bag (or not an Imu): read without it
    wanted = {lt, rt} | ({tt} if tt else set()) | ({it} if it else set())
    conns = [c for c in reader.connections if c.topic in wanted]
    scale = radius if input_unit == "radps" else 1.0
    side_t: list[list[int]] = [[], []]
    side_u: list[list[float]] = [[], []]
    truth_rows: list[tuple] = []
    ts = _ts()
    total = sum(c.msgcount for c in conns) or 1
    done = 0
    show = progress and sys.stderr.isatty()
    unpack = struct.Struct("<d").unpack_from
    truth_t: list[int] = []     # kept apart: epoch stamps (~1.7e18 ns) do not fit a float64
    skipped = 0
    gyro_t: list[int] = []
    gyro_w: list[float] = []
    for conn, t_ns, raw in messages(reader, path, conns):
        done += 1
        if show and done % 5000 == 0:
            print(f"\rreading {path.name}: {100 * done / total:5.1f} %", end="", file=sys.stderr)
        if conn.topic == it:
            try:
                av = ts.deserialize_cdr(raw, conn.msgtype).angular_velocity
                w = yaw_rate_of(float(av.x), float(av.y), float(av.z), imu_yaw_axis)
            except Exception:
                skipped += 1
                continue
            if math.isfinite(w):
                gyro_t.append(t_ns)
                gyro_w.append(w)
            continue
        try:
            _decode(conn, t_ns, raw, tt, lt, joints, scale, radius, header_stamps, ts, unpack,
                    side_t, side_u, truth_rows, truth_t)
        except Exception:        # a garbage payload: skipped and counted, not fatal
            skipped += 1
    if show:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    for side, name in ((0, "left"), (1, "right")):
        if not side_t[side]:
            raise BagError(f"{path}: no {name} sprocket speeds in the bag"
                           + (f" ({skipped} messages could not be decoded)" if skipped else ""))
    truth = _truth(path, tt, truth_t, truth_rows, max_speed_mps) if truth_rows else None
    left = Samples(np.array(side_t[0], dtype=np.int64), np.array(side_u[0]))
    right = Samples(np.array(side_t[1], dtype=np.int64), np.array(side_u[1]))
    gyro = Samples(np.array(gyro_t, dtype=np.int64), np.array(gyro_w)) if gyro_t else None
    if truth is not None:
        _check_overlap(path, tt, truth, left, right, header_stamps)
    return BagData(path, left, right, truth, topics, int(reader.start_time),
                   int(reader.end_time), skipped, gyro)


#: truth coordinates beyond this are refused as absurd (UTM northings are ~1e7 m)
MAX_TRUTH_COORDINATE_M = 1.0e9


#: fastest truth yaw rate believed [rad/s]: no ground vehicle turns at 16 revolutions a
#: second; beyond, a recorder wrote garbage (1e300 rad/s made calibrate write an infinite
#: covariance, 1e308 a scipy traceback)
MAX_TRUTH_YAW_RATE_RADPS = 100.0


def _truth(path: Path, topic: str, truth_t: list[int], truth_rows: list[tuple],
           max_speed_mps: float = 30.0) -> Truth:
    """The truth track in time order, validated where it is read (one place for replay,
    calibrate, evaluate and demo): refuses non-finite or absurd poses and yaw rates and zero
    quaternions (never filled in), normalises quaternions, drops samples whose time repeats
    the previous one (their rates would divide by zero) and poses that jump (teleports,
    :func:`drop_jumps`), and needs two distinct times. Times that run backwards in log order
    are counted (:attr:`Truth.stamps_backwards`) and sorted."""
    tt_ns = np.array(truth_t, dtype=np.int64)
    backwards = int(np.count_nonzero(np.diff(tt_ns) < 0))
    order = np.argsort(tt_ns, kind="stable")      # header stamps need not be in log order
    a = np.array(truth_rows, dtype=float)[order]  # x, y, qx, qy, qz, qw, omega
    tt_ns = tt_ns[order]
    bad = ~np.all(np.isfinite(a[:, :6]), axis=1) | \
        (np.abs(a[:, :2]) > MAX_TRUTH_COORDINATE_M).any(axis=1)
    fix = "fix them, or use --truth-topic none to run without truth"
    if bad.any():
        first = int(np.argmax(bad))
        raise BagError(f"{path}: {int(bad.sum())} of {bad.size} truth poses on {topic} are not "
                       f"finite or beyond {MAX_TRUTH_COORDINATE_M:g} m (first: sample "
                       f"{first + 1}, x={a[first, 0]:g}, y={a[first, 1]:g}); {fix}")
    yaw, zero = quaternion_yaw(a[:, 2:6])
    if zero.any():
        raise BagError(f"{path}: {int(zero.sum())} of {zero.size} truth orientations on "
                       f"{topic} are the zero quaternion (no heading; first: sample "
                       f"{int(np.argmax(zero)) + 1}); {fix}")
    w = a[:, 6]
    wild = ~np.isnan(w) & ~(np.abs(w) <= MAX_TRUTH_YAW_RATE_RADPS)
    if wild.any():
        first = int(np.argmax(wild))
        raise BagError(f"{path}: {int(wild.sum())} of {wild.size} truth yaw rates on {topic} "
                       f"are beyond {MAX_TRUTH_YAW_RATE_RADPS:g} rad/s (first: sample "
                       f"{first + 1}, {w[first]:.3g} rad/s); {fix}")
    keep = np.r_[True, np.diff(tt_ns) > 0]
    a, tt_ns, yaw = a[keep], tt_ns[keep], yaw[keep]
    if tt_ns.size < 2:
        raise BagError(f"{path}: the truth on {topic} has {len(truth_t)} sample(s) at "
                       f"{tt_ns.size} distinct time(s); metrics and fits need a track of at "
                       "least two times")
    keep = drop_jumps(tt_ns, a[:, 0], a[:, 1], max_speed_mps)
    dropped = int(keep.size - keep.sum())
    jump = None
    if dropped:
        i = int(np.argmin(keep))
        jump = (int(tt_ns[i]), float(a[i, 0]), float(a[i, 1]))
        a, tt_ns, yaw = a[keep], tt_ns[keep], yaw[keep]
    omega = a[:, 6] if np.all(np.isfinite(a[:, 6])) else None
    return Truth(tt_ns, a[:, 0], a[:, 1], yaw, omega, dropped, jump, backwards)


def _check_overlap(path: Path, topic: str, truth: Truth, left: Samples, right: Samples,
                   header_stamps: bool) -> None:
    """Refuse truth that lies wholly before or after the sprocket speeds: every metric would
    be against a held pose or none at all (it used to exit 0, or blame the inputs)."""
    a = min(int(left.t_ns.min()), int(right.t_ns.min()))
    b = max(int(left.t_ns.max()), int(right.t_ns.max()))
    t0, t1 = int(truth.t_ns[0]), int(truth.t_ns[-1])
    if t1 < a or t0 > b:
        where = "before" if t1 < a else "after"
        hint = (" (header stamps on another clock than the bag's log time? try --truth-stamp "
                "log)" if header_stamps else "")
        raise BagError(f"{path}: the truth on {topic} ({t0 / NS:.9g} to {t1 / NS:.9g} s) lies "
                       f"wholly {where} the sprocket speeds ({a / NS:.9g} to {b / NS:.9g} s)"
                       + hint)


def _decode(conn, t_ns, raw, tt, lt, joints, scale, radius, header_stamps, ts, unpack,
            side_t, side_u, truth_rows, truth_t) -> None:
    """Decode one message into the sample lists (raises on a garbage payload; nothing is
    appended then)."""
    if conn.topic == tt:
        msg = ts.deserialize_cdr(raw, conn.msgtype)
        if conn.msgtype == "nav_msgs/msg/Odometry":
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            row = (float(p.x), float(p.y), float(q.x), float(q.y), float(q.z), float(q.w),
                   float(msg.twist.twist.angular.z))
        else:
            p, q = msg.pose.position, msg.pose.orientation
            row = (float(p.x), float(p.y), float(q.x), float(q.y), float(q.z), float(q.w),
                   math.nan)
        stamp = msg.header.stamp
        stamp_ns = int(stamp.sec) * NS + int(stamp.nanosec)     # integers: exact
        truth_rows.append(row)
        truth_t.append(stamp_ns if header_stamps and stamp_ns != 0 else t_ns)
        return
    if conn.msgtype == "std_msgs/msg/Float64":
        side = 0 if conn.topic == lt else 1
        if len(raw) == 12 and raw[1] == 1:    # CDR little endian: 4-byte header, double
            value = unpack(raw, 4)[0]
        else:
            value = ts.deserialize_cdr(raw, conn.msgtype).data
        side_t[side].append(t_ns)
        side_u[side].append(float(value) * scale)
        return
    msg = ts.deserialize_cdr(raw, conn.msgtype)    # JointState
    names = list(msg.name)
    values = []
    for side, joint in enumerate(joints):
        if joint in names and names.index(joint) < len(msg.velocity):
            values.append((side, float(msg.velocity[names.index(joint)]) * radius))
    for side, value in values:
        side_t[side].append(t_ns)
        side_u[side].append(value)


def iter_raw(path: str | Path, topics: Optional[Iterable[str]] = None):
    """(topic, msgtype, t_ns, raw CDR bytes) of a bag in log-time order."""
    path = Path(path)
    reader = _open_reader(path)
    try:
        wanted = None if topics is None else {_norm(t) for t in topics}
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, raw in messages(reader, path, conns):
            yield conn.topic, conn.msgtype, t_ns, bytes(raw)
    finally:
        reader.close()

#!/usr/bin/env python3
"""Rebuild the small test copies of the shared driving bags.

Each bag in ``BAGS`` is rewritten with rosbags as a rosbag2 (version 9) mcap bag with zstd chunk
compression and without the ``/clock`` topic, which is redundant since every message keeps its
log time. All other messages are copied as raw CDR bytes with their log times, and every
connection keeps its type, message definition, type hash, serialization format and QoS. Each copy
is read back and compared with its source before the next bag is written. The bags in ``CUTS``
are the same, but keep only the messages of a time window of their source.

Usage: ``python test/data/make_copies.py /path/to/shared/data test/data [--overwrite]
[--only NAME ...]``
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

#: Bags to copy, as paths relative to both the source and the destination root.
BAGS: tuple[str, ...] = (
    "warthog_drive/grass_2024_7_18a_seg01",
    "warthog_drive/grass_2024_7_18b_seg01",
    "warthog_drive/grass_2024_7_18b_seg02",
    "warthog_drive/grass_2024_7_18b_seg03",
    "warthog_drive/grass_2024_7_29a_seg01",
    "warthog_drive/grass_2024_7_29a_seg02",
    "warthog_drive/grass_2024_7_29b_seg01",
    "warthog_drive/grass_2024_7_29b_seg02",
    "warthog_drive/grass_2024_7_29c_seg01",
    "warthog_drive/grass_2024_7_29c_seg02",
    "peer_tracked/general",
    "peer_tracked/turn_v0.5_R2",
    "peer_tracked/turn_v1.5_R4",
    "peer_tracked/pivot",
    "peer_tracked/stop_and_go",
    "marmotte_boreal/marmotte_boreal_run1_part1",
    "marmotte_boreal/marmotte_boreal_run1_part2",
    "marmotte_boreal/marmotte_boreal_run2_part1",
    "marmotte_boreal/marmotte_boreal_run3_part1",
    "marmotte_boreal/marmotte_boreal_run3_part2",
    "marmotte_boreal/marmotte_boreal_run3_part3",
    "peer_tracked_terrain/grip_general",
    "peer_tracked_terrain/cross_slick_grip",
)

#: Cut copies: destination -> (source, first second kept, last second kept), in seconds from
#: the source's first message. A cut keeps the messages whose log time lies in that window.
CUTS: dict[str, tuple[str, float, float]] = {
    # 40 s around the ground change at 62 s (the source starts at 1 s log time): short enough
    # for a test that replays it through the real node.
    "peer_tracked_terrain/cross_slick_grip_cut": ("peer_tracked_terrain/cross_slick_grip",
                                                  42.0, 82.0),
}

#: Topic added to the copies of bags whose source folder has a ``segments.json`` (the
#: simulator's record of its grounds): std_msgs/String with the ground's name at the start
#: and at each ground change, what a perfect terrain classifier would publish.
TERRAIN_TOPIC = "/terrain"

#: Topics left out of the copies.
DROPPED_TOPICS: frozenset[str] = frozenset({"/clock"})

#: Per topic: what its connection must keep, and its messages as (log time ns, raw CDR bytes).
BagContent = tuple[dict[str, tuple[object, ...]], dict[str, list[tuple[int, bytes]]]]


def _ext(conn: Connection) -> ConnectionExtRosbag2:
    """Return the rosbag2 part of a connection."""
    assert isinstance(conn.ext, ConnectionExtRosbag2)
    return conn.ext


def terrain_labels(src: Path, window_ns: tuple[int, int] | None) -> list[tuple[int, str]]:
    """(log time ns, ground) of a perfect classifier from ``src``'s ``segments.json``: the
    first ground at the start (of the window), then each change; empty without the file."""
    seg = src / "segments.json"
    if not seg.exists():
        return []
    info = json.loads(seg.read_text())
    offset_ns = round(info["log_time_offset_s"] * 1e9)
    segments = info["segments_(duration_s,u_l,u_r,ground)"]
    labels, t_ns, ground = [], offset_ns, None
    for duration_s, _, _, name in segments:
        if name != ground:
            labels.append((t_ns, name))
            ground = name
        t_ns += round(duration_s * 1e9)
    if window_ns is None:
        return labels
    first = [(window_ns[0], name) for t, name in labels if t <= window_ns[0]][-1:]
    return first + [(t, n) for t, n in labels if window_ns[0] < t <= window_ns[1]]


def copy_bag(src: Path, dst: Path, window_ns: tuple[int, int] | None = None) -> None:
    """Write ``dst`` as a zstd-compressed copy of ``src`` without ``DROPPED_TOPICS`` and with
    the :data:`TERRAIN_TOPIC` labels (:func:`terrain_labels`).

    With ``window_ns`` (first, last log time kept, ns), only the messages inside it.
    """
    labels = terrain_labels(src, window_ns)
    with Reader(src) as reader:
        kept = [c for c in reader.connections if c.topic not in DROPPED_TOPICS]
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            out = {
                c.id: writer.add_connection(
                    c.topic,
                    c.msgtype,
                    msgdef=c.msgdef.data,
                    rihs01=c.digest,
                    serialization_format=_ext(c).serialization_format,
                    offered_qos_profiles=_ext(c).offered_qos_profiles,
                )
                for c in kept
            }
            label_conn = None
            if labels:
                label_conn = writer.add_connection(TERRAIN_TOPIC, "std_msgs/msg/String",
                                                   typestore=TYPESTORE)
            pending = list(labels)
            for conn, timestamp, raw in reader.messages(connections=kept):
                if window_ns is None or window_ns[0] <= timestamp <= window_ns[1]:
                    while pending and pending[0][0] <= timestamp:
                        writer.write(label_conn, pending[0][0], _string(pending.pop(0)[1]))
                    writer.write(out[conn.id], timestamp, raw)
            for t_ns, name in pending:
                writer.write(label_conn, t_ns, _string(name))


def _string(text: str) -> bytes:
    """A std_msgs/String as CDR bytes."""
    msg = TYPESTORE.types["std_msgs/msg/String"](data=text)
    return bytes(TYPESTORE.serialize_cdr(msg, "std_msgs/msg/String"))


def read_bag(path: Path) -> BagContent:
    """Return the connection signature and the messages of every topic of a bag."""
    with Reader(path) as reader:
        conns = {
            c.topic: (c.msgtype, c.msgdef, c.digest, _ext(c).serialization_format,
                      _ext(c).offered_qos_profiles)
            for c in reader.connections
        }
        msgs: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in conns}
        for conn, timestamp, raw in reader.messages():
            msgs[conn.topic].append((timestamp, bytes(raw)))
    return conns, msgs


def window_of(src: Path, first_s: float, last_s: float) -> tuple[int, int]:
    """Return the log-time window (ns) from ``first_s`` to ``last_s`` after ``src``'s start."""
    with Reader(src) as reader:
        start_ns = int(reader.start_time)
    return start_ns + round(first_s * 1e9), start_ns + round(last_s * 1e9)


def verify(src: Path, dst: Path, window_ns: tuple[int, int] | None = None) -> dict[str, int]:
    """Fail unless ``dst`` holds exactly the kept topics of ``src`` (inside ``window_ns``);
    return counts per topic."""
    src_conns, src_msgs = read_bag(src)
    if window_ns is not None:
        src_msgs = {topic: [m for m in msgs if window_ns[0] <= m[0] <= window_ns[1]]
                    for topic, msgs in src_msgs.items()}
    dst_conns, dst_msgs = read_bag(dst)
    labels = terrain_labels(src, window_ns)
    if labels:
        dst_conns.pop(TERRAIN_TOPIC)
        got = [(t, TYPESTORE.deserialize_cdr(raw, "std_msgs/msg/String").data)
               for t, raw in dst_msgs.pop(TERRAIN_TOPIC)]
        if got != labels:
            raise RuntimeError(f"{dst}: terrain labels {got} differ from {labels}")
    for topic in DROPPED_TOPICS:
        src_conns.pop(topic, None)
        src_msgs.pop(topic, None)
    if dst_conns != src_conns:
        raise RuntimeError(f"{dst}: connections differ from those of {src}")
    if dst_msgs != src_msgs:
        raise RuntimeError(f"{dst}: messages differ from those of {src}")
    return {topic: len(msgs) for topic, msgs in dst_msgs.items()}


def main(argv: list[str] | None = None) -> None:
    """Copy, verify and summarize every bag in ``BAGS``."""
    parser = argparse.ArgumentParser(description="Rebuild the small test copies of the bags.")
    parser.add_argument("source", type=Path, help="shared data root (holds warthog_drive/)")
    parser.add_argument("dest", type=Path, help="root of the copies, e.g. test/data")
    parser.add_argument("--overwrite", action="store_true", help="replace existing copies")
    parser.add_argument("--only", nargs="+", metavar="NAME",
                        help="only these copies (names as in BAGS or CUTS)")
    args = parser.parse_args(argv)

    total = 0
    jobs: list[tuple[str, str, tuple[float, float] | None]] = [(n, n, None) for n in BAGS]
    jobs += [(name, source, (first, last)) for name, (source, first, last) in CUTS.items()]
    if args.only:
        unknown = set(args.only) - {name for name, _, _ in jobs}
        if unknown:
            parser.error(f"unknown copies: {', '.join(sorted(unknown))}")
        jobs = [job for job in jobs if job[0] in args.only]
    for name, source, cut in jobs:
        src, dst = args.source / source, args.dest / name
        if dst.exists():
            if not args.overwrite:
                parser.error(f"{dst} exists (use --overwrite)")
            shutil.rmtree(dst)
        window_ns = None if cut is None else window_of(src, *cut)
        copy_bag(src, dst, window_ns)
        counts = verify(src, dst, window_ns)
        size = sum(f.stat().st_size for f in dst.iterdir())
        total += size
        print(f"{name}: {size} bytes, {counts}")
    print(f"total: {total} bytes")


if __name__ == "__main__":
    main()

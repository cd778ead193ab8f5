#!/usr/bin/env python3
"""Rebuild the small test copies of the shared driving bags.

Each bag in ``BAGS`` is rewritten with rosbags as a rosbag2 (version 9) mcap bag with zstd chunk
compression and without the ``/clock`` topic, which is redundant since every message keeps its
log time. All other messages are copied as raw CDR bytes with their log times, and every
connection keeps its type, message definition, type hash, serialization format and QoS. Each copy
is read back and compared with its source before the next bag is written.

Usage: ``python test/data/make_copies.py /path/to/shared/data test/data [--overwrite]``
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer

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
)

#: Topics left out of the copies.
DROPPED_TOPICS: frozenset[str] = frozenset({"/clock"})

#: Per topic: what its connection must keep, and its messages as (log time ns, raw CDR bytes).
BagContent = tuple[dict[str, tuple[object, ...]], dict[str, list[tuple[int, bytes]]]]


def _ext(conn: Connection) -> ConnectionExtRosbag2:
    """Return the rosbag2 part of a connection."""
    assert isinstance(conn.ext, ConnectionExtRosbag2)
    return conn.ext


def copy_bag(src: Path, dst: Path) -> None:
    """Write ``dst`` as a zstd-compressed copy of ``src`` without ``DROPPED_TOPICS``."""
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
            for conn, timestamp, raw in reader.messages(connections=kept):
                writer.write(out[conn.id], timestamp, raw)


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


def verify(src: Path, dst: Path) -> dict[str, int]:
    """Fail unless ``dst`` holds exactly the kept topics of ``src``; return counts per topic."""
    src_conns, src_msgs = read_bag(src)
    dst_conns, dst_msgs = read_bag(dst)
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
    args = parser.parse_args(argv)

    total = 0
    for name in BAGS:
        src, dst = args.source / name, args.dest / name
        if dst.exists():
            if not args.overwrite:
                parser.error(f"{dst} exists (use --overwrite)")
            shutil.rmtree(dst)
        copy_bag(src, dst)
        counts = verify(src, dst)
        size = sum(f.stat().st_size for f in dst.iterdir())
        total += size
        print(f"{name}: {size} bytes, {counts}")
    print(f"total: {total} bytes")


if __name__ == "__main__":
    main()

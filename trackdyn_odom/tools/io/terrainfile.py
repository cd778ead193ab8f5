"""Reading a terrain library: one parameter file per terrain, as ``calibrate`` writes it.

Each file is read by the one parameter-file reader (:func:`.paramfile.load`, the node's rules:
unknown names, bad values, aliases and unreadable files refused with one line); what makes the
terrain is its ``terrain.*``, ``kinematic.*`` and twist noise
(:data:`~trackdyn_odom.model.terrains.NOISE_KEYS`), its name is the file's stem, and its
``vehicle.*`` must be the node's (:class:`~trackdyn_odom.model.terrains.TerrainLibrary`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ...model.parameters import NODE_KEYS, NODE_SPEC_BY_NAME, ParameterError, Parameters, \
    terrain_names
from ...model.terrains import NOISE_KEYS, TerrainEntry, TerrainLibrary
from .paramfile import load

__all__ = ["load_library", "read_terrain"]

#: at most this many terrains in a library (each one is a model stepped in `auto`)
MAX_TERRAINS = 32


def read_terrain(path: str | Path, node_params: Parameters) -> TerrainEntry:
    """The terrain of one parameter file; raises ParameterError (one line naming the file)
    for a file the reader refuses or whose vehicle is not ``node_params``' vehicle."""
    name = terrain_names((str(path),))[0]
    params, extras = load(path, None, NODE_KEYS)
    TerrainLibrary.check_vehicle(name, str(path), params.vehicle, node_params.vehicle)
    try:
        noise = {k: NODE_SPEC_BY_NAME[k].coerce(extras[k]) for k in NOISE_KEYS if k in extras}
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return TerrainEntry(name, params.terrain, params.kinematic, noise, str(path))


def load_library(files: Sequence[str | Path], node_params: Parameters) -> TerrainLibrary:
    """The library of ``files`` (terrain_files), in their order; raises ParameterError with
    one line for an empty or too long list, a duplicate name, an unreadable or refused file,
    or a file of another vehicle."""
    if len(files) > MAX_TERRAINS:
        raise ParameterError(f"terrain_files: {len(files)} files, at most {MAX_TERRAINS}")
    names = terrain_names(tuple(str(f) for f in files))
    for i, name in enumerate(names):       # before reading: the cheaper refusal first
        if name in names[:i]:
            raise ParameterError(f"terrain_files: two terrains named {name!r} "
                                 f"({files[names.index(name)]} and {files[i]}); a terrain is "
                                 "named by its file's stem")
    return TerrainLibrary([read_terrain(f, node_params) for f in files], node_params.vehicle)


#: at most this many terrain-topic messages are read from a bag (a classifier at 100 Hz for
#: over 5 hours); more is refused rather than held in memory
MAX_TERRAIN_MESSAGES = 2_000_000


def read_terrain_topic(bag: str | Path, topic: str) -> list[tuple[int, str]]:
    """The std_msgs/String messages of ``topic`` in ``bag``: (log time ns, name), in time
    order; raises BagError with one line for a bag without that topic or of another type."""
    from .bagio import BagError, iter_raw, typestore

    ts = typestore()
    out: list[tuple[int, str]] = []
    wanted = "/" + topic.lstrip("/")
    for name, msgtype, t_ns, raw in iter_raw(bag, [topic]):
        if name != wanted:       # (a bag reader given no connection reads them all)
            continue
        if msgtype != "std_msgs/msg/String":
            raise BagError(f"{bag}: {topic} is {msgtype}, not std_msgs/msg/String")
        if len(out) >= MAX_TERRAIN_MESSAGES:
            raise BagError(f"{bag}: more than {MAX_TERRAIN_MESSAGES} messages on {topic}")
        try:
            out.append((int(t_ns), str(ts.deserialize_cdr(raw, msgtype).data)))
        except Exception:         # an undecodable message: skipped, as the node cannot read it
            continue
    if not out:
        raise BagError(f"{bag}: no messages on {topic} (the terrain topic)")
    return out

"""Splice drives of one day into one longer drive (offline, in memory).

The shipped drives are 13-133 s long; an online fit that only misbehaves after several minutes
(a random walk of accepted updates) needs longer ones. :func:`splice` concatenates bags as one
continuous drive:

* times: each next bag is shifted so that its first stamp (speeds, truth or gyro) comes
  ``gap_s`` after the last stamp of the drive so far (integer nanoseconds);
* truth: each next bag's poses are moved rigidly (rotation and translation in the plane) so
  that its first pose is the last pose of the drive so far: the path is continuous, the yaw is
  continuous (unwrapped), the yaw rate is unchanged;
* the gap holds no message at all, as the sources' own logging gaps: the node and ``replay``
  treat it as an input outage (pose held, twist zero) and an adaptation window simply has no
  data there. What the vehicle did between the two drives is unknown, so nothing is invented.

Drives of different days or vehicles should not be spliced: the result would claim a terrain
change that never happened.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .bagio import NS, BagData, BagError, Samples, Truth

__all__ = ["MAX_GAP_S", "splice"]

#: the longest silence between two spliced drives [s]: one day (the drives of one day are
#: spliced; a longer gap would also push int64 nanosecond stamps towards their limit)
MAX_GAP_S = 86400.0


def _first_last(data: BagData) -> tuple[int, int]:
    ts = [data.left.t_ns, data.right.t_ns]
    if data.truth is not None:
        ts.append(data.truth.t_ns)
    if data.gyro is not None:
        ts.append(data.gyro.t_ns)
    ts = [t for t in ts if t.size]
    return min(int(t[0]) for t in ts), max(int(t[-1]) for t in ts)


def splice(bags: Sequence[BagData], gap_s: float = 1.0, name: Optional[str] = None) -> BagData:
    """One continuous drive made of ``bags`` in their order.

    Parameters
    ----------
    bags : drives of one vehicle and day, each with ground truth (or none of them with it).
    gap_s : silence between two drives [s], 0 to :data:`MAX_GAP_S` (no message in it). With
        a gap of 0 the next drive's first stamp is the last one so far: a stream's sample at
        a stamp it already holds is dropped, so every stream's stamps stay strictly
        increasing.
    name : the spliced drive's path in reports (default: the bags' names joined by ``+``).

    Returns
    -------
    BagData on the first bag's clock; truth re-anchored so that poses are continuous.
    Raises BagError (one line) for no bags, a gap outside 0 to :data:`MAX_GAP_S`, or a mix
    of bags with and without truth or gyro.
    """
    if not bags:
        raise BagError("splice: no bags")
    if not (math.isfinite(gap_s) and 0.0 <= gap_s <= MAX_GAP_S):
        raise BagError(f"splice: gap {gap_s!r} s: must be >= 0 and <= {MAX_GAP_S:g}")
    with_truth = {b.truth is not None for b in bags}
    with_gyro = {b.gyro is not None for b in bags}
    if len(with_truth) > 1 or len(with_gyro) > 1:
        raise BagError("splice: every bag needs the same topics (truth, gyro)")
    gap_ns = int(round(gap_s * NS))
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "lt", "lu", "rt", "ru", "tt", "tx", "ty", "tyaw", "tw", "gt", "gw")}
    end: Optional[int] = None
    pose: Optional[tuple[float, float, float]] = None       # last truth pose so far
    dropped = skipped = 0
    #: each stream's last stamp so far: a sample at or before it is not added again
    last_ns: dict[str, int] = {}

    def fresh(key: str, t_ns: np.ndarray) -> np.ndarray:
        keep = t_ns > last_ns[key] if key in last_ns else np.ones(t_ns.size, dtype=bool)
        if keep.any():
            last_ns[key] = int(t_ns[keep][-1])
        return keep

    for b in bags:
        first, last = _first_last(b)
        shift = 0 if end is None else end + gap_ns - first
        for key, stream in (("l", b.left), ("r", b.right), ("g", b.gyro)):
            if stream is not None:
                keep = fresh(key, stream.t_ns + shift)
                parts[key + "t"].append(stream.t_ns[keep] + shift)
                parts[key + ("w" if key == "g" else "u")].append(stream.u_mps[keep])
        if b.truth is not None:
            tr = b.truth
            yaw = np.unwrap(tr.yaw_rad)
            x, y = tr.x_m, tr.y_m
            if pose is not None:
                # the rigid motion taking this bag's first pose onto the last pose so far
                rot = pose[2] - yaw[0]
                c, s = math.cos(rot), math.sin(rot)
                dx, dy = x - x[0], y - y[0]
                x, y = pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy
                yaw = yaw + rot
            keep = fresh("t", tr.t_ns + shift)
            parts["tt"].append(tr.t_ns[keep] + shift)
            parts["tx"].append(x[keep])
            parts["ty"].append(y[keep])
            parts["tyaw"].append(yaw[keep])
            parts["tw"].append(tr.yaw_rate_radps()[keep])
            pose = (float(x[-1]), float(y[-1]), float(yaw[-1]))
            dropped += tr.dropped_jumps
        skipped += b.skipped_messages
        end = last + shift

    def cat(k: str, dtype=None) -> np.ndarray:
        return np.concatenate(parts[k]).astype(dtype) if dtype else np.concatenate(parts[k])

    truth = None
    if bags[0].truth is not None:
        # the yaw rate as each bag had it (recorded, or its own heading's derivative: a
        # derivative across the gap would be meaningless)
        truth = Truth(cat("tt", np.int64), cat("tx"), cat("ty"), cat("tyaw"), cat("tw"),
                      dropped_jumps=dropped, first_jump=bags[0].truth.first_jump)
    gyro = Samples(cat("gt", np.int64), cat("gw")) if bags[0].gyro is not None else None
    path = Path(name) if name else Path("+".join(Path(b.path).name for b in bags))
    assert end is not None
    return dataclasses.replace(
        bags[0], path=path, left=Samples(cat("lt", np.int64), cat("lu")),
        right=Samples(cat("rt", np.int64), cat("ru")), truth=truth, gyro=gyro,
        start_ns=int(bags[0].start_ns), end_ns=int(end), skipped_messages=skipped)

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

__all__ = ["splice"]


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
    gap_s : silence between two drives [s], >= 0 (no message in it).
    name : the spliced drive's path in reports (default: the bags' names joined by ``+``).

    Returns
    -------
    BagData on the first bag's clock; truth re-anchored so that poses are continuous.
    Raises BagError (one line) for no bags, a negative gap, or a mix of bags with and without
    truth or gyro.
    """
    if not bags:
        raise BagError("splice: no bags")
    if not (math.isfinite(gap_s) and gap_s >= 0.0):
        raise BagError(f"splice: gap {gap_s!r} s: must be >= 0")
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
    for b in bags:
        first, last = _first_last(b)
        shift = 0 if end is None else end + gap_ns - first
        parts["lt"].append(b.left.t_ns + shift)
        parts["lu"].append(b.left.u_mps)
        parts["rt"].append(b.right.t_ns + shift)
        parts["ru"].append(b.right.u_mps)
        if b.gyro is not None:
            parts["gt"].append(b.gyro.t_ns + shift)
            parts["gw"].append(b.gyro.u_mps)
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
            parts["tt"].append(tr.t_ns + shift)
            parts["tx"].append(x)
            parts["ty"].append(y)
            parts["tyaw"].append(yaw)
            parts["tw"].append(tr.yaw_rate_radps())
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

"""Ground-truth latency: estimate how much a bag's truth lags its sprocket speeds, and undo it.

Lidar/ICP and GNSS/INS poses are logged after the motion they describe (the DRIVE Warthog bags:
0.05-0.4 s), so a model fed with on-time wheel speeds looks early against them. The estimate
aligns the truth yaw rate with the kinematic yaw rate (u_r - u_l)/B, which leads it by the lag
(the tread only scales it, so it plays no part):
both are resampled on a 100 Hz grid and the normalised cross-correlation is maximised over lags
in [0, ``max_delay_s``], refined by a parabola through the best three lags. A bag that hardly
turns has no usable yaw signal: the estimate is then None (the caller uses 0 and says so).

What it measures is the lag of the truth behind the *commanded* turning, which includes the
vehicle's own yaw response (inertia, slip build-up): on a simulator that logs truth on time it
finds that response (0.3-0.6 s on the bundled tracked-simulator runs), not a latency. So it is
for truth sources known to lag (lidar/ICP, GNSS/INS); the default everywhere is no shift.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from .bagio import NS, BagData

__all__ = ["estimate_truth_delay_s", "parse_truth_delay", "resolve_truth_delay", "shift_truth"]

GRID_HZ = 100.0
MIN_CORRELATION = 0.5
MIN_YAW_RATE_STD = 0.02      # rad/s: below this the bag does not turn enough to align


def _held(t_ns: np.ndarray, u: np.ndarray, grid_ns: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples (t_ns, u) at the grid times."""
    i = np.searchsorted(t_ns, grid_ns, side="right") - 1
    return u[np.clip(i, 0, u.size - 1)]


MAX_GAP_S = 1.0          # a silence longer than this splits the bag into stretches
MAX_SPAN_S = 3600.0      # the estimate uses at most this much of the longest stretch


def _longest_stretch(data: BagData, start: int, end: int) -> tuple[int, int]:
    """The longest part of [start, end] without a silence of MAX_GAP_S in the inputs or the
    truth, at most MAX_SPAN_S long: the 100 Hz grid then stays bounded by the data (a 1000 h
    gap used to make a grid of 3.6e8 points)."""
    t = np.unique(np.concatenate([data.left.t_ns, data.right.t_ns, data.truth.t_ns]
                                 if data.truth is not None else [data.left.t_ns]))
    t = t[(t >= start) & (t <= end)]
    if t.size < 2:
        return start, end
    cut = np.flatnonzero(np.diff(t) > MAX_GAP_S * NS)
    first = np.r_[0, cut + 1]
    last = np.r_[cut, t.size - 1]
    k = int(np.argmax(t[last] - t[first]))
    a = int(t[first[k]])
    return a, min(int(t[last[k]]), a + int(MAX_SPAN_S * NS))


def estimate_truth_delay_s(data: BagData, max_delay_s: float = 1.0) -> Optional[float]:
    """The truth's lag behind the sprocket speeds [s] (>= 0), or None if it cannot be told."""
    if data.truth is None or data.truth.t_ns.size < 10:
        return None
    tr = data.truth
    ok_l, ok_r = np.isfinite(data.left.u_mps), np.isfinite(data.right.u_mps)
    if ok_l.sum() < 2 or ok_r.sum() < 2:
        return None
    start = max(int(data.left.t_ns[0]), int(data.right.t_ns[0]), int(tr.t_ns[0]))
    end = min(int(data.left.t_ns[-1]), int(data.right.t_ns[-1]), int(tr.t_ns[-1]))
    start, end = _longest_stretch(data, start, end)
    step_ns = int(NS / GRID_HZ)
    lags = int(round(max_delay_s * GRID_HZ))
    if end - start < 4 * lags * step_ns:
        return None
    grid = np.arange(start, end, step_ns, dtype=np.int64)
    w_kin = (_held(data.right.t_ns[ok_r], data.right.u_mps[ok_r], grid)
             - _held(data.left.t_ns[ok_l], data.left.u_mps[ok_l], grid))
    w_truth = tr.yaw_rate_radps()
    finite = np.isfinite(w_truth)
    if finite.sum() < 10:
        return None
    w_tr = np.interp((grid - start) / NS, (tr.t_ns[finite] - start) / NS, w_truth[finite])
    if np.std(w_tr) < MIN_YAW_RATE_STD or np.std(w_kin) < 1e-6:
        return None
    n = grid.size - lags
    a = w_kin[:n] - w_kin[:n].mean()
    scores = np.empty(lags + 1)
    for k in range(lags + 1):
        b = w_tr[k:k + n] - w_tr[k:k + n].mean()
        denom = np.sqrt((a * a).sum() * (b * b).sum())
        scores[k] = (a * b).sum() / denom if denom > 0 else -1.0
    k = int(np.argmax(scores))
    if scores[k] < MIN_CORRELATION:
        return None
    frac = 0.0
    if 0 < k < lags:
        y0, y1, y2 = scores[k - 1], scores[k], scores[k + 1]
        curv = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / curv if curv < 0 else 0.0
    return max(0.0, (k + frac) / GRID_HZ)


def shift_truth(data: BagData, delay_s: float) -> BagData:
    """The bag with its truth times moved ``delay_s`` earlier (integer nanoseconds)."""
    if data.truth is None or delay_s == 0.0:
        return data
    shifted = dataclasses.replace(data.truth,
                                  t_ns=data.truth.t_ns - np.int64(round(delay_s * NS)))
    return dataclasses.replace(data, truth=shifted)


def resolve_truth_delay(data: BagData, setting: Optional[float]) -> tuple[BagData, dict]:
    """Apply ``--truth-delay`` (seconds, or None for auto) to a bag.

    Returns the shifted bag and ``{"truth_delay_s", "truth_delay_source"}`` for reports:
    source 'given', 'auto', or 'auto: not determined (no turning), 0 used'.
    """
    if data.truth is None:
        return data, {"truth_delay_s": None, "truth_delay_source": "no truth"}
    if setting is not None:
        delay, source = setting, "given"
    else:
        estimate = estimate_truth_delay_s(data)
        delay, source = (estimate, "auto") if estimate is not None else \
            (0.0, "auto: not determined (too little turning), 0 used")
    return shift_truth(data, delay), {"truth_delay_s": round(delay, 3),
                                      "truth_delay_source": source}


def parse_truth_delay(text: str) -> Optional[float]:
    """``--truth-delay`` value: seconds (>= 0, at most 5), or None for 'auto'."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--truth-delay {text!r}: expected seconds or 'auto'") from None
    if not (0.0 <= value <= 5.0):
        raise ValueError(f"--truth-delay {text!r}: must be between 0 and 5 s, or 'auto'")
    return value

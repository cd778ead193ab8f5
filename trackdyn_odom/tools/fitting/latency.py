"""Ground-truth latency: estimate how much a bag's truth lags its sprocket speeds, and undo it.

Lidar/ICP and GNSS/INS poses are logged after the motion they describe (the DRIVE Warthog bags:
0.05-0.4 s; the marmotte drives: 0.1-0.3 s), so a model fed with on-time wheel speeds looks
early against them. The estimate aligns the truth yaw rate with a reference yaw rate on the
sprocket speeds' clock: both are resampled on a 100 Hz grid and the normalised
cross-correlation is maximised over lags in [0, ``max_delay_s``], refined by a parabola through
the best three lags. A bag that hardly turns has no usable yaw signal: the estimate is then None
(the caller uses 0 and says so).

Which reference (``auto``, the default of every command):

* the bag's **gyro** (sensor_msgs/Imu, logged with the sprocket speeds): the gyro measures the
  same rotation as the truth, so the lag between the two is the truth's latency and nothing
  else. This is what ``auto`` uses wherever the bag has one.
* without a gyro, there is no signal on the speeds' clock that measures the rotation itself:
  the kinematic yaw rate (u_r - u_l)/B leads the truth by the latency *plus the vehicle's own
  yaw response* (inertia, slip build-up; 0.3-0.6 s on the tracked-simulator runs, whose truth
  is on time). That estimate is biased towards the kinematic model, so ``auto`` does not use
  it: it keeps 0 and says so, and ``kinematic`` asks for it explicitly.
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Union

import numpy as np

from ...model.gyro import GyroInput
from ...model.parameters import NodeSettings
from ..io.bagio import NS, BagData, Samples

__all__ = ["estimate_truth_delay_s", "parse_truth_delay", "resolve_truth_delay", "shift_truth",
           "usable_gyro"]

GRID_HZ = 100.0
MIN_CORRELATION = 0.5
MIN_YAW_RATE_STD = 0.02      # rad/s: below this the bag does not turn enough to align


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


REFERENCES = ("gyro", "kinematic")


def usable_gyro(gyro: Samples, settings: Optional[NodeSettings] = None) -> Samples:
    """The readings the node takes (:class:`~trackdyn_odom.model.gyro.GyroInput`'s refusal
    rules, built by :meth:`~trackdyn_odom.model.gyro.GyroInput.from_settings` from
    ``settings``): one saturated or absurd reading (1e300) would otherwise swamp the
    correlation (numpy overflow, then "too little turning")."""
    cfg = settings if settings is not None else NodeSettings()
    check = GyroInput.from_settings(cfg, 1.0)      # the node's construction
    keep = np.fromiter((check.add(int(t), float(w), np.nan, np.nan) == ""   # no bias use
                        for t, w in zip(gyro.t_ns, gyro.u_mps)), bool, gyro.t_ns.size)
    return Samples(gyro.t_ns[keep], gyro.u_mps[keep]) if not keep.all() else gyro


def estimate_truth_delay_s(data: BagData, max_delay_s: float = 1.0,
                           reference: str = "gyro",
                           settings: Optional[NodeSettings] = None) -> Optional[float]:
    """The truth's lag behind the sprocket speeds [s] (>= 0), or None if it cannot be told
    (no truth, no gyro for ``reference`` 'gyro', too little turning, weak correlation).

    ``reference``: 'gyro' aligns the truth yaw rate with the bag's gyro (the truth's latency
    alone; the readings the node refuses are left out, :func:`usable_gyro` with
    ``settings``), 'kinematic' with (u_r - u_l) (latency plus the vehicle's yaw response).
    """
    if data.truth is None or data.truth.t_ns.size < 10:
        return None
    tr = data.truth
    ok_l, ok_r = np.isfinite(data.left.u_mps), np.isfinite(data.right.u_mps)
    if ok_l.sum() < 2 or ok_r.sum() < 2:
        return None
    gyro = data.gyro if reference == "gyro" else None
    if gyro is not None:
        gyro = usable_gyro(gyro, settings)
    if reference == "gyro" and (gyro is None or gyro.t_ns.size < 10):
        return None
    start = max(int(data.left.t_ns[0]), int(data.right.t_ns[0]), int(tr.t_ns[0]))
    end = min(int(data.left.t_ns[-1]), int(data.right.t_ns[-1]), int(tr.t_ns[-1]))
    if gyro is not None:
        start, end = max(start, int(gyro.t_ns[0])), min(end, int(gyro.t_ns[-1]))
    start, end = _longest_stretch(data, start, end)
    step_ns = int(NS / GRID_HZ)
    lags = int(round(max_delay_s * GRID_HZ))
    if end - start < 4 * lags * step_ns:
        return None
    grid = np.arange(start, end, step_ns, dtype=np.int64)
    if gyro is not None:
        w_kin = np.interp((grid - start) / NS, (gyro.t_ns - start) / NS, gyro.u_mps)
    else:
        w_kin = (Samples(data.right.t_ns[ok_r], data.right.u_mps[ok_r]).held(grid)
                 - Samples(data.left.t_ns[ok_l], data.left.u_mps[ok_l]).held(grid))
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


#: a ``--truth-delay`` setting: seconds, or the reference to estimate it from
DelaySetting = Union[float, str]


def resolve_truth_delay(data: BagData, setting: Optional[DelaySetting],
                        settings: Optional[NodeSettings] = None) -> tuple[BagData, dict]:
    """Apply ``--truth-delay`` to a bag: seconds, 'auto' (or None: the gyro where the bag has
    one, else 0) or 'kinematic' (the kinematic yaw rate; see the module docstring);
    ``settings``: the node's gyro limits (default: its defaults).

    Returns the shifted bag and ``{"truth_delay_s", "truth_delay_source"}`` for reports:
    source 'given', 'gyro', 'kinematic', or why 0 was used.
    """
    if data.truth is None:
        return data, {"truth_delay_s": None, "truth_delay_source": "no truth"}
    if isinstance(setting, (int, float)):
        delay, source = float(setting), "given"
    else:
        reference = "kinematic" if setting == "kinematic" else "gyro"
        estimate = estimate_truth_delay_s(data, reference=reference, settings=settings)
        if estimate is not None:
            delay, source = estimate, reference
        elif reference == "gyro" and data.gyro is None:
            delay, source = 0.0, "no gyro in the bag: not estimated, 0 used (give it with " \
                "--truth-delay S)"
        else:
            delay, source = 0.0, f"{reference}: not determined (too little turning), 0 used"
    return shift_truth(data, delay), {"truth_delay_s": round(delay, 3),
                                      "truth_delay_source": source}


def parse_truth_delay(text: str) -> DelaySetting:
    """``--truth-delay`` value: seconds (>= 0, at most 5), 'auto' or 'kinematic'."""
    word = text.strip().lower()
    if word in ("auto", "kinematic"):
        return word
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"--truth-delay {text!r}: expected seconds, 'auto' or "
                         "'kinematic'") from None
    if not (0.0 <= value <= 5.0):
        raise ValueError(f"--truth-delay {text!r}: must be between 0 and 5 s, 'auto' or "
                         "'kinematic'")
    return value

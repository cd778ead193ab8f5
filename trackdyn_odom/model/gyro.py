"""Gyro-aided odometry: the heading from a yaw-rate gyro, the speed and side-slip from a model.

On the real tracked drives (marmotte) the heading is what every wheel-only model loses: the
effective tread drifts by ±8 % from bag to bag, and 1 % of it over 100+ rad of turning is a
radian. A gyro measures the rotation directly; what is left to a model is the body velocity
(v_x, v_y), i.e. the hull's speed and side-slip, which a terramechanics model predicts and a
kinematic one does not. No ROS inside: the node and the offline twin use the same code.

* :class:`GyroBias` — the gyro's bias [rad/s], estimated while the vehicle stands still (both
  tracks *measured* below ``still_speed_mps``: a side with no sample yet or only a stale one
  is unknown, never still; and the gyro quiet: the standard deviation of its readings over the
  last ``window_s`` at most ``quiet_radps``) and tracked slowly (first-order,
  ``time_constant_s``) over every later standstill; 0 (or ``initial_radps``) until the first
  standstill. A standstill whose mean reading exceeds ``max_bias_radps`` is no bias (a steady
  turn that the track speeds miss, or a gyro fault) and is not learnt.
* :func:`fused_rows` — rows (x, y, θ, v_x, v_y, ω) whose heading integrates the bias-corrected
  gyro and whose position integrates the model's own body velocity along that heading (REP-103:
  ω about +z, counter-clockwise positive, the gyro already in ``base_link``).
* :func:`run_observed` — the dynamics model stepped with its yaw-rate state pulled towards the
  gyro after every step, ω ← ω + g (ω_gyro − ω) with g = dt / ``observer_time_s``: its slip and
  lateral velocity then follow the measured rotation, not only the published heading.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from typing import Optional, Sequence

import numpy as np

from . import detmath as dm
from . import dynamics as dyn
from .models import DynamicsModel
from .parameters import NodeSettings

__all__ = ["GyroBias", "GyroInput", "fused_rows", "observer_gain", "run_observed",
           "step_means", "yaw_rate_of"]

NS = 1_000_000_000
_AXES = {"x": 0, "y": 1, "z": 2}


def yaw_rate_of(wx: float, wy: float, wz: float, axis: str = "z") -> float:
    """The vehicle's yaw rate [rad/s] from an IMU's angular velocity: the component along
    ``axis`` (``imu_yaw_axis``: the IMU axis that points up, '-z' for one mounted upside
    down)."""
    value = (wx, wy, wz)[_AXES[axis[-1]]]
    return -value if axis.startswith("-") else value


class GyroBias:
    """Streaming estimate of a gyro's bias [rad/s] from its standstill readings."""

    def __init__(self, still_speed_mps: float = 0.02, quiet_radps: float = 0.02,
                 window_s: float = 1.0, time_constant_s: float = 30.0,
                 initial_radps: float = 0.0, max_bias_radps: float = 0.1) -> None:
        self.still_speed_mps = float(still_speed_mps)
        self.max_bias_radps = float(max_bias_radps)
        #: standstill windows refused as a bias (mean beyond ``max_bias_radps``)
        self.implausible = 0
        self.quiet_radps = float(quiet_radps)
        self.window_ns = int(window_s * NS)
        self.time_constant_s = float(time_constant_s)
        self.bias_radps = float(initial_radps)
        self.known = False                 # a standstill has been seen
        self.still_s = 0.0                 # standstill time used so far [s]
        self._recent: deque[tuple[int, float]] = deque()
        self._sum = self._sum2 = 0.0       # of the readings in ``_recent``
        self._last_ns: Optional[int] = None

    def update(self, t_ns: int, w_radps: float, u_l_mps: float, u_r_mps: float) -> None:
        """One gyro reading with the measured track speeds at its time (constant time: running
        sums over the standstill window). A speed that is not known (no sample yet, or only a
        stale one) is NaN: NaN is never still, so no bias is learnt before the tracks report."""
        t_ns = int(t_ns)
        # NaN compares False: an unknown speed never counts as standing still
        still = abs(u_l_mps) < self.still_speed_mps and abs(u_r_mps) < self.still_speed_mps
        if not still or not math.isfinite(w_radps):
            self._recent.clear()
            self._sum = self._sum2 = 0.0
            self._last_ns = None
            return
        recent = self._recent
        w = float(w_radps)
        recent.append((t_ns, w))
        self._sum += w
        self._sum2 += w * w
        while recent and recent[0][0] < t_ns - self.window_ns:
            _, old = recent.popleft()
            self._sum -= old
            self._sum2 -= old * old
        dt_s = 0.0 if self._last_ns is None else max(0.0, (t_ns - self._last_ns) / NS)
        self._last_ns = t_ns
        n = len(recent)
        if recent[-1][0] - recent[0][0] < 0.5 * self.window_ns or n < 5:
            return                         # not long enough still to trust
        mean = self._sum / n
        if max(0.0, self._sum2 / n - mean * mean) > self.quiet_radps ** 2:
            return                         # a vibrating or turning hull is not at rest
        if abs(mean) > self.max_bias_radps or abs(w) > self.max_bias_radps + \
                3.0 * self.quiet_radps:
            # quiet but far from zero: a steady turn the track speeds miss, not a bias
            self.implausible += 1
            self._recent.clear()
            self._sum = self._sum2 = 0.0
            return
        if not self.known:
            self.bias_radps, self.known = mean, True
        else:
            a = min(1.0, dt_s / self.time_constant_s)
            self.bias_radps += a * (w - self.bias_radps)
        self.still_s += dt_s


def observer_gain(dt_s: float, observer_time_s: float) -> float:
    """The per-step gain g of :func:`run_observed` for an observer time constant [s]."""
    return min(1.0, dt_s / observer_time_s) if observer_time_s > 0 else 0.0


def run_observed(model: DynamicsModel, u_l_mps: np.ndarray, u_r_mps: np.ndarray,
                 w_gyro_radps: Sequence[float] | np.ndarray,
                 gain: float | np.ndarray) -> np.ndarray:
    """Step ``model`` once per input, pulling its yaw rate towards the gyro after each step
    by ``gain`` (a number, or one per step: 0 where the gyro has no fresh reading); returns
    its (k, 6) rows (after the correction)."""
    ul = np.ascontiguousarray(u_l_mps, dtype=float)
    ur = np.ascontiguousarray(u_r_mps, dtype=float)
    if not (np.all(np.isfinite(ul)) and np.all(np.isfinite(ur))):
        raise ValueError("track speeds must be finite")
    gains = np.broadcast_to(np.asarray(gain, dtype=float), ul.shape)
    out = np.empty((ul.size, 6))
    state = model._state
    for k in range(ul.size):
        model._kernel(ul[k:k + 1], ur[k:k + 1], out[k:k + 1])   # one step, checked above
        state[dyn.S_W] += gains[k] * (float(w_gyro_radps[k]) - state[dyn.S_W])
        out[k, 5] = state[dyn.S_W]
    return out


def fused_rows(rows: np.ndarray, w_gyro_radps: np.ndarray, dt_s: float,
               pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
               moving: Optional[np.ndarray] = None) -> np.ndarray:
    """Rows (k, 6) with the heading of the gyro and the position of the model's body velocity.

    ``rows`` are a model's (x, y, θ, v_x, v_y, ω) per step; ``w_gyro_radps`` (k,) the
    bias-corrected gyro over each step; ``pose0`` the fused pose before the first row;
    ``moving`` (k,) False where the model stood (stale inputs: pose held, twist zero).
    θ_k = θ_{k-1} + ω_gyro,k dt; (x, y) integrate R(θ at mid-step) (v_x, v_y) dt.
    """
    w = np.asarray(w_gyro_radps, dtype=float)
    if moving is not None:
        w = np.where(moving, w, 0.0)
    th = pose0[2] + np.cumsum(w * dt_s)
    th_mid = th - 0.5 * w * dt_s
    vx, vy = rows[:, 3], rows[:, 4]
    c, s = dm.cos_sin(np.ascontiguousarray(th_mid, dtype=float))   # the kernels' cos, sin
    out = rows.copy()
    out[:, 0] = pose0[0] + np.cumsum((c * vx - s * vy) * dt_s)
    out[:, 1] = pose0[1] + np.cumsum((s * vx + c * vy) * dt_s)
    out[:, 2] = th
    out[:, 5] = w
    return out


def step_means(t_ns: np.ndarray, w: np.ndarray, starts_ns: np.ndarray, dt_ns: int,
               timeout_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """The held gyro signal's mean over each step [start, start + dt_ns) (as the stepper
    treats the track speeds: each reading acts from its own time), and whether each step had
    a reading no older than ``timeout_ns`` at its end. Readings (t_ns, w) in time order; a
    step before the first reading is not fresh. Returns ((n,), (n,) bool)."""
    starts_ns = np.asarray(starts_ns, dtype=np.int64)
    n = starts_ns.size
    if t_ns.size == 0:
        return np.zeros(n), np.zeros(n, dtype=bool)
    # A(T): integral of the held signal from the first reading to T (before it the signal
    # counts as the first reading, so A is negative there); times relative to the first one
    rel = (t_ns - t_ns[0]).astype(float)
    area = np.concatenate([[0.0], np.cumsum(w[:-1] * np.diff(rel))])

    def integral(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.searchsorted(t_ns, edges, side="right") - 1     # last reading at or before
        kc = np.clip(k, 0, t_ns.size - 1)
        e_rel = (edges - t_ns[0]).astype(float)
        return np.where(k >= 0, area[kc] + w[kc] * (e_rel - rel[kc]), w[0] * e_rel), k

    a0, _ = integral(starts_ns)
    ends = starts_ns + dt_ns
    a1, k1 = integral(ends)
    fresh = (k1 >= 0) & (ends - t_ns[np.clip(k1, 0, t_ns.size - 1)] <= timeout_ns)
    return (a1 - a0) / dt_ns, fresh


class GyroInput:
    """The gyro as the stepper uses it: checked readings, the bias, per-step yaw rates.

    A reading that is not finite, beyond ``max_rate_radps`` (a saturated gyro) or more than
    ``max_jump_radps`` away from the previous good one is refused and counted by reason; the
    steps then have no fresh reading and fall back to the model's own yaw rate. Readings are
    kept until the stepping has passed them (bounded: at most :data:`MAX_READINGS`).

    The jump test keeps its baseline through refusals: a glitch of one or two readings, or a
    signal that alternates between a good and a bad level, never becomes the baseline. A new
    level is taken only after :data:`NEW_LEVEL_READINGS` consecutive refused readings that
    agree with each other (within ``max_jump_radps``): a gyro that really changed, e.g. after a
    restart. After a gap longer than ``timeout_s`` the baseline is dropped (the hull may turn
    at any rate when the gyro comes back).
    """

    MAX_READINGS = 20_000
    #: consecutive, mutually consistent readings that make a jumped-to level the new baseline;
    #: 3 refuses every glitch of one or two readings (at 200 Hz: 15 ms to take a new level)
    NEW_LEVEL_READINGS = 3

    def __init__(self, scale: float = 1.0, timeout_s: float = 0.2, max_rate_radps: float = 20.0,
                 max_jump_radps: float = 5.0, bias: Optional[GyroBias] = None) -> None:
        self.scale = float(scale)
        self.timeout_ns = int(timeout_s * NS)
        self.max_rate_radps = float(max_rate_radps)
        self.max_jump_radps = float(max_jump_radps)
        self.bias = bias if bias is not None else GyroBias()
        self.refused = {"not_finite": 0, "saturated": 0, "jump": 0}
        self.accepted = 0
        self._t: list[int] = []            # readings not yet behind the stepping
        self._w: list[float] = []
        self._last_good: Optional[float] = None
        self._last_good_ns: Optional[int] = None
        self._new_level: list[float] = []  # consecutive jump-refused readings that agree

    @classmethod
    def from_settings(cls, cfg: "NodeSettings", scale: float) -> "GyroInput":
        """The node's gyro input for ``cfg`` (its ``imu_*`` values): the one construction the
        stepper and the offline tools share, so their refusal and bias rules cannot part."""
        return cls(scale, cfg.imu_timeout_s, cfg.imu_max_rate_radps, cfg.imu_max_jump_radps,
                   GyroBias(cfg.imu_still_speed_mps, cfg.imu_quiet_radps,
                            time_constant_s=cfg.imu_bias_time_constant_s,
                            max_bias_radps=cfg.imu_max_bias_radps))

    def add(self, t_ns: int, w_radps: float, u_l_mps: float, u_r_mps: float) -> str:
        """One reading [rad/s] about the vehicle's +z with the track speeds at its time;
        returns '' when taken, else the reason it was refused."""
        why = ""
        t_ns = int(t_ns)
        if self._last_good_ns is not None and t_ns - self._last_good_ns > self.timeout_ns:
            self._last_good = None           # after a gap any rate may come back
            self._new_level.clear()
        if not math.isfinite(w_radps):
            why = "not_finite"
        elif abs(w_radps) > self.max_rate_radps:
            why = "saturated"
        elif self._last_good is not None and abs(w_radps - self._last_good) > \
                self.max_jump_radps:
            level = self._new_level
            if level and abs(w_radps - level[-1]) > self.max_jump_radps:
                level.clear()                # not the same new level: start again
            level.append(float(w_radps))
            if len(level) < self.NEW_LEVEL_READINGS:
                why = "jump"                 # the baseline stays: a glitch never becomes one
        if why:
            self.refused[why] += 1
            return why
        self._new_level.clear()
        if self._t and t_ns < self._t[-1]:
            t_ns = self._t[-1]               # time order; arrival order wins
        self._last_good = float(w_radps)
        self._last_good_ns = t_ns
        self.bias.update(t_ns, float(w_radps), u_l_mps, u_r_mps)
        self._t.append(t_ns)
        self._w.append(float(w_radps))
        if len(self._t) > self.MAX_READINGS:       # nothing steps (a stopped clock): bounded
            del self._t[:self.MAX_READINGS // 2]
            del self._w[:self.MAX_READINGS // 2]
        self.accepted += 1
        return ""

    def corrected(self, w_radps: float) -> float:
        """A reading [rad/s] less the bias, times the scale: the yaw rate it stands for."""
        return (w_radps - self.bias.bias_radps) * self.scale

    @property
    def last_ns(self) -> Optional[int]:
        """Time of the newest reading taken (None: none yet)."""
        return self._t[-1] if self._t else None

    def steps(self, start_ns: int, dt_ns: int, n: int) -> tuple[list[float], list[bool]]:
        """Bias-corrected, scaled yaw rate [rad/s] over each of ``n`` steps from ``start_ns``
        (the held readings' mean over the step, :func:`step_means` written out for the few
        steps of a timer call) and whether each step had a fresh reading. Readings before the
        one that holds at ``start_ns`` are dropped: the stepper never goes back."""
        t, w = self._t, self._w
        j = bisect.bisect_right(t, start_ns) - 1       # the reading held at the start
        if j > 0:
            del t[:j]
            del w[:j]
            j = 0
        nt = len(t)
        bias, scale, timeout = self.bias.bias_radps, self.scale, self.timeout_ns
        means: list[float] = []
        fresh: list[bool] = []
        for k in range(n):
            a = start_ns + k * dt_ns
            b = a + dt_ns
            val = w[j] if j >= 0 else (w[0] if nt else 0.0)
            acc, cur = 0.0, a
            while j + 1 < nt and t[j + 1] < b:
                if t[j + 1] > cur:
                    acc += val * (t[j + 1] - cur)
                    cur = t[j + 1]
                j += 1
                val = w[j]
            acc += val * (b - cur)
            last = j + 1 if j + 1 < nt and t[j + 1] <= b else j    # a reading right at b
            means.append((acc / dt_ns - bias) * scale)
            fresh.append(last >= 0 and b - t[last] <= timeout)
        return means, fresh

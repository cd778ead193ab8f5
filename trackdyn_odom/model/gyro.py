"""Gyro-aided odometry: the heading from a yaw-rate gyro, the speed and side-slip from a model.

On the real tracked drives (marmotte) the heading is what every wheel-only model loses: the
effective tread drifts by ±8 % from bag to bag, and 1 % of it over 100+ rad of turning is a
radian. A gyro measures the rotation directly; what is left to a model is the body velocity
(v_x, v_y), i.e. the hull's speed and side-slip, which a terramechanics model predicts and a
kinematic one does not. No ROS inside: the node and the offline twin use the same code.

* :class:`GyroBias` — the gyro's bias [rad/s], estimated while the vehicle stands still (both
  tracks below ``still_speed_mps`` and the gyro quiet: its spread over the last
  ``window_s`` below ``quiet_radps``) and tracked slowly (first-order, ``time_constant_s``) over
  every later standstill; 0 (or ``initial_radps``) until the first standstill.
* :func:`fused_rows` — rows (x, y, θ, v_x, v_y, ω) whose heading integrates the bias-corrected
  gyro and whose position integrates the model's own body velocity along that heading (REP-103:
  ω about +z, counter-clockwise positive, the gyro already in ``base_link``).
* :func:`run_observed` — the dynamics model stepped with its yaw-rate state pulled towards the
  gyro after every step, ω ← ω + g (ω_gyro − ω) with g = dt / ``observer_time_s``: its slip and
  lateral velocity then follow the measured rotation, not only the published heading.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

from . import dynamics as dyn
from .models import DynamicsModel

__all__ = ["GyroBias", "fused_rows", "observer_gain", "run_observed", "yaw_rate_of"]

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
                 initial_radps: float = 0.0) -> None:
        self.still_speed_mps = float(still_speed_mps)
        self.quiet_radps = float(quiet_radps)
        self.window_ns = int(window_s * NS)
        self.time_constant_s = float(time_constant_s)
        self.bias_radps = float(initial_radps)
        self.known = False                 # a standstill has been seen
        self.still_s = 0.0                 # standstill time used so far [s]
        self._recent: deque[tuple[int, float]] = deque()
        self._last_ns: Optional[int] = None

    def update(self, t_ns: int, w_radps: float, u_l_mps: float, u_r_mps: float) -> None:
        """One gyro reading with the track speeds at its time."""
        t_ns = int(t_ns)
        still = abs(u_l_mps) < self.still_speed_mps and abs(u_r_mps) < self.still_speed_mps
        if not still or not math.isfinite(w_radps):
            self._recent.clear()
            self._last_ns = None
            return
        recent = self._recent
        recent.append((t_ns, float(w_radps)))
        while recent and recent[0][0] < t_ns - self.window_ns:
            recent.popleft()
        dt_s = 0.0 if self._last_ns is None else max(0.0, (t_ns - self._last_ns) / NS)
        self._last_ns = t_ns
        if recent[-1][0] - recent[0][0] < 0.5 * self.window_ns or len(recent) < 5:
            return                         # not long enough still to trust
        values = [w for _, w in recent]
        if max(values) - min(values) > 2.0 * self.quiet_radps:
            return                         # a vibrating or turning hull is not at rest
        mean = sum(values) / len(values)
        if not self.known:
            self.bias_radps, self.known = mean, True
        else:
            a = min(1.0, dt_s / self.time_constant_s)
            self.bias_radps += a * (float(w_radps) - self.bias_radps)
        self.still_s += dt_s


def observer_gain(dt_s: float, observer_time_s: float) -> float:
    """The per-step gain g of :func:`run_observed` for an observer time constant [s]."""
    return min(1.0, dt_s / observer_time_s) if observer_time_s > 0 else 0.0


def run_observed(model: DynamicsModel, u_l_mps: np.ndarray, u_r_mps: np.ndarray,
                 w_gyro_radps: np.ndarray, gain: float) -> np.ndarray:
    """Step ``model`` once per input, pulling its yaw rate towards the gyro after each step;
    returns its (k, 6) rows (after the correction)."""
    ul = np.ascontiguousarray(u_l_mps, dtype=float)
    ur = np.ascontiguousarray(u_r_mps, dtype=float)
    out = np.empty((ul.size, 6))
    state = model._state
    for k in range(ul.size):
        out[k] = model.run(ul[k:k + 1], ur[k:k + 1])[0]
        state[dyn.S_W] += gain * (float(w_gyro_radps[k]) - state[dyn.S_W])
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
    c, s = np.cos(th_mid), np.sin(th_mid)
    out = rows.copy()
    out[:, 0] = pose0[0] + np.cumsum((c * vx - s * vy) * dt_s)
    out[:, 1] = pose0[1] + np.cumsum((s * vx + c * vy) * dt_s)
    out[:, 2] = th
    out[:, 5] = w
    return out

"""Track-speed input sequences for tests, benchmarks and example drives (pure numpy).

Every generator returns ``(t_s, u_l_mps, u_r_mps)``: sample times from 0 at ``rate_hz`` and the
track speeds held from each sample to the next. REP-103: positive speeds drive forward, u_r > u_l
turns left (counter-clockwise).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

Inputs = tuple[np.ndarray, np.ndarray, np.ndarray]


def _times(duration_s: float, rate_hz: float) -> np.ndarray:
    return np.arange(int(round(duration_s * rate_hz))) / rate_hz


def start_stop(duration_s: float = 30.0, rate_hz: float = 100.0) -> Inputs:
    """Rest, straight at 4 m/s from 1 s, a full stop at 12 s, 2 m/s again from 18 s, stop at 26 s."""
    t = _times(duration_s, rate_hz)
    u = np.select([t < 1, t < 12, t < 18, t < 26], [0.0, 4.0, 0.0, 2.0], 0.0)
    return t, u, u.copy()


def braked_track(duration_s: float = 30.0, rate_hz: float = 100.0) -> Inputs:
    """Right track at 2 m/s; the left track braked (0) for 5 s of every 10 s, then at 2 m/s."""
    t = _times(duration_s, rate_hz)
    ul = np.where((t % 10.0) < 5.0, 0.0, 2.0)
    return t, ul, np.full_like(t, 2.0)


def pivot(duration_s: float = 30.0, rate_hz: float = 100.0) -> Inputs:
    """Pivot turns u_l = -u_r: left pivot at 1 m/s, a stop, then a right pivot at 1.5 m/s."""
    t = _times(duration_s, rate_hz)
    ur = np.select([t < 1, t < 12, t < 15, t < 27], [0.0, 1.0, 0.0, -1.5], 0.0)
    return t, -ur, ur


def reverse(duration_s: float = 30.0, rate_hz: float = 100.0) -> Inputs:
    """Forward left turn, straight reversing, a reversing right turn, a stop."""
    t = _times(duration_s, rate_hz)
    ul = np.select([t < 10, t < 20, t < 27], [2.0, -2.0, -1.0], 0.0)
    ur = np.select([t < 10, t < 20, t < 27], [2.5, -2.0, -1.6], 0.0)
    return t, ul, ur


def circle(duration_s: float = 30.0, rate_hz: float = 100.0, speed_mps: float = 2.6,
           delta_mps: float = 0.6) -> Inputs:
    """Steady left circle: u_l = speed - delta/2, u_r = speed + delta/2 from t = 0."""
    t = _times(duration_s, rate_hz)
    return t, np.full_like(t, speed_mps - delta_mps / 2), np.full_like(t, speed_mps + delta_mps / 2)


def random_steps(duration_s: float = 30.0, rate_hz: float = 100.0, seed: int = 0,
                 max_speed_mps: float = 5.0, hold_s: tuple[float, float] = (0.5, 3.0)) -> Inputs:
    """Independent random steps of each track speed, uniform in +-max_speed_mps, each held for a
    random time uniform in hold_s: starts, stops, reversals and spins in every combination."""
    rng = np.random.default_rng(seed)
    t = _times(duration_s, rate_hz)
    ul = np.empty_like(t)
    ur = np.empty_like(t)
    i = 0
    while i < t.size:
        k = max(1, int(rng.uniform(*hold_s) * rate_hz))
        ul[i:i + k], ur[i:i + k] = rng.uniform(-max_speed_mps, max_speed_mps, 2)
        i += k
    return t, ul, ur


#: The regimes the integrator must handle (issue: starts, stops, one track braked, pivot turns,
#: reversing, random steps up to +-5 m/s), 30 s each.
ACCURACY_SCENARIOS: dict[str, Callable[..., Inputs]] = {
    "start_stop": start_stop,
    "braked_track": braked_track,
    "pivot": pivot,
    "reverse": reverse,
    "circle": circle,
    "random_steps": random_steps,
}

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
    """Rest, straight at 4 m/s from 1 s, a full stop at 12 s, 2 m/s from 18 s, stop at 26 s."""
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


#: The regimes the integrator must handle (starts, stops, one track braked, pivot turns,
#: reversing, random steps up to +-5 m/s), 30 s each.
ACCURACY_SCENARIOS: dict[str, Callable[..., Inputs]] = {
    "start_stop": start_stop,
    "braked_track": braked_track,
    "pivot": pivot,
    "reverse": reverse,
    "circle": circle,
    "random_steps": random_steps,
}


# -- driving scenarios for bags (50 Hz samples) ----------------------------------------------

def _smooth_step(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _bump(t: np.ndarray, t0: float, t1: float, ramp: float = 1.5) -> np.ndarray:
    return _smooth_step(t, t0, t0 + ramp) - _smooth_step(t, t1 - ramp, t1)


def drive_circle(rate_hz: float = 50.0, speed_mps: float = 2.6, radius_m: float = 12.0,
                 duration_s: float = 60.0, tread_m: float = 1.64) -> Inputs:
    """Steady left circle: centroid speed ``speed_mps`` on a kinematic radius ``radius_m``
    (u = v -+ B v / 2R), reached in a 3 s ramp."""
    t = _times(duration_s, rate_hz)
    v = speed_mps * _smooth_step(t, 0.0, 3.0)
    d = tread_m * v / radius_m
    return t, v - d / 2, v + d / 2


def drive_general(rate_hz: float = 50.0) -> Inputs:
    """The shape of the paper's sand drive (Fig. 9): accelerations, decelerations and turns
    both ways, about 490 m at a mean 4.6 m/s over 107 s."""
    t = _times(107.0, rate_hz)
    v = 0.93 * (5.4 * _smooth_step(t, 0, 8) - 1.8 * _bump(t, 30, 48, 4)
                + 0.9 * _bump(t, 55, 80, 4) - 5.4 * _smooth_step(t, 100, 107))
    d = (0.55 * _bump(t, 12, 24) - 0.75 * _bump(t, 33, 45) + 0.9 * _bump(t, 52, 58)
         - 0.5 * _bump(t, 62, 76) + 0.7 * _bump(t, 84, 96))
    return t, v - d / 2, v + d / 2


def drive_braked_turn(rate_hz: float = 50.0) -> Inputs:
    """The shape of the paper's cement run (Fig. 11): low-speed, small-radius turning with one
    track braked at times, about 244 s at a mean 0.68 m/s."""
    t = _times(244.0, rate_hz)
    phase = t % 40.0
    ul = np.select([phase < 8, phase < 14, phase < 22, phase < 34],
                   [0.0, 0.9, 1.3, 0.55], 0.75)
    ur = np.select([phase < 8, phase < 14, phase < 22, phase < 34],
                   [1.3, 0.9, 0.0, 0.85], 0.75)
    ramp = _smooth_step(t, 0.0, 2.0) * (1.0 - _smooth_step(t, 242.0, 244.0))
    return t, ul * ramp, ur * ramp


def drive_pivot(rate_hz: float = 50.0) -> Inputs:
    """Pivot turns in place (u_l = -u_r) both ways, with pauses; 40 s."""
    t = _times(40.0, rate_hz)
    w = 1.0 * _bump(t, 2, 14) - 1.4 * _bump(t, 20, 34)
    return t, -w, w


def drive_stop_and_go(rate_hz: float = 50.0) -> Inputs:
    """Five starts to 3 m/s and full stops, slight turns; 60 s."""
    t = _times(60.0, rate_hz)
    v = sum(3.0 * _bump(t, 2 + 11 * k, 10 + 11 * k, 2.0) for k in range(5))
    d = 0.3 * np.sin(0.3 * t) * v / 3.0
    return t, v - d / 2, v + d / 2


def drive_reverse(rate_hz: float = 50.0) -> Inputs:
    """Forward, a stop, reversing straight and in a turn, forward again; 50 s."""
    t = _times(50.0, rate_hz)
    v = 2.5 * _bump(t, 1, 12) - 2.0 * _bump(t, 15, 35) + 1.5 * _bump(t, 38, 49)
    d = -0.5 * _bump(t, 24, 33) + 0.4 * _bump(t, 5, 10)
    return t, v - d / 2, v + d / 2


DRIVES: dict[str, Callable[..., Inputs]] = {
    "circle": drive_circle, "general": drive_general, "braked_turn": drive_braked_turn,
    "pivot": drive_pivot, "stop_and_go": drive_stop_and_go, "reverse": drive_reverse,
}

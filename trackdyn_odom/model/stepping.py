"""Fixed-rate stepping of both models from timestamped track-speed samples (no ROS inside).

The node and the offline bag replay share this class, so a replay is the node's computation.
Time is an integer count of nanoseconds on one clock (the node clock, wall or simulated).

* ``advance_to(t_ns)`` integrates exactly the clock time elapsed since the last call, in whole
  steps of ``dt = 1/rate_hz`` on the grid of multiples of dt, carrying the remainder: the
  trajectory does not depend on how often it is called (rcl timers skip missed periods, /clock
  may come at 40 Hz).
* The track speeds are held from each sample to the next (zero-order hold); each step uses the
  mean of that held signal over the step, which is the held value itself when samples fall on
  step boundaries. Samples received between two calls still act at their own time, and the
  result is continuous in the sample times (1 ms of delivery jitter moves it by 1 ms, not by a
  whole step).
* A track whose last sample is older than ``input_timeout_s`` (or that has none yet) makes the
  inputs stale: the pose is held and the twist is zero until fresh samples arrive. A silent
  interval (a time gap in a bag, a clock stepped forward by months) is one stale run whatever
  its length: constant time and memory, no step materialised. The first step after an outage
  takes a side's new speed from its first new sample on, not the speed held from before.
* A clock that goes backwards resets both models to the origin (``reset_on_time_jump``; else
  the pose is kept and stepping restarts on the new time grid).
* Each model carries its planar pose covariance (:mod:`.covariance`), propagated with its steps,
  held with its pose, reset with it.
* The sample queue is bounded: samples with the same time and side replace each other (exact:
  only the last one acts), and beyond :data:`MAX_PENDING_SAMPLES` new samples are refused (a
  clock that stopped while samples keep coming).
* With ``heading_source: imu`` the gyro (:meth:`add_gyro`, :class:`.gyro.GyroInput`) gives both
  models' heading: each step's yaw rate is the held, bias-corrected gyro's mean over the step,
  the published pose integrates the model's own body velocity along that heading, and the
  dynamics model's yaw-rate state is pulled towards the gyro (:func:`.gyro.run_observed`). A
  step without a fresh good reading uses the model's own yaw rate: the pose stays continuous.
  :meth:`state_of` is what is published, either way.
"""
from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .covariance import PoseCovariance
from . import detmath as dm
from .gyro import GyroInput, observer_gain, run_observed
from .models import DynamicsModel, KinematicModel
from .parameters import NodeSettings, Parameters

NS = 1_000_000_000
#: At most this many samples wait for their steps (2 s at 10 kHz, about 2 MB).
MAX_PENDING_SAMPLES = 20_000


@dataclass
class AdvanceResult:
    """What one :meth:`FixedRateStepper.advance_to` did."""

    steps: int                 # model steps integrated
    stale_steps: int           # steps skipped because the inputs were stale
    clock_jumped_back: bool    # time went backwards (models reset with reset_on_time_jump)
    became_stale: bool         # inputs turned stale during this call
    became_fresh: bool         # inputs recovered during this call


class FixedRateStepper:
    """Both models stepped at a fixed rate from timestamped track speeds [m/s]."""

    def __init__(self, params: Parameters, rate_hz: float = 100.0,
                 input_timeout_s: float = 0.5, settings: Optional[NodeSettings] = None) -> None:
        """``settings`` gives the covariances and ``reset_on_time_jump`` (defaults: the node's
        defaults); ``rate_hz`` and ``input_timeout_s`` are given on their own."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}: must be a positive number")
        cfg = settings if settings is not None else NodeSettings()
        self.dynamics = DynamicsModel(params, rate_hz)
        self.kinematic = KinematicModel(params, rate_hz)
        self.dt_ns = int(round(NS / rate_hz))
        self.input_timeout_ns = int(round(input_timeout_s * NS))
        self.reset_on_time_jump = cfg.reset_on_time_jump
        self.gyro: Optional[GyroInput] = None
        if cfg.heading_source == "imu":
            self.gyro = GyroInput.from_settings(cfg, cfg.imu_yaw_scale)
        #: with ``terrain_select: auto`` and the models' own heading: the gyro the terrains
        #: are compared with (the same bias and freshness rules), not the heading's
        self.terrain_gyro: Optional[GyroInput] = None
        if cfg.terrain_select == "auto" and self.gyro is None:
            self.terrain_gyro = GyroInput.from_settings(cfg, cfg.imu_yaw_scale)
        self._half_tread_m = 0.5 * params.vehicle.tread_m
        self._gain = observer_gain(self.dt_ns / NS, cfg.imu_observer_time_s)
        #: the published (x, y, θ, v_x, v_y, ω) of each model with the gyro's heading
        self._fused = [np.zeros(6), np.zeros(6)]
        self.gyro_used = False             # the last step took its heading from the gyro
        self.dynamics_cov, self.kinematic_cov = self._covariances(cfg)
        #: called with (u_l, u_r, gyro rates, gyro fresh) of every run of fresh steps (the
        #: automatic terrain choice steps its models from the same inputs); None: nobody
        self.observer: Optional[Callable[[np.ndarray, np.ndarray, Optional[list[float]],
                                          Optional[list[bool]]], None]] = None
        self._events: list[tuple[int, int, float]] = []   # (t_ns, side, u_mps), time order
        self._held = [0.0, 0.0]
        self._last_sample_ns: list[Optional[int]] = [None, None]
        self._t_ns: Optional[int] = None                    # time of the next step start
        self.stale = True
        self.total_steps = 0

    def _covariances(self, cfg: NodeSettings) -> tuple[PoseCovariance, PoseCovariance]:
        """Both models' pose covariances from the twist noise of ``cfg``."""
        dyn_twist = list(cfg.twist_covariance_diagonal)
        kin_twist = list(cfg.kinematic_twist_covariance_diagonal)
        dyn_scale = list(cfg.twist_scale_error)
        kin_scale = list(cfg.kinematic_twist_scale_error)
        if self.gyro is not None:
            # the heading's error is the gyro's, not the model's: so is the ω variance
            dyn_twist[5] = kin_twist[5] = cfg.imu_yaw_rate_variance
            # the gyro's scale is calibrated (imu_yaw_scale): no tread error reaches the heading
            dyn_scale[1] = kin_scale[1] = 0.0
        dt_s, half = self.dt_ns / NS, self._half_tread_m
        return (PoseCovariance(cfg.pose_covariance_diagonal, dyn_twist,
                               cfg.twist_error_correlation_s, dt_s, half, dyn_scale,
                               cfg.twist_scale_correlation_s),
                PoseCovariance(cfg.pose_covariance_diagonal, kin_twist,
                               cfg.kinematic_twist_error_correlation_s, dt_s, half, kin_scale,
                               cfg.kinematic_twist_scale_correlation_s))

    def switch_terrain(self, params: Parameters, settings: NodeSettings) -> None:
        """Both models on new terrain values (``params``: the same vehicle, other
        ``terrain.*``/``kinematic.*``) and twist noise (``settings``), from the current step
        boundary on. Pose, heading, twist, the gyro's bias and the covariance carry on: the
        covariance reached so far (its twist-noise and scale-error parts together) is where
        the new noise grows from."""
        self.dynamics.set_parameters(params)
        self.kinematic.set_parameters(params)
        new = self._covariances(settings)
        for old, cov in zip((self.dynamics_cov, self.kinematic_cov), new):
            cov.continue_from(old)
        self.dynamics_cov, self.kinematic_cov = new

    def warm_up(self) -> None:
        """Load (or compile) every numba kernel a step uses now rather than in the first
        control cycle (a cold cache compiles for seconds: inputs would be lost meanwhile)."""
        self.dynamics_cov.propagate(self.dynamics.run(np.zeros(1), np.zeros(1)))
        self.kinematic_cov.propagate(self.kinematic.run(np.zeros(1), np.zeros(1)))
        dm.cos(0.0), dm.sin(0.0)        # the gyro path's, called from Python
        self.reset()

    # -- the gyro (heading_source: imu) ---------------------------------------------------
    def add_gyro(self, t_ns: int, w_radps: float) -> str:
        """A gyro reading [rad/s] about the vehicle's +z at ``t_ns``; '' when taken, else why
        it was refused ('not_finite', 'saturated', 'jump'; 'unused' without
        ``heading_source: imu``). The bias is learnt at a *measured* standstill: the track
        speeds at the reading's time are the newest samples of each side, unknown (NaN, never
        still) for a side that has sent none yet or whose newest is older than the input
        timeout: a gyro that turns before the speed driver is up is no bias."""
        gyro = self.gyro if self.gyro is not None else self.terrain_gyro
        if gyro is None:
            return "unused"
        speeds = list(self._held)
        times = list(self._last_sample_ns)
        seen = [False, False]
        for te, side, u in reversed(self._events):
            if not seen[side]:
                speeds[side], times[side], seen[side] = u, te, True
                if seen[0] and seen[1]:
                    break
        for side in (0, 1):
            t_side = times[side]
            if t_side is None or int(t_ns) - t_side > self.input_timeout_ns:
                speeds[side] = math.nan
        return gyro.add(t_ns, w_radps, speeds[0], speeds[1])

    def state_of(self, model: str) -> tuple[float, float, float, float, float, float]:
        """What is published for ``model`` ('dynamics' or 'kinematic'): (x, y, θ) in odom and
        (v_x, v_y, ω) in base_link; with the gyro, its heading (see the module docstring)."""
        k = 0 if model == "dynamics" else 1
        if self.gyro is not None:
            f = self._fused[k]
            return (float(f[0]), float(f[1]), float(f[2]), float(f[3]), float(f[4]),
                    float(f[5]))
        m = self.dynamics if k == 0 else self.kinematic
        return m.pose_twist()

    # -- inputs --------------------------------------------------------------------------
    def add_sample(self, t_ns: int, side: int, u_mps: float) -> bool:
        """A track speed [m/s] for ``side`` (0 left, 1 right) received at ``t_ns``.

        Returns False when the queue is full (:data:`MAX_PENDING_SAMPLES`): the sample is not
        taken. A sample older than the last one is moved to its time (arrival order wins).
        """
        if not math.isfinite(u_mps):
            raise ValueError(f"track speed {u_mps!r} is not finite")
        events = self._events
        t_ns = int(t_ns)
        if events and t_ns <= events[-1][0]:
            t_ns = events[-1][0]            # keep time order; arrival order wins
            # same time and side: only the last sample acts, so it replaces the earlier one
            for j in (-1, -2):
                if len(events) >= -j and events[j][0] == t_ns and events[j][1] == side:
                    events[j] = (t_ns, side, float(u_mps))
                    return True
        if len(events) >= MAX_PENDING_SAMPLES:
            return False
        events.append((t_ns, side, float(u_mps)))
        return True

    @property
    def pending_samples(self) -> int:
        """Samples waiting for their steps."""
        return len(self._events)

    def has_samples_between(self, start_ns: int, end_ns: int) -> bool:
        """A pending sample is stamped in (start_ns, end_ns]: the clock moved with data there
        (a late burst of /clock ticks under load), it did not jump over the interval."""
        i = bisect.bisect_right(self._events, start_ns, key=lambda e: e[0])
        return i < len(self._events) and self._events[i][0] <= end_ns

    def input_age_s(self, now_ns: int) -> tuple[Optional[float], Optional[float]]:
        """Age [s] of the last sample of each track at ``now_ns`` (None: never received)."""
        latest = list(self._last_sample_ns)
        seen = [False, False]
        for t, side, _ in reversed(self._events):       # the newest sample of each side
            if not seen[side]:
                latest[side], seen[side] = t, True
                if seen[0] and seen[1]:
                    break
        left, right = (None if t is None else max(0.0, (now_ns - t) / NS) for t in latest)
        return left, right

    # -- time ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Both models back to the origin, at rest, with their initial covariance; inputs and
        clock kept."""
        self.dynamics.reset()
        self.kinematic.reset()
        self.dynamics_cov.reset()
        self.kinematic_cov.reset()
        for f in self._fused:
            f[:] = 0.0

    def jump_forward(self, now_ns: int) -> AdvanceResult:
        """The clock jumped forwards to ``now_ns`` (the caller tells: the stepper cannot tell
        a jump from a silence). No time passed in the gap, so no step is integrated in it,
        not even the ones the last samples would still have made fresh: the step grid moves to
        ``now_ns`` at once, the inputs become stale (pose held, twist zero) and, with
        ``reset_on_time_jump``, both models are reset. Constant time, whatever the gap."""
        res = AdvanceResult(0, 0, False, False, False)
        events, held, last = self._events, self._held, self._last_sample_ns
        i = 0
        while i < len(events) and events[i][0] <= now_ns:    # samples from before the jump
            te, side, u = events[i]
            held[side] = u
            last[side] = te
            i += 1
        del events[:i]
        new_t = now_ns - now_ns % self.dt_ns
        if self._t_ns is not None:
            res.stale_steps = max(0, (new_t - self._t_ns) // self.dt_ns)
        self._t_ns = new_t
        res.became_stale = not self.stale
        self.stale = True
        self._stop()
        if self.reset_on_time_jump:
            self.reset()
        return res

    def _stop(self) -> None:
        """Both models stop: pose held, twist zero (and the dynamics restarts from rest)."""
        self.dynamics.stop()
        self.kinematic.stop()
        for f in self._fused:
            f[3:] = 0.0

    def advance_to(self, now_ns: int) -> AdvanceResult:
        """Integrate every whole step that starts and ends at or before ``now_ns``."""
        jumped = False
        if self._t_ns is None:
            # steps on the clock's dt grid, from the first sample if one came before this call
            start = min([now_ns] + [e[0] for e in self._events[:1]])
            self._t_ns = start - start % self.dt_ns
        elif now_ns < self._t_ns - self.dt_ns:
            jumped = True
            if self.reset_on_time_jump:
                self.reset()
            self._events = [e for e in self._events if e[0] <= now_ns]
            self._last_sample_ns = [None if t is None or t > now_ns else t
                                    for t in self._last_sample_ns]
            self._t_ns = now_ns - now_ns % self.dt_ns
        res = AdvanceResult(0, 0, jumped, False, False)
        t_first = self._t_ns
        ul, ur, fresh, count = self.schedule(now_ns)
        if ul:
            self._run(ul, ur, fresh, count, res, t_first)
        return res

    def _is_stale(self, side: int, t_ns: int) -> bool:
        last = self._last_sample_ns[side]
        return last is None or t_ns - last > self.input_timeout_ns

    def schedule(self, now_ns: int) -> tuple[list[float], list[float], list[bool], list[int]]:
        """The inputs (u_l, u_r) [m/s], freshness and length of every whole step up to
        ``now_ns``, consuming the samples and advancing time, without running the models
        (advance_to runs them; calibration runs them many times over one schedule).

        Fresh entries are one step each; a stale entry stands for ``count`` steps (a silent
        interval is one entry, whatever its length).
        """
        if self._t_ns is None:
            start = min([now_ns] + [e[0] for e in self._events[:1]])
            self._t_ns = start - start % self.dt_ns
        n = max(0, (now_ns - self._t_ns) // self.dt_ns)
        if n == 0:
            return [], [], [], []
        ul: list[float] = []
        ur: list[float] = []
        fresh: list[bool] = []
        count: list[int] = []
        i = 0
        events = self._events
        held, last = self._held, self._last_sample_ns
        dt, timeout = self.dt_ns, self.input_timeout_ns
        t0 = self._t_ns
        left = n
        while left > 0:
            while i < len(events) and events[i][0] <= t0:     # samples up to the step start
                te, side, u = events[i]
                held[side] = u
                last[side] = te
                i += 1
            t1 = t0 + dt
            t_next = events[i][0] if i < len(events) else now_ns
            if (self._is_stale(0, t1) or self._is_stale(1, t1)) and t_next >= t1 + dt:
                # silent and stale until the step holding the next sample: one entry
                k = min(left, max(1, (t_next - t0) // dt))
                ul.append(held[0])
                ur.append(held[1])
                fresh.append(False)
                count.append(int(k))
                t0 += k * dt
                left -= k
                continue
            # a side coming back from an outage: its new speed from its first new sample on,
            # not the speed held from before the outage
            seen = [False, False]
            for j in range(i, len(events)):
                te, side, u = events[j]
                if te >= t1:
                    break
                if not seen[side] and self._is_stale(side, te):
                    held[side] = u
                seen[side] = True
            # mean of the held signal over [t0, t1): samples inside the step count from their
            # own time, so the result is continuous in the sample times
            acc_l, acc_r = held[0] * dt, held[1] * dt
            while i < len(events) and events[i][0] < t1:
                te, side, u = events[i]
                if side == 0:
                    acc_l += (u - held[0]) * (t1 - te)
                else:
                    acc_r += (u - held[1]) * (t1 - te)
                held[side] = u
                last[side] = te
                i += 1
            ul.append(acc_l / dt)
            ur.append(acc_r / dt)
            fresh.append(last[0] is not None and last[1] is not None
                         and t1 - last[0] <= timeout and t1 - last[1] <= timeout)
            count.append(1)
            t0 = t1
            left -= 1
        del events[:i]
        self._t_ns = t0
        return ul, ur, fresh, count

    def _run(self, ul: list[float], ur: list[float], fresh: list[bool], count: list[int],
             res: AdvanceResult, t_first: Optional[int] = None) -> None:
        a = 0
        t_seg = t_first if t_first is not None else 0     # start time of entry a [ns]
        while a < len(fresh):                    # contiguous runs of fresh / stale steps
            b = a + 1
            while b < len(fresh) and fresh[b] == fresh[a]:
                b += 1
            if fresh[a]:
                if self.stale:
                    res.became_fresh = True
                self.stale = False
                seg_l, seg_r = ul[a:b], ur[a:b]
                u_l, u_r = np.array(seg_l), np.array(seg_r)
                if self.gyro is None:
                    # the steps' means of finite samples are finite unless they overflow
                    # (a finite sum: all finite), which the checked run refuses
                    if math.isfinite(sum(seg_l) + sum(seg_r)):
                        self.dynamics_cov.propagate(self.dynamics.rows_trusted(u_l, u_r))
                        self.kinematic_cov.propagate(self.kinematic.rows_trusted(u_l, u_r))
                    else:
                        self.dynamics_cov.propagate(self.dynamics.run(u_l, u_r))
                        self.kinematic_cov.propagate(self.kinematic.run(u_l, u_r))
                    if self.observer is not None:
                        tg = self.terrain_gyro
                        w, ok = tg.steps(t_seg, self.dt_ns, u_l.size) if tg is not None \
                            else (None, None)
                        self.observer(u_l, u_r, w, ok)
                else:
                    self._run_with_gyro(u_l, u_r, t_seg)
                res.steps += b - a
            else:
                if not self.stale:
                    res.became_stale = True
                self.stale = True
                # pose held, twist zero (and the dynamics restarts from rest); so is the
                # covariance (while stale it is published inflated: the node's business)
                self._stop()
                res.stale_steps += sum(count[a:b])
            t_seg += sum(count[a:b]) * self.dt_ns
            a = b
        self.total_steps += res.steps

    def _run_with_gyro(self, u_l: np.ndarray, u_r: np.ndarray, t_seg: int) -> None:
        """Fresh steps from ``t_seg`` with the gyro's heading where it has a fresh reading
        (:func:`.gyro.fused_rows`, written out for the few steps of a timer call)."""
        assert self.gyro is not None
        w, ok = self.gyro.steps(t_seg, self.dt_ns, u_l.size)
        if self.observer is not None:
            self.observer(u_l, u_r, w, ok)
        gains = [self._gain if o else 0.0 for o in ok]
        rows_d = run_observed(self.dynamics, u_l, u_r, w, np.asarray(gains))
        rows_k = self.kinematic.run(u_l, u_r)
        dt_s = self.dt_ns / NS
        for f, rows, cov in ((self._fused[0], rows_d, self.dynamics_cov),
                             (self._fused[1], rows_k, self.kinematic_cov)):
            x, y, th = float(f[0]), float(f[1]), float(f[2])
            cov.hold((x, y, th))
            fused = rows.copy()
            for k in range(rows.shape[0]):
                rate = w[k] if ok[k] else float(rows[k, 5])   # no fresh gyro: the model's own
                th_end = th + rate * dt_s
                th_mid = th_end - 0.5 * rate * dt_s
                c, s = dm.cos(th_mid), dm.sin(th_mid)
                vx, vy = float(rows[k, 3]), float(rows[k, 4])
                x += (c * vx - s * vy) * dt_s
                y += (s * vx + c * vy) * dt_s
                th = th_end
                fused[k, 0], fused[k, 1], fused[k, 2], fused[k, 5] = x, y, th, rate
            cov.propagate(fused)
            f[:] = fused[-1]
        self.gyro_used = bool(ok[-1])

    @property
    def time_ns(self) -> Optional[int]:
        """Start time of the next step (the time the published state refers to)."""
        return self._t_ns


def warm_up_kernels() -> float:
    """Load, or compile into the numba cache, every kernel the node and the tools step with
    (the dynamics model, the kinematic baseline, both covariances); returns the seconds it
    took. ``trackdyn-odom warmup`` runs it once after an install, so that a vehicle's first
    start loads instead of compiling."""
    t0 = time.monotonic()
    FixedRateStepper(Parameters()).warm_up()
    return time.monotonic() - t0


class PositionDifferentiator:
    """Speed [rad/s] of one joint from its positions [rad]: Δposition / Δt between messages.

    The speed is the mean over the interval that ends at the new message, timed at it (so the
    distance the stepper integrates is the distance the encoder measured, for even sampling).
    Robust to what encoders and drivers do:

    * a driver that wraps the position into ±π (or [0, 2π)): a jump of about 2π between two
      positions that both lie within ±2π is a wrap when the wrapped change is a plausible speed;
    * a reset (driver restart, encoder zeroed) or any other implausible jump: no speed, the new
      position is the new baseline;
    * a duplicate or older stamp: ignored; a gap longer than ``max_gap_ns``: new baseline, no
      speed (an outage is not averaged into one sample).
    """

    def __init__(self, max_speed_radps: float, max_gap_ns: int) -> None:
        self.max_speed_radps = float(max_speed_radps)
        self.max_gap_ns = int(max_gap_ns)
        self._last: Optional[tuple[int, float]] = None

    def reset(self) -> None:
        self._last = None

    def update(self, t_ns: int, position_rad: float) -> tuple[Optional[float], str]:
        """(speed [rad/s] or None, why none: '' | 'first' | 'stamp' | 'gap' | 'jump')."""
        t_ns = int(t_ns)
        last = self._last
        if last is None:
            self._last = (t_ns, position_rad)
            return None, "first"
        t0, p0 = last
        dt_ns = t_ns - t0
        if dt_ns <= 0:
            return None, "stamp"
        self._last = (t_ns, position_rad)
        if dt_ns > self.max_gap_ns:
            return None, "gap"
        dt = dt_ns / NS
        d = position_rad - p0
        limit = self.max_speed_radps * dt
        if abs(d) <= limit:
            return d / dt, ""
        wrapped = math.remainder(d, 2.0 * math.pi)
        if abs(p0) <= 2.0 * math.pi + 1e-6 and abs(position_rad) <= 2.0 * math.pi + 1e-6 \
                and abs(wrapped) <= limit:
            return wrapped / dt, ""
        return None, "jump"

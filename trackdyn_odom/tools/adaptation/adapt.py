"""Online calibration while a position reference is available, and its offline twin.

The vehicles this package serves have GNSS/INS or lidar localisation most of the time and need
odometry when it drops out; terrain changes from field to field. While a reference is there,
the last ``window_s`` seconds of sprocket samples and reference poses are kept and, every
``period_s``, the calibrated set is re-fitted on that window with :func:`calibration.calibrate`
(the same residuals and parameters as ``calibrate``), warm-started from the values in use.

A new set is accepted only if it does no harm:

* each parameter moves at most ``max_step`` of its fit range per update from the value in use,
  and stays within ``max_drift`` of its fit range around the *calibrated* value (the set the
  node started with): the fit's values are clamped so, and the clamped set is what is judged;
* it lowers the window's cost on the part of the window it was fitted to, and *significantly*
  on its most recent ``validate_fraction``, which the fit never saw: the per-residual
  improvement d = r_old² − r_new² there must have a mean at least ``min_significance``
  standard errors above zero (a paired test: a 0.1–1 % lower cost on a noisy window is not an
  improvement; on the Warthog drives accepting those made the values random-walk);
* it is well conditioned (every fitted parameter excited, finite uncertainty; a parameter the
  window does not determine keeps its current value) and lies inside its fit range.

Else the old set stays and the rejection is counted with its reason. The reference never moves the
odometry: accepted sets switch in at a step boundary and the pose carries on (fusing is
robot_localization's job). A reference that is not plausible — non-finite, jumping faster than
the vehicle can move, or travelling a path that the wheel speeds cannot explain — is dropped
or makes its window unusable, so garbage never reaches the parameters.

:class:`Adapter` is the engine shared by the node (a worker process, so the fit never blocks
the stepping timer) and :func:`outage_replay`, the offline twin behind ``replay --adapt
--outage`` and ``evaluate --outage``.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from ...model.models import DynamicsModel, KinematicModel
from ...model.parameters import NODE_SPEC_BY_NAME, NodeSettings, Parameters
from ...model.stepping import NS
from ..io.bagio import BagData, BagError, Samples, Truth, teleport
from ..fitting.calibration import (BOUNDS, DEFAULT_FIT, KINEMATIC_FIT, FitResult, Run, calibrate,
                                   model_at_truth, objective_cost, prepare, run_model, run_rows,
                                   scaled_residuals)
from ..fitting.latency import GRID_HZ as LAG_GRID_HZ
from ..fitting.latency import estimate_truth_delay_s, shift_truth
from ..metrics.replay import path_length

__all__ = ["AdaptSettings", "Adapter", "NEW_FRAME_REFERENCES", "Outcome", "WindowBuffer",
           "confirm", "distance_ratio", "frozen_warnings", "lag_beyond_s", "outage_replay",
           "outage_metrics", "outage_report", "parse_outage", "reference_fault",
           "reference_lag_s", "refit", "refit_models", "significance"]


def _node_default(name: str) -> Any:
    return NODE_SPEC_BY_NAME[name].default


@dataclass(frozen=True)
class AdaptSettings:
    """How the online fit runs; window, period and speed limit are the node's parameters
    (:meth:`from_node`), the rest fixed choices of this module."""

    window_s: float = _node_default("adapt_window_s")      # data the fit sees
    period_s: float = _node_default("adapt_period_s")      # time between fits
    min_window_s: float = 10.0        # no fit on less reference than this
    settle_s: float = 3.0             # the window's model starts at rest: skip its start
    max_evaluations: int = 40         # model runs per fit (bounds the CPU per period)
    objective: str = "rates"          # calibration.OBJECTIVES
    max_speed_mps: float = _node_default("max_track_speed_mps")   # faster reference: garbage
    validate_fraction: float = 0.3    # the window's most recent part, held out of the fit
    min_significance: float = 2.0     # held-out improvement, in standard errors (paired)
    max_step: float = 0.15            # per update, as a fraction of each fit range
    max_drift: float = 0.25           # from the calibrated value, as a fraction of the range
    dynamics_fit: tuple[str, ...] = DEFAULT_FIT
    kinematic_fit: Optional[tuple[str, ...]] = None   # default: the baseline's own set
    reference: str = _node_default("adapt_reference")     # pose | gyro | both
    #: a set that passed its window is switched in only once it is also better on this much
    #: reference that came after its window [s] (0: at once, as before)
    confirm_s: float = 5.0
    #: estimate the pose reference's lag behind the wheel speeds in each window and remove it
    #: (the median over the last ``lag_history`` windows) before fitting and scoring
    remove_lag: bool = True
    max_lag_s: float = 1.0
    lag_history: int = 12
    #: a pose reference's path may be at most this many times the tracks' travel: the largest
    #: speed multiplier a calibration can take (its fit range); a longer path is no slip but
    #: a reference in other units, and freezes the adaptation
    max_distance_ratio: float = BOUNDS["kinematic.left_speed_multiplier"][1]
    #: the track travel [m] below which that ratio is not judged (position noise lengthens a
    #: short path: 2 cm of noise at 1 Hz adds about 2 m a minute)
    min_ratio_travel_m: float = 10.0
    #: the time constant [s] with which, while no reference comes, each set in use relaxes
    #: back towards the calibrated set (exponentially, from the last reference on; None:
    #: ``window_s``, the span of reference an accepted set was judged on and so the time over
    #: which its evidence is recent; ``math.inf``: never)
    relax_time_s: Optional[float] = None
    #: the least relative cost drop, on the held-out part and on the later reference, that
    #: counts as better: the harmful walks on long drives were 0.1-5 % steps, a changed
    #: terrain is a 50-90 % drop (set from those, not tuned on a drive; doc/adaptation.md)
    min_improvement: float = 0.1

    @classmethod
    def from_node(cls, cfg: NodeSettings) -> "AdaptSettings":
        """The settings the node parameters give (the node and the offline twin alike)."""
        return cls(window_s=cfg.adapt_window_s, period_s=cfg.adapt_period_s,
                   max_speed_mps=cfg.max_track_speed_mps, reference=cfg.adapt_reference)

    @property
    def relax_s(self) -> float:
        """:attr:`relax_time_s`, its default resolved [s]."""
        return self.window_s if self.relax_time_s is None else self.relax_time_s

    @property
    def fit_objective(self) -> str:
        """The objective of the fits: the gyro's with the gyro alone (no position)."""
        return "gyro" if self.reference == "gyro" else self.objective


@dataclass
class Outcome:
    """One refit of one model: accepted or not, why, and the window cost before and after."""

    model: str
    accepted: bool
    reason: str
    params: Parameters
    cost_before: float = math.nan
    cost_after: float = math.nan
    values: dict[str, float] = field(default_factory=dict)
    #: passed every test on its window; ``params`` is the candidate, switched in once it is
    #: confirmed on later reference (:attr:`AdaptSettings.confirm_s`)
    pending: bool = False
    fitted_to_ns: int = 0                  # the end of the window the set was fitted on
    #: this window's estimate of the reference's lag [s] (None: not determined), and the lag
    #: removed from the window (the median of the recent estimates)
    lag_s: Optional[float] = None
    lag_removed_s: float = 0.0
    #: the decision on the previous candidate taken in the same period, before this fit
    confirmation: Optional["Outcome"] = None
    #: no fit this period: the last candidate still waits for later reference
    waiting: bool = False
    #: no fit and no confirmation this period: the reference cannot be used as it is (a lag
    #: beyond what the adaptation measures, or a path in other units); ``reason`` says why
    frozen: bool = False
    #: a lag found beyond ``max_lag_s`` [s] (the adaptation frozen), or None
    lag_beyond_s: Optional[float] = None


#: consistent reference poses in a row, each a jump from the window's reference, after which
#: their place is taken as a new reference frame (10: 1 s of a 10 Hz reference)
NEW_FRAME_REFERENCES = 10


class WindowBuffer:
    """The last ``window_s`` of sprocket samples [m/s], reference poses and (bias-corrected)
    gyro readings [rad/s], at int64 ns. ``reference``: what :meth:`bagdata` hands the fit as
    its truth — the poses (``pose``), the gyro alone (``gyro``: the heading it integrates, no
    position) or the poses with the gyro's yaw rate (``both``)."""

    def __init__(self, window_s: float, max_speed_mps: float = 30.0,
                 reference: str = "pose") -> None:
        self.window_ns = int(window_s * NS)
        self.max_speed_mps = max_speed_mps
        self.reference = reference
        self._samples: tuple[deque, deque] = (deque(), deque())
        self._ref: deque = deque()
        self._gyro: deque = deque()
        self.rejected_reference = 0
        #: poses refused as a jump from the window's reference that agree with each other:
        #: the start of a new frame if :data:`NEW_FRAME_REFERENCES` of them come in a row
        self._jumped: list[tuple[int, float, float, float]] = []
        self.frame_changes = 0
        #: (time [ns], jump [m]) of the last new frame taken, or None
        self.last_frame_change: Optional[tuple[int, float]] = None
        #: the times [ns] of the last pose and the last gyro reading accepted (None: none yet)
        self.last_pose_ns: Optional[int] = None
        self.last_gyro_ns: Optional[int] = None

    @property
    def last_reference_ns(self) -> Optional[int]:
        """When the reference the fits use last came [ns]: the pose's, the gyro's, or with
        ``both`` the older of the two; None before any."""
        if self.reference == "gyro":
            return self.last_gyro_ns
        if self.reference == "both":
            if self.last_pose_ns is None or self.last_gyro_ns is None:
                return None
            return min(self.last_pose_ns, self.last_gyro_ns)
        return self.last_pose_ns

    def add_gyro(self, t_ns: int, w_radps: float) -> None:
        if math.isfinite(w_radps) and (not self._gyro or int(t_ns) > self._gyro[-1][0]):
            self._gyro.append((int(t_ns), float(w_radps)))
            self.last_gyro_ns = int(t_ns)
            self._trim(int(t_ns))

    def add_sample(self, t_ns: int, side: int, u_mps: float) -> None:
        if math.isfinite(u_mps):
            self._samples[side].append((int(t_ns), float(u_mps)))
            self._trim(int(t_ns))

    def add_reference(self, t_ns: int, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """Add a reference pose; False (and counted) if it is not plausible."""
        t_ns = int(t_ns)
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad)):
            self.rejected_reference += 1
            return False
        pose = (t_ns, float(x_m), float(y_m), float(yaw_rad))
        if self._ref:
            t0, x0, y0, _ = self._ref[-1]
            if teleport((t_ns - t0) / NS, math.hypot(x_m - x0, y_m - y0), self.max_speed_mps):
                # out of order, or a teleport: refused, unless it is the N-th pose in a row
                # at a new place that the others agree with (a datum change, a relocalised
                # map): that place is then the new frame, else the adaptation would stay
                # frozen for jump / max_speed seconds (9 h for 1000 km)
                in_order = t_ns > t0
                if in_order:
                    if self._jumped:
                        tj, xj, yj, _ = self._jumped[-1]
                        if teleport((t_ns - tj) / NS, math.hypot(x_m - xj, y_m - yj),
                                    self.max_speed_mps):
                            self._jumped.clear()      # not consistent: a new candidate
                    self._jumped.append(pose)
                if not in_order or len(self._jumped) < NEW_FRAME_REFERENCES:
                    self.rejected_reference += 1
                    return False
                jump_m = math.hypot(self._jumped[0][1] - x0, self._jumped[0][2] - y0)
                self._ref.clear()          # the old frame's poses cannot be mixed with these
                self._ref.extend(self._jumped[:-1])
                self._jumped.clear()
                self.frame_changes += 1
                self.last_frame_change = (t_ns, jump_m)
        self._jumped.clear()
        self._ref.append(pose)
        self.last_pose_ns = t_ns
        self._trim(t_ns)
        return True

    def _trim(self, now_ns: int) -> None:
        start = now_ns - self.window_ns
        for q in (*self._samples, self._ref, self._gyro):
            while q and q[0][0] < start:
                q.popleft()

    def clear_reference(self) -> None:
        self._ref.clear()
        self._jumped.clear()

    def reference_span_s(self) -> float:
        """Seconds of reference in the window (the gyro's with ``reference: gyro``; with
        ``both``, the shorter of the two)."""
        def span(q: deque) -> float:
            return (q[-1][0] - q[0][0]) / NS if len(q) > 1 else 0.0
        if self.reference == "gyro":
            return span(self._gyro)
        return min(span(self._ref), span(self._gyro)) if self.reference == "both" \
            else span(self._ref)

    def bagdata(self) -> Optional[BagData]:
        """The window as a bag (the reference as truth), or None without data on both sides."""
        ref_q = self._gyro if self.reference == "gyro" else self._ref
        if not (self._samples[0] and self._samples[1] and len(ref_q) >= 10) or \
                (self.reference == "both" and len(self._gyro) < 2):
            return None
        sides = [Samples(np.array([t for t, _ in q], dtype=np.int64),
                         np.array([u for _, u in q])) for q in self._samples]
        if self.reference == "gyro":
            t = np.array([g[0] for g in self._gyro], dtype=np.int64)
            w = np.array([g[1] for g in self._gyro])
            # the heading the gyro integrates (trapezoids); no position: the gyro objective
            # does not use one
            yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t) / NS)])
            truth = Truth(t, np.zeros(t.size), np.zeros(t.size), yaw, w)
        else:
            ref = np.array([r[1:] for r in self._ref])
            t = np.array([r[0] for r in self._ref], dtype=np.int64)
            omega = None
            if self.reference == "both":
                tg = np.array([g[0] for g in self._gyro], dtype=np.int64)
                omega = np.interp((t - tg[0]) / NS, (tg - tg[0]) / NS,
                                  np.array([g[1] for g in self._gyro]))
            truth = Truth(t, ref[:, 0], ref[:, 1], ref[:, 2], omega)
        start = min(int(sides[0].t_ns[0]), int(sides[1].t_ns[0]), int(truth.t_ns[0]))
        end = max(int(sides[0].t_ns[-1]), int(sides[1].t_ns[-1]), int(truth.t_ns[-1]))
        return BagData(Path("<window>"), sides[0], sides[1], truth, {}, start, end)


def _fit_names(model: str, params: Parameters, settings: AdaptSettings) -> list[str]:
    if model == "dynamics":
        return list(settings.dynamics_fit)
    return list(settings.kinematic_fit or KINEMATIC_FIT[params.kinematic.model])


def _track_travel_m(window: BagData) -> float:
    """The distance the tracks' mean speed travels over the window [m] (20 Hz, held)."""
    t = np.arange(window.start_ns, window.end_ns, NS // 20, dtype=np.int64)
    held = [s.u_mps[np.clip(np.searchsorted(s.t_ns, t, side="right") - 1, 0, None)]
            for s in (window.left, window.right)]
    return float(np.sum(np.abs(0.5 * (held[0] + held[1]))) * 0.05)


def distance_ratio(window: BagData) -> tuple[float, float]:
    """(the reference's path over the window, one pose a second [m]; the tracks' travel
    [m]). One pose a second: at 5-10 Hz the position noise alone lengthens a path by a
    third (marmotte), at 1 Hz by a few per cent."""
    truth = window.truth
    assert truth is not None
    seconds = np.arange(int(truth.t_ns[0]), int(truth.t_ns[-1]) + 1, NS, dtype=np.int64)
    k = np.unique(np.clip(np.searchsorted(truth.t_ns, seconds), 0, truth.t_ns.size - 1))
    return path_length(truth.x_m[k], truth.y_m[k]), _track_travel_m(window)


def reference_fault(window: BagData, params: Parameters, rate_hz: float,
                    settings: AdaptSettings, lag_s: Optional[float]
                    ) -> tuple[Optional[str], Optional[float]]:
    """Why a pose reference cannot be used at all, or None, and a lag found beyond
    ``max_lag_s`` [s] (or None).

    Two faults freeze the adaptation (no fit, no confirmation; said once per period):

    * its path one pose a second is more than ``max_distance_ratio`` times the tracks'
      travel: slip makes a tracked vehicle go *less* far than its tracks, and no calibration
      can make it go this much further: a reference in other units (ft, a scaled map);
    * it lags the wheel speeds by more than ``max_lag_s``, which the adaptation removes: the
      yaw rate correlates best at a larger lag (:func:`lag_beyond_s`, searched only when the
      window's estimate ``lag_s`` is undetermined or at its bound).
    """
    ref_m, travel_m = distance_ratio(window)
    if travel_m >= settings.min_ratio_travel_m and \
            ref_m > settings.max_distance_ratio * travel_m:
        return (f"reference path {ref_m:.1f} m against {travel_m:.1f} m of track travel: "
                f"ratio {ref_m / travel_m:.2f}, more than the {settings.max_distance_ratio:g} "
                "any calibration explains, not a plausible slip (a reference in other "
                "units?)"), None
    if settings.remove_lag and (lag_s is None or
                                lag_s >= settings.max_lag_s - 1.0 / LAG_GRID_HZ):
        beyond = lag_beyond_s(window, params, rate_hz, settings.max_lag_s)
        if beyond is not None:
            return (f"the reference lags the wheel speeds by {beyond:.1f} s, more than the "
                    f"{settings.max_lag_s:g} s the adaptation measures and removes"), beyond
    return None, None


def _plausible(window: BagData, params: Parameters) -> Optional[str]:
    """Why the window's reference cannot be what these wheel speeds did, or None."""
    truth = window.truth
    assert truth is not None
    ref_m = path_length(truth.x_m, truth.y_m)
    wheel_m = _track_travel_m(window)
    if wheel_m < 1.0 and ref_m < 1.0:
        return "the vehicle hardly moved"
    if not (0.4 * wheel_m <= ref_m <= 2.5 * wheel_m + 1.0):
        return (f"reference path {ref_m:.1f} m against {wheel_m:.1f} m of track travel: "
                "not plausible")
    return None


def _bounded(values: dict[str, float], current: Parameters, anchor: Parameters,
             settings: AdaptSettings) -> dict[str, float]:
    """The fit's values moved at most ``max_step`` from ``current`` and kept within
    ``max_drift`` of ``anchor`` (fractions of each fit range)."""
    out = {}
    for n, v in values.items():
        lo, hi = BOUNDS[n]
        span = hi - lo
        cur, cal = _value(current, n), _value(anchor, n)
        v = min(max(v, cur - settings.max_step * span), cur + settings.max_step * span)
        out[n] = min(max(v, cal - settings.max_drift * span), cal + settings.max_drift * span)
    return out


def _value(params: Parameters, name: str) -> float:
    v = params.get(name)
    if v is None and name in ("kinematic.icr_left_m", "kinematic.icr_right_m"):
        v = params.icr_lateral_m()[0 if name.endswith("left_m") else 1]
    return float(v)


def significance(r_old: np.ndarray, r_new: np.ndarray) -> float:
    """How many standard errors the mean per-residual improvement r_old² − r_new² lies above
    zero (a paired test; +inf for an exact, positive improvement).

    Neighbouring residuals are correlated (a 5-10 Hz, lagged reference), so this overstates
    the evidence for small changes; it is kept as it is because the remedies measured were
    too weak where a change is real (the method of batch means over 10 slices gave 1.6-2.0
    standard errors for a 10x cost drop after a terrain switch). Small changes are stopped by
    :attr:`AdaptSettings.min_improvement` and the confirmation on later reference instead.
    """
    d = r_old ** 2 - r_new ** 2
    if d.size < 2:
        return 0.0
    mean, sd = float(np.mean(d)), float(np.std(d, ddof=1))
    if sd == 0.0:
        return math.inf if mean > 0 else 0.0
    return mean / (sd / math.sqrt(d.size))


def _improvement(current: Parameters, candidate: Parameters, run: Run, rate_hz: float,
                 kind: str, settings: AdaptSettings) -> tuple[float, float, float]:
    """(cost of ``current``, cost of ``candidate``, :func:`significance` of the improvement)
    on ``run``."""
    goal = settings.fit_objective
    r_cur = scaled_residuals(current, [run], rate_hz, kind, goal)
    r_new = scaled_residuals(candidate, [run], rate_hz, kind, goal)
    return float(np.sum(r_cur ** 2)), float(np.sum(r_new ** 2)), significance(r_cur, r_new)


def refit(window: BagData, current: Parameters, model: str, rate_hz: float,
          settings: AdaptSettings, anchor: Optional[Parameters] = None) -> Outcome:
    """Re-fit ``model``'s calibrated set on one window, warm-started from ``current``, each
    value bounded around ``anchor`` (the calibrated set; default ``current``)."""
    anchor = anchor if anchor is not None else current
    # a gyro window has no path to compare with the wheels'
    reason = _plausible(window, current) if settings.reference != "gyro" else None
    if reason is not None:
        return Outcome(model, False, reason, current)
    try:
        run = prepare(window, rate_hz, settings.settle_s)
    except BagError:
        return Outcome(model, False, "too little reference in the window", current)
    split = run.t_s[0] + (1.0 - settings.validate_fraction) * (run.t_s[-1] - run.t_s[0])
    fit_part, held_out = _part(run, run.t_s < split), _part(run, run.t_s >= split)
    if fit_part.idx.size < 10 or held_out.idx.size < 5:
        return Outcome(model, False, "too little reference in the window", current)
    run = fit_part
    names = _fit_names(model, current, settings)
    held: list[str] = []
    for _ in range(2):
        # a window that does not determine a parameter (not excited, or pushed onto its fit
        # bound) keeps that parameter's current value; the others are fitted again without it
        try:
            fit: FitResult = calibrate([run], current, names, rate_hz,
                                       settings.fit_objective, settings.max_evaluations)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            return Outcome(model, False, f"fit failed: {exc}", current)
        weak = [n for n, v, s in zip(fit.names, fit.values, fit.sigma)
                if not math.isfinite(s) or _on_bound(n, v)
                or any(w.startswith(n + ":") and "excite" in w for w in fit.warnings)]
        if not weak or len(weak) == len(names):
            break
        held += weak
        names = [n for n in names if n not in weak]
    values = _bounded({n: float(v) for n, v in zip(fit.names, fit.values)}, current, anchor,
                      settings)
    kind = "dynamics" if model == "dynamics" else "kinematic"
    try:
        candidate = current.replace(values)
        cost_after = objective_cost(candidate, [run], rate_hz, kind, settings.fit_objective)
    except ValueError as exc:
        return Outcome(model, False, f"bounded set not usable: {exc}", current)
    out = Outcome(model, False, "", current, fit.cost_before, cost_after, values)
    kept = f" ({', '.join(held)} kept)" if held else ""
    held_cur, held_new, sig = _improvement(current, candidate, held_out, rate_hz, kind,
                                           settings)
    if not math.isfinite(cost_after):
        sig = 0.0
    held_gain = 1.0 - held_new / max(held_cur, 1e-300)
    if not (math.isfinite(cost_after) and cost_after < fit.cost_before * (1 - 1e-3)):
        out.reason = "does not lower the window cost" + kept
    elif not sig >= settings.min_significance:
        out.reason = (f"not a significant improvement on the window's recent, held-out part "
                      f"({sig:.1f} standard errors, {settings.min_significance:g} needed)"
                      + kept)
    elif not held_gain >= settings.min_improvement:
        out.reason = (f"too small an improvement on the window's recent, held-out part "
                      f"({100 * held_gain:.1f} %, {100 * settings.min_improvement:g} % needed)"
                      + kept)
    elif weak:
        out.reason = f"ill-conditioned: {', '.join(weak)} not determined by the window"
    elif not all(math.isfinite(v) and BOUNDS[n][0] <= v <= BOUNDS[n][1]
                 for n, v in values.items()):
        out.reason = "a value outside its fit range"
    elif settings.confirm_s > 0:
        out.pending, out.params = True, candidate
        out.reason = (f"passed its window; to be confirmed on {settings.confirm_s:g} s of later "
                      "reference" + kept)
    else:
        out.accepted, out.reason, out.params = True, "accepted" + kept, candidate
    return out


def _part(run: Run, keep: np.ndarray) -> Run:
    """The run compared at a subset of its truth samples (the model still runs all steps)."""
    return dataclasses.replace(run, idx=run.idx[keep], t_s=run.t_s[keep], x=run.x[keep],
                               y=run.y[keep], yaw=run.yaw[keep], omega=run.omega[keep],
                               speed=run.speed[keep])


def _on_bound(name: str, value: float) -> bool:
    lo, hi = BOUNDS[name]
    return value - lo < 1e-3 * (hi - lo) or hi - value < 1e-3 * (hi - lo)


def reference_lag_s(window: BagData, params: Parameters, rate_hz: float,
                    max_lag_s: float = 1.0) -> Optional[float]:
    """The window's pose reference's lag behind its wheel speeds [s], or None if the window
    cannot tell (too little turning, weak correlation).

    The reference's yaw rate is aligned with the dynamics model's (``params``) on the wheel
    speeds' clock, by :func:`.latency.estimate_truth_delay_s` (the model's yaw rate standing
    in for a gyro): the model includes the vehicle's own yaw response, which the kinematic
    yaw rate does not, so what is left is the reference's latency (plus the model's error in
    that response).
    """
    with_rate = _with_model_rate(window, params, rate_hz)
    if with_rate is None:
        return None
    return estimate_truth_delay_s(with_rate, max_delay_s=max_lag_s, reference="gyro")


def lag_beyond_s(window: BagData, params: Parameters, rate_hz: float,
                 max_lag_s: float = 1.0) -> Optional[float]:
    """The reference's lag [s] if it is beyond ``max_lag_s``, else None: the search of
    :func:`reference_lag_s` over the longest lag one window can show (a quarter of it, which
    the estimator needs to align four lags of data); None also where the best alignment lies
    within ``max_lag_s`` or the window cannot tell."""
    truth = window.truth
    if truth is None or truth.t_ns.size < 2:
        return None
    # the span that holds both the reference and the wheel speeds
    span_ns = min(int(truth.t_ns[-1]), int(window.left.t_ns[-1]), int(window.right.t_ns[-1])) \
        - max(int(truth.t_ns[0]), int(window.left.t_ns[0]), int(window.right.t_ns[0]))
    wide_s = 0.25 * span_ns / NS - 2.0 / LAG_GRID_HZ
    if wide_s <= max_lag_s:
        return None
    with_rate = _with_model_rate(window, params, rate_hz)
    if with_rate is None:
        return None
    lag = estimate_truth_delay_s(with_rate, max_delay_s=wide_s, reference="gyro")
    return lag if lag is not None and lag > max_lag_s else None


def _with_model_rate(window: BagData, params: Parameters, rate_hz: float
                     ) -> Optional[BagData]:
    """The window with the dynamics model's yaw rate as its gyro (on the wheel speeds'
    clock), or None if the window cannot be run."""
    try:
        run = prepare(window, rate_hz, settle_s=0.0)
    except BagError:
        return None
    rows = run_model(params, run, rate_hz, "dynamics")
    fresh = np.ones(run.ul.size, dtype=bool)
    fresh[run.stale_steps] = False
    dt_ns = int(round(NS / rate_hz))
    # row k is the state after the step that ends at step starts[k] + 1
    t_ns = run.t_start_ns + (run.starts[:-1] + 1) * dt_ns
    model_rate = Samples(t_ns[fresh].astype(np.int64), rows[fresh, 5])
    return dataclasses.replace(window, gyro=model_rate)


def confirm(window: BagData, pending: Outcome, current: Parameters, anchor: Parameters,
            rate_hz: float, settings: AdaptSettings) -> Optional[Outcome]:
    """Decide on a candidate (``pending``) on the reference that came after the window it was
    fitted on — data the fit never saw, later in time, so a set that only fitted its window's
    noise or a passing disturbance fails here. Accepted if on that part its cost is lower
    than the set in use's by at least ``min_improvement`` (relative), significantly
    (:func:`significance`, ``min_significance``), and
    no higher a cost than the calibrated set (``anchor``): a drift away from the calibration
    must keep paying. None while there is not yet ``confirm_s`` of such reference."""
    model = pending.model
    kind = "dynamics" if model == "dynamics" else "kinematic"
    out = Outcome(model, False, "", current, values=dict(pending.values),
                  fitted_to_ns=pending.fitted_to_ns)
    try:
        run = prepare(window, rate_hz, settings.settle_s)
    except BagError:
        return None
    after_s = (pending.fitted_to_ns - run.t_start_ns) / NS
    later = run.t_s > after_s
    if run.t_s[0] > after_s:
        out.reason = "not confirmed: its window has left the buffer (reference lost)"
        return out
    # (the time passed, not the truth's span: a 5-10 Hz reference never spans it exactly)
    if (int(window.end_ns) - pending.fitted_to_ns) / NS < settings.confirm_s or later.sum() < 5:
        return None
    part = _part(run, later)
    goal = settings.fit_objective
    cost_cur, cost_new, sig = _improvement(current, pending.params, part, rate_hz, kind,
                                           settings)
    cost_anchor = cost_cur if anchor == current else \
        objective_cost(anchor, [part], rate_hz, kind, goal)
    out.cost_before, out.cost_after = cost_cur, cost_new
    if not math.isfinite(cost_new):
        sig = 0.0
    span = f"{run.t_s[-1] - after_s:.1f} s of later reference"
    if not (math.isfinite(cost_new) and cost_new < cost_cur * (1.0 - settings.min_improvement)):
        out.reason = (f"not confirmed: no lower cost on {span} by "
                      f"{100 * settings.min_improvement:g} % (min_improvement)")
    elif not sig >= settings.min_significance:
        out.reason = (f"not confirmed: not a significant improvement on {span} ({sig:.1f} "
                      f"standard errors, {settings.min_significance:g} needed)")
    elif not cost_new <= cost_anchor:
        out.reason = f"not confirmed: worse than the calibrated set on {span}"
    else:
        out.accepted, out.params = True, pending.params
        out.reason = f"accepted: confirmed on {span} ({sig:.1f} standard errors)"
    return out


def refit_models(window: BagData, params: dict[str, Parameters], rate_hz: float,
                 settings: AdaptSettings, anchors: Optional[dict[str, Parameters]] = None,
                 pending: Optional[dict[str, Optional[Outcome]]] = None,
                 lags_s: Sequence[float] = ()) -> dict[str, Outcome]:
    """One period of the adaptation on ``window`` (a module-level function: the node runs it
    in a worker process, so that it never blocks the stepping timer).

    For each model: the reference's lag is estimated and removed (``remove_lag``; the median
    of ``lags_s``, the recent windows' estimates, and this one's); a ``pending`` candidate is
    decided on the reference after its window (:func:`confirm`, the Outcome's
    ``confirmation``); then :func:`refit`, from the confirmed set if there is one.
    ``anchors``: each model's calibrated set (default: the sets in use).
    """
    lag: Optional[float] = None
    removed = 0.0
    # the dynamics model's yaw rate (of the dynamics set; a Parameters holds both)
    dyn = params.get("dynamics") or next(iter(params.values()), None)
    if settings.remove_lag and settings.reference == "pose" and dyn is not None:
        lag = reference_lag_s(window, dyn, rate_hz, settings.max_lag_s)
    if settings.reference != "gyro" and dyn is not None:
        fault, beyond = reference_fault(window, dyn, rate_hz, settings,
                                        lag if settings.reference == "pose" else 0.0)
        if fault is not None:
            return {m: Outcome(m, False, f"adaptation frozen: {fault}", p, frozen=True,
                               lag_beyond_s=beyond) for m, p in params.items()}
    if settings.remove_lag and settings.reference == "pose" and params:
        recent = [*lags_s, lag] if lag is not None else list(lags_s)
        removed = float(np.median(recent)) if recent else 0.0
        window = shift_truth(window, removed)
    out = {}
    for m, p in params.items():
        anchor = (anchors or {}).get(m) or p
        conf = None
        cand = (pending or {}).get(m)
        if cand is not None:
            conf = confirm(window, cand, p, anchor, rate_hz, settings)
            if conf is not None and conf.accepted:
                p = conf.params
        if cand is not None and conf is None:
            # still waiting for later reference: no new fit until this one is decided
            res = Outcome(m, False, "waiting for later reference to confirm the last fit", p,
                          waiting=True)
        else:
            res = refit(window, p, m, rate_hz, settings, anchor)
            res.fitted_to_ns = int(window.end_ns)
            res.confirmation = conf
        res.lag_s, res.lag_removed_s = lag, removed
        out[m] = res
    return out


class Adapter:
    """Per-model online calibration state: current set, counters, last outcome."""

    def __init__(self, params: Parameters, rate_hz: float, settings: AdaptSettings,
                 models: Sequence[str] = ("dynamics", "kinematic")) -> None:
        self.settings = settings
        self.rate_hz = rate_hz
        self.buffer = WindowBuffer(settings.window_s, settings.max_speed_mps,
                                   settings.reference)
        self.params = {m: params for m in models}
        self.anchor = dict(self.params)          # the calibrated sets: updates stay near them
        self.accepted = {m: 0 for m in models}
        self.rejected = {m: 0 for m in models}
        self.last: dict[str, Optional[Outcome]] = {m: None for m in models}
        self.last_accept_ns: dict[str, Optional[int]] = {m: None for m in models}
        self.next_fit_ns: Optional[int] = None
        #: candidates that passed their window, waiting for later reference
        self.pending: dict[str, Optional[Outcome]] = {m: None for m in models}
        #: the recent windows' estimates of the reference's lag [s]
        self.lags_s: deque = deque(maxlen=max(1, settings.lag_history))
        #: each model's set as the last reference left it: what :meth:`relax` relaxes from
        self.referenced = dict(self.params)
        self._relaxing = False
        #: while relaxing, the weight left on the sets the last reference left (1 -> 0)
        self.relax_weight: Optional[float] = None
        #: why the last period could not use the reference (:func:`reference_fault`), or None
        self.fault: Optional[str] = None
        #: the lag found beyond ``max_lag_s`` in the last period [s], or None
        self.lag_beyond_s: Optional[float] = None

    def due(self, now_ns: int) -> bool:
        """A fit is due: a period has passed and the window holds enough reference."""
        if self.next_fit_ns is None:
            self.next_fit_ns = now_ns + int(self.settings.period_s * NS)
            return False
        return now_ns >= self.next_fit_ns and \
            self.buffer.reference_span_s() >= self.settings.min_window_s

    def take_window(self, now_ns: int) -> Optional[BagData]:
        """The window to fit now (None without enough data); schedules the next fit."""
        self.next_fit_ns = now_ns + int(self.settings.period_s * NS)
        return self.buffer.bagdata()

    def run_fits(self, now_ns: int) -> dict[str, Outcome]:
        """Fit every model on the current window (synchronously) and apply the outcomes."""
        window = self.take_window(now_ns)
        if window is None:
            return {}
        outcomes = refit_models(window, self.params, self.rate_hz, self.settings, self.anchor,
                                self.pending, list(self.lags_s))
        self.apply(outcomes, now_ns)
        return outcomes

    @property
    def lag_s(self) -> float:
        """The reference's lag removed from the windows now [s] (median of the recent
        estimates; 0 before any)."""
        return float(np.median(self.lags_s)) if self.lags_s else 0.0

    def merged(self) -> Parameters:
        """The current set: the dynamics model's parameters with the baseline's section."""
        dyn = self.params.get("dynamics")
        kin = self.params.get("kinematic")
        if dyn is None or kin is None:
            only = dyn if dyn is not None else kin
            assert only is not None
            return only
        return dyn.replace({f"kinematic.{k}": v for k, v in vars(kin.kinematic).items()})

    def relax(self, now_ns: int) -> dict[str, Parameters]:
        """Without a reference, each set in use relaxes towards the calibrated one: every fitted
        value is ``cal + (v - cal) * exp(-age / relax_s)``, ``v`` the value the last reference
        left and ``age`` the time since that reference [s]. An update is evidence about the
        terrain of the window it was judged on; with no reference that evidence only ages,
        and the calibration (many drives) is the better guess for what comes (an update that
        paid for minutes before an outage can harm in it: the README, long drives). Called
        once a period by the node and the offline twin alike; returns the sets that changed,
        to be switched in. Within a period of the last reference nothing relaxes; once the
        reference is back, the relaxed set is where the adaptation goes on from."""
        last = self.buffer.last_reference_ns
        if last is None:
            return {}
        age_s = (now_ns - last) / NS
        if age_s <= self.settings.period_s:
            if self._relaxing:                      # the reference is back: go on from here
                self.referenced = dict(self.params)
                self._relaxing = False
                self.relax_weight = None
            return {}
        if not self._relaxing:
            self.referenced = dict(self.params)
            self._relaxing = True
        tau = self.settings.relax_s
        w = math.exp(-age_s / tau) if tau > 0 else 0.0
        self.relax_weight = w
        changed = {}
        for m, ref in self.referenced.items():
            cal = self.anchor[m]
            if ref == cal:
                continue
            names = _fit_names(m, cal, self.settings)
            try:
                new = cal.replace({n: _value(cal, n) + w * (_value(ref, n) - _value(cal, n))
                                   for n in names if _value(ref, n) != _value(cal, n)})
            except ValueError:      # a blend the model cannot represent: the calibration
                new = cal
            if new != self.params[m]:
                self.params[m] = changed[m] = new
        return changed

    def apply(self, outcomes: dict[str, Outcome], now_ns: int) -> None:
        """Take one period's outcomes (:func:`refit_models`): confirmed candidates switch in,
        new candidates wait, rejections are counted. A frozen period (:func:`reference_fault`)
        changes nothing but :attr:`fault`; the candidate waiting is dropped (the reference it
        would be confirmed on is not usable)."""
        if outcomes:
            frozen = next((o for o in outcomes.values() if o.frozen), None)
            self.fault = frozen.reason if frozen is not None else None
            self.lag_beyond_s = frozen.lag_beyond_s if frozen is not None else None
            if frozen is not None:
                for m in outcomes:
                    self.pending[m] = None
                return
        lag = next((o.lag_s for o in outcomes.values() if o.lag_s is not None), None)
        if lag is not None:
            self.lags_s.append(lag)
        for m, out in outcomes.items():
            for o in (out.confirmation, out):
                if o is None or o.waiting:
                    continue
                self.last[m] = o
                if o.accepted:
                    self.params[m] = o.params
                    if self._relaxing:             # a fit handed over before the outage
                        self.referenced[m] = o.params
                    self.accepted[m] += 1
                    self.last_accept_ns[m] = now_ns
                    self.pending[m] = None
                elif o.pending:
                    self.pending[m] = o
                else:
                    self.rejected[m] += 1
                    if o is out.confirmation:
                        self.pending[m] = None


# -- offline twin ------------------------------------------------------------------------------

def outage_replay(data: BagData, fixed: Parameters, rate_hz: float, settings: AdaptSettings,
                  outage_start_ns: int, outage_end_ns: Optional[int] = None,
                  adapt: bool = True, gyro_scale: float = 1.0) -> dict[str, Any]:
    """Replay a bag with its truth as the reference until ``outage_start_ns``, then withheld.

    Returns the rows (x, y, theta, vx, vy, omega) of each model at the truth samples
    (``dynamics``, ``kinematic`` with the fixed set; with ``adapt`` also
    ``dynamics_adaptive``, ``kinematic_adaptive``), the truth arrays and the adaptation log.
    The adaptive models run the same steps, switching to each accepted set at the step
    boundary of the fit's time (as the node does, less the fit's own latency).

    A bag with a gyro adds the gyro-aided rows (:mod:`.gyroaid`, the gyro bias-corrected and
    scaled by ``gyro_scale``): ``dynamics_imu`` and ``kinematic_imu`` with the fixed sets and,
    with ``adapt``, ``dynamics_imu_adaptive``: the dynamics model with the gyro's heading,
    adapted to the gyro alone (``reference: gyro``), so that it goes on adapting through the
    outage, when the position reference is withheld but the gyro is not.
    """
    if data.truth is None:
        raise BagError(f"{data.path}: no ground truth: an outage needs a reference")
    run = prepare(data, rate_hz, settle_s=0.0)
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    rows = {"dynamics": model_at_truth(fixed, run, rate_hz, "dynamics"),
            "kinematic": model_at_truth(fixed, run, rate_hz, "kinematic")}
    log: list[dict[str, Any]] = []
    gyro = None
    if data.gyro is not None:
        from ...model.parameters import NodeSettings
        from ..fitting.gyroaid import corrected_gyro, gyro_per_row, imu_rows

        node = NodeSettings()
        g_t, g_w, _ = corrected_gyro(data, node, gyro_scale)
        w_rows = gyro_per_row(run, g_t, g_w, rate_hz)
        gyro = (g_t, g_w, w_rows)
        for m in ("dynamics", "kinematic"):
            rows[f"{m}_imu"] = imu_rows(fixed, run, w_rows, m, rate_hz,
                                        node.imu_observer_time_s)[run.idx]
    if adapt:
        outs, log = _adaptive_run(data, fixed, run, rate_hz, settings, outage_start_ns, first)
        rows["dynamics_adaptive"] = outs["dynamics"][run.idx]
        rows["kinematic_adaptive"] = outs["kinematic"][run.idx]
        if gyro is not None:
            g_settings = dataclasses.replace(settings, reference="gyro")
            outs, g_log = _adaptive_run(data, fixed, run, rate_hz, g_settings,
                                        outage_start_ns, first, gyro, ("dynamics",))
            rows["dynamics_imu_adaptive"] = outs["dynamics"][run.idx]
            log += [{**e, "model": "dynamics_imu"} for e in g_log]
    return {"rows": rows, "run": run, "log": log, "first_ns": first,
            "t_start_ns": run.t_start_ns}


def _adaptive_run(data: BagData, fixed: Parameters, run: Run, rate_hz: float,
                  settings: AdaptSettings, outage_start_ns: int, first: int,
                  gyro: Optional[tuple[np.ndarray, np.ndarray, np.ndarray]] = None,
                  which: Sequence[str] = ("dynamics", "kinematic")
                  ) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """The adaptive models' rows over every step of ``run`` and the fit log. With ``gyro``
    (its times, corrected readings and per-row rates) the readings go into the window as they
    come (never withheld) and the models run with the gyro's heading (:mod:`.gyroaid`); a
    ``gyro`` reference fits on through the outage."""
    assert data.truth is not None
    dt_ns = int(round(NS / rate_hz))
    t_start = run.t_start_ns
    adapter = Adapter(fixed, rate_hz, settings, which)
    t_l, u_l = data.left.t_ns, data.left.u_mps
    t_r, u_r = data.right.t_ns, data.right.u_mps
    tr = data.truth
    models: dict[str, DynamicsModel | KinematicModel] = {
        m: DynamicsModel(fixed, rate_hz) if m == "dynamics" else KinematicModel(fixed, rate_hz)
        for m in which}
    outs = {m: np.empty((run.ul.size, 6)) for m in models}
    period_ns = max(dt_ns, int(settings.period_s * NS))
    n = run.ul.size
    row = 0
    t_fit = t_start + period_ns
    il = ir = it = ig = 0
    log: list[dict[str, Any]] = []
    while row < n:
        # rows up to the next fit time (or the end); a stale row stands for its interval
        fit_step = (t_fit - t_start) // dt_ns
        stop = min(n, max(row + 1, int(np.searchsorted(run.starts[:-1], fit_step))))
        for m, model in models.items():
            if gyro is None:
                run_rows(model, run, row, stop, outs[m])
            else:
                from ..fitting.gyroaid import observed_rows

                observed_rows(model, run, row, stop, outs[m], gyro[2], rate_hz)
        row = stop
        now = t_start + int(run.starts[row]) * dt_ns
        while il < t_l.size and t_l[il] <= now:
            adapter.buffer.add_sample(int(t_l[il]), 0, float(u_l[il]))
            il += 1
        while ir < t_r.size and t_r[ir] <= now:
            adapter.buffer.add_sample(int(t_r[ir]), 1, float(u_r[ir]))
            ir += 1
        while it < tr.t_ns.size and tr.t_ns[it] <= now:
            if tr.t_ns[it] < outage_start_ns:          # withheld during the outage
                adapter.buffer.add_reference(int(tr.t_ns[it]), float(tr.x_m[it]),
                                             float(tr.y_m[it]), float(tr.yaw_rad[it]))
            it += 1
        if gyro is not None:
            while ig < gyro[0].size and gyro[0][ig] <= now:
                adapter.buffer.add_gyro(int(gyro[0][ig]), float(gyro[1][ig]))
                ig += 1
        if now >= t_fit:
            referenced = now < outage_start_ns or settings.reference == "gyro"
            if referenced and adapter.buffer.reference_span_s() >= settings.min_window_s:
                # as the node (Adapter.take_window): the next fit a period after this one
                t_fit = now + period_ns
                outcomes = adapter.run_fits(now)
            else:
                # nothing to fit: look again at the next period boundary (one look after
                # a gap, not one per period it spans)
                t_fit += period_ns * ((now - t_fit) // period_ns + 1)
                outcomes = {}
            for m, relaxed in adapter.relax(now).items():
                models[m].set_parameters(relaxed)
            for m, res in outcomes.items():
                for stage, out in (("confirm", res.confirmation), ("fit", res)):
                    if out is None or out.waiting:
                        continue
                    if out.accepted:
                        models[m].set_parameters(out.params)
                    log.append({"t_s": round((now - first) / NS, 2), "model": m,
                                "stage": stage, "accepted": out.accepted,
                                "pending": out.pending, "frozen": out.frozen,
                                "reason": out.reason,
                                "cost_before": _num(out.cost_before),
                                "cost_after": _num(out.cost_after),
                                "lag_removed_s": round(res.lag_removed_s, 3),
                                "values": {k: float(f"{v:.6g}")
                                           for k, v in out.values.items()}})
    if gyro is not None:
        from ..fitting.gyroaid import fused_run_rows

        outs = {m: fused_run_rows(r, run, gyro[2], rate_hz) for m, r in outs.items()}
    return outs, log


def _num(v: float) -> Optional[float]:
    return float(f"{v:.6g}") if math.isfinite(v) else None


def outage_metrics(replayed: dict[str, Any], outage_start_ns: int,
                   outage_end_ns: Optional[int] = None) -> dict[str, Any]:
    """Errors over the outage, every model re-anchored on the truth pose at its start.

    Per model: ``error_at_30s_m``, ``error_at_60s_m`` (None where the outage is shorter),
    ``final_error_m``, ``mean_error_m`` and ``mean_error_pct`` (of the truth's path over the
    outage). Raises BagError when the outage holds fewer than 2 truth samples.
    """
    run = replayed["run"]
    t = run.t_s                                   # seconds from the step grid's start
    origin = replayed["t_start_ns"]
    t0 = (outage_start_ns - origin) / NS
    t1 = (outage_end_ns - origin) / NS if outage_end_ns is not None else t[-1] + 1.0
    sel = np.nonzero((t >= t0) & (t <= t1))[0]
    if sel.size < 2:
        raise BagError("the outage holds fewer than 2 ground-truth samples")
    a = sel[0]
    tx, ty, tth = run.x[sel], run.y[sel], run.yaw[sel]
    dist = path_length(tx, ty)
    out: dict[str, Any] = {}
    for m, rows in replayed["rows"].items():
        r = rows[sel]
        # re-anchor: the model's motion since the outage start, placed on the truth pose there
        c0, s0 = math.cos(r[0, 2]), math.sin(r[0, 2])
        dx, dy = r[:, 0] - r[0, 0], r[:, 1] - r[0, 1]
        lx, ly = c0 * dx + s0 * dy, -s0 * dx + c0 * dy
        c, s = math.cos(tth[0]), math.sin(tth[0])
        x, y = tx[0] + c * lx - s * ly, ty[0] + s * lx + c * ly
        err = np.hypot(x - tx, y - ty)
        elapsed = t[sel] - t[a]

        def at(seconds: float) -> Optional[float]:
            if elapsed[-1] < seconds:
                return None
            return round(float(np.interp(seconds, elapsed, err)), 4)

        out[m] = {"error_at_30s_m": at(30.0), "error_at_60s_m": at(60.0),
                  "final_error_m": round(float(err[-1]), 4),
                  "mean_error_m": round(float(err.mean()), 4),
                  "mean_error_pct": round(100.0 * float(err.mean()) / dist, 3)
                  if dist > 0 else None}
    shift = (origin - replayed["first_ns"]) / NS  # to seconds from the first sample
    return {"start_s": round(t0 + shift, 3), "end_s": round(float(t[sel[-1]]) + shift, 3),
            "distance_m": round(dist, 2), "models": out}


#: latest outage start or end [s from the first sample]: 30 years, so that its nanoseconds
#: stay integers well inside int64 even added to an epoch stamp (1e300 s overflowed)
MAX_OUTAGE_S = 1.0e9


def parse_outage(text: str) -> tuple[float, Optional[float]]:
    """``--outage START_S[:END_S]`` (seconds from the first sample) -> (start, end or None)."""
    start, sep, end = text.partition(":")
    try:
        a = float(start)
        b = float(end) if sep and end.strip() else None
    except ValueError:
        raise ValueError(f"--outage {text!r}: expected START_S or START_S:END_S") from None
    if not (math.isfinite(a) and a >= 0 and (b is None or (math.isfinite(b) and b > a))):
        raise ValueError(f"--outage {text!r}: need 0 <= START_S < END_S")
    if max(a, b or 0.0) > MAX_OUTAGE_S:
        raise ValueError(f"--outage {text!r}: START_S and END_S must be at most "
                         f"{MAX_OUTAGE_S:g} s")
    return a, b


def outage_report(data: BagData, params: Parameters, rate_hz: float, settings: AdaptSettings,
                  start_s: float, end_s: Optional[float] = None,
                  adapt: bool = True, gyro_scale: float = 1.0) -> dict[str, Any]:
    """The ``outage`` block of ``replay --outage`` (and of each ``evaluate --outage`` test):
    ``start_s``, ``end_s``, ``distance_m``, ``models`` (see :func:`outage_metrics`) and, with
    ``adapt``, ``adaptation`` (fits accepted and rejected per model, the final values, and the
    log of every fit)."""
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    start_ns = first + int(round(start_s * NS))
    end_ns = first + int(round(end_s * NS)) if end_s is not None else None
    replayed = outage_replay(data, params, rate_hz, settings, start_ns, end_ns, adapt,
                             gyro_scale)
    out = outage_metrics(replayed, start_ns, end_ns)
    if adapt:
        log = replayed["log"]
        out["adaptation"] = {
            m: {"accepted": sum(1 for e in log if e["model"] == m and e["accepted"]),
                "rejected": sum(1 for e in log if e["model"] == m and not e["accepted"]
                                and not e["pending"] and not e["frozen"]),
                "frozen": sum(1 for e in log if e["model"] == m and e["frozen"]),
                "values": next((e["values"] for e in reversed(log)
                                if e["model"] == m and e["accepted"]), {})}
            for m in ("dynamics", "kinematic", "dynamics_imu")
            if m != "dynamics_imu" or "dynamics_imu_adaptive" in replayed["rows"]}
        out["adaptation"]["warnings"] = frozen_warnings(log)
        out["adaptation"]["log"] = log
    return out


def frozen_warnings(log: Sequence[dict[str, Any]]) -> list[str]:
    """One line per kind of frozen period in an adaptation log (offline, the node's
    diagnostics WARN): the first one's reason, when, and how many periods."""
    periods: dict[tuple[str, float], str] = {}
    for e in log:
        if e.get("frozen"):
            # every model of a period has the same reason; the gyro-only run has its own
            periods.setdefault((e["model"] == "dynamics_imu", e["t_s"]), e["reason"])
    kinds: dict[str, list[tuple[float, str]]] = {}
    for (_, t_s), reason in sorted(periods.items(), key=lambda kv: kv[0][1]):
        kinds.setdefault("lag" if " lags " in reason else "ratio", []).append((t_s, reason))
    return [f"{es[0][1]} (first at {es[0][0]:.1f} s, {len(es)} period"
            f"{'s' if len(es) != 1 else ''})" for es in kinds.values()]

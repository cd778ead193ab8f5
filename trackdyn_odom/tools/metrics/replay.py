"""Offline replay of a bag through the node's stepping code, the paper's metrics, and plots.

The replay feeds every sprocket sample at its log time to :class:`FixedRateStepper` (what the
node does with perfectly stamped samples) and reads both models at each ground-truth time.
Trajectories are compared from a common start: each is expressed relative to its own pose at
the first ground-truth sample ("aligned at the first truth sample").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..io.bagio import NS, BagData, BagError
from ..io.files import atomic_file
from ...model.covariance import inside_ellipse_95
from ...model.parameters import NodeSettings, Parameters
from ...model.stepping import FixedRateStepper
from ...model.terrains import Switch, TerrainSwitcher


@dataclass
class ReplayResult:
    """Both models at the query times: t_ns (k,), dynamics and kinematic (k, 6) rows of
    (x_m, y_m, theta_rad, vx_mps, vy_mps, omega_radps)."""

    t_ns: np.ndarray
    dynamics: np.ndarray
    kinematic: np.ndarray
    steps: int
    stale_steps: int
    dynamics_cov: Optional[np.ndarray] = None     # (k, 3, 3) published (x, y, yaw) covariance
    kinematic_cov: Optional[np.ndarray] = None
    dropped_samples: int = 0      # inputs the node drops (NaN, inf, faster than the maximum)
    #: with a terrain library: the switches (time ns, name, why), the first one the start
    terrain_timeline: Optional[list[Switch]] = None
    #: one line per unknown name on the terrain topic (as the node warns, once per name)
    terrain_warnings: Optional[list[str]] = None


@dataclass
class ReplayTerrain:
    """A terrain library in a replay: what switches (``switcher``, with ``auto`` the automatic
    choice) and the terrain topic's messages (log time ns, name) in time order. With
    ``auto``, ``reference`` is a pose reference (t_ns, x_m, y_m, yaw_rad arrays, time order:
    the truth before ``--outage``), fed as the node's ``reference_topic``, and ``check`` the
    adaptation's checks of it (:class:`~..adaptation.reference.ReferenceCheck`)."""

    switcher: TerrainSwitcher
    messages: list[tuple[int, str]] = field(default_factory=list)
    reference: Optional[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = None
    check: Optional[Any] = None


def _record(stepper: FixedRateStepper, rows_t: list[Optional[int]],
            dyn: list[tuple[float, ...]], kin: list[tuple[float, ...]],
            dyn_cov: list[np.ndarray], kin_cov: list[np.ndarray]) -> None:
    """One output row of a replay: the stepper's time, both models' states and covariances."""
    rows_t.append(stepper.time_ns)
    dyn.append(stepper.state_of("dynamics"))
    kin.append(stepper.state_of("kinematic"))
    dyn_cov.append(stepper.dynamics_cov.matrix.copy())
    kin_cov.append(stepper.kinematic_cov.matrix.copy())


def replay(data: BagData, params: Parameters, rate_hz: float = 100.0,
           input_timeout_s: float = 0.5, max_track_speed_mps: float = 30.0,
           settings: Optional[NodeSettings] = None,
           terrain: Optional[ReplayTerrain] = None) -> ReplayResult:
    """Run both models over the bag's samples at ``rate_hz`` with the node's stepping; the
    samples the node would drop (non-finite, above ``max_track_speed_mps``) are dropped.
    ``settings`` gives the covariance parameters (default: the node's defaults) and, with
    ``heading_source: imu``, the gyro's use: the bag's gyro readings are fed in time order
    with the speeds, as the node receives them.

    With ``terrain`` (a library), ``params`` and ``settings`` are its active terrain's
    (:meth:`TerrainSwitcher.start_values`); a terrain-topic message switches at its log time,
    the automatic choice's requests at the next period of the node's publish timer
    (``settings.publish_hz``), both at the stepper's step boundary, as in the node."""
    if terrain is not None:
        return _replay_terrain(data, params, rate_hz, input_timeout_s, max_track_speed_mps,
                               settings, terrain)
    stepper = FixedRateStepper(params, rate_hz, input_timeout_s, settings)
    t, side, u, dropped = data.usable_samples(max_track_speed_mps)
    gyro = data.gyro if stepper.gyro is not None else None
    g_t = gyro.t_ns if gyro is not None else np.zeros(0, np.int64)
    g_w = gyro.u_mps if gyro is not None else np.zeros(0)
    g = 0

    def feed_gyro(until_ns: int) -> None:
        nonlocal g
        while g < g_t.size and g_t[g] <= until_ns:
            stepper.add_gyro(int(g_t[g]), float(g_w[g]))
            g += 1

    if data.truth is not None:
        query = data.truth.t_ns
    else:
        query = _query_grid(t, NS // 10, int(round(input_timeout_s * NS)))
    rows_t: list[Optional[int]] = []
    dyn: list[tuple[float, ...]] = []
    kin: list[tuple[float, ...]] = []
    dyn_cov: list[np.ndarray] = []
    kin_cov: list[np.ndarray] = []
    j = 0
    steps = stale = 0
    for q in query:
        while j < t.size and t[j] <= q:
            if stepper.pending_samples >= _MAX_QUEUED:
                # long stretches between two query times: step up to here first (the same
                # result, see FixedRateStepper.advance_to) so the queue stays bounded
                feed_gyro(int(t[j]))
                res = stepper.advance_to(int(t[j]))
                steps += res.steps
                stale += res.stale_steps
            feed_gyro(int(t[j]))
            stepper.add_sample(int(t[j]), int(side[j]), float(u[j]))
            j += 1
        feed_gyro(int(q))
        res = stepper.advance_to(int(q))
        steps += res.steps
        stale += res.stale_steps
        _record(stepper, rows_t, dyn, kin, dyn_cov, kin_cov)
    if steps == 0:
        raise BagError(f"{data.path}: no model step had fresh samples of both tracks (each "
                       f"within input_timeout_s = {input_timeout_s:g} s)")
    return ReplayResult(np.array(rows_t, dtype=np.int64), np.array(dyn), np.array(kin),
                        steps, stale, np.array(dyn_cov), np.array(kin_cov), dropped)


_MAX_QUEUED = 5_000      # samples queued in the stepper before replay steps up to them


def _replay_terrain(data: BagData, params: Parameters, rate_hz: float, input_timeout_s: float,
                    max_track_speed_mps: float, settings: Optional[NodeSettings],
                    terrain: ReplayTerrain) -> ReplayResult:
    """:func:`replay` with a terrain library: the same feeding, with stops at the terrain
    messages, (with the automatic choice) at every publish-timer period and at every
    reference pose, which reaches the choice after the steps up to it, as in the node."""
    cfg = settings if settings is not None else NodeSettings()
    stepper = FixedRateStepper(params, rate_hz, input_timeout_s, cfg)
    switcher = terrain.switcher
    sel = switcher.selector
    if switcher.auto is not None:
        stepper.observer = switcher.auto.observe
    t, side, u, dropped = data.usable_samples(max_track_speed_mps)
    gyro = data.gyro if (stepper.gyro is not None or stepper.terrain_gyro is not None) \
        else None
    g_t = gyro.t_ns if gyro is not None else np.zeros(0, np.int64)
    g_w = gyro.u_mps if gyro is not None else np.zeros(0)
    query = data.truth.t_ns if data.truth is not None else \
        _query_grid(t, NS // 10, int(round(input_timeout_s * NS)))
    # stops: (time, kind, payload) with kind 0 a terrain message, 1 a timer period, 2 a query
    stops: list[tuple[int, int, Any]] = [(int(tm), 0, name) for tm, name in terrain.messages]
    if switcher.auto is not None and t.size:
        period = int(round(NS / cfg.publish_hz))
        stops += [(int(x), 1, None) for x in range(int(t[0]), int(t[-1]) + period, period)]
    stops += [(int(q), 2, None) for q in query]
    auto, check = switcher.auto, terrain.check
    ref = terrain.reference if auto is not None else None
    if ref is not None:
        stops += [(int(ref[0][k]), 3, k) for k in range(ref[0].size)]
    stops.sort(key=lambda s: (s[0], s[1]))
    warnings: list[str] = []
    rows_t: list[Optional[int]] = []
    dyn: list[tuple[float, ...]] = []
    kin: list[tuple[float, ...]] = []
    dyn_cov: list[np.ndarray] = []
    kin_cov: list[np.ndarray] = []
    j = g = 0
    steps = stale = 0
    for when, kind, payload in stops:
        while j < t.size and t[j] <= when:
            while g < g_t.size and g_t[g] <= t[j]:
                stepper.add_gyro(int(g_t[g]), float(g_w[g]))
                g += 1
            if stepper.pending_samples >= _MAX_QUEUED:
                res = stepper.advance_to(int(t[j]))
                steps, stale = steps + res.steps, stale + res.stale_steps
            stepper.add_sample(int(t[j]), int(side[j]), float(u[j]))
            if check is not None:
                check.add_sample(int(t[j]), int(side[j]), float(u[j]))
            j += 1
        while g < g_t.size and g_t[g] <= when:
            stepper.add_gyro(int(g_t[g]), float(g_w[g]))
            g += 1
        switcher.apply(stepper)                 # a request of the last period, at its boundary
        res = stepper.advance_to(when)
        steps, stale = steps + res.steps, stale + res.stale_steps
        if auto is not None and stepper.time_ns is not None:
            auto.mark(stepper.time_ns)
        if kind == 3 and ref is not None and auto is not None:
            k = int(payload)
            pose = (float(ref[1][k]), float(ref[2][k]), float(ref[3][k]))
            if check is None or check.add_reference(when, *pose):
                auto.observe_reference(when, *pose)
        elif kind == 1 and check is not None and auto is not None and \
                check.check(when, switcher.start_values()[0]):
            if check.fault is not None and check.fault != auto.reference_fault:
                # the node's diagnostics line, offline
                warnings.append(f"the reference gives the automatic terrain choice no "
                                f"evidence from {(when - int(t[0])) / NS:.3f} s: {check.fault}")
            auto.reference_verdict(check.fault, check.lag_s)
        if kind == 0:
            if sel.on_message(str(payload)) == "unknown":
                warnings.append(f"terrain {str(payload)[:80]!r} at {(when - int(t[0])) / NS:.3f}"
                                f" s is not in the library ({sel.library.listing()}): ignored")
            switcher.apply(stepper)
        elif kind == 2:
            _record(stepper, rows_t, dyn, kin, dyn_cov, kin_cov)
    if steps == 0:
        raise BagError(f"{data.path}: no model step had fresh samples of both tracks (each "
                       f"within input_timeout_s = {input_timeout_s:g} s)")
    return ReplayResult(np.array(rows_t, dtype=np.int64), np.array(dyn), np.array(kin),
                        steps, stale, np.array(dyn_cov), np.array(kin_cov), dropped,
                        list(sel.timeline), warnings)


def timeline_json(result: ReplayResult, start_ns: int) -> list[dict[str, Any]]:
    """``terrain_timeline`` of the JSON: time [s from the first sample], name, why."""
    return [{"time_s": round((s.t_ns - start_ns) / NS, 3), "name": s.name, "why": s.why}
            for s in (result.terrain_timeline or [])]


def _query_grid(t_ns: np.ndarray, tick_ns: int, timeout_ns: int) -> np.ndarray:
    """Times at which a replay without truth reads the models: a grid of ``tick_ns`` from
    the first sample, only where inputs are fresh (up to the timeout after each sample); a
    time gap adds no rows (the pose is held there), so the work is bounded by the samples."""
    t0 = int(t_ns[0])
    k = np.unique((t_ns - t0) // tick_ns)
    span = timeout_ns // tick_ns + 2
    fill = np.minimum(np.diff(k), span)
    first = np.repeat(k[:-1], fill)
    offset = np.arange(int(fill.sum())) - np.repeat(np.cumsum(fill) - fill, fill)
    return np.r_[first + offset, k[-1]].astype(np.int64) * tick_ns + t0


def _relative(x, y, th, i0: int = 0):
    """Poses expressed in the frame of pose i0 (translation and rotation removed)."""
    c, s = math.cos(th[i0]), math.sin(th[i0])
    dx, dy = x - x[i0], y - y[i0]
    return c * dx + s * dy, -s * dx + c * dy, th - th[i0]


def path_length(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.hypot(np.diff(x), np.diff(y)).sum())


@dataclass
class TruthTrack:
    """Ground truth at the compared samples, relative to its first pose: x, y [m], heading
    [rad] (unwrapped), yaw rate [rad/s], and its path length [m]."""

    x_m: np.ndarray
    y_m: np.ndarray
    theta_rad: np.ndarray
    omega_radps: np.ndarray
    distance_m: float

    @classmethod
    def of(cls, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray,
           omega_radps: np.ndarray) -> "TruthTrack":
        tx, ty, tth = _relative(x_m, y_m, np.unwrap(yaw_rad))
        return cls(tx, ty, tth, omega_radps, path_length(tx, ty))


#: the relative pose error's windows [s]: a second, a few seconds of a manoeuvre,
#: and a long stretch; the accuracy tables show the 5 s one
RPE_WINDOWS_S = (1.0, 5.0, 20.0)
#: a window counts in the translation figure [% of its distance] only where the truth moved at
#: least this mean speed over it [m/s]: a percentage of a standstill's path means nothing
#: (the heading figure takes every window)
RPE_MIN_SPEED_MPS = 0.1
#: a window is formed only where the truth has a sample within this factor of its length
#: (no window across a gap in the truth)
RPE_MAX_STRETCH = 1.25


def rpe_key(window_s: float, quantity: str, stat: str) -> str:
    """The metrics key of one relative-pose-error figure, e.g. ``rpe_5s_translation_pct_mean``
    (quantity 'translation_pct' or 'heading_deg', stat 'mean' or 'p95')."""
    return f"rpe_{window_s:g}s_{quantity}_{stat}"


#: every relative-pose-error key, in table order
RPE_KEYS = tuple(rpe_key(w, q, s) for w in RPE_WINDOWS_S
                 for q in ("translation_pct", "heading_deg") for s in ("mean", "p95"))


def window_pose_errors(model: tuple[np.ndarray, np.ndarray, np.ndarray],
                       truth: tuple[np.ndarray, np.ndarray, np.ndarray],
                       i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The relative pose error of windows (i[k], j[k]) of two trajectories (x [m], y [m],
    heading [rad], each (n,)): per window, the distance [m] between the model's displacement,
    in the frame of its own pose at i, and the truth's in the truth's (a heading error made
    before the window does not count), and the heading change's error [rad], wrapped to
    (-pi, pi]. This is E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) of Sturm et al. (2012, the TUM RGB-D
    benchmark) in the plane: |trans(E)| and angle(E). Shapes (m,), (m,)."""
    d = []
    for x, y, th in (model, truth):
        dx = np.empty(i.size)
        dy = np.empty(i.size)
        for k in range(i.size):
            a, b = int(i[k]), int(j[k])
            c, s = math.cos(th[a]), math.sin(th[a])
            ex, ey = x[b] - x[a], y[b] - y[a]
            dx[k], dy[k] = c * ex + s * ey, -s * ex + c * ey
        d.append((dx, dy, th[j] - th[i]))
    err = np.hypot(d[0][0] - d[1][0], d[0][1] - d[1][1])
    dh = d[0][2] - d[1][2]
    return err, np.remainder(dh + math.pi, 2.0 * math.pi) - math.pi   # no SIMD sin/cos


def relative_pose_error(t_s: np.ndarray, truth: TruthTrack, rows: np.ndarray,
                        windows_s: tuple[float, ...] = RPE_WINDOWS_S) -> dict[str, Any]:
    """Relative pose error of a model's rows (n, 6) at the truth samples (times t_s [s], (n,))
    over every window of each length in ``windows_s`` [s] that starts at a truth sample (the
    window ends at the first sample ``window`` later, if it comes within
    :data:`RPE_MAX_STRETCH` of it): translation in % of the truth's path over the window
    (windows where the truth moved at :data:`RPE_MIN_SPEED_MPS` or more) and heading [deg],
    each as mean and 95th percentile. Keys :func:`rpe_key`; None (and a reason) where no
    window fits."""
    t = np.asarray(t_s, dtype=float)
    s_m = np.r_[0.0, np.cumsum(np.hypot(np.diff(truth.x_m), np.diff(truth.y_m)))]
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    for w in windows_s:
        i = np.arange(t.size)
        j = np.searchsorted(t, t + w - 1e-9)
        ok = j < t.size
        i, j = i[ok], j[ok]
        ok = t[j] - t[i] <= RPE_MAX_STRETCH * w
        i, j = i[ok], j[ok]
        err, dh = window_pose_errors((rows[:, 0], rows[:, 1], rows[:, 2]),
                                     (truth.x_m, truth.y_m, truth.theta_rad), i, j)
        dist = s_m[j] - s_m[i]
        moving = dist >= RPE_MIN_SPEED_MPS * (t[j] - t[i])
        pct = 100.0 * err[moving] / dist[moving]
        head = np.degrees(np.abs(dh))
        for q, v, why in (("translation_pct", pct, f"no {w:g} s window where the truth moves"),
                          ("heading_deg", head, f"the truth is shorter than {w:g} s")):
            for stat, fn in (("mean", np.mean), ("p95", lambda a: np.percentile(a, 95.0))):
                key = rpe_key(w, q, stat)
                if v.size:
                    out[key] = round(float(fn(v)), 3)
                else:
                    out[key] = None
                    reasons[key] = why
    if reasons:
        out["null_reasons"] = reasons
    return out


def trajectory_metrics(truth: TruthTrack, rows: np.ndarray,
                       cov: Optional[np.ndarray] = None,
                       t_s: Optional[np.ndarray] = None) -> dict[str, Any]:
    """The paper's metrics of one model's rows (k, 6) at the truth samples, both trajectories
    aligned at the first sample; with the model's published covariances ``cov`` (k, 3, 3),
    also ``position_coverage_95``: the fraction of truth positions inside the 95 % ellipse;
    with the samples' times ``t_s`` [s] (k,), also the relative pose error
    (:func:`relative_pose_error`): what a model does over a few seconds, which the error since
    the first sample (decided by the first heading error) hides."""
    x, y, th = _relative(rows[:, 0], rows[:, 1], rows[:, 2])
    err = np.hypot(x - truth.x_m, y - truth.y_m)
    extra: dict[str, Any] = {}
    if cov is not None:
        extra["position_coverage_95"] = round(position_coverage(
            truth, rows, cov), 4)
    herr = np.degrees(np.abs(np.angle(np.exp(1j * (th - truth.theta_rad)))))
    werr = np.degrees(np.abs(rows[:, 5] - truth.omega_radps))
    dist = truth.distance_m
    rpe = relative_pose_error(t_s, truth, rows) if t_s is not None else {}
    reasons = rpe.pop("null_reasons", {})
    if not dist > 0:
        reasons = {"mean_position_error_pct": "the truth path has zero length", **reasons}
    return {
        "mean_position_error_m": round(float(err.mean()), 4),
        "max_position_error_m": round(float(err.max()), 4),
        "final_position_error_m": round(float(err[-1]), 4),
        "mean_position_error_pct": round(100.0 * float(err.mean()) / dist, 3) if dist > 0
        else None,
        "mean_yaw_rate_error_deg_s": round(float(werr.mean()), 4),
        "mean_heading_error_deg": round(float(herr.mean()), 3),
        "max_heading_error_deg": round(float(herr.max()), 3),
        **extra,
        **rpe,
        # JSON has no NaN: a value that cannot be had is null, with the reason beside it
        **({"null_reasons": reasons} if reasons else {}),
    }


def position_coverage(truth: TruthTrack, rows: np.ndarray, cov: np.ndarray) -> float:
    """Fraction of truth positions inside the model's 95 % position ellipse, in the frame
    both trajectories are aligned in (the model's pose at the first sample)."""
    x, y, _ = _relative(rows[:, 0], rows[:, 1], rows[:, 2])
    c, s = math.cos(rows[0, 2]), math.sin(rows[0, 2])
    rot = np.array([[c, s], [-s, c]])                   # odom -> aligned frame
    cov_xy = rot @ cov[:, :2, :2] @ rot.T
    err = np.stack([x - truth.x_m, y - truth.y_m], axis=1)
    return float(np.mean(inside_ellipse_95(err, cov_xy)))


def metrics(data: BagData, result: ReplayResult) -> dict[str, Any]:
    """The paper's metrics for both models against the bag's ground truth."""
    tr = data.truth
    assert tr is not None
    truth = TruthTrack.of(tr.x_m, tr.y_m, tr.yaw_rad, tr.yaw_rate_radps())
    t_s = (tr.t_ns - tr.t_ns[0]) / NS
    out = {name: trajectory_metrics(truth, arr, cov, t_s)
           for name, arr, cov in (("dynamics", result.dynamics, result.dynamics_cov),
                                  ("kinematic", result.kinematic, result.kinematic_cov))}
    return {"distance_m": round(truth.distance_m, 2), "models": out}


def summary(result: ReplayResult) -> dict[str, Any]:
    """Trajectory summaries when the bag has no ground truth."""
    out = {}
    for name, arr in (("dynamics", result.dynamics), ("kinematic", result.kinematic)):
        out[name] = {"distance_m": round(path_length(arr[:, 0], arr[:, 1]), 2),
                     "final_x_m": round(float(arr[-1, 0]), 3),
                     "final_y_m": round(float(arr[-1, 1]), 3),
                     "final_heading_deg": round(math.degrees(float(arr[-1, 2])), 2)}
    return {"distance_m": out["dynamics"]["distance_m"], "models": out}


TABLE_ROWS = (("mean position error [m]", "mean_position_error_m"),
              ("max position error [m]", "max_position_error_m"),
              ("mean position error [% of distance]", "mean_position_error_pct"),
              ("mean yaw-rate error [deg/s]", "mean_yaw_rate_error_deg_s"),
              ("max heading error [deg]", "max_heading_error_deg"),
              ("truth inside the 95 % ellipse [fraction]", "position_coverage_95"),
              *((f"RPE {w:g} s translation, {stat} [% of window]",
                 rpe_key(w, "translation_pct", stat))
                for w in RPE_WINDOWS_S for stat in ("mean", "p95")),
              *((f"RPE {w:g} s heading, {stat} [deg]", rpe_key(w, "heading_deg", stat))
                for w in RPE_WINDOWS_S for stat in ("mean", "p95")))


def comparison_table(models: dict[str, dict[str, Any]], indent: str = "") -> list[str]:
    """Lines of a kinematic-vs-dynamics table of the metrics of :func:`metrics` (and of the
    gyro-aided rows ``kinematic_imu``, ``dynamics_imu`` where present)."""
    cols = [m for m in ("kinematic", "dynamics", "kinematic_imu", "dynamics_imu")
            if m in models]
    width = max(12, *(len(m) + 2 for m in cols))
    lines = [f"{indent}{'':38s}" + "".join(f"{m:>{width}s}" for m in cols)]
    for label, key in TABLE_ROWS:
        if key not in models["kinematic"]:
            continue
        lines.append(f"{indent}{label:38s}" + "".join(
            _cell(models[m].get(key), width) for m in cols))
    return lines


def _cell(value: Any, width: int = 12) -> str:
    """A table cell: a metric without a value (null in the JSON, e.g. the percentage of a
    zero-length truth path) is shown as '-', not formatted as a number."""
    return f"{'-' if value is None else value:>{width}}"


def report(data: BagData, result: ReplayResult, params_path: Optional[str] = None,
           truth_topic: Optional[str] = None, rate_hz: float = 100.0) -> dict[str, Any]:
    """The JSON report of ``trackdyn-odom replay``."""
    start = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    end = max(int(data.left.t_ns[-1]), int(data.right.t_ns[-1]))
    rep: dict[str, Any] = {"bag": str(data.path), "duration_s": round((end - start) / NS, 3)}
    if data.truth is not None:
        rep.update(metrics(data, result))
        rep["truth_topic"] = truth_topic
        rep["truth_samples"] = int(data.truth.t_ns.size)
    else:
        rep.update(summary(result))
        rep["truth_topic"] = None
    rep.update({"rate_hz": rate_hz, "params": params_path,
                "input_samples": {"left": int(data.left.t_ns.size),
                                  "right": int(data.right.t_ns.size)},
                "dropped_samples": result.dropped_samples,
                "skipped_messages": data.skipped_messages,
                "model_steps": result.steps, "stale_steps": result.stale_steps})
    return rep


def input_warnings(data: BagData, result: Optional[ReplayResult], max_track_speed_mps: float,
                   input_timeout_s: float = 0.5, rate_hz: float = 100.0) -> list[str]:
    """One line per input problem worked around (the node does the same): undecodable
    messages skipped, samples dropped, truth stamps that run backwards, and (with a replay
    ``result``) more time without fresh inputs than the start-up before both sides arrived."""
    out = []
    if data.skipped_messages:
        out.append(f"{data.skipped_messages} messages could not be decoded and were skipped")
    dropped = data.left.u_mps.size + data.right.u_mps.size - data.merged_samples(
        max_track_speed_mps)[0].size
    if dropped:
        out.append(f"{dropped} sprocket samples were dropped (NaN, infinite or faster than "
                   f"{max_track_speed_mps:g} m/s), as the node drops them")
    tr = data.truth
    if tr is not None and tr.dropped_jumps and tr.first_jump is not None:
        t_ns, x, y = tr.first_jump
        start = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
        out.append(f"{tr.dropped_jumps} ground-truth poses jumped farther than "
                   f"{max_track_speed_mps:g} m/s (max_track_speed_mps) allows and were dropped, "
                   f"as adaptation drops them (first at {(t_ns - start) / NS:.3f} s: "
                   f"x={x:.6g} m, y={y:.6g} m)")
    if tr is not None and tr.stamps_backwards:
        out.append(f"{tr.stamps_backwards} ground-truth header stamps run backwards "
                   "(earlier than the stamp logged before them) while the log time runs "
                   "forwards; the truth was sorted by its stamps, which makes another "
                   "trajectory if they are wrong: try --truth-stamp log")
    if result is not None and result.stale_steps / rate_hz > input_timeout_s:
        out.append(f"{result.stale_steps / rate_hz:.6g} s without fresh inputs (pose held, "
                   "twist zero)")
    return out


def save_figure(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure as a PNG at ``path`` and close it; written beside the target
    and renamed, so a failure leaves no 0-byte or half-written PNG. The PNG's ``Description``
    (a tEXt chunk) lists its legends' labels: what each line is and which values its model
    ran with, readable by a script (and a test) as well as in the image."""
    import matplotlib.pyplot as plt

    try:
        fig.tight_layout()
        labels = [t.get_text() for ax in fig.axes if ax.get_legend() is not None
                  for t in ax.get_legend().get_texts()]
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png",
                        metadata={"Description": "; ".join(dict.fromkeys(labels))})
    finally:
        plt.close(fig)
    return path


def write_plots(data: BagData, result: ReplayResult, out_dir: str | Path,
                kinematic_label: str = "kinematic", dynamics_label: str = "dynamics"
                ) -> list[Path]:
    """PNG figures like the paper's Figures 7-12; returns their paths. ``kinematic_label``
    and ``dynamics_label`` name the models in the legends, with the values they ran with
    where the caller knows them (e.g. 'kinematic (start: fit refused)')."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    files = []

    def save(fig, name):
        files.append(save_figure(fig, out / name))

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for samples, label in ((data.left, "left track"), (data.right, "right track")):
        ok = np.isfinite(samples.u_mps)              # dropped samples are not plotted
        ax.plot((samples.t_ns[ok] - t0) / NS, samples.u_mps[ok], lw=0.8, label=label)
    ax.set(xlabel="time [s]", ylabel="track speed [m/s]", title="Sprocket (track) speeds")
    ax.legend()
    save(fig, "speeds.png")

    t = (result.t_ns - t0) / NS
    dyn, kin = result.dynamics, result.kinematic
    truth = data.truth
    if truth is not None:
        tx, ty, tth = _relative(truth.x_m, truth.y_m, np.unwrap(truth.yaw_rad))
        tw = truth.yaw_rate_radps()
    dx, dy, dth = _relative(dyn[:, 0], dyn[:, 1], dyn[:, 2])
    kx, ky, kth = _relative(kin[:, 0], kin[:, 1], kin[:, 2])

    fig, ax = plt.subplots(figsize=(6.5, 6))
    if truth is not None:
        ax.plot(tx, ty, "k", lw=1.6, label="ground truth")
    ax.plot(dx, dy, lw=1.2, label=dynamics_label)
    ax.plot(kx, ky, lw=1.2, ls="--", label=kinematic_label)
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Trajectory")
    ax.axis("equal")
    ax.legend()
    save(fig, "trajectory.png")

    fig, ax = plt.subplots(figsize=(8, 3.2))
    if truth is not None:
        ax.plot(t, np.degrees(tth), "k", lw=1.4, label="ground truth")
    ax.plot(t, np.degrees(dth), label=dynamics_label)
    ax.plot(t, np.degrees(kth), ls="--", label=kinematic_label)
    ax.set(xlabel="time [s]", ylabel="heading [deg]", title="Heading")
    ax.legend()
    save(fig, "heading.png")

    fig, ax = plt.subplots(figsize=(8, 3.2))
    if truth is not None:
        ax.plot(t, np.degrees(tw), "k", lw=1.4, label="ground truth")
    ax.plot(t, np.degrees(dyn[:, 5]), label=dynamics_label)
    ax.plot(t, np.degrees(kin[:, 5]), ls="--", label=kinematic_label)
    ax.set(xlabel="time [s]", ylabel="yaw rate [deg/s]", title="Yaw rate")
    ax.legend()
    save(fig, "yaw_rate.png")

    if truth is not None:
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
        a1.plot(t, np.hypot(dx - tx, dy - ty), label=dynamics_label)
        a1.plot(t, np.hypot(kx - tx, ky - ty), ls="--", label=kinematic_label)
        a1.set(ylabel="position error [m]", title="Errors against ground truth")
        a1.legend()
        a2.plot(t, np.degrees(np.abs(dyn[:, 5] - tw)), label=dynamics_label)
        a2.plot(t, np.degrees(np.abs(kin[:, 5] - tw)), ls="--", label=kinematic_label)
        a2.set(xlabel="time [s]", ylabel="yaw-rate error [deg/s]")
        save(fig, "errors.png")
    return files

"""Calibration of both models from drives with ground truth (bounded least squares, scipy).

The dynamics model (terrain, and where unknown some geometry) and the kinematic baseline
(diff_drive_controller's multipliers, or the ICR positions) are fitted to the same bags with
the same residuals, so that their after-fit figures compare like for like.

Residuals, after a settling time at the start of each bag (the model starts at rest):

* yaw rate, model minus truth, in units of 0.2 deg/s;
* body speed |v|, model minus truth, in units of 0.1 m/s;
* position drift over 5 s windows: each window's displacement expressed in the frame of its
  own starting heading (so a heading error made earlier does not count again), model minus
  truth, in units of 1 m (it integrates the two others, so it counts less).

The step inputs are built once per bag with the node's stepping rules
(:meth:`FixedRateStepper.schedule`, with the node's ``input_timeout_s`` and
``max_track_speed_mps``); each evaluation only reruns the model's kernel. An interval without
fresh inputs (a time gap in the bag, a dropout longer than the timeout) is one stale step in
the prepared run, whatever its length, as in the node: pose held, twist zero, the dynamics
restarts from rest after it. Truth samples in a stale interval, and in the first ``settle_s``
after each restart, are not fitted, and no drift window spans a stale interval.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional, Sequence

import numpy as np

from ...model.models import DynamicsModel, KinematicModel
from ...model.parameters import NodeSettings, ParameterError, Parameters, model_keys
from ...model.stepping import FixedRateStepper
from ..io.bagio import NS, BagData, BagError

DEFAULT_FIT = ("terrain.shear_modulus_m", "terrain.lateral_shear_ratio",
               "terrain.rolling_resistance", "terrain.friction_angle_deg")
#: what the kinematic baseline fits by default, per ``kinematic.model``
KINEMATIC_FIT = {"differential": ("kinematic.tread_multiplier", "kinematic.left_speed_multiplier",
                                  "kinematic.right_speed_multiplier"),
                 "icr": ("kinematic.icr_left_m", "kinematic.icr_right_m",
                         "kinematic.icr_longitudinal_m")}
#: fit ranges: physical limits for the model, not the parameters' validity bounds
BOUNDS = {"terrain.shear_modulus_m": (0.0001, 0.2), "terrain.lateral_shear_ratio": (0.2, 2.0),
          "terrain.rolling_resistance": (0.0, 0.3), "terrain.friction_angle_deg": (5.0, 45.0),
          "terrain.cohesion_pa": (0.0, 50000.0), "vehicle.yaw_inertia_kgm2": (0.1, 1e6),
          "vehicle.cog_height_m": (0.0, 3.0), "vehicle.contact_length_m": (0.1, 10.0),
          "vehicle.tread_m": (0.1, 10.0),
          "kinematic.tread_multiplier": (0.2, 5.0), "kinematic.left_speed_multiplier": (0.5, 1.5),
          "kinematic.right_speed_multiplier": (0.5, 1.5), "kinematic.icr_left_m": (0.01, 10.0),
          "kinematic.icr_right_m": (-10.0, -0.01), "kinematic.icr_longitudinal_m": (-5.0, 5.0)}
MODELS = ("dynamics", "kinematic")
SCALE = {"yaw_rate_deg_s": 0.2, "speed_mps": 0.1, "drift_m": 1.0}
WINDOW_S = 5.0


@dataclass(frozen=True)
class Objective:
    """What a fit minimises: residual groups with their scales (the residual worth one unit of
    cost, in the group's unit) and the window [s] of the drift and heading-change groups."""

    scales: dict[str, float]
    window_s: float


#: ``rates`` (the default): per-sample yaw rate and speed, and 5 s window drift — right for
#: truth with clean rates (RTK GNSS/INS, the Table 2 circles). ``trajectory``: 20 s window drift
#: and heading change only — for truth whose rates are noisy (lidar/ICP at 5-10 Hz: on the
#: DRIVE Warthog bags the per-sample ICP yaw rate is noise the fit chases, and every model
#: fitted this way is 20-40 % better held out).
OBJECTIVES = {"rates": Objective(SCALE, WINDOW_S),
              "trajectory": Objective({"drift_m": 1.0, "heading_deg": 1.0}, 20.0),
              # a gyro as the only reference (online adaptation through a GNSS outage): its
              # yaw rate, and the heading change it integrates over 5 s windows
              "gyro": Objective({"yaw_rate_deg_s": 0.2, "heading_deg": 1.0}, 5.0)}


@dataclass
class Run:
    """One bag prepared for fitting: step inputs and the truth at the compared steps."""

    name: str
    ul: np.ndarray
    ur: np.ndarray
    idx: np.ndarray            # step index (row of DynamicsModel.run) of each truth sample used
    t_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    omega: np.ndarray
    speed: np.ndarray
    turning: float             # mean |omega| of the truth [rad/s]
    #: steps (rows) that stand for a whole stale interval: the model stops there (pose held,
    #: twist zero) instead of stepping; empty for a bag without outages
    stale_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: step (on the clock's dt grid, counted from ``t_start_ns``) at which each row starts,
    #: and one more entry: the steps in the run (a stale row stands for several steps);
    #: default: one step per row
    starts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    t_start_ns: int = 0        # clock time of step 0 [ns]

    def __post_init__(self) -> None:
        if self.starts.size == 0:
            self.starts = np.arange(self.ul.size + 1, dtype=np.int64)
        elif self.starts.size != self.ul.size + 1:
            raise ValueError(f"Run.starts has {self.starts.size} entries for {self.ul.size} "
                             "rows (one per row and the total)")


#: most steps with fresh inputs one bag may give calibration: 24 h at 100 Hz (its arrays and
#: every model evaluation grow with them)
MAX_RUN_STEPS = 8_640_000
_FEED_CHUNK = 5_000          # samples handed to the stepper at a time (its queue is bounded)


def prepare(data: BagData, rate_hz: float = 100.0, settle_s: float = 5.0,
            settings: Optional[NodeSettings] = None, stale_samples: bool = False) -> Run:
    """Step inputs and aligned truth of one bag, with the node's stepping rules (``settings``:
    ``input_timeout_s``, ``max_track_speed_mps``; default the node's defaults).

    Constant time and memory per stale interval, whatever its length. Truth samples that fall
    in a stale interval are dropped unless ``stale_samples`` (evaluation compares them, with
    the held pose, as the node publishes it); so are those within ``settle_s`` of the bag's
    first sample or of a restart after an outage. Raises BagError with one line for a bag
    without usable truth, without a usable sample of a side, or with too few samples.
    """
    cfg = settings if settings is not None else NodeSettings()
    if data.truth is None or data.truth.t_ns.size == 0:     # none, or none in this piece
        raise BagError(f"{data.path}: no ground truth (nav_msgs/Odometry or "
                       "geometry_msgs/PoseStamped): it cannot be used for calibration")
    t, side, u, _ = data.usable_samples(cfg.max_track_speed_mps)
    st = FixedRateStepper(Parameters(), rate_hz, cfg.input_timeout_s)
    tr = data.truth
    first = int(t[0])
    end = max(int(t[-1]), int(tr.t_ns[-1]))
    t_start = first - first % st.dt_ns
    ul: list[float] = []
    ur: list[float] = []
    starts: list[int] = []       # global step index at which each entry starts
    stale: list[int] = []        # entries standing for a stale interval
    step = fresh_steps = 0
    # the samples go in chunks, each followed by the steps up to its last sample: the same
    # schedule as all at once (later samples are never earlier), with a bounded queue
    for a in [*range(0, t.size, _FEED_CHUNK), None]:
        if a is not None:
            b = min(a + _FEED_CHUNK, t.size)
            for k in range(a, b):
                st.add_sample(int(t[k]), int(side[k]), float(u[k]))
        el, er, fresh, count = st.schedule(int(t[b - 1]) if a is not None else end)
        for i in range(len(fresh)):
            if not fresh[i] and stale and stale[-1] == len(ul) - 1:
                step += count[i]             # consecutive stale entries: one interval
                continue
            if not fresh[i]:
                stale.append(len(ul))
            else:
                fresh_steps += 1
            ul.append(el[i])
            ur.append(er[i])
            starts.append(step)
            step += count[i]
        if fresh_steps > MAX_RUN_STEPS:
            raise BagError(f"{data.path}: more than {MAX_RUN_STEPS / rate_hz / 3600:g} h of "
                           f"driving at {rate_hz:g} Hz; split the bag")
    if fresh_steps == 0:
        raise BagError(f"{data.path}: no step with fresh samples of both tracks (each side "
                       f"within input_timeout_s = {cfg.input_timeout_s:g} s of the other)")
    starts_a = np.asarray(starts + [step], dtype=np.int64)
    stale_a = np.asarray(stale, dtype=np.int64)
    # truth sample -> the state after the step ending at its time -> the entry holding it
    g = (tr.t_ns - t_start) // st.dt_ns - 1
    row = np.searchsorted(starts_a[:-1], g, side="right") - 1
    in_run = (g >= 0) & (g < step) & (row >= 0)
    row = np.clip(row, 0, len(starts) - 1)
    is_stale = np.isin(row, stale_a)
    # time since the bag's first sample, or since the restart after the last outage [s]
    before = np.searchsorted(stale_a, row, side="left")      # stale entries before the row
    restart = starts_a[np.minimum(stale_a[np.maximum(before - 1, 0)] + 1, len(starts) - 1)] \
        if stale_a.size else np.zeros_like(row)
    since_s = np.where(before > 0, (tr.t_ns - (t_start + restart * st.dt_ns)) / NS,
                       (tr.t_ns - first) / NS)
    keep = in_run & (since_s >= settle_s) & (stale_samples | ~is_stale)
    if keep.sum() < 10:
        raise BagError(f"{data.path}: fewer than 10 usable ground-truth samples ({int(keep.sum())}"
                       f" of {tr.t_ns.size}; the first {settle_s:g} s of each stretch with "
                       "fresh inputs are not used)")
    yaw = np.unwrap(tr.yaw_rad)
    t_s = (tr.t_ns - t_start) / NS       # relative: epoch ns do not fit a float64
    omega = tr.yaw_rate_radps()
    vx = np.gradient(tr.x_m, t_s)
    vy = np.gradient(tr.y_m, t_s)
    speed = np.hypot(vx, vy)
    return Run(str(data.path), np.asarray(ul), np.asarray(ur), row[keep].astype(np.int64),
               t_s[keep], tr.x_m[keep], tr.y_m[keep], yaw[keep], omega[keep], speed[keep],
               float(np.mean(np.abs(omega[keep]))), stale_a, starts_a, t_start)


def model_of(name: str) -> str:
    """Which model a parameter belongs to: 'kinematic' for ``kinematic.*``, else 'dynamics'."""
    return "kinematic" if name.startswith("kinematic.") else "dynamics"


def run_model(params: Parameters, run: Run, rate_hz: float = 100.0,
              model: str = "dynamics") -> np.ndarray:
    """Model rows (x, y, theta, vx, vy, omega) of every step of the run, stopping (pose held,
    twist zero) at its stale steps as the node does."""
    cls = KinematicModel if model == "kinematic" else DynamicsModel
    m = cls(params, rate_hz)
    if run.stale_steps.size == 0:
        return m.run(run.ul, run.ur)
    out = np.empty((run.ul.size, 6))
    run_rows(m, run, 0, run.ul.size, out)
    return out


def run_rows(m: DynamicsModel | KinematicModel, run: Run, a: int, b: int,
             out: np.ndarray,
             segment: Optional[Callable[[int, int], np.ndarray]] = None) -> None:
    """Step ``m`` over the run's rows ``a:b`` into ``out[a:b]`` (k, 6), stopping it at the
    stale rows (pose held, twist zero) as the node does. ``segment(i, j)`` steps ``m`` over
    the fresh rows ``i:j`` and returns their rows (default: ``m.run`` on their inputs)."""
    if segment is None:
        def segment(i: int, j: int) -> np.ndarray:
            return m.run(run.ul[i:j], run.ur[i:j])
    stale = run.stale_steps
    for s in stale[np.searchsorted(stale, a):np.searchsorted(stale, b)]:
        if s > a:
            out[a:s] = segment(a, int(s))
        m.stop()
        out[s] = m.pose + m.twist
        a = int(s) + 1
    if a < b:
        out[a:b] = segment(a, b)


def model_at_truth(params: Parameters, run: Run, rate_hz: float = 100.0,
                   model: str = "dynamics") -> np.ndarray:
    """Model rows (x, y, theta, vx, vy, omega) at the run's truth samples."""
    return run_model(params, run, rate_hz, model)[run.idx]


def _windows(t: np.ndarray, window_s: float = WINDOW_S,
             run: Optional[Run] = None) -> list[tuple[int, int]]:
    """Consecutive windows (i, j) of at least ``window_s`` over the samples; with ``run``,
    none that spans one of its stale steps (the model restarted from rest there)."""
    out, i = [], 0
    while i < len(t):
        j = int(np.searchsorted(t, t[i] + window_s))
        if j >= len(t):
            break
        if run is None or run.stale_steps.size == 0 or \
                np.searchsorted(run.stale_steps, run.idx[i]) == \
                np.searchsorted(run.stale_steps, run.idx[j]):
            out.append((i, j))
        i = j
    return out


def residual_groups(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                    model: str = "dynamics", window_s: float = WINDOW_S,
                    rows: Optional[Sequence[np.ndarray]] = None) -> dict[str, np.ndarray]:
    """Unscaled residuals by group: yaw rate [deg/s], speed [m/s], and over windows of
    ``window_s``: drift [m] (in the frame of the window's start heading) and heading change
    [deg]. ``rows``: each run's :func:`model_at_truth`, where they are known."""
    yaw, spd, drift, head = [], [], [], []
    for n, run in enumerate(runs):
        m = model_at_truth(params, run, rate_hz, model) if rows is None else rows[n]
        yaw.append(np.degrees(m[:, 5] - run.omega))
        spd.append(np.hypot(m[:, 3], m[:, 4]) - run.speed)
        for i, j in _windows(run.t_s, window_s, run):
            head.append(math.degrees((m[j, 2] - m[i, 2]) - (run.yaw[j] - run.yaw[i])))
            for src, (x, y, th) in (("m", (m[:, 0], m[:, 1], m[:, 2])),
                                    ("t", (run.x, run.y, run.yaw))):
                c, s = math.cos(th[i]), math.sin(th[i])
                dx, dy = x[j] - x[i], y[j] - y[i]
                if src == "m":
                    mx, my = c * dx + s * dy, -s * dx + c * dy
                else:
                    drift.append(mx - (c * dx + s * dy))
                    drift.append(my - (-s * dx + c * dy))
    return {"yaw_rate_deg_s": np.concatenate(yaw), "speed_mps": np.concatenate(spd),
            "drift_m": np.asarray(drift), "heading_deg": np.asarray(head)}


def mean_yaw_rate_error_deg_s(params: Parameters, runs: Sequence[Run],
                              model: str = "dynamics") -> float:
    """Mean over runs of the mean |yaw-rate error| [deg/s] after settling (Table 2's metric)."""
    return float(np.mean([np.mean(np.abs(residual_groups(params, [r], model=model)
                                         ["yaw_rate_deg_s"])) for r in runs]))


@dataclass
class FitResult:
    """One model's fit: values with 1-sigma and correlations, residuals before and after."""

    model: str
    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    sigma: np.ndarray
    correlation: np.ndarray
    before: dict[str, float]
    after: dict[str, float]
    params: Parameters
    warnings: list[str] = field(default_factory=list)
    evaluations: int = 0
    cost_before: float = math.nan      # the objective (sum of squared scaled residuals)
    cost_after: float = math.nan


def _rms(groups: dict[str, np.ndarray]) -> dict[str, float]:
    out = {k: float(np.sqrt(np.mean(v ** 2))) if v.size else 0.0 for k, v in groups.items()}
    out["mean_abs_yaw_rate_deg_s"] = float(np.mean(np.abs(groups["yaw_rate_deg_s"])))
    return out


def _scaled(groups: dict[str, np.ndarray], goal: Objective) -> np.ndarray:
    """The least-squares residual vector: each group weighted per sample and by its scale;
    groups of different sizes count by their own number of samples."""
    return np.concatenate([groups[k] / goal.scales[k] / math.sqrt(max(1, groups[k].size))
                           for k in goal.scales])


def scaled_residuals(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                     model: str = "dynamics", objective: str = "rates") -> np.ndarray:
    """The fit's residual vector of ``params`` on ``runs`` (its squares sum to the cost)."""
    goal = OBJECTIVES[objective]
    return _scaled(residual_groups(params, runs, rate_hz, model, goal.window_s), goal)


def objective_cost(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                   model: str = "dynamics", objective: str = "rates") -> float:
    """The fit's cost (sum of squared scaled residuals) of ``params`` on ``runs``."""
    return float(np.sum(scaled_residuals(params, runs, rate_hz, model, objective) ** 2))


def _check_fit_names(names: Sequence[str]) -> None:
    if not names:
        raise ParameterError("--fit: no parameter names given")
    known = model_keys()
    for n in names:
        if n not in known:
            raise ParameterError(f"--fit {n}: unknown parameter")
        if n not in BOUNDS:
            raise ParameterError(f"--fit {n}: not a fittable parameter (fittable: "
                                 f"{', '.join(BOUNDS)})")


def _start_value(base: Parameters, name: str) -> float:
    """The starting value of a fit; the ICR positions default to the tread's ±B/2."""
    value = base.get(name)
    if value is None and name in ("kinematic.icr_left_m", "kinematic.icr_right_m"):
        value = base.icr_lateral_m()[0 if name.endswith("left_m") else 1]
    return float(value)


class _Residuals:
    """The fit's residual function of the parameter vector x, picklable (for the Jacobian's
    worker processes): the scaled residuals of ``base`` with ``names`` set to x on ``runs``, or
    ``wall`` (a constant of high cost) where the combination is invalid
    (parameters._check_validity); the second value says which."""

    def __init__(self, runs: Sequence[Run], base: Parameters, names: Sequence[str],
                 rate_hz: float, model: str, goal: Objective) -> None:
        self.runs, self.base, self.names = list(runs), base, list(names)
        self.rate_hz, self.model, self.goal = rate_hz, model, goal
        self.wall: Optional[np.ndarray] = None

    def groups(self, p: Parameters, rows: Optional[Sequence[np.ndarray]] = None
               ) -> dict[str, np.ndarray]:
        return residual_groups(p, self.runs, self.rate_hz, self.model, self.goal.window_s,
                               rows)

    def evaluate(self, x: np.ndarray,
                 rows_of: Optional[Callable[[np.ndarray], Sequence[np.ndarray]]] = None
                 ) -> tuple[np.ndarray, bool, Optional[dict[str, np.ndarray]]]:
        """:meth:`__call__`'s two values and the unscaled groups (None on the wall);
        ``rows_of(x)``: each run's model rows at its truth samples (e.g. from other
        processes; default: run here)."""
        try:
            p = self.base.replace(dict(zip(self.names, x)))
        except ParameterError:
            # a combination the model cannot represent inside the box: a wall of cost,
            # which the trust region steps back from
            if self.wall is None:
                raise
            return self.wall, True, None
        groups = self.groups(p, rows_of(x) if rows_of is not None else None)
        return _scaled(groups, self.goal), False, groups

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, bool]:
        r, out, _ = self.evaluate(x)
        return r, out


#: the residual function of the fit whose Jacobian a worker process evaluates (set once per
#: worker by the pool's initializer: the runs are sent once, not with every column)
_WORKER_RESIDUALS: list[_Residuals] = []


def _init_jacobian_worker(res: _Residuals) -> None:
    _WORKER_RESIDUALS[:] = [res]


def _jacobian_column(x: np.ndarray) -> tuple[np.ndarray, bool]:
    return _WORKER_RESIDUALS[0](x)


def _truth_rows(job: tuple[np.ndarray, int]) -> np.ndarray:
    """The model rows at the truth samples of run ``i`` of the worker's fit at ``x`` (valid:
    checked by the caller)."""
    x, i = job
    res = _WORKER_RESIDUALS[0]
    return model_at_truth(res.base.replace(dict(zip(res.names, x))), res.runs[i],
                          res.rate_hz, res.model)


def calibrate(runs: Sequence[Run], base: Parameters,
              fit: Sequence[str] = DEFAULT_FIT, rate_hz: float = 100.0,
              objective: str = "rates", max_evaluations: int = 200,
              jacobian_jobs: int = 1) -> FitResult:
    """Bounded least squares of the chosen parameters of one model; warnings for weak fits.

    The names decide the model: ``kinematic.*`` names fit the kinematic baseline (as
    configured by ``kinematic.model`` in ``base``), any others the dynamics model.
    ``objective`` names the residuals minimised (:data:`OBJECTIVES`). ``jacobian_jobs`` > 1
    evaluates the finite-difference Jacobian's columns in that many worker processes, and the
    runs of each point the search tries side by side in them: the same evaluations, so the
    same result bit for bit, in less time.
    """
    from scipy.optimize import least_squares

    names = list(fit)
    _check_fit_names(names)
    models = {model_of(n) for n in names}
    if len(models) > 1:
        raise ParameterError("--fit: kinematic.* and dynamics parameters are fitted one model "
                             "at a time (crossval.calibrate_bags fits both)")
    model = models.pop()
    lb = np.array([BOUNDS[n][0] for n in names])
    ub = np.array([BOUNDS[n][1] for n in names])
    raw = np.array([_start_value(base, n) for n in names])
    x0 = np.clip(raw, lb, ub)
    if objective not in OBJECTIVES:
        raise ParameterError(f"--objective {objective!r}: must be one of "
                             f"{', '.join(OBJECTIVES)}")
    goal = OBJECTIVES[objective]
    count = [0]
    outside = [0]
    resid = _Residuals(runs, base, names, rate_hz, model, goal)
    # the residuals of the points evaluated in this process, by x: the start is asked for by
    # the report and by the search, the solution by the search and the report (the same
    # evaluation each time, so it is run once); the start and the latest points are kept,
    # enough for the solution and the Jacobian's columns after it
    seen: dict[bytes, tuple[np.ndarray, bool, Optional[dict[str, np.ndarray]]]] = {}
    keep = len(names) + 3
    # where the runs of a point are evaluated (None: here, one after the other)
    rows_of: list[Optional[Callable[[np.ndarray], Sequence[np.ndarray]]]] = [None]

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, bool, Optional[dict[str, np.ndarray]]]:
        key = np.asarray(x, dtype=float).tobytes()
        if key not in seen:
            count[0] += 1
            r, out, groups = resid.evaluate(x, rows_of[0])
            outside[0] += out
            if len(seen) > keep:
                del seen[next(k for k in seen if k != x0.tobytes())]
            seen[key] = (r, out, groups)
        return seen[key]

    def fun(x: np.ndarray) -> np.ndarray:
        return evaluate(x)[0].copy()          # the search's own array, the cache's intact

    if np.array_equal(raw, x0):
        r0, _, groups0 = evaluate(x0)
        assert groups0 is not None             # base itself is valid
        before = _rms(groups0)
    else:
        before = _rms(resid.groups(base))
        r0 = fun(x0)
    cost_before = float(np.sum(r0 ** 2))
    resid.wall = np.full(r0.size, math.sqrt(100.0 * max(cost_before, 1.0) / max(1, r0.size)))
    options = dict(bounds=(lb, ub), x_scale=np.maximum(np.abs(x0), 1e-3) * 0.3,
                   diff_step=1e-3, xtol=1e-6, ftol=1e-8, max_nfev=max_evaluations)
    if jacobian_jobs > 1 and len(names) > 1:
        import concurrent.futures

        with concurrent.futures.ProcessPoolExecutor(
                min(jacobian_jobs, len(names)), initializer=_init_jacobian_worker,
                initargs=(resid,)) as pool:
            def columns(_f: Callable, xs: Iterable[np.ndarray]) -> list[np.ndarray]:
                # scipy passes its wrapper of fun: the workers evaluate fun's residuals
                got = list(pool.map(_jacobian_column, list(xs)))
                count[0] += len(got)
                outside[0] += sum(out for _, out in got)
                return [r for r, _ in got]
            if len(runs) > 1:
                # the search's own points too: their runs side by side in the workers
                rows_of[0] = lambda x: list(pool.map(_truth_rows,
                                                     [(x, i) for i in range(len(runs))]))
            res = least_squares(fun, x0, workers=columns, **options)
            rows_of[0] = None
    else:
        res = least_squares(fun, x0, **options)
    fitted = base.replace(dict(zip(names, res.x)))
    groups_after = evaluate(res.x)[2]
    after = _rms(groups_after if groups_after is not None else resid.groups(fitted))
    jac = res.jac
    dof = max(1, res.fun.size - len(names))
    s2 = 2.0 * res.cost / dof
    try:
        cov = np.linalg.pinv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.full((len(names), len(names)), np.nan)
    sigma = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sigma, sigma)
    warnings = []
    col = np.linalg.norm(jac, axis=0) * np.maximum(np.abs(res.x), 1e-9)
    for i, n in enumerate(names):
        if col[i] < 1e-3 * max(col.max(), 1e-300) or not np.isfinite(sigma[i]) or \
                sigma[i] > abs(res.x[i]):
            hint = " (no turns in the drive?)" if "lateral" in n or "shear_modulus" in n \
                and max(r.turning for r in runs) < 0.02 else ""
            warnings.append(f"{n}: the drive does not excite it{hint}; its value is not "
                            "determined by these bags")
        span = ub[i] - lb[i]
        if res.x[i] - lb[i] < 1e-3 * span or ub[i] - res.x[i] < 1e-3 * span:
            warnings.append(f"{n} = {res.x[i]:.6g} ended at its bound [{lb[i]:g}, {ub[i]:g}]")
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.95:
                warnings.append(f"{names[i]} and {names[j]} are strongly correlated "
                                f"({corr[i, j]:+.2f}): the bags cannot separate them")
    if outside[0]:
        warnings.append(f"{outside[0]} of {count[0]} evaluations fell on parameter combinations "
                        "the model cannot represent (parameters._check_validity); the fit "
                        "stayed out of them")
    if max(r.turning for r in runs) < 0.02 and not any("excite" in w for w in warnings):
        warnings.append("the drives hardly turn (mean |yaw rate| < 1 deg/s): lateral terrain "
                        "parameters are weakly determined")
    return FitResult(model, names, res.x, x0, sigma, corr, before, after, fitted, warnings,
                     count[0], cost_before, float(2.0 * res.cost))


def default_fit(base: Parameters) -> tuple[str, ...]:
    """Both models' default fit: DEFAULT_FIT and the configured baseline's parameters."""
    return DEFAULT_FIT + KINEMATIC_FIT[base.kinematic.model]


#: node parameters of each model's twist noise, written by ``calibrate``: the twist covariance
#: diagonal, its error correlation time and the drive-long scale error
NOISE_KEYS = {"dynamics": ("twist_covariance_diagonal", "twist_error_correlation_s",
                           "twist_scale_error", "twist_scale_correlation_s"),
              "kinematic": ("kinematic_twist_covariance_diagonal",
                            "kinematic_twist_error_correlation_s",
                            "kinematic_twist_scale_error",
                            "kinematic_twist_scale_correlation_s")}
#: the scale error's correlation time when none is chosen [s]: constant over a drive
SCALE_CONSTANT_S = 1.0e6
_UNOBSERVED = 1.0e6        # variance of the axes a planar model does not estimate


@dataclass
class TwistNoise:
    """A model's twist noise from its post-fit residuals (see :func:`twist_noise`)."""

    model: str
    variance: list[float]          # (v_x, v_y, v_z, ω_x, ω_y, ω_z) [(m/s)², (rad/s)²]
    correlation_s: float
    samples: int
    scale_error: list[float] = field(default_factory=lambda: [0.0, 0.0])   # (σ_v, σ_ω)
    scale_correlation_s: float = SCALE_CONSTANT_S


def _truth_body_velocity(run: Run) -> tuple[np.ndarray, np.ndarray]:
    vxw, vyw = np.gradient(run.x, run.t_s), np.gradient(run.y, run.t_s)
    c, s = np.cos(run.yaw), np.sin(run.yaw)
    return c * vxw + s * vyw, -s * vxw + c * vyw


def twist_variance(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                   model: str = "dynamics") -> list[float]:
    """The twist covariance diagonal (v_x, v_y, v_z, ω_x, ω_y, ω_z) [(m/s)², (rad/s)²]: the
    mean squares of the model's residuals of v_x, v_y (against the truth's velocity in its own
    body frame) and ω on ``runs``; the axes a planar model does not estimate get 1e6."""
    res_vx, res_vy, res_w = [], [], []
    for run in runs:
        m = model_at_truth(params, run, rate_hz, model)
        vx, vy = _truth_body_velocity(run)
        res_vx.append(m[:, 3] - vx)
        res_vy.append(m[:, 4] - vy)
        res_w.append(m[:, 5] - run.omega)
    variance = [max(1e-8, float(np.mean(np.concatenate(r) ** 2))) for r in (res_vx, res_vy)]
    return variance + [_UNOBSERVED] * 3 + [max(1e-8, float(np.mean(np.concatenate(res_w) ** 2)))]


#: a run must move this far [m] (its model path) for its speed scale error to count, and turn
#: this much [rad] (RMS of the model's heading change since its start) for its yaw-rate one:
#: a factor of a run that hardly moves or turns is noise over nothing
SCALE_MIN_PATH_M = 1.0
SCALE_MIN_TURN_RAD = 1.0


def scale_errors(params: Parameters, run: Run, rate_hz: float = 100.0,
                 model: str = "dynamics", rows: Optional[np.ndarray] = None
                 ) -> tuple[float, float]:
    """The model's relative (speed, yaw-rate) scale error on one run: the least-squares
    factors k with truth ≈ k × model of the forward speed and of the heading change since
    the run's first sample (integrated, so that rate noise does not bias k towards 0), minus
    1; NaN where the run hardly moves or turns (:data:`SCALE_MIN_PATH_M`,
    :data:`SCALE_MIN_TURN_RAD`). On a run the parameters were not fitted to, it is that
    drive's own tread or slip: the error that lasts the whole drive. ``rows``: the model's
    rows of every step of the run (:func:`run_model`), where they are known."""
    m = (run_model(params, run, rate_hz, model) if rows is None else rows)[run.idx]
    vx, _ = _truth_body_velocity(run)
    heading_m = m[:, 2] - m[0, 2]
    heading_t = np.unwrap(run.yaw) - run.yaw[0]
    path_m = float(np.sum(np.hypot(np.diff(m[:, 0]), np.diff(m[:, 1]))))
    turn_rms = float(np.sqrt(np.mean(heading_m ** 2)))
    out = []
    for mod, tru, enough in ((m[:, 3], vx, path_m >= SCALE_MIN_PATH_M),
                             (heading_m, heading_t, turn_rms >= SCALE_MIN_TURN_RAD)):
        den = float(np.sum(mod * mod))
        k = float(np.sum(mod * tru)) / den - 1.0 if enough and den > 0 else math.nan
        out.append(k if math.isfinite(k) else math.nan)
    return out[0], out[1]


def scale_error_sd(errors: Sequence[tuple[float, float]], predictive: bool = True
                   ) -> list[float]:
    """(σ_v, σ_ω) from per-run scale errors (:func:`scale_errors`; NaN ones left out), each
    capped at 1: their RMS s, or with ``predictive`` the spread to expect on a drive not among
    them. That is a Student t with n degrees of freedom (n runs, mean 0 since the fit is
    unbiased), variance s² n / (n − 2); n < 3 counts as 3 (a factor 3: two drives cannot say
    more); 0 without any."""
    e = np.asarray(errors, dtype=float).reshape(-1, 2)
    out = []
    for i in range(2):
        col = e[np.isfinite(e[:, i]), i]
        n = max(col.size, 3)
        factor = n / (n - 2.0) if predictive else 1.0
        out.append(min(1.0, float(np.sqrt(factor * np.mean(col ** 2)))) if col.size else 0.0)
    return out


@dataclass
class HeldOutErrors:
    """One run's position errors and the parts of their covariance (see
    :func:`held_out_errors`); :meth:`d2` combines them for a τ."""

    err: np.ndarray         # (n, 2) position error [m], frame aligned at the first sample
    noise_half: np.ndarray  # (n, 2, 2) twist noise's position covariance at τ = 1/2 [m²]
    scales: list[np.ndarray]   # per scale correlation time asked for: the scale errors'
    #                            position covariance (n, 2, 2) [m²]

    def d2(self, tau_s: float, scale: Optional[int] = 0) -> np.ndarray:
        """Squared Mahalanobis distances under the covariance with τ and the scale error of
        correlation time number ``scale`` (None: the twist noise alone)."""
        from ...model.covariance import mahalanobis2

        cov = 2.0 * tau_s * self.noise_half
        return mahalanobis2(self.err, cov if scale is None else cov + self.scales[scale])


def held_out_errors(params: Parameters, runs: Sequence[Run], variance: Sequence[float],
                    rate_hz: float = 100.0, model: str = "dynamics",
                    scale_error: Sequence[float] = (0.0, 0.0),
                    scale_correlations_s: Sequence[float] = (SCALE_CONSTANT_S,),
                    rows: Optional[Sequence[np.ndarray]] = None) -> list[HeldOutErrors]:
    """Per run, the truth positions' errors (after the first) and the parts of their
    covariance: twist noise ``variance`` at τ = 1/2, and the scale error ``scale_error``
    (σ_v, σ_ω) at each of ``scale_correlations_s``, both tracks aligned at the run's first
    compared sample, as ``replay`` scores them. The twist noise's part grows linearly with τ
    (:mod:`..model.covariance`, P started at 0), so one model run and propagation serve every
    τ and correlation time. P starts at the first compared sample, where the tracks are
    aligned (a piece of a bag replayed with a lead-in of inputs before its truth). ``rows``:
    the model's rows of every step of each run (:func:`run_model`), where they are known."""
    from ...model.covariance import PoseCovariance

    out = []
    for n, run in enumerate(runs):
        full = run_model(params, run, rate_hz, model) if rows is None else rows[n]
        s0 = int(run.idx[0])

        def parts(t_s: float) -> tuple[np.ndarray, np.ndarray]:
            noise, scale = PoseCovariance([0.0] * 6, list(variance), 0.5, 1.0 / rate_hz,
                                          0.5 * params.vehicle.tread_m, scale_error,
                                          t_s).parts(full[s0:])
            return noise[run.idx - s0], scale[run.idx - s0]

        m = full[run.idx]
        cm, sm = math.cos(m[0, 2]), math.sin(m[0, 2])
        ct, st = math.cos(run.yaw[0]), math.sin(run.yaw[0])
        mx, my = m[:, 0] - m[0, 0], m[:, 1] - m[0, 1]
        tx, ty = run.x - run.x[0], run.y - run.y[0]
        err = np.stack([cm * mx + sm * my - (ct * tx + st * ty),
                        -sm * mx + cm * my - (-st * tx + ct * ty)], axis=1)
        rot = np.array([[cm, sm], [-sm, cm]])
        each = [parts(t_s) for t_s in scale_correlations_s]
        out.append(HeldOutErrors(err[1:], (rot @ each[0][0][:, :2, :2] @ rot.T)[1:],
                                 [(rot @ sc[:, :2, :2] @ rot.T)[1:] for _, sc in each]))
    return out


def twist_noise(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                model: str = "dynamics") -> TwistNoise:
    """The twist noise of the model's 95 % position ellipse on ``runs`` (in-sample;
    :mod:`.crossval` sizes it held out), each part by its own evidence: the variances are
    :func:`twist_variance`, the scale error the RMS of the runs' :func:`scale_errors`, and τ
    (:func:`correlation_time_95`) puts the 95 % quantile of the truth positions' squared
    Mahalanobis distances under the twist noise alone at the χ² 95 % value.
    """
    variance = twist_variance(params, runs, rate_hz, model)
    scale = scale_error_sd([scale_errors(params, r, rate_hz, model) for r in runs], False)
    tau = correlation_time_95(held_out_errors(params, runs, variance, rate_hz, model))
    return TwistNoise(model, variance, tau, int(sum(r.idx.size for r in runs)), scale)


TAU_MIN_S, TAU_MAX_S = 1e-3, 3600.0


def correlation_time_95(errors: Sequence[HeldOutErrors]) -> float:
    """τ [s] that puts the 95 % quantile of the squared Mahalanobis distances of ``errors``
    under the twist noise alone at the χ² 95 % value, within [1e-3, 3600] (3600 when the
    quantile is not finite; 1/2 without distances; NaN distances left out). The distances
    scale with 1/(2τ): closed form."""
    from ...model.covariance import CHI2_2D_95

    d2 = np.concatenate([h.d2(0.5, None) for h in errors]) if errors else np.zeros(0)
    d2 = d2[~np.isnan(d2)]           # a singular covariance: inf (a miss) kept, NaN dropped
    if d2.size == 0:
        return 0.5
    q = float(np.quantile(d2, 0.95))
    return min(TAU_MAX_S, max(TAU_MIN_S, q / (2.0 * CHI2_2D_95))) if math.isfinite(q) \
        else TAU_MAX_S


RESIDUAL_ROWS = (("yaw_rate_deg_s", "yaw rate [deg/s]"), ("speed_mps", "speed [m/s]"),
                 ("drift_m", "window drift [m]"), ("heading_deg", "window heading [deg]"),
                 ("mean_abs_yaw_rate_deg_s", "mean |yaw-rate error| [deg/s]"))


def residual_table(fits: dict[str, FitResult]) -> str:
    """Both models' residuals before and after, side by side (RMS, same residuals)."""
    head = "residuals (RMS)               " + "".join(f"{m + ' before':>18s}{'after':>9s}"
                                                   for m in fits)
    lines = [head]
    for key, label in RESIDUAL_ROWS:
        lines.append(f"  {label:28s}" + "".join(f"{f.before[key]:>18.4f}{f.after[key]:>9.4f}"
                                                for f in fits.values()))
    return "\n".join(lines)


def models_report(fits: dict[str, FitResult]) -> str:
    """The report of ``calibrate``: residuals side by side, then each model's parameters."""
    parts = [residual_table(fits)]
    for fit in fits.values():
        parts.append(f"{fit.model} model:\n" + fit_report(fit, residuals=False))
    return "\n".join(parts)


def fit_report(fit: FitResult, residuals: bool = True) -> str:
    lines = []
    if residuals:
        lines.append("residuals (RMS)               before       after")
        for key, label in RESIDUAL_ROWS:
            lines.append(f"  {label:28s}{fit.before[key]:>9.4f}{fit.after[key]:>12.4f}")
    lines.append("parameters                     initial      fitted   +- 1 sigma")
    for n, x0, x, s in zip(fit.names, fit.initial, fit.values, fit.sigma):
        lines.append(f"  {n:28s}{x0:>10.5g}{x:>12.5g}{s:>12.3g}")
    if len(fit.names) > 1:
        lines.append("correlations")
        for i, n in enumerate(fit.names):
            lines.append(f"  {n:28s}" + "".join(f"{fit.correlation[i, j]:>7.2f}"
                                                 for j in range(len(fit.names))))
    lines += [f"warning: {w}" for w in fit.warnings]
    lines.append(f"({fit.evaluations} model evaluations)")
    return "\n".join(lines)

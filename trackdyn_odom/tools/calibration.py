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
(:meth:`FixedRateStepper.schedule`); each evaluation only reruns the model's kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from ..model.models import DynamicsModel, KinematicModel
from ..model.parameters import ParameterError, Parameters, model_keys
from ..model.stepping import FixedRateStepper
from .bagio import NS, BagData, BagError

DEFAULT_FIT = ("terrain.shear_modulus_m", "terrain.lateral_shear_ratio",
               "terrain.rolling_resistance", "terrain.friction_angle_deg")
#: what the kinematic baseline fits by default, per ``kinematic.model``
KINEMATIC_FIT = {"differential": ("kinematic.tread_multiplier", "kinematic.left_speed_multiplier",
                                  "kinematic.right_speed_multiplier"),
                 "icr": ("kinematic.icr_left_m", "kinematic.icr_right_m",
                         "kinematic.icr_longitudinal_m")}
#: fit ranges: physical limits for the model, not the parameters' validity bounds
BOUNDS = {"terrain.shear_modulus_m": (0.0001, 0.2), "terrain.lateral_shear_ratio": (0.05, 2.0),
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
              "trajectory": Objective({"drift_m": 1.0, "heading_deg": 1.0}, 20.0)}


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


def prepare(data: BagData, rate_hz: float = 100.0, settle_s: float = 5.0) -> Run:
    """Step inputs and aligned truth of one bag; refuses a bag without ground truth."""
    if data.truth is None:
        raise BagError(f"{data.path}: no ground truth (nav_msgs/Odometry or "
                       "geometry_msgs/PoseStamped): it cannot be used for calibration")
    st = FixedRateStepper(Parameters(), rate_hz, input_timeout_s=1e9)
    for t, side, u in zip(*data.merged_samples()):
        st.add_sample(int(t), int(side), float(u))
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    end = max(int(data.left.t_ns[-1]), int(data.right.t_ns[-1]), int(data.truth.t_ns[-1]))
    ul, ur, _, _ = st.schedule(end)     # never stale here (timeout 1e9): one entry per step
    t_start = first - first % st.dt_ns
    tr = data.truth
    idx = (tr.t_ns - t_start) // st.dt_ns - 1                    # state after the step ending at t
    keep = (idx >= 0) & (idx < len(ul)) & ((tr.t_ns - first) / NS >= settle_s)
    if keep.sum() < 10:
        raise BagError(f"{data.path}: fewer than 10 ground-truth samples after the first "
                       f"{settle_s:g} s")
    yaw = np.unwrap(tr.yaw_rad)
    t_s = tr.t_ns / NS
    omega = tr.yaw_rate_radps()
    vx = np.gradient(tr.x_m, t_s)
    vy = np.gradient(tr.y_m, t_s)
    speed = np.hypot(vx, vy)
    return Run(str(data.path), np.asarray(ul), np.asarray(ur), idx[keep].astype(np.int64),
               t_s[keep], tr.x_m[keep], tr.y_m[keep], yaw[keep], omega[keep], speed[keep],
               float(np.mean(np.abs(omega[keep]))))


def model_of(name: str) -> str:
    """Which model a parameter belongs to: 'kinematic' for ``kinematic.*``, else 'dynamics'."""
    return "kinematic" if name.startswith("kinematic.") else "dynamics"


def model_at_truth(params: Parameters, run: Run, rate_hz: float = 100.0,
                   model: str = "dynamics") -> np.ndarray:
    """Model rows (x, y, theta, vx, vy, omega) at the run's truth samples."""
    cls = KinematicModel if model == "kinematic" else DynamicsModel
    return cls(params, rate_hz).run(run.ul, run.ur)[run.idx]


def _windows(t: np.ndarray, window_s: float = WINDOW_S) -> list[tuple[int, int]]:
    out, i = [], 0
    while i < len(t):
        j = int(np.searchsorted(t, t[i] + window_s))
        if j >= len(t):
            break
        out.append((i, j))
        i = j
    return out


def residual_groups(params: Parameters, runs: Sequence[Run], rate_hz: float = 100.0,
                    model: str = "dynamics",
                    window_s: float = WINDOW_S) -> dict[str, np.ndarray]:
    """Unscaled residuals by group: yaw rate [deg/s], speed [m/s], and over windows of
    ``window_s``: drift [m] (in the frame of the window's start heading) and heading change
    [deg]."""
    yaw, spd, drift, head = [], [], [], []
    for run in runs:
        m = model_at_truth(params, run, rate_hz, model)
        yaw.append(np.degrees(m[:, 5] - run.omega))
        spd.append(np.hypot(m[:, 3], m[:, 4]) - run.speed)
        for i, j in _windows(run.t_s, window_s):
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


def _rms(groups: dict[str, np.ndarray]) -> dict[str, float]:
    out = {k: float(np.sqrt(np.mean(v ** 2))) if v.size else 0.0 for k, v in groups.items()}
    out["mean_abs_yaw_rate_deg_s"] = float(np.mean(np.abs(groups["yaw_rate_deg_s"])))
    return out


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


def calibrate(runs: Sequence[Run], base: Parameters,
              fit: Sequence[str] = DEFAULT_FIT, rate_hz: float = 100.0,
              objective: str = "rates") -> FitResult:
    """Bounded least squares of the chosen parameters of one model; warnings for weak fits.

    The names decide the model: ``kinematic.*`` names fit the kinematic baseline (as
    configured by ``kinematic.model`` in ``base``), any others the dynamics model.
    ``objective`` names the residuals minimised (:data:`OBJECTIVES`).
    """
    from scipy.optimize import least_squares

    names = list(fit)
    _check_fit_names(names)
    models = {model_of(n) for n in names}
    if len(models) > 1:
        raise ParameterError("--fit: kinematic.* and dynamics parameters are fitted one model "
                             "at a time (calibrate_models fits both)")
    model = models.pop()
    lb = np.array([BOUNDS[n][0] for n in names])
    ub = np.array([BOUNDS[n][1] for n in names])
    x0 = np.clip(np.array([_start_value(base, n) for n in names]), lb, ub)
    if objective not in OBJECTIVES:
        raise ParameterError(f"--objective {objective!r}: must be one of "
                             f"{', '.join(OBJECTIVES)}")
    goal = OBJECTIVES[objective]
    weights = {k: 1.0 / v for k, v in goal.scales.items()}
    count = [0]

    def groups_of(p: Parameters) -> dict[str, np.ndarray]:
        return residual_groups(p, runs, rate_hz, model, goal.window_s)

    def fun(x: np.ndarray) -> np.ndarray:
        count[0] += 1
        groups = groups_of(base.replace(dict(zip(names, x))))
        # each group weighted per sample and by its scale; groups of different sizes count
        # by their own number of samples
        return np.concatenate([groups[k] * weights[k] / math.sqrt(max(1, groups[k].size))
                               for k in goal.scales])

    before = _rms(groups_of(base))
    res = least_squares(fun, x0, bounds=(lb, ub), x_scale=np.maximum(np.abs(x0), 1e-3) * 0.3,
                        diff_step=1e-3, xtol=1e-6, ftol=1e-8, max_nfev=200)
    fitted = base.replace(dict(zip(names, res.x)))
    after = _rms(groups_of(fitted))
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
    if max(r.turning for r in runs) < 0.02 and not any("excite" in w for w in warnings):
        warnings.append("the drives hardly turn (mean |yaw rate| < 1 deg/s): lateral terrain "
                        "parameters are weakly determined")
    return FitResult(model, names, res.x, x0, sigma, corr, before, after, fitted, warnings,
                     count[0])


def default_fit(base: Parameters) -> tuple[str, ...]:
    """Both models' default fit: DEFAULT_FIT and the configured baseline's parameters."""
    return DEFAULT_FIT + KINEMATIC_FIT[base.kinematic.model]


def calibrate_models(runs: Sequence[Run], base: Parameters, fit: Optional[Sequence[str]] = None,
                     rate_hz: float = 100.0, objective: str = "rates"
                     ) -> tuple[Parameters, dict[str, FitResult]]:
    """Fit each model named by ``fit`` (default: both, :func:`default_fit`) on the same runs.

    Returns the parameters with every fitted value applied, and the fit of each model.
    """
    names = list(default_fit(base) if fit is None else fit)
    _check_fit_names(names)
    fits: dict[str, FitResult] = {}
    merged: dict[str, float] = {}
    for model in MODELS:
        mine = [n for n in names if model_of(n) == model]
        if mine:
            fits[model] = calibrate(runs, base, mine, rate_hz, objective)
            merged.update(zip(mine, fits[model].values))
    return base.replace(merged), fits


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

"""``trackdyn-odom evaluate``: calibrate every model on train bags, report them on test bags.

The comparison a user needs before replacing diff_drive_controller: on bags the fit never saw,

* ``dynamics`` — the steering dynamics model, calibrated (:data:`calibration.DEFAULT_FIT` or
  ``--fit``);
* ``dynamics_uncalibrated`` — the dynamics model with the start parameters (``--params``);
* ``kinematic_uncalibrated`` — the plain kinematic model (multipliers 1, tread B);
* ``kinematic`` — diff_drive_controller's model with its tread and left/right multipliers
  calibrated;
* ``icr`` — ICR kinematics (Martínez et al. 2005) with y_l, y_r, x_v calibrated.

All fits use the same residuals (:mod:`.calibration`) on the same train bags and the same
cross-validated choice of objective, shrinkage and twist noise, with a refusal where no fit
beats the start values on held-out folds (:mod:`.crossval`); the test bags are replayed with
the node's stepping and compared with the paper's metrics, each trajectory aligned at the first
truth sample (:func:`.evaluation.trajectory_metrics`), and the position coverage of each
calibrated model's 95 % ellipse. Bags are read, shifted by their truth delay (by default
estimated from the bag's gyro) and fitted and replayed in a process pool (``jobs``).
"""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ...model.parameters import KinematicOptions, NodeSettings, Parameters
from ..io.bagio import NS, BagData, read_bag
from ..io.progress import Progress
from ..fitting.calibration import DEFAULT_FIT, KINEMATIC_FIT, prepare, run_model
from ..fitting.crossval import (OBJECTIVES, UNCALIBRATED, CVChoice, ModelSpec, cross_validate,
                                folds_note, prepare_folds)
from ..metrics.replay import (RPE_KEYS, RPE_WINDOWS_S, TruthTrack, input_warnings, rpe_key,
                              trajectory_metrics)
from ..fitting.gyroaid import IMU_MODELS, checked_gyro, gyro_per_row, gyro_scale_of, imu_rows
from ..fitting.latency import DelaySetting, resolve_truth_delay

__all__ = ["MODELS", "OUTAGE_MODELS", "EvalOptions", "evaluate", "table"]

#: the compared models, in table order, and which kernel each one runs
MODELS = {"dynamics": "dynamics", "dynamics_uncalibrated": "dynamics",
          "kinematic_uncalibrated": "kinematic", "kinematic": "kinematic", "icr": "kinematic"}
OUTAGE_MODELS = ("dynamics", "dynamics_adaptive", "kinematic", "kinematic_adaptive")
#: the outage rows a bag with a gyro adds
OUTAGE_IMU_MODELS = ("dynamics_imu", "dynamics_imu_adaptive", "kinematic_imu")
OUTAGE_KEYS = ("mean_error_m", "mean_error_pct", "final_error_m", "error_at_30s_m",
               "error_at_60s_m")
SUMMARY_KEYS = (*RPE_KEYS, "mean_position_error_m", "mean_position_error_pct",
                "mean_yaw_rate_error_deg_s",
                "mean_heading_error_deg", "final_position_error_m", "position_coverage_95")


@dataclass
class EvalOptions:
    """How bags are read and models fitted (the CLI's options, picklable for the pool)."""

    rate_hz: float = 100.0
    settle_s: float = 5.0
    truth_delay_s: Optional[DelaySetting] = "auto"   # seconds, 'auto' or 'kinematic'

    dynamics_fit: Sequence[str] = DEFAULT_FIT
    objective: str = "auto"                       # 'auto' (cross-validated) or one objective
    #: --accept-fit: no cross-validation, the fit on all train bags shrunk by this (in-sample)
    accept_shrink: Optional[float] = None
    outage_fraction: Optional[float] = None       # GNSS-outage protocol per test bag
    adapt: Optional[Any] = None                   # adapt.AdaptSettings (default: the node's)
    read_args: dict[str, Any] = field(default_factory=dict)   # read_bag keyword arguments
    settings: Optional[NodeSettings] = None       # input_timeout_s, max_track_speed_mps


def _load(path: str, opts: EvalOptions) -> tuple[BagData, dict[str, Any]]:
    data = read_bag(path, **opts.read_args)
    return resolve_truth_delay(data, opts.truth_delay_s, opts.settings)


def model_parameters(base: Parameters) -> dict[str, Parameters]:
    """The starting parameters of each compared model (kinematic section per model)."""
    plain = base.replace({f"kinematic.{k}": v for k, v in vars(KinematicOptions()).items()})
    return {"dynamics": base, "dynamics_uncalibrated": base, "kinematic_uncalibrated": plain,
            "kinematic": plain.replace({"kinematic.model": "differential"}),
            "icr": plain.replace({"kinematic.model": "icr"})}


def _test(path: str, params: dict[str, Parameters], opts: EvalOptions,
          choices: dict[str, CVChoice],
          gyro_scale: float = 1.0) -> dict[str, Any]:
    data, delay = _load(path, opts)
    # truth in an input outage is compared too, with the held pose the node publishes
    run = prepare(data, opts.rate_hz, 0.0, opts.settings, stale_samples=True)
    truth = TruthTrack.of(run.x, run.y, run.yaw, run.omega)
    metrics: dict[str, Any] = {}
    rows = {}
    for m, kind in MODELS.items():
        full = run_model(params[m], run, opts.rate_hz, kind)
        rows[m] = full[run.idx]
        cov = None
        if m in choices:
            cov = choices[m].pose_covariance(opts.rate_hz).history(full)[run.idx]
        metrics[m] = trajectory_metrics(truth, rows[m], cov, run.t_s)
    extra: dict[str, Any] = {}
    if data.gyro is not None:
        settings = opts.settings or NodeSettings()
        # the node's refusal, staleness and fall-back rules (gyroaid: the same GyroInput)
        t_ns, w, gyro_in = checked_gyro(data, settings, gyro_scale)
        w_rows = gyro_per_row(run, t_ns, w, opts.rate_hz, settings.imu_timeout_s)
        for m, source in IMU_MODELS.items():
            rows[m] = imu_rows(params[source], run, w_rows, MODELS[source], opts.rate_hz,
                               settings.imu_observer_time_s)[run.idx]
            metrics[m] = trajectory_metrics(truth, rows[m], None, run.t_s)
        extra["gyro_bias_radps"] = round(gyro_in.bias.bias_radps, 5)
        extra["gyro_refused"] = {k: v for k, v in gyro_in.refused.items() if v}
        extra["gyro_steps_without_reading"] = int(np.isnan(w_rows).sum())
    out = {"bag": path, "distance_m": round(truth.distance_m, 2), **extra,
           "_warnings": input_warnings(data, None, (opts.settings or NodeSettings())
                                       .max_track_speed_mps),
           "duration_s": round(float(run.t_s[-1] - run.t_s[0]), 2), **delay,
           "models": metrics,
           "_rows": {m: r.tolist() for m, r in rows.items()},
           "_truth": [truth.x_m.tolist(), truth.y_m.tolist()]}
    if opts.outage_fraction is not None:
        from ..adaptation.adapt import AdaptSettings, outage_report

        # fixed sets: each model's calibrated one; the adaptive models start from them
        fixed = params["dynamics"].replace(
            {f"kinematic.{k}": v for k, v in vars(params["kinematic"].kinematic).items()})
        first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
        start_s = opts.outage_fraction * (data.end_ns - first) / NS
        rep = outage_report(data, fixed, opts.rate_hz, opts.adapt or AdaptSettings(), start_s,
                            gyro_scale=gyro_scale)
        rep["adaptation"].pop("log")
        out["outage"] = rep
    return out


def outage_models_of(tests: Sequence[dict[str, Any]]) -> list[str]:
    """The outage rows: the fixed and adaptive models, and the gyro-aided ones where every
    test bag has a gyro."""
    present = [m for m in OUTAGE_IMU_MODELS
               if tests and all(m in t["outage"]["models"] for t in tests)]
    return list(OUTAGE_MODELS) + present


def models_of(tests: Sequence[dict[str, Any]]) -> list[str]:
    """The table's rows: every model, and the gyro-aided ones where every test bag has a
    gyro."""
    imu = [m for m in IMU_MODELS if tests and all(m in t["models"] for t in tests)]
    return list(MODELS) + imu


#: each uncalibrated row's model; every other row runs a fitted model's values (its own, or,
#: for a gyro-aided or adaptive row, those of the model it takes its velocity from or starts at)
_UNCALIBRATED_ROWS = ("dynamics_uncalibrated", "kinematic_uncalibrated")
_SOURCE = {**IMU_MODELS, "dynamics_adaptive": "dynamics", "kinematic_adaptive": "kinematic",
           "dynamics_imu_adaptive": "dynamics"}


def values_of(rows: Sequence[str], choices: dict[str, CVChoice]) -> dict[str, str]:
    """Per table row, the values its model ran with (:attr:`CVChoice.values`: calibrated, or
    the start kept where the fit was refused; uncalibrated rows: uncalibrated); a gyro-aided
    or adaptive row names those of the model it takes its velocity from or starts at."""
    out = {}
    for m in rows:
        if m in _UNCALIBRATED_ROWS:
            out[m] = UNCALIBRATED
            continue
        c = choices.get(_SOURCE.get(m, m))
        out[m] = c.values if c is not None else UNCALIBRATED
    return out


def _mean(values: list[Optional[float]]) -> Optional[float]:
    vals = [v for v in values if v is not None]
    return round(float(np.mean(vals)), 4) if vals else None


def evaluate(train: Sequence[str], test: Sequence[str], base: Parameters, opts: EvalOptions,
             jobs: int = 0, progress: Callable[[str], None] = lambda s: None,
             meter: Optional[Progress] = None) -> dict[str, Any]:
    """Fit the models on ``train``, replay ``test``; the report of ``trackdyn-odom evaluate``.

    ``progress``: each stage's line; ``meter``: counts the bags read, the fits and the bags
    replayed (a status line with the time left on a terminal). Raises BagError or
    ParameterError (one line) for unusable bags or fits.
    """
    meter = meter if meter is not None else Progress("", enabled=False)
    jobs = jobs or os.cpu_count() or 1
    pool = ProcessPoolExecutor(max_workers=jobs) if jobs > 1 else None

    def run_all(fn, *iterables):
        # lazy, in order: a counting caller sees each result as it is done
        return pool.map(fn, *iterables) if pool else map(fn, *iterables)

    try:
        progress(f"reading {len(train)} train bag(s)")
        meter.start("train bags read", len(train))
        loaded = list(meter.count(run_all(_load, train, [opts] * len(train))))
        max_speed = (opts.settings or NodeSettings()).max_track_speed_mps
        for bag, (data, _) in zip(train, loaded):
            for line in input_warnings(data, None, max_speed):
                progress(f"warning: {bag}: {line}")
        if opts.accept_shrink is None:
            fit_folds, eval_folds, fit_all = prepare_folds(
                [d for d, _ in loaded], opts.rate_hz, opts.settle_s, opts.settings, run_all,
                meter)
        else:                       # no folds: the whole train bags only
            fit_folds, eval_folds = [], []
            fit_all = [prepare(d, opts.rate_hz, opts.settle_s, opts.settings) for d, _ in loaded]
        starts = model_parameters(base)
        specs = {"dynamics": ModelSpec("dynamics", starts["dynamics"],
                                       tuple(opts.dynamics_fit)),
                 "kinematic": ModelSpec("kinematic", starts["kinematic"],
                                        KINEMATIC_FIT["differential"]),
                 "icr": ModelSpec("kinematic", starts["icr"], KINEMATIC_FIT["icr"])}
        objectives = OBJECTIVES if opts.objective == "auto" else (opts.objective,)
        how = folds_note([d for d, _ in loaded]) if opts.accept_shrink is None else \
            f"--accept-fit {opts.accept_shrink:g}, not cross-validated"
        progress(f"calibrating {', '.join(specs)}: {how}")
        choices = cross_validate(fit_folds, eval_folds, fit_all, specs, opts.rate_hz,
                                 run_all, objectives, opts.accept_shrink, meter, jobs)
        for m, c in choices.items():
            progress(c.line(m))
        params = dict(starts)
        params.update({m: c.params for m, c in choices.items()})
        gyro_scale = gyro_scale_of([d for d, _ in loaded], opts.rate_hz, opts.settle_s,
                                   opts.settings)
        progress(f"replaying {len(test)} test bag(s)")
        meter.start("test bags replayed", len(test))
        tests = list(meter.count(run_all(_test, test, [params] * len(test), [opts] * len(test),
                                         [choices] * len(test), [gyro_scale] * len(test))))
        for t in tests:
            for line in t["_warnings"]:
                progress(f"warning: {t['bag']}: {line}")
    finally:
        meter.close()
        if pool:
            pool.shutdown()
    rows = models_of(tests)
    summary = {m: {k: _mean([t["models"][m].get(k) for t in tests]) for k in SUMMARY_KEYS}
               for m in rows}
    extra: dict[str, Any] = {}
    if opts.outage_fraction is not None:
        extra["outage_values"] = values_of(outage_models_of(tests), choices)
        extra["outage_summary"] = {
            m: {k: _mean([t["outage"]["models"][m][k] for t in tests]) for k in OUTAGE_KEYS}
            for m in outage_models_of(tests)}
    return {
        "train": [{"bag": b, **d} for b, (_, d) in zip(train, loaded)],
        "folds": folds_note([d for d, _ in loaded]) if opts.accept_shrink is None
        else "none: --accept-fit (the fit accepted without cross-validation; in-sample)",
        "calibration": {m: {"objective": c.objective, "shrink": c.shrink, "refused": c.refused,
                            "held_out_pct": {k: round(v, 3) for k, v in c.scores.items()},
                            "held_out_t": {k: round(v, 3) for k, v in c.t_stats.items()},
                            "held_out_windows": c.windows, "in_sample": c.in_sample,
                            "held_out_coverage_95": None if c.coverage_cv is None
                            else round(c.coverage_cv, 4), "noise": c.noise, "note": c.line(m)}
                        for m, c in choices.items()},
        "fitted": {m: {n: float(f"{c.params.get(n):.6g}") for n in specs[m].names}
                   for m, c in choices.items() if not c.refused},
        "fit_residuals": {m: {"before": c.fit.before, "after": c.fit.after,
                              "warnings": c.fit.warnings}
                          for m, c in choices.items() if c.fit is not None},
        "gyro": {"imu_yaw_scale": gyro_scale, "note": "fitted on the train bags' gyro against "
                 "the truth heading" if gyro_scale != 1.0 else "1 (not fitted: no gyro in "
                 "every train bag, or too little turning)"},
        "values": values_of(rows, choices),
        "tests": tests,
        "summary": summary,
        **extra,
        "_params": params,
    }


def public(report: dict[str, Any]) -> dict[str, Any]:
    """The JSON report without the in-memory extras (trajectories, parameter objects)."""
    out = {k: v for k, v in report.items() if not k.startswith("_")}
    out["tests"] = [{k: v for k, v in t.items() if not k.startswith("_")}
                    for t in report["tests"]]
    return out


COLUMNS = (("pos %", "mean_position_error_pct", 7, 2),
           ("rpe5 %", rpe_key(5.0, "translation_pct", "mean"), 7, 2),
           ("yaw °/s", "mean_yaw_rate_error_deg_s", 8, 2),
           ("final m", "final_position_error_m", 8, 2), ("cov95", "position_coverage_95", 6, 2))


def table(report: dict[str, Any]) -> str:
    """Rows: test bags and their mean; per model: mean position error [% of distance], mean
    yaw-rate error [deg/s], final position error [m]."""
    width = sum(w for _, _, w, _ in COLUMNS)
    names = [Path(t["bag"]).name or str(t["bag"]) for t in report["tests"]]
    first = max(12, *(len(n) for n in names)) + 2
    shown = models_of(report["tests"])
    values = report.get("values", {})
    lines = [" " * first + "".join(f"{m:^{width}s}" for m in shown),
             # the values each model ran with: a refused fit ran the start values
             " " * first + "".join(f"{'(' + values[m] + ')' if m in values else '':^{width}s}"
                                   for m in shown),
             " " * first + "".join(f"{label:>{w}s}" for _ in shown for label, _, w, _ in COLUMNS)]

    def row(label: str, models: dict[str, dict[str, Any]]) -> str:
        cells = []
        for m in shown:
            for _, key, w, digits in COLUMNS:
                v = models[m].get(key)
                cells.append(f"{v:>{w}.{digits}f}" if v is not None else f"{'-':>{w}s}")
        return f"{label:<{first}s}" + "".join(cells)

    for name, t in zip(names, report["tests"]):
        lines.append(row(name, t["models"]))
    lines.append(row("mean", report["summary"]))
    lines += ["", "relative pose error over windows (mean over the test bags): translation "
                  "[% of the window's distance] and heading [deg], mean / 95th percentile",
              f"{'window':<{first}s}" + "".join(f"{m:>{_rpe_width(m)}s}" for m in shown),
              " " * first + "".join(f"{values.get(m, ''):>{_rpe_width(m)}s}" for m in shown)]
    for w in RPE_WINDOWS_S:
        for q, unit in (("translation_pct", "%"), ("heading_deg", "deg")):
            lines.append(f"{f'{w:g} s {unit}':<{first}s}" + "".join(
                f"{_rpe_cell(report['summary'][m], w, q):>{_rpe_width(m)}s}" for m in shown))
    if "outage_summary" in report:
        lines += ["", "outage (second part of each test bag, re-anchored on the truth at its "
                      "start): mean error [m] / [% of distance]",
                  " " * first + "".join(f"{m:>22s}" for m in outage_models_of(report["tests"])),
                  " " * first + "".join(f"{report.get('outage_values', {}).get(m, ''):>22s}"
                                        for m in outage_models_of(report["tests"]))]
        rows = [(n, t["outage"]["models"]) for n, t in zip(names, report["tests"])]
        for label, models in rows + [("mean", report["outage_summary"])]:
            lines.append(f"{label:<{first}s}" + "".join(
                f"{_cell(models[m]['mean_error_m'])}/{_cell(models[m]['mean_error_pct'])}"
                f"{'':>6s}" for m in outage_models_of(report["tests"])))
    return "\n".join(lines)


def _rpe_width(model: str) -> int:
    """A column of the RPE block: 'mean / p95' of two figures, the model's name, or the
    values it ran with ('start: fit refused')."""
    return max(20, len(model) + 2)


def _rpe_cell(models: dict[str, Any], window_s: float, quantity: str) -> str:
    a, b = (models.get(rpe_key(window_s, quantity, stat)) for stat in ("mean", "p95"))
    return "-" if a is None or b is None else f"{a:.2f} / {b:.2f}"


def _cell(v: Optional[float]) -> str:
    return f"{v:>7.3f}" if v is not None else f"{'-':>7s}"


def write_plots(report: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """One trajectory figure per test bag: truth and every model (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..metrics.replay import _relative, save_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for t in report["tests"]:
        fig, ax = plt.subplots(figsize=(6.5, 6))
        tx, ty = t["_truth"]
        ax.plot(tx, ty, "k", lw=1.8, label="ground truth")
        for m, rows in t["_rows"].items():
            r = np.asarray(rows)
            x, y, _ = _relative(r[:, 0], r[:, 1], r[:, 2])
            err = t["models"][m]["mean_position_error_pct"]
            name = f"{m}, {report['values'][m]}" if m in report.get("values", {}) else m
            ax.plot(x, y, lw=1.1, ls="--" if m != "dynamics" else "-",
                    label=f"{name} ({err:.2f} % of distance)" if err is not None else name)
        name = Path(t["bag"]).name or "bag"
        ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{name}: held-out trajectory")
        ax.axis("equal")
        ax.legend(fontsize=8)
        files.append(save_figure(fig, out / f"{name}_trajectory.png", dpi=100))
    return files

"""Cross-validated calibration: the fit that ``calibrate`` and ``evaluate`` make with no flags.

A least-squares fit always lowers the residuals of the bags it is fitted on; on the real
tracked drives (marmotte, snow) it made every model *worse* on drives it had not seen, and its
95 % ellipse was overconfident away from them. So the fit is chosen by what it does on bags it
did not see, among the train bags themselves:

* **Folds.** Each train bag is one fold (leave one bag out), at most :data:`MAX_FOLDS` folds
  (bags dealt round-robin into them). A single train bag is cut into MAX_FOLDS pieces in
  time, each piece one fold: the fit of the others is scored on it; a piece without ground
  truth (truth that covers part of the bag) is left out, and the report says so (with fewer
  than two pieces left, the bag is fitted without cross-validation). A piece is replayed with
  the :data:`LEAD_IN_S` of inputs before it (its truth only from its own start): replayed
  from rest while the vehicle drives, a dynamics model with little grip needs seconds to
  reach the truth's speed, an error of the replay that the start values do not share (it
  refused every fit from a sand-like start on the simulator).
* **Candidates.** For each fold and each objective of :data:`OBJECTIVES` the model is fitted
  on the other folds; each fit is scored at the shrinkages of :data:`SHRINKS`
  (start + s (fit - start), s = 1 the fit itself) and so is the start (s = 0) on the
  held-out fold by the relative pose error over consecutive :data:`SCORE_WINDOW_S` windows
  (:func:`window_errors`; the score: their sum in % of the windows' distance). A mean
  position error over a whole piece, aligned at its first sample, is decided by whichever
  heading error comes first; the windows count each part of the drive once. A held-out
  piece shorter than a window is one window over all of it (at least
  :data:`MIN_SCORE_WINDOW_S`): short bags are scored by what they hold.
* **Choice.** The fit candidate with the lowest score wins and is refitted on all train bags
  and shrunk as chosen. It is **refused** (one line says so, with both figures and the test)
  and the start values kept only where the start is better by a stated test: the paired
  difference (fit − start) over the held-out windows has a mean more than :data:`REFUSE_T`
  standard errors above zero (:func:`paired_t`). A start that scores lower by less is no
  evidence against a fit that lowered the train bags' residuals. Where the held-out folds
  measure nothing (no window, or under :data:`MIN_SCORED_DISTANCE_M` of truth path in all
  of them) the fit is kept, and its line says that it is not cross-validated.
* **Override.** ``accept_shrink`` (``--accept-fit [S]``): no folds, the fit on all train bags
  shrunk by S, its noise sized on them (in-sample, and the report says so).
* **Noise.** The twist variances are the chosen fit's residuals on all train bags. The
  scale error that lasts a drive (``twist_scale_error``: a tread or slip of the drive's own,
  which the fit cannot know) is the RMS of the relative speed and yaw-rate scale errors of
  each fold's fit on its *held-out* bags, widened to what a drive not among them can show
  (:func:`calibration.scale_error_sd`). The error correlation time τ (the twist noise's share
  of the ellipse) is then chosen so that the 95 % ellipses of the held-out folds, each with
  its own fold's fit and variances and the scale error, contain 95 % of their truth samples:
  cross-validated, not fitted to the bags it is scored on. Of the scale error's correlation
  times :data:`SCALE_CORRELATIONS_S`, each with its own τ, the one whose worst held-out bag
  is covered best is kept: the shape of the ellipse that holds on every unseen drive.

The cost is (folds × objectives) fits per model instead of one, run through the caller's
``map_fn`` (a process pool in ``evaluate`` and ``calibrate``); a ``meter``
(:class:`~trackdyn_odom.tools.io.progress.Progress`) counts the fits, the scoring and the
noise sizing as they are done.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Optional, Sequence

import numpy as np

from ...model.covariance import CHI2_2D_95, PoseCovariance
from ...model.parameters import NodeSettings, Parameters
from ..io.bagio import NS, BagData, BagError
from ..io.progress import Progress
from .calibration import (NOISE_KEYS, FitResult, Run, calibrate, correlation_time_95,
                          _windows, default_fit, held_out_errors, model_at_truth, model_of,
                          models_report, prepare, run_model,
                          scale_error_sd, scale_errors, twist_noise,
                          twist_variance, SCALE_CONSTANT_S)
from ..metrics.replay import window_pose_errors

__all__ = ["MAX_FOLDS", "OBJECTIVES", "SHRINKS", "CVChoice", "ModelSpec", "calibrate_bags",
           "calibration_report", "choose", "cross_validate", "cv_report", "fold_pieces",
           "folds_note", "noise_parameters",
           "prepare_folds", "split_in_time", "window_errors",
           "fold_windows", "window_score_pct", "paired_t", "LEAD_IN_S", "SCORE_WINDOW_S",
           "REFUSE_T", "IN_SAMPLE_WARNING", "CALIBRATED", "KEPT_START", "UNCALIBRATED",
           "MIN_SCORE_WINDOW_S", "MIN_SCORED_DISTANCE_M", "score_windows"]

MAX_FOLDS = 3
#: the labels of the values a model ran with (a plot must not call a model
#: 'calibrated' whose fit was refused): its calibrated values, the start values kept
#: because the cross-validation refused the fit, or the start values with no fit tried
CALIBRATED = "calibrated"
KEPT_START = "start: fit refused"
UNCALIBRATED = "uncalibrated"
#: inputs replayed before a piece of a single train bag [s]: the dynamics model's transient
#: from rest (to a few m/s at the simulator's 0.1 g of grip: 3 s) is over by its first truth
#: sample
LEAD_IN_S = 10.0
#: the held-out score's window [s]: the model's displacement over each such window of the
#: held-out truth, in the window's own start frame (a relative pose error), against the
#: truth's; long enough that a yaw-rate error shows in the position, short enough that a
#: 2-minute drive gives a dozen windows for the paired test
SCORE_WINDOW_S = 10.0
#: a held-out run whose truth spans less than a window is one window over all of it if it spans
#: at least this [s] (shorter, its displacement is little more than the truth's own noise)
MIN_SCORE_WINDOW_S = 2.0
#: held-out windows whose truth path adds up to less than this [m] measure nothing: their
#: errors in % of distance are noise over nothing (a pivot in place, a standstill)
MIN_SCORED_DISTANCE_M = 1.0
#: the fit is refused where the start values are better than the best fit on the held-out
#: windows by more than this many standard errors of the paired difference (one-sided, about
#: 2.3 % false refusals for independent windows), the rule of the online adaptation
REFUSE_T = 2.0
#: fewer held-out windows than this cannot refuse a fit (nothing to test)
MIN_WINDOWS = 3
#: objectives tried (calibration.OBJECTIVES)
OBJECTIVES = ("rates", "trajectory")
#: shrinkages of a fit towards its start tried (0, the start itself, is always a candidate)
SHRINKS = (0.5, 1.0)
#: correlation times of the drive-long scale error tried [s] (the last: constant over a drive)
SCALE_CORRELATIONS_S = (10.0, 30.0, 100.0, 300.0, SCALE_CONSTANT_S)
MapFn = Callable[..., Iterable[Any]]


def split_in_time(data: BagData, parts: int, lead_in_s: float = LEAD_IN_S) -> list[BagData]:
    """``data`` cut in time into ``parts`` pieces with equal shares of its sprocket samples
    (a long silence does not leave a piece empty). Each piece's truth is its own share; its
    inputs (sprocket speeds and gyro) start ``lead_in_s`` earlier (not before the bag), so a
    model replayed over the piece enters its truth in the state the drive put it in, not from
    rest while the vehicle moves (the truth of the lead-in is another piece's: not used)."""
    t = np.sort(np.concatenate([data.left.t_ns, data.right.t_ns]))
    edges = [int(t[0])] + [int(t[(t.size * k) // parts]) for k in range(1, parts)] + \
        [int(t[-1]) + 1]
    lead_ns = int(round(lead_in_s * NS))
    out = []
    for k in range(parts):
        a, b = edges[k], edges[k + 1]
        a_in = max(edges[0], a - lead_ns)

        def cut(s, lo):
            if s is None:
                return None
            keep = (s.t_ns >= lo) & (s.t_ns < b)
            return dataclasses.replace(s, **{f.name: getattr(s, f.name)[keep]
                                             for f in dataclasses.fields(s)
                                             if isinstance(getattr(s, f.name), np.ndarray)})
        out.append(dataclasses.replace(
            data, path=data.path.with_name(f"{data.path.name}.part{k + 1}of{parts}"),
            left=cut(data.left, a_in), right=cut(data.right, a_in), truth=cut(data.truth, a),
            gyro=cut(data.gyro, a_in), start_ns=a_in, end_ns=b - 1))
    return out


def _has_truth(data: BagData) -> bool:
    return data.truth is not None and data.truth.t_ns.size > 0


def fold_pieces(datas: Sequence[BagData]) -> list[list[BagData]]:
    """The folds of a set of train bags: one bag a fold (at most MAX_FOLDS, round-robin), or
    a single bag cut into MAX_FOLDS pieces in time, those without ground truth left out."""
    if len(datas) == 1:
        return [[piece] for piece in split_in_time(datas[0], MAX_FOLDS) if _has_truth(piece)]
    n = min(MAX_FOLDS, len(datas))
    return [list(datas[k::n]) for k in range(n)]


@dataclass(frozen=True)
class ModelSpec:
    """A model to calibrate: its kernel ('dynamics' or 'kinematic'), start and fitted names."""

    kernel: str
    start: Parameters
    names: tuple[str, ...]


@dataclass
class CVChoice:
    """The cross-validated choice for one model."""

    kernel: str                       # 'dynamics' or 'kinematic'
    objective: Optional[str]          # None: the fit was refused, start values kept
    shrink: float
    scores: dict[str, float]          # candidate label -> mean held-out error [% of distance]
    refused: bool
    fit: Optional[FitResult]          # the final fit on all train bags (None when refused)
    params: Parameters                # what the model runs with
    variance: list[float] = field(default_factory=list)   # twist covariance diagonal
    correlation_s: float = 0.0        # twist error correlation time τ [s]
    scale_error: list[float] = field(default_factory=lambda: [0.0, 0.0])   # (σ_v, σ_ω)
    scale_correlation_s: float = SCALE_CONSTANT_S     # its correlation time T [s]
    coverage_cv: Optional[float] = None   # held-out 95 % coverage with the chosen τ
    #: candidate label -> paired t of (candidate − start) over the held-out windows
    t_stats: dict[str, float] = field(default_factory=dict)
    windows: int = 0                  # held-out windows scored
    #: of them, windows that are a whole held-out run shorter than SCORE_WINDOW_S
    short_windows: int = 0
    in_sample: bool = False           # accepted without cross-validation (--accept-fit)
    #: why the held-out folds could not score the fit ('' where they did): it is kept
    unmeasured: str = ""

    @property
    def noise(self) -> dict[str, object]:
        """The twist noise as node parameters (:data:`calibration.NOISE_KEYS`)."""
        cov_key, tau_key, scale_key, scale_tau_key = NOISE_KEYS[self.kernel]
        return {cov_key: [float(f"{v:.4g}") for v in self.variance],
                tau_key: float(f"{self.correlation_s:.4g}"),
                scale_key: [float(f"{v:.4g}") for v in self.scale_error],
                scale_tau_key: float(f"{self.scale_correlation_s:.4g}")}

    def pose_covariance(self, rate_hz: float) -> PoseCovariance:
        """The pose covariance these twist-noise parameters give the model, from a zero start
        (as ``replay`` and ``evaluate`` score it)."""
        return PoseCovariance([0.0] * 6, self.variance, self.correlation_s, 1.0 / rate_hz,
                              0.5 * self.params.vehicle.tread_m, self.scale_error,
                              self.scale_correlation_s)

    @property
    def values(self) -> str:
        """What the model ran with, for every label (plots, tables, topics):
        :data:`CALIBRATED`, or :data:`KEPT_START` where the cross-validation refused the fit."""
        return KEPT_START if self.refused else CALIBRATED

    def line(self, model: str) -> str:
        if self.in_sample:
            return (f"{model}: objective {self.objective}, shrinkage {self.shrink:g} accepted "
                    "without cross-validation (--accept-fit): nothing was refused, and its "
                    "noise and residual figures are in-sample (measured on the bags it was "
                    "fitted to)")
        if self.unmeasured:
            return (f"{model}: objective {self.objective}, shrinkage {self.shrink:g}, not "
                    f"cross-validated: {self.unmeasured}; the fit is kept, nothing could "
                    "refuse it")
        if not self.scores:
            return (f"{model}: objective {self.objective}, not cross-validated (the bag cannot "
                    "be cut into two or more pieces that can each be fitted and scored: it is "
                    "too short, or too little of it has ground truth): nothing could be "
                    "refused")
        start = self.scores["start"]
        fits = {k: v for k, v in self.scores.items() if k != "start"}
        best_label = min(fits, key=lambda k: (fits[k], k)) if fits else "start"
        best = self.scores[best_label]
        t = self.t_stats.get(best_label, math.nan)
        if self.short_windows == 0:
            what = f"{SCORE_WINDOW_S:g} s windows"
        elif self.short_windows == self.windows:
            what = f"windows (each a whole held-out piece shorter than {SCORE_WINDOW_S:g} s)"
        else:
            what = (f"windows ({SCORE_WINDOW_S:g} s; {self.short_windows} of them a whole "
                    "held-out piece shorter than that)")
        test = (f"paired t {t:+.2f} over {self.windows} held-out {what}" if math.isfinite(t)
                else f"{self.windows} held-out {what}: too few to test")
        if self.refused:
            return (f"{model}: fit refused: on held-out folds the start values are better "
                    f"than the best fit ({start:.2f} against {best:.2f} % of distance, "
                    f"{test} > {REFUSE_T:g}); start values kept")
        return (f"{model}: objective {self.objective}, shrinkage {self.shrink:g} chosen by "
                f"cross-validation ({best:.2f} % of distance held out, {start:.2f} % with the "
                f"start values; {test}, the start is refused as better only above "
                f"{REFUSE_T:g})")


def _shrunk(start: Parameters, fit: FitResult, s: float) -> Parameters:
    return start.replace({n: float(x0 + s * (x - x0))
                          for n, x0, x in zip(fit.names, fit.initial, fit.values)})


def score_windows(run: Run, window_s: float = SCORE_WINDOW_S) -> np.ndarray:
    """The scoring windows (i, j) of a run's truth samples, shape (n, 2): consecutive windows of
    ``window_s``, none spanning an input outage; a run whose truth spans less than that (but
    at least :data:`MIN_SCORE_WINDOW_S`) is one window from its first sample to its last."""
    span_s = float(run.t_s[-1] - run.t_s[0]) if run.t_s.size else 0.0
    if span_s < MIN_SCORE_WINDOW_S:
        pairs: list[tuple[int, int]] = []
    elif span_s < window_s:
        # the last sample's time less 1 ns: float rounding of t0 + span must not miss it
        pairs = _windows(run.t_s, span_s - 1e-9, run)
    else:
        pairs = _windows(run.t_s, window_s, run)
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def window_errors(params: Parameters, run: Run, kernel: str, rate_hz: float,
                  window_s: float = SCORE_WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """The model's relative pose error over the run's :func:`score_windows` of ``window_s``:
    per window the distance [m] between the model's displacement, in the frame of its own
    heading at the window's start, and the truth's in the truth's (a heading error made
    before the window does not count in it), and the truth's path length over the window
    [m]. Shapes (n,), (n,)."""
    m = model_at_truth(params, run, rate_hz, kernel)
    pairs = score_windows(run, window_s)
    i, j = pairs[:, 0], pairs[:, 1]
    err, _ = window_pose_errors((m[:, 0], m[:, 1], m[:, 2]), (run.x, run.y, run.yaw), i, j)
    s_m = np.r_[0.0, np.cumsum(np.hypot(np.diff(run.x), np.diff(run.y)))]
    return err, s_m[j] - s_m[i]


def fold_windows(params: Parameters, runs: Sequence[Run], kernel: str, rate_hz: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`window_errors` of every run, concatenated."""
    parts = [window_errors(params, r, kernel, rate_hz) for r in runs]
    return (np.concatenate([p[0] for p in parts]) if parts else np.zeros(0),
            np.concatenate([p[1] for p in parts]) if parts else np.zeros(0))


def window_score_pct(err_m: np.ndarray, dist_m: np.ndarray) -> float:
    """The held-out score: the windows' summed relative pose error in % of their summed
    distance (inf without distance)."""
    total = float(np.sum(dist_m))
    return 100.0 * float(np.sum(err_m)) / total if total > 0 else math.inf


def paired_t(err_m: np.ndarray, start_err_m: np.ndarray) -> float:
    """Paired t statistic of (fit − start) per held-out window: > 0 where the start values
    are better; NaN with fewer than :data:`MIN_WINDOWS` windows, 0 where they agree."""
    d = np.asarray(err_m) - np.asarray(start_err_m)
    d = d[np.isfinite(d)]
    if d.size < MIN_WINDOWS:
        return math.nan
    se = float(np.std(d, ddof=1)) / math.sqrt(d.size)
    mean = float(np.mean(d))
    if se == 0.0:
        return 0.0 if mean == 0.0 else math.copysign(math.inf, mean)
    return mean / se


def choose(scores: dict[str, float], t_stats: dict[str, float]
           ) -> tuple[Optional[str], float]:
    """The fit candidate ('objective@shrinkage') with the lowest held-out score; refused,
    (None, 0.0), only where no candidate has a finite score or the start values ('start')
    are better than it by the paired test (:data:`REFUSE_T` standard errors,
    :func:`paired_t`). A start that scores lower by less than that is no evidence against
    the fit, which lowered the train bags' residuals: the fit is kept."""
    fits = {k: v for k, v in scores.items() if k != "start" and math.isfinite(v)}
    if not fits:
        return None, 0.0
    best = min(fits, key=lambda label: (fits[label], label))
    t = t_stats.get(best, math.nan)
    if math.isfinite(t) and t > REFUSE_T or t == math.inf:
        return None, 0.0
    obj, s = best.split("@")
    return obj, float(s)


def _fit_job(args: tuple) -> FitResult:
    """One fit; a fifth element > 1: its Jacobian's columns in that many processes (for a fit
    that runs while the pool has nothing else to do)."""
    runs, spec, objective, rate_hz = args[:4]
    return calibrate(runs, spec.start, list(spec.names), rate_hz, objective,
                     jacobian_jobs=args[4] if len(args) > 4 else 1)


def _jacobian_processes(spec: ModelSpec, processes: int) -> int:
    """Processes of a fit's Jacobian: ``processes`` for the dynamics model, whose fold fits
    differ in length (when the pool runs out of fits, the last ones spread their Jacobians
    over the idle cores; while it is full, the extra processes only share the cores), one
    for the kinematic baseline (its evaluations are shorter than a process's start)."""
    return processes if spec.kernel == "dynamics" else 1


def cross_validate(fit_folds: Sequence[Sequence[Run]], eval_folds: Sequence[Sequence[Run]],
                   fit_all: Sequence[Run], models: dict[str, ModelSpec], rate_hz: float,
                   map_fn: MapFn = map,
                   objectives: Sequence[str] = OBJECTIVES,
                   accept_shrink: Optional[float] = None,
                   meter: Optional[Progress] = None, processes: int = 1
                   ) -> dict[str, CVChoice]:
    """Choose, fit and size the noise of each model by cross-validation over the folds.

    ``fit_folds[k]`` / ``eval_folds[k]``: fold k's runs prepared for fitting (settling time,
    no stale samples) and for scoring (every truth sample); ``fit_all``: all train runs for
    the final fit. ``accept_shrink`` (the user's override): no cross-validation, each model
    fitted on ``fit_all`` with the first of ``objectives`` and shrunk by it towards its start,
    its noise sized in-sample. ``meter``: counts the work done (fits, scored folds, noise).
    ``processes``: those behind ``map_fn``; the dynamics model's fits each evaluate their
    Jacobians in that many (:func:`_jacobian_processes`). Returns each model's
    :class:`CVChoice`.
    """
    meter = meter if meter is not None else Progress("", enabled=False)
    k_folds = len(fit_folds)
    if accept_shrink is not None:
        return _without_folds(fit_all, models, rate_hz, map_fn, objectives[0], accept_shrink,
                              True, meter, processes)
    if k_folds < 2:
        return _without_folds(fit_all, models, rate_hz, map_fn, objectives[0], meter=meter,
                              processes=processes)
    jobs = []
    for name, spec in models.items():
        for k in range(k_folds):
            train = [r for j in range(k_folds) if j != k for r in fit_folds[j]]
            for obj in objectives:
                jobs.append((name, k, obj, (train, spec, obj, rate_hz,
                                            _jacobian_processes(spec, processes))))
    meter.start(f"fits on {k_folds} folds", len(jobs))
    results = list(meter.count(map_fn(_fit_job, [j[3] for j in jobs])))
    fold_fits: dict[tuple[str, int, str], FitResult] = {
        (name, k, obj): res for (name, k, obj, _), res in zip(jobs, results)}
    choices: dict[str, CVChoice] = {}
    final_jobs = []
    meter.start("scoring the held-out folds", len(models) * k_folds)
    # held-out windows that are a whole run shorter than a window (the same for every model)
    short = sum(len(score_windows(r)) for fold in eval_folds for r in fold
                if r.t_s[-1] - r.t_s[0] < SCORE_WINDOW_S)
    scored = _score_folds(models, fold_fits, eval_folds, objectives, rate_hz, map_fn, meter)
    for name, spec in models.items():
        errs: dict[str, list[np.ndarray]] = {"start": []}
        dists = []
        for k in range(k_folds):
            e, d = scored[(name, k, "start")]
            errs["start"].append(e)
            dists.append(d)
            for obj in objectives:
                for s in SHRINKS:
                    errs.setdefault(f"{obj}@{s:g}", []).append(
                        scored[(name, k, f"{obj}@{s:g}")][0])
        dist = np.concatenate(dists)
        unmeasured = _unmeasured(dist)
        if unmeasured:
            # nothing to compare the candidates on: no evidence against the fit, which is
            # kept as fitted (never a claim that the start is better)
            choices[name] = CVChoice(spec.kernel, objectives[0], 1.0, {}, False, None,
                                     spec.start, windows=int(dist.size), unmeasured=unmeasured)
            final_jobs.append((name, (list(fit_all), spec, objectives[0], rate_hz,
                                      _jacobian_processes(spec, processes))))
            continue
        pooled = {label: np.concatenate(v) for label, v in errs.items()}
        scores = {label: window_score_pct(e, dist) for label, e in pooled.items()}
        t_stats = {label: paired_t(e, pooled["start"]) for label, e in pooled.items()
                   if label != "start"}
        chosen, shrink = choose(scores, t_stats)
        choices[name] = CVChoice(spec.kernel, chosen, shrink, scores, chosen is None, None,
                                 spec.start, t_stats=t_stats, windows=int(dist.size),
                                 short_windows=short)
        if chosen is not None:
            final_jobs.append((name, (list(fit_all), spec, chosen, rate_hz,
                                      _jacobian_processes(spec, processes))))
    # what follows the choice, as one batch of jobs so that both cores stay busy: the final
    # fits (each with the twist variances of its shrunk values on all train runs), the start
    # values' variances where the fit was refused, and per model and fold what sizes the
    # held-out noise (the fold's variances on its training runs, its model rows and scale
    # errors on its held-out runs); the long fits first
    after: list[tuple[str, int, tuple]] = []
    for name, fit_args in final_jobs:
        after.append((name, -1, ("fit", fit_args, choices[name].shrink)))
    for name, spec in models.items():
        c = choices[name]
        if c.refused:
            after.append((name, -1, ("variance", spec.start, list(fit_all), spec.kernel,
                                     rate_hz)))
        for k in range(k_folds):
            p = spec.start if c.refused else _shrunk(
                spec.start, fold_fits[(name, k, c.objective or "")], c.shrink)
            train = [r for j in range(k_folds) if j != k for r in fit_folds[j]]
            after.append((name, k, ("fold", p, train, list(eval_folds[k]), spec.kernel,
                                    rate_hz)))
    after.sort(key=lambda job: (job[2][0] != "fit", job[2][0] == "fit" and
                                models[job[0]].kernel != "dynamics"))
    meter.start("fits on all train bags, twist noise", len(after))
    variance_all: dict[str, list[float]] = {}
    fold_parts: dict[tuple[str, int], tuple] = {}
    for (name, k, job), got in zip(after, meter.count(map_fn(_after_choice_job,
                                                             [j[2] for j in after]))):
        if job[0] == "fit":
            c = choices[name]
            c.fit, variance_all[name] = got
            c.params = _shrunk(models[name].start, c.fit, c.shrink)
        elif job[0] == "variance":
            variance_all[name] = got
        else:
            fold_parts[(name, k)] = (job[1], got)
    for name, spec in models.items():
        c = choices[name]
        (c.variance, c.correlation_s, c.scale_error, c.scale_correlation_s,
         c.coverage_cv) = _cv_noise(variance_all[name],
                                    [fold_parts[(name, k)] for k in range(k_folds)],
                                    eval_folds, spec.kernel, rate_hz)
    return choices


def _unmeasured(dist_m: np.ndarray) -> str:
    """Why held-out windows with truth path lengths ``dist_m`` [m] measure nothing, or ''."""
    if dist_m.size == 0:
        return (f"no held-out piece holds a window to score it on (each needs "
                f"{MIN_SCORE_WINDOW_S:g} s of truth without an input outage)")
    total = float(np.sum(dist_m))
    if not total >= MIN_SCORED_DISTANCE_M:
        return (f"the truth moves {total:.2f} m over the {dist_m.size} held-out windows "
                f"(under {MIN_SCORED_DISTANCE_M:g} m), too little to score a fit in % of "
                "distance")
    return ""


def _score_job(args: tuple) -> list[tuple[np.ndarray, np.ndarray]]:
    params_list, runs, kernel, rate_hz = args
    return [fold_windows(p, runs, kernel, rate_hz) for p in params_list]


def _score_folds(models: dict[str, ModelSpec], fold_fits: dict[tuple[str, int, str], FitResult],
                 eval_folds: Sequence[Sequence[Run]], objectives: Sequence[str], rate_hz: float,
                 map_fn: MapFn, meter: Progress
                 ) -> dict[tuple[str, int, str], tuple[np.ndarray, np.ndarray]]:
    """:func:`fold_windows` of every model's start and shrunk fold fits on its held-out fold,
    one job per model and fold through ``map_fn`` (in parallel where it is a pool's map);
    keyed (model, fold, 'start' or 'objective@shrink')."""
    keys, jobs = [], []
    for name, spec in models.items():
        for k in range(len(eval_folds)):
            labels = ["start"] + [f"{obj}@{s:g}" for obj in objectives for s in SHRINKS]
            params = [spec.start] + [_shrunk(spec.start, fold_fits[(name, k, obj)], s)
                                     for obj in objectives for s in SHRINKS]
            keys.append([(name, k, label) for label in labels])
            jobs.append((params, eval_folds[k], spec.kernel, rate_hz))
    out: dict[tuple[str, int, str], tuple[np.ndarray, np.ndarray]] = {}
    for ks, results in zip(keys, meter.count(map_fn(_score_job, jobs))):
        out.update(zip(ks, results))
    return out


def _without_folds(fit_all: Sequence[Run], models: dict[str, ModelSpec], rate_hz: float,
                   map_fn: MapFn, objective: str, shrink: float = 1.0,
                   in_sample: bool = False, meter: Optional[Progress] = None,
                   processes: int = 1) -> dict[str, CVChoice]:
    """Too little data to cross-validate, or the user's ``--accept-fit`` (``in_sample``):
    each model fitted on all of it with ``objective`` and shrunk by ``shrink`` towards its
    start, its noise sized on the same data (in-sample), nothing refused (said in the
    report)."""
    names = list(models)
    meter = meter if meter is not None else Progress("", enabled=False)
    meter.start("fits on all train bags", len(names))
    fits = list(meter.count(map_fn(_fit_job, [(list(fit_all), models[n], objective, rate_hz,
                                               processes) for n in names])))
    out = {}
    for name, fit in zip(names, fits):
        params = _shrunk(models[name].start, fit, shrink)
        noise = twist_noise(params, fit_all, rate_hz, models[name].kernel)
        out[name] = CVChoice(models[name].kernel, objective, shrink, {}, False, fit, params,
                             noise.variance, noise.correlation_s, noise.scale_error,
                             noise.scale_correlation_s, None, in_sample=in_sample)
    return out


def _after_choice_job(args: tuple) -> Any:
    """One job of what follows the choice (see :func:`cross_validate`): ('fit', fit job,
    shrink): the final fit and the twist variances of its shrunk values on its runs;
    ('variance', params, runs, kernel, rate_hz): those variances; ('fold', params, train,
    held_out, kernel, rate_hz): the twist variances on the training runs, and on each
    held-out run the scale errors and the model's rows of every step."""
    if args[0] == "fit":
        fit_args, shrink = args[1], args[2]
        res = _fit_job(fit_args)
        runs, spec, _, rate_hz = fit_args[:4]
        return res, twist_variance(_shrunk(spec.start, res, shrink), runs, rate_hz,
                                   spec.kernel)
    if args[0] == "variance":
        _, params, runs, kernel, rate_hz = args
        return twist_variance(params, runs, rate_hz, kernel)
    _, params, train, held, kernel, rate_hz = args
    rows = [run_model(params, r, rate_hz, kernel) for r in held]
    return (twist_variance(params, train, rate_hz, kernel),
            [scale_errors(params, r, rate_hz, kernel, m) for r, m in zip(held, rows)], rows)


def _cv_noise(variance_all: list[float], fold_parts: Sequence[tuple[Parameters, tuple]],
              eval_folds: Sequence[Sequence[Run]], kernel: str, rate_hz: float
              ) -> tuple[list[float], float, list[float], float, float]:
    """Twist noise: (``variance_all``, the chosen values' variances on all train runs; τ, the
    scale error and its correlation time from the held-out folds, each with its fold's
    parameters and variances; the held-out coverage with them). ``fold_parts``: per fold, its
    parameters and what its ``'fold'`` job of :func:`_after_choice_job` returned."""
    variances = [got[0] for _, got in fold_parts]
    scales = [e for _, got in fold_parts for e in got[1]]
    scale = scale_error_sd(scales)
    # each part sized by its own held-out evidence and the two added: τ so that the twist
    # noise alone holds 95 % of the held-out folds' truth (it does not depend on T), the scale
    # error as measured on them; the sum errs on the safe side (part of it is in τ already)
    times = SCALE_CORRELATIONS_S if any(scale) else (SCALE_CONSTANT_S,)
    held = [h for k, (p, got) in enumerate(fold_parts)
            for h in held_out_errors(p, eval_folds[k], variances[k], rate_hz, kernel, scale,
                                     times, got[2])]
    tau = correlation_time_95(held)
    # (score: the worst held-out bag's coverage, up to 95 %; T; pooled coverage)
    best: Optional[tuple[float, float, float]] = None
    for i, t_s in enumerate(times):
        inside = [h.d2(tau, i) <= CHI2_2D_95 for h in held]
        worst = min((float(np.mean(x)) for x in inside if x.size), default=math.nan)
        pooled = float(np.mean(np.concatenate(inside))) if inside else math.nan
        # covering a bag beyond 95 % earns nothing: among the T that reach it, the longest
        score = min(worst, 0.95) if math.isfinite(worst) else -1.0
        if best is None or score >= best[0]:     # ties: the longer T (fewer assumptions)
            best = (score, t_s, pooled)
    assert best is not None
    return variance_all, tau, scale, best[1], best[2]


def folds_note(datas: Sequence[BagData]) -> str:
    """How the folds were made, for reports (with the pieces of a single bag that were left
    out for want of ground truth)."""
    if len(datas) == 1:
        pieces = split_in_time(datas[0], MAX_FOLDS)
        empty = [k + 1 for k, p in enumerate(pieces) if not _has_truth(p)]
        if not empty:
            return f"1 train bag: cross-validated over {MAX_FOLDS} pieces of it in time"
        d = datas[0]
        first = min(int(d.left.t_ns[0]), int(d.right.t_ns[0]))
        last = max(int(d.left.t_ns[-1]), int(d.right.t_ns[-1]))
        covers = ""
        if d.truth is not None and d.truth.t_ns.size:
            covers = (f"; its ground truth covers {(int(d.truth.t_ns[0]) - first) / NS:.1f} to "
                      f"{(int(d.truth.t_ns[-1]) - first) / NS:.1f} s of its "
                      f"{(last - first) / NS:.1f} s")
        which = (f"piece {empty[0]} of {MAX_FOLDS} holds" if len(empty) == 1 else
                 f"pieces {', '.join(map(str, empty))} of {MAX_FOLDS} hold")
        left = MAX_FOLDS - len(empty)
        if left >= 2:
            return (f"1 train bag: cross-validated over {left} pieces of it in time ({which} "
                    f"no ground truth: left out{covers})")
        return (f"1 train bag, not cross-validated: cut into {MAX_FOLDS} pieces in time, "
                f"{which} no ground truth{covers}: no other piece to score a fit on")
    n = min(MAX_FOLDS, len(datas))
    return f"{len(datas)} train bags in {n} folds (leave one fold out)"


def _prepare_job(args: tuple) -> Optional[tuple[Optional[Run], Run]]:
    """A fold's runs for fitting and for scoring; None for a piece of a bag too short for
    either (raised for a whole bag). A sixth element False: the run for scoring only (the
    caller has the one for fitting: None in its place)."""
    data, rate_hz, settle_s, settings, piece = args[:5]
    try:
        return (prepare(data, rate_hz, settle_s, settings) if len(args) < 6 or args[5]
                else None, prepare(data, rate_hz, 0.0, settings, stale_samples=True))
    except BagError:
        if piece:
            return None
        raise


def prepare_folds(datas: Sequence[BagData], rate_hz: float, settle_s: float,
                  settings: Optional[NodeSettings] = None, map_fn: MapFn = map,
                  meter: Optional[Progress] = None, prepared: Optional[Sequence[Run]] = None
                  ) -> tuple[list[list[Run]], list[list[Run]], list[Run]]:
    """The train bags as folds (:func:`fold_pieces`): runs for fitting and for scoring per
    fold, and all train bags' fitting runs (whole bags, for the final fit). A single bag whose
    pieces are too short to fit or score (fewer than 10 truth samples after settling), or of
    whose pieces fewer than two hold ground truth, gives no folds: it is fitted without
    cross-validation (:func:`cross_validate` and :func:`folds_note` say so). ``prepared``: the
    whole bags' runs for fitting (:func:`calibration.prepare` with ``settle_s``), where the
    caller has them already."""
    def whole(i: int) -> Run:
        return prepared[i] if prepared is not None else \
            prepare(datas[i], rate_hz, settle_s, settings)

    folds = fold_pieces(datas)
    pieces = [d for fold in folds for d in fold]
    single = len(datas) == 1
    if single and len(folds) < 2:         # too few of its pieces hold ground truth
        return [], [], [whole(0)]
    meter = meter if meter is not None else Progress("", enabled=False)
    meter.start("preparing the folds' pieces", len(pieces))
    # a piece that is a whole bag has its fitting run already, where the caller gave them
    known = {id(d): r for d, r in zip(datas, prepared)} if prepared is not None and \
        not single else {}
    got = list(meter.count(map_fn(
        _prepare_job, [(d, rate_hz, settle_s, settings, single, id(d) not in known)
                       for d in pieces])))
    if any(p is None for p in got):
        return [], [], [whole(0)]
    prepared_pieces = [(p[0] if p[0] is not None else known[id(d)], p[1])
                       for d, p in zip(pieces, got) if p is not None]
    fit_folds, eval_folds, k = [], [], 0
    for fold in folds:
        fit_folds.append([prepared_pieces[k + i][0] for i in range(len(fold))])
        eval_folds.append([prepared_pieces[k + i][1] for i in range(len(fold))])
        k += len(fold)
    # the final fit: the whole bag when the folds are its halves, else every fold's bags
    fit_all = [whole(0)] if len(datas) == 1 else [r for fold in fit_folds for r in fold]
    return fit_folds, eval_folds, fit_all


def calibrate_bags(datas: Sequence[BagData], base: Parameters,
                   fit: Optional[Sequence[str]] = None, rate_hz: float = 100.0,
                   settle_s: float = 5.0, settings: Optional[NodeSettings] = None,
                   objective: str = "auto", map_fn: MapFn = map,
                   accept_shrink: Optional[float] = None, meter: Optional[Progress] = None,
                   jobs: int = 1, prepared: Optional[Sequence[Run]] = None
                   ) -> tuple[Parameters, dict[str, CVChoice]]:
    """What ``calibrate`` fits: the dynamics model (its ``fit`` names) and the configured
    kinematic baseline (the ``kinematic.*`` names), cross-validated over the train bags;
    ``fit`` None: :func:`calibration.default_fit`. ``objective`` 'auto' tries every one of
    :data:`OBJECTIVES` (with ``accept_shrink``, the override of :func:`cross_validate`: the
    first, ``rates``); ``meter`` counts the work; ``jobs``: the processes of ``map_fn``, which
    the fits' Jacobians use too; ``prepared``: each bag's run for fitting
    (:func:`calibration.prepare` with ``settle_s`` and ``settings``), where the caller has
    them. Returns the parameters with each model's chosen values, and the choices (keyed
    'dynamics', 'kinematic')."""
    names = list(default_fit(base) if fit is None else fit)
    specs = {kernel: ModelSpec(kernel, base, tuple(n for n in names if model_of(n) == kernel))
             for kernel in ("dynamics", "kinematic")}
    specs = {k: v for k, v in specs.items() if v.names}
    objectives = OBJECTIVES if objective == "auto" else (objective,)
    fit_folds: list[list[Run]] = []
    eval_folds: list[list[Run]] = []
    if accept_shrink is not None:      # no folds needed: the whole bags only
        fit_all = list(prepared) if prepared is not None else \
            [prepare(d, rate_hz, settle_s, settings) for d in datas]
    else:
        fit_folds, eval_folds, fit_all = prepare_folds(datas, rate_hz, settle_s, settings,
                                                       map_fn, meter, prepared)
    choices = cross_validate(fit_folds, eval_folds, fit_all, specs, rate_hz, map_fn,
                             objectives, accept_shrink, meter, jobs)
    merged = {n: choices[model_of(n)].params.get(n) for n in names}
    return base.replace(merged), choices


def noise_parameters(choices: dict[str, CVChoice]) -> dict[str, object]:
    """Every model's twist-noise node parameters (what a calibrated file carries)."""
    return {k: v for c in choices.values() for k, v in c.noise.items()}


def calibration_report(datas: Sequence[BagData], choices: dict[str, CVChoice],
                       extra: Sequence[str] = ()) -> str:
    """The report of ``calibrate`` (and the demo): the cross-validation, ``extra`` lines, and
    each kept fit's residuals and parameters."""
    fits = {k: c.fit for k, c in choices.items() if c.fit is not None}
    return "\n".join(cv_report(datas, choices) + list(extra)
                     + ([models_report(fits)] if fits else []))


IN_SAMPLE_WARNING = ("warning: --accept-fit: the fit is accepted without cross-validation; "
                     "its twist noise and every figure measured on the train bags are "
                     "in-sample (on the bags it was fitted to) and say nothing of drives it "
                     "has not seen")


def cv_report(datas: Sequence[BagData], choices: dict[str, CVChoice]) -> list[str]:
    """Report lines of a cross-validated calibration: choice, held-out scores, noise."""
    if any(c.in_sample for c in choices.values()):
        lines = [IN_SAMPLE_WARNING]
    else:
        lines = [f"cross-validation: {folds_note(datas)}"]
    for kernel, c in choices.items():
        lines.append(f"  {c.line(kernel)}")
        if c.scores:
            shorter = " (or a whole shorter piece)" if c.short_windows else ""
            lines.append(f"    held-out relative pose error over {SCORE_WINDOW_S:g} s windows"
                         f"{shorter} [% of distance]: " + ", ".join(
                             f"{k} {v:.2f}" for k, v in c.scores.items()))
        sd = [math.sqrt(v) for v in c.variance]
        sized = ("chosen so that the twist noise alone holds 95 % of the held-out folds' "
                 "truth samples; with the scale error (sized and its T chosen on the same "
                 f"folds) they hold {100 * (c.coverage_cv or 0):.1f} %"
                 if c.coverage_cv is not None
                 else "chosen on the train bag itself (in-sample)")
        lines.append(f"    twist noise: sigma v_x {sd[0]:.3f} m/s, v_y {sd[1]:.3f} m/s, omega "
                     f"{math.degrees(sd[5]):.2f} deg/s; drive-long scale error: speed "
                     f"{100 * c.scale_error[0]:.1f} %, yaw rate {100 * c.scale_error[1]:.1f} % "
                     f"({'held out' if c.coverage_cv is not None else 'in-sample'}, "
                     f"correlation time {c.scale_correlation_s:.4g} s); twist "
                     f"error correlation time {c.correlation_s:.4g} s, " + sized)
    return lines

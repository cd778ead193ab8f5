"""The terrain chosen by the odometry itself (``terrain_select: auto``): gyro, reference.

Every terrain of the library has its own dynamics model, stepped open loop from the same track
speeds as the published ones (:attr:`~.stepping.FixedRateStepper.observer`); after each step
its yaw rate ω_i is compared with the bias-corrected gyro's w. The evidence for terrain j
against the active terrain a is a log-likelihood ratio, accumulated as Page's CUSUM, and the
node switches to j when it passes a threshold. The choices, on principle rather than fitted to
a drive:

* **Likelihood.** The residual r_i = w − ω_i is Gaussian with the variance the calibration
  measured for terrain i's yaw rate (``twist_covariance_diagonal[5]``), plus its drive-long
  yaw-rate scale error at the rate (``twist_scale_error[1]`` × ω_i: a difference between two
  terrains that a calibration's own held-out scale error explains is no evidence), plus the
  gyro's (``imu_yaw_rate_variance``), in Huber's form beyond 3 σ (a glitch or a model outside
  its validity counts as one 3-σ miss per step, not quadratically).
* **Correlated errors.** A model's error is correlated over ``twist_error_correlation_s`` τ
  (the calibration measures it), so 100 steps per second are not 100 independent samples:
  each step's log-likelihood ratio is weighted by dt / (2 τ_a), the share of one independent
  sample it holds (the same 2 τ σ² the covariance uses for the error's density). The τ is the
  *active* terrain's, for every rival: the threshold below bounds the false switches while
  the active terrain is the right one, and then the ratio's noise is the active model's error
  (a rival's residual is that error plus the two models' deterministic difference), correlated
  over τ_a. A rival's own τ decides how fast a true change shows, not how often a false one
  does, so it does not slow the evidence: a crossing onto a ground whose model has slow
  errors is found at its first turn, not seconds into it. The weight and the threshold use
  the same τ.
* **Same predictions are no evidence.** A calibration knows its terrain's yaw rate only to
  within its drive-long scale error s (``twist_scale_error[1]``, the held-out folds' spread).
  Under "terrain i" the true rate is ω_i (1 + ε_i) with ε_i ~ N(0, s_i²), one ε for the
  whole drive. Where two terrains' predictions differ by less than
  :data:`SAME_PREDICTION_Z` × √((s_a ω_a)² + (s_j ω_j)²), the two calibrations predict the
  same rate at the 95 % level (the level at which the calibration sizes its noise), and
  the step adds nothing to j's evidence against a. Summing such steps would count one
  unknown, fully correlated scale error once per 2 τ, and would reward whichever file
  claims the smaller noise: two calibrations of one ground would switch on the first long
  drive. Two grounds still show their difference at every change of the driving, where the
  models part by far more than their scale errors.
* **The gyro's bias** (what the standstill estimate has not removed) is common to all
  terrains but would shift each ratio by (ω_a − ω_j) b / σ². Each terrain's residual is
  taken about its own running mean over ``imu_bias_time_constant_s`` (the time over which the
  node takes the bias as constant): under the hypothesis "terrain i" that mean is the bias's
  estimate, and the step's innovation e_i = r_i − mean_i is what the likelihood scores (a
  prediction-error decomposition). A constant bias then leaves the evidence unchanged once
  the means have settled; a terrain that is wrong shows as innovations at every change of
  the driving, before its mean can absorb them.
* **Significance.** CUSUM's false-alarm run length is at least e^h independent samples
  (Lorden 1971): h = ln(:data:`FALSE_SWITCH_HOURS` h / (2 τ_a)), one false switch per 10 hours
  of driving between terrains the models cannot tell apart (9.8 for τ = 1 s).
* **Hysteresis and dwell.** After a switch every CUSUM restarts from 0 (the new terrain must
  be beaten by a full h again) and no switch comes within :data:`DWELL_S` of the last one.
* Steps without a fresh good gyro reading add nothing: without the gyro the choice holds.

**From a reference** (a pose: GNSS/INS, lidar localisation; offline the truth before
``--outage``), the evidence is each terrain's motion over windows: between two reference poses
W apart, the reference's displacement in the frame of its first pose (dx, dy) and its heading
change dθ, against each terrain's own open-loop model over the same interval
(:meth:`AutoTerrain.observe_reference`; the models' poses are kept at the stepper's step
boundaries by :meth:`AutoTerrain.mark`, and read at the reference's time less its lag).

* **Window.** W = 2 τ_a, the active terrain's calibrated error correlation time twice: the
  span the gyro's path counts as one independent sample (its weight dt / 2 τ_a). Windows do
  not overlap, so each is one independent sample of weight 1, in the threshold's units (h
  counts samples of 2 τ_a), and the same CUSUM, threshold, dwell and restart act on both
  evidences. A window closes early, at the first reference pose where the CUSUM with the
  window so far passes the threshold + ln 2: watching a window's running evidence at every
  pose may cross a level at most about twice as often as its end value does (the reflection
  principle), and ln 2 keeps the false-switch bound; a change of ground is then found within
  the window it happens in, not at its end. A gap in the reference longer than
  ``reference_timeout_s`` starts a new window (none spans an outage).
* **Variance.** Terrain i's twist error, exponentially correlated over τ_i with the calibrated
  variance σ², integrates over W to 2 σ² τ_i (W − τ_i (1 − e^(−W/τ_i))) (≈ 2 τ σ² W for
  W ≫ τ) for v_x → dx, v_y → dy and ω → dθ; the heading error's share of dy (a heading error
  growing over the window, along the path L) adds L² var(dθ) / 3 to dy, with the covariance
  L var(dθ) / 2 between dy and dθ. Its drive-long scale errors add, each fully correlated
  over the components, s_v (dx, dy, 0) (the speed's) and s_ω (0, dx dθ / 2, dθ) (the yaw
  rate's, which turns the path by a heading error growing over the window). The reference's
  own noise (``reference_position_variance``, ``reference_yaw_variance``, at both ends) adds
  2 σ_p² to dx and dy, 2 σ_ψ² to dθ, and its start heading's error turns the displacement:
  |d|² σ_ψ² on dy.
* **Same predictions are no evidence**, per component as for the gyro: a component counts for
  rival j only where j's and the active terrain's predictions differ by more than
  :data:`SAME_PREDICTION_Z` × their combined scale errors; the likelihood is the Gaussian of the
  components that count (Huber's form beyond 3 σ on the Mahalanobis distance).
* **With the gyro as well**, the gyro scores the yaw rate, whose integral the heading change
  and most of dy are: the window then scores dx alone (the along-track slip, which the gyro
  cannot see), so that nothing is counted twice.
* **An unusable reference** (:meth:`reference_verdict`, from the adaptation's own checks: a lag
  beyond what it measures, a path in other units; or not checked yet) gives no evidence, and
  the diagnostics say why. A lag within what the checks measure is removed.
* **During a reference outage** without a gyro nothing adds evidence: the choice holds.

A switch is a request to the :class:`~.terrains.TerrainSelector`, applied at the stepper's
next step boundary: the published pose never jumps.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional, Sequence

import numpy as np

from .models import DynamicsModel
from .parameters import NodeSettings, Parameters
from .terrains import Switch, TerrainLibrary, TerrainSelector

#: one false switch per this many hours of driving, between indistinguishable terrains
FALSE_SWITCH_HOURS = 10.0
#: no switch within this many seconds of the last one
DWELL_S = 5.0
#: residuals beyond this many σ count linearly (Huber)
HUBER_K = 3.0
#: two terrains' yaw rates within this many σ of their combined scale errors are the same
#: prediction (two-sided 95 %, the coverage `calibrate` sizes the twist noise for)
SAME_PREDICTION_Z = 1.96
#: the models' poses are kept this long [s] to be read at a lagging reference's time (more
#: than the largest lag the adaptation's checks measure and remove)
POSE_HISTORY_S = 5.0
#: the models' poses kept at most (bounds the memory whatever the marking rate)
MAX_POSE_MARKS = 5000
_NS = 1_000_000_000


def _huber(z: float) -> float:
    a = abs(z)
    return 0.5 * z * z if a <= HUBER_K else HUBER_K * a - 0.5 * HUBER_K * HUBER_K


def _increment(p0: Sequence[float], p1: Sequence[float]) -> list[float]:
    """(dx, dy, dθ) from pose p0 to pose p1 (x, y, θ), the displacement in p0's frame."""
    c, s = math.cos(p0[2]), math.sin(p0[2])
    ex, ey = float(p1[0] - p0[0]), float(p1[1] - p0[1])
    return [c * ex + s * ey, -s * ex + c * ey, float(p1[2] - p0[2])]


def integrated_noise(var: float, tau_s: float, window_s: float) -> float:
    """The variance of the integral over ``window_s`` of an error of variance ``var``
    exponentially correlated over ``tau_s``: 2 var τ (W − τ (1 − e^(−W/τ))), ≈ 2 τ var W for
    W ≫ τ."""
    return 2.0 * var * tau_s * (window_s - tau_s * (1.0 - math.exp(-window_s / tau_s)))


def _gauss_ll(r: list[float], cov: list[list[float]], use: list[int]) -> float:
    """The log-likelihood of residual ``r`` under N(0, cov), on the components ``use``, in
    Huber's form beyond :data:`HUBER_K` σ of the Mahalanobis distance (a Cholesky
    factorisation in plain floats: at most 3 × 3, at every reference pose)."""
    m = len(use)
    low = [[0.0] * m for _ in range(m)]
    logdet = 0.0
    for i in range(m):
        for j in range(i + 1):
            v = cov[use[i]][use[j]] - sum(low[i][k] * low[j][k] for k in range(j))
            if i == j:
                if not v > 0.0:
                    return -math.inf
                low[i][i] = math.sqrt(v)
                logdet += 2.0 * math.log(low[i][i])
            else:
                low[i][j] = v / low[j][j]
    q = 0.0
    z = [0.0] * m
    for i in range(m):                      # forward substitution: z = L⁻¹ r
        z[i] = (r[use[i]] - sum(low[i][k] * z[k] for k in range(i))) / low[i][i]
        q += z[i] * z[i]
    return -_huber(math.sqrt(q)) - 0.5 * logdet


class AutoTerrain:
    """Evidence for every terrain of a library against the active one, from the gyro and
    from a reference's motion over windows."""

    def __init__(self, library: TerrainLibrary, base: Parameters, cfg: NodeSettings,
                 selector: TerrainSelector) -> None:
        """``base``/``cfg``: the node's own values (each terrain's model and noise derive
        from them)."""
        self.library = library
        self.selector = selector
        self.names = library.names
        self.dt_s = 1.0 / cfg.rate_hz
        self._models = [DynamicsModel(e.parameters(base), cfg.rate_hz) for e in library.entries]
        settings = [e.settings(cfg) for e in library.entries]
        self._var = [s.twist_covariance_diagonal[5] + cfg.imu_yaw_rate_variance
                     for s in settings]
        self._scale_var = [s.twist_scale_error[1] ** 2 for s in settings]
        self._tau_s = [s.twist_error_correlation_s for s in settings]
        self._alpha = min(1.0, self.dt_s / cfg.imu_bias_time_constant_s)
        self._mean = [0.0] * len(self.names)        # each terrain's running mean residual
        #: CUSUM of each terrain against the active one
        self.evidence = [0.0] * len(self.names)
        self._t_s = 0.0                  # driving time (steps with fresh inputs) [s]
        self._last_switch_s = -math.inf
        # the reference's motion over windows
        self._twist_var = [(s.twist_covariance_diagonal[0], s.twist_covariance_diagonal[1],
                            s.twist_covariance_diagonal[5]) for s in settings]
        self._scale = [tuple(s.twist_scale_error) for s in settings]
        self._ref_pos_var = cfg.reference_position_variance
        self._ref_yaw_var = cfg.reference_yaw_variance
        self._ref_timeout_ns = int(round(cfg.reference_timeout_s * _NS))
        self._marks: deque = deque(maxlen=MAX_POSE_MARKS)    # (t_ns, (n, 3) model poses)
        self._window: Optional[tuple[int, tuple[float, float, float], np.ndarray, int]] = None
        self._last_ref_ns: Optional[int] = None
        self._gyro_steps = 0             # steps with a fresh gyro reading, in all
        #: why the reference gives no evidence now (None: it is usable), and its lag [s]
        self.reference_fault: Optional[str] = "no reference checked yet"
        self.reference_lag_s = 0.0
        #: reference windows scored
        self.reference_windows = 0

    def threshold(self, active: int) -> float:
        """The CUSUM threshold h against terrain ``active``."""
        return math.log(FALSE_SWITCH_HOURS * 3600.0 / (2.0 * float(self._tau_s[active])))

    def observe(self, u_l: np.ndarray, u_r: np.ndarray, w: Optional[list[float]],
                ok: Optional[list[bool]]) -> None:
        """Step every terrain's model over fresh steps (u_l, u_r) [m/s] with the gyro's rates
        ``w`` [rad/s] (bias-corrected), ``ok`` where fresh; may request a switch."""
        if u_l.size == 1:                  # the node's timer: one step per call
            for m in self._models:
                m.run_trusted(u_l, u_r)
            rates = [[m.twist[2]] for m in self._models]
        else:
            rates = [list(m.run(u_l, u_r)[:, 5]) for m in self._models]
        self._t_s += self.dt_s * u_l.size
        if w is None or ok is None:
            return
        a = self.names.index(self.selector.active)
        n = len(self._models)
        var, scale_var, mean, ev = self._var, self._scale_var, self._mean, self.evidence
        # the false-switch bound is under the active terrain: its error's correlation time
        weight = self.dt_s / (2.0 * self._tau_s[a])
        z2 = SAME_PREDICTION_Z * SAME_PREDICTION_Z
        alpha = self._alpha
        used = 0
        for k, fresh in enumerate(ok):
            if not fresh:
                continue
            used += 1
            ll = [0.0] * n
            for i in range(n):
                # each terrain's residual about its own running mean (its view of the bias)
                e = w[k] - rates[i][k] - mean[i]
                mean[i] += alpha * e
                # the twist noise and the drive-long yaw-rate scale error at this rate
                v = var[i] + scale_var[i] * rates[i][k] * rates[i][k]
                ll[i] = -_huber(e / math.sqrt(v)) - 0.5 * math.log(v)
            # Page's CUSUM of each terrain's log-likelihood ratio to the active one's
            wa = rates[a][k]
            for i in range(n):
                d = rates[i][k] - wa
                if d * d <= z2 * (scale_var[i] * rates[i][k] ** 2 + scale_var[a] * wa * wa):
                    continue        # the same prediction within the calibrations' scale errors
                ev[i] = max(0.0, ev[i] + weight * (ll[i] - ll[a]))
        if not used:
            return
        self._gyro_steps += used
        self._decide(a)

    def _decide(self, a: int) -> None:
        """Request a switch to the terrain whose evidence against the active ``a`` passed the
        threshold, outside the dwell time."""
        ev = self.evidence
        ev[a] = 0.0
        best = max(range(len(ev)), key=ev.__getitem__)
        if best != a and ev[best] >= self.threshold(a) and \
                self._t_s - self._last_switch_s >= DWELL_S and self.selector.pending is None:
            self.selector.request(self.names[best], "auto")

    # -- the reference ------------------------------------------------------------------------
    def window_s(self, active: int) -> float:
        """The reference's window against terrain ``active`` [s]: 2 τ_a."""
        return 2.0 * float(self._tau_s[active])

    def mark(self, t_ns: int) -> None:
        """The models' poses at the stepper's step boundary ``t_ns`` (call after each
        advance), for the reference's windows."""
        t_ns = int(t_ns)
        marks = self._marks
        if marks and t_ns <= marks[-1][0]:
            if t_ns < marks[-1][0]:
                marks.clear()              # the clock went back: the old poses mean nothing
            else:
                return
        marks.append((t_ns, np.array([m.pose for m in self._models])))
        while len(marks) > 2 and marks[1][0] < t_ns - POSE_HISTORY_S * _NS:
            marks.popleft()

    def _poses_at(self, t_ns: int) -> Optional[np.ndarray]:
        """The models' poses at ``t_ns``, linear between marks (the nearest outside them)."""
        marks = self._marks
        if not marks:
            return None
        if t_ns >= marks[-1][0]:
            return marks[-1][1]
        for k in range(len(marks) - 1, 0, -1):
            t0, p0 = marks[k - 1]
            if t0 <= t_ns:
                t1, p1 = marks[k]
                f = (t_ns - t0) / (t1 - t0)
                return p0 + f * (p1 - p0)
        return marks[0][1]

    def reference_verdict(self, fault: Optional[str], lag_s: float = 0.0) -> None:
        """The reference checks' verdict: ``fault`` why it cannot be used (no evidence from
        it then), or None and its lag [s], removed from its times."""
        self.reference_fault = fault
        self.reference_lag_s = float(lag_s) if fault is None else 0.0
        if fault is not None:
            self._window = None

    def observe_reference(self, t_ns: int, x_m: float, y_m: float, yaw_rad: float) -> None:
        """A reference pose at ``t_ns`` (the stepper's clock; call after :meth:`mark` of the
        steps up to it): closes a window when 2 τ_a have passed since the last; may request a
        switch."""
        t_ns = int(t_ns)
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(yaw_rad)):
            return
        last, self._last_ref_ns = self._last_ref_ns, t_ns
        if last is not None and t_ns <= last:
            self._last_ref_ns = last                 # out of order: ignored
            return
        if self.reference_fault is not None:
            return
        pose = (float(x_m), float(y_m), float(yaw_rad))
        when = t_ns - int(round(self.reference_lag_s * _NS))
        start = self._window
        if start is None or last is None or t_ns - last > self._ref_timeout_ns:
            poses = self._poses_at(when)
            self._window = None if poses is None else (t_ns, pose, poses, self._gyro_steps)
            return
        a = self.names.index(self.selector.active)
        span_s = (t_ns - start[0]) / _NS
        early = span_s < self.window_s(a)
        poses = self._poses_at(when)
        if poses is None:
            return
        llr = self._window_llr(a, span_s, start[1], pose, start[2], poses,
                               gyro=self._gyro_steps > start[3])
        ev = self.evidence
        if early:
            # a window closes early where the evidence with it passes the threshold, which
            # watching it at every sample may do twice as often as at its end: + ln 2
            h = self.threshold(a) + math.log(2.0)
            if not any(v is not None and ev[j] + v >= h for j, v in enumerate(llr)) or \
                    self._t_s - self._last_switch_s < DWELL_S:
                return
        self._window = (t_ns, pose, poses, self._gyro_steps)
        for j, v in enumerate(llr):
            if v is not None:
                ev[j] = max(0.0, ev[j] + v)           # one independent sample: weight 1
        self.reference_windows += 1
        self._decide(a)

    def _window_llr(self, a: int, span_s: float, ref0: tuple[float, float, float],
                    ref1: tuple[float, float, float], poses0: np.ndarray,
                    poses1: np.ndarray, gyro: bool) -> list[Optional[float]]:
        """Each rival's log-likelihood ratio to the active terrain ``a`` over one window
        (None: no evidence, the same prediction); the active terrain's is None."""
        n = len(self._models)
        pred = [_increment(poses0[i], poses1[i]) for i in range(n)]
        ref = _increment(ref0, ref1)
        # the reference's heading change, unwrapped near the active model's
        ref[2] = pred[a][2] + math.remainder(ref[2] - pred[a][2], 2.0 * math.pi)
        pv, yv = self._ref_pos_var, self._ref_yaw_var
        covs, scale = [], []
        for i in range(n):
            dx, dy, dth = pred[i]
            tau = float(self._tau_s[i])
            vx, vy, vw = (integrated_noise(v, tau, span_s) for v in self._twist_var[i])
            s_v, s_w = self._scale[i]
            # the drive-long scale errors, each fully correlated over the components: the
            # speed's scales the displacement, the yaw rate's the heading change and, through
            # the heading it turns along the path, dy
            g_v = (s_v * dx, s_v * dy, 0.0)
            g_w = (0.0, s_w * 0.5 * dx * dth, s_w * dth)
            base = ((vx + 2.0 * pv, 0.0, 0.0),
                    (0.0, vy + dx * dx * vw / 3.0 + 2.0 * pv + (dx * dx + dy * dy) * yv,
                     0.5 * dx * vw),
                    (0.0, 0.5 * dx * vw, vw + 2.0 * yv))
            covs.append([[base[r][c] + g_v[r] * g_v[c] + g_w[r] * g_w[c] for c in range(3)]
                         for r in range(3)])
            scale.append([g_v[c] * g_v[c] + g_w[c] * g_w[c] for c in range(3)])
        z2 = SAME_PREDICTION_Z * SAME_PREDICTION_Z
        out: list[Optional[float]] = [None] * n
        res = [[ref[c] - pred[i][c] for c in range(3)] for i in range(n)]
        for j in range(n):
            if j == a:
                continue
            use = [c for c in ((0,) if gyro else (0, 1, 2))    # with the gyro: dx alone
                   if (pred[j][c] - pred[a][c]) ** 2 > z2 * (scale[j][c] + scale[a][c])]
            if not use:
                continue                 # the same prediction within the scale errors
            out[j] = _gauss_ll(res[j], covs[j], use) - _gauss_ll(res[a], covs[a], use)
        return out

    def switched(self, switch: Switch) -> None:
        """A switch happened (by any path): every CUSUM starts again, the dwell time runs."""
        self.evidence[:] = [0.0] * len(self.evidence)
        self._last_switch_s = self._t_s

    def diagnostics(self) -> dict[str, str]:
        """Each terrain's evidence against the active one, and the threshold."""
        a = self.names.index(self.selector.active)
        out = {f"terrain_evidence_{n}": f"{e:.2f}" for n, e in zip(self.names, self.evidence)}
        out["terrain_evidence_threshold"] = f"{self.threshold(a):.2f}"
        out.update({f"terrain_mean_residual_{n}_radps": f"{m:.4f}"
                    for n, m in zip(self.names, self._mean)})
        out["terrain_reference"] = self.reference_state()
        out["terrain_reference_window_s"] = f"{self.window_s(a):.2f}"
        out["terrain_reference_windows"] = str(self.reference_windows)
        return out

    def reference_state(self) -> str:
        """What the reference gives the choice, for the diagnostics."""
        if self.reference_fault is not None:
            return f"no evidence: {self.reference_fault}"
        return f"usable (lag {self.reference_lag_s:.3f} s removed)"

"""The terrain chosen by the odometry itself (``terrain_select: auto``), from the gyro.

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

A switch is a request to the :class:`~.terrains.TerrainSelector`, applied at the stepper's
next step boundary: the published pose never jumps.
"""
from __future__ import annotations

import math
from typing import Optional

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


def _huber(z: float) -> float:
    a = abs(z)
    return 0.5 * z * z if a <= HUBER_K else HUBER_K * a - 0.5 * HUBER_K * HUBER_K


class AutoTerrain:
    """Evidence for every terrain of a library against the active one, from the gyro."""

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
        self._t_s = 0.0                  # gyro-observed driving time [s]
        self._last_switch_s = -math.inf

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
        ev[a] = 0.0
        self._t_s += self.dt_s * used
        best = max(range(n), key=ev.__getitem__)
        if best != a and self.evidence[best] >= self.threshold(a) and \
                self._t_s - self._last_switch_s >= DWELL_S and self.selector.pending is None:
            self.selector.request(self.names[best], "auto")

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
        return out

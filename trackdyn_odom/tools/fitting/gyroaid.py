"""Offline twin of gyro-aided odometry (:mod:`trackdyn_odom.model.gyro`) for replay/evaluate.

For a prepared run (:class:`.calibration.Run`) of a bag with a gyro:

* the gyro goes through the node's own :class:`GyroInput` (one code path): readings it refuses
  (not finite, beyond ``imu_max_rate_radps``, a jump) are dropped, the rest bias-corrected
  causally (:class:`GyroBias` fed with the track speeds held at each reading's time) and
  scaled by ``imu_yaw_scale``;
* each step's yaw rate is the mean of the held corrected gyro over the step, as the stepper
  takes it; a step without a reading within ``imu_timeout_s`` of its end (before the first
  reading, after the gyro stopped, across a gap) has none (NaN) and, as in the node, falls
  back to the model's own yaw rate;
* ``kinematic_imu``: the calibrated kinematic model's body velocity along the gyro's heading —
  what robot_localization makes of diff_drive_controller's twist and an IMU;
  ``dynamics_imu``: the calibrated dynamics model with its yaw-rate state pulled towards the
  gyro (observer) and its body velocity along the gyro's heading.

:func:`fit_gyro_scale` fits ``imu_yaw_scale`` on train runs: the least-squares ratio of the
truth's heading change to the gyro's over 20 s windows (what the scale is for: the heading).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from ...model.gyro import GyroInput, fused_rows, observer_gain, run_observed, step_means
from ...model.models import DynamicsModel, KinematicModel
from ...model.parameters import NodeSettings, Parameters
from ..io.bagio import NS, BagData
from .calibration import Run, prepare, run_rows

__all__ = ["IMU_MODELS", "SCALE_BOUNDS", "checked_gyro", "corrected_gyro", "fit_gyro_scale",
           "fused_run_rows", "gyro_input", "gyro_per_row", "gyro_scale_of", "imu_rows",
           "observed_rows"]

#: the rows a bag with a gyro adds, and the calibrated model each one takes its velocity from
IMU_MODELS = {"dynamics_imu": "dynamics", "kinematic_imu": "kinematic"}
SCALE_BOUNDS = (0.8, 1.25)
SCALE_WINDOW_S = 20.0


def gyro_input(settings: NodeSettings, scale: float = 1.0) -> GyroInput:
    """The node's gyro input (refusal rules and bias estimate) for ``settings``, as
    :class:`~trackdyn_odom.model.stepping.FixedRateStepper` builds it."""
    return GyroInput.from_settings(settings, scale)


def checked_gyro(data: BagData, settings: NodeSettings, scale: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray, GyroInput]:
    """The bag's gyro through the node's :class:`GyroInput` (fed in time order with the track
    speeds held at each reading): the taken readings' times [ns] (m,) and bias-corrected,
    scaled yaw rates [rad/s] (m,), and the input itself (its ``refused`` counts by reason,
    its final bias)."""
    g = data.gyro
    if g is None:
        raise ValueError("the bag has no gyro")
    gi = gyro_input(settings, scale)
    timeout_ns = int(round(settings.input_timeout_s * NS))
    # the node's rule (FixedRateStepper.add_gyro): no bias learned against stale speeds
    ul = data.left.held(g.t_ns, timeout_ns)
    ur = data.right.held(g.t_ns, timeout_ns)
    t_out = np.empty(g.t_ns.size, dtype=np.int64)
    out = np.empty(g.t_ns.size)
    n = 0
    for k in range(g.t_ns.size):
        w = float(g.u_mps[k])
        if gi.add(int(g.t_ns[k]), w, float(ul[k]), float(ur[k])):
            continue                       # refused, as the node refuses it
        last = gi.last_ns
        assert last is not None
        t_out[n], out[n] = last, gi.corrected(w)
        n += 1
    return t_out[:n], out[:n], gi


def corrected_gyro(data: BagData, settings: NodeSettings, scale: float = 1.0
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """(times [ns] and bias-corrected, scaled yaw rates [rad/s] of the readings the node takes,
    the final bias [rad/s]): :func:`checked_gyro`."""
    t_ns, w, gi = checked_gyro(data, settings, scale)
    return t_ns, w, gi.bias.bias_radps


def gyro_per_row(run: Run, t_ns: np.ndarray, w_radps: np.ndarray, rate_hz: float,
                 timeout_s: Optional[float] = None) -> np.ndarray:
    """The corrected gyro over each row's step (k,): the held signal's mean, as the node's
    stepper takes it (:func:`~trackdyn_odom.model.gyro.step_means`); NaN where the step has
    no reading within ``timeout_s`` (default: the node's ``imu_timeout_s``) of its end: the
    node falls back to the model's own yaw rate there (see :func:`imu_rows`)."""
    timeout = NodeSettings().imu_timeout_s if timeout_s is None else timeout_s
    dt_ns = int(round(NS / rate_hz))
    means, fresh = step_means(t_ns, w_radps, run.t_start_ns + run.starts[:-1] * dt_ns, dt_ns,
                              int(timeout * NS))
    return np.where(fresh, means, np.nan)


def imu_rows(params: Parameters, run: Run, w_rows: np.ndarray, kernel: str, rate_hz: float,
             observer_time_s: float) -> np.ndarray:
    """A model's rows (k, 6) with the gyro's heading (see the module docstring); a row whose
    gyro is NaN (no fresh reading) takes the model's own yaw rate, as the node's stepper."""
    model = DynamicsModel(params, rate_hz) if kernel == "dynamics" else \
        KinematicModel(params, rate_hz)
    rows = np.empty((run.ul.size, 6))
    observed_rows(model, run, 0, run.ul.size, rows, w_rows, rate_hz, observer_time_s)
    return fused_run_rows(rows, run, w_rows, rate_hz)


def fused_run_rows(rows: np.ndarray, run: Run, w_rows: np.ndarray, rate_hz: float
                   ) -> np.ndarray:
    """A model's rows (k, 6) over the run with the gyro's heading
    (:func:`~trackdyn_odom.model.gyro.fused_rows`): pose held at the stale rows, the model's
    own yaw rate where the gyro has no fresh reading (NaN), as the node's stepper does."""
    moving = np.ones(run.ul.size, dtype=bool)
    moving[run.stale_steps] = False
    rate = np.where(np.isnan(w_rows), rows[:, 5], w_rows)
    return fused_rows(rows, rate, 1.0 / rate_hz, moving=moving)


def observed_rows(model: DynamicsModel | KinematicModel, run: Run, a: int, b: int,
                  out: np.ndarray, w_rows: np.ndarray, rate_hz: float,
                  observer_time_s: float = 0.05) -> None:
    """Step ``model`` over the run's rows ``a:b`` into ``out[a:b]`` as
    :func:`.calibration.run_rows` does (stopping at stale rows), the dynamics model with its
    yaw rate pulled to the gyro (``w_rows``; not where it is NaN: no fresh reading); ``out``
    keeps the model's own rows (fuse them with the gyro's heading afterwards,
    :func:`~trackdyn_odom.model.gyro.fused_rows`)."""
    if not isinstance(model, DynamicsModel):
        run_rows(model, run, a, b, out)
        return
    dyn = model
    fresh = ~np.isnan(w_rows)
    gains = np.where(fresh, observer_gain(1.0 / rate_hz, observer_time_s), 0.0)
    w = np.where(fresh, w_rows, 0.0)
    run_rows(dyn, run, a, b, out, lambda i, j: run_observed(dyn, run.ul[i:j], run.ur[i:j],
                                                            w[i:j], gains[i:j]))


def fit_gyro_scale(runs: Sequence[Run], w_rows: Sequence[np.ndarray], rate_hz: float
                   ) -> float:
    """``imu_yaw_scale`` from train runs and their gyro per row at scale 1: the ratio of the
    truth's heading change to the gyro's over consecutive 20 s windows, least squares, within
    :data:`SCALE_BOUNDS` (1 where the runs do not turn); a window with a step without a fresh
    reading (NaN) says nothing of the scale and is left out."""
    dt_s = 1.0 / rate_hz
    num = den = 0.0
    for run, w in zip(runs, w_rows):
        moving = np.ones(run.ul.size, dtype=bool)
        moving[run.stale_steps] = False
        missing = np.cumsum(np.isnan(w) & moving)[run.idx]
        heading = np.cumsum(np.where(moving & ~np.isnan(w), w, 0.0) * dt_s)[run.idx]
        yaw = run.yaw
        i = 0
        while i < run.t_s.size:
            j = int(np.searchsorted(run.t_s, run.t_s[i] + SCALE_WINDOW_S))
            if j >= run.t_s.size:
                break
            a, b = yaw[j] - yaw[i], heading[j] - heading[i]
            if missing[j] == missing[i]:
                num += a * b
                den += b * b
            i = j
    if den < (0.5 * math.pi) ** 2:
        return 1.0
    return float(min(SCALE_BOUNDS[1], max(SCALE_BOUNDS[0], num / den)))


def gyro_scale_of(datas: Sequence[BagData], rate_hz: float = 100.0, settle_s: float = 5.0,
                  settings: Optional[NodeSettings] = None) -> float:
    """``imu_yaw_scale`` fitted on train bags (:func:`fit_gyro_scale`); 1 unless every one
    has a gyro."""
    if not datas or any(d.gyro is None for d in datas):
        return 1.0
    cfg = settings if settings is not None else NodeSettings()
    runs, ws = [], []
    for d in datas:
        run = prepare(d, rate_hz, settle_s, cfg)
        t_ns, w, _ = corrected_gyro(d, cfg)
        runs.append(run)
        ws.append(gyro_per_row(run, t_ns, w, rate_hz, cfg.imu_timeout_s))
    return round(fit_gyro_scale(runs, ws, rate_hz), 5)

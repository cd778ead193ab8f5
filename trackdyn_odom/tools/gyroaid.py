"""Offline twin of gyro-aided odometry (:mod:`trackdyn_odom.model.gyro`) for replay/evaluate.

For a prepared run (:class:`.calibration.Run`) of a bag with a gyro:

* the gyro is bias-corrected as the node does it, causally: :class:`GyroBias` fed with every
  gyro sample and the track speeds held at its time; then scaled by ``imu_yaw_scale``;
* each step's yaw rate is the mean of the held corrected gyro over the step, as the stepper
  takes it;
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

from ..model.gyro import GyroBias, fused_rows, observer_gain, run_observed, step_means
from ..model.models import DynamicsModel, KinematicModel
from ..model.parameters import NodeSettings, Parameters
from .bagio import NS, BagData
from .calibration import Run, prepare, run_rows

__all__ = ["IMU_MODELS", "SCALE_BOUNDS", "corrected_gyro", "fit_gyro_scale", "gyro_per_row",
           "gyro_scale_of", "imu_rows", "observed_rows"]

#: the rows a bag with a gyro adds, and the calibrated model each one takes its velocity from
IMU_MODELS = {"dynamics_imu": "dynamics", "kinematic_imu": "kinematic"}
SCALE_BOUNDS = (0.8, 1.25)
SCALE_WINDOW_S = 20.0


def _held(t_ns: np.ndarray, u: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    i = np.searchsorted(t_ns, at_ns, side="right") - 1
    return np.where(i >= 0, u[np.clip(i, 0, u.size - 1)], 0.0)


def corrected_gyro(data: BagData, settings: NodeSettings, scale: float = 1.0
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """(gyro times [ns], bias-corrected and scaled yaw rates [rad/s], the final bias [rad/s])
    with the node's causal bias estimate."""
    g = data.gyro
    if g is None:
        raise ValueError("the bag has no gyro")
    bias = GyroBias(settings.imu_still_speed_mps, settings.imu_quiet_radps,
                    time_constant_s=settings.imu_bias_time_constant_s)
    ul = _held(data.left.t_ns, data.left.u_mps, g.t_ns)
    ur = _held(data.right.t_ns, data.right.u_mps, g.t_ns)
    out = np.empty(g.t_ns.size)
    for k in range(g.t_ns.size):
        bias.update(int(g.t_ns[k]), float(g.u_mps[k]), float(ul[k]), float(ur[k]))
        out[k] = (g.u_mps[k] - bias.bias_radps) * scale
    return g.t_ns, out, bias.bias_radps


def gyro_per_row(run: Run, t_ns: np.ndarray, w_radps: np.ndarray, rate_hz: float) -> np.ndarray:
    """The corrected gyro over each row's step (k,): the held signal's mean, as the node's
    stepper takes it (:func:`~trackdyn_odom.model.gyro.step_means`)."""
    dt_ns = int(round(NS / rate_hz))
    means, _ = step_means(t_ns, w_radps, run.t_start_ns + run.starts[:-1] * dt_ns, dt_ns,
                          2 ** 62)
    return means


def imu_rows(params: Parameters, run: Run, w_rows: np.ndarray, kernel: str, rate_hz: float,
             observer_time_s: float) -> np.ndarray:
    """A model's rows (k, 6) with the gyro's heading (see the module docstring)."""
    model = DynamicsModel(params, rate_hz) if kernel == "dynamics" else \
        KinematicModel(params, rate_hz)
    rows = np.empty((run.ul.size, 6))
    observed_rows(model, run, 0, run.ul.size, rows, w_rows, rate_hz, observer_time_s)
    moving = np.ones(run.ul.size, dtype=bool)
    moving[run.stale_steps] = False
    return fused_rows(rows, w_rows, 1.0 / rate_hz, moving=moving)


def observed_rows(model: DynamicsModel | KinematicModel, run: Run, a: int, b: int,
                  out: np.ndarray, w_rows: np.ndarray, rate_hz: float,
                  observer_time_s: float = 0.05) -> None:
    """Step ``model`` over the run's rows ``a:b`` into ``out[a:b]`` as
    :func:`.calibration.run_rows` does (stopping at stale rows), the dynamics model with its
    yaw rate pulled to the gyro (``w_rows``); ``out`` keeps the model's own rows (fuse them
    with the gyro's heading afterwards, :func:`~trackdyn_odom.model.gyro.fused_rows`)."""
    if not isinstance(model, DynamicsModel):
        run_rows(model, run, a, b, out)
        return
    dyn = model
    gain = observer_gain(1.0 / rate_hz, observer_time_s)
    run_rows(dyn, run, a, b, out, lambda i, j: run_observed(dyn, run.ul[i:j], run.ur[i:j],
                                                            w_rows[i:j], gain))


def fit_gyro_scale(runs: Sequence[Run], w_rows: Sequence[np.ndarray], rate_hz: float
                   ) -> float:
    """``imu_yaw_scale`` from train runs and their gyro per row at scale 1: the ratio of the
    truth's heading change to the gyro's over consecutive 20 s windows, least squares, within
    :data:`SCALE_BOUNDS` (1 where the runs do not turn)."""
    dt_s = 1.0 / rate_hz
    num = den = 0.0
    for run, w in zip(runs, w_rows):
        moving = np.ones(run.ul.size, dtype=bool)
        moving[run.stale_steps] = False
        heading = np.cumsum(np.where(moving, w, 0.0) * dt_s)[run.idx]
        yaw = run.yaw
        i = 0
        while i < run.t_s.size:
            j = int(np.searchsorted(run.t_s, run.t_s[i] + SCALE_WINDOW_S))
            if j >= run.t_s.size:
                break
            a, b = yaw[j] - yaw[i], heading[j] - heading[i]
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
        ws.append(gyro_per_row(run, t_ns, w, rate_hz))
    return round(fit_gyro_scale(runs, ws, rate_hz), 5)

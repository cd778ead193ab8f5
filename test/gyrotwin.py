"""The offline gyro rows (``evaluate``'s dynamics_imu / kinematic_imu) beside the node's
stepper (``replay``), step for step: what test_gyro and test_safeguards compare."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trackdyn_odom.model.parameters import NodeSettings, Parameters
from trackdyn_odom.tools.fitting.calibration import prepare
from trackdyn_odom.tools.fitting.gyroaid import corrected_gyro, gyro_per_row, imu_rows
from trackdyn_odom.tools.io.bagio import NS, BagData
from trackdyn_odom.tools.metrics.replay import ReplayResult, replay

RATE_HZ = 100.0


@dataclass
class GyroTwin:
    """``offline[kernel]``: the offline rows (k, 6) of the whole run; ``node[kernel]``: the
    stepper's rows at its samples ``ok``; ``at[ok]``: the offline row of each such sample."""

    offline: dict[str, np.ndarray]
    node: dict[str, np.ndarray]
    at: np.ndarray
    ok: np.ndarray
    live: ReplayResult


def gyro_twin(data: BagData, params: Parameters, cfg: NodeSettings,
              scale: float = 1.0) -> GyroTwin:
    run = prepare(data, RATE_HZ, 0.0, cfg, stale_samples=True)
    t_ns, w, _ = corrected_gyro(data, cfg, scale)
    w_rows = gyro_per_row(run, t_ns, w, RATE_HZ, cfg.imu_timeout_s)
    live = replay(data, params, RATE_HZ, 0.5, 30.0, cfg)
    k = (live.t_ns - run.t_start_ns) // (NS // int(RATE_HZ)) - 1
    ok = (k >= 0) & (k < run.ul.size)
    assert ok.sum() > 300
    offline = {kernel: imu_rows(params, run, w_rows, kernel, RATE_HZ, cfg.imu_observer_time_s)
               for kernel in ("kinematic", "dynamics")}
    node = {"kinematic": live.kinematic[ok], "dynamics": live.dynamics[ok]}
    return GyroTwin(offline, node, k, ok, live)

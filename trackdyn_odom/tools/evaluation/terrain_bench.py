"""What the automatic terrain choice costs the stepping, per terrain of the library.

The node's stepping at 100 Hz with one step per timer call (``publish_rate_hz`` = ``rate_hz``,
the default), from 50 Hz track speeds and a 100 Hz gyro, without and with ``terrain_select:
auto`` over libraries of 1 to 3 terrains (the shipped ``slick``/``grip`` files of the
peer_tracked vehicle; a third is ``grip`` under another name): CPU time of the same number of
steps, in percent of one core at 100 Hz. The ROS side (the Imu subscription) is the gyro's and
is measured by ``bench``'s ``node_gyro``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from ...model.parameters import NODE_KEYS, NodeSettings
from ...model.stepping import NS, FixedRateStepper
from ...model.terrain_auto import AutoTerrain
from ...model.terrains import TerrainLibrary, TerrainSelector
from ..io.paramfile import load
from ..io.resources import config_path
from ..io.terrainfile import read_terrain

RATE_HZ = 100.0
#: each configuration runs this many times; the least CPU time counts (others' load on a
#: shared machine only adds)
REPEATS = 3


def _cpu_s(stepper: FixedRateStepper, steps: int) -> float:
    """CPU seconds of ``steps`` timer calls of one step each, with inputs and the gyro."""
    dt = int(NS / RATE_HZ)
    t_ns = 0
    stepper.add_sample(0, 0, 0.8)
    stepper.add_sample(0, 1, 1.1)
    stepper.advance_to(dt)
    t0 = time.process_time()
    for k in range(steps):
        t_ns = (k + 2) * dt
        if k % 2 == 0:
            u = 0.8 + 0.3 * math.sin(k / 200.0)
            stepper.add_sample(t_ns, 0, u)
            stepper.add_sample(t_ns, 1, 1.1)
        stepper.add_gyro(t_ns, 0.4)
        stepper.advance_to(t_ns)
    return time.process_time() - t0


def terrain_cost(seconds: float = 20.0) -> dict[str, Any]:
    """Extra CPU of ``terrain_select: auto`` over ``seconds`` of driving at 100 Hz, per
    library size, and per extra terrain (percent of one core)."""
    base, _ = load(config_path("peer_tracked.yaml"), None, NODE_KEYS)
    slick = read_terrain(config_path("slick.yaml"), base)
    grip = read_terrain(config_path("grip.yaml"), base)
    entries = [slick, grip, dataclasses.replace(grip, name="grip_copy")]
    steps = max(100, int(seconds * RATE_HZ))
    cfg = NodeSettings(heading_source="imu")
    drive_s = steps / RATE_HZ
    plain = min(_cpu_s(FixedRateStepper(base, RATE_HZ, 0.5, cfg), steps)
                for _ in range(REPEATS))
    out: dict[str, Any] = {"seconds": drive_s,
                           "plain_cpu_percent_of_one_core": round(100 * plain / drive_s, 2)}
    per: dict[str, float] = {}
    for n in (1, 2, 3):
        lib = TerrainLibrary(entries[:n], base.vehicle)
        files = tuple(f"{e.name}.yaml" for e in entries[:n])
        run_cfg = dataclasses.replace(cfg, terrain_files=files, terrain_select="auto")
        best = math.inf
        for _ in range(REPEATS):
            st = FixedRateStepper(base, RATE_HZ, 0.5, run_cfg)
            st.observer = AutoTerrain(lib, base, run_cfg,
                                      TerrainSelector(lib, None, "auto")).observe
            best = min(best, _cpu_s(st, steps))
        per[str(n)] = round(100 * (best - plain) / drive_s, 2)
    out["auto_extra_cpu_percent_of_one_core"] = per
    out["per_terrain_cpu_percent_of_one_core"] = round(per["3"] / 3.0, 2)
    return out

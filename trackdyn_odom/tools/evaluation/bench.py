"""Benchmarks behind ``trackdyn-odom bench``: speed, start-up time and integrator accuracy.

Speeds are measured in the same run for both models, so their ratio is meaningful on a noisy
machine; absolute figures depend on the machine.
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..simulation import scenarios
from ...model.models import DynamicsModel, KinematicModel
from ...model.parameters import Parameters

#: longest random drive of ``bench --hours`` (one hour takes about 15 s here; inputs and rows
#: are held in memory, 64 bytes per 10 ms step)
MAX_HOURS = 10.0
#: longest node measurement of ``bench --node-seconds`` [s]
MAX_NODE_SECONDS = 3600.0

_START_PROBE = """
import time
t0 = time.perf_counter()
from trackdyn_odom.model.stepping import warm_up_kernels
warm_up_kernels()       # every kernel the node loads before its first cycle
print(time.perf_counter() - t0)
"""


def _timed_run(model, ul: np.ndarray, ur: np.ndarray, repeats: int = 3) -> float:
    """Best-of-``repeats`` steps/s of ``model.run`` over the inputs."""
    best = float("inf")
    for _ in range(repeats):
        model.reset()
        t0 = time.perf_counter()
        model.run(ul, ur)
        best = min(best, time.perf_counter() - t0)
    return ul.size / best


def speed(hours: float = 1.0, rate_hz: float = 100.0, seed: int = 1) -> dict[str, Any]:
    """Steps/s of both models over ``hours`` of random track-speed steps."""
    _, ul, ur = scenarios.random_steps(hours * 3600.0, rate_hz, seed=seed)
    params = Parameters()
    dyn, kin = DynamicsModel(params, rate_hz), KinematicModel(params, rate_hz)
    dyn.run(ul[:10], ur[:10])     # compile or load the kernels outside the timing
    kin.run(ul[:10], ur[:10])
    dyn_sps = _timed_run(dyn, ul, ur, repeats=2)
    counters = dyn.counters
    kin_sps = _timed_run(kin, ul, ur, repeats=3)
    return {
        "input": f"{hours:g} h of random steps of each track speed, uniform in +-5 m/s, "
                 f"held 0.5-3 s, at {rate_hz:g} Hz ({ul.size} steps)",
        "dynamics_steps_per_s": round(dyn_sps),
        "kinematic_steps_per_s": round(kin_sps),
        "kinematic_over_dynamics": round(kin_sps / dyn_sps, 1),
        "dynamics_realtime_factor": round(dyn_sps / rate_hz),
        "substeps_per_step": round(counters["substeps"] / ul.size, 3),
        "rejected_per_step": round(counters["rejected"] / ul.size, 4),
        "forced_substeps": counters["forced"],
    }


#: times the dynamics model of the package on sys.path over saved inputs; written against the
#: oldest API (models.DynamicsModel, parameters.Parameters) so that earlier checkouts run it too
_SPEED_PROBE = """
import json, sys, time
import numpy as np
from trackdyn_odom.model.models import DynamicsModel
from trackdyn_odom.model.parameters import Parameters
ul, ur = np.load(sys.argv[1]), np.load(sys.argv[2])
m = DynamicsModel(Parameters(), 100.0)
m.run(ul[:10], ur[:10])          # compile or load outside the timing
best = float("inf")
for _ in range(int(sys.argv[3])):
    m.reset()
    t0 = time.perf_counter()
    m.run(ul, ur)
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"steps_per_s": ul.size / best, "substeps": m.counters["substeps"]}))
"""


def speed_against(other: Path, hours: float = 0.25, rounds: int = 3,
                  rate_hz: float = 100.0) -> dict[str, Any]:
    """Dynamics steps/s of this package against the package in the source tree ``other`` (an
    earlier checkout), on the same random drive, each in a fresh process with its own empty
    numba cache, alternately ``rounds`` times (best of each): the same run, so the ratio holds
    on a noisy machine. ``other`` is put first on PYTHONPATH; the NUMBA_/GLIBC_ variables of
    this process pass to both alike."""
    other = Path(other).resolve()
    if not (other / "trackdyn_odom" / "model" / "models.py").is_file():
        raise ValueError(f"{other} holds no trackdyn_odom source tree")
    here = Path(__file__).resolve().parents[3]
    _, ul, ur = scenarios.random_steps(hours * 3600.0, rate_hz, seed=1)
    best = {"this": 0.0, "other": 0.0}
    substeps = {}
    with tempfile.TemporaryDirectory(prefix="trackdyn_bench_against_") as tmp:
        np.save(f"{tmp}/ul.npy", ul)
        np.save(f"{tmp}/ur.npy", ur)
        for _ in range(rounds):
            for label, tree in (("this", here), ("other", other)):
                path = os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")])
                env = dict(os.environ, TRACKDYN_ODOM_CACHE_DIR=f"{tmp}/cache_{label}",
                           PYTHONPATH=path)
                env.pop("NUMBA_CACHE_DIR", None)
                res = subprocess.run([sys.executable, "-c", _SPEED_PROBE, f"{tmp}/ul.npy",
                                      f"{tmp}/ur.npy", "2"], env=env, cwd=tree, check=True,
                                     capture_output=True, text=True)
                got = json.loads(res.stdout.strip().splitlines()[-1])
                best[label] = max(best[label], got["steps_per_s"])
                substeps[label] = got["substeps"]
    return {"other_tree": str(other), "input": f"{hours:g} h of random steps at {rate_hz:g} Hz "
            f"({ul.size} steps), best of {rounds} alternating fresh processes",
            "this_steps_per_s": round(best["this"]), "other_steps_per_s": round(best["other"]),
            "this_over_other": round(best["this"] / best["other"], 3),
            "this_substeps": substeps["this"], "other_substeps": substeps["other"]}


def start_times() -> dict[str, float]:
    """Import + loading every kernel the node steps with [s] in a fresh interpreter, with an
    empty cache (a first start: numba compiles) and then with the cache that run built."""
    with tempfile.TemporaryDirectory(prefix="trackdyn_bench_cache_") as cache:
        env = dict(os.environ, TRACKDYN_ODOM_CACHE_DIR=cache)
        env.pop("NUMBA_CACHE_DIR", None)
        out = {}
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-c", _START_PROBE], env=env, check=True,
                                 capture_output=True, text=True)
            out[f"{label}_import_and_first_step_s"] = round(
                float(res.stdout.strip().splitlines()[-1]), 3)
            out[f"{label}_whole_process_s"] = round(time.perf_counter() - t0, 3)
    return out


def accuracy(fine_factor: int = 50, rate_hz: float = 100.0) -> dict[str, Any]:
    """Max position and heading difference over 30 s against the same model at rate*factor."""
    params = Parameters()
    out: dict[str, Any] = {}
    for name, make in scenarios.ACCURACY_SCENARIOS.items():
        _, ul, ur = make(30.0, rate_hz)
        coarse = DynamicsModel(params, rate_hz).run(ul, ur)
        fine = DynamicsModel(params, rate_hz * fine_factor).run(
            np.repeat(ul, fine_factor), np.repeat(ur, fine_factor))[fine_factor - 1::fine_factor]
        out[name] = {
            "max_position_diff_mm": round(1000 * float(np.hypot(*(coarse[:, :2] - fine[:, :2]).T)
                                                     .max()), 4),
            "max_heading_diff_rad": float(f"{np.abs(coarse[:, 2] - fine[:, 2]).max():.3g}"),
            "distance_m": round(float(np.hypot(*np.diff(coarse[:, :2], axis=0).T).sum()), 1),
        }
    _, u, _ = scenarios.start_stop(30.0, rate_hz)
    sym = DynamicsModel(params, rate_hz).run(u, u)
    out["symmetric_input_max_abs_yaw_rad"] = float(np.abs(sym[:, 2]).max())
    return out


def replay_speed(minutes: float = 10.0) -> dict[str, Any]:
    """Offline replay of a ``minutes`` long 50 Hz bag (random steps, ground truth at 20 Hz),
    bag reading included, against real time."""
    from ..io.bagio import read_bag
    from ..metrics.replay import replay, report
    from ..simulation.scenario_bags import Noise, write_scenario_bag

    params = Parameters()
    with tempfile.TemporaryDirectory(prefix="trackdyn_bench_bag_") as tmp:
        bag = Path(tmp) / "drive"
        drive = scenarios.random_steps(minutes * 60.0, 50.0, seed=5, hold_s=(1.0, 6.0))
        write_scenario_bag("random", bag, params, "mcap", Noise(sigma_mps=0.01), drive=drive)
        t0 = time.perf_counter()
        data = read_bag(bag)
        t1 = time.perf_counter()
        rep = report(data, replay(data, params))
        t2 = time.perf_counter()
    duration = rep["duration_s"]
    return {"bag": f"{minutes:g} min, sprocket speeds at 50 Hz, truth at 20 Hz, mcap",
            "read_s": round(t1 - t0, 3), "replay_and_metrics_s": round(t2 - t1, 3),
            "realtime_factor": round(duration / (t2 - t0), 1)}


def calibration_speed(minutes: float = 5.0) -> dict[str, Any]:
    """Calibrating K, kappa, f, phi on one ``minutes`` long 50 Hz drive with ground truth."""
    from ..io.bagio import read_bag
    from ..fitting.calibration import calibrate, prepare
    from ..simulation.scenario_bags import write_scenario_bag

    truth = Parameters().replace({"terrain.lateral_shear_ratio": 0.5,
                                  "terrain.shear_modulus_m": 0.03})
    with tempfile.TemporaryDirectory(prefix="trackdyn_bench_cal_") as tmp:
        bag = Path(tmp) / "drive"
        drive = scenarios.random_steps(minutes * 60.0, 50.0, seed=9, max_speed_mps=4.0,
                                       hold_s=(2.0, 8.0))
        write_scenario_bag("random", bag, truth, "mcap", drive=drive)
        t0 = time.perf_counter()
        fit = calibrate([prepare(read_bag(bag))], Parameters())
        elapsed = time.perf_counter() - t0
    return {"drive": f"{minutes:g} min of random steps at 50 Hz, truth made with K = 0.03 m, "
                     "kappa = 0.5", "seconds": round(elapsed, 1), "evaluations": fit.evaluations,
            "fitted": {n: float(f"{v:.4g}") for n, v in zip(fit.names, fit.values)}}


def scale_error_cost(seconds: float = 120.0, repeats: int = 3) -> dict[str, Any]:
    """The node's stepping (both models and their covariances, 50 Hz inputs, a timer call per
    20 ms) over ``seconds`` of driving, without and with a calibrated scale error (σ_v 0.05,
    σ_ω 0.2: the yaw rate's carried at 61 values), best of ``repeats``, in the same run."""
    from ...model.parameters import NodeSettings
    from ...model.stepping import NS, FixedRateStepper

    def run(scale: tuple[float, float]) -> float:
        st = FixedRateStepper(Parameters(), 100.0, 0.5,
                              NodeSettings(twist_scale_error=scale,
                                           kinematic_twist_scale_error=scale))
        st.warm_up()
        rng = np.random.default_rng(0)
        u = rng.uniform(0.5, 2.0, (int(seconds * 50), 2))
        t0 = time.perf_counter()
        for k in range(u.shape[0]):
            t_ns = k * NS // 50
            st.add_sample(t_ns, 0, float(u[k, 0]))
            st.add_sample(t_ns, 1, float(u[k, 1]))
            st.advance_to(t_ns)
        return time.perf_counter() - t0

    plain = min(run((0.0, 0.0)) for _ in range(repeats))
    scaled = min(run((0.05, 0.2)) for _ in range(repeats))
    return {"drive_s": seconds, "without_s": round(plain, 4), "with_s": round(scaled, 4),
            "ratio": round(scaled / plain, 3)}


def run_benchmarks(hours: float = 1.0, accuracy_runs: bool = True,
                   against: Path | None = None) -> dict[str, Any]:
    """All offline figures as one JSON-ready dict (the node's CPU and latency are measured by
    :func:`trackdyn_odom.ros.tools.bench.node_load`, which needs rclpy)."""
    import numba

    report: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "numba": numba.__version__, "numpy": np.__version__},
        "model": {"quadrature_points": Parameters().model.quadrature_points,
                  "road_wheels": Parameters().vehicle.road_wheels, "rate_hz": 100.0},
    }
    report["speed"] = speed(hours)
    report["start"] = start_times()
    report["replay"] = replay_speed()
    report["calibration"] = calibration_speed()
    report["stepping_with_scale_error"] = scale_error_cost()
    if against is not None:
        report["speed_against"] = speed_against(against, min(hours, 0.25))
    if accuracy_runs:
        report["accuracy_vs_50x_finer"] = accuracy()
    return report

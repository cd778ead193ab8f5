"""Synthetic scenario bags: sprocket speeds with sensor faults, and model-made ground truth.

The ground truth is the dynamics model itself run with a "truth" parameter set on the clean
speeds, so these bags test plumbing and robustness (noise, quantisation, dropouts, replay), not
the model's accuracy against a real vehicle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..io.bagio import NS, BagWriter, clock, float64, odometry
from ...model.parameters import ParameterError, Parameters
from ...model.stepping import FixedRateStepper
from .scenarios import DRIVES

START_NS = 1000 * NS          # bag time of the first sample


@dataclass(frozen=True)
class Noise:
    """Sensor faults on the recorded speeds: Gaussian noise [m/s], quantisation step [m/s],
    and the probability that a sample is lost."""

    sigma_mps: float = 0.0
    quantum_mps: float = 0.0
    dropout: float = 0.0
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> "Noise":
        """``sigma=0.02,quantum=0.005,dropout=0.01,seed=3`` (any subset)."""
        values: dict = {}
        names = {"sigma": "sigma_mps", "quantum": "quantum_mps", "dropout": "dropout",
                 "seed": "seed"}
        for part in filter(None, (p.strip() for p in text.split(","))):
            key, sep, value = part.partition("=")
            if not sep or key.strip() not in names:
                raise ParameterError(f"--noise {text!r}: expected sigma=..,quantum=..,"
                                     "dropout=..,seed=..")
            try:
                number = float(value)
            except ValueError:
                raise ParameterError(f"--noise {key}={value!r}: not a number") from None
            if not np.isfinite(number) or number < 0:
                raise ParameterError(f"--noise {key}={value!r}: must be >= 0")
            values[names[key.strip()]] = int(number) if key.strip() == "seed" else number
        noise = cls(**values)
        if noise.dropout >= 1:
            raise ParameterError(f"--noise dropout={noise.dropout:g}: must be < 1")
        return noise


def write_scenario_bag(name: str, output: str | Path, truth_params: Parameters,
                       storage: str = "mcap", noise: Noise = Noise(),
                       truth_rate_hz: float = 20.0, input_rate_hz: float = 50.0,
                       clock_hz: float = 100.0, drive=None,
                       switch: Optional[tuple[float, Parameters]] = None) -> dict:
    """Write scenario ``name`` (see :data:`scenarios.DRIVES`) as a rosbag2 bag; ``drive``
    (t_s, u_l, u_r) at input_rate_hz replaces the named drive. ``switch`` = (t_s, params)
    changes the truth's parameters at t_s (a terrain change mid-drive)."""
    if drive is None and name not in DRIVES:
        raise ParameterError(f"unknown scenario {name!r} (known: {', '.join(DRIVES)})")
    t, ul, ur = drive if drive is not None else DRIVES[name](input_rate_hz)
    t_ns = START_NS + np.round(t * NS).astype(np.int64)
    # ground truth: the model on the clean samples, read at truth_rate_hz
    stepper = FixedRateStepper(truth_params, 100.0, input_timeout_s=1e9)
    truth_t = np.arange(t_ns[0], t_ns[-1] + 1, int(NS / truth_rate_hz), dtype=np.int64)
    truth = []
    j = 0
    for q in truth_t:
        if switch is not None and q >= t_ns[0] + switch[0] * NS:
            stepper.dynamics.set_parameters(switch[1])
            switch = None
        while j < t_ns.size and t_ns[j] <= q:
            stepper.add_sample(int(t_ns[j]), 0, float(ul[j]))
            stepper.add_sample(int(t_ns[j]), 1, float(ur[j]))
            j += 1
        stepper.advance_to(int(q))
        truth.append(stepper.dynamics.pose + stepper.dynamics.twist)
    rng = np.random.default_rng(noise.seed)

    def faulty(u: np.ndarray) -> np.ndarray:
        v = u + rng.normal(0.0, noise.sigma_mps, u.size) if noise.sigma_mps else u.copy()
        if noise.quantum_mps:
            v = np.round(v / noise.quantum_mps) * noise.quantum_mps
        return v

    ml, mr = faulty(ul), faulty(ur)
    keep_l = rng.random(t.size) >= noise.dropout
    keep_r = rng.random(t.size) >= noise.dropout
    keep_l[0] = keep_r[0] = True
    events = []
    for k in range(t.size):
        if keep_l[k]:
            events.append((int(t_ns[k]), 1, "/left_sprocket_speed", float64(ml[k])))
        if keep_r[k]:
            events.append((int(t_ns[k]), 2, "/right_sprocket_speed", float64(mr[k])))
    for q, row in zip(truth_t, truth):
        events.append((int(q), 3, "/ground_truth/odom", odometry(int(q), *row)))
    for c in np.arange(t_ns[0], t_ns[-1] + 1, int(NS / clock_hz), dtype=np.int64):
        events.append((int(c), 0, "/clock", clock(int(c))))
    events.sort(key=lambda e: (e[0], e[1]))
    types = {"/clock": "rosgraph_msgs/msg/Clock", "/left_sprocket_speed": "std_msgs/msg/Float64",
             "/right_sprocket_speed": "std_msgs/msg/Float64",
             "/ground_truth/odom": "nav_msgs/msg/Odometry"}
    with BagWriter(output, storage) as w:
        for topic in ("/clock", "/left_sprocket_speed", "/right_sprocket_speed",
                      "/ground_truth/odom"):
            w.connection(topic, types[topic])
        for t_e, _, topic, msg in events:
            w.write(topic, types[topic], t_e, msg)
    dist = float(np.hypot(*np.diff(np.array(truth)[:, :2], axis=0).T).sum())
    return {"scenario": name, "bag": str(output), "duration_s": round(float(t[-1]), 2),
            "truth_distance_m": round(dist, 1),
            "mean_speed_mps": round(float(np.mean((ul + ur) / 2)), 3),
            "samples_per_side": int(t.size), "dropped": int((~keep_l).sum() + (~keep_r).sum())}


#: Paper Table 2: steady circular runs on sand, (v_th [m/s], R [m], kinematic yaw-rate error
#: [deg/s], dynamics-model yaw-rate error [deg/s]).
TABLE_2 = ((2.3, 12.28, 2.036, 0.278), (2.6, 11.24, 2.44, 0.866), (2.6, 16.35, 1.86, 0.07),
           (2.6, 18.12, 1.78, 0.103), (2.6, 18.5, 1.68, 0.21), (2.6, 19.64, 1.46, 0.213),
           (3.3, 12.6, 2.66, 0.53), (3.5, 19.5, 2.11, 0.34), (3.6, 12.8, 3.21, 0.57),
           (3.7, 20.3, 2.18, 0.07))


def write_circle_run_bag(output: str | Path, v_th_mps: float, radius_m: float,
                         kinematic_error_deg_s: float, tread_m: float = 1.64,
                         duration_s: float = 40.0, storage: str = "mcap") -> None:
    """A Table 2 run rebuilt as doc/model.md section 7 describes: the truth is a left circle of
    radius R at the centroid speed v_th (omega_t = v_th/R); the track speeds are those of the
    kinematic model with the run's kinematic yaw-rate error, u = v_th -+ B omega_k/2 with
    omega_k = omega_t + error (the kinematic model over-predicts turning). Speeds at 50 Hz,
    truth at 20 Hz."""
    w_t = v_th_mps / radius_m
    w_k = w_t + math.radians(kinematic_error_deg_s)
    ul, ur = v_th_mps - tread_m * w_k / 2, v_th_mps + tread_m * w_k / 2
    types = {"/left_sprocket_speed": "std_msgs/msg/Float64",
             "/right_sprocket_speed": "std_msgs/msg/Float64",
             "/ground_truth/odom": "nav_msgs/msg/Odometry", "/clock": "rosgraph_msgs/msg/Clock"}
    events = []
    for k in range(int(duration_s * 50) + 1):
        t = START_NS + k * NS // 50
        events += [(t, 1, "/left_sprocket_speed", float64(ul)),
                   (t, 2, "/right_sprocket_speed", float64(ur))]
    for k in range(int(duration_s * 20) + 1):
        t = START_NS + k * NS // 20
        s = k / 20.0
        th = w_t * s
        events.append((t, 3, "/ground_truth/odom",
                       odometry(t, radius_m * math.sin(th), radius_m * (1 - math.cos(th)), th,
                                v_th_mps, 0.0, w_t)))
    for k in range(int(duration_s * 100) + 1):
        t = START_NS + k * NS // 100
        events.append((t, 0, "/clock", clock(t)))
    events.sort(key=lambda e: (e[0], e[1]))
    with BagWriter(output, storage) as w:
        for t, _, topic, msg in events:
            w.write(topic, types[topic], t, msg)

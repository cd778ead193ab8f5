"""Offline simulation: track-speed CSV in, dynamics and kinematic trajectories out.

Input CSV: header with at least ``t,u_l,u_r`` (s, m/s), one row per change of the track speeds,
which are held from each row to the next. Output: one row per model step from the first input
time to the last, starting at the origin, at rest, heading 0 (REP-103 axes).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..model.models import DynamicsModel, KinematicModel
from ..model.parameters import Parameters

OUTPUT_COLUMNS = ("t", "dyn_x", "dyn_y", "dyn_theta", "dyn_vx", "dyn_vy", "dyn_omega",
                  "kin_x", "kin_y", "kin_theta")


class InputError(ValueError):
    """An input file that cannot be used; the message says where and why."""


@dataclass
class Trajectories:
    """Result of :func:`simulate`: times (k+1,) and states (k+1, 6) of both models.

    State columns are (x_m, y_m, theta_rad, vx_mps, vy_mps, omega_radps); row 0 is the start.
    """

    t_s: np.ndarray
    dynamics: np.ndarray
    kinematic: np.ndarray

    def distance_m(self, which: str = "dynamics") -> float:
        """Path length [m] of one trajectory."""
        xy = getattr(self, which)[:, :2]
        return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def read_inputs_csv(source: str | Path | TextIO) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``t,u_l,u_r`` rows; returns (t_s, u_l_mps, u_r_mps) arrays.

    Raises InputError for a missing file or column, a non-numeric or non-finite cell, times that
    do not strictly increase, or no data rows.
    """
    name = str(source) if not hasattr(source, "read") else getattr(source, "name", "<stdin>")
    try:
        handle = open(source, newline="") if not hasattr(source, "read") else source
    except OSError as exc:
        raise InputError(f"cannot read {name}: {exc.strerror}") from None
    try:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise InputError(f"{name}: empty file (expected a header t,u_l,u_r)")
        header = [h.strip() for h in header]
        missing = [c for c in ("t", "u_l", "u_r") if c not in header]
        if missing:
            raise InputError(f"{name}: missing column(s) {', '.join(missing)} "
                             f"(header is {','.join(header)}; expected t,u_l,u_r)")
        idx = [header.index(c) for c in ("t", "u_l", "u_r")]
        rows = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            values = []
            for col, i in zip(("t", "u_l", "u_r"), idx):
                cell = row[i].strip() if i < len(row) else ""
                try:
                    v = float(cell)
                except ValueError:
                    raise InputError(f"{name}, line {line_no}: {col} = {cell!r} is not a "
                                     "number") from None
                if not math.isfinite(v):
                    raise InputError(f"{name}, line {line_no}: {col} = {cell!r} is not finite")
                values.append(v)
            if rows and values[0] <= rows[-1][0]:
                raise InputError(f"{name}, line {line_no}: t = {values[0]:g} does not increase "
                                 f"(previous t = {rows[-1][0]:g})")
            rows.append(values)
    finally:
        if handle is not source:
            handle.close()
    if not rows:
        raise InputError(f"{name}: no data rows")
    data = np.asarray(rows, dtype=float)
    return data[:, 0], data[:, 1], data[:, 2]


def sample_held(t_s: np.ndarray, u: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Zero-order hold: the value of the last row at or before each of ``times_s``."""
    idx = np.searchsorted(t_s, times_s + 1e-9, side="right") - 1
    return u[np.clip(idx, 0, len(u) - 1)]


def simulate(params: Parameters, t_s: np.ndarray, u_l_mps: np.ndarray, u_r_mps: np.ndarray,
             rate_hz: float = 100.0) -> Trajectories:
    """Run both models over held inputs from t_s[0] to t_s[-1] at ``rate_hz``."""
    dt = 1.0 / rate_hz
    steps = int(math.floor((t_s[-1] - t_s[0]) / dt + 1e-6))
    times = t_s[0] + dt * np.arange(steps + 1)
    ul = sample_held(t_s, u_l_mps, times[:-1])
    ur = sample_held(t_s, u_r_mps, times[:-1])
    dyn = np.zeros((steps + 1, 6))
    kin = np.zeros((steps + 1, 6))
    dyn[1:] = DynamicsModel(params, rate_hz).run(ul, ur)
    kin[1:] = KinematicModel(params, rate_hz).run(ul, ur)
    return Trajectories(times, dyn, kin)


def write_trajectories_csv(traj: Trajectories, target: str | Path | TextIO) -> None:
    """Write :data:`OUTPUT_COLUMNS` rows."""
    table = np.column_stack([traj.t_s, traj.dynamics, traj.kinematic[:, :3]])
    if hasattr(target, "write"):
        _write(table, target)
    else:
        with open(target, "w", newline="") as f:
            _write(table, f)


def _write(table: np.ndarray, f: TextIO) -> None:
    f.write(",".join(OUTPUT_COLUMNS) + "\n")
    np.savetxt(f, table, delimiter=",", fmt="%.10g")


def summary(traj: Trajectories) -> str:
    """One line: duration, path lengths and end poses of both models."""
    d, k = traj.dynamics[-1], traj.kinematic[-1]
    sep = math.hypot(d[0] - k[0], d[1] - k[1])
    return (f"{traj.t_s[-1] - traj.t_s[0]:.2f} s, {len(traj.t_s) - 1} steps: "
            f"dynamics ends at x={d[0]:.2f} m y={d[1]:.2f} m heading={math.degrees(d[2]):.1f} deg "
            f"after {traj.distance_m('dynamics'):.1f} m; kinematic at x={k[0]:.2f} m "
            f"y={k[1]:.2f} m heading={math.degrees(k[2]):.1f} deg after "
            f"{traj.distance_m('kinematic'):.1f} m; they end {sep:.2f} m apart")

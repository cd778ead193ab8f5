"""Offline simulation: track-speed CSV in, dynamics and kinematic trajectories out.

Input CSV: UTF-8, header with at least ``t,u_l,u_r`` (s, m/s), one row per change of the track
speeds, which are held from each row to the next. Output: one row per model step from the first
input time to the last, starting at the origin, at rest, heading 0 (REP-103 axes).

Bounded work: the rows' times and speeds are checked up front (finite, times below
:data:`MAX_ABS_TIME_S`, speeds within the node's ``max_track_speed_mps``), and so is the number
of steps the span makes at the rate (:data:`MAX_STEPS`); the models then run and the CSV is
written in chunks of :data:`CHUNK_STEPS`, so memory does not grow with the span. A row's speed
holds until the next row however far it is (that is what a row means here; a bag's silent
interval is a different thing, see :mod:`trackdyn_odom.model.stepping`).
"""
from __future__ import annotations

import csv
import io
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional, TextIO

import numpy as np

from ...model.models import DynamicsModel, KinematicModel
from ...model.parameters import Parameters

OUTPUT_COLUMNS = ("t", "dyn_x", "dyn_y", "dyn_theta", "dyn_vx", "dyn_vy", "dyn_omega",
                  "kin_x", "kin_y", "kin_theta")
#: most output rows (model steps) one run may make: 10 million (28 h at 100 Hz, ~1.3 GB of CSV)
MAX_STEPS = 10_000_000
#: times beyond this are refused as absurd (epoch seconds are ~1.7e9)
MAX_ABS_TIME_S = 1.0e10
#: most input rows (a 28 h drive at 100 Hz is 10 million)
MAX_INPUT_ROWS = 10_000_000
CHUNK_STEPS = 100_000
#: longest CSV field accepted [characters] (Python's csv refuses more than 128 KiB anyway)
MAX_FIELD_CHARS = 4096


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


def _text(source: str | Path | TextIO) -> tuple[str, TextIO, bool]:
    """(name, text stream decoding UTF-8 strictly, whether we opened it)."""
    if not isinstance(source, (str, Path)):
        name = getattr(source, "name", "<stdin>")
        raw = getattr(source, "buffer", None)
        if raw is not None:          # sys.stdin: its own encoding may not be UTF-8
            return "<stdin>" if source is sys.stdin else str(name), io.TextIOWrapper(
                raw, encoding="utf-8", errors="strict", newline=""), False
        return str(name), source, False
    name = str(source)
    try:
        return name, open(source, encoding="utf-8", errors="strict", newline=""), True
    except OSError as exc:
        raise InputError(f"cannot read {name}: {exc.strerror}") from None


def read_inputs_csv(source: str | Path | TextIO,
                    max_speed_mps: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``t,u_l,u_r`` rows; returns (t_s, u_l_mps, u_r_mps) arrays.

    Raises InputError naming the line for a missing file or column, bytes that are not UTF-8,
    an oversize field, a non-numeric, non-finite or absurd cell (|t| > MAX_ABS_TIME_S, |u| >
    ``max_speed_mps``), times that do not strictly increase, or no data rows.
    """
    name, handle, opened = _text(source)
    line_no = 1
    try:
        reader = csv.reader(handle)
        try:
            header = next(reader, None)
        except csv.Error as exc:
            raise InputError(f"{name}, line 1: not a CSV header ({exc})") from None
        if header is None:
            raise InputError(f"{name}: empty file (expected a header t,u_l,u_r)")
        header = [h.strip() for h in header]
        missing = [c for c in ("t", "u_l", "u_r") if c not in header]
        if missing:
            shown = ",".join(header)
            shown = shown if len(shown) <= 80 else shown[:80] + "..."
            raise InputError(f"{name}: missing column(s) {', '.join(missing)} "
                             f"(header is {shown}; expected t,u_l,u_r)")
        idx = [header.index(c) for c in ("t", "u_l", "u_r")]
        rows: list[list[float]] = []
        for line_no, row in enumerate(_rows(reader, name), start=2):
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(rows) >= MAX_INPUT_ROWS:
                raise InputError(f"{name}, line {line_no}: more than {MAX_INPUT_ROWS} rows")
            values = []
            for col, i in zip(("t", "u_l", "u_r"), idx):
                cell = row[i].strip() if i < len(row) else ""
                shown = cell if len(cell) <= 40 else cell[:40] + "..."
                if len(cell) > MAX_FIELD_CHARS:
                    raise InputError(f"{name}, line {line_no}: {col} is {len(cell)} characters "
                                     "long, not a number")
                try:
                    v = float(cell)
                except ValueError:
                    raise InputError(f"{name}, line {line_no}: {col} = {shown!r} is not a "
                                     "number") from None
                if not math.isfinite(v):
                    raise InputError(f"{name}, line {line_no}: {col} = {shown!r} is not finite")
                if col == "t" and abs(v) > MAX_ABS_TIME_S:
                    raise InputError(f"{name}, line {line_no}: t = {v:g} s is beyond "
                                     f"{MAX_ABS_TIME_S:g} s")
                if col != "t" and abs(v) > max_speed_mps:
                    raise InputError(f"{name}, line {line_no}: {col} = {v:g} m/s is faster than "
                                     f"max_track_speed_mps = {max_speed_mps:g}")
                values.append(v)
            if rows and values[0] <= rows[-1][0]:
                raise InputError(f"{name}, line {line_no}: t = {values[0]:g} does not increase "
                                 f"(previous t = {rows[-1][0]:g})")
            rows.append(values)
    except UnicodeDecodeError as exc:
        where = _bad_utf8_line(source) if isinstance(source, (str, Path)) else None
        raise InputError(f"{name}, line {where or line_no}: not UTF-8 text (byte "
                         f"0x{exc.object[exc.start]:02x})") from None
    finally:
        if opened:
            handle.close()
    if not rows:
        raise InputError(f"{name}: no data rows")
    data = np.asarray(rows, dtype=float)
    return data[:, 0], data[:, 1], data[:, 2]


def _bad_utf8_line(path: str | Path) -> Optional[int]:
    """The line of a file's first byte that is not UTF-8 (the text reader decodes ahead, so
    its own line count is approximate)."""
    import codecs

    decoder = codecs.getincrementaldecoder("utf-8")("strict")
    lines = 1
    try:
        with open(path, "rb") as f:
            while chunk := f.read(1 << 16):
                try:
                    decoder.decode(chunk)
                except UnicodeDecodeError as exc:
                    return lines + chunk[:max(0, exc.start)].count(b"\n")
                lines += chunk.count(b"\n")
    except OSError:
        return None
    return None


def _rows(reader, name: str) -> Iterator[list[str]]:
    """The reader's rows, its errors (oversize field, NUL byte) as InputError."""
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise InputError(f"{name}, line {reader.line_num}: not valid CSV ({exc})") from None
        yield row


def check_steps(t_s: np.ndarray, rate_hz: float, name: str = "the input") -> int:
    """The number of steps a run over ``t_s`` makes at ``rate_hz``; raises InputError above
    :data:`MAX_STEPS` (checked before any work)."""
    span = float(t_s[-1] - t_s[0])
    steps = span * rate_hz
    if not steps <= MAX_STEPS:
        raise InputError(f"{name} spans {span:g} s: {steps:.3g} steps at {rate_hz:g} Hz, more "
                         f"than {MAX_STEPS} (split it, or lower --rate)")
    return int(math.floor(span * rate_hz + 1e-6))


def sample_held(t_s: np.ndarray, u: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Zero-order hold: the value of the last row at or before each of ``times_s``."""
    idx = np.searchsorted(t_s, times_s + 1e-9, side="right") - 1
    return u[np.clip(idx, 0, len(u) - 1)]


def _chunks(params: Parameters, t_s: np.ndarray, u_l_mps: np.ndarray, u_r_mps: np.ndarray,
            rate_hz: float) -> Iterator[Trajectories]:
    """Both models' rows in chunks of CHUNK_STEPS steps, the start row (origin, at rest)
    first."""
    dt = 1.0 / rate_hz
    steps = check_steps(t_s, rate_hz)
    dyn, kin = DynamicsModel(params, rate_hz), KinematicModel(params, rate_hz)
    yield Trajectories(t_s[:1].astype(float), np.zeros((1, 6)), np.zeros((1, 6)))
    for a in range(0, steps, CHUNK_STEPS):
        k = np.arange(a, min(a + CHUNK_STEPS, steps))
        ul = sample_held(t_s, u_l_mps, t_s[0] + dt * k)
        ur = sample_held(t_s, u_r_mps, t_s[0] + dt * k)
        yield Trajectories(t_s[0] + dt * (k + 1), dyn.run(ul, ur), kin.run(ul, ur))


def simulate(params: Parameters, t_s: np.ndarray, u_l_mps: np.ndarray, u_r_mps: np.ndarray,
             rate_hz: float = 100.0) -> Trajectories:
    """Run both models over held inputs from t_s[0] to t_s[-1] at ``rate_hz`` (in memory;
    :func:`simulate_to_csv` streams)."""
    parts = list(_chunks(params, t_s, u_l_mps, u_r_mps, rate_hz))
    return Trajectories(np.concatenate([p.t_s for p in parts]),
                        np.concatenate([p.dynamics for p in parts]),
                        np.concatenate([p.kinematic for p in parts]))


@dataclass
class RunSummary:
    """What :func:`summary` prints: duration, steps, end poses and path lengths."""

    duration_s: float
    steps: int
    dynamics_end: tuple[float, float, float]
    kinematic_end: tuple[float, float, float]
    dynamics_distance_m: float
    kinematic_distance_m: float


def simulate_to_csv(params: Parameters, t_s: np.ndarray, u_l_mps: np.ndarray,
                    u_r_mps: np.ndarray, rate_hz: float, target: TextIO | io.StringIO
                    ) -> RunSummary:
    """Run both models and write :data:`OUTPUT_COLUMNS` rows to ``target`` chunk by chunk
    (memory does not grow with the span); returns the summary."""
    target.write(",".join(OUTPUT_COLUMNS) + "\n")
    dist = [0.0, 0.0]
    last: Optional[np.ndarray] = None
    steps = -1
    for part in _chunks(params, t_s, u_l_mps, u_r_mps, rate_hz):
        table = np.column_stack([part.t_s, part.dynamics, part.kinematic[:, :3]])
        rows = table if last is None else np.vstack([last, table])
        for i, cols in enumerate(((1, 2), (7, 8))):
            dist[i] += float(np.hypot(*np.diff(rows[:, cols], axis=0).T).sum())
        np.savetxt(target, table, delimiter=",", fmt="%.10g")
        last = table[-1:]
        steps += len(table)
    assert last is not None
    end = last[0]
    return RunSummary(float(end[0] - t_s[0]), steps, (end[1], end[2], end[3]),
                      (end[7], end[8], end[9]), dist[0], dist[1])


def write_trajectories_csv(traj: Trajectories, target: str | Path | TextIO) -> None:
    """Write :data:`OUTPUT_COLUMNS` rows (to a path: atomically)."""
    from ..io.files import atomic_file

    table = np.column_stack([traj.t_s, traj.dynamics, traj.kinematic[:, :3]])
    if not isinstance(target, (str, Path)):
        _write(table, target)
    else:
        with atomic_file(target) as tmp, open(tmp, "w", newline="") as f:
            _write(table, f)


def _write(table: np.ndarray, f: TextIO) -> None:
    f.write(",".join(OUTPUT_COLUMNS) + "\n")
    np.savetxt(f, table, delimiter=",", fmt="%.10g")


def summary(run: RunSummary | Trajectories) -> str:
    """One line: duration, path lengths and end poses of both models."""
    if isinstance(run, Trajectories):
        d, k = run.dynamics[-1], run.kinematic[-1]
        run = RunSummary(float(run.t_s[-1] - run.t_s[0]), len(run.t_s) - 1,
                         (d[0], d[1], d[2]), (k[0], k[1], k[2]), run.distance_m("dynamics"),
                         run.distance_m("kinematic"))
    d, k = run.dynamics_end, run.kinematic_end
    sep = math.hypot(d[0] - k[0], d[1] - k[1])
    return (f"{run.duration_s:.2f} s, {run.steps} steps: "
            f"dynamics ends at x={d[0]:.2f} m y={d[1]:.2f} m heading={math.degrees(d[2]):.1f} deg "
            f"after {run.dynamics_distance_m:.1f} m; kinematic at x={k[0]:.2f} m "
            f"y={k[1]:.2f} m heading={math.degrees(k[2]):.1f} deg after "
            f"{run.kinematic_distance_m:.1f} m; they end {sep:.2f} m apart")

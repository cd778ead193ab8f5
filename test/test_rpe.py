"""The relative pose error over 1, 5 and 20 s windows: its definition on
trajectories with known answers, and that `replay` and `evaluate` report it for every model."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.metrics.replay import (RPE_KEYS, RPE_WINDOWS_S, TruthTrack,
                                                relative_pose_error, rpe_key,
                                                trajectory_metrics)

REPO = Path(__file__).resolve().parents[1]


def _circle(n: int = 601, dt: float = 0.05, v: float = 1.0, w: float = 0.2):
    t = np.arange(n) * dt
    th = w * t
    x = np.r_[0.0, np.cumsum(v * dt * np.cos(th[:-1] + 0.5 * w * dt))]
    y = np.r_[0.0, np.cumsum(v * dt * np.sin(th[:-1] + 0.5 * w * dt))]
    return t, x, y, th


def _rows(x, y, th, w):
    rows = np.zeros((x.size, 6))
    rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 5] = x, y, th, w
    return rows


def test_a_model_that_moves_as_the_truth_has_no_relative_error_whatever_came_before():
    """Zero for the truth itself and for the truth turned and moved as a whole (a heading
    error made before every window: it is what the error since the first sample counts and
    the relative pose error does not)."""
    t, x, y, th = _circle()
    truth = TruthTrack.of(x, y, th, np.full(t.size, 0.2))
    c, s = math.cos(0.7), math.sin(0.7)
    for rows in (_rows(x, y, th, 0.2), _rows(c * x - s * y + 3, s * x + c * y - 1, th + 0.7, 0.2)):
        rpe = relative_pose_error(t, truth, rows)
        assert set(rpe) == set(RPE_KEYS)
        assert all(abs(v) < 1e-9 for v in rpe.values()), rpe


def test_known_errors_slow_and_turning():
    """A model 10 % slow on a straight line: 10 % of every window's distance, no heading
    error; a yaw-rate error of 0.01 rad/s: a heading error of 0.01 rad per second of window."""
    t = np.arange(0.0, 30.0, 0.1)
    x = 1.0 * t
    zero = np.zeros(t.size)
    truth = TruthTrack.of(x, zero, zero, zero)
    slow = relative_pose_error(t, truth, _rows(0.9 * x, zero, zero, zero))
    for w in RPE_WINDOWS_S:
        assert slow[rpe_key(w, "translation_pct", "mean")] == pytest.approx(10.0, abs=1e-6)
        assert slow[rpe_key(w, "translation_pct", "p95")] == pytest.approx(10.0, abs=1e-6)
        assert slow[rpe_key(w, "heading_deg", "mean")] == 0.0
    th = 0.01 * t
    turning = relative_pose_error(t, truth, _rows(x, zero, th, np.full(t.size, 0.01)))
    for w in RPE_WINDOWS_S:
        assert turning[rpe_key(w, "heading_deg", "mean")] == \
            pytest.approx(math.degrees(0.01 * w), rel=1e-3)
    # windows are the time, not the sample count: the 20 s error is 20x the 1 s one
    assert turning[rpe_key(20.0, "heading_deg", "mean")] == \
        pytest.approx(20 * turning[rpe_key(1.0, "heading_deg", "mean")], rel=1e-3)


def test_standstill_and_short_truth_give_null_with_a_reason():
    """A standstill has no translation figure (a percentage of no path), and a truth shorter
    than a window no figure of that window: null in the JSON with the reason, never NaN."""
    t = np.arange(0.0, 8.0, 0.1)
    zero = np.zeros(t.size)
    truth = TruthTrack.of(zero, zero, zero, zero)
    m = trajectory_metrics(truth, _rows(zero, zero, zero, zero), None, t)
    assert m[rpe_key(1.0, "translation_pct", "mean")] is None
    assert m[rpe_key(1.0, "heading_deg", "mean")] == 0.0
    assert m[rpe_key(20.0, "heading_deg", "mean")] is None
    assert rpe_key(20.0, "heading_deg", "mean") in m["null_reasons"]
    assert "zero length" in m["null_reasons"]["mean_position_error_pct"]
    json.dumps(m, allow_nan=False)


def test_replay_reports_the_relative_pose_error_of_every_model(cli_cmd, tmp_path):
    """`replay` on a bundled bag: every model's RPE figures in the JSON and in its table."""
    bag = REPO / "test" / "data" / "marmotte_boreal" / "marmotte_boreal_run3_part1"
    out = tmp_path / "r.json"
    res = subprocess.run([*cli_cmd, "replay", str(bag), "--params",
                          str(REPO / "config" / "marmotte.yaml"), "--output", str(out)],
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    rep = json.loads(out.read_text())
    assert {"dynamics", "kinematic", "dynamics_imu", "kinematic_imu"} <= set(rep["models"])
    for name, m in rep["models"].items():
        for key in RPE_KEYS:
            assert isinstance(m[key], float) and m[key] >= 0.0, (name, key)
        # over a short window the model errs less, in metres, than since the start
        assert m[rpe_key(5.0, "translation_pct", "mean")] < 100.0
    assert "RPE 5 s translation, mean [% of window]" in res.stdout

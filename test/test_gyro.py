"""Gyro-aided odometry (model/gyro.py, tools/gyroaid.py): bias, heading, observer, scale."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.model.gyro import (GyroBias, GyroInput, fused_rows, observer_gain,
                                      run_observed, yaw_rate_of)
from trackdyn_odom.model.models import DynamicsModel, KinematicModel
from trackdyn_odom.model.parameters import NodeSettings, Parameters
from trackdyn_odom.tools.io.bagio import NS, Samples, read_bag
from trackdyn_odom.tools.fitting.calibration import prepare
from trackdyn_odom.tools.fitting.gyroaid import (corrected_gyro, fit_gyro_scale, gyro_per_row,
                                                 imu_rows)

PEER = Path(__file__).resolve().parent / "data" / "peer_tracked"


def test_yaw_rate_axis_and_sign_of_the_mounting():
    assert yaw_rate_of(0.1, 0.2, 0.3) == 0.3
    assert yaw_rate_of(0.1, 0.2, 0.3, "-z") == -0.3
    assert yaw_rate_of(0.1, 0.2, 0.3, "x") == 0.1 and yaw_rate_of(0.1, 0.2, 0.3, "-y") == -0.2


def test_bias_is_estimated_at_standstill_only_and_tracked_slowly():
    rng = np.random.default_rng(1)
    bias = GyroBias(time_constant_s=10.0)
    t = 0
    for _ in range(200):                       # driving and turning: nothing learnt
        t += 10_000_000
        bias.update(t, 0.5 + 0.003 * rng.standard_normal(), 1.0, 1.2)
    assert not bias.known and bias.bias_radps == 0.0
    for _ in range(200):                       # 2 s standing, bias 0.01 rad/s, noise 3 mrad/s
        t += 10_000_000
        bias.update(t, 0.01 + 0.003 * rng.standard_normal(), 0.0, 0.001)
    assert bias.known and bias.bias_radps == pytest.approx(0.01, abs=0.002)
    for _ in range(100):                       # standing but shaking: not quiet, not used
        t += 10_000_000
        bias.update(t, 0.3 * rng.standard_normal(), 0.0, 0.0)
    assert bias.bias_radps == pytest.approx(0.01, abs=0.002)
    for _ in range(2000):                      # a new bias after warm-up: followed slowly
        t += 10_000_000
        bias.update(t, 0.02 + 0.003 * rng.standard_normal(), 0.0, 0.0)
    assert bias.bias_radps == pytest.approx(0.02, abs=0.002)
    bias.update(t + 10_000_000, math.nan, 0.0, 0.0)        # a NaN reading changes nothing
    assert math.isfinite(bias.bias_radps)


def test_fused_heading_is_the_gyro_and_position_the_models_velocity():
    """A kinematic model driven straight, with a gyro that says the hull turns at 0.5 rad/s:
    the fused track is the circle of radius v/ω."""
    m = KinematicModel(Parameters(), 100.0)
    rows = m.run(np.full(1000, 1.0), np.full(1000, 1.0))      # 10 s at 1 m/s, no turning
    fused = fused_rows(rows, np.full(1000, 0.5), 0.01)
    assert fused[-1, 2] == pytest.approx(5.0)                  # heading from the gyro
    assert np.allclose(np.hypot(fused[:, 0], fused[:, 1] - 2.0), 2.0, atol=1e-4)
    assert np.array_equal(fused[:, 3], rows[:, 3])             # body velocity kept
    held = fused_rows(rows, np.full(1000, 0.5), 0.01, moving=np.zeros(1000, dtype=bool))
    assert np.all(held[:, 2] == 0.0)


def test_observer_pulls_the_dynamics_yaw_rate_to_the_gyro():
    p = Parameters()
    free = DynamicsModel(p, 100.0).run(np.full(300, 1.0), np.full(300, 1.0))
    obs = run_observed(DynamicsModel(p, 100.0), np.full(300, 1.0), np.full(300, 1.0),
                       np.full(300, 0.2), observer_gain(0.01, 0.05))
    # the tracks' shear resists the rotation every step: a soft pull, between model and gyro
    assert abs(free[-1, 5]) < 1e-9 and 0.02 < obs[-1, 5] < 0.2
    assert abs(obs[-1, 4]) > 1e-6            # the forced rotation makes the hull side-slip
    hard = run_observed(DynamicsModel(p, 100.0), np.full(30, 1.0), np.full(30, 1.0),
                        np.full(30, 0.2), observer_gain(0.01, 0.01))
    assert np.all(hard[:, 5] == 0.2)         # gain 1: the state is the gyro after each step
    assert observer_gain(0.01, 0.0) == 0.0 and observer_gain(0.01, 0.001) == 1.0


def _with_gyro(data, scale, bias_radps=0.0, noise_radps=0.01, seed=3, rate_hz=100.0):
    """The simulator bag (no IMU) with a gyro made from its truth yaw rate (interpolated to
    ``rate_hz``): reading = truth / scale + bias + white noise."""
    rng = np.random.default_rng(seed)
    tr = data.truth
    t_ns = np.arange(tr.t_ns[0], tr.t_ns[-1], int(NS / rate_hz), dtype=np.int64)
    w = np.interp((t_ns - tr.t_ns[0]) / NS, (tr.t_ns - tr.t_ns[0]) / NS, tr.yaw_rate_radps())
    return dataclasses.replace(data, gyro=Samples(
        t_ns, w / scale + bias_radps + noise_radps * rng.standard_normal(w.size)))


def test_gyro_scale_is_fitted_against_the_truth_heading():
    settings = NodeSettings()
    data = _with_gyro(read_bag(PEER / "general"), 1.05)
    run = prepare(data, 100.0, 5.0, settings)
    t_ns, w, _ = corrected_gyro(data, settings)
    scale = fit_gyro_scale([run], [gyro_per_row(run, t_ns, w, 100.0)], 100.0)
    assert scale == pytest.approx(1.05, abs=0.01)
    straight = _with_gyro(read_bag(PEER / "stop_and_go"), 1.05)
    run = prepare(straight, 100.0, 5.0, settings)
    t_ns, w, _ = corrected_gyro(straight, settings)
    assert fit_gyro_scale([run], [gyro_per_row(run, t_ns, w, 100.0)], 100.0) == 1.0


def test_gyro_aided_rows_follow_the_truth_heading_on_the_simulator():
    """With a gyro from the truth (bias 0.01 rad/s seen while standing at the start: the bias
    estimate removes it) the fused heading stays within 2.5° of the truth through the
    drive's pivots (the synthetic gyro is the truth's own 20 Hz finite-difference rate, which smears
    each step change of the pivot over a sample)."""
    settings = NodeSettings()
    data = _with_gyro(read_bag(PEER / "pivot"), 1.0, bias_radps=0.01)
    run = prepare(data, 100.0, 0.0, settings, stale_samples=True)
    t_ns, w, bias = corrected_gyro(data, settings)
    assert bias == pytest.approx(0.01, abs=0.003)
    w_rows = gyro_per_row(run, t_ns, w, 100.0)
    for kernel in ("kinematic", "dynamics"):
        rows = imu_rows(Parameters(), run, w_rows, kernel, 100.0, 0.05)[run.idx]
        err = np.degrees(np.abs((rows[:, 2] - rows[0, 2]) - (run.yaw - run.yaw[0])))
        assert err.max() < 2.5, (kernel, err.max())
    assert NS == 1_000_000_000


MARMOTTE = Path(__file__).resolve().parent / "data" / "marmotte_boreal"


def test_the_nodes_stepping_with_the_gyro_is_the_offline_twin():
    """heading_source imu through FixedRateStepper (what the node and replay run) gives the
    same trajectories as the offline rows of evaluate, to rounding, on a real tracked drive."""
    from gyrotwin import gyro_twin

    from trackdyn_odom.tools.metrics.replay import replay
    from trackdyn_odom.tools.io.paramfile import load

    params, _ = load(Path(__file__).resolve().parents[1] / "config" / "marmotte.yaml")
    data = read_bag(MARMOTTE / "marmotte_boreal_run2_part1")
    twin = gyro_twin(data, params, NodeSettings(heading_source="imu", imu_yaw_scale=1.02), 1.02)
    for kernel, rows in twin.offline.items():
        assert np.abs(rows[twin.at[twin.ok], :3] - twin.node[kernel][:, :3]).max() < 1e-9, \
            kernel
    ok, res = twin.ok, twin.live
    plain = replay(data, params, 100.0, 0.5, 30.0, NodeSettings())
    assert np.abs(plain.kinematic[ok, 2] - res.kinematic[ok, 2]).max() > 0.1   # it matters


def test_a_bad_or_silent_gyro_falls_back_to_the_models_heading_continuously():
    from trackdyn_odom.model.stepping import FixedRateStepper

    cfg = NodeSettings(heading_source="imu")
    st = FixedRateStepper(Parameters(), 100.0, 0.5, cfg)
    dt = NS // 100
    poses = []
    for i in range(1, 401):                    # 4 s: speeds at 50 Hz, gyro at 100 Hz
        t = i * dt
        if i % 2 == 0:
            st.add_sample(t, 0, 1.0)
            st.add_sample(t, 1, 1.2)
        if i < 150 or i > 250:                 # 1 s without readings in between
            assert st.add_gyro(t, 0.3) == ""
        st.advance_to(t)
        poses.append(st.state_of("kinematic"))
        if i == 140:
            assert st.gyro_used
        if i == 240:
            assert not st.gyro_used            # stale: the model's own yaw rate
    p = np.array(poses)
    assert np.abs(np.diff(p[:, 0])).max() < 0.02 and np.abs(np.diff(p[:, 2])).max() < 0.01
    w_model = st.kinematic.twist[2]
    assert st.state_of("kinematic")[5] == pytest.approx(0.3)     # back on the gyro
    assert abs(w_model - 0.3) > 0.01
    assert st.add_gyro(401 * dt, float("nan")) == "not_finite"
    assert st.add_gyro(402 * dt, 50.0) == "saturated"
    assert st.add_gyro(403 * dt, 9.0) == "jump"
    assert st.gyro is not None and st.gyro.refused == {"not_finite": 1, "saturated": 1,
                                                       "jump": 1}
    model_only = FixedRateStepper(Parameters(), 100.0, 0.5)
    assert model_only.add_gyro(dt, 0.3) == "unused"


# -- the bias only from a measured standstill, glitches never a baseline ------------------------

def test_no_bias_is_learnt_before_the_tracks_report_or_from_a_steady_turn():
    """Before: speeds that were never received counted as standstill, so 3 s of a steady
    0.5 rad/s turn before the speed driver came up became a 0.5 rad/s bias; and any quiet
    standstill reading was taken, however large."""
    bias = GyroBias()
    t = 0
    for _ in range(300):                        # 3 s turning, no track speed known (NaN)
        t += 10_000_000
        bias.update(t, 0.5, math.nan, math.nan)
    assert not bias.known and bias.bias_radps == 0.0
    for _ in range(300):                        # tracks measured still, gyro steady at 0.5
        t += 10_000_000
        bias.update(t, 0.5, 0.0, 0.0)
    assert not bias.known and bias.bias_radps == 0.0 and bias.implausible > 0
    for _ in range(200):                        # a real bias at a real standstill: learnt
        t += 10_000_000
        bias.update(t, 0.03, 0.0, 0.0)
    assert bias.known and bias.bias_radps == pytest.approx(0.03)


def test_the_stepper_knows_a_speed_only_from_a_fresh_sample():
    from trackdyn_odom.model.stepping import FixedRateStepper

    cfg = NodeSettings(heading_source="imu", input_timeout_s=0.5)
    st = FixedRateStepper(Parameters(), 100.0, cfg.input_timeout_s, cfg)
    for k in range(300):                        # the gyro before any track speed
        st.add_gyro(k * 10_000_000, 0.5)
    assert not st.gyro.bias.known
    st.add_sample(3 * NS, 0, 0.0)
    st.add_sample(3 * NS, 1, 0.0)
    st.advance_to(3 * NS)
    for k in range(300, 600):                   # tracks still (fresh for 0.5 s), then stale
        st.add_gyro(k * 10_000_000, 0.01)
    assert st.gyro.bias.known and st.gyro.bias.still_s < 0.6


def test_a_glitch_of_two_readings_or_an_alternating_level_never_becomes_the_baseline():
    """Before: a refusal dropped the jump filter's baseline, so the second of two 15 rad/s
    readings was taken and the good 0.8 after it refused."""
    g = GyroInput(max_jump_radps=5.0, timeout_s=0.2)
    t = 0

    def add(w):
        nonlocal t
        t += 5_000_000
        return g.add(t, w, 1.0, 1.0)

    assert add(0.8) == ""
    assert [add(15.0), add(15.0), add(0.8), add(0.8)] == ["jump", "jump", "", ""]
    assert [add(w) for w in (6.5, 0.8) * 20] == ["jump", ""] * 20
    assert g.refused["jump"] == 22
    # a level that stays (a gyro that really changed) is taken after 3 consistent readings
    assert [add(7.0), add(7.1), add(7.0), add(7.05)] == ["jump", "jump", "", ""]
    # after a gap longer than the timeout any rate is taken at once
    t += 300_000_000
    assert add(0.2) == ""


def test_the_offline_twin_learns_no_bias_before_the_tracks_report():
    """corrected_gyro (evaluate's gyro rows) follows the node's rule: the same bag with 3 s
    of a 0.5 rad/s gyro before the first track speed gives no bias."""
    t_g = np.arange(0, 600) * 10_000_000
    w = np.where(t_g < 3 * NS, 0.5, 0.0)
    t_u = np.arange(300, 600) * 10_000_000
    data = type("Bag", (), {})()
    data.gyro = Samples(t_g, w)
    data.left = Samples(t_u, np.full(t_u.size, 1.0))
    data.right = Samples(t_u, np.full(t_u.size, 1.0))
    _, out, final = corrected_gyro(data, NodeSettings())
    assert final == 0.0 and np.allclose(out[t_g >= 3 * NS], 0.0)

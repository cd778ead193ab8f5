"""The propagated pose covariance: the textbook recursion, its growth, and honest 95 % ellipses
on held-out Warthog drives after calibration."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.model.covariance import (CHI2_2D_95, COV_MAX, PoseCovariance,
                                            inside_ellipse_95)
from trackdyn_odom.model.models import KinematicModel
from trackdyn_odom.model.parameters import NodeSettings
from trackdyn_odom.model.stepping import NS, FixedRateStepper

REPO = Path(__file__).resolve().parents[1]
DRIVES = REPO / "test" / "data" / "warthog_drive"


def reference(rows, pose0, p0, density, dt, half_tread):
    """P <- F P F^T + G S G^T dt, written out with matrices."""
    p = p0.copy()
    prev = np.asarray(pose0, dtype=float)
    out = []
    for r in rows:
        d = r[:2] - prev[:2]
        f = np.eye(3)
        f[0, 2], f[1, 2] = -d[1], d[0]
        thm = 0.5 * (prev[2] + r[2])
        g = np.zeros((3, 3))
        g[:2, :2] = [[math.cos(thm), -math.sin(thm)], [math.sin(thm), math.cos(thm)]]
        g[2, 2] = 1.0
        moving = abs(r[3]) + abs(r[4]) + half_tread * abs(r[5]) >= 0.01
        p = f @ p @ f.T + (g @ np.diag(density) @ g.T * dt if moving else 0.0)
        out.append(p.copy())
        prev = r[:3]
    return np.array(out)


def test_the_kernel_is_the_textbook_recursion(sand):
    rng = np.random.default_rng(3)
    n = 400
    ul = np.repeat(rng.uniform(-3, 3, n // 20), 20)
    ur = np.repeat(rng.uniform(-3, 3, n // 20), 20)
    ul[100:140] = ur[100:140] = 0.0                       # a standstill
    rows = KinematicModel(sand.replace({"kinematic.icr_longitudinal_m": 0.3,
                                        "kinematic.model": "icr"}), 100.0).run(ul, ur)
    var = [0.02, 0.005, 1e6, 1e6, 1e6, 0.003]
    cov = PoseCovariance([1e-4, 2e-4, 1e6, 1e6, 1e6, 1e-3], var, 0.7, 0.01, 0.82)
    got = cov.history(rows)
    want = reference(rows, (0, 0, 0), np.diag([1e-4, 2e-4, 1e-3]),
                     2 * 0.7 * np.array([0.02, 0.005, 0.003]), 0.01, 0.82)
    assert np.allclose(got, want, rtol=1e-10, atol=1e-15)
    assert np.array_equal(got[139], got[100])              # no growth while standing
    assert np.all(np.linalg.eigvalsh(got) > 0)


def augmented_reference(rows, density, scale_sd, scale_tau_s, dt, half_tread):
    """The pose covariance as an EKF on (x, y, θ, s_v, s_ω) would propagate it, written out with
    5x5 matrices: s first-order Gauss–Markov (ρ = e^(-dt/T), stationary variance σ²), the step
    scaled by 1 + s_v and its heading change by 1 + s_ω (the step turned by the heading error at
    its middle). Returns the (x, y, θ) block after each step."""
    rho = math.exp(-dt / scale_tau_s)
    p = np.zeros((5, 5))
    p[3, 3], p[4, 4] = np.square(scale_sd)
    prev = np.zeros(3)
    out = []
    for r in rows:
        d = r[:2] - prev[:2]
        dth = r[2] - prev[2]
        f = np.eye(5)
        f[0, 2], f[1, 2] = -d[1], d[0]
        f[0, 3], f[1, 3] = d[0], d[1]                       # the step scales with 1 + s_v
        f[0, 4], f[1, 4], f[2, 4] = -d[1] * dth / 2, d[0] * dth / 2, dth
        f[3, 3] = f[4, 4] = rho
        q = np.zeros((5, 5))
        q[3, 3], q[4, 4] = np.square(scale_sd) * (1 - rho ** 2)
        if abs(r[3]) + abs(r[4]) + half_tread * abs(r[5]) >= 0.01:
            thm = 0.5 * (prev[2] + r[2])
            g = np.zeros((5, 3))
            g[:2, :2] = [[math.cos(thm), -math.sin(thm)], [math.sin(thm), math.cos(thm)]]
            g[2, 2] = 1.0
            q += g @ np.diag(density) @ g.T * dt
        p = f @ p @ f.T + q
        out.append(p[:3, :3].copy())
        prev = r[:3]
    return np.array(out)


def _drive(sand, seconds, seed, turn=0.0):
    rng = np.random.default_rng(seed)
    n = int(seconds)
    ul = np.repeat(rng.uniform(-3, 3, n) - turn, 100)
    ur = np.repeat(rng.uniform(-3, 3, n) + turn, 100)
    ul[200:260] = ur[200:260] = 0.0                       # a standstill
    return ul, ur


@pytest.mark.parametrize("scale_tau_s", [math.inf, 5.0])
def test_the_scale_error_is_an_augmented_state(sand, scale_tau_s):
    """To first order the drive-long scale error (constant, or Gauss–Markov with T) gives the
    covariance of the EKF with the scale errors as states: exactly for the speed's, which is
    linear, and to O(σ_ω² Θ²) for the yaw rate's."""
    ul, ur = _drive(sand, 30, 4)
    rows = KinematicModel(sand, 100.0).run(ul, ur)
    var = [0.02, 0.005, 1e6, 1e6, 1e6, 0.003]
    density = 2 * 0.7 * np.array([0.02, 0.005, 0.003])
    for scale, rtol in (((0.05, 0.0), 1e-9), ((0.05, 1e-4), 1e-5)):
        got = PoseCovariance([0.0] * 6, var, 0.7, 0.01, 0.82, scale, scale_tau_s).history(rows)
        want = augmented_reference(rows, density, scale, scale_tau_s, 0.01, 0.82)
        assert np.allclose(got, want, rtol=rtol, atol=1e-12), scale
        noise, part = PoseCovariance([0.0] * 6, var, 0.7, 0.01, 0.82, scale,
                                     scale_tau_s).parts(rows)
        assert np.allclose(noise + part, got, rtol=1e-12, atol=1e-15)


def _turned(rows, factor, dt):
    """The positions of a vehicle with the body velocity of ``rows`` whose yaw rate is
    ``factor`` times theirs (a tread 1 / factor as wide), integrated at the heading's middle."""
    th = np.cumsum(factor * rows[:, 5] * dt)
    mid = th - 0.5 * factor * rows[:, 5] * dt
    c, sn = np.cos(mid), np.sin(mid)
    vx, vy = c * rows[:, 3] - sn * rows[:, 4], sn * rows[:, 3] + c * rows[:, 4]
    return np.stack([np.cumsum(vx * dt), np.cumsum(vy * dt)], axis=1)


def _inside(err, cov):
    return np.array([e @ np.linalg.solve(c[:2, :2], e) for e, c in zip(err, cov)]) <= CHI2_2D_95


def test_a_large_tread_error_gives_an_ellipse_around_the_arc(sand):
    """Drives whose true tread is off by s ~ N(0, 0.2²), with hundreds of degrees of net turn:
    σ_ω Θ passes π, where a linearised heading error puts the position error on a line. The
    published ellipse (the Gauss–Hermite nodes turned exactly) holds about 90 % of the drives'
    positions (the arc is not Gaussian: a 95 % quantile of it is wider); the EKF's almost none."""
    ul, ur = _drive(sand, 60, 6, turn=0.6)
    model = KinematicModel(sand, 100.0).run(ul, ur)
    half = 0.5 * sand.vehicle.tread_m
    var = [1e-10, 1e-10, 1e6, 1e6, 1e6, 1e-10]
    cov = PoseCovariance([0.0] * 6, var, 1e-3, 0.01, half, (0.0, 0.2)).history(model)
    lin = augmented_reference(model, np.full(3, 2e-13), (0.0, 0.2), math.inf, 0.01, half)
    assert abs(model[-1, 2]) > 4 * math.pi / 0.2 / 2          # σ_ω Θ > 2π at the end
    rng = np.random.default_rng(8)
    keep = slice(100, None, 100)                             # once a second
    inside, inside_lin = [], []
    for s in 0.2 * rng.standard_normal(200):
        truth = _turned(model, 1 + s, 0.01)
        err = (truth - model[:, :2])[keep]
        inside.append(_inside(err, cov[keep]))
        inside_lin.append(_inside(err, lin[keep]))
    frac, frac_lin = np.mean(inside), np.mean(inside_lin)
    assert 0.88 <= frac <= 0.99, frac
    assert frac_lin < frac - 0.1, (frac_lin, frac)


@pytest.mark.parametrize("spread_rad", [5.0, 10.0, 5 * math.pi, 30.0])
def test_a_heading_made_unknown_does_not_alias(spread_rad):
    """Pivot in place until the yaw-rate scale error has spread the heading by σ_ω Θ, then
    drive 10 m straight: the position error (R(s Θ) − I) Δp has total variance
    200 (1 − e^(−σ² Θ² / 2)) m². It holds at every spread: past 8 rad the heading counts as
    unknown (its variance stays (8 rad)²) rather than the nodes aliasing to nearly 0."""
    sd, dt = 0.2, 0.01
    theta = spread_rad / sd
    n_turn, n_drive = 2000, 1000
    th = np.concatenate([np.linspace(0, theta, n_turn + 1)[1:], np.full(n_drive, theta)])
    dist = np.concatenate([np.zeros(n_turn), np.arange(1, n_drive + 1) * dt])
    rows = np.zeros((th.size, 6))
    rows[:, 0], rows[:, 1], rows[:, 2] = dist * math.cos(theta), dist * math.sin(theta), th
    rows[:n_turn, 5] = theta / (n_turn * dt)
    rows[n_turn:, 3] = 1.0
    cov = PoseCovariance([0.0] * 6, [1e-12] * 6, 1e-3, dt, 0.5, (0.0, sd)).history(rows)
    want = 200.0 * (1.0 - math.exp(-0.5 * spread_rad ** 2))
    assert np.trace(cov[-1, :2, :2]) == pytest.approx(want, rel=0.02)
    assert cov[n_turn - 1, 2, 2] == pytest.approx(min(spread_rad, 8.0) ** 2, rel=1e-6)


def test_a_tread_off_by_one_sigma_is_one_sigma_away(sand):
    """A drive whose true tread is 10 % wider than the model's turns 1/1.1 as fast: with that
    yaw-rate scale error and negligible twist noise, its heading error is one σ and its
    position error about one σ away (squared Mahalanobis ≈ 1; the error's arc bends away from
    the ellipse's axis), inside the 95 % ellipse."""
    rng = np.random.default_rng(5)
    ul = np.repeat(rng.uniform(0.5, 2.5, 40), 100)
    ur = np.repeat(rng.uniform(0.5, 2.5, 40), 100)
    model = KinematicModel(sand, 100.0).run(ul, ur)
    truth = KinematicModel(sand.replace({"vehicle.tread_m": 1.1 * sand.vehicle.tread_m}),
                           100.0).run(ul, ur)
    s = 1 / 1.1 - 1                                           # truth ω = (1 + s) model ω
    cov = PoseCovariance([0.0] * 6, [1e-12] * 6, 1e-3, 0.01, 0.5 * sand.vehicle.tread_m,
                         (0.0, abs(s))).history(model)
    err = truth[:, :2] - model[:, :2]
    d2 = np.array([e @ np.linalg.pinv(c[:2, :2], rcond=1e-9) @ e for e, c in zip(err, cov)])
    heading = np.abs(model[:, 2]) > 0.3                    # once the turn means anything
    assert 0.5 < np.median(d2[heading]) < 2.0, np.median(d2[heading])
    assert np.all(d2[heading] < CHI2_2D_95)                 # inside the 95 % ellipse throughout
    assert (truth[-1, 2] - model[-1, 2]) ** 2 == pytest.approx(cov[-1, 2, 2], rel=0.01)


def stepper_drive(sand, rate_hz, seconds, ul, ur, **cfg):
    st = FixedRateStepper(sand, rate_hz, 0.5, NodeSettings(**cfg))
    t = np.arange(int(seconds * 50)) / 50.0
    for ti in t:
        st.add_sample(int(ti * NS), 0, ul)
        st.add_sample(int(ti * NS), 1, ur)
    st.advance_to(int(seconds * NS))
    return st


def test_it_grows_with_distance_and_turning_not_with_the_step_rate(sand):
    short = stepper_drive(sand, 100.0, 10.0, 2.0, 2.0).kinematic_cov.matrix
    long = stepper_drive(sand, 100.0, 20.0, 2.0, 2.0).kinematic_cov.matrix
    # heading uncertainty makes the lateral variance grow faster than the distance
    assert long[1, 1] > 4.0 * short[1, 1] and long[0, 0] > 1.9 * short[0, 0]
    turning = stepper_drive(sand, 100.0, 20.0, 1.5, 2.5).kinematic_cov.matrix
    assert turning[0, 0] + turning[1, 1] != pytest.approx(long[0, 0] + long[1, 1], rel=0.05)
    fine = stepper_drive(sand, 400.0, 20.0, 2.0, 2.0).kinematic_cov.matrix
    assert fine == pytest.approx(long, rel=0.02)             # a density, not a per-step noise
    parked = stepper_drive(sand, 100.0, 20.0, 0.0, 0.0).kinematic_cov.matrix
    assert np.allclose(parked, np.diag([1e-6, 1e-6, 1e-6]))  # standing still: no drift
    held = stepper_drive(sand, 100.0, 1e4, 30.0, -30.0, twist_covariance_diagonal=[1e6] * 6,
                         kinematic_twist_covariance_diagonal=[1e6] * 6,
                         kinematic_twist_error_correlation_s=3600.0)
    assert np.all(np.isfinite(held.kinematic_cov.matrix))
    assert np.diag(held.kinematic_cov.matrix).max() <= COV_MAX * (1 + 1e-12)


def test_the_95_percent_ellipse():
    rng = np.random.default_rng(0)
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    err = rng.multivariate_normal([0, 0], cov, 200_000)
    frac = inside_ellipse_95(err, np.broadcast_to(cov, (err.shape[0], 2, 2))).mean()
    assert frac == pytest.approx(0.95, abs=0.003)
    assert CHI2_2D_95 == pytest.approx(5.991, abs=1e-3)


@pytest.mark.heavy
def test_calibrated_ellipses_are_honest_on_the_other_day(tmp_path, cli_cmd):
    """Calibrate on the 2024-07-18 drives, replay the 2024-07-29 ones: the fraction of truth
    positions inside the published 95 % ellipse, over all test bags, is in [0.8, 0.99] for
    both models (neither overconfident nor useless)."""
    out = tmp_path / "w18.yaml"
    train = sorted(str(p) for p in DRIVES.glob("grass_2024_7_18*"))
    res = subprocess.run([*cli_cmd, "calibrate", *train, "--params",
                          str(REPO / "config" / "warthog.yaml"), "--truth-delay", "0.2",
                          "--output", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "twist_error_correlation_s" in out.read_text()
    inside = {"dynamics": 0.0, "kinematic": 0.0}
    total = 0
    for bag in sorted(DRIVES.glob("grass_2024_7_29*")):
        rep = tmp_path / f"{bag.name}.json"
        res = subprocess.run([*cli_cmd, "replay", str(bag), "--params", str(out),
                              "--truth-delay", "0.2", "--output", str(rep)],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        report = json.loads(rep.read_text())
        n = report["truth_samples"]
        total += n
        for model in inside:
            inside[model] += n * report["models"][model]["position_coverage_95"]
    for model, count in inside.items():
        assert 0.8 <= count / total <= 0.99, (model, count / total)

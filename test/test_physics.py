"""Physics of the dynamics model: symmetries, rest, steady turning, load transfer, tension.

Each test states a property the model of doc/model.md must have; a wrong sign, a lost term or a
broken symmetry in the kernels makes one of them fail.
"""
from __future__ import annotations

import numpy as np
import pytest

from trackdyn_odom.model import dynamics as dyn
from trackdyn_odom.tools.simulation import scenarios
from trackdyn_odom.model.models import DynamicsModel, KinematicModel, pack_constants, quadrature
from trackdyn_odom.model.parameters import Parameters


def run(params, ul, ur, rate_hz=100.0):
    return DynamicsModel(params, rate_hz).run(ul, ur)


def test_straight_driving_gives_no_yaw_at_all(sand):
    _, u, _ = scenarios.start_stop()
    out = run(sand, u, u)
    assert np.abs(out[:, 2]).max() == 0.0          # heading, exactly (not merely < 1e-9 rad)
    assert np.abs(out[:, [1, 4, 5]]).max() == 0.0  # y, v_y, omega
    assert out[:, 0].max() > 50.0                  # and it did drive


def test_mirror_symmetry_is_exact(sand):
    _, ul, ur = scenarios.random_steps(20.0, seed=7)
    a = run(sand, ul, ur)
    b = run(sand, ur, ul)
    np.testing.assert_array_equal(a[:, [0, 3]], b[:, [0, 3]])
    np.testing.assert_array_equal(a[:, [1, 2, 4, 5]], -b[:, [1, 2, 4, 5]])
    assert np.abs(a[:, 2]).max() > 1.0


def test_rest_stays_at_rest(sand):
    out = run(sand, np.zeros(500), np.zeros(500))
    assert np.all(out == 0.0)


def test_vehicle_comes_to_rest_after_a_stop(sand):
    ul = np.r_[np.full(500, 3.0), np.zeros(800)]
    ur = np.r_[np.full(500, 2.0), np.zeros(800)]
    out = run(sand, ul, ur)
    assert np.abs(out[-1, 3:]).max() < 1e-6
    assert np.abs(np.diff(out[-100:, :3], axis=0)).max() < 1e-8   # pose no longer moves


def test_speed_never_exceeds_the_tracks(sand):
    _, ul, ur = scenarios.random_steps(60.0, seed=3)
    out = run(sand, ul, ur)
    assert np.hypot(out[:, 3], out[:, 4]).max() <= 5.0 * 1.01


def test_drives_forward_and_backward_symmetrically(sand):
    """The default layout is symmetric front-to-back, so negating both track speeds reflects
    the drive: (X, Y, theta) -> (-X, Y, -theta), to the integrator's accuracy (the element sums
    run in the other order)."""
    _, ul, ur = scenarios.reverse()
    a = run(sand, ul, ur)
    b = run(sand, -ul, -ur)
    np.testing.assert_allclose(b[:, 0], -a[:, 0], atol=1e-3)
    np.testing.assert_allclose(b[:, 1], a[:, 1], atol=1e-3)
    np.testing.assert_allclose(b[:, 2], -a[:, 2], atol=1e-4)
    assert abs(a[:, 2]).max() > 0.5


def steady_circle(params, speed, delta, seconds=40.0):
    n = int(seconds * 100)
    m = DynamicsModel(params)
    out = m.run(np.full(n, speed - delta / 2), np.full(n, speed + delta / 2))
    return m, out


def test_steady_circle_converges_to_steady_yaw_rate_and_radius(sand):
    _, out = steady_circle(sand, 2.6, 0.6)
    last = out[-1500:]                         # the last 15 s
    omega = last[:, 5]
    assert omega.std() < 1e-9 * abs(omega.mean()) + 1e-12
    assert omega.mean() > 0                    # u_r > u_l turns left (REP-103)
    # the path is a circle about a fixed centre with radius |v|/omega
    speed = np.hypot(last[:, 3], last[:, 4]).mean()
    radius = speed / omega.mean()
    heading = last[:, 2] + np.arctan2(last[:, 4], last[:, 3])
    cx = last[:, 0] - radius * np.sin(heading)
    cy = last[:, 1] + radius * np.cos(heading)
    assert np.ptp(cx) < 1e-3 and np.ptp(cy) < 1e-3
    # the tracks slip: the vehicle turns less than the kinematic model says (doc/model.md 7)
    kin = KinematicModel(sand).run(np.full(10, 2.3), np.full(10, 2.9))
    assert 0 < omega.mean() < kin[-1, 5]


def test_tighter_turns_load_the_outer_track_more(sand):
    diffs = []
    for delta in (0.4, 0.8, 1.6):
        m, out = steady_circle(sand, 3.0, delta, seconds=30.0)
        f = m.forces(3.0 - delta / 2, 3.0 + delta / 2)
        n_l, n_r = f["track_load_n"]
        assert n_r > n_l                       # left turn: the right track is outside
        assert f["ay_mps2"] == pytest.approx(out[-1, 3] * out[-1, 5], rel=1e-4)  # centripetal
        diffs.append(n_r - n_l)
    assert diffs[0] < diffs[1] < diffs[2]
    m, _ = steady_circle(sand, 3.0, -0.8, seconds=30.0)
    n_l, n_r = m.forces(3.4, 2.6)["track_load_n"]
    assert n_l - n_r == pytest.approx(diffs[1], rel=1e-9)   # right turn mirrors it


def test_loads_are_consistent_with_the_accelerations_they_cause(sand):
    m = DynamicsModel(sand)
    m.run(np.r_[np.zeros(50), np.full(60, 3.0)], np.r_[np.zeros(50), np.full(60, 4.5)])
    f = m.forces(3.0, 4.5)
    vx, vy, om = m.twist
    assert f["ax_mps2"] == pytest.approx(f["accel"][0] - vy * om, rel=1e-6, abs=1e-9)
    assert f["ay_mps2"] == pytest.approx(f["accel"][1] + vx * om, rel=1e-6, abs=1e-9)
    w = f["wheel_load_n"]
    # Eq. 18 per track, and forward acceleration loads the rear wheels
    np.testing.assert_allclose(w.sum(axis=1), f["track_load_n"], rtol=1e-9)
    assert f["track_load_n"].sum() == pytest.approx(13000 * 9.81)
    assert f["ax_mps2"] > 0.5 and np.all(np.diff(w[0]) > 0) and np.all(np.diff(w[1]) > 0)


@pytest.mark.parametrize("layout", [None, (1.25, 0.5, -0.3, -1.2)])
def test_tension_keeps_track_loads_and_pitch_moment(layout):
    p = Parameters().replace({"vehicle.approach_angle_deg": 20.0,
                              "vehicle.departure_angle_deg": 12.0,
                              "vehicle.road_wheel_x_m": layout})
    prm = pack_constants(p)
    xw, _, _ = quadrature(p)
    cb, tl = prm[dyn.I_CB], prm[dyn.I_TANPHI_L]

    def loads(fxl, fxr, ax=0.4, ay=-0.7):
        pc, nload = np.zeros((2, xw.size)), np.zeros(2)
        dyn.wheel_loads(prm, xw, ax, ay, fxl, fxr, pc, nload)
        return (pc - cb) / tl

    base = loads(0.0, 0.0)
    pulled = loads(30000.0, -20000.0)        # left track drives, right track brakes
    np.testing.assert_allclose(pulled.sum(axis=1), base.sum(axis=1), rtol=1e-12)
    assert (pulled * xw).sum() == pytest.approx((base * xw).sum(), rel=1e-12, abs=1e-6)
    # the pulled front run of the left track and the rear run of the right take load off
    # their end wheels: relative to the linear redistribution, those wheels carry less
    change = pulled - base
    assert change[0, 0] < change[0, 1] and change[1, -1] < change[1, -2]
    assert not np.allclose(change, 0.0)


def test_tension_off_by_default(sand):
    prm = pack_constants(sand)
    xw, _, _ = quadrature(sand)
    pc_a, pc_b, n = np.zeros((2, 4)), np.zeros((2, 4)), np.zeros(2)
    dyn.wheel_loads(prm, xw, 0.3, 0.2, 0.0, 0.0, pc_a, n)
    dyn.wheel_loads(prm, xw, 0.3, 0.2, 40000.0, -40000.0, pc_b, n)
    np.testing.assert_array_equal(pc_a, pc_b)


@pytest.mark.parametrize("state", [(2.0, 0.05, 0.3), (0.4, -0.3, -0.9), (-1.2, 0.02, 0.1),
                                   (0.001, 0.0, 0.0005)])
@pytest.mark.parametrize("literal", [False, True])
def test_analytic_jacobian_matches_finite_differences(state, literal):
    p = Parameters().replace({"model.shear_displacement":
                              "longitudinal" if literal else "resultant"})
    prm = pack_constants(p)
    xw, xp, wp = quadrature(p)
    pc = np.full((2, 4), prm[dyn.I_CB] + 30000.0 * prm[dyn.I_TANPHI_L])
    pc[1] *= 1.1
    nload = np.array([60000.0, 67000.0])
    ul, ur = 1.9, 2.3
    f0, jm = np.zeros(3), np.zeros((3, 3))
    dyn.forces_fixed_loads(prm, xw, xp, wp, np.array(state), ul, ur, pc, nload, f0, jm)
    num = np.zeros((3, 3))
    for j in range(3):
        h = 1e-7 * max(1.0, abs(state[j]))
        fp, fm, scratch = np.zeros(3), np.zeros(3), np.zeros((3, 3))
        vp, vm = np.array(state, float), np.array(state, float)
        vp[j] += h
        vm[j] -= h
        dyn.forces_fixed_loads(prm, xw, xp, wp, vp, ul, ur, pc, nload, fp, scratch)
        dyn.forces_fixed_loads(prm, xw, xp, wp, vm, ul, ur, pc, nload, fm, scratch)
        num[:, j] = (fp - fm) / (2 * h)
    np.testing.assert_allclose(jm, num, rtol=2e-4, atol=1e-3 * np.abs(num).max())


def test_paper_literal_variant_is_an_option_not_the_default(sand):
    assert sand.model.shear_displacement == "resultant"
    _, ul, ur = scenarios.circle(20.0)
    literal = sand.replace({"model.shear_displacement": "longitudinal"})
    a, b = run(sand, ul, ur), run(literal, ul, ur)
    assert np.all(np.isfinite(b))
    assert abs(a[-1, 2] - b[-1, 2]) > 1e-3


def test_lateral_shear_ratio_changes_turning(sand):
    _, ul, ur = scenarios.circle(20.0)
    iso = run(sand, ul, ur)
    soft = run(sand.replace({"terrain.lateral_shear_ratio": 0.4}), ul, ur)
    assert soft[-1, 5] > iso[-1, 5] > 0       # less lateral resistance turns more


def test_model_refuses_non_finite_inputs(sand):
    m = DynamicsModel(sand)
    with pytest.raises(ValueError, match="finite"):
        m.run([1.0, np.nan], [1.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        m.advance(np.inf, 1.0)
    assert m.pose == (0.0, 0.0, 0.0)


def test_reset_returns_to_origin(sand):
    m = DynamicsModel(sand)
    m.run(np.full(100, 2.0), np.full(100, 3.0))
    m.reset()
    assert m.pose == (0.0, 0.0, 0.0) and m.twist == (0.0, 0.0, 0.0)
    np.testing.assert_array_equal(m.run(np.full(100, 2.0), np.full(100, 3.0)),
                                  DynamicsModel(sand).run(np.full(100, 2.0), np.full(100, 3.0)))

"""The kinematic baselines users already run: diff_drive_controller's multipliers and ICR.

Defaults must reproduce the plain baseline bit for bit; each multiplier must act as its
diff_drive_controller namesake; ICR kinematics must follow Martínez et al.'s equations.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from trackdyn_odom.model.models import KinematicModel
from trackdyn_odom.model.parameters import ParameterError, Parameters
from trackdyn_odom.tools.simulation import scenarios


def plain_baseline(tread_m, ul, ur, dt=0.01):
    """v = (u_l + u_r)/2, omega = (u_r - u_l)/B, exact arcs: doc/model.md 3, the paper's."""
    x = y = th = 0.0
    rows = []
    for a, b in zip(ul, ur):
        v, w = 0.5 * (a + b), (b - a) / tread_m
        th0, dth = th, w * dt
        th1 = th0 + dth
        if abs(dth) < 1e-6:
            thm = th0 + 0.5 * dth
            x += v * dt * math.cos(thm)
            y += v * dt * math.sin(thm)
        else:
            r = v / w
            x += r * (math.sin(th1) - math.sin(th0))
            y -= r * (math.cos(th1) - math.cos(th0))
        th = th1
        rows.append((x, y, th, v, 0.0, w))
    return np.array(rows)


def test_defaults_reproduce_the_plain_baseline_exactly(sand):
    _, ul, ur = scenarios.random_steps(30.0, seed=11)
    out = KinematicModel(sand).run(ul, ur)
    # to the last bits only: the kernel takes sin and cos from detmath (fdlibm, the same bits on
    # every CPU), the reference from numpy, which may differ from it in the last bit
    np.testing.assert_allclose(out, plain_baseline(sand.vehicle.tread_m, ul, ur), rtol=1e-13,
                               atol=1e-13)


def test_tread_multiplier_scales_the_tread_like_wheel_separation_multiplier(sand):
    ul, ur = np.full(200, 1.0), np.full(200, 2.0)
    p = sand.replace({"kinematic.tread_multiplier": 1.875})
    out = KinematicModel(p).run(ul, ur)
    assert out[-1, 5] == pytest.approx(1.0 / (1.64 * 1.875))
    assert out[-1, 3] == pytest.approx(1.5)


def test_speed_multipliers_scale_each_side(sand):
    p = sand.replace({"kinematic.left_speed_multiplier": 0.9,
                      "kinematic.right_speed_multiplier": 1.1})
    out = KinematicModel(p).run(np.full(10, 2.0), np.full(10, 2.0))
    assert out[-1, 3] == pytest.approx(0.5 * (1.8 + 2.2))
    assert out[-1, 5] == pytest.approx((2.2 - 1.8) / 1.64)


def test_icr_with_the_tread_positions_is_the_plain_baseline(sand):
    _, ul, ur = scenarios.random_steps(20.0, seed=3)
    icr = KinematicModel(sand.replace({"kinematic.model": "icr"})).run(ul, ur)
    np.testing.assert_allclose(icr, KinematicModel(sand).run(ul, ur), atol=1e-9)


def test_icr_follows_martinez(sand):
    y_l, y_r, x_v = 1.2, -0.9, 0.3
    p = sand.replace({"kinematic.model": "icr", "kinematic.icr_left_m": y_l,
                      "kinematic.icr_right_m": y_r, "kinematic.icr_longitudinal_m": x_v})
    ul, ur = 1.0, 2.5
    out = KinematicModel(p).run(np.full(300, ul), np.full(300, ur))
    w = (ur - ul) / (y_l - y_r)
    assert out[-1, 5] == pytest.approx(w)
    assert out[-1, 3] == pytest.approx((ur * y_l - ul * y_r) / (y_l - y_r))
    assert out[-1, 4] == pytest.approx(-x_v * w)
    # the tracks' ground points at y_l, y_r do not slip: v_x - omega*y = u on each side
    assert out[-1, 3] - w * y_l == pytest.approx(ul)
    assert out[-1, 3] - w * y_r == pytest.approx(ur)
    # constant twist: the path is a circle of radius |v|/|omega| about the ICR
    vx, vy = out[-1, 3], out[-1, 4]
    radii = np.hypot(out[:, 0] + vy / w, out[:, 1] - vx / w)     # centre (-v_y, v_x)/omega
    np.testing.assert_allclose(radii, math.hypot(vx, vy) / w, rtol=1e-9)


def test_crossed_icr_positions_are_refused():
    with pytest.raises(ParameterError, match="icr_left_m"):
        Parameters().replace({"kinematic.model": "icr", "kinematic.icr_left_m": -0.5,
                              "kinematic.icr_right_m": 0.5})

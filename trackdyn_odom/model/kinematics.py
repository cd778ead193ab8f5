"""Kinematic differential-drive baseline (MODEL.md section 3): the paper's comparison model.

v_x = (u_l + u_r)/2, v_y = 0, omega = (u_r - u_l)/B, integrated exactly along the arc of each
fixed step (the inputs are held over the step), as diff_drive_controller's odometry does.
"""
from __future__ import annotations

import math

from . import _numba_cache  # noqa: F401  (must precede the @njit(cache=True, error_model="numpy") decorators)
from numba import njit

# State vector: X [m], Y [m], theta [rad], v_x [m/s], v_y [m/s], omega [rad/s].
K_X, K_Y, K_TH, K_VX, K_VY, K_W = range(6)
N_KSTATE = 6


@njit(cache=True, error_model="numpy")
def kinematic_run(state, tread_m, u_l, u_r, dt, out):
    """Advance the kinematic model by ``u_l.size`` steps of ``dt`` seconds.

    state : float64[6] (X, Y, theta, v_x, v_y, omega), updated in place.
    tread_m : track centre-line spacing B [m].
    u_l, u_r : float64[k] track speeds [m/s], held over each step.
    out : float64[k, 6] receives the state after each step, or shape (0, 6).
    """
    write = out.shape[0] > 0
    for k in range(u_l.size):
        v = 0.5 * (u_l[k] + u_r[k])
        w = (u_r[k] - u_l[k]) / tread_m
        th0 = state[K_TH]
        dth = w * dt
        th1 = th0 + dth
        if abs(dth) < 1e-6:
            # second-order midpoint: the exact arc formula loses digits for tiny dtheta
            thm = th0 + 0.5 * dth
            state[K_X] += v * dt * math.cos(thm)
            state[K_Y] += v * dt * math.sin(thm)
        else:
            r = v / w
            state[K_X] += r * (math.sin(th1) - math.sin(th0))
            state[K_Y] -= r * (math.cos(th1) - math.cos(th0))
        state[K_TH] = th1
        state[K_VX] = v
        state[K_VY] = 0.0
        state[K_W] = w
        if write:
            for i in range(6):
                out[k, i] = state[i]

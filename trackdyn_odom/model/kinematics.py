"""Kinematic baseline kernel (doc/model.md section 3): differential drive with multipliers, or ICR.

Body twist from the track speeds, linear in them (see
:class:`trackdyn_odom.model.parameters.KinematicOptions`), integrated exactly along the arc of
each fixed step (the inputs are held over the step), as diff_drive_controller's odometry does.
With the default coefficients (multipliers 1, ``differential``) the arithmetic is exactly that
of the plain baseline v_x = (u_l + u_r)/2, omega = (u_r - u_l)/B.
"""
from __future__ import annotations

from . import _numba_cache  # noqa: F401  (must precede the @njit(cache=True) decorators)
from . import detmath as dm   # sin, cos: the same bits on every CPU
from numba import njit

# State vector: X [m], Y [m], theta [rad], v_x [m/s], v_y [m/s], omega [rad/s].
K_X, K_Y, K_TH, K_VX, K_VY, K_W = range(6)
N_KSTATE = 6
# Coefficient vector: speed multipliers, ICR lateral positions y_l > y_r [m] (differential:
# +-B_eff/2), ICR longitudinal position x_v [m], and 1.0 for the ICR formula of v_x.
C_ML, C_MR, C_YL, C_YR, C_XV, C_ICR = range(6)
N_KCOEF = 6


@njit(cache=True, error_model="numpy")
def kinematic_run(state, coef, u_l, u_r, dt, out):
    """Advance the kinematic model by ``u_l.size`` steps of ``dt`` seconds.

    state : float64[6] (X, Y, theta, v_x, v_y, omega), updated in place.
    coef : float64[N_KCOEF] (models.pack_kinematic).
    u_l, u_r : float64[k] track speeds [m/s], held over each step.
    out : float64[k, 6] receives the state after each step, or shape (0, 6).
    """
    write = out.shape[0] > 0
    y_l = coef[C_YL]
    y_r = coef[C_YR]
    span = y_l - y_r
    icr = coef[C_ICR] != 0.0
    for k in range(u_l.size):
        ul = coef[C_ML] * u_l[k]
        ur = coef[C_MR] * u_r[k]
        w = (ur - ul) / span
        v = (ur * y_l - ul * y_r) / span if icr else 0.5 * (ul + ur)
        vy = -coef[C_XV] * w
        th0 = state[K_TH]
        dth = w * dt
        th1 = th0 + dth
        if abs(dth) < 1e-6:
            # second-order midpoint: the exact arc formula loses digits for tiny dtheta
            thm = th0 + 0.5 * dth
            state[K_X] += v * dt * dm.cos(thm) - vy * dt * dm.sin(thm)
            state[K_Y] += v * dt * dm.sin(thm) + vy * dt * dm.cos(thm)
        else:
            r = v / w
            ry = vy / w
            d_sin = dm.sin(th1) - dm.sin(th0)
            d_cos = dm.cos(th1) - dm.cos(th0)
            state[K_X] += r * d_sin + ry * d_cos
            state[K_Y] += -r * d_cos + ry * d_sin
        state[K_TH] = th1
        state[K_VX] = v
        state[K_VY] = vy
        state[K_W] = w
        if write:
            for i in range(6):
                out[k, i] = state[i]

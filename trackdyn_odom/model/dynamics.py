"""Numba kernels of the steering dynamics model (doc/model.md sections 4-6) and its integrator.

Pure functions over arrays, no ROS and no Python objects: :mod:`trackdyn_odom.model.models`
packs the parameters and holds the state. Axes are REP-103 (x forward, y left, yaw
counter-clockwise); the left track is at ``y = +B/2``, the right at ``y = -B/2``.

Where the paper's equations land:

* shear velocity and displacement, Eqs. 4, 7-9 (doc/model.md 4): :func:`_wheel_sums`
  (``a = v_sx``, ``c = v_sy``, ``e`` is the mean lateral sliding over the contact time);
* shear stress, Eq. 1, and its direction (Eq. 5 replaced by the sliding-velocity direction),
  Eqs. 20-21 integrated per road wheel by Gauss-Legendre: :func:`_wheel_sums`;
* load transfer and track tension, Eqs. 11-19 (rederived in doc/model.md 5): :func:`_wheel_loads`;
* rolling resistance Eq. 22, moments Eqs. 23-24 and motion Eq. 25 (doc/model.md 6): :func:`_derivs`.

Rolling resistance (doc/model.md 10). Eq. 22 takes the sign of the resistance from the *belt* speed
u_sigma, so it pushes the hull backwards whenever the sprocket turns, even with the hull stalled:
where f*N exceeds the available traction (soft clay, f > tan phi) the paper's model drives the
vehicle backwards under forward-turning tracks (measured: 2 m/s on both tracks gave -16 m/s).
Here its sign follows the hull's velocity over the ground at the track, v_x - omega*y_sigma,
smoothed by v_eps (:func:`_rolling_signs`): a resistance opposes motion and cannot create it, a
stalled hull feels none (it now stalls: 2 m/s tracks on that clay give a creep below v_eps).
Where the tracks do not slip the two readings agree: on the Table 2 circles the model's output
is the same (Table 1 alone 4.03 deg/s, sand_calibrated 0.0505 deg/s, as before); the fits, on a
flat K-phi valley, move: held out 0.18 and 0.11 deg/s for the two splits (0.08 and 0.22 before,
0.15 on average both times). doc/model.md, section 10.

Lifted wheels: doc/model.md 5 clips a wheel's load at 0, which loses the lifted wheel's share; here
the loaded wheels of that track are scaled back to its N_side (:func:`_wheel_loads`).

Loads. The loads depend on the accelerations and tractive forces they cause (an algebraic
loop). doc/model.md 5 takes those "from the previous step"; iterating that rule once per step makes
the trajectory depend on the step size, so :func:`_consistent_derivs` solves the rule's fixed
point at every force evaluation instead (the map loads -> forces is affine on each piece, so
one Newton step with its exact Jacobian lands on it).

Integrator. Near u = 0 the shear force is nearly a sign function of the sliding velocity and its
slope reaches ~1e4 1/s (doc/model.md 7), so every outer step (10 ms at 100 Hz) is split into
adaptive sub-steps of ROS34PW2 (Rang & Angermann 2005), an L-stable third-order Rosenbrock-W
method, with the analytic Jacobian of the forces in (v_x, v_y, omega) at fixed loads and its
embedded second-order solution as error estimate (:func:`_ros34pw2_step`). Stiff sticking is
then damped in one step, and the sub-steps shrink only where the sliding velocity changes sign.
Pose (theta, X, Y) is part of the same system (its Jacobian block is closed-form), so heading
follows the stiff yaw transients consistently.

Symmetry. Each track is summed on its own and the two are combined with mirror-exact arithmetic,
so mirrored inputs give bit-for-bit mirrored forces and u_l == u_r gives exactly zero yaw.

Argument groups. The helpers pass their many arrays as a few tuples (numba unpacks them at no
cost): ``geo = (prm, xw, xp2, wp2, tc, xm)`` (constants, layout and this step's contact
geometry), ``inp = (ul, ur)`` (this step's track speeds),
``tol = (atol, rtol)`` and ``work``, the preallocated work arrays of :func:`dynamics_run`.
"""
from __future__ import annotations

import math

import numpy as np

from . import _numba_cache  # noqa: F401  (must precede the @njit(cache=True) decorators)
from . import detmath as dm   # exp, sin, cos, tanh: the same bits on every CPU
from numba import njit

def _helper(**options):
    """@njit for the kernels' helpers: cached, numpy error model (x/0 gives inf, caught by the
    finiteness checks, instead of raising), and without numba's reference counting. The helpers
    allocate nothing and only borrow the arrays of :func:`dynamics_run`, which owns them; the
    atomic increments and decrements on every array argument were 40 % of the run time.

    Only the contact-point helpers are inlined by numba (``inline="always"``: the point loop
    must see their bodies to be vectorised). Numba's inlining types a helper again inside
    every caller; the others are plain calls, which compile in two thirds of the time and
    step faster, with the same bits."""
    options.setdefault("cache", True)
    options.setdefault("error_model", "numpy")
    options["_nrt"] = False
    return njit(**options)


# Indices into the packed constant vector (see models.pack_constants).
I_MASS, I_IZ, I_L, I_B, I_CB, I_TANPHI_L, I_INV_K, I_F, I_KAPPA, I_UMIN, I_VEPS = range(11)
I_SIN_GF, I_SIN_GR, I_ATOL_V, I_ATOL_W, I_RTOL, I_MAXSUB, I_LITERAL, I_G, I_H = range(11, 20)
I_X1, I_X2, I_XBAR, I_LGAIN = range(20, 24)   # road-wheel layout sums, see models.pack_constants
N_CONST = 24

# Indices into the state vector.
S_VX, S_VY, S_W, S_TH, S_X, S_Y = range(6)
S_HNEXT, S_AX, S_AY, S_FXL, S_FXR = range(6, 11)   # integrator memory, previous-step loads
S_NSUB, S_NREJ, S_NFORCED = range(11, 14)          # diagnostics counters
N_STATE = 14

# Columns of the per-wheel sums produced by _wheel_sums (unit pressure coefficient).
N_SUMS = 12

def _ros34pw2_tableau():
    """ROS34PW2 (Rang & Angermann 2005, BIT 45:761), in the transformed form u = Gamma k.

    Returns (gamma, a, c, m, e) with stage arguments y + sum_j a_ij u_j, stage equations
    (I/(h gamma) - J) u_i = f(y_i) + sum_j c_ij/h u_j, solution y + sum m_j u_j and error
    estimate sum e_j u_j (third-order solution minus its embedded second-order one).
    """
    g = 4.3586652150845900e-01
    alpha = np.array([[0.0, 0.0, 0.0, 0.0],
                      [8.7173304301691801e-01, 0.0, 0.0, 0.0],
                      [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
                      [0.0, 0.0, 1.0, 0.0]])
    gam = np.array([[g, 0.0, 0.0, 0.0],
                    [-8.7173304301691801e-01, g, 0.0, 0.0],
                    [-9.0338057013044082e-01, 5.4180672388095326e-02, g, 0.0],
                    [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, g]])
    b = np.array([2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00, g])
    bhat = np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 0.5,
                     2.1793326075422950e-01])
    # Gamma^-1 by forward substitution and the products as plain loops in a fixed order, not
    # np.linalg.inv and @: those go through OpenBLAS, whose kernels (chosen by the CPU) round
    # differently, and every step of the integrator carries these coefficients.
    ginv = _lower_inverse(gam)
    a = _matmul(alpha, ginv)
    c = np.tril(-ginv, -1)
    return g, a, c, _vecmat(b, ginv), _vecmat(b - bhat, ginv)


def _lower_inverse(low: np.ndarray) -> np.ndarray:
    """Inverse of a lower-triangular matrix by forward substitution, in Python floats."""
    n = low.shape[0]
    inv = np.zeros((n, n))
    for j in range(n):
        inv[j, j] = 1.0 / float(low[j, j])
        for i in range(j + 1, n):
            acc = 0.0
            for k in range(j, i):
                acc += float(low[i, k]) * float(inv[k, j])
            inv[i, j] = -acc / float(low[i, i])
    return inv


def _matmul(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x @ y summed left to right in Python floats (no BLAS)."""
    out = np.zeros((x.shape[0], y.shape[1]))
    for i in range(x.shape[0]):
        out[i] = _vecmat(x[i], y)
    return out


def _vecmat(v: np.ndarray, y: np.ndarray) -> np.ndarray:
    """v @ y summed left to right in Python floats (no BLAS)."""
    out = np.zeros(y.shape[1])
    for j in range(y.shape[1]):
        acc = 0.0
        for k in range(y.shape[0]):
            acc += float(v[k]) * float(y[k, j])
        out[j] = acc
    return out


GAMMA, ROS_A, ROS_C, ROS_M, ROS_E = _ros34pw2_tableau()
H_MIN_S = 1e-7
_S_EPS = 1e-12    # |v_s| below which the linear-zone limit of tau/|v_s| is used


@_helper(inline="always")
def _contact(u, xp, half_l, umin, tc, xm, side):
    """Contact time t_c(x) [s] and the mean lateral lever (x + x_e)/2 [m] of one track.

    Writes the side's half of tc and xm (2 n q: left points, then right; xp the n q points).
    """
    x_e = half_l if u >= 0.0 else -half_l
    inv_u = 1.0 / max(abs(u), umin)
    o = side * xp.size
    for i in range(xp.size):
        tc[o + i] = abs(x_e - xp[i]) * inv_u
        xm[o + i] = 0.5 * (xp[i] + x_e)


# No fastmath anywhere (it was {contract, arcp, afn, reassoc, nsz} here): reassociation lets
# LLVM split these sums into as many partial sums as the target's vector has lanes, and
# contraction fuses mul+add into FMA where the CPU has it, so the same inputs gave different
# last bits on different CPUs (NUMBA_CPU_NAME=generic against this host), and the calibration's
# flat valleys turned those bits into different fitted parameters. Every operation is now the
# IEEE one in source order, whatever the vector width (test/test_determinism.py).
#
# Speed without reassociation: the per-point terms (an exp, two square roots, a division) are
# one loop over the points with no call, no branch (selects) and no dependence between its
# iterations, which LLVM vectorises as it is (each lane the IEEE operations of one point: the
# same bits at any width); the sums over each wheel's points are then a separate loop in a
# fixed order.
N_TERMS = 12      # rows of the per-point term buffer (the columns of one wheel's sums)
#: exp(-z) is taken as 0 beyond this z (it is below 1e-304 there: 1 - exp(-z) is 1 either
#: way); up to it the branch-free exp_fast is exact to :func:`detmath.exp`'s bits
_Z_MAX = 700.0


@_helper(inline="always")
def _point_terms(al, ar, vy, om, tc, xm, xp2, wp2, inv_k, literal, jac, pt):
    """The shear-force terms of every contact point of both tracks (left first; see
    :func:`_wheel_sums`) into pt[:, i]: rows 0-2 those of Fx, Fy, x*Fy (to be subtracted),
    rows 3-11 those of their derivatives (to be added). One loop over both tracks: its length
    is a multiple of more vector widths than one track's."""
    half = xp2.size // 2
    for i in range(xp2.size):
        a = al if i < half else ar
        x = xp2[i]
        t = tc[i]
        w = wp2[i]
        xmi = xm[i]
        c = vy + om * x
        e = vy + om * xmi
        q = abs(a) if literal else math.sqrt(a * a + e * e)
        sv = math.sqrt(a * a + c * c)
        tk = t * inv_k
        z = tk * q
        ee = dm.exp_fast(-min(z, _Z_MAX))
        if z > _Z_MAX:
            ee = 0.0
        # 1 - exp(-z) without cancellation for small z (expm1 is several times slower)
        g = z * (1.0 - z * (0.5 - z * (1.0 / 6.0))) if z < 1e-4 else 1.0 - ee
        big = sv > _S_EPS
        inv_s = 1.0 / sv if big else 0.0
        hh = g * inv_s if big else tk      # lim g/|v_s| as v_s -> 0 with j = t_c*|v_s|
        pt[0, i] = w * hh * a
        pt[1, i] = w * hh * c
        pt[2, i] = w * x * hh * c
        if jac:
            # h = g(q)/|v_s|; derivatives wrt a, c, e (then chained to v_y, omega)
            dgq = tk * ee * inv_s
            sa = 1.0 if a >= 0.0 else -1.0
            pos = q > 0.0
            qa = (sa if literal else a / q) if pos else 0.0
            qe = (0.0 if literal else e / q) if pos else 0.0
            hs3 = hh * inv_s * inv_s
            ha = dgq * qa - hs3 * a
            hc = -hs3 * c
            he = dgq * qe
            fxa = -(hh + a * ha)
            fxc = -a * hc
            fxe = -a * he
            fya = -c * ha
            fyc = -(hh + c * hc)
            fye = -c * he
            pt[3, i] = w * fxa
            pt[4, i] = w * (fxc + fxe)
            pt[5, i] = w * (x * fxc + xmi * fxe)
            pt[6, i] = w * fya
            pt[7, i] = w * (fyc + fye)
            pt[8, i] = w * (x * fyc + xmi * fye)
            pt[9, i] = w * x * fya
            pt[10, i] = w * x * (fyc + fye)
            pt[11, i] = w * x * (x * fyc + xmi * fye)


@_helper()
def _wheel_sums(al, ar, vy, om, tc, xm, xp2, wp2, nq, inv_k, literal, jac, out, pt):
    """Shear-force sums per road wheel of both tracks, for a unit pressure coefficient.

    a = v_sx = v_x - omega*y - u (the same for all elements of a track: al, ar), c = v_y +
    omega*x (v_sy), e = v_y + omega*(x + x_e)/2, so j_x = t_c*a and j_y = t_c*e (doc/model.md 4).
    An element carries dF = -tau*b*dx*(a, kappa*c)/|v_s| with tau = (c0 + p tan phi)(1 -
    exp(-j/K)); the factor (c0 + p tan phi)*b is per wheel and kappa per track, so they are
    applied by the caller. xp2, wp2, tc, xm hold the left track's points, then the right's.

    out[side, s, :] = [Fx, Fy, x*Fy] and, if jac, their derivatives
    [d/da, d/dv_y, d/domega at fixed a]
    for Fx (3:6), Fy (6:9) and x*Fy (9:12). pt (N_TERMS, 2 n q) is work space.
    """
    _point_terms(al, ar, vy, om, tc, xm, xp2, wp2, inv_k, literal, jac, pt)
    nw = out.shape[1]
    nk = N_TERMS if jac else 3
    for side in range(2):
        for s in range(nw):
            o = (side * nw + s) * nq
            for k in range(nk):
                acc = 0.0
                if k < 3:
                    for i in range(o, o + nq):
                        acc -= pt[k, i]
                else:
                    for i in range(o, o + nq):
                        acc += pt[k, i]
                out[side, s, k] = acc


@_helper()
def _tension(prm, xw, tl1, tln, tr1, trn, tens):
    """Wheel-load changes [N] from track tension (Eqs. 11-17 as rederived in doc/model.md 5).

    tl1, tr1 [N] are the loads the pulled front runs take off the first wheels, tln, trn those
    the rear runs take off the last ones. They are put back linearly, k*x_s + d_side, so that each
    track's total load and the pitch moment are unchanged (the general-layout solution of the
    3x3 balance). tens[side, s] is linear in the four t's.
    """
    n = xw.size
    x1 = prm[I_X1]
    x2 = prm[I_X2]
    tl = tl1 + tln
    tr = tr1 + trn
    mt = (tl1 * xw[0] + tln * xw[n - 1]) + (tr1 * xw[0] + trn * xw[n - 1])
    k = (mt - x1 * (tl + tr) / n) / (2.0 * (x2 - x1 * x1 / n))
    dl = (tl - k * x1) / n
    dr = (tr - k * x1) / n
    for s in range(n):
        tens[0, s] = k * xw[s] + dl - (tl1 if s == 0 else 0.0) - (tln if s == n - 1 else 0.0)
        tens[1, s] = k * xw[s] + dr - (tr1 if s == 0 else 0.0) - (trn if s == n - 1 else 0.0)


@_helper()
def _wheel_loads(prm, xw, ax, ay, fxl, fxr, pc, nload, tens):
    """Per-wheel pressure coefficients and per-track normal loads (doc/model.md 5).

    ax, ay [m/s^2] are the body accelerations F/m and fxl, fxr [N] the tracks' shear tractive
    forces that the loads are computed from. Writes pc[side, s] = (c0 + p_s tan phi)*b with
    p_s = W_s/(b*l), W_s = max(0, N_side/n + dN_long,s + dN_tens,side,s) [N]; pc is exactly
    CB where a wheel is unloaded (the test for it in _load_jacobian). nload[side] = N_side [N]
    (Eq. 18); side 0 = left, 1 = right; tens[2, n + 2] is work space.

    Lifted wheels (doc/model.md sections 5 and 10): the plain max(0, .) drops the
    negative share of a wheel the transfer lifts, so that track then carries more than N_side
    (measured: 8 % more with a steep track run; traction rises with the load, and the vehicle
    crept faster than any balance of forces allows, or ran away where the feedback exceeds
    1). Here the loaded wheels of such a track are scaled by N_side / sum W, so each track
    carries its N_side whatever lifts: tens[side, n] receives that factor (1.0 exactly where no
    wheel lifts, which leaves every other result bit for bit as it was), tens[side, n + 1] N.
    """
    n = xw.size
    half = 0.5 * prm[I_MASS] * prm[I_G]
    d = prm[I_MASS] * ay * prm[I_H] / prm[I_B]
    nload[0] = half - d
    nload[1] = half + d
    if prm[I_SIN_GF] != 0.0 or prm[I_SIN_GR] != 0.0:
        # front run pulled when F_x > 0, rear run when F_x < 0
        _tension(prm, xw, fxl * prm[I_SIN_GF] if fxl > 0.0 else 0.0,
                 -fxl * prm[I_SIN_GR] if fxl < 0.0 else 0.0,
                 fxr * prm[I_SIN_GF] if fxr > 0.0 else 0.0,
                 -fxr * prm[I_SIN_GR] if fxr < 0.0 else 0.0, tens)
    else:
        tens[:, :] = 0.0
    gain = prm[I_LGAIN] * ax
    nl = nload[0] / n
    nr = nload[1] / n
    sl = 0.0
    sr = 0.0
    lift_l = False
    lift_r = False
    for s in range(n):
        dlong = gain * (xw[s] - prm[I_XBAR])
        wl = nl + dlong + tens[0, s]
        wr = nr + dlong + tens[1, s]
        if wl < 0.0:
            wl = 0.0
            lift_l = True
        if wr < 0.0:
            wr = 0.0
            lift_r = True
        pc[0, s] = wl                      # loads first; pressure coefficients below
        pc[1, s] = wr
        sl += wl
        sr += wr
    # a lifted wheel's share is carried by the others: each track keeps its N_side
    fl = max(nload[0], 0.0) / sl if lift_l and sl > 0.0 else (0.0 if lift_l else 1.0)
    fr = max(nload[1], 0.0) / sr if lift_r and sr > 0.0 else (0.0 if lift_r else 1.0)
    tens[0, n] = fl
    tens[1, n] = fr
    tens[0, n + 1] = max(nload[0], 0.0)
    tens[1, n + 1] = max(nload[1], 0.0)
    for s in range(n):
        pc[0, s] = prm[I_CB] + (pc[0, s] * fl) * prm[I_TANPHI_L]
        pc[1, s] = prm[I_CB] + (pc[1, s] * fr) * prm[I_TANPHI_L]


@_helper()
def _derivs(prm, sums, pc, nload, trl, trr, vx, vy, om, jac, f, jm, fxt, d):
    """Velocity derivatives f = (dv_x, dv_y, domega) (Eq. 25) and, if jac, df/d(v_x, v_y, omega).

    trl, trr are the smoothed signs of the left and right track's ground speed (the sign in
    Eq. 22, see :func:`_rolling_signs`); with jac, their dependence on (v_x, omega) is in jm.

    fxt[side] receives the shear tractive force F_x of each track [N] (for the tension model);
    d[9] is work space.
    """
    m = prm[I_MASS]
    iz = prm[I_IZ]
    kap = prm[I_KAPPA]
    nw = pc.shape[1]
    fx_t = 0.0
    fy_t = 0.0
    mz_t = 0.0
    for i in range(9):   # dFX/d(vx,vy,w), dFY/d(...), dMZ/d(...)
        d[i] = 0.0
    for side in range(2):
        y = 0.5 * prm[I_B] if side == 0 else -0.5 * prm[I_B]
        fx = 0.0
        fy = 0.0
        mxy = 0.0
        for s in range(nw):
            p = pc[side, s]
            fx += p * sums[side, s, 0]
            fy += p * sums[side, s, 1]
            mxy += p * sums[side, s, 2]
        fy *= kap
        mxy *= kap
        fxt[side] = fx
        tr = trl if side == 0 else trr
        fr = prm[I_F] * nload[side] * tr
        fx_t += fx - fr
        fy_t += fy
        mz_t += (mxy - y * fx) + y * fr
        if jac:
            # fr = f N tanh((v_x - omega y)/v_eps): dfr/dv_x = q, dfr/domega = -y q
            q = prm[I_F] * nload[side] * (1.0 - tr * tr) / prm[I_VEPS]
            a3 = a4 = a5 = b6 = b7 = b8 = c9 = c10 = c11 = 0.0
            for s in range(nw):
                p = pc[side, s]
                a3 += p * sums[side, s, 3]
                a4 += p * sums[side, s, 4]
                a5 += p * sums[side, s, 5]
                b6 += p * sums[side, s, 6]
                b7 += p * sums[side, s, 7]
                b8 += p * sums[side, s, 8]
                c9 += p * sums[side, s, 9]
                c10 += p * sums[side, s, 10]
                c11 += p * sums[side, s, 11]
            # one addition per side and entry: mirrored sides then cancel exactly
            dfx_v = a3 - q                      # dF_x/dv_x of this track, resistance included
            dfx_w = (a5 - y * a3) + y * q       # dF_x/domega
            dfy_w = kap * (b8 - y * b6)
            dmxy_w = kap * (c11 - y * c9)
            d[0] += dfx_v
            d[1] += a4
            d[2] += dfx_w
            d[3] += kap * b6
            d[4] += kap * b7
            d[5] += dfy_w
            d[6] += kap * c9 - y * dfx_v
            d[7] += kap * c10 - y * a4
            d[8] += dmxy_w - y * dfx_w
    f[0] = fx_t / m + vy * om
    f[1] = fy_t / m - vx * om
    f[2] = mz_t / iz
    if jac:
        jm[0, 0] = d[0] / m
        jm[0, 1] = d[1] / m + om
        jm[0, 2] = d[2] / m + vy
        jm[1, 0] = d[3] / m - om
        jm[1, 1] = d[4] / m
        jm[1, 2] = d[5] / m - vx
        jm[2, 0] = d[6] / iz
        jm[2, 1] = d[7] / iz
        jm[2, 2] = d[8] / iz
    return fx_t, fy_t


LOAD_PASSES = 4
LW_G, LW_DX, LW_X, LW_OK, LW_DW = 0, 4, 8, 12, 13   # offsets into the load work vector
LW_SIZE = 13                                       # plus 2 n for the per-wheel columns
LOAD_TOL = 1e-7   # load fixed point residual, in g


@_helper()
def _load_map(prm, xw, sums, trl, trr, lw, pc, nload, tens):
    """The load loop as a map: the accelerations and tractive forces that given loads produce.

    x = lw[LW_X:LW_X + 4] and g = lw[LW_G:LW_G + 4] are in mirror-adapted coordinates
    (a_x, a_y, F_l + F_r, F_l - F_r): mirroring the vehicle flips the signs of the 2nd and 4th
    only. g receives the map of x. (Offsets into one work vector, not views: views cost
    reference counting in the hot loop.)
    """
    _wheel_loads(prm, xw, lw[LW_X], lw[LW_X + 1], 0.5 * (lw[LW_X + 2] + lw[LW_X + 3]),
                 0.5 * (lw[LW_X + 2] - lw[LW_X + 3]), pc, nload, tens)
    fxl = 0.0
    fyl = 0.0
    fxr = 0.0
    fyr = 0.0
    for s in range(xw.size):
        fxl += pc[0, s] * sums[0, s, 0]
        fyl += pc[0, s] * sums[0, s, 1]
        fxr += pc[1, s] * sums[1, s, 0]
        fyr += pc[1, s] * sums[1, s, 1]
    m = prm[I_MASS]
    kap = prm[I_KAPPA]
    lw[LW_G] = ((fxl - prm[I_F] * nload[0] * trl) + (fxr - prm[I_F] * nload[1] * trr)) / m
    lw[LW_G + 1] = (kap * fyl + kap * fyr) / m
    lw[LW_G + 2] = fxl + fxr
    lw[LW_G + 3] = fxl - fxr


@_helper()
def _map_column(prm, xw, sums, trl, trr, pc, lw, dn_l, dn_r, amat, j, tens):
    """Column j of the load map's Jacobian from per-wheel load changes lw[LW_DW + side*n + s]
    [N per unit] and track load changes dn_side [N per unit]; unloaded wheels (pc == CB) do not
    respond. On a track with a lifted wheel the loads are scaled by f = N/S (tens[side, n],
    see _wheel_loads; tens[side, n + 1] is its N): dW_s = f dw_s + w_s df with
    df = f (dN - f dS)/N, dS = the sum of the loaded wheels' dw."""
    n = xw.size
    fxl = 0.0
    fyl = 0.0
    fxr = 0.0
    fyr = 0.0
    tl = prm[I_TANPHI_L]
    cb = prm[I_CB]
    for side in range(2):
        f = tens[side, n]
        dn = dn_l if side == 0 else dn_r
        g = 0.0              # df/f, times tl * w_s * f = pc_s - CB below
        if f != 1.0 and f > 0.0:
            ds = 0.0
            for s in range(n):
                if pc[side, s] != cb:
                    ds += lw[LW_DW + side * n + s]
            g = (dn - f * ds) / tens[side, n + 1]
        for s in range(n):
            if pc[side, s] != cb:
                dp = tl * f * lw[LW_DW + side * n + s] + (pc[side, s] - cb) * g
                if side == 0:
                    fxl += dp * sums[0, s, 0]
                    fyl += dp * sums[0, s, 1]
                else:
                    fxr += dp * sums[1, s, 0]
                    fyr += dp * sums[1, s, 1]
    m = prm[I_MASS]
    kap = prm[I_KAPPA]
    amat[0, j] = ((fxl - prm[I_F] * dn_l * trl) + (fxr - prm[I_F] * dn_r * trr)) / m
    amat[1, j] = (kap * fyl + kap * fyr) / m
    amat[2, j] = fxl + fxr
    amat[3, j] = fxl - fxr


@_helper()
def _load_jacobian(prm, xw, sums, trl, trr, lw, pc, tens, amat, nu):
    """Jacobian of :func:`_load_map` at x (exact: the map is affine on each piece where no
    wheel lifts, and rational where one does: see _wheel_loads)."""
    n = xw.size
    for s in range(n):
        lw[LW_DW + s] = prm[I_LGAIN] * (xw[s] - prm[I_XBAR])
        lw[LW_DW + n + s] = lw[LW_DW + s]
    _map_column(prm, xw, sums, trl, trr, pc, lw, 0.0, 0.0, amat, 0, tens)
    dn = prm[I_MASS] * prm[I_H] / prm[I_B]
    for s in range(n):
        lw[LW_DW + s] = -dn / n
        lw[LW_DW + n + s] = dn / n
    _map_column(prm, xw, sums, trl, trr, pc, lw, -dn, dn, amat, 1, tens)
    if nu == 2:
        return
    fl = 0.5 * (lw[LW_X + 2] + lw[LW_X + 3])
    fr = 0.5 * (lw[LW_X + 2] - lw[LW_X + 3])
    # d/dF_l, d/dF_r in columns 2, 3, then combined into d/d(F_l+F_r), d/d(F_l-F_r)
    for side in range(2):
        f = fl if side == 0 else fr
        t1 = prm[I_SIN_GF] if f > 0.0 else 0.0
        tn = -prm[I_SIN_GR] if f < 0.0 else 0.0
        if side == 0:
            _tension(prm, xw, t1, tn, 0.0, 0.0, tens)
        else:
            _tension(prm, xw, 0.0, 0.0, t1, tn, tens)
        for s in range(n):
            lw[LW_DW + s] = tens[0, s]
            lw[LW_DW + n + s] = tens[1, s]
        _map_column(prm, xw, sums, trl, trr, pc, lw, 0.0, 0.0, amat, 2 + side, tens)
    for i in range(4):
        cl = amat[i, 2]
        cr = amat[i, 3]
        amat[i, 2] = 0.5 * (cl + cr)
        amat[i, 3] = 0.5 * (cl - cr)


@_helper()
def _rolling_signs(prm, vx, om):
    """Smoothed signs tanh(g/v_eps) of the rolling resistance of the left and right track, g the
    hull's ground speed at the track, v_x - omega*y (doc/model.md 10; not the belt speed of Eq. 22).
    Mirror-exact: the left track's g of a mirrored state is the right track's g bit for bit."""
    half_b = 0.5 * prm[I_B]
    return (dm.tanh((vx - om * half_b) / prm[I_VEPS]),
            dm.tanh((vx - om * (-half_b)) / prm[I_VEPS]))


@_helper()
def _consistent_derivs(prm, xw, sums, pc, nload, vx, vy, om, jac, f, jm, fxt, dw, ld,
                       reuse, lw, amat, tens):
    """:func:`_derivs` with loads consistent with the forces they produce.

    The paper's loads depend on the accelerations they cause (an algebraic loop). doc/model.md 5
    breaks it by taking a_x, a_y, F_x from the previous step; we solve that rule's fixed point
    instead, so that the trajectory does not depend on the step size. At a fixed state the map
    loads -> forces is affine on each piece (wheel lift-off, tension side), so one Newton step
    with its exact Jacobian lands on the fixed point, and a few passes cover a change of piece.
    The solve runs in mirror-adapted coordinates without pivoting, so mirrored states get
    bit-for-bit mirrored loads. ld = (a_x, a_y, F_xl, F_xr) is the starting guess and the
    result. The velocity Jacobian jm is taken at fixed loads (ROS34PW2 is a W-method).

    With reuse, the first Newton step uses the factorised I - A kept in amat from the last call
    (A barely changes between stages and sub-steps); the residual test still decides. lw
    (LW_SIZE + 2n), amat (4, 4) and tens (2, n) are work space kept between calls.
    """
    tension = prm[I_SIN_GF] != 0.0 or prm[I_SIN_GR] != 0.0
    nu = 4 if tension else 2
    m = prm[I_MASS]
    trl, trr = _rolling_signs(prm, vx, om)
    lw[LW_X] = ld[0]
    lw[LW_X + 1] = ld[1]
    lw[LW_X + 2] = ld[2] + ld[3]
    lw[LW_X + 3] = ld[2] - ld[3]
    tol = LOAD_TOL * prm[I_G]
    _load_map(prm, xw, sums, trl, trr, lw, pc, nload, tens)
    fresh = not (reuse and lw[LW_OK] == 1.0)
    for _ in range(LOAD_PASSES):
        resid = max(abs(lw[LW_G] - lw[LW_X]), abs(lw[LW_G + 1] - lw[LW_X + 1]))
        if tension:
            resid = max(resid, (abs(lw[LW_G + 2] - lw[LW_X + 2])
                                + abs(lw[LW_G + 3] - lw[LW_X + 3])) / m)
        if resid <= tol:
            break
        if fresh:
            _load_jacobian(prm, xw, sums, trl, trr, lw, pc, tens, amat, nu)
            # factorise I - A in place; no pivoting (near identity, keeps mirror exactness)
            for i in range(nu):
                for j in range(nu):
                    amat[i, j] = (1.0 if i == j else 0.0) - amat[i, j]
            for k in range(nu):
                for i in range(k + 1, nu):
                    amat[i, k] /= amat[k, k]
                    for j in range(k + 1, nu):
                        amat[i, j] -= amat[i, k] * amat[k, j]
            lw[LW_OK] = 1.0       # the factorisation in amat is usable by a reuse
        fresh = True
        # Newton on x = G(x): (I - A) dx = G(x) - x
        for i in range(nu):
            acc = lw[LW_G + i] - lw[LW_X + i]
            for j in range(i):
                acc -= amat[i, j] * lw[LW_DX + j]
            lw[LW_DX + i] = acc
        for i in range(nu - 1, -1, -1):
            acc = lw[LW_DX + i]
            for j in range(i + 1, nu):
                acc -= amat[i, j] * lw[LW_DX + j]
            lw[LW_DX + i] = acc / amat[i, i]
        ok = True
        for i in range(nu):
            ok = ok and math.isfinite(lw[LW_DX + i])
        if not ok:
            break
        for i in range(nu):
            lw[LW_X + i] += lw[LW_DX + i]
        _load_map(prm, xw, sums, trl, trr, lw, pc, nload, tens)
    # pc and nload now belong to x
    _derivs(prm, sums, pc, nload, trl, trr, vx, vy, om, jac, f, jm, fxt, dw)
    ld[0] = lw[LW_X]
    ld[1] = lw[LW_X + 1]
    ld[2] = fxt[0]
    ld[3] = fxt[1]


@_helper()
def _lu3(w, piv):
    """In-place LU of a 3x3 matrix with partial pivoting; False if singular or not finite."""
    for k in range(3):
        p = k
        big = abs(w[k, k])
        for i in range(k + 1, 3):
            if abs(w[i, k]) > big:
                big = abs(w[i, k])
                p = i
        if not (big > 0.0) or not math.isfinite(big):
            return False
        piv[k] = p
        if p != k:
            for j in range(3):
                tmp = w[k, j]
                w[k, j] = w[p, j]
                w[p, j] = tmp
        for i in range(k + 1, 3):
            w[i, k] /= w[k, k]
            for j in range(k + 1, 3):
                w[i, j] -= w[i, k] * w[k, j]
    return True


@_helper()
def _lusolve3(lu, piv, b, x):
    for i in range(3):
        x[i] = b[i]
    for k in range(3):
        p = piv[k]
        if p != k:
            tmp = x[k]
            x[k] = x[p]
            x[p] = tmp
    for i in range(3):
        for j in range(i):
            x[i] -= lu[i, j] * x[j]
    for i in range(2, -1, -1):
        for j in range(i + 1, 3):
            x[i] -= lu[i, j] * x[j]
        x[i] /= lu[i, i]


@_helper()
def _pose_rate(vx, vy, om, th, fp):
    """(dtheta, dX, dY) of the pose at heading th [rad] for body twist (vx, vy, om)."""
    c = dm.cos(th)
    s = dm.sin(th)
    fp[0] = om
    fp[1] = vx * c - vy * s
    fp[2] = vx * s + vy * c


@_helper()
def _ros34pw2_step(geo, inp, tol, y0, f0, fp0, jm, ld, h, work):
    """One ROS34PW2 step of size h [s] from y0 (6 states); writes work's y1, returns the error.

    geo, inp, tol, work: see the module docstring. f0, fp0 and jm are the velocity/pose rates
    and the velocity Jacobian at y0, ld its consistent loads (the start of each stage's load
    solve). The error norm is the max over v_x, v_y, omega of |err_i| / (atol_i + rtol*|v_i|);
    inf if the step failed.
    """
    prm, xw, xp2, wp2, tc, xm = geo
    ul, ur = inp
    atol, rtol = tol
    (sums, pc, nload, fxt, dw, ld2, lu, piv, uu, yi, fv, fp, rhs, y1, lw, amat, tens, kv,
     pt) = work
    nq = xp2.size // (2 * xw.size)
    inv_hg = 1.0 / (h * GAMMA)
    for i in range(3):
        for j in range(3):
            lu[i, j] = (inv_hg if i == j else 0.0) - jm[i, j]
    if not _lu3(lu, piv):
        return np.inf
    c0 = dm.cos(y0[3])
    s0 = dm.sin(y0[3])
    jx_th = -(y0[0] * s0 + y0[1] * c0)      # dX'/dtheta
    jy_th = y0[0] * c0 - y0[1] * s0         # dY'/dtheta
    for st in range(4):
        if st == 0:
            for i in range(3):
                fv[i] = f0[i]
                fp[i] = fp0[i]
        else:
            for i in range(6):
                acc = y0[i]
                for j in range(st):
                    acc += ROS_A[st, j] * uu[j, i]
                yi[i] = acc
            _all_sums(prm, xp2, wp2, nq, tc, xm, ul, ur, yi[0], yi[1], yi[2], False, sums, pt)
            for i in range(4):
                ld2[i] = ld[i]
            _consistent_derivs(prm, xw, sums, pc, nload, yi[0], yi[1], yi[2], False, fv, jm,
                               fxt, dw, ld2, True, lw, amat, tens)
            _pose_rate(yi[0], yi[1], yi[2], yi[3], fp)
        for i in range(3):
            acc_v = fv[i]
            acc_p = fp[i]
            for j in range(st):
                acc_v += ROS_C[st, j] / h * uu[j, i]
                acc_p += ROS_C[st, j] / h * uu[j, 3 + i]
            rhs[i] = acc_v
            fp[i] = acc_p
        _lusolve3(lu, piv, rhs, kv)
        for i in range(3):
            uu[st, i] = kv[i]
        # pose rows, closed form: (I/(h g) - J_pp) u_p = rhs_p + J_pv u_v
        u_th = (fp[0] + uu[st, 2]) / inv_hg
        uu[st, 3] = u_th
        uu[st, 4] = (fp[1] + c0 * uu[st, 0] - s0 * uu[st, 1] + jx_th * u_th) / inv_hg
        uu[st, 5] = (fp[2] + s0 * uu[st, 0] + c0 * uu[st, 1] + jy_th * u_th) / inv_hg
    err = 0.0
    for i in range(6):
        acc = y0[i]
        for j in range(4):
            acc += ROS_M[j] * uu[j, i]
        y1[i] = acc
    for i in range(3):
        e_i = 0.0
        for j in range(4):
            e_i += ROS_E[j] * uu[j, i]
        sc = atol[i] + rtol * max(abs(y0[i]), abs(y1[i]))
        r = abs(e_i) / sc
        if not (r <= err):      # also catches NaN
            err = r if math.isfinite(r) else np.inf
    for i in range(6):
        if not math.isfinite(y1[i]):
            return np.inf
    return err


@_helper()
def _all_sums(prm, xp2, wp2, nq, tc, xm, ul, ur, vx, vy, om, jac, sums, pt):
    half_b = 0.5 * prm[I_B]
    # left: a = vx - om*(+B/2) - ul ; right: a = vx - om*(-B/2) - ur (mirror-exact)
    _wheel_sums(vx - om * half_b - ul, vx - om * (-half_b) - ur, vy, om, tc, xm, xp2, wp2, nq,
                prm[I_INV_K], prm[I_LITERAL] != 0.0, jac, sums, pt)


@njit(cache=True, error_model="numpy")
def dynamics_run(state, prm, xw, xp, wp, u_l, u_r, dt, out):
    """Advance the dynamics model by ``u_l.size`` fixed steps of ``dt`` seconds.

    Parameters
    ----------
    state : float64[N_STATE], updated in place (pose, twist, integrator memory, counters).
    prm : float64[N_CONST] packed constants (models.pack_constants).
    xw : float64[n] road-wheel centres x_s [m], front first.
    xp, wp : float64[n*q] Gauss-Legendre points [m] and weights [m] of all patches, wheel-major.
    u_l, u_r : float64[k] track speeds [m/s], held over each step (zero-order hold).
    dt : outer step [s].
    out : float64[k, 6] receives (X, Y, theta, v_x, v_y, omega) after each step, or shape (0, 6).
    """
    nw = xw.size
    nq = xp.size // nw
    xp2 = np.concatenate((xp, xp))    # both tracks' points in one loop (_point_terms)
    wp2 = np.concatenate((wp, wp))
    tc = np.empty(2 * xp.size)
    xm = np.empty(2 * xp.size)
    sums = np.zeros((2, nw, N_SUMS))
    pc = np.empty((2, nw))
    nload = np.empty(2)
    f0 = np.empty(3)
    fp0 = np.empty(3)
    fv = np.empty(3)
    fp = np.empty(3)
    rhs = np.empty(3)
    y0 = np.empty(6)
    y1 = np.empty(6)
    yi = np.empty(6)
    uu = np.empty((4, 6))
    jm = np.zeros((3, 3))
    lu = np.empty((3, 3))
    piv = np.zeros(3, dtype=np.int64)
    fxt = np.empty(2)
    dw = np.zeros(9)
    lw = np.zeros(LW_SIZE + 2 * nw)
    amat4 = np.zeros((4, 4))
    tens = np.zeros((2, nw + 2))
    kv = np.empty(3)
    ld = np.empty(4)
    ld2 = np.empty(4)
    atol = np.array([prm[I_ATOL_V], prm[I_ATOL_V], prm[I_ATOL_W]])
    tol = (atol, prm[I_RTOL])
    geo = (prm, xw, xp2, wp2, tc, xm)
    pt = np.zeros((N_TERMS, 2 * xp.size))
    work = (sums, pc, nload, fxt, dw, ld2, lu, piv, uu, yi, fv, fp, rhs, y1, lw, amat4, tens, kv,
            pt)
    maxsub = int(prm[I_MAXSUB])
    half_l = 0.5 * prm[I_L]
    write = out.shape[0] > 0
    for k in range(u_l.size):
        ul = u_l[k]
        ur = u_r[k]
        _contact(ul, xp, half_l, prm[I_UMIN], tc, xm, 0)
        _contact(ur, xp, half_l, prm[I_UMIN], tc, xm, 1)
        t_rem = dt
        nsub = 0
        while t_rem > 0.0:
            h = state[S_HNEXT]
            if not (h > 0.0) or h > dt:
                h = dt
            if h >= t_rem * (1.0 - 1e-9):
                h = t_rem
            elif t_rem - h < 0.25 * h:
                h = 0.5 * t_rem
            for i in range(6):
                y0[i] = state[i]
            _all_sums(prm, xp2, wp2, nq, tc, xm, ul, ur, y0[0], y0[1], y0[2], True, sums,
                      pt)
            for i in range(4):
                ld[i] = state[S_AX + i]
            _consistent_derivs(prm, xw, sums, pc, nload, y0[0], y0[1], y0[2], True, f0, jm,
                               fxt, dw, ld, True, lw, amat4, tens)
            for i in range(4):
                state[S_AX + i] = ld[i]
            _pose_rate(y0[0], y0[1], y0[2], y0[3], fp0)
            while True:
                forced = nsub >= maxsub or h <= H_MIN_S
                if nsub >= maxsub:
                    h = t_rem
                err = _ros34pw2_step(geo, (ul, ur), tol, y0, f0, fp0, jm, ld, h, work)
                if err <= 1.0 or forced:
                    if not math.isfinite(err):
                        # no usable step: hold the twist, advance the pose with it
                        _pose_rate(y0[0], y0[1], y0[2], y0[3], fp)
                        for i in range(3):
                            y1[i] = y0[i]
                            y1[3 + i] = y0[3 + i] + h * fp[i]
                    if forced:
                        state[S_NFORCED] += 1.0
                    for i in range(6):
                        state[i] = y1[i]
                    t_rem -= h
                    nsub += 1
                    state[S_NSUB] += 1.0
                    fac = 0.9 * dm.inv_cbrt(max(err, 1e-12)) if math.isfinite(err) else 0.2
                    state[S_HNEXT] = min(dt, h * min(4.0, max(0.2, fac)))
                    break
                state[S_NREJ] += 1.0
                h *= max(0.2, 0.9 * dm.inv_cbrt(err)) if math.isfinite(err) else 0.25
                h = max(h, H_MIN_S)
        if write:
            out[k, 0] = state[S_X]
            out[k, 1] = state[S_Y]
            out[k, 2] = state[S_TH]
            out[k, 3] = state[S_VX]
            out[k, 4] = state[S_VY]
            out[k, 5] = state[S_W]


@njit(cache=True, error_model="numpy")
def _sums_at(prm, xp, wp, nw, ul, ur, vx, vy, om):
    """Per-wheel shear sums with their Jacobian columns at one state (for the test helpers)."""
    tc = np.empty(2 * xp.size)
    xm = np.empty(2 * xp.size)
    sums = np.zeros((2, nw, N_SUMS))
    _contact(ul, xp, 0.5 * prm[I_L], prm[I_UMIN], tc, xm, 0)
    _contact(ur, xp, 0.5 * prm[I_L], prm[I_UMIN], tc, xm, 1)
    _all_sums(prm, np.concatenate((xp, xp)), np.concatenate((wp, wp)), xp.size // nw, tc, xm,
              ul, ur, vx, vy, om, True, sums, np.zeros((N_TERMS, 2 * xp.size)))
    return sums


@njit(cache=True, error_model="numpy")
def forces_at(prm, xw, xp, wp, state, ul, ur, f, jm, pc, nload, fxt, ld):
    """Velocity derivatives and Jacobian at ``state`` with its consistent loads.

    For tests and diagnostics: fills f[3] (dv_x, dv_y, domega), jm[3, 3] (their Jacobian at
    fixed loads), pc[2, n] (pressure coefficients (c0 + p tan phi)*b), nload[2] (N_l, N_r),
    fxt[2] (shear F_x per track [N]) and ld[4] (a_x, a_y, F_xl, F_xr of the fixed point; in:
    the starting guess).
    """
    nw = xw.size
    sums = _sums_at(prm, xp, wp, nw, ul, ur, state[S_VX], state[S_VY], state[S_W])
    _consistent_derivs(prm, xw, sums, pc, nload, state[S_VX], state[S_VY], state[S_W], True,
                       f, jm, fxt, np.zeros(9), ld, False,
                       np.zeros(LW_SIZE + 2 * nw), np.zeros((4, 4)), np.zeros((2, nw + 2)))


@njit(cache=True, error_model="numpy")
def forces_fixed_loads(prm, xw, xp, wp, vel, ul, ur, pc, nload, f, jm):
    """Velocity derivatives and their Jacobian at velocities vel[3] for given loads pc, nload.

    For tests: the analytic Jacobian jm must match finite differences of f at fixed loads.
    """
    sums = _sums_at(prm, xp, wp, xw.size, ul, ur, vel[0], vel[1], vel[2])
    trl, trr = _rolling_signs(prm, vel[0], vel[2])
    _derivs(prm, sums, pc, nload, trl, trr, vel[0], vel[1], vel[2], True, f, jm, np.zeros(2),
            np.zeros(9))


@njit(cache=True, error_model="numpy")
def wheel_loads(prm, xw, ax, ay, fxl, fxr, pc, nload):
    """Public wrapper of the load model for tests: see :func:`_wheel_loads`."""
    _wheel_loads(prm, xw, ax, ay, fxl, fxr, pc, nload, np.empty((2, xw.size + 2)))

"""Planar pose covariance of dead reckoning, propagated every step from the twist covariance.

The error of the planar pose (x, y, θ) in ``odom`` is propagated along the model's own
trajectory. A step of dt moves the pose by Δp = p₁ − p₀ and θ by ω dt, so, linearised,

    P ← F P Fᵀ + G S Gᵀ dt,   F = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]],
    G = blockdiag(R(θ_mid), 1)   (twist error (v_x, v_y, ω) in base_link to odom),

where S is the spectral density of the twist error. The twist error is modelled as
first-order Gauss–Markov noise with variance σ² (``twist_covariance_diagonal``) and
correlation time τ (``twist_error_correlation_s``): over times long against τ its integral
grows like white noise of density S = 2 τ σ², which does not depend on the step rate (white
noise per step would make the covariance shrink with a faster rate). Odometry errors are
slip, i.e. correlated over a manoeuvre, which is what τ expresses; ``calibrate`` fits both.

A twist error that averages out over τ cannot stand for a scale error that lasts the whole
drive: a tread (or a slip) unlike the calibration drives' turns the heading by a fixed fraction
of every turn, and a speed scale lengthens every metre. Such an error is a random constant per
drive, a relative σ_v on the speed and σ_ω on the yaw rate (``twist_scale_error``). Its effect
is carried exactly by the pose's sensitivity J to it, J ← F J + g (g_v = (Δx, Δy, 0): the
displacement scales; g_ω = (0, 0, ω dt), and the heading change at the step's middle rotates
the step), and the published covariance is

    P + σ_v² J_v J_vᵀ + σ_ω² J_ω J_ωᵀ,

i.e. σ_v × the displacement since reset along it, σ_ω × the heading change since reset, and
the position error that heading error leaves across the path. Both errors are independent of
the twist noise, so the two parts add. A drive's tread and slip do not stay one constant for
ever (snow, a slope, a new field): the scale error is first-order Gauss–Markov with
correlation time T (``twist_scale_correlation_s``). Each step the share 1 − ρ², ρ = e^(−dt/T),
of σ² J Jᵀ that no longer correlates with the current scale error moves into P, where it
propagates as any pose error, and J shrinks by ρ: the variance is continuous, and a heading
error made long ago is no longer taken to grow coherently with every later turn (with T
infinite, ρ = 1: a constant per drive).

P starts from ``pose_covariance_diagonal`` at reset, is held while the pose is held (stale
inputs) and while the vehicle stands (a model whose body speed, with the yaw rate taken at half
the tread, is below :data:`STILL_MPS`: a parked vehicle's odometry does not drift), and grows
with distance and turning: a heading variance makes the position variance grow across the
direction of travel.

No ROS inside; one numba kernel, so both the node (a step or two per timer call) and the
offline replay (many steps per call) use the same arithmetic.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from . import _numba_cache  # noqa: F401  (must precede the @njit(cache=True) decorators)
from numba import njit

#: χ² quantile of 2 degrees of freedom at 95 %: (x, y) lies inside the 95 % error ellipse when
#: its squared Mahalanobis distance is at most this (= −2 ln 0.05).
CHI2_2D_95 = -2.0 * math.log(0.05)
#: Variances are capped here (m², rad²): a pose held through years of motion stays finite, and
#: the cap keeps the matrix positive semi-definite (rows and columns are scaled together).
COV_MAX = 1.0e12
#: Below this body speed [m/s] (|v_x| + |v_y| + B/2 |ω|) a step adds no noise: standing still.
STILL_MPS = 0.01
#: Twist variance published while the inputs are stale: the convention for an unobserved axis
#: (as z, roll and pitch), so that no filter takes "twist zero" for a measurement.
STALE_TWIST_VARIANCE = 1.0e6


@njit(cache=True, error_model="numpy")
def propagate_kernel(cov, sens, pose, rows, density, scale_var, scale_rho, dt, half_tread, total,
                     history):
    """Propagate ``cov`` (3, 3) over the steps whose end states are ``rows`` (k, 6: x, y, θ,
    v_x, v_y, ω, as the models' ``run`` returns them).

    sens : float64[2, 3], the pose's sensitivity to a relative speed and yaw-rate scale error;
        updated.
    pose : float64[3], the pose before the first row; updated to the last row.
    density : float64[3], spectral density S of the (v_x, v_y, ω) error [(m/s)² s, (rad/s)² s].
    scale_var : float64[2], variances σ_v², σ_ω² of the relative scale errors.
    scale_rho : exp(−dt / T), T the scale errors' correlation time (1: constant).
    half_tread : B/2 [m], the lever of the yaw rate in the standstill test.
    total : float64[3, 3] receives cov + Σ scale_var[i] sens[i] sens[i]ᵀ after the last row.
    history : float64[k, 3, 3] receives that total after each step, or shape (0, 3, 3).
    """
    keep = history.shape[0] > 0
    x0 = pose[0]
    y0 = pose[1]
    th0 = pose[2]
    a = density[0] * dt
    b = density[1] * dt
    q_w = density[2] * dt
    for k in range(rows.shape[0]):
        x1 = rows[k, 0]
        y1 = rows[k, 1]
        th1 = rows[k, 2]
        ux = -(y1 - y0)
        uy = x1 - x0
        # F P F^T with F = I + u e3^T, u = (-dy, dx, 0): P + u c^T + c u^T + P22 u u^T
        c0 = cov[0, 2]
        c1 = cov[1, 2]
        c2 = cov[2, 2]
        p00 = cov[0, 0] + 2.0 * ux * c0 + ux * ux * c2
        p11 = cov[1, 1] + 2.0 * uy * c1 + uy * uy * c2
        p01 = cov[0, 1] + ux * c1 + c0 * uy + ux * uy * c2
        p02 = c0 + ux * c2
        p12 = c1 + uy * c2
        # + R diag(a, b) R^T for the body-frame velocity error, + q_w for the yaw rate error
        p22 = c2
        if abs(rows[k, 3]) + abs(rows[k, 4]) + half_tread * abs(rows[k, 5]) >= STILL_MPS:
            thm = 0.5 * (th0 + th1)
            cs = math.cos(thm)
            sn = math.sin(thm)
            p00 += a * cs * cs + b * sn * sn
            p11 += a * sn * sn + b * cs * cs
            p01 += (a - b) * cs * sn
            p22 += q_w
        cov[0, 0] = p00
        cov[1, 1] = p11
        cov[2, 2] = p22
        cov[0, 1] = p01
        cov[1, 0] = p01
        cov[0, 2] = p02
        cov[2, 0] = p02
        cov[1, 2] = p12
        cov[2, 1] = p12
        _cap(cov)
        # scale errors: the speed one scales the step, the yaw-rate one turns it by the
        # heading error at its middle and adds to the heading
        dth = th1 - th0
        if abs(dth) > math.pi:
            dth = (dth + math.pi) % (2.0 * math.pi) - math.pi
        sens[0, 0] += uy + ux * sens[0, 2]
        sens[0, 1] += -ux + uy * sens[0, 2]
        phi = sens[1, 2] + 0.5 * dth
        sens[1, 0] += ux * phi
        sens[1, 1] += uy * phi
        sens[1, 2] += dth
        if scale_rho < 1.0:
            # the share of the scale error that decorrelates in this step leaves J for P: the
            # error it made so far is kept, later steps get an independent scale error
            moved = 1.0 - scale_rho * scale_rho
            for e in range(2):
                for i in range(3):
                    for j in range(3):
                        cov[i, j] += moved * scale_var[e] * sens[e, i] * sens[e, j]
                for i in range(3):
                    sens[e, i] *= scale_rho
            _cap(cov)
        if keep or k == rows.shape[0] - 1:
            _total(cov, sens, scale_var, total)
            if keep:
                for i in range(3):
                    for j in range(3):
                        history[k, i, j] = total[i, j]
        x0 = x1
        y0 = y1
        th0 = th1
    if rows.shape[0] == 0:
        _total(cov, sens, scale_var, total)
    pose[0] = x0
    pose[1] = y0
    pose[2] = th0


@njit(cache=True, error_model="numpy")
def _cap(cov):
    """Scale row and column i together where variance i exceeds COV_MAX: PSD kept."""
    for i in range(3):
        if cov[i, i] > COV_MAX:
            f = math.sqrt(COV_MAX / cov[i, i])
            for j in range(3):
                cov[i, j] *= f
                cov[j, i] *= f


@njit(cache=True, error_model="numpy")
def _total(cov, sens, scale_var, total):
    for i in range(3):
        for j in range(3):
            total[i, j] = cov[i, j] + scale_var[0] * sens[0, i] * sens[0, j] \
                + scale_var[1] * sens[1, i] * sens[1, j]
    _cap(total)


def density_of(twist_variance: Sequence[float], correlation_s: float) -> np.ndarray:
    """Spectral density S = 2 τ σ² of the (v_x, v_y, ω_z) error from a twist covariance
    diagonal (v_x, v_y, v_z, ω_x, ω_y, ω_z) [(m/s)², (rad/s)²] and τ [s]."""
    v = np.asarray(twist_variance, dtype=float)
    return 2.0 * float(correlation_s) * np.array([v[0], v[1], v[5]])


class PoseCovariance:
    """The (x, y, θ) covariance of one model, propagated along its trajectory.

    ``scale_error`` (σ_v, σ_ω): relative 1-σ errors of the speed and yaw-rate scale that last
    the whole drive (see the module docstring); :attr:`matrix` includes them.
    """

    def __init__(self, initial_diagonal: Sequence[float], twist_variance: Sequence[float],
                 correlation_s: float, dt_s: float, half_tread_m: float,
                 scale_error: Sequence[float] = (0.0, 0.0),
                 scale_correlation_s: float = math.inf) -> None:
        d = np.asarray(initial_diagonal, dtype=float)
        self._initial = np.diag([d[0], d[1], d[5]]) if d.size == 6 else np.diag(d[:3])
        self.density = density_of(twist_variance, correlation_s)
        self.scale_variance = np.asarray(scale_error, dtype=float)[:2] ** 2
        self.dt_s = float(dt_s)
        self.scale_rho = math.exp(-self.dt_s / scale_correlation_s) \
            if scale_correlation_s > 0 else 0.0
        self.half_tread_m = float(half_tread_m)
        self._noise = self._initial.copy()
        self._sens = np.zeros((2, 3))
        #: the published covariance: the twist noise's part plus the scale errors'
        self.matrix = self._initial.copy()
        self._pose = np.zeros(3)
        self._no_history = np.empty((0, 3, 3))

    def reset(self, pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Back to the initial covariance, at ``pose`` (the model's pose after its reset)."""
        self._noise[:] = self._initial
        self._sens[:] = 0.0
        self.matrix[:] = self._initial
        self._pose[:] = pose

    def propagate(self, rows: np.ndarray) -> None:
        """Advance over the steps whose end states are ``rows`` (k, 6)."""
        propagate_kernel(self._noise, self._sens, self._pose, rows, self.density,
                         self.scale_variance, self.scale_rho, self.dt_s, self.half_tread_m,
                         self.matrix, self._no_history)

    def history(self, rows: np.ndarray) -> np.ndarray:
        """Like :meth:`propagate`; returns the covariance after each step (k, 3, 3)."""
        out = np.empty((rows.shape[0], 3, 3))
        propagate_kernel(self._noise, self._sens, self._pose, rows, self.density,
                         self.scale_variance, self.scale_rho, self.dt_s, self.half_tread_m,
                         self.matrix, out)
        return out

    def parts(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The covariance after each step in its parts, from a fresh start at this object's
        pose (for sizing them): (twist noise's (k, 3, 3), and per scale error at unit
        variance (k, 2, 3, 3)); the covariance with scale error (σ_v, σ_ω) is the first plus
        σ_v² and σ_ω² times the second's. This object is not advanced."""
        k = rows.shape[0]
        noise = np.empty((k, 3, 3))
        unit = np.empty((k, 2, 3, 3))
        total = np.empty((3, 3))
        for e, (density, var) in enumerate(((self.density, np.zeros(2)),
                                            (np.zeros(3), np.array([1.0, 0.0])),
                                            (np.zeros(3), np.array([0.0, 1.0])))):
            out = noise if e == 0 else unit[:, e - 1]
            hist = np.empty((k, 3, 3))
            propagate_kernel(self._noise.copy() if e == 0 else np.zeros((3, 3)),
                             np.zeros((2, 3)), self._pose.copy(), rows, density, var,
                             self.scale_rho, self.dt_s, self.half_tread_m, total, hist)
            out[:] = hist
        return noise, unit

    def hold(self, pose: Sequence[float]) -> None:
        """The model's pose was held (or moved without steps): continue from ``pose``."""
        self._pose[:] = pose


def pose_covariance_6x6(planar: np.ndarray, diagonal: Sequence[float],
                        factor: float = 1.0) -> list[float]:
    """The 36 row-major entries of an Odometry pose covariance: the (x, y, yaw) block from
    ``planar`` (3, 3), z, roll and pitch from ``diagonal``; everything times ``factor``."""
    out = [0.0] * 36
    idx = (0, 1, 5)
    for i in range(3):
        for j in range(3):
            out[6 * idx[i] + idx[j]] = float(planar[i, j]) * factor
    for k in (2, 3, 4):
        out[7 * k] = float(diagonal[k]) * factor
    return out


def twist_covariance_6x6(diagonal: Sequence[float]) -> list[float]:
    """The 36 row-major entries of a diagonal twist covariance."""
    out = [0.0] * 36
    for k in range(6):
        out[7 * k] = float(diagonal[k])
    return out


def inside_ellipse_95(err_xy: np.ndarray, cov_xy: np.ndarray) -> np.ndarray:
    """Whether each position error (n, 2) lies inside the 95 % ellipse of its covariance
    (n, 2, 2): squared Mahalanobis distance ≤ :data:`CHI2_2D_95`. A singular covariance
    contains only a zero error."""
    return mahalanobis2(err_xy, cov_xy) <= CHI2_2D_95


def mahalanobis2(err_xy: np.ndarray, cov_xy: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances eᵀ C⁻¹ e of errors (n, 2) under covariances (n, 2, 2)."""
    e = np.asarray(err_xy, dtype=float)
    c = np.asarray(cov_xy, dtype=float)
    a, b, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]
    det = a * d - b * b
    q = d * e[:, 0] ** 2 - 2.0 * b * e[:, 0] * e[:, 1] + a * e[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        m = np.where(det > 0, q / np.where(det > 0, det, 1.0), np.where(q > 0, np.inf, 0.0))
    return m

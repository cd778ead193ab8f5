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
def propagate_kernel(cov, pose, rows, density, dt, half_tread, history):
    """Propagate ``cov`` (3, 3) over the steps whose end states are ``rows`` (k, 6: x, y, θ,
    v_x, v_y, ω, as the models' ``run`` returns them).

    pose : float64[3], the pose before the first row; updated to the last row.
    half_tread : B/2 [m], the lever of the yaw rate in the standstill test.
    density : float64[3], spectral density S of the (v_x, v_y, ω) error [(m/s)² s, (rad/s)² s].
    history : float64[k, 3, 3] receives cov after each step, or shape (0, 3, 3).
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
        for i in range(3):
            if cov[i, i] > COV_MAX:      # scale row and column i together: PSD kept
                f = math.sqrt(COV_MAX / cov[i, i])
                for j in range(3):
                    cov[i, j] *= f
                    cov[j, i] *= f
        if keep:
            for i in range(3):
                for j in range(3):
                    history[k, i, j] = cov[i, j]
        x0 = x1
        y0 = y1
        th0 = th1
    pose[0] = x0
    pose[1] = y0
    pose[2] = th0


def density_of(twist_variance: Sequence[float], correlation_s: float) -> np.ndarray:
    """Spectral density S = 2 τ σ² of the (v_x, v_y, ω_z) error from a twist covariance
    diagonal (v_x, v_y, v_z, ω_x, ω_y, ω_z) [(m/s)², (rad/s)²] and τ [s]."""
    v = np.asarray(twist_variance, dtype=float)
    return 2.0 * float(correlation_s) * np.array([v[0], v[1], v[5]])


class PoseCovariance:
    """The (x, y, θ) covariance of one model, propagated along its trajectory."""

    def __init__(self, initial_diagonal: Sequence[float], twist_variance: Sequence[float],
                 correlation_s: float, dt_s: float, half_tread_m: float) -> None:
        d = np.asarray(initial_diagonal, dtype=float)
        self._initial = np.diag([d[0], d[1], d[5]]) if d.size == 6 else np.diag(d[:3])
        self.density = density_of(twist_variance, correlation_s)
        self.dt_s = float(dt_s)
        self.half_tread_m = float(half_tread_m)
        self.matrix = self._initial.copy()
        self._pose = np.zeros(3)
        self._no_history = np.empty((0, 3, 3))

    def reset(self, pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Back to the initial covariance, at ``pose`` (the model's pose after its reset)."""
        self.matrix[:] = self._initial
        self._pose[:] = pose

    def propagate(self, rows: np.ndarray) -> None:
        """Advance over the steps whose end states are ``rows`` (k, 6)."""
        propagate_kernel(self.matrix, self._pose, rows, self.density, self.dt_s,
                         self.half_tread_m, self._no_history)

    def history(self, rows: np.ndarray) -> np.ndarray:
        """Like :meth:`propagate`; returns the covariance after each step (k, 3, 3)."""
        out = np.empty((rows.shape[0], 3, 3))
        propagate_kernel(self.matrix, self._pose, rows, self.density, self.dt_s,
                         self.half_tread_m, out)
        return out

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

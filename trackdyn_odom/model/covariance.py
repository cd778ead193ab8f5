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
of every turn, and a speed scale lengthens every metre. Such an error is random per drive, a
relative s_v ~ N(0, σ_v²) on the speed and s_ω ~ N(0, σ_ω²) on the yaw rate
(``twist_scale_error``), independent of the twist noise, so its covariance adds to P:

* the speed's is exact and linear: the position error is s_v × the displacement d since reset,
  covariance σ_v² d dᵀ;
* the yaw rate's is not linear: s_ω turns the heading by s_ω Θ (Θ the heading change since
  reset) and every later step by s_ω × Θ at its middle, and on the long pivoting drives of a
  tracked vehicle σ_ω Θ passes π: a linearised error would lie along one line, an ellipse
  flat across the arc the real errors lie on. So the position errors e_k are carried for the
  Gauss–Hermite nodes s_k of N(0, σ_ω²) (:data:`SCALE_NODES`), each step turned exactly,
  e_k += (R(s_k Θ_mid) − I) Δp, and the covariance is their second moment about the published
  pose, Σ w_k [e_k; s_k Θ][e_k; s_k Θ]ᵀ (to first order σ_ω² J Jᵀ, the EKF's with s_ω as a state;
  beyond, the moment of the arc, which a 95 % ellipse then holds).

A drive's tread and slip do not stay one value for ever (snow, a slope, a new field): the scale
error is first-order Gauss–Markov with correlation time T (``twist_scale_correlation_s``). Each
step the share 1 − ρ², ρ = e^(−dt/T), of the scale error's covariance that no longer correlates
with the current scale error moves into P, where it propagates as any pose error, and d, Θ and
the e_k shrink by ρ: the variance is continuous (T infinite, ρ = 1: one value per drive).
Once σ_ω |Θ| passes :data:`TURN_SD_MAX` the heading is unknown: the yaw-rate part's share
beyond it moves into P as a position error only, and the heading's spread stays there (the
published yaw variance is then (8 rad)², "unknown"; a larger one would only make P's linear
propagation blow the position up across the path, and the nodes would alias).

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
from . import detmath as dm   # exp, sin, cos: the same bits on every CPU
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
_NODES, _WEIGHTS = np.polynomial.hermite_e.hermegauss(61)
#: Gauss–Hermite nodes and weights of the standard normal: the yaw-rate scale errors carried
#: (61: a heading error spread over several turns, σ_ω Θ up to TURN_SD_MAX, is resolved;
#: moments to the 121st are exact)
SCALE_NODES = (_NODES, _WEIGHTS / _WEIGHTS.sum())
#: heading spread σ_ω |Θ| [rad] of the yaw-rate scale error beyond which the heading counts as
#: unknown: its share over this decorrelates into P (a wrapped normal of σ 8 rad is uniform to
#: 1e-13, and the nodes resolve e^(−σ² Θ² / 2) only to σ Θ ≈ 10 rad: beyond, they alias)
TURN_SD_MAX = 8.0


@njit(cache=True, error_model="numpy")
def propagate_kernel(cov, scale, pose, rows, density, speed_var, turn_nodes, turn_weights,
                     scale_rho, turn_limit_rad, dt, half_tread, total, history):
    """Propagate ``cov`` (3, 3) over the steps whose end states are ``rows`` (k, 6: x, y, θ,
    v_x, v_y, ω, as the models' ``run`` returns them).

    scale : float64[2 + m, 2], the scale errors' state, updated: row 0 the displacement d since
        reset [m]; row 1 the heading change Θ since reset [rad] in its first column (the second
        unused); row 2 + k the position error e_k [m] for the yaw-rate scale error
        ``turn_nodes[k]``.
    pose : float64[3], the pose before the first row; updated to the last row.
    density : float64[3], spectral density S of the (v_x, v_y, ω) error [(m/s)² s, (rad/s)² s].
    speed_var : σ_v², the variance of the relative speed scale error.
    turn_nodes, turn_weights : float64[m], the yaw-rate scale errors carried and their weights
        (Gauss–Hermite of N(0, σ_ω²)).
    scale_rho : exp(−dt / T), T the scale errors' correlation time (1: constant).
    turn_limit_rad : TURN_SD_MAX / σ_ω [rad] (inf without a yaw-rate scale error): beyond this
        |Θ| the yaw-rate scale error's share over it decorrelates (moves into P).
    half_tread : B/2 [m], the lever of the yaw rate in the standstill test.
    total : float64[3, 3] receives cov plus the scale errors' covariance after the last row.
    history : float64[k, 3, 3] receives that total after each step, or shape (0, 3, 3).
    """
    keep = history.shape[0] > 0
    m = turn_nodes.shape[0]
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
            cs = dm.cos(thm)
            sn = dm.sin(thm)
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
        # scale errors: the speed's scales the step; each yaw-rate node turns it exactly by
        # its heading error at the step's middle
        dth = th1 - th0
        if abs(dth) > math.pi:
            dth = (dth + math.pi) % (2.0 * math.pi) - math.pi
        scale[0, 0] += uy
        scale[0, 1] -= ux
        phi = scale[1, 0] + 0.5 * dth
        for j in range(m):
            ang = turn_nodes[j] * phi
            ca = dm.cos(ang) - 1.0
            sa = dm.sin(ang)
            scale[2 + j, 0] += ca * uy + sa * ux
            scale[2 + j, 1] += sa * uy - ca * ux
        scale[1, 0] += dth
        if scale_rho < 1.0:
            # the share of the scale error that decorrelates in this step leaves for P: the
            # error made so far is kept, later steps get a partly new scale error
            _decorrelate(cov, scale, speed_var, turn_nodes, turn_weights, scale_rho, 0, 3,
                         total)
        if abs(scale[1, 0]) > turn_limit_rad:
            # the yaw-rate scale error has made the heading unknown (σ_ω |Θ| > TURN_SD_MAX):
            # the position error of its share beyond that is kept in P and the heading's
            # spread stays at the limit (a linearised heading variance beyond it would blow
            # the position up across the path), before the nodes would alias
            _decorrelate(cov, scale, 0.0, turn_nodes, turn_weights,
                         turn_limit_rad / abs(scale[1, 0]), 1, 2, total)
        _cap(cov)
        if keep:
            _total(cov, scale, speed_var, turn_nodes, turn_weights, total)
            for i in range(3):
                for j in range(3):
                    history[k, i, j] = total[i, j]
        x0 = x1
        y0 = y1
        th0 = th1
    _total(cov, scale, speed_var, turn_nodes, turn_weights, total)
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
def _decorrelate(cov, scale, speed_var, turn_nodes, turn_weights, rho, first, block, total):
    """Move the share 1 − ρ² of the scale errors' covariance (rows ``first``.. of ``scale``:
    0 both errors, 1 the yaw rate's alone, with ``speed_var`` 0) into ``cov``, its leading
    ``block`` rows and columns (3: all, the total unchanged; 2: the position's), and shrink
    those rows by ρ."""
    _scale_cov(scale, speed_var, turn_nodes, turn_weights, total)
    moved = 1.0 - rho * rho
    for i in range(block):
        for j in range(block):
            cov[i, j] += moved * total[i, j]
    for i in range(first, scale.shape[0]):
        scale[i, 0] *= rho
        scale[i, 1] *= rho


@njit(cache=True, error_model="numpy")
def _scale_cov(scale, speed_var, turn_nodes, turn_weights, out):
    """The scale errors' (x, y, θ) covariance about the published pose into ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = 0.0
    for i in range(2):
        for j in range(2):
            out[i, j] = speed_var * scale[0, i] * scale[0, j]
    turn = scale[1, 0]
    for n in range(turn_nodes.shape[0]):
        w = turn_weights[n]
        ex = scale[2 + n, 0]
        ey = scale[2 + n, 1]
        eh = turn_nodes[n] * turn
        out[0, 0] += w * ex * ex
        out[0, 1] += w * ex * ey
        out[1, 1] += w * ey * ey
        out[0, 2] += w * ex * eh
        out[1, 2] += w * ey * eh
        out[2, 2] += w * eh * eh
    out[1, 0] = out[0, 1]
    out[2, 0] = out[0, 2]
    out[2, 1] = out[1, 2]


@njit(cache=True, error_model="numpy")
def _total(cov, scale, speed_var, turn_nodes, turn_weights, total):
    _scale_cov(scale, speed_var, turn_nodes, turn_weights, total)
    for i in range(3):
        for j in range(3):
            total[i, j] += cov[i, j]
    _cap(total)


def density_of(twist_variance: Sequence[float], correlation_s: float) -> np.ndarray:
    """Spectral density S = 2 τ σ² of the (v_x, v_y, ω_z) error from a twist covariance
    diagonal (v_x, v_y, v_z, ω_x, ω_y, ω_z) [(m/s)², (rad/s)²] and τ [s]."""
    v = np.asarray(twist_variance, dtype=float)
    return 2.0 * float(correlation_s) * np.array([v[0], v[1], v[5]])


class PoseCovariance:
    """The (x, y, θ) covariance of one model, propagated along its trajectory.

    ``scale_error`` (σ_v, σ_ω): relative 1-σ errors of the speed and yaw-rate scale that last
    a drive, with correlation time ``scale_correlation_s`` (see the module docstring);
    :attr:`matrix` includes them.
    """

    def __init__(self, initial_diagonal: Sequence[float], twist_variance: Sequence[float],
                 correlation_s: float, dt_s: float, half_tread_m: float,
                 scale_error: Sequence[float] = (0.0, 0.0),
                 scale_correlation_s: float = math.inf) -> None:
        d = np.asarray(initial_diagonal, dtype=float)
        self._initial = np.diag([d[0], d[1], d[5]]) if d.size == 6 else np.diag(d[:3])
        self.density = density_of(twist_variance, correlation_s)
        sd = np.asarray(scale_error, dtype=float)
        self.speed_variance = float(sd[0]) ** 2
        nodes, weights = SCALE_NODES
        # no yaw-rate scale error: no nodes to carry
        self._nodes = nodes * float(sd[1]) if sd[1] > 0 else np.zeros(0)
        self._weights = weights if sd[1] > 0 else np.zeros(0)
        self.dt_s = float(dt_s)
        self.scale_rho = dm.exp(-self.dt_s / scale_correlation_s) \
            if scale_correlation_s > 0 else 0.0
        self.turn_limit_rad = TURN_SD_MAX / float(sd[1]) if sd[1] > 0 else math.inf
        self.half_tread_m = float(half_tread_m)
        self._noise = self._initial.copy()
        self._scale = np.zeros((2 + self._nodes.size, 2))
        #: the published covariance: the twist noise's part plus the scale errors'
        self.matrix = self._initial.copy()
        self._pose = np.zeros(3)
        self._no_history = np.empty((0, 3, 3))

    def reset(self, pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Back to the initial covariance, at ``pose`` (the model's pose after its reset)."""
        self._noise[:] = self._initial
        self._scale[:] = 0.0
        self.matrix[:] = self._initial
        self._pose[:] = pose

    def _run(self, cov: np.ndarray, scale: np.ndarray, pose: np.ndarray, rows: np.ndarray,
             density: np.ndarray, speed_var: float, nodes: np.ndarray, weights: np.ndarray,
             total: np.ndarray, history: np.ndarray) -> None:
        propagate_kernel(cov, scale, pose, rows, density, speed_var, nodes, weights,
                         self.scale_rho, self.turn_limit_rad, self.dt_s, self.half_tread_m,
                         total, history)

    def propagate(self, rows: np.ndarray) -> None:
        """Advance over the steps whose end states are ``rows`` (k, 6)."""
        self._run(self._noise, self._scale, self._pose, rows, self.density, self.speed_variance,
                  self._nodes, self._weights, self.matrix, self._no_history)

    def history(self, rows: np.ndarray) -> np.ndarray:
        """Like :meth:`propagate`; returns the covariance after each step (k, 3, 3)."""
        out = np.empty((rows.shape[0], 3, 3))
        self._run(self._noise, self._scale, self._pose, rows, self.density, self.speed_variance,
                  self._nodes, self._weights, self.matrix, out)
        return out

    def parts(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The covariance after each step in its two parts (for sizing them): (twist noise's
        (k, 3, 3), scale errors' (k, 3, 3)), from this object's pose with its twist-noise
        part as it stands and no scale error yet: on a new or just reset object their sum is
        :meth:`history`'s. This object is not advanced."""
        k = rows.shape[0]
        noise, scale = np.empty((k, 3, 3)), np.empty((k, 3, 3))
        total = np.empty((3, 3))
        self._run(self._noise.copy(), np.zeros((2, 2)), self._pose.copy(), rows, self.density,
                  0.0, np.zeros(0), np.zeros(0), total, noise)
        self._run(np.zeros((3, 3)), np.zeros_like(self._scale), self._pose.copy(), rows,
                  np.zeros(3), self.speed_variance, self._nodes, self._weights, total, scale)
        return noise, scale

    def continue_from(self, other: "PoseCovariance") -> None:
        """Carry on from ``other`` (the same model with other twist noise: a terrain switch):
        its covariance so far, both parts together, is where this one's noise grows from,
        at its pose."""
        self._noise[:] = other.matrix
        self._scale[:] = 0.0
        self.matrix[:] = other.matrix
        self._pose[:] = other._pose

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

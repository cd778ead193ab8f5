"""Stateful odometry models around the numba kernels: dynamics and kinematic, one interface.

Both models step with a fixed outer step ``dt_s`` (default 1/100 s), hold the track speeds over
each step (zero-order hold), start at the origin at rest with heading 0, and report pose in
``odom`` and twist in ``base_link`` (REP-103/105). Heading is not wrapped (continuous).
"""
from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from . import dynamics as dyn
from . import detmath as dm
from . import kinematics as kin
from .parameters import G_MPS2, Parameters

#: Column order of the arrays returned by ``run``.
COLUMNS = ("x_m", "y_m", "theta_rad", "vx_mps", "vy_mps", "omega_radps")


class OdometryModel(Protocol):
    """What the node, the CLI and the evaluation need of a model."""

    dt_s: float

    def reset(self) -> None: ...

    def stop(self) -> None: ...

    def run(self, u_l_mps: np.ndarray, u_r_mps: np.ndarray) -> np.ndarray: ...

    def advance(self, u_l_mps: float, u_r_mps: float, steps: int = 1) -> None: ...

    @property
    def pose(self) -> tuple[float, float, float]: ...

    @property
    def twist(self) -> tuple[float, float, float]: ...


def pack_constants(p: Parameters) -> np.ndarray:
    """The float64[N_CONST] vector of derived constants the kernels read."""
    v, t, m = p.vehicle, p.terrain, p.model
    c = np.zeros(dyn.N_CONST)
    c[dyn.I_MASS] = v.mass_kg
    c[dyn.I_IZ] = v.yaw_inertia_kgm2
    c[dyn.I_L] = v.contact_length_m
    c[dyn.I_B] = v.tread_m
    c[dyn.I_CB] = t.cohesion_pa * v.track_width_m              # c0*b
    c[dyn.I_TANPHI_L] = math.tan(math.radians(t.friction_angle_deg)) / v.wheel_contact_length_m
    c[dyn.I_INV_K] = 1.0 / t.shear_modulus_m
    c[dyn.I_F] = t.rolling_resistance
    c[dyn.I_KAPPA] = t.lateral_shear_ratio
    c[dyn.I_UMIN] = m.min_track_speed_mps
    c[dyn.I_VEPS] = m.rolling_sign_eps_mps
    c[dyn.I_SIN_GF] = dm.sin(math.radians(v.approach_angle_deg))
    c[dyn.I_SIN_GR] = dm.sin(math.radians(v.departure_angle_deg))
    c[dyn.I_ATOL_V] = m.abs_tolerance_mps
    c[dyn.I_ATOL_W] = m.abs_tolerance_mps / (0.5 * v.tread_m)
    c[dyn.I_RTOL] = m.rel_tolerance
    c[dyn.I_MAXSUB] = m.max_substeps
    c[dyn.I_LITERAL] = 1.0 if m.shear_displacement == "longitudinal" else 0.0
    c[dyn.I_G] = G_MPS2
    c[dyn.I_H] = v.cog_height_m
    xw = np.asarray(p.road_wheel_x(), dtype=float)
    c[dyn.I_X1] = xw.sum()
    c[dyn.I_X2] = (xw * xw).sum()
    c[dyn.I_XBAR] = xw.mean()
    # longitudinal transfer per unit a_x and unit (x_s - xbar): -m*h / (2 sum (x - xbar)^2)
    c[dyn.I_LGAIN] = -v.mass_kg * v.cog_height_m / (2.0 * ((xw - xw.mean()) ** 2).sum())
    return c


def pack_kinematic(p: Parameters) -> np.ndarray:
    """The float64[N_KCOEF] coefficients of the kinematic baseline (kinematics.kinematic_run)."""
    k = p.kinematic
    c = np.zeros(kin.N_KCOEF)
    c[kin.C_ML] = k.left_speed_multiplier
    c[kin.C_MR] = k.right_speed_multiplier
    if k.model == "icr":
        c[kin.C_YL], c[kin.C_YR] = p.icr_lateral_m()
        c[kin.C_XV] = k.icr_longitudinal_m
        c[kin.C_ICR] = 1.0
    else:
        half = 0.5 * (p.vehicle.tread_m * k.tread_multiplier)
        c[kin.C_YL], c[kin.C_YR] = half, -half
    return c


def quadrature(p: Parameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Road-wheel centres x_s [m] (n,), Gauss points [m] (n*q,) and weights [m] (n*q,)."""
    xw = np.asarray(p.road_wheel_x(), dtype=float)
    nodes, weights = np.polynomial.legendre.leggauss(p.model.quadrature_points)
    half = 0.5 * p.vehicle.wheel_contact_length_m
    xp = (xw[:, None] + half * nodes[None, :]).ravel()
    wp = np.tile(half * weights, xw.size)
    return xw, xp, wp


def _inputs(u_l_mps, u_r_mps) -> tuple[np.ndarray, np.ndarray]:
    ul = np.ascontiguousarray(u_l_mps, dtype=float).reshape(-1)
    ur = np.ascontiguousarray(u_r_mps, dtype=float).reshape(-1)
    if ul.shape != ur.shape:
        raise ValueError(f"u_l and u_r differ in length ({ul.size} != {ur.size})")
    if not (np.all(np.isfinite(ul)) and np.all(np.isfinite(ur))):
        raise ValueError("track speeds must be finite")
    return ul, ur


class _FixedRateModel:
    """Shared stepping interface; subclasses provide ``_kernel(ul, ur, out)`` and a state."""

    def __init__(self, params: Parameters, rate_hz: float, n_state: int) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}: must be a positive number")
        self.params = params
        self.dt_s = 1.0 / rate_hz
        self._state = np.zeros(n_state)
        self._empty = np.empty((0, 6))

    def reset(self) -> None:
        """Back to the origin, at rest, heading 0 (and every other state, e.g. the loads,
        to its initial value)."""
        self._state[:] = 0.0

    def _kernel(self, ul: np.ndarray, ur: np.ndarray, out: np.ndarray) -> None:
        raise NotImplementedError

    def run(self, u_l_mps, u_r_mps) -> np.ndarray:
        """Advance one step per input pair; returns (k, 6) rows of :data:`COLUMNS`."""
        return self.rows_trusted(*_inputs(u_l_mps, u_r_mps))

    def rows_trusted(self, u_l_mps: np.ndarray, u_r_mps: np.ndarray) -> np.ndarray:
        """Like :meth:`run` without the input checks: 1-D float64 arrays of equal length and
        finite values only (the stepper's hot path, which has checked them)."""
        out = np.empty((u_l_mps.size, 6))
        self._kernel(u_l_mps, u_r_mps, out)
        return out

    def run_trusted(self, u_l_mps: np.ndarray, u_r_mps: np.ndarray) -> None:
        """Like :meth:`run` without output rows or input checks: float64 arrays of equal length
        and finite values only (the stepper's hot path)."""
        self._kernel(u_l_mps, u_r_mps, self._empty)

    def advance(self, u_l_mps: float, u_r_mps: float, steps: int = 1) -> None:
        """Advance ``steps`` steps with constant track speeds [m/s], without output rows."""
        if steps <= 0:
            return
        if not (math.isfinite(u_l_mps) and math.isfinite(u_r_mps)):
            raise ValueError("track speeds must be finite")
        self._kernel(np.full(steps, float(u_l_mps)), np.full(steps, float(u_r_mps)),
                     self._empty)


class DynamicsModel(_FixedRateModel):
    """The steering dynamics model of doc/model.md, stepped at a fixed rate.

    Parameters
    ----------
    params : validated parameters.
    rate_hz : outer step rate; ``dt_s = 1/rate_hz``.
    """

    def __init__(self, params: Parameters, rate_hz: float = 100.0) -> None:
        super().__init__(params, rate_hz, dyn.N_STATE)
        self._const = pack_constants(params)
        self._xw, self._xp, self._wp = quadrature(params)

    def set_parameters(self, params: Parameters) -> None:
        """Switch to new parameters at the current step boundary; the state (pose, twist,
        integrator memory) carries on. The road-wheel layout must stay the same (the
        adaptation fits terrain and inertia, not the number of wheels or quadrature)."""
        xw, xp, wp = quadrature(params)
        if xp.shape != self._xp.shape:
            raise ValueError("set_parameters: the road-wheel layout or quadrature changed")
        self.params = params
        self._const = pack_constants(params)
        self._xw, self._xp, self._wp = xw, xp, wp

    def _kernel(self, ul: np.ndarray, ur: np.ndarray, out: np.ndarray) -> None:
        dyn.dynamics_run(self._state, self._const, self._xw, self._xp, self._wp, ul, ur,
                         self.dt_s, out)

    @property
    def pose(self) -> tuple[float, float, float]:
        """(X [m], Y [m], theta [rad]) in odom."""
        s = self._state
        return float(s[dyn.S_X]), float(s[dyn.S_Y]), float(s[dyn.S_TH])

    @property
    def twist(self) -> tuple[float, float, float]:
        """(v_x [m/s], v_y [m/s], omega [rad/s]) in base_link."""
        s = self._state
        return float(s[dyn.S_VX]), float(s[dyn.S_VY]), float(s[dyn.S_W])

    def pose_twist(self) -> tuple[float, float, float, float, float, float]:
        """:attr:`pose` + :attr:`twist` in one read of the state (the node's hot path)."""
        vx, vy, w, th, x, y = self._state[:6].tolist()     # S_VX, ..., S_Y
        return x, y, th, vx, vy, w

    def forces(self, u_l_mps: float, u_r_mps: float) -> dict[str, np.ndarray | float]:
        """Forces and loads at the current state for track speeds (u_l, u_r) [m/s].

        Returns ``accel`` (dv_x, dv_y, domega) [m/s^2, rad/s^2], ``jacobian`` (3, 3) of it in
        (v_x, v_y, omega) at fixed loads, ``wheel_load_n`` (2, n) per road wheel (row 0 left,
        front first), ``track_load_n`` (N_l, N_r) of Eq. 18, ``shear_fx_n`` per track, and the
        consistent ``ax_mps2``, ``ay_mps2`` (F/m in base_link).
        """
        n = self._xw.size
        f, jm = np.zeros(3), np.zeros((3, 3))
        pc, nload, fxt = np.zeros((2, n)), np.zeros(2), np.zeros(2)
        ld = self._state[dyn.S_AX:dyn.S_AX + 4].copy()
        dyn.forces_at(self._const, self._xw, self._xp, self._wp, self._state, float(u_l_mps),
                      float(u_r_mps), f, jm, pc, nload, fxt, ld)
        c = self._const
        return {"accel": f, "jacobian": jm,
                "wheel_load_n": (pc - c[dyn.I_CB]) / c[dyn.I_TANPHI_L],
                "track_load_n": nload, "shear_fx_n": fxt,
                "ax_mps2": float(ld[0]), "ay_mps2": float(ld[1])}

    def stop(self) -> None:
        """Zero the twist and keep the pose (the node does this while its inputs are stale)."""
        self.set_twist(0.0, 0.0, 0.0)

    def set_twist(self, vx_mps: float, vy_mps: float, omega_radps: float) -> None:
        """Set the body twist (for tests and diagnostics); pose and integrator memory stay."""
        self._state[dyn.S_VX] = vx_mps
        self._state[dyn.S_VY] = vy_mps
        self._state[dyn.S_W] = omega_radps

    @property
    def counters(self) -> dict[str, int]:
        """Integrator statistics since the last reset: sub-steps, rejections, forced steps."""
        s = self._state
        return {"substeps": int(s[dyn.S_NSUB]), "rejected": int(s[dyn.S_NREJ]),
                "forced": int(s[dyn.S_NFORCED])}


class KinematicModel(_FixedRateModel):
    """The kinematic baseline (doc/model.md section 3, configured by the ``kinematic.*``
    parameters: differential drive with multipliers or ICR) with the same interface."""

    def __init__(self, params: Parameters, rate_hz: float = 100.0) -> None:
        super().__init__(params, rate_hz, kin.N_KSTATE)
        self._coef = pack_kinematic(params)

    def set_parameters(self, params: Parameters) -> None:
        """Switch to new parameters at the current step boundary; the pose carries on."""
        self.params = params
        self._coef = pack_kinematic(params)

    def stop(self) -> None:
        """Zero the twist and keep the pose."""
        self._state[3:] = 0.0

    def _kernel(self, ul: np.ndarray, ur: np.ndarray, out: np.ndarray) -> None:
        kin.kinematic_run(self._state, self._coef, ul, ur, self.dt_s, out)

    @property
    def pose(self) -> tuple[float, float, float]:
        s = self._state
        return float(s[0]), float(s[1]), float(s[2])

    @property
    def twist(self) -> tuple[float, float, float]:
        s = self._state
        return float(s[3]), float(s[4]), float(s[5])

    def pose_twist(self) -> tuple[float, float, float, float, float, float]:
        """:attr:`pose` + :attr:`twist` in one read of the state (the node's hot path)."""
        x, y, th, vx, vy, w = self._state[:6].tolist()
        return x, y, th, vx, vy, w

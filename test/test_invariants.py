"""Physical invariants of the dynamics model over the whole valid parameter space (hypothesis).

Every parameter is drawn within its spec bounds (log-uniform where the range spans decades);
a combination the coupled limits of ``parameters._check_validity`` refuse is moved onto the
valid side (the centre of gravity lowered, the track-run angle, cohesion or inertia reduced),
so the examples crowd the edges of the valid space, where the model was found to break. The
invariants:

* with both tracks at a speed u >= 0 the vehicle never moves backwards (nor turns); with
  different forward speeds neither, where the lateral grip is at least the longitudinal one
  (kappa >= 1; below, a light hull can spin out, see the test);
* its speed never exceeds s(kappa) times the largest track speed so far (plus a small margin):
  s = 1 for isotropic shear (kappa >= 1); with kappa < 1 the model's friction is anisotropic
  and the tracks can push the hull sideways a little faster than the belts run, at most
  s(kappa) = max over a in [0, 1] of sqrt((1 - a)(1 + a (1/kappa - 1))) (an element whose
  ground speed exceeds that loses energy whatever its slip);
* a rolling resistance larger than the traction the soil can give stalls the vehicle: it
  creeps at most at the speed where f N tanh(v / v_eps) meets that traction (plus v_eps in
  the first step from rest), never reverses;
* the kinetic energy never exceeds the work the tracks did, sum over tracks of u F_x dt;
* no step is forced past the integrator's sub-step cap, and every state is finite.

TRACKDYN_ODOM_FUZZ=large runs 10x the examples.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from trackdyn_odom.model.models import DynamicsModel
from trackdyn_odom.model.parameters import (G_MPS2, MODEL_SPEC_BY_NAME, ParameterError,
                                            Parameters, validity_margins)

LARGE = os.environ.get("TRACKDYN_ODOM_FUZZ", "").lower() == "large"
EXAMPLES = 400 if LARGE else 40
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
SPEED_MARGIN_MPS = 0.02      # plus 2 %: the integrator's tolerance and the smoothing of v_eps


def _range(name: str) -> tuple[float, float]:
    spec = MODEL_SPEC_BY_NAME[name]
    low = spec.lower if spec.lower is not None else 0.0
    high = spec.upper
    return float(low), float(high) - (1e-9 if spec.lt is not None else 0.0)


def _log(name: str, low: float | None = None, high: float | None = None):
    lo, hi = _range(name)
    lo, hi = max(lo, low or lo, 1e-12), min(hi, high or hi)
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


def _lin(name: str):
    lo, hi = _range(name)
    return st.floats(lo, hi)


@st.composite
def parameter_sets(draw) -> Parameters:
    """A valid parameter set anywhere in the spec's bounds, crowding the validity limits."""
    L = draw(_log("vehicle.contact_length_m"))
    B = draw(_log("vehicle.tread_m"))
    n = draw(st.integers(2, 20))
    # l: the patches must fit in L (the layout check), at least the spec's minimum
    l_max = min(L / n, _range("vehicle.wheel_contact_length_m")[1])
    lw = max(_range("vehicle.wheel_contact_length_m")[0], l_max * draw(st.floats(0.02, 1.0)))
    assume(n * lw <= L)
    m = draw(_log("vehicle.mass_kg"))
    gyration = draw(st.floats(math.log(0.1), 0.0).map(math.exp)) * math.hypot(L, B)
    values = {
        "vehicle.mass_kg": m, "vehicle.contact_length_m": L, "vehicle.tread_m": B,
        "vehicle.road_wheels": n, "vehicle.wheel_contact_length_m": lw,
        "vehicle.yaw_inertia_kgm2": min(m * gyration ** 2, _range("vehicle.yaw_inertia_kgm2")[1]),
        "vehicle.track_width_m": draw(_log("vehicle.track_width_m")),
        "vehicle.cog_height_m": draw(st.one_of(st.just(0.0),
                                               _log("vehicle.cog_height_m", low=1e-3))),
        "vehicle.approach_angle_deg": draw(st.one_of(st.just(0.0),
                                                     _lin("vehicle.approach_angle_deg"))),
        "vehicle.departure_angle_deg": draw(st.one_of(st.just(0.0),
                                                      _lin("vehicle.departure_angle_deg"))),
        "terrain.cohesion_pa": draw(st.one_of(st.just(0.0),
                                              _log("terrain.cohesion_pa", low=1e-3))),
        "terrain.friction_angle_deg": draw(_lin("terrain.friction_angle_deg")),
        "terrain.shear_modulus_m": draw(_log("terrain.shear_modulus_m")),
        "terrain.rolling_resistance": draw(_lin("terrain.rolling_resistance")),
        "terrain.lateral_shear_ratio": draw(_log("terrain.lateral_shear_ratio")),
        "model.min_track_speed_mps": draw(st.one_of(st.just(0.05),
                                                    _log("model.min_track_speed_mps"))),
        "model.rolling_sign_eps_mps": draw(st.one_of(st.just(0.05),
                                                     _log("model.rolling_sign_eps_mps"))),
        "model.quadrature_points": draw(st.sampled_from([1, 2, 5, 16])),
        "model.shear_displacement": draw(st.sampled_from(["resultant", "longitudinal"])),
    }
    return _valid(values)


def _valid(values: dict) -> Parameters:
    """``values`` moved onto the valid side of the coupled limits (a few % inside)."""
    area = 2 * values["vehicle.road_wheels"] * values["vehicle.track_width_m"] * \
        values["vehicle.wheel_contact_length_m"]
    values["terrain.cohesion_pa"] = min(values["terrain.cohesion_pa"],
                                        0.99 * values["vehicle.mass_kg"] * G_MPS2 / area)
    try:
        # both tipping margins are proportional to h: lower h until both are 0.98 at most
        per_m = validity_margins(Parameters().replace({**values, "vehicle.cog_height_m": 1.0}))
    except ParameterError:
        assume(False)
    worst = max(per_m["pitch_over"], per_m["roll_over"])
    if worst * values["vehicle.cog_height_m"] >= 0.98:
        values["vehicle.cog_height_m"] = 0.98 / worst
    try:
        return Parameters().replace(values)
    except ParameterError:
        assume(False)
    raise AssertionError("not reached")


def s_kappa(kappa: float) -> float:
    """The speed bound of the anisotropic friction law, in units of the track speed."""
    if kappa >= 1.0:
        return 1.0
    a = np.linspace(0.0, 1.0, 4001)
    return float(np.sqrt(((1.0 - a) * (1.0 + a * (1.0 / kappa - 1.0))).max()))


def _run(params: Parameters, ul: np.ndarray, ur: np.ndarray) -> tuple[np.ndarray, DynamicsModel]:
    m = DynamicsModel(params)
    out = m.run(ul, ur)
    assert np.all(np.isfinite(out))
    assert m.counters["forced"] == 0, m.counters
    return out, m


forward = st.floats(0.0, 5.0)


@SETTINGS
@given(parameter_sets(), st.lists(st.tuples(forward, st.integers(1, 150)), min_size=1,
                                  max_size=4))
def test_both_tracks_forward_never_drive_backwards(params, segs):
    """Both tracks at a speed u >= 0 (starts, changes, stops): never backwards, never faster
    than the fastest u so far, and no yaw at all (mirror exactness)."""
    u = np.concatenate([np.full(k, a) for a, k in segs])
    out, _ = _run(params, u, u)
    assert out[:, 3].min() >= -1e-3, (out[:, 3].min(), params)
    assert np.all(out[:, [1, 2, 4, 5]] == 0.0)
    assert np.all(out[:, 3] <= 1.02 * np.maximum.accumulate(u) + SPEED_MARGIN_MPS)


@SETTINGS
@given(parameter_sets(), forward, forward)
def test_forward_tracks_turning_never_drive_backwards_nor_faster_than_the_tracks(params, u_l,
                                                                                  u_r):
    """Different forward speeds from rest: the speed stays within s(kappa) max u. Where the
    lateral grip is at least the longitudinal one (kappa >= 1) the hull never moves backwards
    either; below, a light hull with little yaw inertia can spin out like a car on ice (the
    velocity keeps its direction while the body turns under it, v_x < 0 in base_link): that
    is the rotating frame, not a force pushing it back, and the energy bound still holds."""
    out, _ = _run(params, np.full(300, u_l), np.full(300, u_r))
    if params.terrain.lateral_shear_ratio >= 1.0:
        assert out[:, 3].min() >= -1e-3, (out[:, 3].min(), params)
    speed = np.hypot(out[:, 3], out[:, 4]).max()
    bound = s_kappa(params.terrain.lateral_shear_ratio) * max(u_l, u_r)
    assert speed <= 1.02 * bound + SPEED_MARGIN_MPS, (speed, bound, params)


speeds = st.floats(min_value=-5.0, max_value=5.0)
segments = st.lists(st.tuples(speeds, speeds, st.integers(min_value=1, max_value=100)),
                    min_size=1, max_size=6)


@SETTINGS
@given(parameter_sets(), segments)
def test_speed_is_bounded_by_the_fastest_track_so_far(params, segs):
    ul = np.concatenate([np.full(k, a) for a, _, k in segs])
    ur = np.concatenate([np.full(k, b) for _, b, k in segs])
    out, _ = _run(params, ul, ur)
    so_far = np.maximum.accumulate(np.maximum(np.abs(ul), np.abs(ur)))
    speed = np.hypot(out[:, 3], out[:, 4])
    bound = 1.02 * s_kappa(params.terrain.lateral_shear_ratio) * so_far + SPEED_MARGIN_MPS
    assert np.all(speed <= bound), (float((speed - bound).max()), params)


@SETTINGS
@given(parameter_sets(), st.floats(0.1, 5.0), st.floats(1.05, 3.0))
def test_resistance_beyond_the_traction_stalls_instead_of_reversing(params, u, excess):
    """doc/model.md 10: the paper's sign (the belt's) drove the hull backwards, -16 m/s."""
    tan_phi = math.tan(math.radians(params.terrain.friction_angle_deg))
    f = min(0.999, excess * tan_phi)
    assume(f > 1.02 * tan_phi)
    params = _valid({**params.to_flat(), "terrain.cohesion_pa": 0.0,
                     "terrain.rolling_resistance": f})
    out, _ = _run(params, np.full(300, u), np.full(300, u))
    veps = params.model.rolling_sign_eps_mps
    creep = veps * math.atanh(min(tan_phi / f, 1.0 - 1e-12))
    assert out[:, 3].min() >= -1e-3, params
    # plus v_eps: the first step from rest overshoots by up to the smoothing scale
    assert out[:, 3].max() <= 1.05 * creep + veps + 1e-3, (out[:, 3].max(), creep, params)


def test_soft_clay_and_high_rolling_resistance_stall_or_are_refused():
    """Soft clay and f > tan(phi) stall; the others are refused."""
    base = Parameters()
    clay = base.replace({"terrain.friction_angle_deg": 0.0, "terrain.cohesion_pa": 5000.0})
    sticky = base.replace({"terrain.rolling_resistance": 0.62})
    for p in (clay, sticky):
        out, _ = _run(p, np.full(3000, 2.0), np.full(3000, 2.0))
        assert out[:, 3].min() >= 0.0 and out[:, 3].max() < 0.2     # was -16 and -6.7 m/s
    with pytest.raises(ParameterError, match="tip the vehicle over an end of its tracks"):
        base.replace({"vehicle.contact_length_m": 0.5, "vehicle.wheel_contact_length_m": 0.1})
    with pytest.raises(ParameterError, match="friction_angle_deg"):
        base.replace({"terrain.friction_angle_deg": 89.9})


@SETTINGS
@given(parameter_sets(), segments)
def test_kinetic_energy_is_bounded_by_the_work_of_the_tracks(params, segs):
    """dKE/dt = sum of the element forces times their ground velocities plus the rolling
    resistance's power; friction against the sliding velocity and a resistance against the
    hull's motion only take energy, so KE(t) <= integral of sum u_sigma F_x,sigma dt."""
    ul = np.concatenate([np.full(k, a) for a, _, k in segs])
    ur = np.concatenate([np.full(k, b) for _, b, k in segs])
    v = params.vehicle
    m = DynamicsModel(params, rate_hz=1000.0)       # finer steps: the work is summed per step
    work = 0.0
    for a, b in zip(np.repeat(ul, 10), np.repeat(ur, 10)):
        with np.errstate(divide="ignore", invalid="ignore"):   # wheel loads of phi = 0
            f0 = m.forces(a, b)["shear_fx_n"]
            m.advance(a, b)
            f1 = m.forces(a, b)["shear_fx_n"]
        work += 0.5 * (a * (f0[0] + f1[0]) + b * (f0[1] + f1[1])) * m.dt_s
        vx, vy, om = m.twist
        kinetic = 0.5 * v.mass_kg * (vx * vx + vy * vy) + 0.5 * v.yaw_inertia_kgm2 * om * om
        scale = 0.5 * v.mass_kg * 25.0
        assert kinetic <= work + 0.02 * abs(work) + 1e-4 * scale, (kinetic, work, params)
    assert m.counters["forced"] == 0

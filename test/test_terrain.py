"""The terrain library: files as calibrate writes them, refusals, switching in the stepper."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.model.parameters import NodeSettings, ParameterError
from trackdyn_odom.model.stepping import NS, FixedRateStepper
from trackdyn_odom.model.terrains import TerrainSelector
from trackdyn_odom.tools.io.paramfile import load, write_parameter_file
from trackdyn_odom.tools.io.terrainfile import load_library, read_terrain

REPO = Path(__file__).resolve().parents[1]
VEHICLE = REPO / "config" / "peer_tracked.yaml"


def terrain_file(path: Path, friction_deg: float, k_m: float, twist_w: float = 0.01,
                 **changes) -> Path:
    """A terrain file as calibrate writes one: the vehicle's file with other soil values and
    a twist noise."""
    params, _ = load(VEHICLE)
    params = params.replace({"terrain.friction_angle_deg": friction_deg,
                             "terrain.shear_modulus_m": k_m, **changes})
    write_parameter_file(path, params, "test terrain",
                         {"twist_covariance_diagonal": [0.001, 0.002, 1e6, 1e6, 1e6, twist_w]})
    return path


@pytest.fixture()
def two(tmp_path):
    return (terrain_file(tmp_path / "slick.yaml", 5.71, 0.001),
            terrain_file(tmp_path / "grip.yaml", 19.3, 0.004, twist_w=0.02))


def test_a_terrain_is_the_files_soil_kinematic_and_twist_noise_named_by_its_stem(two):
    base, _ = load(VEHICLE)
    lib = load_library(two, base)
    assert lib.names == ("slick", "grip")
    grip = lib.get("grip")
    assert grip.terrain.friction_angle_deg == pytest.approx(19.3)
    assert grip.terrain.shear_modulus_m == pytest.approx(0.004)
    assert grip.noise["twist_covariance_diagonal"][5] == pytest.approx(0.02)
    # the node's vehicle and model options, the terrain's soil
    p = grip.parameters(base)
    assert p.vehicle == base.vehicle and p.model == base.model
    assert p.terrain == grip.terrain
    cfg = grip.settings(NodeSettings())
    assert cfg.twist_covariance_diagonal[5] == pytest.approx(0.02)


def test_another_vehicles_file_is_refused_with_one_line(tmp_path, two):
    base, _ = load(VEHICLE)
    other = terrain_file(tmp_path / "heavy.yaml", 20.0, 0.004, **{"vehicle.mass_kg": 80.0})
    with pytest.raises(ParameterError) as err:
        load_library([two[0], other], base)
    text = str(err.value)
    assert "\n" not in text and "heavy" in text and "vehicle.mass_kg = 80" in text
    assert "another vehicle" in text


def test_duplicate_names_unreadable_files_and_unknown_names_are_refused(tmp_path, two):
    base, _ = load(VEHICLE)
    (tmp_path / "b").mkdir()
    dup = terrain_file(tmp_path / "b" / "slick.yaml", 6.0, 0.001)
    with pytest.raises(ParameterError, match="two terrains named 'slick'"):
        load_library([two[0], dup], base)
    with pytest.raises(ParameterError, match="not found"):
        load_library([two[0], tmp_path / "missing.yaml"], base)
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\x00\x01\x02 not yaml")
    with pytest.raises(ParameterError) as err:
        read_terrain(bad, base)
    assert "\n" not in str(err.value) and "bad.yaml" in str(err.value)
    lib = load_library(two, base)
    with pytest.raises(ParameterError, match=r"unknown terrain 'mud' \(the library: slick, "
                                             r"grip\)"):
        TerrainSelector(lib, "mud")
    with pytest.raises(ParameterError, match="empty"):
        load_library([], base)


def test_node_settings_refuse_a_terrain_outside_the_library():
    with pytest.raises(ParameterError, match="not in terrain_files"):
        NodeSettings(terrain_files=("a/slick.yaml", "grip.yaml"), terrain="mud")
    with pytest.raises(ParameterError, match="needs terrain_files"):
        NodeSettings(terrain="grip")
    with pytest.raises(ParameterError, match="terrain_select = auto: needs terrain_files"):
        NodeSettings(terrain_select="auto")
    with pytest.raises(ParameterError, match="adapt with terrain_files"):
        NodeSettings(terrain_files=("grip.yaml",), adapt=True)
    # auto needs a gyro, not the gyro's heading
    NodeSettings(terrain_files=("grip.yaml",), terrain_select="auto")
    cfg = NodeSettings(terrain_files=("a/slick.yaml", "grip.yaml"), terrain="slick")
    assert cfg.terrain_files == ("a/slick.yaml", "grip.yaml")
    with pytest.raises(ParameterError, match="list of non-empty strings"):
        NodeSettings(terrain_files=("",))


def drive(st, t0_s, t1_s, ul, ur, hz=50.0):
    for k in range(int(round((t1_s - t0_s) * hz))):
        t = int(round((t0_s + k / hz) * NS))
        st.add_sample(t, 0, ul)
        st.add_sample(t, 1, ur)
    st.advance_to(int(round(t1_s * NS)))


def test_a_switch_swaps_both_models_at_a_step_boundary_and_the_pose_carries_on(two):
    base, _ = load(VEHICLE)
    lib = load_library(two, base)
    cfg = NodeSettings()
    slick, grip = lib.get("slick"), lib.get("grip")
    st = FixedRateStepper(slick.parameters(base), 100.0, 0.5, slick.settings(cfg))
    drive(st, 0.0, 5.0, 0.6, 1.2)
    before = st.dynamics.pose + st.dynamics.twist
    kin_before = st.kinematic.pose
    cov_before = st.dynamics_cov.matrix.copy()
    st.switch_terrain(grip.parameters(base), grip.settings(cfg))
    # nothing moved at the switch
    assert st.dynamics.pose + st.dynamics.twist == before
    assert st.kinematic.pose == kin_before
    np.testing.assert_array_equal(st.dynamics_cov.matrix, cov_before)
    assert st.dynamics.params.terrain == grip.terrain
    assert st.kinematic.params.kinematic == grip.kinematic
    # one step later: close to where it was (no jump), and on the new soil from then on
    drive(st, 5.0, 5.01, 0.6, 1.2)
    x0, y0, th0 = before[:3]
    x1, y1, th1 = st.dynamics.pose
    assert math.hypot(x1 - x0, y1 - y0) < 0.02 and abs(th1 - th0) < 0.02
    assert np.trace(st.dynamics_cov.matrix) >= np.trace(cov_before)    # grows on, no reset
    # the same drive on grip from the switch: a reference stepper that starts from the state
    drive(st, 5.01, 10.0, 0.6, 1.2)
    fixed = FixedRateStepper(slick.parameters(base), 100.0, 0.5, slick.settings(cfg))
    drive(fixed, 0.0, 10.0, 0.6, 1.2)
    assert st.dynamics.pose != fixed.dynamics.pose         # the soil changed the motion


def test_the_selector_queues_requests_and_keeps_a_timeline(two):
    base, _ = load(VEHICLE)
    sel = TerrainSelector(load_library(two, base), None, "topic")
    assert sel.active == "slick"
    sel.start(0)
    with pytest.raises(ParameterError, match="the library: slick, grip"):
        sel.request("mud", "parameter")
    assert sel.pending is None
    sel.request("grip", "parameter")
    assert sel.active == "slick" and sel.pending == ("grip", "parameter")
    sw = sel.take_pending(5 * NS)
    assert sw is not None and sel.active == "grip" and sel.since_ns == 5 * NS
    assert sel.take_pending(6 * NS) is None
    assert sel.on_message("mud") == "unknown"
    assert sel.on_message("mud") == "unknown_again"
    assert sel.on_message("slick") == "" and sel.pending == ("slick", "topic")
    assert [(s.t_ns, s.name, s.why) for s in sel.timeline] == [(0, "slick", "start"),
                                                               (5 * NS, "grip", "parameter")]


def test_the_automatic_choice_costs_under_2_percent_of_a_core_per_terrain():
    from trackdyn_odom.tools.evaluation.terrain_bench import terrain_cost

    cost = terrain_cost(5.0)
    assert set(cost["auto_extra_cpu_percent_of_one_core"]) == {"1", "2", "3"}
    assert cost["per_terrain_cpu_percent_of_one_core"] < 2.0, cost


def test_a_hostile_terrain_topic_is_remembered_in_bounded_memory(two):
    from trackdyn_odom.model.terrains import MAX_NAME_CHARS, MAX_UNKNOWN_NAMES

    base, _ = load(VEHICLE)
    sel = TerrainSelector(load_library(two, base), None, "topic")
    long = "x" * 1_000_000
    assert sel.on_message(long) == "unknown"
    assert sel.on_message(long) == "unknown_again"
    for k in range(MAX_UNKNOWN_NAMES + 50):
        sel.on_message(f"name{k}")
    assert len(sel._unknown_seen) == MAX_UNKNOWN_NAMES
    assert max(len(n) for n in sel._unknown_seen) <= MAX_NAME_CHARS
    assert sel.active == "slick" and sel.pending is None


@pytest.mark.parametrize("verdict", [None, "the reference lags the wheel speeds by 2.0 s"])
def test_auto_scores_the_references_motion_over_windows_and_a_refused_one_gives_nothing(
        two, verdict):
    """No gyro; the reference is the grip model's own pose (what a grip ground does) while
    the library starts on slick, turning: each 2 τ window's motion is the evidence, and the
    choice asks for grip. A reference the checks refused gives no window and no evidence."""
    from trackdyn_odom.model.models import DynamicsModel
    from trackdyn_odom.model.terrain_auto import AutoTerrain, integrated_noise

    base, _ = load(VEHICLE)
    lib = load_library(two, base)
    cfg = NodeSettings(terrain_files=tuple(map(str, two)), terrain_select="auto")
    sel = TerrainSelector(lib, None, "auto")
    auto = AutoTerrain(lib, base, cfg, sel)
    auto.reference_verdict(verdict, 0.0)
    ground = DynamicsModel(lib.get("grip").parameters(base), cfg.rate_hz)
    dt_ns = int(NS / cfg.rate_hz)
    for k in range(int(20 * cfg.rate_hz)):
        ul, ur = np.array([0.6]), np.array([1.2 if (k // 300) % 2 else 0.9])
        auto.observe(ul, ur, None, None)
        ground.run_trusted(ul, ur)
        t_ns = (k + 1) * dt_ns
        auto.mark(t_ns)
        if k % 5 == 4:                                   # a 20 Hz reference
            auto.observe_reference(t_ns, *ground.pose)
        if sel.pending is not None:
            break
    if verdict is None:
        assert sel.pending == ("grip", "auto") and auto.reference_windows >= 1
        assert auto.diagnostics()["terrain_reference_window_s"] == "2.00"   # 2 τ, τ = 1 s
    else:
        assert sel.pending is None and auto.reference_windows == 0
        assert auto.evidence == [0.0, 0.0]
        assert auto.diagnostics()["terrain_reference"] == f"no evidence: {verdict}"
    # the integrated correlated noise tends to 2 τ σ² W for W >> τ
    assert integrated_noise(0.01, 1.0, 1000.0) == pytest.approx(2 * 1.0 * 0.01 * 1000.0,
                                                               rel=2e-3)

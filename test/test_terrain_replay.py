"""The terrain library offline (``replay --terrains``): the same stepping as the node, the
timeline of the active terrain, --terrain NAME exactly --params NAME's file, the automatic
choice on the crossing drive, and refusals with one line."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from test_terrain import terrain_file

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "test" / "data"
VEHICLE = str(REPO / "config" / "peer_tracked.yaml")
SLICK, GRIP = str(REPO / "config" / "slick.yaml"), str(REPO / "config" / "grip.yaml")
CUT = str(DATA / "peer_tracked_terrain" / "cross_slick_grip_cut")


def run(cli_cmd, *args, expect=0):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(cli_cmd + list(args), capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == expect, proc.stderr
    return proc


def replay_json(cli_cmd, tmp_path, bag, *args, name="r.json"):
    out = tmp_path / name
    run(cli_cmd, "replay", str(bag), "--output", str(out), *args)
    return json.loads(out.read_text())


@pytest.mark.parametrize("bag,terrain,path", [
    (DATA / "peer_tracked" / "general", "slick", SLICK),
    (DATA / "peer_tracked_terrain" / "grip_general", "grip", GRIP)])
def test_terrain_name_gives_exactly_what_its_file_gives(cli_cmd, tmp_path, bag, terrain, path):
    lib = replay_json(cli_cmd, tmp_path, bag, "--params", VEHICLE, "--terrains", SLICK, GRIP,
                      "--terrain", terrain, name="lib.json")
    own = replay_json(cli_cmd, tmp_path, bag, "--params", path, name="own.json")
    # the models' rows; the gyro-aided ones use the gyro scale of --params (a gyro's
    # property, which calibrate writes beside the terrain), so they are compared only where
    # the terrain's file gives none
    for row in ("dynamics", "kinematic"):
        assert lib["models"][row] == own["models"][row]
    if "imu_yaw_scale" not in Path(path).read_text():
        assert lib["models"] == own["models"]
    assert lib["terrain_timeline"] == [{"time_s": 0.0, "name": terrain, "why": "start"}]
    assert lib["terrains"] == {"slick": SLICK, "grip": GRIP}


def test_the_terrain_topic_switches_at_its_log_times(cli_cmd, tmp_path):
    rep = replay_json(cli_cmd, tmp_path, CUT, "--params", VEHICLE, "--terrains", SLICK, GRIP,
                      "--terrain-topic", "/terrain")
    assert [(e["name"], e["why"]) for e in rep["terrain_timeline"]] == \
        [("slick", "start"), ("grip", "topic")]
    # the ground changes 20 s into the cut (62 s into the drive), at the next step
    assert rep["terrain_timeline"][1]["time_s"] == pytest.approx(20.0, abs=0.011)
    fixed = replay_json(cli_cmd, tmp_path, CUT, "--params", VEHICLE, "--terrains", SLICK,
                        GRIP, "--terrain", "slick", name="fixed.json")
    assert rep["models"]["dynamics"]["mean_position_error_m"] < \
        fixed["models"]["dynamics"]["mean_position_error_m"]


def test_unknown_names_on_the_terrain_topic_are_warned_once_and_ignored(cli_cmd, tmp_path):
    a = terrain_file(tmp_path / "sand.yaml", 25.0, 0.01)
    b = terrain_file(tmp_path / "clay.yaml", 15.0, 0.02)
    out = tmp_path / "r.json"
    proc = run(cli_cmd, "replay", CUT, "--params", VEHICLE, "--terrains", str(a), str(b),
               "--terrain-topic", "/terrain", "--output", str(out))
    warned = [ln for ln in proc.stderr.splitlines() if "not in the library" in ln]
    assert len(warned) == 2 and "'slick'" in warned[0] and "'grip'" in warned[1], proc.stderr
    assert json.loads(out.read_text())["terrain_timeline"] == [
        {"time_s": 0.0, "name": "sand", "why": "start"}]


def test_auto_finds_the_crossing_from_the_gyro(cli_cmd, tmp_path):
    rep = replay_json(cli_cmd, tmp_path, CUT, "--params", VEHICLE, "--terrains", SLICK, GRIP,
                      "--terrain-select", "auto")
    names = [(e["name"], e["why"]) for e in rep["terrain_timeline"]]
    assert names == [("slick", "start"), ("grip", "auto")]
    # the drive turns as it crosses: the models part at once by far more than their scale
    # errors, so the switch comes within the turn's first second, not after seconds of the
    # wrong terrain's heading error
    topic = replay_json(cli_cmd, tmp_path, CUT, "--params", VEHICLE, "--terrains", SLICK,
                        GRIP, "--terrain-topic", "/terrain", name="topic.json")
    truth = topic["terrain_timeline"][1]["time_s"]
    assert 0.0 <= rep["terrain_timeline"][1]["time_s"] - truth <= 1.0, (rep, truth)


@pytest.mark.parametrize("outage_s,expect", [(35, [("slick", "start"), ("grip", "auto")]),
                                              (15, [("slick", "start")])])
def test_auto_from_the_reference_without_a_gyro_switches_and_holds_in_an_outage(
        cli_cmd, tmp_path, outage_s, expect):
    """No gyro (a topic the bag lacks); the truth before --outage is the reference. The
    ground changes 20 s into the cut: with the reference until 35 s the choice finds it within
    the first windows on grip; with the reference gone at 15 s nothing gives evidence and the
    choice holds."""
    rep = replay_json(cli_cmd, tmp_path, CUT, "--params", VEHICLE, "--terrains", SLICK, GRIP,
                      "--terrain-select", "auto", "--outage", str(outage_s),
                      "--imu-topic", "/no_gyro")
    assert [(e["name"], e["why"]) for e in rep["terrain_timeline"]] == expect, rep
    assert rep["terrain_reference_until_s"] == outage_s
    if len(expect) > 1:
        assert 20.0 <= rep["terrain_timeline"][1]["time_s"] <= 22.0, rep["terrain_timeline"]


@pytest.mark.parametrize("fault", ["lag 2 s", "scale x2"])
def test_an_unusable_reference_gives_the_choice_no_evidence_and_says_why(fault):
    """The adaptation's checks judge the reference: lagging 2 s (beyond the 1 s they measure
    and remove) or in other units (twice the path), it gives no evidence; the choice stays on
    slick through the crossing, and the replay says why."""
    import dataclasses

    from trackdyn_odom.model.parameters import NodeSettings
    from trackdyn_odom.model.terrain_auto import AutoTerrain
    from trackdyn_odom.model.terrains import TerrainSelector, TerrainSwitcher
    from trackdyn_odom.tools.adaptation.reference import ReferenceCheck
    from trackdyn_odom.tools.fitting.latency import shift_truth
    from trackdyn_odom.tools.io.bagio import read_bag
    from trackdyn_odom.tools.io.paramfile import load
    from trackdyn_odom.tools.io.terrainfile import load_library
    from trackdyn_odom.tools.metrics.replay import ReplayTerrain, replay

    params, _ = load(VEHICLE)
    data = read_bag(CUT, imu_topic=None)
    tr = data.truth
    if fault == "scale x2":
        bad = dataclasses.replace(tr, x_m=2.0 * tr.x_m, y_m=2.0 * tr.y_m)
    else:
        bad = shift_truth(data, -2.0).truth
    library = load_library([SLICK, GRIP], params)
    cfg = NodeSettings(terrain_files=(SLICK, GRIP), terrain_select="auto")

    def run(truth):
        sel = TerrainSelector(library, None, "auto")
        switcher = TerrainSwitcher(sel, params, cfg, AutoTerrain(library, params, cfg, sel))
        terrain = ReplayTerrain(switcher, reference=(truth.t_ns, truth.x_m, truth.y_m,
                                                     truth.yaw_rad), check=ReferenceCheck(cfg))
        run_params, run_cfg = switcher.start_values()
        return replay(data, run_params, cfg.rate_hz, settings=run_cfg, terrain=terrain), \
            switcher.auto

    good, _ = run(tr)                      # the same drive with its truth: it switches
    assert [s.name for s in good.terrain_timeline] == ["slick", "grip"]
    result, auto = run(bad)
    assert [s.name for s in result.terrain_timeline] == ["slick"]
    assert auto.reference_windows == 0 and auto.evidence == [0.0, 0.0]
    words = "lags the wheel speeds by" if fault == "lag 2 s" else "any calibration explains"
    assert any("no evidence" in w and words in w for w in result.terrain_warnings), \
        result.terrain_warnings
    assert auto.diagnostics()["terrain_reference"].startswith("no evidence: ")


@pytest.mark.heavy
def test_auto_keeps_one_of_two_calibrations_of_one_ground(cli_cmd, tmp_path):
    """marmotte's snow calibrated twice (run 1, run 2): the two files' terrain values differ
    (friction angle, K), their yaw rates do not beyond their scale errors. On held-out
    run3_part1 the one with the smaller claimed noise fits the gyro better but is twice as
    bad in position: `auto` from the first stays on it (target: at most 1.03x the fixed
    terrain)."""
    mb = DATA / "marmotte_boreal"
    vehicle = str(REPO / "config" / "marmotte.yaml")
    snow_a, snow_b = str(tmp_path / "snow_a.yaml"), str(tmp_path / "snow_b.yaml")
    run(cli_cmd, "calibrate", str(mb / "marmotte_boreal_run1_part1"),
        str(mb / "marmotte_boreal_run1_part2"), "--params", vehicle, "--output", snow_a)
    run(cli_cmd, "calibrate", str(mb / "marmotte_boreal_run2_part1"), "--params", vehicle,
        "--output", snow_b)
    bag = mb / "marmotte_boreal_run3_part1"
    lib = ["--params", snow_a, "--terrains", snow_a, snow_b]
    auto = replay_json(cli_cmd, tmp_path, bag, *lib, "--terrain-select", "auto")
    fixed = replay_json(cli_cmd, tmp_path, bag, *lib, "--terrain", "snow_a", name="f.json")
    assert [e["name"] for e in auto["terrain_timeline"]] == ["snow_a"], auto
    err = {k: r["models"]["dynamics"]["mean_position_error_m"] for k, r in
           (("auto", auto), ("fixed", fixed))}
    assert err["auto"] <= 1.03 * err["fixed"], err


@pytest.mark.parametrize("args,words", [
    (["--terrain", "grip"], "--terrain needs --terrains"),
    (["--terrains", SLICK, GRIP], "needs --terrain NAME"),
    (["--terrains", SLICK, GRIP, "--terrain", "mud"], "unknown terrain 'mud'"),
    (["--terrains", SLICK, str(REPO / "config" / "marmotte.yaml"), "--terrain", "slick"],
     "another vehicle"),
    (["--terrains", SLICK, SLICK, "--terrain", "slick"], "two terrains named 'slick'"),
    (["--terrains", SLICK, GRIP, "--terrain-topic", "/nothing"], "no messages on /nothing"),
])
def test_bad_terrain_options_are_one_line_and_exit_2(cli_cmd, args, words):
    proc = run(cli_cmd, "replay", CUT, "--params", VEHICLE, *args, expect=2)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in proc.stderr, \
        proc.stderr


def test_evaluate_takes_the_terrain_options_and_refuses_them_alone(cli_cmd, tmp_path):
    train = str(DATA / "peer_tracked" / "turn_v0.5_R2")
    proc = run(cli_cmd, "evaluate", "--train", train, "--test", CUT, "--params", VEHICLE,
               "--terrain", "grip", expect=2)
    assert "--terrain needs --terrains" in proc.stderr and "Traceback" not in proc.stderr
    proc = run(cli_cmd, "evaluate", "--train", train, "--test", CUT, "--params", VEHICLE,
               "--terrains", SLICK, GRIP, "--terrain", "grip", "--outage", "0.5", expect=2)
    assert "needs --terrain-select auto" in proc.stderr and "Traceback" not in proc.stderr

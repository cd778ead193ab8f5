"""Calibrated baselines on data this project did not make: calibrate, truth delay, evaluate.

The bundled bags (test/data/README.md) are real Warthog drives (DRIVE, BSD-3-Clause) and runs
of an independent tracked-vehicle simulator. The figures asserted here are the README's.
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.bagio import NS, read_bag
from trackdyn_odom.tools.latency import estimate_truth_delay_s, shift_truth
from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.paramfile import load

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "test" / "data"
PEER = DATA / "peer_tracked"
WARTHOG = DATA / "warthog_drive"
DAY_A = sorted(str(p) for p in WARTHOG.glob("grass_2024_7_18*"))
DAY_B = sorted(str(p) for p in WARTHOG.glob("grass_2024_7_29*"))
MODELS = ("dynamics", "kinematic_uncalibrated", "kinematic", "icr")
KEYS = ("mean_position_error_m", "mean_position_error_pct", "mean_yaw_rate_error_deg_s",
        "final_position_error_m")


def run(cli_cmd, *args, timeout=600):
    return subprocess.run([*cli_cmd, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_bundled_bags_are_small_and_keep_their_license_notice():
    sizes = [p.stat().st_size for p in DATA.rglob("*") if p.is_file()]
    assert sum(sizes) < 4_000_000 and max(sizes) < 2_000_000
    notice = (DATA / "README.md").read_text()
    assert "BSD" in notice and "Copyright 2020-2023 the norlab_icp_mapper authors" in notice
    assert len(DAY_A) == 4 and len(DAY_B) == 6


def test_calibrate_fits_both_models_side_by_side(cli_cmd, tmp_path):
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", PEER / "general", "--params",
              REPO / "config" / "peer_tracked.yaml", "--output", out)
    assert res.returncode == 0, res.stderr
    assert "dynamics before" in res.stdout and "kinematic before" in res.stdout
    assert "dynamics model:" in res.stdout and "kinematic model:" in res.stdout
    fitted, _ = load(out, extra_keys=NODE_KEYS)     # with the twist noise
    base, _ = load(REPO / "config" / "peer_tracked.yaml")
    assert fitted.kinematic.tread_multiplier != base.kinematic.tread_multiplier
    assert fitted.terrain.lateral_shear_ratio != base.terrain.lateral_shear_ratio
    text = out.read_text()
    assert "tread_multiplier" in text and "kinematic before" in text


def test_calibrate_kinematic_only_and_bad_fit_lists(cli_cmd, tmp_path):
    out = tmp_path / "k.yaml"
    res = run(cli_cmd, "calibrate", PEER / "general", "--params",
              REPO / "config" / "peer_tracked.yaml", "--output", out, "--fit",
              "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr
    assert "dynamics before" not in res.stdout and "kinematic before" in res.stdout
    assert load(out, extra_keys=NODE_KEYS)[0].kinematic.tread_multiplier > 1.05
    for bad in (",", "kinematic.nope", "vehicle.mass_kg"):
        res = run(cli_cmd, "calibrate", PEER / "general", "--output", tmp_path / "x.yaml",
                  "--fit", bad)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.yaml").exists()


def test_truth_delay_estimate_recovers_a_known_lag():
    """Delaying a bag's truth by 0.3 s moves the estimate by 0.3 s (it also holds the
    vehicle's own yaw lag, which is why 'auto' is opt-in)."""
    data = read_bag(PEER / "general")
    base = estimate_truth_delay_s(data)
    lagged = shift_truth(data, -0.3)
    assert lagged.truth.t_ns.dtype == np.int64
    assert np.all(lagged.truth.t_ns - data.truth.t_ns == int(0.3 * NS))
    assert estimate_truth_delay_s(lagged) - base == pytest.approx(0.3, abs=0.02)
    straight = read_bag(PEER / "stop_and_go")
    assert estimate_truth_delay_s(straight) is None       # no turning: not determined


def test_real_epoch_truth_stamps_stay_exact_integers():
    """Epoch stamps (~1.7e18 ns) are above 2**53: a float64 round trip would move them."""
    from trackdyn_odom.tools.bagio import iter_raw

    data = read_bag(Path(DAY_A[0]))
    logged = [t for _, _, t, _ in iter_raw(DAY_A[0], ["/ground_truth/odom"])]
    assert data.truth.t_ns.dtype == np.int64 and data.truth.t_ns[0] > 2 ** 53
    assert data.truth.t_ns.tolist() == logged


@pytest.mark.parametrize("args, words", [
    (["--truth-delay", "soon"], "--truth-delay"),
    (["--truth-delay", "-1"], "--truth-delay"),
    (["--jobs", "0"], "--jobs"),
    (["--fit", "kinematic.tread_multiplier"], "--fit"),
])
def test_evaluate_refuses_bad_options_with_one_line(cli_cmd, args, words):
    res = run(cli_cmd, "evaluate", "--train", PEER / "general", "--test", PEER / "pivot", *args)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1


def _evaluate(cli_cmd, tmp_path, name, params, train, test, *extra):
    out = tmp_path / f"{name}.json"
    res = run(cli_cmd, "evaluate", "--params", REPO / "config" / params, "--train", *train,
              "--test", *test, "--output", out, "--jobs", "2", *extra)
    assert res.returncode == 0, res.stderr
    print(res.stdout)
    rep = json.loads(out.read_text())
    assert [Path(t["bag"]).name for t in rep["tests"]] == [Path(b).name for b in test]
    for t in rep["tests"] + [{"models": rep["summary"]}]:
        for m in MODELS:
            for k in KEYS:
                assert np.isfinite(t["models"][m][k]), (m, k)
    assert set(rep["fitted"]) == {"dynamics", "kinematic", "icr"}
    return rep, res.stdout


def test_evaluate_tracked_simulator(cli_cmd, tmp_path):
    """Train on `general`, test on the turns and the pivot: the README's figures."""
    test = [PEER / "turn_v0.5_R2", PEER / "turn_v1.5_R4", PEER / "pivot"]
    rep, table = _evaluate(cli_cmd, tmp_path, "peer", "peer_tracked.yaml", [PEER / "general"],
                           test)
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    assert "mean" in table and "icr" in table
    assert s["dynamics"] == pytest.approx(0.33, abs=0.08)
    assert s["kinematic"] == pytest.approx(3.91, abs=0.3)
    assert s["icr"] == pytest.approx(4.94, abs=0.4)
    assert s["kinematic_uncalibrated"] == pytest.approx(8.24, abs=0.3)
    assert s["dynamics"] * 3.0 <= s["kinematic"]          # the target: at least 3x better
    assert s["kinematic"] <= s["kinematic_uncalibrated"]
    assert s["icr"] <= s["kinematic_uncalibrated"]
    assert s["dynamics"] <= _uncalibrated_dynamics_pct("peer_tracked.yaml", test, 0.0)


def _uncalibrated_dynamics_pct(params_file, bags, delay_s):
    """Mean position error [% of distance] of the dynamics model with the base parameters."""
    from trackdyn_odom.tools.evaluation import metrics, replay
    from trackdyn_odom.tools.latency import resolve_truth_delay

    base, _ = load(REPO / "config" / params_file)
    pct = []
    for b in bags:
        data, _ = resolve_truth_delay(read_bag(b), delay_s)
        pct.append(metrics(data, replay(data, base))["models"]["dynamics"]
                   ["mean_position_error_pct"])
    return float(np.mean(pct))


@pytest.mark.parametrize("train, test, expected", [
    (DAY_A, DAY_B, {"dynamics": 1.94, "kinematic": 2.47, "icr": 2.52,
                    "kinematic_uncalibrated": 11.75}),
    (DAY_B, DAY_A, {"dynamics": 3.01, "kinematic": 1.47, "icr": 2.34,
                    "kinematic_uncalibrated": 17.03}),
], ids=["train_0718_test_0729", "train_0729_test_0718"])
def test_evaluate_real_warthog_drives(cli_cmd, tmp_path, train, test, expected):
    """Train on one day, test on the other, truth delay 0.2 s (the dataset's median ICP lag):
    the README's figures, within 10 % of each."""
    rep, _ = _evaluate(cli_cmd, tmp_path, "warthog", "warthog.yaml", train, test,
                       "--truth-delay", "0.2")
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    for m, value in expected.items():
        assert s[m] == pytest.approx(value, rel=0.1), (m, s)
    assert s["kinematic"] <= s["kinematic_uncalibrated"]
    assert s["icr"] <= s["kinematic_uncalibrated"]
    assert s["dynamics"] <= _uncalibrated_dynamics_pct("warthog.yaml", test, 0.2)
    assert all(t["truth_delay_s"] == 0.2 and t["truth_delay_source"] == "given"
               for t in rep["tests"])


def test_trajectory_objective_fits_drift_and_heading(cli_cmd, tmp_path):
    """--objective trajectory: 20 s window drift and heading change, reported before/after."""
    out = tmp_path / "t.yaml"
    res = run(cli_cmd, "calibrate", PEER / "general", "--params",
              REPO / "config" / "peer_tracked.yaml", "--output", out, "--objective",
              "trajectory", "--fit", "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr
    line = next(x for x in res.stdout.splitlines() if "window heading [deg]" in x)
    before, after = map(float, line.split()[-2:])
    assert after < 0.95 * before
    assert run(cli_cmd, "calibrate", PEER / "general", "--output", out, "--objective",
               "vibes").returncode == 2

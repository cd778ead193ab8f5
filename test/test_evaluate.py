"""Calibrated baselines on data this project did not make: calibrate, truth delay, evaluate.

The bundled bags (test/data/README.md) are real tracked drives (marmotte on snow) and real
Warthog drives (both DRIVE, BSD-3-Clause), and runs of an independent tracked-vehicle
simulator. The figures asserted here are doc/evaluation.md's, all with the default workflow
(``evaluate --params FILE``, no other flag).
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.io.bagio import NS, read_bag
from trackdyn_odom.tools.fitting.latency import estimate_truth_delay_s, shift_truth
from trackdyn_odom.model.parameters import NODE_KEYS, Parameters
from trackdyn_odom.tools.io.paramfile import load

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "test" / "data"
PEER = DATA / "peer_tracked"
WARTHOG = DATA / "warthog_drive"
MARMOTTE = DATA / "marmotte_boreal"
#: the marmotte split: runs 1-2 to fit, run 3 (three parts) held out
MARMOTTE_TRAIN = [MARMOTTE / f"marmotte_boreal_{n}" for n in ("run1_part1", "run1_part2",
                                                             "run2_part1")]
MARMOTTE_TEST = [MARMOTTE / f"marmotte_boreal_run3_part{k}" for k in (1, 2, 3)]
DAY_A = sorted(str(p) for p in WARTHOG.glob("grass_2024_7_18*"))
DAY_B = sorted(str(p) for p in WARTHOG.glob("grass_2024_7_29*"))
MODELS = ("dynamics", "dynamics_uncalibrated", "kinematic_uncalibrated", "kinematic", "icr")
KEYS = ("mean_position_error_m", "mean_position_error_pct", "mean_yaw_rate_error_deg_s",
        "final_position_error_m")


#: mean held-out position error [% of distance] of the default workflow (the accuracy table)
MARMOTTE_FIGURES = {"dynamics": 9.59, "dynamics_uncalibrated": 9.58,
                    "kinematic_uncalibrated": 9.87, "kinematic": 8.67, "icr": 8.99}
#: with the gyro's heading (the bags' /imu/data)
MARMOTTE_IMU = {"dynamics_imu": 1.49, "kinematic_imu": 1.73}
#: the 95 % ellipse's coverage of the held-out run 3 (doc/evaluation.md: within the 0.8-0.99 wanted)
MARMOTTE_COVERAGE = {"dynamics": 0.88, "kinematic": 0.90, "icr": 0.90}
SIM_FIGURES = {"dynamics": 0.32, "dynamics_uncalibrated": 0.85, "kinematic_uncalibrated": 8.24,
               "kinematic": 4.77, "icr": 10.03}
#: from config/tracked_sand_start.yaml, train `general`, test the four other runs
SAND_FIGURES = {"dynamics": 0.31, "dynamics_uncalibrated": 3.47, "kinematic_uncalibrated": 6.93,
                "kinematic": 4.50, "icr": 8.28}
WARTHOG_FIGURES = {
    "0718_0729": {"dynamics": 2.13, "dynamics_uncalibrated": 4.04, "kinematic_uncalibrated": 11.98,
                  "kinematic": 1.86, "icr": 1.81},
    "0729_0718": {"dynamics": 4.40, "dynamics_uncalibrated": 6.90, "kinematic_uncalibrated": 17.31,
                  "kinematic": 1.30, "icr": 1.91}}


def _printed(value):
    """A figure as the tables print it (two decimals). The tests compare to the printed digit:
    the kernels' arithmetic and the command line's maths do not depend on the CPU
    (test_determinism.py), so any difference is a change of the code, not noise."""
    return round(float(value), 2)


def run(cli_cmd, *args, timeout=600):
    return subprocess.run([*cli_cmd, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_bundled_bags_are_small_and_keep_their_license_notice():
    sizes = [p.stat().st_size for p in DATA.rglob("*") if p.is_file()]
    # a few MB in all (the real drives, the simulator's runs and its terrain crossing)
    assert sum(sizes) < 6_000_000 and max(sizes) < 2_000_000
    notice = (DATA / "README.md").read_text()
    assert "BSD" in notice and "Copyright 2020-2023 the norlab_icp_mapper authors" in notice
    assert len(DAY_A) == 4 and len(DAY_B) == 6
    assert all((b / "metadata.yaml").is_file() for b in MARMOTTE_TRAIN + MARMOTTE_TEST)


@pytest.mark.heavy
def test_calibrate_fits_both_models_side_by_side(cli_cmd, tmp_path):
    """On the Warthog's first day both fits beat the start values on held-out folds: both
    are kept, reported side by side, and written with their twist noise."""
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", *DAY_A, "--params", REPO / "config" / "warthog.yaml",
              "--output", out)
    assert res.returncode == 0, res.stderr
    assert "cross-validation: 4 train bags in 3 folds" in res.stdout
    assert "dynamics before" in res.stdout and "kinematic before" in res.stdout
    assert "dynamics model:" in res.stdout and "kinematic model:" in res.stdout
    assert "fit refused" not in res.stdout    # (each kept fit's line states the refusal rule)
    fitted, node = load(out, extra_keys=NODE_KEYS)     # with the twist noise
    base, _ = load(REPO / "config" / "warthog.yaml")
    assert fitted.kinematic.tread_multiplier > 1.3      # the heavy skid of this vehicle
    assert fitted.terrain.lateral_shear_ratio != base.terrain.lateral_shear_ratio
    text = out.read_text()
    assert "tread_multiplier" in text and "kinematic before" in text
    assert "twist_error_correlation_s" in text and "twist_scale_error" in text


def _speed_scaled(data, factor, name):
    """``data`` with both sprocket speeds scaled by ``factor``: a drive whose speed
    multiplier is 1/factor (a worn sprocket, another tread)."""
    import dataclasses

    return dataclasses.replace(
        data, path=data.path.with_name(name),
        left=dataclasses.replace(data.left, u_mps=factor * data.left.u_mps),
        right=dataclasses.replace(data.right, u_mps=factor * data.right.u_mps))


@pytest.mark.parametrize("factors, refused", [((2.0, 1.0, 0.5), True),
                                              ((1.4, 1.4, 1.4), False)],
                         ids=["drives_disagree", "drives_agree"])
def test_the_refusal_keeps_the_start_only_where_held_out_windows_say_it_is_better(
        factors, refused):
    """Three train drives (pieces of `general`) with their own speed scale. Where they
    disagree around the start (2, 1, 0.5), every leave-one-out fit is pulled away from
    the drive it did not see, the start is better by the paired test and the fit is refused;
    where they agree, the fit is kept."""
    from trackdyn_odom.tools.fitting.crossval import REFUSE_T, calibrate_bags, split_in_time

    base, _ = load(REPO / "config" / "peer_tracked.yaml")
    pieces = split_in_time(read_bag(PEER / "general"), 3, lead_in_s=0.0)
    datas = [_speed_scaled(p, f, f"drive{k}") for k, (p, f) in enumerate(zip(pieces, factors))]
    names = ["kinematic.left_speed_multiplier", "kinematic.right_speed_multiplier"]
    fitted, choices = calibrate_bags(datas, base, names, objective="rates")
    c = choices["kinematic"]
    assert c.refused is refused, c.line("kinematic")
    best = min((k for k in c.scores if k != "start"), key=c.scores.get)
    if refused:
        assert c.t_stats[best] > REFUSE_T and "fit refused" in c.line("kinematic")
        assert fitted.kinematic.left_speed_multiplier == 1.0
    else:
        # towards 1 / 1.4 (by the cross-validated shrinkage)
        assert fitted.kinematic.left_speed_multiplier < 0.9, c.line("kinematic")


def test_accept_fit_skips_the_cross_validation_with_a_warning(cli_cmd, tmp_path):
    """The user's override: --accept-fit takes the fit on all train bags (or the given
    shrinkage of it) without cross-validation, and says that the figures are in-sample."""
    values = {}
    for shrink in ("", "0.5"):
        out = tmp_path / f"k{shrink}.yaml"
        res = run(cli_cmd, "calibrate", PEER / "general", "--params",
                  REPO / "config" / "peer_tracked.yaml", "--output", out, "--fit",
                  "kinematic.tread_multiplier", "--accept-fit", *([shrink] if shrink else []))
        assert res.returncode == 0, res.stderr
        assert "in-sample" in res.stderr and "without cross-validation" in res.stderr
        assert "accepted without cross-validation (--accept-fit)" in res.stdout
        assert "pieces of it in time" not in res.stdout and "fit refused" not in res.stdout
        values[shrink] = load(out, extra_keys=NODE_KEYS)[0].kinematic.tread_multiplier
    assert abs(values[""] - 1.0) > 0.01
    assert values["0.5"] - 1.0 == pytest.approx(0.5 * (values[""] - 1.0), rel=1e-3)
    for bad in ("2", "-0.1", "nan"):
        res = run(cli_cmd, "calibrate", PEER / "general", "--output", tmp_path / "x.yaml",
                  "--accept-fit", bad)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "--accept-fit" in res.stderr
    assert not (tmp_path / "x.yaml").exists()


def test_calibrate_kinematic_only_and_bad_fit_lists(cli_cmd, tmp_path):
    out = tmp_path / "k.yaml"
    res = run(cli_cmd, "calibrate", *DAY_A, "--params", REPO / "config" / "warthog.yaml",
              "--output", out, "--fit", "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr
    assert "dynamics before" not in res.stdout and "kinematic before" in res.stdout
    assert load(out, extra_keys=NODE_KEYS)[0].kinematic.tread_multiplier > 1.3
    for bad in (",", "kinematic.nope", "vehicle.mass_kg"):
        res = run(cli_cmd, "calibrate", PEER / "general", "--output", tmp_path / "x.yaml",
                  "--fit", bad)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.yaml").exists()


def test_cross_validation_choice_and_folds():
    """The choice: the best fit candidate, refused only where the start is better by the
    paired test (t > 2) or no fit has a score; folds: one bag a fold, at most three, or a
    single bag in three pieces whose truth adds up to it."""
    from trackdyn_odom.tools.fitting.crossval import (LEAD_IN_S, choose, fold_pieces,
                                                      paired_t, split_in_time)

    assert choose({"start": 5.0, "rates@0.5": 4.0, "rates@1": 4.5},
                  {"rates@0.5": -3.0, "rates@1": -1.0}) == ("rates", 0.5)
    # the start scores lower, but not significantly: the fit is kept
    assert choose({"start": 4.0, "rates@0.5": 4.1, "trajectory@1": 4.2},
                  {"rates@0.5": 1.5, "trajectory@1": 1.9}) == ("rates", 0.5)
    assert choose({"start": 4.0, "rates@0.5": 4.6}, {"rates@0.5": 2.5}) == (None, 0.0)
    assert choose({"start": 4.0, "rates@1": float("nan")}, {"rates@1": float("nan")}) == \
        (None, 0.0)
    # too few windows to test: nothing can refuse the fit
    assert choose({"start": 4.0, "rates@1": 4.5}, {"rates@1": float("nan")}) == ("rates", 1.0)
    rng = np.random.default_rng(3)
    base = rng.uniform(1.0, 2.0, 30)
    assert paired_t(base + 0.5 + 0.1 * rng.standard_normal(30), base) > 10
    assert abs(paired_t(base + 0.1 * rng.standard_normal(30), base)) < 3
    assert np.isnan(paired_t(base[:2], base[:2]))
    data = read_bag(MARMOTTE_TRAIN[2])
    parts = split_in_time(data, 3, lead_in_s=0.0)
    assert sum(p.left.t_ns.size for p in parts) == data.left.t_ns.size
    assert sum(p.truth.t_ns.size for p in parts) == data.truth.t_ns.size
    assert sum(p.gyro.t_ns.size for p in parts) == data.gyro.t_ns.size
    assert all(a.left.t_ns[-1] < b.left.t_ns[0] for a, b in zip(parts, parts[1:]))
    # by default each piece's inputs start LEAD_IN_S before its truth (none before the bag)
    led = split_in_time(data, 3)
    assert sum(p.truth.t_ns.size for p in led) == data.truth.t_ns.size
    assert led[0].left.t_ns[0] == data.left.t_ns[0]
    for p, q in zip(led[1:], parts[1:]):
        assert p.truth.t_ns[0] == q.truth.t_ns[0]
        lead_s = (q.left.t_ns[0] - p.left.t_ns[0]) / NS
        assert LEAD_IN_S - 0.1 < lead_s <= LEAD_IN_S
    assert [len(f) for f in fold_pieces([data] * 4)] == [2, 1, 1]
    assert len(fold_pieces([data])) == 3


def test_a_piece_is_scored_in_the_state_the_drive_put_the_model_in():
    """A piece of one train drive is replayed with the inputs before it: the dynamics model
    meets the piece's first truth sample moving as the vehicle does, not from rest (which
    made an error the start values and the fit share unequally: the refusal's artefact)."""
    from trackdyn_odom.tools.fitting.calibration import prepare, run_model
    from trackdyn_odom.tools.fitting.crossval import split_in_time

    base, _ = load(REPO / "config" / "peer_tracked.yaml")
    data = read_bag(PEER / "general")
    for piece in split_in_time(data, 3)[1:]:
        run = prepare(piece, 100.0, 0.0, stale_samples=True)
        rows = run_model(base, run, 100.0, "dynamics")
        v_model = float(np.hypot(*rows[run.idx[0], 3:5]))
        assert run.speed[0] > 0.5, "the piece starts while the vehicle moves"
        assert v_model == pytest.approx(run.speed[0], rel=0.15), (v_model, run.speed[0])


def test_window_error_is_a_relative_pose_error(monkeypatch):
    """The held-out score's windows: zero for a model that moves as the truth does, whatever
    heading error it made before the window; the truth's path length per window; a model
    10 % slow scores 10 % of each window's displacement."""
    import trackdyn_odom.tools.fitting.crossval as cv
    from trackdyn_odom.tools.fitting.calibration import Run

    n = 401
    t = np.arange(n) * 0.05
    th = 0.3 * t
    x, y = np.cumsum(np.cos(th)) * 0.05, np.cumsum(np.sin(th)) * 0.05
    run = Run("synthetic", np.ones(n), np.ones(n), np.arange(n), t, x, y, th,
              np.full(n, 0.3), np.ones(n), 0.3)
    rows = np.zeros((n, 6))
    rows[:, 0], rows[:, 1], rows[:, 2] = x, y, th
    turned = rows.copy()             # the same path turned by 0.5 rad from the start
    c, s = np.cos(0.5), np.sin(0.5)
    turned[:, 0], turned[:, 1], turned[:, 2] = c * x - s * y, s * x + c * y, th + 0.5
    slow = rows.copy()
    slow[:, 0], slow[:, 1] = 0.9 * x, 0.9 * y
    for r in (rows, turned):
        monkeypatch.setattr(cv, "model_at_truth", lambda *a, r=r, **k: r)
        err, dist = cv.window_errors(Parameters(), run, "dynamics", 100.0, 5.0)
        assert err.size == 4 and np.allclose(err, 0.0, atol=1e-9)
        assert np.allclose(dist, 5.0, rtol=0.02)
    monkeypatch.setattr(cv, "model_at_truth", lambda *a, **k: slow)
    err, dist = cv.window_errors(Parameters(), run, "dynamics", 100.0, 5.0)
    # 10 % of each window's displacement, a chord of its 1.5 rad arc
    chord = np.sin(0.75) / 0.75
    assert cv.window_score_pct(err, dist) == pytest.approx(10.0 * chord, rel=0.01)


def _with_gyro(data, bias_radps=0.01, noise_radps=0.02, seed=7):
    """The simulator bag with a gyro made from its (on-time) truth yaw rate, with a stated
    bias and white noise: the simulator logs no IMU."""
    import dataclasses

    from trackdyn_odom.tools.io.bagio import Samples

    rng = np.random.default_rng(seed)
    w = data.truth.yaw_rate_radps()
    return dataclasses.replace(data, gyro=Samples(
        data.truth.t_ns.copy(), w + bias_radps + noise_radps * rng.standard_normal(w.size)))


def test_truth_delay_from_the_gyro_measures_the_latency_not_the_vehicle():
    """Against the gyro, the estimate finds the truth's latency alone: 0 on the simulator, whose
    truth is on time (the kinematic reference finds the vehicle's yaw response there), and a
    known extra lag moves it by that lag on the real tracked drive."""
    sim = _with_gyro(read_bag(PEER / "general"))
    assert estimate_truth_delay_s(sim, reference="gyro") == pytest.approx(0.0, abs=0.03)
    assert estimate_truth_delay_s(sim, reference="kinematic") > 0.25
    real = read_bag(MARMOTTE_TRAIN[0])
    base = estimate_truth_delay_s(real)
    assert 0.15 < base < 0.35                       # the ICP latency of this logger
    lagged = shift_truth(real, -0.3)
    assert lagged.truth.t_ns.dtype == np.int64
    assert np.all(lagged.truth.t_ns - real.truth.t_ns == int(0.3 * NS))
    assert estimate_truth_delay_s(lagged) - base == pytest.approx(0.3, abs=0.02)
    assert estimate_truth_delay_s(read_bag(PEER / "general")) is None       # no gyro
    straight = _with_gyro(read_bag(PEER / "stop_and_go"))
    assert estimate_truth_delay_s(straight) is None       # no turning: not determined


def test_truth_delay_auto_is_the_default_and_says_what_it_used(cli_cmd, tmp_path):
    res = run(cli_cmd, "replay", MARMOTTE_TEST[0], "--params", REPO / "config" / "marmotte.yaml",
              "--output", tmp_path / "r.json")
    assert res.returncode == 0, res.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["truth_delay_source"] == "gyro" and 0.15 < rep["truth_delay_s"] < 0.35
    # a bag with a gyro also gets the gyro-aided rows (the node's stepping, heading_source imu)
    m = {k: v["mean_position_error_pct"] for k, v in rep["models"].items()}
    assert set(m) == {"dynamics", "kinematic", "dynamics_imu", "kinematic_imu"}
    assert m["dynamics_imu"] < 0.5 * m["dynamics"] and m["kinematic_imu"] < 0.5 * m["kinematic"]
    res = run(cli_cmd, "replay", PEER / "pivot", "--output", tmp_path / "p.json")
    rep = json.loads((tmp_path / "p.json").read_text())
    assert rep["truth_delay_s"] == 0.0 and "no gyro" in rep["truth_delay_source"]


def test_real_epoch_truth_stamps_stay_exact_integers():
    """Epoch stamps (~1.7e18 ns) are above 2**53: a float64 round trip would move them."""
    from trackdyn_odom.tools.io.bagio import iter_raw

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
    assert set(rep["calibration"]) == {"dynamics", "kinematic", "icr"}
    assert set(rep["fitted"]) == {m for m, c in rep["calibration"].items() if not c["refused"]}
    return rep, res.stdout


def _no_worse_than_uncalibrated(s, icr=True):
    """The requirement of the default workflow: calibration never makes a model worse on
    drives the fit did not see (1 % slack for the rounding of the report). ``icr=False``
    where doc/evaluation.md states the exception: on the simulator the ICR fit to `general` (no
    pivot in it) is better on the turns and much worse on `pivot`, and the cross-validation,
    whose held-out pieces are of `general` too, cannot see that."""
    assert s["dynamics"] <= 1.01 * s["dynamics_uncalibrated"], s
    assert s["kinematic"] <= 1.01 * s["kinematic_uncalibrated"], s
    if icr:
        assert s["icr"] <= 1.01 * s["kinematic_uncalibrated"], s
    else:
        assert s["icr"] > s["kinematic_uncalibrated"], "the documented exception no longer holds"


def test_evaluate_tracked_simulator(cli_cmd, tmp_path):
    """Train on `general`, test on the turns and the pivot: the accuracy table's figures."""
    test = [PEER / "turn_v0.5_R2", PEER / "turn_v1.5_R4", PEER / "pivot"]
    rep, table = _evaluate(cli_cmd, tmp_path, "peer", "peer_tracked.yaml", [PEER / "general"],
                           test)
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    assert "mean" in table and "icr" in table
    assert "3 pieces" in rep["folds"]
    for m, value in SIM_FIGURES.items():
        assert _printed(s[m]) == value, (m, s)
    assert s["dynamics"] * 3.0 <= s["kinematic"]          # the target: at least 3x better
    _no_worse_than_uncalibrated(s, icr=False)


@pytest.mark.heavy
def test_evaluate_tracked_simulator_from_a_sand_like_start(cli_cmd, tmp_path):
    """A user's start for the simulator, not its own ground model: the stated
    geometry with config/sand.yaml's terrain (config/tracked_sand_start.yaml). Train on
    `general`, test on every other bundled run. Before, the cross-validation refused every
    dynamics fit (its pieces replayed from rest) and the model stayed at 3.49 %. Targets:
    calibrated dynamics at most a third of the best calibrated kinematic model and at most
    1 % of distance; the accuracy table's row."""
    test = [PEER / n for n in ("pivot", "stop_and_go", "turn_v0.5_R2", "turn_v1.5_R4")]
    rep, table = _evaluate(cli_cmd, tmp_path, "sand", "tracked_sand_start.yaml",
                           [PEER / "general"], test)
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    assert not rep["calibration"]["dynamics"]["refused"], rep["calibration"]["dynamics"]
    for m, value in SAND_FIGURES.items():
        assert _printed(s[m]) == value, (m, s)
    assert s["dynamics"] <= 1.0, s
    assert 3.0 * s["dynamics"] <= min(s["kinematic"], s["icr"]), s
    _no_worse_than_uncalibrated(s, icr=False)


@pytest.mark.heavy
def test_evaluate_real_tracked_marmotte(cli_cmd, tmp_path):
    """The vehicle class the project is for: train on runs 1-2, test on run 3, nothing but
    --params. The accuracy table's first row; the truth delay comes from the gyro."""
    rep, table = _evaluate(cli_cmd, tmp_path, "marmotte", "marmotte.yaml", MARMOTTE_TRAIN,
                           MARMOTTE_TEST)
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    for m, value in MARMOTTE_FIGURES.items():
        assert _printed(s[m]) == value, (m, s)
    _no_worse_than_uncalibrated(s)
    assert all(t["truth_delay_source"] == "gyro" and 0.15 < t["truth_delay_s"] < 0.35
               for t in rep["train"] + rep["tests"])
    for m in ("dynamics", "kinematic", "icr"):       # sized on the held-out folds
        noise = rep["calibration"][m]["noise"]
        # twist noise alone at 95 % of the folds, plus the scale error: at least 95 % together
        assert rep["calibration"][m]["held_out_coverage_95"] >= 0.95
        scale = noise["twist_scale_error" if m == "dynamics" else "kinematic_twist_scale_error"]
        assert 0.02 < scale[0] < 0.2 and 0.1 < scale[1] < 0.4, scale    # a drive's own tread
    cover = {m: rep["summary"][m]["position_coverage_95"] for m in MARMOTTE_COVERAGE}
    assert {m: _printed(c) for m, c in cover.items()} == MARMOTTE_COVERAGE, cover
    assert all(0.8 <= c <= 0.99 for c in cover.values()), cover
    # with the gyro's heading (scale fitted on the train bags): the gyro rows
    assert rep["gyro"]["imu_yaw_scale"] == pytest.approx(1.022, abs=0.003)
    imu = {m: rep["summary"][m]["mean_position_error_pct"] for m in MARMOTTE_IMU}
    assert {m: _printed(v) for m, v in imu.items()} == MARMOTTE_IMU, imu
    assert imu["dynamics_imu"] < imu["kinematic_imu"] < 0.25 * s["kinematic"]
    assert "dynamics_imu" in table and "kinematic_imu" in table


def _uncalibrated_dynamics_pct(params_file, bags, delay_s):
    """Mean position error [% of distance] of the dynamics model with the base parameters."""
    from trackdyn_odom.tools.metrics.replay import metrics, replay
    from trackdyn_odom.tools.fitting.latency import resolve_truth_delay

    base, _ = load(REPO / "config" / params_file)
    pct = []
    for b in bags:
        data, _ = resolve_truth_delay(read_bag(b), delay_s)
        pct.append(metrics(data, replay(data, base))["models"]["dynamics"]
                   ["mean_position_error_pct"])
    return float(np.mean(pct))


@pytest.mark.heavy
@pytest.mark.parametrize("train, test, expected", [
    (DAY_A, DAY_B, WARTHOG_FIGURES["0718_0729"]), (DAY_B, DAY_A, WARTHOG_FIGURES["0729_0718"]),
], ids=["train_0718_test_0729", "train_0729_test_0718"])
def test_evaluate_real_warthog_drives(cli_cmd, tmp_path, train, test, expected):
    """Train on one day, test on the other, no flags (no gyro in these bags: no truth delay
    is estimated, 0 used): the accuracy table's figures, to their printed digits."""
    rep, _ = _evaluate(cli_cmd, tmp_path, "warthog", "warthog.yaml", train, test)
    s = {m: rep["summary"][m]["mean_position_error_pct"] for m in MODELS}
    for m, value in expected.items():
        assert _printed(s[m]) == value, (m, s)
    _no_worse_than_uncalibrated(s)
    assert all(t["truth_delay_s"] == 0.0 and "no gyro" in t["truth_delay_source"]
               for t in rep["tests"])


def test_trajectory_objective_fits_drift_and_heading(cli_cmd, tmp_path):
    """--objective trajectory: 20 s window drift and heading change, reported before/after."""
    out = tmp_path / "t.yaml"
    res = run(cli_cmd, "calibrate", *DAY_A, "--params", REPO / "config" / "warthog.yaml",
              "--output", out, "--objective", "trajectory", "--fit",
              "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr
    line = next(x for x in res.stdout.splitlines() if "window heading [deg]" in x)
    before, after = map(float, line.split()[-2:])
    assert after < 0.95 * before
    assert run(cli_cmd, "calibrate", PEER / "general", "--output", out, "--objective",
               "vibes").returncode == 2

"""Online terrain adaptation and the GNSS-outage protocol (offline twin of the node's)."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.simulation import scenarios
from trackdyn_odom.tools.adaptation.adapt import (AdaptSettings, Adapter, outage_metrics,
                                                  outage_replay, parse_outage)
from trackdyn_odom.tools.io.bagio import NS, read_bag
from trackdyn_odom.tools.fitting.calibration import BOUNDS
from trackdyn_odom.tools.simulation.scenario_bags import write_scenario_bag

REPO = Path(__file__).resolve().parents[1]
WARTHOG = REPO / "test" / "data" / "warthog_drive"
SWITCH_S = 60.0


@pytest.fixture(scope="module")
def switch_bag(tmp_path_factory, sand):
    """Truth terrain switched at 60 s: K 0.02 -> 0.05 m, kappa 0.4 -> 0.8."""
    a = sand.replace({"terrain.lateral_shear_ratio": 0.4, "terrain.shear_modulus_m": 0.02})
    b = sand.replace({"terrain.lateral_shear_ratio": 0.8, "terrain.shear_modulus_m": 0.05})
    path = tmp_path_factory.mktemp("switch") / "bag"
    drive = scenarios.random_steps(180.0, 50.0, seed=1, max_speed_mps=3.0, hold_s=(1.0, 3.0))
    write_scenario_bag("switch", path, a, "mcap", drive=drive, switch=(SWITCH_S, b))
    return path, a


def test_adaptation_follows_a_terrain_change(switch_bag):
    path, before = switch_bag
    data = read_bag(path)
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    outage = first + int(120 * NS)
    # the window must hold mostly new terrain to follow it: 30 s here, so within 30 s
    rep = outage_replay(data, before, 100.0, AdaptSettings(window_s=30.0), outage)
    log = [e for e in rep["log"] if e["model"] == "dynamics"]
    # the window costs (a confirmation's costs are on the later reference only)
    fits = [e for e in log if e["stage"] == "fit"]
    pre = [e["cost_before"] for e in fits if e["t_s"] < SWITCH_S]
    seen = max(e["cost_before"] for e in fits if SWITCH_S <= e["t_s"] < SWITCH_S + 30.0)
    after = next(e["cost_before"] for e in fits if e["t_s"] >= SWITCH_S + 30.0)
    assert seen > 5.0 * max(pre)                 # the change shows in the window cost
    assert after < 2.0 * max(pre)                # and is followed within 30 s
    k = [e for e in log if e["accepted"]][-1]["values"]
    assert k["terrain.lateral_shear_ratio"] == pytest.approx(0.8, rel=0.1)
    m = outage_metrics(rep, outage)["models"]
    # it still pays through the 60 s outage, though the set relaxes back towards the
    # (now wrong) calibration with the window's 30 s: 0.65x and 0.56x, against 0.2x or less
    # for the dynamics model without the relaxation
    assert m["dynamics_adaptive"]["mean_error_m"] < 0.8 * m["dynamics"]["mean_error_m"]
    assert m["kinematic_adaptive"]["mean_error_m"] < 0.8 * m["kinematic"]["mean_error_m"]
    # no fit after the outage started: the reference is withheld, the values frozen
    assert all(e["t_s"] < 120.0 for e in rep["log"])


def _feed(adapter: Adapter, data, reference) -> None:
    for t, side, u in zip(*data.merged_samples()):
        adapter.buffer.add_sample(int(t), int(side), float(u))
    for t, (x, y, yaw) in zip(data.truth.t_ns, reference):
        adapter.buffer.add_reference(int(t), x, y, yaw)


@pytest.mark.parametrize("kind", ["nan", "teleport", "frozen"])
def test_garbage_reference_never_reaches_the_parameters(switch_bag, kind):
    path, params = switch_bag
    data = read_bag(path)
    tr = data.truth
    ref = np.column_stack([tr.x_m, tr.y_m, tr.yaw_rad])
    rng = np.random.default_rng(3)
    if kind == "nan":
        ref[rng.random(len(ref)) < 0.5] = np.nan
    elif kind == "teleport":
        ref[::7, :2] += rng.normal(0.0, 200.0, (len(ref[::7]), 2))
    else:
        ref[:] = ref[0]                           # a constant pose while the vehicle drives
    adapter = Adapter(params, 100.0, AdaptSettings(window_s=60.0))
    _feed(adapter, data, ref)
    outcomes = adapter.run_fits(int(data.end_ns))
    for m, p in adapter.params.items():
        assert all(math.isfinite(v) for v in p.to_flat().values() if isinstance(v, float))
    if kind in ("nan", "teleport"):
        # the bad samples are dropped; what is left is the true reference and may be fitted
        assert adapter.buffer.rejected_reference >= (len(ref) // 2 if kind == "nan"
                                                     else len(ref[::7]) // 2)
    else:
        assert outcomes and all(not o.accepted for o in outcomes.values())
        assert "plausible" in outcomes["dynamics"].reason
        assert all(p == params for p in adapter.params.values())
    for out in outcomes.values():
        for n, v in out.values.items():
            assert BOUNDS[n][0] <= v <= BOUNDS[n][1]


def test_parse_outage():
    assert parse_outage("30") == (30.0, None) and parse_outage("30:90") == (30.0, 90.0)
    for bad in ("", "x", "-1", "50:20", "nan"):
        with pytest.raises(ValueError, match="--outage"):
            parse_outage(bad)


def test_replay_adapt_outage_on_a_real_drive(cli_cmd, tmp_path):
    out = tmp_path / "r.json"
    res = subprocess.run([*cli_cmd, "replay", str(WARTHOG / "grass_2024_7_29c_seg02"),
                          "--params", str(REPO / "config" / "warthog.yaml"), "--truth-delay",
                          "0.2", "--adapt", "--outage", "60", "--output", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    o = json.loads(out.read_text())["outage"]
    assert o["start_s"] == 60.0 and o["end_s"] > 120.0
    for m in ("dynamics", "dynamics_adaptive", "kinematic", "kinematic_adaptive"):
        assert set(o["models"][m]) == {"error_at_30s_m", "error_at_60s_m", "final_error_m",
                                       "mean_error_m", "mean_error_pct"}
        assert o["models"][m]["error_at_60s_m"] is not None
    assert o["adaptation"]["dynamics"]["accepted"] + o["adaptation"]["dynamics"]["rejected"] > 5
    # --outage without --adapt: the fixed rows only; --adapt without --outage: one line
    res = subprocess.run([*cli_cmd, "replay", str(WARTHOG / "grass_2024_7_29c_seg02"),
                          "--outage", "60:90"], capture_output=True, text=True, timeout=300)
    o = json.loads(res.stdout)["outage"]
    assert set(o["models"]) == {"dynamics", "kinematic"} and o["models"]["dynamics"][
        "error_at_60s_m"] is None
    res = subprocess.run([*cli_cmd, "replay", str(WARTHOG / "grass_2024_7_29c_seg02"),
                          "--adapt"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "--outage" in res.stderr and "Traceback" not in res.stderr


def test_evaluate_outage_reports_fixed_and_adaptive_models(cli_cmd, tmp_path):
    peer = REPO / "test" / "data" / "peer_tracked"
    out = tmp_path / "e.json"
    res = subprocess.run([*cli_cmd, "evaluate", "--params", str(REPO / "config/peer_tracked.yaml"),
                          "--train", str(peer / "general"), "--test", str(peer / "pivot"),
                          str(peer / "turn_v1.5_R4"), "--outage", "0.5", "--output", str(out),
                          "--jobs", "2"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "outage" in res.stdout and "dynamics_adaptive" in res.stdout
    rep = json.loads(out.read_text())
    for t in rep["tests"]:
        o = t["outage"]
        assert 0 < o["start_s"] < o["end_s"] and o["distance_m"] > 1.0
        assert set(o["models"]) == {"dynamics", "dynamics_adaptive", "kinematic",
                                    "kinematic_adaptive"}
    s = rep["outage_summary"]
    assert all(math.isfinite(s[m]["mean_error_m"]) for m in s)
    res = subprocess.run([*cli_cmd, "evaluate", "--train", str(peer / "general"), "--test",
                          str(peer / "pivot"), "--outage", "1.5"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "--outage" in res.stderr and "Traceback" not in res.stderr


def test_an_update_must_be_significant_and_stay_near_the_calibrated_set(sand):
    """The acceptance rules: a paired test on the held-out residuals, a
    bounded step and a bounded drift from the calibrated values."""
    from trackdyn_odom.tools.adaptation.adapt import _bounded, significance

    rng = np.random.default_rng(0)
    old = rng.standard_normal(400)
    assert significance(old, 0.5 * old) > 10              # a real improvement
    noisy = old + 0.05 * rng.standard_normal(400)          # a 0.1-1 % change: noise
    assert abs(significance(old, noisy)) < 3
    assert significance(old, old) == 0.0 and significance(old[:1], old[:1]) == 0.0
    s = AdaptSettings()
    lo, hi = BOUNDS["terrain.lateral_shear_ratio"]
    cal = sand.replace({"terrain.lateral_shear_ratio": 0.5})
    v = _bounded({"terrain.lateral_shear_ratio": 1.9}, cal, cal, s)
    assert v["terrain.lateral_shear_ratio"] == pytest.approx(0.5 + s.max_step * (hi - lo))
    far = cal.replace({"terrain.lateral_shear_ratio": 0.9})    # already drifted
    v = _bounded({"terrain.lateral_shear_ratio": 1.9}, far, cal, s)
    assert v["terrain.lateral_shear_ratio"] == pytest.approx(0.5 + s.max_drift * (hi - lo))


@pytest.mark.slow
@pytest.mark.parametrize("params, train, test", [
    ("marmotte.yaml", ["marmotte_boreal/marmotte_boreal_run1_part1",
                       "marmotte_boreal/marmotte_boreal_run1_part2",
                       "marmotte_boreal/marmotte_boreal_run2_part1"],
     [f"marmotte_boreal/marmotte_boreal_run3_part{k}" for k in (1, 2, 3)]),
    ("warthog.yaml", ["warthog_drive/grass_2024_7_18*"], ["warthog_drive/grass_2024_7_29*"]),
    ("warthog.yaml", ["warthog_drive/grass_2024_7_29*"], ["warthog_drive/grass_2024_7_18*"]),
], ids=["marmotte", "warthog_0718_0729", "warthog_0729_0718"])
def test_adaptation_does_no_harm_in_the_outage_protocol(cli_cmd, tmp_path, params, train, test):
    """doc/adaptation.md's outage table: the adaptive dynamics model at most 1.05x the fixed."""
    data = REPO / "test" / "data"

    def bags(patterns):
        return [str(p) for pat in patterns for p in sorted(data.glob(pat))]

    out = tmp_path / "o.json"
    res = subprocess.run([*cli_cmd, "evaluate", "--params", str(REPO / "config" / params),
                          "--train", *bags(train), "--test", *bags(test), "--outage", "0.5",
                          "--jobs", "2", "--output", str(out)],
                         capture_output=True, text=True, timeout=3000)
    assert res.returncode == 0, res.stderr
    s = json.loads(out.read_text())["outage_summary"]
    assert s["dynamics_adaptive"]["mean_error_m"] <= 1.05 * s["dynamics"]["mean_error_m"]


def test_gyro_adaptation_follows_a_terrain_change_through_the_outage(switch_bag):
    """With a gyro (made from the truth's yaw rate: the scenario bags have none) the
    gyro-adapted dynamics row keeps fitting after the position reference is withheld, and
    follows the switch of the lateral shear ratio from the gyro alone."""
    import dataclasses

    from trackdyn_odom.tools.io.bagio import Samples

    path, before = switch_bag
    data = read_bag(path)
    tr = data.truth
    data = dataclasses.replace(data, gyro=Samples(tr.t_ns.copy(), tr.yaw_rate_radps()))
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    outage = first + int(50 * NS)          # before the switch: only the gyro sees it
    rep = outage_replay(data, before, 100.0, AdaptSettings(window_s=30.0), outage)
    gyro_log = [e for e in rep["log"] if e["model"] == "dynamics_imu"]
    assert any(e["accepted"] and e["t_s"] > 80.0 for e in gyro_log)   # after the outage start
    k = [e for e in gyro_log if e["accepted"]][-1]["values"]
    assert k["terrain.lateral_shear_ratio"] == pytest.approx(0.8, rel=0.15)
    m = outage_metrics(rep, outage)["models"]
    assert m["dynamics_imu_adaptive"]["mean_error_m"] < m["dynamics_imu"]["mean_error_m"]
    pose_log = [e for e in rep["log"] if e["model"] == "dynamics"]
    assert all(e["t_s"] < 50.0 for e in pose_log)      # the pose reference stops at the outage


def test_splice_makes_one_continuous_drive():
    from trackdyn_odom.tools.io.bagio import BagError
    from trackdyn_odom.tools.io.splice import splice

    a = read_bag(WARTHOG / "grass_2024_7_29a_seg01")
    b = read_bag(WARTHOG / "grass_2024_7_29a_seg02")
    s = splice([a, b], gap_s=2.0)
    na, nb = a.truth.t_ns.size, b.truth.t_ns.size
    assert s.truth.t_ns.size == na + nb and s.left.t_ns.size == a.left.t_ns.size + b.left.t_ns.size
    assert s.truth.t_ns.dtype == np.int64 and np.all(np.diff(s.truth.t_ns) > 0)
    assert np.all(np.diff(s.left.t_ns) > 0)
    # the second drive starts gap_s after the first one ends, on the first one's clock
    a_last = max(int(a.left.t_ns[-1]), int(a.right.t_ns[-1]), int(a.truth.t_ns[-1]))
    b_first = min(int(b.left.t_ns[0]), int(b.right.t_ns[0]), int(b.truth.t_ns[0]))
    shift = int(s.left.t_ns[a.left.t_ns.size]) - int(b.left.t_ns[0])
    assert shift == a_last + 2 * NS - b_first
    assert int(s.truth.t_ns[na]) == int(b.truth.t_ns[0]) + shift
    # the truth continues from the first drive's last pose, rigidly moved
    tr = s.truth
    assert (tr.x_m[na], tr.y_m[na]) == pytest.approx((a.truth.x_m[-1], a.truth.y_m[-1]))
    assert tr.yaw_rad[na] == pytest.approx(np.unwrap(a.truth.yaw_rad)[-1])
    step_b = np.hypot(np.diff(b.truth.x_m), np.diff(b.truth.y_m))
    assert np.hypot(np.diff(tr.x_m[na:]), np.diff(tr.y_m[na:])) == pytest.approx(step_b)
    assert np.diff(tr.yaw_rad[na:]) == pytest.approx(np.diff(np.unwrap(b.truth.yaw_rad)))
    assert s.end_ns == max(int(s.left.t_ns[-1]), int(s.right.t_ns[-1]), int(tr.t_ns[-1]))
    with pytest.raises(BagError, match="no bags"):
        splice([])
    with pytest.raises(BagError, match="gap"):
        splice([a, b], gap_s=-1.0)


# -- a reference that jumps and stays -------------------------------------------------------

def test_a_reference_that_jumps_and_stays_is_a_new_frame_garbage_is_not():
    from trackdyn_odom.tools.adaptation.adapt import NEW_FRAME_REFERENCES, WindowBuffer

    buf = WindowBuffer(60.0, max_speed_mps=30.0)
    t = 0
    for k in range(50):                              # 10 Hz, 1 m/s along x
        t = k * NS // 10
        assert buf.add_reference(t, 0.1 * k, 0.0, 0.0)
    rng = np.random.default_rng(0)
    # isolated teleports (each followed by a good pose) never make a frame
    for k in range(50, 150):
        t = k * NS // 10
        if k % 3 == 0:
            assert not buf.add_reference(t, 0.1 * k + rng.normal(0, 500.0), 0.0, 0.0)
        else:
            assert buf.add_reference(t, 0.1 * k, 0.0, 0.0)
    # consecutive teleports that disagree with each other never make a frame either
    for k in range(150, 150 + 3 * NEW_FRAME_REFERENCES):
        t = k * NS // 10
        assert not buf.add_reference(t, 1000.0 * (k % 7) + 5000.0, 0.0, 0.0)
    assert buf.frame_changes == 0
    # a +5 km jump that stays: the N-th consistent pose is the new frame
    k0 = 150 + 3 * NEW_FRAME_REFERENCES
    for i in range(NEW_FRAME_REFERENCES):
        t = (k0 + i) * NS // 10
        ok = buf.add_reference(t, 5000.0 + 0.1 * i, 0.0, 0.0)
        assert ok == (i == NEW_FRAME_REFERENCES - 1)
    assert buf.frame_changes == 1 and buf.last_frame_change[0] == t
    # the jump from the last pose accepted (k = 149, x = 14.9 m) to the new frame's first
    assert buf.last_frame_change[1] == pytest.approx(5000.0 - 14.9)
    refs = np.array([r[1] for r in buf._ref])
    assert refs.size == NEW_FRAME_REFERENCES and refs.min() >= 5000.0
    assert buf.add_reference(t + NS // 10, 5001.0, 0.0, 0.0)


# -- no harm on long drives and lagged truth; a jumped reference ------------------------------

def _lagged(data, lag_s):
    from trackdyn_odom.tools.fitting.latency import shift_truth
    return shift_truth(data, -lag_s)               # the truth later than the wheel speeds


def _head(data, seconds):
    """The first ``seconds`` of a bag (all topics)."""
    import dataclasses

    from trackdyn_odom.tools.io.bagio import Samples

    end = min(int(data.left.t_ns[0]), int(data.right.t_ns[0])) + int(seconds * NS)

    def cut(s):
        k = s.t_ns <= end
        return Samples(s.t_ns[k], s.u_mps[k])
    tr = data.truth
    k = tr.t_ns <= end
    truth = dataclasses.replace(tr, t_ns=tr.t_ns[k], x_m=tr.x_m[k], y_m=tr.y_m[k],
                                yaw_rad=tr.yaw_rad[k], omega_radps=None)
    return dataclasses.replace(data, left=cut(data.left), right=cut(data.right), truth=truth,
                               end_ns=end)


def test_the_reference_lag_is_estimated_from_the_model_and_removed(switch_bag):
    from trackdyn_odom.tools.adaptation.adapt import reference_lag_s, refit_models

    path, params = switch_bag
    window = _head(read_bag(path), 50.0)
    assert reference_lag_s(window, params, 100.0) == pytest.approx(0.0, abs=0.02)
    lagged = _lagged(window, 0.25)
    assert reference_lag_s(lagged, params, 100.0) == pytest.approx(0.25, abs=0.03)
    # each period removes the median of the recent estimates and this one's
    out = refit_models(lagged, {"kinematic": params}, 100.0, AdaptSettings(),
                       lags_s=[0.2, 0.2])
    assert out["kinematic"].lag_s == pytest.approx(0.25, abs=0.03)
    assert out["kinematic"].lag_removed_s == pytest.approx(0.2)
    out = refit_models(lagged, {"kinematic": params}, 100.0,
                       AdaptSettings(remove_lag=False))
    assert out["kinematic"].lag_s is None and out["kinematic"].lag_removed_s == 0.0


def test_a_candidate_is_switched_in_only_if_later_reference_confirms_it(switch_bag):
    """A set that passed its own window is judged again on reference that came after it:
    better there (significantly, and no worse than the calibrated set) or it is dropped."""
    from trackdyn_odom.tools.adaptation.adapt import Outcome, confirm

    path, truth_params = switch_bag
    data = read_bag(path)
    window = _head(data, 50.0)
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    wrong = truth_params.replace({"terrain.lateral_shear_ratio": 1.2})
    s = AdaptSettings()

    def pending(params, fitted_to_s):
        return Outcome("dynamics", False, "", params, pending=True,
                       fitted_to_ns=first + int(fitted_to_s * NS))

    # not yet confirm_s of later reference: no decision
    assert confirm(window, pending(truth_params, 47.0), wrong, wrong, 100.0, s) is None
    good = confirm(window, pending(truth_params, 30.0), wrong, wrong, 100.0, s)
    assert good is not None and good.accepted and good.params == truth_params
    assert "confirmed on 20" in good.reason
    bad = confirm(window, pending(wrong, 30.0), truth_params, truth_params, 100.0, s)
    assert bad is not None and not bad.accepted and bad.params == truth_params
    assert "no lower cost" in bad.reason
    # better than the set in use but worse than the calibrated set: drifting away, refused
    mid = truth_params.replace({"terrain.lateral_shear_ratio": 0.8})
    drift = confirm(window, pending(mid, 30.0), wrong, truth_params, 100.0, s)
    assert drift is not None and not drift.accepted and "calibrated set" in drift.reason
    # better, but by less than min_improvement (10 %): a small step is noise, not a terrain
    near = truth_params.replace({"terrain.lateral_shear_ratio": 0.5})
    nearer = truth_params.replace({"terrain.lateral_shear_ratio": 0.497})
    small = confirm(window, pending(nearer, 30.0), near, near, 100.0, s)
    assert small is not None and not small.accepted and "by 10 %" in small.reason
    assert 0.9 * small.cost_before < small.cost_after < small.cost_before
    # the candidate's window has left the buffer: dropped
    gone = confirm(_head(data, 50.0), pending(truth_params, -5.0), wrong, wrong, 100.0, s)
    assert gone is not None and not gone.accepted and "left the buffer" in gone.reason


@pytest.mark.slow
@pytest.mark.parametrize("name", [
    "warthog_0729",
    # one confirmed kinematic update that pays before the outage and harmed in it (1.07x as
    # read, 1.15x with the lag) until the sets relaxed towards the calibration without a
    # reference: 1.00/1.01x and 0.95/1.04x (doc/adaptation.md); ~20 min on 2 cores
    "marmotte_run3",
])
def test_default_adaptation_does_no_harm_on_a_long_spliced_drive(name):
    """A drive of 3.5-7 minutes spliced from one day's bags, calibrated by
    ``calibrate``'s code on other bags of the vehicle, replayed as ``replay --adapt --outage
    <half>`` with the node's default adaptation: the adaptive outage error is at most 1.05x the
    fixed model's, for both models, with the truth as logged and 0.2 s later still."""
    from trackdyn_odom.tools.evaluation.long_drives import (LAGS_S, LONG_DRIVES, calibrated,
                                                            drive_data, long_drive_row)

    drive = LONG_DRIVES[name]
    params = calibrated(drive, REPO / "test" / "data")
    for lag in LAGS_S:
        row = long_drive_row(name, drive_data(drive, REPO / "test" / "data", lag), params, lag)
        assert row["length_s"] >= 180.0
        for k in ("dynamics", "kinematic"):
            assert row[k]["ratio"] <= 1.05, row


def test_without_reference_the_sets_relax_towards_the_calibration(sand):
    """An accepted set is evidence about the window it was judged on; with no reference it
    ages: every fitted value goes back towards the calibrated one as exp(-age / window_s),
    from the last reference on, once a period; the reference back, it goes on from there."""
    from trackdyn_odom.tools.adaptation.adapt import Outcome

    s = AdaptSettings(window_s=60.0, period_s=5.0)
    assert s.relax_s == 60.0
    adapter = Adapter(sand, 100.0, s)
    name = "terrain.lateral_shear_ratio"
    cal = sand.get(name)
    moved = sand.replace({name: cal - 0.3})
    for k in range(200):                               # 20 s of reference at 10 Hz
        adapter.buffer.add_reference(k * NS // 10, 0.1 * k, 0.0, 0.0)
    last = 199 * NS // 10
    assert adapter.relax(last) == {}                   # nothing accepted: nothing to relax
    adapter.apply({"dynamics": Outcome("dynamics", True, "accepted", moved)}, last)
    assert adapter.relax(last + 5 * NS) == {}          # within a period of the reference
    for age in (10.0, 60.0, 300.0):
        out = adapter.relax(last + int(age * NS))
        assert set(out) == {"dynamics"} and adapter.params["dynamics"] is out["dynamics"]
        assert out["dynamics"].get(name) == pytest.approx(cal - 0.3 * math.exp(-age / 60.0))
        # only the fitted values move; the kinematic set was never updated
        assert adapter.params["kinematic"] == sand
        assert adapter.relax_weight == pytest.approx(math.exp(-age / 60.0))
    # the reference is back: the relaxed set is where the adaptation goes on from
    t = last + int(300 * NS)
    for k in range(20):
        adapter.buffer.add_reference(t + k * NS // 10, 0.0, 0.0, 0.0)
    now = t + 19 * NS // 10
    at = adapter.params["dynamics"].get(name)
    assert adapter.relax(now) == {} and adapter.relax_weight is None
    out = adapter.relax(now + int(30 * NS))            # a second outage: from the new value
    assert out["dynamics"].get(name) == pytest.approx(cal + (at - cal) * math.exp(-0.5))
    # never relaxing is a setting
    never = Adapter(sand, 100.0, AdaptSettings(relax_time_s=math.inf))
    never.buffer.add_reference(0, 0.0, 0.0, 0.0)
    never.apply({"dynamics": Outcome("dynamics", True, "accepted", moved)}, 0)
    assert never.relax(600 * NS) == {} and never.params["dynamics"] == moved

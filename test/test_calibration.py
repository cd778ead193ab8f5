"""Terrain calibration: the paper's Table 2 held out, trust warnings, refusals, output files."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.io.bagio import BagError, read_bag
from trackdyn_odom.tools.fitting.calibration import calibrate, mean_yaw_rate_error_deg_s, prepare
from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.io.paramfile import load
from trackdyn_odom.tools.simulation.scenario_bags import (TABLE_2, write_circle_run_bag,
                                                          write_scenario_bag)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def table2(tmp_path_factory):
    root = tmp_path_factory.mktemp("table2")
    paths = []
    for i, (v, radius, kin_err, _) in enumerate(TABLE_2):
        path = root / f"run{i + 1:02d}"
        write_circle_run_bag(path, v, radius, kin_err)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def runs(table2):
    return [prepare(read_bag(p)) for p in table2]


def test_rebuilt_runs_reproduce_the_kinematic_errors(runs, sand):
    """The rebuilt inputs give the kinematic model exactly Table 2's yaw-rate errors."""
    from trackdyn_odom.model.models import KinematicModel

    for run, row in zip(runs, TABLE_2):
        k = KinematicModel(sand).run(run.ul[:10], run.ur[:10])
        assert np.degrees(k[-1, 5] - run.omega.mean()) == pytest.approx(row[2], abs=1e-9)


def test_table_1_alone_is_worse_than_kinematic(runs, sand):
    """doc/model.md section 7: about 4 deg/s with Table 1 and kappa = 1."""
    assert 3.5 < mean_yaw_rate_error_deg_s(sand, runs) < 4.5


@pytest.mark.parametrize("train, test", [((0, 2, 4, 6, 8), (1, 3, 5, 7, 9)),
                                         ((1, 3, 5, 7, 9), (0, 2, 4, 6, 8))])
def test_held_out_yaw_rate_error_at_the_papers_level(runs, sand, train, test):
    fit = calibrate([runs[i] for i in train], sand)
    held_out = mean_yaw_rate_error_deg_s(fit.params, [runs[i] for i in test])
    print(f"fit on runs {[i + 1 for i in train]}: {dict(zip(fit.names, fit.values))}, "
          f"held-out mean yaw-rate error {held_out:.3f} deg/s")
    assert held_out <= 0.325
    assert fit.after["yaw_rate_deg_s"] < 0.1 * fit.before["yaw_rate_deg_s"]


def test_shipped_calibrated_sand_is_at_the_papers_level(runs):
    params, _ = load(REPO / "config" / "sand_calibrated.yaml")
    assert mean_yaw_rate_error_deg_s(params, runs) <= 0.325
    assert params.terrain.lateral_shear_ratio < 1.0


def test_shipped_cement_is_a_valid_parameter_file():
    params, _ = load(REPO / "config" / "cement.yaml")
    assert "STARTING POINT TO CALIBRATE" in (REPO / "config" / "cement.yaml").read_text()
    assert params.terrain.cohesion_pa == 0.0


def test_calibrate_command_recovers_truth_and_writes_a_loadable_file(cli_cmd, tmp_path, sand):
    truth = sand.replace({"terrain.lateral_shear_ratio": 0.5, "terrain.shear_modulus_m": 0.03})
    bag = tmp_path / "site"
    write_scenario_bag("general", bag, truth, "mcap")
    out = tmp_path / "fitted.yaml"
    res = subprocess.run([*cli_cmd, "calibrate", str(bag), "--params",
                          str(REPO / "config/sand.yaml"), "--output", str(out), "--fit",
                          "terrain.shear_modulus_m,terrain.lateral_shear_ratio"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "before" in res.stdout and "+- 1 sigma" in res.stdout
    fitted, _ = load(out, extra_keys=NODE_KEYS)     # with the twist noise
    assert fitted.terrain.lateral_shear_ratio == pytest.approx(0.5, rel=1e-3)
    assert fitted.terrain.shear_modulus_m == pytest.approx(0.03, rel=1e-3)
    text = out.read_text()
    assert str(bag) in text and "residuals" in text
    # the node's tools load it
    sim = subprocess.run([*cli_cmd, "simulate", "--params", str(out)], capture_output=True,
                         text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr


def test_a_straight_drive_does_not_excite_lateral_parameters(tmp_path, sand):
    bag = tmp_path / "straight"
    t = np.arange(0, 60, 0.02)
    u = np.minimum(t / 3, 1.0) * 2.5
    write_scenario_bag("straight", bag, sand, "mcap", drive=(t, u, u.copy()))
    fit = calibrate([prepare(read_bag(bag))], sand, ("terrain.lateral_shear_ratio",
                                                      "terrain.shear_modulus_m"))
    assert any("terrain.lateral_shear_ratio" in w and "excite" in w for w in fit.warnings)


def test_bag_without_ground_truth_is_refused(cli_cmd, tmp_path, sand):
    bag = tmp_path / "no_truth"
    write_scenario_bag("circle", bag, sand, "mcap")
    with pytest.raises(BagError, match="no ground truth"):
        prepare(read_bag(bag, truth_topic="/nope"))
    res = subprocess.run([*cli_cmd, "calibrate", str(bag), "--truth-topic", "/nope",
                          "--output", str(tmp_path / "o.yaml")], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2
    assert "no ground truth" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_scale_error_spread_leaves_out_runs_that_say_nothing():
    """Per-run scale errors: NaN ones (a run that hardly moved or turned) are left out, the
    RMS is widened to a new drive's spread (Student t, n / (n − 2), n at least 3), capped at 1."""
    import math

    from trackdyn_odom.tools.fitting.calibration import scale_error_sd

    nan = math.nan
    got = scale_error_sd([(0.02, nan), (0.03, 0.02), (0.01, -0.03), (-0.04, nan)])
    assert got[0] == pytest.approx(math.sqrt(2.0 * (4 + 9 + 1 + 16) * 1e-4 / 4))
    assert got[1] == pytest.approx(math.sqrt(3.0 * (4 + 9) * 1e-4 / 2))
    assert scale_error_sd([(nan, nan)]) == [0.0, 0.0]
    assert scale_error_sd([(0.9, 2.0)], predictive=False) == [0.9, 1.0]


def test_jacobian_in_worker_processes_gives_the_same_fit_bit_for_bit(runs, sand):
    """``jacobian_jobs``: the finite-difference columns evaluated in 2 worker processes, the
    same fit to the last bit (values, sigma, correlations, evaluations counted) as in one."""
    some = [runs[0], runs[3]]
    one = calibrate(some, sand, max_evaluations=30)
    two = calibrate(some, sand, max_evaluations=30, jacobian_jobs=2)
    assert one.values.tobytes() == two.values.tobytes()
    assert one.sigma.tobytes() == two.sigma.tobytes()
    assert np.array_equal(one.correlation, two.correlation, equal_nan=True)
    assert one.evaluations == two.evaluations and one.cost_after == two.cost_after
    assert one.after == two.after and one.warnings == two.warnings


def test_calibrate_writes_the_same_file_with_one_process_and_with_two(cli_cmd, tmp_path):
    """``calibrate --jobs 1`` and ``--jobs 2`` on a short real-simulator bag (40 s, cut in
    three pieces in time): the fits, the scoring, the noise sizing and the Jacobians spread
    over processes or not, the same file to the last byte and the same figures printed."""
    bag = REPO / "test/data/peer_tracked_terrain/cross_slick_grip_cut"
    fit = ("terrain.rolling_resistance,terrain.lateral_shear_ratio,"
           "kinematic.tread_multiplier,kinematic.left_speed_multiplier")
    printed = {}
    for jobs in ("1", "2"):
        res = subprocess.run([*cli_cmd, "calibrate", str(bag), "--fit", fit, "--jobs", jobs,
                              "--output", str(tmp_path / f"jobs{jobs}.yaml")],
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        # all but the last line, 'wrote FILE (seconds)'
        printed[jobs] = res.stdout.replace(f"jobs{jobs}.yaml", "").splitlines()[:-1]
    assert "cross-validation: 1 train bag" in "\n".join(printed["1"])
    assert printed["1"] == printed["2"]
    assert (tmp_path / "jobs1.yaml").read_bytes() == (tmp_path / "jobs2.yaml").read_bytes()


@pytest.mark.parametrize("jobs", ["0", "-1", "65"])
def test_calibrate_refuses_a_bad_jobs_count_with_one_line(cli_cmd, tmp_path, jobs):
    """``calibrate --jobs N`` as ``evaluate``'s: 1 to 64 processes, else one line, exit 2,
    before any bag is read."""
    res = subprocess.run([*cli_cmd, "calibrate", str(tmp_path / "no_such_bag"), "--jobs", jobs,
                          "--output", str(tmp_path / "o.yaml")], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2, res.stderr
    assert f"--jobs {jobs}" in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o.yaml").exists()

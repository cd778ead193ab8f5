"""Calibration input that can measure little or nothing: train bags too short for a full
scoring window, truth that covers part of a bag, truth stamps that run backwards, a drive that
only turns. ``calibrate`` and ``evaluate`` in real subprocesses, on real bags written with the
project's own writer (the truth is the dynamics model's, as in ``trackdyn-odom scenario``)."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from trackdyn_odom.model.parameters import Parameters
from trackdyn_odom.tools.fitting.calibration import KINEMATIC_FIT
from trackdyn_odom.tools.io.bagio import NS, iter_raw
from trackdyn_odom.tools.simulation.scenario_bags import write_scenario_bag
from trackdyn_odom.tools.simulation.scenarios import DRIVES

REPO = Path(__file__).resolve().parents[1]
TRUTH_TOPIC = "/ground_truth/odom"


def drive_bag(path: Path, start_s: float, end_s: float, drive: str = "general") -> Path:
    """The inputs of a bundled scenario drive from ``start_s`` to ``end_s`` as a bag, with the
    dynamics model's truth (default parameters) from rest at its first sample."""
    t, ul, ur = DRIVES[drive](50.0)
    k = (t >= start_s) & (t < end_s)
    write_scenario_bag(drive, path, Parameters(), drive=(t[k] - t[k][0], ul[k], ur[k]))
    return path


def copy_bag(src: Path, dst: Path, edit: Callable[[int, int, object], bool]) -> Path:
    """A copy of a bag with ``edit(k, t_ns, msg)`` applied to its k-th truth message (it may
    change the message; False drops it)."""
    from test_safeguards import rewrite_topic

    return rewrite_topic(src, dst, TRUTH_TOPIC, edit)


def run(cli_cmd: list[str], *args, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([*cli_cmd, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout_s)


def model_lines(stdout: str) -> dict[str, str]:
    """Each fitted model's cross-validation line of a calibrate report."""
    return {m: line.strip() for line in stdout.splitlines() for m in ("dynamics", "kinematic")
            if line.startswith(f"  {m}: ")}


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """Short train drives: two of 8 s, one of 30 s (three 10 s pieces), two of 1.5 s; and one
    of 60 s."""
    d = tmp_path_factory.mktemp("short")
    return {"8a": drive_bag(d / "g8a", 20.0, 28.0), "8b": drive_bag(d / "g8b", 50.0, 58.0),
            "30": drive_bag(d / "g30", 10.0, 40.0),
            "1.5a": drive_bag(d / "g1a", 20.0, 21.5), "1.5b": drive_bag(d / "g1b", 50.0, 51.5),
            "60": drive_bag(d / "g60", 0.0, 60.0)}


# -- cross-validation on pieces shorter than a scoring window ---------------------------------

@pytest.mark.parametrize("which, windows", [(("8a", "8b"), 2), (("30",), 3)],
                         ids=["two_8s_bags", "one_30s_bag"])
def test_short_held_out_pieces_are_scored_by_what_they_hold(cli_cmd, bags, tmp_path, which,
                                                            windows):
    """Before: no held-out piece held a full 10 s window, and every fit was refused with 'the
    start values are better than the best fit (inf against inf % of distance, 0 held-out
    windows ...)'. Now each short piece is one window: the kinematic fit (multipliers of 1
    against the model's slip) is scored, beats the start and is kept."""
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", *(bags[k] for k in which), "--output", out, "--fit",
              ",".join(KINEMATIC_FIT["differential"]))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fit refused" not in res.stdout and "inf" not in res.stdout, res.stdout
    line = model_lines(res.stdout)["kinematic"]
    assert "chosen by cross-validation" in line, line
    assert f"{windows} held-out windows (each a whole held-out piece shorter than 10 s)" \
        in line, line
    from trackdyn_odom.model.parameters import NODE_KEYS
    from trackdyn_odom.tools.io.paramfile import load

    fitted, _ = load(out, extra_keys=NODE_KEYS)              # with its twist noise
    assert fitted.kinematic.tread_multiplier != 1.0          # the fit, not the start


def test_many_short_bags_are_pooled_into_a_paired_test():
    """Before: eighteen train bags of 6.7 s (120 s of driving) gave 0 held-out windows and a
    refusal 'inf against inf'. Now each bag is a window: the paired test runs over all 18."""
    from trackdyn_odom.tools.fitting.crossval import calibrate_bags, split_in_time
    from trackdyn_odom.tools.io.bagio import read_bag
    from trackdyn_odom.tools.io.paramfile import load

    base, _ = load(REPO / "config" / "peer_tracked.yaml")
    pieces = split_in_time(read_bag(REPO / "test" / "data" / "peer_tracked" / "general"), 18,
                           lead_in_s=0.0)
    names = ["kinematic.tread_multiplier"]
    _, choices = calibrate_bags(pieces, base, names, objective="rates", settle_s=1.0)
    c = choices["kinematic"]
    line = c.line("kinematic")
    assert c.windows == 18 and c.short_windows == 18, line
    assert all(math.isfinite(v) for v in c.scores.values()), c.scores
    assert math.isfinite(c.t_stats["rates@1"]) and "paired t" in line, line
    assert "inf" not in line


def test_held_out_pieces_that_measure_nothing_keep_the_fit_unvalidated(cli_cmd, bags,
                                                                       tmp_path):
    """Train bags of 1.5 s hold no window to score on. Before: 'fit refused: ... the start
    values are better than the best fit (inf against inf ...)'. Now the fit is kept and its
    line says that it is not cross-validated."""
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", bags["1.5a"], bags["1.5b"], "--settle-s", "0",
              "--output", out)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "refused" not in res.stdout.replace("nothing could refuse", "")
    assert "better" not in res.stdout and "inf" not in res.stdout, res.stdout
    for model, line in model_lines(res.stdout).items():
        assert "not cross-validated: no held-out piece holds a window" in line, line
        assert "the fit is kept" in line, line


def test_evaluate_scores_short_train_bags_too(cli_cmd, bags, tmp_path):
    """``evaluate --train`` uses the same cross-validation: its notes and JSON on two 8 s
    train bags hold scores, no refusal and no infinity."""
    out = tmp_path / "eval.json"
    res = run(cli_cmd, "evaluate", "--train", bags["8a"], bags["8b"], "--test", bags["30"],
              "--output", out, "--fit", "terrain.rolling_resistance")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fit refused" not in res.stderr and "inf against" not in res.stderr
    rep = json.loads(out.read_text())
    for model, cal in rep["calibration"].items():
        assert cal["refused"] is False and cal["held_out_windows"] == 2, (model, cal["note"])
        assert all(np.isfinite(v) for v in cal["held_out_pct"].values()), (model, cal)
    assert rep["values"]["kinematic"] == "calibrated"


# -- truth that covers part of a bag --------------------------------------------------------

def truth_until(src: Path, dst: Path, end_s: float) -> Path:
    """A copy of ``src`` whose truth stops ``end_s`` after its first message."""
    first = next(t for _, _, t, _ in iter_raw(src))
    return copy_bag(src, dst, lambda k, t, msg: t - first <= end_s * NS)


@pytest.mark.parametrize("end_s, note", [
    (12.0, "1 train bag, not cross-validated: cut into 3 pieces in time, pieces 2, 3 of 3 hold "
           "no ground truth; its ground truth covers 0.0 to 12.0 s of its 60.0 s"),
    (35.0, "1 train bag: cross-validated over 2 pieces of it in time (piece 3 of 3 holds no "
           "ground truth: left out; its ground truth covers 0.0 to 35.0 s of its 60.0 s)")],
    ids=["truth_for_12s", "truth_for_35s"])
def test_pieces_without_truth_are_left_out(cli_cmd, bags, tmp_path, end_s, note):
    """A 60 s train bag whose truth stops early. Before: the pieces after the truth had none,
    and prepare() indexed an empty array: an IndexError traceback through the process pool,
    exit 1. Now they are left out and the report says so; with one piece left the bag is
    fitted without cross-validation."""
    bag = truth_until(bags["60"], tmp_path / "partial", end_s)
    res = run(cli_cmd, "calibrate", bag, "--output", tmp_path / "fitted.yaml", "--fit",
              "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert f"cross-validation: {note}" in res.stdout, res.stdout
    line = model_lines(res.stdout)["kinematic"]
    assert ("not cross-validated" in line) is (end_s < 20.0), line
    assert "fit refused" not in line


def test_evaluate_leaves_out_train_pieces_without_truth(cli_cmd, bags, tmp_path):
    """The same for ``evaluate --train``: exit 0 and the folds note in the JSON, where it was
    an IndexError traceback."""
    bag = truth_until(bags["60"], tmp_path / "partial", 12.0)
    out = tmp_path / "eval.json"
    res = run(cli_cmd, "evaluate", "--train", bag, "--test", bags["8a"], "--output", out,
              "--fit", "terrain.rolling_resistance")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    rep = json.loads(out.read_text())
    assert "pieces 2, 3 of 3 hold no ground truth" in rep["folds"], rep["folds"]
    assert all(c["refused"] is False for c in rep["calibration"].values())


def test_evaluate_refuses_a_train_bag_whose_truth_leaves_nothing_with_one_line(cli_cmd, bags,
                                                                               tmp_path):
    """Truth for the first 0.3 s of a 60 s train bag (6 samples): nothing to fit on. Before:
    an IndexError traceback, exit 1. Now one line, exit 2."""
    bag = truth_until(bags["60"], tmp_path / "partial", 0.3)
    res = run(cli_cmd, "evaluate", "--train", bag, "--test", bags["8a"])
    err = res.stderr.strip()
    assert res.returncode == 2, err[-2000:]
    *stages, last = err.splitlines()           # evaluate's stage lines, then the error
    assert "Traceback" not in err and all(s.startswith("evaluate: ") for s in stages), err
    assert last.startswith("trackdyn-odom evaluate: error: ") and len(last) < 400, last
    assert "fewer than 10 usable ground-truth samples" in last


# -- truth header stamps that run backwards ---------------------------------------------------

@pytest.fixture(scope="module")
def stamps_backwards(bags, tmp_path_factory) -> Path:
    """The 30 s drive with its truth's header stamps in reverse order (the last pose stamped
    first) while the log time runs forwards: 599 of its 600 stamps run backwards."""
    logged = [t for topic, _, t, _ in iter_raw(bags["30"], [TRUTH_TOPIC])]
    first, last = logged[0], logged[-1]

    def reverse(k: int, t: int, msg) -> bool:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(first + last - t, NS)
        return True

    return copy_bag(bags["30"], tmp_path_factory.mktemp("backwards") / "reversed", reverse)


BACKWARDS = "599 ground-truth header stamps run backwards"


def test_replay_warns_of_truth_stamps_that_run_backwards(cli_cmd, bags, stamps_backwards,
                                                         tmp_path):
    """Before: the stamps were sorted silently and the reversed track scored (tens of % of
    distance, no warning). Now a warning names the count and suggests --truth-stamp log, which
    reads the log times and has nothing to warn of; the intact bag warns of nothing."""
    res = run(cli_cmd, "replay", stamps_backwards, "--output", tmp_path / "r.json")
    assert res.returncode == 0, res.stderr[-2000:]
    warning = [line for line in res.stderr.splitlines() if "run backwards" in line]
    assert len(warning) == 1 and BACKWARDS in warning[0], res.stderr
    assert "try --truth-stamp log" in warning[0]
    for args in ((stamps_backwards, "--truth-stamp", "log"), (bags["30"],)):
        res = run(cli_cmd, "replay", *args, "--output", tmp_path / "r.json")
        assert res.returncode == 0 and "run backwards" not in res.stderr, res.stderr


def test_calibrate_and_evaluate_warn_of_truth_stamps_that_run_backwards(cli_cmd, bags,
                                                                        stamps_backwards,
                                                                        tmp_path):
    """The same warning where calibrate reads a train bag and evaluate a train or test bag."""
    res = run(cli_cmd, "calibrate", stamps_backwards, "--output", tmp_path / "fitted.yaml",
              "--fit", "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"calibrate: warning: {stamps_backwards}: {BACKWARDS}" in res.stderr, res.stderr
    res = run(cli_cmd, "evaluate", "--train", bags["8a"], "--test", stamps_backwards,
              "--accept-fit")
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"evaluate: warning: {stamps_backwards}: {BACKWARDS}" in res.stderr, res.stderr


# -- a drive that only turns --------------------------------------------------------------------

def test_a_pivot_only_drive_is_calibrated(cli_cmd, tmp_path):
    """Pivot turns in place (13 rad of turning after settling, no translation). Before:
    refused as 'the ground truth moves 0.00 m ... nothing to calibrate on'. Now turning counts
    as motion: the tread is fitted (the truth model's slip: well away from 1) and a warning
    says that the drives do not drive along."""
    bag = drive_bag(tmp_path / "pivot", 0.0, 40.0, "pivot")
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", bag, "--output", out, "--fit", "kinematic.tread_multiplier")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "moves 0.00 m in all and only turns" in res.stderr, res.stderr
    assert "fit refused" not in res.stdout and "inf" not in res.stdout, res.stdout
    from trackdyn_odom.model.parameters import NODE_KEYS
    from trackdyn_odom.tools.io.paramfile import load

    fitted, _ = load(out, extra_keys=NODE_KEYS)
    assert fitted.kinematic.tread_multiplier > 1.5, fitted.kinematic.tread_multiplier


def test_a_drive_that_neither_moves_nor_turns_is_still_refused(cli_cmd, tmp_path):
    """The refusal still holds for standstill: one line naming both, exit 2, no file."""
    t = np.arange(0.0, 20.0, 0.02)
    bag = tmp_path / "still"
    write_scenario_bag("still", bag, Parameters(), drive=(t, 0.0 * t, 0.0 * t))
    out = tmp_path / "fitted.yaml"
    res = run(cli_cmd, "calibrate", bag, "--output", out)
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert "moves 0.00 m and turns 0.00 rad in all" in err[-1] and "do not move" in err[-1]
    assert not out.exists()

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
from trackdyn_odom.tools.io.bagio import BagWriter, iter_raw, typestore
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
    ts = typestore()
    k = 0
    with BagWriter(dst) as w:
        for topic, msgtype, t, raw in iter_raw(src):
            if topic == TRUTH_TOPIC:
                msg = ts.deserialize_cdr(raw, msgtype)
                keep = edit(k, t, msg)
                k += 1
                if not keep:
                    continue
                raw = bytes(ts.serialize_cdr(msg, msgtype))
            w.write_raw(topic, msgtype, t, raw)
    return dst


def run(cli_cmd: list[str], *args, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([*cli_cmd, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout_s)


def model_lines(stdout: str) -> dict[str, str]:
    """Each model's cross-validation line of a calibrate report."""
    return {m: next(line.strip() for line in stdout.splitlines()
                    if line.strip().startswith(f"{m}: "))
            for m in ("dynamics", "kinematic")}


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    """Short train drives: two of 8 s, one of 30 s (three 10 s pieces), two of 1.5 s."""
    d = tmp_path_factory.mktemp("short")
    return {"8a": drive_bag(d / "g8a", 20.0, 28.0), "8b": drive_bag(d / "g8b", 50.0, 58.0),
            "30": drive_bag(d / "g30", 10.0, 40.0),
            "1.5a": drive_bag(d / "g1a", 20.0, 21.5), "1.5b": drive_bag(d / "g1b", 50.0, 51.5)}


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
              "--output", out)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "fit refused" not in res.stderr and "inf against" not in res.stderr
    rep = json.loads(out.read_text())
    for model, cal in rep["calibration"].items():
        assert cal["refused"] is False and cal["held_out_windows"] == 2, (model, cal["note"])
        assert all(np.isfinite(v) for v in cal["held_out_pct"].values()), (model, cal)
    assert rep["values"]["kinematic"] == "calibrated"

"""Hostile inputs, one test per case: bounded work, one clear line, nothing
half-written. Real subprocesses, real bags, real files; the helpers are shared with
test_fuzz.py."""
from __future__ import annotations

import hashlib
import json
import math
import os
import resource
import signal
import stat
import subprocess
import time
import tracemalloc
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import pytest

from trackdyn_odom.model.parameters import Parameters
from trackdyn_odom.tools.io.bagio import NS, BagWriter, float64, iter_raw, odometry, read_bag

REPO = Path(__file__).resolve().parents[1]
SAND = REPO / "config" / "sand.yaml"
T0_NS = 1000 * NS


# -- helpers (also used by test_fuzz.py) ------------------------------------------------------

def run_cli(cli_cmd: list[str], *args, timeout_s: float = 120.0, fsize: Optional[int] = None,
            address_space: Optional[int] = None, stdin: Optional[bytes] = None,
            env: Optional[dict] = None) -> tuple[subprocess.CompletedProcess, float]:
    """The command in a subprocess (with optional file-size and memory limits); returns the
    result and its wall time [s]."""
    def limits() -> None:
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        if address_space is not None:
            resource.setrlimit(resource.RLIMIT_AS, (address_space, address_space))

    t0 = time.monotonic()
    res = subprocess.run([*cli_cmd, *map(str, args)], capture_output=True, timeout=timeout_s,
                         preexec_fn=limits, input=stdin, env=env)
    return res, time.monotonic() - t0


def text(res: subprocess.CompletedProcess) -> str:
    return res.stderr.decode("utf-8", "replace")


def assert_one_line_error(res: subprocess.CompletedProcess, *words: str) -> str:
    """Exit 2, one line on stderr naming ``words``, short, no traceback."""
    err = text(res).strip()
    assert res.returncode == 2, (res.returncode, err[-2000:])
    assert "Traceback" not in err, err[-2000:]
    assert len(err.splitlines()) == 1 and len(err) <= 400, err[:2000]
    for w in words:
        assert w in err, (w, err)
    return err


def digest(path: Path) -> Optional[str]:
    """A hash of a file or of a directory tree (names and contents); None if missing."""
    if not path.exists():
        return None
    h = hashlib.sha256()
    for p in sorted([path] if path.is_file() else path.rglob("*")):
        h.update(str(p.relative_to(path.parent)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def leftovers(directory: Path) -> list[str]:
    """Temporary files or directories an atomic writer left behind."""
    return sorted(p.name for p in directory.iterdir() if p.name.startswith(".")
                  and (".tmp" in p.name or p.name.endswith(".old")))


def read_only_dir(tmp_path: Path) -> Path:
    """A directory nobody can write to: a chmod 555 one, or /sys where we are root."""
    if os.geteuid() != 0:
        d = tmp_path / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    try:
        probe = Path("/sys") / ".trackdyn-probe"
        probe.touch()
        probe.unlink()
    except OSError:
        return Path("/sys")
    pytest.skip("no read-only directory available")


def write_bag(path: Path, seconds: float = 12.0, left: Callable[[int], float] = lambda k: 1.0,
              right: Callable[[int], float] = lambda k: 1.2, truth: bool = True,
              truth_x: Callable[[int, float], float] = lambda k, s: s,
              truth_y: Callable[[int, float], float] = lambda k, s: 0.01 * s * s,
              gap_s: float = 0.0, garbage_every: int = 0, rate_hz: int = 50,
              truth_dup: bool = False, orientation: Optional[Callable] = None,
              yaw_rate: Optional[Callable[[int, float], float]] = None,
              truth_time: Optional[Callable[[int, int], int]] = None,
              truth_stamp: Optional[Callable[[int, int], int]] = None,
              truth_count: Optional[int] = None) -> Path:
    """A small bag: sprocket speeds at ``rate_hz`` and truth at 20 Hz for ``seconds``; with
    ``gap_s``, a second such stretch after a silence of that length; every
    ``garbage_every``-th left sample an undecodable payload; with ``truth_dup`` every truth
    time twice. Truth sample k at log time t may get ``orientation(k, s)`` (x, y, z, w),
    ``yaw_rate(k, s)``, a log time ``truth_time(k, t)`` and a header stamp
    ``truth_stamp(k, t)``; ``truth_count`` samples instead of 20 Hz."""
    with BagWriter(path) as w:
        for part in range(2 if gap_s else 1):
            start = T0_NS + part * (int(seconds * NS) + int(gap_s * NS))
            for k in range(int(seconds * rate_hz)):
                t = start + k * NS // rate_hz
                if garbage_every and k % garbage_every == 0:
                    w.write_raw("/left_sprocket_speed", "std_msgs/msg/Float64", t, b"\x00\x01")
                else:
                    w.write("/left_sprocket_speed", "std_msgs/msg/Float64", t, float64(left(k)))
                w.write("/right_sprocket_speed", "std_msgs/msg/Float64", t, float64(right(k)))
            count = int(seconds * 20) if truth_count is None else truth_count
            for k in range(count) if truth else ():
                t = start + (k // 2 * 2 if truth_dup else k) * NS // 20
                s = k / 20.0
                log_t = truth_time(k, t) if truth_time else t
                msg = odometry(truth_stamp(k, t) if truth_stamp else t, truth_x(k, s),
                               truth_y(k, s), 0.02 * s, 1.0, 0.0,
                               yaw_rate(k, s) if yaw_rate else 0.02)
                if orientation is not None:
                    q = msg.pose.pose.orientation
                    q.x, q.y, q.z, q.w = orientation(k, s)
                w.write("/ground_truth/odom", "nav_msgs/msg/Odometry", log_t, msg)
    return path


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "small")


# -- time gaps: bounded work -----------------------------------------------------------------

GAP_S = 1000 * 3600.0


@pytest.fixture(scope="module")
def gap_bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("gap") / "gap1000h", seconds=20.0, gap_s=GAP_S)


def test_a_1000_hour_gap_is_prepared_in_constant_time_and_memory(gap_bag):
    """Before: 5.5 GB and MemoryError (each 10 ms step of the gap materialised)."""
    from trackdyn_odom.tools.fitting.calibration import prepare, run_model

    data = read_bag(gap_bag)
    tracemalloc.start()
    t0 = time.perf_counter()
    run = prepare(data)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 5.0 and peak < 50_000_000, (elapsed, peak)
    assert run.stale_steps.size == 1                      # the gap: one stale step
    assert 3900 < run.ul.size < 4100                      # 40 s of fresh steps at 100 Hz
    rows = run_model(Parameters(), run)
    s = int(run.stale_steps[0])
    assert np.all(rows[s, 3:] == 0.0) and np.all(rows[s, :3] == rows[s - 1, :3])   # held


def test_outage_replay_stops_the_adaptive_models_in_an_input_gap(gap_bag):
    """The adaptive twin steps the same rows as the fixed models: stopped in the gap (not
    stepped through it with the held speeds), one fit after the gap, not one per period."""
    from trackdyn_odom.tools.adaptation.adapt import AdaptSettings, outage_replay

    data = read_bag(gap_bag)
    end = int(data.truth.t_ns[-1]) + NS
    rep = outage_replay(data, Parameters(), 100.0, AdaptSettings(min_window_s=1e9), end)
    rows = rep["rows"]
    assert not rep["log"]                       # no fit: adaptive = fixed, row for row
    for m in ("dynamics", "kinematic"):
        assert np.array_equal(rows[f"{m}_adaptive"], rows[m]), m
    t0 = time.perf_counter()
    settings = AdaptSettings(window_s=15.0, period_s=5.0, max_evaluations=5)
    rep = outage_replay(data, Parameters(), 100.0, settings, end)
    assert time.perf_counter() - t0 < 60.0
    fits = {e["t_s"] for e in rep["log"]}
    assert 2 <= len(fits) <= 2 * (40 / 5 + 2), sorted(fits)     # 40 s of driving, a fit per 5 s
    assert all(np.isfinite(r).all() for r in rep["rows"].values())


def test_outage_replay_fits_a_period_apart_across_a_gap(tmp_path):
    """A gap ending just before a period boundary: the fit at its end, the next one a period
    later (as the node schedules them), not a second one at the boundary."""
    from trackdyn_odom.tools.adaptation.adapt import AdaptSettings, outage_replay

    data = read_bag(write_bag(tmp_path / "gap", seconds=20.0, gap_s=9.97))
    settings = AdaptSettings(window_s=15.0, period_s=5.0, max_evaluations=5)
    rep = outage_replay(data, Parameters(), 100.0, settings, int(data.truth.t_ns[-1]) + NS)
    fits = sorted({e["t_s"] for e in rep["log"]})
    assert len(fits) >= 4 and 29.9 < fits[3] < 30.0, fits       # 10, 15, 20, at the gap's end
    assert min(np.diff(fits)) >= 5.0 - 0.011, fits


@pytest.mark.parametrize("args", [["replay"], ["replay", "--truth-topic", "/none"],
                                  ["calibrate", "--fit", "kinematic.tread_multiplier",
                                   "--output", "{tmp}/fit.yaml"]])
def test_a_1000_hour_gap_replays_and_calibrates_in_seconds(cli_cmd, gap_bag, tmp_path, args):
    """Before: replay without truth and calibrate died with MemoryError after 27-51 s."""
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    res, elapsed = run_cli(cli_cmd, args[0], gap_bag, *args[1:], timeout_s=120,
                           address_space=6_000_000_000)
    assert res.returncode == 0, text(res)[-2000:]
    assert elapsed < 30.0, elapsed
    if args[0] == "replay":
        rep = json.loads(res.stdout)
        assert rep["stale_steps"] >= int(GAP_S * 100) - 100 and rep["model_steps"] < 5000
        assert "without fresh inputs" in text(res)


# -- atomic outputs ----------------------------------------------------------------------------

def _atomic_case(cli_cmd, tmp_path: Path, target: Path, args: list, limit: int) -> None:
    """The command fails at a file-size limit: exit 2, the previous output untouched, nothing
    left behind; without the limit a rerun works."""
    if target.suffix:
        target.write_text("previous output\n")
    before = digest(target)
    res, _ = run_cli(cli_cmd, *args, fsize=limit, timeout_s=300)
    assert_one_line_error(res)
    assert digest(target) == before
    assert leftovers(target.parent) == []
    res, _ = run_cli(cli_cmd, *args, timeout_s=300)
    assert res.returncode == 0, text(res)[-2000:]
    assert digest(target) != before


def test_simulate_output_is_atomic(cli_cmd, tmp_path):
    out = tmp_path / "traj.csv"
    _atomic_case(cli_cmd, tmp_path, out, ["simulate", "--output", out], 100_000)
    assert out.read_text().startswith("t,dyn_x")


def test_replay_output_and_plots_are_atomic(cli_cmd, tmp_path, small_bag):
    out = tmp_path / "report.json"
    _atomic_case(cli_cmd, tmp_path, out, ["replay", small_bag, "--output", out], 300)
    json.loads(out.read_text())
    plots = tmp_path / "plots"
    res, _ = run_cli(cli_cmd, "replay", small_bag, "--plots", plots)
    assert res.returncode == 0, text(res)
    before = digest(plots)
    res, _ = run_cli(cli_cmd, "replay", small_bag, "--plots", plots, fsize=20_000)
    assert_one_line_error(res, "cannot write the plots")        # before: a 0-byte PNG
    # every figure is the old one or a whole new one: never empty or cut off
    assert leftovers(plots) == [] and before is not None
    for png in plots.iterdir():
        data = png.read_bytes()
        assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
        assert data[-8:] == b"IEND\xaeB`\x82", png.name


def test_calibrate_output_is_atomic(cli_cmd, tmp_path, small_bag):
    out = tmp_path / "fitted.yaml"
    _atomic_case(cli_cmd, tmp_path, out, ["calibrate", small_bag, "--fit",
                                          "kinematic.tread_multiplier", "--output", out], 500)


def test_scenario_bag_is_atomic_and_a_rerun_works(cli_cmd, tmp_path):
    """Before: a failed scenario left a bag that blocked the rerun ('exists already')."""
    bag = tmp_path / "circle"
    res, _ = run_cli(cli_cmd, "scenario", "circle", "--output", bag, fsize=50_000)
    assert_one_line_error(res, "cannot write", str(bag))
    assert not bag.exists() and leftovers(tmp_path) == []
    res, _ = run_cli(cli_cmd, "scenario", "circle", "--output", bag)
    assert res.returncode == 0, text(res)
    assert read_bag(bag).truth is not None
    res, _ = run_cli(cli_cmd, "scenario", "circle", "--output", bag)
    assert_one_line_error(res, "exists already")


# -- hostile YAML ------------------------------------------------------------------------------

def _bomb(levels: int, width: int, leaf: str = "x") -> str:
    lines = [f"a0: &a0 [{', '.join([leaf] * width)}]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


HOSTILE_YAML = {
    "alias_bomb": (_bomb(10, 9) + "trackdyn_odom:\n  ros__parameters:\n    vehicle: "
                   "{mass_kg: *a9}\n", "aliases"),
    "bomb_in_message": (_bomb(9, 4, "x" * 16) + "trackdyn_odom:\n  ros__parameters:\n    "
                        "bogus: *a8\n", "aliases"),
    "deep_nesting": ("trackdyn_odom:\n  ros__parameters:\n    x: " + "[" * 50000 + "]" * 50000
                     + "\n", "nested deeper"),
    "deep_mapping": ("trackdyn_odom:\n  ros__parameters:\n    x: " + "{a: " * 3000 + "1"
                     + "}" * 3000 + "\n", "nested deeper"),
    "recursive_alias": ("a: &a [*a]\ntrackdyn_odom:\n  ros__parameters: {}\n", "aliases"),
    "duplicate_key": ("trackdyn_odom:\n  ros__parameters:\n    vehicle:\n      mass_kg: 13000\n"
                      "      mass_kg: 1300\n", "duplicate key 'mass_kg'"),
    "nested_and_dotted": ("trackdyn_odom:\n  ros__parameters:\n    vehicle.mass_kg: 13000\n"
                          "    vehicle: {mass_kg: 1300}\n", "given twice"),
    "oversize": ("trackdyn_odom:\n  ros__parameters: {}\n" + "# pad\n" * 200_000, "larger than"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_YAML))
def test_hostile_yaml_is_refused_with_one_line(cli_cmd, tmp_path, name):
    """Before: 107 s and 5.2 GB, a 226 MB line, RecursionError, or silently accepted."""
    body, words = HOSTILE_YAML[name]
    path = tmp_path / f"{name}.yaml"
    path.write_text(body)
    res, elapsed = run_cli(cli_cmd, "simulate", "--params", path, timeout_s=60,
                           address_space=3_000_000_000)
    assert_one_line_error(res, str(path), words)
    assert elapsed < 15.0


@pytest.mark.parametrize("raw, words", [(bytes(range(256)) * 4, "not UTF-8"),
                                         ("trackdyn_odom:\n  ros__parameters: {}\n# Gel\xe4nde\n"
                                          .encode("latin-1"), "not UTF-8 text (byte 0xe4")])
def test_non_utf8_yaml_is_refused(cli_cmd, tmp_path, raw, words):
    path = tmp_path / "p.yaml"
    path.write_bytes(raw)
    res, _ = run_cli(cli_cmd, "simulate", "--params", path)
    assert_one_line_error(res, str(path), words)


def test_a_bag_whose_metadata_is_an_alias_bomb_is_refused(cli_cmd, tmp_path, small_bag):
    import shutil

    bag = tmp_path / "bomb"
    shutil.copytree(small_bag, bag)
    meta = bag / "metadata.yaml"
    meta.write_text(_bomb(10, 9) + meta.read_text())
    res, elapsed = run_cli(cli_cmd, "replay", bag, timeout_s=60, address_space=3_000_000_000)
    assert_one_line_error(res, "metadata.yaml", "aliases expand")
    assert elapsed < 15.0


# -- hostile CSVs and arguments ----------------------------------------------------------------

HOSTILE_CSV = {
    "latin1": ("t,u_l,u_r\n0,1,1\n1,1,1 # \xe9\n".encode("latin-1"), "line 3: not UTF-8"),
    "binary": (bytes(range(256)) * 8, "not UTF-8"),
    "huge_field": (b"t,u_l,u_r\n0,1," + b"1" * 131073 + b"\n", "field larger than"),
    "long_number": (b"t,u_l,u_r\n0,1,1\n1," + b"9" * 5000 + b",1\n", "5000 characters"),
    "t_1e308": (b"t,u_l,u_r\n0,1,1\n1e308,1,1\n", "beyond"),
    "span_1e7_s": (b"t,u_l,u_r\n0,1,1\n1e7,1,1\n", "more than 10000000"),
    "speed_1e308": (b"t,u_l,u_r\n0,1e308,1\n10,1,1\n", "faster than max_track_speed_mps"),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_CSV))
def test_hostile_csv_exits_2_with_one_line(cli_cmd, tmp_path, name):
    raw, words = HOSTILE_CSV[name]
    path = tmp_path / f"{name}.csv"
    path.write_bytes(raw)
    out = tmp_path / "out.csv"
    res, elapsed = run_cli(cli_cmd, "simulate", "--input", path, "--output", out,
                           address_space=3_000_000_000)
    assert_one_line_error(res, words)
    assert elapsed < 15.0 and not out.exists()


@pytest.mark.parametrize("args, words", [
    (["simulate", "--rate", "inf"], "--rate inf"), (["simulate", "--rate", "1e9"], "--rate"),
    (["demo", "--rate", "0"], "--rate 0"), (["bench", "--hours", "inf"], "--hours"),
    (["evaluate", "--train", "x", "--test", "y", "--jobs", "100000"], "--jobs"),
    (["calibrate", "x", "--output", "o.yaml", "--settle-s", "nan"], "--settle-s"),
    (["calibrate", "x", "--output", "o.yaml", "--fit", ","], "no parameter names"),
    (["play", "x", "--clock-hz", "1e12"], "--clock-hz"),
    (["record", "x", "--duration", "inf"], "--duration"),
])
def test_absurd_options_are_refused_before_any_work(cli_cmd, tmp_path, args, words):
    res, elapsed = run_cli(cli_cmd, *args, timeout_s=60, env=dict(os.environ))
    assert_one_line_error(res, words)
    assert elapsed < 15.0


@pytest.mark.parametrize("command", ["bench", "scenario", "record", "demo", "replay --plots",
                                     "simulate", "evaluate"])
def test_unwritable_or_missing_output_directories_are_refused_up_front(cli_cmd, tmp_path,
                                                                       small_bag, command):
    ro = read_only_dir(tmp_path)
    for where in (ro / "out", ro / "missing" / "out"):
        args = {"bench": ["bench", "--output", f"{where}.json"],
                "scenario": ["scenario", "circle", "--output", where],
                "record": ["record", where, "--duration", "1"],
                "demo": ["demo", "--output", where],
                "replay --plots": ["replay", small_bag, "--plots", where],
                "simulate": ["simulate", "--output", f"{where}.csv"],
                "evaluate": ["evaluate", "--train", small_bag, "--test", small_bag,
                             "--output", f"{where}.json"]}[command]
        res, elapsed = run_cli(cli_cmd, *args, timeout_s=60)
        assert_one_line_error(res, "cannot write")
        assert elapsed < 15.0                              # before the work, not after


# -- data checks -------------------------------------------------------------------------------

@pytest.mark.parametrize("command", ["replay", "calibrate"])
@pytest.mark.parametrize("kind, words", [
    ("left_nan", "no usable left sprocket speed"),
    ("truth_nan", "truth poses on /ground_truth/odom are not finite"),
])
def test_unusable_data_is_refused_not_filled_in(cli_cmd, tmp_path, command, kind, words):
    """Before: the NaN side ran as 0 m/s (replay exit 0, calibrate a fitted phi with a tiny
    sigma); NaN truth gave invalid JSON and a TypeError, or a scipy traceback."""
    bag = write_bag(tmp_path / kind, left=(lambda k: math.nan) if kind == "left_nan"
                    else (lambda k: 1.0),
                    truth_x=(lambda k, s: math.nan if k == 40 else s) if kind == "truth_nan"
                    else (lambda k, s: s))
    out = tmp_path / "out"
    args = ["--output", out] if command == "calibrate" else []
    res, _ = run_cli(cli_cmd, command, bag, *args)
    assert_one_line_error(res, words, str(bag))
    assert not out.exists()


def test_garbage_payloads_and_dropped_samples_are_counted(cli_cmd, tmp_path):
    bag = write_bag(tmp_path / "garbage", garbage_every=10,
                    right=lambda k: math.inf if k % 7 == 0 else 1.2)
    res, _ = run_cli(cli_cmd, "replay", bag)
    assert res.returncode == 0, text(res)
    rep = json.loads(res.stdout)
    assert rep["skipped_messages"] == 60 and rep["dropped_samples"] == 86
    assert "60 messages could not be decoded" in text(res)
    assert "86 sprocket samples were dropped" in text(res)


def _strict_json(raw: str):
    def refuse(token: str):
        raise ValueError(f"invalid JSON token {token}")
    return json.loads(raw, parse_constant=refuse)


def test_replay_json_has_no_nan_tokens(cli_cmd, tmp_path):
    """A truth that never moves: the distance is 0 and the percentage has no value."""
    bag = write_bag(tmp_path / "still", truth_x=lambda k, s: 0.0, truth_y=lambda k, s: 0.0)
    res, _ = run_cli(cli_cmd, "replay", bag)
    assert res.returncode == 0, text(res)
    rep = _strict_json(res.stdout.decode())
    dyn = rep["models"]["dynamics"]
    assert dyn["mean_position_error_pct"] is None
    assert "zero length" in dyn["null_reasons"]["mean_position_error_pct"]


def test_json_text_replaces_non_finite_numbers_and_says_why():
    from trackdyn_odom.tools.io.files import json_text

    out = _strict_json(json_text({"a": [1.0, math.nan], "b": {"c": math.inf}}))
    assert out["a"] == [1.0, None] and out["b"]["c"] is None
    assert set(out["null_reasons"]) == {"a[1]", "b.c"}


# -- play and record ---------------------------------------------------------------------------

def test_play_refuses_unknown_topics_and_skips_garbage(cli_cmd, tmp_path):
    bag = write_bag(tmp_path / "g", seconds=1.0, garbage_every=5, truth=False)
    res, _ = run_cli(cli_cmd, "play", bag, "--topics", "/nothing")
    assert_one_line_error(res, "no topic /nothing")            # before: played every topic
    res, _ = run_cli(cli_cmd, "play", bag, "--rate", "5")
    assert res.returncode == 0 and "Traceback" not in text(res), text(res)
    assert "10 undecodable skipped" in res.stdout.decode()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_play_and_record_stop_on_a_signal_with_status_0(cli_cmd, tmp_path, context, sig):
    """Before: a traceback (publisher's context is invalid) and exit 1."""
    bag = write_bag(tmp_path / "long", seconds=60.0, truth=False)
    rec_bag = tmp_path / "recorded"
    recorder = subprocess.Popen([*cli_cmd, "record", str(rec_bag), "--topics",
                                 "left_sprocket_speed:std_msgs/msg/Float64"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # the player starts once the recorder has subscribed; signalled after 5 s of its /clock,
    # however long the two took to start on a loaded machine
    player = subprocess.Popen([*cli_cmd, "play", str(bag), "--wait-for", "left_sprocket_speed"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert _clock_ticks(context, 200, timeout_s=120.0) >= 200
    for p in (player, recorder):
        p.send_signal(sig)
    outs = []
    for p in (player, recorder):
        out, err = p.communicate(timeout=30)
        assert p.returncode == 0, err.decode()[-2000:]
        assert b"Traceback" not in err
        outs.append(out.decode())
    assert "(interrupted)" in outs[0]
    # the recording is a finished bag with what was played
    recorded = sum(1 for _ in iter_raw(rec_bag))
    assert recorded > 50 and f"recorded {recorded} messages" in outs[1]
    assert leftovers(tmp_path) == []


def _clock_ticks(context, count: int, timeout_s: float) -> int:
    """Wait until ``count`` /clock messages have arrived (or ``timeout_s``); how many did."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    node = rclpy.create_node("clock_probe", context=context)
    got = [0]

    def tick(_msg: Clock) -> None:
        got[0] += 1

    node.create_subscription(Clock, "/clock", tick,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while got[0] < count and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
        node.destroy_node()
    return got[0]


def test_record_of_an_unknown_type_leaves_no_bag(cli_cmd, tmp_path):
    bag = tmp_path / "rec"
    res, _ = run_cli(cli_cmd, "record", bag, "--topics", "x:foo/msg/Bar", "--duration", "1")
    assert_one_line_error(res, "unknown message type 'foo/msg/Bar'")
    assert not bag.exists() and leftovers(tmp_path) == []


# -- a trace of nothing left half-written by a kill ---------------------------------------------

def test_a_killed_writer_leaves_the_previous_file(cli_cmd, tmp_path):
    """SIGKILL in the middle of writing a long CSV: the target keeps its old content (the
    hidden temporary file is all that remains)."""
    src = tmp_path / "long.csv"
    src.write_text("t,u_l,u_r\n0,1,1\n20000,1,1.2\n")        # 2 million steps
    out = tmp_path / "out.csv"
    out.write_text("previous\n")
    p = subprocess.Popen([*cli_cmd, "simulate", "--input", str(src), "--output", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any(f.name.startswith(".out.csv.")
                                                  for f in tmp_path.iterdir()):
        time.sleep(0.05)
    time.sleep(0.5)
    p.kill()
    p.communicate(timeout=30)
    assert out.read_text() == "previous\n"


# -- outputs, parameter files and options ------------------------------------------------------

def test_a_truth_that_does_not_move_prints_its_table(cli_cmd, tmp_path):
    """Before: replay --output crashed in the table (TypeError: unsupported format string
    passed to NoneType.__format__) on the null percentage of a zero-length truth path."""
    bag = write_bag(tmp_path / "still", truth_x=lambda k, s: 0.0, truth_y=lambda k, s: 0.0)
    out = tmp_path / "report.json"
    res, _ = run_cli(cli_cmd, "replay", bag, "--output", out)
    assert res.returncode == 0 and "Traceback" not in text(res), text(res)[-2000:]
    row = next(ln for ln in res.stdout.decode().splitlines() if "% of distance" in ln)
    assert row.split()[-2:] == ["-", "-"], row
    assert _strict_json(out.read_text())["models"]["dynamics"]["mean_position_error_pct"] is None


@pytest.mark.parametrize("args, words", [
    (["--outage", "1e300"], "at most 1e+09 s"), (["--outage", "0:1e300"], "at most 1e+09 s"),
    (["--outage", "1.7e308"], "at most 1e+09 s"), (["--outage", "abc"], "expected START_S"),
    (["--adapt"], "--adapt needs --outage"),
])
def test_replay_outage_options_are_refused_before_the_bag_is_read(cli_cmd, tmp_path, args,
                                                                  words):
    """Before: OverflowError in tools/adapt.py (exit 1) for huge times; 'abc' and --adapt
    without --outage were refused only after the whole bag was replayed. The bag here does not
    exist: the option must be refused first."""
    res, elapsed = run_cli(cli_cmd, "replay", tmp_path / "no_such_bag", *args)
    assert_one_line_error(res, words)
    assert elapsed < 15.0


def _corrupt_first_record_length(bag: Path) -> None:
    """Set the length of the first record in the bag's first mcap chunk to 2^64 - 1 (rosbags
    then overflows seeking past it)."""
    from mcap.reader import make_reader

    storage = next(bag.glob("*.mcap"))
    with open(storage, "rb") as f:
        start = make_reader(f).get_summary().chunk_indexes[0].chunk_start_offset
    raw = bytearray(storage.read_bytes())
    at = start + 1 + 8 + 8 + 8 + 8 + 4          # opcode, length, times, size, crc
    at += 4 + int.from_bytes(raw[at:at + 4], "little") + 8      # compression, records length
    raw[at + 1:at + 9] = b"\xff" * 8
    storage.write_bytes(bytes(raw))


@pytest.mark.parametrize("command", ["play", "replay"])
def test_a_corrupt_mcap_is_one_line_for_play_as_for_replay(cli_cmd, tmp_path, command):
    """Before: play died with 'OverflowError: Python int too large to convert to C ssize_t'
    (exit 1) where replay of the same bag gave a clean line; every bag reader now goes
    through bagio.messages."""
    bag = write_bag(tmp_path / "bag", seconds=2.0)
    _corrupt_first_record_length(bag)
    res, _ = run_cli(cli_cmd, command, bag, *(["--rate", "50"] if command == "play" else []))
    assert_one_line_error(res, str(bag), "cannot read the bag", "corrupt")


def _special_output(tmp_path: Path, kind: str) -> Path:
    """An output path that is not a regular file, made in tmp (never the real /dev/null)."""
    path = tmp_path / f"out_{kind}"
    if kind == "device":
        try:
            os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))     # /dev/null's
        except (PermissionError, OSError) as exc:
            pytest.skip(f"cannot make a device node here ({exc})")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "stdout_link":
        path.symlink_to("/dev/stdout")
    elif kind == "file_link":
        (tmp_path / "real.out").write_text("previous\n")
        path.symlink_to(tmp_path / "real.out")
    return path


def _fifo_reader(path: Path) -> tuple[object, list[bytes]]:
    import threading

    got: list[bytes] = []

    def read() -> None:
        with open(path, "rb") as f:          # blocks until the command opens it for writing
            got.append(f.read())

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread, got


@pytest.mark.parametrize("command, kind", [
    ("replay", "device"), ("replay", "fifo"), ("replay", "stdout_link"), ("replay", "file_link"),
    ("simulate", "device"), ("simulate", "fifo"), ("calibrate", "device"),
    ("calibrate", "file_link")])
def test_an_output_that_is_not_a_regular_file_is_written_through(cli_cmd, tmp_path, small_bag,
                                                                  command, kind):
    """Before: a device node, a FIFO or a symlink given to --output was replaced by a regular
    file (exit 0; as root --output /dev/null replaced the real /dev/null). Now a device or
    FIFO is written through and stays what it was; a symlink stays a link and the file it
    names gets the output."""
    out = _special_output(tmp_path, kind)
    reader = _fifo_reader(out) if kind == "fifo" else None
    args = {"replay": ["replay", small_bag], "simulate": ["simulate"],
            "calibrate": ["calibrate", small_bag, "--fit", "kinematic.tread_multiplier"]}[command]
    res, _ = run_cli(cli_cmd, *args, "--output", out)
    assert res.returncode == 0 and "Traceback" not in text(res), text(res)[-2000:]
    mode = os.lstat(out).st_mode
    expect = {"device": stat.S_ISCHR, "fifo": stat.S_ISFIFO, "stdout_link": stat.S_ISLNK,
              "file_link": stat.S_ISLNK}[kind]
    assert expect(mode), oct(mode)
    assert leftovers(tmp_path) == []
    first = {"replay": b"{", "simulate": b"t,dyn_x", "calibrate": b"# Fitted"}[command]
    if reader is not None:
        reader[0].join(timeout=30)
        assert reader[1] and reader[1][0].startswith(first), reader[1][:1]
    if kind == "stdout_link":
        assert res.stdout.startswith(first)          # through /dev/stdout, then the table
    if kind == "file_link":
        assert (tmp_path / "real.out").read_bytes().startswith(first)


def test_a_fifo_nobody_reads_is_refused_not_waited_for(cli_cmd, tmp_path, small_bag):
    out = _special_output(tmp_path, "fifo")
    res, elapsed = run_cli(cli_cmd, "replay", small_bag, "--output", out, timeout_s=60)
    assert_one_line_error(res, f"cannot write {out}", "nobody reads")
    assert elapsed < 30.0 and stat.S_ISFIFO(os.lstat(out).st_mode)


@pytest.mark.parametrize("case", ["replay_mcap", "replay_plots", "calibrate_metadata",
                                  "calibrate_params", "simulate_input", "evaluate_test",
                                  "demo_params", "via_symlink"])
def test_an_output_that_would_overwrite_an_input_is_refused_first(cli_cmd, tmp_path, case):
    """Before: replay BAG --output BAG/BAG.mcap exited 0 with the bag's data file turned
    into JSON; calibrate BAG --output BAG/metadata.yaml left the bag unreadable. One check in
    cli.main for every command, before any work."""
    bag = write_bag(tmp_path / "bag", seconds=6.0)
    params = tmp_path / "p.yaml"
    params.write_text(SAND.read_text())
    csv = tmp_path / "in.csv"
    csv.write_text("t,u_l,u_r\n0,1,1\n2,1,1.2\n")
    (tmp_path / "link").symlink_to(bag)
    demo = tmp_path / "demo"
    demo.mkdir()
    (demo / "calibrated.yaml").write_text(SAND.read_text())
    args = {"replay_mcap": ["replay", bag, "--output", bag / "bag.mcap"],
            "replay_plots": ["replay", bag, "--plots", bag],
            "calibrate_metadata": ["calibrate", bag, "--output", bag / "metadata.yaml"],
            "calibrate_params": ["calibrate", bag, "--params", params, "--output", params],
            "simulate_input": ["simulate", "--input", csv, "--output", csv],
            "evaluate_test": ["evaluate", "--train", bag, "--test", bag, "--output",
                              bag / "metadata.yaml"],
            "demo_params": ["demo", "--params", demo / "calibrated.yaml", "--output", demo],
            "via_symlink": ["replay", tmp_path / "link", "--output",
                            tmp_path / "link" / "bag.mcap"]}[case]
    before = {p: digest(p) for p in (bag, params, csv, demo)}
    res, elapsed = run_cli(cli_cmd, *args)
    assert_one_line_error(res, "refusing to write")
    assert elapsed < 15.0
    assert {p: digest(p) for p in before} == before


# -- bad truth, handled where the truth is read (tools/io/bagio.py) ------------------------------

@pytest.fixture(scope="module")
def circle_bag(tmp_path_factory) -> Path:
    """A 60 s circle whose truth is consistent with its speeds (the model's own)."""
    from trackdyn_odom.tools.simulation.scenario_bags import Noise, write_scenario_bag

    path = tmp_path_factory.mktemp("circle") / "circle"
    write_scenario_bag("circle", path, Parameters(), "mcap", Noise.parse(""))
    return path


def rewrite_truth(src: Path, dst: Path, edit: Callable[[int, object], None]) -> Path:
    """A copy of a bag with ``edit(k, msg)`` applied to its k-th truth message."""
    from trackdyn_odom.tools.io.bagio import typestore

    ts = typestore()
    k = 0
    with BagWriter(dst) as w:
        for topic, msgtype, t, raw in iter_raw(src):
            if topic == "/ground_truth/odom":
                msg = ts.deserialize_cdr(raw, msgtype)
                edit(k, msg)
                k += 1
                raw = bytes(ts.serialize_cdr(msg, msgtype))
            w.write_raw(topic, msgtype, t, raw)
    return dst


def _scale_quaternion(factor: float, every: int = 1):
    def edit(k: int, msg) -> None:
        if k % every == 0:
            q = msg.pose.pose.orientation
            q.x, q.y, q.z, q.w = (factor * q.x, factor * q.y, factor * q.z, factor * q.w)
    return edit


def test_truth_quaternions_are_normalised(circle_bag, tmp_path):
    """Before: quaternions were assumed unit; scaled x7 the heading (and every heading error
    reported) changed."""
    scaled = read_bag(rewrite_truth(circle_bag, tmp_path / "q7", _scale_quaternion(7.0)))
    plain = read_bag(circle_bag)
    assert np.allclose(scaled.truth.yaw_rad, plain.truth.yaw_rad, atol=1e-12, rtol=0)


def test_a_zero_truth_quaternion_is_refused_with_its_count(cli_cmd, circle_bag, tmp_path):
    """Before: an all-zero quaternion was silently a heading of 0."""
    bag = rewrite_truth(circle_bag, tmp_path / "q0", _scale_quaternion(0.0, every=100))
    res, _ = run_cli(cli_cmd, "replay", bag)
    n = read_bag(circle_bag).truth.t_ns.size
    assert_one_line_error(res, str(bag), f"{-(-n // 100)} of {n} truth orientations",
                          "zero quaternion")


def test_one_truth_outlier_is_dropped_and_named(cli_cmd, circle_bag, tmp_path):
    """Before: a single +1e6 m truth pose moved the fitted tread multiplier to its bound and
    the warnings blamed 'not excited'. It is dropped by the teleport rule online adaptation
    uses (bagio.teleport), and the warning names it."""
    def jump(k: int, msg) -> None:
        if k == 300:
            msg.pose.pose.position.x += 1e6

    bag = rewrite_truth(circle_bag, tmp_path / "jump", jump)
    fitted = []
    for b in (circle_bag, bag):
        out = tmp_path / f"{b.name}.yaml"
        res, _ = run_cli(cli_cmd, "calibrate", b, "--fit", "kinematic.tread_multiplier",
                         "--output", out)
        assert res.returncode == 0, text(res)[-2000:]
        import yaml

        doc = yaml.safe_load(out.read_text())["/**"]["ros__parameters"]
        fitted.append(doc["kinematic"]["tread_multiplier"])
    assert abs(fitted[1] - fitted[0]) < 1e-3 * fitted[0], fitted
    err = text(res)
    assert "1 ground-truth poses jumped" in err and "first at 15.000 s" in err, err
    assert "excite" not in res.stdout.decode()


def test_the_teleport_rule_is_the_one_adaptation_uses():
    """The bag reader and the adaptation window drop the same poses of the same track."""
    from trackdyn_odom.tools.adaptation.adapt import WindowBuffer
    from trackdyn_odom.tools.io.bagio import drop_jumps

    rng = np.random.default_rng(3)
    t = T0_NS + np.arange(200, dtype=np.int64) * NS // 10
    x = np.cumsum(rng.uniform(0, 2.5, 200))
    x[[20, 21, 90, 150]] += [1e4, 1e4, -50.0, 100.0]
    y = np.zeros(200)
    buf = WindowBuffer(1e6, max_speed_mps=30.0)
    online = [buf.add_reference(int(a), float(b), 0.0, 0.0) for a, b in zip(t, x)]
    assert np.array_equal(drop_jumps(t, x, y, 30.0), online)
    assert sum(online) == 196


@pytest.mark.parametrize("command, rate, every", [
    ("replay", 1.7e308, 40), ("calibrate", 1e300, 40), ("calibrate", 1e308, 1),
    ("evaluate", 1e308, 1)])
def test_an_absurd_truth_yaw_rate_is_refused(cli_cmd, tmp_path, command, rate, every):
    """Before: calibrate wrote 'twist_covariance_diagonal: [..., .inf]' (a file replay then
    refused) with ~20 numpy RuntimeWarnings; 1e308 gave 'ValueError: Residuals are not finite'
    tracebacks (three for evaluate); replay leaked a RuntimeWarning."""
    bag = write_bag(tmp_path / "wild", yaw_rate=lambda k, s: rate if k % every == 5 % every
                    else 0.02)
    out = tmp_path / "out.yaml"
    # evaluate's test bag: another, sane drive (the same bag as train and test is refused
    # before it is read)
    sane = write_bag(tmp_path / "sane", yaw_rate=lambda k, s: 0.03) \
        if command == "evaluate" else None
    args = {"replay": ["replay", bag], "calibrate": ["calibrate", bag, "--output", out],
            "evaluate": ["evaluate", "--train", bag, "--test", sane, "--jobs", "1"]}[command]
    res, _ = run_cli(cli_cmd, *args, timeout_s=300)
    if command == "evaluate":         # its progress lines come first: one error line, last
        assert b"Traceback" not in res.stderr, res.stderr[-2000:]
        res.stderr = res.stderr.strip().splitlines()[-1]
        assert b": error: " in res.stderr
    assert_one_line_error(res, str(bag), "truth yaw rates", "beyond 100 rad/s")
    assert "RuntimeWarning" not in text(res) and not out.exists()


EPOCH_NS = 1_700_000_000 * NS


@pytest.mark.parametrize("case, words", [
    ("one_sample", "1 sample(s) at 1 distinct time(s)"),
    ("one_instant", "240 sample(s) at 1 distinct time(s)"),
    ("before", "wholly before the sprocket speeds"),
    ("after", "wholly after the sprocket speeds"),
    ("epoch_stamps", "try --truth-stamp log"),
])
def test_truth_that_cannot_be_compared_is_named_as_such(cli_cmd, tmp_path, case, words):
    """Before: one sample, truth before the inputs or at one instant blamed the inputs ('no
    model step had fresh samples of both tracks'); truth after the inputs and epoch header
    stamps in a bag on bag time exited 0 with metrics against a held pose."""
    kw: dict = {"one_sample": {"truth_count": 1},
                "one_instant": {"truth_stamp": lambda k, t: T0_NS + 5 * NS},
                "before": {"truth_stamp": lambda k, t: t - 100 * NS},
                "after": {"truth_stamp": lambda k, t: t + 100 * NS},
                "epoch_stamps": {"truth_stamp": lambda k, t: t + EPOCH_NS}}[case]
    bag = write_bag(tmp_path / case, **kw)
    res, _ = run_cli(cli_cmd, "replay", bag)
    assert_one_line_error(res, str(bag), words)
    if case == "epoch_stamps":                  # the hint works
        res, _ = run_cli(cli_cmd, "replay", bag, "--truth-stamp", "log")
        assert res.returncode == 0, text(res)[-2000:]


@pytest.mark.parametrize("extra", [{"twist_covariance_diagonal": [1e-4, 1e-4, 1e6, 1e6, 1e6,
                                                                   math.inf]},
                                   {"rate_hz": 1e9}, {"vehicle.bogus_kg": 1.0}])
def test_a_parameter_file_the_loader_refuses_is_never_written(tmp_path, extra):
    """Before: calibrate on absurd truth wrote 'twist_covariance_diagonal: [..., .inf]', a
    file that replay --params then refused. The writer now runs the project's own loader on
    what it would write, whoever calls it (calibrate, demo, the node's save service)."""
    from trackdyn_odom.model.parameters import ParameterError
    from trackdyn_odom.tools.io.paramfile import load, write_parameter_file

    out = tmp_path / "fitted.yaml"
    out.write_text(SAND.read_text())
    before = digest(out)
    with pytest.raises(ParameterError, match="not written, the project's loader would refuse"):
        write_parameter_file(out, Parameters(), "header", extra)
    assert digest(out) == before and leftovers(tmp_path) == []
    write_parameter_file(out, Parameters(), "header", {"rate_hz": 50.0})
    assert load(out, None, {"rate_hz"})[1] == {"rate_hz": 50.0}


# -- numbers read by one rule, rcl's, in the CLI and the node ------------------------------------

#: plain scalars whose typing rcl and YAML 1.1 disagree on, and the usual ones
RCL_SCALARS = ["1e4", "1.3e4", "1e9", "13_000", "1_000", "017", "08", "0x1F", "0x1p3", ".5",
               "5.", "-0", "+3", "1e400", "1e-320", "2.2250738585072014e-308", "0e-999",
               "99999999999999999999", ".inf", "-.Inf", "+.INF", ".nan", ".NaN", "+.nan",
               "inf", "-infinity", "nan(x1)", "y", "n", "Yes", "off", "True", "null", "~",
               "1e", "0x", "abc", "13000", "13000.0", "'1e4'", '"13000"']


def _rcl_parameters(path: Path) -> dict:
    """What rcl itself makes of a params file: its values as the node gets them (a node with
    automatically declared overrides in a context of its own; no DDS traffic needed)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(args=["test", "--ros-args", "--params-file", str(path)], context=ctx)
    try:
        node = Node("trackdyn_odom", context=ctx,
                    automatically_declare_parameters_from_overrides=True)
        try:
            return {name: node.get_parameter(name).value
                    for name in node.list_parameters([], 0).names if name.startswith("p")}
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_parameter_scalars_are_typed_as_rcl_types_them(tmp_path):
    """Before: the tools read parameter files as YAML 1.1 (PyYAML): '1e4' was a string,
    '13_000' an int; rcl, which gives the node its parameters, reads them the other way."""
    from trackdyn_odom.tools.io.paramfile import read_ros_parameters

    path = tmp_path / "scalars.yaml"
    path.write_text("trackdyn_odom:\n  ros__parameters:\n" + "".join(
        f"    p{i}: {v}\n" for i, v in enumerate(RCL_SCALARS)))
    ours, theirs = read_ros_parameters(path), _rcl_parameters(path)
    assert set(ours) == set(theirs)
    for i, text in enumerate(RCL_SCALARS):
        a, b = ours[f"p{i}"], theirs[f"p{i}"]
        same = type(a) is type(b) and (a == b or (isinstance(a, float) and math.isnan(a)
                                                  and math.isnan(b)))
        assert same, (text, a, b)


@pytest.mark.parametrize("value", ["1e4", "1.3e4", "1e9", "13_000", "0x2710", "1e400", "'1e3'",
                                   "0x1p20", "099999"])
def test_the_node_and_the_cli_accept_and_refuse_the_same_numbers(cli_cmd, tmp_path, value):
    """The same params file to the CLI and to the node (rate_hz out of range or not a number,
    so both refuse and say what they read): the same value, the same verdict."""
    path = tmp_path / "p.yaml"
    path.write_text(f"trackdyn_odom:\n  ros__parameters:\n    rate_hz: {value}\n")
    cli, _ = run_cli(cli_cmd, "replay", "no_bag", "--params", path)
    node, _ = run_cli(cli_cmd, "node", "--ros-args", "--params-file", path, timeout_s=120)
    said = []
    for res in (cli, node):
        assert res.returncode == 2 and "Traceback" not in text(res), text(res)[-2000:]
        line = next(ln for ln in text(res).splitlines() if "rate_hz = " in ln)
        said.append(line[line.index("rate_hz = "):])
    assert said[0] == said[1], said

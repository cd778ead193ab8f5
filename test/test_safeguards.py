"""What the commands refuse, recover from and report, one test per case, each failing on the
code before it: the offline gyro rows on a bad gyro, a corrupt or unwritable numba cache,
standstill bags, the truth delay, a test bag that is a train bag, progress and labels. Real
bags (the project's writer), real subprocesses, real files."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from trackdyn_odom.model.parameters import NodeSettings
from trackdyn_odom.tools.io.bagio import NS, BagWriter, iter_raw, read_bag

REPO = Path(__file__).resolve().parents[1]
MARMOTTE = REPO / "test" / "data" / "marmotte_boreal"
PEER = REPO / "test" / "data" / "peer_tracked"
RUN2 = MARMOTTE / "marmotte_boreal_run2_part1"     # 48 s of real tracked driving, 20 Hz gyro
IMU_TOPIC = "/imu/data"


def rewrite_gyro(src: Path, dst: Path, edit: Callable[[int, int, object], bool]) -> Path:
    """A copy of a bag with ``edit(k, t_ns, msg)`` applied to its k-th IMU message (it may
    change the message; False drops it)."""
    return rewrite_topic(src, dst, IMU_TOPIC, edit)


def rewrite_topic(src: Path, dst: Path, name: str,
                  edit: Callable[[int, int, object], bool]) -> Path:
    """A copy of a bag with ``edit(k, t_ns, msg)`` applied to the k-th message of topic
    ``name`` (it may change the message; False drops it)."""
    from trackdyn_odom.tools.io.bagio import typestore

    ts = typestore()
    k = 0
    with BagWriter(dst) as w:
        for topic, msgtype, t, raw in iter_raw(src):
            if topic == name:
                msg = ts.deserialize_cdr(raw, msgtype)
                keep = edit(k, t, msg)
                k += 1
                if not keep:
                    continue
                raw = bytes(ts.serialize_cdr(msg, msgtype))
            w.write_raw(topic, msgtype, t, raw)
    return dst


def _spike(k: int, t: int, msg) -> bool:
    if k == 400:                       # one absurd reading mid-drive
        msg.angular_velocity.z = 1e300
    return True


_FIRST_NS: list[int] = []


def _since_first_s(t: int) -> float:
    """Seconds since RUN2's first IMU message."""
    if not _FIRST_NS:
        _FIRST_NS.append(next(t for _, _, t, _ in iter_raw(RUN2, [IMU_TOPIC])))
    return (t - _FIRST_NS[0]) / NS


def _stops_at_30s(k: int, t: int, msg) -> bool:
    return _since_first_s(t) < 30.0


def _starts_at_20s(k: int, t: int, msg) -> bool:
    return _since_first_s(t) > 20.0


GYRO_CASES = {"spike": _spike, "stops": _stops_at_30s, "starts_late": _starts_at_20s}


@pytest.fixture(scope="module")
def circle(tmp_path_factory) -> Path:
    """A 60 s circle whose truth is consistent with its speeds (the model's own)."""
    from trackdyn_odom.model.parameters import Parameters
    from trackdyn_odom.tools.simulation.scenario_bags import Noise, write_scenario_bag

    path = tmp_path_factory.mktemp("circle") / "circle"
    write_scenario_bag("circle", path, Parameters(), "mcap", Noise.parse(""))
    return path


@pytest.fixture(scope="module")
def marmotte_params():
    from trackdyn_odom.tools.io.paramfile import load

    return load(REPO / "config" / "marmotte.yaml")[0]


# -- item 2: the offline gyro rows go through the node's gyro rules ----------------------------

@pytest.mark.parametrize("case", sorted(GYRO_CASES))
def test_offline_gyro_rows_are_the_nodes_on_a_bad_gyro(tmp_path, marmotte_params, case):
    """Before: evaluate's dynamics_imu / kinematic_imu rows took every finite reading (1e300
    too), held a gyro that stopped to the end of the bag and back-filled the time before its
    first reading; the node (and replay, its stepper) refuses, times out and falls back to the
    model's yaw rate. Now both are one computation: the same rows to rounding."""
    from gyrotwin import gyro_twin

    data = read_bag(rewrite_gyro(RUN2, tmp_path / case, GYRO_CASES[case]))
    twin = gyro_twin(data, marmotte_params, NodeSettings(heading_source="imu"))
    for kernel, rows in twin.offline.items():
        assert np.all(np.isfinite(rows)), kernel
        assert np.abs(rows[twin.at[twin.ok]] - twin.node[kernel]).max() < 1e-9, (case, kernel)


def test_evaluate_gyro_rows_shrug_off_one_absurd_reading(tmp_path, marmotte_params):
    """Before: one 1e300 reading gave dynamics_imu a mean yaw-rate error of ~1e298 deg/s (a
    300-digit table cell). Now the reading is refused and counted; the figures are those of the
    intact bag to within the one reading's worth."""
    from trackdyn_odom.tools.evaluation import evaluate as ev

    opts = ev.EvalOptions(truth_delay_s=0.0)
    params = ev.model_parameters(marmotte_params)
    bad = ev._test(str(rewrite_gyro(RUN2, tmp_path / "spike", _spike)), params, opts, {})
    good = ev._test(str(RUN2), params, opts, {})
    assert bad["gyro_refused"] == {"saturated": 1}
    for m in ("dynamics_imu", "kinematic_imu"):
        b, g = bad["models"][m], good["models"][m]
        assert b["mean_yaw_rate_error_deg_s"] == pytest.approx(g["mean_yaw_rate_error_deg_s"],
                                                               abs=0.2), m
        assert b["mean_position_error_pct"] == pytest.approx(g["mean_position_error_pct"],
                                                             abs=0.5), m
    report = {"tests": [bad], "summary": bad["models"]}
    assert max(len(line) for line in ev.table(report).splitlines()) < 400


# -- items 3 and 4: the numba cache ----------------------------------------------------------

def _env(cache: Path) -> dict:
    import os

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["TRACKDYN_ODOM_CACHE_DIR"] = str(cache)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


@pytest.fixture(scope="module")
def warm_cache(cli_cmd, tmp_path_factory) -> Path:
    """A copy of this session's numba cache after a warmup (warm: loaded, not compiled, when
    an earlier test or `warmup` filled it), so that a test pays only for the kernels it
    breaks."""
    import os
    import shutil

    from test_input_validation import run_cli

    from trackdyn_odom.model._numba_cache import cache_dir

    res, _ = run_cli(cli_cmd, "warmup", timeout_s=900.0, env=dict(os.environ))
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    dst = tmp_path_factory.mktemp("numba") / "cache"
    shutil.copytree(cache_dir(), dst)
    return dst


def _break(cache: Path, pattern: str, how: str) -> list[Path]:
    """Break every cached copy of a file: numba keeps one subdirectory per source checkout
    (a cache shared by two checkouts holds two), and the run must meet a broken one."""
    paths = sorted(cache.glob(f"*/{pattern}"))
    assert paths, (pattern, sorted(cache.iterdir()))
    for path in paths:
        raw = path.read_bytes()
        path.write_bytes(raw[:len(raw) // 3] if how == "truncate" else bytes(len(raw)))
    return paths


def _broken_copy(warm_cache: Path, tmp_path: Path, how: str) -> Path:
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(warm_cache, cache)
    _break(cache, "kinematics.kinematic_run-*.nbi", how)           # an index
    _break(cache, "covariance.propagate_kernel-*.nbc", how)        # a data file
    return cache


@pytest.mark.parametrize("how", ["truncate", "zeros"])
def test_a_corrupt_numba_cache_is_recompiled_with_one_line(cli_cmd, warm_cache, tmp_path,
                                                           circle, how):
    """Before: a truncated (power loss, full disk) or zeroed .nbi/.nbc file made warmup and
    replay exit 1 with _pickle.UnpicklingError. Now the bad entries are recompiled, one line
    says so, and the next run loads them silently."""
    from test_input_validation import run_cli, text

    cache = _broken_copy(warm_cache, tmp_path, how)
    res, _ = run_cli(cli_cmd, "warmup", timeout_s=900.0, env=_env(cache))
    err = text(res)
    assert res.returncode == 0, err[-2000:]
    assert "Traceback" not in err
    said = [line for line in err.splitlines() if "unreadable" in line]
    assert len(said) == 1 and "recompiling" in said[0], err
    again, _ = run_cli(cli_cmd, "warmup", timeout_s=900.0, env=_env(cache))
    assert again.returncode == 0 and "unreadable" not in text(again), text(again)
    if how != "truncate":
        return
    cache = _broken_copy(warm_cache, tmp_path / "replay", how)
    res, _ = run_cli(cli_cmd, "replay", circle, "--output", tmp_path / "r.json",
                     timeout_s=900.0, env=_env(cache))
    assert res.returncode == 0, text(res)[-2000:]
    assert "unreadable" in text(res) and (tmp_path / "r.json").exists()


def test_the_node_starts_on_a_corrupt_numba_cache(warm_cache, tmp_path):
    """The node (real rclpy, its own process) on a cache with a truncated index and data
    file: it recompiles and publishes, where it exited 1 with UnpicklingError."""
    import os
    import subprocess
    import sys
    import time

    cache = _broken_copy(warm_cache, tmp_path, "truncate")
    env = _env(cache)
    env["ROS_DOMAIN_ID"] = os.environ["ROS_DOMAIN_ID"]
    proc = subprocess.Popen([sys.executable, "-m", "trackdyn_odom.cli", "node"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        out = b""
        deadline = time.monotonic() + 600.0
        os.set_blocking(proc.stdout.fileno(), False)
        while time.monotonic() < deadline and proc.poll() is None:
            out += proc.stdout.read() or b""
            if b"unreadable" in out and b"stepping both models" in out:
                break
            time.sleep(0.2)
        out += proc.stdout.read() or b""
        assert proc.poll() is None, out.decode()[-3000:]
        assert b"unreadable" in out and b"Traceback" not in out, out.decode()[-3000:]
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def _cache_files_in(tree: Path) -> list[Path]:
    return sorted(p for p in tree.rglob("__pycache__/*") if p.suffix in (".nbi", ".nbc"))


@pytest.mark.parametrize("sub", ["", "numba"])
def test_an_unwritable_numba_cache_directory_is_refused_by_warmup(cli_cmd, tmp_path, sub):
    """Before: warmup exited 0 saying it compiled into the unwritable directory while numba
    silently wrote its 27 files into the package's own __pycache__ (the install tree). Now
    warmup refuses with one line, before compiling anything, and the other commands cache in a
    temporary directory (gone at exit) and say so: never in the install tree."""
    import subprocess
    import sys

    import trackdyn_odom
    from test_input_validation import assert_one_line_error, read_only_dir, run_cli

    package = Path(trackdyn_odom.__file__).parent
    before = _cache_files_in(package)
    ro = read_only_dir(tmp_path) / sub if sub else read_only_dir(tmp_path)
    res, elapsed = run_cli(cli_cmd, "warmup", timeout_s=300.0, env=_env(ro))
    assert_one_line_error(res, "cannot write the numba cache directory", str(ro),
                          "TRACKDYN_ODOM_CACHE_DIR")
    probe = subprocess.run(
        [sys.executable, "-c", "import numba.core.config as n; "
         "from trackdyn_odom.model import _numba_cache as c; "
         "print(n.CACHE_DIR, c.effective_cache_dir(), c.cache_note(), sep='\\n')"],
        capture_output=True, text=True, env=_env(ro), timeout=300)
    numba_dir, effective, note = probe.stdout.splitlines()
    assert numba_dir == effective and not Path(effective).exists()     # removed at exit
    assert "trackdyn_odom-numba-" in effective and str(ro) in note
    assert _cache_files_in(package) == before


# -- item 5: calibrate on bags that do not move ----------------------------------------------

def _still_bag(path: Path) -> Path:
    from test_input_validation import write_bag

    def zero(*_):
        return 0.0

    return write_bag(path, seconds=30.0, left=zero, right=zero, truth_x=zero, truth_y=zero,
                     orientation=lambda k, s: (0.0, 0.0, 0.0, 1.0), yaw_rate=zero)


def test_calibrate_refuses_bags_that_do_not_move(cli_cmd, tmp_path):
    """Before: a valid standstill-only bag gave exit 0, 'inf % of distance' and a file with
    twist_covariance_diagonal v_x = 1e-08 and twist_error_correlation_s 0.001: near-perfect
    twist claimed by a calibration that saw no motion. Now: one line, exit 2, no file."""
    from test_input_validation import assert_one_line_error, run_cli

    bag = _still_bag(tmp_path / "still")
    out = tmp_path / "still.yaml"
    res, _ = run_cli(cli_cmd, "calibrate", bag, "--output", out, timeout_s=600.0)
    assert_one_line_error(res, "do not move", "0.00 m")
    assert not out.exists()


# -- item 6: the truth delay on a gyro with one spike ----------------------------------------

def test_the_truth_delay_ignores_a_reading_the_node_refuses(tmp_path):
    """Before: one 1e300 gyro reading gave numpy overflow warnings and a fall-back to 0 s,
    'too little turning' (the intact bag: 0.252 s). Now the reading is dropped as the node
    drops it (beyond imu_max_rate_radps) and the estimate is the intact bag's."""
    import warnings

    from trackdyn_odom.tools.fitting.latency import resolve_truth_delay

    intact = resolve_truth_delay(read_bag(RUN2), "auto")[1]
    assert intact["truth_delay_source"] == "gyro" and intact["truth_delay_s"] > 0.1
    spiked = read_bag(rewrite_gyro(RUN2, tmp_path / "spike", _spike))
    assert np.nanmax(np.abs(spiked.gyro.u_mps)) == 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no overflow warning either
        _, delay = resolve_truth_delay(spiked, "auto")
    assert delay["truth_delay_source"] == "gyro", delay
    assert delay["truth_delay_s"] == pytest.approx(intact["truth_delay_s"], abs=0.01)


# -- item 9: the same bag as train and test --------------------------------------------------

RUN1 = MARMOTTE / "marmotte_boreal_run1_part1"


def _renamed_copy(src: Path, dst: Path) -> Path:
    """A copy of a bag under another name, its data file renamed too (metadata.yaml says
    so): the same content, no name in common."""
    import shutil

    dst.mkdir()
    old = f"{src.name}.mcap"
    shutil.copyfile(src / old, dst / f"{dst.name}.mcap")
    meta = (src / "metadata.yaml").read_text().replace(old, f"{dst.name}.mcap")
    (dst / "metadata.yaml").write_text(meta)
    return dst


def _as_test_bag(how: str, tmp_path: Path) -> Path:
    import shutil

    if how == "same":
        return RUN2
    if how == "symlink":
        link = tmp_path / "link_to_run2"
        link.symlink_to(RUN2, target_is_directory=True)
        return link
    if how == "copy":
        return Path(shutil.copytree(RUN2, tmp_path / "copy_of_run2"))
    return _renamed_copy(RUN2, tmp_path / "drive_b")


@pytest.mark.parametrize("how", ["same", "symlink", "copy", "renamed_copy"])
def test_evaluate_refuses_a_test_bag_that_is_a_train_bag(cli_cmd, tmp_path, how):
    """Before: ``evaluate --train A --test A`` (or a link to A, or a copy of it) printed the
    in-sample figures as the held-out comparison, without a word. Now: one line, exit 2, before
    any bag is read (decision: refuse, not warn; see cli.common._check_held_out)."""
    from test_input_validation import assert_one_line_error, run_cli

    test_bag = _as_test_bag(how, tmp_path)
    out = tmp_path / "eval.json"
    res, wall_s = run_cli(cli_cmd, "evaluate", "--train", RUN1, RUN2, "--test", test_bag,
                          "--params", REPO / "config" / "marmotte.yaml", "--output", out,
                          "--jobs", 1, timeout_s=900.0)
    expected = "the same path" if how in ("same", "symlink") else "the same content"
    assert_one_line_error(res, "is the train bag", str(RUN2), expected, "in-sample")
    assert not out.exists()


def test_same_inputs_tells_a_copy_from_another_bag(tmp_path):
    """The content test is the content, not the size or the name: distinct bags, and a file
    of the same size with one byte changed, are not the same input."""
    from trackdyn_odom.tools.io.files import same_inputs

    assert same_inputs([RUN1], [MARMOTTE / "marmotte_boreal_run1_part2"]) == []
    twin = _renamed_copy(RUN2, tmp_path / "twin")
    data = bytearray((twin / "twin.mcap").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (twin / "twin.mcap").write_bytes(bytes(data))
    assert same_inputs([RUN1, RUN2], [twin]) == []
    assert same_inputs([RUN1, RUN2], [RUN2 / "marmotte_boreal_run2_part1.mcap"]) == \
        [(str(RUN2 / "marmotte_boreal_run2_part1.mcap"), str(RUN2), "the same content")]


def test_demo_refuses_a_test_bag_that_is_its_train_bag(cli_cmd, tmp_path):
    """The demo's table is a held-out comparison too: the same rule, before any work."""
    from test_input_validation import assert_one_line_error, run_cli

    link = _as_test_bag("symlink", tmp_path)
    res, _ = run_cli(cli_cmd, "demo", "--train", RUN2, "--test", link, "--output",
                     tmp_path / "demo", timeout_s=900.0)
    assert_one_line_error(res, "is the train bag", "the same path")
    assert not (tmp_path / "demo" / "report.json").exists()


# -- item 10: long runs say how far they are -------------------------------------------------

def _run_with_pty_stderr(cmd: list[str], timeout_s: float = 900.0
                         ) -> tuple[int, list[tuple[float, str]], str, float]:
    """``cmd`` in a real subprocess, its stdout a pipe, its stderr a terminal (a pty): returns
    (exit code, stdout lines with the monotonic time each arrived, everything written to the
    terminal, the time the process ended)."""
    import os
    import pty
    import subprocess
    import threading
    import time

    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    lines: list[tuple[float, str]] = []
    term: list[bytes] = []

    def read_stdout() -> None:
        assert proc.stdout is not None
        for raw in iter(proc.stdout.readline, b""):
            lines.append((time.monotonic(), raw.decode("utf-8", "replace").rstrip("\n")))

    def read_term() -> None:
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:                 # EIO: the terminal's last writer is gone
                return
            if not chunk:
                return
            term.append(chunk)

    readers = [threading.Thread(target=read_stdout, daemon=True),
               threading.Thread(target=read_term, daemon=True)]
    for r in readers:
        r.start()
    try:
        code = proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
    ended = time.monotonic()
    for r in readers:
        r.join(timeout=10.0)
    os.close(master)
    return code, lines, b"".join(term).decode("utf-8", "replace"), ended


def test_calibrate_shows_progress_on_a_terminal_and_flushes_into_a_pipe(cli_cmd, tmp_path):
    """Before: ``calibrate`` printed nothing while it worked (its stdout, a pipe, was
    block-buffered; no progress at all): on 100 or 1000 bags, silence for minutes. Now each
    line arrives when it is printed (the bags' lines long before the end), and a terminal
    sees a status line with the bags read, the fits done and the time left."""
    out = tmp_path / "cal.yaml"
    # the simulator's bags: the same stages as marmotte's, in a third of the time
    code, lines, term, ended = _run_with_pty_stderr(
        [*cli_cmd, "calibrate", str(PEER / "general"), str(PEER / "turn_v1.5_R4"), "--params",
         str(REPO / "config" / "peer_tracked.yaml"), "--output", str(out)])
    assert code == 0, term[-2000:]
    assert out.exists()
    bag_lines = [(t, text) for t, text in lines if "truth delay" in text]
    assert len(bag_lines) == 2, lines
    # the fits take far longer than this after the bags are read, also on a loaded machine
    assert bag_lines[0][0] < ended - 2.0, (bag_lines[0][0] - ended, lines)
    assert lines[-1][1].startswith("wrote ")
    assert "\r" in term                                     # a status line, redrawn
    assert "bags read 2/2" in term, term[-2000:]
    assert "fits on 2 folds" in term and "fits on all train bags" in term, term[-2000:]
    assert "left" in term and "so far" in term, term[-2000:]


def test_evaluate_shows_progress_on_a_terminal(cli_cmd, tmp_path):
    """Before: ``evaluate`` printed its stage lines, nothing in between (minutes of fits
    without a count). Now a terminal also sees the bags read, the fits done, the test bags
    replayed and the time left; the stage lines are still there, each on its own line."""
    code, lines, term, _ = _run_with_pty_stderr(
        [*cli_cmd, "evaluate", "--train", str(PEER / "general"), str(PEER / "turn_v0.5_R2"),
         "--test", str(PEER / "turn_v1.5_R4"), "--params",
         str(REPO / "config" / "peer_tracked.yaml"), "--jobs", "2"])
    assert code == 0, term[-2000:]
    for what in ("train bags read 2/2", "fits on", "test bags replayed 1/1", "left"):
        assert what in term, (what, term[-2000:])
    assert "evaluate: replaying 1 test bag(s)" in term
    assert any("mean" in text for _, text in lines)          # the table, on stdout


def test_the_status_line_counts_and_estimates_the_time_left():
    """The status line's arithmetic, with a clock of our own; nothing is drawn off a
    terminal."""
    import io

    from trackdyn_odom.tools.io.progress import Progress, time_left

    now = [100.0]
    screen = io.StringIO()
    meter = Progress("calibrate", screen, enabled=True, clock=lambda: now[0])
    meter.start("bags read", 4)
    assert meter.status() == "calibrate: bags read 0/4, 0 s so far"
    now[0] += 10.0
    meter.advance()
    assert meter.status() == "calibrate: bags read 1/4, 10 s so far, about 30 s left"
    meter.line("a line of the report")       # the status line rubbed out, then drawn again
    before, _, after = screen.getvalue().rpartition("a line of the report\n")
    shown = "calibrate: bags read 1/4, 10 s so far, about 30 s left"
    assert before.endswith(shown + "\r" + " " * len(shown) + "\r")
    assert after.startswith("\rcalibrate: bags read 1/4")
    now[0] += 3600.0
    meter.start("fits", 2)
    now[0] += 120.0
    meter.advance()
    assert meter.status() == "calibrate: fits 1/2, 1 h 02 min so far, about 2 min 00 s left"
    assert time_left(0, 5, 3.0) is None and time_left(5, 5, 3.0) == 0.0
    silent = io.StringIO()
    quiet = Progress("calibrate", silent)                     # StringIO: not a terminal
    quiet.start("bags read", 3)
    quiet.advance()
    quiet.close()
    assert silent.getvalue() == ""


# -- item 11: labels that say which values ran -----------------------------------------------

PEER = REPO / "test" / "data" / "peer_tracked"


def _legend(png: Path) -> list[str]:
    """The legend labels a figure was saved with (its PNG's Description text)."""
    from PIL import Image

    with Image.open(png) as im:
        return im.info.get("Description", "").split("; ")


def test_evaluate_labels_name_the_values_each_model_ran_with(cli_cmd, tmp_path):
    """Before: the table and the plots named the models only ('kinematic', 'icr'), also when
    the cross-validation had refused their fits and they ran with the start values. Now the
    JSON's ``values``, a header line of the table and every legend say which values each row
    ran with: calibrated, the start kept (fit refused) or uncalibrated."""
    import json

    from test_input_validation import run_cli

    out, plots = tmp_path / "eval.json", tmp_path / "plots"
    res, _ = run_cli(cli_cmd, "evaluate", "--train", PEER / "general", "--test",
                     PEER / "turn_v1.5_R4", "--params", REPO / "config" / "peer_tracked.yaml",
                     "--output", out, "--plots", plots, "--jobs", 2, timeout_s=1500.0)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    rep = json.loads(out.read_text())
    values = rep["values"]
    for m, c in rep["calibration"].items():
        assert values[m] == ("start: fit refused" if c["refused"] else "calibrated"), (m, c)
    assert values["dynamics_uncalibrated"] == values["kinematic_uncalibrated"] == \
        "uncalibrated"
    header = res.stdout.decode().splitlines()[1]
    for m, label in values.items():
        assert f"({label})" in header, (m, label, header)
    legend = _legend(Path(rep["plots"][0]))
    for m, label in values.items():
        assert any(text.startswith(f"{m}, {label} (") for text in legend), (m, legend)


def test_demo_labels_name_the_values_each_model_ran_with(demo_run):
    """Before: the demo's trajectory plot called the kinematic line 'kinematic (calibrated)
    model' while the cross-validation had refused its fit and the node ran it with the start
    values. Now its legends, its table, its topic descriptions and report.json name the values
    each model ran with, as the calibration decided."""
    import json

    res, out = demo_run                  # the quick start's demo, run once for its tests
    assert res.returncode == 0, (res.stdout[-2000:], res.stderr[-2000:])
    rep = json.loads((out / "report.json").read_text())
    header = (out / "calibrated.yaml").read_text()          # the calibration's own report
    for m in ("kinematic", "dynamics"):
        refused = f"{m}: fit refused" in header
        assert rep["values"][m] == ("start: fit refused" if refused else "calibrated"), m
    assert rep["values"]["kinematic_uncalibrated"] == "uncalibrated"
    legend = _legend(out / "plots" / "trajectory.png")
    assert f"kinematic ({rep['values']['kinematic']})" in legend, legend
    assert f"dynamics ({rep['values']['dynamics']})" in legend, legend
    assert sum(text.startswith("kinematic (") for text in legend) == 1, legend   # one claim
    assert rep["topics"] == {"/odom": f"dynamics model, {rep['values']['dynamics']}",
                             "/odom_kinematic": "kinematic baseline, "
                                                f"{rep['values']['kinematic']}"}
    text = res.stdout
    assert f"/odom_kinematic (kinematic baseline, {rep['values']['kinematic']})" in text
    lines = text.splitlines()
    header = lines.index(next(x for x in lines if x.startswith("3/3 "))) + 2
    assert lines[header].split() == ["uncalibrated", *rep["values"]["kinematic"].split(),
                                     *rep["values"]["dynamics"].split()], lines[header - 1:]


def test_a_refused_fit_is_labelled_as_the_start_values(tmp_path):
    """Where the cross-validation refuses a fit (test_evaluate's drives that disagree: three
    drives with speed multipliers 0.5, 1 and 2 around the start), evaluate's and the demo's
    labels say the model ran with the start values, and so do the demo's legends."""
    import dataclasses

    from trackdyn_odom.ros.tools.demo import values_of as demo_values
    from trackdyn_odom.tools.evaluation.evaluate import MODELS, values_of
    from trackdyn_odom.tools.fitting.crossval import calibrate_bags, split_in_time
    from trackdyn_odom.tools.io.paramfile import load
    from trackdyn_odom.tools.metrics.replay import replay, write_plots

    base, _ = load(REPO / "config" / "peer_tracked.yaml")
    pieces = split_in_time(read_bag(PEER / "general"), 3, lead_in_s=0.0)
    datas = [dataclasses.replace(
        p, path=p.path.with_name(f"drive{k}"),
        left=dataclasses.replace(p.left, u_mps=f * p.left.u_mps),
        right=dataclasses.replace(p.right, u_mps=f * p.right.u_mps))
        for k, (p, f) in enumerate(zip(pieces, (2.0, 1.0, 0.5)))]
    names = ["kinematic.left_speed_multiplier", "kinematic.right_speed_multiplier",
             "terrain.lateral_shear_ratio"]
    fitted, choices = calibrate_bags(datas, base, names, objective="rates")
    assert choices["kinematic"].refused, choices["kinematic"].line("kinematic")
    ev = values_of([*MODELS, "kinematic_imu", "kinematic_adaptive"], choices)
    assert ev["kinematic"] == ev["kinematic_imu"] == ev["kinematic_adaptive"] == \
        "start: fit refused"
    assert ev["kinematic_uncalibrated"] == ev["dynamics_uncalibrated"] == "uncalibrated"
    assert ev["dynamics"] == choices["dynamics"].values
    dv = demo_values(choices)
    assert dv["kinematic"] == "start: fit refused"
    test = read_bag(PEER / "turn_v1.5_R4")
    files = write_plots(test, replay(test, fitted), tmp_path / "plots",
                        f"kinematic ({dv['kinematic']})", f"dynamics ({dv['dynamics']})")
    legend = _legend(next(f for f in files if f.name == "trajectory.png"))
    assert "kinematic (start: fit refused)" in legend, legend


def test_replay_plots_name_the_parameter_file(cli_cmd, tmp_path):
    """replay runs the models with the given file's values: its legends and table say so."""
    from test_input_validation import run_cli

    plots = tmp_path / "plots"
    res, _ = run_cli(cli_cmd, "replay", RUN2, "--params", REPO / "config" / "marmotte.yaml",
                     "--plots", plots, "--output", tmp_path / "r.json", timeout_s=600.0)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    legend = _legend(plots / "trajectory.png")
    assert "dynamics (marmotte.yaml)" in legend and "kinematic (marmotte.yaml)" in legend
    assert "parameters: marmotte.yaml" in res.stdout.decode().splitlines()[0]

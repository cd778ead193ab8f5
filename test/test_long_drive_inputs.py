"""The long-drive tooling on bad input: bag folders that hold no bag, no drive named, and
splice gaps out of bounds or of zero."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.evaluation.long_drives import LONG_DRIVES
from trackdyn_odom.tools.io.bagio import NS, BagError, read_bag
from trackdyn_odom.tools.io.splice import splice

REPO = Path(__file__).resolve().parents[1]
WARTHOG = REPO / "test" / "data" / "warthog_drive"
DAY_S = 86400.0                  # the longest gap: the drives spliced are of one day


def _long_drives(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trackdyn_odom.tools.evaluation.long_drives",
                           *args], capture_output=True, text=True, timeout=120)


def _one_line_exit_2(res: subprocess.CompletedProcess, *words: str) -> None:
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith("long_drives: ")
    for w in words:
        assert w in lines[0]
    assert res.stdout == ""                      # no table header before the refusal


@pytest.mark.parametrize("kind", ["empty", "unreadable"])
def test_long_drives_refuses_a_bag_folder_that_holds_no_bag(tmp_path, kind):
    drive = LONG_DRIVES["peer_manoeuvres"]
    for b in drive.train + drive.test:
        folder = tmp_path / b
        folder.mkdir(parents=True)
        if kind == "unreadable":
            (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
            (folder / "x_0.mcap").write_bytes(b"\x00not an mcap file")
    res = _long_drives("--data", str(tmp_path), "--drives", "peer_manoeuvres")
    _one_line_exit_2(res, drive.train[0])


@pytest.mark.parametrize("names", [",", " , ,", ""])
def test_long_drives_refuses_a_drive_list_that_names_none(names):
    _one_line_exit_2(_long_drives("--drives", names), "names no drive", "warthog_0718")


def test_splice_bounds_the_gap_and_keeps_stamps_increasing():
    a = read_bag(WARTHOG / "grass_2024_7_29a_seg01")
    b = read_bag(WARTHOG / "grass_2024_7_29a_seg02")
    for gap in (1e10, DAY_S * 1.001, float("inf"), float("nan")):
        with pytest.raises(BagError, match="gap"):
            splice([a, b], gap_s=gap)
    s = splice([a, b], gap_s=DAY_S)          # the bound itself is a gap
    assert int(s.truth.t_ns[-1]) > int(a.truth.t_ns[-1]) + int(DAY_S * NS)
    # a gap of 0: the next drive's first stamp is the last one so far, and a stream that
    # has a sample there already keeps one
    s = splice([a, a], gap_s=0.0)
    for st in (s.truth.t_ns, s.left.t_ns, s.right.t_ns):
        assert st.dtype == np.int64 and np.all(np.diff(st) > 0)
    # the first bag ends (and so the second starts) at a truth stamp or a speed stamp: one
    # of the streams holds the joint stamp once, the others lose nothing
    n = (s.truth.t_ns.size - 2 * a.truth.t_ns.size, s.left.t_ns.size - 2 * a.left.t_ns.size,
         s.right.t_ns.size - 2 * a.right.t_ns.size)
    assert all(k in (0, -1) for k in n) and -1 in n
    assert s.truth.x_m.size == s.truth.t_ns.size == s.truth.yaw_rad.size

"""Does online adaptation harm on long drives? The long-drive table of doc/adaptation.md.

Each long drive is the bags of one vehicle and day spliced into one 2-7 minute drive
(:func:`..io.splice.splice`). Its fixed sets come from ``calibrate``'s own code
(:func:`..fitting.crossval.calibrate_bags`, cross-validated, default workflow: ``--params``
only) on *other* bags of the same vehicle — another day, another run, another scenario — so
no drive is scored with a calibration that saw it. Each drive is then replayed as ``replay
--adapt --outage <half>`` replays a bag (:func:`..adaptation.adapt.outage_report`, the node's
default adaptation settings): the reference is the truth until half-way, then withheld; the
outage error of the adaptive models is compared with the fixed ones'. Each drive runs twice:
with the truth as the bag has it (after ``--truth-delay auto``, as ``replay`` reads it) and
with the truth made 0.2 s later still (a lagged localiser the node has to live with).

Run: ``python -m trackdyn_odom.tools.evaluation.long_drives [--data DIR] [--drives NAMES]``
(DIR: the folder with ``warthog_drive/``, ``marmotte_boreal/``, ``peer_tracked/``; default the
repository's ``test/data``). It prints one row per drive and lag; about 2 minutes per row on
one core.
"""
from __future__ import annotations

import argparse
import functools
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

from ...model.parameters import NodeSettings, Parameters
from ..adaptation.adapt import AdaptSettings, outage_report
from ..fitting.crossval import calibrate_bags
from ..fitting.latency import resolve_truth_delay, shift_truth
from ..io.bagio import NS, BagData, BagError, read_bag
from ..io.paramfile import load
from ..io.resources import config_path
from ..io.splice import splice

__all__ = ["LONG_DRIVES", "LongDrive", "calibrated", "drive_data", "long_drive_row", "main"]

#: the lags added to the truth [s]: as logged, and 0.2 s later
LAGS_S = (0.0, 0.2)


@dataclass(frozen=True)
class LongDrive:
    """A spliced drive: its start file, the bags it is calibrated on and the bags spliced
    (folders relative to the data directory, in driving order)."""

    config: str
    train: tuple[str, ...]
    test: tuple[str, ...]


_W, _M, _P = "warthog_drive/grass_2024_7_", "marmotte_boreal/marmotte_boreal_", "peer_tracked/"
#: every long drive the shipped bags make, each calibrated on bags it does not contain
LONG_DRIVES: dict[str, LongDrive] = {
    # the Warthog's two days: each calibrated on the other day
    "warthog_0718": LongDrive("warthog.yaml",
                              tuple(_W + s for s in ("29a_seg01", "29a_seg02", "29b_seg01",
                                                     "29b_seg02", "29c_seg01", "29c_seg02")),
                              tuple(_W + s for s in ("18a_seg01", "18b_seg01", "18b_seg02",
                                                     "18b_seg03"))),
    "warthog_0729": LongDrive("warthog.yaml",
                              tuple(_W + s for s in ("18a_seg01", "18b_seg01", "18b_seg02",
                                                     "18b_seg03")),
                              tuple(_W + s for s in ("29a_seg01", "29a_seg02", "29b_seg01",
                                                     "29b_seg02", "29c_seg01", "29c_seg02"))),
    # marmotte's one day: runs 1-2 against run 3
    "marmotte_run12": LongDrive("marmotte.yaml",
                                tuple(_M + s for s in ("run3_part1", "run3_part2",
                                                       "run3_part3")),
                                tuple(_M + s for s in ("run1_part1", "run1_part2",
                                                       "run2_part1"))),
    "marmotte_run3": LongDrive("marmotte.yaml",
                               tuple(_M + s for s in ("run1_part1", "run1_part2",
                                                      "run2_part1")),
                               tuple(_M + s for s in ("run3_part1", "run3_part2",
                                                      "run3_part3"))),
    # the simulator: calibrated on `general`, the four manoeuvres spliced
    "peer_manoeuvres": LongDrive("peer_tracked.yaml", (_P + "general",),
                                 tuple(_P + s for s in ("stop_and_go", "turn_v0.5_R2",
                                                        "pivot", "turn_v1.5_R4"))),
}


@functools.lru_cache(maxsize=None)
def _read(data_dir: Path, name: str) -> BagData:
    """One bag of a drive, read once per process (each is a train bag of one drive and a
    test bag of another)."""
    return read_bag(data_dir / name)


def calibrated(drive: LongDrive, data_dir: Path, cfg: Optional[NodeSettings] = None
               ) -> Parameters:
    """Both models' sets fitted by ``calibrate``'s code on the drive's train bags (each with
    ``--truth-delay auto``, as ``calibrate`` reads it), from ``config/<drive.config>``."""
    cfg = cfg or NodeSettings()
    base, _ = load(config_path(drive.config))
    datas = [resolve_truth_delay(_read(data_dir, b), "auto")[0] for b in drive.train]
    params, _ = calibrate_bags(datas, base, None, cfg.rate_hz, 5.0, cfg)
    return params


def drive_data(drive: LongDrive, data_dir: Path, lag_s: float = 0.0) -> BagData:
    """The spliced drive as ``replay`` reads it (``--truth-delay auto``), its truth then made
    ``lag_s`` later."""
    data = splice([_read(data_dir, b) for b in drive.test])
    data, _ = resolve_truth_delay(data, "auto")
    return shift_truth(data, -lag_s)


def long_drive_row(name: str, data: BagData, params: Parameters, lag_s: float,
                   settings: Optional[AdaptSettings] = None,
                   cfg: Optional[NodeSettings] = None) -> dict[str, Any]:
    """One row: ``replay --adapt --outage <half>`` on the drive, fixed and adaptive outage
    errors [m], their ratio and the updates accepted, per model."""
    cfg = cfg or NodeSettings()
    settings = settings or AdaptSettings.from_node(cfg)
    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    length_s = (int(data.end_ns) - first) / NS
    rep = outage_report(data, params, cfg.rate_hz, settings, 0.5 * length_s)
    m, adapt = rep["models"], rep["adaptation"]
    row: dict[str, Any] = {"drive": name, "length_s": round(length_s, 1), "lag_s": lag_s,
                           "outage_distance_m": rep.get("distance_m")}
    for k in ("dynamics", "kinematic"):
        fixed, adaptive = m[k]["mean_error_m"], m[f"{k}_adaptive"]["mean_error_m"]
        row[k] = {"fixed_m": fixed, "adaptive_m": adaptive,
                  "ratio": adaptive / fixed if fixed > 0 else float("nan"),
                  "accepted": adapt[k]["accepted"], "fits": adapt[k]["accepted"]
                  + adapt[k]["rejected"]}
    return row


def format_row(row: dict[str, Any]) -> str:
    cells = [f"{row['drive']:<16}", f"{row['length_s']:6.0f} s", f"{row['lag_s']:+.1f} s"]
    for k in ("dynamics", "kinematic"):
        r = row[k]
        cells.append(f"{r['fixed_m']:7.3f} {r['adaptive_m']:7.3f} {r['ratio']:5.2f}x "
                     f"{r['accepted']:>2}/{r['fits']:<3}")
    return " | ".join(cells)


HEADER = (f"{'drive':<16} | {'length':>8} | {'lag':>6} | "
          f"{'dynamics: fixed  adapt  ratio  acc/fits':<35} | kinematic: fixed  adapt  ratio  "
          "acc/fits")


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trackdyn_odom.tools.evaluation.long_drives",
                                description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path,
                   default=Path(__file__).resolve().parents[3] / "test" / "data")
    p.add_argument("--drives", default=",".join(LONG_DRIVES),
                   help="comma-separated names of " + ", ".join(LONG_DRIVES))
    args = p.parse_args(argv)
    names = [n.strip() for n in args.drives.split(",") if n.strip()]
    if not names:
        print(f"long_drives: --drives {args.drives!r} names no drive (choose from "
              f"{', '.join(LONG_DRIVES)})", file=sys.stderr)
        return 2
    unknown = [n for n in names if n not in LONG_DRIVES]
    if unknown:
        print(f"long_drives: unknown drive(s) {', '.join(unknown)}", file=sys.stderr)
        return 2
    missing = [b for n in names for b in LONG_DRIVES[n].train + LONG_DRIVES[n].test
               if not (args.data / b).is_dir()]
    if missing:
        print(f"long_drives: {args.data}: no bag {missing[0]}", file=sys.stderr)
        return 2
    try:
        # every bag read (and so checked) before any line of the table
        for b in dict.fromkeys(b for n in names for b in LONG_DRIVES[n].train
                               + LONG_DRIVES[n].test):
            _read(args.data, b)
    except BagError as exc:
        print(f"long_drives: {exc}", file=sys.stderr)
        return 2
    print("outage error (mean position error over the outage, the drive's second half) [m];"
          " ratio = adaptive / fixed; acc/fits = updates accepted / decided", flush=True)
    print(HEADER, flush=True)
    try:
        for name in names:
            drive = LONG_DRIVES[name]
            params = calibrated(drive, args.data)
            for lag in LAGS_S:
                print(format_row(long_drive_row(name, drive_data(drive, args.data, lag), params,
                                                lag)), flush=True)
    except BagError as exc:            # a bag that reads but cannot be replayed or spliced
        print(f"long_drives: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

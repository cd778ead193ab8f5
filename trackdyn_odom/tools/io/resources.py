"""Locate the files the package ships: parameter YAMLs (config/), example data and bags.

Parameter files and the bundled driving bags are installed as ROS data files into
``<prefix>/share/trackdyn_odom/{config,bags}`` (colcon and plain pip alike); in a source
checkout they are in ``config/`` and ``test/data/`` beside the package.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "trackdyn_odom"
_HERE = Path(__file__).resolve().parent
#: the source checkout (or site-packages) that holds the trackdyn_odom package
_CHECKOUT = _HERE.parents[2]
#: files shipped inside the package: tools/simulation/data
_DATA = _HERE.parent / "simulation" / "data"


def _share_dirs() -> list[Path]:
    dirs = [Path(sys.prefix) / "share" / PACKAGE]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share" / PACKAGE)
    # an install prefix that is not sys.prefix (pip --prefix, colcon install/<pkg>)
    for parent in _HERE.parents:
        if parent.name == "lib" or parent.name.startswith("python"):
            continue
        candidate = parent / "share" / PACKAGE
        if candidate.is_dir():
            dirs.append(candidate)
            break
    return dirs


def config_path(name: str = "sand.yaml") -> Path:
    """Path of a bundled parameter file, e.g. ``config_path("sand.yaml")``."""
    candidates = [d / "config" / name for d in _share_dirs()] + \
        [_CHECKOUT / "config" / name]
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"bundled parameter file {name!r} not found (looked in "
                            f"{', '.join(str(c.parent) for c in candidates)})")


def bag_path(name: str) -> Path:
    """Directory of a bundled bag, e.g. ``bag_path("peer_tracked/general")``."""
    candidates = [d / "bags" / name for d in _share_dirs()] + \
        [_CHECKOUT / "test" / "data" / name]
    for c in candidates:
        if (c / "metadata.yaml").is_file():
            return c
    raise FileNotFoundError(f"bundled bag {name!r} not found (looked in "
                            f"{', '.join(str(c) for c in candidates)})")


def data_path(name: str) -> Path:
    """Path of a file shipped inside the package (``trackdyn_odom/tools/simulation/data``)."""
    path = _DATA / name
    if not path.is_file():
        raise FileNotFoundError(f"bundled data file {name!r} not found in {path.parent}")
    return path

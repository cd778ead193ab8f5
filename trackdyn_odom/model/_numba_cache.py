"""Point numba's on-disk kernel cache at a writable per-user directory.

An installed package may sit in a read-only site-packages (or a colcon install space shared by
several users); numba would then recompile the kernels, several seconds, at every start. This
module must be imported before any ``@njit(cache=True)`` decorator runs.
"""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """``$TRACKDYN_ODOM_CACHE_DIR``, else ``$XDG_CACHE_HOME/trackdyn_odom/numba``."""
    explicit = os.environ.get("TRACKDYN_ODOM_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "trackdyn_odom" / "numba"


def configure() -> None:
    """Set numba's cache directory unless the user chose one with NUMBA_CACHE_DIR."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    path = cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # numba falls back to its own locations; worst case it recompiles
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    import numba.core.config as numba_config  # read at numba import: set it live too

    # CACHE_DIR is set by numba's config loader at import, unknown to a type checker
    numba_config.CACHE_DIR = str(path)  # type: ignore[attr-defined]


configure()

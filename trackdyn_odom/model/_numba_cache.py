"""Point numba's on-disk kernel cache at a writable per-user directory.

An installed package may sit in a read-only site-packages (or a colcon install space shared by
several users); numba would then recompile the kernels, several seconds, at every start. This
module must be imported before any ``@njit(cache=True)`` decorator runs.
"""
from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path
from typing import Callable, Iterator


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



#: a kernel load that takes longer than this is a compile (a warm load takes ~0.1-0.3 s)
COMPILE_NOTICE_S = 1.0
#: what a first start costs here (README, "First start"), said when it compiles
COLD_START_TEXT = ("compiling the model kernels into the numba cache {dir} (empty or stale): "
                   "12-40 s on a first start, once; `trackdyn-odom warmup` (colcon: `ros2 run "
                   "trackdyn_odom warmup`) builds the cache ahead, as the user that runs the node")


@contextlib.contextmanager
def compile_notice(say: Callable[[str], None]) -> Iterator[list[float]]:
    """Around a kernel load: ``say`` one line once it has taken :data:`COMPILE_NOTICE_S`
    (numba is compiling, not loading); yields a list that holds the compile time [s] after
    the block when it did (empty when the load was warm)."""
    t0 = time.monotonic()
    timer = threading.Timer(COMPILE_NOTICE_S,
                            lambda: say(COLD_START_TEXT.format(dir=cache_dir())))
    timer.daemon = True
    timer.start()
    compiled: list[float] = []
    try:
        yield compiled
    finally:
        timer.cancel()
        if time.monotonic() - t0 >= COMPILE_NOTICE_S:
            compiled.append(time.monotonic() - t0)


configure()

"""Point numba's on-disk kernel cache at a writable per-user directory.

An installed package may sit in a read-only site-packages (or a colcon install space shared by
several users); numba would then recompile the kernels, several seconds, at every start. This
module must be imported before any ``@njit(cache=True)`` decorator runs.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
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


#: why the chosen cache directory cannot be used ('' when it can), and where numba caches
#: instead: a private temporary directory, removed at exit (never numba's own fall-back, the
#: package's ``__pycache__`` in the install tree, which it would fill without a word)
PROBLEM: list[str] = []
_effective: list[Path] = []


def _writable(path: Path) -> str:
    """'' when ``path`` is (or can be made) a directory this process can write, else why."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()      # the probe numba itself makes
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def effective_cache_dir() -> Path:
    """Where the kernels are really cached: :func:`cache_dir` (or ``NUMBA_CACHE_DIR``), or,
    when that cannot be written (:data:`PROBLEM`), a temporary directory that goes at exit."""
    return _effective[0] if _effective else cache_dir()


def cache_note() -> str:
    """Where the cache is, for a message: the directory, and why not the chosen one."""
    if PROBLEM:
        return f"{effective_cache_dir()}, temporary: {PROBLEM[0]}"
    return str(effective_cache_dir())


def configure() -> None:
    """Set numba's cache directory (``NUMBA_CACHE_DIR`` if the user set it, else
    :func:`cache_dir`); one that cannot be written is replaced by a temporary directory and
    :data:`PROBLEM` says why (the callers say it: warmup refuses, the node warns)."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    path = Path(chosen) if chosen else cache_dir()
    why = _writable(path)
    if why:
        import atexit
        import shutil

        tmp = Path(tempfile.mkdtemp(prefix="trackdyn_odom-numba-"))
        atexit.register(shutil.rmtree, tmp, True)
        PROBLEM[:] = [f"cannot write the numba cache directory {path} ({why}); kernels "
                      "compile at every start (set TRACKDYN_ODOM_CACHE_DIR to a writable "
                      "directory)"]
        path = tmp
    _effective[:] = [path]
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    import numba.core.config as numba_config  # read at numba import: set it live too

    # CACHE_DIR is set by numba's config loader at import, unknown to a type checker
    numba_config.CACHE_DIR = str(path)  # type: ignore[attr-defined]


#: said once per process when a cache file cannot be read (then the kernel is recompiled)
UNREADABLE_TEXT = ("numba cache entry {file}.nbi/.nbc is unreadable ({why}; truncated or "
                   "corrupt, as a power loss or a full disk leaves it): removed, recompiling "
                   "that kernel into {dir}")
_said_unreadable: list[str] = []


def _say_unreadable(text: str) -> None:
    if not _said_unreadable:           # one line per process, however many files are bad
        _said_unreadable.append(text)
        print(f"trackdyn_odom: {text}", file=sys.stderr, flush=True)


def guard_cache_loads() -> None:
    """Make numba treat a cache entry it cannot load as missing: a truncated or corrupt index
    (.nbi) or data (.nbc) file made every ``cache=True`` kernel raise ``UnpicklingError`` (or
    EOFError, ...) at its first call, so the node, ``warmup`` and ``replay`` exited 1. The
    entry's index is removed (numba then writes a fresh one with the recompiled kernel), one
    line says so. Idempotent; a numba without the hook it wraps is left as it is."""
    try:
        from numba.core import caching
    except ImportError:                # pragma: no cover - numba is a dependency
        return
    original = getattr(caching.Cache, "_load_overload", None)
    if original is None or getattr(original, "_trackdyn_guarded", False):
        return

    def _load_overload(self, sig, target_context):
        try:
            return original(self, sig, target_context)
        except Exception as exc:       # any unreadable entry: recompile instead
            cache_file = getattr(self, "_cache_file", None)
            index = getattr(cache_file, "_index_path", None)
            if index is not None:
                with contextlib.suppress(OSError):
                    os.unlink(index)
            _say_unreadable(UNREADABLE_TEXT.format(
                file=Path(index).stem if index else "?", why=type(exc).__name__,
                dir=effective_cache_dir()))
            return None

    _load_overload._trackdyn_guarded = True  # type: ignore[attr-defined]
    caching.Cache._load_overload = _load_overload  # type: ignore[method-assign]


#: a kernel load still running after this long is said to be compiling (a warm load takes
#: ~0.1-0.3 s, 1.2 s was seen on a loaded CI machine; a compile 12-40 s)
COMPILE_NOTICE_S = 4.0
#: what a first start costs here (doc/node.md, "First start"), said when it compiles
COLD_START_TEXT = ("compiling the model kernels into the numba cache {dir} (empty or stale): "
                   "12-40 s on a first start, once; `trackdyn-odom warmup` (colcon: `ros2 run "
                   "trackdyn_odom warmup`) builds the cache ahead, as the user that runs the node")


def _cache_files() -> dict[str, tuple[int, int]]:
    """{path: (mtime_ns, size)} of numba's index and data files in the effective cache."""
    found: dict[str, tuple[int, int]] = {}
    root = effective_cache_dir()
    with contextlib.suppress(OSError):
        for path in root.rglob("*.nb[ic]"):
            with contextlib.suppress(OSError):
                st = path.stat()
                found[str(path)] = (st.st_mtime_ns, st.st_size)
    return found


@contextlib.contextmanager
def compile_notice(say: Callable[[str], None]) -> Iterator[list[float]]:
    """Around a kernel load: ``say`` one line when it is compiling: at once when the cache holds
    no kernel at all, else once the load has taken :data:`COMPILE_NOTICE_S`. Yields a list that
    holds the load time [s] after the block when numba compiled, which is judged by what it
    wrote into the cache (a new or rewritten entry), not by the time a load took on a busy
    machine; it stays empty when every kernel was loaded."""
    def notice() -> None:
        said.append(True)
        say(COLD_START_TEXT.format(dir=cache_note()))

    said: list[bool] = []
    before = _cache_files()
    t0 = time.monotonic()
    if not before:
        notice()
    timer = threading.Timer(COMPILE_NOTICE_S, lambda: None if said else notice())
    timer.daemon = True
    timer.start()
    compiled: list[float] = []
    try:
        yield compiled
    finally:
        timer.cancel()
        # a temporary cache (PROBLEM) starts empty and is written on every start
        if _cache_files() != before:
            compiled.append(time.monotonic() - t0)


configure()
guard_cache_loads()

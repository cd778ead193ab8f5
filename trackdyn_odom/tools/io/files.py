"""Output files written whole or not at all, and JSON without NaN tokens.

Every file and bag the tools write goes to a temporary name beside its target (same directory,
so the final rename is atomic on POSIX) and is renamed over the target only once it is complete.
A failure (full disk, file-size limit, no permission, an exception, Ctrl-C) leaves the previous
file untouched and removes the partial one, so a rerun works.

An output path that is not a regular file is never renamed over (:func:`output_target`): a
symlink is followed (the file it points to is written, the link stays), a character device
(``/dev/null``, a terminal) or a FIFO is written through, a directory, block device or socket
is refused. :func:`input_clash` tells whether an output would overwrite one of the command's
inputs (the CLI refuses those before any work); :func:`same_inputs` whether two lists of inputs
share one (the same path through symlinks or hard links, or a copy with the same content).
"""
from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import shutil
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional, Sequence

__all__ = ["write_text_atomic", "atomic_file", "atomic_bag_dir", "new_bag_dir", "commit_bag_dir",
           "discard_bag_dir", "replace_dir", "check_output_dir", "check_output_file",
           "output_target", "input_clash", "same_inputs", "finite_json", "json_text"]


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same directory and an
    atomic rename, so a failure (full disk, no permission) leaves the previous file untouched.
    Raises OSError."""
    with atomic_file(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)


def output_target(path: str | Path) -> tuple[Path, bool]:
    """Where writing ``path`` goes: (target, stream). A new or regular file (through any
    symlinks: the link is kept, the file it names is written) gives its real path and False,
    to be written atomically beside it; a character device or a FIFO gives ``path`` itself
    and True, to be written through (renaming over ``/dev/null`` would replace the device).
    Raises OSError for a directory, a block device or a socket."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode                 # follows symlinks
    except FileNotFoundError:
        return Path(os.path.realpath(path)), False   # new (a dangling link: its target)
    if stat.S_ISREG(mode):
        return Path(os.path.realpath(path)), False
    if stat.S_ISCHR(mode) or stat.S_ISFIFO(mode):
        return path, True
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, "it is a directory", str(path))
    raise OSError(errno.EINVAL, "not a regular file, character device or FIFO (a block device "
                  "or socket is never written to)", str(path))


def check_output_file(path: str | Path) -> Path:
    """An output file checked before the work starts: a special file it may be written
    through (:func:`output_target`), else its directory exists and is writable. Raises
    OSError with a strerror."""
    target, stream = output_target(path)
    if not stream:
        check_output_dir(target.parent)
    return target


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so tools that infer the format from it
    still work) that is renamed to ``path`` when the block ends without an exception and
    removed otherwise. Raises OSError (e.g. the directory is missing or read-only).

    ``path`` is resolved by :func:`output_target`: through a symlink the file it names is
    replaced; a character device or FIFO is yielded itself and written through (not atomic:
    nothing to rename), a FIFO only while it has a reader."""
    target, stream = output_target(path)
    if stream:
        with _stream(target):
            yield target
        return
    path = target
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}",
                                dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        os.chmod(tmp, 0o666 & ~_umask())      # mkstemp makes 0600; a new file gets 0666 - umask
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


@contextmanager
def _stream(path: Path) -> Iterator[None]:
    """Hold a special file open for writing while the caller writes it. A FIFO without a
    reader is refused at once (a blocking open would wait forever); holding it open keeps
    the reader from seeing an end of file before the caller's own open."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise OSError(errno.ENXIO, "a FIFO that nobody reads", str(path)) from None
        raise
    try:
        yield
    finally:
        os.close(fd)


@contextmanager
def atomic_bag_dir(path: str | Path) -> Iterator[Path]:
    """A bag directory path to create (:func:`new_bag_dir`), moved to ``path`` when the block
    ends without an exception (:func:`commit_bag_dir`) and removed otherwise."""
    holder, inner = new_bag_dir(path)
    try:
        yield inner
    except BaseException:
        discard_bag_dir(holder)
        raise
    commit_bag_dir(holder, inner, Path(path))


def new_bag_dir(path: str | Path) -> tuple[Path, Path]:
    """(holder, inner): a hidden temporary directory beside ``path`` and the bag directory to
    create in it, ``<dir>/.<name>.XXXX.tmp/<name>`` (rosbag2 names its storage file after the
    directory, so the inner name is the final one). ``path`` must not exist (rosbag2 writes
    new bags only); missing parent directories are created. Raises FileExistsError or
    OSError."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise FileExistsError(17, "exists already (rosbag2 writes a new directory)", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    return holder, holder / path.name


def commit_bag_dir(holder: Path, inner: Path, path: Path) -> None:
    """Move the finished bag ``inner`` to ``path`` and remove its holder."""
    try:
        if path.exists():
            raise FileExistsError(17, "appeared while the bag was written", str(path))
        os.rename(inner, path)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def discard_bag_dir(holder: Path) -> None:
    """Remove an unfinished bag and its holder."""
    shutil.rmtree(holder, ignore_errors=True)


def replace_dir(new: Path, target: Path) -> None:
    """Put the finished directory ``new`` (beside ``target``) in place of ``target``: the old
    one is renamed away first and removed only after ``new`` is in place. A symlink at
    ``target`` is refused (renaming it away would replace the link, not what it names)."""
    if target.is_symlink():
        raise OSError(errno.EEXIST, "it is a symlink (not replaced)", str(target))
    old: Optional[Path] = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                    dir=target.parent))
        os.rename(target, old / target.name)
    try:
        os.rename(new, target)
    except BaseException:
        if old is not None:
            os.rename(old / target.name, target)
            shutil.rmtree(old, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def check_output_dir(path: str | Path, may_create: bool = False) -> Path:
    """The directory an output will be written to, checked before any work is done: it exists
    and is writable, or (``may_create``) the nearest existing directory above it is, so the
    writer can make it later (nothing is created here: a command that fails leaves no empty
    directories). Raises OSError with a strerror."""
    path = Path(path)
    probe_dir = path
    if may_create:
        while not probe_dir.exists() and probe_dir != probe_dir.parent:
            probe_dir = probe_dir.parent
    if not probe_dir.exists():
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(path))
    if not probe_dir.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "not a directory", str(probe_dir))
    # os.access is not enough under root or on read-only mounts: try it
    fd, probe = tempfile.mkstemp(prefix=".trackdyn-probe.", dir=probe_dir)
    os.close(fd)
    os.unlink(probe)
    return path


def input_clash(output: str | Path, inputs: Iterable[str | Path],
                replaces: bool = False) -> Optional[str]:
    """Why writing ``output`` would overwrite one of ``inputs``, or None: it is an input
    (through symlinks too) or lies inside an input directory (``BAG/BAG.mcap``,
    ``BAG/metadata.yaml``); with ``replaces`` (an output directory replaced as a whole) also
    an input inside it."""
    out = Path(os.path.realpath(output))
    for given in inputs:
        inp = Path(os.path.realpath(given))
        if out == inp:
            return f"it is the input {given}"
        if inp in out.parents:
            return f"it is inside the input {given}"
        if replaces and out in inp.parents:
            return f"it holds the input {given}"
    return None


#: a bag directory's file that names its data files (a renamed copy's differs): not content
_BAG_INDEX = "metadata.yaml"


def _data_files(path: Path) -> list[Path]:
    """The files that hold an input's data: the file itself, or a directory's regular files
    except a bag's ``metadata.yaml`` (sorted by name)."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        return []
    try:
        return sorted(p for p in path.iterdir() if p.is_file() and p.name != _BAG_INDEX)
    except OSError:
        return []


def _sha256(path: Path) -> Optional[str]:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def same_inputs(first: Sequence[str | Path], second: Sequence[str | Path]
                ) -> list[tuple[str, str, str]]:
    """The inputs of ``second`` that are also inputs of ``first``: (one of ``second``, the one
    of ``first``, how: 'the same path' (through symlinks or hard links) or 'the same content'
    (a copy: every data file byte for byte that of the other, whatever the names; a bag
    directory's ``metadata.yaml`` is left out, it names the files)). A bag rewritten to another
    storage format is not found. Missing or unreadable inputs are left to the reader. Cost:
    the sizes of every file; contents are read only where the sizes of two inputs match."""
    def sizes(path: Path) -> Optional[tuple[int, ...]]:
        files = _data_files(path)
        try:
            return tuple(sorted(p.stat().st_size for p in files)) if files else None
        except OSError:
            return None

    digests: dict[Path, Optional[tuple[str, ...]]] = {}

    def content(path: Path) -> Optional[tuple[str, ...]]:
        if path not in digests:
            parts = [_sha256(p) for p in _data_files(path)]
            digests[path] = None if any(d is None for d in parts) else \
                tuple(sorted(d for d in parts if d is not None))
        return digests[path]

    left = [(str(a), Path(a)) for a in first]
    left_sizes = {name: sizes(p) for name, p in left}
    found: list[tuple[str, str, str]] = []
    for b in second:
        pb = Path(b)
        if not pb.exists():
            continue
        sb = sizes(pb)
        for name, pa in left:
            try:
                if pa.exists() and os.path.samefile(pa, pb):
                    found.append((str(b), name, "the same path"))
                    break
            except OSError:
                continue
            if sb is not None and left_sizes[name] == sb and content(pb) is not None \
                    and content(pb) == content(pa):
                found.append((str(b), name, "the same content"))
                break
    return found


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def finite_json(obj: Any, where: str = "") -> tuple[Any, dict[str, str]]:
    """``obj`` with every non-finite float replaced by None, and ``{path: reason}`` of the
    replacements (JSON has no NaN or Infinity; ``json.dumps`` would write invalid tokens)."""
    reasons: dict[str, str] = {}

    def walk(o: Any, at: str) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            reasons[at or "."] = f"not a finite number ({o!r})"
            return None
        if isinstance(o, dict):
            return {k: walk(v, f"{at}.{k}" if at else str(k)) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [walk(v, f"{at}[{i}]") for i, v in enumerate(o)]
        if hasattr(o, "item") and callable(o.item):      # numpy scalars
            return walk(o.item(), at)
        return o

    return walk(obj, where), reasons


def json_text(obj: Any, indent: Optional[int] = 2) -> str:
    """Valid JSON of ``obj``: non-finite floats become null and, for a top-level dict, are
    listed with their reason under ``null_reasons`` (merged with one the caller set)."""
    clean, reasons = finite_json(obj)
    if reasons and isinstance(clean, dict):
        clean["null_reasons"] = {**(clean.get("null_reasons") or {}), **reasons}
    return json.dumps(clean, indent=indent, allow_nan=False)

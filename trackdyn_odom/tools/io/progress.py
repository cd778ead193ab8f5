"""Progress of long work (``calibrate`` and ``evaluate`` on many bags) on a terminal.

A command that reads 100 bags and runs dozens of fits must not sit silent for minutes. Where
stderr is a terminal, :class:`Progress` keeps one status line up to date in place: the stage,
how many of its items are done (bags read, fits done), the time spent and an estimate of the
time left (the stage's mean time per item so far, times the items left; said only once an item
is done). Elsewhere (a pipe, a log file, CI) it writes nothing: there the command's own lines
carry the news, and each is flushed when printed (the CLI makes stdout line-buffered), so a log
grows while the command runs instead of all at its end.

The status line is cleared before any other line is written through :meth:`Progress.line`,
and at :meth:`Progress.close`, so it never mixes with the command's output on the terminal.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Callable, Iterable, Iterator, Optional, TextIO, TypeVar

__all__ = ["Progress", "time_left"]

T = TypeVar("T")

#: least time between two redraws of the status line [s] (a fast stage must not flood a
#: slow terminal)
REDRAW_S = 0.2


def time_left(done: int, total: int, elapsed_s: float) -> Optional[float]:
    """Estimated seconds left for ``total`` items after ``done`` of them took ``elapsed_s``
    [s], or None before the first is done."""
    if done <= 0 or total <= done:
        return None if done <= 0 else 0.0
    return elapsed_s / done * (total - done)


def _duration(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60.0:
        return f"{seconds:.0f} s"
    if seconds < 3600.0:
        return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"


def _columns(stream: TextIO) -> int:
    """The width of the terminal ``stream`` writes to (80 if it cannot be told)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns or 80
    except (AttributeError, OSError, ValueError):
        return 80


class Progress:
    """A status line on ``stream`` (default stderr) while it is a terminal; silent otherwise.

    ``prog``: the command's name, the line's prefix. ``enabled``: force it on or off (default:
    whether ``stream`` is a terminal). ``clock``: seconds, monotonic (tests may pass their own).
    """

    def __init__(self, prog: str, stream: Optional[TextIO] = None,
                 enabled: Optional[bool] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.prog = prog
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            try:
                enabled = bool(self.stream.isatty())
            except (AttributeError, ValueError):      # a closed or odd stream
                enabled = False
        self.enabled = enabled
        self._clock = clock
        self._t0 = clock()
        self._what = ""
        self._total = 0
        self._done = 0
        self._stage_t0 = self._t0
        self._drawn = 0            # characters of the status line on screen
        self._last_draw = -1.0e9

    # -- stages ---------------------------------------------------------------------------

    def start(self, what: str, total: int) -> None:
        """A new stage of ``total`` items (e.g. 'reading bags', 100)."""
        self._what, self._total, self._done = what, max(0, int(total)), 0
        self._stage_t0 = self._clock()
        self._draw(force=True)

    def advance(self, n: int = 1) -> None:
        """``n`` more items of the stage done."""
        self._done = min(self._total, self._done + n) if self._total else self._done + n
        self._draw(force=self._done >= self._total)

    def grow(self, n: int) -> None:
        """The stage turned out to have ``n`` more items (e.g. the final fits of the models
        the cross-validation kept)."""
        self._total += max(0, int(n))
        self._draw()

    def count(self, items: Iterable[T]) -> Iterator[T]:
        """``items`` passed through, one :meth:`advance` as each arrives (a pool's ``map``
        yields each result when it is done)."""
        for item in items:
            yield item
            self.advance()

    def line(self, text: str, stream: Optional[TextIO] = None) -> None:
        """A line of the command's own on ``stream`` (default: the status line's), written
        where the status line was (cleared first, drawn again below it), flushed."""
        self._clear()
        print(text, file=stream if stream is not None else self.stream, flush=True)
        self._draw(force=True)

    def close(self) -> None:
        """Clear the status line (the work is over)."""
        self._clear()
        self._what = ""

    # -- drawing --------------------------------------------------------------------------

    def status(self) -> str:
        """The status line's text (also off a terminal, for tests and logs)."""
        now = self._clock()
        parts = [f"{self.prog}: {self._what}"]
        if self._total:
            parts[0] += f" {self._done}/{self._total}"
        parts.append(f"{_duration(now - self._t0)} so far")
        left = time_left(self._done, self._total, now - self._stage_t0)
        if left is not None and self._done < self._total:
            parts.append(f"about {_duration(left)} left")
        return ", ".join(parts)

    def _draw(self, force: bool = False) -> None:
        if not self.enabled or not self._what:
            return
        now = self._clock()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        # wider than the terminal it would wrap, and '\r' would no longer rub it out
        width = _columns(self.stream) - 1
        text = self.status()[:max(20, width)]
        pad = max(0, self._drawn - len(text))
        try:
            self.stream.write("\r" + text + " " * pad)
            self.stream.flush()
        except (OSError, ValueError):                # the terminal went away: stop drawing
            self.enabled = False
            return
        self._drawn = len(text)

    def _clear(self) -> None:
        if self.enabled and self._drawn:
            try:
                self.stream.write("\r" + " " * self._drawn + "\r")
                self.stream.flush()
            except (OSError, ValueError):
                self.enabled = False
        self._drawn = 0

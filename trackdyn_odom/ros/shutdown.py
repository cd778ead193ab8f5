"""SIGINT/SIGTERM as a stop request: the node finishes its cycle and shuts down in order.

rclpy's own handlers shut the context down from inside the signal, while a timer callback may
be publishing (``RCLError: publisher's context is invalid``, exit status 1) or raise
KeyboardInterrupt inside a callback (``[FATAL] Exception in 'timers' callback`` from the
EventsExecutor, or a traceback from inside numba's compiler at start-up). Here a signal only
sets a flag that the spin loop reads; the node then leaves the executor, destroys itself and
shuts rclpy down, and the process exits with status 0. A second signal, should that shutdown
hang, ends the process the default way.

Standard library only: installed before rclpy and numba are imported.
"""
from __future__ import annotations

import signal
from types import FrameType
from typing import Optional

__all__ = ["StopRequest"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """The process-wide stop flag, set by SIGINT or SIGTERM once :meth:`install` ran."""

    _installed: Optional["StopRequest"] = None

    def __init__(self) -> None:
        self.signum: Optional[int] = None

    @classmethod
    def install(cls) -> "StopRequest":
        """Install the handlers (once per process; later calls return the same flag)."""
        if cls._installed is None:
            cls._installed = cls()
            for sig in _SIGNALS:
                signal.signal(sig, cls._installed._handle)
        return cls._installed

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum: int, frame: Optional[FrameType]) -> None:
        self.signum = signum
        for sig in _SIGNALS:                 # a second signal: the default action
            signal.signal(sig, signal.SIG_DFL)

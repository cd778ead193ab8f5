"""The adaptation's checks of a pose reference, for the terrain library's automatic choice.

``terrain_select: auto`` scores each terrain's motion over windows against a pose reference
(:meth:`~trackdyn_odom.model.terrain_auto.AutoTerrain.observe_reference`). A reference the
adaptation would refuse gives it no evidence either: :class:`ReferenceCheck` keeps the
adaptation's window of sprocket samples and reference poses (:class:`.adapt.WindowBuffer`: the
same refusal of non-finite poses, teleports and new frames) and, every ``adapt_period_s``, runs
the adaptation's own checks on it (:func:`.adapt.reference_lag_s`, :func:`.adapt.reference_fault`:
a lag beyond the ``max_lag_s`` it measures and removes, a path longer than any calibration
explains). Its verdict (a fault, or the median lag of the recent windows, which the choice
removes from the reference's times) is handed to the choice. The node and the offline replay
run this same class; the node runs :func:`judge` (a model run over the window, 0.1-0.2 s)
in a worker process, as the adaptation its fits, so that the stepping timer never waits.
"""
from __future__ import annotations

from collections import deque
from typing import Optional

import numpy as np

from ...model.parameters import NodeSettings, Parameters
from ...model.stepping import NS
from ..io.bagio import BagData
from .adapt import AdaptSettings, WindowBuffer, reference_fault, reference_lag_s

__all__ = ["ReferenceCheck", "judge"]


class ReferenceCheck:
    """A pose reference judged as the adaptation judges it, once a period."""

    def __init__(self, cfg: NodeSettings) -> None:
        self.settings = AdaptSettings.from_node(cfg)
        self.rate_hz = cfg.rate_hz
        self.buffer = WindowBuffer(self.settings.window_s, self.settings.max_speed_mps, "pose")
        self.lags_s: deque = deque(maxlen=max(1, self.settings.lag_history))
        #: why the reference cannot be used now (None: usable)
        self.fault: Optional[str] = (f"not checked yet (the checks need "
                                     f"{self.settings.min_window_s:g} s of reference)")
        self.checks = 0
        self._next_ns: Optional[int] = None

    @property
    def lag_s(self) -> float:
        """The reference's lag to remove [s]: the median of the recent windows' estimates."""
        return float(np.median(self.lags_s)) if self.lags_s else 0.0

    def add_sample(self, t_ns: int, side: int, u_mps: float) -> None:
        self.buffer.add_sample(t_ns, side, u_mps)

    def add_reference(self, t_ns: int, x_m: float, y_m: float, yaw_rad: float) -> bool:
        """A reference pose; False where the window refuses it (non-finite, a teleport)."""
        return self.buffer.add_reference(t_ns, x_m, y_m, yaw_rad)

    def take_window(self, now_ns: int) -> Optional[BagData]:
        """The window to judge now: when a period has passed and it holds enough reference;
        else None (the last verdict stands)."""
        if self._next_ns is None:
            self._next_ns = int(now_ns) + int(self.settings.period_s * NS)
            return None
        if now_ns < self._next_ns:
            return None
        self._next_ns = int(now_ns) + int(self.settings.period_s * NS)
        if self.buffer.reference_span_s() < self.settings.min_window_s:
            return None               # too little reference: the last verdict stands
        return self.buffer.bagdata()

    def apply(self, verdict: tuple[Optional[str], Optional[float]]) -> None:
        """A judgement of :func:`judge`: (fault or None, the window's lag or None)."""
        fault, lag = verdict
        if fault is None and lag is not None:
            self.lags_s.append(lag)
        self.fault = fault
        self.checks += 1

    def check(self, now_ns: int, params: Parameters) -> bool:
        """Judge the window now if it is due (``params``: the active terrain's, whose yaw
        rate the lag is measured against), synchronously; True when it was judged
        (:attr:`fault` and :attr:`lag_s` are then new). The node runs :func:`judge` in a
        worker process instead (it runs a model over the window)."""
        window = self.take_window(now_ns)
        if window is None:
            return False
        self.apply(judge(window, params, self.rate_hz, self.settings))
        return True


def judge(window: BagData, params: Parameters, rate_hz: float, settings: AdaptSettings
          ) -> tuple[Optional[str], Optional[float]]:
    """The adaptation's checks of one window's reference: (why it cannot be used or None,
    the window's lag estimate [s] or None). A module-level function: the node runs it in a
    worker process."""
    lag = reference_lag_s(window, params, rate_hz, settings.max_lag_s)
    fault, _ = reference_fault(window, params, rate_hz, settings, lag)
    return fault, lag

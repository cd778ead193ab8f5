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
run this same class.
"""
from __future__ import annotations

from collections import deque
from typing import Optional

import numpy as np

from ...model.parameters import NodeSettings, Parameters
from ...model.stepping import NS
from .adapt import AdaptSettings, WindowBuffer, reference_fault, reference_lag_s

__all__ = ["ReferenceCheck"]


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

    def check(self, now_ns: int, params: Parameters) -> bool:
        """Run the checks when a period has passed and the window holds enough reference
        (``params``: the active terrain's, whose yaw rate the lag is measured against);
        True when they ran (:attr:`fault` and :attr:`lag_s` are then new)."""
        if self._next_ns is None:
            self._next_ns = int(now_ns) + int(self.settings.period_s * NS)
            return False
        if now_ns < self._next_ns:
            return False
        self._next_ns = int(now_ns) + int(self.settings.period_s * NS)
        if self.buffer.reference_span_s() < self.settings.min_window_s:
            return False               # too little reference: the last verdict stands
        window = self.buffer.bagdata()
        if window is None:
            return False
        lag = reference_lag_s(window, params, self.rate_hz, self.settings.max_lag_s)
        fault, _ = reference_fault(window, params, self.rate_hz, self.settings, lag)
        if fault is None and lag is not None:
            self.lags_s.append(lag)
        self.fault = fault
        self.checks += 1
        return True

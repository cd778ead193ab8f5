"""The node's online calibration: reference input, worker process, switch-in, service.

With ``adapt: true`` the node subscribes to ``reference_topic`` (nav_msgs/Odometry from a
GNSS/INS driver or a lidar localiser; pose in any fixed frame) and keeps the window of
:class:`trackdyn_odom.tools.adaptation.adapt.Adapter`. Fits run in one worker *process* (spawned, so
that it shares no DDS threads with the node, and the numba kernels never hold the node's
GIL): the stepping timer only hands over a window and, when a result is back, switches
accepted sets in at the next step boundary. A reference older than ``reference_timeout_s``
freezes the adaptation (no new fits; the values in use stay; a WARN on /diagnostics), and
so does a reference the worker finds unusable (lagging more than ``max_lag_s`` of
:class:`~trackdyn_odom.tools.adaptation.adapt.AdaptSettings`, or a path longer than any
calibration explains: other units), until a window is usable again. A reference that jumps
and stays is taken as a new frame after
:data:`~trackdyn_odom.tools.adaptation.adapt.NEW_FRAME_REFERENCES` consistent poses (logged).
With ``adapt_reference: gyro`` the window's reference is the gyro alone (good readings,
bias-corrected, from the gyro input): adaptation goes on through a GNSS outage and freezes
while the gyro is stale or bad; ``both`` needs both. ``~/save_parameters`` (std_srvs/Trigger)
writes the current set as a complete parameter file to
``adapt_output_path``, which the node loads as it is.
"""
from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, Callable, Optional

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from std_srvs.srv import Trigger

from .params import ros_parameters
from ..model.parameters import NodeSettings, ParameterError, Parameters
from ..model.stepping import NS, FixedRateStepper
from ..tools.adaptation.adapt import (NEW_FRAME_REFERENCES, AdaptSettings, Adapter,
                                        refit_models)
from ..tools.io.bagio import quaternion_yaw
from ..tools.io.paramfile import write_parameter_file

__all__ = ["OnlineAdaptation", "reference_yaw"]


def worker_process() -> ProcessPoolExecutor:
    """One spawned worker process for the node's model runs over a window (the adaptation's
    fits, the terrain choice's reference checks): spawned, it shares no DDS threads with the
    node, and those runs never hold the node's GIL."""
    return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))


def reference_yaw(q) -> float:
    """The reference's yaw, by the bag reader's rule (normalised; a zero quaternion gives
    NaN, which the window rejects)."""
    return float(quaternion_yaw(np.array([[q.x, q.y, q.z, q.w]], dtype=float))[0][0])


class OnlineAdaptation:
    """Reference subscription, adaptation window, worker and ``~/save_parameters``."""

    def __init__(self, node: Node, params: Parameters, cfg: NodeSettings,
                 stepper: FixedRateStepper, now_ns: Callable[[], int]) -> None:
        self._node = node
        self._cfg = cfg
        self._stepper = stepper
        self._now_ns = now_ns
        self.adapter = Adapter(params, cfg.rate_hz, AdaptSettings.from_node(cfg))
        self._last_ref_ns: Optional[int] = None
        self._last_gyro_ns: Optional[int] = None
        self._future: Optional[Future] = None
        self._pool: Optional[ProcessPoolExecutor] = None
        self.frozen = True
        self.frozen_reason = "no reference received yet"
        self._next_relax_ns = 0
        self._frame_changes = 0
        self._uses_pose = cfg.adapt_reference in ("pose", "both")
        self._uses_gyro = cfg.adapt_reference in ("gyro", "both")
        if self._uses_pose:
            node.create_subscription(Odometry, cfg.reference_topic, self._on_reference, 10,
                                     qos_overriding_options=QoSOverridingOptions
                                     .with_default_policies())
        node.create_service(Trigger, "~/save_parameters", self._on_save)

    # -- inputs ------------------------------------------------------------------------------
    def on_sample(self, t_ns: int, side: int, u_mps: float) -> None:
        self.adapter.buffer.add_sample(t_ns, side, u_mps)

    def on_gyro(self, t_ns: int, w_radps: float) -> None:
        """A good, bias-corrected gyro reading (``adapt_reference`` gyro or both)."""
        if self._uses_gyro:
            self.adapter.buffer.add_gyro(t_ns, w_radps)
            self._last_gyro_ns = t_ns

    def _on_reference(self, msg: Odometry) -> None:
        t_ns = self._now_ns()      # the samples' clock: a reference's own stamps may differ
        p = msg.pose.pose
        buffer = self.adapter.buffer
        if buffer.add_reference(t_ns, p.position.x, p.position.y, reference_yaw(p.orientation)):
            self._last_ref_ns = t_ns
        if buffer.frame_changes != self._frame_changes and buffer.last_frame_change:
            self._frame_changes = buffer.frame_changes
            self._node.get_logger().warning(
                f"reference jumped {buffer.last_frame_change[1]:.0f} m and stayed there for "
                f"{NEW_FRAME_REFERENCES} consistent poses: taken as a new reference frame "
                "(the window's older reference dropped; the odometry is not moved)")

    # -- stepping timer ----------------------------------------------------------------------
    def step(self, now_ns: int) -> None:
        """Called by the stepping timer after each advance: switch in finished fits, start a
        due one. Never waits for a fit."""
        if self._future is not None and self._future.done():
            future, self._future = self._future, None
            try:
                outcomes = future.result()
            except Exception as exc:          # a failed worker: keep the values, say so once
                self._node.get_logger().warning(f"adaptation fit failed: {exc}")
                outcomes = {}
            self.adapter.apply(outcomes, now_ns)
            for model, res in outcomes.items():
                for out in (res.confirmation, res):
                    if out is not None and out.accepted:
                        target = self._stepper.dynamics if model == "dynamics" \
                            else self._stepper.kinematic
                        target.set_parameters(out.params)
        if now_ns >= self._next_relax_ns:
            # without a reference the sets in use relax towards the calibration, once a
            # period (Adapter.relax, as the offline twin)
            self._next_relax_ns = now_ns + int(self.adapter.settings.period_s * NS)
            for model, relaxed in self.adapter.relax(now_ns).items():
                target = self._stepper.dynamics if model == "dynamics" \
                    else self._stepper.kinematic
                target.set_parameters(relaxed)
        timeout_ns = int(self._cfg.reference_timeout_s * NS)
        gyro_timeout_ns = int(self._cfg.imu_timeout_s * NS)
        # a stale reference, or a stale (or bad: refused readings are not fed) gyro, freezes
        reasons = []
        if self._uses_pose:
            if self._last_ref_ns is None:
                reasons.append(f"no reference accepted yet on {self._cfg.reference_topic}")
            elif now_ns - self._last_ref_ns > timeout_ns:
                reasons.append(f"no fresh reference for {(now_ns - self._last_ref_ns) / NS:.1f}"
                               f" s (reference_timeout_s {self._cfg.reference_timeout_s:g})")
        if self._uses_gyro:
            if self._last_gyro_ns is None:
                reasons.append("no good gyro reading yet")
            elif now_ns - self._last_gyro_ns > gyro_timeout_ns:
                reasons.append(f"no good gyro reading for "
                               f"{(now_ns - self._last_gyro_ns) / NS:.1f} s")
        self.frozen = bool(reasons)
        self.frozen_reason = "; ".join(reasons)
        if self.frozen or self._future is not None or not self.adapter.due(now_ns):
            return
        window = self.adapter.take_window(now_ns)
        if window is None:
            return
        if self._pool is None:
            self._pool = worker_process()
        self._future = self._pool.submit(refit_models, window, dict(self.adapter.params),
                                         self._cfg.rate_hz, self.adapter.settings,
                                         dict(self.adapter.anchor), dict(self.adapter.pending),
                                         list(self.adapter.lags_s))

    # -- diagnostics, service, shutdown ------------------------------------------------------
    def warnings(self, now_ns: int) -> list[str]:
        """The diagnostics' WARN lines: a frozen adaptation (the user asked for it and it
        does not run): no fresh reference, or a reference the last period could not use (a
        lag beyond what it measures, a path in other units: the worker's verdict)."""
        out = [f"adaptation frozen: {self.frozen_reason}"] if self.frozen else []
        if self.adapter.fault is not None:
            out.append(self.adapter.fault)
        return out

    def diagnostics(self, now_ns: int) -> dict[str, str]:
        fault = self.adapter.fault
        state = f"frozen ({self.frozen_reason})" if self.frozen else \
            f"frozen ({fault.removeprefix('adaptation frozen: ')})" if fault else "adapting"
        out = {"adapt_state": state, "adapt_reference": self._cfg.adapt_reference}
        for model in self.adapter.params:
            last = self.adapter.last[model]
            since = self.adapter.last_accept_ns[model]
            out[f"adapt_{model}_accepted"] = str(self.adapter.accepted[model])
            out[f"adapt_{model}_rejected"] = str(self.adapter.rejected[model])
            out[f"adapt_{model}_since_accept_s"] = "never" if since is None \
                else f"{(now_ns - since) / NS:.1f}"
            if last is not None:
                out[f"adapt_{model}_window_cost"] = f"{last.cost_before:.4g}"
                out[f"adapt_{model}_last"] = last.reason
            for name, value in self.adapter.params[model].to_flat().items():
                if name in (last.values if last is not None else {}):
                    out[name] = f"{value:.6g}"
        if self.adapter.relax_weight is not None:
            out["adapt_relaxing"] = (f"towards the calibrated sets, "
                                     f"{self.adapter.relax_weight:.2f} of the update left")
        buffer = self.adapter.buffer
        out["reference_rejected"] = str(buffer.rejected_reference)
        if self._cfg.adapt_reference == "pose":
            beyond = self.adapter.lag_beyond_s
            out["reference_lag_s"] = f"{self.adapter.lag_s:.3f}" if beyond is None else \
                (f"{beyond:.3f} (beyond the {self.adapter.settings.max_lag_s:g} s the "
                 "adaptation removes: frozen)")
        out["reference_frame_changes"] = str(buffer.frame_changes)
        if buffer.last_frame_change is not None:
            t, jump = buffer.last_frame_change
            out["reference_last_frame_change"] = (f"{jump:.0f} m jump, "
                                                  f"{(now_ns - t) / NS:.1f} s ago")
        return out

    def _on_save(self, request: Trigger.Request, response: Trigger.Response):
        path = self._cfg.adapt_output_path
        header = (f"Adapted online by the trackdyn_odom node "
                  f"{self._node.get_fully_qualified_name()}: {self.adapter.accepted} accepted "
                  f"fits, {self.adapter.rejected} rejected.")
        extras: dict[str, Any] = {k: v for k, v in self._cfg.as_dict().items() if v is not None}
        extras.update(ros_parameters(self._node))     # use_sim_time and qos_overrides too
        try:
            write_parameter_file(path, self.adapter.merged(), header, extras)
        except OSError as exc:
            response.success = False
            response.message = f"cannot write {path}: {exc.strerror}"
            return response
        except ParameterError as exc:      # a set the loader would refuse: not written
            response.success = False
            response.message = str(exc)
            return response
        response.success = True
        response.message = f"wrote {path}"
        self._node.get_logger().info(response.message)
        return response

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

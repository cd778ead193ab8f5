"""The live node adapting to a position reference: accepted sets, the service, freezing."""
from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from roshelpers import SimHarness
from trackdyn_odom.model.stepping import NS
from trackdyn_odom.model.models import DynamicsModel
from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.io.paramfile import load

REPO = Path(__file__).resolve().parents[1]


class Drive:
    """Inputs at 50 Hz, /clock at 100 Hz and a 10 Hz reference made by a 'true' terrain."""

    def __init__(self, h: SimHarness, truth_params) -> None:
        self.h = h
        self.truth = DynamicsModel(truth_params)
        self.ref = h.tester.create_publisher(Odometry, "reference/odom", 10)
        h.wait_for(lambda: self.ref.get_subscription_count() > 0, what="reference discovery")
        self.t_s = 0.0
        self.reference = True
        self.offset_m = (0.0, 0.0)          # added to the reference's position (a datum change)
        self.scale = 1.0                    # times the reference's position (other units)
        self.lag_s = 0.0                    # the reference publishes the pose this much later
        self._poses: list[tuple[float, float, float]] = []

    def run(self, seconds: float) -> None:
        h = self.h
        for _ in range(int(round(seconds * 100))):
            k = int(round(self.t_s * 100))
            ul, ur = 1.5 + 0.8 * math.sin(0.35 * self.t_s), 1.5 - 0.8 * math.sin(0.35 * self.t_s)
            self.truth.advance(ul, ur)
            self.t_s = (k + 1) / 100
            h.set_clock(int(round(self.t_s * 1e9)))
            if k % 2 == 0:
                h.send(ul, ur)
            self._poses.append(self.truth.pose)
            lagged = int(round(self.lag_s * 100))
            if self.reference and k % 10 == 0 and len(self._poses) > lagged:
                x, y, th = self._poses[-1 - lagged]
                msg = Odometry()
                msg.pose.pose.position.x = self.scale * x + self.offset_m[0]
                msg.pose.pose.position.y = self.scale * y + self.offset_m[1]
                msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = (
                    math.sin(th / 2), math.cos(th / 2))
                self.ref.publish(msg)
                for _ in range(3):
                    h.executor.spin_once(timeout_sec=0.0)


def test_node_adapts_saves_a_loadable_file_and_freezes_without_reference(context, sand,
                                                                          tmp_path, cli_cmd):
    truth = sand.replace({"terrain.lateral_shear_ratio": 0.4, "terrain.shear_modulus_m": 0.03})
    out = tmp_path / "adapted.yaml"
    h = SimHarness(context, {"adapt": True, "adapt_window_s": 30.0, "adapt_period_s": 5.0,
                             "adapt_output_path": str(out)}, name="adapt_tester")
    try:
        drive = Drive(h, truth)
        adapter = h.node._adapt.adapter
        deadline = time.monotonic() + 240.0          # the worker process starts once
        while adapter.accepted["dynamics"] < 2 and time.monotonic() < deadline:
            drive.run(5.0)
        assert adapter.accepted["dynamics"] >= 2, adapter.last
        kappa = adapter.params["dynamics"].terrain.lateral_shear_ratio
        assert abs(kappa - 0.4) < abs(1.0 - 0.4) / 2        # moved towards the truth
        assert h.node.stepper.dynamics.params.terrain.lateral_shear_ratio == kappa
        # the published pose stays continuous across the switches (the reference never moves it)
        poses = np.array([(m.pose.pose.position.x, m.pose.pose.position.y)
                          for m in h.got.odom[-2000:]])
        assert np.hypot(*np.diff(poses, axis=0).T).max() < 0.1
        # diagnostics report the adaptation
        drive.run(1.5)
        h.settle()
        # (1 Hz on the steady clock: the next status may still show an earlier count)
        values = h.diagnostics_when(lambda d: int(d.get("adapt_dynamics_accepted", 0)) >= 1)
        assert values["adapt_state"] == "adapting"
        assert "terrain.lateral_shear_ratio" in values
        # reference lost: the adaptation freezes, the values stay
        drive.reference = False
        drive.run(3.0)
        deadline = time.monotonic() + 60.0           # a fit already handed over may land
        while h.node._adapt._future is not None and time.monotonic() < deadline:
            drive.run(0.5)
        counts = (dict(adapter.accepted), dict(adapter.rejected))
        drive.run(15.0)
        assert h.node._adapt.frozen
        assert (dict(adapter.accepted), dict(adapter.rejected)) == counts
        # no new fit, and the set in use relaxes towards the calibrated one (window 30 s)
        left = adapter.referenced["dynamics"].terrain.lateral_shear_ratio
        cal = adapter.anchor["dynamics"].terrain.lateral_shear_ratio
        w = adapter.relax_weight
        # at least 3 + 15 s without reference; the relaxation is applied once a period (5 s),
        # so the weight in use is that of an age of at least 18 - 5 s
        assert w is not None and math.exp(-40.0 / 30.0) < w <= math.exp(-13.0 / 30.0), w
        kappa = adapter.params["dynamics"].terrain.lateral_shear_ratio
        assert left != cal and kappa == pytest.approx(cal + w * (left - cal))
        assert h.node.stepper.dynamics.params.terrain.lateral_shear_ratio == kappa
        values = h.diagnostics_when(lambda d: "adapt_relaxing" in d)
        assert "of the update left" in values["adapt_relaxing"]
        # ~/save_parameters writes the current set as a complete parameter file
        client = h.tester.create_client(Trigger, "/trackdyn_odom/save_parameters")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        h.spin_until(future.done, timeout_s=10.0, what="save_parameters")
        assert future.result().success, future.result().message
        saved, extras = load(out, extra_keys=NODE_KEYS)
        assert extras["adapt"] is True
        assert saved.terrain.lateral_shear_ratio == pytest.approx(kappa, rel=1e-5)
    finally:
        h.close()
    # the node starts from the saved file as it is
    proc = subprocess.Popen([*cli_cmd, "node", "--ros-args", "--params-file", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(8.0)
        assert proc.poll() is None, proc.communicate()
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "Traceback" not in err, err


def _status(drive: Drive, cond, timeout_s: float = 20.0):
    """The newest diagnostic status (level, message) once ``cond(level, message)`` holds, the
    drive going on meanwhile (diagnostics run on the steady clock; a stopped /clock would be
    a WARN of its own)."""
    h = drive.h
    deadline = time.monotonic() + timeout_s
    while True:
        if h.got.diagnostics:
            st = h.got.diagnostics[-1].status[0]
            if cond(st.level, st.message):
                return st.level, st.message
        if time.monotonic() > deadline:
            last = h.got.diagnostics[-1].status[0] if h.got.diagnostics else None
            raise TimeoutError(f"last status: {last}")
        drive.run(0.1)


def test_a_reference_that_jumps_and_stays_becomes_a_new_frame(context, sand):
    """After a +5 km jump the old rule refused every reference for
    5000 m / 30 m/s = 167 s (the adaptation frozen, at level OK). Now the new place is taken
    as a new frame after NEW_FRAME_REFERENCES consistent poses, and said so in the log; the
    adaptation resumes there; a frozen adaptation is a WARN with its reason."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Log

    from trackdyn_odom.tools.adaptation.adapt import NEW_FRAME_REFERENCES

    # a 10 s window and a 1 s period: the first fit is due once the new frame holds 10 s
    h = SimHarness(context, {"adapt": True, "adapt_window_s": 10.0, "adapt_period_s": 1.0},
                   name="jump_tester")
    logs: list[str] = []
    h.tester.create_subscription(Log, "/rosout", lambda m: logs.append(m.msg), 100)
    try:
        drive = Drive(h, sand)
        drive.reference = False
        drive.run(1.0)
        level, message = _status(drive, lambda lv, m: "adaptation frozen" in m)
        assert level == DiagnosticStatus.WARN and "no reference accepted yet" in message
        drive.reference = True
        drive.run(2.0)
        adapt = h.node._adapt
        assert not adapt.frozen
        # the jump comes after 2 s of reference, short of the 10 s a fit needs: no fit is in
        # flight (waiting for the diagnostics here would let the drive run on, into a fit)
        buffer = adapt.adapter.buffer
        rejected = buffer.rejected_reference
        drive.offset_m = (5000.0, 0.0)
        drive.run(0.1 * (NEW_FRAME_REFERENCES - 1))      # one pose short of the new frame
        assert buffer.rejected_reference == rejected + NEW_FRAME_REFERENCES - 1
        assert buffer.frame_changes == 0 and adapt._future is None
        drive.run(2.0)
        assert buffer.frame_changes == 1 and not adapt.frozen
        refs = np.array([r[1] for r in buffer._ref])
        assert refs.min() > 4000.0                     # the window holds the new frame only
        assert buffer.reference_span_s() > 1.5
        assert buffer.rejected_reference == rejected + NEW_FRAME_REFERENCES - 1
        h.spin_until(lambda: any("new reference frame" in m for m in logs), timeout_s=10.0,
                     what="the new frame's log line")
        line = next(m for m in logs if "new reference frame" in m)
        assert "jumped 5000 m" in line
        values = h.diagnostics_when(lambda d: d.get("reference_frame_changes") == "1")
        assert "5000 m jump" in values["reference_last_frame_change"]
        assert values["adapt_state"] == "adapting"
        # referenced in the new frame, the status is OK again
        _status(drive, lambda lv, m: lv == DiagnosticStatus.OK and "frozen" not in m)
        # the adaptation resumes in the new frame: a fit is handed over once it holds 10 s
        # (take_window schedules the next fit a period after the hand-over)
        frame_ns = buffer.last_frame_change[0]
        drive.run(9.0)
        assert adapt.adapter.next_fit_ns > frame_ns + NS, (adapt.adapter.next_fit_ns, frame_ns)
        # a lost reference freezes the adaptation, and that is a WARN with its reason
        drive.reference = False
        drive.run(1.5)
        level, message = _status(drive, lambda lv, m: "adaptation frozen" in m)
        assert level == DiagnosticStatus.WARN and "no fresh reference" in message
    finally:
        h.close()


@pytest.mark.parametrize("fault", ["lag 2 s", "scale x2"])
def test_an_unusable_reference_freezes_the_node_adaptation_with_a_warn(context, sand, fault):
    """A reference 2 s late was reported as ``reference_lag_s 0.000`` and fitted; one in
    other units (x2) was fitted too. The worker now finds both unusable: a WARN naming the lag
    or the ratio, ``reference_lag_s`` the lag found, and no update accepted."""
    from diagnostic_msgs.msg import DiagnosticStatus

    h = SimHarness(context, {"adapt": True, "adapt_window_s": 20.0, "adapt_period_s": 2.0},
                   name="refcheck_tester")
    word = "lags the wheel speeds by 2.0 s" if fault == "lag 2 s" else "ratio "
    try:
        drive = Drive(h, sand)
        if fault == "lag 2 s":
            drive.lag_s = 2.0
        else:
            drive.scale = 2.0
        adapt = h.node._adapt
        deadline = time.monotonic() + 240.0          # the worker process starts once
        while adapt.adapter.fault is None and time.monotonic() < deadline:
            drive.run(2.0)
        assert adapt.adapter.fault is not None and word in adapt.adapter.fault
        level, message = _status(drive, lambda lv, m: word in m)
        assert level == DiagnosticStatus.WARN and "adaptation frozen" in message
        values = h.diagnostics_when(lambda d: d.get("adapt_state", "").startswith("frozen"))
        if fault == "lag 2 s":
            lag = values["reference_lag_s"]
            assert float(lag.split()[0]) == pytest.approx(2.0, abs=0.05) and "beyond" in lag
        else:
            assert float(values["reference_lag_s"]) < 1.0
        drive.run(10.0)
        assert adapt.adapter.accepted == {"dynamics": 0, "kinematic": 0}
        assert adapt.adapter.rejected == {"dynamics": 0, "kinematic": 0}
        assert adapt.adapter.pending == {"dynamics": None, "kinematic": None}
    finally:
        h.close()

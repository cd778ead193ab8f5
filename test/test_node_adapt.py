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
from trackdyn_odom.model.models import DynamicsModel
from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.paramfile import load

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
            if self.reference and k % 10 == 0:
                x, y, th = self.truth.pose
                msg = Odometry()
                msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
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
        kappa = adapter.params["dynamics"].terrain.lateral_shear_ratio
        drive.run(15.0)
        assert h.node._adapt.frozen
        assert (dict(adapter.accepted), dict(adapter.rejected)) == counts
        assert adapter.params["dynamics"].terrain.lateral_shear_ratio == kappa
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

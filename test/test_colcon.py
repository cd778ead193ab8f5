"""The `ros2 run trackdyn_odom node` contract: colcon builds the package, and the installed
lib/trackdyn_odom/node starts with a params file and publishes odometry."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy

from roshelpers import new_context
from test_node import Listener

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def install_space(colcon_install):
    return colcon_install


def test_colcon_install_layout(install_space):
    pkg = install_space / "trackdyn_odom"
    node = pkg / "lib" / "trackdyn_odom" / "node"
    assert node.is_file() and os.access(node, os.X_OK)
    warmup = pkg / "lib" / "trackdyn_odom" / "warmup"       # ros2 run trackdyn_odom warmup
    assert warmup.is_file() and os.access(warmup, os.X_OK)
    assert (pkg / "share" / "trackdyn_odom" / "package.xml").is_file()
    assert (pkg / "share" / "trackdyn_odom" / "config" / "sand.yaml").is_file()
    assert (pkg / "share" / "trackdyn_odom" / "config" / "node_example.yaml").is_file()
    launch = pkg / "share" / "trackdyn_odom" / "launch" / "trackdyn_odom.launch.py"
    compile(launch.read_text(), str(launch), "exec")
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" /
            "trackdyn_odom").is_file()


def test_installed_node_runs_with_params_file(install_space):
    """In a namespace, with the installed ``/**``-keyed file (as on a robot)."""
    ctx = new_context(int(os.environ["ROS_DOMAIN_ID"]))
    node = install_space / "trackdyn_odom" / "lib" / "trackdyn_odom" / "node"
    params = install_space / "trackdyn_odom" / "share" / "trackdyn_odom" / "config" / "sand.yaml"
    cmd = (f"source '{install_space}/setup.bash' && exec '{node}' --ros-args "
           f"--params-file '{params}' -r __ns:=/ugv7")
    proc = subprocess.Popen(["bash", "-c", cmd], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PATH=f"{Path(sys.executable).parent}:"
                                                      f"{os.environ.get('PATH', '')}"))
    listener = Listener(ctx, "colcon_listener", namespace="/ugv7")
    try:
        deadline = time.monotonic() + 180       # a new install path compiles the kernels anew
        while listener.left.get_subscription_count() == 0:
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "installed node did not start"
            listener.executor.spin_once(timeout_sec=0.1)
        listener.run(3.0, speeds=(1.5, 1.8))
        assert len(listener.odom) > 100 and len(listener.kin) > 100
        assert listener.odom[-1].twist.twist.linear.x > 1.0
    finally:
        listener.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    # a new install path compiles anew: the node says so once, and when it is done
    assert err.count("compiling the model kernels") == 1, err
    assert "model kernels compiled in" in err, err

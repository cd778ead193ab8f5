"""The card's two commands with the real Jazzy launch stack: ``ros2 run
trackdyn_odom node --ros-args ...`` and ``ros2 launch trackdyn_odom trackdyn_odom.launch.py
...`` on this package's colcon install, and a ``launch.LaunchService`` whose parent launch
description includes the installed file the way a robot's bringup does (PushROSNamespace,
SetParameter(use_sim_time), SetParametersFromFile of a shared bringup file).

The launch stack is built from ``../shared/ros2_launch`` once per session (conftest.py,
test/rosbuild.py); where that folder is absent these tests skip with one line. A separate
rclpy node (this process) checks what the node got: its fully qualified name, its parameters
through its own services, its remapped inputs and its odometry.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import sysconfig
import textwrap
import time
from pathlib import Path
from typing import Any, Optional

import pytest
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from rosbuild import build_env, in_env
from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.io.paramfile import load

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "resource" / "launch" / "trackdyn_odom.launch.py"
#: the example vehicle file, as installed (share/trackdyn_odom/config)
SAND_MASS_KG = 13000.0


def test_launch_file_is_valid_python_and_installed_by_setup_py():
    compile(LAUNCH.read_text(), str(LAUNCH), "exec")
    assert "resource/launch/trackdyn_odom.launch.py" in (REPO / "setup.py").read_text()


def test_node_example_has_the_node_settings_beside_table_1():
    example, settings = load(REPO / "config" / "node_example.yaml", extra_keys=NODE_KEYS)
    assert example == load(REPO / "config" / "sand.yaml")[0]
    assert {"odom_frame", "base_frame", "publish_tf", "input", "input_unit", "adapt",
            "reference_topic"} <= set(settings)


def start(installs: list[Optional[Path]], command: str, tmp: Path) -> subprocess.Popen:
    """``command`` in the environment of ``installs`` (setup.bash of each, in order), in a
    session of its own (stopped as a group), its temporary files in ``tmp`` (launch_ros
    writes its ``launch_params_*`` files to the temporary directory and never removes them)."""
    return subprocess.Popen(in_env(installs, "exec " + command), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env=dict(build_env(), TMPDIR=str(tmp)), start_new_session=True)


def stop(proc: subprocess.Popen) -> str:
    """SIGINT to the process group (as Ctrl-C in a terminal: ``ros2 run`` leaves it to its
    child to stop), then the process's output; kills after 60 s."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.communicate(timeout=60)[0]
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()[0] + "\n(killed after 60 s)"


class Probe:
    """The separate rclpy node that checks a launched node from outside."""

    def __init__(self, context, namespace: str, left: str, right: str) -> None:
        self.node = Node("launch_probe", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.odom: list[Odometry] = []
        self.node.create_subscription(Odometry, f"{namespace.rstrip('/')}/odom",
                                      self.odom.append, 100)
        self.left = self.node.create_publisher(Float64, left, 10)
        self.right = self.node.create_publisher(Float64, right, 10)
        self.clock = self.node.create_publisher(Clock, "/clock", 10)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()

    def wait_subscribed(self, proc: subprocess.Popen, timeout_s: float = 480.0) -> None:
        """Until the node subscribes to both remapped inputs (a new install path compiles
        the model kernels first)."""
        deadline = time.monotonic() + timeout_s
        while self.left.get_subscription_count() == 0 or self.right.get_subscription_count() == 0:
            assert proc.poll() is None, f"the node exited {proc.returncode}:\n" + stop(proc)
            assert time.monotonic() < deadline, "the node did not subscribe to the remapped " \
                                                "inputs:\n" + stop(proc)
            self.executor.spin_once(timeout_sec=0.05)

    def wait_named(self, fqn: str, timeout_s: float = 60.0) -> None:
        """Until the graph names the node ``fqn`` (its participant's node list may come
        after its subscriptions)."""
        deadline = time.monotonic() + timeout_s
        while fqn not in self.names():
            assert time.monotonic() < deadline, f"no node {fqn} in the graph: {self.names()}"
            self.executor.spin_once(timeout_sec=0.05)

    def names(self) -> set[str]:
        return {f"{ns.rstrip('/')}/{name}"
                for name, ns in self.node.get_node_names_and_namespaces()}

    def parameters(self, fqn: str, names: list[str]) -> dict[str, Any]:
        client = self.node.create_client(GetParameters, f"{fqn}/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0), f"no {fqn}/get_parameters"
        future = client.call_async(GetParameters.Request(names=names))
        self.executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), "get_parameters did not answer"
        self.node.destroy_client(client)
        return {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}

    def drive(self, sim_time: bool, timeout_s: float = 60.0) -> int:
        """Publish 1.5 m/s on both inputs (rad/s: the example's input_unit) until odometry
        moves, on /clock at 0.02 s steps when ``sim_time``; returns the last clock [ns]
        (0 on the system clock)."""
        t_ns, deadline = 0, time.monotonic() + timeout_s
        while not (self.odom and self.odom[-1].twist.twist.linear.x > 1.0):
            assert time.monotonic() < deadline, f"no odometry that moves ({len(self.odom)})"
            if sim_time:
                t_ns += 20_000_000
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
                self.clock.publish(msg)
            self.left.publish(Float64(data=1.5 / 0.183))
            self.right.publish(Float64(data=1.5 / 0.183))
            self.executor.spin_once(timeout_sec=0.01)
        return t_ns


def stamp_ns(msg: Odometry) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def check_node(context, proc: subprocess.Popen, fqn: str, sim_time: bool,
               left: str, right: str, expect: Optional[dict[str, Any]] = None) -> str:
    """The node ``fqn`` found, its parameters as expected, moving odometry on ``<ns>/odom``
    stamped on the clock it should use, and a clean exit on SIGINT; returns its output."""
    probe: Optional[Probe] = None
    try:
        probe = Probe(context, fqn.rsplit("/", 1)[0] or "/", left, right)
        probe.wait_subscribed(proc)
        probe.wait_named(fqn)
        want = {"use_sim_time": sim_time, "vehicle.mass_kg": SAND_MASS_KG, **(expect or {})}
        assert probe.parameters(fqn, list(want)) == want
        t_ns = probe.drive(sim_time)
        last = stamp_ns(probe.odom[-1])
        if sim_time:
            assert 0 < last <= t_ns, (last, t_ns)              # stamped on /clock
        else:
            assert abs(last - time.time_ns()) < 30 * 10**9      # stamped on the system clock
    finally:
        if probe is not None:
            probe.close()
        out = stop(proc)
    assert proc.returncode == 0 and "Traceback" not in out, out
    return out


def share(install: Path, *parts: str) -> Path:
    return install / "trackdyn_odom" / "share" / "trackdyn_odom" / Path(*parts)


def test_ros2_run(context, launch_stack, colcon_install, tmp_path):
    """The card's first command: ``ros2 run trackdyn_odom node --ros-args ...``."""
    params = share(colcon_install, "config", "node_example.yaml")
    proc = start([launch_stack, colcon_install],
                 f"ros2 run trackdyn_odom node --ros-args -r __ns:=/ugv2 "
                 f"--params-file '{params}' -p use_sim_time:=true "
                 "-r left_sprocket_speed:=/ugv2/drive/left "
                 "-r right_sprocket_speed:=/ugv2/drive/right", tmp_path)
    check_node(context, proc, "/ugv2/trackdyn_odom", True, "/ugv2/drive/left",
               "/ugv2/drive/right")


@pytest.mark.parametrize("sim_time", [True, False])
def test_ros2_launch(context, launch_stack, colcon_install, tmp_path, sim_time):
    """The card's second command: ``ros2 launch trackdyn_odom trackdyn_odom.launch.py
    namespace:=... params_file:=... use_sim_time:=...`` with remapped inputs, a
    ``/**/trackdyn_odom``-keyed file of the user's and a node name of their own."""
    params = tmp_path / "ugv3.yaml"
    text = share(colcon_install, "config", "node_example.yaml").read_text()
    assert text.count("/**:") == 1
    params.write_text(text.replace("/**:", "/**/odometry:").replace(
        "odom_frame: odom", "odom_frame: ugv3_odom"))
    proc = start([launch_stack, colcon_install],
                 "ros2 launch trackdyn_odom trackdyn_odom.launch.py namespace:=ugv3 "
                 f"node_name:=odometry params_file:='{params}' "
                 f"use_sim_time:={'true' if sim_time else 'false'} "
                 "left_speed_topic:=/drive/left right_speed_topic:=/drive/right", tmp_path)
    check_node(context, proc, "/ugv3/odometry", sim_time, "/drive/left", "/drive/right",
               {"odom_frame": "ugv3_odom"})


#: a robot's bringup: the package's launch file included in a group with a namespace, sim
#: time for every node and one shared params file for the whole group
PARENT = textwrap.dedent("""
    import sys
    from launch import LaunchDescription, LaunchService
    from launch.actions import GroupAction, IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource
    from launch_ros.actions import PushROSNamespace, SetParameter, SetParametersFromFile
    from launch_ros.substitutions import FindPackageShare
    from launch.substitutions import PathJoinSubstitution

    bringup, *arguments = sys.argv[1:]
    included = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(PathJoinSubstitution(
            [FindPackageShare("trackdyn_odom"), "launch", "trackdyn_odom.launch.py"])),
        launch_arguments=[tuple(a.split(":=", 1)) for a in arguments])
    group = GroupAction([PushROSNamespace("ugv1"), SetParameter(name="use_sim_time", value=True)]
                        + ([SetParametersFromFile(bringup)] if bringup != "-" else [])
                        + [included])
    service = LaunchService()
    service.include_launch_description(LaunchDescription([group]))
    sys.exit(service.run())
""")

#: a shared bringup file with sections for other nodes only (nav2's, as on a robot)
BRINGUP = """\
amcl:
  ros__parameters:
    base_frame_id: base_link
    max_particles: 2000
controller_server:
  ros__parameters:
    controller_frequency: 20.0
"""


@pytest.mark.parametrize("with_bringup", [True, False], ids=["bringup_file", "sim_time_only"])
def test_included_from_a_parent_launch_file(context, launch_stack, colcon_install, tmp_path,
                                            with_bringup):
    """Included with PushROSNamespace, SetParameter(use_sim_time=True) and no use_sim_time
    argument, with or without SetParametersFromFile of a bringup file for other nodes: the
    node runs in /ugv1 on /clock and skips the bringup file with one INFO line (it
    used to run on the system clock, and exited 2 with the bringup file)."""
    bringup = tmp_path / "bringup.yaml"
    bringup.write_text(BRINGUP)
    script = tmp_path / "parent_launch.py"
    script.write_text(PARENT)
    proc = start([launch_stack, colcon_install],
                 f"'{sys.executable}' '{script}' '{bringup if with_bringup else '-'}' "
                 "left_speed_topic:=/ugv1/left_track/speed "
                 "right_speed_topic:=/ugv1/right_track/speed", tmp_path)
    out = check_node(context, proc, "/ugv1/trackdyn_odom", True, "/ugv1/left_track/speed",
                     "/ugv1/right_track/speed")
    skipped = [line for line in out.splitlines() if str(bringup) in line]
    if with_bringup:
        assert len(skipped) == 1 and "[INFO]" in skipped[0], out
        assert "no entry for the node /ugv1/trackdyn_odom" in skipped[0], skipped
    else:
        assert not skipped, out


def test_a_pip_install_can_be_launched(context, launch_stack, tmp_path):
    """``pip install`` puts launchers into <prefix>/lib/trackdyn_odom (resource/wheel/): with
    the prefix on AMENT_PREFIX_PATH, as doc/node.md says, ``ros2 launch`` runs the node (before:
    "libexec directory '<prefix>/lib/trackdyn_odom' does not exist")."""
    import trackdyn_odom

    if Path(trackdyn_odom.__file__).is_relative_to(sys.prefix):
        # this environment's own pip install (CI: pip install '.[test]'), kernels cached
        prefix, site = Path(sys.prefix), sysconfig.get_path("purelib")
    else:           # the package from the source tree: pip install it into a prefix of its own
        prefix = tmp_path / "pip"
        res = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--prefix",
                              str(prefix), str(REPO)], capture_output=True, text=True,
                             timeout=600)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        site = sysconfig.get_path("purelib", vars={"base": str(prefix), "platbase": str(prefix)})
    node = prefix / "lib" / "trackdyn_odom" / "node"
    assert node.is_file() and os.access(node, os.X_OK)
    env = (f"env AMENT_PREFIX_PATH='{prefix}':\"$AMENT_PREFIX_PATH\" "
           f"PYTHONPATH='{site}':\"$PYTHONPATH\" ")
    # launch finds the package where ros2 finds it: the pip install's prefix (first)
    where = subprocess.run(in_env([launch_stack], env + "ros2 pkg prefix trackdyn_odom"),
                           capture_output=True, text=True, timeout=120, env=build_env())
    assert where.stdout.strip() == str(prefix), where.stdout + where.stderr
    proc = start([launch_stack], env + "ros2 launch trackdyn_odom trackdyn_odom.launch.py "
                 "namespace:=ugv4 use_sim_time:=true", tmp_path)
    check_node(context, proc, "/ugv4/trackdyn_odom", True, "/ugv4/left_sprocket_speed",
               "/ugv4/right_sprocket_speed")

"""The launch file and what it hands the node (issue 18.3).

launch and launch_ros have no wheels in the package index here, so the launch file runs against
small stand-ins of the few classes it uses, which record what it asks for; the test then hands
the node exactly what launch_ros (Jazzy, launch_ros/actions/node.py) makes of that: ``-r
__node:=`` and ``-r __ns:=`` for name and namespace, ``--params-file`` for a file, a temporary
params file for a dict (keyed with the node's full name when name and namespace are given, else
``/**``), ``-r from:=to`` for each remapping.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import pytest
import yaml
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from trackdyn_odom.model.parameters import NODE_KEYS
from trackdyn_odom.tools.paramfile import load

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "resource" / "launch" / "trackdyn_odom.launch.py"


class _Recorded:
    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


def _stand_ins() -> dict[str, types.ModuleType]:
    """launch, launch.actions, ... with recording classes of the names the launch file uses."""
    names = {"launch": ["LaunchDescription"], "launch.actions": ["DeclareLaunchArgument"],
             "launch.substitutions": ["LaunchConfiguration", "PathJoinSubstitution"],
             "launch_ros": [], "launch_ros.actions": ["Node"],
             "launch_ros.parameter_descriptions": ["ParameterValue"],
             "launch_ros.substitutions": ["FindPackageShare"]}
    modules = {}
    for module, classes in names.items():
        m = types.ModuleType(module)
        for c in classes:
            setattr(m, c, type(c, (_Recorded,), {}))
        modules[module] = m
    return modules


def describe(launch_args: dict[str, str]) -> tuple[dict, dict[str, str]]:
    """The Node(...) keyword arguments of the launch file, with every substitution evaluated
    for ``launch_args`` (the declared defaults otherwise), and the declared arguments."""
    saved = {k: sys.modules.get(k) for k in _stand_ins()}
    sys.modules.update(_stand_ins())
    try:
        namespace: dict = {}
        exec(compile(LAUNCH.read_text(), str(LAUNCH), "exec"), namespace)   # noqa: S102
        description = namespace["generate_launch_description"]()
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    entities = description.args[0]
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities
                if type(e).__name__ == "DeclareLaunchArgument"}
    [node] = [e for e in entities if type(e).__name__ == "Node"]

    def value(x):
        kind = type(x).__name__
        if kind == "LaunchConfiguration":
            name = x.args[0]
            return launch_args[name] if name in launch_args else value(declared[name])
        if kind == "PathJoinSubstitution":
            return os.path.join(*[value(p) for p in x.args[0]])
        if kind == "FindPackageShare":          # the source tree's layout of share/<pkg>
            assert x.args[0] == "trackdyn_odom"
            return str(REPO)
        if kind == "ParameterValue":            # value_type: read as YAML, as launch_ros does
            return yaml.safe_load(value(x.args[0]))
        if isinstance(x, dict):
            return {k: value(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return type(x)(value(v) for v in x)
        return x

    return {k: value(v) for k, v in node.kwargs.items()}, declared


def launch_ros_arguments(node: dict, tmp: Path) -> list[str]:
    """The node's ROS arguments as launch_ros builds them from Node(...)."""
    name = node["name"]
    namespace = "/" + node["namespace"].strip("/") if node.get("namespace") is not None else None
    args = ["--ros-args", "-r", f"__node:={name}"]
    if namespace is not None:
        args += ["-r", f"__ns:={namespace}"]
    fqn = f"{namespace.rstrip('/')}/{name}" if namespace is not None else None
    for params in node.get("parameters", []):
        if isinstance(params, dict):
            with tempfile.NamedTemporaryFile("w", prefix="launch_params_", dir=tmp,
                                             delete=False) as f:
                yaml.dump({fqn or "/**": {"ros__parameters": params}}, f,
                          default_flow_style=False)
            params = f.name
        args += ["--params-file", str(params)]
    for src, dst in node.get("remappings", []):
        args += ["-r", f"{src}:={dst}"]
    return args


def test_launch_file_is_valid_python_and_installed_by_setup_py():
    compile(LAUNCH.read_text(), str(LAUNCH), "exec")
    assert "resource/launch/trackdyn_odom.launch.py" in (REPO / "setup.py").read_text()


def test_node_example_has_the_node_settings_beside_table_1():
    example, settings = load(REPO / "config" / "node_example.yaml", extra_keys=NODE_KEYS)
    assert example == load(REPO / "config" / "sand.yaml")[0]
    assert {"odom_frame", "base_frame", "publish_tf", "input", "input_unit", "adapt",
            "reference_topic"} <= set(settings)


@pytest.mark.parametrize("wildcard_dict", [False, True])
def test_what_the_launch_file_hands_the_node(context, cli_cmd, tmp_path, wildcard_dict):
    """Namespace, remapped inputs and use_sim_time from the launch arguments, the params file
    keyed ``/**``, the dict as launch_ros writes it (full name; ``/**`` without a name)."""
    node, declared = describe({"namespace": "ugv3", "use_sim_time": "true",
                               "left_speed_topic": "/drive/left", "right_speed_topic":
                               "/drive/right"})
    assert set(declared) >= {"params_file", "namespace", "use_sim_time", "left_speed_topic",
                             "right_speed_topic"}
    assert node["package"] == "trackdyn_odom" and node["executable"] == "node"
    assert node["parameters"][0] == str(REPO / "config" / "node_example.yaml")
    assert node["parameters"][1] == {"use_sim_time": True}
    if wildcard_dict:
        node = dict(node, namespace=None)
    args = launch_ros_arguments(node, tmp_path)
    if wildcard_dict:                # no namespace given: the name comes from -r __node only
        args += ["-r", "__ns:=/ugv3"]
    proc = subprocess.Popen([*cli_cmd, "node", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    tester = Node("launch_tester", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(tester)
    odom: list = []
    tester.create_subscription(Odometry, "/ugv3/odom", odom.append, 100)
    left = tester.create_publisher(Float64, "/drive/left", 10)
    right = tester.create_publisher(Float64, "/drive/right", 10)
    clock = tester.create_publisher(Clock, "/clock", 10)
    try:
        deadline = time.monotonic() + 120          # a cold numba cache compiles first
        while left.get_subscription_count() == 0 or right.get_subscription_count() == 0:
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the node did not subscribe to the remaps"
            executor.spin_once(timeout_sec=0.05)
        client = tester.create_client(GetParameters, "/ugv3/trackdyn_odom/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0)
        future = client.call_async(GetParameters.Request(names=["use_sim_time",
                                                                "vehicle.mass_kg"]))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        sim, mass = future.result().values
        assert sim.bool_value is True and mass.double_value == 13000.0
        t_ns, deadline = 0, time.monotonic() + 60       # on /clock: speeds at 0.02 s steps
        while not (odom and odom[-1].twist.twist.linear.x > 1.0):
            assert time.monotonic() < deadline, f"no odometry on /ugv3/odom ({len(odom)})"
            t_ns += 20_000_000
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock.publish(msg)
            left.publish(Float64(data=1.5 / 0.183))       # rad/s (input_unit: radps)
            right.publish(Float64(data=1.5 / 0.183))
            executor.spin_once(timeout_sec=0.01)
        stamp = odom[-1].header.stamp
        assert stamp.sec * 1_000_000_000 + stamp.nanosec <= t_ns       # simulated time
    finally:
        executor.shutdown()
        tester.destroy_node()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 0 and "Traceback" not in err, err

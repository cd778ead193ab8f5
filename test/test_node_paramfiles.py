"""The live node reads parameter files the way ROS users bring it up:
``/**`` files, namespaces and other names, shared bringup files, QoS overrides, no file."""
from __future__ import annotations

import selectors
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rcl_interfaces.srv import GetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

from test_node_startup import one_error_line, run_node
from trackdyn_odom.ros.odometry import OdometryNode, StartupError

REPO = Path(__file__).resolve().parents[1]
WARTHOG = REPO / "config" / "warthog.yaml"


class Started:
    """A node process, its stderr lines so far, and a clean SIGINT stop."""

    def __init__(self, cmd: list[str]) -> None:
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.proc.stderr, selectors.EVENT_READ)

    def wait_line(self, words: str, timeout_s: float = 120.0) -> str:
        """The first stderr line containing ``words`` (a cold numba cache compiles first)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for line in self.lines:
                if words in line:
                    return line
            assert self.proc.poll() is None, "\n".join(self.lines) + self.proc.stderr.read()
            assert time.monotonic() < deadline, f"no line with {words!r}: {self.lines}"
            if self._sel.select(timeout=0.5):
                self.lines.append(self.proc.stderr.readline())

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        rest = self.proc.communicate(timeout=30)[1]
        text = "".join(self.lines) + rest
        assert self.proc.returncode == 0, text
        assert "Traceback" not in text
        return text


def remote_parameters(context, fqn: str, names: list[str]) -> list:
    """Parameter values of the node ``fqn`` through its get_parameters service."""
    node = Node("param_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = node.create_client(GetParameters, f"{fqn}/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0), fqn
        future = client.call_async(GetParameters.Request(names=names))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        return [v.double_value for v in future.result().values]
    finally:
        executor.shutdown()
        node.destroy_node()


def test_a_wildcard_file_applies_in_a_namespace(context, cli_cmd, tmp_path):
    """Before: a file keyed only ``/**:`` made the node exit 2 ("Param file does not contain
    selected parameters"); the shipped files, keyed ``trackdyn_odom:``, did not apply in a
    namespace."""
    path = tmp_path / "wild.yaml"
    path.write_text("/**:\n  ros__parameters:\n    vehicle.mass_kg: 300.0\n")
    node = Started([*cli_cmd, "node", "--ros-args", "--params-file", str(WARTHOG),
                    "--params-file", str(path), "-r", "__ns:=/ugv1", "-r", "__node:=odom_a"])
    try:
        node.wait_line("stepping both models")
        mass, tread = remote_parameters(context, "/ugv1/odom_a",
                                        ["vehicle.mass_kg", "vehicle.tread_m"])
        assert mass == 300.0
        assert tread == pytest.approx(1.08, abs=0.2)      # warthog.yaml, not Table 1's 1.64
    finally:
        text = node.stop()
    assert "Table 1" not in text


def test_a_file_without_an_entry_for_the_node_is_refused(cli_cmd, tmp_path):
    """Before: the node ran as the paper's 13 t vehicle without a word."""
    path = tmp_path / "old.yaml"
    path.write_text(WARTHOG.read_text().replace("/**:", "trackdyn_odom:", 1))
    res = run_node(cli_cmd, "--ros-args", "--params-file", str(path), "-r", "__ns:=/ugv1")
    one_error_line(res, [str(path), "no entry for the node /ugv1/trackdyn_odom",
                         "trackdyn_odom", "'/**/trackdyn_odom:'"])


def test_without_a_file_the_node_says_once_it_runs_table_1(cli_cmd):
    node = Started([*cli_cmd, "node"])
    try:
        node.wait_line("stepping both models")
    finally:
        text = node.stop()
    assert text.count("Table 1") == 1, text


def _alias_bomb(tmp_path, parameters):
    """A parameter file with ten nested alias levels (9**10 nodes expanded) before a ``/**``
    entry with ``parameters`` (YAML lines, or None for an empty one)."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    entry = "/**:\n  ros__parameters:" + (f"\n{parameters}" if parameters else " {}\n")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n" + entry)
    return path


def test_an_alias_bomb_is_refused_before_rcl_sees_it(cli_cmd, tmp_path):
    """A 540-byte bomb used to run past 120 s at ~1 GB in rcl, deaf to SIGINT."""
    path = _alias_bomb(tmp_path, "    vehicle.mass_kg: 1.0\n")
    t0 = time.monotonic()
    res = run_node(cli_cmd, "--ros-args", "--params-file", str(path), timeout=60)
    one_error_line(res, [str(path), "aliases", "rcl refuses them"])
    assert time.monotonic() - t0 < 20.0


def test_an_alias_bomb_in_cli_args_is_refused_before_rcl_sees_it(context, tmp_path):
    path = _alias_bomb(tmp_path, None)
    t0 = time.monotonic()
    with pytest.raises(StartupError, match="aliases"):
        OdometryNode(context=context, cli_args=["--ros-args", "--params-file", str(path)])
    assert time.monotonic() - t0 < 5.0


def test_a_shared_bringup_file_with_other_nodes_and_qos_overrides(context, tmp_path):
    """Before: other nodes' names under ``/**`` and ``qos_overrides.*`` made the node exit 2."""
    path = tmp_path / "bringup.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: false\n    wheel_radius: 0.2\n"
        "    controller_manager.update_rate: 50\n"
        "    qos_overrides./ugv2/odom.publisher.reliability: best_effort\n"
        "    qos_overrides./ugv2/odom.publisher.depth: 3\n"
        "    qos_overrides./nowhere.publisher.depth: 3\n"
        "    qos_overrides./ugv2/left_sprocket_speed.subscription.depth: 7\n"
        "ekf_filter_node:\n  ros__parameters:\n    frequency: 30.0\n"
        "/**/trackdyn_odom:\n  ros__parameters:\n    vehicle.mass_kg: 9200.0\n")
    node = OdometryNode(context=context, namespace="/ugv2",
                        cli_args=["--ros-args", "--params-file", str(path)])
    try:
        assert node.params.vehicle.mass_kg == 9200.0
        assert not node.has_parameter("wheel_radius")
        assert node.get_parameter("qos_overrides./ugv2/odom.publisher.depth").value == 3
        infos = node.get_publishers_info_by_topic("/ugv2/odom")
        assert [i.qos_profile.reliability for i in infos] == [ReliabilityPolicy.BEST_EFFORT]
        # the depth stays local (DDS does not announce it): the publisher's own profile
        assert [p.qos_profile.depth for p in node.publishers if p.topic_name == "/ugv2/odom"] \
            == [3]
        assert [s.qos_profile.depth for s in node.subscriptions
                if s.topic_name == "/ugv2/left_sprocket_speed"] == [7]
    finally:
        node.destroy_node()


@pytest.mark.parametrize("body, words", [
    # under the node's own key an unknown name is ours mistyped, or another package's
    ("trackdyn_odom:\n  ros__parameters:\n    wheel_radius: 0.2\n",
     ["'wheel_radius'", "did you mean 'vehicle.sprocket_radius_m'"]),
    ("/**:\n  ros__parameters:\n    vehicle.mass_kgg: 9000.0\n",
     ["'vehicle.mass_kgg'", "did you mean 'vehicle.mass_kg'"]),
])
def test_unknown_names_under_the_own_key_are_refused(context, tmp_path, body, words):
    path = tmp_path / "p.yaml"
    path.write_text(body)
    with pytest.raises(StartupError) as info:
        OdometryNode(context=context, cli_args=["--ros-args", "--params-file", str(path)])
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_diff_drive_names_get_a_did_you_mean(cli_cmd):
    res = run_node(cli_cmd, "--ros-args", "-p", "wheel_separation_multiplier:=1.1",
                   timeout=60)
    one_error_line(res, ["wheel_separation_multiplier", "did you mean "
                                                        "'kinematic.tread_multiplier'"])



def test_the_node_and_the_tools_read_a_file_alike(context, tmp_path):
    """With a ``/**:`` and a ``trackdyn_odom:`` block the node applied both and
    simulate/replay only the latter (the endpoint moved from (36.5, 22.1) to (91.9, 68.0))."""
    from trackdyn_odom.tools.io.paramfile import load

    path = tmp_path / "both.yaml"
    path.write_text("/**:\n  ros__parameters:\n    terrain.lateral_shear_ratio: 0.4\n"
                    "    vehicle.mass_kg: 12000.0\n    rate_hz: 50.0\n"
                    "trackdyn_odom:\n  ros__parameters:\n    vehicle.mass_kg: 12500.0\n")
    node = OdometryNode(context=context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        params, extras = load(path, extra_keys=["rate_hz"])
        assert node.params == params
        assert node.params.terrain.lateral_shear_ratio == 0.4
        assert node.params.vehicle.mass_kg == 12500.0
        assert node.cfg.rate_hz == extras["rate_hz"] == 50.0
    finally:
        node.destroy_node()

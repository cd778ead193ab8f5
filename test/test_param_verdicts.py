"""One verdict per parameter case, in the node and the offline tools alike.

Each case is given to the real node (``trackdyn-odom node --ros-args ...``, real rclpy, in its
own process) and to the offline tools' reader (what ``replay``, ``calibrate`` and ``evaluate``
call: :func:`trackdyn_odom.cli.load_params`). Both refuse it with one line naming the value
(exit 2 for the node), or both accept it; where rcl decides (topic names, mixed lists), rclpy
itself is asked too.
"""
from __future__ import annotations

import argparse
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_srvs.srv import Trigger

from test_node_paramfiles import Started
from test_node_startup import one_error_line, run_node
from trackdyn_odom.cli import load_params
from trackdyn_odom.model.parameters import NODE_KEYS, ParameterError, close_name
from trackdyn_odom.tools.io.paramfile import load
from trackdyn_odom.tools.io.rosnames import ROS_KEYS, topic_name_problem

REPO = Path(__file__).resolve().parents[1]
WARTHOG = REPO / "config" / "warthog.yaml"


def wild(body: str) -> str:
    """A ``/**`` file (the key of every shipped and written file) with ``body`` under it."""
    return "/**:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in body.splitlines())


#: (case, params file body, words the one line has)
REFUSED = [
    ("qos reliability", wild("qos_overrides:\n  /odom:\n    publisher:\n      reliability: bogus"),
     ["qos_overrides./odom.publisher.reliability", "bogus", "best_effort"]),
    ("qos depth < 0", wild("qos_overrides./odom.publisher.depth: -5"),
     ["qos_overrides./odom.publisher.depth", "-5", "whole number"]),
    ("qos depth text", wild("qos_overrides./odom.publisher.depth: ten"),
     ["qos_overrides./odom.publisher.depth", "'ten'", "whole number"]),
    ("qos depth huge", wild("qos_overrides./odom.publisher.depth: 99999999999"),
     ["qos_overrides./odom.publisher.depth", "99999999999", "10000"]),
    ("imu_topic blank", wild("imu_topic: 'bad topic!'"),
     ["imu_topic", "bad topic!", "not a ROS topic name"]),
    ("reference_topic //", wild("reference_topic: a//b"),
     ["reference_topic", "a//b", "not a ROS topic name"]),
    ("imu_topic {", wild("imu_topic: /imu/{bad"),
     ["imu_topic", "/imu/{bad", "not a ROS topic name"]),
    ("typo under /**", wild("heading_sourse: imu"),
     ["heading_sourse", "did you mean 'heading_source'"]),
    ("typo in a group under /**", wild("vehicle.mass_kgg: 300.0"),
     ["vehicle.mass_kgg", "vehicle.mass_kg"]),
    ("mixed list", wild("twist_covariance_diagonal: [0.001, 1, 0.001, 0.001, 0.001, 0.01]"),
     ["twist_covariance_diagonal", "mixing", "1.0"]),
]

#: use_sim_time as a string or a number: rclpy logs an error and runs on the system clock
SIM_TIME = [("use_sim_time string", wild("use_sim_time: 'true'"), ["use_sim_time", "'true'"]),
            ("use_sim_time int", wild("use_sim_time: 1"), ["use_sim_time", "= 1"])]


def tools_verdict(path: Path) -> str:
    """What the offline tools make of the file: '' (accepted) or their one line."""
    try:
        load_params(argparse.Namespace(params=str(path), set=[]))
        return ""
    except ParameterError as exc:
        return str(exc)


def node_run(cli_cmd, *ros_args: str) -> subprocess.CompletedProcess:
    return run_node(cli_cmd, "--ros-args", "--params-file", str(WARTHOG), *ros_args,
                    timeout=180.0)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / (name.replace(" ", "_").replace("/", "") + ".yaml")
    path.write_text(text)
    return path


@pytest.mark.parametrize("case, text, words", REFUSED + SIM_TIME,
                         ids=[c[0] for c in REFUSED + SIM_TIME])
def test_the_tools_refuse_what_the_node_refuses(tmp_path, case, text, words):
    line = tools_verdict(_write(tmp_path, case, text))
    assert line and "\n" not in line, case
    for w in words:
        assert w in line, (w, line)


def test_the_node_refuses_each_case_with_one_line(cli_cmd, tmp_path):
    """Each case in its own node process (two at a time): exit 2, one error line with the
    same words as the tools' (was: a traceback and exit 1 for QoS and topic names, INFO
    'ignoring 1 parameters of other nodes' for the typo)."""
    def one(case):
        name, text, words = case
        return name, words, node_run(cli_cmd, "--params-file",
                                     str(_write(tmp_path, name, text)))

    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(one, REFUSED))
    for name, words, res in results:
        one_error_line(res, words)


@pytest.mark.parametrize("args, words", [
    (["-p", "qos_overrides./odom.publisher.reliability:=bogus"], ["bogus", "best_effort"]),
    (["-p", "qos_overrides./odom.publisher.depth:=-5"], ["-5", "whole number"]),
    (["-p", "imu_topic:=a//b"], ["imu_topic", "not a ROS topic name"]),
])
def test_the_node_refuses_the_same_from_dash_p(cli_cmd, args, words):
    one_error_line(node_run(cli_cmd, *args), words)


@pytest.mark.parametrize("case, text, words", SIM_TIME, ids=[c[0] for c in SIM_TIME])
def test_a_mistyped_use_sim_time_stops_the_node(cli_cmd, tmp_path, case, text, words):
    """Before: rclpy logged an error and the node ran on the system clock, a robot on /clock
    getting odometry stamped decades ahead. Now exit 2 with our line after rclpy's."""
    res = node_run(cli_cmd, "--params-file", str(_write(tmp_path, case, text)))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    ours = [line for line in res.stderr.splitlines() if "expected true or false" in line]
    assert len(ours) == 1, res.stderr
    for w in words:
        assert w in ours[0], (w, ours[0])


QOS_OK = wild("qos_overrides:\n  /odom:\n    publisher:\n      reliability: best_effort\n"
              "      depth: 5\nuse_sim_time: false")


def test_the_tools_accept_valid_qos_overrides(tmp_path):
    """Before: "unknown node parameter 'qos_overrides./odom.publisher.reliability'", while the
    node runs with the file (test_node_paramfiles.py)."""
    assert tools_verdict(_write(tmp_path, "qos", QOS_OK)) == ""


def test_a_namespace_key_applies_in_the_tools_as_in_the_node(context, tmp_path):
    """A ``/x/*`` key: the node run in /x takes it (rclpy asked here), and so do the tools
    (before: "no entry for the node /trackdyn_odom")."""
    path = _write(tmp_path, "xstar", "/x/*:\n  ros__parameters:\n    vehicle.mass_kg: 14000.0\n")
    node = Node("trackdyn_odom", namespace="/x", context=context,
                cli_args=["--ros-args", "--params-file", str(path)],
                automatically_declare_parameters_from_overrides=True)
    try:
        assert node.get_parameter("vehicle.mass_kg").value == 14000.0
    finally:
        node.destroy_node()
    params, _ = load(path, extra_keys=NODE_KEYS)
    assert params.vehicle.mass_kg == 14000.0


def test_rcl_refuses_a_mixed_list_too(context, tmp_path):
    """The tools' verdict on ``[0.001, 1, ...]`` is rcl's: rclpy cannot read such a file."""
    path = _write(tmp_path, "mixed", REFUSED[-1][1])
    with pytest.raises(Exception, match="(?i)same type|sequence"):
        Node("trackdyn_odom", context=context,
             cli_args=["--ros-args", "--params-file", str(path)]).destroy_node()


TOPICS = ["odom", "/imu/data", "~/ref", "reference/odom", "{node}/imu", "/{ns}/imu", "{ns}/imu",
          "x{ns}", "{namespace}", "a/{node}", "{nodes}",
          "bad topic!", "a//b", "/imu/{bad", "/imu/{bad}", "imu/", "1imu", "imu/2x", "~imu",
          "", "a~b", "/ns/{namespace}/x", "é", "a.b", "a-b", "_x/__y"]


@pytest.mark.parametrize("name", TOPICS)
def test_topic_names_are_judged_as_rclpy_judges_them(name):
    """:func:`topic_name_problem` against rclpy's own validation of the expanded name."""
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name

    def valid_in(namespace: str) -> bool:
        try:
            validate_full_topic_name(expand_topic_name(name, "trackdyn_odom", namespace))
            return True
        except Exception:
            return False

    # accepted here: valid in every namespace; refused: invalid in one at least
    rclpy_ok = valid_in("/ugv1") and valid_in("/") and valid_in("/a/b")
    assert (topic_name_problem(name) is None) == rclpy_ok, topic_name_problem(name)


def test_the_loader_attaches_the_topic_rules_to_the_specs():
    """In a fresh process, importing the parameter-file loader is enough for the model's
    topic specs to refuse what rcl refuses (the rules are attached from tools/io/rosnames.py):
    NodeSettings and the loader give the same line, and a valid name passes."""
    import sys

    code = ("from trackdyn_odom.tools.io import paramfile\n"
            "from trackdyn_odom.model.parameters import NodeSettings, ParameterError\n"
            "assert NodeSettings.from_values({'imu_topic': '/ugv1/imu'}).imu_topic == '/ugv1/imu'\n"
            "for values in ({'imu_topic': 'imu//data'}, {'reference_topic': '1ref'}):\n"
            "    try:\n"
            "        NodeSettings.from_values(values)\n"
            "    except ParameterError as exc:\n"
            "        print(exc)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == [
        "imu_topic = 'imu//data': not a ROS topic name ('//' (an empty name token))",
        "reference_topic = '1ref': not a ROS topic name (the name token '1ref' starts with a "
        "digit)"], res.stdout


def test_other_nodes_names_are_not_typos_of_ours():
    """A shared bringup file's names of nav2, diff_drive_controller and robot_localization are
    further than 2 edits from every name of ours: they stay another node's (ignored)."""
    for name in ("base_frame_id", "odom_frame_id", "global_frame_id", "max_particles",
                 "controller_frequency", "publish_rate", "wheel_separation", "frequency",
                 "two_d_mode", "odom0", "imu0", "sensor_timeout", "robot_base_frame",
                 "transform_tolerance", "use_sim_time"):
        close = close_name(name, also=ROS_KEYS)     # as the loader asks
        assert close in (None, name), (name, close)


def test_save_parameters_keeps_use_sim_time_and_qos_overrides(context, tmp_path):
    """``~/save_parameters`` writes the node's use_sim_time and QoS overrides beside the
    model (before: both dropped, so a node restarted from the file ran on the system clock
    with other QoS); the file loads in the tools and the node as it is."""
    from trackdyn_odom.ros.odometry import OdometryNode

    out = tmp_path / "saved.yaml"
    path = _write(tmp_path, "qos", QOS_OK.replace("use_sim_time: false", "use_sim_time: true")
                  .replace("/odom:", "/save/odom:")
                  + f"    adapt: true\n    adapt_output_path: {out}\n")
    node = OdometryNode(context=context, namespace="/save",
                        cli_args=["--ros-args", "--params-file", str(WARTHOG),
                                  "--params-file", str(path)])
    client_node = Node("saver", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        client = client_node.create_client(Trigger, "/save/trackdyn_odom/save_parameters")
        deadline = time.monotonic() + 30.0
        while not client.service_is_ready():
            assert time.monotonic() < deadline, "no save_parameters service"
            executor.spin_once(timeout_sec=0.05)
        future = client.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.result().success, future.result().message
    finally:
        executor.shutdown()
        client_node.destroy_node()
        node.destroy_node()
    _, extras = load(out, extra_keys=NODE_KEYS)
    assert extras["use_sim_time"] is True
    assert extras["qos_overrides./save/odom.publisher.reliability"] == "best_effort"
    assert extras["qos_overrides./save/odom.publisher.depth"] == 5
    assert tools_verdict(out) == ""


def test_a_node_restarted_from_the_saved_file_runs(cli_cmd, tmp_path):
    """A written file, its QoS overrides nested as rclpy documents them, starts the node."""
    from trackdyn_odom.tools.io.paramfile import write_parameter_file

    params, _ = load(WARTHOG)
    out = tmp_path / "written.yaml"
    write_parameter_file(out, params, "test", {"use_sim_time": False,
                                               "qos_overrides./odom.publisher.depth": 7})
    assert "qos_overrides:\n" in out.read_text()
    node = Started([*cli_cmd, "node", "--ros-args", "--params-file", str(out)])
    try:
        node.wait_line("stepping both models")
    finally:
        node.stop()

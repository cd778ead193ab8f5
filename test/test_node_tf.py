"""publish_tf with a real tf2_msgs: the PyPI wheels have no tf2_msgs, so the message package is
built here from its .msg (TFMessage.msg, as in ros2/geometry2) with colcon and the rosidl
generator wheels of the test extra, and the node runs against it as a process.

The package built is tf2_msgs with TFMessage only: the same type name and definition, so the
same type hash as the real one (wire compatible with every tf2 listener).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Optional

import pytest

from rosbuild import colcon_build, in_env as rosbuild_in_env, python_targets_cmake

REPO = Path(__file__).resolve().parents[1]

PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/TFMessage only, built from its .msg for tests</description>
  <maintainer email="maintainers@trackdyn-odom.invalid">trackdyn_odom maintainers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
"""

CMAKE = """cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)
""" + python_targets_cmake(("geometry_msgs", "std_msgs", "builtin_interfaces")) + """\
ament_export_dependencies(rosidl_default_runtime)
ament_package()
"""

#: run in the built package's environment: drive the node, collect /tf and odom, print JSON
LISTENER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64
    from tf2_msgs.msg import TFMessage
    rclpy.init()
    node = rclpy.create_node("tf_listener")
    tfs, odoms = [], []
    node.create_subscription(TFMessage, "/tf", tfs.append, 100)
    node.create_subscription(Odometry, "odom_kinematic", odoms.append, 100)
    left = node.create_publisher(Float64, "left_sprocket_speed", 10)
    right = node.create_publisher(Float64, "right_sprocket_speed", 10)
    deadline = time.monotonic() + 120
    while left.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    t_end, last = time.monotonic() + 3.0, 0.0
    while time.monotonic() < t_end:
        if time.monotonic() - last > 0.02:
            left.publish(Float64(data=1.0))
            right.publish(Float64(data=1.3))
            last = time.monotonic()
        rclpy.spin_once(node, timeout_sec=0.005)
    by_stamp = {(o.header.stamp.sec, o.header.stamp.nanosec): o for o in odoms}
    matched = 0
    for m in tfs:
        tf = m.transforms[0]
        o = by_stamp.get((tf.header.stamp.sec, tf.header.stamp.nanosec))
        if o is not None and abs(o.pose.pose.position.x - tf.transform.translation.x) < 1e-12 \\
                and abs(o.pose.pose.orientation.z - tf.transform.rotation.z) < 1e-12:
            matched += 1
    last_tf = tfs[-1].transforms[0] if tfs else None
    print(json.dumps({"tf": len(tfs), "odom": len(odoms), "matched": matched,
                      "frames": [last_tf.header.frame_id, last_tf.child_frame_id] if tfs else [],
                      "x": last_tf.transform.translation.x if tfs else None}))
""")


@pytest.fixture(scope="module")
def tf2_msgs_install(tmp_path_factory):
    """The install space of a tf2_msgs built here, or None where tf2_msgs is installed (a
    ROS machine)."""
    import importlib.util

    if importlib.util.find_spec("tf2_msgs") is not None:
        return None
    ws = tmp_path_factory.mktemp("tf2_ws")
    pkg = ws / "src" / "tf2_msgs"
    (pkg / "msg").mkdir(parents=True)
    (pkg / "msg" / "TFMessage.msg").write_text("geometry_msgs/TransformStamped[] transforms\n")
    (pkg / "package.xml").write_text(PACKAGE_XML)
    (pkg / "CMakeLists.txt").write_text(CMAKE)
    return colcon_build([ws / "src"], ws)


def in_env(install: Optional[Path], command: str) -> list[str]:
    return rosbuild_in_env([install], command)


def test_tf_is_broadcast_from_the_selected_model(tf2_msgs_install, cli_cmd):
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}")
    node = subprocess.Popen(
        in_env(tf2_msgs_install, "exec " + " ".join(f"'{c}'" for c in cli_cmd)
               + " node --ros-args -p publish_tf:=true -p tf_model:=kinematic "
                 "-p odom_frame:=odom_tf -p base_frame:=chassis"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        res = subprocess.run(in_env(tf2_msgs_install,
                                    f"exec '{sys.executable}' -c \"$LISTENER\""),
                             capture_output=True, text=True, timeout=180,
                             env=dict(env, LISTENER=LISTENER))
    finally:
        node.send_signal(signal.SIGINT)
        _, err = node.communicate(timeout=30)
    assert res.returncode == 0, res.stdout + res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert node.returncode == 0 and "Traceback" not in err, err
    assert got["tf"] > 100, got
    assert got["frames"] == ["odom_tf", "chassis"]
    assert got["matched"] >= 0.9 * got["tf"], got    # same stamp, same pose as odom_kinematic
    assert got["x"] > 1.0

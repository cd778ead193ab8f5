"""The terrain library in the live node, with the real rclpy and DDS and a second node as the
client: switching by SetParameters during a bag replay (pose continuous), refusals that say
why (an unknown terrain, read-only parameters, use_sim_time with the odometry flowing on),
the terrain topic, and bad terrain files at start-up."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rcl_interfaces.msg import Log, Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from std_msgs.msg import String

from roshelpers import pose_of
from test_terrain import terrain_file
from trackdyn_odom.model.stepping import NS
from trackdyn_odom.tools.io.bagio import read_bag

REPO = Path(__file__).resolve().parents[1]
VEHICLE = REPO / "config" / "peer_tracked.yaml"
CUT = REPO / "test" / "data" / "peer_tracked_terrain" / "cross_slick_grip_cut"


@pytest.fixture()
def library(tmp_path):
    return [str(terrain_file(tmp_path / "slick.yaml", 5.71, 0.001)),
            str(terrain_file(tmp_path / "grip.yaml", 19.3, 0.004, twist_w=0.02))]


def vehicle_overrides() -> dict:
    from trackdyn_odom.tools.io.paramfile import load

    params, _ = load(VEHICLE)
    return {k: v for k, v in params.to_flat().items()
            if k.startswith("vehicle.") and v is not None}


def bag_samples(seconds: float):
    """The cut crossing bag's track speeds over its first ``seconds``, from 0 s."""
    data = read_bag(CUT)
    t0 = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    keep_l = data.left.t_ns - t0 < seconds * NS
    keep_r = data.right.t_ns - t0 < seconds * NS
    t = (data.left.t_ns[keep_l] - t0) / NS
    assert np.allclose(t, (data.right.t_ns[keep_r] - t0) / NS)   # both sides share stamps
    return t + 0.02, data.left.u_mps[keep_l], data.right.u_mps[keep_r]


def _string_param(name: str, value: str) -> ParameterMsg:
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                        string_value=value))


def _bool_param(name: str, value: bool) -> ParameterMsg:
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                        bool_value=value))


def call(h, srv_type, name, request):
    client = h.tester.create_client(srv_type, name)
    h.wait_for(client.service_is_ready, what=name)
    future = client.call_async(request)
    h.spin_until(future.done, timeout_s=10.0, what=f"{name} response")
    h.tester.destroy_client(client)
    return future.result()


def set_params(h, *params):
    req = SetParameters.Request(parameters=list(params))
    return call(h, SetParameters, "/trackdyn_odom/set_parameters", req).results


def max_step_m(msgs) -> float:
    """The longest jump between consecutive published positions."""
    xy = np.array([pose_of(m)[:2] for m in msgs])
    return float(np.max(np.hypot(*np.diff(xy, axis=0).T)))


def test_set_parameters_switches_the_terrain_during_a_bag_replay_pose_continuous(harness,
                                                                              library):
    h = harness(terrain_files=library, **vehicle_overrides())
    assert h.node.terrain.selector.active == "slick"
    assert h.node.get_parameter("terrain").value == "slick"
    t, ul, ur = bag_samples(8.0)
    first = t < 4.0
    h.drive(t[first], ul[first], ur[first], clock_hz=100.0, until_s=4.0)
    h.settle()
    before = len(h.got.odom)
    (res,) = set_params(h, _string_param("terrain", "grip"))
    assert res.successful, res.reason
    h.drive(t[~first], ul[~first], ur[~first], clock_hz=100.0, since_s=4.0, until_s=8.0)
    h.settle()
    node = h.node
    assert node.terrain.selector.active == "grip"
    assert node.stepper.dynamics.params.terrain.shear_modulus_m == pytest.approx(0.004)
    assert node.stepper.kinematic.params.terrain.shear_modulus_m == pytest.approx(0.004)
    switch = node.terrain.selector.timeline[-1]
    assert (switch.name, switch.why) == ("grip", "parameter")
    assert 4.0 <= switch.t_ns / NS <= 4.1        # at the next step boundary
    # the pose carried on: no jump around the switch larger than a step's motion
    speed = float(np.max(np.abs(np.r_[ul, ur])))
    around = h.got.odom[before - 5:before + 20]
    assert max_step_m(around) < 2 * speed * 0.01 + 1e-3
    assert math.hypot(*pose_of(h.got.odom[-1])[:2]) > 2.0               # it drove on
    vals = h.diagnostics_when(lambda v: v.get("terrain") == "grip")
    assert float(vals["terrain_since_s"]) == pytest.approx(switch.t_ns / NS)
    assert vals["terrain_library"] == "slick, grip"


def test_unknown_terrains_and_read_only_parameters_are_refused_saying_why(harness, library):
    h = harness(terrain_files=library, **vehicle_overrides())
    (res,) = set_params(h, _string_param("terrain", "mud"))
    assert not res.successful and "slick, grip" in res.reason and "mud" in res.reason
    res = call(h, SetParametersAtomically, "/trackdyn_odom/set_parameters_atomically",
               SetParametersAtomically.Request(parameters=[
                   _string_param("terrain", "grip"),
                   ParameterMsg(name="rate_hz", value=ParameterValue(
                       type=ParameterType.PARAMETER_DOUBLE, double_value=50.0))])).result
    assert not res.successful and "read-only" in res.reason
    assert h.node.terrain.selector.pending is None          # all or nothing
    res = call(h, SetParametersAtomically, "/trackdyn_odom/set_parameters_atomically",
               SetParametersAtomically.Request(parameters=[_string_param("terrain", "grip")])
               ).result
    assert res.successful
    t = np.arange(1, 101) / 50.0
    h.drive(t, np.full(100, 0.5), np.full(100, 0.8), clock_hz=50.0)
    assert h.node.terrain.selector.active == "grip"


def test_a_runtime_use_sim_time_is_refused_and_the_odometry_flows_on(harness):
    h = harness()
    t = np.arange(1, 101) / 50.0
    h.drive(t, np.full(100, 1.0), np.full(100, 1.2), clock_hz=50.0)
    h.settle()
    (res,) = set_params(h, _bool_param("use_sim_time", False))
    assert not res.successful and "read-only" in res.reason
    assert h.node.get_parameter("use_sim_time").value is True
    for name in ("rate_hz", "vehicle.mass_kg"):
        (res,) = set_params(h, ParameterMsg(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=50.0)))
        assert not res.successful and "read-only" in res.reason.lower(), res.reason
    # without a library even terrain is refused, saying why
    (res,) = set_params(h, _string_param("terrain", "grip"))
    assert not res.successful and "terrain_files" in res.reason
    before = h.got.odom[-1]
    h.drive(t + 2.0, np.full(100, 1.0), np.full(100, 1.2), clock_hz=50.0, since_s=2.0)
    h.settle()
    after = h.got.odom[-1]
    assert after.header.stamp.sec == 4                     # still on the simulated clock
    x0, x1 = pose_of(before)[0], pose_of(after)[0]
    assert x1 > x0 + 1.0                                   # no reset to the origin: it went on


def test_the_terrain_topic_switches_and_an_unknown_name_is_warned_once(harness, library):
    h = harness(terrain_files=library, terrain_select="topic", **vehicle_overrides())
    pub = h.tester.create_publisher(String, "terrain", 10)
    logs: list[str] = []
    h.tester.create_subscription(Log, "/rosout", lambda m: logs.append(m.msg), 100)
    h.wait_for(lambda: pub.get_subscription_count() > 0, what="terrain topic discovery")
    t = np.arange(1, 51) / 50.0
    h.drive(t, np.full(50, 0.5), np.full(50, 0.8), clock_hz=50.0)
    for _ in range(3):
        pub.publish(String(data="mud"))
    pub.publish(String(data="grip"))
    h.spin_until(lambda: h.node.terrain.selector.pending is not None, what="topic")
    h.drive(t + 1.0, np.full(50, 0.5), np.full(50, 0.8), clock_hz=50.0, since_s=1.0)
    assert h.node.terrain.selector.active == "grip"
    assert h.node.terrain.selector.timeline[-1].why == "topic"
    assert h.node.get_parameter("terrain").value == "grip"   # the parameter says it too
    h.spin_until(lambda: any("terrain slick -> grip" in m for m in logs), what="INFO line")
    assert sum("'mud'" in m for m in logs) == 1


@pytest.mark.parametrize("case", ["other_vehicle", "duplicate", "missing", "unknown_active"])
def test_bad_terrain_files_are_refused_at_start_with_one_line(cli_cmd, tmp_path, library,
                                                              case):
    import os

    files = list(library)
    extra = []
    if case == "other_vehicle":
        files.append(str(terrain_file(tmp_path / "heavy.yaml", 20.0, 0.004,
                                      **{"vehicle.mass_kg": 80.0})))
    elif case == "duplicate":
        (tmp_path / "b").mkdir()
        files.append(str(terrain_file(tmp_path / "b" / "grip.yaml", 20.0, 0.004)))
    elif case == "missing":
        files.append(str(tmp_path / "nowhere.yaml"))
    else:
        extra = ["-p", "terrain:=mud"]
    proc = subprocess.run(
        cli_cmd + ["node", "--ros-args", "--params-file", str(VEHICLE),
                   "-p", "terrain_files:=[" + ",".join(files) + "]"] + extra,
        capture_output=True, text=True, timeout=120,
        env={**os.environ, "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID", "0")})
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error:" in ln]
    assert len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr
    want = {"other_vehicle": "another vehicle", "duplicate": "two terrains named 'grip'",
            "missing": "not found", "unknown_active": "slick, grip"}[case]
    assert want in errors[0], errors[0]


def test_auto_finds_the_crossing_in_the_node_from_the_gyro_pose_continuous(harness):
    from sensor_msgs.msg import Imu

    slick, grip = str(REPO / "config" / "slick.yaml"), str(REPO / "config" / "grip.yaml")
    h = harness(terrain_files=[slick, grip], terrain_select="auto", imu_topic="imu/data",
                **vehicle_overrides())
    imu = h.tester.create_publisher(Imu, "imu/data", 10)
    h.wait_for(lambda: imu.get_subscription_count() > 0, what="imu discovery")
    data = read_bag(CUT)
    t0 = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    end_ns = 28 * NS                       # the ground changes 20 s into the cut
    speeds = {int(t - t0): (float(ul), float(ur)) for t, ul, ur in
              zip(data.left.t_ns, data.left.u_mps, data.right.u_mps) if t - t0 < end_ns}
    gyro = [(int(t - t0), float(w)) for t, w in zip(data.gyro.t_ns, data.gyro.u_mps)
            if t - t0 < end_ns]
    reader = h.node.inputs[-1]
    for t_ns, w in gyro:                   # /clock at each gyro time (100 Hz)
        h.set_clock(t_ns + 10_000_000)
        if t_ns in speeds:
            h.send(*speeds[t_ns])
        n = reader.messages
        msg = Imu()
        msg.angular_velocity.z = w
        imu.publish(msg)
        h.spin_until(lambda: reader.messages > n, what="imu")
    h.set_clock(end_ns + 20_000_000)
    h.settle()
    timeline = h.node.terrain.selector.timeline
    assert [(s.name, s.why) for s in timeline] == [("slick", "start"), ("grip", "auto")]
    assert 20.0 <= timeline[1].t_ns / NS <= 28.0
    assert h.node.get_parameter("terrain").value == "grip"
    # the pose carried on through the switch: no jump between consecutive odometry messages
    speed = float(np.max(np.abs(np.r_[data.left.u_mps, data.right.u_mps])))
    assert max_step_m(h.got.odom) < 2 * speed * 0.01 + 1e-3
    vals = h.diagnostics_when(lambda v: v.get("terrain") == "grip")
    assert {"terrain_evidence_slick", "terrain_evidence_grip",
            "terrain_evidence_threshold"} <= set(vals)


@pytest.mark.parametrize("reference", ["truth", "scale x2"])
def test_auto_takes_the_reference_topic_in_the_node_and_refuses_an_unusable_one(harness,
                                                                               reference):
    """No gyro: the bag's truth published on reference_topic (nav_msgs/Odometry, as the
    adaptation takes it, without ``adapt``) switches the node on the crossing; the same
    truth in other units (twice the path) is judged unusable by the adaptation's checks and
    gives no evidence: the choice holds and /diagnostics says why."""
    from nav_msgs.msg import Odometry

    slick, grip = str(REPO / "config" / "slick.yaml"), str(REPO / "config" / "grip.yaml")
    h = harness(terrain_files=[slick, grip], terrain_select="auto", **vehicle_overrides())
    ref = h.tester.create_publisher(Odometry, "reference/odom", 10)
    h.wait_for(lambda: ref.get_subscription_count() > 0, what="reference discovery")
    data = read_bag(CUT)
    t0 = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    end_ns = 24 * NS                       # the ground changes 20 s into the cut
    scale = 2.0 if reference == "scale x2" else 1.0
    events = [(int(t - t0), 0, (float(ul), float(ur))) for t, ul, ur in
              zip(data.left.t_ns, data.left.u_mps, data.right.u_mps) if t - t0 < end_ns]
    tr = data.truth
    events += [(int(t - t0), 1, (scale * x, scale * y, yaw))
               for t, x, y, yaw in zip(tr.t_ns, tr.x_m, tr.y_m, tr.yaw_rad) if t - t0 < end_ns]
    terrain = h.node.terrain
    for t_ns, kind, value in sorted(events):
        # the reference checks run in a worker process: on simulated time running faster
        # than the wall clock, each judgement is awaited before time goes on
        h.spin_until(lambda: terrain.check_ready, timeout_s=60.0, what="reference check")
        h.set_clock(t_ns + 10_000_000)
        if kind == 0:
            h.send(*value)
            continue
        n = terrain.references
        msg = Odometry()
        msg.pose.pose.position.x, msg.pose.pose.position.y = value[0], value[1]
        msg.pose.pose.orientation.z = math.sin(0.5 * value[2])
        msg.pose.pose.orientation.w = math.cos(0.5 * value[2])
        ref.publish(msg)
        h.spin_until(lambda: terrain.references > n, what="reference")
    h.set_clock(end_ns + 20_000_000)
    h.settle()
    timeline = h.node.terrain.selector.timeline
    if reference == "truth":
        assert [(s.name, s.why) for s in timeline] == [("slick", "start"), ("grip", "auto")]
        assert 20.0 <= timeline[1].t_ns / NS <= 22.0
        vals = h.diagnostics_when(lambda v: v.get("terrain") == "grip")
        assert vals["terrain_reference"].startswith("usable"), vals
    else:
        assert [s.name for s in timeline] == ["slick"]
        vals = h.diagnostics_when(lambda v: "any calibration explains" in
                                  v.get("terrain_reference", ""))
        assert vals["terrain_reference"].startswith("no evidence: reference path"), vals
        assert vals["terrain_evidence_grip"] == "0.00"

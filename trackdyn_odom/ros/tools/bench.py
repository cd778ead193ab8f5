"""Benchmark of the node process: CPU at 100 Hz and input-to-odometry latency (rclpy).

Part of ``trackdyn-odom bench``; the offline figures are in
:mod:`trackdyn_odom.tools.evaluation.bench`.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np

__all__ = ["imu_subscriber_floor", "node_load"]

#: a process that does nothing but receive sensor_msgs/Imu on imu/data with rclpy's
#: EventsExecutor (the node's), best effort: the floor of any Python node taking a gyro
_BARE_IMU_SUBSCRIBER = """
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu
rclpy.init()
node = rclpy.create_node("trackdyn_bench_imu_floor")
node.create_subscription(Imu, "imu/data", lambda msg: None, qos_profile_sensor_data)
executor = EventsExecutor()
executor.add_node(node)
try:
    while rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
except KeyboardInterrupt:
    pass
"""


def imu_subscriber_floor(seconds: float = 20.0, imu_hz: float = 200.0) -> dict[str, Any]:
    """CPU [% of one core] of a bare rclpy process receiving sensor_msgs/Imu at ``imu_hz``,
    and the same process idle, measured one after the other: what taking a gyro costs any
    Python node before it does anything with the readings."""
    import rclpy
    from sensor_msgs.msg import Imu

    domain = 150 + (os.getpid() + 7) % 80
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([sys.executable, "-c", _BARE_IMU_SUBSCRIBER], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("trackdyn_bench_imu", context=ctx)
    pub = node.create_publisher(Imu, "imu/data", 10)
    out: dict[str, Any] = {"setup": f"a bare rclpy subscriber (EventsExecutor), sensor_msgs/Imu "
                                    f"at {imu_hz:g} Hz, {seconds:g} s each"}
    try:
        deadline = time.monotonic() + 60.0
        while pub.get_subscription_count() == 0:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the IMU subscriber did not start")
            time.sleep(0.05)
        time.sleep(1.0)
        msg = Imu()
        for label, hz in (("idle", 0.0), ("receiving", imu_hz)):
            cpu0, wall0 = _proc_cpu_s(proc.pid), time.monotonic()
            next_pub = wall0
            while time.monotonic() - wall0 < seconds:
                if hz and time.monotonic() >= next_pub:
                    pub.publish(msg)
                    next_pub += 1.0 / hz
                time.sleep(0.0005)
            out[f"{label}_cpu_percent_of_one_core"] = round(
                100.0 * (_proc_cpu_s(proc.pid) - cpu0) / (time.monotonic() - wall0), 2)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        _stop(proc)
    return out


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT (the node's clean shutdown), then kill after 20 s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU time [s] of a process, from /proc (Linux)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _tree_cpu_s(pid: int) -> float:
    """CPU time [s] of a process and its live descendants (the adaptation's fit worker)."""
    total = _proc_cpu_s(pid)
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return total
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                children = [int(c) for c in f.read().split()]
        except OSError:
            continue
        for child in children:
            try:
                total += _tree_cpu_s(child)
            except OSError:
                pass
    return total


def node_load(seconds: float = 20.0, input_hz: float = 50.0,
              adapt: bool = False, gyro_hz: float = 0.0) -> dict[str, Any]:
    """CPU of the node process and input-to-odometry latency, 100 Hz, both inputs at 50 Hz.

    The node runs as its own process (``trackdyn-odom node``, wall clock, default parameters)
    on a private ROS domain; this process publishes the inputs and receives the odometry.
    Latency: from publishing a left/right pair to receiving the next ``odom`` message. With
    ``adapt``, the node adapts online (window 60 s, period 5 s) to a 10 Hz reference (the
    kinematic path of the inputs) and the CPU includes its fit worker process. With
    ``gyro_hz`` > 0 the node takes its heading from a gyro (``heading_source: imu``) on
    ``imu/data``, published at that rate.
    """
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64

    domain = 150 + os.getpid() % 80
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cmd = [sys.executable, "-m", "trackdyn_odom.cli", "node"]
    ros_args = (["-p", "adapt:=true"] if adapt else []) + \
        (["-p", "heading_source:=imu"] if gyro_hz > 0 else [])
    if ros_args:
        cmd += ["--ros-args", *ros_args]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("trackdyn_bench", context=ctx)
    pending: list[float] = []
    latencies: list[float] = []
    received = [0]

    def on_odom(_msg) -> None:
        now = time.perf_counter()
        received[0] += 1
        latencies.extend(now - t for t in pending)
        pending.clear()

    node.create_subscription(Odometry, "odom", on_odom, 50)
    left = node.create_publisher(Float64, "left_sprocket_speed", 10)
    right = node.create_publisher(Float64, "right_sprocket_speed", 10)
    reference = node.create_publisher(Odometry, "reference/odom", 10)
    imu = node.create_publisher(Imu, "imu/data", 10)
    imu_msg = Imu()
    pose = [0.0, 0.0, 0.0]
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 120.0
        while left.get_subscription_count() == 0:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the node did not start")
            executor.spin_once(timeout_sec=0.05)

        def drive(duration: float, record: bool) -> None:
            t_end = time.monotonic() + duration
            next_pub = next_imu = time.monotonic()
            k = 0
            while time.monotonic() < t_end:
                if gyro_hz > 0 and time.monotonic() >= next_imu:
                    imu_msg.angular_velocity.z = 0.4 / 1.64
                    imu.publish(imu_msg)
                    next_imu += 1.0 / gyro_hz
                if time.monotonic() >= next_pub:
                    u = 2.0 + 0.5 * math.sin(0.2 * k / input_hz)
                    left.publish(Float64(data=u - 0.2))
                    right.publish(Float64(data=u + 0.2))
                    dt = 1.0 / input_hz         # the reference: the kinematic path (B 1.64 m)
                    pose[2] += 0.4 / 1.64 * dt
                    pose[0] += u * math.cos(pose[2]) * dt
                    pose[1] += u * math.sin(pose[2]) * dt
                    if adapt and k % max(1, int(input_hz / 10)) == 0:
                        msg = Odometry()
                        msg.pose.pose.position.x, msg.pose.pose.position.y = pose[0], pose[1]
                        msg.pose.pose.orientation.z = math.sin(pose[2] / 2)
                        msg.pose.pose.orientation.w = math.cos(pose[2] / 2)
                        reference.publish(msg)
                    if record:
                        pending.append(time.perf_counter())
                    next_pub += 1.0 / input_hz
                    k += 1
                wake = min(next_pub, next_imu) if gyro_hz > 0 else next_pub
                executor.spin_once(timeout_sec=max(0.0, min(0.002, wake - time.monotonic())))

        drive(3.0, record=False)                 # warm-up
        latencies.clear()
        received[0] = 0
        cpu0, wall0 = _tree_cpu_s(proc.pid), time.monotonic()
        drive(seconds, record=True)
        cpu1, wall1 = _tree_cpu_s(proc.pid), time.monotonic()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        _stop(proc)
    lat = np.sort(np.asarray(latencies)) * 1000.0
    return {
        "setup": f"node process at 100 Hz (wall clock), left/right inputs at {input_hz:g} Hz, "
                 f"{seconds:g} s measured" + (", adapting to a 10 Hz reference (window 60 s, "
                                              "period 5 s), fit worker included" if adapt
                                              else "")
                 + (f", heading from a gyro at {gyro_hz:g} Hz" if gyro_hz > 0 else ""),
        "node_cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 2),
        "odom_rate_hz": round(received[0] / (wall1 - wall0), 1),
        "input_to_odom_latency_ms": {"p50": round(float(np.percentile(lat, 50)), 2),
                                     "p99": round(float(np.percentile(lat, 99)), 2),
                                     "max": round(float(lat.max()), 2), "samples": int(lat.size)},
    }

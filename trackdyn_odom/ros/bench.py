"""Benchmark of the node process: CPU at 100 Hz and input-to-odometry latency (rclpy).

Part of ``trackdyn-odom bench``; the offline figures are in :mod:`trackdyn_odom.tools.bench`.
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

__all__ = ["node_load"]


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU time [s] of a process, from /proc (Linux)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def node_load(seconds: float = 20.0, input_hz: float = 50.0) -> dict[str, Any]:
    """CPU of the node process and input-to-odometry latency, 100 Hz, both inputs at 50 Hz.

    The node runs as its own process (``trackdyn-odom node``, wall clock, default parameters)
    on a private ROS domain; this process publishes the inputs and receives the odometry.
    Latency: from publishing a left/right pair to receiving the next ``odom`` message.
    """
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    domain = 150 + os.getpid() % 80
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    proc = subprocess.Popen([sys.executable, "-m", "trackdyn_odom.cli", "node"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
            next_pub = time.monotonic()
            k = 0
            while time.monotonic() < t_end:
                if time.monotonic() >= next_pub:
                    u = 2.0 + 0.5 * math.sin(0.2 * k / input_hz)
                    left.publish(Float64(data=u - 0.2))
                    right.publish(Float64(data=u + 0.2))
                    if record:
                        pending.append(time.perf_counter())
                    next_pub += 1.0 / input_hz
                    k += 1
                executor.spin_once(timeout_sec=max(0.0, min(0.002, next_pub - time.monotonic())))

        drive(3.0, record=False)                 # warm-up
        latencies.clear()
        received[0] = 0
        cpu0, wall0 = _proc_cpu_s(proc.pid), time.monotonic()
        drive(seconds, record=True)
        cpu1, wall1 = _proc_cpu_s(proc.pid), time.monotonic()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
    lat = np.sort(np.asarray(latencies)) * 1000.0
    return {
        "setup": f"node process at 100 Hz (wall clock), left/right inputs at {input_hz:g} Hz, "
                 f"{seconds:g} s measured",
        "node_cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / (wall1 - wall0), 2),
        "odom_rate_hz": round(received[0] / (wall1 - wall0), 1),
        "input_to_odom_latency_ms": {"p50": round(float(np.percentile(lat, 50)), 2),
                                     "p99": round(float(np.percentile(lat, 99)), 2),
                                     "max": round(float(lat.max()), 2), "samples": int(lat.size)},
    }

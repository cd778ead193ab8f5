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
from typing import Any, Callable, Optional

import numpy as np

__all__ = ["bare_node_main", "imu_subscriber_floor", "node_against_bare", "node_load"]

#: the environment variable that hands the bare node the node's last /diagnostics status
#: (JSON: name, hardware_id, level, message and the key/value pairs), so that it publishes one
#: of the same size
BARE_DIAGNOSTICS_ENV = "TRACKDYN_BENCH_BARE_DIAGNOSTICS"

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


def bare_node_main() -> None:
    """A bare rclpy node with the node's subscriptions, timers, services and publications
    that computes nothing: the floor of the node's CPU (``python -c`` of this function).

    Default settings as the node's: both sprocket-speed subscriptions (their QoS, no event
    handlers), the stepping timer at ``publish_rate_hz`` publishing ``odom`` and
    ``odom_kinematic`` (nav_msgs/Odometry, the same frames) at every call, the 1 Hz steady
    timer publishing one /diagnostics status (the node's, from :data:`BARE_DIAGNOSTICS_ENV`),
    ``~/reset``, and the node's executor."""
    import json

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from nav_msgs.msg import Odometry
    from rclpy.clock import Clock, ClockType
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    from ..inputs import _subscription_options, input_qos
    from ..node import _executor
    from ..publishing import publisher_options
    from ..shutdown import StopRequest
    from ...model.parameters import NodeSettings

    stop = StopRequest.install()
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    cfg = NodeSettings()
    node = rclpy.create_node("trackdyn_bench_bare",
                             automatically_declare_parameters_from_overrides=True)
    for topic in ("left_sprocket_speed", "right_sprocket_speed"):
        node.create_subscription(Float64, topic, lambda msg: None, input_qos(cfg),
                                 **_subscription_options())
    msgs = []
    for _ in range(2):
        msg = Odometry()
        msg.header.frame_id, msg.child_frame_id = cfg.odom_frame, cfg.base_frame
        msgs.append(msg)
    pubs = [node.create_publisher(Odometry, topic, 10, **publisher_options())
            for topic in ("odom", "odom_kinematic")]
    diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10, **publisher_options())
    given = json.loads(os.environ.get(BARE_DIAGNOSTICS_ENV, "{}"))
    status = DiagnosticStatus(name=given.get("name", ""), hardware_id=given.get("hardware_id", ""),
                              level=bytes([given.get("level", 0)]),
                              message=given.get("message", ""),
                              values=[KeyValue(key=k, value=v) for k, v in given.get("values", [])])
    diag = DiagnosticArray(status=[status])
    clock = node.get_clock()

    def on_timer() -> None:
        sec, nanosec = divmod(clock.now().nanoseconds, 1_000_000_000)
        for msg, pub in zip(msgs, pubs):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            pub.publish(msg)

    def on_diagnostics() -> None:
        diag.header.stamp = clock.now().to_msg()
        diag_pub.publish(diag)

    node.create_service(Trigger, "~/reset", lambda request, response: response)
    node.create_timer(1.0 / cfg.publish_hz, on_timer)
    node.create_timer(cfg.diagnostics_period_s, on_diagnostics,
                      clock=Clock(clock_type=ClockType.STEADY_TIME))
    executor = _executor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop.requested:
            executor.spin_once(timeout_sec=0.2)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _diagnostics_json(msg) -> str:
    """The first status of a DiagnosticArray as :data:`BARE_DIAGNOSTICS_ENV` holds it."""
    import json

    st = msg.status[0]
    return json.dumps({"name": st.name, "hardware_id": st.hardware_id,
                       "level": st.level[0] if isinstance(st.level, bytes) else int(st.level),
                       "message": st.message,
                       "values": [(kv.key, kv.value) for kv in st.values]})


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
    m = _measure(seconds, input_hz, adapt, gyro_hz)
    return _node_report(m["setup"], [m])


def node_against_bare(seconds: float = 20.0, rounds: int = 4,
                      input_hz: float = 50.0) -> dict[str, Any]:
    """:func:`node_load` with :func:`bare_node_main` running beside the node at the same time,
    fed by the same publications and measured over the same ``rounds`` intervals of
    ``seconds / rounds``: the node's CPU, the bare node's, and their ratio (what the node costs
    beyond rclpy's own handling of the same topics and timers). Measured together, the load of
    other jobs moves both alike; the per-round ratios show what is left of it."""
    m = _measure(seconds, input_hz, rounds=rounds, beside_bare=True)
    out = _node_report(m["setup"], [m])
    node_pct = [_percent_of([r]) for r in m["rounds"]]
    bare_rounds = [{"cpu_s": r["bare_cpu_s"], "wall_s": r["wall_s"]} for r in m["rounds"]]
    bare_pct = _percent_of(bare_rounds)
    out["node_cpu_percent_per_round"] = node_pct
    out["bare_rclpy_node"] = {
        "setup": "a bare rclpy node (the node's executor) with the same subscriptions, timers, "
                 "service and publications (odom, odom_kinematic at every timer call, remapped "
                 "to bare/odom and bare/odom_kinematic; the node's /diagnostics status at "
                 "1 Hz), computing nothing; running beside the node, fed by the same "
                 f"publications, measured over the same {rounds} intervals",
        "cpu_percent_of_one_core": bare_pct,
        "cpu_percent_per_round": [_percent_of([r]) for r in bare_rounds],
        "odom_rate_hz": round(m["bare_received"] / m["wall_s"], 1)}
    out["ratio_to_bare"] = round(out["node_cpu_percent_of_one_core"] / bare_pct, 3) \
        if bare_pct > 0 else None
    out["ratio_to_bare_per_round"] = [round(n / b, 3) if b > 0 else None
                                      for n, b in zip(node_pct, out["bare_rclpy_node"]
                                                      ["cpu_percent_per_round"])]
    return out


def _percent_of(ms: list[dict[str, Any]]) -> float:
    return round(100.0 * sum(m["cpu_s"] for m in ms) / sum(m["wall_s"] for m in ms), 2)


def _node_report(setup: str, ms: list[dict[str, Any]]) -> dict[str, Any]:
    wall = sum(m["wall_s"] for m in ms)
    lat = np.sort(np.concatenate([m["latencies"] for m in ms])) * 1000.0
    return {
        "setup": setup,
        "node_cpu_percent_of_one_core": _percent_of(ms),
        "odom_rate_hz": round(sum(m["received"] for m in ms) / wall, 1),
        "input_to_odom_latency_ms": {"p50": round(float(np.percentile(lat, 50)), 2),
                                     "p99": round(float(np.percentile(lat, 99)), 2),
                                     "max": round(float(lat.max()), 2), "samples": int(lat.size)},
    }


def _measure(seconds: float, input_hz: float = 50.0, adapt: bool = False,
             gyro_hz: float = 0.0, rounds: int = 1, beside_bare: bool = False
             ) -> dict[str, Any]:
    """The node process fed and measured over ``rounds`` intervals of ``seconds / rounds``;
    with ``beside_bare``, :func:`bare_node_main` runs beside it (started once the node has sent
    its first /diagnostics status, which it is handed to publish alike), fed by the same
    publications and measured over the same intervals. Returns the node's CPU and wall time
    [s] (in total and per round, with the bare node's CPU), the latencies [s], the odometry
    messages received (the bare node's on ``bare/odom``) and the setup line."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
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
    bare: Optional[subprocess.Popen] = None
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("trackdyn_bench", context=ctx)
    pending: list[float] = []
    latencies: list[float] = []
    received = [0, 0]          # odom messages of the node, of the bare node
    diagnostics: list[Any] = []

    def on_odom(_msg) -> None:
        now = time.perf_counter()
        received[0] += 1
        latencies.extend(now - t for t in pending)
        pending.clear()

    def on_bare_odom(_msg) -> None:
        received[1] += 1

    def on_diagnostics(msg: Any) -> None:
        if msg.status and not diagnostics:
            diagnostics.append(msg)

    node.create_subscription(Odometry, "odom", on_odom, 50)
    node.create_subscription(Odometry, "bare/odom", on_bare_odom, 50)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    left = node.create_publisher(Float64, "left_sprocket_speed", 10)
    right = node.create_publisher(Float64, "right_sprocket_speed", 10)
    reference = node.create_publisher(Odometry, "reference/odom", 10)
    imu = node.create_publisher(Imu, "imu/data", 10)
    imu_msg = Imu()
    pose = [0.0, 0.0, 0.0]
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)

    def wait_for(what: str, ready: Callable[[], bool]) -> None:
        deadline = time.monotonic() + 120.0
        while not ready():
            if proc.poll() is not None or (bare is not None and bare.poll() is not None) \
                    or time.monotonic() > deadline:
                raise RuntimeError(f"{what} did not start")
            executor.spin_once(timeout_sec=0.05)

    try:
        wait_for("the node", lambda: left.get_subscription_count() >= 1)
        if beside_bare:
            wait_for("the node's /diagnostics", lambda: bool(diagnostics))
            bare_env = dict(env, **{BARE_DIAGNOSTICS_ENV: _diagnostics_json(diagnostics[0])})
            bare = subprocess.Popen(
                [sys.executable, "-c", "from trackdyn_odom.ros.tools.bench import "
                 "bare_node_main; bare_node_main()", "--ros-args",
                 "-r", "odom:=bare/odom", "-r", "odom_kinematic:=bare/odom_kinematic"],
                env=bare_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            wait_for("the bare rclpy node", lambda: left.get_subscription_count() >= 2
                     and received[1] > 0)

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
        received[:] = [0, 0]
        per_round = []
        for _ in range(max(1, rounds)):
            cpu0 = _tree_cpu_s(proc.pid)
            bare0 = _proc_cpu_s(bare.pid) if bare is not None else 0.0
            wall0 = time.monotonic()
            drive(seconds / max(1, rounds), record=True)
            per_round.append({"cpu_s": _tree_cpu_s(proc.pid) - cpu0,
                              "bare_cpu_s": (_proc_cpu_s(bare.pid) - bare0
                                             if bare is not None else 0.0),
                              "wall_s": time.monotonic() - wall0})
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        for p in (proc, bare):
            if p is not None:
                _stop(p)
    n = len(per_round)
    return {
        "setup": f"node process at 100 Hz (wall clock), left/right inputs at {input_hz:g} Hz, "
                 f"{seconds:g} s measured" + (f" in {n} rounds" if n > 1 else "")
                 + (", adapting to a 10 Hz reference (window 60 s, "
                    "period 5 s), fit worker included" if adapt else "")
                 + (f", heading from a gyro at {gyro_hz:g} Hz" if gyro_hz > 0 else "")
                 + (", a bare rclpy node beside it" if beside_bare else ""),
        "cpu_s": sum(r["cpu_s"] for r in per_round),
        "wall_s": sum(r["wall_s"] for r in per_round), "rounds": per_round,
        "latencies": np.asarray(latencies), "received": received[0],
        "bare_received": received[1]}

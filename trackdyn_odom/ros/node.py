"""The rclpy odometry node: sprocket speeds in, dynamics and kinematic nav_msgs/Odometry out.

``ros2 run trackdyn_odom node --ros-args --params-file config/sand.yaml`` (a pip install runs
the same as ``trackdyn-odom node --ros-args ...``). A thin shell around
:class:`trackdyn_odom.model.stepping.FixedRateStepper`, which holds the models, their
covariances and the timing rules.

Topics (REP-103/105; pose in ``odom_frame``, twist in ``base_frame``):

* in: ``left_sprocket_speed``, ``right_sprocket_speed`` (std_msgs/Float64, ``input_unit`` m/s
  or rad/s) or, with ``input: joint_states``, ``joint_states`` (sensor_msgs/JointState, joints
  ``left_joint``/``right_joint``, velocity [rad/s] or position [rad]); sensor-data QoS (best
  effort, depth ``input_queue_size``), so reliable and best-effort publishers both connect;
* out: ``odom`` (dynamics model), ``odom_kinematic`` (baseline), nav_msgs/Odometry with the
  propagated pose covariance; ``/tf`` (tf2_msgs/TFMessage, with ``publish_tf``);
  ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, one status named after the node);
* service ``~/reset`` (std_srvs/Trigger): both models back to the origin, at rest;
* with a terrain library (``terrain_files``): the ``terrain`` parameter writable at runtime,
  ``terrain_topic`` (std_msgs/String) with ``terrain_select: topic``, and ``imu_topic`` and
  ``reference_topic`` with ``terrain_select: auto`` (:mod:`.terrain`).
"""
from __future__ import annotations

import os
import sys
from typing import TYPE_CHECKING, Any, Optional, Sequence

from .shutdown import StopRequest

if TYPE_CHECKING:
    from .odometry import OdometryNode, StartupError  # noqa: F401

HELP = """\
usage: {prog} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file YAML ...] ...]

The trackdyn_odom odometry node: the steering dynamics model and the kinematic baseline,
stepped at rate_hz from the two sprocket speeds, published as nav_msgs/Odometry.

topics:
  in   left_sprocket_speed, right_sprocket_speed (std_msgs/Float64), or joint_states
       (sensor_msgs/JointState) with input:=joint_states
  out  odom (dynamics model), odom_kinematic (kinematic baseline), /diagnostics,
       /tf with publish_tf:=true
  srv  ~/reset (std_srvs/Trigger)

Every parameter is set at start-up with -p or a params file (the files in the package's
config/ directory, or one written by `trackdyn-odom calibrate`) and is read-only but one:
`terrain`, the active terrain of the library terrain_files (ros2 param set /trackdyn_odom
terrain NAME switches both models at the next step; see doc/terrains.md). Unknown names and
values out of range are refused with one line and exit status 2. A params file applies as
rcl reads it: under /**, trackdyn_odom, /ns/trackdyn_odom or /**/trackdyn_odom (the shipped
and written files use /**, any name and namespace); a file with no entry for the node is
refused. `trackdyn-odom warmup` once after installing makes the first start warm.

node parameters (name = default [unit]):
{node_params}

model parameters: vehicle.*, terrain.*, model.*, kinematic.* (see doc/parameters.md or
`ros2 param describe`); {n_model} in all.
"""


#: without rclpy (a pip install without the ros extra, ROS not sourced): one line, exit 2
NO_RCLPY = ("rclpy is not importable: source /opt/ros/jazzy/setup.bash on a ROS machine, or "
            "pip install 'trackdyn_odom[ros]' (the ROS 2 Jazzy wheels) on one without ROS")


def usage(prog: str) -> str:
    """The node's ``--help`` text (parameters from the spec)."""
    from ..model.parameters import MODEL_SPECS, NODE_SPECS

    lines = [f"  {s.name} = {s.doc_default()} [{s.unit}]" for s in NODE_SPECS]
    return HELP.format(prog=prog, node_params="\n".join(lines), n_model=len(MODEL_SPECS))


def __getattr__(name: str) -> Any:
    """``OdometryNode`` and ``StartupError`` live in :mod:`.odometry`, imported on first use, so
    that importing this module (``--help``, the signal handlers) does not load rclpy."""
    if name in ("OdometryNode", "StartupError"):
        from . import odometry

        return getattr(odometry, name)
    raise AttributeError(name)


def _executor():
    """rclpy's EventsExecutor (3.7 % of a core at 100 Hz with 50 Hz inputs here, against 9.7 %
    for the SingleThreadedExecutor, whose wait-set rebuilds dominate); it is experimental in
    Jazzy, so TRACKDYN_ODOM_EXECUTOR=single selects the SingleThreadedExecutor."""
    from rclpy.executors import SingleThreadedExecutor

    if os.environ.get("TRACKDYN_ODOM_EXECUTOR", "events") != "single":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:
            pass
    return SingleThreadedExecutor()


def _user_args(args: Sequence[str]) -> list[str]:
    """The arguments outside ``--ros-args ... [--]`` sections (the node takes none but -h)."""
    out, in_ros = [], False
    for a in args:
        if a == "--ros-args":
            in_ros = True
        elif a == "--" and in_ros:
            in_ros = False
        elif not in_ros:
            out.append(a)
    return out


def _error(message: str) -> int:
    from ..model.parameters import NODE_NAME

    print(f"[{NODE_NAME}] error: {message}", file=sys.stderr)
    return 2


def main(args: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``ros2 run trackdyn_odom node`` and ``trackdyn-odom node``."""
    stop = StopRequest.install()          # first: a signal from here on is a clean stop
    argv = list(args) if args is not None else list(sys.argv)
    prog = os.path.basename(argv[0]) if argv else "node"
    user = _user_args(argv[1:])
    if any(a in ("-h", "--help") for a in user):
        try:
            print(usage(prog), flush=True)
        except BrokenPipeError:          # `--help | head`: the reader left, nothing to say
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if user:
        return _error(f"unknown argument {user[0]!r} (node arguments go after --ros-args; "
                      "see --help)")
    try:
        import rclpy  # noqa: F401  (the params check below declares with it)
    except ImportError:
        return _error(NO_RCLPY)
    from ..model.parameters import ParameterError
    from .params import check_params_files

    try:
        files = [name for name, _ in check_params_files(argv)]
    except ParameterError as exc:
        return _error(str(exc))
    from rclpy.utilities import remove_ros_args

    try:
        remove_ros_args(argv)          # rcl's own check of the ROS arguments, without a log
    except Exception as exc:           # RCLInvalidROSArgsError: one message
        text = str(exc).strip().splitlines()
        return _error(f"invalid ROS arguments ({text[0] if text else type(exc).__name__})")
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:        # rcl's argument errors (RCLError) arrive as one message
        text = str(exc).strip().splitlines()
        return _error(f"invalid ROS arguments ({text[0] if text else type(exc).__name__})")
    from .odometry import OdometryNode, StartupError

    node = None
    try:
        if not stop.requested:
            node = OdometryNode(params_files=files)
    except StartupError as exc:
        rclpy.try_shutdown()
        return _error(str(exc))
    except ExternalShutdownException:
        rclpy.try_shutdown()
        return 0
    if node is None:                      # stopped while starting
        rclpy.try_shutdown()
        return 0
    executor = _executor()
    executor.add_node(node)
    try:
        while rclpy.ok() and not stop.requested:
            executor.spin_once(timeout_sec=0.2)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

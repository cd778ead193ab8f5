"""Bring up the trackdyn_odom node (installed as share/trackdyn_odom/launch/).

    ros2 launch trackdyn_odom trackdyn_odom.launch.py \
        params_file:=/path/to/vehicle.yaml namespace:=ugv1 use_sim_time:=true \
        left_speed_topic:=/ugv1/left_track/speed right_speed_topic:=/ugv1/right_track/speed

``params_file`` (default: config/node_example.yaml, the node's own parameters beside the
paper's vehicle) may be keyed ``/**:`` or ``/**/trackdyn_odom:`` to apply in any namespace
(the files in config/ and the ones `trackdyn-odom calibrate` writes are keyed ``/**:``).
``use_sim_time``, when given, is handed over as a dict, which launch_ros writes to a temporary
params file keyed with the node's full name, after every other file; when it is not given the
node takes it from what comes before: a parent launch file's ``SetParameter(name=
'use_sim_time', ...)``, the params file, else rcl's default (false). (A default of ``false``
here would be passed last and override a parent's sim time, as it did before.) The
inputs are remapped: the two sprocket-speed topics, or ``joint_states_topic`` with ``input:
joint_states`` in the params file.

This runs the installed ``lib/trackdyn_odom/node``: a colcon install has it, and so has a pip
install of the package (a launcher that runs ``trackdyn-odom node``), provided the pip
environment's prefix is on ``AMENT_PREFIX_PATH`` (see the README, "Launch").
"""
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

#: (name, default, description) of every launch argument
ARGUMENTS = [
    ("params_file", PathJoinSubstitution([FindPackageShare("trackdyn_odom"), "config",
                                          "node_example.yaml"]),
     "ROS parameter file: the vehicle, its terrain and the node's settings"),
    ("namespace", "", "namespace of the node (and of its relative topics)"),
    ("node_name", "trackdyn_odom", "name of the node"),
    ("use_sim_time", "", "true: run on /clock (a bag played with --clock); empty: as a parent's "
     "SetParameter or the params file say, else false"),
    ("left_speed_topic", "left_sprocket_speed", "left sprocket speed (std_msgs/Float64)"),
    ("right_speed_topic", "right_sprocket_speed", "right sprocket speed (std_msgs/Float64)"),
    ("joint_states_topic", "joint_states", "sensor_msgs/JointState, with input: joint_states"),
]


def _node(context: LaunchContext) -> list[Node]:
    """The node, with ``use_sim_time`` among its parameters only when the argument is given."""
    config = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    parameters: list = [config["params_file"]]
    if config["use_sim_time"].perform(context).strip():
        parameters.append({"use_sim_time": ParameterValue(config["use_sim_time"],
                                                          value_type=bool)})
    return [Node(
        package="trackdyn_odom",
        executable="node",
        name=config["node_name"],
        namespace=config["namespace"],
        output="screen",
        parameters=parameters,
        remappings=[("left_sprocket_speed", config["left_speed_topic"]),
                    ("right_sprocket_speed", config["right_speed_topic"]),
                    ("joint_states", config["joint_states_topic"])],
    )]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + [OpaqueFunction(function=_node)])

"""Bring up the trackdyn_odom node (installed as share/trackdyn_odom/launch/).

    ros2 launch trackdyn_odom trackdyn_odom.launch.py \
        params_file:=/path/to/vehicle.yaml namespace:=ugv1 use_sim_time:=true \
        left_speed_topic:=/ugv1/left_track/speed right_speed_topic:=/ugv1/right_track/speed

``params_file`` (default: config/node_example.yaml, the node's own parameters beside the
paper's vehicle) may be keyed ``/**:`` or ``/**/trackdyn_odom:`` to apply in any namespace
(the files in config/ and the ones `trackdyn-odom calibrate` writes are keyed ``/**:``).
``use_sim_time`` is handed over as a dict, which launch_ros writes to a temporary params file
keyed with the node's full name. The inputs are remapped: the two sprocket-speed topics, or
``joint_states_topic`` with ``input: joint_states`` in the params file.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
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
    ("use_sim_time", "false", "run on /clock (a bag played with --clock)"),
    ("left_speed_topic", "left_sprocket_speed", "left sprocket speed (std_msgs/Float64)"),
    ("right_speed_topic", "right_sprocket_speed", "right sprocket speed (std_msgs/Float64)"),
    ("joint_states_topic", "joint_states", "sensor_msgs/JointState, with input: joint_states"),
]


def generate_launch_description() -> LaunchDescription:
    config = {name: LaunchConfiguration(name) for name, _, _ in ARGUMENTS}
    node = Node(
        package="trackdyn_odom",
        executable="node",
        name=config["node_name"],
        namespace=config["namespace"],
        output="screen",
        parameters=[config["params_file"],
                    {"use_sim_time": ParameterValue(config["use_sim_time"], value_type=bool)}],
        remappings=[("left_sprocket_speed", config["left_speed_topic"]),
                    ("right_sprocket_speed", config["right_speed_topic"]),
                    ("joint_states", config["joint_states_topic"])],
    )
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS] + [node])

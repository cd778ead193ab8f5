<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>trackdyn_odom</name>
  <version>0.1.0</version>
  <description>
    Odometry for tracked vehicles from the two sprocket speeds with a steering dynamics model
    (track shear, per-road-wheel pressure, load transfer, track tension, 3-DOF motion; Jia et al.
    2024), published as nav_msgs/Odometry beside a kinematic differential-drive baseline.
  </description>
  <maintainer email="maintainers@trackdyn-odom.invalid">trackdyn_odom maintainers</maintainer>
  <license>Apache-2.0</license>
  <!-- on the maintainer address's domain: .invalid is reserved (RFC 2606) and resolves
       nowhere, so no entry points at a site that is not the project's; publishing the package
       means replacing that one domain here (setup.py reads these entries) -->
  <url type="website">https://trackdyn-odom.invalid/trackdyn_odom</url>
  <url type="repository">https://trackdyn-odom.invalid/trackdyn_odom.git</url>
  <url type="bugtracker">https://trackdyn-odom.invalid/trackdyn_odom/issues</url>

  <!-- ROS: the node (rclpy) and the messages it uses -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <!-- Python: the models, the bag tools, calibration and plots, by their rosdistro keys;
       only mcap (tests) has none: resource/rosdep.yaml gives a pip rule for it (README,
       "Installing on a ROS 2 Jazzy machine") -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- tests (colcon test / pytest): hypothesis, the mcap readers, colcon itself, and the
       generators that build a message package in test_node_tf.py when tf2_msgs is missing -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-mcap-pip</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>ament_cmake</test_depend>
  <test_depend>rosidl_default_generators</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

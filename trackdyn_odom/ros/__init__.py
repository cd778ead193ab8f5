"""The ROS 2 shell: the odometry node, and in :mod:`.tools` the bag player and recorder, the
demo and the node benchmark. The only code of the package that imports rclpy; it builds on
:mod:`trackdyn_odom.model` (and on :mod:`trackdyn_odom.tools` for bag files).

Submodules are imported on demand (``from trackdyn_odom.ros.node import OdometryNode``), so
that importing the package does not start rclpy.
"""

__all__ = ["node", "odometry", "params", "shutdown", "tools"]

"""Bag and parameter-file I/O: rosbag2 in and out (``bagio``), ROS 2 parameter YAML and
``--set`` overrides (``paramfile``), ROS 2's naming rules for them (``rosnames``), files
written whole or not at all (``files``), and the files the package ships (``resources``).
Imports nothing else of tools/."""

__all__ = ["bagio", "files", "paramfile", "resources", "rosnames"]

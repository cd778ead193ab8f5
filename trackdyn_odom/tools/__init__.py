"""Offline tools around the models: bag I/O, scenarios, replay and metrics, calibration,
offline simulation, parameter files and benchmarks. No rclpy: these run without a ROS graph.

Import the submodule you need (``from trackdyn_odom.tools.bagio import read_bag``); the
package itself imports none of them, so that each tool pays only for its own dependencies
(rosbags, scipy, matplotlib).
"""

__all__ = ["bagio", "bench", "calibration", "evaluation", "paramfile", "resources",
           "scenario_bags", "scenarios", "simulate"]

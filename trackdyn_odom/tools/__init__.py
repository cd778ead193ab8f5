"""Offline tools around the models, one subpackage per concern. No rclpy: these run without
a ROS graph.

Imports go one way, each subpackage using only those before it:

``io``
    rosbag2 and parameter-file I/O, files written whole, the files the package ships.
``simulation``
    Track-speed scenarios, synthetic scenario bags, the CSV simulator.
``metrics``
    Replay of a bag through the node's stepping code, the paper's metrics, plots.
``fitting``
    Calibration (least squares), cross-validation, truth latency, the gyro's offline twin.
``adaptation``
    Online calibration while a reference is available, and its offline outage protocol.
``evaluation``
    The ``evaluate`` comparison (calibrate every model on train bags, report on test bags)
    and the benchmarks.

(Evaluation and its metrics are one concern in two subpackages: the fits score themselves
with the metrics, and the comparison runs the fits.)

Import the module you need (``from trackdyn_odom.tools.io.bagio import read_bag``); no
package imports its modules, so that each tool pays only for its own dependencies (rosbags,
scipy, matplotlib).
"""

#: the subpackages, in import order
__all__ = ["io", "simulation", "metrics", "fitting", "adaptation", "evaluation"]

"""rclpy-based tools around the node, apart from the node's own modules: ``player`` (``play``
and ``record``), ``demo`` (calibrate, play a bag into the node, score its odometry) and
``bench`` (the node process's CPU and latency, part of ``bench``). They run the node as a
process of its own and build on :mod:`trackdyn_odom.tools` (the offline tools); the node's
modules never import them.

Submodules are imported on demand, as in :mod:`trackdyn_odom.ros`.
"""

__all__ = ["bench", "demo", "player"]

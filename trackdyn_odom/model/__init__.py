"""The odometry models: parameters, numba kernels, stateful models and fixed-rate stepping.

Pure computation: no ROS, no files, no bag or YAML formats (those are in
:mod:`trackdyn_odom.tools` and :mod:`trackdyn_odom.ros`, which import this package, never the
other way round).

* :mod:`.parameters` — the one specification of every parameter (model and node);
* :mod:`.dynamics` — the steering dynamics kernels (doc/model.md 4-6) and their integrator;
* :mod:`.kinematics` — the kinematic baseline kernel (doc/model.md 3);
* :mod:`.models` — :class:`DynamicsModel` and :class:`KinematicModel`, one stepping interface;
* :mod:`.stepping` — :class:`FixedRateStepper`, timestamped samples to fixed steps (node and
  replay share it).
"""
from .models import DynamicsModel, KinematicModel, OdometryModel
from .parameters import NodeSettings, ParameterError, Parameters, Spec
from .stepping import NS, AdvanceResult, FixedRateStepper

__all__ = ["AdvanceResult", "DynamicsModel", "FixedRateStepper", "KinematicModel", "NS",
           "NodeSettings", "OdometryModel", "ParameterError", "Parameters", "Spec"]

"""ROS 2's naming rules, as the parameter files, the CLI and the node apply them: the names
ROS defines for every node (``use_sim_time``, ``qos_overrides.*``) with the values rclpy
honours, and the validity of a topic name (rcl's rules).

Pure Python, no rclpy: the offline loader (:mod:`.paramfile`) refuses what the node would, on
a machine without ROS too. The rules live here, not in :mod:`trackdyn_odom.model.parameters`,
so that the model stays free of ROS: a spec says only that its value names a topic
(``Spec.topic``), and this module attaches :func:`topic_name_problem` as the model's check of
such values when it is imported (:func:`trackdyn_odom.model.parameters.attach_topic_check`).
The dependency points from the tools to the model, never back; every reader of user values
(the loader, hence the CLI and the node) imports this module first.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional

from ...model.parameters import ParameterError, attach_topic_check

__all__ = ["ROS_KEYS", "ROS_PREFIXES", "QOS_OVERRIDE_CHOICES", "QOS_DEPTH_MAX", "is_ros_name",
           "check_ros_value", "topic_name_problem", "without_ros_names"]

#: Keys a ROS parameter file may carry that the package itself does not define.
ROS_KEYS = frozenset({"use_sim_time", "start_type_description_service"})
#: ROS-defined parameters of every node beside :data:`ROS_KEYS`: rclpy's QoS overrides
#: (``qos_overrides./topic.publisher.reliability``), accepted under any key
ROS_PREFIXES = ("qos_overrides.",)


def is_ros_name(name: str) -> bool:
    """A name ROS defines for every node (``use_sim_time``, ``qos_overrides.*``, ...)."""
    return name in ROS_KEYS or name.startswith(ROS_PREFIXES)


def without_ros_names(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` without the names ROS defines (:func:`is_ros_name`): what is left is for
    :meth:`~trackdyn_odom.model.parameters.NodeSettings.from_values`."""
    return {name: value for name, value in values.items() if not is_ros_name(name)}


#: the values rclpy takes for the QoS policies this node lets be overridden
#: (QoSOverridingOptions.with_default_policies(): history, depth, reliability), by rclpy's
#: enums (rclpy/qos.py, Jazzy), lower case; "unknown" is a member there but no policy
QOS_OVERRIDE_CHOICES = {"history": ("keep_last", "keep_all", "system_default"),
                        "reliability": ("reliable", "best_effort", "best_available",
                                        "system_default")}
#: the depth a QoS override may give: as input_queue_size, a queue that fits in memory
QOS_DEPTH_MAX = 10000


def check_ros_value(name: str, value: Any) -> None:
    """Raise ParameterError (one line) for a value of a ROS-defined parameter that rclpy would
    not honour: ``use_sim_time`` and ``start_type_description_service`` must be bools (rclpy
    logs an error for ``"true"`` or ``1`` and runs on the system clock), a QoS override's
    ``history``/``reliability`` one of rclpy's policy names, its ``depth`` a whole number in
    [0, QOS_DEPTH_MAX] (rclpy raises a traceback for the rest). Overrides of other policies
    are not declared by the node and only warned about."""
    if name in ROS_KEYS:
        if not isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r}: expected true or false (unquoted)")
        return
    if not name.startswith("qos_overrides."):
        return
    policy = name.rsplit(".", 1)[-1]
    if policy in QOS_OVERRIDE_CHOICES:
        choices = QOS_OVERRIDE_CHOICES[policy]
        if not isinstance(value, str) or value.lower() not in choices:
            raise ParameterError(f"{name} = {value!r}: must be one of {', '.join(choices)}")
    elif policy == "depth":
        if isinstance(value, bool) or not isinstance(value, int) \
                or not 0 <= value <= QOS_DEPTH_MAX:
            raise ParameterError(f"{name} = {value!r}: expected a whole number in "
                                 f"[0, {QOS_DEPTH_MAX}]")


#: the substitutions rcl expands in a topic name (rcl_expand_topic_name) that are valid in
#: every namespace: ``{ns}``/``{namespace}`` make a '//' after a '/' and a trailing '/' in the
#: root namespace, and at the start they say what a relative name says
_TOPIC_SUBSTITUTIONS = frozenset({"node"})


def topic_name_problem(name: str) -> Optional[str]:
    """What makes ``name`` no ROS topic name, or None: rcl's rules for a topic name
    (rcl_validate_topic_name: ASCII letters, digits, ``_``, ``/``, a leading ``~`` followed by
    ``/``, the ``{node}`` substitution, no token starting with a digit, no trailing ``/``) and
    for the expanded one (rmw_validate_full_topic_name: no ``//``), in any namespace: a name
    accepted here is valid wherever the node runs. Re-implemented from rcl 9.2 (Jazzy) and
    checked against rclpy in test_param_verdicts.py."""
    if not name:
        return "empty"
    if name.endswith("/"):
        return "ends with '/'"
    if "//" in name:
        return "'//' (an empty name token)"
    depth, start = 0, 0
    for i, c in enumerate(name):
        if c.isascii() and (c.isalnum() or c == "_"):
            continue
        if c == "/" and not depth:
            continue
        if c == "~" and i == 0:
            continue
        if c == "{" and not depth:
            depth, start = 1, i
            continue
        if c == "}" and depth:
            depth = 0
            if name[start + 1:i] in ("ns", "namespace"):
                return (f"{name[start:i + 1]} is not valid in every namespace; a relative "
                        "name is in the node's namespace already")
            if name[start + 1:i] not in _TOPIC_SUBSTITUTIONS:
                return f"unknown substitution {name[start:i + 1]!r}"
            continue
        return f"{c!r} at {i}" + (" (inside a substitution)" if depth else "")
    if depth:
        return f"unmatched '{{' at {start}"
    if name.startswith("~") and len(name) > 1 and name[1] != "/":
        return "'~' not followed by '/'"
    for token in name.lstrip("~").split("/"):
        if token[:1].isdigit():
            return f"the name token {token!r} starts with a digit"
    return None


attach_topic_check(topic_name_problem)

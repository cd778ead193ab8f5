"""ROS parameter declarations generated from the parameter spec (:mod:`..model.parameters`).

Every model and node parameter is declared read-only (but ``terrain``, see
:mod:`.terrain`), with its real type (lists as
DOUBLE_ARRAY, also when their default is "computed"), its description and its range, so
``ros2 param describe`` shows what doc/parameters.md shows. Values are then checked by the
same :meth:`Spec.coerce` the YAML loader uses: one rule, one message.

Names that no spec defines are refused (:func:`refuse_unknown`), from ``-p`` and from params
files alike, so that a mistyped calibrated key cannot silently run on its default; params files
are checked before rcl parses them (:func:`check_params_files`), so a missing, binary or
malformed file gives one line instead of rcl's error and a traceback.
"""
from __future__ import annotations

import sys
from typing import Any, Iterable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..model.parameters import (MODEL_SPECS, NODE_SPECS, RUNTIME_WRITABLE, ParameterError, Spec,
                                did_you_mean)
from ..tools.io.paramfile import parameter_sections
from ..tools.io.rosnames import ROS_KEYS, check_ros_value, is_ros_name

__all__ = ["StartupError", "check_params_files", "declare_all", "descriptor", "params_files",
           "refuse_unknown", "ros_parameters"]

class StartupError(Exception):
    """Configuration the node cannot honour: one line, exit status 2."""


#: every name the node accepts: the spec's and the standard ROS ones
KNOWN_NAMES = frozenset(s.name for s in MODEL_SPECS + NODE_SPECS) | ROS_KEYS

_FLOAT_MAX = sys.float_info.max
_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
          str: Parameter.Type.STRING, tuple: Parameter.Type.DOUBLE_ARRAY,
          list: Parameter.Type.STRING_ARRAY}


def descriptor(spec: Spec) -> ParameterDescriptor:
    """Descriptor with the spec's type, description and range; read-only but for
    :data:`RUNTIME_WRITABLE` (``terrain``)."""
    d = ParameterDescriptor(description=spec.description(),
                            read_only=spec.name not in RUNTIME_WRITABLE,
                            type=_TYPES[spec.kind].value)
    lo, hi = spec.lower, spec.upper
    if spec.kind is int:
        d.integer_range = [IntegerRange(from_value=int(lo if lo is not None else 0),
                                        to_value=int(hi if hi is not None else 2**31 - 1),
                                        step=1)]
    elif spec.kind is float and (lo is not None or hi is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=float(lo) if lo is not None else -_FLOAT_MAX,
            to_value=float(hi) if hi is not None else _FLOAT_MAX, step=0.0)]
    return d


def _given_value(node: Node, name: str) -> Any:
    """The value a parameter file or ``-p`` gave for ``name``, whatever its type (public API:
    a dynamically typed declaration reads the override, then is taken back)."""
    value = node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(name)
    return value


def _declare(node: Node, spec: Spec) -> Any:
    default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
    try:
        if default is None or default == []:   # typed, uninitialised: None unless given
            return node.declare_parameter(spec.name, _TYPES[spec.kind], descriptor(spec)).value
        return node.declare_parameter(spec.name, default, descriptor(spec)).value
    except InvalidParameterValueException:
        given = _given_value(node, spec.name)
        spec.coerce(given)     # raises with the spec's own words; else the range below did
        raise ParameterError(f"{spec.name} = {given!r}: out of range [{spec.bounds_text()}]") \
            from None
    except InvalidParameterTypeException:
        given = _given_value(node, spec.name)
        value = spec.coerce(given)    # YAML writes 13000 for 13000.0: whole numbers are fine
        value = list(value) if isinstance(value, tuple) else value
        return node.declare_parameter(spec.name, value, descriptor(spec),
                                      ignore_override=True).value


def declare_all(node: Node) -> tuple[dict[str, Any], dict[str, Any]]:
    """Declare every model and node parameter on ``node``.

    Returns ``(model values, node values)`` keyed by name, as given (lists for arrays, None
    for an unset computed default). Raises ParameterError with one line for a value of the
    wrong type or out of range.
    """
    model = {s.name: _declare(node, s) for s in MODEL_SPECS}
    settings = {s.name: _declare(node, s) for s in NODE_SPECS}
    return model, settings


def refuse_unknown(node: Node, foreign: Iterable[str] = ()) -> dict[str, Any]:
    """Raise ParameterError naming the first given parameter that no spec defines, or a
    ROS-defined one (``use_sim_time``, ``qos_overrides.*``) with a value rclpy would not honour
    (:func:`check_ros_value`: rclpy logs an error and runs on the system clock, or raises a
    traceback when it creates the publisher); returns ``{name: value}`` of the names given.

    ``node`` must have been created with ``automatically_declare_parameters_from_overrides``
    (the public way to see every name given by ``-p`` and params files); the declarations made
    that way are taken back here, so that :func:`declare_all` declares them with their specs
    (and rclpy the ``qos_overrides.*`` with the entities they are for). ``foreign`` are names
    of other nodes that a shared key (``/**``) of a params file gave: they are taken back too.
    """
    names = node.list_parameters([], 0).names
    skip = frozenset(foreign)
    unknown = sorted(n for n in names if n not in KNOWN_NAMES and not is_ros_name(n)
                     and n not in skip)
    if unknown:
        name = unknown[0]
        raise ParameterError(f"'{name}': unknown name" + did_you_mean(name) + (
            f" (and {len(unknown) - 1} more: {', '.join(unknown[1:4])})"
            if len(unknown) > 1 else "") + ", it would be ignored; check -p and the params file")
    given = {name: node.get_parameter(name).value for name in names}
    for name in names:
        if is_ros_name(name):
            check_ros_value(name, given[name])
    for name in names:
        if name not in ROS_KEYS:
            node.undeclare_parameter(name)
    return given


def params_files(args: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths of a command line (inside ``--ros-args`` sections)."""
    files, in_ros, i = [], False, 0
    while i < len(args):
        a = args[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--" and in_ros:
            in_ros = False
        elif in_ros and a == "--params-file":
            if i + 1 < len(args):
                files.append(args[i + 1])
            i += 1
        i += 1
    return files


def check_params_files(args: Sequence[str]) -> list[tuple[str, dict[str, dict[str, Any]]]]:
    """The sections of each ``--params-file`` of ``args`` (:func:`parameter_sections`, the
    reader of the offline tools), read before rcl parses them: a missing, binary or malformed
    file, or one rcl would spend minutes on (aliases), raises ParameterError with one line."""
    return [(name, parameter_sections(name)) for name in params_files(args)]


def ros_parameters(node: Node) -> dict[str, Any]:
    """The node's ROS-defined parameters a params file may give: ``use_sim_time`` and the
    ``qos_overrides.*`` rclpy declared for its publishers and subscriptions (their values in
    force), for a file the node writes (``~/save_parameters``) to run it the same way."""
    names = ["use_sim_time"] + sorted(node.list_parameters(["qos_overrides"], 0).names)
    return {name: node.get_parameter(name).value for name in names
            if node.has_parameter(name)}

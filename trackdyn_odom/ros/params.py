"""ROS parameter declarations generated from the parameter spec (:mod:`..model.parameters`).

Every model and node parameter is declared read-only, with its real type (lists as
DOUBLE_ARRAY, also when their default is "computed"), its description and its range, so
``ros2 param describe`` shows what the README's tables show. Values are then checked by the
same :meth:`Spec.coerce` the YAML loader uses: one rule, one message.
"""
from __future__ import annotations

import sys
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..model.parameters import MODEL_SPECS, NODE_SPECS, ParameterError, Spec

__all__ = ["declare_all", "descriptor"]

_FLOAT_MAX = sys.float_info.max
_TYPES = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
          str: Parameter.Type.STRING, tuple: Parameter.Type.DOUBLE_ARRAY}


def descriptor(spec: Spec) -> ParameterDescriptor:
    """Read-only descriptor with the spec's type, description and range."""
    d = ParameterDescriptor(description=spec.description(), read_only=True,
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
        if default is None:   # typed, uninitialised: None unless the user gives a value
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

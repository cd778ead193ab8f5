"""ROS parameter declarations generated from the parameter spec (:mod:`..model.parameters`).

Every model and node parameter is declared read-only, with its real type (lists as
DOUBLE_ARRAY, also when their default is "computed"), its description and its range, so
``ros2 param describe`` shows what the README's tables show. Values are then checked by the
same :meth:`Spec.coerce` the YAML loader uses: one rule, one message.

Names that no spec defines are refused (:func:`refuse_unknown`), from ``-p`` and from params
files alike, so that a mistyped calibrated key cannot silently run on its default; params files
are checked before rcl parses them (:func:`check_params_files`), so a missing, binary or
malformed file gives one line instead of rcl's error and a traceback.
"""
from __future__ import annotations

import difflib
import sys
from pathlib import Path
from typing import Any, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..model.parameters import MODEL_SPECS, NODE_SPECS, ROS_KEYS, ParameterError, Spec

__all__ = ["check_params_files", "declare_all", "descriptor", "params_files", "refuse_unknown"]

#: every name the node accepts: the spec's and the standard ROS ones
KNOWN_NAMES = frozenset(s.name for s in MODEL_SPECS + NODE_SPECS) | ROS_KEYS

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


def refuse_unknown(node: Node) -> None:
    """Raise ParameterError naming the first given parameter that no spec defines.

    ``node`` must have been created with ``automatically_declare_parameters_from_overrides``
    (the public way to see every name given by ``-p`` and params files); the declarations made
    that way are taken back here, so that :func:`declare_all` declares them with their specs.
    """
    names = node.list_parameters([], 0).names
    unknown = sorted(n for n in names if n not in KNOWN_NAMES)
    if unknown:
        name = unknown[0]
        close = difflib.get_close_matches(name, sorted(KNOWN_NAMES), n=1)
        more = f" (and {len(unknown) - 1} more: {', '.join(unknown[1:4])})" if len(unknown) > 1 \
            else ""
        raise ParameterError(f"'{name}': unknown name"
                             + (f" (did you mean '{close[0]}'?)" if close else "") + more
                             + ", it would be ignored; check -p and the params file")
    for name in names:
        if name in KNOWN_NAMES and name not in ROS_KEYS:
            node.undeclare_parameter(name)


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


def check_params_files(args: Sequence[str]) -> None:
    """Raise ParameterError (one line) for a params file rcl could not read or parse: missing,
    a directory, unreadable, binary, not YAML, or not a ROS parameter file."""
    import yaml
    from rclpy.parameter import parameter_dict_from_yaml_file

    for name in params_files(args):
        path = Path(name)
        if not path.exists():
            raise ParameterError(f"params file {name}: not found")
        if path.is_dir():
            raise ParameterError(f"params file {name}: is a directory")
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ParameterError(f"params file {name}: cannot be read ({exc.strerror})") \
                from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ParameterError(f"params file {name}: not a text file (binary?)") from None
        if "\x00" in text:
            raise ParameterError(f"params file {name}: not a text file (binary?)")
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            where = getattr(exc, "problem_mark", None)
            line = f" (line {where.line + 1})" if where is not None else ""
            raise ParameterError(f"params file {name}: not valid YAML{line}") from None
        if doc is None:
            continue                          # empty: rcl accepts it, nothing is set
        if not isinstance(doc, dict):
            raise ParameterError(f"params file {name}: not a ROS parameter file (expected "
                                 "'node_name: ros__parameters: ...')")
        try:
            parameter_dict_from_yaml_file(str(path))
        except Exception as exc:     # rclpy raises RuntimeError, TypeError, ... by content
            lines = str(exc).strip().splitlines()
            raise ParameterError(f"params file {name}: not a ROS parameter file "
                                 f"({lines[0] if lines else type(exc).__name__})") from None

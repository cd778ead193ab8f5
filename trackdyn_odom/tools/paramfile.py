"""ROS 2 parameter YAML files and ``--set`` overrides, checked against the parameter spec.

A parameter file is a ROS 2 parameter YAML::

    trackdyn_odom:
      ros__parameters:
        vehicle: {mass_kg: 13000.0, ...}
        terrain: {...}
        model: {...}
        rate_hz: 100.0          # node parameters, plain names

Nested or dotted keys are both accepted, and ``/**`` or ``/trackdyn_odom`` work as the node key.
Anything malformed is refused with one :class:`ParameterError` naming the key and the value.

Hostile files are refused before they cost time or memory (:func:`safe_yaml`): more than
:data:`MAX_YAML_BYTES`, bytes that are not UTF-8, nesting deeper than :data:`MAX_YAML_DEPTH`,
aliases that expand to more than :data:`MAX_YAML_NODES` nodes (an "alias bomb" is a few hundred
bytes that expand to gigabytes), recursive aliases and duplicate keys (YAML says keys are
unique; PyYAML silently keeps the last one, so a typo'd copy would win unnoticed).
"""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .files import write_text_atomic
from ..model.parameters import (MODEL_SPEC_BY_NAME, NODE_NAME, NODE_SPEC_BY_NAME, ROS_KEYS,
                                ParameterError, Parameters, model_keys)

__all__ = ["read_ros_parameters", "load", "parse_assignments", "write_parameter_file",
           "safe_yaml", "read_yaml_file", "YamlRefused"]

MAX_YAML_BYTES = 1_000_000      # parameter files are a few kB; bag metadata a few tens
MAX_YAML_DEPTH = 64             # nesting levels (ROS parameter files use 3-4)
MAX_YAML_NODES = 100_000        # nodes after alias expansion


class YamlRefused(ValueError):
    """A YAML text refused by :func:`safe_yaml`; the message says why (no file name)."""


class _StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses deep nesting, duplicate keys and alias expansion beyond the
    limits (checked on the composed node graph, before anything is constructed)."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Optional[Node], index: Any) -> Node:
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise YamlRefused(f"nested deeper than {MAX_YAML_DEPTH} levels (line "
                                  f"{mark.line + 1})")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def get_single_node(self) -> Optional[Node]:
        node = super().get_single_node()
        if node is not None:
            _expanded_size(node, {}, 0)
        return node

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if not isinstance(key_node, ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise YamlRefused(f"duplicate key {_short(key)} (lines {seen[key]} and "
                                  f"{key_node.start_mark.line + 1})")
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


# -- scalars as rcl reads them --------------------------------------------------------------
#
# The node gets its parameter files from rcl (rcl_yaml_param_parser: libyaml events, then its
# own typing of every plain scalar), the tools from PyYAML (YAML 1.1), and the two disagreed:
# YAML 1.1 wants a dot in a float ('1e4' was a string here, 10000.0 for the node) and allows
# '13_000' as an int (a string for the node). So parameter files and --set values are typed
# here by rcl's rules (behaviour re-implemented from its documentation and observed output,
# and checked against the real parser in test_hostile.py); quoted or !!str scalars are
# strings, mapping keys are names.

_RCL_TRUE = frozenset("Y y yes Yes YES true True TRUE on On ON".split())
_RCL_FALSE = frozenset("N n no No NO false False FALSE off Off OFF".split())
#: rcl's YAML spellings of NaN and infinity (others, such as '+.nan', stay strings)
_RCL_SPECIAL = {v: math.nan for v in (".nan", ".NaN", ".NAN")} | {
    f"{sign}{v}": (-math.inf if sign == "-" else math.inf)
    for sign in ("", "+", "-") for v in (".inf", ".Inf", ".INF")}
_C_SPACE = " \t\n\v\f\r"
#: a whole C integer literal as strtoll(base 0) reads it: hex, octal (leading 0), decimal
_C_INT = re.compile(r"[+-]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
#: a whole C floating literal as strtod reads it: decimal, hex, inf/infinity, nan(...)
_C_DEC = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_C_HEX = re.compile(r"[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?")
_C_INF = re.compile(r"[+-]?(?:inf|infinity)", re.IGNORECASE)
_C_NAN = re.compile(r"[+-]?nan(?:\([0-9A-Za-z_]*\))?", re.IGNORECASE)
_INT64 = (-2 ** 63, 2 ** 63 - 1)


def rcl_scalar(text: str) -> Any:
    """A plain YAML scalar typed as rcl types a parameter value: bool words (y, yes, on, ...),
    then a whole C integer (strtoll, base 0: 0x1F, 017 octal) within int64, then a whole C
    double (strtod: 1e4, .5, 0x1p3, inf, nan; out of range, including subnormal, is not a
    number) or rcl's .inf/.nan spellings, else the string itself ('13_000', '~', 'null')."""
    if text in _RCL_TRUE:
        return True
    if text in _RCL_FALSE:
        return False
    body = text.lstrip(_C_SPACE)
    if body and _C_INT.fullmatch(body):
        sign = -1 if body[0] == "-" else 1
        digits = body.lstrip("+-")
        base = 16 if digits[:2] in ("0x", "0X") else 8 if digits[:1] == "0" and len(digits) > 1 \
            else 10
        value = sign * int(digits[2:] if base == 16 else digits, base)
        if _INT64[0] <= value <= _INT64[1]:
            return value                 # else strtoll overflows and strtod reads it
    if text in _RCL_SPECIAL:
        return _RCL_SPECIAL[text]
    if _C_INF.fullmatch(body):
        return -math.inf if body[0] == "-" else math.inf
    if _C_NAN.fullmatch(body):
        return math.nan
    number: Optional[float] = None
    if _C_DEC.fullmatch(body):
        number = float(body)
    elif _C_HEX.fullmatch(body):
        try:
            number = float.fromhex(body)
        except OverflowError:
            return text
    if number is not None:
        # strtod's ERANGE: overflow, or a non-zero value below the smallest normal double
        if math.isinf(number) or (abs(number) < sys.float_info.min and _nonzero(body)):
            return text
        return number
    return text


def _nonzero(literal: str) -> bool:
    """Whether a C float literal's mantissa has a non-zero digit."""
    mantissa = re.split(r"[eEpP]", literal.lstrip("+-"))[0]
    if mantissa[:2] in ("0x", "0X"):
        mantissa = mantissa[2:]
    return any(c not in "0." for c in mantissa)


_RCL_TAG = "tag:trackdyn_odom,2026:rcl-scalar"
_STR_TAG = "tag:yaml.org,2002:str"


def _expanded_size(node: Node, memo: dict[int, Optional[int]], total: int) -> int:
    """Nodes of ``node`` with every alias expanded; raises YamlRefused past the limits. Linear
    in the graph's size (memoised on shared nodes, which is what aliases are)."""
    key = id(node)
    if key in memo:
        size = memo[key]
        if size is None:
            raise YamlRefused(f"recursive alias (line {node.start_mark.line + 1})")
        return size
    memo[key] = None
    size = 1
    if isinstance(node, SequenceNode):
        for child in node.value:
            size += _expanded_size(child, memo, total + size)
    elif isinstance(node, MappingNode):
        for k, v in node.value:
            size += _expanded_size(k, memo, total + size)
            size += _expanded_size(v, memo, total + size)
    if total + size > MAX_YAML_NODES:
        raise YamlRefused(f"aliases expand to more than {MAX_YAML_NODES} nodes (line "
                          f"{node.start_mark.line + 1})")
    memo[key] = size
    return size


class _RclLoader(_StrictLoader):
    """:class:`_StrictLoader` for parameter files: plain scalars typed by :func:`rcl_scalar`
    (as the node's rcl reads them), mapping keys kept as names, no merge keys (rcl has
    none)."""

    def resolve(self, kind: Any, value: Any, implicit: Any) -> str:
        if kind is ScalarNode and implicit[0]:          # plain (unquoted, untagged)
            return _RCL_TAG
        return super().resolve(kind, value, implicit)

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict:
        for key_node, _ in node.value:
            if isinstance(key_node, ScalarNode) and key_node.tag == _RCL_TAG:
                key_node.tag = _STR_TAG                 # a name: 'y' or '1' stay names
        return super().construct_mapping(node, deep=deep)


_RclLoader.add_constructor(_RCL_TAG, lambda loader, node: rcl_scalar(node.value))


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def safe_yaml(text: str, rcl_scalars: bool = False) -> Any:
    """Parse one YAML document with the limits above; raises YamlRefused with one line (the
    reason and where), for syntax errors too. ``rcl_scalars``: type plain scalars as rcl
    types parameter values (:func:`rcl_scalar`; parameter files and ``--set``), else by
    PyYAML's YAML 1.1 rules (bag metadata)."""
    if len(text) > MAX_YAML_BYTES:
        raise YamlRefused(f"larger than {MAX_YAML_BYTES} bytes")
    try:
        return yaml.load(text, Loader=_RclLoader if rcl_scalars else _StrictLoader)  # noqa: S506
    except YamlRefused:
        raise
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise YamlRefused(f"not valid YAML ({exc.problem or exc.context}{where})") from None
    except yaml.YAMLError as exc:
        raise YamlRefused(f"not valid YAML ({_first_line(exc)})") from None
    except RecursionError:           # a construct path deeper than the composer's check
        raise YamlRefused("nested too deeply") from None


def _first_line(exc: BaseException, limit: int = 200) -> str:
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= limit else text[:limit] + "..."


def read_yaml_file(path: str | Path, what: str = "file", rcl_scalars: bool = False) -> Any:
    """A YAML file read with :func:`safe_yaml`, at most MAX_YAML_BYTES, strictly UTF-8.

    Raises FileNotFoundError, OSError, or YamlRefused naming the problem (not the file)."""
    with open(path, "rb") as f:
        raw = f.read(MAX_YAML_BYTES + 1)
    if len(raw) > MAX_YAML_BYTES:
        raise YamlRefused(f"larger than {MAX_YAML_BYTES} bytes; a {what} is a few kB")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise YamlRefused(f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                          f"{exc.start})") from None
    return safe_yaml(text, rcl_scalars)


def read_ros_parameters(path: str | Path) -> dict[str, Any]:
    """Read the ``trackdyn_odom: ros__parameters:`` block of a YAML file as dotted keys."""
    path = Path(path)
    try:
        doc = read_yaml_file(path, "parameter file", rcl_scalars=True)
    except FileNotFoundError:
        raise ParameterError(f"parameter file not found: {path}") from None
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except YamlRefused as exc:
        raise ParameterError(f"{path}: {exc}") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: expected a mapping '{NODE_NAME}: ros__parameters: ...'")
    for key in (NODE_NAME, "/" + NODE_NAME, "/**"):
        block = doc.get(key)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            try:
                return _flatten(block["ros__parameters"])
            except ParameterError as exc:
                raise ParameterError(f"{path}: {exc}") from None
    found = _short(", ".join(map(str, doc)), 200) or "none"
    raise ParameterError(f"{path}: no '{NODE_NAME}: ros__parameters:' block "
                         f"(found top-level keys: {found})")


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        for k, v in (_flatten(value, name + ".") if isinstance(value, dict)
                     else {name: value}).items():
            if k in out:           # nested and dotted spellings of one name
                raise ParameterError(f"{_short(k)} is given twice")
            out[k] = v
    return out


def _typed(name: str, value: Any) -> Any:
    """A ``--set`` string as a YAML value, except for string parameters (kept as given)."""
    spec = MODEL_SPEC_BY_NAME.get(name) or NODE_SPEC_BY_NAME.get(name)
    if not isinstance(value, str) or (spec is not None and spec.kind is str):
        return value
    try:
        return safe_yaml(value, rcl_scalars=True)       # as the node reads -p name:=value
    except YamlRefused as exc:
        raise ParameterError(f"{name} = {_short(value)} is not a valid value ({exc})") from None


def load(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
         extra_keys: Iterable[str] = ()) -> tuple[Parameters, dict[str, Any]]:
    """Load a parameter file and apply dotted-name overrides.

    Parameters
    ----------
    path : parameter YAML, or None for the defaults (paper Table 1).
    overrides : ``{dotted name: value}`` applied after the file (e.g. from ``--set``; string
        values are read as YAML scalars).
    extra_keys : further names the caller understands (node parameters); they are returned,
        not validated here.

    Returns
    -------
    (Parameters, extras) : the model parameters and ``{name: value}`` of the extra keys found.

    Raises
    ------
    ParameterError : missing file, malformed YAML, unknown key, or invalid value.
    """
    file_values: dict[str, Any] = read_ros_parameters(path) if path is not None else {}
    override_values = {k: _typed(k, v) for k, v in (overrides or {}).items()}
    known, allowed = model_keys(), frozenset(extra_keys) | ROS_KEYS
    params, extras = Parameters(), {}
    for values, where in ((file_values, f" in {path}" if path is not None else ""),
                          (override_values, " (from an override)")):
        model_values = {}
        for name, value in values.items():
            if name in known:
                model_values[name] = value
            elif name in allowed:
                extras[name] = value
            else:
                raise ParameterError(f"unknown parameter {_short(name)}{where} (value "
                                     f"{_short(value)})")
        try:
            params = params.replace(model_values)
        except ParameterError as exc:
            raise ParameterError(f"{exc}{where}") from None
    return params, extras


def apply_overrides(params: Parameters, assignments: Mapping[str, str]) -> Parameters:
    """``params`` with ``--set`` style string overrides of model parameters applied."""
    return params.replace({k: _typed(k, v) for k, v in assignments.items()})


def parse_assignments(items: Iterable[str]) -> dict[str, str]:
    """Parse ``key=value`` strings (``--set``) into a dict; the values stay strings."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError(f"--set {item!r}: expected key=value, e.g. "
                                 "terrain.lateral_shear_ratio=0.4")
        out[key.strip()] = value.strip()
    return out


def write_parameter_file(path: str | Path, params: Parameters, header: str,
                         extras: Optional[dict[str, Any]] = None) -> None:
    """A complete ROS parameter YAML that the node and the tools load: checked by this
    project's own loader (:func:`load`, then the node settings) before it is written, so a
    value the loader would refuse (an infinite covariance from absurd truth) is refused here
    with one ParameterError line and nothing is written. Raises OSError if it cannot be
    written."""
    tree: dict[str, Any] = {}
    for name, value in params.to_flat().items():
        if value is None:
            continue
        section, key = name.split(".", 1)
        tree.setdefault(section, {})[key] = float(f"{value:.6g}") if isinstance(value, float) \
            else value
    for k, v in (extras or {}).items():
        tree[k] = list(v) if isinstance(v, tuple) else v
    body = yaml.safe_dump({NODE_NAME: {"ros__parameters": tree}}, sort_keys=False)
    comment = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    _check_loads(comment + body, path)
    write_text_atomic(path, comment + body)


def _check_loads(text: str, path: str | Path) -> None:
    """Load ``text`` as a parameter file the way every reader here does (written to a private
    temporary file: the target may be a device or FIFO); raises ParameterError naming
    ``path`` and the loader's reason."""
    import os
    import tempfile

    from ..model.parameters import NODE_KEYS, NodeSettings

    fd, name = tempfile.mkstemp(prefix=".trackdyn-check.", suffix=".yaml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            _, extras = load(name, None, NODE_KEYS)
            NodeSettings.from_values(extras)
        except ParameterError as exc:
            reason = str(exc).replace(f"{name}: ", "").replace(f" in {name}", "")
            raise ParameterError(f"{path}: not written, the project's loader would refuse it "
                                 f"({reason})") from None
    finally:
        os.unlink(name)

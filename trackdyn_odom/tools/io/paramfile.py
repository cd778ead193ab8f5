"""ROS 2 parameter YAML files and ``--set`` overrides, checked against the parameter spec.

A parameter file is a ROS 2 parameter YAML::

    /**:                        # or trackdyn_odom:, /ugv1/trackdyn_odom:, /**/trackdyn_odom:
      ros__parameters:
        vehicle: {mass_kg: 13000.0, ...}
        terrain: {...}
        model: {...}
        rate_hz: 100.0          # node parameters, plain names

read the way rcl reads it for the node (one reader for the node's check and every offline
tool, :func:`resolve`): every key that matches the node's fully qualified name applies, in the
order the keys first appear, a later one over an earlier one; ``*`` is one name, ``**`` any
number. Under a shared key (``/**``, ``/ns/*``) names of other nodes are ignored; under the
node's own key, and for names of ours anywhere, unknown names are refused. Nested or dotted
keys are both accepted. Anything malformed is refused with one :class:`ParameterError` naming
the key and the value.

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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .files import write_text_atomic
from .rosnames import ROS_KEYS, check_ros_value, is_ros_name, without_ros_names
from ...model.parameters import (MODEL_SPEC_BY_NAME, NODE_KEYS, NODE_NAME, NODE_SPEC_BY_NAME,
                                ParameterError, Parameters, close_name, did_you_mean,
                                model_keys)

__all__ = ["read_ros_parameters", "load", "parse_assignments", "write_parameter_file",
           "safe_yaml", "read_yaml_file", "YamlRefused", "parameter_sections", "resolve",
           "merge_sections", "key_matches", "Resolved", "no_entry_in_any",
           "skipped_file_message"]

MAX_YAML_BYTES = 1_000_000      # parameter files are a few kB; bag metadata a few tens
MAX_YAML_DEPTH = 64             # nesting levels (ROS parameter files use 3-4)
MAX_YAML_NODES = 100_000        # nodes after alias expansion
#: the node key of the files written here (calibrate, ~/save_parameters, demo)
WRITE_KEY = "/**"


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
# and checked against the real parser in test_input_validation.py); quoted or !!str scalars are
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


#: first components of this package's own names: under a shared key (``/**``) an unknown
#: name with one of these is a typo of ours, not another node's parameter
OWN_GROUPS = frozenset(name.split(".", 1)[0] for name in model_keys())
_TOKEN = re.compile(r"[A-Za-z0-9_]+|\*\*?")


def _check_node_key(key: Any) -> str:
    """``key`` if rcl accepts it as a node name pattern; raises ParameterError (rcl's rule:
    ``/``-separated tokens of letters, digits and ``_``, or the wildcards ``*`` and ``**``)."""
    if not isinstance(key, str) or not key.strip("/"):
        raise ParameterError(f"node key {_short(key)} is not a node name")
    for token in key.strip("/").split("/"):
        if not _TOKEN.fullmatch(token):
            raise ParameterError(f"node key {_short(key)}: {_short(token)} is not a node name "
                                 "(letters, digits, '_', or the wildcards '*' and '**')")
    return key


def key_matches(key: str, fqn: str) -> bool:
    """Whether the node key ``key`` of a parameter file applies to the node ``fqn`` as rcl
    matches them: a key without a leading ``/`` is absolute, ``*`` is one name, ``**`` any
    number of them (``/**`` every node, ``/**/trackdyn_odom`` that name in any namespace)."""
    regex = ""
    for token in key.strip("/").split("/"):
        regex += "(?:/[^/]+)*" if token == "**" else "/[^/]+" if token == "*" \
            else "/" + re.escape(token)
    return re.fullmatch(regex, fqn) is not None


def is_own_key(key: str) -> bool:
    """A key that names its node (its last token is a name, not a wildcard): an unknown
    parameter under it is refused; under a shared key (``/**``, ``/ns/*``) it may belong to
    another node."""
    return not key.rstrip("/").rsplit("/", 1)[-1].startswith("*")


def parameter_sections(path: str | Path) -> dict[str, dict[str, Any]]:
    """The node sections of a ROS parameter file, in file order: ``{node key: {dotted name:
    value}}``. The file is read with every limit of :func:`read_yaml_file` and YAML aliases
    refused (rcl refuses them too, after expanding them: an alias bomb would take minutes and
    gigabytes there); raises ParameterError with one line naming the file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
        if b"*" in raw or b"&" in raw:
            _refuse_aliases(raw)
        doc = read_yaml_file(path, "parameter file", rcl_scalars=True)
    except FileNotFoundError:
        raise ParameterError(f"parameter file not found: {path}") from None
    except IsADirectoryError:
        raise ParameterError(f"parameter file {path}: is a directory") from None
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from None
    except YamlRefused as exc:
        raise ParameterError(f"{path}: {exc}") from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: not a ROS parameter file (expected a mapping "
                             f"'{NODE_NAME}: ros__parameters: ...')")
    sections: dict[str, dict[str, Any]] = {}
    try:
        for key, block in doc.items():
            _node_sections(_check_node_key(key), block, sections)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return sections


def _node_sections(key: str, block: Any, out: dict[str, dict[str, Any]]) -> None:
    """The sections under ``key``: its ``ros__parameters``, or, as rcl reads nested
    namespaces (``ugv1: {trackdyn_odom: {ros__parameters: ...}}``), those of its children."""
    if isinstance(block, dict) and "ros__parameters" in block:
        if not isinstance(block["ros__parameters"], dict):
            raise ParameterError(f"node key {_short(key)}: 'ros__parameters' must be a "
                                 "mapping of parameters")
        extra = [k for k in block if k != "ros__parameters"]
        if extra:
            raise ParameterError(f"node key {_short(key)}: {_short(extra[0])} beside "
                                 "'ros__parameters'")
        out.setdefault(key, {}).update(_flatten(block["ros__parameters"]))
        return
    if not isinstance(block, dict) or not block:
        raise ParameterError(f"node key {_short(key)}: expected 'ros__parameters:' with a "
                             "mapping of parameters under it")
    for sub, child in block.items():
        _node_sections(key.rstrip("/") + "/" + _check_node_key(sub).strip("/"), child, out)


def _refuse_aliases(raw: bytes) -> None:
    """Raise YamlRefused at the first anchor or alias (found by the scanner: nothing is
    composed or expanded)."""
    try:
        text = raw[:MAX_YAML_BYTES].decode("utf-8-sig")
    except UnicodeDecodeError:
        return                                   # read_yaml_file says so
    try:
        for token in yaml.scan(text, Loader=yaml.SafeLoader):
            if isinstance(token, (yaml.AliasToken, yaml.AnchorToken)):
                mark = "&" if isinstance(token, yaml.AnchorToken) else "*"
                raise YamlRefused(f"YAML anchors and aliases ({mark}{str(token.value)[:20]} at "
                                  f"line {token.start_mark.line + 1}) are not allowed in a "
                                  "parameter file: rcl refuses them")
    except yaml.YAMLError:
        return                                   # read_yaml_file says where


@dataclass(frozen=True)
class Resolved:
    """What a node gets from its parameter files, as rcl gives it (:func:`resolve`)."""

    fqn: str                              # the node they were resolved for
    values: dict[str, Any]                # {dotted name: value}, precedence applied
    shared_only: frozenset[str]           # names only shared keys (/**, /ns/*) gave
    keys: tuple[str, ...]                 # the matching keys, in the order applied


def merge_sections(files: Iterable[Mapping[str, Mapping[str, Any]]]
                   ) -> dict[str, dict[str, Any]]:
    """Several files' sections merged as rcl merges ``--params-file`` arguments: a key keeps
    the place it first appeared at, a later file's values replace an earlier one's."""
    merged: dict[str, dict[str, Any]] = {}
    for sections in files:
        for key, values in sections.items():
            merged.setdefault(key, {}).update(values)
    return merged


def resolve(sections: Mapping[str, Mapping[str, Any]], fqn: str) -> Resolved:
    """The parameters of the node ``fqn`` from merged sections, with rcl's precedence: every
    matching key applies in the order the keys first appeared, a later one over an earlier
    one (``/**:`` before ``trackdyn_odom:`` gives the latter's values, after it the former's)."""
    values: dict[str, Any] = {}
    own: set[str] = set()
    keys = tuple(k for k in sections if key_matches(k, fqn))
    for key in keys:
        values.update(sections[key])
        if is_own_key(key):
            own.update(sections[key])
    return Resolved(fqn, values, frozenset(values) - own, keys)


def file_node_fqn(sections: Mapping[str, Any]) -> str:
    """The node an offline tool reads a file for: the one node named ``trackdyn_odom`` that
    the file's keys spell out (``/ugv1/trackdyn_odom``), else ``/trackdyn_odom``; raises
    ParameterError when the keys name several."""
    named = sorted({"/" + k.strip("/") for k in sections if "*" not in k
                    and k.rstrip("/").rsplit("/", 1)[-1] == NODE_NAME})
    if len(named) > 1:
        raise ParameterError(f"keys for {len(named)} {NODE_NAME} nodes ({', '.join(named)}): "
                             "the offline tools read one node's parameters; give them a file "
                             "for one")
    if named:
        return named[0]
    default = "/" + NODE_NAME
    spaces = [k for k in sections if not is_own_key(k)]
    if not spaces or any(key_matches(k, default) for k in sections):
        return default
    # only keys of a namespace (/x/*, /x/**): the node named trackdyn_odom there, as the
    # node run in /x takes them
    first = spaces[0].strip("/").split("/")
    tokens = [t for t in first[:-1] if t != "**"] + [NODE_NAME]
    return "/" + "/".join("ns" if t == "*" else t for t in tokens)


def no_entry_message(path: str | Path, sections: Mapping[str, Any], fqn: str) -> str:
    """One line: the file has no key that applies to ``fqn``."""
    return no_entry_in_any([(path, sections)], fqn)


def _keys_text(sections: Mapping[str, Any]) -> str:
    return _short(", ".join(map(str, sections)), 200) or "none"


def no_entry_in_any(files: Iterable[tuple[str | Path, Mapping[str, Any]]], fqn: str) -> str:
    """One line: none of ``files`` (path, sections) has a key that applies to ``fqn``."""
    files = list(files)
    if len(files) == 1:
        where = f"{files[0][0]}: no entry for the node {fqn} (keys: {_keys_text(files[0][1])})"
    else:
        where = (f"none of the {len(files)} parameter files has an entry for the node {fqn} ("
                 + "; ".join(f"{p}: {_keys_text(s)}" for p, s in files) + ")")
    return (f"{where}; key its parameters '/**:' (any node, as launch_ros writes them) or "
            f"'/**/{fqn.rsplit('/', 1)[-1]}:' (that name in any namespace)")


def skipped_file_message(path: str | Path, sections: Mapping[str, Any], fqn: str) -> str:
    """One line: a file without an entry for ``fqn``, beside files with one, is skipped (rcl
    skips it: a bringup's shared file for other nodes)."""
    return (f"{path}: no entry for the node {fqn} (keys: {_keys_text(sections)}): skipped, as "
            "rcl skips it")


def read_ros_parameters(path: str | Path, fqn: Optional[str] = None) -> dict[str, Any]:
    """The parameters a file gives the node ``fqn`` (default: :func:`file_node_fqn`), as
    dotted keys, as rcl resolves them; names that only shared keys give and that belong to
    other nodes are left out (see :func:`foreign_names`)."""
    sections = parameter_sections(path)
    fqn = fqn or _in_file(path, file_node_fqn, sections)
    resolved = resolve(sections, fqn)
    if not resolved.keys:
        raise ParameterError(no_entry_message(path, sections, fqn))
    foreign = _in_file(path, foreign_names, resolved.shared_only, ())
    return {k: v for k, v in resolved.values.items() if k not in foreign}


def _in_file(path: str | Path, fn: Any, *args: Any) -> Any:
    try:
        return fn(*args)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def foreign_names(shared_only: Iterable[str], known: Iterable[str]) -> frozenset[str]:
    """Of the names only shared keys gave, those that belong to other nodes and are ignored:
    not ours (``known`` and the model's), not ROS's, and not in one of our groups
    (``vehicle.*``, ``terrain.*``, ...: a typo of ours is refused wherever it is)."""
    ours = frozenset(known) | model_keys() | NODE_KEYS
    foreign = frozenset(n for n in shared_only if n not in ours and not is_ros_name(n)
                        and n.split(".", 1)[0] not in OWN_GROUPS)
    for name in sorted(foreign):
        # within 2 edits of a name of ours it is a typo (heading_sourse), not another node's:
        # under /** (the key of every shipped and written file) it would run on the default
        close = close_name(name, also=ROS_KEYS)
        if close is not None:
            raise ParameterError(f"'{name}' under a shared key (/**): unknown name (did you "
                                 f"mean '{close}'?), it would be ignored")
    return foreign


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, list):
            _check_sequence(name, value)
        for k, v in (_flatten(value, name + ".") if isinstance(value, dict)
                     else {name: value}).items():
            if k in out:           # nested and dotted spellings of one name
                raise ParameterError(f"{_short(k)} is given twice")
            out[k] = v
    return out


#: rcl's parameter types of a YAML scalar, as its parser (rcl_yaml_param_parser) tells them
_RCL_TYPES = {bool: "bool", int: "integer", float: "double", str: "string"}


def _check_sequence(name: str, values: list) -> None:
    """Raise ParameterError where rcl refuses a list: one of mixed types (``[0.001, 1]``: rcl
    says "Sequence should be of same type"; the node exits 2 on it, so the tools refuse it
    too), or of nested lists or mappings."""
    kinds = []
    for v in values:
        kind = _RCL_TYPES.get(type(v))
        if kind is None:
            raise ParameterError(f"{_short(name)}: a list of {type(v).__name__}s; ROS parameter "
                                 "lists hold numbers, bools or strings")
        if kind not in kinds:
            kinds.append(kind)
    if len(kinds) > 1:
        hint = " (write 1.0 for 1)" if set(kinds) == {"integer", "double"} else ""
        raise ParameterError(f"{_short(name)}: a list mixing {' and '.join(kinds)} values; rcl "
                             f"refuses it (a ROS parameter list has one type){hint}")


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
            elif is_ros_name(name):      # rclpy's verdict on it, in the tools as in the node
                try:
                    check_ros_value(name, value)
                except ParameterError as exc:
                    raise ParameterError(f"{exc}{where}") from None
                extras[name] = value
            elif name in allowed:
                extras[name] = value
            else:
                raise ParameterError(f"unknown parameter {_short(name)}{where} (value "
                                     f"{_short(value)}){did_you_mean(str(name))}")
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
    """A complete ROS parameter YAML that the node and the tools load, keyed
    :data:`WRITE_KEY`: checked by this project's own loader (:func:`load`, then the node
    settings) before it is written, so a value the loader would refuse (an infinite
    covariance from absurd truth) is refused here with one ParameterError line and nothing is
    written. Raises OSError if it cannot be written."""
    tree: dict[str, Any] = {}
    for name, value in params.to_flat().items():
        if value is None:
            continue
        section, key = name.split(".", 1)
        tree.setdefault(section, {})[key] = float(f"{value:.6g}") if isinstance(value, float) \
            else value
    for k, v in (extras or {}).items():
        # qos_overrides./odom.publisher.depth nested, as rclpy documents them (a topic name
        # holds no dot)
        *groups, leaf = k.split(".") if k.startswith("qos_overrides.") else [k]
        branch = tree
        for g in groups:
            branch = branch.setdefault(g, {})
        branch[leaf] = list(v) if isinstance(v, tuple) else v
    # keyed "/**": applies to the node under any name and namespace, as launch_ros's own files
    body = yaml.safe_dump({WRITE_KEY: {"ros__parameters": tree}}, sort_keys=False)
    comment = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    _check_loads(comment + body, path)
    write_text_atomic(path, comment + body)


def _check_loads(text: str, path: str | Path) -> None:
    """Load ``text`` as a parameter file the way every reader here does (written to a private
    temporary file: the target may be a device or FIFO); raises ParameterError naming
    ``path`` and the loader's reason."""
    import os
    import tempfile

    from ...model.parameters import NODE_KEYS, NodeSettings

    fd, name = tempfile.mkstemp(prefix=".trackdyn-check.", suffix=".yaml")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            _, extras = load(name, None, NODE_KEYS)
            NodeSettings.from_values(without_ros_names(extras))
        except ParameterError as exc:
            reason = str(exc).replace(f"{name}: ", "").replace(f" in {name}", "")
            raise ParameterError(f"{path}: not written, the project's loader would refuse it "
                                 f"({reason})") from None
    finally:
        os.unlink(name)

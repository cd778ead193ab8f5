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
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

import yaml

from .files import write_text_atomic
from ..model.parameters import (MODEL_SPEC_BY_NAME, NODE_NAME, NODE_SPEC_BY_NAME, ROS_KEYS,
                                ParameterError, Parameters, model_keys)

__all__ = ["read_ros_parameters", "load", "parse_assignments", "write_parameter_file"]


def read_ros_parameters(path: str | Path) -> dict[str, Any]:
    """Read the ``trackdyn_odom: ros__parameters:`` block of a YAML file as dotted keys."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ParameterError(f"parameter file not found: {path}") from None
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: expected a mapping '{NODE_NAME}: ros__parameters: ...'")
    for key in (NODE_NAME, "/" + NODE_NAME, "/**"):
        block = doc.get(key)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            return _flatten(block["ros__parameters"])
    raise ParameterError(f"{path}: no '{NODE_NAME}: ros__parameters:' block "
                         f"(found top-level keys: {', '.join(map(str, doc)) or 'none'})")


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _typed(name: str, value: Any) -> Any:
    """A ``--set`` string as a YAML value, except for string parameters (kept as given)."""
    spec = MODEL_SPEC_BY_NAME.get(name) or NODE_SPEC_BY_NAME.get(name)
    if not isinstance(value, str) or (spec is not None and spec.kind is str):
        return value
    try:
        return yaml.safe_load(value)
    except yaml.YAMLError:
        raise ParameterError(f"{name} = {value!r} is not a valid value") from None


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
                raise ParameterError(f"unknown parameter '{name}'{where} (value {value!r})")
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
    """A complete ROS parameter YAML that the node and the tools load."""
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
    write_text_atomic(path, comment + body)

"""Typed, validated model parameters and their ROS-style YAML files.

One parameter set has three sections, each a frozen dataclass whose fields carry their unit,
description and bounds; the dotted names (``vehicle.mass_kg``) are ``section.field``. The
defaults are the paper's Table 1 (terrain "sand") plus the stated defaults of MODEL.md
section 2, so ``Parameters()`` is the paper's vehicle.

A parameter file is a ROS 2 parameter YAML::

    trackdyn_odom:
      ros__parameters:
        vehicle: {mass_kg: 13000.0, ...}
        terrain: {...}
        model: {...}

Nested or dotted keys are both accepted, and ``/**`` or ``/trackdyn_odom`` work as the node key.
Anything malformed is refused with one :class:`ParameterError` naming the key and the value.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import yaml

NODE_NAME = "trackdyn_odom"
#: Keys a ROS parameter file may carry that the model itself does not use.
ROS_KEYS = frozenset({"use_sim_time"})


class ParameterError(ValueError):
    """A parameter file or value that cannot be used; the message names the key and value."""


def _spec(unit: str, text: str, *, gt: float | None = None, ge: float | None = None,
          lt: float | None = None, le: float | None = None,
          choices: tuple[str, ...] | None = None) -> dict[str, Any]:
    return {"unit": unit, "text": text, "gt": gt, "ge": ge, "lt": lt, "le": le,
            "choices": choices}


@dataclass(frozen=True)
class Vehicle:
    """Vehicle geometry and inertia (paper Table 1, MODEL.md section 2)."""

    mass_kg: float = field(default=13000.0, metadata=_spec("kg", "vehicle mass m", gt=0))
    yaw_inertia_kgm2: float = field(
        default=4500.0, metadata=_spec("kg m^2", "yaw moment of inertia I_z", gt=0))
    contact_length_m: float = field(
        default=2.78, metadata=_spec("m", "track ground-contact length L", gt=0))
    tread_m: float = field(default=1.64, metadata=_spec("m", "track centre-line spacing B", gt=0))
    track_width_m: float = field(default=0.28, metadata=_spec("m", "track width b", gt=0))
    wheel_contact_length_m: float = field(
        default=0.12, metadata=_spec("m", "ground-contact length under one road wheel l", gt=0))
    sprocket_radius_m: float = field(
        default=0.183, metadata=_spec("m", "sprocket radius r (rad/s inputs to m/s)", gt=0))
    cog_height_m: float = field(
        default=1.059, metadata=_spec("m", "height of the centre of gravity h", ge=0))
    road_wheels: int = field(default=4, metadata=_spec("-", "road wheels per track n", ge=2))
    road_wheel_x_m: tuple[float, ...] | None = field(
        default=None, metadata=_spec(
            "m", "road-wheel centres x_s, front first (default: evenly spaced, outer centres "
                 "at +-(L - l)/2)"))
    approach_angle_deg: float = field(
        default=0.0, metadata=_spec("deg", "front track-run angle gamma_f (0: no tension effect)",
                                    ge=0, lt=90))
    departure_angle_deg: float = field(
        default=0.0, metadata=_spec("deg", "rear track-run angle gamma_r (0: no tension effect)",
                                    ge=0, lt=90))


@dataclass(frozen=True)
class Terrain:
    """Soil shear and rolling parameters (paper Eq. 1 and Eq. 22, MODEL.md section 6)."""

    cohesion_pa: float = field(default=1.3, metadata=_spec("Pa", "soil cohesion c", ge=0))
    friction_angle_deg: float = field(
        default=31.1, metadata=_spec("deg", "internal friction angle phi", ge=0, lt=90))
    shear_modulus_m: float = field(
        default=0.012, metadata=_spec("m", "shear deformation modulus K", gt=0))
    rolling_resistance: float = field(
        default=0.065, metadata=_spec("-", "rolling resistance coefficient f", ge=0, lt=1))
    lateral_shear_ratio: float = field(
        default=1.0, metadata=_spec("-", "lateral/longitudinal shear ratio kappa (1: isotropic)",
                                    gt=0, le=10))


@dataclass(frozen=True)
class ModelOptions:
    """Numerical choices of the model (MODEL.md section 2) and of its integrator."""

    min_track_speed_mps: float = field(
        default=0.05, metadata=_spec("m/s", "floor u_min on abs(u) in the contact time", gt=0))
    rolling_sign_eps_mps: float = field(
        default=0.05, metadata=_spec("m/s", "smoothing v_eps of sign(u) in rolling resistance",
                                     gt=0))
    quadrature_points: int = field(
        default=5, metadata=_spec("-", "Gauss-Legendre points per road-wheel patch", ge=1, le=16))
    shear_displacement: str = field(
        default="resultant", metadata=_spec(
            "-", "shear displacement in the exponent: 'resultant' j (MODEL.md) or "
                 "'longitudinal' j_x (paper-literal Eqs. 20-21)",
            choices=("resultant", "longitudinal")))
    abs_tolerance_mps: float = field(
        default=2e-5, metadata=_spec("m/s", "integrator absolute error per sub-step (v_x, v_y; "
                                     "omega uses it over B/2)", gt=0, le=1))
    rel_tolerance: float = field(
        default=1e-4, metadata=_spec("-", "integrator relative error per sub-step", gt=0, le=1))
    max_substeps: int = field(
        default=2000, metadata=_spec("-", "sub-step cap per outer step (then forced)", ge=1))


SECTIONS: dict[str, type] = {"vehicle": Vehicle, "terrain": Terrain, "model": ModelOptions}


@dataclass(frozen=True)
class ParameterInfo:
    """Description of one dotted parameter, for docs and ROS parameter declarations."""

    name: str
    type: type
    default: Any
    unit: str
    text: str
    metadata: Mapping[str, Any]


def parameter_infos() -> Iterator[ParameterInfo]:
    """Yield every model parameter, section by section, in declaration order."""
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            kind = _field_kind(f)
            yield ParameterInfo(f"{section}.{f.name}", kind, f.default, f.metadata["unit"],
                                f.metadata["text"], f.metadata)


def _field_kind(f: dataclasses.Field) -> type:
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if t.startswith("tuple"):
        return tuple
    return {"float": float, "int": int, "str": str}[t]


@dataclass(frozen=True)
class Parameters:
    """A complete, validated parameter set. Construct with :func:`load` or :meth:`replace`."""

    vehicle: Vehicle = field(default_factory=Vehicle)
    terrain: Terrain = field(default_factory=Terrain)
    model: ModelOptions = field(default_factory=ModelOptions)

    def __post_init__(self) -> None:
        for section in SECTIONS:
            obj = getattr(self, section)
            for f in dataclasses.fields(obj):
                _check_value(f"{section}.{f.name}", getattr(obj, f.name), f)
        _check_consistency(self)

    def get(self, name: str) -> Any:
        """Value of a dotted parameter name such as ``terrain.shear_modulus_m``."""
        section, key = _split(name)
        return getattr(getattr(self, section), key)

    def replace(self, values: Mapping[str, Any]) -> "Parameters":
        """A copy with dotted-name overrides; values may be numbers or YAML strings."""
        by_section: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for name, value in values.items():
            section, key = _split(name)
            f = {f.name: f for f in dataclasses.fields(SECTIONS[section])}[key]
            by_section[section][key] = _coerce(name, value, f)
        return Parameters(**{s: dataclasses.replace(getattr(self, s), **kv)
                             for s, kv in by_section.items()})

    def to_flat(self) -> dict[str, Any]:
        """All parameters as ``{dotted name: value}`` (lists for tuples, None kept)."""
        out: dict[str, Any] = {}
        for info in parameter_infos():
            v = self.get(info.name)
            out[info.name] = list(v) if isinstance(v, tuple) else v
        return out

    def road_wheel_x(self) -> tuple[float, ...]:
        """Road-wheel centre positions x_s [m], front (s = 1) first, in base_link."""
        v = self.vehicle
        if v.road_wheel_x_m is not None:
            return v.road_wheel_x_m
        half = (v.contact_length_m - v.wheel_contact_length_m) / 2.0
        n = v.road_wheels
        return tuple(half - 2.0 * half * s / (n - 1) for s in range(n))


def _split(name: str) -> tuple[str, str]:
    section, _, key = name.partition(".")
    cls = SECTIONS.get(section)
    if cls is None or key not in {f.name for f in dataclasses.fields(cls)}:
        raise ParameterError(f"unknown parameter '{name}' (known: "
                             f"{', '.join(i.name for i in parameter_infos())})")
    return section, key


def _coerce(name: str, value: Any, f: dataclasses.Field) -> Any:
    """Turn a YAML/CLI value into the field's type, or raise naming key and value."""
    kind = _field_kind(f)
    if isinstance(value, str) and kind is not str:
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ParameterError(f"{name} = {value!r} is not a valid value") from None
    if kind is tuple:
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or not value:
            raise ParameterError(f"{name} = {value!r}: expected a non-empty list of numbers")
        return tuple(_number(name, v) for v in value)
    if kind is str:
        if not isinstance(value, str):
            raise ParameterError(f"{name} = {value!r}: expected a string")
        return value
    if kind is int:
        number = _number(name, value)
        if number != int(number):
            raise ParameterError(f"{name} = {value!r}: expected a whole number")
        return int(number)
    return _number(name, value)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} = {value!r}: expected a number")
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(f"{name} = {value!r}: must be a finite number")
    return number


def _check_value(name: str, value: Any, f: dataclasses.Field) -> None:
    m = f.metadata
    if m["choices"] is not None:
        if value not in m["choices"]:
            raise ParameterError(f"{name} = {value!r}: must be one of {', '.join(m['choices'])}")
        return
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParameterError(f"{name} = {value!r}: must be a finite number")
        for key, ok, words in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                               ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
            bound = m[key]
            if bound is not None and not ok(v, bound):
                raise ParameterError(f"{name} = {value!r}: must be {words} {bound:g}")


def _check_consistency(p: Parameters) -> None:
    v = p.vehicle
    n, l, half_L = v.road_wheels, v.wheel_contact_length_m, v.contact_length_m / 2.0
    if v.road_wheel_x_m is None:
        if n * l > v.contact_length_m + 1e-12:
            raise ParameterError(
                f"vehicle.road_wheels = {n} with vehicle.wheel_contact_length_m = {l:g}: "
                f"{n} patches do not fit in vehicle.contact_length_m = {v.contact_length_m:g}")
        return
    xs = v.road_wheel_x_m
    if len(xs) != n:
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: has {len(xs)} entries, "
                             f"vehicle.road_wheels = {n}")
    if any(b >= a for a, b in zip(xs, xs[1:])):
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: must be strictly "
                             "decreasing (front wheel first)")
    if xs[0] + l / 2 > half_L + 1e-9 or xs[-1] - l / 2 < -half_L - 1e-9:
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: patches of length {l:g} "
                             f"must lie within +-L/2 = +-{half_L:g}")
    if any(a - b < l - 1e-9 for a, b in zip(xs, xs[1:])):
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: patches of length {l:g} "
                             "overlap")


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


def model_keys() -> frozenset[str]:
    """Dotted names of every model parameter."""
    return frozenset(i.name for i in parameter_infos())


def load(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None,
         extra_keys: Iterable[str] = ()) -> tuple[Parameters, dict[str, Any]]:
    """Load a parameter file and apply dotted-name overrides.

    Parameters
    ----------
    path : parameter YAML, or None for the defaults (paper Table 1).
    overrides : ``{dotted name: value}`` applied after the file (e.g. from ``--set``).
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
    known, allowed = model_keys(), frozenset(extra_keys) | ROS_KEYS
    params, extras = Parameters(), {}
    for values, where in ((file_values, f" in {path}" if path is not None else ""),
                          (dict(overrides or {}), " (from an override)")):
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


@dataclass(frozen=True)
class NodeParameter:
    """A parameter of the ROS node (not of the model): name, default, unit, meaning."""

    name: str
    default: Any
    unit: str
    text: str
    choices: tuple[str, ...] | None = None
    gt: float | None = None
    ge: float | None = None
    le: float | None = None


NODE_PARAMETERS: tuple[NodeParameter, ...] = (
    NodeParameter("rate_hz", 100.0, "Hz", "model step rate (fixed steps of 1/rate_hz)",
                  gt=0.0, le=2000.0),
    NodeParameter("input", "sprockets", "-", "'sprockets': std_msgs/Float64 on "
                  "left_sprocket_speed and right_sprocket_speed; 'joint_states': "
                  "sensor_msgs/JointState on joint_states", choices=("sprockets", "joint_states")),
    NodeParameter("input_unit", "mps", "-", "unit of Float64 inputs: 'mps' track speed or "
                  "'radps' sprocket speed (times vehicle.sprocket_radius_m)",
                  choices=("mps", "radps")),
    NodeParameter("left_joint", "left_sprocket_joint", "-",
                  "JointState name of the left sprocket (velocity in rad/s)"),
    NodeParameter("right_joint", "right_sprocket_joint", "-",
                  "JointState name of the right sprocket (velocity in rad/s)"),
    NodeParameter("odom_frame", "odom", "-", "header.frame_id of both odometry topics"),
    NodeParameter("base_frame", "base_link", "-", "child_frame_id of both odometry topics"),
    NodeParameter("pose_covariance_diagonal", (0.001, 0.001, 1.0e6, 1.0e6, 1.0e6, 0.01), "-",
                  "diagonal of the pose covariance (x, y, z, roll, pitch, yaw), m^2 and rad^2"),
    NodeParameter("twist_covariance_diagonal", (0.001, 0.001, 1.0e6, 1.0e6, 1.0e6, 0.01), "-",
                  "diagonal of the twist covariance (vx, vy, vz, wx, wy, wz), (m/s)^2, (rad/s)^2"),
    NodeParameter("input_timeout_s", 0.5, "s", "an input older than this is stale: pose held, "
                  "twist zero, covariance inflated", gt=0.0),
    NodeParameter("stale_covariance_factor", 1000.0, "-",
                  "covariance multiplier while the inputs are stale", ge=1.0),
    NodeParameter("max_track_speed_mps", 30.0, "m/s",
                  "track speeds above this (absolute) are dropped as implausible", gt=0.0),
    NodeParameter("diagnostics_period_s", 1.0, "s", "period of /diagnostics", gt=0.0),
    NodeParameter("interpolate_sim_time", True, "-", "on simulated time, stamp inputs that "
                  "arrive between two /clock ticks with the steady time since the last tick "
                  "(at most one tick interval), instead of the last tick"),
)
NODE_KEYS = frozenset(p.name for p in NODE_PARAMETERS)


def validate_node_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """Node parameter values with defaults filled in, checked; raises ParameterError."""
    out: dict[str, Any] = {}
    for spec in NODE_PARAMETERS:
        v = values.get(spec.name, spec.default)
        name = spec.name
        if isinstance(spec.default, tuple):
            if not isinstance(v, (list, tuple)) or len(v) != 6:
                raise ParameterError(f"{name} = {v!r}: expected a list of 6 numbers")
            v = tuple(_number(name, x) for x in v)
            if any(x < 0 for x in v) or not any(x > 0 for x in v):
                raise ParameterError(f"{name} = {list(v)}: entries must be >= 0, not all 0")
        elif isinstance(spec.default, bool):
            if not isinstance(v, bool):
                raise ParameterError(f"{name} = {v!r}: expected true or false")
        elif isinstance(spec.default, str):
            if not isinstance(v, str) or not v:
                raise ParameterError(f"{name} = {v!r}: expected a non-empty string")
            if spec.choices and v not in spec.choices:
                raise ParameterError(f"{name} = {v!r}: must be one of {', '.join(spec.choices)}")
        else:
            v = _number(name, v)
            if spec.gt is not None and not v > spec.gt:
                raise ParameterError(f"{name} = {v!r}: must be > {spec.gt:g}")
            if spec.ge is not None and not v >= spec.ge:
                raise ParameterError(f"{name} = {v!r}: must be >= {spec.ge:g}")
            if spec.le is not None and not v <= spec.le:
                raise ParameterError(f"{name} = {v!r}: must be <= {spec.le:g}")
        out[name] = v
    return out

"""The parameter specification: every model and node parameter, defined once.

Each parameter is a field of a frozen dataclass whose metadata is its :class:`Spec` (name,
type, unit, default, bounds or choices, meaning). Everything else derives from these specs:
validation (:meth:`Spec.coerce`), the YAML loader and ``--set`` (:mod:`trackdyn_odom.tools`),
the node's ROS parameter declarations (:mod:`trackdyn_odom.ros`) and the parameter reference's
tables (:func:`markdown_table`; a test compares them).

* Model parameters have dotted names ``section.field``: ``vehicle``, ``terrain`` and ``model``
  (:class:`Vehicle`, :class:`Terrain`, :class:`ModelOptions`), gathered in :class:`Parameters`.
  The defaults are the paper's Table 1 (terrain "sand") plus the stated defaults of doc/model.md
  section 2, so ``Parameters()`` is the paper's vehicle.
* Node parameters (:class:`NodeSettings`) have plain names (``rate_hz``); they say how the node
  and the offline replay step and publish, not what the vehicle is.

No files are read here: this module is pure data and checks. Nor ROS's naming rules (the
names ROS defines for every node, QoS policy names, what a topic name may be): those are
:mod:`trackdyn_odom.tools.io.rosnames`'s. A spec only says that its value names a topic
(``Spec.topic``); the check of such values is attached from there
(:func:`attach_topic_check`), so the model imports nothing of the tools.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator, Mapping, Optional

NODE_NAME = "trackdyn_odom"
#: the check of a ``topic`` spec's value: what makes it no ROS topic name, or None. ROS's
#: rules are not the model's: :mod:`trackdyn_odom.tools.io.rosnames` attaches them here when
#: imported (:func:`attach_topic_check`), so that the dependency points from the tools to the
#: model; until then a topic is checked as any non-empty string
_TOPIC_CHECK: list[Callable[[str], Optional[str]]] = []
#: the parameters the node takes at runtime (every other one is read-only once it runs)
RUNTIME_WRITABLE = frozenset({"terrain"})


def attach_topic_check(check: Callable[[str], Optional[str]]) -> None:
    """Make ``check`` (a name -> the reason it is no topic name, or None) the check of every
    spec with ``topic`` set, in place of the one attached before."""
    _TOPIC_CHECK[:] = [check]


#: Names users of diff_drive_controller and robot_localization (Jazzy) look for:
#: ``{their name: (their package, what this package has instead)}``. The did-you-mean of an
#: unknown name and doc/parameters.md's mapping table both come from here.
OTHER_PACKAGE_NAMES: dict[str, tuple[str, str]] = {
    "wheel_separation": ("diff_drive_controller", "`vehicle.tread_m`"),
    "wheel_radius": ("diff_drive_controller", "`vehicle.sprocket_radius_m` (with "
                     "`input_unit: radps` or `input: joint_states`)"),
    "wheel_separation_multiplier": ("diff_drive_controller", "`kinematic.tread_multiplier`"),
    "left_wheel_radius_multiplier": ("diff_drive_controller",
                                     "`kinematic.left_speed_multiplier`"),
    "right_wheel_radius_multiplier": ("diff_drive_controller",
                                      "`kinematic.right_speed_multiplier`"),
    "left_wheel_names": ("diff_drive_controller", "`left_joint` (with `input: joint_states`)"),
    "right_wheel_names": ("diff_drive_controller", "`right_joint` (with `input: joint_states`)"),
    "position_feedback": ("diff_drive_controller", "`input_field` (`position` or `velocity`)"),
    "odom_frame_id": ("diff_drive_controller", "`odom_frame`"),
    "base_frame_id": ("diff_drive_controller", "`base_frame`"),
    "enable_odom_tf": ("diff_drive_controller", "`publish_tf` (and `tf_model`)"),
    "publish_rate": ("diff_drive_controller", "`publish_rate_hz` (the model steps at "
                     "`rate_hz`)"),
    "frequency": ("robot_localization", "`publish_rate_hz` (the model steps at `rate_hz`)"),
    "sensor_timeout": ("robot_localization", "`input_timeout_s`"),
    "base_link_frame": ("robot_localization", "`base_frame`"),
    "print_diagnostics": ("robot_localization", "`diagnostics_period_s` (always on)"),
    "queue_size": ("robot_localization", "`input_queue_size`"),
    "reset_on_time_jump": ("robot_localization", "`reset_on_time_jump` (the same)"),
}
#: for the did-you-mean: their name -> ours (the first `name` of the text)
OTHER_NAMES: dict[str, str] = {k: "'" + v[1].split("`")[1] + "'"
                               for k, v in OTHER_PACKAGE_NAMES.items()}


class ParameterError(ValueError):
    """A parameter file or value that cannot be used; the message names the key and value."""


@dataclass(frozen=True)
class Spec:
    """One parameter: what the loader, the CLI, the ROS declaration and the docs need.

    ``kind`` is ``float``, ``int``, ``bool``, ``str``, ``tuple`` (a list of floats; bounds
    then hold for every entry) or ``list`` (a list of non-empty strings, held as a tuple).
    ``length`` fixes a list's length; ``default_text`` replaces the default in the docs where
    it is computed (``None`` defaults).
    """

    name: str
    kind: type
    default: Any
    unit: str
    text: str
    gt: Optional[float] = None
    ge: Optional[float] = None
    lt: Optional[float] = None
    le: Optional[float] = None
    choices: Optional[tuple[str, ...]] = None
    length: Optional[int] = None
    not_all_zero: bool = False
    default_text: Optional[str] = None
    topic: bool = False          # a ROS topic name: checked by rcl's rules (attach_topic_check)

    @property
    def lower(self) -> Optional[float]:
        return self.gt if self.gt is not None else self.ge

    @property
    def upper(self) -> Optional[float]:
        return self.lt if self.lt is not None else self.le

    def bounds_text(self) -> str:
        """``"> 0, <= 10"`` or ``"one of a, b"``; empty when unbounded."""
        parts = [f"{op} {getattr(self, k):g}" for k, op in
                 (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")) if getattr(self, k)
                 is not None]
        if self.choices:
            parts.append("one of " + ", ".join(self.choices))
        return ", ".join(parts)

    def description(self) -> str:
        """One line for ``ros2 param describe``: meaning, unit and bounds."""
        bounds = self.bounds_text()
        return f"{self.text} [{self.unit}]" + (f" [{bounds}]" if bounds else "")

    def coerce(self, value: Any) -> Any:
        """``value`` as this parameter's type, checked; raises ParameterError naming both.

        Whole numbers are accepted for floats (YAML writes 13000 for 13000.0), lists for tuples.
        """
        name = self.name
        if value is None and self.default is None:
            return None              # "computed default" (e.g. evenly spaced road wheels)
        if self.kind is list:
            if value is None:        # an unset string array (ROS declares it without value)
                return ()
            if not isinstance(value, (list, tuple)) or \
                    not all(isinstance(v, str) and v for v in value):
                raise ParameterError(f"{name} = {value!r}: expected a list of non-empty "
                                     "strings")
            return tuple(value)
        if self.kind is tuple:
            if not isinstance(value, (list, tuple)) or not value:
                raise ParameterError(f"{name} = {value!r}: expected a non-empty list of numbers")
            if self.length is not None and len(value) != self.length:
                raise ParameterError(f"{name} = {value!r}: expected a list of {self.length} "
                                     "numbers")
            out = tuple(_number(name, v) for v in value)
            for v in out:
                self._check_bounds(v, list(out))
            if self.not_all_zero and not any(v != 0 for v in out):
                raise ParameterError(f"{name} = {list(out)}: entries must not all be 0")
            return out
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ParameterError(f"{name} = {value!r}: expected true or false")
            return value
        if self.kind is str:
            if not isinstance(value, str) or not value:
                raise ParameterError(f"{name} = {value!r}: expected a non-empty string")
            if self.choices and value not in self.choices:
                raise ParameterError(f"{name} = {value!r}: must be one of "
                                     f"{', '.join(self.choices)}")
            problem = _TOPIC_CHECK[0](value) if self.topic and _TOPIC_CHECK else None
            if problem is not None:
                raise ParameterError(f"{name} = {value!r}: not a ROS topic name ({problem})")
            return value
        number = _number(name, value)
        if self.kind is int:
            if number != int(number):
                raise ParameterError(f"{name} = {value!r}: expected a whole number")
            self._check_bounds(number, value)
            return int(number)
        self._check_bounds(number, value)
        return number

    def _check_bounds(self, v: float, shown: Any) -> None:
        for key, ok, words in (("gt", v > (self.gt or 0), ">"), ("ge", v >= (self.ge or 0), ">="),
                               ("lt", v < (self.lt or 0), "<"), ("le", v <= (self.le or 0), "<=")):
            bound = getattr(self, key)
            if bound is not None and not ok:
                raise ParameterError(f"{self.name} = {shown!r}: must be {words} {bound:g}")

    def doc_default(self) -> str:
        if self.default_text is not None:
            return self.default_text
        if isinstance(self.default, bool):
            return str(self.default).lower()
        if isinstance(self.default, tuple):
            return "[" + ", ".join(_fmt(v) for v in self.default) + "]"
        return _fmt(self.default) if isinstance(self.default, float) else str(self.default)


def _fmt(v: float) -> str:
    """13000.0, 0.05, 2e-05, 1e6: as a person writes a default."""
    text = f"{v:g}"
    if "e" in text:
        mantissa, exp = text.split("e")
        return f"{mantissa}e{int(exp)}" if int(exp) > 0 else text
    return text if "." in text else text + ".0"


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name} = {value!r}: expected a number")
    number = float(value)
    if not math.isfinite(number):
        raise ParameterError(f"{name} = {value!r}: must be a finite number")
    return number


def _p(default: Any, unit: str, text: str, **spec: Any) -> Any:
    """A dataclass field carrying its :class:`Spec` (completed with name and kind below)."""
    return field(default=default, metadata={"spec": dict(unit=unit, text=text, **spec)})


def _kind(f: dataclasses.Field) -> type:
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if "tuple[str" in t:
        return list
    if "tuple" in t:
        return tuple
    if t.startswith("Optional["):
        t = t[len("Optional["):-1]
    return {"float": float, "int": int, "str": str, "bool": bool}[t]


def _specs_of(cls: type, prefix: str) -> tuple[Spec, ...]:
    return tuple(Spec(name=prefix + f.name, kind=_kind(f), default=f.default,
                      **f.metadata["spec"]) for f in dataclasses.fields(cls))


class _Checked:
    """Validates every field of a frozen dataclass against its spec on construction."""

    _prefix = ""

    def __post_init__(self) -> None:
        for spec in _specs_of(type(self), self._prefix):
            value = spec.coerce(getattr(self, spec.name[len(self._prefix):]))
            object.__setattr__(self, spec.name[len(self._prefix):], value)


@dataclass(frozen=True)
class Vehicle(_Checked):
    """Vehicle geometry and inertia (paper Table 1, doc/model.md section 2)."""

    _prefix = "vehicle."
    # Bounds: what tracked vehicles are (a 1 kg toy to a 1000 t excavator), so that no value
    # makes the model leave its validity or its arrays; coupled limits in _check_consistency.
    mass_kg: float = _p(13000.0, "kg", "vehicle mass m", ge=1, le=1e6)
    yaw_inertia_kgm2: float = _p(4500.0, "kg m²", "yaw moment of inertia I_z (radius of "
                                 "gyration 10-100 % of the footprint diagonal)", gt=0, le=1e9)
    contact_length_m: float = _p(2.78, "m", "track ground-contact length L", ge=0.05, le=20)
    tread_m: float = _p(1.64, "m", "track centre-line spacing B", ge=0.05, le=20)
    track_width_m: float = _p(0.28, "m", "track width b", ge=0.005, le=5)
    wheel_contact_length_m: float = _p(0.12, "m", "ground-contact length under one road wheel l",
                                       ge=0.001, le=20)
    sprocket_radius_m: float = _p(0.183, "m", "sprocket radius r (rad/s inputs to m/s)",
                                  ge=0.001, le=5)
    cog_height_m: float = _p(1.059, "m", "height of the centre of gravity h", ge=0, le=10)
    road_wheels: int = _p(4, "–", "road wheels per track n", ge=2, le=20)
    road_wheel_x_m: Optional[tuple[float, ...]] = _p(
        None, "m", "road-wheel centres x_s, front first; default outer centres at ±(L − l)/2",
        default_text="evenly spaced")
    approach_angle_deg: float = _p(0.0, "deg", "front track-run angle γ_f (0: no tension effect)",
                                   ge=0, lt=90)
    departure_angle_deg: float = _p(0.0, "deg",
                                    "rear track-run angle γ_r (0: no tension effect)", ge=0, lt=90)


@dataclass(frozen=True)
class Terrain(_Checked):
    """Soil shear and rolling parameters (paper Eq. 1 and Eq. 22, doc/model.md section 6)."""

    _prefix = "terrain."
    # Bounds: soils (saturated clay phi ~ 0 to dense gravel ~ 50 deg; K of sands and clays
    # 1-50 mm, calibrations go to 0.5 mm); coupled limits in _check_consistency.
    cohesion_pa: float = _p(1.3, "Pa", "soil cohesion c", ge=0, le=1e6)
    friction_angle_deg: float = _p(31.1, "deg", "internal friction angle φ", ge=0, le=60)
    shear_modulus_m: float = _p(0.012, "m", "shear deformation modulus K", ge=1e-4, le=1)
    rolling_resistance: float = _p(0.065, "–", "rolling resistance coefficient f", ge=0, lt=1)
    lateral_shear_ratio: float = _p(1.0, "–", "lateral/longitudinal shear ratio κ (1: "
                                    "isotropic, the paper)", ge=0.2, le=5)


@dataclass(frozen=True)
class ModelOptions(_Checked):
    """Numerical choices of the model (doc/model.md section 2) and of its integrator."""

    _prefix = "model."
    # Bounds keep the stiffness and the sub-step count finite (contact time <= L/u_min).
    min_track_speed_mps: float = _p(0.05, "m/s", "floor u_min on abs(u) in the contact time",
                                    ge=0.001, le=1)
    rolling_sign_eps_mps: float = _p(0.05, "m/s", "smoothing v_ε of the sign of the hull's "
                                     "ground speed in rolling resistance", ge=0.001, le=1)
    quadrature_points: int = _p(5, "–", "Gauss–Legendre points per road-wheel patch", ge=1, le=16)
    shear_displacement: str = _p("resultant", "–", "`resultant` j (doc/model.md) or "
                                 "`longitudinal` j_x (paper-literal)",
                                 choices=("resultant", "longitudinal"))
    abs_tolerance_mps: float = _p(2e-5, "m/s", "integrator absolute error per sub-step (v_x, "
                                  "v_y; ω uses it over B/2)", ge=1e-9, le=0.1)
    rel_tolerance: float = _p(1e-4, "–", "integrator relative error per sub-step", ge=1e-9,
                              le=0.1)
    max_substeps: int = _p(2000, "–", "sub-step cap per outer step (then forced, and counted)",
                           ge=1, le=10000)


@dataclass(frozen=True)
class KinematicOptions(_Checked):
    """The kinematic baseline published on ``odom_kinematic`` (doc/model.md 3), with the parameters
    users of other odometry packages already tune.

    ``differential`` is diff_drive_controller's odometry: track speeds scaled by the left/right
    multipliers (its wheel-radius multipliers), tread ``B × tread_multiplier`` (its
    ``wheel_separation_multiplier``). ``icr`` is ICR kinematics (Martínez et al. 2005, IJRR
    24(8)): the ground-contact points of the tracks at lateral positions y_l, y_r do not slip,
    so ω = (u_r − u_l)/(y_l − y_r), v_x = (u_r y_l − u_l y_r)/(y_l − y_r), and the vehicle's ICR
    at x_v along base_link gives v_y = −x_v ω (REP-103 signs; the speed multipliers apply too).
    """

    _prefix = "kinematic."
    model: str = _p("differential", "–", "`differential` (diff_drive_controller's model with the "
                    "multipliers) or `icr` (ICR kinematics with the ICR positions)",
                    choices=("differential", "icr"))
    tread_multiplier: float = _p(1.0, "–", "effective tread = multiplier × `vehicle.tread_m` "
                                 "(diff_drive_controller's `wheel_separation_multiplier`; "
                                 "`differential`)", ge=0.1, le=10)
    left_speed_multiplier: float = _p(1.0, "–", "left track speed × multiplier "
                                      "(diff_drive_controller's `left_wheel_radius_multiplier`)",
                                      ge=0.1, le=10)
    right_speed_multiplier: float = _p(1.0, "–", "right track speed × multiplier "
                                       "(diff_drive_controller's "
                                       "`right_wheel_radius_multiplier`)", ge=0.1, le=10)
    # ICR positions within 100 m of base_link: beyond, 1e300 gave 1e299 m poses
    icr_left_m: Optional[float] = _p(None, "m", "lateral position y_l of the left track's ICR "
                                     "(`icr`)", default_text="+B/2", ge=-100, le=100)
    icr_right_m: Optional[float] = _p(None, "m", "lateral position y_r of the right track's ICR "
                                      "(`icr`)", default_text="−B/2", ge=-100, le=100)
    icr_longitudinal_m: float = _p(0.0, "m", "longitudinal position x_v of the vehicle's ICR "
                                   "(`icr`): v_y = −x_v ω", ge=-100, le=100)


SECTIONS: dict[str, type] = {"vehicle": Vehicle, "terrain": Terrain, "model": ModelOptions,
                             "kinematic": KinematicOptions}


@dataclass(frozen=True)
class NodeSettings(_Checked):
    """How the node (and the offline replay, which uses the same stepping) runs.

    Defaults follow diff_drive_controller where it has the same setting; covariances are the
    diagonals robot_localization reads (x, y, z, roll, pitch, yaw; 1e6 marks an unobserved axis).
    The bounds keep every value where the node can honour it (no overflowing step counts, no
    timer that takes a core, no infinite covariance).
    """

    rate_hz: float = _p(100.0, "Hz", "model step rate (fixed steps of 1/rate_hz)", ge=1.0,
                        le=2000.0)
    publish_rate_hz: Optional[float] = _p(
        None, "Hz", "rate of the timer that integrates up to the clock and publishes odometry "
        "(and tf); at most `rate_hz`", ge=0.1, le=2000.0, default_text="`rate_hz`")
    input: str = _p("sprockets", "–", "`sprockets`: Float64 on the two sprocket topics; "
                    "`joint_states`: JointState", choices=("sprockets", "joint_states"))
    input_unit: str = _p("mps", "–", "unit of Float64 inputs: `mps` track speed or `radps` "
                         "sprocket speed (× `vehicle.sprocket_radius_m`)", choices=("mps", "radps"))
    input_field: str = _p("velocity", "–", "JointState field read: `velocity` [rad/s] or "
                          "`position` [rad], differentiated between messages (wrap and reset "
                          "safe)", choices=("velocity", "position"))
    left_joint: str = _p("left_sprocket_joint", "–", "JointState name of the left sprocket")
    right_joint: str = _p("right_sprocket_joint", "–", "JointState name of the right sprocket")
    use_header_stamp: bool = _p(False, "–", "JointState inputs: time a sample by its "
                                "`header.stamp` (when non-zero) instead of its arrival")
    input_queue_size: int = _p(10, "–", "depth of each input subscription (best effort, as "
                               "robot_localization's `queue_size`): inputs that arrive while "
                               "the node is busy wait here, beyond it the oldest are lost; "
                               "raise it for fast inputs or bags played faster than real time",
                               ge=1, le=10000)
    left_sign: int = _p(1, "–", "1 or -1: multiplies the left input (a mirrored motor)", ge=-1,
                        le=1)
    right_sign: int = _p(1, "–", "1 or -1: multiplies the right input (a mirrored motor)",
                         ge=-1, le=1)
    odom_frame: str = _p("odom", "–", "header.frame_id of both odometry topics")
    base_frame: str = _p("base_link", "–", "child_frame_id of both odometry topics")
    publish_tf: bool = _p(False, "–", "broadcast `odom_frame` → `base_frame` on /tf "
                          "(tf2_msgs/TFMessage) from `tf_model`")
    tf_model: str = _p("dynamics", "–", "model whose pose goes to /tf: `dynamics` or "
                       "`kinematic`", choices=("dynamics", "kinematic"))
    pose_covariance_diagonal: tuple[float, ...] = _p(
        (1.0e-6, 1.0e-6, 1.0e6, 1.0e6, 1.0e6, 1.0e-6), "m², rad²",
        "pose covariance diagonal at reset (x, y, z, roll, pitch, yaw; the odom frame starts "
        "at the pose, so x, y, yaw are small), from where x, y, yaw grow with the twist "
        "covariance", ge=0.0, le=1.0e6, length=6, not_all_zero=True)
    twist_covariance_diagonal: tuple[float, ...] = _p(
        (0.001, 0.001, 1.0e6, 1.0e6, 1.0e6, 0.01), "(m/s)², (rad/s)²",
        "dynamics model (`odom`): twist error variance (v_x, v_y, v_z, ω_x, ω_y, ω_z); "
        "`calibrate` writes it", ge=0.0, le=1.0e6, length=6, not_all_zero=True)
    kinematic_twist_covariance_diagonal: tuple[float, ...] = _p(
        (0.001, 0.001, 1.0e6, 1.0e6, 1.0e6, 0.01), "(m/s)², (rad/s)²",
        "kinematic baseline (`odom_kinematic`): as `twist_covariance_diagonal`", ge=0.0,
        le=1.0e6, length=6, not_all_zero=True)
    twist_error_correlation_s: float = _p(
        1.0, "s", "dynamics model: correlation time τ of its twist error; the pose covariance "
        "grows with 2 τ × twist variance per second; `calibrate` writes it", gt=0.0, le=3600.0)
    kinematic_twist_error_correlation_s: float = _p(
        1.0, "s", "kinematic baseline: as `twist_error_correlation_s`", gt=0.0, le=3600.0)
    twist_scale_error: tuple[float, ...] = _p(
        (0.0, 0.0), "–",
        "dynamics model: relative 1-σ error of its (speed, yaw rate) scale that lasts a whole "
        "drive (a tread or slip unlike the calibration drives': snow, load, wear): the pose "
        "covariance adds σ_v × the displacement and σ_ω × the heading change since reset, "
        "fully correlated, which averaging twist noise cannot stand for; `calibrate` writes "
        "it from the held-out folds; with `heading_source` imu the yaw-rate term is 0",
        ge=0.0, le=1.0, length=2)
    kinematic_twist_scale_error: tuple[float, ...] = _p(
        (0.0, 0.0), "–", "kinematic baseline: as `twist_scale_error`", ge=0.0, le=1.0,
        length=2)
    twist_scale_correlation_s: float = _p(
        1.0e6, "s", "dynamics model: correlation time T of `twist_scale_error` (first-order "
        "Gauss–Markov): how long a drive's tread or slip stays what it was; 1e6: constant over "
        "a drive; `calibrate` chooses it on the held-out folds", gt=0.0, le=1.0e9)
    kinematic_twist_scale_correlation_s: float = _p(
        1.0e6, "s", "kinematic baseline: as `twist_scale_correlation_s`", gt=0.0, le=1.0e9)
    input_timeout_s: float = _p(0.5, "s", "an input older than this is stale: pose held, twist "
                                "zero with variance 1e6", ge=0.001, le=3600.0)
    stale_covariance_factor: float = _p(1000.0, "–", "pose covariance multiplier while the "
                                        "inputs are stale", ge=1.0, le=1.0e6)
    reset_on_time_jump: bool = _p(True, "–", "a clock jump (backwards, or forwards by more than "
                                  "`input_timeout_s` at once) resets both models to the origin")
    max_track_speed_mps: float = _p(30.0, "m/s", "faster inputs (absolute) are dropped as "
                                    "implausible", gt=0.0, le=1000.0)
    diagnostics_period_s: float = _p(1.0, "s", "period of /diagnostics (steady clock)", ge=0.1,
                                     le=3600.0)
    hardware_id: Optional[str] = _p(None, "–", "`hardware_id` of the diagnostic status",
                                    default_text="the node's fully qualified name")
    expected_input_rate_hz: float = _p(0.0, "Hz", "expected rate of each input; a rate outside "
                                       "± `input_rate_tolerance` of it is a diagnostic WARN "
                                       "(0: not checked)", ge=0.0, le=100000.0)
    input_rate_tolerance: float = _p(0.25, "–", "relative tolerance of "
                                     "`expected_input_rate_hz`", ge=0.0, le=1.0)
    interpolate_sim_time: bool = _p(True, "–", "on simulated time, stamp inputs that arrive "
                                    "between two /clock ticks with the steady time since the "
                                    "last tick (at most one tick interval)")
    adapt: bool = _p(False, "–", "re-fit both models' calibrated sets online against "
                     "`reference_topic` (the odometry itself is never moved by the reference)")
    reference_topic: str = _p("reference/odom", "–", "nav_msgs/Odometry position reference "
                              "(GNSS/INS, lidar localisation; pose in any fixed frame), with "
                              "`adapt` or `terrain_select: auto`", topic=True)
    reference_timeout_s: float = _p(1.0, "s", "an older reference freezes the adaptation; "
                                    "with `terrain_select: auto` a longer gap starts a new "
                                    "window", gt=0.0, le=3600.0)
    reference_position_variance: float = _p(
        0.0025, "m²", "variance of the reference's position (each axis), with "
        "`terrain_select: auto`: part of the variance of its motion over a window (default: "
        "5 cm, a GNSS/INS or lidar localisation)",
        gt=0.0, le=1.0e6)
    reference_yaw_variance: float = _p(
        3.0e-4, "rad²", "variance of the reference's heading, with `terrain_select: auto`: "
        "part of the variance of its motion over a window (default: 1°)", gt=0.0, le=1.0e6)
    adapt_window_s: float = _p(60.0, "s", "data each online fit sees", ge=10.0, le=600.0)
    adapt_period_s: float = _p(5.0, "s", "time between online fits", ge=1.0, le=3600.0)
    adapt_output_path: str = _p("trackdyn_odom_adapted.yaml", "–", "where `~/save_parameters` "
                                "writes the current set (a complete parameter file)")
    heading_source: str = _p("model", "–", "`model`: each model's own yaw rate; `imu`: the gyro on "
                             "`imu_topic` (bias-corrected) gives both models' heading, the "
                             "models their body velocity", choices=("model", "imu"))
    imu_topic: str = _p("imu/data", "–", "sensor_msgs/Imu topic of the gyro, with "
                        "`heading_source: imu`", topic=True)
    imu_timeout_s: float = _p(0.2, "s", "a gyro reading older than this is stale: the heading "
                              "falls back to the models' own yaw rate (diagnostic WARN)",
                              gt=0.0, le=60.0)
    imu_max_rate_radps: float = _p(20.0, "rad/s", "a reading beyond this (absolute) is taken "
                                   "for a saturated gyro and refused", gt=0.0, le=1000.0)
    imu_max_jump_radps: float = _p(5.0, "rad/s", "a reading this far from the previous good "
                                   "one is refused as a jump", gt=0.0, le=1000.0)
    imu_yaw_rate_variance: float = _p(1.0e-4, "(rad/s)²", "variance of the corrected gyro's "
                                      "yaw rate: the ω part of the twist covariance with the "
                                      "gyro's heading", gt=0.0, le=1.0e6)
    adapt_reference: str = _p("pose", "–", "what the online fits are fitted to: `pose` the "
                              "`reference_topic`; `gyro` the gyro's yaw rate alone (needs "
                              "`heading_source: imu`; adaptation goes on through a GNSS "
                              "outage); `both` the reference's pose with the gyro's yaw rate",
                              choices=("pose", "gyro", "both"))
    imu_yaw_axis: str = _p("z", "–", "IMU axis (in the IMU message's frame) that points along the "
                           "vehicle's +z (up), with its sign: `-z` for an IMU mounted upside "
                           "down", choices=("z", "-z", "x", "-x", "y", "-y"))
    imu_yaw_scale: float = _p(1.0, "–", "gyro scale factor: the yaw rate is (reading − bias) × "
                              "this; `calibrate` fits it against the truth heading",
                              ge=0.5, le=2.0)
    imu_observer_time_s: float = _p(0.05, "s", "with the gyro: time constant with which the "
                                    "dynamics model's yaw-rate state is pulled towards the "
                                    "gyro (its slip then follows the measured rotation)",
                                    gt=0.0, le=60.0)
    imu_still_speed_mps: float = _p(0.02, "m/s", "both tracks slower than this: standing "
                                    "still (the gyro's bias is estimated then)", gt=0.0, le=1.0)
    imu_quiet_radps: float = _p(0.02, "rad/s", "standing still also needs the gyro quiet: the "
                                "standard deviation of its readings over 1 s at most this",
                                gt=0.0, le=1.0)
    imu_bias_time_constant_s: float = _p(30.0, "s", "after the first standstill the bias "
                                         "follows later standstills with this time constant",
                                         gt=0.0, le=1.0e5)
    imu_max_bias_radps: float = _p(0.1, "rad/s", "the largest gyro bias taken as plausible: a "
                                   "steady reading beyond this while the tracks stand still is "
                                   "a turn the track speeds miss (or a faulty gyro), not a "
                                   "bias, and is not learnt (diagnostic WARN)",
                                   gt=0.0, le=1.0)

    terrain_files: Optional[tuple[str, ...]] = _p(
        None, "–", "the terrain library: parameter files as `calibrate` writes them, one per "
        "terrain (its `terrain.*`, `kinematic.*` and twist noise; its `vehicle.*` must be the "
        "node's); a terrain is named by its file's stem; empty: the node's own values are the "
        "one terrain", default_text="[]")
    terrain: Optional[str] = _p(None, "–", "the active terrain of `terrain_files`; the one "
                                "parameter writable at runtime (the models switch at the next "
                                "step, the pose carries on)",
                                default_text="the first of `terrain_files`")
    terrain_select: str = _p("fixed", "–", "what switches the terrain: `fixed` only the "
                             "`terrain` parameter; `topic` also the names on `terrain_topic`; "
                             "`auto` also the node itself, from the gyro on "
                             "`imu_topic` (whatever `heading_source`) and the motion of the "
                             "reference on `reference_topic` over windows",
                             choices=("fixed", "topic", "auto"))
    terrain_topic: str = _p("terrain", "–", "std_msgs/String topic of terrain names (e.g. a "
                            "terrain classifier's), with `terrain_select: topic`", topic=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("left_sign", "right_sign"):
            if getattr(self, name) == 0:
                raise ParameterError(f"{name} = 0: must be 1 or -1")
        if self.adapt_reference != "pose" and self.heading_source != "imu":
            raise ParameterError(f"adapt_reference = {self.adapt_reference}: needs "
                                 "heading_source = imu (the gyro subscription)")
        if self.terrain is not None and self.terrain_files and \
                self.terrain not in terrain_names(self.terrain_files):
            raise ParameterError(f"terrain = {self.terrain!r}: not in terrain_files (the "
                                 f"library: {', '.join(terrain_names(self.terrain_files))})")
        if self.terrain is not None and not self.terrain_files:
            raise ParameterError(f"terrain = {self.terrain!r}: needs terrain_files (the "
                                 "library it names a terrain of)")
        if self.terrain_select != "fixed" and not self.terrain_files:
            raise ParameterError(f"terrain_select = {self.terrain_select}: needs terrain_files")
        if self.adapt and self.terrain_files:
            raise ParameterError("adapt with terrain_files: not both (an online fit would "
                                 "replace the library's terrain values)")
        if self.publish_rate_hz is not None and self.publish_rate_hz > self.rate_hz:
            raise ParameterError(f"publish_rate_hz = {self.publish_rate_hz:g}: must be <= "
                                 f"rate_hz = {self.rate_hz:g} (nothing new to publish)")

    @property
    def publish_hz(self) -> float:
        """The publish timer's rate [Hz]: ``publish_rate_hz``, else ``rate_hz``."""
        return self.publish_rate_hz if self.publish_rate_hz is not None else self.rate_hz

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> "NodeSettings":
        """Settings from ``{name: value}`` (missing names keep their defaults); raises
        ParameterError for an unknown name or a bad value. The names ROS defines for every
        node are not settings: the readers of parameter files check and
        drop them first (:func:`trackdyn_odom.tools.io.rosnames.without_ros_names`)."""
        for name in values:
            if name not in NODE_SPEC_BY_NAME:
                raise ParameterError(f"unknown node parameter '{name}'")
        return cls(**{name: NODE_SPEC_BY_NAME[name].coerce(v) for name, v in values.items()})

    def as_dict(self) -> dict[str, Any]:
        return {s.name: getattr(self, s.name) for s in NODE_SPECS}


def terrain_names(files: tuple[str, ...]) -> tuple[str, ...]:
    """The terrain names of ``terrain_files``: each file's stem (``config/grip.yaml``:
    ``grip``)."""
    out = []
    for f in files:
        base = f.replace("\\", "/").rstrip("/").rsplit("/", 1)[-1]
        out.append(base.rsplit(".", 1)[0] if "." in base[1:] else base)
    return tuple(out)


MODEL_SPECS: tuple[Spec, ...] = tuple(s for name, cls in SECTIONS.items()
                                      for s in _specs_of(cls, name + "."))
NODE_SPECS: tuple[Spec, ...] = _specs_of(NodeSettings, "")
MODEL_SPEC_BY_NAME: dict[str, Spec] = {s.name: s for s in MODEL_SPECS}
NODE_SPEC_BY_NAME: dict[str, Spec] = {s.name: s for s in NODE_SPECS}
NODE_KEYS = frozenset(NODE_SPEC_BY_NAME)


def parameter_specs() -> Iterator[Spec]:
    """Every model parameter, section by section, in declaration order."""
    return iter(MODEL_SPECS)


def model_keys() -> frozenset[str]:
    """Dotted names of every model parameter."""
    return frozenset(MODEL_SPEC_BY_NAME)


@dataclass(frozen=True)
class Parameters:
    """A complete, validated model parameter set. Construct with :meth:`replace` or
    :func:`trackdyn_odom.tools.io.paramfile.load`."""

    vehicle: Vehicle = field(default_factory=Vehicle)
    terrain: Terrain = field(default_factory=Terrain)
    model: ModelOptions = field(default_factory=ModelOptions)
    kinematic: KinematicOptions = field(default_factory=KinematicOptions)

    def __post_init__(self) -> None:
        _check_consistency(self)

    def get(self, name: str) -> Any:
        """Value of a dotted parameter name such as ``terrain.shear_modulus_m``."""
        section, key = _split(name)
        return getattr(getattr(self, section), key)

    def replace(self, values: Mapping[str, Any]) -> "Parameters":
        """A copy with dotted-name overrides (typed values: numbers, strings, lists)."""
        by_section: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
        for name, value in values.items():
            section, key = _split(name)
            by_section[section][key] = MODEL_SPEC_BY_NAME[name].coerce(value)
        return Parameters(**{s: dataclasses.replace(getattr(self, s), **kv)
                             for s, kv in by_section.items()})

    def to_flat(self) -> dict[str, Any]:
        """All parameters as ``{dotted name: value}`` (lists for tuples, None kept)."""
        out: dict[str, Any] = {}
        for spec in MODEL_SPECS:
            v = self.get(spec.name)
            out[spec.name] = list(v) if isinstance(v, tuple) else v
        return out

    def icr_lateral_m(self) -> tuple[float, float]:
        """(y_l, y_r) [m] of the ``icr`` baseline: the given values, else ±B/2."""
        k, half = self.kinematic, 0.5 * self.vehicle.tread_m
        return (k.icr_left_m if k.icr_left_m is not None else half,
                k.icr_right_m if k.icr_right_m is not None else -half)

    def road_wheel_x(self) -> tuple[float, ...]:
        """Road-wheel centre positions x_s [m], front (s = 1) first, in base_link."""
        v = self.vehicle
        if v.road_wheel_x_m is not None:
            return v.road_wheel_x_m
        half = (v.contact_length_m - v.wheel_contact_length_m) / 2.0
        n = v.road_wheels
        return tuple(half - 2.0 * half * s / (n - 1) for s in range(n))


def _split(name: str) -> tuple[str, str]:
    if name not in MODEL_SPEC_BY_NAME:
        raise ParameterError(f"unknown parameter '{name}' (known: "
                             f"{', '.join(s.name for s in MODEL_SPECS)})")
    section, _, key = name.partition(".")
    return section, key


def _check_consistency(p: Parameters) -> None:
    y_l, y_r = p.icr_lateral_m()
    if not y_l - y_r > 1e-3:
        raise ParameterError(f"kinematic.icr_left_m = {y_l:g}, kinematic.icr_right_m = {y_r:g}: "
                             "the left ICR must lie left of the right one (y_l - y_r > 1 mm)")
    _check_layout(p)
    _check_validity(p)


G_MPS2 = 9.81


def validity_margins(p: Parameters) -> dict[str, float]:
    """The dimensionless quantities that bound the model's validity (see
    :func:`_check_validity`), with mu = tan phi + c_traction the soil's largest traction per
    unit weight:

    * ``pitch_over``: (mu + f) h / d, d the distance from the centre of gravity to the nearer
      end of the contact (the outer patch edge): below 1 no traction or braking the soil can
      give tips the vehicle over an end of its tracks;
    * ``roll_over``: kappa mu h / (B/2): below 1 no lateral grip rolls it over a track (and
      both tracks keep a positive load, N_side of Eq. 18);
    * ``cohesion_traction``: c 2 n b l / (m g), the traction cohesion alone gives, in weights;
    * ``gyration``: sqrt(I_z / m) / sqrt(L^2 + B^2), the radius of gyration over the footprint
      diagonal.
    """
    v, t = p.vehicle, p.terrain
    xs = p.road_wheel_x()
    mean = sum(xs) / len(xs)
    end_m = min(xs[0] - mean, mean - xs[-1]) + 0.5 * v.wheel_contact_length_m
    area = 2 * v.road_wheels * v.track_width_m * v.wheel_contact_length_m
    cohesion = t.cohesion_pa * area / (v.mass_kg * G_MPS2)
    mu = math.tan(math.radians(t.friction_angle_deg)) + cohesion
    return {"pitch_over": (mu + t.rolling_resistance) * v.cog_height_m / end_m,
            "roll_over": t.lateral_shear_ratio * mu * v.cog_height_m / (0.5 * v.tread_m),
            "cohesion_traction": cohesion,
            "gyration": math.sqrt(v.yaw_inertia_kgm2 / v.mass_kg)
            / math.hypot(v.contact_length_m, v.tread_m)}


def _check_validity(p: Parameters) -> None:
    """Refuse parameter combinations the model cannot represent (doc/model.md section 10), each
    with one message naming the parameters involved. The model has no pitch or roll motion:
    a vehicle the soil's traction could tip over an end of its tracks or roll over a track is
    outside it (wheels that lift are represented, see dynamics._wheel_loads; found by testing:
    h = 1.06 m on L = 0.5 m reached 248 m/s from 2 m/s track speeds before that, a fully
    unloaded inner track braked into nonsense). Cohesion gives traction without load; beyond
    the vehicle's weight it would tip any real vehicle and stiffens the model past its
    integrator. The radius of gyration is at least 10 % of the footprint diagonal (the tracks
    alone, 10-20 % of the mass at +-B/2, give about that; a uniform box 29 %); below that the
    yaw dynamics stiffens past the integrator's sub-step cap (found by testing: 2 % forced
    sub-steps). Above 100 % is no vehicle either.
    """
    v, t = p.vehicle, p.terrain
    m = validity_margins(p)
    soil = (f"terrain.friction_angle_deg = {t.friction_angle_deg:g}, terrain.cohesion_pa = "
            f"{t.cohesion_pa:g}")
    if not m["pitch_over"] < 1.0:
        raise ParameterError(
            f"vehicle.cog_height_m = {v.cog_height_m:g} with {soil}, terrain.rolling_resistance "
            f"= {t.rolling_resistance:g} and the road-wheel layout (vehicle.contact_length_m = "
            f"{v.contact_length_m:g}, vehicle.road_wheels = {v.road_wheels}): full traction "
            f"would tip the vehicle over an end of its tracks ((mu + f) h / d = "
            f"{m['pitch_over']:.3g}, must be < 1), which the model cannot represent")
    if not m["roll_over"] < 1.0:
        raise ParameterError(
            f"vehicle.cog_height_m = {v.cog_height_m:g} with vehicle.tread_m = {v.tread_m:g}, "
            f"terrain.lateral_shear_ratio = {t.lateral_shear_ratio:g} and {soil}: full lateral "
            f"grip would roll the vehicle over a track (kappa mu h / (B/2) = "
            f"{m['roll_over']:.3g}, must be < 1), which the model cannot represent")
    if not m["cohesion_traction"] <= 1.0:
        raise ParameterError(
            f"terrain.cohesion_pa = {t.cohesion_pa:g} on the contact area (2 n b l = "
            f"{2 * v.road_wheels * v.track_width_m * v.wheel_contact_length_m:.4g} m^2) of "
            f"vehicle.mass_kg = {v.mass_kg:g}: cohesion alone gives "
            f"{m['cohesion_traction']:.3g} times the vehicle's weight in traction (must be "
            "<= 1)")
    if not 0.1 <= m["gyration"] <= 1.0:
        raise ParameterError(
            f"vehicle.yaw_inertia_kgm2 = {v.yaw_inertia_kgm2:g} with vehicle.mass_kg = "
            f"{v.mass_kg:g}: the radius of gyration sqrt(I_z/m) is {m['gyration']:.3g} times the "
            f"footprint diagonal sqrt(L^2 + B^2) = "
            f"{math.hypot(v.contact_length_m, v.tread_m):.3g} m (must be 0.1-1)")


def _check_layout(p: Parameters) -> None:
    v = p.vehicle
    n, lw, half_L = v.road_wheels, v.wheel_contact_length_m, v.contact_length_m / 2.0
    if v.road_wheel_x_m is None:
        if n * lw > v.contact_length_m + 1e-12:
            raise ParameterError(
                f"vehicle.road_wheels = {n} with vehicle.wheel_contact_length_m = {lw:g}: "
                f"{n} patches do not fit in vehicle.contact_length_m = {v.contact_length_m:g}")
        return
    xs = v.road_wheel_x_m
    if len(xs) != n:
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: has {len(xs)} entries, "
                             f"vehicle.road_wheels = {n}")
    if any(b >= a for a, b in zip(xs, xs[1:])):
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: must be strictly "
                             "decreasing (front wheel first)")
    if xs[0] + lw / 2 > half_L + 1e-9 or xs[-1] - lw / 2 < -half_L - 1e-9:
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: patches of length {lw:g} "
                             f"must lie within +-L/2 = +-{half_L:g}")
    if any(a - b < lw - 1e-9 for a, b in zip(xs, xs[1:])):
        raise ParameterError(f"vehicle.road_wheel_x_m = {list(xs)}: patches of length {lw:g} "
                             "overlap")


def markdown_table(specs: tuple[Spec, ...]) -> str:
    """The Markdown table of ``specs``: name, unit, default, range, meaning (generated,
    tested). The range is the spec's bounds (choices are named in the meaning)."""
    rows = ["| name | unit | default | range | meaning |", "|---|---|---|---|---|"]
    for s in specs:
        bounds = ", ".join(f"{op} {getattr(s, k):g}" for k, op in
                           (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))
                           if getattr(s, k) is not None)
        rows.append(f"| `{s.name}` | {s.unit} | {s.doc_default()} | {bounds or '–'} | "
                    f"{s.text} |")
    return "\n".join(rows)


def edit_distance(a: str, b: str, limit: int = 2) -> int:
    """Levenshtein distance with adjacent transpositions (a typo's swap costs 1), or
    ``limit + 1`` once it is known to exceed ``limit``."""
    if abs(len(a) - len(b)) > limit:
        return limit + 1
    prev2: list[int] = []
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        row = [i] + [0] * len(b)
        for j, cb in enumerate(b, 1):
            row[j] = min(prev[j] + 1, row[j - 1] + 1, prev[j - 1] + (ca != cb))
            if i > 1 and j > 1 and ca == b[j - 2] and a[i - 2] == cb:
                row[j] = min(row[j], prev2[j - 2] + 1)
        if min(row) > limit:
            return limit + 1
        prev2, prev = prev, row
    return prev[-1]


def close_name(name: str, limit: int = 2, also: Iterable[str] = ()) -> Optional[str]:
    """The name of ours (or of ``also``: the loader adds ROS's) within ``limit`` edits of
    ``name`` (``heading_sourse``), the closest, or None: under a shared key (``/**``) such a
    name is a typo, not another node's parameter."""
    best: Optional[tuple[int, str]] = None
    for ours in sorted(s.name for s in MODEL_SPECS + NODE_SPECS) + sorted(also):
        d = edit_distance(name, ours, limit)
        if 0 < d <= limit and (best is None or d < best[0]):
            best = (d, ours)
    return best[1] if best else None


def did_you_mean(name: str) -> str:
    """`` (did you mean 'x'?)`` for a mistyped name of ours or a name of diff_drive_controller
    or robot_localization (:data:`OTHER_PACKAGE_NAMES`); else empty."""
    other = OTHER_NAMES.get(name)
    if other is not None:
        return f" (did you mean {other}?)"
    names = sorted(s.name for s in MODEL_SPECS + NODE_SPECS)
    close = difflib.get_close_matches(name, names, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def other_names_table() -> str:
    """The Markdown table of diff_drive_controller's and robot_localization's names."""
    rows = ["| their name | package | here |", "|---|---|---|"]
    rows += [f"| `{name}` | {pkg} | {ours} |"
             for name, (pkg, ours) in OTHER_PACKAGE_NAMES.items()]
    return "\n".join(rows) + "\n"

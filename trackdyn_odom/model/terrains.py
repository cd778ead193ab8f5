"""A library of terrains, and which one the models run on (no ROS, no files inside).

A terrain is what a calibration on one ground measures: the ``terrain.*`` and ``kinematic.*``
values and each model's twist noise (:data:`NOISE_KEYS`), read from one parameter file as
``calibrate`` writes it (:mod:`trackdyn_odom.tools.io.terrainfile` reads them). The vehicle
(``vehicle.*``), the model options (``model.*``) and every other node setting stay the
node's own: a terrain file calibrated on another vehicle is refused
(:meth:`TerrainLibrary.check_vehicle`).

:class:`TerrainSelector` is the one implementation of *which* terrain is active, shared by the
node and the offline replay: requests (a parameter set, a topic message, the automatic choice
of :mod:`.terrain_auto`) are queued and applied by the stepper at its next step boundary
(:meth:`~.stepping.FixedRateStepper.switch_terrain`): pose, heading and covariance carry on.
Every switch is kept in a timeline (time, name, why).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

from .parameters import KinematicOptions, NodeSettings, ParameterError, Parameters, Terrain, \
    Vehicle

#: node parameters a terrain carries: each model's twist noise, as ``calibrate`` measures it
NOISE_KEYS: tuple[str, ...] = (
    "twist_covariance_diagonal", "twist_error_correlation_s", "twist_scale_error",
    "twist_scale_correlation_s", "kinematic_twist_covariance_diagonal",
    "kinematic_twist_error_correlation_s", "kinematic_twist_scale_error",
    "kinematic_twist_scale_correlation_s")
#: unknown terrain names remembered (each warned once), and the characters kept of each
MAX_UNKNOWN_NAMES = 1000
MAX_NAME_CHARS = 200
#: ``terrain_select`` values
SELECT_MODES = ("fixed", "topic", "auto")
#: a file's vehicle value equals the node's within this relative difference (``calibrate``
#: writes 6 significant digits)
VEHICLE_RTOL = 1e-5


@dataclass(frozen=True)
class TerrainEntry:
    """One terrain of the library: its name (the file's stem), its soil and kinematic values,
    its twist noise (``{NOISE_KEYS name: value}``, only those the file gives) and the file."""

    name: str
    terrain: Terrain
    kinematic: KinematicOptions
    noise: Mapping[str, Any]
    source: str = ""

    def parameters(self, base: Parameters) -> Parameters:
        """``base`` (the node's vehicle and model options) on this terrain."""
        return dataclasses.replace(base, terrain=self.terrain, kinematic=self.kinematic)

    def settings(self, base: NodeSettings) -> NodeSettings:
        """``base`` (the node's settings) with this terrain's twist noise."""
        return dataclasses.replace(base, **dict(self.noise))


def vehicle_difference(vehicle: Vehicle, node_vehicle: Vehicle) -> Optional[str]:
    """The first ``vehicle.*`` value that differs between a terrain file and the node, as
    ``"vehicle.mass_kg = 61 (the node's 13000)"``, or None when they agree."""
    for f in dataclasses.fields(Vehicle):
        a, b = getattr(vehicle, f.name), getattr(node_vehicle, f.name)
        if _same(a, b):
            continue
        return f"vehicle.{f.name} = {_shown(a)} (the node's {_shown(b)})"
    return None


def _shown(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=VEHICLE_RTOL, abs_tol=1e-12)
    return bool(a == b)


class TerrainLibrary:
    """The terrains a node may run on, in the order given (the first is the default)."""

    def __init__(self, entries: Sequence[TerrainEntry], vehicle: Vehicle) -> None:
        """Raises ParameterError (one line) for an empty library, a duplicate name or a
        terrain whose file's vehicle differs from ``vehicle`` (the node's): see
        :meth:`check_vehicle`; the entries' own vehicles are checked by the reader."""
        if not entries:
            raise ParameterError("terrain_files: empty (give one parameter file per terrain)")
        seen: dict[str, str] = {}
        for e in entries:
            if e.name in seen:
                raise ParameterError(f"terrain_files: two terrains named {e.name!r} ({seen[e.name]}"
                                     f" and {e.source}); a terrain is named by its file's stem")
            seen[e.name] = e.source
        self.entries = tuple(entries)
        self.vehicle = vehicle
        self._by_name = {e.name: e for e in self.entries}

    @staticmethod
    def check_vehicle(name: str, source: str, vehicle: Vehicle, node_vehicle: Vehicle) -> None:
        """Raise ParameterError unless a terrain file's vehicle is the node's."""
        diff = vehicle_difference(vehicle, node_vehicle)
        if diff is not None:
            raise ParameterError(f"terrain {name!r} ({source}): {diff}: calibrated on another "
                                 "vehicle, not a terrain of this one")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.entries)

    def listing(self) -> str:
        """``"slick, grip"``: the names, for messages."""
        return ", ".join(self.names)

    def get(self, name: str) -> TerrainEntry:
        """The terrain ``name``; raises ParameterError naming the library for an unknown one."""
        entry = self._by_name.get(name)
        if entry is None:
            raise ParameterError(f"unknown terrain {name!r} (the library: {self.listing()})")
        return entry

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __len__(self) -> int:
        return len(self.entries)


@dataclass(frozen=True)
class Switch:
    """One change of the active terrain: when [ns], to what, and why (``start``,
    ``parameter``, ``topic``, ``auto``, ``option``)."""

    t_ns: int
    name: str
    why: str


class TerrainSelector:
    """Which terrain is active; requests wait for the stepper's next step boundary."""

    def __init__(self, library: TerrainLibrary, active: Optional[str] = None,
                 mode: str = "fixed") -> None:
        if mode not in SELECT_MODES:
            raise ParameterError(f"terrain_select = {mode!r}: must be one of "
                                 f"{', '.join(SELECT_MODES)}")
        self.library = library
        self.mode = mode
        self.active = library.get(active).name if active else library.names[0]
        self.since_ns: Optional[int] = None     # time of the last switch (None: since start)
        self.timeline: list[Switch] = []
        self._pending: Optional[tuple[str, str]] = None
        self._unknown_seen: set[str] = set()

    @property
    def entry(self) -> TerrainEntry:
        """The active terrain."""
        return self.library.get(self.active)

    @property
    def pending(self) -> Optional[tuple[str, str]]:
        """(name, why) of the switch waiting for the next step boundary, if any."""
        return self._pending

    def request(self, name: str, why: str) -> None:
        """Switch to ``name`` at the next step boundary; raises ParameterError naming the
        library for an unknown name (nothing changes then). The active name clears any
        pending request."""
        self.library.get(name)
        self._pending = None if name == self.active else (name, why)

    def on_message(self, name: str) -> str:
        """A terrain name from the terrain topic: '' taken (or already active), 'unknown'
        the first time an unknown name comes (the caller warns once), 'unknown_again' after;
        unknown names change nothing."""
        name = name.strip()
        if name not in self.library:
            key = name[:MAX_NAME_CHARS]             # bounded memory for a hostile topic
            if key in self._unknown_seen:
                return "unknown_again"
            if len(self._unknown_seen) < MAX_UNKNOWN_NAMES:
                self._unknown_seen.add(key)
            return "unknown"
        self.request(name, "topic")
        return ""

    def take_pending(self, t_ns: int) -> Optional[Switch]:
        """The pending switch, recorded as happening at ``t_ns`` (the stepper's step
        boundary), and made the active terrain; None when nothing waits."""
        if self._pending is None:
            return None
        name, why = self._pending
        self._pending = None
        self.active = name
        self.since_ns = int(t_ns)
        switch = Switch(int(t_ns), name, why)
        self.timeline.append(switch)
        return switch

    def start(self, t_ns: int) -> None:
        """Record the starting terrain at ``t_ns`` (the first entry of the timeline)."""
        if not self.timeline:
            self.timeline.append(Switch(int(t_ns), self.active, "start"))
            self.since_ns = int(t_ns)


class TerrainSwitcher:
    """Applies the selector's waiting switch to a stepper at its step boundary: the one code
    path of the node and the replay (:meth:`apply`)."""

    def __init__(self, selector: TerrainSelector, base_params: Parameters,
                 base_cfg: NodeSettings, auto: Optional[Any] = None) -> None:
        """``base_params``/``base_cfg``: the node's own values (vehicle, model options,
        settings); ``auto``: the automatic choice (:class:`~.terrain_auto.AutoTerrain`),
        told of every switch."""
        self.selector = selector
        self.base_params = base_params
        self.base_cfg = base_cfg
        self.auto = auto

    def start_values(self) -> tuple[Parameters, NodeSettings]:
        """The values to build the stepper with: the active terrain's."""
        entry = self.selector.entry
        return entry.parameters(self.base_params), entry.settings(self.base_cfg)

    def apply(self, stepper: Any) -> Optional[tuple[str, Switch]]:
        """Switch ``stepper`` (a :class:`~.stepping.FixedRateStepper`) to the waiting terrain
        at its current step boundary; returns (the terrain before, the switch) or None. The
        first call records the start of the timeline."""
        sel = self.selector
        t_ns = stepper.time_ns
        if not sel.timeline and t_ns is not None:
            sel.start(t_ns)
        if sel.pending is None:
            return None
        before = sel.active
        switch = sel.take_pending(t_ns if t_ns is not None else 0)
        assert switch is not None
        params, settings = self.start_values()
        stepper.switch_terrain(params, settings)
        if self.auto is not None:
            self.auto.switched(switch)
        return before, switch

"""Scenario files (TOML) -> frozen, validated dataclasses; the built-in scenarios.

A scenario holds everything a run needs: the robots and their roles, initial poses (world
frame, or the paper's formation coordinates (rho, theta, lambda) of Sec. 2 / eq 1), robot
limits, the leader's path, the formation shape and its scheduled changes, obstacles, the
control period T, the physics rate, gains, fault settings and zenoh settings.

The loader is generic over dataclass fields and their type hints, so configuration classes
owned by other modules (``agents.core.Gains``, ``agents.faults.FaultsConfig``, ...) can grow
fields without changes here. Every error names the file, the field path and what was
expected: ``"<file>: <field.path>: expected ..., got ..."``; an unknown key is refused with the
closest known key suggested.

This module is pure (stdlib, ``agents.core``, ``agents.faults``, ``protocol.session``,
``protocol.messages`` for the wire's bounds): the robot processes import it. It never imports
pymunk, zenoh, numpy or mcap.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import importlib.resources
import inspect
import math
import re
import sys
import tokenize
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from formation.agents.core import Gains, Limits, Pose, Slot, wrap_angle
from formation.agents.faults import (
    FaultsConfig,
    GilbertElliott,
    LinkFault,
    Partition,
    ProcessFault,
)
from formation.protocol.messages import (
    COUNT_MAX,
    DIST_MAX,
    POS_MAX,
    SCAN_BEAMS_MAX,
    TICK_MAX,
    TIME_MAX,
)
from formation.protocol.session import ZenohSettings

__all__ = [
    "Arena",
    "ArcSpec",
    "FormationChange",
    "FormationSpec",
    "Obstacle",
    "PathSpec",
    "RobotSpec",
    "Scenario",
    "SCAN_BEAMS_MAX",
    "ScenarioError",
    "SensedShape",
    "Scanner",
    "Sensing",
    "builtin_scenarios",
    "builtin_toml",
    "load_scenario",
    "parse_scenario",
    "reference_markdown",
    "to_toml",
    "with_overrides",
]

Role = Literal["leader", "follower"]
ObstacleKind = Literal["circle", "polygon", "segment"]


class ScenarioError(ValueError):
    """A scenario that cannot be loaded: ``"<file>: <field.path>: expected ..., got ..."``."""

    def __init__(self, file: str, path: str, expected: str, got: str) -> None:
        self.file = file
        self.path = path
        self.expected = expected
        self.got = got
        super().__init__(f"{file}: {path or '<top>'}: expected {expected}, got {got}")


class _Bad(Exception):
    """Internal: a field error without the file name (added where the file is known)."""

    def __init__(self, path: str, expected: str, got: str) -> None:
        super().__init__(path, expected, got)
        self.path = path
        self.expected = expected
        self.got = got


# ---------------------------------------------------------------------------------------------
# The scenario dataclasses. A trailing comment on a field is its documentation: the reference
# (docs/scenario-reference.md) is generated from these classes and those they contain.


@dataclass(frozen=True, slots=True)
class Scanner:
    """A planar range scanner on a robot: ``[robots.scanner]`` (measured at every control tick)."""

    beams: int = 64  # number of beams (at most 1024), evenly spread over the field of view
    # (a full turn: from -pi in steps of 2 pi / beams; less: from -fov/2 to +fov/2 inclusive)
    fov: float = 2.0 * math.pi  # [rad] field of view, centred on the heading; 2 pi: a full turn
    range_max: float = 10.0  # [m] reach; a beam that hits nothing within it reads range_max
    noise: float = 0.0  # [m] standard deviation of the range noise (seeded Gaussian, per robot)

    @property
    def full_turn(self) -> bool:
        """Whether the beams cover a full turn (then none repeats the first at +pi)."""
        return self.fov >= 2.0 * math.pi - 1e-9

    @property
    def angle_min(self) -> float:
        """[rad] bearing of the first beam in the robot frame (0 = heading, CCW +)."""
        if self.beams == 1:
            return 0.0
        return -math.pi if self.full_turn else -0.5 * self.fov

    @property
    def angle_increment(self) -> float:
        """[rad] bearing step between neighbouring beams (0 for a single beam)."""
        if self.beams == 1:
            return 0.0
        return self.fov / (self.beams if self.full_turn else self.beams - 1)


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """One robot: ``[[robots]]``."""

    id: str  # unique robot id, used in keys, logs and the formation spec
    role: Role  # "leader" (exactly one) or "follower"
    start: Pose  # initial pose: {x, y, yaw} (world frame) or {rho, theta, lam} (formation frame)
    limits: Limits = Limits()  # wheel base, wheel speed and acceleration limits, footprint radius
    mass: float = 10.0  # [kg] body mass
    law: str = "paper"  # its law: "paper", "desai", "gradient" or "package.module:Name" (laws.md)
    scanner: Scanner | None = None  # a planar range scanner ([robots.scanner]); none: no scan


@dataclass(frozen=True, slots=True)
class ArcSpec:
    """One piece of a curvature schedule: ``[[path.schedule]]``."""

    length: float  # [m] arc length of this piece
    k: float  # [1/m] signed curvature (> 0 turns left, counter-clockwise; 0 is straight)


@dataclass(frozen=True, slots=True)
class PathSpec:
    """The leader's planned path: ``[path]``, either waypoints or a curvature schedule."""

    waypoints: tuple[
        tuple[float, float], ...
    ] = ()  # [m] world points [[x, y], ...] to pass in order
    schedule: tuple[ArcSpec, ...] = ()  # arcs by arc length from the leader's start pose
    v_max: float = 1.0  # [m/s] numerator of the leader's speed law (eq 4)
    k_max: float = 0.5  # [1/m] bound of the fitted curvature |k| (eqs 5-8)


@dataclass(frozen=True, slots=True)
class FormationChange:
    """A scheduled change of the desired shape: ``[[formation.changes]]``."""

    t: float  # [s] simulated time at which the new slots apply
    followers: dict[str, Slot]  # new slots of the followers that change: {id = {d_q, l_q}}


@dataclass(frozen=True, slots=True)
class SensedShape:
    """The shape sensed, not scheduled: ``[formation.sensed]`` (agents.passage).

    The leader measures with its scanner the free width across its path ahead and scales the
    written shape (every d_q and l_q by one factor) so that the outermost slot on each side
    keeps a robot's radius plus ``margin`` from that side's obstacles; its outer offset D (the
    largest |d_q|) stays in [d_min, d_max]. Each change is announced on /formation/spec as a
    scheduled one would be. Needs a scanner on the leader; excludes [[formation.changes]].
    """

    d_min: float  # [m] smallest outer offset D (largest |d_q|) the shape may shrink to
    d_max: float | None = None  # [m] D when the way is wide; default: the written shape's
    margin: float = 1.0  # [m] clearance kept beyond a robot's radius on each side of the path
    look_ahead: float = 20.0  # [m] path ahead of the leader over which the width is taken
    step: float = 0.5  # [m] D is d_min plus a whole number of steps (or d_max)
    widen: float = 0.5  # [m] width hysteresis: the way must allow D + widen before widening
    hold: float = 5.0  # [m] distance hysteresis: ... all along this much of the leader's travel
    cell: float = 0.25  # [m] cell side in path coordinates in which returns are counted
    confirm: int = 3  # scans that returned in one cell that make it an obstacle (not a robot)


@dataclass(frozen=True, slots=True)
class FormationSpec:
    """The desired formation: ``[formation]``."""

    origin: tuple[float, float] = (
        0.0,
        0.0,
    )  # [m] origin O of the formation frame for {rho, theta, lam} starts
    followers: dict[str, Slot] = field(
        default_factory=dict
    )  # slot of every follower: {id = {d_q, l_q}}
    changes: tuple[FormationChange, ...] = ()  # scheduled shape changes, in time order
    shape: str | None = (
        None  # instead of explicit slots: a shape name for agents.geometry.formation_slots
    )
    offset: float = 2.0  # [m] with shape: lateral step between neighbouring slots
    spacing: float = 4.0  # [m] with shape: spacing step between neighbouring slots
    sensed: SensedShape | None = None  # the leader scales the shape to the sensed width


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A static obstacle: ``[[obstacles]]``."""

    kind: ObstacleKind  # "circle" (centre, radius), "polygon" (convex points)
    # or "segment" (a polyline of points with a thickness)
    centre: tuple[float, float] | None = None  # [m] circle centre
    radius: float = 0.0  # [m] circle radius
    points: tuple[tuple[float, float], ...] = ()  # [m] polygon corners (convex) or polyline points
    thickness: float = 0.1  # [m] segment (wall) thickness


@dataclass(frozen=True, slots=True)
class Arena:
    """Arena walls: ``[arena]``, an axis-aligned rectangle."""

    xmin: float  # [m]
    ymin: float  # [m]
    xmax: float  # [m] > xmin
    ymax: float  # [m] > ymin
    thickness: float = 0.2  # [m] wall thickness


@dataclass(frozen=True, slots=True)
class Sensing:
    """What the robots measure: ``[sensing]``."""

    pose_noise_xy: float = 0.0  # [m] standard deviation of the measured x and y (seeded Gaussian)
    pose_noise_yaw: float = 0.0  # [rad] standard deviation of the measured yaw
    obstacle_sensor: bool = False  # the leader has a range/bearing obstacle sensor
    sensor_range: float = 10.0  # [m] maximum range of the obstacle sensor
    sensor_beams: int = 16  # number of beams, evenly spread over a full turn


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole scenario file (top level)."""

    name: str  # scenario name
    duration: float  # [s] simulated duration of a run
    robots: tuple[RobotSpec, ...]  # every robot, leader first or not; file order is kept
    path: PathSpec  # the leader's planned path
    formation: FormationSpec  # the desired formation and its changes
    description: str = ""  # one line shown in listings
    seed: int = 0  # run seed (sensor noise, fault streams)
    control_period: float = 1.0  # [s] control period T (Table 1)
    physics_rate: float = 100.0  # [Hz] physics substeps per second; T * rate must be an integer
    leader: str = ""  # id of the leader; defaults to the robot whose role is "leader"
    control: Gains = Gains()  # gains and bounds of the follower laws (Fig. 2, eqs 18-21)
    obstacles: tuple[Obstacle, ...] = ()  # static obstacles
    arena: Arena | None = None  # arena walls; none: an open plane
    sensing: Sensing = Sensing()  # measurement noise and the obstacle sensor
    faults: FaultsConfig = FaultsConfig()  # network and process faults (agents.faults)
    zenoh: ZenohSettings = ZenohSettings()  # zenoh session settings (protocol.session)
    source: str = ""  # (not in the file) the file path, or "builtin:<name>"
    text: str = ""  # (not in the file) the TOML text, recorded in the log

    @property
    def followers(self) -> tuple[str, ...]:
        """Ids of the followers, in file order."""
        return tuple(r.id for r in self.robots if r.role == "follower")

    def robot(self, robot_id: str) -> RobotSpec:
        """The spec of robot ``robot_id`` (KeyError if there is none)."""
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)

    def slots_at(self, t: float) -> dict[str, Slot]:
        """The desired slot of every follower at simulated time ``t`` [s] (changes applied)."""
        slots = dict(self.formation.followers)
        for change in self.formation.changes:
            if change.t <= t:
                slots.update(change.followers)
        return slots


# Fields that are not read from the file.
_DERIVED = {(Scenario, "source"), (Scenario, "text")}


# ---------------------------------------------------------------------------------------------
# Ranges, checked on the constructed objects (so that with_overrides re-validates too).


@dataclass(frozen=True, slots=True)
class _Range:
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def ok(self, x: float) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))

    def describe(self) -> str:
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        return "a number " + " and ".join(parts)


_POSITIVE = _Range(lo=0.0, lo_open=True)
_NON_NEGATIVE = _Range(lo=0.0)
_PROBABILITY = _Range(lo=0.0, hi=1.0)
_AT_LEAST_ONE = _Range(lo=1.0)

_RANGES: dict[tuple[type, str], _Range] = {
    (Scenario, "duration"): _POSITIVE,
    (Scenario, "control_period"): _POSITIVE,
    (Scenario, "physics_rate"): _POSITIVE,
    (Scenario, "seed"): _NON_NEGATIVE,
    (RobotSpec, "mass"): _POSITIVE,
    (Limits, "wheel_base"): _POSITIVE,
    (Limits, "v_wheel_max"): _POSITIVE,
    (Limits, "a_wheel_max"): _POSITIVE,
    (Limits, "radius"): _POSITIVE,
    (ArcSpec, "length"): _POSITIVE,
    (PathSpec, "v_max"): _POSITIVE,
    (PathSpec, "k_max"): _POSITIVE,
    (Slot, "l_q"): _POSITIVE,
    (FormationChange, "t"): _NON_NEGATIVE,
    (FormationSpec, "spacing"): _POSITIVE,
    (SensedShape, "d_min"): _POSITIVE,
    (SensedShape, "d_max"): _POSITIVE,
    (SensedShape, "margin"): _NON_NEGATIVE,
    (SensedShape, "look_ahead"): _POSITIVE,
    (SensedShape, "step"): _POSITIVE,
    (SensedShape, "widen"): _NON_NEGATIVE,
    (SensedShape, "hold"): _NON_NEGATIVE,
    (SensedShape, "cell"): _POSITIVE,
    (SensedShape, "confirm"): _AT_LEAST_ONE,
    (Obstacle, "radius"): _NON_NEGATIVE,
    (Obstacle, "thickness"): _NON_NEGATIVE,
    (Arena, "thickness"): _POSITIVE,
    (Sensing, "pose_noise_xy"): _NON_NEGATIVE,
    (Sensing, "pose_noise_yaw"): _NON_NEGATIVE,
    (Sensing, "sensor_range"): _POSITIVE,
    (Sensing, "sensor_beams"): _AT_LEAST_ONE,
    (Scanner, "beams"): _Range(lo=1.0, hi=float(SCAN_BEAMS_MAX)),
    (Scanner, "fov"): _Range(lo=0.0, lo_open=True, hi=2.0 * math.pi),
    (Scanner, "range_max"): _Range(lo=0.0, lo_open=True, hi=DIST_MAX),
    (Scanner, "noise"): _NON_NEGATIVE,
    (Gains, "k_1"): _NON_NEGATIVE,
    (Gains, "k_2"): _NON_NEGATIVE,
    (Gains, "k_l"): _NON_NEGATIVE,
    (Gains, "k_d"): _NON_NEGATIVE,
    (Gains, "e_2"): _POSITIVE,
    (Gains, "r_1"): _POSITIVE,
    (Gains, "r_2"): _POSITIVE,
    (FaultsConfig, "stale_after"): _POSITIVE,
    (FaultsConfig, "slow_after"): _POSITIVE,
    (FaultsConfig, "stop_after"): _POSITIVE,
    (FaultsConfig, "command_timeout"): _POSITIVE,
    (LinkFault, "latency"): _NON_NEGATIVE,
    (LinkFault, "jitter"): _NON_NEGATIVE,
    (LinkFault, "loss"): _PROBABILITY,
    (LinkFault, "reorder"): _PROBABILITY,
    (LinkFault, "duplicate"): _PROBABILITY,
    (LinkFault, "corrupt"): _PROBABILITY,
    (GilbertElliott, "p_gb"): _PROBABILITY,
    (GilbertElliott, "p_bg"): _PROBABILITY,
    (GilbertElliott, "loss_good"): _PROBABILITY,
    (GilbertElliott, "loss_bad"): _PROBABILITY,
    (Partition, "start"): _NON_NEGATIVE,
    (ProcessFault, "at"): _NON_NEGATIVE,
}


# ---------------------------------------------------------------------------------------------
# Generic coercion of TOML values (or already-built objects) by type hint.

_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = typing.get_type_hints(cls)
        _HINTS[cls] = hints
    return hints


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _toml_type(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    if dataclasses.is_dataclass(value):
        return type(value).__name__
    return type(value).__name__


def _show(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{_toml_type(value)} {text}"


def _describe(hint: Any) -> str:
    """A human description of what a type hint accepts."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is bool:
        return "a boolean (true or false)"
    if hint is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args if a is not type(None))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_plural(args[0])}"
        return f"an array of {len(args)} ({', '.join(_describe(a) for a in args)})"
    if origin is dict:
        return f"a table of {_plural(args[1])} by name"
    if dataclasses.is_dataclass(hint):
        return f"a table ({hint.__name__})"
    return str(hint)


def _plural(hint: Any) -> str:
    if dataclasses.is_dataclass(hint):
        return f"tables ({hint.__name__})"
    if typing.get_origin(hint) is tuple:
        return "arrays " + _describe(hint).removeprefix("an array ")
    simple = {float: "numbers", int: "integers", bool: "booleans", str: "strings"}
    return simple.get(hint, _describe(hint))


_Custom = Callable[[Any, str], Any]


def _coerce(hint: Any, value: Any, path: str) -> Any:
    """Check ``value`` against ``hint`` and build it; raises _Bad naming ``path``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return _coerce_dataclass(hint, value, path)
    if origin is Literal:
        for a in args:
            if type(value) is type(a) and value == a:
                return value
        raise _Bad(path, _describe(hint), _show(value))
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _coerce(options[0], value, path)
        for option in options:
            try:
                return _coerce(option, value, path)
            except _Bad:
                continue
        raise _Bad(path, _describe(hint), _show(value))
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _Bad(path, _describe(hint), _show(value))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _Bad(path, _describe(hint), f"{_show(value)} of length {len(value)}")
        return tuple(
            _coerce(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        if not isinstance(value, Mapping):
            raise _Bad(path, _describe(hint), _show(value))
        out = {}
        for k, v in value.items():
            out[_coerce(args[0], k, path)] = _coerce(args[1], v, _join(path, str(k)))
        return out
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise _Bad(path, "a finite number", _show(value))
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is Any:
        return value
    else:
        raise TypeError(f"scenario loader: unsupported type hint {hint!r} at {path}")
    raise _Bad(path, _describe(hint), _show(value))


def _coerce_dataclass(cls: type, value: Any, path: str) -> Any:
    if isinstance(value, cls):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(cls) if f.init}
    if not isinstance(value, Mapping):
        raise _Bad(path, _describe(cls), _show(value))
    hints = _hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init and (cls, f.name) not in _DERIVED]
    for key in value:
        if key not in known and (cls, key) not in _DERIVED:
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _Bad(
                _join(path, str(key)),
                f"a known key of {cls.__name__} ({', '.join(known)}){hint}",
                f"unknown key {key!r}",
            )
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init or (cls, f.name) in _DERIVED:
            continue
        sub = _join(path, f.name)
        if f.name in value:
            custom = _CUSTOM.get((cls, f.name))
            raw = value[f.name]
            kwargs[f.name] = custom(raw, sub) if custom else _coerce(hints[f.name], raw, sub)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _Bad(sub, f"{_describe(hints[f.name])} (a required field)", "nothing")
    for name, v in kwargs.items():  # ranges first: precise paths before the class's own checks
        rng = _RANGES.get((cls, name))
        if rng is not None and isinstance(v, int | float) and not rng.ok(v):
            raise _Bad(_join(path, name), rng.describe(), _show(v))
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # the class validates itself (e.g. agents.faults)
        raise _Bad(path or "<top>", f"valid {cls.__name__} settings", str(exc)) from None


_PI_ANGLE = re.compile(r"^\s*([-+])?\s*(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+)?\s*\*?\s*pi\s*$")


def _angle(value: Any, path: str) -> float:
    """An angle [rad]: a number, or a string "<c>pi" / "<c>*pi" / "pi" meaning c * pi."""
    if isinstance(value, str):
        m = _PI_ANGLE.match(value)
        if m:
            sign = -1.0 if m.group(1) == "-" else 1.0
            return sign * float(m.group(2) or 1.0) * math.pi
        raise _Bad(path, 'an angle: a number [rad] or a string like "0.5pi"', _show(value))
    return _coerce(float, value, path)


_POSE_KEYS = ("x", "y", "yaw")
_POLAR_KEYS = ("rho", "theta", "lam")


def _start(value: Any, path: str) -> Pose:
    """A start pose: {x, y, yaw} in the world frame, or {rho, theta, lam} (formation frame).

    Formation coordinates are turned into the world frame once [formation].origin is known:
    until then the pose carries (rho, theta, lam) in (x, y, yaw) and is marked in _POLAR_STARTS.
    """
    if isinstance(value, Pose):
        return value
    if not isinstance(value, Mapping):
        raise _Bad(path, "a table {x, y, yaw} or {rho, theta, lam}", _show(value))
    keys = set(value)
    if keys & set(_POLAR_KEYS):
        wanted = _POLAR_KEYS
    else:
        wanted = _POSE_KEYS
    for key in value:
        if key not in wanted:
            close = difflib.get_close_matches(str(key), _POSE_KEYS + _POLAR_KEYS, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _Bad(
                _join(path, str(key)),
                f"the keys {{x, y, yaw}} or {{rho, theta, lam}}{hint}",
                f"unknown key {key!r}",
            )
    for key in wanted:
        if key not in value:
            raise _Bad(_join(path, key), "a number (a required field)", "nothing")
    if wanted is _POLAR_KEYS:
        rho = _coerce(float, value["rho"], _join(path, "rho"))
        if rho < 0.0:
            raise _Bad(_join(path, "rho"), "a number >= 0", _show(value["rho"]))
        return _PolarPose(
            rho,
            _angle(value["theta"], _join(path, "theta")),
            _angle(value["lam"], _join(path, "lam")),
        )
    return Pose(
        _coerce(float, value["x"], _join(path, "x")),
        _coerce(float, value["y"], _join(path, "y")),
        wrap_angle(_angle(value["yaw"], _join(path, "yaw"))),
    )


@dataclass(frozen=True, slots=True)
class _PolarPose:
    """A start given in formation coordinates, resolved against [formation].origin."""

    rho: float  # [m]
    theta: float  # [rad]
    lam: float  # [rad]

    def world(self, origin: tuple[float, float]) -> Pose:
        """Formation coordinates (rho, theta, lambda) about O -> world pose (Sec. 2, eq 1)."""
        return Pose(
            origin[0] + self.rho * math.cos(self.theta),
            origin[1] + self.rho * math.sin(self.theta),
            wrap_angle(self.lam),
        )


_CUSTOM: dict[tuple[type, str], _Custom] = {(RobotSpec, "start"): _start}


# ---------------------------------------------------------------------------------------------
# Validation of the constructed objects: ranges, then cross-field rules.


def _check_ranges(obj: Any, path: str) -> None:
    if not dataclasses.is_dataclass(obj):
        return
    cls = type(obj)
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        sub = _join(path, f.name)
        rng = _RANGES.get((cls, f.name))
        if rng is not None and value is not None and not rng.ok(value):
            raise _Bad(sub, rng.describe(), _show(value))
        if dataclasses.is_dataclass(value):
            _check_ranges(value, sub)
        elif isinstance(value, tuple):
            for i, v in enumerate(value):
                _check_ranges(v, f"{sub}[{i}]")
        elif isinstance(value, dict):
            for k, v in value.items():
                _check_ranges(v, _join(sub, str(k)))


def _point_segment_distance(p: tuple[float, float], a: Any, b: Any) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    s = 0.0 if den == 0.0 else max(0.0, min(1.0, ((p[0] - ax) * dx + (p[1] - ay) * dy) / den))
    return math.hypot(p[0] - ax - s * dx, p[1] - ay - s * dy)


def obstacle_clearance(obstacle: Obstacle, p: tuple[float, float]) -> float:
    """Distance [m] from point ``p`` to the surface of ``obstacle`` (< 0 inside a solid)."""
    if obstacle.kind == "circle":
        assert obstacle.centre is not None
        return math.hypot(p[0] - obstacle.centre[0], p[1] - obstacle.centre[1]) - obstacle.radius
    pts = obstacle.points
    if obstacle.kind == "segment":
        edges = zip(pts, pts[1:], strict=False)
        return min(_point_segment_distance(p, a, b) for a, b in edges) - 0.5 * obstacle.thickness
    edges = list(zip(pts, pts[1:] + pts[:1], strict=True))
    d = min(_point_segment_distance(p, a, b) for a, b in edges)
    return -d if _inside_convex(p, pts) else d


def _cross(o: Any, a: Any, b: Any) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _inside_convex(p: tuple[float, float], pts: tuple[tuple[float, float], ...]) -> bool:
    signs = {_cross(a, b, p) > 0.0 for a, b in zip(pts, pts[1:] + pts[:1], strict=True)}
    return len(signs) == 1


def _is_convex(pts: tuple[tuple[float, float], ...]) -> bool:
    n = len(pts)
    turns = [_cross(pts[i], pts[(i + 1) % n], pts[(i + 2) % n]) for i in range(n)]
    return all(t > 0.0 for t in turns) or all(t < 0.0 for t in turns)


def _link_pattern_ok(pattern: str) -> bool:
    if pattern == "*":
        return True
    parts = pattern.split("->")
    return len(parts) == 2 and all(p.strip() for p in parts)


# What the wire and the log can carry (protocol.messages): a scenario beyond them is refused at
# load, not found out mid-run by a receiver that drops every message.
PERIOD_MIN = 1e-6  # [s] shortest control period: log times are integer ns, ticks >= 1 us apart


def _check_bounds(s: Scenario) -> None:
    """Duration, period and rate within the wire's time, tick and count limits (ticks per run
    duration / control_period, physics substeps per run duration * physics_rate); coordinates
    within its position limit ``POS_MAX`` [m] and slot offsets within ``DIST_MAX`` [m]."""
    if s.duration > TIME_MAX:
        raise _Bad(
            "duration", f"a time <= {TIME_MAX:g} s (the wire's time limit)", _show(s.duration)
        )
    if s.control_period < PERIOD_MIN:
        raise _Bad(
            "control_period",
            f"a period >= {PERIOD_MIN:g} s (log times are integer ns)",
            _show(s.control_period),
        )
    # The wire's tick index k <= TICK_MAX = 2**53 then holds by construction:
    # duration / control_period <= TIME_MAX / PERIOD_MIN = 1e15 < 2**53.
    assert TIME_MAX / PERIOD_MIN < TICK_MAX
    substeps = s.duration * s.physics_rate
    if substeps > COUNT_MAX:
        raise _Bad(
            "physics_rate",
            f"at most 2**53 physics substeps per run: duration * physics_rate <= {COUNT_MAX}",
            f"{s.duration:g} s * {s.physics_rate:g} Hz = {substeps:.3g} substeps",
        )
    lim = f"|coordinate| <= {POS_MAX:g} m (the wire's position limit)"

    def point(path: str, xy: Any) -> None:
        for axis, v in zip("xy", xy, strict=False):
            if abs(v) > POS_MAX:
                raise _Bad(f"{path}.{axis}" if path.endswith("start") else path, lim, _show(v))

    for i, r in enumerate(s.robots):
        point(f"robots[{i}].start", (r.start.x, r.start.y))
    for i, xy in enumerate(s.path.waypoints):
        point(f"path.waypoints[{i}]", xy)
    point("formation.origin", s.formation.origin)
    for i, ob in enumerate(s.obstacles):
        if ob.centre is not None:
            point(f"obstacles[{i}].centre", ob.centre)
        for j, xy in enumerate(ob.points):
            point(f"obstacles[{i}].points[{j}]", xy)
    if s.arena is not None:
        for name in ("xmin", "ymin", "xmax", "ymax"):
            point(f"arena.{name}", (getattr(s.arena, name),))
    slots = [(f"formation.followers.{k}", v) for k, v in s.formation.followers.items()]
    for i, c in enumerate(s.formation.changes):
        slots += [(f"formation.changes[{i}].followers.{k}", v) for k, v in c.followers.items()]
    for path, slot in slots:
        for name in ("d_q", "l_q"):
            v = getattr(slot, name)
            if abs(v) > DIST_MAX:
                raise _Bad(
                    f"{path}.{name}", f"|{name}| <= {DIST_MAX:g} m (the wire's limit)", _show(v)
                )


def _check_laws(s: Scenario) -> None:
    """Every robot's law resolves (agents.registry), [control] law for every follower."""
    from formation.agents import registry

    def check(path: str, name: str, role: str, robot: str) -> None:
        try:
            registry.check(name, role)
        except registry.LawError as e:
            raise _Bad(path, f"a {role} law", f"{name!r} for robot {robot}: {e}") from None

    for i, r in enumerate(s.robots):
        if r.role == "follower" and s.control.law:
            check("control.law", s.control.law, "follower", r.id)
        else:
            check(f"robots[{i}].law", r.law, r.role, r.id)


def _validate(s: Scenario) -> Scenario:
    """Ranges and cross-field rules; returns the scenario with derived fields resolved."""
    _check_ranges(s, "")
    if not s.robots:
        raise _Bad("robots", "at least one robot", "an empty array")
    ids: list[str] = []
    for i, r in enumerate(s.robots):
        if not r.id or not re.fullmatch(r"[A-Za-z0-9_\-]+", r.id):
            raise _Bad(
                f"robots[{i}].id", "a non-empty id of letters, digits, '_' or '-'", _show(r.id)
            )
        if r.id in ids:
            raise _Bad(f"robots[{i}].id", "a unique robot id", f"a second {r.id!r}")
        ids.append(r.id)
    leaders = [r.id for r in s.robots if r.role == "leader"]
    if len(leaders) != 1:
        raise _Bad("robots", "exactly one robot with role 'leader'", f"{len(leaders)}: {leaders}")
    if s.leader and s.leader != leaders[0]:
        raise _Bad(
            "leader", f"the id of the robot whose role is 'leader' ({leaders[0]!r})", repr(s.leader)
        )
    s = dataclasses.replace(s, leader=leaders[0])
    _check_laws(s)

    # Starts given in formation coordinates resolve against the formation origin.
    robots = tuple(
        dataclasses.replace(r, start=r.start.world(s.formation.origin))
        if isinstance(r.start, _PolarPose)
        else r
        for r in s.robots
    )
    s = dataclasses.replace(s, robots=robots)

    n = round(s.control_period * s.physics_rate)
    if n < 1 or abs(n - s.control_period * s.physics_rate) > 1e-6 * max(1, n):
        raise _Bad(
            "physics_rate",
            "a rate that gives a whole number of substeps per control period",
            f"{s.physics_rate:g} Hz for T = {s.control_period:g} s",
        )
    if s.control_period > s.duration:
        raise _Bad(
            "control_period", f"a period <= duration ({s.duration:g} s)", f"{s.control_period:g}"
        )
    _check_bounds(s)

    # Path: exactly one of waypoints and schedule.
    p = s.path
    if bool(p.waypoints) == bool(p.schedule):
        raise _Bad(
            "path",
            "exactly one of 'waypoints' and 'schedule'",
            "both" if p.waypoints else "neither",
        )
    if p.waypoints and len(p.waypoints) < 2:
        raise _Bad("path.waypoints", "at least 2 points", f"{len(p.waypoints)}")
    for i, arc in enumerate(p.schedule):
        if abs(arc.k) > p.k_max:
            raise _Bad(
                f"path.schedule[{i}].k", f"|k| <= path.k_max ({p.k_max:g} 1/m)", f"{arc.k:g}"
            )

    # Formation: the shape helper or explicit slots, one per follower.
    followers = s.followers
    f = s.formation
    if f.shape is not None:
        if f.followers:
            raise _Bad("formation.shape", "either 'shape' or explicit 'followers' slots", "both")
        f = dataclasses.replace(f, followers=_shape_slots(f, followers), shape=None)
        s = dataclasses.replace(s, formation=f)
    for fid in followers:
        if fid not in f.followers:
            raise _Bad(
                f"formation.followers.{fid}", "a slot {d_q, l_q} for every follower", "nothing"
            )
    for fid in f.followers:
        if fid not in followers:
            raise _Bad(
                f"formation.followers.{fid}", f"a follower id (one of {list(followers)})", repr(fid)
            )
    last = -math.inf
    for i, change in enumerate(f.changes):
        if change.t < last:
            raise _Bad(
                f"formation.changes[{i}].t", f"times in order (>= {last:g})", f"{change.t:g}"
            )
        if change.t > s.duration:
            raise _Bad(
                f"formation.changes[{i}].t",
                f"a time <= duration ({s.duration:g} s)",
                f"{change.t:g}",
            )
        last = change.t
        for fid in change.followers:
            if fid not in followers:
                raise _Bad(
                    f"formation.changes[{i}].followers.{fid}",
                    f"a follower id (one of {list(followers)})",
                    repr(fid),
                )

    if f.sensed is not None:
        s = _validate_sensed(s)

    # Obstacles and arena.
    for i, ob in enumerate(s.obstacles):
        where = f"obstacles[{i}]"
        if ob.kind == "circle":
            if ob.centre is None:
                raise _Bad(f"{where}.centre", "a centre [x, y] for a circle", "nothing")
            if ob.radius <= 0.0:
                raise _Bad(f"{where}.radius", "a number > 0 for a circle", _show(ob.radius))
        elif ob.kind == "polygon":
            if len(ob.points) < 3 or not _is_convex(ob.points):
                raise _Bad(
                    f"{where}.points",
                    "at least 3 corners of a convex polygon",
                    _show(list(ob.points)),
                )
        elif len(ob.points) < 2:
            raise _Bad(f"{where}.points", "at least 2 points for a segment", _show(list(ob.points)))
    if s.arena is not None:
        a = s.arena
        if a.xmax <= a.xmin:
            raise _Bad("arena.xmax", f"a number > arena.xmin ({a.xmin:g})", _show(a.xmax))
        if a.ymax <= a.ymin:
            raise _Bad("arena.ymax", f"a number > arena.ymin ({a.ymin:g})", _show(a.ymax))

    # Starts: inside the arena, clear of obstacles and of each other.
    for i, r in enumerate(s.robots):
        x, y, rad = r.start.x, r.start.y, r.limits.radius
        if s.arena is not None:
            a = s.arena
            if not (a.xmin + rad <= x <= a.xmax - rad and a.ymin + rad <= y <= a.ymax - rad):
                raise _Bad(f"robots[{i}].start", "a start inside the arena", f"({x:.3f}, {y:.3f})")
        for j, ob in enumerate(s.obstacles):
            if obstacle_clearance(ob, (x, y)) < rad:
                raise _Bad(
                    f"robots[{i}].start", f"a start clear of obstacles[{j}]", f"({x:.3f}, {y:.3f})"
                )
        for j in range(i):
            o = s.robots[j]
            gap = math.hypot(x - o.start.x, y - o.start.y)
            if gap < rad + o.limits.radius:
                raise _Bad(
                    f"robots[{i}].start",
                    f"a start that does not overlap robots[{j}] ({o.id!r})",
                    f"centres {gap:.3f} m apart",
                )

    # Faults refer to robots that exist.
    fc = s.faults
    for i, link in enumerate(fc.links):
        for j, pattern in enumerate(link.links):
            if not _link_pattern_ok(pattern):
                raise _Bad(
                    f"faults.links[{i}].links[{j}]",
                    "a link pattern 'src->dst' or '*'",
                    repr(pattern),
                )
    for i, part in enumerate(fc.partitions):
        if part.end <= part.start:
            raise _Bad(
                f"faults.partitions[{i}].end", f"a time > start ({part.start:g})", _show(part.end)
            )
        for j, rid in enumerate(part.isolate):
            if rid not in ids:
                raise _Bad(
                    f"faults.partitions[{i}].isolate[{j}]", f"a robot id (one of {ids})", repr(rid)
                )
        for j, pattern in enumerate(part.links):
            if not _link_pattern_ok(pattern):
                raise _Bad(
                    f"faults.partitions[{i}].links[{j}]",
                    "a link pattern 'src->dst' or '*'",
                    repr(pattern),
                )
    for i, proc in enumerate(fc.processes):
        if proc.robot not in ids:
            raise _Bad(
                f"faults.processes[{i}].robot", f"a robot id (one of {ids})", repr(proc.robot)
            )
        if proc.until is not None and proc.until <= proc.at:
            raise _Bad(
                f"faults.processes[{i}].until", f"a time > at ({proc.at:g})", _show(proc.until)
            )
    if not fc.stale_after <= fc.slow_after <= fc.stop_after:
        raise _Bad(
            "faults",
            "stale_after <= slow_after <= stop_after",
            f"{fc.stale_after:g}, {fc.slow_after:g}, {fc.stop_after:g}",
        )
    return s


def _validate_sensed(s: Scenario) -> Scenario:
    """``[formation.sensed]``: a scanner on the leader that reaches the look-ahead, no
    schedule beside it, d_min <= d_max <= the written shape's outer offset (d_max resolved)."""
    f, sensed = s.formation, s.formation.sensed
    if f.changes:
        raise _Bad(
            "formation.sensed",
            "either a sensed shape or scheduled [[formation.changes]]",
            f"both ({len(f.changes)} changes)",
        )
    i = next(i for i, r in enumerate(s.robots) if r.id == s.leader)
    scanner = s.robots[i].scanner
    if scanner is None:
        raise _Bad(f"robots[{i}].scanner", "a scanner on the leader (formation.sensed)", "none")
    if sensed.look_ahead > scanner.range_max:
        raise _Bad(
            "formation.sensed.look_ahead",
            f"a distance <= the leader's scanner range_max ({scanner.range_max:g} m)",
            _show(sensed.look_ahead),
        )
    outer = max((abs(sl.d_q) for sl in f.followers.values()), default=0.0)
    if outer <= 0.0:
        raise _Bad("formation.sensed", "a shape with a slot off the path (some d_q != 0)", "none")
    d_max = outer if sensed.d_max is None else sensed.d_max
    if d_max > outer + 1e-9:
        raise _Bad(
            "formation.sensed.d_max",
            f"a number <= the written shape's largest |d_q| ({outer:g} m)",
            _show(d_max),
        )
    if sensed.d_min > d_max:
        raise _Bad(
            "formation.sensed.d_min", f"a number <= d_max ({d_max:g} m)", _show(sensed.d_min)
        )
    sensed = dataclasses.replace(sensed, d_max=d_max)
    return dataclasses.replace(s, formation=dataclasses.replace(f, sensed=sensed))


def _shape_slots(f: FormationSpec, followers: tuple[str, ...]) -> dict[str, Slot]:
    """Slots from agents.geometry.formation_slots(shape, n, offset, spacing), in follower order."""
    try:
        from formation.agents.geometry import formation_slots  # noqa: PLC0415 (optional, pure)
    except ImportError as exc:
        raise _Bad(
            "formation.shape", "explicit slots (no shape helper is available)", repr(f.shape)
        ) from exc
    try:
        slots = list(formation_slots(f.shape, len(followers), f.offset, f.spacing))
    except ValueError as exc:
        raise _Bad(
            "formation.shape", "a shape known to agents.geometry", f"{f.shape!r} ({exc})"
        ) from exc
    if len(slots) != len(followers):
        raise _Bad("formation.shape", f"{len(followers)} slots", f"{len(slots)}")
    return dict(zip(followers, slots, strict=True))


# ---------------------------------------------------------------------------------------------
# Public API.


def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; errors name ``source``."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "<toml>", "valid TOML", str(exc)) from None
    try:
        s = _coerce_dataclass(Scenario, raw, "")
        s = _validate(s)
    except _Bad as bad:
        raise ScenarioError(source, bad.path, bad.expected, bad.got) from None
    return dataclasses.replace(s, source=source, text=text)


def _builtin_dir() -> Any:
    return importlib.resources.files("formation.world").joinpath("scenarios")


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario name -> its one-line description, sorted by name."""
    out: dict[str, str] = {}
    for entry in sorted(_builtin_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            raw = tomllib.loads(entry.read_text(encoding="utf-8"))
            out[entry.name.removesuffix(".toml")] = str(raw.get("description", ""))
    return out


def builtin_toml(name: str) -> str:
    """The TOML text of built-in scenario ``name``, comments included: a starting point for a
    scenario file of one's own (``load_scenario`` of that file gives the built-in's scenario).
    """
    names = builtin_scenarios()
    if name not in names:
        close = difflib.get_close_matches(name, list(names), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(
            name, "<name>", f"a built-in scenario (one of {', '.join(names)}){hint}", repr(name)
        )
    return _builtin_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path (``*.toml``)."""
    path = Path(name_or_path)
    if name_or_path.endswith(".toml") or path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ScenarioError(
                name_or_path, "<file>", "a readable scenario file", str(exc)
            ) from None
        except UnicodeDecodeError as exc:  # a binary file: TOML is UTF-8 text
            raise ScenarioError(
                name_or_path,
                "<file>",
                "a UTF-8 text (TOML) file",
                f"{exc.reason} at byte {exc.start}",
            ) from None
        return parse_scenario(text, str(path))
    names = builtin_scenarios()
    if name_or_path not in names:
        close = difflib.get_close_matches(name_or_path, list(names), n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ScenarioError(
            name_or_path,
            "<name>",
            f"a built-in scenario (one of {', '.join(names)}){hint} or a .toml path",
            repr(name_or_path),
        )
    text = _builtin_dir().joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
    return parse_scenario(text, f"builtin:{name_or_path}")


def with_overrides(scenario: Scenario, **changes: Any) -> Scenario:
    """``dataclasses.replace`` with re-validation (for command-line flags).

    Values are checked like file values (ints are accepted for floats, lists for tuples, tables
    for dataclasses). ``text`` becomes the TOML of the overridden scenario (see :func:`to_toml`).
    """
    try:
        for key, value in changes.items():
            if (
                key not in {f.name for f in dataclasses.fields(Scenario)}
                or (Scenario, key) in _DERIVED
            ):
                _coerce_dataclass(Scenario, {key: value}, "")  # raises the unknown-key error
        raw = {
            f.name: changes.get(f.name, getattr(scenario, f.name))
            for f in dataclasses.fields(Scenario)
            if (Scenario, f.name) not in _DERIVED
        }
        s = _validate(_coerce_dataclass(Scenario, raw, ""))
    except _Bad as bad:
        raise ScenarioError(scenario.source, bad.path, bad.expected, bad.got) from None
    s = dataclasses.replace(s, source=scenario.source)
    header = f"# {scenario.source} with overrides: {', '.join(sorted(changes))}\n"
    return dataclasses.replace(s, text=header + to_toml(s))


# ---------------------------------------------------------------------------------------------
# TOML output (a loaded scenario written back; loading it gives the same scenario).

_BARE_KEY = re.compile(r"^[A-Za-z0-9_\-]+$")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else _toml_str(key)


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, Pose):
        return f"{{ x = {v.x!r}, y = {v.y!r}, yaw = {v.yaw!r} }}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        items = [f"{_toml_key(str(k))} = {_toml_value(x)}" for k, x in v.items()]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    if dataclasses.is_dataclass(v):
        items = [
            f"{_toml_key(f.name)} = {_toml_value(getattr(v, f.name))}"
            for f in dataclasses.fields(v)
            if getattr(v, f.name) is not None
        ]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def to_toml(s: Scenario) -> str:
    """The scenario as TOML text (tables inline); ``parse_scenario(to_toml(s))`` equals ``s``."""
    lines = []
    for f in dataclasses.fields(Scenario):
        v = getattr(s, f.name)
        if (Scenario, f.name) in _DERIVED or v is None or dataclasses.is_dataclass(v):
            continue
        if isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            continue
        lines.append(f"{f.name} = {_toml_value(v)}")
    for f in dataclasses.fields(Scenario):
        v = getattr(s, f.name)
        if isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            for item in v:
                lines.append(f"\n[[{f.name}]]")
                lines.extend(
                    f"{g.name} = {_toml_value(getattr(item, g.name))}" for g in _present(item)
                )
        elif dataclasses.is_dataclass(v):
            lines.append(f"\n[{f.name}]")
            lines.extend(f"{g.name} = {_toml_value(getattr(v, g.name))}" for g in _present(v))
    return "\n".join(lines) + "\n"


def _present(obj: Any) -> list[dataclasses.Field[Any]]:
    return [g for g in dataclasses.fields(obj) if getattr(obj, g.name) is not None]


# ---------------------------------------------------------------------------------------------
# The field reference, generated from the dataclasses (docs/scenario-reference.md).

_SECTIONS: tuple[tuple[str, type, str], ...] = (
    ("top level", Scenario, ""),
    ("[[robots]]", RobotSpec, "robots[i]"),
    ("[robots.limits]", Limits, "robots[i].limits (agents.core.Limits)"),
    ("[robots.scanner]", Scanner, "robots[i].scanner"),
    ("[path]", PathSpec, "path"),
    ("[[path.schedule]]", ArcSpec, "path.schedule[i]"),
    ("[formation]", FormationSpec, "formation"),
    ("[formation.followers.<id>]", Slot, "a slot (agents.core.Slot)"),
    ("[[formation.changes]]", FormationChange, "formation.changes[i]"),
    ("[formation.sensed]", SensedShape, "formation.sensed"),
    ("[control]", Gains, "control (agents.core.Gains)"),
    ("[[obstacles]]", Obstacle, "obstacles[i]"),
    ("[arena]", Arena, "arena"),
    ("[sensing]", Sensing, "sensing"),
    ("[faults]", FaultsConfig, "faults (agents.faults.FaultsConfig)"),
    ("[[faults.links]]", LinkFault, "faults.links[i] (agents.faults.LinkFault)"),
    (
        "[faults.links.burst]",
        GilbertElliott,
        "faults.links[i].burst (agents.faults.GilbertElliott)",
    ),
    ("[[faults.partitions]]", Partition, "faults.partitions[i] (agents.faults.Partition)"),
    ("[[faults.processes]]", ProcessFault, "faults.processes[i] (agents.faults.ProcessFault)"),
    ("[zenoh]", ZenohSettings, "zenoh (protocol.session.ZenohSettings)"),
)

_CUSTOM_DOCS: dict[tuple[type, str], str] = {
    (RobotSpec, "start"): (
        "a table `{x, y, yaw}` (world frame) or `{rho, theta, lam}` (formation coordinates "
        "about `[formation].origin`, Sec. 2 / eq 1); angles are numbers [rad] or strings like "
        '`"0.5pi"`'
    ),
}


def _field_comments(cls: type) -> dict[str, str]:
    """Field name -> its trailing ``#`` comment in the class source, plus comment lines below."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    source = inspect.cleandoc("\n" + source) if source.startswith((" ", "\t")) else source
    comments: dict[int, str] = {}
    lines = source.splitlines(keepends=True)
    readline = iter(lines).__next__
    for tok in tokenize.generate_tokens(readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    tree = ast.parse(source)
    out: dict[str, str] = {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for node in body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            end = node.end_lineno or node.lineno
            text = comments.get(end, "")
            nxt = end + 1
            while nxt in comments and lines[nxt - 1].lstrip().startswith("#"):
                text = f"{text} {comments[nxt]}".strip()
                nxt += 1
            out[node.target.id] = text
    return out


def _default_text(f: dataclasses.Field[Any]) -> str:
    if f.default is not dataclasses.MISSING:
        d = f.default
        if dataclasses.is_dataclass(d):
            return f"`[{f.name}]` defaults"
        if d is None:
            return "none"
        return f"`{_toml_value(d)}`"
    if f.default_factory is not dataclasses.MISSING:
        return f"`{_toml_value(f.default_factory())}`"
    return "**required**"


def reference_markdown() -> str:
    """The scenario file reference, generated from the dataclasses (every field documented)."""
    out = [
        "# Scenario file reference",
        "",
        "<!-- Generated by `python -m formation.world.scenario --reference` from the dataclasses",
        "in world/scenario.py, agents/core.py, agents/faults.py and protocol/session.py;",
        "tests/test_scenario.py checks that this file is up to date. Do not edit by hand. -->",
        "",
        "A scenario is a TOML file; `formation.world.scenario.load_scenario(name_or_path)` loads",
        "a built-in scenario by name (see `world/scenarios/`) or a file by path. Units are SI",
        "(m, s, rad).",
        "An unknown key is an error that suggests the closest known key; every error reads",
        "`<file>: <field.path>: expected ..., got ...`.",
        "",
        "Rules that join several fields:",
        "",
        "- exactly one robot has role `leader`; ids are unique; `leader` (if given) names it;",
        "- `control_period * physics_rate` is a whole number of physics substeps;",
        "- `[path]` has exactly one of `waypoints` and `schedule`; every `|k| <= k_max`;",
        "- `[formation.followers]` holds one slot per follower (or `shape` generates them);",
        "  `[[formation.changes]]` are in time order, within `duration`, and name followers;",
        "- starts lie inside the arena, clear of obstacles and of each other;",
        "- fault robots and partitions name robots that exist; `stale_after <= slow_after <=",
        "  stop_after`; a partition's `end > start`; a process fault's `until > at`;",
        "- the wire's limits (`protocol/messages.py`): `duration <= 1e9` s, `control_period >=",
        "  1e-6` s, `duration * physics_rate <= 2**53` substeps; coordinates (starts, waypoints,",
        "  origin, obstacles, arena) `|x|, |y| <= 1e6` m; slot offsets `|d_q|, |l_q| <= 1e7` m.",
        "",
    ]
    for title, cls, where in _SECTIONS:
        doc = (inspect.getdoc(cls) or "").splitlines()[0]
        out.append(f"## {title}")
        out.append("")
        out.append(f"{doc} Path in error messages: `{where or '<top>'}`.")
        out.append("")
        out.append("| key | type | default | range | meaning |")
        out.append("| --- | --- | --- | --- | --- |")
        hints = _hints(cls)
        comments = _field_comments(cls)
        for f in dataclasses.fields(cls):
            if (cls, f.name) in _DERIVED:
                continue
            rng = _RANGES.get((cls, f.name))
            kind = _describe(hints[f.name])
            meaning = _CUSTOM_DOCS.get((cls, f.name)) or comments.get(f.name, "")
            if (cls, f.name) in _CUSTOM:
                kind = "a table (pose)"
            out.append(
                f"| `{f.name}` | {kind} | {_default_text(f)} | "
                f"{rng.describe().removeprefix('a number ') if rng else ''} | "
                f"{meaning.replace('|', '/')} |"
            )
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """``python -m formation.world.scenario [--reference | --list | <name-or-path>]``."""
    args = sys.argv[1:] if argv is None else argv
    if args == ["--reference"]:
        sys.stdout.write(reference_markdown())
        return 0
    if not args or args == ["--list"]:
        for name, desc in builtin_scenarios().items():
            sys.stdout.write(f"{name:20s} {desc}\n")
        return 0
    try:
        s = load_scenario(args[0])
    except ScenarioError as exc:
        sys.stderr.write(f"{exc}\n")
        return 2
    sys.stdout.write(to_toml(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

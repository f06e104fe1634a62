"""The scenario model: the frozen dataclasses a scenario file is loaded into, their ranges and
the loader's errors.

A scenario holds everything a run needs: the robots and their roles, initial poses (world
frame, or the paper's formation coordinates (rho, theta, lambda) of Sec. 2 / eq 1), robot
limits, the leader's path, the formation shape and its scheduled changes, obstacles, the
control period T, the physics rate, gains, fault settings and zenoh settings. A trailing comment
on a field is its documentation (world/scenario_reference.py generates docs/scenario-reference.md
from it). The loader is world/scenario_load.py, the cross-field rules world/scenario_checks.py;
world/scenario.py re-exports the public names.

This module is pure (stdlib, ``agents.core``, ``agents.faults``, ``protocol.session``,
``protocol.messages`` for the wire's bounds): the robot processes import it. It never imports
pymunk, zenoh, numpy or mcap.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from formation.agents.core import Gains, Limits, Pose, Slot, wrap_angle
from formation.agents.faults import (
    FaultsConfig,
    GilbertElliott,
    LinkFault,
    Partition,
    ProcessFault,
)
from formation.protocol.messages import DIST_MAX, SCAN_BEAMS_MAX
from formation.protocol.session import ZenohSettings

Role = Literal["leader", "follower"]
Law = str  # a law's name, checked by agents.registry at load (scenario_checks._check_laws)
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
    law: Law = "paper"  # its law: "paper", "desai", "gradient" or "package.module:Name" (laws.md)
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
    safety_distance: float = 1.2  # [m] d_s: least centre distance of two robots (agents.safety)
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
    (Scenario, "safety_distance"): _POSITIVE,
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


# A start given in formation coordinates (the loader builds it, the checks resolve it).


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

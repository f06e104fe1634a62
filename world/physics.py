"""The simulated world on pymunk: differential-drive robots, static obstacles, contacts, sensing.

Each robot is a dynamic disc driven after pymunk's ``tank.py`` example: a kinematic control
body carries the commanded velocity, and a pivot joint and a gear joint with ``max_bias = 0``
(no position correction) and a bounded ``max_force`` (standing for tyre friction) drag the
robot's body along. The pivot joint matches the full planar velocity, so the lateral velocity
is driven to zero: the nonholonomic constraint of a wheeled robot, up to the friction limit.
A commanded unicycle twist (v, omega) becomes two wheel speeds, saturated to the robot's
maximum wheel speed (keeping the curvature) and ramped at its maximum wheel acceleration.

Stepping is fixed-step with ``physics_rate`` substeps per second, and deterministic: the same
scenario and seed give bit-identical poses. Past ``BATCH_THRESHOLD`` robots the per-substep
velocity update goes through ``pymunk.batch`` and numpy (below it plain attributes are faster).

A robot may carry a planar range scanner (``[robots.scanner]``): :meth:`World.scan` casts its
beams as pymunk segment queries against obstacles, arena walls and the other robots, once per
control tick (the world server calls it), with seeded per-robot range noise.

Units: SI throughout (m, s, rad, kg, N, N s). Yaw leaves the world wrapped by
:func:`agents.core.wrap_angle`.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pymunk
import pymunk.batch
from formation.agents.core import Pose, Twist, wrap_angle
from formation.world.scenario import Obstacle, RobotSpec, Scenario

__all__ = ["BATCH_THRESHOLD", "Contact", "GRAVITY", "TRACTION", "World"]

log = logging.getLogger(__name__)

GRAVITY = 9.81  # [m/s^2]
TRACTION = 0.8  # tyre-ground friction coefficient: bounds the driving force to mu m g
CONTACT_FRICTION = 0.5  # friction between a robot and another robot or an obstacle
COLLISION_SLOP = 0.005  # [m] allowed overlap of shapes (pymunk's default is for pixels)
SOLVER_ITERATIONS = 5  # the drive joints converge in one; contacts need a few
SCAN_RESOLUTION = 1e-4  # [m] a scanner's range resolution (ranges are rounded to it)
SPAN_SLACK = 1e-6  # [rad] a shape's angular span is widened by this: a grazing beam is cast
BATCH_THRESHOLD = 16  # robots; from here on the batch API sets velocities (measured crossover)

_ROBOT = 1  # collision types
_OBSTACLE = 2
_CAT_ROBOT = 0b01  # shape filter categories
_CAT_OBSTACLE = 0b10

ContactKind = Literal["robot-robot", "robot-obstacle"]


@dataclass(frozen=True, slots=True)
class Contact:
    """A contact that began: time, the two bodies and the collision impulse.

    ``a`` is a robot id; ``b`` is a robot id, ``"obstacle:<i>"`` (index into the scenario's
    obstacles) or ``"arena"``. ``impulse`` is the magnitude of the contact impulse of the
    first substep of the contact.
    """

    t: float  # [s] simulated time at the end of the substep in which the contact began
    a: str
    b: str
    impulse: float  # [N s]
    kind: ContactKind


class _Robot:
    """The per-robot bodies, joints and drive state."""

    __slots__ = (
        "id",
        "index",
        "body",
        "control",
        "shape",
        "wheel_base",
        "v_wheel_max",
        "dv_step",
        "v_l",
        "v_r",
        "target_l",
        "target_r",
        "v",
        "omega",
        "ramping",
        "enabled",
        "scanner_spec",
        "scan_filter",
    )

    def __init__(self, rid: str, index: int) -> None:
        self.id = rid
        self.index = index
        self.v_l = 0.0  # [m/s] current left and right wheel speeds
        self.v_r = 0.0
        self.target_l = 0.0  # [m/s] commanded wheel speeds (already within limits)
        self.target_r = 0.0
        self.v = 0.0  # [m/s] forward speed and [rad/s] yaw rate of the current wheel speeds
        self.omega = 0.0
        self.ramping = False  # the wheels have not reached their targets yet
        self.enabled = True
        self.scanner_spec = None  # world.scenario.Scanner, or None
        self.scan_filter = None  # pymunk.ShapeFilter of its scanner's queries

    def ramp(self) -> None:
        """One substep of the wheel acceleration limit toward the targets."""
        dv = self.dv_step
        e = self.target_l - self.v_l
        self.v_l = self.target_l if -dv <= e <= dv else self.v_l + (dv if e > 0.0 else -dv)
        e = self.target_r - self.v_r
        self.v_r = self.target_r if -dv <= e <= dv else self.v_r + (dv if e > 0.0 else -dv)
        self.v = 0.5 * (self.v_r + self.v_l)
        self.omega = (self.v_r - self.v_l) / self.wheel_base
        self.ramping = self.v_l != self.target_l or self.v_r != self.target_r


def _impulse_of(
    arb: pymunk.Arbiter, s1: pymunk.Shape, s2: pymunk.Shape, found: list[float]
) -> None:
    """each_arbiter callback: the total impulse [N s] of the arbiter between s1 and s2."""
    a, b = arb.shapes
    if (a is s1 and b is s2) or (a is s2 and b is s1):
        found.append(arb.total_impulse.length)


class World:
    """A pymunk world built from a scenario: ``apply`` commands, ``step``, read poses.

    The world owns the ``pymunk.Space``; there is no module state. ``t`` is the simulated time
    [s]; it advances only through :meth:`step`.
    """

    def __init__(self, scenario: Scenario, *, batch: bool | None = None) -> None:
        """Build the world of ``scenario``.

        ``batch`` forces (True) or avoids (False) the pymunk.batch drive update; by default it
        is used from BATCH_THRESHOLD robots on. Both give the same motion up to rounding.
        """
        self.scenario = scenario
        self.physics_rate = scenario.physics_rate  # [Hz]
        self._h = 1.0 / scenario.physics_rate  # [s] substep
        self._substeps = 0  # substeps taken; t = substeps / rate (no accumulated rounding)
        self.t = 0.0
        self._contacts: list[Contact] = []
        self._begun: list[tuple[pymunk.Shape, pymunk.Shape]] = []  # this substep's contact begins
        self._ramping: dict[_Robot, None] = {}  # robots whose wheels are still accelerating
        self._noise = random.Random(f"{scenario.seed}:pose-noise")
        # one stream per scanning robot: a robot's noise never depends on another's beams
        self._scan_noise = {
            spec.id: random.Random(f"{scenario.seed}:scan:{spec.id}")
            for spec in scenario.robots
            if spec.scanner is not None
        }

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = SOLVER_ITERATIONS
        space.collision_slop = COLLISION_SLOP
        self.space = space
        self._names: dict[pymunk.Shape, str] = {}
        self._robot_of: dict[pymunk.Shape, _Robot] = {}
        self._robots: list[_Robot] = []
        self._by_id: dict[str, _Robot] = {}
        for i, spec in enumerate(scenario.robots):
            self._add_robot(i, spec)
        for i, obstacle in enumerate(scenario.obstacles):
            self._add_obstacle(obstacle, f"obstacle:{i}")
        if scenario.arena is not None:
            a = scenario.arena
            half = 0.5 * a.thickness
            # Wall centre lines lie half a thickness outside the arena, so the inner faces
            # are the arena's edges.
            x0, y0, x1, y1 = a.xmin - half, a.ymin - half, a.xmax + half, a.ymax + half
            corners = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
            for j in range(4):
                wall = pymunk.Segment(space.static_body, corners[j], corners[(j + 1) % 4], half)
                self._add_static(wall, "arena")

        # Only ``begin`` runs Python (once per contact begin); impulses are read after the step.
        space.on_collision(_ROBOT, _ROBOT, begin=self._on_begin)
        space.on_collision(_ROBOT, _OBSTACLE, begin=self._on_begin)

        self._batch = len(self._robots) >= BATCH_THRESHOLD if batch is None else batch
        if self._batch:
            self._init_batch()

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> World:
        """The world of ``scenario`` (same as ``World(scenario)``)."""
        return cls(scenario)

    # -- construction -------------------------------------------------------------------------

    def _add_robot(self, index: int, spec: RobotSpec) -> None:
        lim = spec.limits
        r = _Robot(spec.id, index)
        body = pymunk.Body(spec.mass, pymunk.moment_for_circle(spec.mass, 0.0, lim.radius))
        body.position = (spec.start.x, spec.start.y)
        body.angle = spec.start.yaw
        shape = pymunk.Circle(body, lim.radius)
        shape.friction = CONTACT_FRICTION
        shape.elasticity = 0.0
        shape.collision_type = _ROBOT
        # its own group (distinct groups still collide): its scanner's queries skip this shape
        shape.filter = pymunk.ShapeFilter(group=index + 1, categories=_CAT_ROBOT)
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        control.angle = body.angle
        traction = TRACTION * spec.mass * GRAVITY  # [N]
        pivot = pymunk.PivotJoint(control, body, (0.0, 0.0), (0.0, 0.0))
        pivot.max_bias = 0.0  # velocity matching only: no position correction
        pivot.max_force = traction  # the wheels slip past the friction force
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = traction * 0.5 * lim.wheel_base  # [N m] friction torque of two wheels
        self.space.add(body, shape, control, pivot, gear)
        r.body, r.control, r.shape = body, control, shape
        r.scanner_spec = spec.scanner
        # its scanner sees obstacles, walls and robots, but not its own body (same group)
        r.scan_filter = pymunk.ShapeFilter(group=index + 1, mask=_CAT_ROBOT | _CAT_OBSTACLE)
        r.wheel_base = lim.wheel_base
        r.v_wheel_max = lim.v_wheel_max
        r.dv_step = lim.a_wheel_max * self._h  # [m/s] largest wheel-speed change per substep
        self._names[shape] = spec.id
        self._robot_of[shape] = r
        self._robots.append(r)
        self._by_id[spec.id] = r

    def _add_static(self, shape: pymunk.Shape, name: str) -> None:
        shape.friction = CONTACT_FRICTION
        shape.elasticity = 0.0
        shape.collision_type = _OBSTACLE
        shape.filter = pymunk.ShapeFilter(categories=_CAT_OBSTACLE)
        self.space.add(shape)
        self._names[shape] = name

    def _add_obstacle(self, ob: Obstacle, name: str) -> None:
        static = self.space.static_body
        if ob.kind == "circle":
            assert ob.centre is not None
            self._add_static(pymunk.Circle(static, ob.radius, ob.centre), name)
        elif ob.kind == "polygon":
            self._add_static(pymunk.Poly(static, list(ob.points)), name)
        else:
            for a, b in zip(ob.points, ob.points[1:], strict=False):
                self._add_static(pymunk.Segment(static, a, b, 0.5 * ob.thickness), name)

    def _init_batch(self) -> None:
        """Map robots to rows of pymunk's native body order (fixed: no body is ever removed)."""
        fields = pymunk.batch.BodyFields.BODY_ID
        buf = pymunk.batch.Buffer()
        pymunk.batch.get_space_bodies(self.space, fields, buf)
        row_of = {bid: row for row, bid in enumerate(memoryview(buf.int_buf()).cast("P"))}
        self._n_rows = len(row_of)
        self._rows_body = np.array([row_of[r.body.id] for r in self._robots], dtype=np.intp)
        self._rows_control = np.array([row_of[r.control.id] for r in self._robots], dtype=np.intp)
        self._get_fields = (
            pymunk.batch.BodyFields.ANGLE
            | pymunk.batch.BodyFields.VELOCITY
            | pymunk.batch.BodyFields.ANGULAR_VELOCITY
        )
        self._set_fields = (
            pymunk.batch.BodyFields.VELOCITY | pymunk.batch.BodyFields.ANGULAR_VELOCITY
        )
        get_layout = pymunk.batch.get_body_layout(self._get_fields)
        set_layout = pymunk.batch.get_body_layout(self._set_fields)
        assert get_layout.float_stride == 4 and get_layout[pymunk.batch.BodyFields.ANGLE] == (0, 1)
        assert set_layout.float_stride == 3
        # Robots were added as (body, control) pairs: strided views beat fancy indexing.
        n = len(self._robots)
        if (
            self._n_rows == 2 * n
            and all(self._rows_body == 2 * np.arange(n))
            and all(self._rows_control == 2 * np.arange(n) + 1)
        ):
            self._rows_body, self._rows_control = slice(0, None, 2), slice(1, None, 2)
        self._get_buf = pymunk.batch.Buffer()
        self._set_arr = np.zeros((self._n_rows, 3), dtype=np.float64)
        self._set_buf = pymunk.batch.Buffer()
        self._set_buf.set_float_buf(self._set_arr)
        self._v = np.zeros(n)  # [m/s] forward speed of the current wheel speeds
        self._omega = np.zeros(n)  # [rad/s]
        self._half_turn = np.zeros(n)  # [rad] omega h / 2
        self._yaw = np.zeros(n)
        self._cos = np.zeros(n)

    # -- commands -----------------------------------------------------------------------------

    def apply(self, commands: Mapping[str, Twist]) -> None:
        """Set the commanded twist of the named robots (others keep theirs).

        The unicycle command (v, omega) becomes wheel speeds v_r,l = v +/- omega b / 2, scaled
        down together when either exceeds v_wheel_max (the curvature omega / v is kept). The
        wheels reach them at no more than a_wheel_max during :meth:`step`. A disabled robot
        ignores commands; a non-finite command stops the robot.
        """
        for rid, cmd in commands.items():
            r = self._by_id[rid]
            if not r.enabled:
                continue
            v, omega = cmd.v, cmd.omega
            if not (math.isfinite(v) and math.isfinite(omega)):
                log.warning("robot %s: non-finite command (%r, %r): stopping", rid, v, omega)
                v = omega = 0.0
            half = 0.5 * omega * r.wheel_base
            right, left = v + half, v - half
            scale = max(abs(right), abs(left)) / r.v_wheel_max
            if scale > 1.0:
                right /= scale
                left /= scale
            r.target_l, r.target_r = left, right
            r.ramping = left != r.v_l or right != r.v_r
            if r.ramping:
                self._ramping[r] = None

    def set_enabled(self, robot_id: str, enabled: bool) -> None:
        """Enable or disable a robot. Disabled (a crashed robot): wheels stop, the body stays."""
        r = self._by_id[robot_id]
        r.enabled = enabled
        if not enabled:
            r.v_l = r.v_r = r.target_l = r.target_r = r.v = r.omega = 0.0
            r.ramping = False
            self._ramping.pop(r, None)
            if self._batch:
                self._v[r.index] = self._omega[r.index] = self._half_turn[r.index] = 0.0

    def wheel_speeds(self, robot_id: str) -> tuple[float, float]:
        """The drive's current (left, right) wheel speeds [m/s] (what the motors turn at)."""
        r = self._by_id[robot_id]
        return r.v_l, r.v_r

    # -- stepping -----------------------------------------------------------------------------

    def substeps(self, dt: float) -> int:
        """Number of physics substeps in ``dt`` [s]; ``dt`` must be a whole number of them."""
        n = round(dt * self.physics_rate)
        if n < 1 or abs(n - dt * self.physics_rate) > 1e-6 * max(1, n):
            raise ValueError(
                f"dt = {dt!r} s is not a whole number of physics substeps of {self._h!r} s"
            )
        return n

    def step(self, dt: float) -> None:
        """Advance ``dt`` [s] in fixed substeps of 1 / physics_rate."""
        for _ in range(self.substeps(dt)):
            if self._batch:
                self._drive_batch()
            else:
                self._drive()
            self._substeps += 1
            self.t = self._substeps / self.physics_rate
            self.space.step(self._h)
            if self._begun:
                self._report_contacts()

    def _drive(self) -> None:
        """Ramp the wheels toward their targets and set the control bodies (plain attributes)."""
        if self._ramping:
            for r in list(self._ramping):
                r.ramp()
                r.control.angular_velocity = r.omega
                if not r.ramping:
                    del self._ramping[r]
        half_h = 0.5 * self._h
        for r in self._robots:
            v = r.v
            # Heading at the middle of the substep: the body turns while it moves.
            yaw = r.body.angle + half_h * r.omega
            r.control.velocity = (v * math.cos(yaw), v * math.sin(yaw))

    def _drive_batch(self) -> None:
        """The same as :meth:`_drive` for many robots, through pymunk.batch and numpy."""
        if self._ramping:
            for r in list(self._ramping):
                r.ramp()
                self._v[r.index] = r.v
                self._omega[r.index] = r.omega
                if not r.ramping:
                    del self._ramping[r]
            np.multiply(self._omega, 0.5 * self._h, out=self._half_turn)
        buf = self._get_buf
        buf.clear()
        pymunk.batch.get_space_bodies(self.space, self._get_fields, buf)
        state = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(self._n_rows, 4)
        out = self._set_arr
        out[:] = state[:, 1:4]  # the robots' own velocities are written back unchanged
        rows = self._rows_control
        yaw, c = self._yaw, self._cos
        np.add(state[self._rows_body, 0], self._half_turn, out=yaw)
        np.cos(yaw, out=c)
        np.sin(yaw, out=yaw)
        if isinstance(rows, slice):
            np.multiply(self._v, c, out=out[rows, 0])
            np.multiply(self._v, yaw, out=out[rows, 1])
        else:
            out[rows, 0] = self._v * c
            out[rows, 1] = self._v * yaw
        out[rows, 2] = self._omega
        pymunk.batch.set_space_bodies(self.space, self._set_fields, self._set_buf)

    # -- contacts -----------------------------------------------------------------------------

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._begun.append(arbiter.shapes)

    def _report_contacts(self) -> None:
        """Turn this substep's contact begins into Contacts, with the solver's impulse."""
        for s1, s2 in self._begun:
            r1, r2 = self._robot_of.get(s1), self._robot_of.get(s2)
            robot = r1 if r1 is not None else r2
            assert robot is not None
            found: list[float] = []
            robot.body.each_arbiter(_impulse_of, s1, s2, found)
            impulse = found[0] if found else 0.0
            if r1 is not None and r2 is not None:
                first, second = (r1, r2) if r1.index < r2.index else (r2, r1)
                self._contacts.append(Contact(self.t, first.id, second.id, impulse, "robot-robot"))
            else:
                other = s2 if r1 is not None else s1
                self._contacts.append(
                    Contact(self.t, robot.id, self._names[other], impulse, "robot-obstacle")
                )
        self._begun.clear()

    def contacts(self) -> list[Contact]:
        """Contacts begun since the last call (drained), in the order they began.

        One contact per contact begin of a pair: a pair that stays in touch is reported once.
        """
        out, self._contacts = self._contacts, []
        return out

    # -- state and sensing --------------------------------------------------------------------

    @property
    def scanners(self) -> tuple[str, ...]:
        """Ids of the robots that carry a range scanner, in scenario order."""
        return tuple(r.id for r in self._robots if r.scanner_spec is not None)

    @property
    def ids(self) -> tuple[str, ...]:
        """Robot ids in scenario order."""
        return tuple(r.id for r in self._robots)

    def poses(self) -> dict[str, Pose]:
        """Ground-truth poses; yaw wrapped to [-pi, pi)."""
        out = {}
        for r in self._robots:
            p = r.body.position
            out[r.id] = Pose(p.x, p.y, wrap_angle(r.body.angle))
        return out

    def velocities(self) -> dict[str, Twist]:
        """Actual forward speed [m/s] (along the heading) and yaw rate [rad/s] of every robot."""
        out = {}
        for r in self._robots:
            b = r.body
            vel = b.velocity
            yaw = b.angle
            out[r.id] = Twist(vel.x * math.cos(yaw) + vel.y * math.sin(yaw), b.angular_velocity)
        return out

    def measured_poses(self) -> dict[str, Pose]:
        """Ground truth plus seeded Gaussian noise (scenario ``[sensing]``), a new draw per call."""
        sensing = self.scenario.sensing
        sxy, syaw = sensing.pose_noise_xy, sensing.pose_noise_yaw
        truth = self.poses()
        if sxy == 0.0 and syaw == 0.0:
            return truth
        g = self._noise.gauss
        return {
            rid: Pose(p.x + g(0.0, sxy), p.y + g(0.0, sxy), wrap_angle(p.yaw + g(0.0, syaw)))
            for rid, p in truth.items()
        }

    def scan(self, robot_id: str) -> tuple[float, ...]:
        """The ranges [m] of robot ``robot_id``'s planar range scanner (``[robots.scanner]``).

        Beam i points at bearing ``angle_min + i * angle_increment`` [rad] from the heading
        (CCW +; :class:`world.scenario.Scanner`), from the robot's centre. Each beam is a pymunk
        segment query against obstacles, arena walls and every other robot's body (never the
        robot's own, by its shape filter group); its range is the distance to the first hit,
        plus seeded Gaussian noise of ``noise`` [m], clipped to [0, range_max] and rounded to
        SCAN_RESOLUTION. A beam that hits nothing reads ``range_max`` exactly (no noise: there
        is no return to be noisy). One call per control tick: each draws the next noise
        values of the robot's stream.

        Only the beams that can hit are cast: those whose bearing lies within the angle that
        the bounding box of a shape within reach subtends (:meth:`_beams_to_cast`); any other
        beam's query would find nothing, so the ranges are those of casting every beam.
        """
        r = self._by_id[robot_id]
        sc = r.scanner_spec
        if sc is None:
            raise ValueError(f"robot {robot_id} has no scanner")
        reach = sc.range_max
        out = [reach] * sc.beams
        p = r.body.position
        flt = r.scan_filter
        near = self.space.point_query(p, reach, flt)
        if not near:
            return tuple(out)
        px, py = p.x, p.y
        a0, da = r.body.angle + sc.angle_min, sc.angle_increment
        query = self.space.segment_query_first
        sigma = sc.noise
        gauss = self._scan_noise[robot_id].gauss if sigma > 0.0 else None
        cos, sin = math.cos, math.sin
        for i in self._beams_to_cast(px, py, a0, da, sc.beams, near):
            a = a0 + i * da
            hit = query(p, (px + reach * cos(a), py + reach * sin(a)), 0.0, flt)
            if hit is None:
                continue
            rng = hit.alpha * reach
            if gauss is not None:
                rng += gauss(0.0, sigma)
            out[i] = min(max(round(rng, 4), 0.0), reach)
        return tuple(out)

    @staticmethod
    def _beams_to_cast(
        px: float, py: float, a0: float, da: float, beams: int, near: list
    ) -> list[int]:
        """Indices, ascending, of the beams from (px, py) [m] at angles ``a0 + i da`` [rad]
        that pass through the bounding box of a shape in ``near`` (pymunk PointQueryInfo):
        every beam when the point is inside a box, else the beams within the box's angular
        span seen from the point (under pi), widened by SPAN_SLACK against rounding."""
        if da == 0.0:
            return [0]
        two_pi = 2.0 * math.pi
        full_turn = beams * da >= two_pi - 1e-9
        cast: set[int] = set()
        for info in near:
            bb = info.shape.bb
            if bb.left <= px <= bb.right and bb.bottom <= py <= bb.top:
                return list(range(beams))
            c = math.atan2(0.5 * (bb.bottom + bb.top) - py, 0.5 * (bb.left + bb.right) - px)
            offsets = [
                wrap_angle(math.atan2(y - py, x - px) - c)
                for x, y in (
                    (bb.left, bb.bottom),
                    (bb.right, bb.bottom),
                    (bb.left, bb.top),
                    (bb.right, bb.top),
                )
            ]
            lo = (c + min(offsets) - SPAN_SLACK - a0) % two_pi  # [rad] from the first beam
            width = max(offsets) - min(offsets) + 2.0 * SPAN_SLACK
            if full_turn:
                for j in range(math.ceil(lo / da), math.floor((lo + width) / da) + 1):
                    cast.add(j % beams)
                continue
            for start in (lo, lo - two_pi):  # a span across the first beam's bearing
                first = max(math.ceil(start / da), 0)
                last = min(math.floor((start + width) / da), beams - 1)
                cast.update(range(first, last + 1))
        return sorted(cast)

    def sense_obstacles(self, robot_id: str) -> list[tuple[float, float]]:
        """Range/bearing obstacle sensor: ``sensor_beams`` rays over a full turn.

        Returns (range [m] from the robot's centre, bearing [rad] from its heading, wrapped)
        for each beam that hits an obstacle or arena wall within ``sensor_range``; robots are
        not seen. Bearings start straight ahead and go counter-clockwise.
        """
        sensing = self.scenario.sensing
        r = self._by_id[robot_id]
        p = r.body.position
        yaw = r.body.angle
        reach = sensing.sensor_range
        only_obstacles = pymunk.ShapeFilter(mask=_CAT_OBSTACLE)
        out = []
        n = sensing.sensor_beams
        for i in range(n):
            bearing = wrap_angle(2.0 * math.pi * i / n)
            a = yaw + bearing
            end = (p.x + reach * math.cos(a), p.y + reach * math.sin(a))
            hit = self.space.segment_query_first(p, end, 0.0, only_obstacles)
            if hit is not None:
                out.append((hit.alpha * reach, bearing))
        return out

"""The scenario's rules: ranges on the constructed objects, the wire's bounds and the rules that
join several fields (one leader, whole substeps per period, one path form, one slot per
follower, starts clear of each other and of obstacles, faults that name robots that exist).

``_validate`` runs on every loaded scenario and on every override (world/scenario_load.py);
errors are ``_Bad`` (a field path, what was expected, what was given).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

from formation.agents.core import Slot
from formation.protocol.messages import (
    COUNT_MAX,
    DIST_MAX,
    POS_MAX,
    TICK_MAX,
    TIME_MAX,
)
from formation.world.scenario_model import (
    _RANGES,
    FormationSpec,
    Obstacle,
    Scenario,
    _Bad,
    _join,
    _PolarPose,
    _show,
)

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

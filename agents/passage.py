"""The leader's sensed passage: the free width across its path ahead, and the shape that fits.

The paper's passages (Sec. 4, Figs 9-10): a line formation meets a passage narrower than
itself, the offset shrinks from 5 m to 1 m in district b, by "changing only the shape
variables and not the planned trajectories", and recovers once through; a passage wider than
the formation is passed with the rigid shape. Here the leader decides that from its range
scan instead of a schedule:

1. each beam that returns (range < range_max) is a world point (robot frame: 0 = heading,
   counter-clockwise positive), minus points on a known peer (the followers are obstacles
   to the scanner, not to the formation);
2. the points are put in path coordinates (sigma, d) of the leader's plan
   (:class:`agents.trajectory.LeaderPlan`, :func:`agents.geometry.path_coords`; d > 0 right,
   eq 14) and counted in cells of ``cell`` [m] of that frame, remembered (bounded) so that a
   passage stays known while the formation is in it even where a forward scanner no longer
   sees it;
3. a cell is an obstacle once ``confirm`` scans returned in it: a static obstacle is hit
   scan after scan, a spurious return (noise, dust) scatters and a moving robot (a peer the
   leader does not know well enough to leave out) passes through; the clearance on
   each side is the smallest |d| over the obstacle cells whose sigma lies in the window
   [s - rear, s + look_ahead] around the leader's arc length s;
4. the shape: the written slots scaled by one factor (the shape kept, its size changed) so
   that the outermost slot on each side keeps ``radius + margin`` from that side's clearance,
   its outer offset D within [d_min, d_max], rounded down to a multiple of ``step`` above
   d_min. A narrower D applies at once; a wider one only after the way has allowed it, by
   ``widen`` [m] more than the current D, over ``hold`` [m] of the leader's travel
   (hysteresis in width and distance, so it does not flap).
5. feasible shapes only (issue 28 item 3, agents.shapes): the scaled shape is kept only while
   every pair of its slots stays ``d_s + shape_margin`` apart on the plan's curvatures near
   the leader; where the free width cannot hold the followers abreast so (no D between the
   feasible one and the allowed one), the shape becomes a column
   (:func:`agents.shapes.column_slots`): every follower on one line behind the leader, at
   the offset nearest the path that keeps radius + margin from each side (the gap's centre
   where the gap is narrower than that), consecutive ones d_s + shape_margin + COLUMN_GAP
   apart. It goes back to the scaled shape as D widens (the same hysteresis), and moves to
   a new centre at once where the one in force no longer keeps radius + margin. The column
   comes in two specs: first staggered (each follower at its column distance behind, at its
   own offset), then, ``stagger`` [m] of the leader's travel later, merged onto the line.

Pure: no clock, I/O or logging; simulated quantities are arguments.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from formation.agents.core import Pose, Slot
from formation.agents.geometry import path_coords, path_heading, path_point, slot_body_position
from formation.agents.safety import SAFETY_RADIUS
from formation.agents.shapes import (
    COLUMN_GAP,
    SHAPE_MARGIN,
    closest_pair,
    column_slots,
    infeasible_pair,
)

__all__ = [
    "PassageMemory",
    "PassageOutput",
    "PassageParams",
    "ScanLike",
    "clearances",
    "count_cells",
    "outer_offset",
    "path_points",
    "scaled_slots",
    "scan_points",
    "select_offset",
    "sense_passage",
    "SAFETY_RADIUS",
    "column_offset",
    "feasible_offset",
    "plan_curvatures",
]

CELLS_MAX = 4096  # remembered cells at most (the nearest-behind dropped first)


class ScanLike(Protocol):
    """What the selector reads of a scan (protocol.messages.Scan)."""

    angle_min: float  # [rad] robot frame, 0 = heading, CCW +
    angle_increment: float  # [rad]
    range_max: float  # [m]
    ranges: Sequence[float]  # [m] no return = range_max


@dataclass(frozen=True, slots=True)
class PassageParams:
    """The sensed shape's parameters (scenario ``[formation.sensed]``)."""

    d_min: float  # [m] smallest outer offset D the shape may shrink to
    d_max: float  # [m] outer offset D when the way is wide (the written shape's, normally)
    margin: float = 1.0  # [m] clearance kept beyond the robot radius on each side
    radius: float = 0.25  # [m] robot footprint radius
    look_ahead: float = 20.0  # [m] path ahead of the leader over which the width is taken
    rear: float = 2.0  # [m] path behind the leader still held (the formation's rear extent)
    step: float = 0.5  # [m] D is d_min plus a multiple of step
    widen: float = 0.5  # [m] width hysteresis: the way must allow D + widen to widen
    hold: float = 5.0  # [m] distance hysteresis: ... over this much of the leader's travel
    cell: float = 0.25  # [m] side of the cells of (sigma, d) in which returns are counted
    confirm: int = 3  # scans returning in a cell that make it an obstacle
    peer_clear: float = 0.6  # [m] points this near a known peer's centre are the peer's
    d_s: float = SAFETY_RADIUS  # [m] safety distance between two robots' centres
    shape_margin: float = SHAPE_MARGIN  # [m] kept beyond d_s between two slots
    stagger: float = 3.0  # [m] leader travel from a column's stagger to its merge

    @property
    def pitch(self) -> float:
        """[m] the spacing along the path of consecutive followers of a column."""
        return self.d_s + self.shape_margin + COLUMN_GAP


@dataclass(frozen=True, slots=True)
class PassageMemory:
    """What the selector carries between ticks."""

    offset: float  # [m] the outer offset D in force
    # remembered cells: (i, j) = (floor(sigma / cell), floor(d / cell)) -> (scans, min |d|)
    cells: Mapping[tuple[int, int], tuple[int, float]] = field(default_factory=dict)
    wide_since: float | None = None  # [m] arc length from which the way has allowed widening
    range_max: float = math.inf  # [m] the newest scan's range (the clearance of an open side)
    column: float | None = None  # [m] the column's offset in force (None: the scaled shape)
    staged: float = 0.0  # [m] arc length at which the column was announced (staggered)
    merged: bool = False  # the column's followers are on its line (its second stage)

    @classmethod
    def initial(cls, params: PassageParams) -> PassageMemory:
        """The rigid shape (D = d_max), nothing seen."""
        return cls(offset=params.d_max)


@dataclass(frozen=True, slots=True)
class PassageOutput:
    """One tick of the selector."""

    offset: float  # [m] outer offset D to hold from now
    changed: bool  # the shape (slots) differs from the previous tick's
    left: float  # [m] free clearance left of the path (capped at the scanner's range)
    right: float  # [m] free clearance right of the path (d > 0 side)
    allowed: float  # [m] the largest D this tick's clearances allow (before [d_min, d_max])
    memory: PassageMemory
    slots: dict[str, Slot] = field(default_factory=dict)  # the shape to hold from now
    reason: str = ""  # why the shape changed (empty when it did not)

    @property
    def width(self) -> float:
        """[m] the free width across the path: left + right clearance."""
        return self.left + self.right


def scan_points(
    scan: ScanLike, pose: Pose, peers: Iterable[tuple[float, float]] = (), peer_clear: float = 0.0
) -> list[tuple[float, float]]:
    """World points [m] of the beams that return, minus those within ``peer_clear`` [m] of a
    peer's centre. A beam at angle a = angle_min + i angle_increment (robot frame) with range
    r < range_max hits (x + r cos(yaw + a), y + r sin(yaw + a)); non-finite ranges are
    skipped."""
    near = list(peers)
    out = []
    for i, r in enumerate(scan.ranges):
        if not (math.isfinite(r) and 0.0 <= r < scan.range_max):
            continue
        a = pose.yaw + scan.angle_min + i * scan.angle_increment
        x, y = pose.x + r * math.cos(a), pose.y + r * math.sin(a)
        if any(math.hypot(x - px, y - py) < peer_clear for px, py in near):
            continue
        out.append((x, y))
    return out


def _segment_starts(plan) -> list[tuple[float, Pose, float, float]]:
    """(arc length at start, start pose, length, k) of each segment of a LeaderPlan."""
    out, s0, pose = [], 0.0, plan.start
    for seg in plan.segments:
        out.append((s0, pose, seg.length, seg.k))
        x, y = path_point(pose, seg.k, seg.length, 0.0)
        pose = Pose(x, y, path_heading(pose, seg.k, seg.length))
        s0 += seg.length
    return out


def path_points(
    plan, points: Iterable[tuple[float, float]], lo: float, hi: float
) -> list[tuple[float, float]]:
    """Path coordinates (sigma, d) [m] (eq 14: d > 0 right) of world points on the plan,
    kept where lo <= sigma <= hi. A point is taken on the segment whose arc it projects
    within (the nearest such by |d|); the first segment extends behind the plan's start. A
    point that projects within no segment's span (outside a corner) or beyond the plan's end
    (a wall where the path ends is not across it) is dropped."""
    every = _segment_starts(plan)
    segs = [sg for sg in every if sg[0] <= hi and sg[0] + sg[2] >= lo] or every[-1:]
    out = []
    for x, y in points:
        best = None
        for s0, pose, length, k in segs:
            sigma, d = path_coords(pose, k, x, y)
            if (sigma < 0.0 and s0 > 0.0) or sigma > length:
                continue
            if best is None or abs(d) < abs(best[1]):
                best = (s0 + sigma, d)
        if best is not None and lo <= best[0] <= hi:
            out.append(best)
    return out


def count_cells(
    cells: Mapping[tuple[int, int], tuple[int, float]],
    hits: Iterable[tuple[float, float]],
    cell: float,
) -> dict[tuple[int, int], tuple[int, float]]:
    """``cells`` with one scan's points (sigma, d) [m] counted in: per cell, (scans that
    returned in it, smallest |d|); a cell counts once per scan however many beams hit it, so
    a robot moving past (in a cell for one scan) never adds up as a static obstacle does."""
    out = dict(cells)
    near: dict[tuple[int, int], float] = {}
    for sigma, d in hits:
        key = (math.floor(sigma / cell), math.floor(d / cell))
        near[key] = min(near.get(key, math.inf), abs(d))
    for key, a in near.items():
        n, was = out.get(key, (0, math.inf))
        out[key] = (n + 1, min(was, a))
    return out


def clearances(
    cells: Mapping[tuple[int, int], tuple[int, float]],
    lo: float,
    hi: float,
    cell: float,
    confirm: int,
    cap: float,
) -> tuple[float, float]:
    """(left, right) free clearance [m] of the path over lo <= sigma <= hi: the smallest |d|
    of the cells with at least ``confirm`` scans each side (d > 0: right), capped at
    ``cap`` [m]."""
    left = right = cap
    for (i, j), (n, near) in cells.items():
        if n < confirm or not (lo <= (i + 1) * cell and i * cell <= hi):
            continue
        if j >= 0:
            right = min(right, near)
        else:
            left = min(left, near)
    return left, right


def outer_offset(slots: Mapping[str, Slot]) -> float:
    """[m] the largest |d_q| of a shape (0 for no follower)."""
    return max((abs(s.d_q) for s in slots.values()), default=0.0)


def scaled_slots(slots: Mapping[str, Slot], offset: float) -> dict[str, Slot]:
    """The shape scaled so that its outer offset is ``offset`` [m]: every d_q and l_q times
    offset / outer_offset(slots) (a similar shape: the followers' bearings are kept)."""
    outer = outer_offset(slots)
    if outer <= 0.0:
        return dict(slots)
    f = offset / outer
    return {fid: Slot(s.d_q * f, s.l_q * f) for fid, s in slots.items()}


def allowed_offset(
    slots: Mapping[str, Slot], left: float, right: float, params: PassageParams
) -> float:
    """[m] the largest outer offset D of the scaled shape whose slots keep radius + margin
    from each side's clearance [m] (the leader, on the path, is not the shape's to move)."""
    outer = outer_offset(slots)
    keep = params.radius + params.margin
    scale = math.inf
    r_out = max((s.d_q for s in slots.values() if s.d_q > 0.0), default=0.0)
    l_out = max((-s.d_q for s in slots.values() if s.d_q < 0.0), default=0.0)
    if r_out > 0.0:
        scale = min(scale, (right - keep) / r_out)
    if l_out > 0.0:
        scale = min(scale, (left - keep) / l_out)
    return outer * scale if math.isfinite(scale) else math.inf


def select_offset(allowed: float, params: PassageParams) -> float:
    """The D [m] the clearances call for: d_max if they allow it, else the largest d_min +
    n step <= allowed (at least d_min: the narrowest shape is the best there is)."""
    if allowed >= params.d_max:
        return params.d_max
    n = math.floor((allowed - params.d_min) / params.step + 1e-9)
    return min(params.d_max, params.d_min + max(n, 0) * params.step)


def rear_extent(slots: Mapping[str, Slot], params: PassageParams) -> float:
    """[m] how far behind the leader the written shape reaches along the path, with a robot's
    radius and margin (a straight path's slot positions, agents.geometry)."""
    back = max((-slot_body_position(s)[0] for s in slots.values()), default=0.0)
    return max(back, 0.0) + params.radius + params.margin


def plan_curvatures(plan, lo: float, hi: float) -> list[float]:
    """[1/m] 0 and the curvatures of the plan's segments that overlap lo <= s <= hi."""
    ks = {0.0}
    for s0, _pose, length, k in _segment_starts(plan):
        if s0 <= hi and s0 + length >= lo:
            ks.add(float(k))
    return sorted(ks, key=lambda k: (abs(k), k))


def column_offset(left: float, right: float, params: PassageParams) -> float:
    """[m] the column's offset (d > 0 right): the one nearest the path that keeps radius +
    margin from both sides' clearances; the middle of the gap where it is narrower than that."""
    keep = params.radius + params.margin
    lo, hi = keep - left, right - keep
    if lo > hi:
        return 0.5 * (right - left)
    return min(max(0.0, lo), hi)


def feasible_offset(slots: Mapping[str, Slot], params: PassageParams) -> float:
    """[m] the smallest outer offset D of the scaled shape whose slots keep d_s + shape_margin
    apart on a straight (distances scale with D); 0 for fewer than two followers."""
    pair = closest_pair(slots)
    if pair is None or pair.distance <= 0.0:
        return 0.0 if pair is None else math.inf
    return outer_offset(slots) * (params.d_s + params.shape_margin) / pair.distance


def _column_rear(slots: Mapping[str, Slot], params: PassageParams) -> float:
    """[m] the rear extent of the column of ``slots`` (rear_extent's of its slots)."""
    n = len(slots)
    if n == 0:
        return params.rear
    first = max(max(-slot_body_position(sl)[0] for sl in slots.values()), params.pitch)
    return max(params.rear, first + (n - 1) * params.pitch + params.radius + params.margin)


def sense_passage(
    scan: ScanLike | None,
    pose: Pose,
    plan,
    s: float,
    slots: Mapping[str, Slot],
    params: PassageParams,
    memory: PassageMemory,
    peers: Iterable[tuple[float, float]] = (),
) -> PassageOutput:
    """One tick: the clearances across the plan around arc length ``s`` [m] and the shape to
    hold: the written shape ``slots`` scaled to an outer offset D [m], or a column (module
    docstring, steps 1-5). ``out.slots`` is the shape, ``out.reason`` why it changed.

    scan : the leader's scan of this tick, or None (nothing new: the memory decides)
    pose : the leader's measured pose [m, rad]; plan : its agents.trajectory.LeaderPlan
    peers : known centres [m] of the other robots, whose returns are not obstacles
    """
    rear = params.rear if memory.column is None else _column_rear(slots, params)
    lo, hi = s - rear, s + params.look_ahead
    cap = scan.range_max if scan is not None else memory.range_max
    c = params.cell
    cells = {key: v for key, v in memory.cells.items() if (key[0] + 1) * c >= lo}
    if scan is not None:
        pts = scan_points(scan, pose, peers, params.peer_clear)
        cells = count_cells(cells, path_points(plan, pts, lo, hi), c)
    if len(cells) > CELLS_MAX:  # keep the cells ahead; the oldest are the farthest behind
        cells = dict(sorted(cells.items())[-CELLS_MAX:])
    left, right = clearances(cells, lo, hi, c, params.confirm, cap)
    allowed = allowed_offset(slots, left, right, params)
    ks = plan_curvatures(plan, lo, hi)
    want = select_offset(allowed, params)
    # abreast: the scaled shape keeps its pairs apart, and the width allows the smallest D
    # that does so (one follower: always; it is then held at d_min at the narrowest, step 4)
    bad = infeasible_pair(scaled_slots(slots, want), params.d_s, params.shape_margin, ks)
    abreast = bad is None and allowed >= feasible_offset(slots, params) - 1e-9
    offset, wide_since, column = memory.offset, memory.wide_since, memory.column
    staged = memory.staged
    reason = ""
    why = f"free width {left + right:.2f} m (left {left:.2f}, right {right:.2f})"
    if not abreast:
        centre = column_offset(left, right, params)
        if column is None or abs(centre - column) > c + 1e-9:
            what = "abreast needs " + (bad.describe() if bad is not None else f"D >= {want:.2f} m")
            reason = (
                f"column at d_q {centre:.2f} m: {why} cannot hold the followers abreast ({what})"
            )
            if column is None:
                staged = s
            column = centre
        wide_since = None
    elif column is not None:  # back from the column as a wider D would be (hysteresis)
        if allowed >= want + params.widen or want >= params.d_max - 1e-9:
            if wide_since is None:
                wide_since = s
            if s - wide_since >= params.hold - 1e-9:
                offset, wide_since, column = want, None, None
                reason = f"abreast again at outer offset {want:.2f} m: {why}"
        else:
            wide_since = None
    elif want < offset - 1e-9:
        offset, wide_since = want, None  # narrowing is never delayed
        reason = f"outer offset {want:.2f} m: {why}"
    elif want > offset + 1e-9 and allowed >= offset + params.widen:
        if wide_since is None:
            wide_since = s
        if s - wide_since >= params.hold - 1e-9:
            offset, wide_since = want, None
            reason = f"outer offset {want:.2f} m: {why}"
    else:
        wide_since = None
    merged = column is not None and s - staged >= params.stagger - 1e-9
    if merged and not memory.merged and not reason:
        reason = f"column merged onto d_q {column:.2f} m ({params.stagger:g} m after its stagger)"
    if column is not None:
        shape = column_slots(slots, column, params.pitch, merged)
        out_offset = outer_offset(shape)
    else:
        shape = scaled_slots(slots, offset)
        out_offset = offset
    mem = PassageMemory(offset, cells, wide_since, cap, column, staged, merged)
    if memory.column is not None:  # the shape in force before this tick
        before = column_slots(slots, memory.column, params.pitch, memory.merged)
    else:
        before = scaled_slots(slots, memory.offset)
    changed = shape != before  # (a new centre while staggered changes no slot)
    return PassageOutput(
        out_offset, changed, left, right, allowed, mem, shape, reason if changed else ""
    )

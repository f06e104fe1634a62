"""Foxglove messages built from a run's state: the scene (``foxglove.SceneUpdate``: robots,
obstacles, the arena), a robot's range scan (``foxglove.LaserScan`` in the robot's frame) and
the frames of the robots (``foxglove.FrameTransforms``: world -> <id>).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from formation.agents.core import Pose
from formation.world.mcaplog_schemas import NS_PER_S, WORLD_FRAME

# ---------------------------------------------------------------------------------------------
# foxglove.SceneUpdate building blocks

_IDENTITY_Q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_LEADER_RGBA = {"r": 0.85, "g": 0.2, "b": 0.15, "a": 1.0}
_FOLLOWER_RGBA = {"r": 0.15, "g": 0.4, "b": 0.85, "a": 1.0}
_OBSTACLE_RGBA = {"r": 0.45, "g": 0.45, "b": 0.45, "a": 0.9}
_ARENA_RGBA = {"r": 0.1, "g": 0.1, "b": 0.1, "a": 1.0}
_TEXT_RGBA = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
_ZERO_DURATION = {"sec": 0, "nsec": 0}  # lifetime 0: until replaced
_ROBOT_HEIGHT = 0.3  # [m] drawn height of a robot's cylinder
_OBSTACLE_HEIGHT = 0.5  # [m]


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // NS_PER_S, "nsec": t_ns % NS_PER_S}


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> dict[str, Any]:
    if yaw == 0.0:
        q = _IDENTITY_Q
    else:
        q = {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}
    return {"position": {"x": x, "y": y, "z": z}, "orientation": q}


def _entity(t_ns: int, entity_id: str, **primitives: list[Any]) -> dict[str, Any]:
    """A foxglove.SceneEntity with every required field (empty lists where unused)."""
    return {
        "timestamp": _stamp(t_ns),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": _ZERO_DURATION,
        "frame_locked": False,
        "metadata": primitives.pop("metadata", []),
        "arrows": primitives.pop("arrows", []),
        "cubes": primitives.pop("cubes", []),
        "spheres": primitives.pop("spheres", []),
        "cylinders": primitives.pop("cylinders", []),
        "lines": primitives.pop("lines", []),
        "triangles": primitives.pop("triangles", []),
        "texts": primitives.pop("texts", []),
        "models": primitives.pop("models", []),
    }


def _line(points: Iterable[tuple[float, float]], color: dict, closed: bool, thickness: float):
    return {
        "type": 1 if closed else 0,  # LINE_LOOP : LINE_STRIP
        "pose": _pose(0.0, 0.0),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _field(o: Any, *names: str) -> Any:
    """The first of ``names`` present in a mapping or as an attribute, else None."""
    for name in names:
        if isinstance(o, Mapping):
            if name in o:
                return o[name]
        elif hasattr(o, name):
            return getattr(o, name)
    return None


def _obstacle_primitives(o: Any) -> dict[str, list[Any]]:
    """Scene primitives of one obstacle, a mapping or an object (``world.scenario.Obstacle``):
    a circle (``centre`` or x, y; ``radius``), a convex polygon (``points``), a segment wall
    (``kind = "segment"``: ``points`` as a polyline, ``thickness``) or a box (x, y, width,
    height, yaw)."""
    kind = _field(o, "kind")
    points = _field(o, "vertices", "points", "polygon")
    if kind == "segment" and points:
        thickness = float(_field(o, "thickness") or 0.1)
        return {"lines": [_line(points, _OBSTACLE_RGBA, False, thickness)]}
    if points and kind != "circle":
        return {"lines": [_line(points, _OBSTACLE_RGBA, True, 0.1)]}
    centre = _field(o, "centre", "center")
    if centre is not None:
        x, y = float(centre[0]), float(centre[1])
    else:
        x, y = float(_field(o, "x", "cx")), float(_field(o, "y", "cy"))
    radius = _field(o, "radius", "r")
    if kind == "circle" or (radius is not None and _field(o, "width", "w") is None):
        d = 2.0 * float(radius)
        cyl = {
            "pose": _pose(x, y, 0.5 * _OBSTACLE_HEIGHT),
            "size": {"x": d, "y": d, "z": _OBSTACLE_HEIGHT},
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": _OBSTACLE_RGBA,
        }
        return {"cylinders": [cyl]}
    w = float(_field(o, "width", "w", "size_x"))
    h = float(_field(o, "height", "h", "size_y"))
    yaw = float(_field(o, "yaw", "angle") or 0.0)
    cube = {
        "pose": _pose(x, y, 0.5 * _OBSTACLE_HEIGHT, yaw),
        "size": {"x": w, "y": h, "z": _OBSTACLE_HEIGHT},
        "color": _OBSTACLE_RGBA,
    }
    return {"cubes": [cube]}


def _arena_corners(arena: Any) -> list[tuple[float, float]]:
    """Corners of a rectangular arena: (x_min, y_min, x_max, y_max) or an object/mapping with
    those fields (``xmin`` ... as ``world.scenario.Arena`` names them, or ``x_min`` ...)."""
    if isinstance(arena, Sequence) and len(arena) == 4:
        x0, y0, x1, y1 = (float(v) for v in arena)
    else:
        x0, y0 = float(_field(arena, "xmin", "x_min")), float(_field(arena, "ymin", "y_min"))
        x1, y1 = float(_field(arena, "xmax", "x_max")), float(_field(arena, "ymax", "y_max"))
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def laser_scan(t: float, scan: Any) -> dict[str, Any]:
    """A foxglove.LaserScan of ``scan`` (a protocol.messages.Scan) in the robot's frame: the
    scanner at the frame's origin, beam i at ``start_angle + i (end - start) / (n - 1)``."""
    n = len(scan.ranges)
    return {
        "timestamp": _stamp(round(t * NS_PER_S)),
        "frame_id": scan.robot,
        "pose": _pose(0.0, 0.0),
        "start_angle": scan.angle_min,
        "end_angle": scan.angle_min + (n - 1) * scan.angle_increment,
        "ranges": list(scan.ranges),
        "intensities": [],
    }


def frame_transforms(t: float, robots: Mapping[str, Any]) -> dict[str, Any]:
    """A foxglove.FrameTransforms placing each robot's frame ``<id>`` (x forward, y left) in
    ``world`` at its pose (anything with x [m], y [m], yaw [rad])."""
    stamp = _stamp(round(t * NS_PER_S))
    out = []
    for rid, p in robots.items():
        pose = _pose(p.x, p.y, 0.0, p.yaw)
        out.append(
            {
                "timestamp": stamp,
                "parent_frame_id": WORLD_FRAME,
                "child_frame_id": rid,
                "translation": pose["position"],
                "rotation": pose["orientation"],
            }
        )
    return {"transforms": out}


def scene_update(
    t: float,
    robots: Mapping[str, Pose],
    paths: Mapping[str, Sequence[tuple[float, float]]] | None = None,
    obstacles: Sequence[Any] | None = None,
    arena: Any = None,
    leader: str | None = None,
    radius: float = 0.25,
) -> dict[str, Any]:
    """A foxglove.SceneUpdate: each robot a cylinder with a heading arrow and its id as text
    (entity ``robot/<id>``), each path a line strip (``path/<id>``), the obstacles
    (``obstacles``) and the arena's boundary (``arena``).

    t : float  [s] simulated time;  radius : float  [m] drawn robot radius.
    """
    t_ns = round(t * NS_PER_S)
    entities = []
    d = 2.0 * radius
    for rid, p in robots.items():
        color = _LEADER_RGBA if rid == leader else _FOLLOWER_RGBA
        cyl = {
            "pose": _pose(p.x, p.y, 0.5 * _ROBOT_HEIGHT, p.yaw),
            "size": {"x": d, "y": d, "z": _ROBOT_HEIGHT},
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": color,
        }
        arrow = {
            "pose": _pose(p.x, p.y, _ROBOT_HEIGHT + 0.05, p.yaw),
            "shaft_length": 1.5 * radius,
            "shaft_diameter": 0.2 * radius,
            "head_length": 0.6 * radius,
            "head_diameter": 0.5 * radius,
            "color": color,
        }
        text = {
            "pose": _pose(p.x, p.y, _ROBOT_HEIGHT + 0.4),
            "billboard": True,
            "font_size": 14.0,
            "scale_invariant": True,
            "color": _TEXT_RGBA,
            "text": rid,
        }
        entities.append(
            _entity(t_ns, f"robot/{rid}", cylinders=[cyl], arrows=[arrow], texts=[text])
        )
    for rid, pts in (paths or {}).items():
        color = _LEADER_RGBA if rid == leader else _FOLLOWER_RGBA
        entities.append(_entity(t_ns, f"path/{rid}", lines=[_line(pts, color, False, 0.05)]))
    if obstacles:
        prims: dict[str, list[Any]] = {"cylinders": [], "cubes": [], "lines": []}
        for o in obstacles:
            for kind, items in _obstacle_primitives(o).items():
                prims[kind].extend(items)
        entities.append(_entity(t_ns, "obstacles", **prims))
    if arena is not None:
        loop = _line(_arena_corners(arena), _ARENA_RGBA, True, 0.08)
        entities.append(_entity(t_ns, "arena", lines=[loop]))
    return {"deletions": [], "entities": entities}

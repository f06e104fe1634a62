"""MCAP log of a run: the writer the recorder uses and the reader the review uses.

Every message is JSON with a JSON schema (``docs/CONTRACTS.md``, "MCAP channels"); the log
time and the publish time of a message are the simulated time in nanoseconds. ``/scene`` is a
``foxglove.SceneUpdate`` and ``/log`` a ``foxglove.Log`` with Foxglove's official schemas
(``world/foxglove/schemas/``), so a run opens in Foxglove as it is; a robot's range scan is a
``foxglove.LaserScan`` on ``/agents/<id>/scan`` in the robot's frame ``<id>``, which
``/tf`` (``foxglove.FrameTransforms``) places in ``world`` (the scene's frame) every tick.

Durability: chunks are small (4 KiB by default, and closed at least once per simulated
second) and each closed chunk goes straight to the operating system, so a writer killed with
SIGKILL loses at most its open chunk. The file is also synced to the disk (``fsync``) every
SYNC_PERIOD (1 s wall) while it grows, by a thread of its own (a sync can take a second on a busy
disk: the writer never waits for it), and at the close: a power cut loses at most the open chunk
and what was written in the last period and the sync under way. A write that fails (a full disk,
ENOSPC; a file size limit, EFBIG) raises :class:`LogWriteError` once and the writer is failed
from then on: every later write raises it again at once, and :meth:`LogWriter.close` closes the
file without its summary (the log is then like a killed writer's; ``formation repair`` makes it
whole). :func:`read_log` reads such a file up to its last
complete record, and says how much was lost. The file ends with a summary (indexes,
statistics) only on a clean :meth:`LogWriter.close`.

Format reference: the MCAP specification (mcap.dev/spec); the reader walks the records of the
data section itself, so that a cut at any byte ends the read at a record boundary.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import struct
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Protocol

from formation.agents.core import Pose
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # JSON messages with JSON schemas need no profile
SCENE_CHANNEL = "/scene"
LOG_CHANNEL = "/log"
TF_CHANNEL = "/tf"  # foxglove.FrameTransforms: world -> <id> of every robot with a scanner
WORLD_FRAME = "world"  # the frame of /scene
METADATA_NAME = "run"  # name of the run's metadata record (docs/CONTRACTS.md)
SYNC_PERIOD = 1.0  # [s wall] at most this long between a closed chunk and its fsync

# MCAP opcodes of the records the reader needs (MCAP specification, "Records")
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_METADATA = 0x0C
_OP_DATA_END = 0x0F
_OP_FOOTER = 0x02
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode u8, length u64

_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False).encode


def _not_json(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


# strict JSON: NaN and Infinity, which json.loads takes, are not JSON (RFC 8259)
_READ_JSON = json.JSONDecoder(parse_constant=_not_json).decode


def _num(x: Any) -> bool:
    return (type(x) is float or type(x) is int) and math.isfinite(x)


def _opt_num(x: Any) -> bool:
    return x is None or _num(x)


def _pose_ok(r: Any) -> bool:
    return (
        type(r) is dict
        and _num(r.get("x"))
        and _num(r.get("y"))
        and _num(r.get("yaw"))
        and _num(r.get("v", 0.0))
        and _num(r.get("omega", 0.0))
    )


def _poses_ok(m: Any) -> bool:
    robots = m.get("robots")
    return type(robots) is dict and all(
        type(rid) is str and _pose_ok(r) for rid, r in robots.items()
    )


def _spec_ok(m: Any) -> bool:
    followers = m.get("followers")
    return (
        type(m.get("leader")) is str
        and type(followers) is dict
        and all(
            type(f) is str
            and type(s) is dict
            and _num(s.get("d_q"))
            and _num(s.get("l_q"))
            and s["l_q"] > 0.0
            for f, s in followers.items()
        )
    )


def _error_ok(m: Any) -> bool:
    followers = m.get("followers", {})
    return (
        _opt_num(m.get("e_F"))
        and type(followers) is dict
        and all(type(e) is dict and all(map(_opt_num, e.values())) for e in followers.values())
    )


def _status_ok(m: Any) -> bool:
    mode = m.get("mode")
    return (mode is None or type(mode) is str) and all(
        _opt_num(m.get(c))
        for c in ("sent", "received", "dropped", "invalid", "rejected", "safety_acts", "late")
    )


def _event_ok(m: Any) -> bool:
    kind = m.get("kind")
    return kind is None or type(kind) is str


# The shape each channel's readers rely on (docs/CONTRACTS.md): a message of another shape, as
# hostile content could make, is counted invalid and not handed on (issue 17).
_CONTRACT_CHECKS = {
    "/world/poses": _poses_ok,
    "/formation/spec": _spec_ok,
    "/formation/error": _error_ok,
    "/world/contacts": _event_ok,
    "/faults/events": _event_ok,
    "/faults/reports": _event_ok,
    "/world/events": _event_ok,
}


def contract_ok(topic: str, obj: Any) -> bool:
    """Whether a decoded message has the shape the readers of its channel rely on: a JSON
    object with ``t`` a finite number, and, for the contract channels and the agents'
    statuses, their fields of the right types (finite numbers, strings, objects)."""
    if type(obj) is not dict or not _opt_num(obj.get("t")):
        return False
    check = _CONTRACT_CHECKS.get(topic)
    if check is None and topic.startswith("/agents/") and topic.endswith("/status"):
        check = _status_ok
    return check is None or check(obj)


# ---------------------------------------------------------------------------------------------
# JSON schemas of the project's channels (docs/CONTRACTS.md)

_NUM = {"type": "number"}
_STR = {"type": "string"}
_POSE_STATE = {
    "type": "object",
    "properties": {"x": _NUM, "y": _NUM, "yaw": _NUM, "v": _NUM, "omega": _NUM},
    "required": ["x", "y", "yaw", "v", "omega"],
}
_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/world/poses": (
        "formation.WorldPoses",
        {
            "type": "object",
            "description": "Ground-truth poses of every robot at a control tick",
            "properties": {
                "t": {**_NUM, "description": "simulated time [s]"},
                "robots": {"type": "object", "additionalProperties": _POSE_STATE},
            },
            "required": ["t", "robots"],
        },
    ),
    "/formation/spec": (
        "formation.FormationSpec",
        {
            "type": "object",
            "description": "Desired shape: each follower's offset d_q and spacing l_q [m]",
            "properties": {
                "t": _NUM,
                "leader": _STR,
                "followers": {
                    "type": "object",
                    "additionalProperties": {
                        "type": "object",
                        "properties": {"d_q": _NUM, "l_q": _NUM},
                        "required": ["d_q", "l_q"],
                    },
                },
            },
            "required": ["t", "leader", "followers"],
        },
    ),
    "/formation/error": (
        "formation.FormationError",
        {
            "type": "object",
            "description": "Offsets d, spacings l, their errors and e(F) (eqs 2-3, 20), in the "
            "frame of the leader's input (/formation/frame)",
            "properties": {
                "t": _NUM,
                "e_F": _NUM,
                "e_D": _NUM,
                "e_L": _NUM,
                "e_F_fixed": {**_NUM, "description": "e(F) with the straight segment's Q(L)"},
                "e_F_measured": {**_NUM, "description": "e(F) in the measured (v, omega) frame"},
                "k": {**_NUM, "description": "the frame's curvature [1/m]"},
                "frame": {"type": "string", "enum": ["command", "held", "measured"]},
                "followers": {
                    "type": "object",
                    "additionalProperties": {
                        "type": "object",
                        "properties": {"d": _NUM, "l": _NUM, "e_d": _NUM, "e_l": _NUM},
                    },
                },
            },
            "required": ["t", "e_F"],
        },
    ),
    "/formation/frame": (
        "formation.FormationFrame",
        {
            "type": "object",
            "description": "The formation frame of a tick: the leader's input u_p(v_p, omega_p) "
            "applied from t (source 'command'), its last one ('held') or its measured motion",
            "properties": {
                "t": _NUM,
                "leader": _STR,
                "source": {"type": "string", "enum": ["command", "held", "measured"]},
                "v": {**_NUM, "description": "v_p [m/s]"},
                "omega": {**_NUM, "description": "omega_p [rad/s]"},
                "k": {**_NUM, "description": "curvature k_p [1/m]"},
                "k_measured": {**_NUM, "description": "omega/v of /world/poses [1/m]"},
            },
            "required": ["t", "leader", "source", "v", "omega", "k"],
        },
    ),
    "/world/contacts": (
        "formation.Contact",
        {
            "type": "object",
            "properties": {
                "t": _NUM,
                "a": _STR,
                "b": _STR,
                "impulse": _NUM,
                "kind": {"type": "string", "enum": ["robot-robot", "robot-obstacle"]},
            },
            "required": ["t", "a", "b", "kind"],
        },
    ),
    "/faults/events": (
        "formation.FaultEvent",
        {
            "type": "object",
            "properties": {"t": _NUM, "kind": _STR, "src": _STR, "dst": _STR, "detail": {}},
            "required": ["t", "kind"],
        },
    ),
    "/faults/reports": (
        "formation.FaultEvent",
        {
            "type": "object",
            "properties": {"t": _NUM, "kind": _STR, "src": _STR, "dst": _STR, "detail": {}},
            "required": ["t", "kind"],
        },
    ),
    "/world/events": (
        "formation.WorldEvent",
        {
            "type": "object",
            "properties": {"t": _NUM, "kind": _STR, "detail": {}},
            "required": ["t", "kind"],
        },
    ),
}
_STATUS_SCHEMA = (
    "formation.AgentStatus",
    {
        "type": "object",
        "description": "An agent's status: its mode, errors and message counters",
        "properties": {
            "t": _NUM,
            "mode": {"type": "string", "description": "OTR, SDR, ALIGN, STOP, LEAD, WAIT"},
            "d": _NUM,
            "l": _NUM,
            "e_d": _NUM,
            "e_l": _NUM,
            "e_F": _NUM,
        },
        "required": ["t", "mode"],
    },
)
_ANY_SCHEMA = ("formation.Json", {"type": "object", "description": "JSON message"})


def _foxglove_schema(name: str) -> dict[str, Any]:
    path = resources.files("formation.world").joinpath("foxglove", "schemas", f"{name}.json")
    return json.loads(path.read_text(encoding="utf-8"))


def channel_schema(channel: str) -> tuple[str, dict[str, Any]]:
    """The (schema name, JSON schema) a channel is registered with."""
    if channel == SCENE_CHANNEL:
        return "foxglove.SceneUpdate", _foxglove_schema("SceneUpdate")
    if channel == LOG_CHANNEL:
        return "foxglove.Log", _foxglove_schema("Log")
    if channel == TF_CHANNEL:
        return "foxglove.FrameTransforms", _foxglove_schema("FrameTransforms")
    if channel in _SCHEMAS:
        return _SCHEMAS[channel]
    if channel.startswith("/agents/") and channel.endswith("/scan"):
        return "foxglove.LaserScan", _foxglove_schema("LaserScan")
    if channel.startswith("/agents/") and channel.endswith("/status"):
        return _STATUS_SCHEMA
    return _ANY_SCHEMA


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


# ---------------------------------------------------------------------------------------------
# Writer


class LogWriteError(OSError):
    """The log could not be written (its ``errno``: ENOSPC, EFBIG, EIO, ...); one line."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


class _UnbufferedFile:
    """A write-only file whose every write reaches the OS at once.

    Not an ``io.RawIOBase`` on purpose: the mcap Writer would wrap one in a BufferedWriter.
    With this, each closed chunk is in the file before the next message is taken.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self.synced = 0  # the offset up to which the file was synced to the disk
        self.syncs = 0
        self.sync_error: LogWriteError | None = None  # a failed sync of the syncer thread
        self._syncer: threading.Thread | None = None
        self._stop_syncer = threading.Event()
        self._lock = threading.Lock()  # a sync and the close never overlap (the fd)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                self._pos += n
        except OSError as e:
            raise LogWriteError(e.errno, e.strerror, self.path) from None
        return len(data)

    def sync(self) -> None:
        """Hand what was written to the disk (fsync)."""
        with self._lock:
            if self._fd < 0:
                return
            pos = self._pos
            try:
                os.fsync(self._fd)
            except OSError as e:
                raise LogWriteError(e.errno, e.strerror, self.path) from None
            self.synced = pos
            self.syncs += 1

    def start_syncer(self, period: float) -> None:
        """Sync every ``period`` [s wall] what was written since the last sync, in a thread
        (os.fsync releases the GIL: the writer goes on meanwhile)."""

        def loop() -> None:
            while not self._stop_syncer.wait(period):
                if self._pos > self.synced:
                    try:
                        self.sync()
                    except LogWriteError as e:
                        self.sync_error = e  # the writer raises it at its next write
                        return

        self._syncer = threading.Thread(target=loop, name="log-sync", daemon=True)
        self._syncer.start()

    def stop_syncer(self) -> None:
        self._stop_syncer.set()
        if self._syncer is not None:
            self._syncer.join()
            self._syncer = None

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.stop_syncer()
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


class LogTee(Protocol):
    """A second destination for everything a LogWriter writes (a live view, for example): the
    same channels, schemas and payloads, with simulated time in ns."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> Callable[[bytes, int], None]:
        """Register a JSON channel; returns the function that logs (payload, log time [ns])."""
        ...

    def time(self, t_ns: int) -> None:
        """The run's simulated time advanced to ``t_ns``."""
        ...


class LogWriter:
    """Writes one run to an MCAP file (context manager).

    path : str  output file;  metadata : the run's metadata record (``run``), str -> str;
    chunk_size : int  [bytes] a chunk is closed once it holds more than this;
    max_chunk_span : float  [s] of simulated time, a chunk is also closed once it spans this;
    compression : "lz4", "zstd" or "none";  tee : a LogTee that gets every message too;
    sync_period : float  [s wall] the file is synced to the disk this often while it grows, by
    a thread (0: at every closed chunk, by the writer itself; None: only at the close).
    """

    def __init__(
        self,
        path: str,
        metadata: Mapping[str, str],
        chunk_size: int = 4096,
        max_chunk_span: float = 1.0,
        compression: str = "lz4",
        tee: LogTee | None = None,
        sync_period: float | None = SYNC_PERIOD,
    ) -> None:
        self.path = str(path)
        self.failed: LogWriteError | None = None  # the write error that stopped the log
        self._sync_period = sync_period
        self._tee = tee
        self._tee_log: dict[int, Callable[[bytes, int], None]] = {}
        self._tee_t = -1  # [ns] the newest time told to the tee
        self._file = _UnbufferedFile(self.path)
        comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}.get(
            compression, CompressionType.NONE
        )
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)  # type: ignore[arg-type]
        try:
            self._writer.start(profile=PROFILE, library="formation-zenoh")
            self._writer.add_metadata(METADATA_NAME, {str(k): str(v) for k, v in metadata.items()})
        except LogWriteError as e:
            self._file.close()
            raise e from None
        if sync_period:
            self._file.start_syncer(sync_period)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._span_ns = round(max_chunk_span * NS_PER_S)
        self._chunk_t0: int | None = None
        self._closed = False
        self.messages_written = 0

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _register(self, channel: str) -> int:
        name, schema = channel_schema(channel)
        data = _JSON(schema).encode()
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(
            topic=channel, message_encoding="json", schema_id=schema_id
        )
        self._channels[channel] = channel_id
        if self._tee is not None:
            self._tee_log[channel_id] = self._tee.channel(channel, name, data)
        return channel_id

    def declare(self, channels: Iterable[str]) -> None:
        """Register ``channels`` now rather than at their first message: a live client then
        subscribes to them before a rare message (the world's end event) goes out."""
        for channel in channels:
            if channel not in self._channels:
                self._register(channel)

    def write(self, channel: str, t: float, obj: Mapping[str, Any] | bytes) -> None:
        """Write one message; ``t`` [s] simulated time is its log and publish time.

        ``obj`` is a JSON-serialisable mapping, or bytes already holding the JSON payload.
        """
        if self.failed is not None:
            raise self.failed
        channel_id = self._channels.get(channel)
        if channel_id is None:
            channel_id = self._register(channel)
        data = obj if isinstance(obj, bytes | bytearray) else _JSON(obj).encode()
        t_ns = round(t * NS_PER_S)
        try:
            self._writer.add_message(channel_id, t_ns, data, t_ns)
            self.messages_written += 1
            t0 = self._chunk_t0
            if t0 is None:
                self._chunk_t0 = t_ns
            elif t_ns - t0 >= self._span_ns:
                self._writer.flush()  # closes the chunk: at most max_chunk_span of the run open
                self._chunk_t0 = None
            self._maybe_sync()
        except LogWriteError as e:
            self.failed = e
            raise
        if self._tee is not None:
            self._tee_log[channel_id](bytes(data), t_ns)
            if t_ns > self._tee_t:
                self._tee_t = t_ns
                self._tee.time(t_ns)

    def _maybe_sync(self) -> None:
        """A failed sync of the syncer thread fails the log; with sync_period 0, fsync each
        closed chunk now."""
        f = self._file
        if f.sync_error is not None:
            raise f.sync_error
        if self._sync_period == 0.0 and f.tell() > f.synced:
            f.sync()

    @property
    def syncs(self) -> int:
        """How many times the file was synced to the disk."""
        return self._file.syncs

    def scene(
        self,
        t: float,
        robots: Mapping[str, Pose],
        paths: Mapping[str, Sequence[tuple[float, float]]] | None = None,
        obstacles: Sequence[Any] | None = None,
        arena: Any = None,
        leader: str | None = None,
        radius: float = 0.25,
    ) -> None:
        """Write a foxglove.SceneUpdate on ``/scene`` (see :func:`scene_update`)."""
        self.write(
            SCENE_CHANNEL, t, scene_update(t, robots, paths, obstacles, arena, leader, radius)
        )

    def log(self, t: float, level: int | str, message: str, name: str) -> None:
        """Write a foxglove.Log on ``/log``; level 1..5 or DEBUG, INFO, WARNING, ERROR, FATAL."""
        if isinstance(level, str):
            level = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "WARN": 3, "ERROR": 4, "FATAL": 5}.get(
                level.upper(), 0
            )
        t_ns = round(t * NS_PER_S)
        msg = {
            "timestamp": _stamp(t_ns),
            "level": int(level),
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
        }
        self.write(LOG_CHANNEL, t, msg)

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS."""
        if self.failed is not None:
            raise self.failed
        try:
            self._writer.flush()
        except LogWriteError as e:
            self.failed = e
            raise
        self._chunk_t0 = None

    def close(self) -> None:
        """Write the summary, sync and close the file (a clean stop); after a failed write,
        only close it. Idempotent; raises LogWriteError if the summary cannot be written."""
        if self._closed:
            return
        self._closed = True
        self._file.stop_syncer()  # the close's own sync follows the summary
        try:
            if self.failed is None:
                try:
                    self._writer.finish()
                    self._file.sync()
                except LogWriteError as e:
                    self.failed = e
                    raise
        finally:
            self._file.close()


# ---------------------------------------------------------------------------------------------
# Reader


@dataclass(slots=True)
class RunLog:
    """What :func:`read_log` read from a run's MCAP file.

    ``channels`` maps a topic to its messages as (t [s] simulated, decoded JSON) in file
    order; ``bytes_read`` is the offset just after the last complete record, so
    ``bytes_total - bytes_read`` bytes were lost when ``truncated``.
    """

    path: str
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    channels: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    truncated: bool = False
    bytes_total: int = 0
    bytes_read: int = 0
    messages_read: int = 0
    messages_invalid: int = 0  # complete records whose payload is not valid JSON
    data_complete: bool = False  # the data section's end was read: no message was lost
    checked: bool = False  # the channels' shapes were checked (check_contract)

    def series(self, channel: str, key: str | None = None) -> tuple[list[float], list[Any]]:
        """Times [s] and messages of a channel (or ``message[key]`` of each), in time order."""
        items = sorted(self.channels.get(channel, ()), key=lambda tm: tm[0])
        times = [t for t, _ in items]
        if key is None:
            return times, [m for _, m in items]
        return times, [m.get(key) for _, m in items]

    def topics(self, prefix: str = "") -> list[str]:
        """The topics read that start with ``prefix``, sorted."""
        return sorted(c for c in self.channels if c.startswith(prefix))

    @property
    def t_start(self) -> float | None:
        """First simulated time [s] of any message read."""
        ts = [m[0][0] for m in self.channels.values() if m]
        return min(ts) if ts else None

    @property
    def t_end(self) -> float | None:
        """Last simulated time [s] of any message read."""
        ts = [max(t for t, _ in m) for m in self.channels.values() if m]
        return max(ts) if ts else None

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_read

    @property
    def seconds_lost(self) -> float:
        """Approximate simulated seconds lost: the lost bytes at the file's mean byte rate."""
        if not self.truncated or self.data_complete or self.bytes_lost <= 0:
            return 0.0
        t0, t1 = self.t_start, self.t_end
        if t0 is None or t1 is None or t1 <= t0 or self.bytes_read <= 0:
            return math.nan
        return self.bytes_lost * (t1 - t0) / self.bytes_read


def check_contract(run: RunLog) -> RunLog:
    """Drop, from the channels whose readers rely on a shape (:func:`contract_ok`), every
    message of another shape, counting it in ``messages_invalid``; once per log (issue 17:
    hostile content on a channel must not make a summary fail)."""
    if run.checked:
        return run
    for topic, items in run.channels.items():
        kept = [tm for tm in items if contract_ok(topic, tm[1])]
        if len(kept) != len(items):
            run.messages_invalid += len(items) - len(kept)
            run.channels[topic] = kept
    run.checked = True
    return run


class _Truncated(Exception):
    """The data ends inside a record."""


def _records(buf: bytes, start: int, end: int) -> Iterable[tuple[int, int, int]]:
    """(opcode, body start, body end) of each complete record in buf[start:end]."""
    pos = start
    size = _RECORD_PREFIX.size
    while pos < end:
        if pos + size > end:
            raise _Truncated(pos)
        opcode, length = _RECORD_PREFIX.unpack_from(buf, pos)
        body = pos + size
        if body + length > end:
            raise _Truncated(pos)
        yield opcode, body, body + length
        pos = body + length


def _stream(buf: bytes, a: int, b: int) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(buf[a:b]))


def read_log(path: str, exclude: Sequence[str] = ()) -> RunLog:
    """Read a run's MCAP file, also a truncated one (from a killed writer).

    Reads records in file order up to the last complete one; a cut anywhere (inside a chunk,
    a record's header, the summary) ends the read there with ``truncated = True``. Messages
    on topics starting with any of ``exclude`` are counted but not decoded.
    """
    run = RunLog(path=str(path))
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        run.bytes_total = size
        if size == 0:
            run.truncated = True
            return run
        data = f.read()
    _read_into(run, data, len(data), tuple(exclude))
    return run


def _read_into(run: RunLog, buf: bytes, size: int, exclude: tuple[str, ...]) -> None:
    n_magic = len(MCAP_MAGIC)
    if size < n_magic or bytes(buf[:n_magic]) != MCAP_MAGIC:
        if size >= n_magic:
            raise McapError(f"{run.path}: not an MCAP file")
        run.truncated = True
        return
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    skip: dict[int, bool] = {}
    run.bytes_read = n_magic
    footer = False
    channels = run.channels

    def on_message(msg: Message) -> None:
        topic = topics.get(msg.channel_id)
        if topic is None:
            run.messages_invalid += 1
            return
        run.messages_read += 1
        if skip[msg.channel_id]:
            return
        try:
            obj = _READ_JSON(bytes(msg.data).decode("utf-8"))
        except (ValueError, UnicodeDecodeError, RecursionError):  # RecursionError: deep nesting
            run.messages_invalid += 1
            return
        channels[topic].append((msg.log_time / NS_PER_S, obj))

    def on_channel(ch: Channel) -> None:
        topics[ch.id] = ch.topic
        skip[ch.id] = ch.topic.startswith(exclude) if exclude else False
        run.schemas[ch.topic] = schemas.get(ch.schema_id, "")
        channels.setdefault(ch.topic, [])

    try:
        for opcode, a, b in _records(buf, n_magic, size):
            if opcode == _OP_CHUNK:
                try:
                    inner = breakup_chunk(Chunk.read(_stream(buf, a, b)))
                except (McapError, ValueError, RuntimeError, struct.error) as e:
                    log.warning("%s: unreadable chunk at byte %d: %s", run.path, a, e)
                    raise _Truncated(a) from e
                for rec in inner:
                    if isinstance(rec, Message):
                        on_message(rec)
                    elif isinstance(rec, Channel):
                        on_channel(rec)
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
            elif opcode == _OP_MESSAGE:
                on_message(Message.read(_stream(buf, a, b), b - a))
            elif opcode == _OP_CHANNEL:
                on_channel(Channel.read(_stream(buf, a, b)))
            elif opcode == _OP_SCHEMA:
                rec = Schema.read(_stream(buf, a, b))
                schemas[rec.id] = rec.name
            elif opcode == _OP_METADATA:
                md = Metadata.read(_stream(buf, a, b))
                run.metadata[md.name] = dict(md.metadata)
            elif opcode == _OP_DATA_END:
                # the summary repeats schemas and channels: the data section is complete
                run.bytes_read = b
                run.data_complete = True
                break
            run.bytes_read = b
        for opcode, _a, b in _records(buf, run.bytes_read, size - n_magic):
            run.bytes_read = b
            if opcode == _OP_FOOTER:
                footer = True
                break
        if footer and bytes(buf[size - n_magic : size]) == MCAP_MAGIC:
            run.bytes_read = size
    except _Truncated:
        pass
    run.truncated = not footer or run.bytes_read != size

"""What the run's MCAP log holds: its channel names and constants, the shape each channel's
readers rely on (``contract_ok``) and the JSON schema of every channel (``channel_schema``;
docs/CONTRACTS.md, "MCAP channels"). Foxglove's official schemas are in world/foxglove/schemas/.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from typing import Any

NS_PER_S = 1_000_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # JSON messages with JSON schemas need no profile
SCENE_CHANNEL = "/scene"
LOG_CHANNEL = "/log"
TF_CHANNEL = "/tf"  # foxglove.FrameTransforms: world -> <id> of every robot with a scanner
WORLD_FRAME = "world"  # the frame of /scene
METADATA_NAME = "run"  # name of the run's metadata record (docs/CONTRACTS.md)
SYNC_PERIOD = 1.0  # [s wall] at most this long between a closed chunk and its fsync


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

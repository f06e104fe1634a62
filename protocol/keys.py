"""Zenoh key expressions of a run, one function per kind of key (docs/CONTRACTS.md, "Wire").

Every key lives under ``formation/<run>/`` so that two runs on one network never mix. Run,
robot and role identifiers are restricted to a safe charset (``[A-Za-z0-9_-]``, 1 to 64
characters): no ``/``, ``*``, ``$`` or ``?`` can reach a key expression from a scenario file
or a command line. No key literal appears anywhere else in the project.
"""

from __future__ import annotations

import re

from formation.protocol.messages import ID_MAX_LEN, ID_PATTERN, ProtocolError

ROOT = "formation"

_ID_RE = re.compile(ID_PATTERN)

# Kinds returned by :func:`parse`.
CLOCK = "clock"
WORLD_TRUTH = "world_truth"
WORLD_EVENT = "world_event"
OUTPUT = "output"
FAULT_EVENT = "fault_event"
ALIVE = "alive"
HELLO = "hello"
PROGRESS = "progress"
SCAN = "scan"

KINDS = (
    CLOCK,
    WORLD_TRUTH,
    WORLD_EVENT,
    OUTPUT,
    FAULT_EVENT,
    ALIVE,
    HELLO,
    PROGRESS,
    SCAN,
)


class KeyExprError(ProtocolError, ValueError):
    """A run id, robot id or role is not a safe identifier, or a key is not one of the run's."""


def check_id(value: object, what: str = "id") -> str:
    """Return ``value`` if it is a safe identifier (``[A-Za-z0-9_-]{1,64}``), else raise.

    Raises KeyExprError naming ``what`` (e.g. "run id", "robot id") and the offending value.
    """
    if not isinstance(value, str):
        raise KeyExprError(f"{what} must be a string, got {type(value).__name__}")
    if not 1 <= len(value) <= ID_MAX_LEN or _ID_RE.fullmatch(value) is None:
        raise KeyExprError(
            f"{what} {value!r} is invalid: expected 1 to {ID_MAX_LEN} characters of [A-Za-z0-9_-]"
        )
    return value


def _base(run: str) -> str:
    return f"{ROOT}/{check_id(run, 'run id')}"


def clock(run: str) -> str:
    """The world's clock ticks (Tick, with the measured poses)."""
    return f"{_base(run)}/clock"


def world_truth(run: str) -> str:
    """Ground-truth poses of every robot (GroundTruth), for the recorder."""
    return f"{_base(run)}/world/truth"


def world_event(run: str) -> str:
    """World events (WorldEvent): contacts, unresponsive robots, ..."""
    return f"{_base(run)}/world/event"


def scan(run: str, robot: str) -> str:
    """Robot ``robot``'s range scan of each tick (Scan), from the world to that robot."""
    return f"{_base(run)}/world/scan/{check_id(robot, 'robot id')}"


def output(run: str, robot: str) -> str:
    """A robot's output of one tick (protocol.bundle): its PeerState, Command and AgentStatus,
    the leader's also its LeaderStateMsg and, when due, the FormationSpecMsg; fault events."""
    return f"{_base(run)}/robot/{check_id(robot, 'robot id')}/out"


def fault_event(run: str) -> str:
    """Injected faults (FaultEvent)."""
    return f"{_base(run)}/fault/event"


def progress(run: str) -> str:
    """The recorder's running summary for the launcher's progress line (Progress)."""
    return f"{_base(run)}/run/progress"


def alive(run: str, role: str, ident: str) -> str:
    """The liveliness token of one process, e.g. ``alive(run, "agent", "f1")``."""
    return f"{_base(run)}/alive/{check_id(role, 'role')}/{check_id(ident, 'id')}"


def hello(run: str, ident: str) -> str:
    """One agent's start-up handshake (Hello requests and replies)."""
    return f"{_base(run)}/hello/{check_id(ident, 'id')}"


def hello_all(run: str) -> str:
    """Every agent's handshake key."""
    return f"{_base(run)}/hello/*"


def alive_all(run: str) -> str:
    """Every liveliness token of the run (for a liveliness subscriber or get)."""
    return f"{_base(run)}/alive/*/*"


def outputs_all(run: str) -> str:
    """Every robot's output (the world's subscription, for the commands)."""
    return f"{_base(run)}/robot/*/out"


def everything(run: str) -> str:
    """Every key of the run (the recorder's subscription)."""
    return f"{_base(run)}/**"


_FIXED = {
    ("clock",): CLOCK,
    ("world", "truth"): WORLD_TRUTH,
    ("world", "event"): WORLD_EVENT,
    ("fault", "event"): FAULT_EVENT,
    ("run", "progress"): PROGRESS,
}
_ROBOT = {"out": OUTPUT}


def parse(key: str) -> tuple[str, str, str | None]:
    """Split a concrete key of a run into ``(run, kind, robot)``.

    ``robot`` is the robot id for output and scan keys, the process id for liveliness
    keys (use :func:`parse_alive` for the role too), and None otherwise.
    Raises KeyExprError for any key this module does not build.
    """
    if not isinstance(key, str):
        raise KeyExprError(f"key must be a string, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyExprError(f"key {key!r} is not under {ROOT}/<run>/")
    run = check_id(parts[1], "run id")
    rest = tuple(parts[2:])
    kind = _FIXED.get(rest)
    if kind is not None:
        return run, kind, None
    if len(rest) == 3 and rest[0] == "robot" and rest[2] in _ROBOT:
        return run, _ROBOT[rest[2]], check_id(rest[1], "robot id")
    if len(rest) == 3 and rest[:2] == ("world", "scan"):
        return run, SCAN, check_id(rest[2], "robot id")
    if len(rest) == 2 and rest[0] == "hello":
        return run, HELLO, check_id(rest[1], "id")
    if len(rest) == 3 and rest[0] == "alive":
        check_id(rest[1], "role")
        return run, ALIVE, check_id(rest[2], "id")
    raise KeyExprError(f"key {key!r} is not a known key of run {run!r}")


def parse_alive(key: str) -> tuple[str, str, str]:
    """Split a liveliness key into ``(run, role, ident)``; KeyExprError if it is not one."""
    run, kind, ident = parse(key)
    if kind != ALIVE or ident is None:
        raise KeyExprError(f"key {key!r} is not a liveliness key")
    return run, key.split("/")[3], ident

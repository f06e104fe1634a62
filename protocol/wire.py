"""What a consumer accepts from a key: only what that key's owner may send (issue 17).

A key of a run has one owner: the clock, the ground truth, the world's events, the process
faults and the robots' scans (``world/scan/<id>``, to robot ``<id>``) are the world's;
``robot/<id>/out`` is robot ``<id>``'s; ``hello/<id>`` is process ``<id>``'s. A message that
decodes and validates may still be one its key's owner may not send: a Tick or a WorldEvent
inside a robot's output, a status that claims another robot, a tick far ahead of the run. Such a
message is **rejected**: counted per reason (:class:`Rejections`), never acted on, never logged
on a real channel. Decode failures stay ``invalid`` and the fault model's losses stay
``dropped``: three separate counters.

The rules here are what every consumer shares (world, agents, recorder); the windows of tick
indices are each consumer's, as each knows what it has seen. ACLs (``formation deploy``) decide
who may put on a key; these rules decide what a key's owner may say on it. On a router without
access control anyone can put on any key, and nothing a consumer checks can tell a forged message
within the rules from a real one: that is what the secured run is for.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from formation.protocol import keys

# Reasons of a rejection (the keys of the counters and of /wire/rejected records).
KEY = "key"  # not a key of the run, or a robot that is not in the scenario
KIND = "kind"  # a message kind the key's owner may not send on it
SENDER = "sender"  # src (spec: leader; fault: dst) is not the key's owner
TICK = "tick"  # a tick index out of its window, or t != k T
TIME = "time"  # a simulated time far from the run's
REPEAT = "repeat"  # not newer than what was already taken from that key
RATE = "rate"  # over the key's budget of messages per simulated second
SIZE = "size"  # larger than the key's cap
REASONS = (KEY, KIND, SENDER, TICK, TIME, REPEAT, RATE, SIZE)

# Frame kinds of a robot's output (protocol.bundle), by role.
ROBOT_FRAMES = frozenset(("peer", "cmd", "status", "fault"))
# group: GroupStateMsg (Fig. 2); passage: PassageMsg (the sensed width, agents.passage)
LEADER_FRAMES = ROBOT_FRAMES | {"leader", "spec", "group", "passage"}
# The world's process faults on the fault key: the only kinds it announces there.
PROCESS_FAULTS = frozenset(("kill", "restart", "freeze", "resume"))

# The message kind each key of the world carries (by protocol.keys kind): the only kind the
# world sends on it; no robot may send a tick, a truth, a world event or a scan.
WORLD_KINDS = {
    keys.CLOCK: "tick",
    keys.WORLD_TRUTH: "truth",
    keys.WORLD_EVENT: "event",
    keys.FAULT_EVENT: "fault",
    keys.SCAN: "scan",
}

HELLO_MAX = 256  # [bytes] a Hello is ~70 bytes
TICK_SLACK = 1e-6  # [s] |t - k T| tolerated, relative to max(1, t): the world sends t = k T
RESYNC_S = 2.0  # [s wall] silence after which a tick out of the window is taken (see Ticks)


def frames_of(robot: str, leader: str) -> frozenset[str]:
    """The frame kinds robot ``robot`` may send in its output."""
    return LEADER_FRAMES if robot == leader else ROBOT_FRAMES


def tick_time_ok(k: int, t: float, T: float) -> bool:
    """Whether a tick's time is its index's: t = k T (the world's clock), within TICK_SLACK."""
    return abs(t - k * T) <= TICK_SLACK * max(1.0, t)


def last_tick(duration: float, T: float) -> int:
    """The index K of a run's last tick (the world's ``round(duration / T)``)."""
    return int(round(duration / T))


class Rejections:
    """Counters of rejected messages, per reason (not thread-safe: callers hold their lock)."""

    __slots__ = ("by_reason",)

    def __init__(self) -> None:
        self.by_reason: Counter[str] = Counter()

    def add(self, reason: str) -> None:
        self.by_reason[reason] += 1

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def as_dict(self) -> dict[str, int]:
        return {r: n for r, n in sorted(self.by_reason.items()) if n}


@dataclass(slots=True)
class Ticks:
    """The window of tick indices a consumer takes from the clock key.

    The world sends ticks 0, 1, ..., K in order, each after the answers to the one before, so
    a consumer that takes tick k next sees k + 1. A tick is taken when ``last < k <= last +
    window`` and ``k <= K`` and its time is ``k T``. Out of that window it is rejected, unless
    no tick was taken for ``resync`` wall seconds: then the consumer missed ticks (it was
    frozen, or its link was closed) or took a forged one, and the next tick that passes the
    other checks is taken whatever its index. So a forged tick far ahead is refused while real
    ticks flow, and one that got in (the first tick of a process, or after a silence) costs at
    most ``resync`` of wall time, never the rest of the run.
    """

    T: float  # [s] control period
    K: int  # the run's last tick
    window: int = 1
    first: int | None = None  # the only index a first tick may have (None: any)
    resync: float = RESYNC_S  # [s wall]
    last: int = -1  # newest tick taken
    taken_wall: float | None = None  # [s wall] when it was taken (or first checked)

    def verdict(self, k: int, t: float, now: float) -> str | None:
        """None to take tick (k, t) at wall time ``now``, else the reason to reject it; a tick
        of the run (index and time) arms the resync clock first (:meth:`arm`)."""
        if k > self.K or not tick_time_ok(k, t, self.T):
            return TICK
        self.arm(now)
        return self.check(k, t, now)

    def arm(self, now: float) -> None:
        """Start the resync clock at wall time ``now`` unless it runs (a tick was taken or
        seen): call it for a tick of the run before :meth:`check`."""
        if self.taken_wall is None:
            self.taken_wall = now

    def check(self, k: int, t: float, now: float) -> str | None:
        """:meth:`verdict` without changing anything (the clock is not armed here)."""
        if k > self.K or not tick_time_ok(k, t, self.T):
            return TICK
        if self.last < 0 and (self.first is None or k == self.first):
            return None
        if self.last < k <= self.last + self.window:
            return None
        if self.taken_wall is not None and now - self.taken_wall >= self.resync:
            return None
        return REPEAT if k <= self.last else TICK

    def take(self, k: int, now: float) -> None:
        self.last = k
        self.taken_wall = now


class Budget:
    """At most ``per_second`` messages per key per simulated second (and ``burst`` at once).

    Keyed on the consumer's own simulated time (the newest tick it took), not the message's
    claim: a flood while the run's time stands still gets one second's budget.
    """

    __slots__ = ("per_second", "_used")

    def __init__(self, per_second: float) -> None:
        self.per_second = per_second
        self._used: dict[str, tuple[int, int]] = {}  # key -> (second, messages in it)

    def take(self, key: str, t: float) -> bool:
        second = int(t) if math.isfinite(t) else 0
        s, n = self._used.get(key, (second, 0))
        if s != second:
            s, n = second, 0
        if n >= self.per_second:
            self._used[key] = (s, n)
            return False
        self._used[key] = (s, n + 1)
        return True


def scan_verdict(scan, robot: str, scanner) -> str | None:
    """None to take ``scan`` (a valid protocol.messages.Scan) from robot ``robot``'s scan key,
    else the reason to reject it: SENDER for a scan of another robot or of a robot with no
    scanner (``scanner`` None), SIZE for a count of ranges that is not the scanner's beams,
    KIND for angles or a reach that are not the scanner's (world.scenario.Scanner)."""
    if scanner is None or scan.robot != robot:
        return SENDER
    if len(scan.ranges) != scanner.beams:
        return SIZE
    if (
        abs(scan.angle_min - scanner.angle_min) > ANGLE_SLACK
        or abs(scan.angle_increment - scanner.angle_increment) > ANGLE_SLACK
        or scan.range_max != scanner.range_max
    ):
        return KIND
    return None


ANGLE_SLACK = 1e-9  # [rad] the world sends the scanner's own angles

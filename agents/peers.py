"""What a robot knows of its peers: whom it listens to, the messages it holds for later ticks,
the fault model between them and it, and the newest delivered state of each.

The tick engine (:mod:`formation.agents.engine`) calls, under its one lock: :meth:`Peers.absorb`
on each peer output that arrives (decoded, checked, held by (src, kind, tick)),
:meth:`Peers.missing` to know whether a tick may go, and :meth:`Peers.take_due` when it goes
(every held message of an earlier tick, in a fixed order, through the fault injector, into
:class:`Knowledge`). The agent then reads :class:`Knowledge` to build its law's observation.

Pure: no zenoh, no threads, no clock (every time is simulated time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from formation.agents.api import PeerState
from formation.agents.core import LeaderState, Pose, Slot
from formation.agents.faults import FaultInjector, FaultsConfig
from formation.agents.geometry import integrate_unicycle
from formation.protocol import bundle, messages, wire

NEIGHBOURS = 3  # followers whose state a follower listens to (nearest slots)
PENDING_MAX = 20_000  # peer messages held for later ticks, at most (a hostile peer's bound)

_FROM_LEADER = {
    "leader": messages.LeaderStateMsg,
    "spec": messages.FormationSpecMsg,
    "group": messages.GroupStateMsg,
}
_FROM_PEER = {"peer": messages.PeerState}
_FROM_FOLLOWER = {"peer": messages.PeerState, "status": messages.AgentStatus}  # to the leader


def process_down(faults: FaultsConfig, robot: str, t: float) -> bool:
    """Whether a scheduled process fault has ``robot`` down (killed or frozen) at sim time t."""
    for f in faults.processes:
        if f.robot == robot and f.at <= t and (f.until is None or t < f.until):
            return True
    return False


def listened(scenario, robot: str) -> tuple[str, ...]:
    """The peers whose messages ``robot`` needs each tick: its leader and its neighbours.

    The leader hears its followers (their state and status: it slows for them). A follower's
    neighbours are the NEIGHBOURS followers whose slots lie nearest to its slot in the desired
    shape (the peers the safety layer and the gradient law need), so the traffic grows with
    N, not N^2.
    """
    if scenario.robot(robot).role == "leader":
        return tuple(sorted(scenario.followers))
    from formation.agents.geometry import slot_body_position

    slots = scenario.formation.followers
    mine = slot_body_position(slots[robot])
    others = [f for f in scenario.followers if f != robot and f in slots]
    others.sort(key=lambda f: (math.dist(mine, slot_body_position(slots[f])), f))
    return (scenario.leader, *sorted(others[:NEIGHBOURS]))


@dataclass(slots=True)
class PeerView:
    """The newest delivered state of one peer."""

    t: float
    pose: Pose
    v: float
    omega: float


@dataclass(slots=True)
class Knowledge:
    """What an agent holds from the network, in simulated time."""

    leader: LeaderState | None = None
    peers: dict[str, PeerView] = field(default_factory=dict)
    status: dict[str, messages.AgentStatus] = field(default_factory=dict)  # leader: followers'
    group: messages.GroupStateMsg | None = None  # follower: the leader's group state
    slots: dict[str, Slot] = field(default_factory=dict)
    spec_t: float = -math.inf


class Peers:
    """One robot's peers: the messages held by tick, the fault model and the knowledge."""

    def __init__(self, scenario, robot: str, counters, ticks: wire.Ticks) -> None:
        sc = scenario
        self.id = robot
        self.leader = sc.leader
        self.is_leader = sc.robot(robot).role == "leader"
        self.T = sc.control_period
        self.faults: FaultsConfig = sc.faults
        self.counters = counters  # the agent's (agents.agent.Counters)
        self.ticks = ticks
        self.listen = listened(sc, robot)
        self.know = Knowledge(slots=dict(sc.formation.followers))
        has_link_faults = bool(self.faults.links or self.faults.partitions)
        self.injector = FaultInjector(self.faults, sc.seed, robot) if has_link_faults else None
        self.pending: dict[tuple[str, str, int], tuple[bytes, object]] = {}
        self.fault_events: list = []  # the injector's, published in this robot's next output
        self._decoded: dict[int, tuple[bytes, object]] = {}

    # -- receiving -------------------------------------------------------------------------
    def absorb(self, frames, src: str) -> None:
        """Decode the frames of ``src``'s output that this agent uses into ``pending``.

        From the leader its leader state and the spec, from a peer its state; the rest of an
        output (command, status, faults) is not for peers. A frame that fails to decode is
        counted as invalid; one that the key's owner may not send (protocol.wire: a kind not
        of its role, another sender than the key's, a tick beyond the run) is rejected.
        """
        c = self.counters
        if src not in self.listen:
            c.rejected += 1
            return
        if src == self.leader:
            wanted = _FROM_LEADER
        else:
            wanted = _FROM_FOLLOWER if self.is_leader else _FROM_PEER
        allowed = wire.frames_of(src, self.leader)
        for raw in frames:
            kind = bundle.kind_of(raw)
            if kind is None:
                c.invalid += 1
                continue
            cls = wanted.get(kind)
            if cls is None:
                if kind not in allowed:  # a tick, an event, a leader state of a follower...
                    c.rejected += 1
                continue
            try:
                msg = cls.decode(raw)
            except messages.ProtocolError:
                c.invalid += 1
                continue
            if kind == "spec":
                if msg.leader != src:
                    c.rejected += 1
                    continue
                k = int(round(msg.t / self.T))  # not tick-stamped: the tick of its time
            else:
                if msg.src != src:
                    c.rejected += 1
                    continue
                k = msg.k
            if k > self.ticks.K or len(self.pending) >= PENDING_MAX:
                c.rejected += 1
                continue
            self.pending[(src, kind, k)] = (raw, msg)

    def expected(self, k_prev: int, t_prev: float, gone: set[str]) -> set[tuple[str, str]]:
        """The (src, kind) messages of tick k_prev this agent waits for."""
        need: set[tuple[str, str]] = set()
        if k_prev < 0:
            return need
        for src in self.listen:
            if src in gone or process_down(self.faults, src, t_prev):
                continue
            need.add((src, "leader" if src == self.leader else "peer"))
        return need

    def missing(self, k: int, t: float, first: bool, gone: set[str]) -> set[tuple[str, str]]:
        """The expected tick-(k-1) messages not yet held (none at an agent's first tick).

        At its first tick (the run's, or a restarted agent's) an agent holds no earlier
        message and waits for none.
        """
        if first:
            return set()
        need = self.expected(k - 1, t - self.T, gone)
        if not need:
            return need
        have = {(s, kind) for (s, kind, kk) in self.pending if kk == k - 1}
        return need - have

    def take_due(self, t: float, k: int) -> None:
        """Hand every held message older than tick k, in a fixed order, to the fault model;
        deliver what it says is due at t."""
        ready = sorted(key for key in self.pending if key[2] < k)
        self.counters.received += len(ready)  # counted here, not on arrival: no race
        if self.injector is None:
            for key in ready:
                raw, msg = self.pending.pop(key)
                self.deliver(key[0], key[1], msg)
            return
        for key in ready:
            raw, msg = self.pending.pop(key)
            if process_down(self.faults, key[0], msg.t):
                continue
            self.injector.offer(key[0], key[1], msg.t, raw)
            self._decoded[id(raw)] = (raw, msg)
        for d in self.injector.due(t):
            kept = self._decoded.get(id(d.payload))
            if kept is not None and kept[0] is d.payload:
                msg = kept[1]
            else:
                try:
                    msg = messages.decode(d.payload)
                except messages.ProtocolError:
                    self.counters.invalid += 1
                    continue
            self.deliver(d.src, d.kind, msg)
        self._decoded.clear()
        for ev in self.injector.drain_events():
            self.fault_events.append(ev)
            if ev.kind in ("drop", "partition"):
                self.counters.dropped += 1

    def deliver(self, src: str, kind: str, msg) -> None:
        """Take a delivered message into what the agent knows (newest by send time wins)."""
        know = self.know
        if kind == "leader":
            if know.leader is None or msg.t >= know.leader.t:
                know.leader = LeaderState(
                    Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega, msg.curvature, msg.t
                )
            know.peers[src] = PeerView(msg.t, Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega)
        elif kind == "peer":
            held = know.peers.get(src)
            if held is None or msg.t >= held.t:
                know.peers[src] = PeerView(msg.t, Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega)
        elif kind == "status":
            held = know.status.get(src)
            if held is None or msg.t >= held.t:
                know.status[src] = msg
        elif kind == "group":
            if know.group is None or msg.t >= know.group.t:
                know.group = msg
        elif kind == "spec" and msg.t >= know.spec_t:
            know.spec_t = msg.t
            know.slots = {fid: Slot(float(d), float(l)) for fid, (d, l) in msg.followers.items()}

    # -- what the robot knows now ------------------------------------------------------------
    def _predicted(self, pv: PeerView, t: float) -> Pose:
        if not self.faults.compensation:
            return pv.pose
        return Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, t - pv.t))

    def others_now(self, t: float) -> dict[str, Pose]:
        """Peers' poses predicted to sim time t from their last delivered states (the leader
        included), none older than ``stop_after`` (what the safety layer avoids)."""
        out = {}
        for pid, pv in self.know.peers.items():
            if t - pv.t > self.faults.stop_after:
                continue
            out[pid] = self._predicted(pv, t)
        return out

    def observed(self, t: float) -> dict[str, PeerState]:
        """Every peer heard but the leader, predicted to t, with its age (a law's obs.peers)."""
        return {
            pid: PeerState(self._predicted(pv, t), pv.v, pv.omega, t - pv.t)
            for pid, pv in self.know.peers.items()
            if pid != self.leader
        }

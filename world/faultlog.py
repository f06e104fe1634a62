"""The run's own record of the faults it injected: every receiver's fault model, replayed.

Link faults are drawn on the receiving side, in each agent process (agents.faults.
FaultInjector), and the agents report what they drew in their outputs. A report is what a robot
says, and a lying robot may say anything about its own incoming links (issue 17). The fault
model is deterministic, though: a message's fate is drawn from the random stream of its
(run seed, src, dst, kind), in the order of that stream's messages, and partitions cut by send
time. So the recorder, which logs every robot's output, replays each receiver's fault model on
what that receiver takes and derives the injected faults itself, as the agents would:

- a receiver takes, at each tick k it processes, every message of its listened peers (the kinds
  it reads from each, agents.peers) of an earlier tick, in the order (src, kind, k), and none
  of a sender scheduled down at the message's send time (agents.peers.Peers.take_due);
- the process faults come from the scenario's schedule, at the first tick at or after their
  time (world.server): a killed receiver processes no tick until its restart, loses the
  messages it held, and restarts with a fresh fault model taking messages of its restart tick
  on; a frozen one takes all it missed at its resume tick;
- nothing of the last tick is taken (the run ends with it).

After a freeze the resumed process takes its backlog in batches that depend on timing, so the
"#n" in an event's detail (the message's number from its sender) may differ from the agent's
own; the fates, their times and links do not (measured: kill/restart and freeze runs with loss
give the robots' counts).

Offers wait DELAY ticks so that arrival races between a robot's output and the world's next
tick never change a batch. The record is exact while the messages a receiver took are the ones
logged (an honest run: tested against the agents' own reports); where a robot sent frames the
recorder refused, it is what the fault model did with the valid ones.
"""

from __future__ import annotations

import math

from formation.agents.faults import FaultInjector, FaultsConfig
from formation.protocol.messages import FaultEvent

DELAY = 2  # [ticks] a batch of tick k is offered once tick k + DELAY has come (or at the end)


def _tick_at(t: float, T: float) -> int:
    """The first tick at or after time t [s] (world.server announces process faults then)."""
    return max(0, math.ceil(t / T - 1e-9))


def readers(scenario) -> dict[str, dict[str, frozenset[str]]]:
    """For each robot with an agent process: the peers it listens to and the frame kinds it
    reads from each (agents.peers)."""
    from formation.agents.peers import _FROM_FOLLOWER, _FROM_LEADER, _FROM_PEER, listened

    out: dict[str, dict[str, frozenset[str]]] = {}
    for r in scenario.robots:
        reads = {}
        for src in listened(scenario, r.id):
            if src == scenario.leader:
                reads[src] = frozenset(_FROM_LEADER)
            else:
                reads[src] = frozenset(_FROM_FOLLOWER if r.role == "leader" else _FROM_PEER)
        out[r.id] = reads
    return out


class _Receiver:
    """One receiver's fault model and the messages it holds, by tick."""

    def __init__(self, faults: FaultsConfig, seed: int, dst: str, reads: dict) -> None:
        self.faults, self.seed, self.dst, self.reads = faults, seed, dst, reads
        self.injector = FaultInjector(faults, seed, dst)
        self.held: dict[tuple[str, str, int], tuple[float, bytes]] = {}


class FaultLog:
    """Replays every receiver's fault model on the robots' logged outputs (module docstring).

    :meth:`take` each message the recorder logged from a robot's output, :meth:`tick` each
    world tick, :meth:`finish` at the end; each returns the injected faults (FaultEvent) drawn
    since, in a deterministic order.
    """

    def __init__(self, scenario, external: tuple[str, ...] = ()) -> None:
        f: FaultsConfig = scenario.faults
        self.T = scenario.control_period
        self.K = int(round(scenario.duration / self.T))
        self.faults = f
        self.seed = int(scenario.seed)
        self.active = bool(f.links or f.partitions)  # the agents' own test (Agent.__init__)
        self.receivers: dict[str, _Receiver] = {}
        self.down: dict[str, list[tuple[int, int, str]]] = {}  # dst -> (from k, until k, kind)
        if not self.active:
            return
        for dst, reads in readers(scenario).items():
            if dst not in external:
                self.receivers[dst] = _Receiver(f, self.seed, dst, reads)
        for p in f.processes:
            until = self.K + 1 if p.until is None else _tick_at(p.until, self.T)
            self.down.setdefault(p.robot, []).append((_tick_at(p.at, self.T), until, p.kind))
        self.done = 0  # ticks whose batch has been offered (batches 1 .. done)

    def take(self, src: str, kind: str, k: int, t: float, frame: bytes) -> None:
        """A message of ``src``'s output, of frame kind ``kind``, of tick k (spec: the tick of
        its time), sent at t [s], as logged."""
        if not self.active or k >= self.K:
            return
        for r in self.receivers.values():
            if kind in r.reads.get(src, ()):
                r.held.setdefault((src, kind, k), (t, frame))

    def tick(self, k: int) -> list[FaultEvent]:
        """The world's tick k came: offer the batches of the ticks up to k - DELAY."""
        if not self.active:
            return []
        return self._upto(min(k - DELAY, self.K))

    def finish(self) -> list[FaultEvent]:
        """The run ended: offer every batch left (up to the last tick)."""
        if not self.active:
            return []
        return self._upto(self.K)

    def _state(self, dst: str, k: int) -> str:
        """How receiver dst stands at tick k: "up", "dead" or "frozen"; "restart" at the tick
        a killed receiver comes back."""
        for start, until, kind in self.down.get(dst, ()):
            if start <= k < until:
                return "dead" if kind == "kill" else "frozen"
            if kind == "kill" and k == until:
                return "restart"
        return "up"

    def _sender_down(self, src: str, t: float) -> bool:
        from formation.agents.peers import process_down

        return process_down(self.faults, src, t)

    def _upto(self, last: int) -> list[FaultEvent]:
        events: list[FaultEvent] = []
        while self.done < last:
            k = self.done + 1  # the batch the receivers take at tick k
            for dst, r in sorted(self.receivers.items()):
                state = self._state(dst, k)
                if state == "dead":  # what it held went with the process
                    r.held = {key: v for key, v in r.held.items() if key[2] >= k}
                    continue
                if state == "frozen":
                    continue
                if state == "restart":  # a new process: a fresh model, nothing held before
                    r.injector = FaultInjector(self.faults, self.seed, dst)
                    r.held = {key: v for key, v in r.held.items() if key[2] >= k}
                ready = sorted(key for key in r.held if key[2] < k)
                for key in ready:
                    t, frame = r.held.pop(key)
                    if self._sender_down(key[0], t):
                        continue
                    r.injector.offer(key[0], key[1], t, frame)
                r.injector.due(k * self.T)  # released messages are of no further interest
                events.extend(r.injector.drain_events())
            self.done = k
        return events

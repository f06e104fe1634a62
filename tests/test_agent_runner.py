"""The agent's event-driven tick path (agents.agent.Runner) and the world's command box
(world.server.Commands), driven by hand-made samples: no zenoh, no processes.

What they must guarantee for lockstep determinism: a tick is answered only once every expected
previous-tick peer message is held (however the arrivals interleave), exactly once, and with the
same command whatever the arrival order; a missing peer is waited for only up to the bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import pytest
from formation.agents import agent as agent_mod
from formation.agents import engine as engine_mod
from formation.agents.agent import Agent, AgentConfig, Runner
from formation.protocol import bundle, keys, messages
from formation.world.scenario import load_scenario
from formation.world.server import Commands

RUN = "test-run"


@dataclass
class Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Sample:
    key_expr: str
    payload: Payload
    kind: object = None


def sample(raw: bytes, key: str = "k") -> Sample:
    return Sample(key, Payload(raw))


class Pub:
    def __init__(self, name: str, sent: list) -> None:
        self.name, self.sent = name, sent

    def put(self, payload: bytes) -> None:
        self.sent.append((self.name, payload))


def make(robot: str = "f1"):
    sc = load_scenario("paper-triangle")
    a = Agent(AgentConfig(scenario=sc, robot=robot, run_id=RUN))
    sent: list = []
    pubs = {n: Pub(n, sent) for n in ("out", "fault")}
    runner = Runner(a, lambda tick, ego: agent_mod.outputs(a, pubs, tick, ego))
    return sc, a, runner, sent


def tick(sc, k: int) -> bytes:
    poses = {
        r.id: messages.PoseRecord(r.start.x + 0.5 * k, r.start.y, r.start.yaw, 0.5, 0.0)
        for r in sc.robots
    }
    return messages.Tick(k=k, t=k * sc.control_period, poses=poses).encode()


def leader_msg(sc, k: int) -> bytes:
    s = sc.robot(sc.leader).start
    t = k * sc.control_period
    return messages.LeaderStateMsg(
        src=sc.leader, k=k, t=t, x=s.x + 0.5 * k, y=s.y, yaw=s.yaw, v=0.5, omega=0.0, curvature=0.0
    ).encode()


def peer_msg(sc, src: str, k: int) -> bytes:
    s = sc.robot(src).start
    t = k * sc.control_period
    return messages.PeerState(
        src=src, k=k, t=t, x=s.x + 0.5 * k, y=s.y, yaw=s.yaw, v=0.5, omega=0.0
    ).encode()


def frames(sent: list, kind: str) -> list[bytes]:
    return [
        f
        for name, p in sent
        if name == "out"
        for f in bundle.unpack(p)
        if bundle.kind_of(f) == kind
    ]


def commands(sent: list) -> list[messages.Command]:
    return [messages.Command.decode(f) for f in frames(sent, "cmd")]


def leader_out(sc, k: int) -> Sample:
    return sample(bundle.pack([leader_msg(sc, k)]))


def peer_out(sc, src: str, k: int) -> Sample:
    return sample(bundle.pack([peer_msg(sc, src, k)]))


def test_first_tick_is_answered_at_once_and_the_next_waits_for_its_peers() -> None:
    sc, a, runner, sent = make("f1")
    assert a.listen == ("leader", "f2")
    runner.on_tick(sample(tick(sc, 0)))
    assert [c.k for c in commands(sent)] == [0]  # a first tick waits for nobody
    runner.on_tick(sample(tick(sc, 1)))
    assert [c.k for c in commands(sent)] == [0]  # tick 1 needs the tick-0 leader and f2
    runner.on_output(leader_out(sc, 0), "leader")
    assert [c.k for c in commands(sent)] == [0]
    runner.on_output(peer_out(sc, "f2", 0), "f2")
    assert [c.k for c in commands(sent)] == [0, 1]  # the last missing message completes it
    runner.on_output(peer_out(sc, "f2", 0), "f2")  # a duplicate answers nothing again
    assert [c.k for c in commands(sent)] == [0, 1]
    assert runner.failed is None


def run_order(order: str) -> list[bytes]:
    """Ticks 0..5 with every peer message of tick k-1 arriving before or after tick k."""
    sc, a, runner, sent = make("f1")
    for k in range(6):
        peers = [(leader_out(sc, k - 1), "leader"), (peer_out(sc, "f2", k - 1), "f2")] if k else []
        if order == "after":
            runner.on_tick(sample(tick(sc, k)))
        for smp, src in peers if order != "reversed" else peers[::-1]:
            runner.on_output(smp, src)
        if order != "after":
            runner.on_tick(sample(tick(sc, k)))
    return [p for name, p in sent if name == "out"]


def test_arrival_order_never_changes_the_answers() -> None:
    before = run_order("before")
    assert len(before) == 6  # one output per tick
    assert len(frames([("out", p) for p in before], "cmd")) == 6
    assert run_order("after") == before
    assert run_order("reversed") == before


def test_a_missing_peer_is_waited_for_only_up_to_the_bound() -> None:
    sc, a, runner, sent = make("f1")
    runner.on_tick(sample(tick(sc, 0)))
    runner.on_tick(sample(tick(sc, 1)))
    runner.on_output(leader_out(sc, 0), "leader")  # f2's tick-0 state never comes
    runner.run_expired(wait_peers=10.0)
    assert [c.k for c in commands(sent)] == [0]
    runner.tick_wall = time.monotonic() - 0.2
    runner.run_expired(wait_peers=0.1)
    assert [c.k for c in commands(sent)] == [0, 1]
    assert a.counters.late == 1


def test_a_peer_that_leaves_is_not_waited_for(monkeypatch: pytest.MonkeyPatch) -> None:
    sc, a, runner, sent = make("f1")
    runner.on_tick(sample(tick(sc, 0)))
    runner.on_output(leader_out(sc, 0), "leader")
    runner.on_tick(sample(tick(sc, 1)))
    assert [c.k for c in commands(sent)] == [0]
    gone = Sample(keys.alive(RUN, "agent", "f2"), Payload(b""), kind="delete")
    monkeypatch.setattr(engine_mod, "_DELETE", "delete")
    runner.on_alive(gone)
    assert [c.k for c in commands(sent)] == [0, 1]
    assert a.counters.late == 0


def test_garbage_is_counted_and_an_internal_failure_is_reported() -> None:
    sc, a, runner, sent = make("f1")
    runner.on_tick(sample(b"garbage"))
    runner.on_output(sample(b"\x00" * 40), "leader")  # not a bundle
    runner.on_output(sample(bundle.pack([b"\x00" * 40])), "leader")  # a bad frame
    assert a.counters.invalid == 3
    assert runner.failed is None and sent == []

    def broken(tick, ego):
        raise RuntimeError("law blew up")

    runner.publish = broken
    runner.on_tick(sample(tick(sc, 0)))
    assert isinstance(runner.failed, RuntimeError) and runner.stopped.is_set()


def test_only_the_leaders_key_speaks_for_the_leader() -> None:
    sc, a, runner, sent = make("f1")
    runner.on_tick(sample(tick(sc, 0)))
    runner.on_output(leader_out(sc, 0), "f2")  # a leader state on f2's key
    runner.on_output(peer_out(sc, "leader", 0), "f2")  # f2's key, another robot's state
    assert a.pending == {} and a.counters.rejected == 2 and a.counters.dropped == 0
    runner.on_output(leader_out(sc, 0), "leader")
    assert ("leader", "leader", 0) in a.pending


# -- the world's command box -------------------------------------------------------------------


def cmd_sample(src: str, k: int, key_robot: str | None = None) -> Sample:
    raw = messages.Command(src=src, k=k, t=0.1 * k, v=0.1, omega=0.0).encode()
    return sample(bundle.pack([raw]), keys.output(RUN, key_robot or src))


def test_commands_are_filed_for_the_open_tick_only() -> None:
    box = Commands(RUN, ["leader", "f1"])
    box.open(3)
    box.expected = frozenset({"leader", "f1"})
    box.on_sample(cmd_sample("leader", 2))  # late answer to an earlier tick: ignored
    box.on_sample(cmd_sample("f1", 3, key_robot="leader"))  # src forged on another key
    box.on_sample(sample(b"junk", keys.output(RUN, "f1")))
    box.on_sample(cmd_sample("ghost", 3))  # not a robot of the run
    assert box.got == {} and box.invalid == 1
    assert box.rejected.as_dict() == {"key": 1, "sender": 1}  # protocol.wire, not invalid
    box.on_sample(cmd_sample("leader", 3))
    box.on_sample(cmd_sample("f1", 3))
    assert set(box.got) == {"leader", "f1"}


@pytest.mark.parametrize("n", [1, 2])
def test_the_world_is_woken_once_the_last_expected_command_is_in(n: int) -> None:
    box = Commands(RUN, ["leader", "f1"])
    box.open(0)
    box.expected = frozenset(["leader", "f1"][:n])
    notified = []
    box.cond.notify = lambda: notified.append(len(box.got))  # type: ignore[method-assign]
    box.on_sample(cmd_sample("leader", 0))
    box.on_sample(cmd_sample("f1", 0))
    assert notified[0] == n


def status_msg(sc, src: str, k: int, degraded: str = "ok", mode: str = "SDR") -> bytes:
    return messages.AgentStatus(
        src, k, k * sc.control_period, mode, 2.0, 4.0, 0.0, 0.0, 0.0, 0.1, degraded
    ).encode()


def follower_out(sc, src: str, k: int, degraded: str = "ok") -> Sample:
    return sample(bundle.pack([peer_msg(sc, src, k), status_msg(sc, src, k, degraded)]))


def groups(sent: list) -> list[messages.GroupStateMsg]:
    return [messages.GroupStateMsg.decode(f) for f in frames(sent, "group")]


def test_the_leader_hears_its_followers_and_says_why_it_slows() -> None:
    """The leader waits for its followers' tick-(k-1) outputs, takes their states and
    statuses, publishes the formation's e(F) and its speed bounds; a follower that reports
    itself stopped stops the group."""
    sc, a, runner, sent = make("leader")
    assert a.listen == ("f1", "f2")
    runner.on_tick(sample(tick(sc, 0)))
    g0 = groups(sent)[-1]
    assert g0.e_F is None and g0.heard == 0  # nothing heard yet
    for k in range(1, 4):
        runner.on_tick(sample(tick(sc, k)))
        assert len(commands(sent)) == k  # waits for its followers' tick-(k-1) outputs
        runner.on_output(follower_out(sc, "f1", k - 1), "f1")
        runner.on_output(follower_out(sc, "f2", k - 1), "f2")
        assert len(commands(sent)) == k + 1
    g = groups(sent)[-1]
    assert g.heard == 2 and g.e_F is not None and g.e_F > 0.0
    assert g.reason in ("limits", "error", "free") and g.v_cap > 0.0
    runner.on_tick(sample(tick(sc, 4)))
    runner.on_output(follower_out(sc, "f1", 3, degraded="stop"), "f1")
    runner.on_output(follower_out(sc, "f2", 3), "f2")
    g = groups(sent)[-1]
    assert (g.reason, g.v_slow, g.factor) == ("stopped", 0.0, 0.0)
    # a status that claims another sender than its key is not taken
    assert a.know.status["f1"].degraded == "stop"
    runner.on_tick(sample(tick(sc, 5)))
    forged = sample(bundle.pack([peer_msg(sc, "f1", 4), status_msg(sc, "f2", 4, "stop")]))
    runner.on_output(forged, "f1")
    runner.on_output(follower_out(sc, "f2", 4), "f2")
    assert a.know.status["f2"].degraded == "ok"
    assert runner.failed is None


def test_a_follower_switches_fig2_on_the_leaders_e_f_while_fresh() -> None:
    sc, a, runner, sent = make("f1")
    a.know.group = messages.GroupStateMsg("leader", 3, 3.0, 0.05, 0.7, 0.7, "limits", 0.7, 2)
    assert a._formation_error(3.5) == 0.05
    assert a._formation_error(3.0 + sc.faults.stale_after + 0.5) is None  # falls back to its pair

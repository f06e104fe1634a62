"""The recorder against a hostile process and a lying robot (issue 31 items 3-4, issue 30 item
5): no burst blinds it, forged events are never logged as real, a robot's counters are its
report within bounds, and its own line says how many messages the log holds.

The first part drives the recorder's Derive by hand (tests/test_hostile.py's Kept writer); the
last test attacks a real ``formation run --insecure`` from a foreign zenoh session.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import re
import subprocess
from pathlib import Path

import pytest
from formation.agents.faults import ProcessFault
from formation.protocol import bundle, keys, messages
from formation.world import recorder as rec_mod
from formation.world.mcaplog import read_log
from formation.world.recorder import Derive
from formation.world.scenario import load_scenario, with_overrides

from formation.metrics import rejected_counts, summarize
from tests.test_hostile import CLI, RUN, Kept, derive, poses, tick

multiprocess = pytest.mark.multiprocess


def status(rid: str, k: int, T: float = 1.0, **counters) -> bytes:
    return messages.AgentStatus(
        src=rid, k=k, t=k * T, mode="OTR", d=None, l=None, e_d=None, e_l=None, e_F=None, **counters
    ).encode()


def end_event(k: int, T: float = 1.0, complete: bool = True) -> bytes:
    detail = json.dumps({"k": k, "complete": complete})
    return messages.WorldEvent(t=k * T, kind="end", detail=detail).encode()


def kill(rid: str, t: float, kind: str = "kill") -> bytes:
    return messages.FaultEvent(t=t, kind=kind, src=rid, dst="world", detail="process").encode()


# ------------------------------------------------------------------ a burst (issue 31, 3)


def test_a_burst_on_the_clock_key_never_blinds_the_recorder() -> None:
    """75 garbage puts and 200 forged ticks on the clock key at t = 4 s: the per-key budget
    (8 / T + 64 a second: 72 at T = 1 s) was charged before decoding, and only an accepted
    tick advanced the recorder's time, so every real tick after the burst was rejected."""
    sc, w, d = derive()
    for k in range(5):
        d.on(keys.clock(RUN), tick(sc, k))
    for i in range(75):
        d.on(keys.clock(RUN), b"garbage %d" % i)
    for _ in range(200):
        d.on(keys.clock(RUN), messages.Tick(k=2**53, t=1e9, poses=poses(sc)).encode())
    for k in range(5, 40):
        d.on(keys.clock(RUN), tick(sc, k))
    assert d.k == 39 and len(w.on("/world/poses")) == 40
    assert d.invalid == 75 and d.rejected.as_dict() == {"tick": 200}
    # and on a robot's key: a burst of junk does not cost its real frames
    for _ in range(200):
        d.on(keys.output(RUN, "f1"), bundle.pack([tick(sc, 39)] * bundle.MAX_FRAMES))
    d.on(keys.output(RUN, "f1"), bundle.pack([status("f1", 39)]))
    assert len(w.on("/agents/f1/status")) == 1


def test_the_final_rejection_counts_are_the_summarys(tmp_path: Path) -> None:
    """The total record is written last, at the time of records before it: the summary takes
    it, not the first record of that time (issue 31: ``rate: 1`` against the recorder's 84)."""
    from formation.world.mcaplog import LogWriter

    sc = load_scenario("paper-triangle")
    path = tmp_path / "run.mcap"
    with LogWriter(str(path), {}) as writer:
        d = Derive(writer, sc, RUN)
        d.on(keys.clock(RUN), tick(sc, 0))
        for _ in range(30):
            d.on(keys.output(RUN, "f1"), bundle.pack([tick(sc, 0)]))
        d.close()
    assert d.rejected.as_dict() == {"kind": 30}
    assert rejected_counts(read_log(str(path))) == {"kind": 30}


# ------------------------------------------------------------ forged events (issue 31, 4)


def scheduled(kind: str = "kill") -> tuple:
    sc = load_scenario("paper-triangle")
    fault = ProcessFault(robot="f2", kind=kind, at=4.5, until=10.0)  # ticks 5 and 10
    sc = with_overrides(sc, faults=dataclasses.replace(sc.faults, processes=(fault,)))
    w = Kept()
    return sc, w, Derive(w, sc, RUN)


def test_only_the_scheduled_process_faults_are_logged_as_injected() -> None:
    sc, w, d = scheduled()
    for k in range(4):
        d.on(keys.clock(RUN), tick(sc, k))
    for _ in range(40):  # valid-looking kills that the scenario never scheduled
        d.on(keys.fault_event(RUN), kill("f2", 3.0))
        d.on(keys.fault_event(RUN), kill("f1", 5.0))
    d.on(keys.fault_event(RUN), kill("f2", 5.0))  # the world's, before its tick 5
    d.on(keys.fault_event(RUN), kill("f2", 5.0))  # the same again: taken once
    d.on(keys.fault_event(RUN), kill("f2", 10.0, "resume"))  # a kill is restarted, not resumed
    d.on(keys.fault_event(RUN), kill("f2", 10.0, "restart"))
    assert [(f["kind"], f["src"], f["t"]) for f in w.on("/faults/events")] == [
        ("kill", "f2", 5.0),
        ("restart", "f2", 10.0),
    ]
    forged = w.on(rec_mod.FORGED_CHANNEL)
    assert d.rejected.as_dict() == {"forged": 82} and len(forged) == rec_mod.REJECTS_PER_S
    assert {f["event"] for f in forged} == {"kill"}  # as they came, apart
    assert forged[0]["message"]["src"] == "f2" and forged[0]["message"]["t"] == 3.0
    assert rec_mod.process_schedule(sc) == {("kill", "f2", 5): 1, ("restart", "f2", 10): 1}


def test_a_forged_end_is_found_out_by_the_next_tick_and_only_the_worlds_is_logged() -> None:
    sc, w, d = derive()
    K = round(sc.duration / sc.control_period)
    for k in range(4):
        d.on(keys.clock(RUN), tick(sc, k))
    for _ in range(40):
        d.on(keys.world_event(RUN), end_event(3))  # of the newest tick: held
    d.on(keys.world_event(RUN), end_event(2))  # of a tick before the newest
    d.on(keys.world_event(RUN), messages.WorldEvent(t=3.0, kind="end", detail="{}").encode())
    d.on(keys.world_event(RUN), end_event(1))  # before the world's time: stale
    assert w.on("/world/events") == [] and d.rejected.as_dict() == {"forged": 2, "time": 1}
    for k in range(4, K + 1):
        d.on(keys.clock(RUN), tick(sc, k))
    assert d.rejected.as_dict() == {"forged": 42, "time": 1}
    d.on(keys.world_event(RUN), end_event(K))  # the world's
    d.on(keys.world_event(RUN), end_event(K, complete=False))  # a second one of the last tick
    d.close()
    ends = [e for e in w.on("/world/events") if e["kind"] == "end"]
    t_end = K * sc.control_period
    assert ends == [{"t": t_end, "kind": "end", "detail": {"k": K, "complete": True}}]
    assert d.rejected.as_dict()["forged"] == 43 and d.world_ended


def test_a_stopped_worlds_end_of_the_tick_it_did_not_send_is_logged() -> None:
    """A world stopped (a signal, the recorder lost) ends at the tick it did not send."""
    sc, w, d = derive()
    for k in range(6):
        d.on(keys.clock(RUN), tick(sc, k))
    d.on(keys.world_event(RUN), end_event(9, complete=False))  # not the next tick: forged
    d.on(keys.world_event(RUN), end_event(6, complete=False))
    d.close()
    assert [e["detail"]["k"] for e in w.on("/world/events")] == [6]
    assert d.rejected.as_dict() == {"forged": 1}


# ------------------------------------------------------ a robot's counters (issue 30, 5)


def test_a_status_far_ahead_is_rejected_not_taken_as_the_robots_newest() -> None:
    sc, w, d = derive()
    for k in range(5):
        d.on(keys.clock(RUN), tick(sc, k))
    d.on(keys.output(RUN, "f1"), bundle.pack([status("f1", 34)]))  # 30 ticks ahead
    for k in range(5, 40):
        d.on(keys.clock(RUN), tick(sc, k))
        d.on(keys.output(RUN, "f1"), bundle.pack([status("f1", k, received=k)]))
    assert len(w.on("/agents/f1/status")) == 35
    assert d.rejected.as_dict() == {"tick": 1}


def test_status_counters_are_bounded_and_never_go_down_within_an_incarnation() -> None:
    sc, w, d = scheduled()  # f2 killed at tick 5, restarted at tick 10
    out = keys.output
    for k in range(20):
        d.on(keys.clock(RUN), tick(sc, k))
        if k == 2:  # 1,125,899,906,842,624 messages received (issue 30)
            d.on(out(RUN, "f1"), bundle.pack([status("f1", k, received=2**50)]))
        elif k == 3:  # fewer than before, with no restart scheduled
            d.on(out(RUN, "f1"), bundle.pack([status("f1", k, received=0)]))
        else:
            d.on(out(RUN, "f1"), bundle.pack([status("f1", k, received=10 * k)]))
        if k < 5 or k >= 10:  # f2 counts from 0 again after its restart
            n = 10 * k if k < 5 else k - 10
            d.on(out(RUN, "f2"), bundle.pack([status("f2", k, received=n)]))
    assert d.rejected.as_dict() == {"counter": 2}
    f1 = [json.loads(m)["received"] for m in w.on("/agents/f1/status")]
    assert f1 == [10 * k for k in range(20) if k not in (2, 3)]
    assert len(w.on("/agents/f2/status")) == 15


def test_counters_may_start_again_after_the_world_found_the_robot_unresponsive() -> None:
    """A restart nobody scheduled (a container killed and started again, a robot rebooted):
    its new process's hello request, or the world's report that the robot was unresponsive,
    comes before the new process's statuses, which count from 0: a new incarnation, not a lie.
    Without either, the same drop is rejected."""
    out = keys.output

    def world_event(t: float, kind: str, **detail) -> bytes:
        return messages.WorldEvent(t=t, kind=kind, detail=json.dumps(detail)).encode()

    hello = messages.Hello(src="f1").encode()  # the new process's handshake request
    for told in ("event", "hello", None):
        sc, w, d = derive()
        for k in range(12):
            d.on(keys.clock(RUN), tick(sc, k))
            if k == 6 and told == "event":
                d.on(keys.world_event(RUN), world_event(6.0, "unresponsive", robot="f1", k=5))
            if k == 7 and told == "hello":
                d.on(keys.hello(RUN, "f1"), hello)
            if k < 5 or k >= 8:  # f1 down for ticks 5-7, then a new process from 0
                n = 10 * k if k < 5 else k - 8
                d.on(out(RUN, "f1"), bundle.pack([status("f1", k, received=n)]))
        got = [json.loads(m)["received"] for m in w.on("/agents/f1/status")]
        if told:
            assert d.rejected.as_dict() == {} and got == [0, 10, 20, 30, 40, 0, 1, 2, 3]
        else:
            assert d.rejected.as_dict() == {"counter": 4} and got == [0, 10, 20, 30, 40]


# ------------------------------------------------------------------------ a real run


def _recorder_line(text: str) -> tuple[int, dict]:
    m = re.search(r"recorder: (\d+) messages recorded to \S+ \((\d+) received\)", text)
    assert m, text[-2000:]
    r = re.search(r"recorder: rejected (\{.*\})", text)
    return int(m.group(1)), ast.literal_eval(r.group(1)) if r else {}


@multiprocess
def test_a_real_run_under_a_burst_forged_events_and_a_lying_status(tmp_path: Path) -> None:
    """``formation run --insecure``, a foreign session at t >= 4 s: 75 garbage puts on the
    clock key, 40 kills on the fault-event key, 40 end events and a status of f1 30 ticks
    ahead with 2**50 messages received. The run goes to its end, the log holds every tick and
    every robot's status of each, no fault and one end (the world's), and the recorder's
    counts are the log's and the summary's."""
    from formation.protocol.session import open_session
    from mcap.reader import make_reader

    from tests.test_multiprocess import _outputs, _run_of, _wait_progress

    out = tmp_path / "run"
    duration = 30
    p = subprocess.Popen(
        [*CLI, "run", "paper-triangle", "--seed", "7", "--duration", str(duration)]
        + ["--out", str(out), "--realtime", "5", "--quiet", "--insecure"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
    )
    try:
        settings, run = _run_of(p)
        with open_session(settings) as s:
            k = int(_wait_progress(s, run, 4.0))
            for i in range(75):
                s.put(keys.clock(run), b"garbage %d" % i)
            for _ in range(40):
                s.put(keys.fault_event(run), kill("f2", float(k + 1)))
                s.put(keys.world_event(run), end_event(k + 2))  # found out by a later tick
            lie = status("f1", k + 30, received=2**50)
            s.put(keys.output(run, "f1"), bundle.pack([lie]))
        stdout, stderr = _outputs(p, 120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stderr[-3000:]
    mcap = out / "run.mcap"
    log = read_log(str(mcap))
    in_log = sum(map(len, log.channels.values()))
    ticks = len(log.channels["/world/poses"])
    assert ticks == duration + 1  # T = 1 s: ticks 0..30, none lost after the burst
    for rid in ("leader", "f1", "f2"):
        assert len(log.channels[f"/agents/{rid}/status"]) == ticks, rid
    s = summarize(log)
    assert s.faults == 0 and "/faults/events" not in log.channels
    ends = [m for _, m in log.channels["/world/events"] if m["kind"] == "end"]
    assert len(ends) == 1 and ends[0]["detail"]["k"] == duration
    assert ends[0]["detail"]["complete"]
    assert s.rejected["forged"] == 80 and len(log.channels[rec_mod.FORGED_CHANNEL]) <= 80
    assert "rate" not in s.rejected
    assert [len(v) for v in s.incarnations.values()] == [1, 1, 1]  # no restart
    assert s.messages["received"] < 2**20
    recorded, rejected = _recorder_line((out / "logs" / "recorder.log").read_text())
    with open(mcap, "rb") as f:
        statistics = make_reader(f).get_summary().statistics
    assert recorded == statistics.message_count == in_log
    assert rejected == s.rejected  # the summary's counts are the recorder's final totals
    print(f"recorded {recorded}, rejected {rejected}")

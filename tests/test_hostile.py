"""Hostile input on the wire and in the log (issue 17, items 1-3): nothing believed, nothing
killed, everything counted as rejected, the log's size bounded, the summary never failing.

The first part drives the consumers' receive paths by hand (the recorder's Derive with a
writer that keeps what it is given, the agent's Runner, the world's command box): every rule of
protocol.wire, no processes. The second part attacks real runs over real zenoh: a foreign
client on the router of a default ``formation run``, and a client holding robot f1's own valid
credentials on the router of a secured deployment (``formation deploy``), with world, recorder
and agents as processes. Both compare the attacked run's ground truth with a clean run of the
same scenario and seed: a lockstep run is deterministic, so any message believed would show.
"""

from __future__ import annotations

import json
import math
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from formation.agents import agent as agent_mod
from formation.agents.agent import Agent, AgentConfig, Runner
from formation.protocol import bundle, keys, messages
from formation.world import recorder as rec_mod
from formation.world.mcaplog import LogWriter, read_log
from formation.world.recorder import Derive
from formation.world.scenario import load_scenario

from formation import deploy
from formation.metrics import summarize

RUN = "hostile"
CLI = [sys.executable, "-m", "formation.cli"]
BIG = 2**53


# --------------------------------------------------------------------------------- helpers


class Kept:
    """A LogWriter stand-in that keeps (channel, t, payload) of every write."""

    def __init__(self) -> None:
        self.items: list[tuple[str, float, object]] = []

    def write(self, channel: str, t: float, obj) -> None:
        self.items.append((channel, t, obj))

    def scene(self, t, *args, **kw) -> None:
        self.items.append(("/scene", t, None))

    def log(self, t, level, message, name) -> None:
        self.items.append(("/log", t, message))

    def on(self, channel: str) -> list:
        return [obj for c, _, obj in self.items if c == channel]

    def channels(self) -> set[str]:
        return {c for c, _, _ in self.items}


def poses(sc, x_leader: float = 0.0) -> dict[str, messages.PoseRecord]:
    out = {
        r.id: messages.PoseRecord(r.start.x, r.start.y, r.start.yaw, 0.0, 0.0) for r in sc.robots
    }
    if x_leader:
        out[sc.leader] = messages.PoseRecord(x_leader, 0.0, 0.0, 0.0, 0.0)
    return out


def tick(sc, k: int, x_leader: float = 0.0) -> bytes:
    return messages.Tick(k=k, t=k * sc.control_period, poses=poses(sc, x_leader)).encode()


def forged_frames(sc, k: int) -> list[bytes]:
    """What f1 put on its own key in issue 17, item 1: frames of other roles and senders."""
    t = k * sc.control_period
    return [
        messages.Tick(k=k + 1, t=t + sc.control_period, poses=poses(sc, 555.0)).encode(),
        messages.FormationSpecMsg(
            t=t, leader=sc.leader, followers={"f1": (9.0, 2.0), "f2": (-9.0, 2.0)}
        ).encode(),
        messages.AgentStatus(
            src=sc.leader, k=k, t=t, mode="STOP", d=None, l=None, e_d=None, e_l=None, e_F=None
        ).encode(),
        messages.WorldEvent(t=t, kind="end", detail="{}").encode(),
        messages.WorldEvent(t=t, kind="contact", detail='{"a": "f1", "b": "f2"}').encode(),
        messages.LeaderStateMsg(
            src=sc.leader, k=k, t=t, x=555.0, y=0.0, yaw=0.0, v=1.0, omega=0.0, curvature=0.0
        ).encode(),
        messages.FaultEvent(t=t, kind="drop", src="leader", dst="f2").encode(),
        messages.GroundTruth(k=k, t=t, robots=poses(sc, 555.0)).encode(),
    ]


def own_frames(sc, rid: str, k: int) -> list[bytes]:
    t = k * sc.control_period
    s = sc.robot(rid).start
    return [
        messages.PeerState(src=rid, k=k, t=t, x=s.x, y=s.y, yaw=s.yaw, v=0.1, omega=0.0).encode(),
        messages.Command(src=rid, k=k, t=t, v=0.1, omega=0.0).encode(),
    ]


def nan_frame(kind: str, rid: str) -> bytes:
    """A sealed frame (valid CRC) whose numbers are NaN, or of a wrong type."""
    if kind == "cmd":
        body = f'{{"v":1,"kind":"cmd","src":"{rid}","k":1,"t":0.1,"speed":NaN,"omega":0.0}}'
    else:
        body = (
            f'{{"v":1,"kind":"peer","src":"{rid}","k":1,"t":0.1,"x":"far","y":0.0,"yaw":0.0,'
            '"speed":0.0,"omega":0.0}'
        )
    return messages.seal(body.encode())


def derive():
    sc = load_scenario("paper-triangle")
    w = Kept()
    return sc, w, Derive(w, sc, RUN)


def deep(n: int) -> bytes:
    return b"[" * n + b"]" * n


# ----------------------------------------------------------------- the recorder's rules


def test_the_recorder_believes_nothing_a_robots_key_may_not_carry() -> None:
    sc, w, d = derive()
    d.on(keys.clock(RUN), tick(sc, 0))
    before = {c: len(w.on(c)) for c in w.channels()}
    d.on(keys.output(RUN, "f1"), bundle.pack(forged_frames(sc, 0)))
    # nothing on a real channel: no poses, spec, status, contact, fault, event
    for channel in (
        "/world/poses",
        "/formation/spec",
        "/formation/error",
        "/agents/leader/status",
        "/world/contacts",
        "/world/events",
        "/faults/events",
        "/wire/leader/state",
    ):
        assert len(w.on(channel)) == before.get(channel, 0), channel
    assert not any(c.startswith("/wire/robot/f1") for c in w.channels())
    assert d.rejected.as_dict() == {"kind": 6, "sender": 2}
    assert not d.world_ended and d.k == 0
    records = w.on(rec_mod.REJECTED)
    assert len(records) == 8 and {r["reason"] for r in records} == {"kind", "sender"}
    assert records[-1]["rejected"] == {"kind": 6, "sender": 2}
    # the robot's own frames on its own key are logged
    d.on(keys.output(RUN, "f1"), bundle.pack(own_frames(sc, "f1", 0)))
    assert len(w.on("/wire/robot/f1/cmd")) == 1 and len(w.on("/wire/robot/f1/state")) == 1


def test_a_forged_tick_far_ahead_is_rejected_and_real_ticks_go_on() -> None:
    sc, w, d = derive()
    for k in range(3):
        d.on(keys.clock(RUN), tick(sc, k))
    forged = messages.Tick(k=BIG, t=1e9, poses=poses(sc)).encode()
    far = tick(sc, 1500)  # within the run, far from the sequence
    d.on(keys.clock(RUN), forged)
    d.on(keys.clock(RUN), far)
    d.on(keys.clock(RUN), tick(sc, 1))  # an old tick again
    d.on(keys.clock(RUN), tick(sc, 3))
    assert d.k == 3 and len(w.on("/world/poses")) == 4
    assert d.rejected.as_dict() == {"tick": 2, "repeat": 1}
    # a tick from a robot's key or of unknown robots is never a tick
    d.on(keys.output(RUN, "f1"), bundle.pack([tick(sc, 4)]))
    ghost = messages.Tick(k=4, t=0.4, poses={"ghost": poses(sc)["f1"]}).encode()
    d.on(keys.clock(RUN), ghost)
    assert d.k == 3 and d.rejected.by_reason["kind"] == 1 and d.rejected.by_reason["key"] == 1


def test_only_the_worlds_process_faults_count_from_the_fault_key() -> None:
    sc, w, d = derive()
    d.on(keys.clock(RUN), tick(sc, 0))
    for _ in range(10):  # issue 17: f1's fault events on the fault key
        d.on(
            keys.fault_event(RUN),
            messages.FaultEvent(t=0.0, kind="drop", src="f1", dst="f2").encode(),
        )
    d.on(
        keys.fault_event(RUN),
        messages.FaultEvent(t=0.0, kind="kill", src="f1", dst="world").encode(),
    )
    # a robot's own link faults come in its output, with dst = itself: a report, logged apart
    # and never an injected fault (the run's own fault model says what was: world.faultlog)
    fault = messages.FaultEvent(t=0.0, kind="drop", src="leader", dst="f1").encode()
    d.on(keys.output(RUN, "f1"), bundle.pack([fault]))
    # the kill is the world's kind on its key, but the scenario schedules none (issue 31):
    # forged, logged apart (tests/test_hostile_recorder.py has the scheduled ones)
    assert w.on("/faults/events") == []
    assert [f["event"] for f in w.on(rec_mod.FORGED_CHANNEL)] == ["kill"]
    assert [f["kind"] for f in w.on("/faults/reports")] == ["drop"]
    assert d.rejected.as_dict() == {"sender": 10, "forged": 1}


def test_repeats_and_stale_stamps_from_a_robots_own_key_are_not_logged_twice() -> None:
    sc, w, d = derive()
    d.on(keys.clock(RUN), tick(sc, 0))
    for _ in range(50):
        d.on(keys.output(RUN, "f1"), bundle.pack(own_frames(sc, "f1", 0)))
    ahead = own_frames(sc, "f1", rec_mod.WINDOW + 5)
    d.on(keys.output(RUN, "f1"), bundle.pack(ahead))
    assert len(w.on("/wire/robot/f1/cmd")) == 1
    assert d.rejected.as_dict() == {"repeat": 98, "tick": 2}


def test_hello_payloads_are_validated_and_capped() -> None:
    sc, w, d = derive()
    key = keys.hello(RUN, "f1")
    d.on(key, b"x" * 50_000_000)  # issue 17: 3 puts of 50 MB grew the log to 150 MB
    d.on(key, deep(100_000))
    d.on(key, b"\xff\xfe not json")
    d.on(key, messages.Hello(src="f2").encode())  # another process's hello
    for _ in range(100):
        d.on(key, messages.Hello(src="f1").encode())
    assert len(w.on("/wire/hello/f1")) == rec_mod.HELLOS_LOGGED
    assert all(json.loads(p)["src"] == "f1" for p in w.on("/wire/hello/f1"))
    assert d.rejected.as_dict() == {"size": 2, "sender": 1}  # 50 MB; 200 KB of brackets
    assert len(w.on("/wire/invalid")) == 1
    total = sum(len(p) if isinstance(p, bytes) else len(json.dumps(p)) for _, _, p in w.items)
    assert total < 20_000


def test_keys_outside_the_run_or_its_robots_are_rejected() -> None:
    sc, w, d = derive()
    d.on(f"formation/{RUN}/robot/ghost/out", bundle.pack(own_frames(sc, "f1", 0)))
    d.on(f"formation/{RUN}/something/else", messages.Hello(src="f1").encode())
    d.on("formation/other-run/clock", tick(sc, 0))
    assert d.rejected.as_dict() == {"key": 3}
    assert w.channels() <= {"/formation/spec", rec_mod.REJECTED}


def test_the_record_of_rejections_is_rate_limited_and_capped() -> None:
    sc, w, d = derive()
    junk = bundle.pack([tick(sc, 0)] * bundle.MAX_FRAMES)
    for _ in range(2000):  # at t = 0: one simulated second's budget
        d.on(keys.output(RUN, "f1"), junk)
    assert len(w.on(rec_mod.REJECTED)) == rec_mod.REJECTS_PER_S
    # every frame is checked, none charged to a budget first (issue 31: a burst used up the
    # budget of the clock key): the frames of other kinds are all counted as such
    assert d.rejected.as_dict() == {"kind": 2000 * bundle.MAX_FRAMES}
    for k in range(1, 400):  # simulated time goes on: still at most REJECTS_MAX records
        d.on(keys.clock(RUN), tick(sc, k))
        for _ in range(30):
            d.on(keys.output(RUN, "f1"), junk)
    assert len(w.on(rec_mod.REJECTED)) <= rec_mod.REJECTS_MAX
    assert max(len(json.dumps(r)) for r in w.on(rec_mod.REJECTED)) < 512
    sc, w, d = derive()
    bad = bundle.pack([nan_frame("cmd", "f1")] * bundle.MAX_FRAMES)
    for _ in range(50):  # frames that do not decode: recorded as capped as rejections
        d.on(keys.output(RUN, "f1"), bad)
    assert d.invalid == 50 * bundle.MAX_FRAMES
    assert len(w.on("/wire/invalid")) == rec_mod.REJECTS_PER_S


# ------------------------------------------------------------------- the agent's rules


def make_agent(robot: str = "f1"):
    sc = load_scenario("paper-triangle")
    a = Agent(AgentConfig(scenario=sc, robot=robot, run_id=RUN))
    sent: list = []

    class Pub:
        def put(self, payload: bytes) -> None:
            sent.append(payload)

    runner = Runner(a, lambda t, ego: agent_mod.outputs(a, {"out": Pub()}, t, ego))
    return sc, a, runner, sent


class Smp:
    def __init__(self, raw: bytes) -> None:
        self.payload = self
        self.raw = raw
        self.key_expr = "k"

    def to_bytes(self) -> bytes:
        return self.raw


def answered(sent: list) -> list[int]:
    return [
        messages.Command.decode(f).k
        for p in sent
        for f in bundle.unpack(p)
        if bundle.kind_of(f) == "cmd"
    ]


def test_a_forged_tick_at_2_53_does_not_make_an_agent_ignore_real_ticks() -> None:
    sc, a, runner, sent = make_agent("leader")
    a.listen = ()  # its followers silent and not waited for: it answers each tick at once
    runner.on_tick(Smp(tick(sc, 0)))
    runner.on_tick(Smp(messages.Tick(k=BIG, t=1e9, poses=poses(sc)).encode()))
    runner.on_tick(Smp(tick(sc, 700)))  # inside the run, out of the sequence
    for k in range(1, 5):
        runner.on_tick(Smp(tick(sc, k)))
    assert answered(sent) == [0, 1, 2, 3, 4]
    assert a.counters.rejected == 2


def test_an_agent_resyncs_after_a_silence_and_takes_no_orders_from_peers() -> None:
    sc, a, runner, sent = make_agent("leader")
    a.listen = ()  # answers each tick at once
    a.ticks.resync = 0.05  # [s wall] (2 s in a run)
    runner.on_tick(Smp(tick(sc, 0)))
    runner.on_tick(Smp(tick(sc, 40)))  # a real jump (it was frozen, or its link closed)
    assert answered(sent) == [0]
    time.sleep(0.06)  # the silence itself is what is tested: no condition to wait on
    runner.run_expired(2.0)
    assert answered(sent) == [0, 40]
    sc, a, runner, sent = make_agent("f1")
    runner.on_tick(Smp(tick(sc, 0)))
    runner.on_output(Smp(bundle.pack(forged_frames(sc, 0))), "leader")
    # from the leader's key only its leader state and spec are taken; the tick, the event,
    # the truth and a status claiming another robot are rejected
    assert a.counters.rejected == 4
    runner.on_output(Smp(bundle.pack(forged_frames(sc, 0))), "f2")
    assert a.counters.rejected == 4 + 6  # also the spec; statuses and faults are not read
    assert not any(src == "f2" and kind != "peer" for src, kind, _ in a.pending)


# ------------------------------------------------------------ the summary on hostile logs


def test_the_summary_never_fails_on_hostile_content(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    path = tmp_path / "hostile.mcap"
    sc = load_scenario("paper-triangle")
    T = sc.control_period
    with LogWriter(str(path), {"control_period": str(T)}) as w:
        d = Derive(w, sc, RUN)
        for k in range(20):
            d.on(keys.clock(RUN), tick(sc, k))
        w.write("/world/poses", 2.0, b'{"t":2.0,"robots":{"f1":{"x":NaN,"y":0,"yaw":0}}}')
        w.write("/world/poses", 2.1, {"t": 2.1, "robots": {"f1": {"x": "far", "y": 0, "yaw": 0}}})
        w.write("/world/poses", 2.2, {"t": 2.2, "robots": ["not", "a", "map"]})
        w.write("/world/poses", 2.3, [1, 2, 3])
        w.write("/formation/spec", 2.3, {"t": 2.3, "leader": 5, "followers": {"f1": {"d_q": 1}}})
        w.write("/formation/error", 2.3, {"t": 2.3, "e_F": "big"})
        w.write("/agents/f1/status", 2.3, {"t": 2.3, "mode": {"x": 1}, "sent": "many"})
        w.write("/faults/events", 2.3, {"t": 2.3, "kind": "drop", "detail": {"end": "never"}})
        w.write("/world/contacts", 2.3, {"t": "then", "kind": "robot-robot"})
        w.write("/wire/hello/f1", 2.3, deep(200_000))
        w.write("/wire/hello/f2", 2.3, b"\xff not json")
        d.close()
    log = read_log(str(path))
    s = summarize(log)  # no exception: the wrong shapes are counted, not used
    assert s.messages_invalid == 10  # all but the fault, whose odd detail is an instant
    assert s.faults == 1 and s.ticks_missing == 0
    assert s.t_end == pytest.approx(19 * T) and math.isfinite(s.final_e_F)
    assert json.loads(s.to_json())["messages_invalid"] == 10
    # the standard reader reads the same file
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == log.messages_read


# ------------------------------------------------------------------ attacks on real runs

multiprocess = pytest.mark.multiprocess


def wire_poses(path: Path) -> list:
    return [(t, m["robots"]) for t, m in read_log(str(path)).channels["/world/poses"]]


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory) -> Path:
    """The reference: paper-triangle, seed 7, nothing attacking it."""
    out = tmp_path_factory.mktemp("clean")
    r = subprocess.run(
        [*CLI, "run", "paper-triangle", "--seed", "7", "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return out


def attack(
    session, run: str, robot: str, stop: threading.Event, log: dict, kill: bool = False
) -> None:
    """Put every hostile message of issue 17 items 1-3 that the rules must catch, until
    ``stop``: frames of other roles and senders on ``robot``'s key, ticks far ahead, world
    "end" events, fault events of robots on the fault key, NaN and wrong types, 50 MB and
    deeply nested hellos; with ``kill`` also the world's "kill f2" on the fault key (which
    only the launcher's own schedule must carry out: formation/run.py, not tested here on a
    default run)."""
    sc = load_scenario("paper-triangle")
    forged = forged_frames(sc, 0)
    bad = [nan_frame("cmd", robot), nan_frame("peer", robot)]
    far = messages.Tick(k=BIG, t=1e9, poses=poses(sc)).encode()
    end = messages.WorldEvent(t=1.0, kind="end", detail="{}").encode()
    faults = [messages.FaultEvent(t=1.0, kind="drop", src="leader", dst="f2").encode()]
    if kill:
        faults.append(messages.FaultEvent(t=1.0, kind="kill", src="f2", dst="world").encode())
    huge = b"x" * 50_000_000
    n = 0
    while not stop.is_set():
        session.put(keys.output(run, robot), bundle.pack(forged))
        session.put(keys.output(run, robot), bundle.pack(bad))
        session.put(keys.clock(run), far)
        session.put(keys.world_event(run), end)
        for fault in faults:
            session.put(keys.fault_event(run), fault)
        session.put(keys.hello(run, robot), deep(50_000))
        if n < 3:
            session.put(keys.hello(run, robot), huge)
        n += 1
        stop.wait(0.02)
    log["rounds"] = n


def check_attacked(out: Path, mcap: Path, clean: Path, rounds: int) -> dict:
    """What must hold of an attacked run: the ground truth of the clean run (nothing believed,
    nothing ended early), a log of about the clean one's size, and the rejections counted."""
    assert rounds > 20
    assert wire_poses(mcap) == wire_poses(clean / "run.mcap")
    size, clean_size = mcap.stat().st_size, (clean / "run.mcap").stat().st_size
    assert size < clean_size + 2_000_000, (size, clean_size)
    log = read_log(str(mcap))
    assert not log.truncated and log.messages_invalid == 0
    s = summarize(log)
    for rid in ("leader", "f1", "f2"):  # every robot answered every tick to the end
        assert len(log.channels[f"/agents/{rid}/status"]) == len(log.channels["/world/poses"])
    assert s.rejected.get("kind", 0) > 0 and s.rejected.get("sender", 0) > 0
    assert s.rejected.get("size", 0) > 0 or rounds == 0
    return s.rejected


@multiprocess
def test_a_foreign_client_on_an_insecure_run_believed_by_nobody(
    clean_run: Path, tmp_path: Path
) -> None:
    """``--insecure`` keeps the open router of old, with a warning: a foreign client joins, and
    the consumers' own rules still believe none of what it sends."""
    from formation.protocol.session import open_session

    from tests.test_multiprocess import _outputs, _run_of

    out = tmp_path / "attacked"
    p = subprocess.Popen(
        [
            *CLI,
            "run",
            "paper-triangle",
            "--seed",
            "7",
            "--out",
            str(out),
            "--realtime",
            "25",
            "--quiet",
            "--insecure",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
    )
    stop, info, before = threading.Event(), {}, []
    try:
        settings, run = _run_of(p, lines=before)
        with open_session(settings) as s:
            thread = threading.Thread(target=attack, args=(s, run, "f1", stop, info))
            thread.start()
            stdout, stderr = _outputs(p, 120)
            stop.set()
            thread.join(10)
    finally:
        stop.set()
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stderr
    warnings = [line for line in before + stderr.splitlines() if "--insecure" in line]
    assert len(warnings) == 1 and "open" in warnings[0], stderr
    assert not (out / deploy.LOCAL_DIR).exists()  # no credentials written
    rejected = check_attacked(out, out / "run.mcap", clean_run, info["rounds"])
    assert rejected.get("tick", 0) > 0  # the forged ticks reached the recorder
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages"]["rejected"] > 0  # and the agents, which counted them
    print(
        f"foreign client: {info['rounds']} rounds, rejected {rejected}, "
        f"agents rejected {summary['messages']['rejected']}"
    )


def _private_files(directory: Path) -> dict[str, int]:
    """The permission bits of ``directory`` ("."), and of every file in it, by name."""
    modes = {".": stat.S_IMODE(directory.stat().st_mode)}
    modes.update({f.name: stat.S_IMODE(f.stat().st_mode) for f in directory.iterdir()})
    return modes


@multiprocess
def test_a_default_run_lets_no_foreign_process_join(clean_run: Path, tmp_path: Path) -> None:
    """A default ``formation run`` is secured: a foreign process (a real zenoh session in a
    process of its own) with no credentials, with a guessed password for f1, or with f1's
    credentials of another run cannot open a client session; as a peer it opens but gets no
    link, hears nothing and reaches nobody. The run is the clean run, tick for tick, nothing
    was even rejected (nothing came), and it exits 0. Its credentials are 0600 files in a 0700
    folder while it runs, in no process's command line, gone after it; the log and the summary
    stay readable and hold no password."""
    from tests.test_multiprocess import _children, _outputs, _run_of

    out = tmp_path / "default"
    other = deploy.local_run("other-run", ["leader", "f1", "f2"], "leader", tmp_path / "other")
    other_f1 = json.loads(other.clients["f1"].read_text())["transport/auth/usrpwd"]["password"]
    p = subprocess.Popen(
        [*CLI, "run", "paper-triangle", "--seed", "7", "--out", str(out), "--realtime", "25"]
        + ["--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
    )
    before: list[str] = []
    try:
        settings, run = _run_of(p, lines=before)
        (endpoint,) = settings.connect
        secrets_dir = out / deploy.LOCAL_DIR
        modes = _private_files(secrets_dir)
        users = dict(
            line.split(":", 1)
            for line in (secrets_dir / deploy.CREDENTIALS_FILE).read_text().splitlines()
        )
        passwords, own_f1 = list(users.values()), users["f1"]
        attempts = [
            {"name": "none", "mode": "client", "user": None, "password": None},
            {"name": "guessed", "mode": "client", "user": "f1", "password": "f1"},
            {"name": "other run", "mode": "client", "user": "f1", "password": other_f1},
            {"name": "peer", "mode": "peer", "user": None, "password": None},
            # the control: f1's own credentials of this run open a session on this endpoint
            {"name": "own", "mode": "client", "user": "f1", "password": own_f1, "quiet": True},
        ]
        foreign = subprocess.run(
            [sys.executable, "-m", "tests.foreign_client", endpoint, run, "f1", "4"]
            + [json.dumps(attempts)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        cmdlines = [cmd for _, cmd in _children(p.pid)]  # the run goes on (8 s at 25x)
        stdout, stderr = _outputs(p, 120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert foreign.returncode == 0, foreign.stderr
    seen = json.loads(foreign.stdout)
    for name in ("none", "guessed", "other run"):
        assert seen[name]["opened"] is False, seen
    assert seen["peer"]["opened"] and not seen["peer"]["linked"], seen
    assert seen["peer"]["heard"] == 0 and seen["peer"]["rounds"] > 20, seen
    assert seen["own"]["opened"] and seen["own"]["linked"], seen
    assert p.returncode == 0, stderr
    assert not [line for line in before + stderr.splitlines() if "WARNING" in line], stderr
    # the files with a secret: the folder 0700, each file 0600 (the world's, the credentials,
    # one per client); no password on any child's command line
    assert modes.pop(".") == 0o700 and set(modes.values()) == {0o600}, modes
    assert {deploy.CREDENTIALS_FILE, deploy.ROUTER_FILE, "launcher.json", "f1.json"} <= set(modes)
    assert len(passwords) == 6 and all(len(pw) >= 32 for pw in passwords)
    assert len(cmdlines) == 5 and all("--auth" in c for c in cmdlines), cmdlines
    assert not any(pw in c for pw in passwords for c in cmdlines)
    assert not (out / deploy.LOCAL_DIR).exists()  # dead with the run
    # untouched: the clean run's ground truth, every robot to the end, nothing even rejected
    mcap = out / "run.mcap"
    assert wire_poses(mcap) == wire_poses(clean_run / "run.mcap")
    log = read_log(str(mcap))
    for rid in ("leader", "f1", "f2"):
        assert len(log.channels[f"/agents/{rid}/status"]) == len(log.channels["/world/poses"])
    assert summarize(log).rejected == {}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages"]["rejected"] == 0 and summary["failure"] is None
    # what a later reader needs stays readable by others; no secret in it
    for f in (mcap, out / "summary.json", *(out / "logs").iterdir()):
        assert stat.S_IMODE(f.stat().st_mode) & 0o044 == 0o044, f
        data = f.read_bytes()
        assert not any(pw.encode() in data for pw in passwords), f
    meta = json.dumps(log.metadata)
    assert "--auth" in meta and not any(pw in meta for pw in passwords)
    print(f"default run, foreign attempts: {seen}")


@multiprocess
def test_a_robots_own_credentials_on_a_secured_deployment_believed_by_nobody(
    clean_run: Path, tmp_path: Path
) -> None:
    import zenoh

    from formation import deploy
    from tests.test_router import free_port, open_when_up, router_process

    run = "sec-hostile"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    dep = deploy.generate(
        run,
        ("leader", "f1", "f2"),
        "leader",
        tmp_path / "dep",
        connect=[endpoint],
        listen=[endpoint],
    )
    mcap = tmp_path / "run.mcap"
    common = ["paper-triangle", "--seed", "7", "--run-id", run]

    def start(name: str, *args: str) -> subprocess.Popen:
        fh = open(tmp_path / f"{name}.log", "wb")
        try:
            return subprocess.Popen(
                [*CLI, *args, "--config", str(dep.clients[name])],
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
        finally:
            fh.close()

    stop, info = threading.Event(), {}
    procs: dict[str, subprocess.Popen] = {}
    with router_process("--config", str(dep.router)):
        try:
            procs["world"] = start("world", "world", *common, "--realtime", "25")
            procs["recorder"] = start("recorder", "recorder", *common, "--out", str(mcap))
            for rid in ("leader", "f1", "f2"):
                procs[rid] = start(rid, "agent", *common, "--robot", rid)
            with open_when_up(zenoh.Config.from_file(str(dep.clients["f1"]))) as s:
                thread = threading.Thread(target=attack, args=(s, run, "f1", stop, info, True))
                thread.start()
                codes = {name: p.wait(timeout=120) for name, p in procs.items()}
                stop.set()
                thread.join(10)
        finally:
            stop.set()
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in procs.values():
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    logs = {n: (tmp_path / f"{n}.log").read_text() for n in procs}
    assert codes == dict.fromkeys(procs, 0), logs
    rejected = check_attacked(tmp_path, mcap, clean_run, info["rounds"])
    # f1 may not put on the clock, the world's events or the fault key (ACL): those never came
    assert rejected.get("tick", 0) == 0
    print(f"robot f1's credentials: {info['rounds']} rounds, rejected {rejected}")


# ------------------------------------ a lying robot's fake faults (issue 17, the faults part)
#
# A robot may send FaultEvents about its own incoming links (dst = itself) in its output: they
# are what it says, logged on /faults/reports, and the injected faults come from the run's own
# fault model only (world.faultlog replays every receiver's model on what it takes).

LOSSY = ("--seed", "7", "--duration", "30", "--loss", "0.1")
ROOT = Path(__file__).resolve().parents[1]


def lockstep_run(tmp: Path, run: str, liar: str | None = None) -> Path:
    """paper-triangle with loss as processes on loopback (world, recorder, three agents),
    lockstep; robot ``liar`` runs tests.lying_agent (the real agent adding fake faults)."""
    from tests.test_router import free_port

    port = free_port()
    common = ["paper-triangle", "--run-id", run, *LOSSY]
    listen = ["--mode", "peer", "--listen", f"tcp/127.0.0.1:{port}"]
    connect = ["--mode", "peer", "--connect", f"tcp/127.0.0.1:{port}"]
    mcap = tmp / "run.mcap"
    cmds = {
        "world": [*CLI, "world", *common, *listen],
        "recorder": [*CLI, "recorder", *common, "--out", str(mcap), *connect],
    }
    for rid in ("leader", "f1", "f2"):
        exe = [sys.executable, "-m", "tests.lying_agent"] if rid == liar else CLI
        cmds[rid] = [*exe, "agent", *common, "--robot", rid, *connect]
    procs = {}
    try:
        for name, cmd in cmds.items():
            with open(tmp / f"{name}.log", "wb") as fh:
                procs[name] = subprocess.Popen(
                    cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT
                )
        codes = {name: p.wait(timeout=120) for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    logs = {n: (tmp / f"{n}.log").read_text(errors="replace")[-2000:] for n in procs}
    assert codes == dict.fromkeys(procs, 0), logs
    return mcap


def fault_record(log, channel: str) -> list[tuple]:
    return sorted(
        (m["t"], m["kind"], m["src"], m["dst"], str(m["detail"]))
        for _, m in log.channels.get(channel, ())
    )


@multiprocess
def test_a_lying_robots_fake_faults_are_reports_never_injected_faults(tmp_path: Path) -> None:
    from formation.metrics import format_tables
    from formation.review import load_run
    from tests.lying_agent import LIES_PER_TICK

    (tmp_path / "clean").mkdir()
    (tmp_path / "lying").mkdir()
    clean_mcap = lockstep_run(tmp_path / "clean", "faults-clean")
    lying_mcap = lockstep_run(tmp_path / "lying", "faults-lying", liar="f1")
    clean, lying = read_log(str(clean_mcap)), read_log(str(lying_mcap))
    assert wire_poses(lying_mcap) == wire_poses(clean_mcap)  # the lies changed nothing real
    sc, sl = summarize(clean), summarize(lying)
    # the injected faults: the very same, drawn by the run's own fault model
    assert sc.faults > 10 and set(sc.faults_by_kind) == {"drop"}
    assert fault_record(lying, "/faults/events") == fault_record(clean, "/faults/events")
    assert (sl.faults, sl.faults_by_kind) == (sc.faults, sc.faults_by_kind)
    assert sl.outages == [] and "kill" not in sl.faults_by_kind
    # honest robots report exactly what the model drew; the liar's reports are shown apart
    assert fault_record(clean, "/faults/reports") == fault_record(clean, "/faults/events")
    ticks = len(clean.channels["/world/poses"])
    assert sl.fault_reports == sc.fault_reports + LIES_PER_TICK * ticks
    assert {"partition", "corrupt", "kill"} <= set(sl.fault_reports_by_kind)
    table = format_tables([sl])
    assert f"faults injected {sc.faults}" in " ".join(table.split())
    assert f"faults reported by robots {sl.fault_reports}" in " ".join(table.split())
    # the review draws the injected faults only
    rc, rl = load_run(str(clean_mcap)), load_run(str(lying_mcap))
    assert rl.drops == rc.drops and rl.faults == rc.faults and len(rc.drops) == sc.faults
    print(
        f"injected {sl.faults} (clean {sc.faults}); reported {sl.fault_reports} "
        f"(clean {sc.fault_reports})"
    )

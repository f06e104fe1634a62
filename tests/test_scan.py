"""The range scanner (issue 23, the sensor): its ranges on real pymunk, its seeded noise, the
Scan on the wire and who may send it, its delivery to the agent in a real run, and the
foxglove.LaserScan the recorder writes (validated against Foxglove's schema).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from formation.agents import agent as agent_mod
from formation.agents.agent import Agent, AgentConfig, Runner
from formation.agents.core import Pose
from formation.protocol import bundle, keys, messages, wire
from formation.world.mcaplog import read_log
from formation.world.physics import World
from formation.world.recorder import Derive
from formation.world.scenario import (
    Arena,
    FormationSpec,
    Obstacle,
    PathSpec,
    RobotSpec,
    Scanner,
    Scenario,
    ScenarioError,
    builtin_toml,
    parse_scenario,
)

from tests.test_mcaplog import check_schema, official

ROOT = Path(__file__).resolve().parent.parent
RUN = "scan"
RADIUS = 0.25  # [m] agents.core.Limits' default footprint


def world_of(robots, obstacles=(), arena=None, seed: int = 0) -> World:
    sc = Scenario(
        name="scan",
        duration=1.0,
        robots=tuple(robots),
        path=PathSpec(waypoints=((0.0, 0.0), (10.0, 0.0))),
        formation=FormationSpec(),
        obstacles=tuple(obstacles),
        arena=arena,
        seed=seed,
    )
    return World(sc)


def robot(rid: str, x: float, y: float, yaw: float = 0.0, scanner=None, role="follower"):
    return RobotSpec(id=rid, role=role, start=Pose(x, y, yaw), scanner=scanner)


def box(x0: float, y0: float, x1: float, y1: float) -> Obstacle:
    return Obstacle(kind="polygon", points=((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


# ------------------------------------------------------------------ the scanner on pymunk


def test_a_box_ahead_reads_its_distance_and_empty_beams_read_range_max() -> None:
    # a full turn of 4 beams: bearings -pi, -pi/2, 0, pi/2 from the heading
    s = Scanner(beams=4, range_max=8.0)
    assert s.angle_min == -math.pi and s.angle_increment == pytest.approx(math.pi / 2)
    w = world_of([robot("a", 0.0, 0.0, scanner=s, role="leader")], [box(3.0, -1.0, 4.0, 1.0)])
    assert w.scan("a") == (8.0, 8.0, 3.0, 8.0)
    # turned to face north, the box is on its right (-pi/2) and a wall ahead at 2.5 m
    w = world_of(
        [robot("a", 0.0, 0.0, math.pi / 2, scanner=s, role="leader")],
        [box(3.0, -1.0, 4.0, 1.0), box(-1.0, 2.5, 1.0, 3.0)],
    )
    assert w.scan("a") == pytest.approx((8.0, 3.0, 2.5, 8.0), abs=1e-4)


def test_other_robots_and_the_arena_are_seen_but_never_the_robot_itself() -> None:
    s = Scanner(beams=4, range_max=20.0)
    w = world_of(
        [
            robot("a", 0.0, 0.0, scanner=s, role="leader"),
            robot("b", 5.0, 0.0),  # ahead: its near face at 5 - r
            robot("c", 0.0, -2.0),  # on the right: near face at 2 - r
        ],
        arena=Arena(xmin=-6.0, ymin=-10.0, xmax=10.0, ymax=7.0),
    )
    ranges = w.scan("a")
    assert ranges == pytest.approx((6.0, 2.0 - RADIUS, 5.0 - RADIUS, 7.0), abs=1e-4)
    assert min(ranges) > RADIUS  # its own disc is not a return
    # b sees a behind it (bearing -pi) at 5 - r, not itself
    w2 = world_of(
        [robot("a", 0.0, 0.0, role="leader"), robot("b", 5.0, 0.0, scanner=s)],
        arena=Arena(xmin=-6.0, ymin=-10.0, xmax=10.0, ymax=7.0),
    )
    assert w2.scan("b")[0] == pytest.approx(5.0 - RADIUS, abs=1e-4)
    assert w2.scan("b")[2] == pytest.approx(5.0, abs=1e-4)  # the east wall at x = 10


def test_a_field_of_view_spans_its_ends_inclusive() -> None:
    s = Scanner(beams=5, fov=math.pi, range_max=8.0)
    assert s.angle_min == pytest.approx(-math.pi / 2)
    assert s.angle_min + 4 * s.angle_increment == pytest.approx(math.pi / 2)
    w = world_of([robot("a", 0.0, 0.0, scanner=s, role="leader")], [box(-1.0, 3.0, 1.0, 4.0)])
    assert w.scan("a") == pytest.approx((8.0, 8.0, 8.0, 8.0, 3.0), abs=1e-4)


def test_noise_is_seeded_per_robot_bounded_and_never_on_an_empty_beam() -> None:
    s = Scanner(beams=64, range_max=6.0, noise=0.05)

    def scans(seed: int) -> list[tuple[float, ...]]:
        w = world_of(
            [robot("a", 0.0, 0.0, scanner=s, role="leader")],
            [box(3.0, -20.0, 4.0, 20.0)],  # a wall east: the beams facing west see nothing
            seed=seed,
        )
        return [w.scan("a") for _ in range(3)]

    first, again, other = scans(7), scans(7), scans(8)
    assert first == again
    assert first != other
    assert first[0] != first[1]  # a new draw each tick
    exact = world_of(
        [robot("a", 0.0, 0.0, scanner=dataclasses.replace(s, noise=0.0), role="leader")],
        [box(3.0, -20.0, 4.0, 20.0)],
    ).scan("a")
    errors = [r - e for sc in first for r, e in zip(sc, exact, strict=True) if e < 6.0]
    assert errors and all(abs(e) < 5 * 0.05 for e in errors)
    assert math.sqrt(sum(e * e for e in errors) / len(errors)) == pytest.approx(0.05, rel=0.35)
    for sc in first:
        for r, e in zip(sc, exact, strict=True):
            assert 0.0 <= r <= 6.0
            if e == 6.0:
                assert r == 6.0


def brute_force(w: World, rid: str) -> tuple[float, ...]:
    """Every beam cast (what World.scan's culling must equal), noise-free."""
    r = w._by_id[rid]
    s, p = r.scanner_spec, r.body.position
    out = []
    for i in range(s.beams):
        a = r.body.angle + s.angle_min + i * s.angle_increment
        end = (p.x + s.range_max * math.cos(a), p.y + s.range_max * math.sin(a))
        hit = w.space.segment_query_first(p, end, 0.0, r.scan_filter)
        out.append(s.range_max if hit is None else round(hit.alpha * s.range_max, 4))
    return tuple(out)


@pytest.mark.parametrize(
    "scanner",
    [
        Scanner(beams=64, range_max=6.0),
        Scanner(beams=17, fov=1.5, range_max=9.0),
        Scanner(beams=50, fov=6.0, range_max=7.0),  # a gap behind: spans across the first beam
        Scanner(beams=1, range_max=9.0),
    ],
)
def test_casting_only_the_beams_that_can_hit_equals_casting_every_beam(scanner) -> None:
    import random

    rng = random.Random(23)
    checked = hits = 0
    for _ in range(40):
        robots = [
            robot(f"r{i}", rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-4, 4), scanner)
            for i in range(5)
        ]
        robots[0] = dataclasses.replace(robots[0], role="leader")
        obstacles = [
            box(x, y, x + rng.uniform(0.1, 3), y + rng.uniform(0.1, 3))
            for x, y in ((rng.uniform(-9, 9), rng.uniform(-9, 9)) for _ in range(3))
        ]
        obstacles.append(
            Obstacle(kind="circle", centre=(rng.uniform(-9, 9), rng.uniform(-9, 9)), radius=0.7)
        )
        obstacles.append(
            Obstacle(kind="segment", points=((rng.uniform(-9, 9), -9.0), (rng.uniform(-9, 9), 9.0)))
        )
        w = world_of(robots, obstacles, Arena(xmin=-10.0, ymin=-10.0, xmax=10.0, ymax=10.0))
        for r in robots:
            got = w.scan(r.id)
            assert got == brute_force(w, r.id)
            checked += 1
            hits += sum(x < scanner.range_max for x in got)
    assert checked == 200 and hits > 50  # the scenes do put shapes in the beams


@pytest.mark.parametrize(
    ("field", "value", "path"),
    [
        ("beams", "0", "scanner.beams"),
        ("beams", "1025", "scanner.beams"),
        ("fov", "7.0", "scanner.fov"),
        ("range_max", "0.0", "scanner.range_max"),
        ("noise", "-0.1", "scanner.noise"),
        ("beam", "3", "scanner.beam"),
    ],
)
def test_scanner_fields_are_validated_by_name(field: str, value: str, path: str) -> None:
    text = builtin_toml("paper-triangle").replace(
        'role = "leader"', f'role = "leader"\nscanner = {{ {field} = {value} }}', 1
    )
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text)
    assert err.value.path == f"robots[0].{path}"


# ------------------------------------------------------------------ who may send a scan


def scanning(text: str = "") -> str:
    """paper-triangle with a scanner on the leader (64 beams) and on f1 (16 beams, 180 deg)."""
    text = text or builtin_toml("paper-triangle")
    text = text.replace(
        'role = "leader"', 'role = "leader"\nscanner = { beams = 64, range_max = 8.0 }', 1
    )
    return text.replace(
        'id = "f1"\nrole = "follower"',
        'id = "f1"\nrole = "follower"\nscanner = { beams = 16, fov = 3.0, range_max = 6.0 }',
        1,
    )


def scan_of(sc, rid: str, k: int, **change) -> messages.Scan:
    s = sc.robot(rid).scanner
    m = messages.Scan(
        robot=rid,
        k=k,
        t=k * sc.control_period,
        angle_min=s.angle_min,
        angle_increment=s.angle_increment,
        range_max=s.range_max,
        ranges=tuple(min(1.0 + 0.1 * i, s.range_max) for i in range(s.beams)),
    )
    return dataclasses.replace(m, **change)


def raw(m: messages.Scan) -> bytes:
    """Its bytes, sealed (so decoding reaches validation) even when a field is out of bounds."""
    obj = m.to_obj()
    return messages.seal(json.dumps(obj, separators=(",", ":")).encode())


def hostile_scans(sc, rid: str, k: int) -> dict[str, bytes]:
    return {
        "nan": raw(scan_of(sc, rid, k, ranges=(math.nan,) * sc.robot(rid).scanner.beams)),
        "short": raw(scan_of(sc, rid, k, ranges=(1.0,) * (sc.robot(rid).scanner.beams - 1))),
        "oversize": raw(scan_of(sc, rid, k, ranges=(1.0,) * (messages.SCAN_BEAMS_MAX + 1))),
        "other": raw(scan_of(sc, "leader" if rid != "leader" else "f1", k)),
        "angles": raw(scan_of(sc, rid, k, angle_min=0.0)),
    }


class Smp:
    def __init__(self, payload: bytes, key: str = "k") -> None:
        self.payload = self
        self.raw = payload
        self.key_expr = key

    def to_bytes(self) -> bytes:
        return self.raw


def make_agent(robot_id: str):
    sc = parse_scenario(scanning())
    a = Agent(AgentConfig(scenario=sc, robot=robot_id, run_id=RUN))
    a.listen = ()  # no peers to wait for: a tick is answered once its scan is in
    sent: list = []

    class Pub:
        def put(self, payload: bytes) -> None:
            sent.append(payload)

    runner = Runner(a, lambda t, ego: agent_mod.outputs(a, {"out": Pub()}, t, ego))
    return sc, a, runner, sent


def tick(sc, k: int) -> bytes:
    poses = {
        r.id: messages.PoseRecord(r.start.x, r.start.y, r.start.yaw, 0.0, 0.0) for r in sc.robots
    }
    return messages.Tick(k=k, t=k * sc.control_period, poses=poses).encode()


def test_the_agent_takes_its_own_scan_of_the_tick_and_nothing_else() -> None:
    sc, a, runner, sent = make_agent("f1")
    seen: list = []
    decide = a.decide
    a.decide = lambda k, t, ego: (seen.append(a.scan), decide(k, t, ego))[1]
    good = scan_of(sc, "f1", 0)
    for payload in hostile_scans(sc, "f1", 0).values():
        runner.on_scan(Smp(payload))
    runner.on_tick(Smp(tick(sc, 0)))
    assert sent == []  # the tick waits for its scan: none of those was one
    assert a.counters.invalid == 2 and a.counters.rejected == 3  # nan, oversize; the rest
    # a scan inside a peer's output (not the world's key) is rejected, not taken
    a.listen = ("leader",)
    runner.on_output(Smp(bundle.pack([good.encode()])), "leader")
    a.listen = ()
    assert a.counters.rejected == 4 and sent == []
    runner.on_scan(Smp(good.encode()))
    assert len(sent) == 1 and seen == [good]
    # a repeat of it is rejected; a tick whose scan never comes goes on without one when
    # the wait expires (late), with self.scan None
    runner.on_scan(Smp(good.encode()))
    assert a.counters.rejected == 5
    runner.on_tick(Smp(tick(sc, 1)))
    assert len(sent) == 1
    runner.tick_wall -= 10.0
    runner.run_expired(2.0)
    assert len(sent) == 2 and seen == [good, None] and a.counters.late == 1
    # a flood of scans for later ticks (valid, as a foreign client could put) is held at most
    # SCAN_HOLD deep and never pushes out the next tick's, which then comes, then its tick
    for k in range(10, 20):
        runner.on_scan(Smp(scan_of(sc, "f1", k).encode()))
    assert len(runner.scans_in) == agent_mod.SCAN_HOLD
    runner.on_scan(Smp(scan_of(sc, "f1", 2).encode()))
    assert 2 in runner.scans_in and len(runner.scans_in) == agent_mod.SCAN_HOLD
    assert a.counters.rejected == 5 + 10 - agent_mod.SCAN_HOLD + 1
    runner.on_tick(Smp(tick(sc, 2)))
    assert len(sent) == 3 and seen[-1] == scan_of(sc, "f1", 2)


def test_a_robot_without_a_scanner_answers_with_scan_none() -> None:
    sc, a, runner, sent = make_agent("f2")
    seen: list = []
    decide = a.decide
    a.decide = lambda k, t, ego: (seen.append(a.scan), decide(k, t, ego))[1]
    runner.on_scan(Smp(scan_of(sc, "f1", 0).encode()))  # not its own: rejected
    runner.on_tick(Smp(tick(sc, 0)))
    assert len(sent) == 1 and seen == [None] and a.counters.rejected == 1


def test_the_recorder_logs_valid_scans_only_and_counts_the_rest() -> None:
    from tests.test_hostile import Kept

    sc = parse_scenario(scanning())
    w = Kept()
    d = Derive(w, sc, RUN)
    d.on(keys.clock(RUN), tick(sc, 0))
    for payload in hostile_scans(sc, "f1", 0).values():
        d.on(keys.scan(RUN, "f1"), payload)
    d.on(keys.scan(RUN, "f2"), scan_of(sc, "f1", 0, robot="f2").encode())  # f2 has none
    d.on(keys.output(RUN, "f1"), bundle.pack([scan_of(sc, "f1", 0).encode()]))  # not the world
    assert d.invalid == 2
    assert d.rejected.as_dict() == {
        wire.SENDER: 1,
        wire.SIZE: 1,
        wire.KIND: 2,
        wire.KEY: 1,
    }
    assert w.on("/agents/f1/scan") == [] and w.on("/wire/world/scan/f1") == []
    d.on(keys.scan(RUN, "f1"), scan_of(sc, "f1", 50).encode())  # not the next tick's
    assert d.rejected.by_reason[wire.TICK] == 1
    good = scan_of(sc, "f1", 1)
    d.on(keys.scan(RUN, "f1"), good.encode())  # tick 1's scan comes before tick 1
    d.on(keys.scan(RUN, "f1"), good.encode())  # a repeat
    assert d.rejected.by_reason[wire.REPEAT] == 1
    (ls,) = w.on("/agents/f1/scan")
    assert check_schema(ls, official("LaserScan")) == []
    assert ls["frame_id"] == "f1" and ls["ranges"] == list(good.ranges)
    assert ls["start_angle"] == good.angle_min
    assert ls["end_angle"] == pytest.approx(1.5)  # 180 deg less a hair: fov 3.0 rad
    (tf,) = w.on("/tf")  # the frames of the scanning robots, from tick 0's poses
    assert check_schema(tf, official("FrameTransforms")) == []
    assert [f["child_frame_id"] for f in tf["transforms"]] == ["leader", "f1"]


def test_scan_keys_are_the_worlds() -> None:
    assert keys.parse(keys.scan("r", "f1")) == ("r", keys.SCAN, "f1")
    assert wire.WORLD_KINDS[keys.SCAN] == "scan"
    assert "scan" not in wire.LEADER_FRAMES  # no robot may send one
    assert Derive.WORLD_KEYS[keys.SCAN] is messages.Scan
    with pytest.raises(keys.KeyExprError):
        keys.scan("r", "f/1")


# ------------------------------------------------------------------ a real run


def run(out: Path, scenario: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", str(scenario), "--duration", "3"]
        + ["--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.multiprocess
def test_a_run_delivers_each_tick_its_scan_and_logs_valid_laser_scans(tmp_path: Path) -> None:
    text = scanning(
        builtin_toml("paper-triangle").replace("control_period = 1.0", "control_period = 0.1")
    )
    text = text.replace("range_max = 8.0 }", "range_max = 8.0, noise = 0.02 }")
    assert "control_period = 0.1" in text and "noise = 0.02" in text
    sc_file = tmp_path / "scan.toml"
    sc_file.write_text(text)
    out = tmp_path / "run"
    r = run(out, sc_file)
    assert r.returncode == 0, r.stdout + r.stderr
    logs = {p.stem: p.read_text() for p in (out / "logs").glob("*.log")}
    ticks = 31  # 3 s at T = 0.1 s, ticks 0..30
    for rid in ("leader", "f1"):
        assert f"{rid}: answered {ticks} ticks with their scan" in logs[rid], logs[rid]
        assert "no scan" not in logs[rid]
    assert "with their scan" not in logs["f2"]
    log = read_log(str(out / "run.mcap"))
    assert log.schemas["/agents/leader/scan"] == "foxglove.LaserScan"
    assert log.schemas["/tf"] == "foxglove.FrameTransforms"
    for rid, beams in (("leader", 64), ("f1", 16)):
        scans = log.channels[f"/agents/{rid}/scan"]
        assert len(scans) == ticks
        for t, m in scans:
            assert check_schema(m, official("LaserScan")) == []
            assert m["frame_id"] == rid and len(m["ranges"]) == beams
            stamp = m["timestamp"]
            assert stamp["sec"] + 1e-9 * stamp["nsec"] == pytest.approx(t)
    assert all(check_schema(m, official("FrameTransforms")) == [] for _, m in log.channels["/tf"])
    assert "/agents/f2/scan" not in log.channels
    assert not log.channels.get("/wire/rejected")
    # f1 is within the leader's 8 m: some beams return (seeded noise: tested on the World)
    assert any(r < 8.0 for _, m in log.channels["/agents/leader/scan"] for r in m["ranges"])


@pytest.mark.multiprocess
def test_hostile_scans_over_real_zenoh_are_believed_by_nobody(tmp_path: Path) -> None:
    """A foreign client on the run's open router (``--insecure``: a default run's router lets no
    foreign process in, tests/test_hostile.py) puts, while it runs, scans the rules must catch
    on f1's scan key (NaN, wrong length, oversize, the leader's, wrong angles) and a scan in
    f1's output (not the world's key): every tick's own scan is still taken, the log holds
    only the world's, and the agents and the recorder count what they refused."""
    import threading

    from formation.protocol.session import open_session

    from tests.test_multiprocess import _outputs, _run_of

    text = scanning(
        builtin_toml("paper-triangle").replace("control_period = 1.0", "control_period = 0.1")
    )
    sc = parse_scenario(text)
    sc_file = tmp_path / "scan.toml"
    sc_file.write_text(text)
    out = tmp_path / "attacked"
    p = subprocess.Popen(
        [sys.executable, "-m", "formation.cli", "run", str(sc_file), "--duration", "3"]
        + ["--realtime", "1", "--out", str(out), "--quiet", "--insecure"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        bufsize=0,
    )
    stop, rounds = threading.Event(), [0]

    def attack(session, run: str) -> None:
        while not stop.is_set():
            k = rounds[0] % 30
            for payload in hostile_scans(sc, "f1", k).values():
                session.put(keys.scan(run, "f1"), payload)
            session.put(keys.output(run, "f1"), bundle.pack([scan_of(sc, "f1", k).encode()]))
            rounds[0] += 1
            # 100 a second on f1's scan key: within the recorder's budget of a key (a flood
            # beyond it costs the key's real messages too, counted as "rate")
            stop.wait(0.05)

    try:
        settings, run_id = _run_of(p)
        with open_session(settings) as s:
            thread = threading.Thread(target=attack, args=(s, run_id))
            thread.start()
            _, stderr = _outputs(p, 120)
            stop.set()
            thread.join(10)
    finally:
        stop.set()
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stderr
    assert rounds[0] > 10
    logs = {q.stem: q.read_text() for q in (out / "logs").glob("*.log")}
    for rid in ("leader", "f1"):
        assert f"{rid}: answered 31 ticks with their scan" in logs[rid], logs[rid]
    log = read_log(str(out / "run.mcap"))
    for rid, beams in (("leader", 64), ("f1", 16)):
        scans = [m for _, m in log.channels[f"/agents/{rid}/scan"]]
        assert len(scans) == 31 and all(len(m["ranges"]) == beams for m in scans)
        assert all(0.0 <= r <= sc.robot(rid).scanner.range_max for m in scans for r in m["ranges"])
        wire_scans = [m for _, m in log.channels[f"/wire/world/scan/{rid}"]]
        assert [m["k"] for m in wire_scans] == list(range(31))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["messages"]["invalid"] > 0  # NaN and oversize, at f1
    assert summary["messages"]["rejected"] > 0  # the rest, and the scan in f1's output
    for reason in ("size", "sender", "kind"):
        assert summary["rejected"].get(reason, 0) > 0, summary["rejected"]

"""MCAP writer and reader: channel contract, Foxglove schemas, truncation, a killed writer.

``write_synthetic_run`` (used by the metrics and review tests too) writes a small run by the
channel contract of docs/CONTRACTS.md: a leader on a circular arc and two followers whose
offset d and spacing l converge exponentially to their desired values, placed exactly so
that (d, l) hold geometrically, with modes, counters, contacts, faults and scene updates.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from formation.agents.core import Pose, wrap_angle
from formation.world.mcaplog import LogWriter, channel_schema, read_log, scene_update

# Foxglove's official schemas: the shared copy beside the checkout when there is one, else the
# copy the package ships (world/foxglove/schemas/, taken from it unchanged).
_SHARED = Path(__file__).resolve().parents[2] / "shared" / "foxglove-schemas"
_SHIPPED = Path(__file__).resolve().parents[1] / "world" / "foxglove" / "schemas"
SCHEMA_DIR = _SHARED if (_SHARED / "SceneUpdate.json").exists() else _SHIPPED
REPO = Path(__file__).resolve().parents[1]

R_ARC = 20.0  # [m] leader's arc radius (counter-clockwise, centre at the origin)
V_LEADER = 0.5  # [m/s]
SLOTS = {"f1": (2.0, 4.0), "f2": (-2.0, 4.0)}  # id -> (d_q, l_q) [m]
START = {"f1": (5.0, 9.0), "f2": (-6.0, 12.0)}  # id -> (d(0), l(0)) [m]
HANDOVER = {"f1": 30.0, "f2": 35.0}  # [s] OTR -> SDR
OBSTACLES = [{"x": 0.0, "y": 0.0, "radius": 3.0}, {"x": 5.0, "y": 5.0, "width": 2.0, "height": 1.0}]
ARENA = (-30.0, -30.0, 30.0, 30.0)
CONTACTS = [(50.0, "f1", "obstacle-0", "robot-obstacle"), (70.0, "f1", "f2", "robot-robot")]


@dataclass
class Synthetic:
    """What a synthetic run holds, computed alongside the file (the ground truth of tests)."""

    path: str
    dt: float
    duration: float
    tau: float
    n_ticks: int = 0
    e_F: list[tuple[float, float]] = field(default_factory=list)
    poses: list[tuple[float, dict[str, tuple[float, float, float]]]] = field(default_factory=list)
    counters: dict[str, dict[str, int]] = field(default_factory=dict)
    messages: int = 0


def follower_place(t: float, d: float, l: float) -> tuple[float, float, float]:  # noqa: E741
    """Pose (x, y, yaw) at offset d (> 0: right = outside of the CCW arc) and spacing l from
    the leader at time t; cosine law on the triangle (centre, leader, follower)."""
    phi = V_LEADER / R_ARC * t
    rf = R_ARC + d
    cos_delta = (rf * rf + R_ARC * R_ARC - l * l) / (2.0 * R_ARC * rf)
    delta = math.acos(max(-1.0, min(1.0, cos_delta)))
    ang = phi - delta
    return rf * math.cos(ang), rf * math.sin(ang), wrap_angle(ang + 0.5 * math.pi)


def paper_error(
    t: float, robots: dict[str, tuple[float, float, float]], d: dict[str, float]
) -> tuple:
    """(e_D, e_L, e(F)) of eq 3 over every pair i > j of robots (leader L first):
    D_ij = d_j - d_i, L_ij = distance; desired: each slot's place on its following trajectory
    at chord l_q behind the leader on the arc (eq 20, the cosine law of follower_place)."""
    ids = ["L", *sorted(SLOTS)]
    dd = {"L": 0.0, **d}
    dq = {"L": 0.0, **{f: s[0] for f, s in SLOTS.items()}}
    pq = {"L": robots["L"][:2], **{f: follower_place(t, *s)[:2] for f, s in SLOTS.items()}}
    e_D = e_L = 0.0
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            i, j = ids[a], ids[b]
            e_D += abs((dd[j] - dd[i]) - (dq[j] - dq[i]))
            dist = math.dist(robots[i][:2], robots[j][:2])
            e_L += abs(dist - math.dist(pq[i], pq[j]))
    return e_D, e_L, 0.5 * math.hypot(e_D, e_L)


def write_synthetic_run(
    path: str | os.PathLike,
    tau: float = 12.0,
    duration: float = 120.0,
    dt: float = 0.1,
    label: str = "synthetic",
    faults: bool = True,
) -> Synthetic:
    """Write a run by the channel contract and return its ground truth."""
    syn = Synthetic(str(path), dt, duration, tau)
    md = {"scenario": "synthetic-arc", "seed": "7", "label": label, "band": "0.5"}
    omega = V_LEADER / R_ARC
    with LogWriter(str(path), md) as w:
        spec = {
            "t": 0.0,
            "leader": "L",
            "followers": {f: {"d_q": d_q, "l_q": l_q} for f, (d_q, l_q) in SLOTS.items()},
        }
        w.write("/formation/spec", 0.0, spec)
        trail: dict[str, list[tuple[float, float]]] = {"L": [], "f1": [], "f2": []}
        n = round(duration / dt)
        for k in range(n + 1):
            t = k * dt
            decay = math.exp(-t / tau)
            phi = omega * t
            robots = {
                "L": (R_ARC * math.cos(phi), R_ARC * math.sin(phi), wrap_angle(phi + math.pi / 2))
            }
            fe = {}
            ds = {}
            for f, (d_q, l_q) in SLOTS.items():
                d0, l0 = START[f]
                d = d_q + (d0 - d_q) * decay
                l = l_q + (l0 - l_q) * decay  # noqa: E741
                robots[f] = follower_place(t, d, l)
                ds[f] = d
                fe[f] = {"d": d, "l": l, "e_d": abs(d - d_q), "e_l": abs(l - l_q)}
            e_D, e_L, e_F = paper_error(t, robots, ds)
            poses = {
                rid: {"x": x, "y": y, "yaw": yaw, "v": V_LEADER, "omega": omega}
                for rid, (x, y, yaw) in robots.items()
            }
            w.write("/world/poses", t, {"t": t, "robots": poses})
            w.write(
                "/formation/error",
                t,
                {"t": t, "e_F": e_F, "e_D": e_D, "e_L": e_L, "followers": fe},
            )
            syn.e_F.append((t, e_F))
            syn.poses.append((t, robots))
            for f in SLOTS:
                counters = {
                    "received": 2 * k,
                    "dropped": k // 50,
                    "invalid": 1 if (f == "f2" and k > 100) else 0,
                    "sent": 2 * k,
                    "safety_acts": 0,
                }
                syn.counters[f] = counters
                status = {"src": f, "k": k, "t": t, "mode": "OTR" if t < HANDOVER[f] else "SDR"}
                status.update(fe[f])
                status["e_F"] = e_F
                status.update(counters)
                w.write(f"/agents/{f}/status", t, status)
            w.write(
                "/wire/leader/state",
                t,
                json.dumps({"v": 1, "kind": "leader", "t": t}).encode(),
            )
            for c in CONTACTS:
                if abs(t - c[0]) < 0.5 * dt:
                    w.write(
                        "/world/contacts",
                        t,
                        {"t": t, "a": c[1], "b": c[2], "impulse": 1.0, "kind": c[3]},
                    )
            if faults and abs(t - 60.0) < 0.5 * dt:
                w.write(
                    "/faults/events",
                    t,
                    {"t": t, "kind": "partition", "src": "L", "dst": "f1", "detail": {"end": 65.0}},
                )
            if faults and abs(t - 80.0) < 0.5 * dt:
                w.write(
                    "/faults/events",
                    t,
                    {"t": t, "kind": "corrupt", "src": "L", "dst": "f2", "detail": {}},
                )
            if k % 10 == 0:
                for rid, (x, y, _) in robots.items():
                    trail[rid].append((x, y))
                w.scene(
                    t,
                    {rid: Pose(x, y, yaw) for rid, (x, y, yaw) in robots.items()},
                    trail,
                    OBSTACLES,
                    ARENA,
                    leader="L",
                )
            if k == 0:
                w.log(t, "INFO", "run started", "recorder")
            syn.n_ticks += 1
        syn.messages = w.messages_written
    return syn


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Synthetic:
    return write_synthetic_run(tmp_path_factory.mktemp("mcap") / "run.mcap")


# ---------------------------------------------------------------------------------------------
# A small JSON-schema check (the subset Foxglove's schemas use), so no jsonschema dependency.


def check_schema(obj, schema, where="$") -> list[str]:
    """Errors of ``obj`` against ``schema``: type, required, properties, items, oneOf const,
    minimum/maximum, enum."""
    errors: list[str] = []
    types = {
        "object": dict,
        "array": list,
        "string": str,
        "boolean": bool,
        "integer": int,
        "number": (int, float),
    }
    ty = schema.get("type")
    if ty is not None:
        ok = isinstance(obj, types[ty]) and not (ty in ("integer", "number") and obj is True)
        if ty in ("integer", "number") and isinstance(obj, bool):
            ok = False
        if not ok:
            return [f"{where}: expected {ty}, got {type(obj).__name__}"]
    if "oneOf" in schema:
        consts = [o.get("const") for o in schema["oneOf"]]
        if obj not in consts:
            errors.append(f"{where}: {obj!r} not one of {consts}")
    if "enum" in schema and obj not in schema["enum"]:
        errors.append(f"{where}: {obj!r} not in {schema['enum']}")
    if isinstance(obj, int | float) and not isinstance(obj, bool):
        if "minimum" in schema and obj < schema["minimum"]:
            errors.append(f"{where}: {obj} < {schema['minimum']}")
        if "maximum" in schema and obj > schema["maximum"]:
            errors.append(f"{where}: {obj} > {schema['maximum']}")
    if isinstance(obj, dict):
        for key in schema.get("required", ()):
            if key not in obj:
                errors.append(f"{where}: missing {key!r}")
        props = schema.get("properties", {})
        for key, value in obj.items():
            if key in props:
                errors.extend(check_schema(value, props[key], f"{where}.{key}"))
            elif isinstance(schema.get("additionalProperties"), dict):
                errors.extend(check_schema(value, schema["additionalProperties"], f"{where}.{key}"))
    if isinstance(obj, list) and "items" in schema:
        for i, item in enumerate(obj):
            errors.extend(check_schema(item, schema["items"], f"{where}[{i}]"))
    return errors


def official(name: str) -> dict:
    return json.loads((SCHEMA_DIR / f"{name}.json").read_text())


def test_schema_checker_rejects_wrong_messages():
    schema = official("SceneUpdate")
    good = scene_update(1.0, {"a": Pose(0.0, 0.0, 0.0)})
    assert check_schema(good, schema) == []
    bad = json.loads(json.dumps(good))
    del bad["entities"][0]["texts"]
    bad["entities"][0]["cylinders"][0]["color"]["r"] = "red"
    bad["entities"][0]["timestamp"]["nsec"] = 2_000_000_000
    errs = check_schema(bad, schema)
    assert any("missing 'texts'" in e for e in errs)
    assert any("expected number" in e for e in errs)
    assert any("> 999999999" in e for e in errs)


# ---------------------------------------------------------------------------------------------


def test_round_trip_channels_metadata_and_times(synthetic):
    run = read_log(synthetic.path)
    assert not run.truncated and run.data_complete
    assert run.bytes_read == run.bytes_total == os.path.getsize(synthetic.path)
    assert run.messages_read == synthetic.messages
    assert run.metadata["run"]["scenario"] == "synthetic-arc"
    times, msgs = run.series("/world/poses")
    assert len(times) == synthetic.n_ticks
    for (t, m), (t_ref, robots) in zip(zip(times, msgs, strict=True), synthetic.poses, strict=True):
        assert t == pytest.approx(t_ref, abs=1e-9)
        assert m["t"] == pytest.approx(t_ref)
        for rid, (x, y, yaw) in robots.items():
            assert m["robots"][rid]["x"] == x and m["robots"][rid]["y"] == y
            assert m["robots"][rid]["yaw"] == yaw
    assert run.series("/formation/spec")[1][0]["followers"]["f2"] == {"d_q": -2.0, "l_q": 4.0}
    # pre-encoded bytes are written as they are
    assert run.series("/wire/leader/state")[1][3] == {"v": 1, "kind": "leader", "t": 3 * 0.1}
    assert run.topics("/agents/") == ["/agents/f1/status", "/agents/f2/status"]


def test_channels_carry_their_schemas(synthetic):
    run = read_log(synthetic.path)
    assert run.schemas["/scene"] == "foxglove.SceneUpdate"
    assert run.schemas["/log"] == "foxglove.Log"
    assert run.schemas["/world/poses"] == "formation.WorldPoses"
    assert run.schemas["/agents/f1/status"] == "formation.AgentStatus"
    assert run.schemas["/wire/leader/state"] == "formation.Json"
    # the packaged Foxglove schemas are the official ones
    assert channel_schema("/scene")[1] == official("SceneUpdate")
    assert channel_schema("/log")[1] == official("Log")


def test_log_times_are_sim_time_ns(synthetic):
    from mcap.reader import make_reader

    with open(synthetic.path, "rb") as f:
        reader = make_reader(f)
        for _, _channel, msg in reader.iter_messages(topics=["/world/poses"]):
            t = json.loads(msg.data)["t"]
            assert msg.log_time == msg.publish_time == round(t * 1e9)
        summary = reader.get_summary()
    assert summary is not None and summary.statistics.message_count == synthetic.messages


def test_messages_validate_against_their_schemas(synthetic):
    run = read_log(synthetic.path)
    scenes = run.channels["/scene"]
    assert len(scenes) == 121  # one a second
    for _, m in scenes:
        assert check_schema(m, official("SceneUpdate")) == []
    ids = {e["id"] for e in scenes[-1][1]["entities"]}
    assert ids == {
        "robot/L",
        "robot/f1",
        "robot/f2",
        "path/L",
        "path/f1",
        "path/f2",
        "obstacles",
        "arena",
    }
    last = {e["id"]: e for e in scenes[-1][1]["entities"]}
    assert [t["text"] for t in last["robot/f2"]["texts"]] == ["f2"]
    assert len(last["path/f1"]["lines"][0]["points"]) == 121
    assert len(last["obstacles"]["cylinders"]) == 1 and len(last["obstacles"]["cubes"]) == 1
    # orientation of a robot is its yaw
    t_last, robots = synthetic.poses[-1]
    q = last["robot/L"]["cylinders"][0]["pose"]["orientation"]
    assert wrap_angle(2 * math.atan2(q["z"], q["w"]) - robots["L"][2]) == pytest.approx(0, abs=1e-9)
    for _, m in run.channels["/log"]:
        assert check_schema(m, official("Log")) == []
    for topic in ("/world/poses", "/formation/spec", "/formation/error", "/agents/f1/status"):
        schema = channel_schema(topic)[1]
        for _, m in run.channels[topic]:
            assert check_schema(m, schema) == []


def _prefix_of(part, full) -> bool:
    for topic, msgs in part.channels.items():
        if full.channels[topic][: len(msgs)] != msgs:
            return False
    return True


def test_truncated_mid_file_reads_what_is_complete(synthetic, tmp_path):
    full = read_log(synthetic.path)
    size = full.bytes_total
    cut = tmp_path / "cut.mcap"
    data = Path(synthetic.path).read_bytes()
    cut.write_bytes(data[: int(size * 0.6)])
    part = read_log(str(cut))
    assert part.truncated and not part.data_complete
    assert part.bytes_total == int(size * 0.6)
    assert 0 < part.bytes_read <= part.bytes_total
    assert part.bytes_lost == part.bytes_total - part.bytes_read < 4096 + 1024
    assert 0.4 * full.messages_read < part.messages_read < 0.75 * full.messages_read
    assert part.metadata == full.metadata
    assert _prefix_of(part, full)
    # the estimate of the time lost is of the order of what a chunk holds
    assert 0.0 < part.seconds_lost < 2.0
    assert part.t_end < full.t_end


def test_cut_at_any_byte_never_raises(synthetic, tmp_path):
    full = read_log(synthetic.path)
    data = Path(synthetic.path).read_bytes()
    cut = tmp_path / "cut.mcap"
    last = -1
    for n in [*range(0, 24, 3), *range(24, len(data), max(1, len(data) // 29)), len(data) - 1]:
        cut.write_bytes(data[:n])
        part = read_log(str(cut))
        assert part.truncated
        assert part.messages_read >= last  # more bytes never read less
        last = part.messages_read
        assert _prefix_of(part, full)
    # cut inside the summary: every message is there
    summary_cut = read_log(str(cut))
    assert summary_cut.messages_read == full.messages_read and summary_cut.data_complete
    assert summary_cut.seconds_lost == 0.0


def test_not_an_mcap_file_raises(tmp_path):
    from mcap.exceptions import McapError

    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap")
    with pytest.raises(McapError):
        read_log(str(p))


_CHILD = r"""
import json, sys
from formation.world.mcaplog import LogWriter
n = int(sys.argv[2])
payload = json.dumps({"t": 0.0, "k": 0, "pad": "x" * 80}).encode()
w = LogWriter(sys.argv[1], {"scenario": "kill"}, chunk_size=4096)
for k in range(n):
    w.write("/world/poses", k * 0.001, {"t": k * 0.001, "k": k, "pad": "x" * 80})
sys.stdout.write(f"{n} {len(payload)}\n")
sys.stdout.flush()
sys.stdin.read()  # blocks until the parent kills this process
"""


def test_sigkilled_writer_loses_at_most_the_open_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    n = 5003
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), str(n)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=REPO,
        text=True,
    )
    try:
        line = proc.stdout.readline()  # the child has written every message
        written, size = (int(v) for v in line.split())
        assert written == n
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdin.close()
        proc.stdout.close()
    run = read_log(str(path))
    assert run.truncated and not run.data_complete
    assert run.metadata["run"] == {"scenario": "kill"}
    ks = [m["k"] for _, m in run.channels["/world/poses"]]
    assert ks == list(range(len(ks)))  # a prefix of what was written
    per_chunk = 4096 // size + 1
    assert 0 <= n - len(ks) <= per_chunk
    assert run.bytes_lost == 0  # closed chunks reach the file whole


def test_chunks_close_once_per_simulated_second(tmp_path):
    """At a low message rate a chunk is closed by time, not size: a kill loses <= ~1 s."""
    path = tmp_path / "slow.mcap"
    w = LogWriter(str(path), {}, chunk_size=1 << 20, max_chunk_span=1.0)
    for k in range(55):
        w.write("/world/poses", 0.1 * k, {"t": 0.1 * k})
    # not closed: copy the file as a killed writer leaves it
    shutil.copy(path, tmp_path / "copy.mcap")
    w.close()
    run = read_log(str(tmp_path / "copy.mcap"))
    times = [t for t, _ in run.channels["/world/poses"]]
    assert run.truncated
    assert times[-1] >= 5.4 - 1.0 - 1e-9


def test_scene_from_scenario_obstacles_validates():
    from formation.world.scenario import Arena, Obstacle

    obstacles = [
        Obstacle(kind="circle", centre=(3.0, 4.0), radius=1.5),
        Obstacle(kind="polygon", points=((0.0, 0.0), (2.0, 0.0), (1.0, 2.0))),
        Obstacle(kind="segment", points=((5.0, 0.0), (5.0, 6.0)), thickness=0.3),
    ]
    msg = scene_update(2.5, {"a": Pose(1.0, 2.0, 0.5)}, None, obstacles, Arena(-10, -5, 10, 5))
    assert check_schema(msg, official("SceneUpdate")) == []
    ents = {e["id"]: e for e in msg["entities"]}
    obs = ents["obstacles"]
    assert obs["cylinders"][0]["size"]["x"] == 3.0
    assert obs["cylinders"][0]["pose"]["position"]["x"] == 3.0
    assert [ln["type"] for ln in obs["lines"]] == [1, 0]  # polygon loop, wall strip
    assert obs["lines"][1]["thickness"] == 0.3
    corners = [(p["x"], p["y"]) for p in ents["arena"]["lines"][0]["points"]]
    assert corners == [(-10, -5), (10, -5), (10, 5), (-10, 5)]
    assert ents["robot/a"]["timestamp"] == {"sec": 2, "nsec": 500_000_000}

#!/usr/bin/env python3
"""Lockstep throughput of the whole system against a bare zenoh floor, and peak memory.

For N = 3, 8, 16, 32 robots at 10 Hz control and 100 Hz physics, lockstep:
- ``system``: ``formation run`` of a generated wedge scenario (world with pymunk, recorder
  writing MCAP, one agent process per robot running the paper's law): simulated seconds per
  wall second and ticks per second of the world's loop (process start excluded);
- ``floor``: a bare zenoh lockstep loop in the same run: a world process publishes a tick with
  N poses and waits for N commands; N trivial agents answer each tick from a callback;
- ``wire floor``: the same trivial loop with the system's own message pattern: each follower
  also listens to the outputs of the peers the real agent listens to (its leader and nearest
  neighbours) and answers tick k only once it holds their tick-(k-1) outputs, and a trivial
  recorder takes every message of the run and drops it. ``system / wire floor`` is then the
  cost of what the system computes (law, physics, codec, log); ``wire floor / floor`` the cost
  of the decentralized design's extra messages;
- ``raw floor``: the bare loop without the project's codec: an 8-byte tick out, 8 bytes back
  from each of N trivial agents; what zenoh and N+1 Python processes alone allow here;
- peak RSS per kind of process (world, recorder, agent) and in all.
Then ``formation run paper-triangle`` end to end (200 s at T = 1 s), process start included.

With ``--scanner BEAMS``: the system run only, each N with every robot's range scanner off
and on (``[robots.scanner] beams = BEAMS``, alternating, ``--repeat`` times each): ticks per
second, the world loop's cost of the scans per tick, and what the scans add to the MCAP log
per robot and tick; ``--json`` prints the rows as JSON too.

Every part runs on one zenoh transport (``--transport``, the project's default: batched), with
no publisher express, as in the system (protocol/session.py).

    python bench/bench_lockstep.py [--n 3 8 16 32] [--ticks 1000] [--repeat 1]
                                   [--transport batched|low-latency]
    python bench/bench_lockstep.py --scanner 64 [--n 3] [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation.run import free_port  # noqa: E402

PY = sys.executable
TRANSPORTS = ("batched", "low-latency")
LOW_LATENCY = False  # the zenoh transport of every part is the low-latency one; set in main()
SCANS = ("", 0)  # the wire floor's scan delivery ("own" key, "bundle" with the tick) and beams


def wedge_scenario(n: int, ticks: int, beams: int = 0) -> str:
    """A leader and n-1 followers in a wedge, T = 0.1 s, 100 Hz physics; with ``beams``, each
    robot carries a full-turn range scanner of that many beams (10 m reach)."""
    scanner = [f"scanner = {{ beams = {beams}, range_max = 10.0 }}"] if beams else []
    lines = [
        f'name = "bench-{n}"',
        f'description = "lockstep benchmark with {n} robots"',
        "seed = 1",
        f"duration = {ticks * 0.1:.1f}",
        "control_period = 0.1",
        "physics_rate = 100.0",
        'leader = "leader"',
        "[[robots]]",
        'id = "leader"',
        'role = "leader"',
        "start = { x = 0.0, y = 0.0, yaw = 0.0 }",
        *scanner,
    ]
    slots = []
    for i in range(1, n):
        rank = (i + 1) // 2
        side = 1.0 if i % 2 else -1.0
        d, back = side * 2.0 * rank, 2.0 * rank
        lines += [
            "[[robots]]",
            f'id = "f{i}"',
            'role = "follower"',
            f"start = {{ x = {-back - 0.5:.2f}, y = {-d:.2f}, yaw = 0.0 }}",
            *scanner,
        ]
        slots.append(f"f{i} = {{ d_q = {d:.1f}, l_q = {(d * d + back * back) ** 0.5:.4f} }}")
    lines += [
        "[path]",
        "v_max = 0.5",
        "k_max = 0.5",
        "[[path.schedule]]",
        "length = 1000.0",
        "k = 0.0",
        "[formation]",
        "origin = [0.0, 0.0]",
        "[formation.followers]",
        *slots,
    ]
    return "\n".join(lines) + "\n"


def stamp(line: str) -> float:
    """The wall time [s] of a process's log line (its logging timestamp, to the millisecond)."""
    day, clock = line.split()[:2]
    when = dt.datetime.strptime(f"{day} {clock}", "%Y-%m-%d %H:%M:%S,%f")
    return when.timestamp()


def recorder_lag(world_log: str, recorder_log: str) -> float | None:
    """[s wall] from the world's last tick to the recorder's last message written (its 0.3 s
    quiet wait after the world's end included): what the log still lagged behind the run."""
    done = re.search(r"^.*done at t=.*$", world_log, re.M)
    end = re.search(r"^.*messages recorded to.*$", recorder_log, re.M)
    return stamp(end.group(0)) - stamp(done.group(0)) if done and end else None


def peak_rss_mb(log_text: str) -> float | None:
    m = re.findall(r"peak_rss_mb=([0-9.]+)", log_text)
    return float(m[-1]) if m else None


def bench_system(n: int, ticks: int, tmp: Path, beams: int = 0) -> dict:
    sc = tmp / f"bench-{n}.toml"
    sc.write_text(
        wedge_scenario(n, ticks, beams) + f"[zenoh]\nlow_latency = {str(LOW_LATENCY).lower()}\n"
    )
    out = tmp / f"run-{n}-{beams}"
    if out.exists():
        shutil.rmtree(out)
    t0 = time.monotonic()
    r = subprocess.run(
        [PY, "-m", "formation.cli", "run", str(sc), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    total = time.monotonic() - t0
    world_log = (out / "logs" / "world.log").read_text()
    m = re.search(r"done at t=([0-9.]+) s after ([0-9.]+) s wall", world_log)
    if r.returncode != 0 or not m:
        return {"n": n, "error": (r.stderr or world_log)[-400:]}
    sim, wall = float(m.group(1)), float(m.group(2))
    recorder_log = (out / "logs" / "recorder.log").read_text()
    rss = {"world": peak_rss_mb(world_log)}
    rss["recorder"] = peak_rss_mb(recorder_log)
    agents = [
        peak_rss_mb((out / "logs" / f"{rid}.log").read_text())
        for rid in ["leader"] + [f"f{i}" for i in range(1, n)]
    ]
    rss["agent_max"] = max(a for a in agents if a is not None)
    rss["total"] = rss["world"] + rss["recorder"] + sum(a for a in agents if a is not None)
    return {
        "n": n,
        "ticks_per_s": ticks / wall,
        "sim_per_wall": sim / wall,
        "wall_loop_s": wall,
        "wall_total_s": total,
        "recorder_lag_s": recorder_lag(world_log, recorder_log),
        "rss_mb": rss,
        "log_bytes": (out / "run.mcap").stat().st_size,
    }


def children_cpu_s() -> float:
    """[s] CPU time (user + system) of this process's children that have ended and been
    waited for, with theirs: around a part, what all its processes spent, which on a loaded
    machine says more than its wall-clock rate."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def world_scan_us(n: int, beams: int, repeat: int = 200) -> float:
    """[us] the world's own work for the scans of one tick, in this process: World.scan and
    Scan.encode for each of the wedge's n robots (what any delivery pays)."""
    from protocol import messages
    from world.physics import World
    from world.scenario import parse_scenario

    sc = parse_scenario(wedge_scenario(n, 10, beams))
    world = World(sc)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for k in range(repeat):
            for r in sc.robots:
                s = r.scanner
                messages.Scan(
                    robot=r.id,
                    k=k,
                    t=k * 0.1,
                    angle_min=s.angle_min,
                    angle_increment=s.angle_increment,
                    range_max=s.range_max,
                    ranges=world.scan(r.id),
                ).encode(check=False)
        best = min(best, (time.perf_counter() - t0) / repeat)
    return 1e6 * best


def bench_scanner(ns, listen_of) -> int:
    """The system run with every robot's scanner off and on: ticks/s, the scans' cost per
    tick and their log bytes per robot and tick; the world's own work for them; and the wire
    floor (with the recorder) delivering them on each robot's own key or in the tick's bundle
    (medians over --repeat)."""
    global SCANS
    print(
        f"lockstep, 10 Hz control, 100 Hz physics, {ns.ticks} ticks; {os.cpu_count()} cores; "
        f"{ns.transport} transport; scanner: {ns.scanner} beams, full turn, 10 m, on every "
        f"robot; medians of {ns.repeat}; load average {os.getloadavg()[0]:.1f} at the start"
    )
    print(
        "system: formation run, scanner off / on; world scan: World.scan + Scan.encode of "
        "every robot, one tick, in-process; floor: the wire floor (peers, recorder) with no "
        "scan / each robot's on its own key / all in the tick's bundle"
    )
    print(
        f"{'N':>3} {'off ticks/s':>12} {'on ticks/s':>11} {'cost/tick':>10} "
        f"{'world scan':>11} {'B/robot-tick':>13} {'floor none':>11} {'own key':>8} "
        f"{'bundle':>7} {'own cost':>9} {'bundle cost':>12}"
    )
    rows = []
    with tempfile.TemporaryDirectory() as td:
        for n in ns.n:
            off, on = [], []
            floors: dict[str, list[float]] = {"": [], "own": [], "bundle": []}
            listen = listen_of(n, ns.ticks, Path(td))
            for _ in range(ns.repeat):
                for beams, into in ((0, off), (ns.scanner, on)):
                    cpu = children_cpu_s()
                    res = bench_system(n, ns.ticks, Path(td), beams)
                    res["cpu_s"] = children_cpu_s() - cpu
                    if "error" in res:
                        print(f"{n:>3} scanner {beams} beams failed: {res['error']}")
                        return 1
                    into.append(res)
                for mode, into_f in floors.items():
                    if mode == "bundle" and n + 1 > 16:  # protocol.bundle.MAX_FRAMES
                        continue
                    SCANS = (mode, ns.scanner)
                    cpu = children_cpu_s()
                    res = bench_floor(n, ns.ticks, listen)
                    res["cpu_s"] = children_cpu_s() - cpu
                    SCANS = ("", 0)
                    if "error" in res:
                        print(f"{n:>3} floor {mode or 'none'} failed: {res['error']}")
                        return 1
                    into_f.append((res["ticks_per_s"], res["cpu_s"]))
            med = statistics.median
            tps_off = med(r["ticks_per_s"] for r in off)
            tps_on = med(r["ticks_per_s"] for r in on)
            log_off = med(r["log_bytes"] for r in off)
            log_on = med(r["log_bytes"] for r in on)
            f = {m: med(x for x, _ in v) if v else math.nan for m, v in floors.items()}
            # [us] CPU of all the part's processes per tick (process start included in each)
            fc = {
                m: 1e6 * med(c for _, c in v) / ns.ticks if v else math.nan
                for m, v in floors.items()
            }
            cpu_off = 1e6 * med(r["cpu_s"] for r in off) / ns.ticks
            cpu_on = 1e6 * med(r["cpu_s"] for r in on) / ns.ticks
            ticks = ns.ticks + 1  # ticks 0..K, each with its scans
            row = {
                "n": n,
                "beams": ns.scanner,
                "repeat": ns.repeat,
                "ticks_per_s_off": tps_off,
                "ticks_per_s_on": tps_on,
                "cost_per_tick_us": 1e6 * (1.0 / tps_on - 1.0 / tps_off),
                "world_scan_us": world_scan_us(n, ns.scanner),
                "log_bytes_off": log_off,
                "log_bytes_on": log_on,
                "log_bytes_per_robot_tick": (log_on - log_off) / (n * ticks),
                "floor_ticks_per_s": {m or "none": v for m, v in f.items()},
                "floor_own_cost_us": 1e6 * (1.0 / f["own"] - 1.0 / f[""]),
                "floor_bundle_cost_us": 1e6 * (1.0 / f["bundle"] - 1.0 / f[""]),
                "cpu_per_tick_us_off": cpu_off,
                "cpu_per_tick_us_on": cpu_on,
                "floor_cpu_per_tick_us": {m or "none": v for m, v in fc.items()},
                "runs_off": [r["ticks_per_s"] for r in off],
                "runs_on": [r["ticks_per_s"] for r in on],
            }
            rows.append(row)
            print(
                f"{n:>3} {tps_off:>12.0f} {tps_on:>11.0f} {row['cost_per_tick_us']:>8.0f}us "
                f"{row['world_scan_us']:>9.0f}us {row['log_bytes_per_robot_tick']:>13.0f} "
                f"{f['']:>11.0f} {f['own']:>8.0f} {f['bundle']:>7.0f} "
                f"{row['floor_own_cost_us']:>7.0f}us {row['floor_bundle_cost_us']:>10.0f}us",
                flush=True,
            )
            print(
                f"    CPU of all processes per tick (process start included): system "
                f"off {cpu_off:.0f}us, on {cpu_on:.0f}us (+{cpu_on - cpu_off:.0f}us); floor "
                f"none {fc['']:.0f}us, own key {fc['own']:.0f}us "
                f"(+{fc['own'] - fc['']:.0f}us), bundle {fc['bundle']:.0f}us "
                f"(+{fc['bundle'] - fc['']:.0f}us)",
                flush=True,
            )
    if ns.json:
        print(json.dumps({"bench": "lockstep-scanner", "rows": rows}, indent=2))
    return 0


# -- the bare floor: a world that publishes ticks and waits, trivial agents that answer ---------
# The same wire pattern as the system, with nothing else: the world's session is the router, a
# tick with N poses out, each agent's output (one bundle with its command) back, answered and
# gathered on zenoh's threads (direct callbacks), one wake-up of the world per tick.
def floor_router(port: int):
    """The floor world's session: the router of the floor's run on loopback ``port``."""
    from protocol.session import ZenohSettings, open_session

    listen = (f"tcp/127.0.0.1:{port}",)
    return open_session(ZenohSettings(mode="router", listen=listen, low_latency=LOW_LATENCY))


def floor_world(n: int, ticks: int, port: int, wire: bool) -> None:
    from protocol import bundle, keys, messages
    from protocol.session import direct

    run = f"floor-{n}"
    with floor_router(port) as s:
        import zenoh

        alive = s.liveliness().declare_subscriber(keys.alive_all(run), history=True)
        seen = set()
        deadline = time.monotonic() + 60.0
        while len(seen) < n + wire:  # the agents, and in the wire floor the recorder
            smp = alive.try_recv()
            if smp is None:
                if time.monotonic() > deadline:
                    print(json.dumps({"error": f"{len(seen)}/{n + wire} processes alive"}))
                    return
                time.sleep(0.01)
            elif smp.kind == zenoh.SampleKind.PUT:
                seen.add(str(smp.key_expr))
        cond = threading.Condition()
        state = {"k": -1, "got": 0}

        def on_output(smp) -> None:
            for frame in bundle.unpack(smp.payload.to_bytes()):
                if bundle.kind_of(frame) == "cmd":
                    cmd = messages.Command.decode(frame)
                    with cond:
                        if cmd.k == state["k"]:
                            state["got"] += 1
                            if state["got"] == n:
                                cond.notify()

        sub = s.declare_subscriber(keys.outputs_all(run), direct(on_output))
        pub = s.declare_publisher(keys.clock(run))
        delivery, beams = SCANS
        pub_scan = [s.declare_publisher(keys.scan(run, r)) for r in ids(n)]
        poses = {r: messages.PoseRecord(float(i), 0.0, 0.0, 0.0, 0.0) for i, r in enumerate(ids(n))}
        t0 = time.monotonic()
        for k in range(ticks):
            with cond:
                state["k"], state["got"] = k, 0
            tick = messages.Tick(k=k, t=k * 0.1, poses=poses).encode(check=False)
            if delivery == "own":  # each robot's scan on its own key, just before the tick
                for p, scan in zip(pub_scan, floor_scans(n, k, beams), strict=True):
                    p.put(scan)
            elif delivery == "bundle":  # the tick and every robot's scan in one put
                tick = bundle.pack([tick, *floor_scans(n, k, beams)])
            pub.put(tick)
            with cond:
                if not cond.wait_for(lambda: state["got"] == n, 10.0):
                    print(json.dumps({"error": f"tick {k}: {state['got']}/{n} commands"}))
                    return
        wall = time.monotonic() - t0
        pub.put(messages.Tick(k=ticks, t=ticks * 0.1, poses=poses).encode())
        sub.undeclare()
        print(json.dumps({"ticks_per_s": ticks / wall}), flush=True)


# -- the raw floor: the same loop with 8-byte payloads and no codec ---------------------------
def raw_world(n: int, ticks: int, port: int) -> None:
    from protocol.session import direct

    run = f"raw-{n}"
    with floor_router(port) as s:
        alive = s.liveliness().declare_subscriber(f"{run}/alive/*", history=True)
        seen: set[str] = set()
        while len(seen) < n:
            smp = alive.recv()
            seen.add(str(smp.key_expr))
        cond = threading.Condition()
        state = {"k": -1, "got": 0}

        def on_output(smp) -> None:
            k = int.from_bytes(smp.payload.to_bytes(), "big")
            with cond:
                if k == state["k"]:
                    state["got"] += 1
                    if state["got"] == n:
                        cond.notify()

        sub = s.declare_subscriber(f"{run}/out/*", direct(on_output))
        pub = s.declare_publisher(f"{run}/tick")
        t0 = time.monotonic()
        for k in range(ticks):
            with cond:
                state["k"], state["got"] = k, 0
            pub.put(k.to_bytes(8, "big"))
            with cond:
                if not cond.wait_for(lambda: state["got"] == n, 10.0):
                    print(json.dumps({"error": f"tick {k}: {state['got']}/{n} answers"}))
                    return
        wall = time.monotonic() - t0
        pub.put(ticks.to_bytes(8, "big"))
        sub.undeclare()
        print(json.dumps({"ticks_per_s": ticks / wall}), flush=True)


def raw_agent(ident: str, n: int, port: int, ticks: int) -> None:
    from protocol.session import direct

    run = f"raw-{n}"
    done = threading.Event()
    with floor_client(port) as s:
        pub = s.declare_publisher(f"{run}/out/{ident}")

        def on_tick(smp) -> None:
            payload = smp.payload.to_bytes()
            if int.from_bytes(payload, "big") >= ticks:
                done.set()
            else:
                pub.put(payload)

        sub = s.declare_subscriber(f"{run}/tick", direct(on_tick))
        tok = s.liveliness().declare_token(f"{run}/alive/{ident}")
        done.wait(120)
        tok.undeclare()
        sub.undeclare()


def collect(world: subprocess.Popen, procs: list[subprocess.Popen]) -> dict:
    """The floor world's result (its last line of output); its clients then get 5 s to end."""
    out, _ = world.communicate(timeout=300)
    for a in procs:
        try:
            a.wait(timeout=5)
        except subprocess.TimeoutExpired:
            a.kill()
    return json.loads(out.strip().splitlines()[-1])


def part(*argv: str) -> list[str]:
    """The command line of a floor's process: this script, in this run's transport."""
    transport = "low-latency" if LOW_LATENCY else "batched"
    extra = ["--scan-delivery", f"{SCANS[0]}:{SCANS[1]}"] if SCANS[0] else []
    return [PY, str(Path(__file__).resolve()), *argv, "--transport", transport, *extra]


def floor_scans(n: int, k: int, beams: int) -> list[bytes]:
    """The scans of tick k of the wire floor's robots: what the world encodes in the system
    (a few returns among range_max, at the sensor's 0.1 mm resolution)."""
    from protocol import messages

    ranges = tuple(
        3.0 + 0.0001 * ((7 * i + k) % 9973) if i % 8 == 0 else 10.0 for i in range(beams)
    )
    return [
        messages.Scan(
            robot=r,
            k=k,
            t=k * 0.1,
            angle_min=-math.pi,
            angle_increment=2 * math.pi / beams,
            range_max=10.0,
            ranges=ranges,
        ).encode(check=False)
        for r in ids(n)
    ]


def bench_raw(n: int, ticks: int) -> dict:
    port = free_port()
    w = subprocess.Popen(
        part("--raw-world", str(n), str(ticks), str(port)),
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    procs = [
        subprocess.Popen(part("--raw-agent", r, str(n), str(port), str(ticks)), cwd=ROOT)
        for r in ids(n)
    ]
    return collect(w, procs)


def floor_client(port: int):
    """A client session of the floor's router, with the system's client runtime, retried like
    the CLI's: the router may not listen yet, or turn some of many clients away."""
    import zenoh

    from protocol.session import ZenohSettings, open_session, use_client_runtime

    settings = ZenohSettings(
        mode="client", connect=(f"tcp/127.0.0.1:{port}",), low_latency=LOW_LATENCY
    )
    use_client_runtime(settings)
    deadline = time.monotonic() + 30.0
    while True:
        try:
            return open_session(settings)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def floor_agent(ident: str, n: int, port: int, ticks: int, listen: tuple[str, ...]) -> None:
    """A trivial agent: answers tick k with one output (its state and command) as soon as it
    holds the tick-(k-1) output of every peer in ``listen`` (none in the bare floor)."""
    from protocol import bundle, keys, messages
    from protocol.session import direct

    run = f"floor-{n}"
    done = threading.Event()
    session = floor_client(port)
    lock = threading.Lock()
    newest = dict.fromkeys(listen, -1)  # peer -> newest tick of an output held
    waiting: list = []  # the tick not yet answered, if its peer outputs are not all held

    with session as s:
        pub = s.declare_publisher(keys.output(run, ident))

        def answer(tick) -> bytes:
            state = messages.PeerState(
                src=ident, k=tick.k, t=tick.t, x=0.0, y=0.0, yaw=0.0, v=0.1, omega=0.0
            )
            cmd = messages.Command(src=ident, k=tick.k, t=tick.t, v=0.1, omega=0.0)
            return bundle.pack([state.encode(check=False), cmd.encode(check=False)])

        delivery = SCANS[0]
        index = ids(n).index(ident)
        scan_k = [-1]  # the tick of the newest scan held

        def ready(k: int) -> bool:
            if delivery == "own" and k < ticks and scan_k[0] != k:
                return False
            return k == 0 or all(v >= k - 1 for v in newest.values())

        def on_tick(smp) -> None:
            raw = smp.payload.to_bytes()
            if delivery == "bundle" and raw[:3] == bundle.MAGIC:
                frames = bundle.unpack(raw)
                raw = frames[0]
                scan = messages.Scan.decode(frames[1 + index])  # its own, by its index
                assert scan.robot == ident
            tick = messages.Tick.decode(raw)
            if tick.k >= ticks:
                done.set()
                return
            with lock:
                if not ready(tick.k):
                    waiting[:] = [tick]
                    return
            pub.put(answer(tick))

        def on_scan(smp) -> None:
            scan = messages.Scan.decode(smp.payload.to_bytes())
            with lock:
                scan_k[0] = scan.k
                tick = waiting[0] if waiting and ready(waiting[0].k) else None
                if tick is not None:
                    waiting.clear()
            if tick is not None:
                pub.put(answer(tick))

        def on_peer(smp, src: str) -> None:
            k = -1
            for frame in bundle.unpack(smp.payload.to_bytes()):
                if bundle.kind_of(frame) == "peer":
                    k = messages.PeerState.decode(frame).k
            if k < 0:
                return
            with lock:
                newest[src] = max(newest[src], k)
                tick = waiting[0] if waiting and ready(waiting[0].k) else None
                if tick is not None:
                    waiting.clear()
            if tick is not None:
                pub.put(answer(tick))

        subs = [
            s.declare_subscriber(
                keys.output(run, src), direct(lambda smp, src=src: on_peer(smp, src))
            )
            for src in listen
        ]
        if delivery == "own":
            subs.append(s.declare_subscriber(keys.scan(run, ident), direct(on_scan)))
        subs.append(s.declare_subscriber(keys.clock(run), direct(on_tick)))
        tok = s.liveliness().declare_token(keys.alive(run, "agent", ident))
        done.wait(120)
        tok.undeclare()
        for sub in subs:
            sub.undeclare()


def floor_recorder(n: int, port: int) -> None:
    """A trivial recorder: takes every message of the run as the recorder does (zenoh's FIFO
    channel, drained every 20 ms) and drops it; ends 1 s after the last one."""
    import zenoh

    from protocol import keys

    run = f"floor-{n}"
    with floor_client(port) as s:
        sub = s.declare_subscriber(keys.everything(run), zenoh.handlers.FifoChannel(1 << 16))
        tok = s.liveliness().declare_token(keys.alive(run, "recorder", "recorder"))
        got, last = 0, time.monotonic()
        while got == 0 or time.monotonic() - last < 1.0:
            while (sample := sub.try_recv()) is not None:
                sample.payload.to_bytes()
                got += 1
                last = time.monotonic()
            if time.monotonic() - last > 120.0:
                break
            time.sleep(0.02)
        tok.undeclare()
        sub.undeclare()


def ids(n: int) -> list[str]:
    """The robots of the wedge scenario: the leader and n-1 followers."""
    return ["leader"] + [f"f{i}" for i in range(1, n)]


def listened(n: int, ticks: int, tmp: Path) -> dict[str, tuple[str, ...]]:
    """Who listens to whom in the system's run of the wedge: the real agents' own choice."""
    from agents.agent import Agent, AgentConfig
    from world.scenario import load_scenario

    sc_path = tmp / f"bench-{n}.toml"
    sc_path.write_text(wedge_scenario(n, ticks))
    sc = load_scenario(str(sc_path))
    return {r: Agent(AgentConfig(scenario=sc, robot=r, run_id="x")).listen for r in ids(n)}


def bench_floor(n: int, ticks: int, listen: dict[str, tuple[str, ...]] | None = None) -> dict:
    """The bare floor, or with ``listen`` (who listens to whom) the wire floor."""
    port = free_port()
    wire = listen is not None
    w = subprocess.Popen(
        part("--floor-world", str(n), str(ticks), str(port), str(int(wire))),
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    procs = [
        subprocess.Popen(
            part("--floor-agent", r, str(n), str(port), str(ticks), ",".join(listen[r]))
            if wire
            else part("--floor-agent", r, str(n), str(port), str(ticks), ""),
            cwd=ROOT,
        )
        for r in ids(n)
    ]
    if wire:
        procs.append(subprocess.Popen(part("--floor-recorder", str(n), str(port)), cwd=ROOT))
    return collect(w, procs)


def format_row(label: str, row: tuple) -> str:
    """One line of the table: (system ticks/s, sim s per wall s, the recorder's lag [s], floor,
    wire floor and raw floor ticks/s, peak RSS of an agent, the world, the recorder and in all)."""
    sys_t, sim, lag, floor_t, wire_t, raw_t, agent, world, rec, total = row
    return (
        f"{label:>3} {sys_t:>9.0f} {sim:>12.1f}x {lag:>8.2f} {floor_t:>14.0f} "
        f"{sys_t / floor_t:>6.2f} {wire_t:>13.0f} {sys_t / wire_t:>9.2f} "
        f"{wire_t / floor_t:>11.2f} {raw_t:>12.0f} "
        f"{agent:>9.1f} {world:>9.1f} {rec:>7.1f} {total:>9.1f}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, nargs="+", default=[3, 8, 16, 32])
    ap.add_argument("--ticks", type=int, default=1000, help="control ticks per measurement")
    ap.add_argument(
        "--repeat", type=int, default=1, help="measurements per N (then also their median)"
    )
    ap.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default=TRANSPORTS[0],
        help="zenoh transport of the system and the floors (default: the project's, batched)",
    )
    ap.add_argument(
        "--scanner",
        type=int,
        default=0,
        metavar="BEAMS",
        help="compare the system run with every robot's scanner of BEAMS beams off and on",
    )
    ap.add_argument("--json", action="store_true", help="with --scanner: the rows as JSON too")
    ap.add_argument("--scan-delivery", default=":0", help=argparse.SUPPRESS)
    ap.add_argument("--floor-world", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--floor-agent", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--floor-recorder", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--raw-world", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--raw-agent", nargs=4, help=argparse.SUPPRESS)
    ns = ap.parse_args()
    global LOW_LATENCY, SCANS
    LOW_LATENCY = ns.transport == "low-latency"
    mode, _, beams = ns.scan_delivery.partition(":")
    SCANS = (mode, int(beams))
    if not 0 <= ns.scanner <= 1024:
        ap.error(f"--scanner: expected 1 to 1024 beams, got {ns.scanner}")
    if ns.scanner:
        return bench_scanner(ns, listened)
    if ns.floor_world:
        n, ticks, port, wire = (int(x) for x in ns.floor_world)
        floor_world(n, ticks, port, bool(wire))
        return 0
    if ns.floor_agent:
        a = ns.floor_agent
        floor_agent(a[0], int(a[1]), int(a[2]), int(a[3]), tuple(x for x in a[4].split(",") if x))
        return 0
    if ns.raw_world:
        raw_world(*(int(x) for x in ns.raw_world))
        return 0
    if ns.raw_agent:
        a = ns.raw_agent
        raw_agent(a[0], int(a[1]), int(a[2]), int(a[3]))
        return 0
    if ns.floor_recorder:
        floor_recorder(int(ns.floor_recorder[0]), int(ns.floor_recorder[1]))
        return 0
    print(
        f"lockstep, 10 Hz control, 100 Hz physics, {ns.ticks} ticks; {os.cpu_count()} cores; "
        f"{ns.transport} transport"
    )
    print(
        "ratio = system / floor (the target); wire = the floor with the system's messages; "
        "raw = the floor without the codec; rec lag [s] = from the world's last tick to the "
        "recorder's last write (its 0.3 s quiet wait included)"
    )
    hdr = (
        f"{'N':>3} {'ticks/s':>9} {'sim s/wall s':>13} {'rec lag':>8} {'floor ticks/s':>14} "
        f"{'ratio':>6} "
        f"{'wire ticks/s':>13} {'sys/wire':>9} {'wire/floor':>11} {'raw ticks/s':>12} "
        f"{'agent MB':>9} {'world MB':>9} {'rec MB':>7} {'total MB':>9}"
    )
    print(hdr)
    nan = float("nan")
    with tempfile.TemporaryDirectory() as td:
        for n in ns.n:
            listen = listened(n, ns.ticks, Path(td))
            rows = []
            for _ in range(ns.repeat):
                s = bench_system(n, ns.ticks, Path(td))
                f = bench_floor(n, ns.ticks)
                wf = bench_floor(n, ns.ticks, listen)
                raw = bench_raw(n, ns.ticks)
                results = (("system run", s), ("floor", f), ("wire floor", wf), ("raw floor", raw))
                for name, res in results:
                    if "error" in res:
                        print(f"{n:>3} {name} failed: {res['error']}")
                if "error" in s:
                    continue
                r = s["rss_mb"]
                rows.append(
                    (
                        s["ticks_per_s"],
                        s["sim_per_wall"],
                        nan if s["recorder_lag_s"] is None else s["recorder_lag_s"],
                        f.get("ticks_per_s", nan),
                        wf.get("ticks_per_s", nan),
                        raw.get("ticks_per_s", nan),
                        r["agent_max"],
                        r["world"],
                        r["recorder"],
                        r["total"],
                    )
                )
                print(format_row(str(n), rows[-1]), flush=True)
            if len(rows) > 1:
                med = tuple(statistics.median(col) for col in zip(*rows, strict=True))
                print(format_row("med", med), flush=True)
        walls = []
        for _ in range(ns.repeat):
            t0 = time.monotonic()
            out = Path(td) / "paper"
            r = subprocess.run(
                [PY, "-m", "formation.cli", "run", "paper-triangle", "--out", str(out), "--quiet"],
                capture_output=True,
                text=True,
                cwd=ROOT,
            )
            walls.append(time.monotonic() - t0)
            print(
                "formation run paper-triangle (200 s at T = 1 s), end to end: "
                f"{walls[-1]:.2f} s wall (exit {r.returncode})",
                flush=True,
            )
        if len(walls) > 1:
            print(
                f"paper-triangle end to end, median of {len(walls)}: "
                f"{statistics.median(walls):.2f} s"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Lockstep throughput of the whole system against bare zenoh floors, and what it costs.

For N = 3, 8, 16, 32 robots at 10 Hz control and 100 Hz physics, lockstep, in one run:
- ``system``: ``formation run`` of a generated wedge scenario (world with pymunk, recorder
  writing MCAP, one agent process per robot running the paper's law): ticks per second of the
  world's loop and simulated seconds per wall second (x real time; process start excluded), in
  each zenoh topology of ``--topology`` side by side (``router``: every message through the
  world's process, the run's router; ``peer``: every process a peer, linked directly);
- ``floor``: a bare zenoh lockstep loop: a world process publishes a tick with N poses and waits
  for N commands; N trivial agents answer each tick from a callback;
- ``wire floor``: the same trivial loop with the system's own message pattern: each follower
  also listens to the outputs of the peers the real agent listens to (its leader and nearest
  neighbours) and answers tick k only once it holds their tick-(k-1) outputs, and a trivial
  recorder takes every message of the run and drops it. ``system / wire`` is then the cost of
  what the system computes (law, physics, codec, log); ``wire / floor`` the cost of the
  decentralized design's extra messages; and the wire floor again with ``--frames`` E more
  status frames in every agent's output gives what one frame of an output costs the tick;
- ``raw floor``: the bare loop without the project's codec: an 8-byte tick out, 8 bytes back
  from each of N trivial agents; what zenoh and N+1 Python processes alone allow here;
- the recorder's lag: from the world's end (its line once the last tick was answered) to the
  recorder's own line that it has written that tick; peak RSS and CPU time per kind of process.
Then ``formation run paper-triangle`` (200 s at T = 1 s) and ``formation sweep`` of one cell of
it, end to end, process start included. The load average is kept with every measurement (the
machine may be shared: compare the ratios within one run).

With ``--scanner BEAMS``: the system run only, each N with every robot's range scanner off
and on (``[robots.scanner] beams = BEAMS``, alternating, ``--repeat`` times each): ticks per
second, the world loop's cost of the scans per tick, and what the scans add to the MCAP log
per robot and tick; ``--json`` prints the rows as JSON too.

Every part runs on one zenoh transport (``--transport``, the project's default: batched), with
no publisher express, as in the system (protocol/session.py). ``--json PATH`` writes every
figure (per N: each measurement and the median); the README's table is made from it
(tools/figures.py, block ``lockstep``). The floors' processes are in bench/lockstep_floor.py.

    python bench/bench_lockstep.py [--n 3 8 16 32] [--ticks 1000] [--repeat 1]
                                   [--transport batched|low-latency] [--topology router peer]
                                   [--frames 3] [--json PATH|-]
    python bench/bench_lockstep.py --scanner 64 [--n 3] [--repeat 3] [--json PATH|-]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation.world.recorder import ENV_DERIVE  # noqa: E402

from bench.lockstep_floor import (  # noqa: E402  (the floors: bench/lockstep_floor.py)
    PART,
    bench_floor,
    bench_raw,
    children_cpu_s,
    floor_agent,
    floor_recorder,
    floor_world,
    ids,
    raw_agent,
    raw_world,
)

PY = sys.executable
TRANSPORTS = ("batched", "low-latency")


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
    """[s wall] from the world's end (its log line once the last tick was answered) to the
    recorder's own line saying it has written that tick (world/recorder.py): how far the log
    lagged behind the run. Both are logging timestamps of one machine's clock (1 ms)."""
    done = re.search(r"^.*done at t=.*$", world_log, re.M)
    end = re.search(r"^.*the last tick k=\d+ .* is written$", recorder_log, re.M)
    return stamp(end.group(0)) - stamp(done.group(0)) if done and end else None


def cpu_s(log_text: str) -> float | None:
    """The process's CPU time [s] (user + system), from its exit line (formation/cli.py)."""
    m = re.findall(r"cpu_s=([0-9.]+)", log_text)
    return float(m[-1]) if m else None


def peak_rss_mb(log_text: str) -> float | None:
    m = re.findall(r"peak_rss_mb=([0-9.]+)", log_text)
    return float(m[-1]) if m else None


def bench_system(
    n: int,
    ticks: int,
    tmp: Path,
    topology: str = "router",
    derive: str = "tick",
    beams: int = 0,
) -> dict:
    """``formation run`` of the wedge of ``n`` robots in ``topology`` (router or peer), its
    recorder doing the derived channels' work per tick or in batches (``derive``), every robot
    with a scanner of ``beams`` beams (0: none)."""
    sc = tmp / f"bench-{n}.toml"
    sc.write_text(
        wedge_scenario(n, ticks, beams)
        + f"[zenoh]\nlow_latency = {str(PART.low_latency).lower()}\n"
    )
    out = tmp / f"run-{n}-{topology}-{derive}-{beams}"
    if out.exists():
        shutil.rmtree(out)
    t0 = time.monotonic()
    r = subprocess.run(
        [PY, "-m", "formation.cli", "run", str(sc), "--out", str(out), "--quiet", "--force"]
        + ["--topology", topology],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, ENV_DERIVE: derive},
    )
    total = time.monotonic() - t0
    world_log = (out / "logs" / "world.log").read_text()
    m = re.search(r"done at t=([0-9.]+) s after ([0-9.]+) s wall", world_log)
    if r.returncode != 0 or not m:
        return {"n": n, "error": (r.stderr or world_log)[-400:]}
    sim, wall = float(m.group(1)), float(m.group(2))
    recorder_log = (out / "logs" / "recorder.log").read_text()
    agent_logs = [(out / "logs" / f"{rid}.log").read_text() for rid in ids(n)]
    agents = [a for a in (peak_rss_mb(t) for t in agent_logs) if a is not None]
    rss = {"world": peak_rss_mb(world_log), "recorder": peak_rss_mb(recorder_log)}
    rss["agent_max"] = max(agents)
    rss["agent_median"] = statistics.median(agents)
    rss["total"] = rss["world"] + rss["recorder"] + sum(agents)
    cpu = {"world": cpu_s(world_log), "recorder": cpu_s(recorder_log)}
    cpu["agents"] = sum(c for c in (cpu_s(t) for t in agent_logs) if c is not None)
    return {
        "n": n,
        "topology": topology,
        "recorder": derive,
        "ticks": ticks,
        "ticks_per_s": ticks / wall,
        "sim_per_wall": sim / wall,
        "wall_loop_s": wall,
        "wall_total_s": total,
        "recorder_lag_s": recorder_lag(world_log, recorder_log),
        "rss_mb": rss,
        "log_bytes": (out / "run.mcap").stat().st_size,
        "cpu_s": cpu,
    }


def world_scan_us(n: int, beams: int, repeat: int = 200) -> float:
    """[us] the world's own work for the scans of one tick, in this process: World.scan and
    Scan.encode for each of the wedge's n robots (what any delivery pays)."""
    from formation.protocol import messages
    from formation.world.physics import World
    from formation.world.scenario import parse_scenario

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
                    res = bench_system(n, ns.ticks, Path(td), beams=beams)
                    res["cpu_s"] = children_cpu_s() - cpu
                    if "error" in res:
                        print(f"{n:>3} scanner {beams} beams failed: {res['error']}")
                        return 1
                    into.append(res)
                for mode, into_f in floors.items():
                    if mode == "bundle" and n + 1 > 16:  # protocol.bundle.MAX_FRAMES
                        continue
                    PART.scans = (mode, ns.scanner)
                    cpu = children_cpu_s()
                    res = bench_floor(n, ns.ticks, listen)
                    res["cpu_s"] = children_cpu_s() - cpu
                    PART.scans = ("", 0)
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
        doc = json.dumps({"bench": "lockstep-scanner", "rows": rows}, indent=2)
        if ns.json == "-":
            print(doc)
        else:
            Path(ns.json).write_text(doc + "\n")
    return 0


def listened(n: int, ticks: int, tmp: Path) -> dict[str, tuple[str, ...]]:
    """Who listens to whom in the system's run of the wedge: the real agents' own choice."""
    from formation.agents.agent import Agent, AgentConfig
    from formation.world.scenario import load_scenario

    sc_path = tmp / f"bench-{n}.toml"
    sc_path.write_text(wedge_scenario(n, ticks))
    sc = load_scenario(str(sc_path))
    return {r: Agent(AgentConfig(scenario=sc, robot=r, run_id="x")).listen for r in ids(n)}


def figures(run: dict, extra: int) -> dict:
    """The figures of one measurement of one N (the issue's table, per topology): ticks/s and
    times real time of the system, the three floors and their ratios, the recorder's lag,
    peak RSS and CPU per kind of process, and what a frame of every agent's output costs."""
    nan = float("nan")
    floor = run["floor"].get("ticks_per_s", nan)
    wire = run["wire_floor"].get("ticks_per_s", nan)
    raw = run["raw_floor"].get("ticks_per_s", nan)
    out: dict = {
        # [ms] CPU of all the floor's processes per tick (process start included)
        "floor_cpu_ms_per_tick": run["floor"].get("cpu_ms_per_tick", nan),
        "wire_floor_cpu_ms_per_tick": run["wire_floor"].get("cpu_ms_per_tick", nan),
        "raw_floor_cpu_ms_per_tick": run["raw_floor"].get("cpu_ms_per_tick", nan),
        "floor_ticks_per_s": floor,
        "wire_floor_ticks_per_s": wire,
        "raw_floor_ticks_per_s": raw,
        "floor_raw": floor / raw,
        "wire_floor": wire / floor,
        "system": {},
    }
    for topology, s in run["system"].items():
        if "error" in s:
            continue
        t = s["ticks_per_s"]
        out["system"][topology] = {
            "ticks_per_s": t,
            "x_real_time": s["sim_per_wall"],
            "system_raw": t / raw,
            "system_floor": t / floor,
            "system_wire": t / wire,
            "recorder_lag_s": nan if s["recorder_lag_s"] is None else s["recorder_lag_s"],
            "wall_total_s": s["wall_total_s"],
            "rss_mb": s["rss_mb"],
            "cpu_s": s["cpu_s"],
            # [ms] CPU of every process of the run per tick (process start included): what the
            # machine spends, less dependent on its load than the ticks/s
            "cpu_ms_per_tick": 1e3 * sum(v or 0.0 for v in s["cpu_s"].values()) / s["ticks"],
        }
    if extra and "wire_floor_frames" in run:
        more = run["wire_floor_frames"].get("ticks_per_s", nan)
        out["wire_floor_frames_ticks_per_s"] = more
        out["extra_frames"] = extra
        # [µs of the tick] one more frame in every agent's output, and per frame sent
        out["frame_cost_us"] = (1.0 / more - 1.0 / wire) * 1e6 / extra
        out["frame_cost_us_per_agent"] = out["frame_cost_us"] / run["n"]
        # [µs] the same in CPU time (all processes), less dependent on the machine's load
        cpu = run["wire_floor_frames"].get("cpu_ms_per_tick", nan)
        out["wire_floor_frames_cpu_ms_per_tick"] = cpu
        out["frame_cpu_us"] = (cpu - out["wire_floor_cpu_ms_per_tick"]) * 1e3 / extra
        out["frame_cpu_us_per_agent"] = out["frame_cpu_us"] / run["n"]
    return out


def median_of(rows: list) -> object:
    """The element-wise median of equally shaped figures (dicts of numbers, nested)."""
    first = rows[0]
    if isinstance(first, dict):
        return {k: median_of([r[k] for r in rows if k in r]) for k in first}
    if isinstance(first, int | float) and not isinstance(first, bool):
        vals = [r for r in rows if isinstance(r, int | float) and r == r]
        return statistics.median(vals) if vals else float("nan")
    return first


def argv_shown(argv: list[str]) -> list[str]:
    """The bench's arguments without ``--json PATH`` (where the figures went, not what)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--json":
            skip = True
        elif not a.startswith("--json="):
            out.append(a)
    return out


def finite(obj: object) -> object:
    """``obj`` with every NaN (a figure not measured) as None: JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite(v) for v in obj]
    return None if isinstance(obj, float) and obj != obj else obj


def format_row(label: str, f: dict, topology: str) -> str:
    """One line of the table: the system in ``topology`` against the floors of its run."""
    s = f["system"].get(topology)
    if s is None:
        return f"{label:>3} {topology:>12} failed"
    r = s["rss_mb"]
    return (
        f"{label:>3} {topology:>12} {s['ticks_per_s']:>8.0f} {s['x_real_time']:>7.1f}x "
        f"{s['recorder_lag_s']:>7.2f} {f['floor_ticks_per_s']:>7.0f} "
        f"{f['wire_floor_ticks_per_s']:>7.0f} {f['raw_floor_ticks_per_s']:>7.0f} "
        f"{s['system_raw']:>7.2f} {f['floor_raw']:>7.2f} {f['wire_floor']:>7.2f} "
        f"{s['system_wire']:>7.2f} {r['agent_max']:>7.1f} {r['world']:>7.1f} "
        f"{r['recorder']:>7.1f} {r['total']:>8.1f} {s['cpu_ms_per_tick']:>7.2f}"
    )


HEADER = (
    f"{'N':>3} {'system':>12} {'ticks/s':>8} {'x real':>8} {'rec lag':>7} {'floor':>7} "
    f"{'wire':>7} {'raw':>7} {'sys/raw':>7} {'flr/raw':>7} {'wir/flr':>7} {'sys/wir':>7} "
    f"{'agentMB':>7} {'worldMB':>7} {'recMB':>7} {'totalMB':>8} {'cpu ms':>7}"
)


def timed(argv: list[str]) -> dict:
    """Wall time [s] and exit code of a ``formation`` command, process start included."""
    t0 = time.monotonic()
    r = subprocess.run([PY, "-m", "formation.cli", *argv], capture_output=True, text=True, cwd=ROOT)
    return {"wall_s": time.monotonic() - t0, "exit": r.returncode}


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
    ap.add_argument("--scan-delivery", default=":0", help=argparse.SUPPRESS)
    ap.add_argument(
        "--topology",
        nargs="+",
        choices=("router", "peer"),
        default=["router", "peer"],
        help="the system's zenoh topologies, measured side by side (formation run --topology; "
        "default: both)",
    )
    ap.add_argument(
        "--recorder",
        nargs="+",
        choices=("tick", "batch"),
        default=["tick", "batch"],
        help="the recorder's derived work per tick or in batches (world/recorder_derive.py), "
        "measured side by side in the first topology (default: both)",
    )
    ap.add_argument(
        "--frames",
        type=int,
        default=3,
        metavar="E",
        help="also the wire floor with E more status frames in every agent's output, for what "
        "a frame costs the tick (0: not measured; default 3)",
    )
    ap.add_argument(
        "--json",
        metavar="PATH",
        help="also write every figure as JSON to PATH ('-': stdout, the table then on stderr)",
    )
    ap.add_argument("--floor-world", nargs=4, help=argparse.SUPPRESS)
    ap.add_argument("--floor-agent", nargs=6, help=argparse.SUPPRESS)
    ap.add_argument("--floor-recorder", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--raw-world", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--raw-agent", nargs=4, help=argparse.SUPPRESS)
    ns = ap.parse_args()
    PART.low_latency = ns.transport == "low-latency"
    mode, _, beams = ns.scan_delivery.partition(":")
    PART.scans = (mode, int(beams))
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
        listen = tuple(x for x in a[4].split(",") if x)
        floor_agent(a[0], int(a[1]), int(a[2]), int(a[3]), listen, int(a[5]))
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
    if ns.frames < 0 or ns.frames > 10:
        print("bench_lockstep.py: error: --frames: E must be in [0, 10]", file=sys.stderr)
        return 2
    text = sys.stderr if ns.json == "-" else sys.stdout
    # the system's variants: each topology with the default recorder, then the other
    # recorder modes in the first topology
    variants = [(t, ns.recorder[0]) for t in ns.topology]
    variants += [(ns.topology[0], d) for d in ns.recorder[1:]]
    names = [f"{t}/{d}" for t, d in variants]

    def say(line: str) -> None:
        print(line, file=text, flush=True)

    doc: dict = {
        "bench": "lockstep",
        "command": " ".join(["python bench/bench_lockstep.py", *argv_shown(sys.argv[1:])]),
        "ticks": ns.ticks,
        "repeat": ns.repeat,
        "transport": ns.transport,
        "topologies": ns.topology,
        "variants": variants,
        "cores": os.cpu_count(),
        "control_period_s": 0.1,
        "physics_rate_hz": 100.0,
        "load_average_start": list(os.getloadavg()),
        "results": [],
    }
    say(
        f"lockstep, 10 Hz control, 100 Hz physics, {ns.ticks} ticks; {os.cpu_count()} cores; "
        f"{ns.transport} transport; load average {os.getloadavg()[0]:.2f} at the start"
    )
    say(
        "ticks/s of the world's loop; floor = bare loop with the project's codec, wire = the "
        "floor with the system's messages, raw = 8-byte payloads; rec lag [s] = from the "
        "world's end to the recorder's line that the last tick is written"
    )
    say(HEADER)
    with tempfile.TemporaryDirectory() as td:
        for n in ns.n:
            listen = listened(n, ns.ticks, Path(td))
            entry: dict = {"n": n, "runs": [], "errors": []}
            for i in range(ns.repeat):
                run: dict = {"n": n, "load_average": list(os.getloadavg()), "system": {}}
                # side by side, in turns (the first of a repeat goes last in the next), then
                # the floors of the same measurement
                turn = variants[i % len(variants) :] + variants[: i % len(variants)]
                for topology, derive in turn:
                    res = bench_system(n, ns.ticks, Path(td), topology, derive)
                    run["system"][f"{topology}/{derive}"] = res
                run["system"] = {v: run["system"][v] for v in names}
                run["floor"] = bench_floor(n, ns.ticks)
                run["wire_floor"] = bench_floor(n, ns.ticks, listen)
                if ns.frames:
                    run["wire_floor_frames"] = bench_floor(n, ns.ticks, listen, ns.frames)
                run["raw_floor"] = bench_raw(n, ns.ticks)
                parts = [(f"system {t}", r) for t, r in run["system"].items()]
                parts += [(k, run[k]) for k in ("floor", "wire_floor", "raw_floor")]
                for name, res in parts:
                    if "error" in res:
                        entry["errors"].append(f"{name}: {res['error']}")
                        say(f"{n:>3} {name} failed: {res['error']}")
                f = figures(run, ns.frames)
                f["load_average"] = run["load_average"]
                entry["runs"].append(f)
                for v in names:
                    say(format_row(str(n), f, v))
                if "frame_cost_us" in f:
                    say(
                        f"{n:>3} a frame: wire floor {f['wire_floor_ticks_per_s']:.0f} ticks/s, "
                        f"+{ns.frames} status frames per output "
                        f"{f['wire_floor_frames_ticks_per_s']:.0f}: "
                        f"{f['frame_cost_us']:.0f} µs of the tick per frame in every output "
                        f"({f['frame_cost_us_per_agent']:.1f} µs per frame sent); CPU "
                        f"{f['frame_cpu_us']:.0f} µs per tick "
                        f"({f['frame_cpu_us_per_agent']:.1f} µs per frame sent)"
                    )
            if entry["runs"]:
                entry["median"] = median_of(entry["runs"])
                if len(entry["runs"]) > 1:
                    for v in names:
                        say(format_row("med", entry["median"], v))
            doc["results"].append(entry)
        paper, cells = [], []
        for i in range(ns.repeat):
            out = Path(td) / f"paper-{i}"
            paper.append(timed(["run", "paper-triangle", "--out", str(out), "--quiet"]))
            say(
                "formation run paper-triangle (200 s at T = 1 s), end to end: "
                f"{paper[-1]['wall_s']:.2f} s wall (exit {paper[-1]['exit']})"
            )
            sweep = ["sweep", "paper-triangle", "--latency", "0", "--loss", "0"]
            sweep += ["--compensation", "on", "--seeds", "1", "--out", str(Path(td) / f"sw-{i}")]
            cells.append(timed(sweep))
            say(
                "formation sweep paper-triangle, one cell (latency 0, loss 0, 1 seed), end to "
                f"end: {cells[-1]['wall_s']:.2f} s wall (exit {cells[-1]['exit']})"
            )
        doc["paper_triangle"] = paper
        doc["sweep_cell"] = cells
    doc["load_average_end"] = list(os.getloadavg())
    say(f"load average {doc['load_average_end'][0]:.2f} at the end")
    if ns.json == "-":
        print(json.dumps(finite(doc), indent=1))
    elif ns.json:
        Path(ns.json).write_text(json.dumps(finite(doc), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

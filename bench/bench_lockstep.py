#!/usr/bin/env python3
"""Lockstep throughput of the whole system against a bare zenoh floor, and peak memory.

For N = 3, 8, 16, 32 robots at 10 Hz control and 100 Hz physics, lockstep:
- ``system``: ``formation run`` of a generated wedge scenario (world with pymunk, recorder
  writing MCAP, one agent process per robot running the paper's law): simulated seconds per
  wall second and ticks per second of the world's loop (process start excluded);
- ``floor``: a bare zenoh lockstep loop in the same run: a world process publishes a tick with
  N poses and waits for N commands; N trivial agents answer each tick from a callback;
- peak RSS per kind of process (world, recorder, agent) and in all.
Then ``formation run paper-triangle`` end to end (200 s at T = 1 s), process start included.

    python bench/bench_lockstep.py [--n 3 8 16 32] [--ticks 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from world.launcher import free_port  # noqa: E402

PY = sys.executable


def wedge_scenario(n: int, ticks: int) -> str:
    """A leader and n-1 followers in a wedge, T = 0.1 s, 100 Hz physics."""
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


def peak_rss_mb(log_text: str) -> float | None:
    m = re.findall(r"peak_rss_mb=([0-9.]+)", log_text)
    return float(m[-1]) if m else None


def bench_system(n: int, ticks: int, tmp: Path) -> dict:
    sc = tmp / f"bench-{n}.toml"
    sc.write_text(wedge_scenario(n, ticks))
    out = tmp / f"run-{n}"
    t0 = time.monotonic()
    r = subprocess.run(
        [PY, "-m", "world.cli", "run", str(sc), "--out", str(out), "--quiet"],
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
    rss = {"world": peak_rss_mb(world_log)}
    rss["recorder"] = peak_rss_mb((out / "logs" / "recorder.log").read_text())
    agents = [peak_rss_mb(p.read_text()) for p in (out / "logs").glob("*.log")]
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
        "rss_mb": rss,
    }


# -- the bare floor: a world that publishes ticks and waits, trivial agents that answer ---------
# The same wire pattern as the system, with nothing else: the world's session is the router, a
# tick with N poses out, each agent's output (one bundle with its command) back, answered and
# gathered on zenoh's threads (direct callbacks), one wake-up of the world per tick.
def floor_world(n: int, ticks: int, port: int) -> None:
    from protocol import bundle, keys, messages
    from protocol.session import ZenohSettings, direct, open_session

    run = f"floor-{n}"
    with open_session(ZenohSettings(mode="router", listen=(f"tcp/127.0.0.1:{port}",))) as s:
        import zenoh

        alive = s.liveliness().declare_subscriber(keys.alive_all(run), history=True)
        seen = set()
        while len(seen) < n:
            smp = alive.recv()
            if smp.kind == zenoh.SampleKind.PUT:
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
        pub = s.declare_publisher(keys.clock(run), express=True)
        poses = {f"r{i}": messages.PoseRecord(float(i), 0.0, 0.0, 0.0, 0.0) for i in range(n)}
        t0 = time.monotonic()
        for k in range(ticks):
            with cond:
                state["k"], state["got"] = k, 0
            pub.put(messages.Tick(k=k, t=k * 0.1, poses=poses).encode(check=False))
            with cond:
                if not cond.wait_for(lambda: state["got"] == n, 10.0):
                    print(json.dumps({"error": f"tick {k}: {state['got']}/{n} commands"}))
                    return
        wall = time.monotonic() - t0
        pub.put(messages.Tick(k=ticks, t=ticks * 0.1, poses=poses).encode())
        sub.undeclare()
        print(json.dumps({"ticks_per_s": ticks / wall}), flush=True)


def floor_agent(ident: str, n: int, port: int, ticks: int) -> None:
    from protocol import bundle, keys, messages
    from protocol.session import ZenohSettings, direct, open_session

    run = f"floor-{n}"
    done = threading.Event()
    import zenoh

    deadline = time.monotonic() + 30.0
    while True:  # many clients at once: the router may turn some away; retry like the CLI
        try:
            session = open_session(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    with session as s:
        pub = s.declare_publisher(keys.output(run, ident), express=True)

        def on_tick(smp) -> None:
            tick = messages.Tick.decode(smp.payload.to_bytes())
            if tick.k >= ticks:
                done.set()
                return
            cmd = messages.Command(src=ident, k=tick.k, t=tick.t, v=0.1, omega=0.0)
            pub.put(bundle.pack([cmd.encode(check=False)]))

        sub = s.declare_subscriber(keys.clock(run), direct(on_tick))
        tok = s.liveliness().declare_token(keys.alive(run, "agent", ident))
        done.wait(120)
        tok.undeclare()
        sub.undeclare()


def bench_floor(n: int, ticks: int) -> dict:
    port = free_port()
    me = str(Path(__file__).resolve())
    w = subprocess.Popen(
        [PY, me, "--floor-world", str(n), str(ticks), str(port)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    agents = [
        subprocess.Popen(
            [PY, me, "--floor-agent", f"r{i}", str(n), str(port), str(ticks)], cwd=ROOT
        )
        for i in range(n)
    ]
    out, _ = w.communicate(timeout=300)
    for a in agents:
        try:
            a.wait(timeout=5)
        except subprocess.TimeoutExpired:
            a.kill()
    return json.loads(out.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, nargs="+", default=[3, 8, 16, 32])
    ap.add_argument("--ticks", type=int, default=1000, help="control ticks per measurement")
    ap.add_argument("--floor-world", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--floor-agent", nargs=4, help=argparse.SUPPRESS)
    ns = ap.parse_args()
    if ns.floor_world:
        floor_world(int(ns.floor_world[0]), int(ns.floor_world[1]), int(ns.floor_world[2]))
        return 0
    if ns.floor_agent:
        a = ns.floor_agent
        floor_agent(a[0], int(a[1]), int(a[2]), int(a[3]))
        return 0
    print(f"lockstep, 10 Hz control, 100 Hz physics, {ns.ticks} ticks; {os.cpu_count()} cores")
    hdr = (
        f"{'N':>3} {'ticks/s':>9} {'sim s/wall s':>13} {'floor ticks/s':>14} {'ratio':>6} "
        f"{'agent MB':>9} {'world MB':>9} {'rec MB':>7} {'total MB':>9}"
    )
    print(hdr)
    with tempfile.TemporaryDirectory() as td:
        for n in ns.n:
            s = bench_system(n, ns.ticks, Path(td))
            f = bench_floor(n, ns.ticks)
            if "error" in f:
                print(f"{n:>3} floor failed: {f['error']}")
                f = {"ticks_per_s": float("nan")}
            if "error" in s:
                print(f"{n:>3} system run failed: {s['error']}")
                continue
            r = s["rss_mb"]
            print(
                f"{n:>3} {s['ticks_per_s']:>9.0f} {s['sim_per_wall']:>12.1f}x "
                f"{f['ticks_per_s']:>14.0f} {s['ticks_per_s'] / f['ticks_per_s']:>6.2f} "
                f"{r['agent_max']:>9.1f} {r['world']:>9.1f} {r['recorder']:>7.1f} "
                f"{r['total']:>9.1f}",
                flush=True,
            )
        t0 = time.monotonic()
        out = Path(td) / "paper"
        r = subprocess.run(
            [PY, "-m", "world.cli", "run", "paper-triangle", "--out", str(out), "--quiet"],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        wall = time.monotonic() - t0
        print(
            "formation run paper-triangle (200 s at T = 1 s), end to end: "
            f"{wall:.2f} s wall (exit {r.returncode})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

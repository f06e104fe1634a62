"""The floors of bench/bench_lockstep.py: bare zenoh lockstep loops to hold the system against.

The bare floor (a world that publishes ticks and waits, trivial agents that answer), the wire
floor (the same with the system's message pattern: peers' outputs and a trivial recorder), and
the raw floor (8-byte payloads, no codec). Each part is a process of bench_lockstep.py
(``--floor-world``, ``--floor-agent``, ``--floor-recorder``, ``--raw-world``, ``--raw-agent``)
in the transport of :data:`PART`, which bench_lockstep.py's ``main`` sets."""

from __future__ import annotations

import json
import math
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

from formation.run import free_port  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
SCRIPT = Path(__file__).resolve().with_name("bench_lockstep.py")  # the parts' command


class PART:  # noqa: N801  (one set of values, read by every part)
    """The zenoh transport of every part (``--transport``) and the wire floor's scan delivery
    ("own" key, "bundle" with the tick, "" none) and beams: set by bench_lockstep.py's main."""

    low_latency = False
    scans: tuple[str, int] = ("", 0)


def children_cpu_s() -> float:
    """[s] CPU time (user + system) of this process's children that have ended and been
    waited for, with theirs: around a part, what all its processes spent, which on a loaded
    machine says more than its wall-clock rate."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


# -- the bare floor: a world that publishes ticks and waits, trivial agents that answer ---------
# The same wire pattern as the system, with nothing else: the world's session is the router, a
# tick with N poses out, each agent's output (one bundle with its command) back, answered and
# gathered on zenoh's threads (direct callbacks), one wake-up of the world per tick.
def floor_router(port: int):
    """The floor world's session: the router of the floor's run on loopback ``port``."""
    from formation.protocol.session import ZenohSettings, open_session

    listen = (f"tcp/127.0.0.1:{port}",)
    return open_session(ZenohSettings(mode="router", listen=listen, low_latency=PART.low_latency))


def floor_world(n: int, ticks: int, port: int, wire: bool) -> None:
    from formation.protocol import bundle, keys, messages
    from formation.protocol.session import direct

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
        delivery, beams = PART.scans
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
    from formation.protocol.session import direct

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
    from formation.protocol.session import direct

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


def collect(
    world: subprocess.Popen, procs: list[subprocess.Popen], cpu0: float, ticks: int
) -> dict:
    """The floor world's result (its last line of output); its clients then get 5 s to end.
    With the CPU time per tick of all its processes [ms] (``cpu0``: children_cpu_s() before
    they started; no other child of this script may end meanwhile)."""
    out, _ = world.communicate(timeout=300)
    for a in procs:
        try:
            a.wait(timeout=5)
        except subprocess.TimeoutExpired:
            a.kill()
            a.wait()
    res = json.loads(out.strip().splitlines()[-1])
    res["cpu_ms_per_tick"] = 1e3 * (children_cpu_s() - cpu0) / ticks
    return res


def part(*argv: str) -> list[str]:
    """The command line of a floor's process: bench_lockstep.py, in this run's transport."""
    transport = "low-latency" if PART.low_latency else "batched"
    extra = ["--scan-delivery", f"{PART.scans[0]}:{PART.scans[1]}"] if PART.scans[0] else []
    return [PY, str(SCRIPT), *argv, "--transport", transport, *extra]


def floor_scans(n: int, k: int, beams: int) -> list[bytes]:
    """The scans of tick k of the wire floor's robots: what the world encodes in the system
    (a few returns among range_max, at the sensor's 0.1 mm resolution)."""
    from formation.protocol import messages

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
    cpu0 = children_cpu_s()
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
    return collect(w, procs, cpu0, ticks)


def floor_client(port: int):
    """A client session of the floor's router, with the system's client runtime, retried like
    the CLI's: the router may not listen yet, or turn some of many clients away."""
    import zenoh
    from formation.protocol.session import ZenohSettings, open_session, use_client_runtime

    settings = ZenohSettings(
        mode="client", connect=(f"tcp/127.0.0.1:{port}",), low_latency=PART.low_latency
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


def floor_agent(
    ident: str, n: int, port: int, ticks: int, listen: tuple[str, ...], extra: int = 0
) -> None:
    """A trivial agent: answers tick k with one output (its state and command, and ``extra``
    status frames as the real agent's) as soon as it holds the tick-(k-1) output of every peer
    in ``listen`` (none in the bare floor)."""
    from formation.protocol import bundle, keys, messages
    from formation.protocol.session import direct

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
            status = messages.AgentStatus(
                src=ident, k=tick.k, t=tick.t, mode="OTR", d=1.0, l=2.0, e_d=0.0, e_l=0.0, e_F=0.0
            )
            frames = [state.encode(check=False), cmd.encode(check=False)]
            frames += [status.encode(check=False) for _ in range(extra)]
            return bundle.pack(frames)

        delivery = PART.scans[0]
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
    from formation.protocol import keys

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


def bench_floor(
    n: int, ticks: int, listen: dict[str, tuple[str, ...]] | None = None, extra: int = 0
) -> dict:
    """The bare floor, or with ``listen`` (who listens to whom) the wire floor; ``extra``
    status frames in every agent's output on top of its state and command."""
    port = free_port()
    cpu0 = children_cpu_s()
    wire = listen is not None
    w = subprocess.Popen(
        part("--floor-world", str(n), str(ticks), str(port), str(int(wire))),
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    procs = [
        subprocess.Popen(
            part(
                "--floor-agent",
                r,
                str(n),
                str(port),
                str(ticks),
                ",".join(listen[r]) if wire else "",
                str(extra),
            ),
            cwd=ROOT,
        )
        for r in ids(n)
    ]
    if wire:
        procs.append(subprocess.Popen(part("--floor-recorder", str(n), str(port)), cwd=ROOT))
    return collect(w, procs, cpu0, ticks)

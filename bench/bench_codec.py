"""Encode and decode cost per message of the wire codec (the per-tick path).

Prints, for each message kind, the payload size and the mean encode and decode+validate time
in microseconds, measured with ``timeit`` (best of 5 repeats); then the per-tick cost of the
consumers' key rules (protocol.wire): an agent's checks of a tick, and the recorder's handling
of one robot's output, every frame validated, with the decodes it adds (before issue 17 the
recorder logged command, state and leader-state frames unread). Usage:
``python bench/bench_codec.py [--robots N]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol import messages as m  # noqa: E402


def samples(n_robots: int) -> list[m.Message]:
    """One realistic message of every kind; Tick and GroundTruth carry ``n_robots`` poses."""
    poses = {
        f"r{i}": m.PoseRecord(1.5 * i, -0.25 * i, math.sin(i), 0.8, 0.05) for i in range(n_robots)
    }
    return [
        m.Tick(1234, 123.4, poses),
        m.GroundTruth(1234, 123.4, poses),
        m.Command("f1", 1234, 123.4, 0.734, -0.0312),
        m.PeerState("f1", 1234, 123.4, 12.3456, -3.21, 1.234, 0.734, -0.0312),
        m.LeaderStateMsg("leader", 1234, 123.4, 12.3456, -3.21, 1.234, 0.734, -0.0312, -0.0425),
        m.AgentStatus("f1", 1234, 123.4, "SDR", 1.01, 2.02, 0.01, 0.02, 0.0224, 0.1, "ok", 99, 1),
        m.FormationSpecMsg(0.0, "leader", {"f1": (1.0, 2.0), "f2": (-1.0, 2.0)}),
        m.FaultEvent(12.5, "drop", "leader", "f1", "bernoulli"),
        m.WorldEvent(12.5, "contact", "f1-f2 impulse 0.3"),
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=3, help="poses in Tick/GroundTruth")
    parser.add_argument("--number", type=int, default=20000, help="calls per repeat")
    args = parser.parse_args()
    print(f"{'kind':<8} {'bytes':>6} {'encode us':>10} {'decode us':>10}")
    for msg in samples(args.robots):
        data = msg.encode()
        n = args.number
        enc = min(timeit.repeat(msg.encode, number=n, repeat=5)) / n * 1e6
        dec = min(timeit.repeat(lambda d=data: m.decode(d), number=n, repeat=5)) / n * 1e6
        print(f"{msg.KIND:<8} {len(data):>6} {enc:>10.2f} {dec:>10.2f}")
    wire_checks(args.number)
    return 0


class _NullWriter:
    def write(self, *args) -> None:
        pass

    def scene(self, *args, **kw) -> None:
        pass

    def log(self, *args) -> None:
        pass


def wire_checks(number: int) -> None:
    """Per-tick cost [us] of the key rules on the receive paths (protocol.wire)."""
    from protocol import bundle, keys, wire
    from world.recorder import Derive
    from world.scenario import load_scenario

    sc = load_scenario("paper-triangle")
    T = sc.control_period
    poses = {r.id: m.PoseRecord(r.start.x, r.start.y, r.start.yaw, 0.5, 0.0) for r in sc.robots}
    robots = frozenset(poses)
    ticks = wire.Ticks(T=T, K=wire.last_tick(sc.duration, T))
    ticks.take(9, 0.0)

    def agent_checks() -> None:
        tick = m.Tick(10, 10 * T, poses)
        if tick.poses.keys() <= robots:
            ticks.verdict(tick.k, tick.t, 0.0)

    n = number
    cost = min(timeit.repeat(agent_checks, number=n, repeat=5)) / n * 1e6
    base = min(timeit.repeat(lambda: m.Tick(10, 10 * T, poses), number=n, repeat=5)) / n * 1e6
    print(f"\nagent: a tick's window and robot checks     {cost - base:6.2f} us")

    frames = [
        m.PeerState("f1", 0, 0.0, 1.0, 2.0, 0.1, 0.5, 0.0).encode(),
        m.Command("f1", 0, 0.0, 0.5, 0.0).encode(),
        m.AgentStatus("f1", 0, 0.0, "OTR", 1.0, 2.0, 0.1, 0.1, 0.07, 1.0, "ok", 9, 0).encode(),
    ]
    key = keys.output("bench", "f1")
    n = max(1000, number // 10)
    best = math.inf
    for _ in range(5):  # a fresh recorder each repeat: every output is of a new tick
        d = Derive(_NullWriter(), sc, "bench")
        d.on(keys.clock("bench"), m.Tick(0, 0.0, poses).encode())
        payloads = []
        for k in range(1, n + 1):
            fs = [
                m.PeerState("f1", k, k * T, 1.0, 2.0, 0.1, 0.5, 0.0).encode(),
                m.Command("f1", k, k * T, 0.5, 0.0).encode(),
                m.AgentStatus(
                    "f1", k, k * T, "OTR", 1.0, 2.0, 0.1, 0.1, 0.07, 1.0, "ok", 9, 0
                ).encode(),
            ]
            payloads.append((k, bundle.pack(fs)))
        t0 = timeit.default_timer()
        for k, payload in payloads:
            d.k = d.ticks.last = k  # as if the tick had come
            d.t = k * T
            d.on(key, payload)
        best = min(best, timeit.default_timer() - t0)
    whole = best / n * 1e6
    assert d.rejected.total == 0 and d.accepted == n + 1, (d.rejected.as_dict(), d.accepted)
    added = (
        min(timeit.repeat(lambda: [m.decode(f) for f in frames[:2]], number=n, repeat=5)) / n * 1e6
    )
    print(f"recorder: one follower's output (3 frames)  {whole:6.2f} us")
    print(f"  of which the decodes of cmd and state     {added:6.2f} us")


if __name__ == "__main__":
    raise SystemExit(main())

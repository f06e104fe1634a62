"""Encode and decode cost per message of the wire codec (the per-tick path), JSON and binary.

Prints, for each message kind, the payload size and the mean encode and decode+validate time
in microseconds of both layouts (``encode_json``: the documented JSON, SCHEMA_VERSION 1;
``encode``: the binary layout of protocol/codec.py) and their ratio, measured with ``timeit``
(best of 5 repeats, in CPU time of the process); then what an agent does with a tick (decode
it, read its own pose); then the per-tick cost of the consumers' key rules (protocol.wire): an
agent's checks of a tick, and the recorder's handling of one robot's output, every frame
validated (and, for binary frames, transcoded to the JSON it logs), with the decodes it adds.
Usage:
``python bench/bench_codec.py [--robots N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from formation.protocol import messages as m  # noqa: E402

# CPU time of this process, not wall time: on a loaded machine (shared cores) the figures then
# count the codec's own work, not the time the process waited for a core.
CLOCK = time.process_time


def _repeat(fn, number: int, repeat: int) -> list[float]:
    return timeit.repeat(fn, number=number, repeat=repeat, timer=CLOCK)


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
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    args = parser.parse_args()
    if args.robots < 1 or args.number < 1:
        parser.error("--robots and --number must be at least 1")
    n = args.number

    def us(fn) -> float:
        return min(_repeat(fn, number=n, repeat=5)) / n * 1e6

    out: dict = {"robots": args.robots, "kinds": {}}
    head = "bytes  encode us  decode us"
    print(f"{'kind':<8} {'JSON ' + head:>32}  {'binary ' + head:>34}  {'encode':>6} {'decode':>6}")
    for msg in samples(args.robots):
        text, binary = msg.encode_json(check=False), msg.encode(check=False)
        row = {
            "json": {
                "bytes": len(text),
                "encode_us": us(lambda msg=msg: msg.encode_json(check=False)),
                "decode_us": us(lambda d=text: m.decode(d)),
            },
            "binary": {
                "bytes": len(binary),
                "encode_us": us(lambda msg=msg: msg.encode(check=False)),
                "decode_us": us(lambda d=binary: m.decode(d)),
            },
        }
        j, b = row["json"], row["binary"]
        row["encode_ratio"] = b["encode_us"] / j["encode_us"]
        row["decode_ratio"] = b["decode_us"] / j["decode_us"]
        out["kinds"][msg.KIND] = row
        print(
            f"{msg.KIND:<8} {j['bytes']:>10} {j['encode_us']:>10.2f} {j['decode_us']:>10.2f}"
            f"  {b['bytes']:>12} {b['encode_us']:>10.2f} {b['decode_us']:>10.2f}"
            f"  {row['encode_ratio']:>6.2f} {row['decode_ratio']:>6.2f}"
        )
    tick = samples(args.robots)[0]
    me = next(iter(tick.poses))
    own = {
        layout: us(lambda d=data: m.Tick.decode(d).poses.get(me))
        for layout, data in (("json", tick.encode_json()), ("binary", tick.encode()))
    }
    out["agent_tick_us"] = own
    print(
        f"\nagent: decode a tick of {args.robots} poses, read its own"
        f"   JSON {own['json']:6.2f} us   binary {own['binary']:6.2f} us"
        f"   ratio {own['binary'] / own['json']:.2f}"
    )
    out.update(wire_checks(args.number))
    if args.json:
        print(json.dumps(out))
    return 0


class _NullWriter:
    def write(self, *args) -> None:
        pass

    def scene(self, *args, **kw) -> None:
        pass

    def log(self, *args) -> None:
        pass


def wire_checks(number: int) -> dict:
    """Per-tick cost [us] of the key rules on the receive paths (protocol.wire)."""
    from formation.protocol import bundle, keys, wire
    from formation.world.recorder import Derive
    from formation.world.scenario import load_scenario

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
    cost = min(_repeat(agent_checks, number=n, repeat=5)) / n * 1e6
    base = min(_repeat(lambda: m.Tick(10, 10 * T, poses), number=n, repeat=5)) / n * 1e6
    print(f"\nagent: a tick's window and robot checks     {cost - base:6.2f} us")

    key = keys.output("bench", "f1")
    n = max(1000, number // 10)
    out = {"agent_checks_us": cost - base}
    for layout in ("json", "binary"):

        def enc(msg: m.Message, layout: str = layout) -> bytes:
            return msg.encode_json() if layout == "json" else msg.encode()

        frames = [
            enc(m.PeerState("f1", 0, 0.0, 1.0, 2.0, 0.1, 0.5, 0.0)),
            enc(m.Command("f1", 0, 0.0, 0.5, 0.0)),
        ]
        best = math.inf
        for _ in range(5):  # a fresh recorder each repeat: every output is of a new tick
            d = Derive(_NullWriter(), sc, "bench")
            d.on(keys.clock("bench"), enc(m.Tick(0, 0.0, poses)))
            payloads = []
            for k in range(1, n + 1):
                fs = [
                    enc(m.PeerState("f1", k, k * T, 1.0, 2.0, 0.1, 0.5, 0.0)),
                    enc(m.Command("f1", k, k * T, 0.5, 0.0)),
                    enc(
                        m.AgentStatus(
                            "f1", k, k * T, "OTR", 1.0, 2.0, 0.1, 0.1, 0.07, 1.0, "ok", 9, 0
                        )
                    ),
                ]
                payloads.append((k, bundle.pack(fs)))
            t0 = CLOCK()
            for k, payload in payloads:
                d.k = d.ticks.last = k  # as if the tick had come
                d.t = k * T
                d.on(key, payload)
            best = min(best, CLOCK() - t0)
        whole = best / n * 1e6
        assert d.rejected.total == 0 and d.accepted == n + 1, (d.rejected.as_dict(), d.accepted)
        added = min(_repeat(lambda fr=frames: [m.decode(f) for f in fr], number=n, repeat=5))
        added = added / n * 1e6
        print(f"recorder, {layout} frames: one follower's output (3 frames)  {whole:6.2f} us")
        print(f"  of which the decodes of cmd and state                  {added:6.2f} us")
        out[f"recorder_output_{layout}_us"] = whole
        out[f"recorder_decodes_{layout}_us"] = added
    return out


if __name__ == "__main__":
    raise SystemExit(main())

"""Encode and decode cost per message of the wire codec (the per-tick path).

Prints, for each message kind, the payload size and the mean encode and decode+validate time
in microseconds, measured with ``timeit`` (best of 5 repeats). Usage:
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

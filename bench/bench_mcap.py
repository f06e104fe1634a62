"""MCAP log throughput: LogWriter (pre-encoded, dicts, scene updates) and read_log.

Prints messages per second for each, beside the bare mcap Writer with the same chunk size
as the floor. Usage: ``python bench/bench_mcap.py [N]``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

from mcap.writer import CompressionType, Writer

from agents.core import Pose
from world.mcaplog import LogWriter, read_log


def _poses(n_robots: int, t: float) -> dict:
    return {
        "t": t,
        "robots": {
            f"r{i}": {"x": 1.0 + i, "y": 2.0 - i, "yaw": 0.1 * i, "v": 0.5, "omega": 0.01}
            for i in range(n_robots)
        },
    }


def main(argv: list[str]) -> int:
    n = int(argv[1]) if len(argv) > 1 else 100_000
    payload = json.dumps(_poses(3, 0.0)).encode()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "b.mcap")
        with open(path, "wb") as f:
            w = Writer(f, chunk_size=4096, compression=CompressionType.LZ4)
            w.start()
            c = w.register_channel("/a", "json", w.register_schema("a", "jsonschema", b"{}"))
            t0 = time.perf_counter()
            for k in range(n):
                w.add_message(c, k * 1_000_000, payload, k * 1_000_000)
            bare = n / (time.perf_counter() - t0)
            w.finish()
        with LogWriter(path, {"bench": "1"}) as lw:
            t0 = time.perf_counter()
            for k in range(n):
                lw.write("/world/poses", k * 1e-3, payload)
            pre = n / (time.perf_counter() - t0)
        m = n // 4
        with LogWriter(path, {"bench": "1"}) as lw:
            t0 = time.perf_counter()
            for k in range(m):
                lw.write("/world/poses", k * 1e-3, _poses(3, k * 1e-3))
            dicts = m / (time.perf_counter() - t0)
        s = n // 20
        robots = {f"r{i}": Pose(1.0 + i, 2.0, 0.3) for i in range(3)}
        trail = {rid: [(0.1 * j, 0.2 * j) for j in range(50)] for rid in robots}
        with LogWriter(path, {"bench": "1"}) as lw:
            t0 = time.perf_counter()
            for k in range(s):
                lw.scene(k * 0.1, robots, trail, leader="r0")
            scenes = s / (time.perf_counter() - t0)
        with LogWriter(path, {"bench": "1"}) as lw:
            for k in range(n):
                lw.write("/world/poses", k * 1e-3, payload)
        size = os.path.getsize(path)
        t0 = time.perf_counter()
        run = read_log(path)
        read = run.messages_read / (time.perf_counter() - t0)
    print(f"bare mcap Writer, 4 KiB chunks, pre-encoded  {bare:10.0f} msg/s")
    print(f"LogWriter.write pre-encoded ({len(payload)} B)       {pre:10.0f} msg/s")
    print(f"LogWriter.write dict (3 robots)               {dicts:10.0f} msg/s")
    print(f"LogWriter.scene (3 robots, 3 x 50-pt paths)   {scenes:10.0f} msg/s")
    print(f"read_log                                      {read:10.0f} msg/s")
    print(f"file: {size / n:.0f} B per {len(payload)} B message (LZ4, 4 KiB chunks)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

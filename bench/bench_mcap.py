"""MCAP log throughput: LogWriter (pre-encoded, dicts, scene updates) and read_log.

Prints messages per second for each, beside the bare mcap Writer with the same chunk size
as the floor, and the cost of the writer's syncs (``fsync`` of closed chunks: never, at most
every SYNC_PERIOD, the default, and at every chunk) on the file system of ``--dir``.
Usage: ``python bench/bench_mcap.py [N] [--dir DIR] [--json]``.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

from formation.agents.core import Pose
from formation.world.mcaplog import SYNC_PERIOD, LogWriter, read_log
from mcap.writer import CompressionType, Writer


def _poses(n_robots: int, t: float) -> dict:
    return {
        "t": t,
        "robots": {
            f"r{i}": {"x": 1.0 + i, "y": 2.0 - i, "yaw": 0.1 * i, "v": 0.5, "omega": 0.01}
            for i in range(n_robots)
        },
    }


def _synced(path: str, payload: bytes, n: int, period: float | None) -> tuple[float, int]:
    """msg/s of LogWriter.write (pre-encoded) with ``sync_period = period``, and its syncs."""
    with LogWriter(path, {"bench": "1"}, sync_period=period) as lw:
        t0 = time.perf_counter()
        for k in range(n):
            lw.write("/world/poses", k * 1e-3, payload)
        rate = n / (time.perf_counter() - t0)
        return rate, lw.syncs


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", nargs="?", type=int, default=100_000, help="messages (default 100000)")
    ap.add_argument("--dir", default=None, help="where the file is written (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="the figures as JSON too")
    args = ap.parse_args(argv[1:])
    n = args.n
    payload = json.dumps(_poses(3, 0.0)).encode()
    with tempfile.TemporaryDirectory(dir=args.dir) as d:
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
        sync_none, _ = _synced(path, payload, n, None)
        sync_default, syncs_default = _synced(path, payload, n, SYNC_PERIOD)
        sync_every, syncs_every = _synced(path, payload, n, 0.0)
    print(f"bare mcap Writer, 4 KiB chunks, pre-encoded  {bare:10.0f} msg/s")
    print(f"LogWriter.write pre-encoded ({len(payload)} B)       {pre:10.0f} msg/s")
    print(f"LogWriter.write dict (3 robots)               {dicts:10.0f} msg/s")
    print(f"LogWriter.scene (3 robots, 3 x 50-pt paths)   {scenes:10.0f} msg/s")
    print(f"read_log                                      {read:10.0f} msg/s")
    print(f"file: {size / n:.0f} B per {len(payload)} B message (LZ4, 4 KiB chunks)")
    print(f"fsync never (only at the close)               {sync_none:10.0f} msg/s")
    print(
        f"fsync by its thread every {SYNC_PERIOD:g} s (default)      {sync_default:10.0f} msg/s"
        f"  ({syncs_default} syncs)"
    )
    print(
        f"fsync every closed chunk                      {sync_every:10.0f} msg/s"
        f"  ({syncs_every} syncs)"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "messages": n,
                    "bare_msg_s": round(bare),
                    "pre_encoded_msg_s": round(pre),
                    "dict_msg_s": round(dicts),
                    "scene_msg_s": round(scenes),
                    "read_msg_s": round(read),
                    "bytes_per_message": round(size / n, 1),
                    "sync_never_msg_s": round(sync_none),
                    "sync_default_msg_s": round(sync_default),
                    "sync_default_syncs": syncs_default,
                    "sync_period_s": SYNC_PERIOD,
                    "sync_every_chunk_msg_s": round(sync_every),
                    "sync_every_chunk_syncs": syncs_every,
                }
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

"""What the live view costs the lockstep: the same run without ``--live``, with ``--live`` and
no client, and with ``--live`` and one Foxglove client (``@foxglove/ws-protocol``, from
tests/js) that subscribes to every channel, runs alternated.

    python bench/bench_live.py [--n 3 8] [--ticks 1000] [--repeat 3] [--json]

Prints ticks/s of the world's loop (process start excluded) and the recorder's lag, the median
and the range per case; the client case needs Node.js and ``tests/js/node_modules``
(``python3 dev.py test`` installs them).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_lockstep import recorder_lag, wedge_scenario  # noqa: E402

PY = sys.executable
JS = ROOT / "tests" / "js"
CASES = ("no live view", "live, no client", "live, 1 client")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.01)
    return False


def one_run(scenario: Path, out: Path, case: str) -> dict:
    argv = [PY, "-m", "formation.cli", "run", str(scenario), "--out", str(out), "--quiet"]
    port = free_port()
    if case != CASES[0]:
        argv += ["--live", f"127.0.0.1:{port}"]
    run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    if case == CASES[2]:
        if not wait_listening(port, run):
            run.kill()
            return {"error": "the live view never listened"}
        client = subprocess.Popen(
            ["node", str(JS / "live_client.js"), f"ws://127.0.0.1:{port}", "600"],
            cwd=JS,
            stdout=subprocess.PIPE,
            text=True,
        )
    _, err = run.communicate()
    got = {}
    if client is not None:
        out_text, _ = client.communicate(timeout=60)
        got = json.loads(out_text)["counts"] if out_text.strip() else {}
    world_log = (out / "logs" / "world.log").read_text()
    m = re.search(r"done at t=([0-9.]+) s after ([0-9.]+) s wall", world_log)
    if run.returncode != 0 or not m:
        return {"error": err[-300:]}
    rec = (out / "logs" / "recorder.log").read_text()
    return {
        "wall_loop_s": float(m.group(2)),
        "recorder_lag_s": recorder_lag(world_log, rec),
        "client_poses": got.get("/world/poses"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, nargs="+", default=[3, 8], help="robots (default 3 8)")
    ap.add_argument("--ticks", type=int, default=1000, help="control ticks a run (default 1000)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case (default 3)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ns = ap.parse_args()
    cases = CASES if shutil.which("node") and (JS / "node_modules").exists() else CASES[:2]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in ns.n:
            sc = Path(tmp) / f"bench-{n}.toml"
            sc.write_text(wedge_scenario(n, ns.ticks))
            runs: dict[str, list[dict]] = {c: [] for c in cases}
            for i in range(ns.repeat):  # alternated, so that the machine's drift hits all cases
                for j, case in enumerate(cases):
                    runs[case].append(one_run(sc, Path(tmp) / f"r{n}-{i}-{j}", case))
            for case in cases:
                ok = [r for r in runs[case] if "error" not in r]
                rates = sorted(ns.ticks / r["wall_loop_s"] for r in ok)
                lags = [r["recorder_lag_s"] for r in ok if r["recorder_lag_s"] is not None]
                results.append(
                    {
                        "n": n,
                        "case": case,
                        "runs": len(ok),
                        "errors": [r["error"] for r in runs[case] if "error" in r],
                        "ticks_per_s": statistics.median(rates) if rates else None,
                        "ticks_per_s_range": [rates[0], rates[-1]] if rates else None,
                        "recorder_lag_s": statistics.median(lags) if lags else None,
                        "client_poses": [r["client_poses"] for r in ok if r["client_poses"]],
                    }
                )
    if ns.json:
        print(json.dumps(results, indent=2))
        return 0
    print("| robots | case | ticks/s | range | rec lag [s] | client got /world/poses |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in results:
        if r["ticks_per_s"] is None:
            print(f"| {r['n']} | {r['case']} | failed: {r['errors'][:1]} | | | |")
            continue
        lo, hi = r["ticks_per_s_range"]
        lag = "-" if r["recorder_lag_s"] is None else f"{r['recorder_lag_s']:.2f}"
        got = ", ".join(str(c) for c in r["client_poses"]) or "-"
        print(
            f"| {r['n']} | {r['case']} | {r['ticks_per_s']:.0f} | {lo:.0f}-{hi:.0f} | {lag} "
            f"| {got} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Exit codes at the end of real runs (#24): how many of N ``formation run`` exits are wrong.

- ``ends``: N ends of a short fast run (paper-triangle at T = 0.1 s, 0.5 s simulated), ending
  in turn as ``ENDINGS`` say (plainly, or with a robot killed and restarted near the end, at the
  last tick, or killed at the last tick and left down). A run is complete when its log,
  read back, is not truncated and holds every tick 0..5 in ``/world/poses``; its exit code is
  wrong when it is not 0 for a complete run, or 0 for an incomplete one.
- ``wedge12``: the run of #24: wedge-9's geometry extended to a leader and 11 followers, loss
  0.2 and latency 0.2 s + jitter 0.1 s on every agent link, 240 s, the same seed every time;
  exit code, wall time, final e(F), whether ``/world/poses`` is identical to the first run's.

    python tests/stress_run_end.py ends [--runs 200]
    python tests/stress_run_end.py wedge12 [--runs 5]

Prints one line per run and a tally; exits 1 when any exit code was wrong.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from formation.world.mcaplog import read_log  # noqa: E402

CLI = [sys.executable, "-m", "formation.cli"]
# how the short runs end, in turn: plainly; a robot killed and restarted near the end; one
# restarted at the last tick; one killed at the last tick and left down (0.5 s = tick 5)
ENDINGS = (
    [],
    ["--kill", "f1@0.3-0.4"],
    ["--kill", "f2@0.4-0.5"],
    ["--kill", "leader@0.5", "--force"],
)


def fast_scenario(tmp: Path) -> Path:
    text = (ROOT / "world" / "scenarios" / "paper-triangle.toml").read_text()
    text = text.replace("control_period = 1.0", "control_period = 0.1")
    assert "control_period = 0.1" in text
    path = tmp / "fast.toml"
    path.write_text(text)
    return path


def wedge12_scenario(tmp: Path) -> Path:
    """wedge-9 extended to 12 robots: follower rank i = 1..6 on the right (s = +1) and left
    (s = -1), d_q = 2 i s, l_q = 2 sqrt(2) i, starts at (-2.4 i, -1.7 i s); the path's last
    straight is long enough for 240 s; e_2 = 0.5 m x 11 followers / 2, as wedge-9 scales it."""
    lines = [
        'name = "wedge-12"',
        'description = "wedge-9 extended to a leader and 11 followers (issue 24)"',
        "seed = 4",
        "duration = 240.0",
        "control_period = 1.0",
        "physics_rate = 100.0",
        "",
        '[[robots]]\nid = "leader"\nrole = "leader"\nstart = { x = 0.0, y = 0.0, yaw = 0.0 }',
    ]
    slots = []
    for q in range(1, 12):
        i, s = (q + 1) // 2, (1 if q % 2 else -1)
        lines.append(
            f'[[robots]]\nid = "f{q}"\nrole = "follower"\n'
            f"start = {{ x = {-2.4 * i:.1f}, y = {-1.7 * i * s:.1f}, yaw = {0.1 * s:.1f} }}"
        )
        slots.append(f"f{q} = {{ d_q = {2.0 * i * s:.1f}, l_q = {2 * math.sqrt(2) * i!r} }}")
    lines += [
        "[path]\nv_max = 1.0\nk_max = 0.5",
        "[[path.schedule]]\nlength = 30.0\nk = 0.0",
        "[[path.schedule]]\nlength = 40.0\nk = 0.03333333333333333",
        "[[path.schedule]]\nlength = 30.0\nk = 0.0",
        "[[path.schedule]]\nlength = 40.0\nk = -0.03333333333333333",
        "[[path.schedule]]\nlength = 120.0\nk = 0.0",
        "[formation.followers]",
        *slots,
        "[control]\ne_2 = 2.75",
    ]
    path = tmp / "wedge-12.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run(sc: Path, out: Path, flags: list[str], timeout: float) -> tuple[int, str, float]:
    t0 = time.monotonic()
    r = subprocess.run(
        [*CLI, "run", str(sc), "--out", str(out), "--quiet", *flags],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    last = (r.stderr.strip().splitlines() or [""])[-1]
    return r.returncode, last, time.monotonic() - t0


def ends(n: int, tmp: Path) -> int:
    sc = fast_scenario(tmp)
    wrong = 0
    walls = []
    for i in range(n):
        out = tmp / f"end-{i}"
        flags = ["--duration", "0.5", "--seed", str(i)]
        flags += ENDINGS[i % len(ENDINGS)]
        rc, last, wall = run(sc, out, flags, 120)
        walls.append(wall)
        log = read_log(str(out / "run.mcap"))
        ticks = [round(t * 10) for t, _ in log.channels.get("/world/poses", [])]
        complete = not log.truncated and ticks == list(range(6))
        bad = (rc == 0) != complete
        wrong += bad
        if bad or i % 20 == 0:
            print(f"end {i}: exit {rc} complete={complete} wall={wall:.2f}s {last if bad else ''}")
        if bad:
            (tmp / f"end-{i}").rename(tmp / f"WRONG-{i}")
    print(
        f"ends: {n} runs, {wrong} wrong exit codes; wall per run "
        f"{min(walls):.2f}-{max(walls):.2f} s (median {sorted(walls)[len(walls) // 2]:.2f})"
    )
    return wrong


def wedge12(n: int, tmp: Path) -> int:
    sc = wedge12_scenario(tmp)
    flags = ["--loss", "0.2", "--latency", "0.2", "--jitter", "0.1", "--seed", "4"]
    first = None
    wrong = 0
    for i in range(n):
        out = tmp / f"wedge12-{i}"
        rc, last, wall = run(sc, out, flags, 900)
        log = read_log(str(out / "run.mcap"))
        poses = log.channels.get("/world/poses", [])
        first = poses if first is None else first
        errs = log.channels.get("/formation/error", [])
        e_F = errs[-1][1].get("e_F") if errs else None
        complete = not log.truncated and len(poses) == 241
        wrong += (rc == 0) != complete
        print(
            f"wedge12 {i}: exit {rc} complete={complete} wall={wall:.1f}s "
            f"({240 / wall:.1f}x real time) final e(F)={e_F} same poses as run 0: "
            f"{poses == first} {last if rc else ''}"
        )
    print(f"wedge12: {n} runs, {wrong} wrong exit codes")
    return wrong


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=("ends", "wedge12"))
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--keep", help="directory for the runs (default: a temporary one)")
    ns = p.parse_args()
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(ns.keep) if ns.keep else Path(t)
        tmp.mkdir(parents=True, exist_ok=True)
        if ns.what == "ends":
            wrong = ends(ns.runs or 200, tmp)
        else:
            wrong = wedge12(ns.runs or 5, tmp)
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Where a robot-tick's CPU goes: py-spy samples every process of a lockstep run, per kind.

Runs ``formation run`` of the same generated wedge as bench/bench_lockstep.py (N robots, T =
0.1 s, 100 Hz physics, lockstep, the run's router in the world process), attaches the sampling
profiler py-spy (``py-spy record --pid``, which reads a running process's stacks from outside
and changes nothing in it) to every child process once it has started, and sums the samples per
kind of process (world, recorder, leader, follower): the functions with the largest self time
(the leaf frame of a sample) and the largest inclusive time (any frame of a sample), each as a
share of that kind's samples, plus each kind's share of all samples. Samples include idle
waits (``--idle``), so the shares also say how much of a process's time is spent waiting.

    python bench/bench_profile.py [--n 16] [--ticks 600] [--rate 200] [--top 12] [--json PATH|-]

Needs ``py-spy`` (``pip install py-spy``; the test extras install it) and the right to read
other processes' memory (root, or ptrace_scope 0). Figures depend on the machine and its load:
compare shares within one run. docs/profile.md holds the last run's output and what it says.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_lockstep import PY, wedge_scenario  # noqa: E402 - after the path

IDLE = re.compile(r"\b(wait|recv|select|poll|sleep|acquire|_wait_for_tstate_lock)\b")


def kind_of(cmdline: list[str]) -> str | None:
    """The kind of a run's child from its command line (``python -m formation.lifeline <kind>
    ... --robot ID``, formation/run.py)."""
    if not any(a in ("formation.cli", "formation.lifeline") for a in cmdline):
        return None
    for k in ("world", "recorder", "router"):
        if k in cmdline:
            return k
    if "agent" in cmdline:
        robot = cmdline[cmdline.index("--robot") + 1] if "--robot" in cmdline else "?"
        return "leader" if robot == "leader" else "follower"
    return None


def children(pid: int) -> dict[int, list[str]]:
    """Every descendant of ``pid`` with its command line (from /proc)."""
    parent: dict[int, int] = {}
    cmd: dict[int, list[str]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            cmd[int(d)] = Path(f"/proc/{d}/cmdline").read_bytes().decode().split("\0")[:-1]
        except OSError:
            continue
        parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    out = {}
    for p in parent:
        q = p
        while q in parent and q != pid and q > 1:
            q = parent[q]
        if q == pid and p != pid:
            out[p] = cmd[p]
    return out


def parse_raw(path: Path) -> list[tuple[list[str], int]]:
    """py-spy's raw (collapsed) format: ``frame;frame;...;leaf count`` per line."""
    rows = []
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if stack and n.isdigit():
            rows.append((stack.split(";"), int(n)))
    return rows


def frame_name(frame: str, line: bool = False) -> str:
    """``func (path/to/mod.py:123)`` -> ``func (mod.py)`` (``line``: ``func (mod.py:123)``)."""
    m = re.match(r"(.*) \((.*?)(:\d+)?\)$", frame)
    if not m:
        return frame
    func, where, lineno = m.groups()
    return f"{func} ({where.rsplit('/', 1)[-1]}{lineno or '' if line else ''})"


START = ("_find_and_load", "_call_with_frames_removed", "_compile_bytecode", "_create_fn")
WRAPPERS = re.compile(
    r"^(_run_module_as_main|_run_code|<module>|main|cmd_\w+|_bootstrap\w*|run) \((<frozen runpy>|"
    r"lifeline\.py|cli\.py|threading\.py)\)$"
)


def summarise(rows: list[tuple[list[str], int]], top: int) -> dict:
    """Each sample is start-up (an import or a dataclass being built: the process starting),
    waiting (its leaf frame waits: Condition.wait, recv, sleep, ...) or work; the tables rank the
    work samples by self time (leaf frame) and inclusive time (any frame but the wrappers that
    every sample has: runpy, the lifeline, the command's dispatch)."""
    total = sum(n for _, n in rows) or 1
    self_t: collections.Counter = collections.Counter()
    incl: collections.Counter = collections.Counter()
    start = idle = work = 0
    for stack, n in rows:
        names = [frame_name(f) for f in stack if not f.startswith("process ")]
        if not names:
            continue
        if any(f.split(" ")[0] in START for f in names):
            start += n
            continue
        if IDLE.search(names[-1].split(" ")[0]):
            idle += n
            continue
        work += n
        self_t[frame_name(stack[-1], line=True)] += n
        for name in set(names):
            if not WRAPPERS.match(name):
                incl[name] += n
    w = work or 1
    return {
        "samples": total,
        "startup_share": start / total,
        "idle_share": idle / total,
        "work_share": work / total,
        "self": [(k, v / w) for k, v in self_t.most_common(top)],
        "inclusive": [(k, v / w) for k, v in incl.most_common(top)],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=16, help="robots (default 16)")
    ap.add_argument("--ticks", type=int, default=600, help="control ticks of the run")
    ap.add_argument("--rate", type=int, default=200, help="py-spy samples per second")
    ap.add_argument("--top", type=int, default=12, help="functions shown per kind")
    ap.add_argument("--idle", action="store_true", help="keep idle samples (py-spy --idle)")
    ap.add_argument(
        "--all-threads",
        action="store_true",
        help="sample threads whether or not they hold the GIL (default: py-spy --gil, only the "
        "thread running Python code: the process's Python CPU, not its waits in native code)",
    )
    ap.add_argument("--json", metavar="PATH", help="write the figures as JSON (- for stdout)")
    ns = ap.parse_args()
    spy = shutil.which("py-spy") or str(Path(PY).parent / "py-spy")
    if not Path(spy).exists():
        print("bench_profile: py-spy not found (pip install py-spy)", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="bench-profile-"))
    sc = tmp / f"bench-{ns.n}.toml"
    sc.write_text(wedge_scenario(ns.n, ns.ticks))
    out = tmp / "run"
    launcher = subprocess.Popen(
        [PY, "-m", "formation.cli", "run", str(sc), "--out", str(out), "--quiet", "--force"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    spies: dict[int, tuple[str, subprocess.Popen, Path]] = {}
    want = ns.n + 2  # world, recorder, one agent per robot
    deadline = time.monotonic() + 60
    while launcher.poll() is None:
        for pid, cmd in children(launcher.pid).items():
            kind = kind_of(cmd)
            if kind is None or pid in spies:
                continue
            raw = tmp / f"{kind}-{pid}.txt"
            argv = [spy, "record", "--pid", str(pid), "--rate", str(ns.rate), "--format", "raw"]
            argv += ["--nonblocking", "-o", str(raw)] + (["--idle"] if ns.idle else [])
            argv += [] if ns.all_threads else ["--gil"]
            spies[pid] = (
                kind,
                subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                raw,
            )
        if len(spies) >= want or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    err = launcher.communicate()[1]
    for _, p, _ in spies.values():
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
    if launcher.returncode != 0:
        print(
            f"bench_profile: the run failed (exit {launcher.returncode}): {err[-300:]}",
            file=sys.stderr,
        )
        return 1
    by_kind: dict[str, list] = collections.defaultdict(list)
    procs: collections.Counter = collections.Counter()
    for kind, _, raw in spies.values():
        if raw.exists():
            by_kind[kind] += parse_raw(raw)
            procs[kind] += 1
    grand = sum(n for rows in by_kind.values() for _, n in rows) or 1
    report = {
        "n": ns.n,
        "ticks": ns.ticks,
        "rate": ns.rate,
        "idle": ns.idle,
        "load_avg": os.getloadavg(),
        "kinds": {},
    }
    for kind in sorted(by_kind):
        s = summarise(by_kind[kind], ns.top)
        s["processes"] = procs[kind]
        s["share_of_all"] = sum(n for _, n in by_kind[kind]) / grand
        report["kinds"][kind] = s
    print(f"py-spy, {ns.n} robots, {ns.ticks} ticks, {ns.rate} Hz, load {report['load_avg']}")
    for kind, s in report["kinds"].items():
        print(
            f"\n## {kind}: {s['processes']} process(es), {s['share_of_all']:.1%} of all samples "
            f"({s['samples']}): start-up {s['startup_share']:.1%}, waiting {s['idle_share']:.1%},"
            f" work {s['work_share']:.1%}; the tables are shares of the work samples"
        )
        print("| self | share | inclusive | share |\n| --- | --- | --- | --- |")
        for (a, x), (b, y) in zip(s["self"], s["inclusive"], strict=False):
            print(f"| `{a}` | {x:.1%} | `{b}` | {y:.1%} |")
    if ns.json:
        text = json.dumps(report, indent=1)
        if ns.json == "-":
            print(text)
        else:
            Path(ns.json).write_text(text + "\n")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Stalls of a recorded run (issue 28 item 4): the robots that made no progress for a stated
time while the formation was out of its band, when, and why.

A robot *stalls* over a span of the log when, for at least ``STALL_AFTER`` [s] of simulated
time, it stays within ``PROGRESS`` [m] of where the span began (its true pose, /world/poses)
while the formation's e(F) (/formation/error) is above the band e_2 at every tick, and its
process is up (a killed or frozen robot is an outage, not a stall). Why, from what the robot
said on the span (its /agents/<id>/status and, for the leader, its /wire/leader/group), the
first that holds on at least half of the span's statuses:

- ``stale state``: its state is degraded (``degraded`` "stale", "slow" or "stop"), or the
  leader slows because its followers' states are stale (group reason "stale");
- ``safety``: the safety layer changed its command (its ``safety_acts`` counter grew);
- ``waiting for the leader``: a follower in mode WAIT (no leader state or slot, or waiting for
  the leader to come level);
- ``waiting for its followers``: the leader slowed for its formation (group reason "lagging",
  "error" or "stopped");
- ``blocked``: it commands motion (its /wire/robot/<id>/cmd ``v``) but does not move: an
  obstacle or a robot holds it;
- else ``stopped`` (its law commanded no motion).

The figures are the run's own, from its log; nothing here is estimated from the wall clock.
"""

from __future__ import annotations

import math

STALL_AFTER = 20.0  # [s] simulated: no progress for this long is a stall
PROGRESS = 0.1  # [m] a robot that stays within this of where it was made no progress
POSES = "/world/poses"
ERROR = "/formation/error"
GROUP = "/wire/leader/group"
MOVING = 0.05  # [m/s] a commanded speed above this is a command to move
WHY = (
    "stale state",
    "safety",
    "waiting for the leader",
    "waiting for its followers",
    "blocked",
    "stopped",
)


def find_stalls(
    log, band: float, outages=(), after: float = STALL_AFTER, progress: float = PROGRESS
) -> list[dict]:
    """The stalls of ``log`` (a world.mcaplog.RunLog) with band ``band`` [m], each
    ``{"robot", "t", "until", "seconds", "why"}`` (times [s] simulated), sorted by ``t``;
    ``outages``: (robot, t_start, t_end, kind) spans when a robot's process was down."""
    e_F = {round(m["t"], 6): m.get("e_F") for _, m in _msgs(log, ERROR)}
    ticks = []  # (t, {robot: (x, y)}, out of band)
    for _, m in _msgs(log, POSES):
        robots = m.get("robots")
        if not isinstance(robots, dict):
            continue
        e = e_F.get(round(m["t"], 6))
        out = isinstance(e, int | float) and math.isfinite(e) and e > band
        xy = {r: (p["x"], p["y"]) for r, p in robots.items() if isinstance(p, dict)}
        ticks.append((float(m["t"]), xy, out))
    found = []
    for rid in sorted({r for _, xy, _ in ticks for r in xy}):
        down = [(a, b) for r, a, b, _ in outages if r == rid]
        for t0, t1 in _spans(ticks, rid, down, progress):
            if t1 - t0 >= after - 1e-9:
                why = _why(log, rid, t0, t1)
                found.append({"robot": rid, "t": t0, "until": t1, "seconds": t1 - t0, "why": why})
    return sorted(found, key=lambda s: (s["t"], s["robot"]))


def _msgs(log, channel: str):
    for t, m in log.channels.get(channel, ()):
        if isinstance(m, dict) and isinstance(m.get("t"), int | float):
            yield t, m


def _spans(ticks, rid: str, down, progress: float):
    """The spans (t0, t1) [s] over which ``rid`` stayed within ``progress`` [m] of where the
    span began, out of the band at every tick and not down."""
    start = None  # (t0, x0, y0)
    t_last = None
    for t, xy, out in ticks:
        p = xy.get(rid)
        ok = out and p is not None and not any(a <= t <= b for a, b in down)
        if ok and start is not None and math.hypot(p[0] - start[1], p[1] - start[2]) <= progress:
            t_last = t
            continue
        if start is not None and t_last is not None:
            yield start[0], t_last
        start, t_last = ((t, p[0], p[1]), t) if ok else (None, None)
    if start is not None and t_last is not None:
        yield start[0], t_last


def _why(log, rid: str, t0: float, t1: float) -> str:
    """The first reason of WHY that holds on at least half of the span's statuses."""
    st = [m for _, m in _msgs(log, f"/agents/{rid}/status") if t0 <= m["t"] <= t1]
    group = [m for _, m in _msgs(log, GROUP) if m.get("src") == rid and t0 <= m["t"] <= t1]
    if not st:
        return "stopped"
    half = len(st) / 2.0

    def share(pred, msgs=st) -> bool:
        return bool(msgs) and sum(1 for m in msgs if pred(m)) >= len(msgs) / 2.0

    if share(lambda m: m.get("degraded") in ("stale", "slow", "stop")) or share(
        lambda m: m.get("reason") == "stale", group
    ):
        return "stale state"
    acts = [m.get("safety_acts") for m in st if isinstance(m.get("safety_acts"), int)]
    grew = sum(1 for a, b in zip(acts, acts[1:], strict=False) if b > a)
    if acts and grew >= max(1.0, half - 1):
        return "safety"
    if share(lambda m: m.get("mode") == "WAIT"):
        return "waiting for the leader"
    if share(lambda m: m.get("reason") in ("lagging", "error", "stopped"), group):
        return "waiting for its followers"
    cmds = [m for _, m in _msgs(log, f"/wire/robot/{rid}/cmd") if t0 <= m["t"] <= t1]
    if share(lambda m: isinstance(m.get("v"), int | float) and abs(m["v"]) > MOVING, cmds):
        return "blocked"
    return "stopped"


def stalls_text(stalls) -> str:
    """One line: each stall as ``robot from t=.. s for .. s (why)``."""
    return "; ".join(
        f"{s['robot']} from t={s['t']:.1f} s for {s['seconds']:.0f} s ({s['why']})" for s in stalls
    )

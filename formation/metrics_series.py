"""What each recorded channel says over time (:mod:`formation.metrics`): the channels' names,
e(F) (eq 3) as logged and as recomputed from ``/world/poses`` and ``/formation/spec``, its
convergence, the frame's curvature switches, the followers' modes and outages, the spacings and
the message counters, each from a :class:`world.mcaplog.RunLog`."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from formation.agents.core import Pose, Slot, Twist
from formation.world.mcaplog import RunLog, check_contract

POSES = "/world/poses"
SPEC = "/formation/spec"
ERROR = "/formation/error"
FRAME = "/formation/frame"
CONTACTS = "/world/contacts"
FAULTS = "/faults/events"  # injected: the run's own fault model only (world.faultlog)
FAULT_REPORTS = "/faults/reports"  # what robots say was injected on their links: reports
STATUS_PREFIX = "/agents/"
STATUS_SUFFIX = "/status"
REJECTED = "/wire/rejected"
COUNTERS = ("sent", "received", "dropped", "invalid", "rejected", "safety_acts", "late")
FOLLOWER_MODES = ("OTR", "SDR")
# Process faults of /faults/events (world.server): the event that starts an outage, the one
# that ends it, and the mode a robot is shown in meanwhile.
OUTAGE_EVENTS = {"kill": ("restart", "DEAD"), "freeze": ("resume", "FROZEN")}

Segment = tuple[float, float, str]  # (t_start [s], t_end [s], mode)

# A switch of the leader's curvature: a jump of the frame's k of more than SWITCH_DK between two
# ticks. The leader's path-following correction decays over a few ticks after a switch (jumps
# of up to ~0.05 1/m measured); jumps within SWITCH_GRACE of a switch belong to it.
SWITCH_DK = 0.02  # [1/m]
SWITCH_GRACE = 10.0  # [s] after a switch, e(F) outside the band does not unsettle a run


@dataclass(frozen=True, slots=True)
class SwitchTransient:
    """e(F) after one switch of the leader's curvature (after the run first entered the band)."""

    t: float  # [s] the switch: first tick in the new frame
    k_from: float  # [1/m] the frame's curvature the tick before
    k_to: float  # [1/m] at the switch
    peak_e_F: float  # [m] the largest e(F) from the switch until back in the band
    t_peak: float  # [s]
    t_back: float | None  # [s] the first tick from the switch on with e(F) <= band
    recovery: float | None  # [s] t_back - t (0: never left the band); None if never back


# ---------------------------------------------------------------------------------------------


def control_period(log: RunLog, times: list[float]) -> float | None:
    """The run's control period T [s]: the recorder's metadata, else the shortest step
    between two ticks of ``times`` (None with fewer than two)."""
    try:
        T = float(log.metadata.get("run", {}).get("control_period", "nan"))
    except (TypeError, ValueError):
        T = math.nan
    if math.isfinite(T) and T > 0.0:
        return T
    steps = [b - a for a, b in itertools.pairwise(times) if b > a]
    return min(steps) if steps else None


def log_gaps(times: list[float], T: float | None) -> list[tuple[float, float, int]]:
    """Spans of control ticks missing from a tick series ``times`` [s] at period ``T``:
    (first missing tick, last missing tick, how many), in time order.

    The world sends every tick and the recorder logs each one on /world/poses, so a step
    longer than 1.5 T means the recorder never got the ticks in between (its link was closed,
    e.g. while it was frozen longer than the zenoh lease).
    """
    if T is None or T <= 0.0:
        return []
    out = []
    for a, b in itertools.pairwise(times):
        if b - a > 1.5 * T:
            n = round((b - a) / T) - 1
            out.append((a + T, b - T, n))
    return out


def error_series(log: RunLog) -> list[tuple[float, float]]:
    """e(F) [m] over time [s]: the recorder's ``/formation/error``, else recomputed."""
    check_contract(log)
    items = sorted(log.channels.get(ERROR, ()), key=lambda tm: tm[0])
    if items:
        return [(t, float(m["e_F"])) for t, m in items if m.get("e_F") is not None]
    return recompute_error(log)


def time_to_converge(series: list[tuple[float, float]], band: float) -> float | None:
    """First time [s] from which e(F) stays within ``band`` [m] to the end; None if never."""
    if not series:
        return None
    last_out = -1
    for i, (_, e) in enumerate(series):
        if not (e <= band):  # NaN counts as outside
            last_out = i
    if last_out == len(series) - 1:
        return None
    return series[last_out + 1][0]


def time_to_converge_graced(
    series: list[tuple[float, float]], band: float, switches: list[float], grace: float
) -> float | None:
    """First time [s] from which e(F) stays within ``band`` [m] to the end, not counting the
    ticks within [t_s, t_s + grace) of each switch t_s [s]; the tick found is in the band, and
    so is the last one (a run that ends out of its band has not converged). None if never."""
    if not series or not (series[-1][1] <= band):
        return None

    def excused(t: float) -> bool:
        return any(ts - 1e-9 <= t < ts + grace - 1e-9 for ts in switches)

    found = None
    for t, e in reversed(series):
        if e <= band:
            found = t
        elif not excused(t):
            break
    return found


def frame_series(log: RunLog) -> list[tuple[float, float]]:
    """The frame's curvature k [1/m] at every tick [s] of ``/formation/frame`` (the leader's
    input); empty for a log without it."""
    items = sorted(log.channels.get(FRAME, ()), key=lambda tm: tm[0])
    return [(t, float(m["k"])) for t, m in items if m.get("k") is not None]


def curvature_switches(
    frames: list[tuple[float, float]], dk: float = SWITCH_DK, merge: float = SWITCH_GRACE
) -> list[tuple[float, float, float]]:
    """The switches of the leader's curvature: (t [s], k before, k at t [1/m]) where k jumps
    by more than ``dk`` between two ticks; a jump within ``merge`` [s] of the previous switch
    is part of it (the leader's correction settling)."""
    out: list[tuple[float, float, float]] = []
    for (_, ka), (tb, kb) in itertools.pairwise(frames):
        if abs(kb - ka) > dk:
            if out and tb - out[-1][0] < merge - 1e-9:
                continue
            out.append((tb, ka, kb))
    return out


def switch_transients(
    series: list[tuple[float, float]], switches: list[tuple[float, float, float]], band: float
) -> list[SwitchTransient]:
    """Peak e(F) and the time back into ``band`` after each switch that comes after e(F) first
    entered the band."""
    entered = next((t for t, e in series if e <= band), None)
    if entered is None:
        return []
    out = []
    for ts, ka, kb in switches:
        if ts < entered:
            continue
        after = [(t, e) for t, e in series if t >= ts - 1e-9]
        if not after:
            continue
        t_back = next((t for t, e in after if e <= band), None)
        upto = [(t, e) for t, e in after if t_back is None or t <= t_back + 1e-9]
        t_peak, peak = max(upto, key=lambda te: te[1])
        rec = None if t_back is None else t_back - ts
        out.append(SwitchTransient(ts, ka, kb, peak, t_peak, t_back, rec))
    return out


def spec_timeline(log: RunLog) -> list[tuple[float, str, dict[str, Slot]]]:
    """The desired shapes in time order: (t [s], leader id, {follower: Slot})."""
    check_contract(log)
    out = []
    for t, m in zip(*log.series(SPEC), strict=True):
        slots = {f: Slot(float(s["d_q"]), float(s["l_q"])) for f, s in m["followers"].items()}
        out.append((t, str(m["leader"]), slots))
    return out


def spec_at(timeline: list[tuple[float, str, dict[str, Slot]]], t: float):
    """The spec in force at time ``t`` [s] (the first one before any)."""
    current = timeline[0] if timeline else None
    for item in timeline:
        if item[0] <= t + 1e-9:
            current = item
        else:
            break
    return current


def _formation_error():
    """agents.geometry.formation_error, imported when first needed."""
    from formation.agents.geometry import formation_error

    return formation_error


def recompute(log: RunLog, measured: bool = False) -> list[tuple[float, Any]]:
    """(t [s], FormationError) at every ``/world/poses`` tick, from the log's ground truth,
    its ``/formation/spec`` and the frame of ``/formation/frame`` (the leader's input; the
    leader's measured v, omega of ``/world/poses`` where a tick has none, or with
    ``measured``), through ``agents.geometry.formation_error`` (eqs 1-3, 20)."""
    check_contract(log)
    formation_error = _formation_error()
    timeline = spec_timeline(log)
    if not timeline:
        return []
    frames = {round(t, 6): m for t, m in log.channels.get(FRAME, ())}
    out = []
    for t, m in zip(*log.series(POSES), strict=True):
        spec = spec_at(timeline, t)
        _, leader, slots = spec
        robots = m["robots"]
        if leader not in robots or not all(f in robots for f in slots):
            continue
        poses = {rid: Pose(r["x"], r["y"], r["yaw"]) for rid, r in robots.items()}
        frame = frames.get(round(t, 6)) if not measured else None
        if frame is not None:  # the leader's input (Sec. 2), as the recorder logged it
            twist = Twist(float(frame["v"]), float(frame["omega"]))
            out.append((t, formation_error(poses, leader, twist, slots, k=float(frame["k"]))))
            continue
        lr = robots[leader]
        twist = Twist(float(lr.get("v", 0.0)), float(lr.get("omega", 0.0)))
        out.append((t, formation_error(poses, leader, twist, slots)))
    return out


def recompute_error(log: RunLog) -> list[tuple[float, float]]:
    """e(F) [m] (eq 3) at every ``/world/poses`` tick, from ``/world/poses`` and
    ``/formation/spec`` alone."""
    return [(t, float(fe.e_F)) for t, fe in recompute(log)]


def measured_error_series(log: RunLog) -> list[tuple[float, float]]:
    """e(F) [m] in the frame of the leader's measured (v, omega): the recorder's
    ``e_F_measured``, else recomputed from ``/world/poses``."""
    items = sorted(log.channels.get(ERROR, ()), key=lambda tm: tm[0])
    if items and all("e_F_measured" in m for _, m in items):
        return [(t, float(m["e_F_measured"])) for t, m in items]
    return [(t, float(fe.e_F)) for t, fe in recompute(log, measured=True)]


def followers_and_leader(log: RunLog) -> tuple[str | None, list[str]]:
    """Leader and followers: from the specs, else from the status channels."""
    timeline = spec_timeline(log)
    if timeline:
        leader = timeline[-1][1]
        followers = sorted({f for _, _, slots in timeline for f in slots})
        return leader, followers
    ids = sorted(status_ids(log))
    return None, ids


def status_ids(log: RunLog) -> list[str]:
    """Robot ids that have an ``/agents/<id>/status`` channel."""
    out = []
    for topic in log.topics(STATUS_PREFIX):
        if topic.endswith(STATUS_SUFFIX):
            out.append(topic[len(STATUS_PREFIX) : -len(STATUS_SUFFIX)])
    return out


def fig2_fallback_share(log: RunLog, robot: str) -> float | None:
    """The share [0, 1] of a follower's statuses whose ``e_F_source`` is "pair" (Fig. 2 on its
    own pair's e(F): it held no fresh formation e(F) from the leader) among those that say
    which; None if none says (a baseline law, the leader, or a log from before the field)."""
    check_contract(log)
    _, src = log.series(f"{STATUS_PREFIX}{robot}{STATUS_SUFFIX}", "e_F_source")
    said = [x for x in src if x in ("formation", "pair")]
    return sum(1 for x in said if x == "pair") / len(said) if said else None


def mode_segments(
    log: RunLog,
    robot: str,
    t_end: float | None = None,
    outages: list[tuple[str, float, float, str]] | None = None,
) -> list[Segment]:
    """Consecutive runs of one mode in a robot's statuses: (t_start, t_end, mode).

    A mode lasts until the next status of another mode; a process outage of ``robot`` (see
    :func:`outages_of`, the default) cuts it and is a segment of its own ("DEAD" or "FROZEN"),
    so a killed robot is never shown in the mode it had before it died.
    """
    check_contract(log)
    times, modes = log.series(f"{STATUS_PREFIX}{robot}{STATUS_SUFFIX}", "mode")
    segs: list[Segment] = []
    for i, (t, mode) in enumerate(zip(times, modes, strict=True)):
        if mode is None:
            continue
        if segs and segs[-1][2] == mode:
            continue
        if segs:
            segs[-1] = (segs[-1][0], t, segs[-1][2])
        segs.append((t, times[i], str(mode)))
    if segs:
        end = times[-1] if t_end is None else max(t_end, times[-1])
        segs[-1] = (segs[-1][0], end, segs[-1][2])
    if outages is None:
        outages = outages_of(log)
    cuts = [(a, b, m) for r, a, b, m in outages if r == robot]
    return _cut(segs, cuts) if cuts else segs


def _cut(segs: list[Segment], cuts: list[tuple[float, float, str]]) -> list[Segment]:
    """``segs`` with the spans ``cuts`` (t_start, t_end, mode) laid over them, in time order."""
    out: list[Segment] = []
    for a, b, m in segs:
        pieces = [(a, b)]
        for c0, c1, _ in cuts:
            nxt = []
            for p0, p1 in pieces:
                if c1 <= p0 or c0 >= p1:
                    nxt.append((p0, p1))
                    continue
                if p0 < c0:
                    nxt.append((p0, c0))
                if c1 < p1:
                    nxt.append((c1, p1))
            pieces = nxt
        out.extend((p0, p1, m) for p0, p1 in pieces if p1 > p0)
    out.extend(cuts)
    return sorted(out, key=lambda g: (g[0], g[1]))


def outages_of(log: RunLog) -> list[tuple[str, float, float, str]]:
    """Process outages from ``/faults/events``: (robot, t_start [s], t_end [s], mode), the
    mode "DEAD" from a ``kill`` to its ``restart`` and "FROZEN" from a ``freeze`` to its
    ``resume`` (the world server's events); an outage never ended lasts to the log's end."""
    out: list[tuple[str, float, float, str]] = []
    open_: dict[tuple[str, str], float] = {}
    ends = {end: start for start, (end, _) in OUTAGE_EVENTS.items()}
    for t, m in zip(*log.series(FAULTS), strict=True):
        kind, robot = str(m.get("kind")), str(m.get("src"))
        if kind in OUTAGE_EVENTS:
            open_.setdefault((robot, kind), t)
        elif kind in ends and (robot, ends[kind]) in open_:
            start = ends[kind]
            out.append((robot, open_.pop((robot, start)), t, OUTAGE_EVENTS[start][1]))
    t_end = log.t_end
    for (robot, kind), t0 in open_.items():
        out.append((robot, t0, max(t0, t_end if t_end is not None else t0), OUTAGE_EVENTS[kind][1]))
    return sorted(out, key=lambda o: (o[1], o[0]))


def handover_time(segs: list[Segment]) -> float | None:
    """First time [s] a follower switches from OTR to SDR (paper Fig. 10)."""
    for prev, cur in zip(segs, segs[1:], strict=False):
        if prev[2] == "OTR" and cur[2] == "SDR":
            return cur[0]
    return None


def min_spacing(log: RunLog) -> tuple[float | None, tuple[str, str] | None, float | None]:
    """Smallest centre distance [m] between two robots over the run, the pair and the time."""
    check_contract(log)
    times, msgs = log.series(POSES)
    ids = sorted({rid for m in msgs for rid in m["robots"]})
    if len(ids) < 2 or not msgs:
        return None, None, None
    index = {rid: i for i, rid in enumerate(ids)}
    xy = np.full((len(msgs), len(ids), 2), np.nan)
    for k, m in enumerate(msgs):
        for rid, r in m["robots"].items():
            xy[k, index[rid]] = (r["x"], r["y"])
    iu, ju = np.triu_indices(len(ids), 1)
    dist = np.linalg.norm(xy[:, iu] - xy[:, ju], axis=2)  # (ticks, pairs)
    if np.all(np.isnan(dist)):
        return None, None, None
    k, p = np.unravel_index(np.nanargmin(dist), dist.shape)
    return float(dist[k, p]), (ids[iu[p]], ids[ju[p]]), float(times[k])


def counters_by_incarnation(log: RunLog) -> dict[str, list[dict[str, int]]]:
    """Per robot, the last counters reported by each incarnation of its process.

    An agent's status counters restart with its process (a kill and restart), so a robot's
    statuses are split where any counter goes down or where a ``restart`` event of it lies
    between two statuses; the last status before each split holds that incarnation's totals.
    """
    check_contract(log)
    restarts: dict[str, list[float]] = {}
    for t, m in zip(*log.series(FAULTS), strict=True):
        if m.get("kind") == "restart":
            restarts.setdefault(str(m.get("src")), []).append(t)
    out: dict[str, list[dict[str, int]]] = {}
    for rid in status_ids(log):
        items = sorted(log.channels[f"{STATUS_PREFIX}{rid}{STATUS_SUFFIX}"], key=lambda tm: tm[0])
        runs: list[dict[str, int]] = []
        prev: dict[str, int] | None = None
        t_prev = -math.inf
        for t, m in items:
            c = _counters(m.get("counters", m))
            if not c:
                continue
            restarted = prev is not None and (
                any(c.get(k, 0) < v for k, v in prev.items())
                or any(t_prev < tr <= t for tr in restarts.get(rid, ()))
            )
            if prev is None or restarted:
                runs.append(c)
            else:
                runs[-1] = c
            prev, t_prev = c, t
        if runs:
            out[rid] = runs
    return out


def _counters(m: Mapping[str, Any]) -> dict[str, int]:
    return {k: int(m[k]) for k in COUNTERS if isinstance(m.get(k), int | float)}


def message_counters(
    log: RunLog, incarnations: dict[str, list[dict[str, int]]] | None = None
) -> dict[str, int]:
    """The counters of every incarnation of every agent (its last status), summed."""
    if incarnations is None:
        incarnations = counters_by_incarnation(log)
    total: dict[str, int] = {}
    for runs in incarnations.values():
        for c in runs:
            for key, v in c.items():
                total[key] = total.get(key, 0) + v
    return total


def rejected_counts(log: RunLog) -> dict[str, int]:
    """The recorder's rejections per reason: the totals of its newest ``/wire/rejected``
    record (each record holds the totals so far; the last one, written at its end, all)."""
    items = log.channels.get(REJECTED, ())
    if not items:
        return {}
    last = max(items, key=lambda tm: tm[0])[1].get("rejected")
    if not isinstance(last, Mapping):
        return {}
    return {
        str(r)[:32]: int(n)
        for r, n in list(last.items())[:64]
        if isinstance(n, int | float) and math.isfinite(n) and n >= 0
    }

"""Metrics of a recorded run: e(F), convergence, collisions, spacing, messages, modes, faults.

Everything here is computed from a :class:`world.mcaplog.RunLog` (the MCAP channels of
``docs/CONTRACTS.md``). :func:`recompute_error` derives e(F) (eq 3) from ``/world/poses`` and
``/formation/spec`` alone, independently of the recorder's ``/formation/error``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from formation.agents.core import Gains, Pose, Slot, Twist
from formation.stall import STALL_AFTER, find_stalls, stalls_text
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


@dataclass(slots=True)
class RunSummary:
    """The figures of one run (also what ``summary.json`` holds)."""

    label: str
    path: str
    leader: str | None
    followers: list[str]
    t_start: float | None  # [s] simulated
    t_end: float | None  # [s] simulated
    band: float  # [m] permitted band e_2 of e(F)
    final_e_F: float | None  # [m]
    max_e_F: float | None  # [m]
    time_to_converge: float | None  # [s] e(F) <= band from then on to the end, except within
    # SWITCH_GRACE after each switch of the leader's curvature; None if never
    collisions: int
    collisions_robot_robot: int
    collisions_robot_obstacle: int
    min_spacing: float | None  # [m] smallest centre distance between two robots
    min_spacing_pair: tuple[str, str] | None
    min_spacing_t: float | None  # [s]
    messages: dict[str, int]  # counters of the last status of every agent, summed
    modes: dict[str, list[Segment]]  # per follower
    handover: dict[str, float | None]  # [s] first OTR -> SDR switch per follower
    faults: int  # injected, from the run's own fault model (/faults/events)
    faults_by_kind: dict[str, int]
    truncated: bool
    bytes_total: int
    bytes_lost: int
    seconds_lost: float  # [s] of the run missing from a cut log, measured (see loss_of)
    messages_read: int
    ticks_missing: int = 0  # control ticks absent from /world/poses between its first and last
    log_gaps: list[tuple[float, float]] = field(default_factory=list)  # [s] missing tick spans
    metadata: dict[str, str] = field(default_factory=dict)
    # process outages (robot, t_start [s], t_end [s], "DEAD" | "FROZEN"); the counters of each
    # incarnation of a robot's process (its status counters restart with the process)
    outages: list[tuple[str, float, float, str]] = field(default_factory=list)
    incarnations: dict[str, list[dict[str, int]]] = field(default_factory=dict)
    # messages the recorder rejected, per reason (protocol.wire: not what the key's owner may
    # send); the agents' own count is messages["rejected"]
    rejected: dict[str, int] = field(default_factory=dict)
    messages_invalid: int = 0  # log records that are not valid JSON of their channel's shape
    # per follower, the share of its statuses on which Fig. 2 switched on its own pair's e(F)
    # (the fallback) rather than the formation's from the leader; None: its statuses say neither
    fig2_fallback: dict[str, float | None] = field(default_factory=dict)
    time_to_converge_strict: float | None = None  # [s] e(F) <= band at every tick from then on
    time_to_converge_measured: float | None = None  # [s] strict, e(F) in the measured frame
    grace: float = SWITCH_GRACE  # [s] the grace window after each switch
    switches: list[SwitchTransient] = field(default_factory=list)
    worst_recovery: float | None = None  # [s] the longest recovery (inf: one never came back)
    switch_times: list[float] = field(default_factory=list)  # [s] every curvature switch
    # truthful loss (issue 17): the world's last tick where known and where from, the run's
    # planned duration, and the part of the world's run the log lacks
    world_end: float | None = None  # [s] simulated
    world_end_source: str = ""
    planned: float | None = None  # [s] the scenario's duration (the run's metadata)
    seconds_unlogged: float | None = None  # [s] world_end - t_end (None: world_end unknown)
    # faults the robots reported on their incoming links (/faults/reports): what they say,
    # shown beside the injected ones, never counted as injected
    fault_reports: int = 0
    fault_reports_by_kind: dict[str, int] = field(default_factory=dict)
    # robots that made no progress while e(F) was above the band (formation.stall)
    stalled: list[dict] = field(default_factory=list)

    def to_json(self) -> str:
        """The summary as JSON (NaN written as null)."""
        d = asdict(self)
        return json.dumps(_finite(d), indent=2, sort_keys=True)

    def format_table(self) -> str:
        """A two-column text table for the terminal."""
        return format_tables([self])


def _finite(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o


def _fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "?"
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def format_tables(summaries: list[RunSummary]) -> str:
    """One column per run: the figures a person checks first."""
    rows: list[tuple[str, list[str]]] = [
        ("run", [s.label for s in summaries]),
        ("sim time [s]", [_fmt(_span(s), digits=1) for s in summaries]),
        ("final e(F) [m]", [_fmt(s.final_e_F) for s in summaries]),
        ("band e_2 [m]", [_fmt(s.band) for s in summaries]),
        (
            "time to converge [s]",
            [_fmt(s.time_to_converge, digits=1) for s in summaries],
        ),
        ("  strict / grace [s]", [_strict(s) for s in summaries]),
        *(
            [
                (
                    "  strict, measured frame [s]",
                    [_fmt(s.time_to_converge_measured, digits=1) for s in summaries],
                )
            ]
            if any(s.time_to_converge_measured != s.time_to_converge_strict for s in summaries)
            else []
        ),
        ("switch transients", [_switches_text(s) for s in summaries]),
        ("collisions (r-r / r-o)", [_collisions(s) for s in summaries]),
        ("min spacing [m]", [_fmt(s.min_spacing) for s in summaries]),
        (
            "msgs recv/drop/invalid",
            [
                "/".join(str(s.messages.get(k, 0)) for k in ("received", "dropped", "invalid"))
                for s in summaries
            ],
        ),
        ("msgs sent", [str(s.messages.get("sent", "-")) for s in summaries]),
        (
            "rejected (log / agents)",
            [f"{sum(s.rejected.values())} / {s.messages.get('rejected', 0)}" for s in summaries],
        ),
        ("safety acts", [str(s.messages.get("safety_acts", 0)) for s in summaries]),
        ("faults injected", [str(s.faults) for s in summaries]),
    ]
    if any(s.fault_reports or s.faults for s in summaries):  # what robots say, apart
        rows.append(("faults reported by robots", [str(s.fault_reports) for s in summaries]))
    followers = sorted({f for s in summaries for f in s.followers})
    for f in followers:
        rows.append((f"OTR->SDR {f} [s]", [_fmt(s.handover.get(f), digits=1) for s in summaries]))
    for f in followers:
        if any(s.fig2_fallback.get(f) is not None for s in summaries):
            rows.append(
                (f"Fig. 2 on pair e(F) {f}", [_share(s.fig2_fallback.get(f)) for s in summaries])
            )
    if any(s.outages for s in summaries):
        rows.append(("outages", [outages_text(s) for s in summaries]))
    rows.append(("log gaps", [gaps_text(s) for s in summaries]))
    if any(s.stalled for s in summaries):  # formation.stall: shown when a run stalled
        rows.append(
            (
                f"stalled (>= {STALL_AFTER:g} s)",
                [stalls_text(s.stalled) or "none" for s in summaries],
            )
        )
    if any(s.truncated or s.seconds_lost for s in summaries):
        rows.append(("log lost", [_loss(s) for s in summaries]))
    w0 = max(len(r[0]) for r in rows)
    widths = [max(len(r[1][i]) for r in rows) for i in range(len(summaries))]
    lines = []
    for i, (name, vals) in enumerate(rows):
        cells = "  ".join(v.rjust(w) for v, w in zip(vals, widths, strict=True))
        lines.append(f"{name.ljust(w0)}  {cells}")
        if i == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)


def _share(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} % of ticks"


def _span(s: RunSummary) -> float | None:
    if s.t_start is None or s.t_end is None:
        return None
    return s.t_end - s.t_start


def _strict(s: RunSummary) -> str:
    return f"{_fmt(s.time_to_converge_strict, digits=1)} / {_fmt(s.grace, digits=0)}"


def _switches_text(s: RunSummary) -> str:
    """``N, worst R s (peak P m)``: the switches after the run entered its band."""
    if not s.switches:
        return "none"
    worst = max(s.switches, key=lambda w: math.inf if w.recovery is None else w.recovery)
    peak = max(w.peak_e_F for w in s.switches)
    rec = "never back" if worst.recovery is None else f"worst {worst.recovery:.0f} s"
    return f"{len(s.switches)}, {rec} (peak {peak:.2f} m)"


def _collisions(s: RunSummary) -> str:
    return f"{s.collisions} ({s.collisions_robot_robot} / {s.collisions_robot_obstacle})"


def gaps_text(s: RunSummary) -> str:
    """The ticks missing from a run's log, in words: ``none``, ``N ticks (t=a-b s)``, or
    ``N ticks (G gaps)``."""
    if not s.ticks_missing:
        return "none"
    (a, _), (_, b) = s.log_gaps[0], s.log_gaps[-1]
    where = f"t={a:.1f}-{b:.1f} s" if len(s.log_gaps) == 1 else f"{len(s.log_gaps)} gaps"
    return f"{s.ticks_missing} ticks ({where})"


def outages_text(s: RunSummary) -> str:
    """A run's process outages in words: ``none`` or ``f1 dead 60.0-70.0 s, ...``."""
    if not s.outages:
        return "none"
    return ", ".join(f"{r} {m.lower()} {a:.1f}-{b:.1f} s" for r, a, b, m in s.outages)


def _loss(s: RunSummary) -> str:
    if not s.truncated and not s.seconds_lost:
        return "no"
    cut = f"{s.bytes_lost} B of a cut record" if s.bytes_lost else "no summary section"
    return f"{cut}; " + loss_text(
        s.t_end, s.planned, s.seconds_lost, s.world_end, s.world_end_source, s.seconds_unlogged
    )


def loss_text(
    t_end: float | None,
    planned: float | None,
    lost: float,
    world_end: float | None,
    source: str,
    unlogged: float | None,
) -> str:
    """How much of the run its log lacks, measured (never estimated from bytes): the log's last
    tick ``t_end`` [s] against the run's planned duration and the world's last tick where known
    (the values of :func:`loss_of`)."""
    if t_end is None:
        return "the log holds no control tick"
    parts = [f"the log's last tick t={t_end:.1f} s"]
    if planned is not None:
        parts.append(f"{lost:.1f} s of the {planned:g} s run missing")
    if world_end is not None:
        parts.append(
            f"world's last tick t={world_end:.1f} s ({source}): {unlogged or 0.0:.1f} s of it "
            "unlogged"
        )
    else:
        parts.append("world's last tick unknown")
    return ", ".join(parts)


def loss_of(
    log: RunLog,
    t_end: float | None,
    world_end: tuple[float, str] | None,
    T: float | None,
    cut: bool | None = None,
) -> tuple[float | None, str, float | None, float | None, float]:
    """(world's last tick [s], its source, planned duration [s], seconds unlogged, seconds
    lost) of a log whose last control tick is ``t_end``.

    The world's last tick is ``world_end`` (t, source) when the caller knows it (the launcher
    from the world's pipe, the review from the launcher's summary.json), else the world's
    ``end`` or ``abort`` event in the log. The loss is measured from them: the planned
    duration (else the world's last tick) minus the log's last tick, for a log that was cut
    or ends short of the world's last tick; 0 for a whole log; NaN when nothing is known.
    ``cut`` says whether the log was cut (default: whether ``log`` is truncated before the end
    of its data section; a repaired log is whole but its run is not)."""
    md = log.metadata.get("run", {})
    try:
        planned: float | None = float(md["duration"])
    except (KeyError, TypeError, ValueError):
        planned = None
    if planned is not None and not math.isfinite(planned):
        planned = None
    if world_end is None:
        for _, m in reversed(log.channels.get("/world/events", ())):
            if m.get("kind") in ("end", "abort") and _isnum(m.get("t")):
                world_end = (float(m["t"]), "its end event in the log")
                break
    repaired = log.metadata.get("repair", {})  # a log rewritten by formation repair
    if world_end is None and repaired.get("world_end"):
        try:
            world_end = (float(repaired["world_end"]), repaired.get("world_end_source", ""))
        except ValueError:
            world_end = None
    t_w, source = world_end if world_end is not None else (None, "")
    unlogged = None if t_w is None or t_end is None else max(0.0, t_w - t_end)
    # a world stopped early (a signal, its recorder gone) names the tick it stopped at, which
    # it may not have published: up to one tick beyond the log's last is no loss
    short = unlogged is not None and unlogged > 1.5 * (T or 0.0)
    if cut is None:
        cut = (log.truncated and not log.data_complete) or repaired.get("cut") == "true"
    if not cut and not short:
        return t_w, source, planned, unlogged, 0.0
    ref = planned if planned is not None else t_w
    if ref is None or t_end is None:
        return t_w, source, planned, unlogged, math.nan
    return t_w, source, planned, unlogged, max(0.0, ref - t_end)


def _isnum(x: Any) -> bool:
    return (type(x) is float or type(x) is int) and math.isfinite(x)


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


def default_band(log: RunLog) -> float:
    """The permitted band of e(F): the run's metadata (``band`` or ``e_2``), else Gains.e_2."""
    md = log.metadata.get("run", {})
    for key in ("band", "e_2"):
        if key in md:
            try:
                return float(md[key])
            except ValueError:
                pass
    return Gains().e_2


def summarize(
    log: RunLog,
    band: float | None = None,
    label: str | None = None,
    world_end: tuple[float, str] | None = None,
) -> RunSummary:
    """The figures of one run (see :class:`RunSummary`); ``band`` [m] defaults to
    :func:`default_band`; ``world_end`` (t [s], where from): the world's last tick, when the
    caller knows it (see :func:`loss_of`)."""
    check_contract(log)  # messages of a wrong shape are counted invalid, never a crash
    band = default_band(log) if band is None else float(band)
    md = dict(log.metadata.get("run", {}))
    leader, followers = followers_and_leader(log)
    series = error_series(log)
    switches = curvature_switches(frame_series(log))
    transients = switch_transients(series, switches, band)
    recoveries = [math.inf if w.recovery is None else w.recovery for w in transients]
    times, _ = log.series(POSES)
    t_start = times[0] if times else log.t_start
    t_end = times[-1] if times else log.t_end
    contacts = [m for _, m in log.channels.get(CONTACTS, ())]
    n_rr = sum(1 for c in contacts if c.get("kind") == "robot-robot")
    n_ro = sum(1 for c in contacts if c.get("kind") == "robot-obstacle")
    dmin, pair, t_min = min_spacing(log)
    T = control_period(log, times)
    gaps = log_gaps(times, T)
    w_end, w_src, planned, unlogged, lost = loss_of(log, t_end, world_end, T)
    outs = outages_of(log)
    modes = {f: mode_segments(log, f, t_end, outs) for f in followers}
    incarnations = counters_by_incarnation(log)
    faults = [m for _, m in log.channels.get(FAULTS, ())]
    by_kind = _by_kind(faults)
    reports = [m for _, m in log.channels.get(FAULT_REPORTS, ())]
    return RunSummary(
        label=label or md.get("label") or md.get("scenario") or log.path,
        path=log.path,
        leader=leader,
        followers=followers,
        t_start=t_start,
        t_end=t_end,
        band=band,
        final_e_F=series[-1][1] if series else None,
        max_e_F=max((e for _, e in series), default=None),
        time_to_converge=time_to_converge_graced(
            series, band, [w[0] for w in switches], SWITCH_GRACE
        ),
        time_to_converge_strict=time_to_converge(series, band),
        time_to_converge_measured=time_to_converge(measured_error_series(log), band),
        switches=transients,
        worst_recovery=max(recoveries, default=None),
        switch_times=[w[0] for w in switches],
        collisions=len(contacts),
        collisions_robot_robot=n_rr,
        collisions_robot_obstacle=n_ro,
        min_spacing=dmin,
        min_spacing_pair=pair,
        min_spacing_t=t_min,
        messages=message_counters(log, incarnations),
        modes=modes,
        handover={f: handover_time(s) for f, s in modes.items()},
        faults=len(faults),
        faults_by_kind=by_kind,
        fault_reports=len(reports),
        fault_reports_by_kind=_by_kind(reports),
        truncated=log.truncated,
        bytes_total=log.bytes_total,
        bytes_lost=log.bytes_lost if log.truncated else 0,
        seconds_lost=lost,
        world_end=w_end,
        world_end_source=w_src,
        planned=planned,
        seconds_unlogged=unlogged,
        messages_read=log.messages_read,
        ticks_missing=sum(n for _, _, n in gaps),
        log_gaps=[(a, b) for a, b, _ in gaps],
        metadata={k: v for k, v in md.items() if k != "scenario_toml"},
        outages=outs,
        incarnations=incarnations,
        rejected=rejected_counts(log),
        messages_invalid=log.messages_invalid,
        fig2_fallback={f: fig2_fallback_share(log, f) for f in followers},
        stalled=find_stalls(log, band, outs),
    )


def _by_kind(events: list) -> dict[str, int]:
    out: dict[str, int] = {}
    for f in events:
        out[str(f.get("kind"))] = out.get(str(f.get("kind")), 0) + 1
    return out


def fault_windows(log: RunLog) -> list[tuple[float, float | None, str]]:
    """Injected faults as (t_start [s], t_end [s] or None for an instant, kind).

    A window comes from an event's ``detail`` (``end``/``until``/``duration``), or from a
    ``<kind>_start`` / ``<kind>_end`` pair of events.
    """
    check_contract(log)
    out: list[tuple[float, float | None, str]] = []
    open_: dict[tuple[str, str, str], float] = {}
    for t, m in zip(*log.series(FAULTS), strict=True):
        kind = str(m.get("kind", "fault"))
        detail = m.get("detail")
        end = None
        if isinstance(detail, Mapping):
            try:
                if detail.get("end") is not None:
                    end = float(detail["end"])
                elif detail.get("until") is not None:
                    end = float(detail["until"])
                elif detail.get("duration") is not None:
                    end = t + float(detail["duration"])
            except (TypeError, ValueError):  # a detail of another shape: an instant
                end = None
        key = (_base_kind(kind), str(m.get("src", "")), str(m.get("dst", "")))
        if kind.endswith(("_start", "-start", ":start")):
            open_[key] = t
            continue
        if kind.endswith(("_end", "-end", ":end")) and key in open_:
            out.append((open_.pop(key), t, key[0]))
            continue
        out.append((t, end, kind))
    for key, t0 in open_.items():
        out.append((t0, log.t_end, key[0]))
    return sorted(out, key=lambda w: w[0])


def _base_kind(kind: str) -> str:
    for suffix in ("_start", "-start", ":start", "_end", "-end", ":end"):
        if kind.endswith(suffix):
            return kind[: -len(suffix)]
    return kind

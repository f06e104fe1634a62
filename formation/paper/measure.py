"""Measuring one run of an experiment from its MCAP log (through formation.review /
formation.metrics): what the claims need, in times [s] and lengths [m]."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from formation.paper.plan import V_MOVING, RunResult

log = logging.getLogger("formation.paper")


# ---------------------------------------------------------------------------------------------
# Measuring a run (from its MCAP log, through formation.review / formation.metrics).


@dataclass(slots=True)
class Measured:
    """What the claims need of one run; times [s], lengths [m]."""

    name: str
    label: str
    band: float  # e_2 of the run's scenario
    followers: list[str]  # in the scenario's order: d_1 is the first one's offset
    t: list[float]  # sample times of /formation/error
    e_F: list[float]
    d: dict[str, list[float]]
    l: dict[str, list[float]]  # noqa: E741  (the paper's symbol)
    d_q: dict[str, list[float]]  # desired values in force at each sample
    l_q: dict[str, list[float]]
    x: dict[str, list[float]]  # each follower's x at each sample (NaN if unknown)
    spec_times: list[float]  # when a desired shape took effect
    modes: dict[str, list[tuple[float, float, str]]]
    collisions_rr: int
    collisions_ro: int
    min_spacing: float | None
    t_eval: float  # end of the evaluation window: the leader's arrival (or the last sample)
    passage: tuple[float, float] | None  # x-span of the passage, from the scenario's obstacles
    summary: dict[str, Any] = field(default_factory=dict)
    k: list[float] = field(default_factory=list)  # [1/m] the frame's curvature at each sample
    e_F_fixed: list[float] = field(default_factory=list)  # [m] eq 3 with the straight Q(L)
    switches: list[float] = field(default_factory=list)  # [s] the leader's curvature switches
    grace: float = 0.0  # [s] grace window after each switch (formation.metrics.SWITCH_GRACE)
    safety: dict[str, list[float]] = field(default_factory=dict)  # cumulative safety acts
    # What each follower's law had at each sample (its /agents/<id>/status): its mode and its
    # own offset error e_d = d - d_q [m] (from its estimate of the leader, not the ground truth)
    law_mode: dict[str, list[str | None]] = field(default_factory=dict)
    law_e_d: dict[str, list[float]] = field(default_factory=dict)
    gains: Any = None  # the run's agents.core.Gains ([control]): its form, k_1, k_2, ...
    period: float = 1.0  # [s] the control period T
    sensed: bool = False  # the shape is sensed by the leader ([formation.sensed]), not scheduled
    width: list[float] = field(default_factory=list)  # [m] sensed width at each sample (NaN: none)


def passage_span(obstacles: Sequence[Any]) -> tuple[float, float] | None:
    """The x-span shared by the polygon obstacles (the blocks either side of a passage)."""
    spans = [
        (min(p[0] for p in o.points), max(p[0] for p in o.points))
        for o in obstacles
        if o.kind == "polygon" and o.points
    ]
    if len(spans) < 2:
        return None
    lo, hi = max(s[0] for s in spans), min(s[1] for s in spans)
    return (lo, hi) if hi > lo else None


def leader_arrival(times: Sequence[float], speeds: Sequence[float]) -> float | None:
    """The last time [s] the leader moved (speed >= V_MOVING); None if it never did."""
    last = None
    for t, v in zip(times, speeds, strict=True):
        if abs(v) >= V_MOVING:
            last = t
    return last


def check_run(mcap: str, scenario: Any) -> str | None:
    """What makes a completed run unusable, or None: a robot that never sent a status, or a
    leader that never moved (the world ran, but the robots did not take part)."""
    from formation import metrics
    from formation.world.mcaplog import read_log

    rl = read_log(mcap, exclude=("/wire/",))
    silent = [
        r.id
        for r in scenario.robots
        if not rl.channels.get(f"{metrics.STATUS_PREFIX}{r.id}{metrics.STATUS_SUFFIX}")
    ]
    if silent:
        return f"no status from {', '.join(silent)} in the log"
    leader = scenario.leader or next(r.id for r in scenario.robots if r.role == "leader")
    _, msgs = rl.series(metrics.POSES)
    speeds = [m["robots"][leader]["v"] for m in msgs if leader in m["robots"]]
    if leader_arrival(range(len(speeds)), speeds) is None:
        return "the leader never moved"
    return None


def measure(result: RunResult, scenario: Any) -> Measured:
    """Read one run's log and derive the series the claims use."""
    from formation import metrics
    from formation.review import load_run

    band = scenario.control.e_2
    r = load_run(result.mcap, label=result.name, band=band)
    followers = [s.id for s in scenario.robots if s.role == "follower"]
    leader = scenario.leader or next(s.id for s in scenario.robots if s.role == "leader")
    t = list(r.t_err)
    ptimes, pmsgs = r.log.series(metrics.POSES)
    pos = {tp: m["robots"] for tp, m in zip(ptimes, pmsgs, strict=True)}
    lt = [tp for tp, m in zip(ptimes, pmsgs, strict=True) if leader in m["robots"]]
    lv = [m["robots"][leader]["v"] for m in pmsgs if leader in m["robots"]]
    arrival = leader_arrival(lt, lv)
    last = t[-1] if t else 0.0
    t_eval = last if arrival is None else min(last, arrival)
    timeline = r.spec
    d: dict[str, list[float]] = {}
    ll: dict[str, list[float]] = {}
    dq: dict[str, list[float]] = {}
    lq: dict[str, list[float]] = {}
    xs: dict[str, list[float]] = {}
    for f in followers:
        s = r.followers.get(f)
        by_t = dict(zip(s.t, zip(s.d, s.l, strict=True), strict=True)) if s else {}
        d[f] = [by_t.get(tt, (math.nan, math.nan))[0] for tt in t]
        ll[f] = [by_t.get(tt, (math.nan, math.nan))[1] for tt in t]
        dq[f], lq[f] = [], []
        for tt in t:
            spec = metrics.spec_at(timeline, tt)
            slot = spec[2].get(f) if spec else None
            dq[f].append(slot.d_q if slot else math.nan)
            lq[f].append(slot.l_q if slot else math.nan)
        xs[f] = [float(pos[tt][f]["x"]) if tt in pos and f in pos[tt] else math.nan for tt in t]
    frames = {tf: float(fm["k"]) for tf, fm in r.log.channels.get(metrics.FRAME, ())}
    fixed = {
        te: float(em.get("e_F_fixed", math.nan)) for te, em in r.log.channels.get(metrics.ERROR, ())
    }
    safety: dict[str, list[float]] = {}
    for f in followers:
        st_t, st_n = r.log.series(
            f"{metrics.STATUS_PREFIX}{f}{metrics.STATUS_SUFFIX}", "safety_acts"
        )
        by = dict(zip(st_t, st_n, strict=True))
        safety[f] = [float(by[tt]) if by.get(tt) is not None else math.nan for tt in t]
    law_mode: dict[str, list[str | None]] = {}
    law_e_d: dict[str, list[float]] = {}
    for f in followers:
        st_t, st_m = r.log.series(f"{metrics.STATUS_PREFIX}{f}{metrics.STATUS_SUFFIX}")
        by = dict(zip(st_t, st_m, strict=True))
        law_mode[f] = [by[tt].get("mode") if tt in by else None for tt in t]
        law_e_d[f] = [
            float(by[tt]["e_d"]) if tt in by and by[tt].get("e_d") is not None else math.nan
            for tt in t
        ]
    from formation.review import sensed_width

    wt, ws = sensed_width(r)
    by_w = dict(zip(wt, ws, strict=True))
    s = r.summary
    return Measured(
        name=result.name,
        label=r.label,
        band=band,
        followers=followers,
        t=t,
        e_F=list(r.e_F),
        d=d,
        l=ll,
        d_q=dq,
        l_q=lq,
        x=xs,
        spec_times=[item[0] for item in timeline],
        modes={f: list(s.modes.get(f, [])) for f in followers},
        collisions_rr=s.collisions_robot_robot,
        collisions_ro=s.collisions_robot_obstacle,
        min_spacing=s.min_spacing,
        t_eval=t_eval,
        passage=passage_span(scenario.obstacles),
        summary={
            "final_e_F": s.final_e_F,
            "time_to_converge_whole_run": s.time_to_converge,
            "collisions": s.collisions,
            "faults": s.faults,
            "handover": s.handover,
        },
        k=[frames.get(tt, math.nan) for tt in t],
        e_F_fixed=[fixed.get(tt, math.nan) for tt in t],
        switches=list(s.switch_times),
        grace=s.grace,
        safety=safety,
        law_mode=law_mode,
        law_e_d=law_e_d,
        gains=scenario.control,
        period=scenario.control_period,
        sensed=scenario.formation.sensed is not None,
        width=[by_w.get(tt, math.nan) for tt in t],
    )


# -- pure measures on series ----------------------------------------------------------------


def settling_time(
    t: Sequence[float], err: Sequence[float], bound: float, t_end: float | None = None
) -> float | None:
    """First sample time [s] from which ``err <= bound`` holds at every sample up to
    ``t_end`` (default: the last); None if it does not hold at the last one. NaN is outside."""
    idx = [i for i, ti in enumerate(t) if t_end is None or ti <= t_end + 1e-9]
    if not idx:
        return None
    last_out = None
    for i in idx:
        if not (err[i] <= bound):
            last_out = i
    if last_out is None:
        return t[idx[0]]
    if last_out == idx[-1]:
        return None
    return t[last_out + 1]


def window_mean(t: Sequence[float], x: Sequence[float], t0: float, t1: float) -> float | None:
    """Mean of the finite samples with ``t0 <= t <= t1``; None if there are none."""
    vals = [
        v for ti, v in zip(t, x, strict=True) if t0 - 1e-9 <= ti <= t1 + 1e-9 and math.isfinite(v)
    ]
    return sum(vals) / len(vals) if vals else None


def mode_switches(segs: Sequence[tuple[float, float, str]], t0: float, t1: float) -> int:
    """Number of OTR <-> SDR switches that happen within [t0, t1] [s]."""
    n = 0
    for prev, cur in zip(segs, segs[1:], strict=False):
        if {prev[2], cur[2]} == {"OTR", "SDR"} and t0 - 1e-9 <= cur[0] <= t1 + 1e-9:
            n += 1
    return n


def first_regulation(segs: Sequence[tuple[float, float, str]]) -> str | None:
    """The first of OTR / SDR a follower runs (after WAIT and the initial ALIGN)."""
    for seg in segs:
        if seg[2] in ("OTR", "SDR"):
            return seg[2]
    return None


def handovers(segs: Sequence[tuple[float, float, str]]) -> tuple[float | None, float | None]:
    """(first, last) OTR -> SDR switch times [s]."""
    times = [
        cur[0]
        for prev, cur in zip(segs, segs[1:], strict=False)
        if (prev[2], cur[2]) == ("OTR", "SDR")
    ]
    return (times[0], times[-1]) if times else (None, None)


def abs_error(x: Sequence[float], x_q: Sequence[float]) -> list[float]:
    return [abs(a - b) for a, b in zip(x, x_q, strict=True)]


# ---------------------------------------------------------------------------------------------

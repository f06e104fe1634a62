"""Metrics of a recorded run: e(F), convergence, collisions, spacing, messages, modes, faults.

Everything here is computed from a :class:`world.mcaplog.RunLog` (the MCAP channels of
``docs/CONTRACTS.md``). :func:`recompute_error` derives e(F) (eq 3) from ``/world/poses`` and
``/formation/spec`` alone, independently of the recorder's ``/formation/error``.

Here the summary of a run (:func:`summarize`, :class:`RunSummary`) and the loss of a cut log;
the series of each channel in :mod:`formation.metrics_series`, the terminal table and the texts
in :mod:`formation.metrics_text` (both re-exported here).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from formation.agents.core import Gains
from formation.metrics_series import (  # noqa: F401  (re-exported: metrics.POSES, ...)
    CONTACTS,
    COUNTERS,
    ERROR,
    FAULT_REPORTS,
    FAULTS,
    FOLLOWER_MODES,
    FRAME,
    OUTAGE_EVENTS,
    POSES,
    REJECTED,
    SPEC,
    STATUS_PREFIX,
    STATUS_SUFFIX,
    SWITCH_DK,
    SWITCH_GRACE,
    Segment,
    SwitchTransient,
    _counters,
    _cut,
    _formation_error,
    control_period,
    counters_by_incarnation,
    curvature_switches,
    error_series,
    fig2_fallback_share,
    followers_and_leader,
    frame_series,
    handover_time,
    log_gaps,
    measured_error_series,
    message_counters,
    min_spacing,
    mode_segments,
    outages_of,
    recompute,
    recompute_error,
    rejected_counts,
    spec_at,
    spec_timeline,
    status_ids,
    switch_transients,
    time_to_converge,
    time_to_converge_graced,
)
from formation.metrics_text import (  # noqa: F401  (re-exported: metrics._fmt, ...)
    _collisions,
    _fmt,
    _loss,
    _share,
    _span,
    _strict,
    _switches_text,
    format_tables,
    gaps_text,
    loss_text,
    outages_text,
)
from formation.stall import find_stalls
from formation.world.mcaplog import RunLog, check_contract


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

"""A recorded run read for review (:mod:`formation.review`): its MCAP log, summary and the
series the figures draw, the fault windows and dropped messages, and the labels of overlaid runs
(what differs between their recorded scenarios)."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from formation import metrics
from formation.world.mcaplog import MCAP_MAGIC, SCENE_CHANNEL, RunLog, read_log

RUN_FILE = "run.mcap"  # the launcher's log in a run's folder
_EXCLUDE = ("/wire/",)  # raw wire copies: not needed for review


class ReviewError(ValueError):
    """Bad input to the review: a path that is not a run, a bad flag value."""


@dataclass(slots=True)
class FollowerSeries:
    """One follower's offset and spacing over time."""

    t: list[float] = field(default_factory=list)  # [s]
    d: list[float] = field(default_factory=list)  # [m]
    l: list[float] = field(default_factory=list)  # [m]  # noqa: E741  (the paper's symbol)


@dataclass(slots=True)
class RunData:
    """A run read for review: its log, summary and the series the figures draw."""

    label: str
    log: RunLog
    summary: metrics.RunSummary
    t_err: list[float]
    e_F: list[float]
    followers: dict[str, FollowerSeries]
    spec: list[tuple[float, str, dict[str, Any]]]
    faults: list[tuple[float, float | None, str]]  # windows (t0, t1 or None, kind)
    contacts: list[dict[str, Any]]
    obstacles: dict[str, Any] | None  # the last "obstacles" scene entity
    arena: dict[str, Any] | None
    drops: list[tuple[float, str, str]] = field(default_factory=list)  # (t [s], cause, to)
    scenario: dict[str, Any] = field(default_factory=dict)  # the recorded scenario TOML
    bursts: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # per receiver


# ---------------------------------------------------------------------------------------------
# Reading runs


def resolve_run(path: str) -> str:
    """The MCAP file of a run given as its folder or as the file itself; a path that is not a
    run's MCAP log raises :class:`ReviewError` with one line saying why."""
    if os.path.isdir(path):
        mcap = os.path.join(path, RUN_FILE)
        if not os.path.isfile(mcap):
            raise ReviewError(f"{path}: a folder without {RUN_FILE} (not a run's folder)")
        path = mcap
    elif not os.path.exists(path):
        raise ReviewError(f"{path}: no such file or folder")
    elif not os.path.isfile(path):
        raise ReviewError(f"{path}: not a regular file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as e:
        raise ReviewError(f"{path}: cannot read: {e.strerror or e}") from None
    if not head:
        raise ReviewError(f"{path}: empty file, not an MCAP log")
    if head != MCAP_MAGIC:
        hint = " (give the run's folder or its run.mcap)" if _near_run(path) else ""
        raise ReviewError(f"{path}: not an MCAP file{hint}")
    return path


def _near_run(path: str) -> bool:
    return os.path.isfile(os.path.join(os.path.dirname(os.path.abspath(path)), RUN_FILE))


def _world_end(rl: RunLog, path: str) -> tuple[float, str] | None:
    """The world's last tick and its source when the log lacks the world's end event (the
    recorder died first): the launcher's, from summary.json beside the log."""
    from formation.repair import launcher_world_end

    if any(m.get("kind") in ("end", "abort") for _, m in rl.channels.get("/world/events", ())):
        return None  # metrics.loss_of takes it from the log
    return launcher_world_end(path)


def load_run(path: str, label: str | None = None, band: float | None = None) -> RunData:
    """Read a run and derive what the figures need."""
    rl = read_log(path, exclude=_EXCLUDE)
    # the world's last tick: its end event in the log, else the launcher's summary.json
    summary = metrics.summarize(rl, band=band, label=label, world_end=_world_end(rl, path))
    if rl.truncated:
        summary.label = f"{summary.label} (truncated)"
    followers: dict[str, FollowerSeries] = {}
    t_err: list[float] = []
    e_F: list[float] = []
    items = sorted(rl.channels.get(metrics.ERROR, ()), key=lambda tm: tm[0])
    if items:
        for t, m in items:
            t_err.append(t)
            e_F.append(float(m["e_F"]))
            for fid, fm in (m.get("followers") or {}).items():
                s = followers.setdefault(fid, FollowerSeries())
                s.t.append(t)
                s.d.append(float(fm["d"]))
                s.l.append(float(fm["l"]))
    else:
        for t, fe in metrics.recompute(rl):
            t_err.append(t)
            e_F.append(float(fe.e_F))
            for fid, f in fe.followers.items():
                s = followers.setdefault(fid, FollowerSeries())
                s.t.append(t)
                s.d.append(float(f.d))
                s.l.append(float(f.l))
    obstacles, arena = _scene_static(rl)
    scenario = _recorded_scenario(rl)
    return RunData(
        label=summary.label,
        log=rl,
        summary=summary,
        t_err=t_err,
        e_F=e_F,
        followers=followers,
        spec=metrics.spec_timeline(rl),
        faults=fault_spans(rl, scenario),
        contacts=[m for _, m in rl.channels.get(metrics.CONTACTS, ())],
        obstacles=obstacles,
        arena=arena,
        drops=message_drops(rl),
        scenario=scenario,
        bursts=_bursts_by_receiver(rl),
    )


def _recorded_scenario(rl: RunLog) -> dict[str, Any]:
    """The scenario the run recorded in its metadata, parsed and validated like ``formation
    run`` does (so a built-in's file and its overridden dump compare equal), as a dict; the
    raw TOML where it no longer parses, ``{}`` without one."""
    import dataclasses

    from formation.world.scenario import ScenarioError, parse_scenario

    text = rl.metadata.get("run", {}).get("scenario_toml", "")
    if not text:
        return {}
    try:
        return dataclasses.asdict(parse_scenario(text, source=rl.path))
    except ScenarioError:
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError:
            return {}


def _scene_static(rl: RunLog) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    obstacles = arena = None
    for _, m in rl.channels.get(SCENE_CHANNEL, ()):
        for e in m.get("entities", ()):
            if e.get("id") == "obstacles":
                obstacles = e
            elif e.get("id") == "arena":
                arena = e
    return obstacles, arena


def fault_spans(
    rl: RunLog, scenario: dict[str, Any] | None = None
) -> list[tuple[float, float | None, str]]:
    """The fault windows a time axis shades, (t0 [s], t1 [s] or None for an instant, kind):
    process outages ("kill", "freeze": :func:`formation.metrics.outages_of`), partitions
    (the recorded scenario's windows, else the span of the messages they dropped), burst-loss
    bad states (``good->bad`` to ``bad->good`` events), and what else
    :func:`formation.metrics.fault_windows` finds; per-message events are drops, not windows
    (:func:`message_drops`)."""
    out: list[tuple[float, float | None, str]] = []
    for _, t0, t1, mode in metrics.outages_of(rl):
        out.append((t0, t1, "kill" if mode == "DEAD" else "freeze"))
    generic = metrics.fault_windows(rl)
    parts = ((scenario or {}).get("faults") or {}).get("partitions") or []
    windows = [(float(p["start"]), float(p["end"])) for p in parts if "start" in p and "end" in p]
    if not windows:  # no recorded scenario: windows from the events themselves
        windows = [(a, b) for a, b, k in generic if k == "partition" and b is not None and b > a]
    if not windows:
        times, kinds = rl.series(metrics.FAULTS, "kind")
        T = metrics.control_period(rl, rl.series(metrics.POSES)[0]) or 1.0
        cuts = [t for t, k in zip(times, kinds, strict=True) if k == "partition"]
        windows = [(a, b + T) for a, b in _cluster(cuts, 1.5 * T)]
    out.extend((a, b, "partition") for a, b in windows)
    out.extend((a, b, "burst") for a, b in _burst_states(rl))
    # per-message events are drops (a rug), and process events are the outages above
    skip = {"partition", "drop", "corrupt", "duplicate", "reorder", "burst", "restart", "resume"}
    skip |= set(metrics.OUTAGE_EVENTS)
    out.extend(w for w in generic if w[2] not in skip)
    return sorted(out, key=lambda w: (w[0], w[2]))


def _cluster(times: list[float], gap: float = 1.5) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for t in sorted(times):
        if out and t - out[-1][1] <= gap:
            out[-1] = (out[-1][0], t)
        else:
            out.append((t, t))
    return out


def _bursts_by_receiver(rl: RunLog) -> dict[str, list[tuple[float, float]]]:
    dsts = {
        str(m.get("dst"))
        for _, m in rl.channels.get(metrics.FAULTS, ())
        if m.get("kind") == "burst"
    }
    return {d: _burst_states(rl, d) for d in sorted(dsts)}


def _burst_states(rl: RunLog, dst: str | None = None) -> list[tuple[float, float]]:
    """Time spans in which any link (to ``dst`` only, if given) was in the bad state of its
    burst-loss chain, merged."""
    bad: dict[tuple[str, str], float] = {}
    spans: list[tuple[float, float]] = []
    for t, m in zip(*rl.series(metrics.FAULTS), strict=True):
        if m.get("kind") != "burst" or dst is not None and str(m.get("dst")) != dst:
            continue
        link = (str(m.get("src")), str(m.get("dst")))
        if m.get("detail") == "good->bad":
            bad.setdefault(link, t)
        elif m.get("detail") == "bad->good" and link in bad:
            spans.append((bad.pop(link), t))
    t_end = rl.t_end
    spans.extend((t0, t_end if t_end is not None else t0) for t0 in bad.values())
    merged: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
        else:
            merged.append((a, b))
    return merged


def message_drops(rl: RunLog) -> list[tuple[float, str, str]]:
    """Every message the fault layer dropped or corrupted: (t [s] sent, cause, receiver), the
    cause ``loss``, ``burst``, ``partition`` or ``corrupt`` (agents.faults' events)."""
    out: list[tuple[float, str, str]] = []
    for t, m in zip(*rl.series(metrics.FAULTS), strict=True):
        kind, dst = m.get("kind"), str(m.get("dst", ""))
        if kind == "partition" or kind == "corrupt":
            out.append((t, str(kind), dst))
        elif kind == "drop":
            detail = str(m.get("detail", ""))
            out.append((t, "burst" if detail.endswith("burst") else "loss", dst))
    return out


# ---------------------------------------------------------------------------------------------
# Labels of overlaid runs: what differs between them


_LINK_FIELDS = (  # (key, label, unit) of a link rule, in this order
    ("latency", "latency", " s"),
    ("jitter", "jitter", " s"),
    ("loss", "loss", ""),
    ("corrupt", "corrupt", ""),
    ("reorder", "reorder", ""),
    ("duplicate", "duplicate", ""),
)


def describe_faults(scenario: dict[str, Any]) -> list[str]:
    """The faults of a recorded scenario as short words: ``loss 0.2``, ``latency 0.3 s``,
    ``burst 0.05,0.3``, ``partition leader@60-70``, ``kill f1@60-70``, ``no compensation``."""
    f = scenario.get("faults") or {}
    words: list[str] = []
    for rule in f.get("links") or ():
        links = list(rule.get("links") or ["*"])
        where = "" if links == ["*"] else f" ({','.join(map(str, links))})"
        for key, name, unit in _LINK_FIELDS:
            v = rule.get(key)
            if isinstance(v, int | float) and v:
                words.append(f"{name} {v:g}{unit}{where}")
        b = rule.get("burst")
        if isinstance(b, dict) and b.get("p_gb"):
            words.append(f"burst {b.get('p_gb', 0):g},{b.get('p_bg', 0):g}{where}")
    for p in f.get("partitions") or ():
        who = ",".join(map(str, p.get("isolate") or ())) or ",".join(
            "-".join(map(str, ln)) if isinstance(ln, list) else str(ln)
            for ln in p.get("links") or ()
        )
        words.append(f"partition {who}@{_num(p.get('start'))}-{_num(p.get('end'))}")
    for p in f.get("processes") or ():
        until = p.get("until")
        span = f"{_num(p.get('at'))}" + (f"-{_num(until)}" if until is not None else "")
        words.append(f"{p.get('kind', 'kill')} {p.get('robot')}@{span}")
    if f.get("compensation") is False:
        words.append("no compensation")
    return words


def _num(v: Any) -> str:
    return f"{v:g}" if isinstance(v, int | float) else str(v)


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: repr(d)}


def difference_labels(scenarios: Sequence[dict[str, Any]]) -> list[str]:
    """A label per run from what differs between the recorded scenarios of runs of one
    scenario: their faults' words that not all share, then any other differing field
    (``seed 2``, ``duration 100``); ``no faults`` for a run without the others' faults, ``""``
    where nothing differs."""
    words = [describe_faults(s) for s in scenarios]
    common = set.intersection(*(set(w) for w in words)) if words else set()
    skip = ("faults", "description", "name", "source", "text", "zenoh")
    flats = [_flat({k: v for k, v in s.items() if k not in skip}) for s in scenarios]
    keys = sorted({k for f in flats for k in f})
    differ = [k for k in keys if len({f.get(k) for f in flats}) > 1]
    out = []
    for w, f in zip(words, flats, strict=True):
        parts = [x for x in w if x not in common]
        for k in differ:
            v = f.get(k)
            parts.append(f"{k.rsplit('.', 1)[-1]} {v.strip(chr(39)) if v else '-'}")
        if not parts and any(len(x) > len(common) for x in words):
            parts = ["no faults"]
        out.append(", ".join(parts))
    return out


def _unique_labels(runs: list[RunData]) -> None:
    """Runs sharing a label are relabelled by what differs between them; ``#n`` only for runs
    whose recorded scenarios are identical."""
    groups: dict[str, list[RunData]] = {}
    for r in runs:
        groups.setdefault(r.label, []).append(r)
    for label, group in groups.items():
        if len(group) < 2:
            continue
        diffs = difference_labels([r.scenario for r in group])
        alone = len(group) == len(runs)  # every run of one scenario: the differences say it all
        for r, d in zip(group, diffs, strict=True):
            r.label = (d if alone else f"{label}: {d}") if d else label
    seen: dict[str, int] = {}
    for r in runs:
        n = seen.get(r.label, 0)
        seen[r.label] = n + 1
        if n:
            r.label = f"{r.label} #{n + 1}"
    for r in runs:
        r.summary.label = r.label

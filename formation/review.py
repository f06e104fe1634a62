"""Review of recorded runs: a summary table and the figures a paper would print.

``formation review RUN [RUN2 ...] [--out DIR] [--label ...] [--format png|pdf|svg]
[--animate]`` takes each run's folder (holding ``run.mcap``) or its MCAP file (also a
truncated one: what is complete is used, and the loss is reported), prints a summary per run
and writes the figures with every run overlaid, by default into ``RUN/figures`` next to the
first run's log:

- ``offsets``: offsets d_i vs time with their desired values d_q (paper Figs 4-5);
- ``spacings``: spacings l_i vs time with their desired values l_q (Figs 6-7);
- ``error``: e(F) (eq 3) vs time with its permitted band e_2, and the messages the network
  faults dropped per second;
- ``modes``: each follower's OTR/SDR mode timeline, a dead or frozen process as an outage
  (Fig. 10);
- ``paths``: paths with synchronized formation snapshots joined, obstacles, and a zoomed
  panel on the narrowest passage (Fig. 8; Fig. 9 for the passages).

Fault windows (process outages, partitions, burst-loss states) are shaded on the time axes,
one colour per kind, and each dropped message is a tick of a rug at the bottom; collisions
(``/world/contacts``) are marked. Overlaid runs of one scenario are labelled by what differs
between them (``loss 0.2``, ``kill f1@60-70``), read from each run's recorded scenario.
``--animate`` adds the run's animation (:mod:`formation.animate`). matplotlib (Agg, no pyplot
state) is imported only here and there.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from formation import metrics
from formation.world.mcaplog import MCAP_MAGIC, SCENE_CHANNEL, RunLog, read_log

log = logging.getLogger(__name__)

FIGURES = ("offsets", "spacings", "error", "modes", "paths")
FORMATS = ("png", "pdf", "svg")
RUN_FILE = "run.mcap"  # the launcher's log in a run's folder
MODE_COLORS = {
    "OTR": "#e6862e",
    "SDR": "#3a9e4f",
    "ALIGN": "#8c8c8c",
    "STOP": "#c0392b",
    "WAIT": "#d9c84a",
    "LEAD": "#6a51a3",
    "DEAD": "#262626",
    "FROZEN": "#5dade2",
}
MODE_HATCH = {"DEAD": "xx", "FROZEN": ".."}
# fault windows on the time axes: one colour per kind
FAULT_COLORS = {
    "kill": "#262626",
    "freeze": "#2e86c1",
    "partition": "#8e44ad",
    "burst": "#f0b27a",
}
FAULT_NAMES = {
    "kill": "process killed",
    "freeze": "process frozen",
    "partition": "partition",
    "burst": "burst loss (bad state)",
}
OTHER_FAULT_COLOR = "#bcbd22"
# messages the network faults dropped (or corrupted): a rug, one colour per cause
DROP_COLORS = {"loss": "#8c564b", "burst": "#d35400", "partition": "#8e44ad", "corrupt": "#ff7f0e"}
GAP_COLOR = "#7f7f7f"
COLLISION_COLOR = "#d62728"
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


@dataclass(slots=True)
class ReviewResult:
    """What :func:`review` produced: one summary per run and the figure files."""

    summaries: list[metrics.RunSummary]
    figures: dict[str, str]  # name -> file path
    runs: list[RunData] = field(default_factory=list, repr=False)

    def format_table(self) -> str:
        return metrics.format_tables(self.summaries)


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


def paper_figure(runs: Sequence[RunData], what: str) -> str:
    """The paper's figure a review figure is compared with (``" (cf. paper Fig. 9 left)"``),
    from the scenario's description, or ``""`` when it cites none. ``what`` is one of
    :data:`FIGURES`."""
    refs = set()
    for r in runs:
        desc = str(r.scenario.get("description", ""))
        m = re.search(r"Fig\. ?(\d+)( left| right)?", desc)
        fig = int(m.group(1)) if m else None
        if fig == 8 or "Table 1" in desc:  # the paper's triangle: Figs 4-8
            refs.add({"offsets": "Figs 4-5", "spacings": "Figs 6-7", "paths": "Fig. 8"}.get(what))
        elif fig == 9:  # the passages: Fig. 9 (paths), Fig. 10 (modes)
            side = (m.group(2) or "").strip()
            upper = {"left": " upper", "right": " lower"}.get(side, "")
            refs.add({"paths": f"Fig. 9 {side}".rstrip(), "modes": f"Fig. 10{upper}"}.get(what))
        else:
            refs.add(None)
    refs.discard(None)
    return f" (cf. paper {', '.join(sorted(refs))})" if refs else ""


# ---------------------------------------------------------------------------------------------
# Figures


def _figure(nrows: int = 1, ncols: int = 1, height: float = 3.0, width: float = 9.0, **kw):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, max(2.6, height * nrows)), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _all_followers(runs: Sequence[RunData]) -> list[str]:
    ids: list[str] = []
    for r in runs:
        for f in list(r.summary.followers) + list(r.followers):
            if f not in ids:
                ids.append(f)
    return ids


def _mark_events(ax, runs: Sequence[RunData], rug: bool = True, to: str | None = None) -> None:
    """On a time axis: fault windows shaded (one colour per kind, one legend entry per kind),
    ticks missing from the log hatched, collisions as vertical lines, and a rug of the
    messages dropped (those to robot ``to`` only, if given) along the bottom edge."""
    from matplotlib.transforms import blended_transform_factory

    seen: set[str] = set()

    def once(label: str) -> str:  # one legend entry per label; "_" hides it from the legend
        if label in seen:
            return "_" + label
        seen.add(label)
        return label

    for r in runs:
        for t0, t1 in r.summary.log_gaps:  # a line drawn across one joins what was logged
            ax.axvspan(
                t0,
                max(t1, t0 + 1e-9),
                color=GAP_COLOR,
                alpha=0.25,
                lw=0,
                hatch="//",
                label=once("not recorded"),
            )
        windows = r.faults
        if to is not None:  # a follower's panel: the bad states of the links to it
            windows = [w for w in windows if w[2] != "burst"]
            windows += [(a, b, "burst") for a, b in r.bursts.get(to, ())]
        for t0, t1, kind in windows:
            color = FAULT_COLORS.get(kind, OTHER_FAULT_COLOR)
            lab = once(FAULT_NAMES.get(kind, f"fault: {kind}"))
            if t1 is not None and t1 > t0:
                alpha = 0.25 if kind == "burst" else 0.18
                ax.axvspan(t0, t1, color=color, alpha=alpha, lw=0, label=lab)
            else:
                ax.axvline(t0, color=color, lw=1.0, ls="--", alpha=0.8, label=lab)
        for c in r.contacts:
            t = float(c["t"])
            ax.axvline(t, color=COLLISION_COLOR, lw=0.8, ls=":", label=once("collision"))
    if not rug:
        return
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for cause in DROP_COLORS:
        ts = [t for r in runs for t, c, d in r.drops if c == cause and to in (None, d)]
        if ts:
            ax.plot(
                ts,
                [0.0] * len(ts),
                "|",
                ms=7,
                mew=0.8,
                color=DROP_COLORS[cause],
                transform=trans,
                clip_on=False,
                label=once(f"message {'corrupted' if cause == 'corrupt' else 'dropped'}: {cause}"),
            )


def _fig_legend(fig, axes, extra: Sequence[Any] = (), ncols: int = 4, skip=None) -> None:
    """One legend below the figure's axes, each label once, so that it covers no data;
    ``skip(label)`` leaves an axes' label out."""
    handles: dict[str, Any] = {}
    for h in extra:
        handles.setdefault(h.get_label(), h)
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if not lab.startswith("_") and not (skip and skip(lab)):
                handles.setdefault(lab, h)
    if not handles:
        return
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    if not hasattr(fig.canvas, "get_renderer"):
        FigureCanvasAgg(fig)
    renderer = fig.canvas.get_renderer()
    for n in range(min(ncols, len(handles)), 0, -1):  # as many columns as fit the width
        lg = fig.legend(
            list(handles.values()),
            list(handles),
            loc="outside lower center",
            fontsize=8,
            ncols=n,
            frameon=False,
        )
        if n == 1 or lg.get_window_extent(renderer).width <= 0.98 * fig.bbox.width:
            return
        lg.remove()


def _mark_switches(ax, runs: Sequence[RunData], legend: set[str]) -> None:
    """The leader's curvature switches (formation.metrics.curvature_switches) as thin
    dash-dotted lines on a time axis, one legend entry per run."""
    for r in runs:
        lab = f"{r.label}: curvature switch" if len(runs) > 1 else "curvature switch"
        for ts in r.summary.switch_times:
            first = lab not in legend
            legend.add(lab)
            ax.axvline(ts, color="0.45", lw=0.7, ls="-.", alpha=0.7, label=lab if first else None)


def _desired_steps(r: RunData, fid: str, key: str) -> tuple[list[float], list[float]]:
    """A desired value (``d_q`` or ``l_q``) of one follower as a step function of time."""
    ts: list[float] = []
    vs: list[float] = []
    for t, _, slots in r.spec:
        if fid in slots:
            ts.append(t)
            vs.append(float(getattr(slots[fid], key)))
    if not ts:
        return ts, vs
    t_end = r.summary.t_end if r.summary.t_end is not None else ts[-1]
    ts.append(max(t_end, ts[-1]))
    vs.append(vs[-1])
    if r.summary.t_start is not None and r.summary.t_start < ts[0]:
        ts.insert(0, r.summary.t_start)
        vs.insert(0, vs[0])
    return ts, vs


def _run_label(runs: Sequence[RunData], j: int, single: str) -> str:
    return single if len(runs) == 1 else runs[j].label


PASSAGE_SUFFIX = "/passage"  # /agents/<leader>/passage: the sensed width (agents.passage)


def sensed_width(r: RunData) -> tuple[list[float], list[float]]:
    """(t [s], width [m]) the leader sensed across its path ahead; empty if not sensed."""
    for topic, msgs in r.log.channels.items():
        if topic.startswith("/agents/") and topic.endswith(PASSAGE_SUFFIX):
            return [t for t, _ in msgs], [float(m["width"]) for _, m in msgs]
    return [], []


def _plot_width(ax, runs: Sequence[RunData], colors) -> bool:
    """The sensed width on a right-hand axis of ``ax`` (dotted), beside d_q; whether any."""
    twin = None
    for j, r in enumerate(runs):
        ts, ws = sensed_width(r)
        if not ts:
            continue
        twin = twin or ax.twinx()
        twin.plot(ts, ws, color=colors[j], lw=1.0, ls=":", alpha=0.9)
    if twin is not None:
        twin.set_ylabel("sensed width [m]", fontsize=8)
        twin.set_ylim(bottom=0.0)
    return twin is not None


def _per_follower(runs: Sequence[RunData], what: str):
    from matplotlib.lines import Line2D

    key, sym, desired, title = {
        "d": ("d", "d", "d_q", "Offsets $d_i$ to the leader's trajectory"),
        "l": ("l", "l", "l_q", "Spacings $l_i$ to the leader"),
    }[what]
    fids = _all_followers(runs)
    n = max(1, len(fids))
    fig, axes = _figure(n, 1, height=3.0 if n <= 3 else 2.0, sharex=True)
    colors = _colors(len(runs))
    widths = False
    for i, fid in enumerate(fids or ["-"]):
        ax = axes[i][0]
        for j, r in enumerate(runs):
            s = r.followers.get(fid)
            name = f"${sym}_{{{i + 1}}}$ ({fid})"
            label = name if len(runs) == 1 else f"{r.label}: {name}"
            if s is not None and s.t:
                ax.plot(s.t, getattr(s, key), color=colors[j], lw=1.6, label=label)
            ts, vs = _desired_steps(r, fid, desired)
            if ts:
                ax.plot(
                    ts,
                    vs,
                    color=colors[j],
                    lw=1.1,
                    ls="--",
                    drawstyle="steps-post",
                    alpha=0.8,
                    label="_desired",
                )
        _mark_events(ax, runs, to=fid)  # the rug: messages dropped on their way to fid
        _mark_switches(ax, runs, set())
        if what == "d" and _plot_width(ax, runs, colors):
            widths = True
        ax.set_ylabel(f"${sym}_{{{i + 1}}}$ [m]")
        ax.set_title(f"follower {fid}", fontsize=9, loc="left")
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel("time t [s]")
    sym_q = desired.replace("_", "_{") + "}"
    want = Line2D([], [], color="black", lw=1.1, ls="--", label=f"desired ${sym_q}$")
    if widths:  # beside d_q: the free width the leader sensed ahead (right axis)
        sensed = Line2D([], [], color="black", lw=1.0, ls=":", label="sensed width (right axis)")
        want = [want, sensed]
    else:
        want = [want]
    runs_h = [
        Line2D([], [], color=colors[j], lw=1.6, label=_run_label(runs, j, "measured"))
        for j in range(len(runs))
    ]
    # the measured lines keep their names ("$d_1$ (f1)"), but the legend shows each run once
    _fig_legend(fig, [a[0] for a in axes], extra=[*runs_h, *want], skip=lambda lab: "$" in lab)
    fig.suptitle(title + paper_figure(runs, "offsets" if what == "d" else "spacings"))
    return fig


def plot_offsets(runs: Sequence[RunData]):
    """Offsets d_i [m] vs time [s] with desired d_q (paper Figs 4-5); returns the Figure."""
    return _per_follower(runs, "d")


def plot_spacings(runs: Sequence[RunData]):
    """Spacings l_i [m] vs time [s] with desired l_q (paper Figs 6-7); returns the Figure."""
    return _per_follower(runs, "l")


def plot_error(runs: Sequence[RunData]):
    """e(F) [m] (eq 3) vs time [s] with the band e_2 and the time to converge, and below it
    the messages dropped per second of simulated time."""
    import numpy as np

    has_drops = any(r.drops for r in runs)
    fig, axes = _figure(
        2 if has_drops else 1,
        1,
        height=1.0,
        sharex=True,
        gridspec_kw={"height_ratios": [4, 1] if has_drops else [1]},
    )
    fig.set_size_inches(9.0, 4.6 if has_drops else 3.8)
    ax = axes[0][0]
    colors = _colors(len(runs))
    bands = sorted({r.summary.band for r in runs})
    for b in bands:
        ax.axhspan(0.0, b, color="#2ca02c", alpha=0.10, lw=0)
        ax.axhline(b, color="#2ca02c", lw=1.0, ls="--", label=f"band $e_2$ = {b:g} m")
    for j, r in enumerate(runs):
        tc = r.summary.time_to_converge
        conv = f"converged {tc:.1f} s" if tc is not None else "not converged"
        ax.plot(r.t_err, r.e_F, color=colors[j], lw=1.6, label=f"{r.label}: e(F), {conv}")
        if tc is not None:
            ax.axvline(tc, color=colors[j], lw=1.0, ls="-.", alpha=0.8)
    _mark_events(ax, runs, rug=False)
    _mark_switches(ax, runs, set())
    ax.set_ylabel("formation error e(F) [m]")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.set_title("Formation error e(F) (eq. 3) and its permitted band", fontsize=10)
    if has_drops:
        sx = axes[1][0]
        t_hi = max((r.summary.t_end or 0.0) for r in runs)
        edges = np.arange(0.0, math.floor(t_hi) + 2.0, 1.0)
        if len(runs) == 1:
            r = runs[0]
            causes = [c for c in DROP_COLORS if any(cc == c for _, cc, _ in r.drops)]
            sx.hist(
                [[t for t, cc, _ in r.drops if cc == c] for c in causes],
                bins=edges,
                stacked=True,
                color=[DROP_COLORS[c] for c in causes],
                label=[f"dropped/s: {c}" for c in causes],
            )
        else:
            for j, r in enumerate(runs):
                if r.drops:
                    counts, _ = np.histogram([t for t, _, _ in r.drops], bins=edges)
                    sx.stairs(counts, edges, color=colors[j], lw=1.2, label="_")
        sx.set_ylabel("dropped\n[1/s]", fontsize=8)
        sx.grid(True, alpha=0.3)
        sx.set_xlabel("time t [s]")
    else:
        ax.set_xlabel("time t [s]")
    _fig_legend(fig, [a[0] for a in axes], ncols=3)
    return fig


def plot_modes(runs: Sequence[RunData]):
    """Each follower's control regulation (OTR/SDR, ...) over time [s] (paper Fig. 10); a
    dead or frozen process is an outage bar of its own."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    rows = [(r, f) for r in runs for f in r.summary.followers]
    fig, axes = _figure(1, 1, height=max(1.8, 0.5 * len(rows) + 1.4), width=10.0)
    ax = axes[0][0]
    seen: set[str] = set()
    for y, (r, fid) in enumerate(rows):
        for t0, t1, mode in r.summary.modes.get(fid, ()):
            ax.broken_barh(
                [(t0, max(t1 - t0, 1e-6))],
                (y - 0.35, 0.7),
                facecolor=MODE_COLORS.get(mode, "#cccccc"),
                edgecolor="white" if mode in MODE_HATCH else "none",
                hatch=MODE_HATCH.get(mode),
                lw=0,
            )
            seen.add(mode)
        h = r.summary.handover.get(fid)
        if h is not None:
            ax.plot([h], [y], marker="v", color="black", ms=6, ls="none", label="_handover")
    if len(runs) == 1:
        others = [w for w in runs[0].faults if w[2] not in ("kill", "freeze")]
        _mark_events(ax, [_with_faults(runs[0], others)])  # outages are bars here
    else:  # each run's faults over its own rows only
        seen_kinds: set[str] = set()
        y = 0
        for r in runs:
            n_rows = len(r.summary.followers)
            if n_rows:
                _mark_rows(ax, r, y - 0.45, y + n_rows - 0.55, seen_kinds)
            y += n_rows
    _mark_switches(ax, runs, set())
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([fid if len(runs) == 1 else f"{r.label}: {fid}" for r, fid in rows])
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.invert_yaxis()
    ax.set_xlabel("time t [s]")
    ax.set_title("Control regulation per follower" + paper_figure(runs, "modes"), fontsize=10)
    order = [m for m in MODE_COLORS if m in seen] + sorted(seen - set(MODE_COLORS))
    handles: list[Any] = [
        Patch(
            facecolor=MODE_COLORS.get(m, "#cccccc"),
            edgecolor="white" if m in MODE_HATCH else "none",
            hatch=MODE_HATCH.get(m),
            label={"DEAD": "DEAD (process killed)", "FROZEN": "FROZEN (process stopped)"}.get(m, m),
        )
        for m in order
    ]
    if any(r.summary.handover.get(f) is not None for r, f in rows):
        handles.append(Line2D([], [], marker="v", color="black", ls="none", label="first OTR→SDR"))
    _fig_legend(fig, [ax], extra=handles, ncols=6)
    ax.grid(True, axis="x", alpha=0.3)
    return fig


def _mark_rows(ax, r: RunData, y0: float, y1: float, seen: set[str]) -> None:
    """One run's fault windows (not its outages: bars of their own) and collisions over the
    rows ``y0``..``y1`` of a mode timeline."""
    from matplotlib.patches import Rectangle

    for t0, t1, kind in r.faults:
        if kind in ("kill", "freeze"):
            continue
        name = FAULT_NAMES.get(kind, f"fault: {kind}")
        label = name if name not in seen else "_" + name
        seen.add(name)
        color = FAULT_COLORS.get(kind, OTHER_FAULT_COLOR)
        if t1 is not None and t1 > t0:
            ax.add_patch(
                Rectangle((t0, y0), t1 - t0, y1 - y0, color=color, alpha=0.18, lw=0, label=label)
            )
        else:
            ax.vlines(t0, y0, y1, color=color, lw=1.0, ls="--", label=label)
    for c in r.contacts:
        label = "collision" if "collision" not in seen else "_collision"
        seen.add("collision")
        ax.vlines(float(c["t"]), y0, y1, color=COLLISION_COLOR, lw=0.8, ls=":", label=label)


def _with_faults(r: RunData, faults: list[tuple[float, float | None, str]]):
    """A shallow copy of ``r`` with other fault windows (for drawing only)."""
    import copy

    c = copy.copy(r)
    c.faults = faults
    return c


def _draw_obstacles(ax, entity: dict[str, Any] | None, arena: dict[str, Any] | None) -> bool:
    from matplotlib.patches import Circle, Polygon, Rectangle
    from matplotlib.transforms import Affine2D

    drawn = False
    if entity is not None:
        style = {"facecolor": "#9e9e9e", "edgecolor": "#424242", "alpha": 0.8}
        for c in entity.get("cylinders", ()):
            p = c["pose"]["position"]
            ax.add_patch(Circle((p["x"], p["y"]), 0.5 * c["size"]["x"], **style))
            drawn = True
        for c in entity.get("cubes", ()):
            p, q = c["pose"]["position"], c["pose"]["orientation"]
            w, h = c["size"]["x"], c["size"]["y"]
            yaw = 2.0 * math.atan2(q["z"], q["w"])
            rect = Rectangle((p["x"] - 0.5 * w, p["y"] - 0.5 * h), w, h, **style)
            rect.set_transform(Affine2D().rotate_around(p["x"], p["y"], yaw) + ax.transData)
            ax.add_patch(rect)
            drawn = True
        for ln in entity.get("lines", ()):
            pts = [(pt["x"], pt["y"]) for pt in ln["points"]]
            if ln.get("type") == 0:  # LINE_STRIP: a wall segment
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, color="#424242", lw=3.0, solid_capstyle="butt", label="_wall")
            else:
                ax.add_patch(Polygon(pts, closed=True, **style))
            drawn = True
    if arena is not None:
        for ln in arena.get("lines", ()):
            pts = [(pt["x"], pt["y"]) for pt in ln["points"]]
            ax.add_patch(Polygon(pts, closed=True, fill=False, edgecolor="black", lw=1.2))
    return drawn


def obstacle_boxes(entity: dict[str, Any] | None) -> list[tuple[float, float, float, float]]:
    """Axis-aligned bounds (xmin, ymin, xmax, ymax) [m] of each obstacle of a scene entity."""
    out: list[tuple[float, float, float, float]] = []
    if entity is None:
        return out
    for c in entity.get("cylinders", ()):
        p, r = c["pose"]["position"], 0.5 * c["size"]["x"]
        out.append((p["x"] - r, p["y"] - r, p["x"] + r, p["y"] + r))
    for c in entity.get("cubes", ()):
        p, h = c["pose"]["position"], 0.5 * math.hypot(c["size"]["x"], c["size"]["y"])
        out.append((p["x"] - h, p["y"] - h, p["x"] + h, p["y"] + h))
    for ln in entity.get("lines", ()):
        xs = [pt["x"] for pt in ln["points"]]
        ys = [pt["y"] for pt in ln["points"]]
        out.append((min(xs), min(ys), max(xs), max(ys)))
    return out


def passage_window(
    boxes: list[tuple[float, float, float, float]],
    paths: list[tuple[list[float], list[float]]],
    margin: float = 12.0,
) -> tuple[float, float, float, float] | None:
    """The region a zoomed panel shows: the narrowest gap between two obstacles that overlap
    in x and that a path passes between, widened by ``margin`` [m] along x and fitted to the
    paths in y; None without such a pair."""
    best = None
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            lo, hi = (a, b) if a[1] < b[1] else (b, a)
            x0, x1 = max(a[0], b[0]), min(a[2], b[2])
            gap = hi[1] - lo[3]
            if x1 <= x0 or gap <= 0.0:
                continue
            between = any(
                x0 <= x <= x1 and lo[3] <= y <= hi[1]
                for xs, ys in paths
                for x, y in zip(xs, ys, strict=True)
            )
            if between and (best is None or gap < best[0]):
                best = (gap, x0, x1, lo[3], hi[1])
    if best is None:
        return None
    _, x0, x1, y0, y1 = best
    wx0, wx1 = x0 - margin, x1 + margin
    ys = [y for xs, yy in paths for x, y in zip(xs, yy, strict=True) if wx0 <= x <= wx1]
    pad = 1.0
    return wx0, min([y0, *ys]) - pad, wx1, max([y1, *ys]) + pad


def _snapshot_times(times: list[float], n: int = 8) -> list[int]:
    if not times:
        return []
    if len(times) <= n:
        return list(range(len(times)))
    step = (len(times) - 1) / (n - 1)
    return sorted({round(i * step) for i in range(n)})


def waypoint_path(
    r: RunData, step: float = 0.5
) -> tuple[list[tuple[float, float]], list[tuple[float, float]]] | None:
    """A waypoint path's waypoints [m] and the arcs its leader fitted to them, sampled every
    ``step`` [m]: the fit of eqs 6-8 (``agents.trajectory.LeaderPlan.from_waypoints``, the
    leader's own call) of the scenario the run recorded in its metadata. None for a curvature
    schedule, or when the run recorded no scenario that parses."""
    from formation.agents.trajectory import LeaderPlan
    from formation.world.scenario import ScenarioError, parse_scenario

    text = r.log.metadata.get("run", {}).get("scenario_toml", "")
    if not text:
        return None
    try:
        sc = parse_scenario(text, source=r.log.path)
    except ScenarioError:
        return None
    if not sc.path.waypoints:
        return None
    leader = sc.robot(sc.leader or next(x.id for x in sc.robots if x.role == "leader"))
    try:
        plan = LeaderPlan.from_waypoints(leader.start, sc.path.waypoints, sc.path.k_max)
    except ValueError:
        return None
    n = max(2, math.ceil(plan.length / step) + 1)
    poses = [plan.pose_at(plan.length * i / (n - 1)) for i in range(n)]
    wps = [(float(x), float(y)) for x, y in sc.path.waypoints]
    return wps, [(q.x, q.y) for q in poses]


def _draw_waypoints(ax, r: RunData) -> None:
    """The waypoints of a waypoint path beside the arcs fitted to them (eqs 6-8)."""
    wp = waypoint_path(r)
    if wp is None:
        return
    pts, fitted = wp
    ax.plot(
        [p[0] for p in fitted],
        [p[1] for p in fitted],
        ls=(0, (4, 3)),
        color="#111111",
        lw=0.9,
        zorder=3,  # over the leader's path, which drives on it
        label="fitted arcs (eqs 6-8)",
    )
    ax.plot(
        [p[0] for p in pts],
        [p[1] for p in pts],
        "D",
        ms=4,
        mfc="none",
        mec="#d62728",
        mew=1.0,
        zorder=4,
        label="waypoints (scenario)",
    )


def _draw_paths(ax, r: RunData, snapshots: int, window=None, times_labels: bool = True):
    times, msgs = r.log.series(metrics.POSES)
    _draw_waypoints(ax, r)
    ids = sorted({rid for m in msgs for rid in m["robots"]})
    leader = r.summary.leader
    if leader in ids:
        ids.remove(leader)
        ids.insert(0, leader)
    colors = dict(zip(ids, _colors(len(ids)), strict=True))
    xy: list[tuple[list[float], list[float]]] = []
    for rid in ids:
        xs = [m["robots"][rid]["x"] for m in msgs if rid in m["robots"]]
        ys = [m["robots"][rid]["y"] for m in msgs if rid in m["robots"]]
        if not xs:
            continue
        xy.append((xs, ys))
        role = "leader" if rid == leader else "follower"
        name = rid if rid == role else f"{rid} ({role})"
        ax.plot(xs, ys, color=colors[rid], lw=1.4, label=name)
        ax.plot(xs[0], ys[0], "o", mfc="white", mec=colors[rid], ms=7, label="_start")
        ax.plot(xs[-1], ys[-1], "o", color=colors[rid], ms=7, label="_end")
    ks = _snapshot_times(times, snapshots)
    if window is not None:  # the snapshots inside the zoomed region, every few seconds
        inside = [
            k
            for k, m in enumerate(msgs)
            if leader in m["robots"] and window[0] <= m["robots"][leader]["x"] <= window[2]
        ]
        ks = inside[:: max(1, len(inside) // snapshots)] if inside else []
    first = True
    for k in ks:
        rb = msgs[k]["robots"]
        ring = [rid for rid in ids if rid in rb]
        if len(ring) < 2:
            continue
        if len(ring) <= 3:  # a triangle, closed (the paper's Fig. 8)
            ring = [*ring, ring[0]]
        else:  # a larger shape: its robots from left to right by desired offset, open
            spec = metrics.spec_at(r.spec, times[k])
            slots = spec[2] if spec else {}
            ring.sort(key=lambda rid: slots[rid].d_q if rid in slots else 0.0)
        xs = [rb[rid]["x"] for rid in ring]
        ys = [rb[rid]["y"] for rid in ring]
        ax.plot(
            xs,
            ys,
            color="#555555",
            lw=0.8,
            marker=".",
            ms=4,
            alpha=0.8,
            label="formation snapshots" if first else "_snapshot",
        )
        near_edge = window is not None and not (
            window[0] + 0.03 * (window[2] - window[0])
            <= xs[0]
            <= window[2] - 0.03 * (window[2] - window[0])
        )
        if times_labels and not near_edge:
            top = max(range(len(ring)), key=lambda i: ys[i])
            ax.annotate(
                f"{times[k]:.0f} s",
                (xs[top], ys[top]),
                xytext=(0, 6),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=7,
                color="#333333",
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
            )
        first = False
    for kind, marker in (("DEAD", "X"), ("FROZEN", "P")):  # where each outage happened
        at = [_pose_at(times, msgs, a, rid) for rid, a, _, m in r.summary.outages if m == kind]
        at = [q for q in at if q is not None]
        if at:
            what = "killed" if kind == "DEAD" else "frozen"
            ax.plot(
                [q[0] for q in at],
                [q[1] for q in at],
                marker,
                color=MODE_COLORS[kind],
                mec="white",
                ms=10,
                ls="none",
                label=f"process {what} (outage)",
            )
    if _draw_obstacles(ax, r.obstacles, r.arena):
        ax.plot([], [], "s", color="#9e9e9e", label="obstacles")
    cx, cy = [], []
    for c in r.contacts:
        p = _pose_at(times, msgs, float(c["t"]), str(c.get("a", "")))
        if p is not None:
            cx.append(p[0])
            cy.append(p[1])
    if cx:
        ax.plot(cx, cy, "x", color=COLLISION_COLOR, ms=9, mew=2, label="collision")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    return xy


def _bounds(xy, boxes, margin: float = 3.0):
    xs = [x for px, _ in xy for x in px]
    ys = [y for _, py in xy for y in py]
    if not xs:
        return None
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    for b in boxes:  # obstacles near the paths only, not the arena's far walls
        if b[2] >= x0 - margin and b[0] <= x1 + margin and b[3] >= y0 - 10 and b[1] <= y1 + 10:
            x0, y0, x1, y1 = min(x0, b[0]), min(y0, b[1]), max(x1, b[2]), max(y1, b[3])
    return x0 - margin, y0 - margin, x1 + margin, y1 + margin


def plot_paths(runs: Sequence[RunData], snapshots: int = 8):
    """Paths in the plane with synchronized formation snapshots joined (paper Fig. 8; Fig. 9
    for the passages), obstacles drawn, collisions marked; one row per run, equal axes [m],
    fitted to the paths; where the paths pass between two obstacles, a second panel zooms on
    that passage."""
    n = len(runs)
    windows = []
    for r in runs:
        times, msgs = r.log.series(metrics.POSES)
        ids = sorted({rid for m in msgs for rid in m["robots"]})
        xy = [
            (
                [m["robots"][i]["x"] for m in msgs if i in m["robots"]],
                [m["robots"][i]["y"] for m in msgs if i in m["robots"]],
            )
            for i in ids
        ]
        boxes = obstacle_boxes(r.obstacles)
        win = passage_window(boxes, xy)
        if win is not None:  # widen to where the desired shape changes near the passage
            win = _with_changes(win, r, times, msgs, xy)
        windows.append((_bounds(xy, boxes), win))
    zoom = any(w[1] is not None for w in windows)
    aspect = max(
        ((b[3] - b[1]) / max(b[2] - b[0], 1e-9) for b, _ in windows if b is not None), default=1.0
    )
    ncols = 1 if n == 1 else 2
    panel = 11.0 if n == 1 else 7.0  # [in] width of one run's panel
    if aspect <= 0.55:  # wide: the panel's full width, as tall as the paths need
        width = panel
        main_h = max(2.6, (width - 1.5) * aspect + 1.0)
    else:  # tall: as wide as the paths need
        main_h = 6.5 if n == 1 else 5.0
        width = min(panel, max(5.5, (main_h - 1.0) / aspect + 1.5))
    row_h = [main_h] + ([3.0] if zoom else [])
    from matplotlib.figure import Figure

    nrun_rows = math.ceil(n / ncols)
    fig = Figure(figsize=(width * ncols, sum(row_h) * nrun_rows + 1.4), layout="constrained")
    grid = fig.subplots(
        nrun_rows * len(row_h), ncols, squeeze=False, height_ratios=row_h * nrun_rows
    )
    axes = [ax for row in grid for ax in row]

    def cell(j: int, sub: int):
        return grid[(j // ncols) * len(row_h) + sub][j % ncols]

    for j in range(n, nrun_rows * ncols):
        for sub in range(len(row_h)):
            cell(j, sub).set_visible(False)
    for j, r in enumerate(runs):
        ax = cell(j, 0)
        _draw_paths(ax, r, snapshots)
        bounds, win = windows[j]
        if bounds is not None:
            ax.set_xlim(bounds[0], bounds[2])
            ax.set_ylim(bounds[1], bounds[3])
        ax.set_aspect("equal", adjustable="box" if bounds is not None else "datalim")
        ax.set_title(r.label if n > 1 else "", fontsize=10)
        if zoom:
            zx = cell(j, 1)
            if win is None:
                zx.set_visible(False)
                continue
            _draw_paths(zx, r, snapshots, window=win)
            zx.set_xlim(win[0], win[2])
            zx.set_ylim(win[1], win[3])
            zx.set_title(
                f"zoom on the passage (x {win[0]:.0f}-{win[2]:.0f} m)"
                + _stretch_text(win, width - 1.2, row_h[1] - 0.9),
                fontsize=9,
                loc="left",
            )
            from matplotlib.patches import Rectangle

            ax.add_patch(
                Rectangle(
                    (win[0], win[1]),
                    win[2] - win[0],
                    win[3] - win[1],
                    fill=False,
                    ec="#1f1f1f",
                    lw=0.8,
                    ls="--",
                    label="_zoom",
                )
            )
    _fig_legend(fig, [a for a in axes if a.get_visible()], ncols=6)
    fig.suptitle(
        "Paths and synchronized formation snapshots"
        + paper_figure(runs, "paths")
        + "; ○ start, ● end",
        fontsize=11,
    )
    return fig


def _with_changes(win, r: RunData, times, msgs, xy, reach: float = 40.0):
    """``win`` widened along x to the leader's positions at the desired shape's changes
    within ``reach`` [m] of it (where a formation narrows for the passage), refitted in y."""
    leader = r.summary.leader
    x0, _, x1, _ = win
    for t, _, _ in r.spec[1:]:
        p = _pose_at(times, msgs, t, str(leader))
        if p is not None and x0 - reach <= p[0] <= x1 + reach:
            x0, x1 = min(x0, p[0] - 5.0), max(x1, p[0] + 5.0)
    ys = [y for xs, yy in xy for x, y in zip(xs, yy, strict=True) if x0 <= x <= x1]
    return x0, min([win[1], *ys]) - 0.5, x1, max([win[3], *ys]) + 0.5


def _stretch_text(win, w_in: float, h_in: float) -> str:
    """``", y stretched ×k"`` for a panel of ``w_in`` x ``h_in`` inches showing ``win``."""
    k = (h_in / max(win[3] - win[1], 1e-9)) / (w_in / max(win[2] - win[0], 1e-9))
    return f", y stretched ×{k:.1f}" if k > 1.2 else ""


def _pose_at(times: list[float], msgs: list[Any], t: float, rid: str):
    import bisect

    k = min(bisect.bisect_left(times, t), len(times) - 1)
    if k < 0 or rid not in msgs[k]["robots"]:
        return None
    r = msgs[k]["robots"][rid]
    return r["x"], r["y"]


PLOTTERS = {
    "offsets": plot_offsets,
    "spacings": plot_spacings,
    "error": plot_error,
    "modes": plot_modes,
    "paths": plot_paths,
}


def review(
    paths: Sequence[str],
    out_dir: str,
    labels: Sequence[str] | None = None,
    band: float | None = None,
    dpi: int = 130,
    fmt: str = "png",
    figures: bool = True,
    info: bool = False,
) -> ReviewResult:
    """Summaries of the runs in ``paths`` (folders or MCAP files) and every figure (in
    ``fmt``: png, pdf or svg) in ``out_dir``, runs overlaid and labelled (from ``labels``,
    else the runs' metadata and what differs between them)."""
    if labels is not None and len(labels) != len(paths):
        raise ReviewError(f"--label: {len(labels)} labels for {len(paths)} runs")
    if fmt not in FORMATS:
        raise ReviewError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    mcaps = [resolve_run(p) for p in paths]
    runs = [
        load_run(p, labels[i] if labels is not None else None, band) for i, p in enumerate(mcaps)
    ]
    for p, r in zip(mcaps, runs, strict=True):
        if not r.log.messages_read:
            raise ReviewError(f"{p}: no messages in this MCAP file (not a run's log)")
    if labels is None:
        _unique_labels(runs)
    written: dict[str, str] = {}
    if figures:
        check_out_dir(out_dir)  # the inputs are good: now the folder may be made
        for name, plot in PLOTTERS.items():
            fig = plot(runs)
            out = os.path.join(out_dir, f"{name}.{fmt}")
            fig.savefig(out, dpi=dpi)
            written[name] = out
        from formation import lawinfo  # the laws' own numbers: with --info, or when present

        if info or lawinfo.has_own_info(runs):
            out = os.path.join(out_dir, f"info.{fmt}")
            lawinfo.plot_info(runs, built_in=info).savefig(out, dpi=dpi)
            written["info"] = out
    return ReviewResult([r.summary for r in runs], written, runs)


# ---------------------------------------------------------------------------------------------
# The command


def default_out(paths: Sequence[str]) -> str:
    """``RUN/figures`` next to the first run's log (``RUN/figures-overlay`` for several)."""
    first = paths[0]
    folder = first if os.path.isdir(first) else os.path.dirname(os.path.abspath(first))
    return os.path.join(folder, "figures" if len(paths) == 1 else "figures-overlay")


def check_out_dir(out: str, create: bool = True) -> None:
    """Refuse an output that is a file, or a folder that cannot be made or written; make it
    when ``create`` (else only check what can be checked without touching the disk)."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise ReviewError(f"--out: {out} is a file, not a folder")
    if not create:
        up = os.path.abspath(out)
        while not os.path.exists(up):
            up = os.path.dirname(up)
        if not os.path.isdir(up):
            raise ReviewError(f"--out: cannot make folder {out}: {up} is a file")
        return
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise ReviewError(f"--out: cannot make folder {out}: {e.strerror or e}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ReviewError(f"--out: folder {out} is not writable")


def _float_arg(what: str, ok):
    """An argparse type: a finite float for which ``ok(v)`` holds; ``what`` names it."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
        return v

    return parse


_positive = _float_arg("a number [m] > 0", lambda v: v > 0.0)
_speed = _float_arg("a factor > 0", lambda v: v > 0.0)
_time = _float_arg("a time [s] >= 0", lambda v: v >= 0.0)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a whole number > 0, got {text}")
    return v


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints the usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="formation review",
        description="Summaries and figures of recorded runs (runs overlaid), and an animation.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  formation review runs/paper-triangle-1\n"
        "  formation review runs/a runs/b --format pdf --out figs\n"
        "  formation review runs/narrow-passage-1 --animate --still 120",
    )
    ap.add_argument(
        "runs", nargs="+", metavar="RUN", help="a run's folder (with run.mcap) or its MCAP file"
    )
    ap.add_argument(
        "--out",
        metavar="DIR",
        help="folder for the figures (default: RUN/figures next to the first run's log; "
        "RUN/figures-overlay for several runs)",
    )
    ap.add_argument(
        "--label", action="append", help="a label per run, in order (default: from metadata)"
    )
    ap.add_argument(
        "--band", type=_positive, help="permitted band e_2 of e(F) [m] > 0 (default: the run's)"
    )
    ap.add_argument("--format", choices=FORMATS, default="png", help="figure format (default png)")
    ap.add_argument(
        "--dpi", type=_positive_int, default=130, help="raster resolution (default 130)"
    )
    ap.add_argument("--json", action="store_true", help="print the summaries as JSON")
    ap.add_argument(
        "--animate",
        action="store_true",
        help="also write the first run's animation: animation.gif (and .mp4 where ffmpeg exists)",
    )
    ap.add_argument(
        "--speed",
        type=_speed,
        default=10.0,
        help="animation: simulated seconds per second of video (default 10)",
    )
    ap.add_argument(
        "--still",
        type=_time,
        action="append",
        metavar="T",
        help="also write the animation's frame at simulated time T [s] as animation-tT.png "
        "(repeatable)",
    )
    ap.add_argument("--no-figures", action="store_true", help="no static figures")
    ap.add_argument(
        "--info",
        action="store_true",
        help="also draw info (the laws' own numbers, Command.info) when only the built-ins' "
        "are logged (default: drawn when a law logged numbers of its own)",
    )
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """``formation review RUN [RUN2 ...] [--out DIR] [--label L ...] [--format F] [--animate]``."""
    args = build_parser().parse_args(argv)
    try:
        for p in args.runs:
            resolve_run(p)
        if args.label is not None and len(args.label) != len(args.runs):
            raise ReviewError(f"--label: {len(args.label)} labels for {len(args.runs)} runs")
        out = args.out if args.out is not None else default_out(args.runs)
        check_out_dir(out, create=False)  # made once the runs are read
        result = review(
            args.runs,
            out,
            args.label,
            args.band,
            dpi=args.dpi,
            fmt=args.format,
            figures=not args.no_figures,
            info=args.info,
        )
        movies: list[str] = []
        if args.animate or args.still:
            from formation import animate

            run = result.runs[0]
            check_out_dir(out)
            for t in args.still or ():
                movies.append(animate.still(run, t, os.path.join(out, f"animation-t{t:g}.png")))
            if args.animate:
                movies.extend(animate.animate(run, out, speed=args.speed))
    except ReviewError as e:
        print(f"formation review: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        name = e.filename or ""
        print(f"formation review: error: {name}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.json:
        print("[" + ",\n".join(s.to_json() for s in result.summaries) + "]")
    else:
        print(result.format_table())
    for s in result.summaries:
        if s.truncated or s.seconds_lost:  # measured: the world's last tick, the planned end
            loss = metrics.loss_text(
                s.t_end,
                s.planned,
                s.seconds_lost,
                s.world_end,
                s.world_end_source,
                s.seconds_unlogged,
            )
            if not s.truncated:
                cut = "short of the world's run"
            elif s.bytes_lost:
                cut = f"cut, {s.bytes_lost} of {s.bytes_total} bytes of a cut record lost"
            else:
                cut = "cut at a record's end, without its summary section"
            hint = " (`formation repair` rewrites it whole)" if s.truncated else ""
            print(f"{s.path}: {cut}; {loss}{hint}")
    for name, path in result.figures.items():
        print(f"{name:9s} {path}")
    for path in movies:
        print(f"{'animation':9s} {path}")
    where = out if result.figures or movies else "(nothing written)"
    print(f"review: figures in {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

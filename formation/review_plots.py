"""The review's time-axis figures (:mod:`formation.review`): offsets, spacings, e(F) (eq 3)
and the modes over time, with the fault windows shaded, the dropped messages as a rug and the
colours every figure shares. matplotlib (Agg, no pyplot state) is imported only inside."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

from formation.review_data import RunData

FIGURES = ("offsets", "spacings", "error", "modes", "paths")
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
    lines on a time axis, one legend entry per run: grey and dash-dotted for one run; dotted in
    each run's own colour (that of its curves) when runs are overlaid, apart from the
    dash-dotted time to converge."""
    many = len(runs) > 1
    colors = _colors(len(runs)) if many else ["0.45"]
    ls, lw = (":", 0.9) if many else ("-.", 0.7)
    for j, r in enumerate(runs):
        lab = f"{r.label}: curvature switch" if many else "curvature switch"
        color = colors[j % len(colors)]
        for ts in r.summary.switch_times:
            first = lab not in legend
            legend.add(lab)
            ax.axvline(ts, color=color, lw=lw, ls=ls, alpha=0.7, label=lab if first else None)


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
    # the keys of the dashed and dotted lines: in the run's colour (as drawn), grey for several
    key_color = colors[0] if len(runs) == 1 else "0.35"
    each = "" if len(runs) == 1 else ", each run's colour"
    want = Line2D([], [], color=key_color, lw=1.1, ls="--", label=f"desired ${sym_q}${each}")
    if widths:  # beside d_q: the free width the leader sensed ahead (right axis)
        sensed = Line2D(
            [], [], color=key_color, lw=1.0, ls=":", label=f"sensed width (right axis){each}"
        )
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

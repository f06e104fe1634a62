"""Review of recorded runs: a summary table and the figures a paper would print.

``formation review RUN.mcap [RUN2.mcap ...] [--out DIR] [--label ...]`` reads each run's MCAP
file (also a truncated one: what is complete is used, and the loss is reported), prints a
summary per run and writes PNG figures with every run overlaid:

- ``offsets.png``: offsets d_i vs time with their desired values d_q (paper Figs 4-5);
- ``spacings.png``: spacings l_i vs time with their desired values l_q (Figs 6-7);
- ``error.png``: e(F) (eq 3) vs time with its permitted band e_2;
- ``modes.png``: each follower's OTR/SDR mode timeline (Fig. 10);
- ``paths.png``: paths with synchronized formation snapshots joined, obstacles (Fig. 8).

Injected faults (``/faults/events``) are shaded on the time axes and collisions
(``/world/contacts``) marked. matplotlib (Agg, no pyplot state) is imported only here.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from formation import metrics
from world.mcaplog import SCENE_CHANNEL, RunLog, read_log

log = logging.getLogger(__name__)

FIGURES = ("offsets", "spacings", "error", "modes", "paths")
MODE_COLORS = {
    "OTR": "#e6862e",
    "SDR": "#3a9e4f",
    "ALIGN": "#8c8c8c",
    "STOP": "#c0392b",
    "WAIT": "#d9c84a",
    "LEAD": "#6a51a3",
}
FAULT_COLOR = "#9b59b6"
GAP_COLOR = "#7f7f7f"
COLLISION_COLOR = "#d62728"
_RUN_STYLES = ("-", "--", "-.", ":")
_EXCLUDE = ("/wire/",)  # raw wire copies: not needed for review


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
    faults: list[tuple[float, float | None, str]]
    contacts: list[dict[str, Any]]
    obstacles: dict[str, Any] | None  # the last "obstacles" scene entity
    arena: dict[str, Any] | None


@dataclass(slots=True)
class ReviewResult:
    """What :func:`review` produced: one summary per run and the figure files."""

    summaries: list[metrics.RunSummary]
    figures: dict[str, str]  # name -> PNG path
    runs: list[RunData] = field(default_factory=list, repr=False)

    def format_table(self) -> str:
        return metrics.format_tables(self.summaries)


def load_run(path: str, label: str | None = None, band: float | None = None) -> RunData:
    """Read a run and derive what the figures need."""
    rl = read_log(path, exclude=_EXCLUDE)
    summary = metrics.summarize(rl, band=band, label=label)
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
    return RunData(
        label=summary.label,
        log=rl,
        summary=summary,
        t_err=t_err,
        e_F=e_F,
        followers=followers,
        spec=metrics.spec_timeline(rl),
        faults=metrics.fault_windows(rl),
        contacts=[m for _, m in rl.channels.get(metrics.CONTACTS, ())],
        obstacles=obstacles,
        arena=arena,
    )


def _scene_static(rl: RunLog) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    obstacles = arena = None
    for _, m in rl.channels.get(SCENE_CHANNEL, ()):
        for e in m.get("entities", ()):
            if e.get("id") == "obstacles":
                obstacles = e
            elif e.get("id") == "arena":
                arena = e
    return obstacles, arena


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


def _mark_events(ax, runs: Sequence[RunData], legend: set[str]) -> None:
    """Faults shaded, collisions as vertical lines, ticks missing from the log hatched, on a
    time axis."""

    def once(label: str) -> str | None:  # one legend entry per label
        if label in legend:
            return None
        legend.add(label)
        return label

    for r in runs:
        who = f"{r.label}: " if len(runs) > 1 else ""
        for t0, t1 in r.summary.log_gaps:  # a line drawn across one joins what was logged
            lab = once(f"{who}not recorded")
            ax.axvspan(
                t0, max(t1, t0 + 1e-9), color=GAP_COLOR, alpha=0.25, lw=0, hatch="//", label=lab
            )
        for t0, t1, kind in r.faults:
            lab = once(f"{who}fault: {kind}")
            if t1 is not None and t1 > t0:
                ax.axvspan(t0, t1, color=FAULT_COLOR, alpha=0.12, lw=0, label=lab)
            else:
                ax.axvline(t0, color=FAULT_COLOR, lw=1.0, ls="--", alpha=0.8, label=lab)
        for c in r.contacts:
            lab = once(f"{who}collision")
            ax.axvline(float(c["t"]), color=COLLISION_COLOR, lw=0.8, ls=":", label=lab)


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


def _per_follower(runs: Sequence[RunData], what: str):
    key, sym, desired, title = {
        "d": ("d", "d", "d_q", "Offsets $d_i$ to the leader's trajectory (cf. paper Figs 4-5)"),
        "l": ("l", "l", "l_q", "Spacings $l_i$ to the leader (cf. paper Figs 6-7)"),
    }[what]
    fids = _all_followers(runs)
    fig, axes = _figure(max(1, len(fids)), 1, sharex=True)
    colors = _colors(len(runs))
    for i, fid in enumerate(fids or ["-"]):
        ax = axes[i][0]
        legend: set[str] = set()
        for j, r in enumerate(runs):
            s = r.followers.get(fid)
            name = f"${sym}_{{{i + 1}}}$ ({fid})"
            label = name if len(runs) == 1 else f"{r.label}: {name}"
            if s is not None and s.t:
                ax.plot(s.t, getattr(s, key), color=colors[j], lw=1.6, label=label)
            ts, vs = _desired_steps(r, fid, desired)
            if ts:
                dl = "desired" if len(runs) == 1 else f"{r.label}: desired"
                ax.plot(
                    ts,
                    vs,
                    color=colors[j],
                    lw=1.1,
                    ls="--",
                    drawstyle="steps-post",
                    alpha=0.8,
                    label=f"{dl} ${desired.replace('_', '_{')}}}$",
                )
        _mark_events(ax, runs, legend)
        _mark_switches(ax, runs, legend)
        ax.set_ylabel(f"${sym}_{{{i + 1}}}$ [m]")
        ax.set_title(f"follower {fid}", fontsize=10, loc="left")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1][0].set_xlabel("time t [s]")
    fig.suptitle(title)
    return fig


def plot_offsets(runs: Sequence[RunData]):
    """Offsets d_i [m] vs time [s] with desired d_q (paper Figs 4-5); returns the Figure."""
    return _per_follower(runs, "d")


def plot_spacings(runs: Sequence[RunData]):
    """Spacings l_i [m] vs time [s] with desired l_q (paper Figs 6-7); returns the Figure."""
    return _per_follower(runs, "l")


def plot_error(runs: Sequence[RunData]):
    """e(F) [m] (eq 3) vs time [s] with the band e_2 and the time to converge."""
    fig, axes = _figure(1, 1, height=3.6)
    ax = axes[0][0]
    colors = _colors(len(runs))
    legend: set[str] = set()
    bands = sorted({r.summary.band for r in runs})
    for b in bands:
        ax.axhspan(0.0, b, color="#2ca02c", alpha=0.10, lw=0)
        ax.axhline(b, color="#2ca02c", lw=1.0, ls="--", label=f"band $e_2$ = {b:g} m")
    for j, r in enumerate(runs):
        ax.plot(r.t_err, r.e_F, color=colors[j], lw=1.6, label=f"{r.label}: e(F)")
        tc = r.summary.time_to_converge
        if tc is not None:
            ax.axvline(tc, color=colors[j], lw=1.0, ls="-.", alpha=0.8)
            ax.annotate(
                f"converged {tc:.1f} s",
                xy=(tc, bands[-1]),
                xytext=(4, 12 + 12 * j),
                textcoords="offset points",
                fontsize=8,
                color=colors[j],
            )
    _mark_events(ax, runs, legend)
    _mark_switches(ax, runs, legend)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("formation error e(F) [m]")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Formation error e(F) (eq. 3) and its permitted band")
    return fig


def plot_modes(runs: Sequence[RunData]):
    """Each follower's control regulation (OTR/SDR, ...) over time [s] (paper Fig. 10)."""
    from matplotlib.patches import Patch

    rows = [(r, f) for r in runs for f in r.summary.followers]
    fig, axes = _figure(1, 1, height=max(1.8, 0.55 * len(rows) + 1.2))
    ax = axes[0][0]
    seen: set[str] = set()
    for y, (r, fid) in enumerate(rows):
        for t0, t1, mode in r.summary.modes.get(fid, ()):
            ax.broken_barh(
                [(t0, max(t1 - t0, 1e-6))],
                (y - 0.35, 0.7),
                color=MODE_COLORS.get(mode, "#cccccc"),
            )
            seen.add(mode)
        h = r.summary.handover.get(fid)
        if h is not None:
            ax.plot([h], [y], marker="v", color="black", ms=6)
    legend: set[str] = set()
    _mark_events(ax, runs, legend)
    _mark_switches(ax, runs, legend)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([fid if len(runs) == 1 else f"{r.label}: {fid}" for r, fid in rows])
    ax.set_ylim(-0.7, len(rows) - 0.3)
    ax.invert_yaxis()
    ax.set_xlabel("time t [s]")
    ax.set_title("Control regulation per follower (cf. paper Fig. 10); ▼ first OTR→SDR")
    handles = [Patch(color=MODE_COLORS.get(m, "#cccccc"), label=m) for m in sorted(seen)]
    h_ev, l_ev = ax.get_legend_handles_labels()
    fig.legend(handles=handles + h_ev, loc="outside lower center", fontsize=8, ncols=6)
    ax.grid(True, axis="x", alpha=0.3)
    return fig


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
                ax.plot(xs, ys, color="#424242", lw=3.0, solid_capstyle="butt")
            else:
                ax.add_patch(Polygon(pts, closed=True, **style))
            drawn = True
    if arena is not None:
        for ln in arena.get("lines", ()):
            pts = [(pt["x"], pt["y"]) for pt in ln["points"]]
            ax.add_patch(Polygon(pts, closed=True, fill=False, edgecolor="black", lw=1.2))
    return drawn


def _snapshot_times(times: list[float], n: int = 8) -> list[int]:
    if not times:
        return []
    if len(times) <= n:
        return list(range(len(times)))
    step = (len(times) - 1) / (n - 1)
    return sorted({round(i * step) for i in range(n)})


def plot_paths(runs: Sequence[RunData], snapshots: int = 8):
    """Paths in the plane with synchronized formation snapshots joined (paper Fig. 8),
    obstacles drawn, collisions marked; one panel per run, equal axes [m]."""
    n = len(runs)
    ncols = 1 if n == 1 else 2
    nrows = math.ceil(n / ncols)
    fig, axes = _figure(nrows, ncols, height=5.0, width=8.0 if n == 1 else 12.0)
    for j, r in enumerate(runs):
        ax = axes[j // ncols][j % ncols]
        times, msgs = r.log.series(metrics.POSES)
        ids = sorted({rid for m in msgs for rid in m["robots"]})
        leader = r.summary.leader
        if leader in ids:
            ids.remove(leader)
            ids.insert(0, leader)
        colors = dict(zip(ids, _colors(len(ids)), strict=True))
        for rid in ids:
            xs = [m["robots"][rid]["x"] for m in msgs if rid in m["robots"]]
            ys = [m["robots"][rid]["y"] for m in msgs if rid in m["robots"]]
            if not xs:
                continue
            role = "leader" if rid == leader else "follower"
            ax.plot(xs, ys, color=colors[rid], lw=1.4, label=f"{rid} ({role})")
            ax.plot(xs[0], ys[0], "o", mfc="white", mec=colors[rid], ms=7)
            ax.plot(xs[-1], ys[-1], "o", color=colors[rid], ms=7)
        first = True
        for k in _snapshot_times(times, snapshots):
            rb = msgs[k]["robots"]
            ring = [rid for rid in ids if rid in rb]
            if len(ring) < 2:
                continue
            xs = [rb[rid]["x"] for rid in ring] + [rb[ring[0]]["x"]]
            ys = [rb[rid]["y"] for rid in ring] + [rb[ring[0]]["y"]]
            ax.plot(
                xs,
                ys,
                color="#555555",
                lw=0.8,
                marker=".",
                ms=4,
                alpha=0.8,
                label="formation snapshots" if first else None,
            )
            ax.annotate(f"{times[k]:.0f} s", (xs[0], ys[0]), fontsize=7, color="#555555")
            first = False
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
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(True, alpha=0.3)
        ax.set_title(r.label, fontsize=10)
        ax.legend(loc="best", fontsize=8)
    for j in range(n, nrows * ncols):
        axes[j // ncols][j % ncols].set_visible(False)
    fig.suptitle("Paths and synchronized formation snapshots (cf. paper Fig. 8); ○ start, ● end")
    return fig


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
) -> ReviewResult:
    """Summaries of the runs in ``paths`` and every figure (PNG) in ``out_dir``, runs
    overlaid and labelled (from ``labels``, else the runs' metadata)."""
    if labels is not None and len(labels) != len(paths):
        raise ValueError(f"{len(labels)} labels for {len(paths)} runs")
    runs = [
        load_run(p, labels[i] if labels is not None else None, band) for i, p in enumerate(paths)
    ]
    _unique_labels(runs)
    os.makedirs(out_dir, exist_ok=True)
    figures: dict[str, str] = {}
    for name, plot in PLOTTERS.items():
        fig = plot(runs)
        out = os.path.join(out_dir, f"{name}.png")
        fig.savefig(out, dpi=dpi)
        figures[name] = out
    return ReviewResult([r.summary for r in runs], figures, runs)


def _unique_labels(runs: list[RunData]) -> None:
    seen: dict[str, int] = {}
    for r in runs:
        n = seen.get(r.label, 0)
        seen[r.label] = n + 1
        if n:
            r.label = f"{r.label} #{n + 1}"
            r.summary.label = r.label


def main(argv: Sequence[str] | None = None) -> int:
    """``formation review RUN.mcap [RUN2.mcap ...] [--out DIR] [--label L ...]``."""
    ap = argparse.ArgumentParser(
        prog="formation review", description="Summaries and figures of recorded runs."
    )
    ap.add_argument("runs", nargs="+", help="MCAP files of runs (overlaid on the figures)")
    ap.add_argument("--out", default="review", help="directory for the PNG figures")
    ap.add_argument(
        "--label", action="append", help="a label per run, in order (default: metadata)"
    )
    ap.add_argument("--band", type=float, help="permitted band e_2 of e(F) [m]")
    ap.add_argument("--json", action="store_true", help="print the summaries as JSON")
    args = ap.parse_args(argv)
    for p in args.runs:
        if not os.path.isfile(p):
            print(f"formation review: no such file: {p}", file=sys.stderr)
            return 2
    try:
        result = review(args.runs, args.out, args.label, args.band)
    except ValueError as e:
        print(f"formation review: {e}", file=sys.stderr)
        return 2
    if args.json:
        print("[" + ",\n".join(s.to_json() for s in result.summaries) + "]")
    else:
        print(result.format_table())
    for s in result.summaries:
        if s.truncated:
            print(
                f"{s.path}: truncated, {s.bytes_lost} of {s.bytes_total} bytes lost "
                f"(~{s.seconds_lost:.1f} s of simulated time)"
            )
    for name, path in result.figures.items():
        print(f"{name:9s} {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

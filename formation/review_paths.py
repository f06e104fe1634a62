"""The review's paths figure (:mod:`formation.review`; paper Fig. 8, Fig. 9 for the
passages): paths with synchronized formation snapshots joined, obstacles and arena, the
waypoints beside their fitted arcs, and a zoomed panel on the narrowest passage."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from formation import metrics
from formation.review_data import RunData
from formation.review_plots import COLLISION_COLOR, MODE_COLORS, _colors, _fig_legend, paper_figure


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
    fig = Figure(figsize=(width * ncols, sum(row_h) * nrun_rows + 1.4), layout="compressed")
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

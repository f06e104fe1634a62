"""A sweep's results: CSV files, the table and the figures.

``sweep.csv`` has one row per run, ``cells.csv`` the means over seeds per point. Both write a
time to converge that never came as ``never`` and a value without a result (the run left no
summary) as an empty field. The figures are heat maps over the first two swept fields (a row
of panels per value of the others) or, for a sweep of one field, line plots; each quantity has
one colour scale shared by all its panels, starting at 0 and reaching at least a floor with a
meaning (the convergence band, the run's duration, one collision), so that float noise is not
magnified into colour. Cells where no seed converged are hatched ``never``, cells without any
result hatched ``no run``.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from formation.sweep.plan import Axis, Cell

NEVER = "never"
RUN_FIELDS = (
    "final_error",
    "time_to_converge",
    "collisions",
    "min_distance",
    "dropped",
    "invalid",
    "exit",
)
CELL_FIELDS = ("runs", "completed", "converged", "final_error", "time_to_converge", "collisions")


def _text(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def run_rows(cells: list[Cell], rows: dict[str, dict], axes: list[str]) -> list[dict]:
    """One CSV row per cell that has a result, in plan order."""
    out = []
    for c in cells:
        r = rows.get(c.name())
        if r is None:
            continue
        d = dict(c.params)
        line = {a: d.get(a, "") for a in axes}
        line["seed"] = c.seed
        done = bool(r.get("summary"))
        for k in RUN_FIELDS:
            v = r.get(k)
            line[k] = NEVER if (k == "time_to_converge" and done and v is None) else _text(v)
        out.append(line)
    return out


@dataclass(frozen=True, slots=True)
class CellStats:
    params: tuple[tuple[str, str], ...]
    runs: int
    completed: int  # runs with a summary
    converged: int
    final_error: float | None  # [m] mean over completed runs
    time_to_converge: float | None  # [s] mean over converged runs
    collisions: float | None  # mean over completed runs

    def row(self, axes: list[str]) -> dict:
        d = dict(self.params)
        out: dict = {a: d.get(a, "") for a in axes}
        out.update(runs=self.runs, completed=self.completed, converged=self.converged)
        out["final_error"] = _text(self.final_error)
        out["time_to_converge"] = (
            NEVER if self.completed and not self.converged else _text(self.time_to_converge)
        )
        out["collisions"] = _text(self.collisions)
        return out


def _mean(xs: list[float]) -> float | None:
    return math.fsum(xs) / len(xs) if xs else None


def aggregate(cells: list[Cell], rows: dict[str, dict]) -> list[CellStats]:
    """Means over the seeds of every point that has at least one result, in plan order."""
    groups: dict[int, list[tuple[Cell, dict]]] = {}
    for c in cells:
        if c.name() in rows:
            groups.setdefault(c.point, []).append((c, rows[c.name()]))
    out = []
    for _, items in sorted(groups.items()):
        done = [r for _, r in items if r.get("summary")]
        conv = [r["time_to_converge"] for r in done if r.get("time_to_converge") is not None]
        out.append(
            CellStats(
                params=items[0][0].params,
                runs=len(items),
                completed=len(done),
                converged=len(conv),
                final_error=_mean(
                    [r["final_error"] for r in done if r.get("final_error") is not None]
                ),
                time_to_converge=_mean(conv),
                collisions=_mean(
                    [r["collisions"] for r in done if r.get("collisions") is not None]
                ),
            )
        )
    return out


def write_csv(path: Path, fields: list[str], rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def format_table(stats: list[CellStats], axes: list[str]) -> str:
    heads = [*axes, "conv", "final e(F) [m]", "t_conv [s]", "coll"]
    body = []
    for s in stats:
        d = dict(s.params)
        t = NEVER if s.completed and not s.converged else _fmt(s.time_to_converge, 4)
        body.append(
            [
                *(d.get(a, "") for a in axes),
                f"{s.converged}/{s.runs}",
                _fmt(s.final_error),
                t,
                _fmt(s.collisions, 2),
            ]
        )
    widths = [
        max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(heads)
    ]
    lines = ["  ".join(h.rjust(w) for h, w in zip(heads, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in body]
    return "\n".join(lines)


# -- figures ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Quantity:
    key: str
    label: str
    floor: float  # the colour scale reaches at least this (a scale with a meaning)


def quantities(band: float, duration: float) -> tuple[Quantity, ...]:
    return (
        Quantity("final_error", "final e(F) [m]", band),
        Quantity("time_to_converge", "time to converge [s]", duration),
        Quantity("collisions", "collisions per run", 1.0),
    )


def scale(values: list[float | None], floor: float) -> tuple[float, float]:
    """One colour range for a quantity over every panel: 0 to max(values, floor)."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    top = max([floor, *finite])
    return 0.0, top if top > 0 else 1.0


def _label(axis: str) -> str:
    units = {
        "latency": "latency [s]",
        "jitter": "jitter [s]",
        "loss": "loss probability",
        "burst": "burst P_GB,P_BG",
        "duration": "duration [s]",
    }
    return units.get(axis, axis)


def _numeric(texts: tuple[str, ...]) -> list[float] | None:
    try:
        return [float(t) for t in texts]
    except ValueError:
        return None


def _value(s: CellStats, key: str) -> float | None:
    return getattr(s, key)


def figure(
    stats: list[CellStats], axes: list[Axis], band: float, duration: float, path: Path, title: str
) -> str:
    """Write the sweep's figure to ``path``; returns its kind ("heatmap" or "lines")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    varied = [a for a in axes if len(a.texts) > 1]
    fields = [a for a in varied if a.name != "compensation"]
    qs = quantities(band, duration)
    ranges = {q.key: scale([_value(s, q.key) for s in stats], q.floor) for q in qs}
    by = {s.params: s for s in stats}
    names = [a.name for a in axes]
    fixed = {a.name: a.texts[0] for a in axes if len(a.texts) == 1}

    def lookup(assign: dict[str, str]) -> CellStats | None:
        key = tuple((n, assign.get(n, fixed.get(n, ""))) for n in names)
        return by.get(key)

    if len(fields) >= 2:
        ya, xa = fields[0], fields[1]
        rest = [a for a in varied if a not in (ya, xa)]
        kind = "heatmap"
    else:
        xa = fields[0] if fields else (varied[0] if varied else None)
        rest = [a for a in varied if a is not xa]
        kind = "lines"
    panels = list(itertools.product(*(a.texts for a in rest))) or [()]
    if kind == "heatmap":
        fig, grid = plt.subplots(
            len(panels),
            len(qs),
            figsize=(5.2 * len(qs), 4.0 * len(panels)),
            squeeze=False,
            layout="constrained",
        )
        for j, q in enumerate(qs):
            vmin, vmax = ranges[q.key]
            for i, pv in enumerate(panels):
                assign = dict(zip((a.name for a in rest), pv, strict=True))
                im = _heatmap(grid[i][j], q, ya, xa, assign, lookup, vmin, vmax)
                sub = ", ".join(f"{a.name} {v}" for a, v in zip(rest, pv, strict=True))
                grid[i][j].set_title(f"{q.label}" + (f"\n{sub}" if sub else ""), fontsize=10)
            fig.colorbar(im, ax=[grid[i][j] for i in range(len(panels))], label=q.label, shrink=0.9)
    else:
        fig, grid = plt.subplots(
            1, len(qs), figsize=(5.2 * len(qs), 4.0), squeeze=False, layout="constrained"
        )
        for j, q in enumerate(qs):
            _lines(grid[0][j], q, xa, rest, panels, lookup, ranges[q.key], duration)
    fixed_text = ", ".join(f"{k} {v}" for k, v in fixed.items())
    key = (
        "hatched: 'never' converged / 'no run'"
        if kind == "heatmap"
        else "x: never converged (drawn at the duration)"
    )
    fig.suptitle(
        f"{title}: mean over seeds" + (f" ({fixed_text})" if fixed_text else "") + f"; {key}",
        fontsize=11,
    )
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return kind


def _cell_text(s: CellStats | None, q: Quantity) -> tuple[str, str | None]:
    """The annotation of a heat-map cell and its hatch (None: a value)."""
    if s is None or s.completed == 0:
        return "no run", "xx"
    if q.key == "time_to_converge":
        if s.converged == 0:
            return NEVER, "//"
        t = f"{s.time_to_converge:.4g}"
        return (t if s.converged == s.runs else f"{t}\n({s.converged}/{s.runs})"), None
    return _fmt(_value(s, q.key)), None


def _heatmap(ax, q: Quantity, ya: Axis, xa: Axis, assign, lookup, vmin, vmax):
    import matplotlib.colors as mcolors
    import numpy as np
    from matplotlib.patches import Rectangle

    grid = np.full((len(ya.texts), len(xa.texts)), np.nan)
    cmap = matplotlib_cmap()
    norm = mcolors.Normalize(vmin=vmin, vmax=vmax)
    for a, yt in enumerate(ya.texts):
        for b, xt in enumerate(xa.texts):
            s = lookup({**assign, ya.name: yt, xa.name: xt})
            v = _value(s, q.key) if s is not None else None
            if v is not None:
                grid[a, b] = v
            text, hatch = _cell_text(s, q)
            if hatch:
                ax.add_patch(
                    Rectangle(
                        (b - 0.5, a - 0.5),
                        1,
                        1,
                        facecolor="0.92",
                        edgecolor="0.45",
                        hatch=hatch,
                        lw=0,
                        zorder=2,
                    )
                )
                color = "k"
            else:
                r, g, bl, _ = cmap(norm(v))
                color = "k" if 0.299 * r + 0.587 * g + 0.114 * bl > 0.5 else "w"
            ax.text(b, a, text, ha="center", va="center", color=color, fontsize=8, zorder=3)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap=cmap, norm=norm)
    ax.set_xlim(-0.5, len(xa.texts) - 0.5)
    ax.set_ylim(-0.5, len(ya.texts) - 0.5)
    ax.set_xticks(range(len(xa.texts)), list(xa.texts))
    ax.set_yticks(range(len(ya.texts)), list(ya.texts))
    ax.set_xlabel(_label(xa.name))
    ax.set_ylabel(_label(ya.name))
    return im


def matplotlib_cmap():
    import matplotlib

    return matplotlib.colormaps["viridis"]


def _lines(ax, q: Quantity, xa: Axis | None, rest, panels, lookup, rng, duration) -> None:
    texts = xa.texts if xa is not None else ("",)
    xs = _numeric(texts) if xa is not None else None
    pos = xs if xs is not None else list(range(len(texts)))
    never_drawn = False
    for pv in panels:
        assign = dict(zip((a.name for a in rest), pv, strict=True))
        ys, nx = [], []
        for p, t in zip(pos, texts, strict=True):
            s = lookup({**assign, xa.name: t} if xa is not None else assign)
            if s is not None and q.key == "time_to_converge" and s.completed and not s.converged:
                nx.append(p)
            v = _value(s, q.key) if s is not None else None
            ys.append(math.nan if v is None else v)
        label = ", ".join(f"{a.name} {v}" for a, v in zip(rest, pv, strict=True)) or None
        (line,) = ax.plot(pos, ys, marker="o", label=label)
        if nx:
            ax.plot(nx, [duration] * len(nx), ls="none", marker="x", ms=9, color=line.get_color())
            never_drawn = True
    if never_drawn:
        ax.axhline(duration, color="0.5", ls=":", lw=1)
    ax.set_ylim(rng[0], rng[1] * 1.08)
    if xs is None:
        ax.set_xticks(pos, list(texts))
    ax.set_xlabel(_label(xa.name) if xa is not None else "")
    ax.set_ylabel(q.label)
    ax.set_title(q.label, fontsize=10)
    ax.grid(alpha=0.3)
    if any(a for a in rest):
        ax.legend(fontsize=8)

"""A law's own numbers over time: the review's ``info`` figure (docs/laws.md).

Each robot's status (``/agents/<id>/status``) holds its law's ``Command.info`` of that tick.
:func:`info_series` reads them from a run's log; :func:`plot_info` draws one row per key, a
line per robot (and per run when several are overlaid). ``formation review`` draws it when a
law logged numbers of its own (:func:`has_own_info`), or with ``--info`` always.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

ROWS_MAX = 12  # keys drawn at most (the first by name); the rest are named in the title
BUILT_IN = {"s"}  # the paper leader's progress on its plan (agents.builtin.PaperLeader)

Series = dict[str, dict[str, tuple[list[float], list[float]]]]  # robot -> key -> (t, values)


def info_series(log) -> Series:
    """Every robot's info numbers by key, against the status's simulated time [s]."""
    out: Series = {}
    for topic in sorted(log.channels):
        parts = topic.split("/")
        if len(parts) != 4 or parts[1] != "agents" or parts[3] != "status":
            continue
        for t, m in log.channels[topic]:
            info = m.get("info") if isinstance(m, dict) else None
            if not info:
                continue
            keys = out.setdefault(parts[2], {})
            for key, v in info.items():
                ts, vs = keys.setdefault(key, ([], []))
                ts.append(float(m.get("t", t)))
                vs.append(float(v))
    return out


def has_own_info(runs: Sequence[Any]) -> bool:
    """Whether a law of these runs logged numbers other than the built-ins' own."""
    return any(set(keys) - BUILT_IN for r in runs for keys in info_series(r.log).values())


def plot_info(runs: Sequence[Any], built_in: bool = True):
    """One row per info key [its unit is the law's] vs time [s]; returns the Figure."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    series = [info_series(r.log) for r in runs]
    keys = sorted(
        {k for s in series for ks in s.values() for k in ks if built_in or k not in BUILT_IN}
    )
    robots = sorted({rid for s in series for rid in s})
    shown, hidden = keys[:ROWS_MAX], keys[ROWS_MAX:]
    n = max(1, len(shown))
    fig = Figure(figsize=(9.0, max(2.6, 2.2 * n)), layout="constrained")
    axes = fig.subplots(n, 1, squeeze=False, sharex=True)
    cmap = colormaps["tab10"]
    styles = ("-", "--", ":", "-.")
    for i, key in enumerate(shown):
        ax = axes[i][0]
        for j, (r, s) in enumerate(zip(runs, series, strict=True)):
            for rid, by_key in s.items():
                if key not in by_key:
                    continue
                ts, vs = by_key[key]
                label = rid if len(runs) == 1 else f"{r.label}: {rid}"
                color = cmap(robots.index(rid) % 10)
                ax.plot(ts, vs, color=color, ls=styles[j % len(styles)], lw=1.4, label=label)
        ax.set_ylabel(key)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    if not shown:
        axes[0][0].text(0.5, 0.5, "no info logged", ha="center", va="center")
    axes[-1][0].set_xlabel("time t [s]")
    more = f" (not drawn: {', '.join(hidden)})" if hidden else ""
    fig.suptitle(f"The laws' own numbers (Command.info){more}")
    return fig

"""The words and tables of a run's metrics (:mod:`formation.metrics`): the terminal table of
one or more runs' summaries, and the one-line texts of log gaps, outages and a cut log's loss."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from formation.metrics import RunSummary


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
    if any(getattr(s, "stalled", None) for s in summaries):  # formation.stall: when one stalled
        from formation.stall import STALL_AFTER, stalls_text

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

"""The passage claims of the paper's Sec. 4 (:mod:`formation.paper.claims`): the narrow and
the wide passage (Fig. 9, Fig. 10), judged from the measured runs; and what the law does in
each (rows 6b, 6c). Definitions: docs/paper-comparison.md."""

from __future__ import annotations

import math
from collections.abc import Mapping

from formation.agents.core import plural
from formation.paper.measure import (
    Measured,
    abs_error,
    mode_switches,
    window_mean,
)
from formation.paper.plan import (
    BY_CONSTRUCTION,
    REG_HOLD,
    REG_TOL,
    REPORTED,
    STEADY_WINDOW,
)
from formation.paper.rows import Row, _m, _missing, _s, _verdict, _within, first_hold


def _in_passage(m: Measured, f: str) -> list[int]:
    if m.passage is None:
        return []
    lo, hi = m.passage
    return [i for i, x in enumerate(m.x[f]) if lo <= x <= hi and m.t[i] <= m.t_eval + 1e-9]


def _collision_text(m: Measured) -> str:
    n = m.collisions_rr + m.collisions_ro
    return (
        f"{n} (robot-robot {m.collisions_rr}, robot-obstacle {m.collisions_ro}); "
        f"min spacing {_m(m.min_spacing)}"
    )


PAPER_D = 5.0  # [m] Sec. 4: the line formation's offset before and after the passage
PAPER_D_PASSAGE = 1.0  # [m] Sec. 4: the offset in district b


def _width_in(m: Measured, idx: list[int]) -> float | None:
    """The smallest sensed width [m] at the samples idx (None: not sensed)."""
    ws = [m.width[i] for i in idx if i < len(m.width) and math.isfinite(m.width[i])]
    return min(ws) if ws else None


def _judged(m: Measured, ok: bool) -> str:
    """A sensed run's rows are judged; a scheduled one's hold by construction."""
    return _verdict(ok) if m.sensed else BY_CONSTRUCTION


SENSED_NOTE = (
    "the sensed run: no shape change is written in the scenario; the leader changes the shape "
    "from the free width its scanner senses ahead (agents.passage)"
)


def claims_narrow(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Fig. 9 left and Fig. 10 upper: the narrow passage (rows 5a-5e), sensed."""
    n = "narrow"
    rows = [
        Row(
            "5a",
            "narrow passage: offset before the shape change",
            "5 m",
            "",
            "",
            f"{SENSED_NOTE}: mean d_1 over the {STEADY_WINDOW:g} s before the leader's first "
            f"change; agrees if within {REG_TOL:g} m of 5 m",
            [n],
            proves="tracking",
        ),
        Row(
            "5b",
            "narrow passage: offset in the passage (district b)",
            "1 m",
            "",
            "",
            f"{SENSED_NOTE} (to fit the width with a robot radius and the scenario's margin "
            "each side): mean d_1 while the follower is between the passage's blocks (their "
            f"shared x-span), beside the width sensed then; agrees if within {REG_TOL:g} m of "
            "1 m; the law's part: rows 5f and 5g",
            [n],
            proves="tracking",
        ),
        Row(
            "5c",
            "narrow passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [n],
            proves="safety",
        ),
        Row(
            "5d",
            "narrow passage: OTR and SDR alternate while the shape changes",
            "alternate (100 s < t < 138 s)",
            "",
            "",
            f"{SENSED_NOTE}: OTR <-> SDR switches from the first sensed change to the recovery "
            "(or the leader's arrival); agrees if >= 2",
            [n],
            proves="scenario",
        ),
        Row(
            "5e",
            "narrow passage: the follower recovers its position after the passage",
            "back to 5 m",
            "",
            "",
            f"{SENSED_NOTE}: mean d_1 over the last {STEADY_WINDOW:g} s before the leader "
            f"arrives, after the sensed recovery; agrees if within {REG_TOL:g} m of 5 m; the "
            "law's part: row 5f",
            [n],
            proves="tracking",
        ),
    ]
    m = ms.get(n)
    if m is None:
        return [_missing(r, f"run failed: {n}") for r in rows]
    if not m.sensed:  # the scheduled form (narrow-passage-scheduled): it holds by construction
        for r in (rows[0], rows[1], rows[3], rows[4]):
            r.criterion = (
                "by construction (the scenario schedules the shape change): "
                + (r.criterion.split(": ", 1)[1])
            )
    how = "sensed" if m.sensed else "scheduled"
    f = m.followers[0]
    d0 = m.d_q[f][0] if m.d_q[f] else math.nan
    changes = [t for t in m.spec_times if t > 0.0]
    if changes:
        t_c = changes[0]
        before = window_mean(m.t, m.d[f], t_c - STEADY_WINDOW, t_c)
        rows[0].measured = f"{_m(before)} (d_q {d0:g} m until the {how} change at {t_c:g} s)"
        rows[0].verdict = _judged(m, _within(before, PAPER_D, REG_TOL))
        rows[0].values = {"d_before": before, "t_change": t_c}
    else:
        _missing(rows[0], "no shape change in the run")
    idx = _in_passage(m, f)
    if idx:
        vals = [m.d[f][i] for i in idx]
        mean = sum(vals) / len(vals)
        width = _width_in(m, idx)
        span = f"t {m.t[idx[0]]:.0f}-{m.t[idx[-1]]:.0f} s"
        seen = f", sensed width >= {_m(width)}" if width is not None else ""
        rows[1].measured = (
            f"{_m(mean)} ({min(vals):.2f}-{max(vals):.2f} m, {span}; d_q "
            f"{m.d_q[f][idx[0]]:g} m{seen})"
        )
        rows[1].verdict = _judged(m, _within(mean, PAPER_D_PASSAGE, REG_TOL))
        rows[1].values = {
            "d_passage": mean,
            "d_min": min(vals),
            "d_max": max(vals),
            "d_q": m.d_q[f][idx[0]],
            "width": width,
        }
    else:
        _missing(rows[1], "the follower did not reach the passage")
    _judge_contacts(rows[2], m, idx)
    if changes:
        t1 = changes[1] if len(changes) > 1 else m.t_eval
        k = mode_switches(m.modes[f], changes[0], t1)
        rows[3].measured = f"{plural(k, 'switch')} in {changes[0]:g}-{t1:g} s ({how} changes)"
        rows[3].verdict = _judged(m, k >= 2)
        rows[3].values = {"switches": k, "t0": changes[0], "t1": t1}
    else:
        _missing(rows[3], "no shape change in the run")
    if len(changes) > 1 and changes[1] < m.t_eval:
        t0 = max(changes[1], m.t_eval - STEADY_WINDOW)
        after = window_mean(m.t, m.d[f], t0, m.t_eval)
        rows[4].measured = f"{_m(after)} ({how} recovery at {changes[1]:g} s)"
        rows[4].verdict = _judged(m, _within(after, PAPER_D, REG_TOL))
        rows[4].values = {"d_after": after, "t_recovery": changes[1]}
    else:
        _missing(rows[4], "no recovery within the run (shortened?)")
    return rows


def claims_wide(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Fig. 9 right: the wide passage with a rigid shape (rows 6a-6b), sensed."""
    w = "wide"
    rows = [
        Row(
            "6a",
            "wide passage: rigid shape through the passage",
            "shape kept (5 m)",
            "",
            "",
            f"{SENSED_NOTE}: the leader's shape changes, the sensed width, and mean d_1 and "
            "max |d_1 - d_q| while the follower is in the passage; agrees if the leader kept "
            f"the shape (no change) and mean d_1 is within {REG_TOL:g} m of 5 m; the law's "
            "part: row 6c",
            [w],
            proves="scenario",
        ),
        Row(
            "6b",
            "wide passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [w],
            proves="safety",
        ),
    ]
    m = ms.get(w)
    if m is None:
        return [_missing(r, f"run failed: {w}") for r in rows]
    if not m.sensed:
        rows[0].criterion = (
            "by construction (the scenario schedules no shape change): "
            + (rows[0].criterion.split(": ", 1)[1])
        )
    f = m.followers[0]
    idx = _in_passage(m, f)
    changes = [t for t in m.spec_times if t > 0.0]
    if idx:
        err = max(abs(m.d[f][i] - m.d_q[f][i]) for i in idx)
        mean = sum(m.d[f][i] for i in idx) / len(idx)
        width = _width_in(m, idx)
        seen = f", sensed width >= {_m(width)}" if width is not None else ""
        rows[0].measured = (
            f"d_1 {_m(mean)} in the passage, max |d_1 - d_q| {_m(err)}; "
            f"{len(changes)} shape changes{seen}"
        )
        rows[0].verdict = _judged(m, not changes and _within(mean, PAPER_D, REG_TOL))
        rows[0].values = {
            "d_passage": mean,
            "max_error": err,
            "changes": len(changes),
            "width": width,
        }
    else:
        _missing(rows[0], "the follower did not reach the passage")
    _judge_contacts(rows[1], m, idx)
    return rows


def _judge_contacts(row: Row, m: Measured, idx: list[int]) -> None:
    """A passage's "no collision" row: judged on the run's contacts once the follower reached
    the passage; a passage it never reached proves nothing about passing it without contact."""
    if not idx:
        _missing(row, "the follower did not reach the passage")
        return
    row.measured = _collision_text(m)
    row.verdict = _verdict(m.collisions_rr + m.collisions_ro == 0)
    row.values = {"robot_robot": m.collisions_rr, "robot_obstacle": m.collisions_ro}


def _safety_in(m: Measured, f: str, idx: list[int]) -> tuple[int | None, int | None]:
    """Safety-layer interventions of follower f during the samples idx, and over the run."""
    acts = m.safety.get(f, [])
    fin = [a for a in acts if math.isfinite(a)]
    if not idx or not fin:
        return None, None
    before = [a for a in acts[: idx[0]] if math.isfinite(a)]
    inside = [acts[i] for i in idx if math.isfinite(acts[i])]
    if not inside:
        return None, int(fin[-1])
    return int(inside[-1] - (before[-1] if before else 0.0)), int(fin[-1])


def _passage_row(rid: str, name: str, what: str, m: Measured | None) -> Row:
    row = Row(
        rid,
        f"{what}: spacing beside the offset in the passage, and the safety layer's share",
        "no collision",
        "",
        "",
        "while the follower is in the passage: its spacing l_1 to the leader (min, mean) "
        "beside d_1, and the ticks on which the short-range safety layer (not the law) changed "
        "its command (counter of /agents/<id>/status), in the passage and over the run",
        [name],
    )
    if m is None:
        return _missing(row, f"run failed: {name}")
    f = m.followers[0]
    idx = _in_passage(m, f)
    if not idx:
        return _missing(row, "the follower did not reach the passage")
    ls = [m.l[f][i] for i in idx if math.isfinite(m.l[f][i])]
    ds = [m.d[f][i] for i in idx if math.isfinite(m.d[f][i])]
    inside, total = _safety_in(m, f, idx)
    row.measured = (
        f"l_1 min {_m(min(ls))}, mean {_m(sum(ls) / len(ls))} (l_q {m.l_q[f][idx[0]]:g} m) "
        f"beside d_1 {_m(sum(ds) / len(ds))}; safety acts {inside if inside is not None else '-'}"
        f" in the passage ({total if total is not None else '-'} in the run)"
    )
    row.verdict = REPORTED
    row.values = {
        "l_min": min(ls),
        "l_mean": sum(ls) / len(ls),
        "d_mean": sum(ds) / len(ds),
        "safety_acts_passage": inside,
        "safety_acts_run": total,
    }
    return row


def claims_narrow_law(ms: Mapping[str, Measured | None]) -> list[Row]:
    """What the law does in the narrow passage beside the offsets the leader sets (5f-5g)."""
    n = "narrow"
    row = Row(
        "5f",
        "narrow passage: the follower regulates each offset the leader sets",
        "rapidly (district b and after)",
        "",
        "",
        f"time from the start and from each shape change until |d_1 - d_q| <= {REG_TOL:g} m "
        f"holds for >= {REG_HOLD:g} s (or until the leader arrives)",
        [n],
    )
    m = ms.get(n)
    if m is None:
        return [_missing(row, f"run failed: {n}"), _passage_row("5g", n, "narrow passage", None)]
    f = m.followers[0]
    err = abs_error(m.d[f], m.d_q[f])
    starts = [m.t[0] if m.t else 0.0] + [t for t in m.spec_times if 0.0 < t < m.t_eval]
    parts, vals = [], {}
    for i, t0 in enumerate(starts):
        t1 = starts[i + 1] if i + 1 < len(starts) else m.t_eval
        sel = [j for j, tj in enumerate(m.t) if t0 - 1e-9 <= tj <= t1 + 1e-9]
        t_reg = first_hold([m.t[j] for j in sel], [err[j] for j in sel], REG_TOL, REG_HOLD, t1)
        took = None if t_reg is None else t_reg - t0
        dq = m.d_q[f][sel[0]] if sel else math.nan
        parts.append(("start" if i == 0 else f"after {t0:g} s") + f" (d_q {dq:g} m): {_s(took)}")
        vals["start" if i == 0 else f"after_{t0:g}"] = took
    row.measured = "; ".join(parts)
    row.verdict = REPORTED
    row.values = vals
    return [row, _passage_row("5g", n, "narrow passage", m)]


def claims_wide_law(ms: Mapping[str, Measured | None]) -> list[Row]:
    """What the law does in the wide passage (row 6c)."""
    return [_passage_row("6c", "wide", "wide passage", ms.get("wide"))]

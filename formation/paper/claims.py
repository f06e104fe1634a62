"""The claims of the paper's Sec. 4 and the baselines' rows: how each is judged from the
measured runs (definitions: docs/paper-comparison.md)."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from formation.paper.measure import (
    Measured,
    abs_error,
    first_regulation,
    handovers,
    mode_switches,
    settling_time,
    window_mean,
)
from formation.paper.plan import (
    AGREES,
    BY_CONSTRUCTION,
    DEFAULT_FORM,
    DIFFERS,
    FAULT_TEXT,
    FORMS,
    LAWS,
    NARROW,
    NOT_MEASURED,
    REG_HOLD,
    REG_TOL,
    REPORTED,
    STEADY_WINDOW,
    TRIANGLE,
    WIDE,
    baseline_name,
    form_name,
    paper_experiments,
)

log = logging.getLogger("formation.paper")


# The claims of Sec. 4 and the baselines' rows.


@dataclass(slots=True)
class Row:
    """One claim of the paper beside what was measured."""

    id: str
    claim: str
    paper: str
    measured: str
    verdict: str  # AGREES, DIFFERS, BY_CONSTRUCTION, REPORTED or NOT_MEASURED (a run failed)
    criterion: str
    runs: list[str]
    values: dict[str, float | int | str | None] = field(default_factory=dict)
    # one cell per law form (plan.FORMS): the row as measured on that form's runs; the fields
    # above are the default form's (plan.DEFAULT_FORM). Filled by build_form_claims.
    forms: dict[str, FormCell] = field(default_factory=dict)


@dataclass(slots=True)
class FormCell:
    """One claim as measured on the runs of one law form."""

    measured: str
    verdict: str
    runs: list[str]
    values: dict[str, float | int | str | None] = field(default_factory=dict)


def _s(v: float | None, unit: str = " s", digits: int = 0) -> str:
    if v is None or not math.isfinite(v):
        return "never"
    return f"{v:.{digits}f}{unit}"


def _m(v: float | None, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f} m"


def _verdict(ok: bool) -> str:
    return AGREES if ok else DIFFERS


def _missing(row: Row, why: str) -> Row:
    row.measured = why
    row.verdict = NOT_MEASURED
    return row


def _within(v: float | None, target: float, tol: float) -> bool:
    return v is not None and math.isfinite(v) and abs(v - target) <= tol


def _need(ms: Mapping[str, Measured | None], *names: str) -> str | None:
    bad = [n for n in names if ms.get(n) is None]
    return f"run failed: {', '.join(bad)}" if bad else None


def first_hold(
    t: Sequence[float], err: Sequence[float], bound: float, hold: float, t_end: float
) -> float | None:
    """First sample time [s] from which ``err <= bound`` holds for at least ``hold`` [s]
    (at every sample up to ``t_end``, if that comes first); None if never."""
    start = None
    for ti, e in zip(t, err, strict=True):
        if ti > t_end + 1e-9:
            break
        if e <= bound:
            if start is None:
                start = ti
            if ti - start >= hold - 1e-9:
                return start
        else:
            start = None
    return start if start is not None and t_end - start < hold else None


def _reg_time(m: Measured, f: str, what: str) -> float | None:
    """Regulated: |x - x_q| <= REG_TOL for at least REG_HOLD (or until the leader arrives)."""
    x, xq = (m.d[f], m.d_q[f]) if what == "d" else (m.l[f], m.l_q[f])
    return first_hold(m.t, abs_error(x, xq), REG_TOL, REG_HOLD, m.t_eval)


def _reg_final(m: Measured, f: str, what: str) -> float | None:
    """|x - x_q| <= REG_TOL from then on until the leader arrives."""
    x, xq = (m.d[f], m.d_q[f]) if what == "d" else (m.l[f], m.l_q[f])
    return settling_time(m.t, abs_error(x, xq), REG_TOL, m.t_eval)


def gains_in_effect(m: Measured, f: str, t_end: float | None) -> dict[str, float | int | None]:
    """The OTR gains follower ``f``'s law ran until ``t_end`` [s] (None: the leader's arrival):
    on each sample its status says OTR, (k_1, k_2) = agents.laws.otr_gains at its own e(d)
    and the run's [control]. Eq 18 (the printed form) uses them as they are; the pursuit form
    uses k_1 in the polar slip and k_2 only through the offset step min(k_2 T, 1) of its target
    G (docs/control-extensions.md, X3), so its ``step`` and how often it sits at 1 are given."""
    from formation.agents.laws import otr_gains

    end = m.t_eval if t_end is None else min(t_end, m.t_eval)
    modes, e_d = m.law_mode.get(f, []), m.law_e_d.get(f, [])
    idx = [i for i, ti in enumerate(m.t) if ti <= end + 1e-9 and i < len(modes)]
    otr = [i for i in idx if modes[i] == "OTR" and math.isfinite(e_d[i])]
    out: dict[str, float | int | None] = {"ticks": len(idx), "otr_ticks": len(otr)}
    if m.gains is None or not otr:
        return {**out, "k_1": None, "k_2": None, "step": None, "step_clipped": None}
    ks = [otr_gains(e_d[i], m.gains) for i in otr]
    steps = [min(k2 * m.period, 1.0) for _, k2 in ks]
    return {
        **out,
        "k_1": sum(k1 for k1, _ in ks) / len(ks),
        "k_2": sum(k2 for _, k2 in ks) / len(ks),
        "step": sum(steps) / len(steps),
        "step_clipped": sum(1 for x in steps if x >= 1.0 - 1e-12) / len(steps),
    }


def _gains_text(g: Mapping[str, float | int | None], pursuit: bool) -> str:
    if not g.get("otr_ticks"):
        return f"OTR 0/{g.get('ticks', 0)} samples (the gains never acted)"
    text = f"OTR {g['otr_ticks']}/{g['ticks']}, k_1 {g['k_1']:.3f}, k_2 {g['k_2']:.2f}"
    if pursuit:
        text += f", min(k_2 T, 1) {g['step']:.2f} ({100 * g['step_clipped']:.0f} % at 1)"
    return text


def _diff_text(delta: float | None, pos: str, neg: str) -> str:
    if delta is None:
        return "-"
    return f"{_s(delta)} {pos}" if delta >= 0 else f"{_s(-delta)} {neg}"


def claims_gains(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 4-5: d_i regulated earlier with variable than with constant gains (rows 1a-1c)."""
    v, c = "triangle-variable", "triangle-constant"
    reg = f"|d_i - d_iq| <= {REG_TOL:g} m for >= {REG_HOLD:g} s (or until the leader arrives)"
    rows = [
        Row(
            "1a",
            "d_1 regulated with variable gains k_1 = 0.2e^{-0.8e(d)}, k_2 = 0.6e^{0.7e(d)}",
            "~48 s",
            "",
            "",
            f"regulated: {reg}; agrees if within 48 +/- 12 s",
            [v],
        ),
        Row(
            "1b",
            "constant gains k_1 = 0.02, k_2 = 0.6 regulate d_1 later",
            "~16 s later",
            "",
            "",
            "delay = t_reg(constant) - t_reg(variable); agrees if within 16 +/- 8 s",
            [v, c],
        ),
        Row(
            "1c",
            "the same for d_2 ('almost the same')",
            "~16 s later",
            "",
            "",
            "as 1b for d_2; agrees if within 16 +/- 8 s",
            [v, c],
        ),
    ]
    mv, mc = ms.get(v), ms.get(c)
    if mv is None:
        _missing(rows[0], f"run failed: {v}")
    else:
        t1v = _reg_time(mv, mv.followers[0], "d")
        gv = gains_in_effect(mv, mv.followers[0], t1v)
        pursuit = _pursuit(mv)
        rows[0].measured = (
            f"{_s(t1v)}; gains {'to then' if t1v is not None else 'over the run'}: "
            + _gains_text(gv, pursuit)
        )
        rows[0].verdict = _verdict(_within(t1v, 48.0, 12.0))
        rows[0].values = {
            "t_reg_variable": t1v,
            "t_final_variable": _reg_final(mv, mv.followers[0], "d"),
            **{f"gains_variable_{k}": v for k, v in gv.items()},
        }
    why = _need(ms, v, c)
    if why:
        return [rows[0], *(_missing(r, why) for r in rows[1:])]
    for row, f in ((rows[1], mv.followers[0]), (rows[2], mv.followers[1])):
        tv, tc = _reg_time(mv, f, "d"), _reg_time(mc, f, "d")
        delay = tc - tv if tv is not None and tc is not None else None
        # the gains each run's law applied until the later of the two regulation times
        t_g = max((x for x in (tv, tc) if x is not None), default=None)
        gv, gc = gains_in_effect(mv, f, t_g), gains_in_effect(mc, f, t_g)
        pursuit = _pursuit(mv)
        row.measured = (
            _diff_text(delay, "later", "earlier")
            + f" (variable {_s(tv)}, constant {_s(tc)}); gains "
            + (f"to {_s(t_g)}" if t_g is not None else "over the run")
            + ": variable "
            + _gains_text(gv, pursuit)
            + "; constant "
            + _gains_text(gc, pursuit)
        )
        row.verdict = _verdict(_within(delay, 16.0, 8.0))
        row.values = {
            "t_reg_variable": tv,
            "t_reg_constant": tc,
            "delay": delay,
            "t_final_variable": _reg_final(mv, f, "d"),
            "t_final_constant": _reg_final(mc, f, "d"),
            **{f"gains_variable_{k}": v for k, v in gv.items()},
            **{f"gains_constant_{k}": v for k, v in gc.items()},
        }
    return rows


def _pursuit(m: Measured) -> bool:
    return m.gains is None or getattr(m.gains, "laws", DEFAULT_FORM) == "pursuit"


def claims_decline(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Sec. 4 on Figs 4-5: the offset errors decline by ~3 m and ~7 m (rows 2a-2b)."""
    v = "triangle-variable"
    rows = []
    for i, target in ((1, 3.0), (2, 7.0)):
        rows.append(
            Row(
                f"2{'ab'[i - 1]}",
                f"offset error e(d_{i}) declines by (variable gains)",
                f"~{target:g} m",
                "",
                "",
                f"by construction: e(d_{i}) at the first sample (set by the scenario's start "
                f"poses) minus its mean over the last {STEADY_WINDOW:g} s before the leader "
                "arrives, ~0 once regulated: the row restates the start; the law's part is the "
                "steady value, and rows 1 and 7a",
                [v],
            )
        )
    why = _need(ms, v)
    if why:
        return [_missing(r, why) for r in rows]
    m = ms[v]
    for row, f in ((rows[0], m.followers[0]), (rows[1], m.followers[1])):
        e = abs_error(m.d[f], m.d_q[f])
        e0 = next((x for x in e if math.isfinite(x)), None)
        e1 = window_mean(m.t, e, m.t_eval - STEADY_WINDOW, m.t_eval)
        decline = e0 - e1 if e0 is not None and e1 is not None else None
        row.measured = f"{_m(decline)} ({_m(e0)} -> {_m(e1)})"
        row.verdict = BY_CONSTRUCTION
        row.values = {"e_start": e0, "e_steady": e1, "decline": decline}
    return rows


def claims_ratio(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 6-7: spacing regulated ~30 s faster with r_1 : r_2 = 1 : 3 than 8 : 1 (3a-3b)."""
    fast, slow = "triangle-r1to3", "triangle-r8to1"
    rows = [
        Row(
            f"3{'ab'[i - 1]}",
            f"spacing l_{i} regulated sooner with r_1 : r_2 = 1 : 3 than 8 : 1",
            "~30 s sooner",
            "",
            "",
            f"regulated: |l_{i} - l_q| <= {REG_TOL:g} m for >= {REG_HOLD:g} s (or until the "
            "leader arrives); "
            "gain = t_reg(8:1) - t_reg(1:3); agrees if within 30 +/- 15 s",
            [fast, slow],
        )
        for i in (1, 2)
    ]
    why = _need(ms, fast, slow)
    if why:
        return [_missing(r, why) for r in rows]
    mf, msl = ms[fast], ms[slow]
    for row, f in zip(rows, mf.followers[:2], strict=True):
        tf, tsl = _reg_time(mf, f, "l"), _reg_time(msl, f, "l")
        gain = tsl - tf if tf is not None and tsl is not None else None
        row.measured = _diff_text(gain, "sooner", "later") + f" (1:3 {_s(tf)}, 8:1 {_s(tsl)})"
        row.verdict = _verdict(_within(gain, 30.0, 15.0))
        row.values = {
            "t_reg_1to3": tf,
            "t_reg_8to1": tsl,
            "gain": gain,
            "t_final_1to3": _reg_final(mf, f, "l"),
            "t_final_8to1": _reg_final(msl, f, "l"),
        }
    return rows


def claims_modes(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Figs 6-7 and 10: OTR acts first, then hands over to SDR at ~30-40 s (4a-4c)."""
    v = "triangle-variable"
    crit = "first OTR -> SDR switch of every follower; agrees if within [25, 45] s"
    rows = [
        Row(
            "4a",
            "OTR acts first (triangle)",
            "OTR first",
            "",
            "",
            "the first of OTR/SDR each follower runs (after WAIT and the initial ALIGN)",
            [v],
        ),
        Row(
            "4b",
            "handover from OTR to SDR (triangle, Figs 6-7)",
            "~30-40 s (l_2 30 s, l_1 40 s)",
            "",
            "",
            crit + " (last switch shown too)",
            [v],
        ),
        Row(
            "4c",
            "handover from OTR to SDR (passages, Fig. 10)",
            "~35 s",
            "",
            "",
            crit,
            ["narrow", "wide"],
        ),
    ]
    m = ms.get(v)
    if m is None:
        _missing(rows[0], f"run failed: {v}")
        _missing(rows[1], f"run failed: {v}")
    else:
        firsts = {f: first_regulation(m.modes[f]) for f in m.followers}
        align = {f: next((s for s in m.modes[f] if s[2] == "ALIGN"), None) for f in m.followers}
        rows[0].measured = ", ".join(
            f"{f}: {firsts[f] or '-'}"
            + (f" (after ALIGN {align[f][0]:.0f}-{align[f][1]:.0f} s)" if align[f] else "")
            for f in m.followers
        )
        rows[0].verdict = _verdict(all(x == "OTR" for x in firsts.values()))
        rows[0].values = dict(firsts)
        parts, ok, vals = [], True, {}
        for f in m.followers:
            first, last = handovers(m.modes[f])
            ok = ok and first is not None and 25.0 <= first <= 45.0
            parts.append(f"{f} {_s(first)} (last {_s(last)})")
            vals[f"{f}_first"], vals[f"{f}_last"] = first, last
        rows[1].measured = ", ".join(parts)
        rows[1].verdict = _verdict(ok)
        rows[1].values = vals
    why = _need(ms, "narrow", "wide")
    if why:
        _missing(rows[2], why)
    else:
        parts, ok, vals = [], True, {}
        for name in ("narrow", "wide"):
            mm = ms[name]
            for f in mm.followers:
                first, _ = handovers(mm.modes[f])
                ok = ok and first is not None and 25.0 <= first <= 45.0
                parts.append(f"{name} {f} {_s(first)}")
                vals[f"{name}_{f}"] = first
        rows[2].measured = ", ".join(parts)
        rows[2].verdict = _verdict(ok)
        rows[2].values = vals
    return rows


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
        ),
        Row(
            "5c",
            "narrow passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [n],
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
    rows[2].measured = _collision_text(m)
    rows[2].verdict = _verdict(m.collisions_rr + m.collisions_ro == 0)
    rows[2].values = {"robot_robot": m.collisions_rr, "robot_obstacle": m.collisions_ro}
    if changes:
        t1 = changes[1] if len(changes) > 1 else m.t_eval
        k = mode_switches(m.modes[f], changes[0], t1)
        rows[3].measured = f"{k} switches in {changes[0]:g}-{t1:g} s ({how} changes)"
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
        ),
        Row(
            "6b",
            "wide passage: no collision",
            "none",
            "",
            "",
            "contacts robot-robot and robot-obstacle over the whole run; agrees if 0",
            [w],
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
    rows[1].measured = _collision_text(m)
    rows[1].verdict = _verdict(m.collisions_rr + m.collisions_ro == 0)
    rows[1].values = {"robot_robot": m.collisions_rr, "robot_obstacle": m.collisions_ro}
    return rows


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


def converged(m: Measured) -> tuple[float | None, float | None]:
    """(graced, strict) time to converge [s] of e(F) within the evaluation window: e(F) <= e_2
    from then on until the leader arrives, except within the grace window after each of the
    leader's curvature switches (graced), or at every sample (strict)."""
    from formation.metrics import time_to_converge_graced

    series = [(t, e) for t, e in zip(m.t, m.e_F, strict=True) if t <= m.t_eval + 1e-9]
    graced = time_to_converge_graced(series, m.band, m.switches, m.grace)
    return graced, settling_time(m.t, m.e_F, m.band, m.t_eval)


def claims_convergence(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Sec. 4 conclusion: e(F) converges (below its permitted band e_2) (rows 7a-7c)."""
    rows = []
    for rid, name, what in (
        ("7a", "triangle-variable", "triangle"),
        ("7b", "narrow", "narrow passage"),
        ("7c", "wide", "wide passage"),
    ):
        row = Row(
            rid,
            f"e(F) converges below its band e_2 ({what})",
            "converges (to ~0)",
            "",
            "",
            "e(F) (eq 3, Q(L) in the frame of the leader's input) <= e_2 from then on until the "
            "leader arrives, except within the grace window after each of the leader's "
            "curvature switches; agrees if it does (strict: no grace)",
            [name],
        )
        m = ms.get(name)
        if m is None:
            rows.append(_missing(row, f"run failed: {name}"))
            continue
        tc, strict = converged(m)
        steady = window_mean(m.t, m.e_F, m.t_eval - STEADY_WINDOW, m.t_eval)
        n_sw = sum(1 for t in m.switches if t <= m.t_eval)
        row.measured = (
            f"{'at ' + _s(tc) if tc is not None else 'never'} (strict {_s(strict)}; grace "
            f"{m.grace:g} s after each of {n_sw} switches; e_2 {m.band:g} m; steady "
            f"e(F) {_m(steady)})"
        )
        row.verdict = _verdict(tc is not None)
        row.values = {
            "time_to_converge": tc,
            "time_to_converge_strict": strict,
            "steady_e_F": steady,
            "band": m.band,
            "grace": m.grace,
            "switches": n_sw,
        }
        rows.append(row)
    return rows


def build_claims(ms: Mapping[str, Measured | None]) -> list[Row]:
    """Every claim row of Sec. 4, in order."""
    return [
        *claims_gains(ms),
        *claims_decline(ms),
        *claims_ratio(ms),
        *claims_modes(ms),
        *claims_narrow(ms),
        *claims_narrow_law(ms),
        *claims_wide(ms),
        *claims_wide_law(ms),
        *claims_convergence(ms),
    ]


NOT_RUN = "not run"  # the measured text of a claim whose runs were not made in a form


def build_form_claims(
    ms: Mapping[str, Measured | None],
    forms: Mapping[str, Sequence[str] | None] | None = None,
) -> list[Row]:
    """Every claim row, with one cell per law form: the claims of :func:`build_claims` judged
    on each form's runs (plan.form_name). ``forms``: form -> the claim ids measured in it
    (None: all); a claim not selected in a form says so (verdict NOT_MEASURED). The row's
    own fields are the default form's cell."""
    forms = {f: None for f in FORMS} if forms is None else forms
    names = [e.name for e in paper_experiments()]
    rows = build_claims({})  # the claims' texts and criteria
    for form in FORMS:
        if form not in forms:
            continue
        got = build_claims({n: ms.get(form_name(n, form)) for n in names})
        want = forms[form]
        for row, cell in zip(rows, got, strict=True):
            runs = [form_name(n, form) for n in cell.runs]
            if want is not None and cell.id not in want:
                row.forms[form] = FormCell(f"{NOT_RUN} (--form {form}:...)", NOT_MEASURED, runs)
            else:
                row.forms[form] = FormCell(cell.measured, cell.verdict, runs, cell.values)
    for row in rows:
        own = row.forms.get(DEFAULT_FORM)
        if own is None:  # the default form was not run
            row.measured, row.verdict, row.values = NOT_RUN, NOT_MEASURED, {}
        else:
            row.measured, row.verdict, row.values = own.measured, own.verdict, dict(own.values)
    return rows


@dataclass(slots=True)
class BaselineRow:
    """One (scenario, law, faults) run of the baselines' comparison."""

    scenario: str
    law: str
    faults: str  # "none" or FAULT_TEXT
    run: str
    time_to_converge: float | None  # [s] e(F) <= e_2 from then on until the leader arrives
    steady_e_F: float | None  # [m] mean e(F) over the last STEADY_WINDOW before arrival
    max_e_F: float | None  # [m]
    collisions_rr: int | None
    collisions_ro: int | None
    min_spacing: float | None  # [m]
    ok: bool
    time_to_converge_strict: float | None = None  # [s] without the switches' grace windows
    steady_e_F_fixed: float | None = None  # [m] steady e(F) with the straight segment's Q(L)
    # [m] the floor of a rigid formation (geometry.rigid_floor) on the run's frames: its mean
    # over the steady window and its largest value in the window, under e(F) and e_F_fixed
    floor_steady: float | None = None
    floor_max: float | None = None
    floor_fixed_max: float | None = None


def build_baselines(ms: Mapping[str, Measured | None], quick: bool = False) -> list[BaselineRow]:
    """Rows for every law on every scenario of the baselines' comparison."""
    rows = []
    for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
        for law in LAWS:
            for faults in (False, True):
                name = baseline_name(base, law, faults)
                m = ms.get(name)
                fault_text = FAULT_TEXT if faults else "none"
                if m is None:
                    rows.append(
                        BaselineRow(
                            base, law, fault_text, name, None, None, None, None, None, None, False
                        )
                    )
                    continue
                tc, strict = converged(m)
                steady = window_mean(m.t, m.e_F, m.t_eval - STEADY_WINDOW, m.t_eval)
                finite = [e for e in m.e_F if math.isfinite(e)]
                fl, flx = rigid_floors(m)
                win = [i for i, t in enumerate(m.t) if t <= m.t_eval + 1e-9]
                rows.append(
                    BaselineRow(
                        base,
                        law,
                        fault_text,
                        name,
                        tc,
                        steady,
                        max(finite) if finite else None,
                        m.collisions_rr,
                        m.collisions_ro,
                        m.min_spacing,
                        True,
                        time_to_converge_strict=strict,
                        steady_e_F_fixed=window_mean(
                            m.t, m.e_F_fixed, m.t_eval - STEADY_WINDOW, m.t_eval
                        )
                        if m.e_F_fixed
                        else None,
                        floor_steady=window_mean(m.t, fl, m.t_eval - STEADY_WINDOW, m.t_eval),
                        floor_max=max((fl[i] for i in win if math.isfinite(fl[i])), default=None),
                        floor_fixed_max=max(
                            (flx[i] for i in win if math.isfinite(flx[i])), default=None
                        ),
                    )
                )
    return rows


def rigid_floors(m: Measured) -> tuple[list[float], list[float]]:
    """At each sample, e(F) and e_F_fixed [m] of the run's desired shape held rigid in the
    leader's frame, in the sample's frame (agents.geometry.rigid_floor): what the baselines,
    which hold straight-segment slots, cannot go below. NaN where the frame is unknown."""
    from formation.agents.core import Slot
    from formation.agents.geometry import rigid_floor

    fl, flx = [], []
    cache: dict[tuple, tuple[float, float]] = {}
    for i in range(len(m.t)):
        k = m.k[i] if i < len(m.k) else math.nan
        slots = {f: (m.d_q[f][i], m.l_q[f][i]) for f in m.followers}
        if not math.isfinite(k) or not all(math.isfinite(a + b) for a, b in slots.values()):
            fl.append(math.nan)
            flx.append(math.nan)
            continue
        key = (round(k, 9), tuple(sorted(slots.items())))
        if key not in cache:
            cache[key] = rigid_floor({f: Slot(a, b) for f, (a, b) in slots.items()}, k)
        fl.append(cache[key][0])
        flx.append(cache[key][1])
    return fl, flx

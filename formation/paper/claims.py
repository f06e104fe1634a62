"""The claims of the paper's Sec. 4 and the baselines' rows: how each is judged from the
measured runs (definitions: docs/paper-comparison.md). A row and the regulation test in
:mod:`formation.paper.rows`, the passages' claims in :mod:`formation.paper.claims_passage`
(both re-exported here)."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from formation.agents.core import plural
from formation.paper.claims_passage import (  # noqa: F401  (re-exported: claims._in_passage, ...)
    PAPER_D,
    PAPER_D_PASSAGE,
    SENSED_NOTE,
    _collision_text,
    _in_passage,
    _judged,
    _passage_row,
    _safety_in,
    _width_in,
    claims_narrow,
    claims_narrow_law,
    claims_wide,
    claims_wide_law,
)
from formation.paper.measure import (
    Measured,
    abs_error,
    first_regulation,
    handovers,
    settling_time,
    window_mean,
)
from formation.paper.plan import (
    BY_CONSTRUCTION,
    DEFAULT_FORM,
    FAULT_TEXT,
    FORMS,
    LAWS,
    NARROW,
    NOT_MEASURED,
    REG_HOLD,
    REG_TOL,
    STEADY_WINDOW,
    TRIANGLE,
    WIDE,
    baseline_name,
    form_name,
    paper_experiments,
)
from formation.paper.rows import (  # noqa: F401  (re-exported: claims.Row, ...)
    FormCell,
    Row,
    _m,
    _missing,
    _need,
    _reg_final,
    _reg_time,
    _s,
    _verdict,
    _within,
    first_hold,
)

log = logging.getLogger("formation.paper")


# The claims of Sec. 4 and the baselines' rows.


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
            proves="scenario",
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


def converged(m: Measured) -> tuple[float | None, float | None]:
    """(graced, strict) time to converge [s] of e(F) within the evaluation window: e(F) <= e_2
    from then on until the leader arrives, except within the grace window after each of the
    leader's curvature switches (graced), or at every sample (strict)."""
    from formation.metrics import time_to_converge_graced

    series = [(t, e) for t, e in zip(m.t, m.e_F, strict=True) if t <= m.t_eval + 1e-9]
    graced = time_to_converge_graced(series, m.band, m.switches, m.grace)
    return graced, settling_time(m.t, m.e_F, m.band, m.t_eval)


def _each_switch(n: int) -> str:
    """Where the grace window applies: "each of 3 switches", "the 1 switch", "no switch"."""
    return {0: "no switch", 1: "the 1 switch"}.get(n, f"each of {plural(n, 'switch')}")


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
            f"{m.grace:g} s after {_each_switch(n_sw)}; e_2 {m.band:g} m; steady "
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

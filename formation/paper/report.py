"""The report of ``formation paper``: tables (markdown, also what is printed), JSON, figures."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from formation.paper.claims import BaselineRow, Row, _m, _s
from formation.paper.measure import Measured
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
    SHORT,
    STEADY_WINDOW,
    TRIANGLE,
    V_MOVING,
    WIDE,
    Experiment,
    RunResult,
    baseline_name,
    form_name,
)
from formation.paper.rows import PROVES

log = logging.getLogger("formation.paper")


# ---------------------------------------------------------------------------------------------
# Output: tables (markdown, also what is printed), JSON, figures.


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    cells = [list(header), *[[c.replace("|", "/") for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    out = []
    for k, r in enumerate(cells):
        out.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) + " |")
        if k == 0:
            out.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(out)


def format_claims(rows: Sequence[Row], criteria: bool = False) -> str:
    """The claims table: one column of measured values and one of verdicts per law form the
    rows carry (build_form_claims), else the rows' own; with ``criteria``, the criterion of
    each row as a last column. Below it one line per form: how many claims agree."""
    forms = [f for f in FORMS if rows and f in rows[0].forms]
    header = ["#", "claim (paper Sec. 4)", "paper", "an agreement proves"]
    if forms:
        for f in forms:
            header += [f"{f} form: this system", f"{f}: verdict"]
        body = [
            [r.id, r.claim, r.paper, PROVES[r.proves],
             *[x for f in forms for x in (r.forms[f].measured, r.forms[f].verdict)]]
            for r in rows
        ]  # fmt: skip
    else:
        header += ["this system", "verdict"]
        body = [[r.id, r.claim, r.paper, PROVES[r.proves], r.measured, r.verdict] for r in rows]
    if criteria:
        header.append("how it is measured")
        for b, r in zip(body, rows, strict=True):
            b.append(r.criterion)
    table = _md_table(header, body)
    if not forms:
        return table + "\n" + _tally([r.verdict for r in rows], [r.id for r in rows])
    lines = [
        f"{f} form: " + _tally([r.forms[f].verdict for r in rows], [r.id for r in rows])
        for f in forms
    ]
    return table + "\n" + "\n".join(lines)


def _tally(verdicts: Sequence[str], ids: Sequence[str]) -> str:
    """'k of n claims judged against the paper agree', then the rows of each other verdict."""

    def of(v: str) -> list[str]:
        return [i for i, x in zip(ids, verdicts, strict=True) if x == v]

    differs, missing, built, reported = (
        of(v) for v in (DIFFERS, NOT_MEASURED, BY_CONSTRUCTION, REPORTED)
    )
    agree = len(of(AGREES))
    judged = len(verdicts) - len(built) - len(reported)
    tail = f"{agree} of {judged} claims judged against the paper agree."
    if differs:
        tail += f" Differs: {', '.join(differs)}."
    if missing:
        tail += f" Not measured: {', '.join(missing)}."
    if built:
        tail += " By construction (the scenario sets it; proves nothing of the law): "
        tail += f"{', '.join(built)}."
    if reported:
        tail += f" Reported (the law's figure, no paper value): {', '.join(reported)}."
    return tail


def format_baselines(rows: Sequence[BaselineRow]) -> str:
    """The baselines' table."""
    header = [
        "scenario",
        "law",
        "faults",
        "time to converge (strict)",
        "steady e(F) (fixed Q(L))",
        "max e(F)",
        "rigid floor steady / max (fixed)",
        "collisions r-r / r-o",
        "min spacing",
    ]
    body = []
    for r in rows:
        if not r.ok:
            body.append([r.scenario, r.law, _faults_short(r.faults), "run failed", *["-"] * 5])
            continue
        body.append(
            [
                r.scenario,
                r.law,
                _faults_short(r.faults),
                f"{_s(r.time_to_converge)} ({_s(r.time_to_converge_strict)})",
                f"{_m(r.steady_e_F)} ({_m(r.steady_e_F_fixed)})",
                _m(r.max_e_F),
                f"{_m(r.floor_steady)} / {_m(r.floor_max)} ({_m(r.floor_fixed_max)})",
                f"{r.collisions_rr} / {r.collisions_ro}",
                _m(r.min_spacing),
            ]
        )
    return _md_table(header, body)


BASELINE_NOTE = (
    "Time to converge: e(F) <= e_2 from then on until the leader arrives, except within the "
    "grace window after each of the leader's curvature switches (strict: at every sample). "
    f"Steady e(F): mean over the last {STEADY_WINDOW:g} s before the leader arrives, with "
    "Q(L) from the desired positions in the current frame (eq 20) and, in brackets, with the "
    "straight segment's fixed Q(L). Rigid floor: e(F) of the desired shape held rigid in the "
    "leader's frame (what the Desai and gradient baselines hold) in each tick's frame, its mean "
    "over the steady window and its largest value in the window (in brackets under the fixed "
    "Q(L)): on an arc no rigid formation scores below it, so a baseline's e(F) on an arc is "
    "judged against its floor, not against 0."
)


def _faults_short(text: str) -> str:
    return "none" if text == "none" else "lat 0.3 + jit 0.1 s, loss 0.2"


FIGURE_SETS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    (
        "gains",
        ("triangle-variable", "triangle-constant"),
        "offsets d_i: variable vs constant gains (Figs 4-5)",
    ),
    (
        "ratio",
        ("triangle-r1to3", "triangle-r8to1"),
        "spacings l_i: r_1 : r_2 = 1 : 3 vs 8 : 1 (Figs 6-7)",
    ),
    ("triangle", ("triangle-variable",), "the triangle manoeuvre: paths (Fig. 8), e(F), modes"),
    ("passages", ("narrow", "wide"), "the passages: paths (Fig. 9), modes (Fig. 10), offsets"),
)


def figure_sets(
    baselines: bool, quick: bool, forms: Collection[str] = FORMS
) -> list[tuple[str, tuple[str, ...], str]]:
    """The figure sets of ``formation paper``: (tag, runs overlaid, what it shows); with more
    than one law form, the triangle in each form overlaid."""
    sets = list(FIGURE_SETS)
    if len([f for f in FORMS if f in forms]) > 1:
        names = tuple(form_name("triangle-variable", f) for f in FORMS if f in forms)
        sets.append(("forms", names, "the triangle in each law form: " + " vs ".join(forms)))
    if baselines:
        for base in (TRIANGLE,) if quick else (TRIANGLE, NARROW, WIDE):
            for faults in (False,) if quick else (False, True):
                names = tuple(baseline_name(base, law, faults) for law in LAWS)
                tag = f"baselines-{SHORT[base]}" + ("-faults" if faults else "")
                sets.append((tag, names, f"paper vs Desai vs gradient on {base}"))
    return sets


def make_figures(
    results: Mapping[str, RunResult],
    exps: Sequence[Experiment],
    out: Path,
    baselines: bool,
    quick: bool,
    progress: Callable[[str], None] | None = None,
    forms: Collection[str] = FORMS,
) -> dict[str, dict[str, str]]:
    """The review figures of each comparison (``formation.review``), runs overlaid and labelled;
    ``progress(tag)`` is called before each set of :func:`figure_sets` is drawn."""
    from formation.review import review

    labels = {e.name: e.label for e in exps}
    written: dict[str, dict[str, str]] = {}
    for tag, names, _ in figure_sets(baselines, quick, forms):
        if progress is not None:
            progress(tag)
        ok = [n for n in names if n in results and results[n].ok]
        if not ok:
            continue
        try:
            res = review(
                [results[n].mcap for n in ok],
                str(out / tag),
                labels=[_set_label(tag, labels, n) for n in ok],
                dpi=110 if quick else 130,
            )
        except (OSError, ValueError) as e:
            log.error("figures %s: %s", tag, e)
            continue
        written[tag] = res.figures
    return written


def _set_label(tag: str, labels: Mapping[str, str], name: str) -> str:
    """A run's label in a figure set: in the forms set, the law form it runs."""
    if tag == "forms":
        form = next((f for f in FORMS if f != DEFAULT_FORM and name.endswith(f"-{f}")), None)
        return f"{form or DEFAULT_FORM} form: {labels[name].split(',')[0]}"
    return labels[name]


def to_json(
    claims: Sequence[Row],
    base_rows: Sequence[BaselineRow],
    results: Mapping[str, RunResult],
    exps: Sequence[Experiment],
    figures: Mapping[str, Mapping[str, str]],
    ms: Mapping[str, Measured | None],
    quick: bool,
) -> dict[str, Any]:
    """Everything of the comparison, for DIR/paper.json (NaN as null)."""

    def finite(o: Any) -> Any:
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if isinstance(o, dict):
            return {k: finite(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [finite(v) for v in o]
        return o

    runs = {}
    for e in exps:
        r = results.get(e.name)
        m = ms.get(e.name)
        runs[e.name] = {
            "experiment": asdict(e),
            "result": asdict(r) if r is not None else None,
            "t_eval": m.t_eval if m is not None else None,
            "summary": m.summary if m is not None else None,
        }
    return finite(
        {
            "quick": quick,
            "definitions": {
                "regulated_tolerance_m": REG_TOL,
                "regulated_hold_s": REG_HOLD,
                "steady_window_s": STEADY_WINDOW,
                "leader_moving_speed_m_s": V_MOVING,
                "faults": FAULT_TEXT,
            },
            "claims": [asdict(r) for r in claims],
            "differs": [r.id for r in claims if r.verdict == DIFFERS],
            "differs_by_form": {
                f: [r.id for r in claims if f in r.forms and r.forms[f].verdict == DIFFERS]
                for f in FORMS
                if claims and f in claims[0].forms
            },
            "baselines": [asdict(r) for r in base_rows],
            "runs": runs,
            "figures": figures,
        }
    )


def to_markdown(
    claims: Sequence[Row],
    base_rows: Sequence[BaselineRow],
    figures: Mapping[str, Mapping[str, str]],
    out: Path,
    quick: bool,
) -> str:
    lines = [
        "# The paper's Sec. 4 claims, measured on this system",
        "",
        "Written by `formation paper`"
        + (" --quick (durations shortened)" if quick else "")
        + "; every value is measured from the runs' MCAP logs under `runs/`. Definitions: "
        "docs/paper-comparison.md.",
        "",
        format_claims(claims, criteria=True),
        "",
    ]
    if base_rows:
        lines += [
            "## Baselines",
            "",
            f"Every follower runs the given law. {BASELINE_NOTE} Faults: {FAULT_TEXT}.",
            "",
            format_baselines(base_rows),
            "",
        ]
    if figures:
        lines += ["## Figures", ""]
        for tag, figs in figures.items():
            rel = ", ".join(f"[{k}]({Path(p).relative_to(out)})" for k, p in figs.items())
            lines.append(f"- {tag}: {rel}")
        lines.append("")
    return "\n".join(lines)

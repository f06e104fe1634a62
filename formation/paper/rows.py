"""A row of the claims' and the baselines' tables (:mod:`formation.paper.claims`), how its
values are written, and the regulation test every claim shares (|x - x_q| within a tolerance
for a hold time)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from formation.paper.measure import (
    Measured,
    abs_error,
    settling_time,
)
from formation.paper.plan import (
    AGREES,
    DIFFERS,
    NOT_MEASURED,
    REG_HOLD,
    REG_TOL,
)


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
    # what an "agrees" of this row proves (PROVES): the law's doing, or less
    proves: str = "law"


# What a row's agreement proves, shown in the table itself (issue 30 item 2): "law" rows
# measure what the law does; the others hold whatever the law does, or are backed by another
# part of the system, and the table says which.
PROVES = {
    "law": "the law",
    "tracking": "tracking only (the target is the scenario's)",
    "scenario": "nothing of the law (the scenario fixes it)",
    "safety": "the safety layer (agents/safety.py), not the law",
}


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

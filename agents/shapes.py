"""Feasible shapes (issue 28 item 3): every pair of the followers' slots keeps d_s + a margin.

A shape is the followers' slots {id: (d_q, l_q)} (Sec. 2, eqs 2-3). Its slot positions are
taken in the leader's formation frame (agents.geometry): on a straight,
:func:`agents.geometry.slot_body_position`; on an arc of curvature k, on the follower's
parallel curve at the chord l_q behind the leader (eq 20, :func:`slot_arc_position`). A shape
is *feasible* on a set of curvatures when every pair of slot positions is at least
``d_s + margin`` apart on each of them: followers that hold their slots then never come under
the safety distance d_s (agents.safety) of each other, so the safety layer need not stop them.

The leader itself (on the path, d = 0) is not a slot: its distance to a slot is the shape's
l_q, which the paper's own line formation (narrow passage: d_q = l_q = 1 m) keeps under d_s.

Also the column (:func:`column_slots`): every follower behind the leader on one line of offset
``centre``, one after the other in slot order, consecutive ones ``pitch`` apart along the path:
what the leader announces where the free width cannot hold them abreast (agents.passage).

Pure: no clock, I/O or logging.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from formation.agents.core import Slot
from formation.agents.geometry import slot_arc_position, slot_body_position

__all__ = [
    "COLUMN_GAP",
    "SHAPE_MARGIN",
    "ClosePair",
    "closest_pair",
    "column_slots",
    "feasible",
    "infeasible_pair",
    "slot_order",
]

SHAPE_MARGIN = 0.3  # [m] kept beyond d_s between two slots (a follower's tracking error)
COLUMN_GAP = 1.0  # [m] added to d_s + margin between consecutive followers of a column


@dataclass(frozen=True, slots=True)
class ClosePair:
    """The closest pair of slots of a shape, and where."""

    a: str  # follower id (the first in id order)
    b: str
    distance: float  # [m] between the two slot positions
    k: float  # [1/m] the curvature on which they are that close

    def describe(self) -> str:
        where = "on a straight" if self.k == 0.0 else f"on an arc of k = {self.k:g} 1/m"
        return f"slots {self.a} and {self.b} {self.distance:.3f} m apart {where}"


def _positions(slots: Mapping[str, Slot], k: float) -> dict[str, tuple[float, float]]:
    if k == 0.0:
        return {fid: slot_body_position(s) for fid, s in slots.items()}
    return {fid: slot_arc_position(s, k) for fid, s in slots.items()}


def closest_pair(
    slots: Mapping[str, Slot], curvatures: Iterable[float] = (0.0,)
) -> ClosePair | None:
    """The closest pair of slot positions over the curvatures [1/m] (None: fewer than two
    slots). Ties: the first found in id order, then in the order of ``curvatures``."""
    ids = sorted(slots)
    best: ClosePair | None = None
    for k in curvatures:
        pos = _positions(slots, float(k))
        for i, a in enumerate(ids):
            for b in ids[i + 1 :]:
                d = math.dist(pos[a], pos[b])
                if best is None or d < best.distance:
                    best = ClosePair(a, b, d, float(k))
    return best


def infeasible_pair(
    slots: Mapping[str, Slot],
    d_s: float,
    margin: float = SHAPE_MARGIN,
    curvatures: Iterable[float] = (0.0,),
) -> ClosePair | None:
    """The closest pair if it is under ``d_s + margin`` [m] on one of the curvatures, else
    None (the shape is feasible)."""
    pair = closest_pair(slots, curvatures)
    if pair is not None and pair.distance < d_s + margin - 1e-9:
        return pair
    return None


def feasible(
    slots: Mapping[str, Slot],
    d_s: float,
    margin: float = SHAPE_MARGIN,
    curvatures: Iterable[float] = (0.0,),
) -> bool:
    """Every pair of slots at least ``d_s + margin`` [m] apart on every curvature [1/m]."""
    return infeasible_pair(slots, d_s, margin, curvatures) is None


def slot_order(slots: Mapping[str, Slot], centre: float = 0.0) -> list[str]:
    """The followers front to back: by how far behind the leader their slot lies on a
    straight, then by how far their offset is from ``centre`` [m], then by id."""
    return sorted(
        slots,
        key=lambda f: (
            round(-slot_body_position(slots[f])[0], 9),
            round(abs(slots[f].d_q - centre), 9),
            f,
        ),
    )


def column_slots(
    slots: Mapping[str, Slot], centre: float, pitch: float, merged: bool = True
) -> dict[str, Slot]:
    """Every follower of ``slots`` on the line of offset ``centre`` [m] (d_q = centre, eq 14:
    > 0 right), in :func:`slot_order`: the first where the front-most slot was behind the
    leader on a straight (at least ``pitch`` [m] behind), each next one ``pitch`` further
    back along the path; l_q = the chord from the leader, hypot(behind, centre).

    ``merged=False``: the column's first stage, staggered: each follower already that far
    behind but still at its own offset d_q (so that no two merge onto the line level with
    each other)."""
    order = slot_order(slots, centre)
    if not order:
        return {}
    first = max(-slot_body_position(slots[order[0]])[0], pitch)
    out = {}
    for i, fid in enumerate(order):
        d = centre if merged else slots[fid].d_q
        out[fid] = Slot(d, math.hypot(first + i * pitch, d))
    return out

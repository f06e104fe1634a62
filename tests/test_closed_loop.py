"""Closed loop of the Sec. 4 triangle (Table 1) and variants on the kinematic integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.core import Gains, Limits, Pose, Slot
from agents.geometry import formation_slots, path_coords
from agents.kinematic import paper_triangle_starts, settle_time, simulate
from agents.trajectory import ArcSegment, LeaderPlan

SEGMENTS = [ArcSegment(40, -1 / 12), ArcSegment(30, 0), ArcSegment(40, 1 / 15), ArcSegment(30, 0)]
SLOTS = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}


def _paper_run(gains: Gains, delayed: bool = False):
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(st["leader"], SEGMENTS)
    fs = {"f1": st["f1"], "f2": st["f2"]}
    return simulate(plan, fs, SLOTS, gains, Limits(), 1.0, 200.0, delayed=delayed)


def _never_ahead(run, after):
    lp = run.poses[run.ids[0]]
    for i in range(len(run.t)):
        if run.t[i] < after:
            continue
        lead = Pose(*lp[i])
        k = run.twists[run.ids[0]][i]
        kk = 0.0 if k[0] < 1e-9 else k[1] / k[0]
        for f in run.ids[1:]:
            sigma, _ = path_coords(lead, kk, run.poses[f][i][0], run.poses[f][i][1])
            assert sigma <= 1e-6, (run.t[i], f, sigma)


@pytest.mark.parametrize("delayed", [False, True])
def test_paper_triangle_converges(delayed):
    g = Gains()
    run = _paper_run(g, delayed)
    t_band = settle_time(run.t, run.e_F < g.e_2)
    assert t_band < 150.0  # e(F) enters its band and stays there to the end
    assert run.e_F[-1] < g.e_2
    assert run.min_distance.min() > 1.0
    _never_ahead(run, after=0.0)
    for f in ("f1", "f2"):
        modes = [m for m in run.modes[f] if m != "ALIGN"]
        assert run.modes[f][0] == "ALIGN"
        assert modes[0] == "OTR" and "SDR" in modes  # OTR first, then hands over to SDR
        assert abs(run.d[f][-1] - SLOTS[f].d_q) < 0.5
        assert abs(run.l[f][-1] - SLOTS[f].l_q) < 0.5


def test_variable_gains_regulate_d1_faster():
    var = _paper_run(Gains())
    const = _paper_run(Gains(variable_gains=False))
    t_var = settle_time(var.t, np.abs(var.d["f1"] - 2.0) < 0.5)
    t_const = settle_time(const.t, np.abs(const.d["f1"] - 2.0) < 0.5)
    assert t_var < t_const


@pytest.mark.xfail(
    strict=True,
    reason="measured: with these extensions r1:r2 = 1:3 does not settle the spacing of f1 "
    "before 8:1 does on this path (see docs/control-extensions.md, open points)",
)
def test_ratio_1_3_regulates_spacing_faster_than_8_1():
    fast = _paper_run(Gains(r_1=1.0, r_2=3.0))
    slow = _paper_run(Gains(r_1=8.0, r_2=1.0))
    t_fast = settle_time(fast.t, np.abs(fast.l["f1"] - 4.0) < 0.5)
    t_slow = settle_time(slow.t, np.abs(slow.l["f1"] - 4.0) < 0.5)
    assert t_fast < t_slow


def _behind_start(slots, leader: Pose):
    starts = {}
    for i, (f, s) in enumerate(slots.items()):
        # Start each follower off its slot: 1.5 m further out and 2 m further behind.
        back = math.sqrt(max(s.l_q**2 - s.d_q**2, 0.0)) + 2.0
        lat = s.d_q + math.copysign(1.5, s.d_q if s.d_q else 1.0)
        c, sn = math.cos(leader.yaw), math.sin(leader.yaw)
        starts[f] = Pose(
            leader.x - back * c + lat * sn, leader.y - back * sn - lat * c, 0.3 * (-1) ** i
        )
    return starts


S_CURVE = [
    ArcSegment(20, 0.0),
    ArcSegment(30, 1 / 12),
    ArcSegment(15, 0.0),
    ArcSegment(30, -1 / 12),
    ArcSegment(25, 0.0),
]


@pytest.mark.parametrize(
    ("shape", "n", "segments"),
    [("triangle", 2, S_CURVE), ("wedge", 4, S_CURVE), ("wedge", 6, S_CURVE)],
)
def test_s_curve_and_wedges_converge(shape, n, segments):
    start = Pose(0.0, 0.0, 0.0)
    slots = dict(
        zip([f"f{i + 1}" for i in range(n)], formation_slots(shape, n, 2.0, 4.0), strict=True)
    )
    plan = LeaderPlan.from_schedule(start, segments)
    g = Gains()
    run = simulate(plan, _behind_start(slots, start), slots, g, Limits(), 1.0, 260.0)
    assert run.done
    assert run.min_distance.min() > 1.0
    assert settle_time(run.t, run.e_F < 2.0 * g.e_2 * n / 2) < run.t[-1]
    assert run.e_F[-1] < g.e_2 * n / 2

"""Closed loop of the Sec. 4 triangle (Table 1) and variants on the kinematic integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from formation.agents.core import Gains, Limits, Pose, Slot
from formation.agents.geometry import formation_slots, path_coords
from formation.agents.trajectory import ArcSegment, LeaderPlan

from tools.kinematic import paper_triangle_starts, settle_time, simulate

SEGMENTS = [ArcSegment(40, -1 / 12), ArcSegment(30, 0), ArcSegment(40, 1 / 15), ArcSegment(30, 0)]
SLOTS = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}


def _paper_run(gains: Gains, delayed: bool = False, shared_error: bool = True):
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(st["leader"], SEGMENTS)
    fs = {"f1": st["f1"], "f2": st["f2"]}
    return simulate(
        plan, fs, SLOTS, gains, Limits(), 1.0, 200.0, delayed=delayed, shared_error=shared_error
    )


def _first_arc(run):
    # Ticks before the leader leaves its first arc (s = 40 m): at a curvature switch the offset
    # of eq 14 jumps by the geometry of the new arc (~0.5 m on radius 12 at 3.5 m behind), so a
    # regulation time is read on the first arc, as Figs 4-7 do before their first switch.
    return run.leader_s < SEGMENTS[0].length


def _regulated(run, series, target, band=0.5):
    w = _first_arc(run)
    return settle_time(run.t[w], np.abs(series[w] - target) < band)


def _handover(run, f):
    m = run.modes[f]
    return next(run.t[i] for i in range(1, len(m)) if m[i] == "SDR" and m[i - 1] == "OTR")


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


@pytest.mark.parametrize(("delayed", "shared_error"), [(False, True), (True, True), (True, False)])
def test_paper_triangle_converges(delayed, shared_error):
    g = Gains()
    run = _paper_run(g, delayed, shared_error)
    # e(F) is inside its band from 30 s on except for one tick at two of the leader's
    # curvature switches (measured 0.58 m at 61 s and 0.64 m at 99 s): the offsets of eq 14
    # jump with the frame, the robots do not; it is in the band for good after 100 s.
    k_lead = run.twists["leader"][:, 1] / np.maximum(run.twists["leader"][:, 0], 1e-9)
    switch = np.r_[False, np.abs(np.diff(k_lead)) > 0.01]
    near_switch = switch | np.r_[False, switch[:-1]]
    assert run.e_F[(run.t > 30.0) & ~near_switch].max() < g.e_2
    t_band = settle_time(run.t, run.e_F < g.e_2)
    # e(F) enters its band and stays there: at the latest one period after the last curvature
    # switch (the bound is the plan's, not a past run's)
    assert t_band <= run.t[switch].max() + 1.0 + 1e-9
    assert run.e_F[-1] < g.e_2
    assert run.min_distance.min() > 1.0
    _never_ahead(run, after=0.0)
    for f in ("f1", "f2"):
        modes = [m for m in run.modes[f] if m != "ALIGN"]
        assert run.modes[f][0] == "ALIGN"
        assert modes[0] == "OTR" and "SDR" in modes  # OTR first, then hands over to SDR
        # once handed over, SDR holds the shape; Fig. 2 returns to OTR only for single ticks
        # (at curvature switches, where e(F) of the whole formation leaves its band)
        after = modes[modes.index("SDR") :]
        assert "OTR,OTR" not in ",".join(after)
        # ... and only at switches: every OTR tick after the hand-over is on or next to one
        # (derived from the leader's plan; the count is the switches', not a past output's)
        handed = _handover(run, f)
        # (from 30 s, as e(F)'s band above; measured: f2 has one more at 18 s, in the transient)
        otr = [i for i, m in enumerate(run.modes[f]) if m == "OTR" and run.t[i] > max(handed, 30.0)]
        assert all(near_switch[i] or near_switch[min(i + 1, len(near_switch) - 1)] for i in otr)
        assert abs(run.d[f][-1] - SLOTS[f].d_q) < 0.5
        assert abs(run.l[f][-1] - SLOTS[f].l_q) < 0.5


def test_variable_gains_regulate_d1_faster():
    """Figs 4-5: the variable gains regulate d_1 (and d_2) earlier than k_1 = 0.02, k_2 = 0.6.

    Measured (first arc, band 0.5 m): d_1 15 s vs 16 s, d_2 13 s vs 23 s (paper: d_1 48 s,
    16 s earlier than the constant gains).
    """
    var = _paper_run(Gains())
    const = _paper_run(Gains(variable_gains=False))
    assert _regulated(var, var.d["f1"], 2.0) < _regulated(const, const.d["f1"], 2.0)
    assert _regulated(var, var.d["f2"], -2.0) + 5.0 < _regulated(const, const.d["f2"], -2.0)
    assert max(_regulated(var, var.d[f], SLOTS[f].d_q) for f in SLOTS) < 30.0


def test_ratio_1_3_regulates_spacing_faster_than_8_1():
    """Figs 6-7: r_1 : r_2 = 1 : 3 regulates the spacing earlier than 8 : 1 (paper: ~30 s).

    Measured (first arc, band 0.5 m): l_1 19 s vs 29 s, l_2 19 s vs 21 s; to 0.2 m l_1 20 s vs
    37 s, l_2 20 s vs 29 s.
    """
    fast = _paper_run(Gains(r_1=1.0, r_2=3.0))
    slow = _paper_run(Gains(r_1=8.0, r_2=1.0))
    for f in SLOTS:
        assert _regulated(fast, fast.l[f], 4.0, 0.2) + 5.0 < _regulated(slow, slow.l[f], 4.0, 0.2)
    assert _regulated(fast, fast.l["f1"], 4.0) + 5.0 < _regulated(slow, slow.l["f1"], 4.0)


@pytest.mark.xfail(
    strict=True,
    reason="measured: OTR hands over to SDR at 10 s (f1) and 12 s (f2), not after 30-40 s as "
    "in Figs 6-7: f1's polar slip k_1 e/k of eq 18 nearly cancels the leader's rate and its "
    "spacing error grows past 2/3 of the offset error within 10 s; f2's k_2 = 2 moves it fast",
)
def test_handover_after_30_s_as_in_figs_6_7():
    run = _paper_run(Gains())
    assert _handover(run, "f1") >= 30.0 and _handover(run, "f2") >= 25.0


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


def _heading_off(run, f, i):
    # heading of follower f off the reference direction at its polar angle, tick i
    from formation.agents.core import wrap_angle
    from formation.agents.geometry import path_heading

    lead = Pose(*run.poses[run.ids[0]][i])
    v, w = run.twists[run.ids[0]][i]
    k = 0.0 if v < 1e-9 else w / v
    x, y, yaw = run.poses[f][i]
    sigma, _ = path_coords(lead, k, x, y)
    return wrap_angle(yaw - path_heading(lead, k, sigma))


def test_printed_form_on_paper_triangle_oscillates_in_otr_and_stops_in_sdr_on_straights():
    """laws = "printed" on the Sec. 4 triangle (a result, docs/control-extensions.md): eq 18's
    heading loop is undamped, so f2's offset swings from -10 m through its d_q = -2 m to > +3 m
    on the first arc; eq 21's speed row is rho_f (turn) tan(dtheta)/T, 0 for an aligned
    follower on a straight (P5), so the followers stand while the leader drives on and the
    formation falls apart (its figures: the printed-loop block of docs/control-extensions.md)."""
    run = _paper_run(Gains(laws="printed"))
    arc = _first_arc(run)
    assert run.d["f2"][arc].min() < -9.0 and run.d["f2"][arc].max() > 3.0  # overshoot
    straight = (run.leader_s > 45.0) & (run.leader_s < 68.0)
    standing = 0
    for i in np.flatnonzero(straight):
        for f in SLOTS:
            if run.modes[f][i] == "SDR" and abs(_heading_off(run, f, i)) < 0.01:
                assert abs(run.twists[f][i][0]) < 0.01  # stands
                assert run.twists["leader"][i][0] > 0.7  # while the leader drives on
                standing += 1
    assert standing >= 20
    assert run.e_F[-1] > 10.0 and settle_time(run.t, run.e_F < Gains().e_2) == math.inf
    # the same start, gains and path converge with the default form (test_paper_triangle_...)
    assert _paper_run(Gains()).e_F[-1] < Gains().e_2


def test_a_slower_follower_converges_on_the_arcs_because_the_group_slows():
    """f2 with v_wheel_max = 0.8 m/s outside the first (clockwise) turn: with the fixed cap of
    the leader's own limits it never catches up (measured: e(F) up to 1.93 m on the first arc
    after 30 s); with the leader slowing for its formation (group_speed) the group drives
    what f2 can hold on its radius and e(F) stays below 0.1 m there."""
    from formation.agents.trajectory import GroupParams

    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(st["leader"], SEGMENTS)
    fs = {"f1": st["f1"], "f2": st["f2"]}
    lims = {"leader": Limits(), "f1": Limits(), "f2": Limits(v_wheel_max=0.8)}
    runs = {
        grp: simulate(plan, fs, SLOTS, Gains(), lims, 1.0, 200.0, delayed=True, group=grp)
        for grp in (None, GroupParams())
    }
    fixed, slows = runs[None], runs[GroupParams()]
    arc_f = (fixed.t > 30.0) & (fixed.leader_s < SEGMENTS[0].length)
    arc_s = (slows.t > 30.0) & (slows.leader_s < SEGMENTS[0].length)
    assert fixed.e_F[arc_f].max() > 1.5
    assert slows.e_F[arc_s].max() < 0.1
    v_arc = slows.twists["leader"][arc_s, 0]
    # the group's speed on the arc: 0.8 x 0.8 m/s on f2's radius 14 (wheel base 0.4 m)
    k = abs(SEGMENTS[0].k)
    assert v_arc.max() == pytest.approx(0.8 * 0.8 / (1 + 2 * k + 0.2 * k), rel=1e-6)
    assert set(slows.slow[arc_s]) <= {"limits"}
    assert slows.e_F[-1] < Gains().e_2


@pytest.mark.parametrize("delayed", [False, True])
def test_eqs_9_13_carry_the_state_across_every_switch_in_closed_loop(delayed):
    """Sec. 3.2 in the loop: on every tick whose leader curvature differs from the one held
    before (arc to arc, both signs), the follower's offset for the law is the state carried by
    eqs 11-13; it agrees with the state recomputed from the poses in the new frame (follower,
    leader and the old desired position). Exact geometry: it holds to rounding."""
    st = paper_triangle_starts()
    segs = [ArcSegment(40, -1 / 12), ArcSegment(30, 1 / 15), ArcSegment(40, -1 / 10)]
    plan = LeaderPlan.from_schedule(st["leader"], segs)
    run = simulate(
        plan,
        {"f1": st["f1"], "f2": st["f2"]},
        SLOTS,
        Gains(),
        Limits(),
        1.0,
        160.0,
        delayed=delayed,
    )
    carried = ~np.isnan(run.carry_err)
    assert carried.sum() >= 80  # the leader's corrected curvature changes on most ticks
    assert np.nanmax(run.carry_err) < 1e-8
    # the two sign switches of the plan are among them (kappa = -1 in eqs 9-13)
    k = run.twists["leader"][:, 1] / np.maximum(run.twists["leader"][:, 0], 1e-9)
    flips = np.flatnonzero(np.sign(k[1:]) * np.sign(k[:-1]) < 0) + 1 + int(delayed)
    assert len(flips) >= 2 and carried[flips].all()
    assert run.e_F[-1] < Gains().e_2

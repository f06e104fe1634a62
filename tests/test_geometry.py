"""Formation coordinates, offsets, e(F), slots and the state update (eqs 1-3, 9-14)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from formation.agents.core import LeaderState, Pose, Slot, Twist, wrap_angle
from formation.agents.geometry import (
    centre_shift,
    formation_error,
    formation_frame,
    formation_slots,
    offset,
    path_coords,
    path_point,
    polar,
    predict_leader,
    update_desired_polar_printed,
    update_follower_polar,
    update_follower_polar_printed,
    update_leader_polar,
)
from hypothesis import assume, given, settings
from hypothesis import strategies as st

finite = st.floats(-50.0, 50.0)
angle = st.floats(-math.pi, math.pi)
curv = st.floats(0.02, 0.5).flatmap(lambda a: st.sampled_from([a, -a]))


def test_paper_offsets_eq14():
    # Sec. 4: leader (12, pi/2, 0) clockwise about O = (0, 0); f1 at rho 7, f2 at rho 22.
    leader = Pose(0.0, 12.0, 0.0)
    k = -1.0 / 12.0
    f1 = (7 * math.cos(0.6 * math.pi), 7 * math.sin(0.6 * math.pi))
    f2 = (22 * math.cos(0.55 * math.pi), 22 * math.sin(0.55 * math.pi))
    assert offset(leader, k, f1) == pytest.approx(5.0)
    assert offset(leader, k, f2) == pytest.approx(-10.0)
    frame = formation_frame(leader, k)
    assert frame.origin == pytest.approx((0.0, 0.0), abs=1e-12)
    assert frame.theta_p == pytest.approx(0.5 * math.pi)
    assert polar(frame, *f1) == pytest.approx((7.0, 0.6 * math.pi))


@given(finite, finite, angle, curv, finite, finite)
def test_offset_is_eq14_where_O_is_finite(x, y, yaw, k, px, py):
    leader = Pose(x, y, yaw)
    frame = formation_frame(leader, k)
    rho_f, theta_f = polar(frame, x + px, y + py)
    d = offset(leader, k, (x + px, y + py))
    assert d == pytest.approx((rho_f - frame.rho_p) * math.copysign(1.0, k), abs=1e-7)
    sigma, _ = path_coords(leader, k, x + px, y + py)
    assert wrap_angle(frame.theta_p + k * sigma - theta_f) == pytest.approx(0.0, abs=1e-7)


@given(finite, finite, angle, st.floats(-20, 20), st.floats(-20, 20))
def test_straight_line_is_the_limit(x, y, yaw, fx, fy):
    leader = Pose(x, y, yaw)
    at0 = path_coords(leader, 0.0, x + fx, y + fy)
    for k in (1e-7, -1e-7, 1e-10):
        near = path_coords(leader, k, x + fx, y + fy)
        assert near == pytest.approx(at0, abs=1e-4)
    # On a straight line d is the lateral distance, > 0 right.
    right = (x + math.sin(yaw), y - math.cos(yaw))
    assert offset(leader, 0.0, right) == pytest.approx(1.0)


@given(finite, finite, angle, st.floats(-0.3, 0.3), st.floats(-15, 15), st.floats(-2.5, 2.5))
def test_path_point_inverts_path_coords(x, y, yaw, k, sigma, d):
    leader = Pose(x, y, yaw)
    px, py = path_point(leader, k, sigma, d)
    s2, d2 = path_coords(leader, k, px, py)
    if abs(k * sigma) < math.pi - 1e-6:
        assert (s2, d2) == pytest.approx((sigma, d), abs=1e-7)


def test_formation_error_paper_triangle_at_rest_is_zero():
    leader = Pose(1.0, 2.0, 0.3)
    slots = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
    poses = {"L": leader}
    for f, s in slots.items():
        back = -math.sqrt(s.l_q**2 - s.d_q**2)
        c, sn = math.cos(leader.yaw), math.sin(leader.yaw)
        poses[f] = Pose(leader.x + back * c + s.d_q * sn, leader.y + back * sn - s.d_q * c, 0.3)
    fe = formation_error(poses, "L", Twist(1.0, 0.0), slots)
    assert fe.ids == ("L", "f1", "f2")
    assert fe.e_F == pytest.approx(0.0, abs=1e-9)
    # The paper's Q(D) and Q(L) (Sec. 2) with d+ = 2, l_d = l_d* = 4.
    np.testing.assert_allclose(fe.QD, [[0, 2, -2], [-2, 0, -4], [2, 4, 0]])
    np.testing.assert_allclose(fe.QL, [[0, 4, 4], [4, 0, 4], [4, 4, 0]])


def test_formation_error_recomputed_by_hand():
    leader = Pose(0.0, 0.0, 0.0)
    slots = {"a": Slot(1.0, 3.0)}
    poses = {"L": leader, "a": Pose(-2.0, -1.5, 0.0)}
    fe = formation_error(poses, "L", Twist(1.0, 0.0), slots)
    d, spacing = 1.5, math.hypot(2.0, 1.5)
    assert fe.followers["a"].d == pytest.approx(d)
    assert fe.followers["a"].e_l == pytest.approx(abs(spacing - 3.0))
    assert fe.e_F == pytest.approx(0.5 * math.hypot(abs(d - 1.0), abs(spacing - 3.0)))


def test_formation_error_continuous_through_straight():
    slots = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
    poses = {"L": Pose(0, 0, 0.2), "f1": Pose(-3, -2.5, 0.1), "f2": Pose(-4, 1.0, 0.4)}
    at0 = formation_error(poses, "L", Twist(1.0, 0.0), slots).e_F
    for w in (1e-6, -1e-6):
        assert formation_error(poses, "L", Twist(1.0, w), slots).e_F == pytest.approx(at0, abs=1e-4)


@pytest.mark.parametrize("shape", ["triangle", "wedge", "v", "line", "column", "diamond"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_formation_slots(shape, n):
    slots = formation_slots(shape, n, 2.0, 4.0)
    assert len(slots) == n
    assert all(s.l_q > 0 for s in slots)
    # Slots are distinct places (no two followers asked to share one).
    pos = {(round(s.d_q, 6), round(s.l_q, 6)) for s in slots}
    assert len(pos) == n


def test_paper_triangle_slots_and_unknown_shape():
    assert formation_slots("triangle", 2, 2.0, 4.0) == [Slot(2.0, 4.0), Slot(-2.0, 4.0)]
    with pytest.raises(ValueError, match="known"):
        formation_slots("blob", 2, 2.0, 4.0)


@given(finite, finite, angle, st.floats(0.1, 2.0), st.floats(-1.0, 1.0), st.floats(0.1, 3.0))
def test_predict_leader_is_exact_arc(x, y, yaw, v, omega, tau):
    s = LeaderState(Pose(x, y, yaw), v, omega, omega / v, 1.0)
    p = predict_leader(s, 1.0 + tau)
    # Fine Euler integration of the same arc.
    n = 4000
    xx, yy, th = x, y, yaw
    h = tau / n
    for _ in range(n):
        xx += v * math.cos(th + 0.5 * omega * h) * h
        yy += v * math.sin(th + 0.5 * omega * h) * h
        th += omega * h
    assert (p.pose.x, p.pose.y) == pytest.approx((xx, yy), abs=1e-6)
    assert wrap_angle(p.pose.yaw - th) == pytest.approx(0.0, abs=1e-9)
    assert p.t == 1.0 + tau


# --- Eqs 9-13: a curvature switch at the leader's position ---------------------------------


def _switch_case(x, y, yaw, k_old, ratio, flip, rel_angle, rel_rho):
    k_new = k_old * ratio * (-1.0 if flip else 1.0)
    leader = Pose(x, y, yaw)
    old = formation_frame(leader, k_old)
    new = formation_frame(leader, k_new)
    rho_f_old = old.rho_p * rel_rho
    theta_f_old = old.theta_p + rel_angle
    fx = old.origin[0] + rho_f_old * math.cos(theta_f_old)
    fy = old.origin[1] + rho_f_old * math.sin(theta_f_old)
    return k_new, old, new, rho_f_old, theta_f_old, (fx, fy)


switch = dict(
    x=finite,
    y=finite,
    yaw=angle,
    k_old=curv,
    ratio=st.floats(0.2, 5.0),  # shrinking (> 1) and growing (< 1) radius
    flip=st.booleans(),  # same sign or a sign switch
    rel_angle=st.floats(-1.2, 1.2),
    rel_rho=st.floats(0.5, 1.6),
)


@settings(max_examples=300)
@given(**switch)
def test_eqs_9_13_against_cartesian(x, y, yaw, k_old, ratio, flip, rel_angle, rel_rho):
    k_new, old, new, rho_f_old, theta_f_old, f = _switch_case(
        x, y, yaw, k_old, ratio, flip, rel_angle, rel_rho
    )
    # Eq 9: distance between the centres.
    assert centre_shift(k_old, k_new) == pytest.approx(
        math.dist(old.origin, new.origin), rel=1e-9, abs=1e-9
    )
    # Eq 11: the leader.
    rho_p, theta_p = update_leader_polar(old.theta_p, k_old, k_new)
    assert rho_p == pytest.approx(new.rho_p)
    assert wrap_angle(theta_p - new.theta_p) == pytest.approx(0.0, abs=1e-9)
    # Eq 13, extended: everywhere.
    rho_true, theta_true = polar(new, *f)
    rho_f, theta_f = update_follower_polar(rho_f_old, theta_f_old, old.theta_p, k_old, k_new)
    assert rho_f == pytest.approx(rho_true, rel=1e-9, abs=1e-9)
    # the follower at the new centre: its polar angle is undefined, eq 13 divides by 0
    assume(rho_true >= 1e-6)
    assert wrap_angle(theta_f - theta_true) == pytest.approx(0.0, abs=1e-7)
    # Eq 13 as printed: rho always; theta where its asin is defined (acute angle at O).
    rho_pr, theta_pr = update_follower_polar_printed(
        rho_f_old, theta_f_old, old.theta_p, k_old, k_new
    )
    assert rho_pr == pytest.approx(rho_true, rel=1e-9, abs=1e-9)
    if abs(wrap_angle(theta_true - new.theta_p)) < math.pi / 2 - 1e-3:
        assert wrap_angle(theta_pr - theta_true) == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=200)
@given(**switch, l_d=st.floats(0.5, 6.0))
def test_eq12_desired_position(x, y, yaw, k_old, ratio, flip, rel_angle, rel_rho, l_d):
    k_new, old, new, rho_d_old, theta_d_old, dpt = _switch_case(
        x, y, yaw, k_old, ratio, flip, rel_angle, rel_rho
    )
    rho_true, theta_true = polar(new, *dpt)
    rho_d, theta_d = update_desired_polar_printed(
        rho_d_old, theta_d_old, old.theta_p, k_old, k_new, l_d
    )
    assert rho_d == pytest.approx(rho_true, rel=1e-9, abs=1e-9)
    # theta_d is re-derived from l_d (eq 20): the point of radius rho_d at chord l_d from P,
    # behind the leader.
    leader = (x, y)
    px = new.origin[0] + rho_d * math.cos(theta_d)
    py = new.origin[1] + rho_d * math.sin(theta_d)
    if abs(rho_d - new.rho_p) < l_d < rho_d + new.rho_p:
        assert math.dist((px, py), leader) == pytest.approx(l_d, rel=1e-6, abs=1e-6)
        sigma, _ = path_coords(Pose(x, y, yaw), k_new, px, py)
        assert sigma <= 1e-9


# --- e(F) with Q(L) from the desired positions in the current frame (eqs 3, 14, 20) --------

WEDGE_5 = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0), "f3": Slot(4.0, 8.0), "f4": Slot(-4.0, 8.0)}


def _wedge_9_slots() -> dict[str, Slot]:
    from formation.world.scenario import load_scenario

    return dict(load_scenario("wedge-9").formation.followers)


def eq20_slot(leader: Pose, k: float, slot: Slot) -> tuple[float, float]:
    """Reference, from the paper's polar frame alone (eqs 1, 14, 20), not agents.geometry:
    O on the leader's left at 1/k; rho_d = rho_p + d_q sign(omega_p) (eq 14);
    theta_d = theta_p + mu arccos((rho_p^2 + rho_d^2 - l_q^2)/(2 rho_p rho_d)) (eq 20)."""
    ox = leader.x - math.sin(leader.yaw) / k
    oy = leader.y + math.cos(leader.yaw) / k
    rho_p = 1.0 / abs(k)
    rho_d = rho_p + slot.d_q * math.copysign(1.0, k)
    theta_p = math.atan2(leader.y - oy, leader.x - ox)
    mu = 1.0 if k <= 0.0 else -1.0
    c = (rho_p**2 + rho_d**2 - slot.l_q**2) / (2.0 * rho_p * rho_d)
    theta_d = theta_p + mu * math.acos(c)
    return ox + rho_d * math.cos(theta_d), oy + rho_d * math.sin(theta_d)


def recipe_e_F(poses, leader_id, k, slots, fixed=False):
    """Reference: the README's recipe step by step with numpy (eq 3), positions from eq20_slot
    (or, ``fixed``, the straight-segment slots); not agents.geometry's code."""
    ids = [leader_id, *sorted(slots)]
    lead = poses[leader_id]
    c, s = math.cos(lead.yaw), math.sin(lead.yaw)
    xy = np.array([(poses[r].x, poses[r].y) for r in ids])
    rel = xy - xy[0]
    bx, by = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
    sq = np.sqrt((k * bx) ** 2 + (1 - k * by) ** 2)
    d = (k * (bx**2 + by**2) - 2 * by) / (sq + 1)
    dq = np.array([0.0] + [slots[r].d_q for r in ids[1:]])
    D, QD = d[None, :] - d[:, None], dq[None, :] - dq[:, None]
    L = np.linalg.norm(xy[:, None] - xy[None, :], axis=2)
    if fixed or k == 0.0:
        want = [(0.0, 0.0)] + [
            (-math.sqrt(slots[r].l_q ** 2 - slots[r].d_q ** 2), -slots[r].d_q) for r in ids[1:]
        ]
        want = np.array([(lead.x + a * c - b * s, lead.y + a * s + b * c) for a, b in want])
    else:
        want = np.array([(lead.x, lead.y)] + [eq20_slot(lead, k, slots[r]) for r in ids[1:]])
    QL = np.linalg.norm(want[:, None] - want[None, :], axis=2)
    QL[0, 1:] = QL[1:, 0] = [slots[r].l_q for r in ids[1:]]
    low = np.tril_indices(len(ids), -1)
    return 0.5 * math.hypot(np.abs(D - QD)[low].sum(), np.abs(L - QL)[low].sum())


def _placed(leader: Pose, k: float, slots, jitter: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    poses = {"L": leader}
    for f, s in slots.items():
        if k == 0.0:  # on the straight: chord l_q behind, d_q to the right
            x, y = path_point(leader, 0.0, -math.sqrt(s.l_q**2 - s.d_q**2), s.d_q)
        else:
            x, y = eq20_slot(leader, k, s)
        dx, dy = rng.uniform(-jitter, jitter, 2)
        poses[f] = Pose(x + dx, y + dy, leader.yaw)
    return poses


@pytest.mark.parametrize("which", ["wedge-5", "wedge-9"])
@pytest.mark.parametrize("radius", [10.0, -10.0, 30.0, -30.0, math.inf])
def test_followers_in_their_slots_score_zero_on_circles_of_both_signs(which, radius):
    """The issue's wedge (d_q = +-2, +-4; l_q = 4, 8) and wedge-9, every follower within 1 mm of
    its eq 20 slot on circles of radius 10 m and 30 m of either sign: e(F) < 0.05 m (and ~0
    exactly placed), where the fixed Q(L) scores them 1.20 m (radius 10, wedge of 5)."""
    slots = WEDGE_5 if which == "wedge-5" else _wedge_9_slots()
    k = 0.0 if math.isinf(radius) else 1.0 / radius
    leader = Pose(3.0, -1.0, 0.7)
    exact = formation_error(_placed(leader, k, slots), "L", Twist(1.0, k), slots)
    assert exact.e_F < 1e-9
    near = _placed(leader, k, slots, jitter=1e-3, seed=7)
    fe = formation_error(near, "L", Twist(0.8, 0.8 * k), slots)
    assert fe.e_F < 0.05
    assert fe.e_F == pytest.approx(recipe_e_F(near, "L", k, slots), abs=1e-9)
    assert fe.e_F_fixed == pytest.approx(recipe_e_F(near, "L", k, slots, fixed=True), abs=1e-9)
    if which == "wedge-5" and abs(radius) == 10.0:
        assert fe.e_F_fixed == pytest.approx(1.20, abs=0.01)  # the figure


def test_rigid_triangle_on_the_r12_arc_scores_its_floor():
    """A triangle held rigid in the leader's frame (the baselines' straight slots) on the
    R = 12 m arc: 0.583 m under both yardsticks (the issue's figure): the offsets of eq 14 of a
    rigid shape are not the d_q on an arc, so that is the floor of a rigid formation there."""
    slots = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
    leader = Pose(0.0, 0.0, 0.0)
    poses = _placed(leader, 0.0, slots)
    for k in (1 / 12, -1 / 12):
        fe = formation_error(poses, "L", Twist(1.0, k), slots)
        assert fe.e_F == pytest.approx(0.583, abs=1e-3)
        assert fe.e_F == pytest.approx(recipe_e_F(poses, "L", k, slots), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(finite, finite, angle, curv, st.floats(-8.0, 8.0), st.floats(0.5, 12.0), st.integers(0, 99))
def test_formation_error_matches_the_recipe(x, y, yaw, k, d_q, l_q, seed):
    """e(F) and e_F_fixed equal the recipe's numpy reference for random formations and arcs
    (slots with 1 + k d_q > 0 and a chord that eq 20 can reach)."""
    slots = {
        "a": Slot(d_q, max(l_q, abs(d_q) + 0.1)),
        "b": Slot(-0.5 * d_q, max(l_q, 0.5 * abs(d_q) + 0.1) + 1.0),
    }
    for s in slots.values():
        assume(1.0 + k * s.d_q > 0.05)
        assume(abs(k) * math.sqrt((s.l_q**2 - s.d_q**2) / (1 + k * s.d_q)) < 1.9)
    rng = np.random.default_rng(seed)
    poses = {"L": Pose(x, y, yaw)}
    for f in slots:
        poses[f] = Pose(x + rng.uniform(-10, 10), y + rng.uniform(-10, 10), 0.0)
    fe = formation_error(poses, "L", Twist(1.0, k), slots)
    assert fe.e_F == pytest.approx(recipe_e_F(poses, "L", k, slots), abs=1e-7)
    assert fe.e_F_fixed == pytest.approx(recipe_e_F(poses, "L", k, slots, fixed=True), abs=1e-7)
    assert formation_error(poses, "L", Twist(0.0, 0.0), slots, k=k).e_F == pytest.approx(fe.e_F)


# --- closed loop (tools.kinematic): the yardstick on circles, and the frame at switches ----


@pytest.mark.parametrize(
    ("which", "radius"),
    [("wedge-5", 10.0), ("wedge-5", -10.0), ("wedge-9", 30.0), ("wedge-9", -30.0)],
)
def test_closed_loop_wedges_on_circles_score_below_5_cm(which, radius):
    """The paper's laws drive the wedges onto circles of either sign from their straight slots:
    once on the circle (60 m after entering it) e(F) < 0.05 m; the fixed Q(L) does not see it
    (> 1 m: 1.20 m for the wedge of 5 on radius 10)."""
    from formation.agents.core import Gains, Limits
    from formation.agents.trajectory import ArcSegment, LeaderPlan

    from tools.kinematic import simulate

    slots = WEDGE_5 if which == "wedge-5" else _wedge_9_slots()
    start = Pose(0.0, 0.0, 0.0)
    plan = LeaderPlan.from_schedule(start, [ArcSegment(20.0, 0.0), ArcSegment(400.0, 1 / radius)])
    starts = {}
    for f, s in slots.items():
        x, y = path_point(start, 0.0, -math.sqrt(s.l_q**2 - s.d_q**2), s.d_q)
        starts[f] = Pose(x, y, 0.0)
    run = simulate(plan, starts, slots, Gains(e_2=2.0), Limits(), 1.0, 300.0, delayed=True)
    on = run.leader_s > 80.0
    assert on.sum() > 100
    assert run.e_F[on].max() < 0.05
    assert run.e_F_fixed[on].min() > 1.0


def test_kinematic_triangle_converges_late_only_through_the_switch_ticks():
    """The networked vs kinematic times to converge (docs/paper-comparison.md's frames table):
    in the frame of the leader's input e(F) leaves its band only on switch ticks, so the strict
    time to converge is one period after the last of them; in the frame of the previous input
    (what odometry reports, the recorder's former frame) it never does and converges early."""
    from formation.agents.core import Gains, Limits
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from tools.kinematic import paper_triangle_starts, settle_time, simulate

    sc = load_scenario("paper-triangle")
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(
        st["leader"], [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    )
    slots = dict(sc.formation.followers)
    run = simulate(
        plan, {"f1": st["f1"], "f2": st["f2"]}, slots, Gains(), Limits(), 1.0, 200.0, delayed=True
    )
    strict = settle_time(run.t, run.e_F <= 0.5)
    measured = settle_time(run.t, run.e_F_measured <= 0.5)
    assert measured < 30.0
    late = run.t[(run.t > measured) & (run.e_F > 0.5)]
    k = run.twists["leader"][:, 1] / np.maximum(run.twists["leader"][:, 0], 1e-9)
    jumps = set(run.t[1:][np.abs(np.diff(k)) > 0.02])
    # the bounds come from the leader's plan, not from a past output: after the measured frame
    # converges, e(F) leaves its band only on switch ticks, one tick each, so the strict time
    # is one period after the last switch tick that leaves the band, and no later
    assert len(late) >= 1 and set(late) <= jumps
    assert strict == pytest.approx(max(late) + 1.0)
    assert max(late) <= max(jumps)


def test_rigid_floor_is_the_rigid_triangles_error():
    from formation.agents.geometry import rigid_floor

    slots = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
    assert rigid_floor(slots, 0.0) == (0.0, 0.0)
    e, e_fixed = rigid_floor(slots, -1 / 12)
    assert e == pytest.approx(0.5834, abs=1e-4) and e_fixed == pytest.approx(0.5830, abs=1e-4)

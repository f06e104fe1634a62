"""Leader reference: eqs 4-8, the speed cap and closed-loop path following."""

from __future__ import annotations

import math

import pytest
from formation.agents.core import Limits, Pose
from formation.agents.geometry import integrate_unicycle, path_coords
from formation.agents.trajectory import (
    ArcSegment,
    LeaderMemory,
    LeaderPlan,
    arc_cost,
    desired_speed,
    fit_arcs,
    leader_step,
    sample_count,
    smoothed_speed,
    speed_cap,
)


def test_eq4_desired_speed():
    assert desired_speed(0.0, 1.0) == pytest.approx(1.0)
    assert desired_speed(1.0 / 12, 1.0) == pytest.approx(2.0 / (1.0 + math.exp(1.0 / 12)))
    assert desired_speed(-0.5, 1.0) == desired_speed(0.5, 1.0) < desired_speed(0.1, 1.0)


def test_eq5_smoothing_endpoints_and_shape():
    assert smoothed_speed(0.2, 1.0, 0, 5) == pytest.approx(0.2)
    assert smoothed_speed(0.2, 1.0, 5, 5) == pytest.approx(1.0)
    a = 0.4
    assert smoothed_speed(0.2, 1.0, 2, 5) == pytest.approx(0.2 + 0.8 * a * a * (4 - 3 * a))


def test_speed_cap_keeps_outer_wheel_within_limit():
    lim = Limits()
    for k in (0.0, 1 / 12, -1 / 15, 0.3):
        v = speed_cap(k, 2.0, lim, 0.8)
        outer_v = v * (1 + abs(k) * 2.0)
        k_f = abs(k) / (1 + abs(k) * 2.0)
        assert outer_v * (1 + k_f * lim.wheel_base / 2) == pytest.approx(0.8 * lim.v_wheel_max)


def test_eq6_sample_count():
    assert sample_count(100.0, [1 / 12] * 3) == math.ceil(5 * 100 / (math.pi * 12))


def test_fit_arcs_recovers_arcs_and_respects_k_max():
    start = Pose(0.0, 0.0, 0.0)
    plan = LeaderPlan.from_schedule(start, [ArcSegment(20, 0.1), ArcSegment(20, -0.05)])
    wps = [(plan.pose_at(s).x, plan.pose_at(s).y) for s in [i * 1.0 for i in range(41)]]
    segs = fit_arcs(wps, k_max=0.2, start_heading=0.0)
    assert all(abs(s.k) <= 0.2 + 1e-12 for s in segs)
    fitted = LeaderPlan.from_schedule(start, segs)
    end = fitted.pose_at(fitted.length)
    assert math.dist((end.x, end.y), wps[-1]) < 1e-6  # last sample on the curve
    dev = max(abs(path_coords(fitted.pose_at(0), 0.0, 0, 0)[1]), 0.0)
    assert dev == 0.0
    # Deviation of the samples from the fitted curve is small (eq 8 minimised).
    worst = max(
        min(
            math.dist(p, (fitted.pose_at(s / 4).x, fitted.pose_at(s / 4).y))
            for s in range(int(fitted.length * 4) + 1)
        )
        for p in wps
    )
    assert worst < 0.3


def test_fit_arcs_bounded_curvature_on_sharp_path():
    segs = fit_arcs([(0, 0), (5, 0), (5, 5)], k_max=0.1, start_heading=0.0)
    assert all(abs(s.k) <= 0.1 + 1e-12 for s in segs)


def test_arc_cost_zero_on_arc():
    p = Pose(0.0, 0.0, 0.3)
    pts = [integrate_unicycle(p, 1.0, 0.2, s)[:2] for s in (1.0, 2.0, 3.0)]
    assert arc_cost(p, 0.2, pts) == pytest.approx(0.0, abs=1e-18)
    assert arc_cost(p, 0.1, pts) > 0.0


@pytest.mark.parametrize("perturb", [0.0, 0.5])
def test_leader_follows_plan_in_closed_loop(perturb):
    start = Pose(0.0, 12.0, 0.0)
    plan = LeaderPlan.from_schedule(
        start,
        [ArcSegment(40, -1 / 12), ArcSegment(30, 0), ArcSegment(40, 1 / 15), ArcSegment(30, 0)],
    )
    lim = Limits()
    pose = Pose(start.x, start.y - perturb, start.yaw + 0.2 * perturb)
    mem = LeaderMemory.initial()
    worst = 0.0
    for i in range(400):
        out = leader_step(plan, pose, mem, lim, 1.0, 2.0)
        mem = out.memory
        if out.done:
            break
        assert abs(out.twist.v) + abs(out.twist.omega) * lim.wheel_base / 2 <= 1.0 + 1e-12
        assert out.twist.v <= speed_cap(plan.curvature_at(out.s), 2.0, lim, 0.8) + 1e-9
        x, y, yaw = integrate_unicycle(pose, out.twist.v, out.twist.omega, 1.0)
        # A drifting world: a small unmodelled slip every period.
        pose = Pose(x + 0.01 * math.sin(i), y, yaw + 0.005)
        if i > 20:
            ref = plan.pose_at(out.s)
            worst = max(worst, math.dist((pose.x, pose.y), (ref.x, ref.y)))
    assert out.done
    assert worst < 1.0


def test_leader_stops_gradually_at_the_end():
    """X11: at the end of the plan the speed falls by at most ~a_stop T per period and never
    from cruise to 0 in one period (a one-period-late follower would overshoot its slot)."""
    start = Pose(0.0, 0.0, 0.0)
    plan = LeaderPlan.from_schedule(start, [ArcSegment(30.0, 0.0)])
    lim = Limits()
    pose, mem = start, LeaderMemory.initial()
    speeds = []
    for _ in range(200):
        out = leader_step(plan, pose, mem, lim, 1.0, 2.0)
        mem = out.memory
        if out.done:
            break
        speeds.append(out.twist.v)
        x, y, yaw = integrate_unicycle(pose, out.twist.v, out.twist.omega, 1.0)
        pose = Pose(x, y, yaw)
    assert out.done and plan.length - out.s <= 1e-3
    cruise = max(speeds)
    drops = [a - b for a, b in zip(speeds, speeds[1:], strict=False)]
    assert max(drops) <= 0.4 and speeds[-1] < 0.01 < cruise


# --- The leader slows for its formation (Sec. 2): agents.trajectory.group_speed --------------


def _members(**kw):
    from formation.agents.core import Slot
    from formation.agents.trajectory import MemberView

    base = {
        "f1": MemberView(Slot(2.0, 4.0), Limits(), 0.0, "ok", "SDR", 0.0, 0.6),
        "f2": MemberView(Slot(-2.0, 4.0), Limits(), 0.0, "ok", "SDR", 0.0, 0.7),
    }
    for f, m in kw.items():
        base[f] = m
    return base


@pytest.mark.parametrize("k", [-1 / 12, 0.0, 1 / 15, 0.3])
@pytest.mark.parametrize("v_slow", [0.6, 0.8, 1.0])
def test_group_speed_is_what_the_slowest_member_holds_on_its_own_radius(k, v_slow):
    """Heterogeneous limits: at the group's v_cap every member's outer wheel on the parallel
    curve of its own slot runs at <= margin x its own v_wheel_max, and one of them at it."""
    from dataclasses import replace

    from formation.agents.trajectory import GroupParams, group_speed

    ms = _members()
    ms["f2"] = replace(ms["f2"], limits=Limits(v_wheel_max=v_slow))
    p = GroupParams()
    g = group_speed(k, 1.0, Limits(), ms, 0.0, 0.0, p)
    use = []
    for m in ms.values():
        v_f = g.v_cap * abs(1.0 + k * m.slot.d_q)
        wheel = v_f + 0.5 * abs(k) * g.v_cap * m.limits.wheel_base
        assert wheel <= p.margin * m.limits.v_wheel_max + 1e-9
        use.append(wheel / (p.margin * m.limits.v_wheel_max))
    assert max(use) == pytest.approx(1.0) or g.v_cap == pytest.approx(1.0 / (1 + abs(k) * 0.2))
    assert g.reason == ("limits" if g.v_cap < 1.0 else "free")


def test_group_speed_slows_for_stale_stopped_lagging_and_growing_error():
    from dataclasses import replace

    from formation.agents.trajectory import GroupParams, group_speed

    p = GroupParams()
    k = -1 / 12
    free = group_speed(k, 0.95, Limits(), _members(), 0.1, 0.2, p)
    assert free.reason == "limits" and free.v_slow == pytest.approx(free.v_cap)
    m = _members()["f1"]
    stale = group_speed(k, 0.95, Limits(), _members(f1=replace(m, age=3.0)), None, None, p)
    assert stale.reason == "stale" and stale.v_slow == pytest.approx(0.5 * free.v_cap)
    for bad in (replace(m, age=9.0), replace(m, degraded="stop"), replace(m, mode="STOP")):
        st = group_speed(k, 0.95, Limits(), _members(f1=bad), None, None, p)
        assert (st.reason, st.v_slow, st.factor) == ("stopped", 0.0, 0.0)
    # f2 (outside the clockwise turn, d_q = -2) behind by 1 m at 0.95 of its own bound: lagging
    m2 = _members()["f2"]
    ratio = abs(1 + k * -2.0)
    own = 1.0 / (ratio + 0.5 * abs(k) * 0.4) * ratio
    lag = replace(m2, lag=1.0, v=0.95 * own)
    g = group_speed(k, 0.95, Limits(), _members(f2=lag), None, None, p)
    assert g.reason == "lagging" and g.v_slow < free.v_cap
    assert g.v_slow == pytest.approx(0.8 * lag.v / ratio)
    within = replace(lag, lag=0.3)  # inside its band: not lagging
    assert group_speed(k, 0.95, Limits(), _members(f2=within), None, None, p).reason == "limits"
    # f1 inside the turn at its limit could still catch up at the group's speed: no slowing
    inner = replace(m, lag=1.0, v=0.95)
    assert group_speed(k, 0.95, Limits(), _members(f1=inner), None, None, p).reason == "limits"
    # e(F) out of its band: slowed only while it grows, by e_2 / e(F), not below the floor
    g = group_speed(k, 0.95, Limits(), _members(), 1.0, 0.9, p)
    assert g.reason == "error" and g.v_slow == pytest.approx(0.5 * free.v_cap)
    assert group_speed(k, 0.95, Limits(), _members(), 1.0, 1.1, p).reason == "limits"
    assert group_speed(k, 0.95, Limits(), _members(), 9.0, 1.0, p).v_slow == pytest.approx(
        0.3 * free.v_cap
    )


def test_leader_step_with_group_reaches_the_slow_bound_through_eq5():
    """The soft bound is eq 4's target (a transition of m periods), the hard one binds at once."""
    from formation.agents.trajectory import GroupSpeed

    plan = LeaderPlan.from_schedule(Pose(0.0, 0.0, 0.0), [ArcSegment(200.0, 0.0)])
    mem = LeaderMemory.initial(0.8)
    pose = Pose(0.0, 0.0, 0.0)
    vs = []
    for _ in range(7):
        out = leader_step(
            plan,
            pose,
            mem,
            Limits(),
            1.0,
            2.0,
            group=lambda k, v: GroupSpeed(0.8, 0.4, "lagging", 0.4),
        )
        mem = out.memory
        vs.append(out.twist.v)
        pose = Pose(*integrate_unicycle(pose, out.twist.v, out.twist.omega, 1.0))
        assert out.group is not None and out.group.reason == "lagging"
    assert vs[0] > 0.7 and vs[-1] == pytest.approx(0.4)
    # eq 5's profile as printed overshoots by 5.3 % of the step (X7): here below the target
    assert min(vs) >= 0.4 - 0.054 * (0.8 - 0.4)


def test_the_waypoints_builtin_is_fitted_by_arcs_within_k_max():
    """Eqs 6-8 in use: the built-in ``waypoints`` gives the leader's path as waypoints; the
    plan the leader drives is its arc fit (|k| <= k_max, starting at the leader, ending on the
    last waypoint, every waypoint within 2 m: measured 1.97 m at the hairpin, mean 0.72 m)."""
    from formation.agents import trajectory
    from formation.agents.agent import plan_from_path
    from formation.world.scenario import load_scenario

    sc = load_scenario("waypoints")
    assert sc.path.waypoints and not sc.path.schedule
    start = sc.robot(sc.leader).start
    plan = plan_from_path(trajectory, sc.path, start)
    assert len(plan.segments) >= 10
    assert all(abs(s.k) <= sc.path.k_max + 1e-12 for s in plan.segments)
    assert max(abs(s.k) for s in plan.segments) > 0.1  # the hairpin is a real turn
    end = plan.pose_at(plan.length)
    assert math.dist((end.x, end.y), sc.path.waypoints[-1]) < 1e-6
    pts = [plan.pose_at(0.25 * i) for i in range(int(4 * plan.length) + 1)]
    dev = [min(math.dist(w, (p.x, p.y)) for p in pts) for w in sc.path.waypoints]
    assert max(dev) < 2.0

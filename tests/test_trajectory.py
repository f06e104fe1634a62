"""Leader reference: eqs 4-8, the speed cap and closed-loop path following."""

from __future__ import annotations

import math

import pytest

from agents.core import Limits, Pose
from agents.geometry import integrate_unicycle, path_coords
from agents.trajectory import (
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

"""Follower laws: saturation, gains, Fig. 2, eqs 18-21 and their extensions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from agents.core import Gains, LeaderState, Limits, Pose, Slot, Twist, wrap_angle
from agents.geometry import formation_frame, integrate_unicycle, path_coords, path_point, polar
from agents.laws import (
    FollowerMemory,
    arc_to_point,
    follower_step,
    framework_mode,
    otr_gains,
    otr_printed,
    otr_target,
    otr_target_path,
    pursue,
    saturate,
    sdr_command,
    sdr_printed,
    slot_sigma,
    spacing_recursion,
    theta_d_printed,
)

LIM = Limits()


@given(st.floats(-5, 5), st.floats(-20, 20))
def test_saturate_keeps_curvature_and_wheels(v, w):
    s = saturate(Twist(v, w), LIM)
    assert abs(s.v) + abs(s.omega) * LIM.wheel_base / 2 <= LIM.v_wheel_max + 1e-12
    assert s.v * w == pytest.approx(s.omega * v, abs=1e-9)  # same v/omega


def test_variable_gains_in_range():
    g = Gains()
    assert otr_gains(0.0, g) == pytest.approx((0.2, 0.6))
    k1, k2 = otr_gains(3.0, g)
    assert k1 == pytest.approx(0.2 * math.exp(-2.4)) and k2 == 2.0  # clipped to [0, 2]
    assert otr_gains(3.0, Gains(variable_gains=False)) == (0.02, 0.6)


def test_framework_fig2():
    g = Gains()
    assert framework_mode(0.1, 3.0, 0.0, g) == "SDR"  # inside the band: SDR holds
    assert framework_mode(5.0, 3.0, 1.0, g) == "OTR"  # 2*1 - 3*3 < 0
    assert framework_mode(5.0, 0.5, 3.0, g) == "SDR"  # 2*3 - 3*0.5 >= 0


def test_eq19_recursion():
    assert spacing_recursion(10.0, 4.0, 2.0, 1.0) == pytest.approx(8.0)
    fast, slow = 10.0, 10.0
    for _ in range(10):
        fast = spacing_recursion(fast, 4.0, 1.0, 3.0)
        slow = spacing_recursion(slow, 4.0, 8.0, 1.0)
    assert abs(fast - 4) < abs(slow - 4)


@given(
    st.floats(0.02, 0.4).flatmap(lambda a: st.sampled_from([a, -a])),
    st.floats(-3.0, 3.0),
    st.floats(0.5, 8.0),
)
def test_slot_sigma_is_eq20(k, d_q, l_d):
    leader = Pose(0.0, 0.0, 0.0)
    fr = formation_frame(leader, k)
    rho_d = fr.rho_p + d_q * math.copysign(1.0, k)
    sig = slot_sigma(k, d_q, l_d)
    # the printed arccos argument; undefined for a slot at the curvature centre (rho_d = 0)
    arg = (fr.rho_p**2 + rho_d**2 - l_d**2) / (2 * fr.rho_p * rho_d) if rho_d > 0 else math.inf
    if -1.0 < arg < 1.0:
        th = theta_d_printed(fr.theta_p, fr.rho_p, rho_d, l_d, k)
        assert wrap_angle(fr.theta_p + k * sig - th) == pytest.approx(0.0, abs=1e-7)
    else:
        assert math.isfinite(sig) and sig <= 0.0  # clipped, never NaN


def test_slot_sigma_straight_limit():
    assert slot_sigma(0.0, 2.0, 4.0) == pytest.approx(-math.sqrt(12.0))
    assert slot_sigma(1e-7, 2.0, 4.0) == pytest.approx(-math.sqrt(12.0), abs=1e-5)
    assert slot_sigma(0.0, 2.0, 1.0) == 0.0  # l < |d|: beside the leader


def _aligned_follower(k, sigma, d):
    leader = Pose(0.0, 0.0, 0.0)
    x, y = path_point(leader, k, sigma, d)
    return leader, Pose(x, y, wrap_angle(k * sigma))


@pytest.mark.parametrize("k", [1 / 12, -1 / 12, 1 / 15, -0.2])
@pytest.mark.parametrize("e", [-1.5, 0.0, 0.8])
def test_otr_extension_is_eq18_when_h_dot_vanishes(k, e):
    """Aligned, k_2 = 0: the arc to G is the printed (omega_f, v_f) with R_n = sign(w) rho_f."""
    g = Gains(variable_gains=False, k_1=0.02, k_2=0.0)
    v_p = 0.7
    leader, ego = _aligned_follower(k, -3.0, 2.0 + e)
    ls = LeaderState(leader, v_p, k * v_p, k, 0.0)
    gx, gy = otr_target(ego, ls, Slot(2.0, 4.0), g, 1.0)
    ext = arc_to_point(ego, gx, gy, 1.0)
    rho_f, _ = polar(formation_frame(leader, k), ego.x, ego.y)
    pr = otr_printed(2.0 + e, 2.0, k * v_p, math.copysign(rho_f, k), 0.02, 0.0)
    assert ext.omega == pytest.approx(pr.omega, rel=1e-9, abs=1e-12)
    assert ext.v == pytest.approx(pr.v, rel=1e-9)


def test_otr_printed_diverges_clockwise_sign():
    """With R_n = sign(w) rho_f the printed k_2 term tightens the arc of an inner follower on a
    clockwise turn (moves it further in): the extension moves it out (docs X3)."""
    k, v_p = -1 / 12, 0.7
    leader, ego = _aligned_follower(k, -3.0, 5.0)  # inside, e = +3
    rho_f, _ = polar(formation_frame(leader, k), ego.x, ego.y)
    pr = otr_printed(5.0, 2.0, k * v_p, -rho_f, 0.02, 0.6)
    assert abs(pr.v / pr.omega) < rho_f  # printed: path radius below rho_f (inwards)
    ls = LeaderState(leader, v_p, k * v_p, k, 0.0)
    gx, gy = otr_target(ego, ls, Slot(2.0, 4.0), Gains(variable_gains=False), 1.0)
    assert path_coords(leader, k, gx, gy)[1] < 5.0  # G is outward (towards d_q)


@pytest.mark.parametrize("k", [1 / 12, -1 / 12, -1 / 15, 0.2])
def test_sdr_extension_heading_row_is_eq21(k):
    v_p, d_q, l_d = 0.7, -2.0, 4.0
    leader, ego = _aligned_follower(k, -4.5, d_q)  # behind its target
    ls = LeaderState(leader, v_p, k * v_p, k, 0.0)
    fr = formation_frame(leader, k)
    rho_f, theta_f = polar(fr, ego.x, ego.y)
    rho_d = fr.rho_p + d_q * math.copysign(1.0, k)
    th_hat = theta_d_printed(fr.theta_p, fr.rho_p, rho_d, l_d, k) + k * v_p * 1.0
    pr = sdr_printed(th_hat, ego.yaw, theta_f, rho_f, k * v_p, 1.0)
    ext = sdr_command(ego, ls, l_d, Slot(d_q, l_d), 1.0)
    assert ext.omega == pytest.approx(wrap_angle(pr.omega), abs=1e-9)
    # The speed reaches the target polar angle on the follower's own circle: rho_f |dtheta|/T.
    assert ext.v == pytest.approx(rho_f * abs(wrap_angle(th_hat - theta_f)), rel=1e-9)
    # The printed second row, even with its turn wrapped, is quadratic in the small angle:
    # far below the speed that reaches theta^_d (docs X6).
    turn = wrap_angle(pr.omega * 1.0)
    assert abs(rho_f * turn * math.tan(th_hat - theta_f)) < 0.3 * ext.v


def test_sdr_straight_limit_continuous():
    slot = Slot(2.0, 4.0)
    ego = Pose(-3.0, -2.2, 0.05)
    cmds = [
        sdr_command(ego, LeaderState(Pose(0, 0, 0), 0.8, k * 0.8, k, 0.0), 4.0, slot, 1.0)
        for k in (0.0, 1e-7, -1e-7)
    ]
    for c in cmds[1:]:
        assert (c.v, c.omega) == pytest.approx((cmds[0].v, cmds[0].omega), abs=1e-5)


def test_follower_step_aligns_first_then_regulates():
    leader = LeaderState(Pose(0.0, 12.0, 0.0), 0.7, -0.7 / 12, -1 / 12, 0.0)
    ego = Pose(7 * math.cos(0.6 * math.pi), 7 * math.sin(0.6 * math.pi), 0.8 * math.pi)
    out = follower_step(ego, leader, Slot(2.0, 4.0), Gains(), LIM, FollowerMemory.initial(), 1.0)
    assert out.mode == "ALIGN" and out.twist.v == 0.0 and out.twist.omega < 0.0
    assert out.d == pytest.approx(5.0)
    aligned = Pose(ego.x, ego.y, wrap_angle(0.6 * math.pi - math.pi / 2))
    out2 = follower_step(aligned, leader, Slot(2.0, 4.0), Gains(), LIM, out.memory, 1.0, 10.0)
    assert out2.mode == "OTR" and out2.memory.aligned


def test_follower_step_is_pure():
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.7, 0.0, 0.0, 3.0)
    args = (Pose(-3, -2, 0.1), leader, Slot(2.0, 4.0), Gains(), LIM, FollowerMemory(True), 1.0)
    assert follower_step(*args) == follower_step(*args)


@given(st.floats(-30, 30), st.floats(-30, 30), st.floats(-math.pi, math.pi))
def test_otr_target_never_ahead_of_leader_eq17(x, y, yaw):
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.7, -0.7 / 12, -1 / 12, 0.0)
    ego, slot = Pose(x, y, yaw), Slot(2.0, 4.0)
    sigma_g, _ = otr_target_path(ego, leader, slot, Gains(), 1.0)
    assert sigma_g <= 0.0
    # The world point G reads back as the same arc length, but for G more than half a circle
    # behind the leader (|sigma| > pi R), which on the closed arc is also less than half a
    # circle ahead of it: path_coords wraps there (a follower at (0, -20) is such a case).
    gx, gy = otr_target(ego, leader, slot, Gains(), 1.0)
    if sigma_g > -math.pi / abs(leader.curvature) + 1e-6:
        back, _ = path_coords(leader.pose, leader.curvature, gx, gy)
        assert back <= 1e-9


def _straight_pursuit(look_ahead, y0=1.5, steps=12):
    # A follower 1.5 m off its lateral line behind a straight leader, aligned, driven by pursue.
    leader = Pose(0.0, 0.0, 0.0)
    ego = Pose(-6.0, 2.0 + y0, 0.0)  # d = -3.5 (left), its line d = -2
    headings = []
    for _ in range(steps):
        ls = LeaderState(leader, 0.7, 0.0, 0.0, 0.0)
        sigma_f, _ = path_coords(leader, 0.0, ego.x, ego.y)
        tw = pursue(ego, ls, sigma_f + 0.7, -2.0, look_ahead, 1.0)
        x, y, yaw = integrate_unicycle(ego, tw.v, tw.omega, 1.0)
        ego = Pose(x, y, yaw)
        leader = Pose(leader.x + 0.7, 0.0, 0.0)
        headings.append(ego.yaw)
    return ego, headings


def test_pursue_look_ahead_damps_the_one_period_arc():
    """X10: the arc through G (look-ahead 0) alternates its heading +-2 alpha; a look-ahead
    of 2 m brings both the lateral error and the heading to 0."""
    ego0, h0 = _straight_pursuit(0.0)
    flips = sum(a * b < 0 for a, b in zip(h0, h0[1:], strict=False))
    assert flips >= 6 and abs(h0[-1]) > 0.4  # undamped alternation
    ego2, h2 = _straight_pursuit(2.0)
    assert abs(ego2.y - 2.0) < 0.1 and abs(h2[-1]) < 0.02
    assert max(abs(h) for h in h2) < 1.2


@pytest.mark.parametrize("k", [1 / 12, -1 / 12, 0.0])
def test_sdr_extension_regulates_offset(k):
    """X6: off its slot's parallel curve, the extended SDR closes the offset; the printed eq 21
    (heading row to the tangent, speed to the polar ray) keeps it."""
    v_p, slot = 0.7, Slot(-2.0, 4.0)
    leader = Pose(0.0, 0.0, 0.0)
    x, y = path_point(leader, k, -4.0, -3.0)  # 1 m outside the slot's offset
    ego = Pose(x, y, wrap_angle(k * -4.0))
    errs = []
    for _ in range(10):
        ls = LeaderState(leader, v_p, k * v_p, k, 0.0)
        tw = saturate(sdr_command(ego, ls, 4.0, slot, 1.0), LIM)
        ex, ey, eyaw = integrate_unicycle(ego, tw.v, tw.omega, 1.0)
        ego = Pose(ex, ey, eyaw)
        lx, ly, lyaw = integrate_unicycle(leader, v_p, k * v_p, 1.0)
        leader = Pose(lx, ly, lyaw)
        errs.append(abs(path_coords(leader, k, ego.x, ego.y)[1] - slot.d_q))
    assert errs[-1] < 0.05 and max(errs) <= 1.0 + 1e-9


def test_pursue_waits_when_ahead_of_target():
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.7, 0.0, 0.0, 0.0)
    tw = pursue(Pose(-2.0, -2.0, 0.0), leader, -3.0, 2.0, 2.0, 1.0)
    assert tw.v == 0.0 and tw.omega == pytest.approx(0.0, abs=1e-12)

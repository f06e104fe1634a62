"""Follower laws: saturation, gains, Fig. 2, eqs 18-21 and their extensions."""

from __future__ import annotations

import math

import pytest
from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot, Twist, wrap_angle
from formation.agents.geometry import (
    formation_frame,
    integrate_unicycle,
    path_coords,
    path_point,
    polar,
)
from formation.agents.laws import (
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
from hypothesis import assume, given
from hypothesis import strategies as st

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
    """Same inputs, same output, also after a call on other inputs in between (no hidden state
    kept across calls), and the inputs are left as they were (frozen memory, no mutation)."""
    import copy

    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.7, 0.0, 0.0, 3.0)
    args = (Pose(-3, -2, 0.1), leader, Slot(2.0, 4.0), Gains(), LIM, FollowerMemory(True), 1.0)
    before = copy.deepcopy(args)
    first = follower_step(*args)
    other = follower_step(Pose(5, 4, -2.0), *args[1:])
    assert other.twist != first.twist  # the comparison below can tell two outputs apart
    assert follower_step(*args) == first
    assert args == before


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


# --- The printed form (Gains.laws = "printed"): eqs 18 and 21 and their changes P1-P6 ---------

_K_CURVED = st.one_of(st.floats(-0.3, -1 / 20), st.floats(1 / 20, 0.3))  # rho_p <= R_max = 20


def _state(k, v_p, sigma, d, psi):
    """Leader at the origin heading east on curvature k; follower at (sigma, d), heading
    psi off the reference direction at its polar angle."""
    leader = Pose(0.0, 0.0, 0.0)
    x, y = path_point(leader, k, sigma, d)
    return LeaderState(leader, v_p, k * v_p, k, 0.0), Pose(x, y, wrap_angle(k * sigma + psi))


@given(
    _K_CURVED,
    st.floats(0.05, 1.0),
    st.floats(-8.0, 0.0),
    st.floats(-5.0, 5.0),
    st.floats(-1.0, 1.0),
    st.floats(-3.0, 3.0),
    st.floats(0.0, 1.0),
    st.floats(0.0, 2.0),
)
def test_printed_otr_is_eq18(k, v_p, sigma, d, psi, d_q, k_1, k_2):
    """P1, P2: omega_f is eq 18; v_f is sign(omega_p) times eq 18 with R_n = rho_f, d of eq 14,
    both from the polar frame of eq 1 (so the printed value itself where omega_p > 0). The
    leader moves (v_p > 0): at rest sign(omega_p) is taken from k, where eq 18 has sign(0) = 0."""
    from formation.agents.laws import otr_eq18

    assume(abs(1.0 + k * d) >= 0.05)  # the follower at O: no polar radius
    leader, ego = _state(k, v_p, sigma, d, psi)
    fr = formation_frame(leader.pose, k)
    rho_f, _ = polar(fr, ego.x, ego.y)
    d_14 = (rho_f - fr.rho_p) * math.copysign(1.0, k)  # eq 14
    g = Gains(variable_gains=False, k_1=k_1, k_2=k_2, laws="printed")
    ours, _, _ = otr_eq18(ego, leader, Slot(d_q, 4.0), g)
    pr = otr_printed(d_14, d_q, leader.omega, rho_f, k_1, k_2)
    assert ours.omega == pytest.approx(pr.omega, rel=1e-9, abs=1e-9)
    assert ours.v == pytest.approx(math.copysign(1.0, k) * pr.v, rel=1e-7, abs=1e-7)
    if k > 0.0:
        assert ours.v == pytest.approx(pr.v, rel=1e-7, abs=1e-7)


@given(st.floats(-8.0, 0.0), st.floats(-5.0, 5.0), st.floats(-1.0, 1.0), st.floats(-3, 3))
def test_printed_otr_clockwise_is_the_mirror_of_counter_clockwise(sigma, d, psi, d_q):
    """P1: on a clockwise turn the printed v_f = R_n omega_f is negative (backwards); with the
    factor sign(omega_p) the command is the mirror image of the counter-clockwise one."""
    from formation.agents.laws import otr_eq18

    g = Gains(variable_gains=False, laws="printed")
    k = 1 / 12
    assume(abs(1.0 + k * d) >= 0.05)
    ccw, ego = _state(k, 0.7, sigma, d, psi)
    cw, ego_m = _state(-k, 0.7, sigma, -d, -psi)  # mirrored about the leader's heading line
    a, _, _ = otr_eq18(ego, ccw, Slot(d_q, 4.0), g)
    b, _, _ = otr_eq18(ego_m, cw, Slot(-d_q, 4.0), g)
    assert b.v == pytest.approx(a.v, rel=1e-9, abs=1e-9)
    assert b.omega == pytest.approx(-a.omega, rel=1e-9, abs=1e-9)
    # an aligned follower at its offset: the printed row drives it backwards on the cw turn
    fr = formation_frame(cw.pose, -k)
    rho_f, _ = polar(fr, ego_m.x, ego_m.y)
    assert otr_printed(d_q, d_q, cw.omega, rho_f, 0.02, 0.6).v < 0.0


@pytest.mark.parametrize("e", [-1.0, 0.0, 2.0])
def test_printed_otr_straight_limit_continuous(e):
    """P2: through k = 0 the command is continuous (the printed polar slip k_1 e R_n is not)."""
    from formation.agents.laws import otr_eq18

    g = Gains(variable_gains=False, k_1=0.1, laws="printed")
    cmds = []
    for k in (0.0, 1e-7, -1e-7):
        leader, ego = _state(k, 0.7, -3.0, 2.0 + e, 0.1)
        cmds.append(otr_eq18(ego, leader, Slot(2.0, 4.0), g)[0])
    for c in cmds[1:]:
        assert (c.v, c.omega) == pytest.approx((cmds[0].v, cmds[0].omega), abs=1e-5)
    assert cmds[0].omega == pytest.approx(0.1 * e)  # the printed row 1 on a straight


@given(
    st.one_of(st.floats(-0.3, -0.01), st.floats(0.01, 0.3)),
    st.floats(0.05, 1.0),
    st.floats(-10.0, 2.0),
    st.floats(-3.0, 3.0),
    st.floats(-1.5, 1.5),
    st.floats(-3.0, 3.0),
    st.floats(2.0, 8.0),
)
def test_printed_sdr_is_eq21(k, v_p, sigma, d, psi, d_q, l_d):
    """P4-P6: where eq 20's arccos is defined, the printed turn lies in [-pi, pi) and
    |theta^_d - theta_f| < pi/2, the command is eq 21 evaluated in the polar frame of eq 1."""
    from formation.agents.laws import sdr_eq21

    T = 1.0
    leader, ego = _state(k, v_p, sigma, d, psi)
    fr = formation_frame(leader.pose, k)
    rho_f, theta_f = polar(fr, ego.x, ego.y)
    rho_d = abs(1.0 + k * d_q) / abs(k)
    arg = (fr.rho_p**2 + rho_d**2 - l_d**2) / (2.0 * fr.rho_p * rho_d)
    assume(abs(arg) < 1.0 and abs(1.0 + k * d_q) >= 0.05 and abs(1.0 + k * d) >= 0.05)
    assume(l_d * abs(k) <= 1.0)  # more than the half circle behind (X4 clips there)
    th_hat = theta_d_printed(fr.theta_p, fr.rho_p, rho_d, l_d, leader.omega) + leader.omega * T
    pr = sdr_printed(th_hat, ego.yaw, theta_f, rho_f, leader.omega, T)
    ours = sdr_eq21(ego, leader, l_d, Slot(d_q, l_d), T)
    turn_pr = pr.omega * T
    assert ours.omega * T == pytest.approx(wrap_angle(turn_pr), abs=1e-7)
    dth = wrap_angle(th_hat - theta_f)
    if -math.pi <= turn_pr < math.pi and abs(dth) < 0.5 * math.pi - 0.01:
        assert ours.omega == pytest.approx(pr.omega, abs=1e-7)
        assert ours.v == pytest.approx(pr.v, rel=1e-6, abs=1e-6)


def test_printed_sdr_straight_limit_is_the_side_of_omega_p_le_0():
    """P5: on a straight the speed row is the k -> 0- limit -turn dsigma / T (eta, mu of the
    paper put omega_p = 0 on that side); an aligned follower gets v = 0 (the printed SDR stops
    it on a straight: the measured failure of the printed form)."""
    from formation.agents.laws import sdr_eq21

    slot = Slot(2.0, 4.0)
    at = {}
    for k in (0.0, -1e-7, 1e-7):
        leader, ego = _state(k, 0.8, -5.0, 2.2, 0.05)
        at[k] = sdr_eq21(ego, leader, 4.0, slot, 1.0)
    assert (at[0.0].v, at[0.0].omega) == pytest.approx((at[-1e-7].v, at[-1e-7].omega), abs=1e-5)
    assert at[1e-7].v == pytest.approx(-at[0.0].v, abs=1e-5)  # the printed law's jump at k = 0
    leader, ego = _state(0.0, 0.8, -5.0, 2.0, 0.0)
    assert sdr_eq21(ego, leader, 4.0, slot, 1.0).v == pytest.approx(0.0, abs=1e-12)


@given(
    st.floats(-0.2, 0.2),
    st.floats(-6.0, 1.0),
    st.floats(-4.0, 4.0),
    st.floats(-1.0, 1.0),
    st.floats(0.0, 3.0),
    st.floats(-0.5, 0.5),
)
def test_eq17_shortening_keeps_the_arc_and_g_behind(k, sigma, d, psi, v, w):
    """P3: the period's arc ends at or behind the leader's polar ray; the curvature is kept;
    a command that already satisfies eq 17 is unchanged."""
    from formation.agents.laws import eq17_shorten

    leader, ego = _state(k, 0.7, sigma, d, psi)
    tw = Twist(v, w)
    out = eq17_shorten(ego, leader, tw, 1.0)
    x, y, _ = integrate_unicycle(ego, out.v, out.omega, 1.0)
    end = path_coords(leader.pose, k, x, y)[0]
    x0, y0, _ = integrate_unicycle(ego, v, w, 1.0)
    if path_coords(leader.pose, k, x0, y0)[0] <= 0.0:
        assert out == tw
    else:
        assert end <= 1e-6 or (out.v, out.omega) == (0.0, 0.0)
        assert out.v * w == pytest.approx(out.omega * v, abs=1e-9)
        assert 0.0 <= out.v <= v + 1e-12

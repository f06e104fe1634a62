"""Tests of the baseline follower laws (agents.baselines): Desai's l-psi controller and the
distance-based gradient law.

Closed loops run on a small exact unicycle integrator (piecewise-constant commands over the
control period T, as the world applies them): the paper's triangle (d_q = +2 / -2 m,
l_q = 4 m) behind a leader at 0.5 m/s on a straight line and on an arc of radius 12 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from formation.agents.baselines import (
    DesaiGains,
    GradientGains,
    desai_step,
    desai_twist,
    gradient_step,
    gradient_velocity,
    l_psi_of,
    l_psi_to_slot,
    saturate,
    slot_point,
    slot_positions,
    slot_to_l_psi,
    unicycle_from_velocity,
)
from formation.agents.core import LeaderState, Limits, Pose, Slot, Twist, wrap_angle
from hypothesis import assume, given, settings
from hypothesis import strategies as st

T = 0.1  # [s] control period
V_L = 0.5  # [m/s] leader speed
R_ARC = 12.0  # [m] leader's arc radius
SLOTS = {"f1": Slot(d_q=2.0, l_q=4.0), "f2": Slot(d_q=-2.0, l_q=4.0)}
LIMITS = Limits()
LEADER_ID = "leader"


# --- a small unicycle world ---------------------------------------------------------------


def integrate(p: Pose, c: Twist, dt: float) -> Pose:
    """Exact unicycle motion under a constant command over dt: the chord of the arc,
    2 R sin(omega dt / 2) along yaw + omega dt / 2, written without dividing by omega."""
    half = 0.5 * c.omega * dt
    chord = c.v * dt * (math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0)
    mid = p.yaw + half
    return Pose(
        p.x + chord * math.cos(mid), p.y + chord * math.sin(mid), wrap_angle(p.yaw + 2 * half)
    )


@dataclass
class Run:
    t: list[float]
    slot_err: dict[str, list[float]]  # [m] axle to the rigid slot position
    dist_err: list[float]  # [m] worst |distance - desired| over leader-f1, leader-f2, f1-f2
    sep: list[float]  # [m] follower-follower distance
    lead_gap: list[float]  # [m] closest follower to the leader
    paper_d: dict[str, list[float]]  # [m] offset from the leader's arc (paper's d, arc only)
    paper_l: dict[str, list[float]]  # [m] distance to the leader (paper's l)
    peak_wheel: float  # [m/s] fastest wheel speed commanded

    def settle_time(self, rid: str, tol: float) -> float | None:
        """First time after which the slot error stays below tol, or None."""
        settled = None
        for t, e in zip(self.t, self.slot_err[rid], strict=True):
            if e >= tol:
                settled = None
            elif settled is None:
                settled = t
        return settled

    def tail_max(self, series: list[float], window: float) -> float:
        t_end = self.t[-1]
        return max(e for t, e in zip(self.t, series, strict=True) if t >= t_end - window)


def simulate(
    law: str,
    starts: dict[str, Pose],
    leader0: Pose,
    omega_l: float,
    duration: float,
    desai_gains: DesaiGains = DesaiGains(),  # noqa: B008 (frozen)
    gradient_gains: GradientGains = GradientGains(),  # noqa: B008 (frozen)
    dt: float = T,
    held: bool = True,
) -> Run:
    """``held=False``: the gradient law with its gains as given, without the discrete-time
    bound of gradient_step (what the law did before it)."""
    leader = leader0
    fol = dict(starts)
    # the leader's arc centre, for the paper's offset d measured from its curved path
    centre = None
    if omega_l != 0.0:
        r = V_L / omega_l
        centre = (leader.x - r * math.sin(leader.yaw), leader.y + r * math.cos(leader.yaw))
    run = Run([], {i: [] for i in fol}, [], [], [], {i: [] for i in fol}, {i: [] for i in fol}, 0)
    desired = slot_positions(Pose(0.0, 0.0, 0.0), SLOTS)
    want = {
        ("L", "f1"): math.hypot(*desired["f1"]),
        ("L", "f2"): math.hypot(*desired["f2"]),
        ("f1", "f2"): math.dist(desired["f1"], desired["f2"]),
    }
    for k in range(int(round(duration / dt)) + 1):
        t = k * dt
        state = LeaderState(leader, V_L, omega_l, omega_l / V_L, t)
        slots_now = slot_positions(leader, SLOTS)
        run.t.append(t)
        pos = {"L": (leader.x, leader.y), **{i: (p.x, p.y) for i, p in fol.items()}}
        for i, p in fol.items():
            run.slot_err[i].append(math.dist((p.x, p.y), slots_now[i]))
            run.paper_l[i].append(math.dist((p.x, p.y), pos["L"]))
            if centre is not None:
                # d > 0 right of the path: outside a left (counter-clockwise) turn
                sign = 1.0 if omega_l > 0 else -1.0
                run.paper_d[i].append(sign * (math.dist((p.x, p.y), centre) - abs(V_L / omega_l)))
        run.dist_err.append(max(abs(math.dist(pos[a], pos[b]) - w) for (a, b), w in want.items()))
        run.sep.append(math.dist(pos["f1"], pos["f2"]))
        run.lead_gap.append(min(math.dist(pos[i], pos["L"]) for i in fol))
        cmds = {}
        for i, p in fol.items():
            if law == "desai":
                cmds[i] = desai_step(p, state, SLOTS[i], desai_gains, LIMITS, dt)
            else:
                peers = {**fol, LEADER_ID: leader}
                if held:
                    cmds[i] = gradient_step(
                        p, i, state, peers, SLOTS, LEADER_ID, gradient_gains, LIMITS, dt
                    )
                else:
                    u = gradient_velocity(p, i, state, peers, SLOTS, LEADER_ID, gradient_gains)
                    cmds[i] = saturate(unicycle_from_velocity(u, p.yaw, gradient_gains), LIMITS)
            run.peak_wheel = max(
                run.peak_wheel, abs(cmds[i].v) + 0.5 * abs(cmds[i].omega) * LIMITS.wheel_base
            )
        fol = {i: integrate(p, cmds[i], dt) for i, p in fol.items()}
        leader = integrate(leader, Twist(V_L, omega_l), dt)
    return run


def starts_off_slots(leader: Pose, offsets: dict[str, tuple[float, float, float]]):
    """Followers displaced (dx, dy) [m] in the leader's frame from their slots, heading off."""
    c, s = math.cos(leader.yaw), math.sin(leader.yaw)
    slots = slot_positions(leader, SLOTS)
    out = {}
    for i, (dx, dy, dyaw) in offsets.items():
        out[i] = Pose(
            slots[i][0] + c * dx - s * dy,
            slots[i][1] + s * dx + c * dy,
            wrap_angle(leader.yaw + dyaw),
        )
    return out


# start states: 3-5 m from the slots, headings off by up to 1 rad (leader frame offsets)
CASES = {
    "behind-out": {"f1": (-3.0, -2.0, 1.0), "f2": (-2.5, 2.5, -0.8)},
    "ahead-out": {"f1": (2.5, -2.0, -1.0), "f2": (-4.0, 1.0, 1.0)},
    "far-out": {"f1": (-2.0, -4.0, 0.5), "f2": (-3.0, 3.0, -1.0)},
    "crossed-headings": {"f1": (-4.5, 0.5, -1.0), "f2": (-3.5, -1.0, 1.0)},
}
LEADERS = {"east": Pose(0.0, 0.0, 0.3), "west": Pose(5.0, -3.0, -math.pi + 0.02)}


def check_start(starts: dict[str, Pose], leader: Pose) -> None:
    slots = slot_positions(leader, SLOTS)
    for i, p in starts.items():
        assert 3.0 - 1e-9 <= math.dist((p.x, p.y), slots[i]) <= 5.0 + 1e-9
        assert abs(wrap_angle(p.yaw - leader.yaw)) <= 1.0 + 1e-9
        assert math.dist((p.x, p.y), (leader.x, leader.y)) > 1.5
    assert math.dist((starts["f1"].x, starts["f1"].y), (starts["f2"].x, starts["f2"].y)) > 1.5


# --- closed loop --------------------------------------------------------------------------


@pytest.mark.parametrize("leader_name", sorted(LEADERS))
@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("law", ["desai", "gradient"])
def test_straight_line_converges(law: str, case: str, leader_name: str) -> None:
    leader = LEADERS[leader_name]
    starts = starts_off_slots(leader, CASES[case])
    check_start(starts, leader)
    run = simulate(law, starts, leader, 0.0, 60.0)
    for i in SLOTS:
        assert run.slot_err[i][0] >= 3.0 - 1e-9
        assert run.slot_err[i][-1] < 0.3, (i, run.slot_err[i][-1])
        assert run.settle_time(i, 0.3) is not None
    assert run.peak_wheel <= LIMITS.v_wheel_max + 1e-12
    assert min(run.sep) > 1.0


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("law", ["desai", "gradient"])
def test_arc_steady_error(law: str, case: str) -> None:
    """On the arc both laws hold a rigid triangle; the gradient law lags (translation-only
    feed-forward of the leader: the rotation omega_L x r is supplied by a distance error)."""
    leader = LEADERS["east"]
    starts = starts_off_slots(leader, CASES[case])
    run = simulate(law, starts, leader, V_L / R_ARC, 90.0)
    steady = max(run.tail_max(run.slot_err[i], 20.0) for i in SLOTS)
    if law == "desai":
        assert steady < 0.15  # the axle trails the offset point d behind on the curve
    else:
        assert 0.05 < steady < 0.3
    assert run.peak_wheel <= LIMITS.v_wheel_max + 1e-12
    assert min(run.sep) > 1.0


def test_desai_arc_error_is_the_offset_point_geometry() -> None:
    """Desai's law steers the offset point exactly onto its target: what remains on the arc
    is the axle being d behind it along the follower's own heading."""
    leader = LEADERS["east"]
    starts = starts_off_slots(leader, CASES["behind-out"])
    gains = DesaiGains()
    run = simulate("desai", starts, leader, V_L / R_ARC, 90.0, desai_gains=gains)
    steady = max(run.tail_max(run.slot_err[i], 20.0) for i in SLOTS)
    shorter = simulate(
        "desai", starts, leader, V_L / R_ARC, 90.0, desai_gains=DesaiGains(d=gains.d / 3)
    )
    steady_short = max(shorter.tail_max(shorter.slot_err[i], 20.0) for i in SLOTS)
    assert steady_short < steady / 2


def test_gradient_without_anchor_reaches_the_shape_not_the_slots() -> None:
    """Pure distance-based law (leader + peer distances only): the triangle's side lengths
    converge; where it sits around the leader is not pinned."""
    leader = LEADERS["east"]
    starts = starts_off_slots(leader, CASES["far-out"])
    run = simulate(
        "gradient", starts, leader, 0.0, 60.0, gradient_gains=GradientGains(a_x=0.0, a_y=0.0)
    )
    assert run.dist_err[0] > 1.0
    assert run.tail_max(run.dist_err, 10.0) < 0.1


# --- Desai: the law's definition ----------------------------------------------------------

poses = st.builds(
    Pose,
    x=st.floats(-10.0, 10.0),
    y=st.floats(-10.0, 10.0),
    yaw=st.floats(-math.pi, math.pi, exclude_max=True),
)
slots_st = st.builds(
    lambda l_q, frac: Slot(d_q=frac * l_q, l_q=l_q),
    l_q=st.floats(0.5, 10.0),
    frac=st.floats(-1.0, 1.0),
)
leaders = st.builds(
    lambda pose, v, omega: LeaderState(pose, v, omega, omega / v if v > 0 else 0.0, 0.0),
    pose=poses,
    v=st.floats(0.0, 1.0),
    omega=st.floats(-0.5, 0.5),
)


def _offset_l_psi(p: Pose, leader: Pose, d: float) -> tuple[float, float]:
    q = (p.x + d * math.cos(p.yaw) - leader.x, p.y + d * math.sin(p.yaw) - leader.y)
    return math.hypot(*q), wrap_angle(math.atan2(q[1], q[0]) - leader.yaw)


@settings(max_examples=200, deadline=None)
@given(ego=poses, leader=leaders, slot=slots_st)
def test_desai_linearizes_l_and_psi(ego: Pose, leader: LeaderState, slot: Slot) -> None:
    """Applied for an instant, the unsaturated command gives l_dot = k_l (l_d - l) and
    psi_dot = k_psi (psi_d - psi) for the offset point (Desai et al. 2001)."""
    gains = DesaiGains()
    l0, psi0 = _offset_l_psi(ego, leader.pose, gains.d)
    assume(l0 > 0.5)
    cmd = desai_twist(ego, leader, slot, gains, T)
    h = 1e-6
    lead_cmd = Twist(leader.v, leader.omega)
    ahead = _offset_l_psi(integrate(ego, cmd, h), integrate(leader.pose, lead_cmd, h), gains.d)
    back = _offset_l_psi(integrate(ego, cmd, -h), integrate(leader.pose, lead_cmd, -h), gains.d)
    l_dot = (ahead[0] - back[0]) / (2 * h)
    psi_dot = wrap_angle(ahead[1] - back[1]) / (2 * h)
    x_s, y_s = slot_point(slot)
    l_d, psi_d = l_psi_of(x_s + gains.d, y_s)
    scale = 1.0 + abs(cmd.v) + abs(cmd.omega)
    assert l_dot == pytest.approx(gains.k_l * (l_d - l0), abs=1e-4 * scale)
    assert psi_dot == pytest.approx(gains.k_psi * wrap_angle(psi_d - psi0), abs=1e-4 * scale)


@settings(max_examples=200, deadline=None)
@given(ego=poses, leader=leaders, slot=slots_st)
def test_desai_matches_the_published_closed_form(ego: Pose, leader: LeaderState, slot: Slot):
    """Where cos(gamma) != 0 the singularity-free form equals Desai et al.'s expressions."""
    g = DesaiGains()
    l_ij, psi = _offset_l_psi(ego, leader.pose, g.d)
    assume(l_ij > 0.5)
    gamma = leader.pose.yaw + psi - ego.yaw
    assume(abs(math.cos(gamma)) > 0.2)
    x_s, y_s = slot_point(slot)
    l_d, psi_d = l_psi_of(x_s + g.d, y_s)
    v_l, w_l = leader.v, leader.omega
    rho = (g.k_l * (l_d - l_ij) + v_l * math.cos(psi)) / math.cos(gamma)
    omega = (
        math.cos(gamma)
        / g.d
        * (
            g.k_psi * l_ij * wrap_angle(psi_d - psi)
            - v_l * math.sin(psi)
            + l_ij * w_l
            + rho * math.sin(gamma)
        )
    )
    v = rho - g.d * omega * math.tan(gamma)
    cmd = desai_twist(ego, leader, slot, g, T)
    assert cmd.v == pytest.approx(v, rel=1e-9, abs=1e-9)
    assert cmd.omega == pytest.approx(omega, rel=1e-9, abs=1e-9)


def test_desai_gains_capped_by_the_period() -> None:
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.0)
    ego = Pose(-5.0, -2.0, 0.0)
    big = DesaiGains(k_l=50.0, k_psi=50.0)
    capped = DesaiGains(k_l=1.0 / T, k_psi=1.0 / T)
    assert desai_twist(ego, leader, SLOTS["f1"], big, T) == desai_twist(
        ego, leader, SLOTS["f1"], capped, T
    )


# --- equilibria and the +-pi boundary -----------------------------------------------------


@pytest.mark.parametrize("yaw", [0.0, 1.0, math.pi - 1e-9, -math.pi, -math.pi + 1e-9, -2.0])
@pytest.mark.parametrize("d_q", [2.0, -2.0, 0.0])
def test_at_the_slot_both_laws_hold_still(yaw: float, d_q: float) -> None:
    """On its slot, aligned with a straight-moving leader, a follower just keeps going;
    d_q = 0 puts the follower's bearing on the wrap boundary psi = -pi."""
    leader = Pose(1.0, 2.0, wrap_angle(yaw))
    slots = {"f1": Slot(d_q=d_q, l_q=4.0), "f2": Slot(d_q=-d_q if d_q else 3.0, l_q=6.0)}
    state = LeaderState(leader, V_L, 0.0, 0.0, 0.0)
    pos = slot_positions(leader, slots)
    fol = {i: Pose(pos[i][0], pos[i][1], leader.yaw) for i in slots}
    cmd = desai_step(fol["f1"], state, slots["f1"], DesaiGains(), LIMITS, T)
    assert cmd.v == pytest.approx(V_L, abs=1e-9)
    assert cmd.omega == pytest.approx(0.0, abs=1e-8)
    cmd = gradient_step(fol["f1"], "f1", state, fol, slots, LEADER_ID, GradientGains(), LIMITS, T)
    assert cmd.v == pytest.approx(V_L, abs=1e-9)
    assert cmd.omega == pytest.approx(0.0, abs=1e-8)


@pytest.mark.parametrize("side", [1e-7, -1e-7])
def test_column_follower_across_the_boundary(side: float) -> None:
    """A follower straight behind the leader (d_q = 0) a hair left or right: psi flips
    between +pi and -pi, the command must not."""
    leader = Pose(0.0, 0.0, 0.5)
    state = LeaderState(leader, V_L, 0.0, 0.0, 0.0)
    slot = Slot(d_q=0.0, l_q=4.0)
    x, y = slot_point(slot)
    c, s = math.cos(leader.yaw), math.sin(leader.yaw)
    ego = Pose(c * (x - 1.0) - s * side, s * (x - 1.0) + c * side, leader.yaw)
    cmd = desai_step(ego, state, slot, DesaiGains(), LIMITS, T)
    assert cmd.omega == pytest.approx(0.0, abs=1e-5)
    assert cmd.v > V_L  # catching up the 1 m


@pytest.mark.parametrize("law", ["desai", "gradient"])
def test_follower_yaw_across_the_boundary(law: str) -> None:
    """Leader heading west; the follower's yaw just above -pi or just below +pi is the same
    heading and must give the same command."""
    leader = Pose(0.0, 0.0, -math.pi)
    state = LeaderState(leader, V_L, 0.05, 0.1, 0.0)
    pos = slot_positions(leader, SLOTS)
    cmds = []
    for yaw in (math.pi - 1e-10, -math.pi + 1e-10):
        ego = Pose(pos["f1"][0] + 1.5, pos["f1"][1] - 2.0, yaw)
        if law == "desai":
            cmds.append(desai_step(ego, state, SLOTS["f1"], DesaiGains(), LIMITS, T))
        else:
            peers = {"f2": Pose(pos["f2"][0], pos["f2"][1], leader.yaw)}
            cmds.append(
                gradient_step(ego, "f1", state, peers, SLOTS, LEADER_ID, GradientGains(), LIMITS, T)
            )
    assert cmds[0].v == pytest.approx(cmds[1].v, abs=1e-6)
    assert cmds[0].omega == pytest.approx(cmds[1].omega, abs=1e-6)


def test_gradient_anchor_breaks_the_swap() -> None:
    """Followers on each other's slots satisfy every pairwise distance (the triangle is
    symmetric): an equilibrium of the pure distance law. The anchor makes it a non-equilibrium."""
    leader = Pose(0.0, 0.0, 0.0)
    state = LeaderState(leader, V_L, 0.0, 0.0, 0.0)
    pos = slot_positions(leader, SLOTS)
    swapped = {
        "f1": Pose(pos["f2"][0], pos["f2"][1], 0.0),
        "f2": Pose(pos["f1"][0], pos["f1"][1], 0.0),
    }
    pure = GradientGains(a_x=0.0, a_y=0.0)
    for i in SLOTS:
        u = gradient_velocity(swapped[i], i, state, swapped, SLOTS, LEADER_ID, pure)
        assert u == pytest.approx((V_L, 0.0), abs=1e-12)
        u = gradient_velocity(swapped[i], i, state, swapped, SLOTS, LEADER_ID, GradientGains())
        assert math.dist(u, (V_L, 0.0)) > 0.5


def test_gradient_ignores_self_leader_and_unknown_peers() -> None:
    leader = Pose(0.0, 0.0, 0.0)
    state = LeaderState(leader, V_L, 0.0, 0.0, 0.0)
    ego = Pose(-3.0, -1.0, 0.2)
    base = gradient_velocity(ego, "f1", state, {}, {"f1": SLOTS["f1"]}, LEADER_ID, GradientGains())
    noisy = {"f1": Pose(9.0, 9.0, 0.0), LEADER_ID: Pose(7.0, 7.0, 0.0), "x": Pose(0.1, 0, 0)}
    again = gradient_velocity(
        ego, "f1", state, noisy, {"f1": SLOTS["f1"]}, LEADER_ID, GradientGains()
    )
    assert again == base


# --- saturation ---------------------------------------------------------------------------

finite = st.floats(-50.0, 50.0)
limits_st = st.builds(Limits, wheel_base=st.floats(0.1, 1.0), v_wheel_max=st.floats(0.1, 3.0))


@given(v=finite, omega=finite, limits=limits_st)
def test_saturate_within_limits_keeping_curvature(v: float, omega: float, limits: Limits):
    out = saturate(Twist(v, omega), limits)
    b = limits.wheel_base
    for wheel in (out.v - 0.5 * out.omega * b, out.v + 0.5 * out.omega * b):
        assert abs(wheel) <= limits.v_wheel_max * (1 + 1e-12)
    # same direction in the (v, omega) plane: a positive common scale <= 1
    assert out.v * omega == pytest.approx(out.omega * v, abs=1e-9)
    assert math.copysign(1.0, out.v) == math.copysign(1.0, v) or out.v == 0.0
    assert math.copysign(1.0, out.omega) == math.copysign(1.0, omega) or out.omega == 0.0
    assert abs(out.v) <= abs(v) and abs(out.omega) <= abs(omega)
    assert saturate(out, limits) == out


@given(p=st.floats(-1.0, 1.0), q=st.floats(-1.0, 1.0), limits=limits_st)
def test_saturate_leaves_feasible_commands_alone(p: float, q: float, limits: Limits):
    # |v| + |omega| b / 2 <= v_wheel_max by construction
    v = p * limits.v_wheel_max
    omega = q * (1.0 - abs(p)) * 2.0 * limits.v_wheel_max / limits.wheel_base
    assert saturate(Twist(v, omega), limits) == Twist(v, omega)


def test_saturate_scales_onto_the_wheel_limit() -> None:
    out = saturate(Twist(2.0, 10.0), Limits(wheel_base=0.4, v_wheel_max=1.0))
    assert out.v + 0.5 * out.omega * 0.4 == pytest.approx(1.0)
    assert out.omega / out.v == pytest.approx(5.0)


# --- slot geometry ------------------------------------------------------------------------


@given(slot=slots_st)
def test_slot_to_l_psi_round_trip(slot: Slot) -> None:
    l_d, psi_d = slot_to_l_psi(slot)
    assert -math.pi <= psi_d < math.pi
    assert l_d == pytest.approx(slot.l_q)
    back = l_psi_to_slot(l_d, psi_d)
    assert back.l_q == pytest.approx(slot.l_q)
    assert back.d_q == pytest.approx(slot.d_q, abs=1e-9 * slot.l_q)
    x, y = slot_point(slot)
    assert x <= 0.0  # behind the leader
    assert -y == pytest.approx(slot.d_q)  # right of the leader's heading for d_q > 0
    assert math.hypot(x, y) == pytest.approx(slot.l_q)


@given(l_d=st.floats(0.5, 10.0), psi_d=st.floats(-math.pi, math.pi, exclude_max=True))
def test_l_psi_to_slot_round_trip(l_d: float, psi_d: float) -> None:
    assume(math.cos(psi_d) <= 0.0)
    l2, psi2 = slot_to_l_psi(l_psi_to_slot(l_d, psi_d))
    assert l2 == pytest.approx(l_d)
    assert wrap_angle(psi2 - psi_d) == pytest.approx(0.0, abs=1e-7)


def test_triangle_slots() -> None:
    l_d, psi_d = slot_to_l_psi(SLOTS["f1"])
    assert (l_d, psi_d) == pytest.approx((4.0, -5.0 * math.pi / 6.0))
    assert slot_to_l_psi(SLOTS["f2"]) == pytest.approx((4.0, 5.0 * math.pi / 6.0))
    assert slot_to_l_psi(Slot(0.0, 3.0)) == pytest.approx((3.0, -math.pi))
    pos = slot_positions(Pose(1.0, 1.0, math.pi / 2), SLOTS)  # leader heading north
    assert pos["f1"] == pytest.approx((1.0 + 2.0, 1.0 - math.sqrt(12.0)))  # right = east
    assert pos["f2"] == pytest.approx((1.0 - 2.0, 1.0 - math.sqrt(12.0)))
    assert math.dist(pos["f1"], pos["f2"]) == pytest.approx(4.0)


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError):
        slot_point(Slot(d_q=5.0, l_q=4.0))
    with pytest.raises(ValueError):
        l_psi_to_slot(4.0, 0.3)
    leader = LeaderState(Pose(0.0, 0.0, 0.0), V_L, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        desai_step(Pose(-4, -2, 0), leader, SLOTS["f1"], DesaiGains(), LIMITS, 0.0)
    with pytest.raises(ValueError):
        desai_step(Pose(-4, -2, 0), leader, SLOTS["f1"], DesaiGains(d=0.0), LIMITS, T)
    with pytest.raises(ValueError):
        gradient_step(Pose(-4, -2, 0), "f1", leader, {}, SLOTS, "L", GradientGains(), LIMITS, 0.0)
    with pytest.raises(KeyError):
        gradient_step(Pose(-4, -2, 0), "f9", leader, {}, SLOTS, "L", GradientGains(), LIMITS, T)


# --- the gradient law at the scenario's period T = 1 s (the discrete-time bound) --------------


def _one_period_factor(gains: GradientGains, dt: float) -> float:
    """One held period's factor on a small position error of f1 along its worst direction
    (the leader standing, f2 in its slot): (error after) / (error before)."""
    from formation.agents.baselines import neighbour_distance_sum

    leader = Pose(0.0, 0.0, 0.0)
    state = LeaderState(leader, 0.0, 0.0, 0.0, 0.0)
    slots = slot_positions(leader, SLOTS)
    peers = {"f2": Pose(*slots["f2"], 0.0), LEADER_ID: leader}
    assert neighbour_distance_sum("f1", SLOTS, gains) == pytest.approx(60.0)  # 16 + 16 + 28
    worst = None
    for k in range(72):  # directions of the error
        a = k * math.pi / 72
        delta = 0.01
        p = (slots["f1"][0] + delta * math.cos(a), slots["f1"][1] + delta * math.sin(a))
        u = gradient_velocity(Pose(*p, a), "f1", state, peers, SLOTS, LEADER_ID, gains)
        after = (p[0] + dt * u[0] - slots["f1"][0], p[1] + dt * u[1] - slots["f1"][1])
        f = (after[0] * math.cos(a) + after[1] * math.sin(a)) / delta
        worst = f if worst is None or f < worst else worst
    return worst


def test_gradient_gains_held_for_one_second_are_bounded():
    """The defaults (k_p = 0.05, k_w = 5) held for T = 1 s multiply f1's position error by
    about -2.9 and its heading error by -4 in one period; the gains of the discrete-time
    bound keep both factors in [0, 1); at T = 0.1 s the defaults are within the bound."""
    from formation.agents.baselines import held_gradient_gains, neighbour_distance_sum

    g = GradientGains()
    assert _one_period_factor(g, 1.0) == pytest.approx(-2.9, abs=0.1)
    held = held_gradient_gains(g, 1.0, neighbour_distance_sum("f1", SLOTS, g))
    assert held.k_p == pytest.approx(1 / 120) and held.k_w == 1.0
    assert 0.0 <= _one_period_factor(held, 1.0) < 1.0
    assert (1.0 - g.k_w * 1.0, 1.0 - held.k_w * 1.0) == (-4.0, 0.0)  # heading factors
    assert held_gradient_gains(g, 0.1, neighbour_distance_sum("f1", SLOTS, g)) == g


@pytest.mark.parametrize("case", sorted(CASES))
def test_gradient_converges_at_one_second(case: str) -> None:
    """The gradient law at the scenario's period T = 1 s, from 3-5 m off its slots: it
    settles on the straight (< 0.3 m), wheels in limits. (On a long arc it does not hold the
    slots at T = 1 s: the translation-only feed-forward's lag grows, measured 6.7 m / 8.6 m
    after 200 s on radius 12 at 0.5 m/s; 0.05-0.3 m at T = 0.1 s, test_arc_steady_error.)"""
    leader = LEADERS["east"]
    starts = starts_off_slots(leader, CASES[case])
    run = simulate("gradient", starts, leader, 0.0, 200.0, dt=1.0)
    for i in SLOTS:
        assert run.slot_err[i][-1] < 0.3, (i, run.slot_err[i][-1])
        assert run.settle_time(i, 0.3) is not None
    assert run.peak_wheel <= LIMITS.v_wheel_max + 1e-12
    assert min(run.sep) > 1.0
    unbounded = simulate("gradient", starts, leader, 0.0, 200.0, dt=1.0, held=False)
    assert max(unbounded.slot_err[i][-1] for i in SLOTS) > 1.0  # the defaults, held: no

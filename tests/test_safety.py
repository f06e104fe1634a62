"""The safety layer (agents.safety.safety_filter): safe, live and minimally invasive (issue 28).

Pure tests of the filter on random pairs, and property tests with the real agents in the
kinematic loop (tests/safety_harness.py): crowded wedges of 5, 9 and 12 robots and crossing
starts of the triangle on the s-curve. Every robot drives its command exactly for T, so the
only tolerance is the loop's own sampling of the distance (SUBSTEPS per period; the filter's
reciprocal constraint is exact on the arcs, so no tolerance is taken: d_s - 1e-9).
"""

from __future__ import annotations

import math
import random

import pytest
from formation.agents.core import LeaderState, Limits, Pose, Slot, Twist
from formation.agents.geometry import integrate_unicycle, path_coords
from formation.agents.laws import YIELD_BAND, pursue, sdr_command
from formation.agents.safety import (
    SAFETY_RADIUS,
    _approach,
    _shares,
    hold_time,
    safety_filter,
)
from formation.agents.trajectory import GroupParams, MemberView, group_speed

from tests.safety_harness import WEDGE_SIZES, crossing_triangle, crowded_wedge, run_kinematic

SUBSTEPS = 4  # distance samples per period in the loop
WEDGE_STARTS = 70  # per size: 210 crowded wedges in all
CROSSING_STARTS = 100
WEDGE_DEADLINE = 90.0  # [s] every crowded wedge is in its band by then
CROSSING_DEADLINE = 60.0  # [s] every crossing triangle is in its band by then
STUCK_MAX = 5.0  # [s] the leader never stands longer than this before its plan ends


def _track(p: Pose, w: Twist, T: float, n: int = 64) -> list[tuple[float, float]]:
    return [integrate_unicycle(p, w.v, w.omega, T * j / n)[:2] for j in range(n + 1)]


def _closest(a: Pose, wa: Twist, b: Pose, wb: Twist, T: float) -> float:
    return min(math.dist(p, q) for p, q in zip(_track(a, wa, T), _track(b, wb, T), strict=True))


# --- pure ---------------------------------------------------------------------------------


def test_the_command_is_unchanged_when_nothing_is_near() -> None:
    rng = random.Random(1)
    for _ in range(300):
        ego = Pose(0.0, 0.0, rng.uniform(-math.pi, math.pi))
        tw = Twist(rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0))
        r, phi = rng.uniform(6.0, 20.0), rng.uniform(-math.pi, math.pi)
        far = {"p": Pose(r * math.cos(phi), r * math.sin(phi), rng.uniform(-3, 3))}
        got = safety_filter(ego, tw, far, T=1.0, motion={"p": (0.5, 0.0)}, own=(0.5, 0.0), hold=2.0)
        assert got == (tw, False)
    # near but out of the way: a peer beside a robot that drives straight on
    side = {"p": Pose(0.0, 1.5, 0.0)}
    tw = Twist(1.0, 0.0)
    assert safety_filter(Pose(0, 0, 0), tw, side, T=1.0, own=(1.0, 0.0), hold=2.0) == (tw, False)


def test_a_peer_straight_ahead_is_never_closed_in_on() -> None:
    ego = Pose(0.0, 0.0, 0.0)
    w, acted = safety_filter(ego, Twist(1.0, 0.0), {"p": Pose(1.2, 0.0, 0.0)}, T=1.0, hold=2.0)
    assert acted and _approach(ego.yaw, 1.0, w.omega, 0.0, 2.0) * max(w.v, 0.0) <= 1e-9
    behind = {"p": Pose(-1.0, 0.0, 0.0)}
    assert safety_filter(ego, Twist(1.0, 0.0), behind, T=1.0) == (Twist(1.0, 0.0), False)


def test_two_robots_that_both_change_course_keep_d_s_over_the_hold_time() -> None:
    """Constraint 2, pure: two robots near each other, each with a random last motion (what
    the other holds of it) and a random new command, filtered on the same numbers; their arcs
    held for the whole hold time (either may miss its next tick), sampled finely, never come
    nearer than min(d_s, the distance now); the commands keep the wheel limits."""
    rng = random.Random(17)
    lim = Limits()
    T, H = 1.0, hold_time(1.0, 1.0)
    worst = math.inf
    acted = 0
    for _ in range(2000):
        a = Pose(0.0, 0.0, rng.uniform(-math.pi, math.pi))
        r, phi = rng.uniform(0.5, 4.0), rng.uniform(-math.pi, math.pi)
        b = Pose(r * math.cos(phi), r * math.sin(phi), rng.uniform(-math.pi, math.pi))
        last = [(rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0)) for _ in range(2)]
        new = [Twist(rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0)) for _ in range(2)]
        kw = dict(T=T, hold=H, limits=lim)
        wa, ia = safety_filter(a, new[0], {"b": b}, motion={"b": last[1]}, own=last[0], **kw)
        wb, ib = safety_filter(b, new[1], {"a": a}, motion={"a": last[0]}, own=last[1], **kw)
        acted += ia or ib
        for w, changed in ((wa, ia), (wb, ib)):
            if changed:
                assert abs(w.v) + 0.5 * abs(w.omega) * lim.wheel_base <= lim.v_wheel_max + 1e-9
        worst = min(worst, _closest(a, wa, b, wb, H) - min(SAFETY_RADIUS, r))
    assert acted > 400  # the draws do bring the layer into play
    assert worst >= -1e-6, worst  # the 64 samples of the arcs: exact to rounding


def test_the_shares_of_a_pair_add_up_and_a_follower_gets_the_room() -> None:
    rng = random.Random(3)
    for _ in range(500):
        a = Pose(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
        b = Pose(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
        ma = (rng.uniform(-1, 1), rng.uniform(-2, 2))
        mb = (rng.uniform(-1, 1), rng.uniform(-2, 2))
        assert _shares(a, ma, b, mb, 1.0) + _shares(b, mb, a, ma, 1.0) == pytest.approx(1.0)
    # a follower 2.0 m behind a peer driving away at 0.8 m/s: nearly all of the 0.8 m of room
    # over the hold time of 2 s: 0.8 * 0.94 / 2 = 0.37 m/s straight on
    ego, ahead = Pose(0.0, 0.0, 0.0), Pose(2.0, 0.0, 0.0)
    w, acted = safety_filter(
        ego,
        Twist(0.8, 0.0),
        {"p": ahead},
        T=1.0,
        motion={"p": (0.8, 0.0)},
        own=(0.8, 0.0),
        hold=2.0,
    )
    assert acted and w.omega == 0.0 and 0.3 < w.v <= 0.4


def test_a_peer_that_may_miss_a_tick_is_kept_clear_of_over_the_hold_time() -> None:
    """Constraint 3: a peer crossing ahead may drive its last command on for the hold time;
    the arc held for that long keeps clear of it (to the 16 samples: a few mm)."""
    ego, peer = Pose(0.0, 0.0, 0.0), Pose(2.0, -2.0, math.pi / 2)  # both at (2, 0) at 2 s
    hold = hold_time(1.0, 1.0)
    d0 = math.dist((ego.x, ego.y), (peer.x, peer.y))
    full = _closest(ego, Twist(1.0, 0.0), peer, Twist(1.0, 0.0), hold)
    w, acted = safety_filter(
        ego,
        Twist(1.0, 0.0),
        {"p": peer},
        T=1.0,
        motion={"p": (1.0, 0.0)},
        own=(1.0, 0.0),
        hold=hold,
    )
    on = _closest(ego, w, peer, Twist(1.0, 0.0), hold)
    assert full < 0.5  # unfiltered, the two meet
    assert acted and on >= min(SAFETY_RADIUS, d0) - 0.01, (w, on)


def test_a_command_may_be_held_to_the_watchdog() -> None:
    assert hold_time(1.0, 1.0) == 2.0  # the world applies a command of age T <= timeout
    assert hold_time(0.5, 1.2) == 1.5
    assert hold_time(1.0, 0.5) == 1.0


def _pair_loop(a: Pose, b: Pose, wants, ticks: int) -> tuple[float, list[Pose], list[Pose]]:
    """Two robots in a kinematic loop, robot i filtering ``wants[i](pose)`` on the other's
    state; returns their closest distance and their poses per tick."""
    lim = Limits()
    poses = [a, b]
    last = [(0.0, 0.0), (0.0, 0.0)]
    trail: tuple[list[Pose], list[Pose]] = ([a], [b])
    closest = math.inf
    for _ in range(ticks):
        cmds = []
        for i in (0, 1):
            j = 1 - i
            w, _ = safety_filter(
                poses[i],
                wants[i](poses[i]),
                {"o": poses[j]},
                T=1.0,
                motion={"o": last[j]},
                own=last[i],
                hold=2.0,
                limits=lim,
                ages={"o": 1.0},  # the peer's state and command of the tick before
            )
            cmds.append(w)
        closest = min(closest, _closest(poses[0], cmds[0], poses[1], cmds[1], 1.0))
        last = [(c.v, c.omega) for c in cmds]
        poses = [
            Pose(*integrate_unicycle(p, c.v, c.omega, 1.0))
            for p, c in zip(poses, cmds, strict=True)
        ]
        trail[0].append(poses[0])
        trail[1].append(poses[1])
    return closest, trail[0], trail[1]


def _go_to(p: Pose, goal: tuple[float, float]) -> Twist:
    """A plain go-to-goal law at up to 0.8 m/s."""
    dx, dy = goal[0] - p.x, goal[1] - p.y
    alpha = math.atan2(math.sin(math.atan2(dy, dx) - p.yaw), math.cos(math.atan2(dy, dx) - p.yaw))
    dist = math.hypot(dx, dy)
    return Twist(min(0.8, dist) * max(0.0, math.cos(alpha)), 1.5 * alpha)


@pytest.mark.parametrize("offset", [0.0, 0.05, -0.05, 0.4])
def test_two_robots_head_on_keep_right_and_pass(offset: float) -> None:
    """Live: two robots that swap places head on (their laws drive straight through each
    other) both keep right by the same rule, pass, and reach each other's start."""
    a, b = Pose(0.0, 0.0, 0.0), Pose(8.0, offset, math.pi)
    wants = (lambda p: _go_to(p, (b.x, b.y)), lambda p: _go_to(p, (a.x, a.y)))
    closest, ta, tb = _pair_loop(a, b, wants, 40)
    assert closest >= SAFETY_RADIUS - 1e-9
    assert math.dist((ta[-1].x, ta[-1].y), (b.x, b.y)) < 0.3
    assert math.dist((tb[-1].x, tb[-1].y), (a.x, a.y)) < 0.3


def test_a_robot_goes_round_a_peer_that_stands_in_its_way() -> None:
    a, standing = Pose(0.0, 0.0, 0.0), Pose(4.0, 0.0, math.pi / 2)
    wants = (lambda p: _go_to(p, (10.0, 0.0)), lambda p: Twist(0.0, 0.0))
    closest, ta, tb = _pair_loop(a, standing, wants, 30)
    assert closest >= SAFETY_RADIUS - 1e-9
    assert math.dist((ta[-1].x, ta[-1].y), (10.0, 0.0)) < 0.3  # round the standing peer
    assert tb[-1] == standing


# --- issue 28 item 2: nothing waits forever --------------------------------------------------


def test_a_follower_ahead_of_its_target_yields_to_its_lateral_line() -> None:
    """pursue (X10): ahead of the target and off its lateral line by more than YIELD_BAND,
    the follower drives towards that line (it no longer stands in the way); on the line it
    waits as before; behind the target the command is the unchanged eq 21 (X6)."""
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.7, 0.0, 0.0, 0.0)
    # on the leader's path, 1 m ahead of a target 3 m behind the leader at d = 2 (right)
    ego = Pose(-2.0, 0.0, 0.0)
    tw = pursue(ego, leader, -3.0, 2.0, 2.0, 1.0)
    assert tw.omega < 0.0  # it turns right, towards its line d = 2 (y = -2)
    p = ego
    for _ in range(4):
        tw = pursue(p, leader, -3.0, 2.0, 2.0, 1.0)
        p = Pose(*integrate_unicycle(p, tw.v, tw.omega, 1.0))
    assert abs(path_coords(leader.pose, 0.0, p.x, p.y)[1] - 2.0) <= YIELD_BAND + 1e-9
    # on its line, ahead: it waits
    assert pursue(Pose(-2.0, -2.0, 0.0), leader, -3.0, 2.0, 2.0, 1.0) == Twist(0.0, 0.0)
    # behind its target, on the slot's parallel curve, aligned: eq 21's heading row and the
    # speed that reaches the target's polar ray (tests/test_laws.py's printed-law checks)
    slot = Slot(2.0, 4.0)
    behind = Pose(-5.0, -2.0, 0.0)
    cmd = sdr_command(behind, leader, 4.0, slot, 1.0)
    sigma_hat = -math.sqrt(16.0 - 4.0) + 0.7
    assert cmd.omega == pytest.approx(0.0, abs=1e-12)
    assert cmd.v == pytest.approx(sigma_hat - (-5.0), rel=1e-9)


def test_the_leader_never_slows_to_a_stop_for_followers_it_hears() -> None:
    """group_speed's soft bound, over random fresh member views that are not degraded: never
    below min(error_floor, (1 - catch_up) at_limit x the member's bound) of the speed, so a
    leader never waits for a follower that it hears (the reason "stopped" needs a follower
    unheard for stop_after, or one that reports its own stop: it has not heard the leader)."""
    rng = random.Random(5)
    p = GroupParams()
    lim = Limits()
    for _ in range(2000):
        k = rng.uniform(-0.3, 0.3)
        members = {
            f"f{i}": MemberView(
                Slot(rng.uniform(-6, 6), rng.uniform(2, 12)),
                lim,
                rng.uniform(0.0, p.stale_after),
                "ok",
                rng.choice(["ALIGN", "OTR", "SDR", "WAIT"]),
                rng.uniform(-5, 10),
                rng.uniform(-1.0, 1.0),
            )
            for i in range(rng.randint(1, 11))
        }
        e_F, e_prev = rng.uniform(0, 50), rng.uniform(0, 50)
        g = group_speed(k, 0.7, lim, members, e_F, e_prev, p)
        # lagging: (1 - catch_up) v_i / ratio with v_i >= at_limit x its bound, and the speed
        # is at most margin x that bound; error: error_floor x the speed
        least = min(p.error_floor, (1.0 - p.catch_up) * p.at_limit / p.margin)
        assert g.reason != "stopped"
        assert g.v_slow >= least * min(0.7, g.v_cap) - 1e-9, g


# --- property tests: the real agents in the kinematic loop ---------------------------------


def _check(o, deadline: float, what: str) -> None:
    assert o.d_min >= SAFETY_RADIUS - 1e-9, f"{what}: {o.d_min:.4f} m"
    assert o.t_band <= deadline, f"{what}: in band at {o.t_band} s"
    assert o.stuck <= STUCK_MAX, f"{what}: the leader stood {o.stuck} s"


@pytest.mark.parametrize("n", WEDGE_SIZES)
def test_crowded_wedges_keep_d_s_and_converge(n: int) -> None:
    """WEDGE_STARTS seeded crowded starts per size: no pair that hears each other under d_s,
    every run in its band by WEDGE_DEADLINE, the leader never stands (no deadlock)."""
    for seed in range(WEDGE_STARTS):
        o = run_kinematic(crowded_wedge(n, seed), WEDGE_DEADLINE + 1, SUBSTEPS, until_band=True)
        _check(o, WEDGE_DEADLINE, f"wedge-{n} seed {seed}")


def test_crossing_triangles_keep_d_s_and_converge() -> None:
    for seed in range(CROSSING_STARTS):
        o = run_kinematic(crossing_triangle(seed), CROSSING_DEADLINE + 1, SUBSTEPS, until_band=True)
        _check(o, CROSSING_DEADLINE, f"crossing seed {seed}")


@pytest.mark.parametrize("seed", range(6))
def test_a_robot_that_misses_ticks_is_kept_clear_of(seed: int) -> None:
    """A follower misses ticks 6-9 (the world drives its last command on for command_timeout,
    then its watchdog stops it; its peers hear nothing new of it): no pair comes under d_s."""
    sc = crossing_triangle(seed)
    victim = sc.followers[seed % 2]
    o = run_kinematic(sc, 40, 8, frozen=lambda rid, k: rid == victim and 6 <= k <= 9)
    assert o.d_min >= SAFETY_RADIUS - 1e-9, o


# --- networked runs (formation run) of crowded starts ---------------------------------------

NET_TOLERANCE = 0.05  # [m] the world's wheels ramp at a_wheel_max (physics), the filter's arcs
# are the commanded ones: what the world's poses may come under d_s by


@pytest.mark.multiprocess
@pytest.mark.parametrize(("family", "seed"), [("wedge-5", 13), ("wedge-5", 16), ("crossing", 94)])
def test_networked_crowded_starts_keep_d_s_and_converge(family: str, seed: int, tmp_path) -> None:
    """``formation run`` of a crowded start written as a scenario file (60 s): no two robots
    under d_s (every pair hears each other with up to four followers), no collision, e(F) in
    its band by the deadline, the leader well on its way (no deadlock)."""
    import dataclasses
    import json
    import subprocess
    import sys

    from formation.world.mcaplog import read_log
    from formation.world.scenario import to_toml

    sc = crowded_wedge(5, seed) if family == "wedge-5" else crossing_triangle(seed)
    sc = dataclasses.replace(sc, duration=60.0)
    path = tmp_path / f"{family}-{seed}.toml"
    path.write_text(to_toml(sc), encoding="utf-8")
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", str(path), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["collisions"] == 0
    assert summary["min_spacing"] >= SAFETY_RADIUS - NET_TOLERANCE, summary["min_spacing_pair"]
    log = read_log(str(out / "run.mcap"))
    deadline = WEDGE_DEADLINE if family == "wedge-5" else CROSSING_DEADLINE
    band = sc.control.e_2
    first = next((t for t, m in log.channels["/formation/error"] if m["e_F"] < band), math.inf)
    assert first <= deadline
    lead = log.channels["/world/poses"][-1][1]["robots"][sc.leader]
    assert math.hypot(lead["x"], lead["y"]) > 25.0  # 60 s at the wedge's 0.5-0.8 m/s

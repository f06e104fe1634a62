"""The short-range safety layer (agents.safety.safety_filter) over many seeded random starts.

Issue 17, item 8: the README says no robot, the leader included, closes in on a peer nearer
than SAFETY_RADIUS (1.2 m). The harness is kinematic: the real Agent objects (leader plan,
follower law, degradation, the safety layer) decide every tick as in a run, with the leader
state and peer states of the previous tick (what the network gives them), and every robot then
drives its command exactly for the period T (unicycle arcs, no physics: the layer's own promise,
not the contact model's). The distance between every pair is sampled SUBSTEPS times per period.
"""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from formation.agents.agent import Agent, AgentConfig, PeerView
from formation.agents.core import LeaderState, Pose, Twist
from formation.agents.geometry import integrate_unicycle
from formation.agents.safety import SAFETY_RADIUS, _shares, _side_speed, hold_time, safety_filter
from formation.world.scenario import load_scenario

SUBSTEPS = 8
SEEDS = 150
TICKS = 60


def random_starts(sc, rng: random.Random, box: float = 8.0) -> dict[str, Pose]:
    """Start poses within ``box`` [m] of the origin, every pair at least SAFETY_RADIUS + 0.1
    apart, random headings."""
    out: dict[str, Pose] = {}
    for r in sc.robots:
        while True:
            p = Pose(rng.uniform(-box, box), rng.uniform(-box, box), rng.uniform(-math.pi, math.pi))
            if all(math.dist((p.x, p.y), (q.x, q.y)) >= SAFETY_RADIUS + 0.1 for q in out.values()):
                out[r.id] = p
                break
    return out


def run_kinematic(
    seed: int, scenario: str = "paper-triangle", ticks: int = TICKS
) -> tuple[float, float]:
    """The smallest centre distance [m] between two followers, and between the leader and a
    follower, over ``ticks`` periods from the seed's random start."""
    sc0 = load_scenario(scenario)
    rng = random.Random(seed)
    starts = random_starts(sc0, rng)
    robots = tuple(dataclasses.replace(r, start=starts[r.id]) for r in sc0.robots)
    sc = dataclasses.replace(sc0, robots=robots)
    agents = {r.id: Agent(AgentConfig(scenario=sc, robot=r.id, run_id="safety")) for r in robots}
    pose = dict(starts)
    twist = {r: Twist(0.0, 0.0) for r in pose}
    T = sc.control_period
    prev_pose = dict(pose)
    dmin = {True: math.inf, False: math.inf}  # pair with the leader?
    for k in range(ticks):
        t = k * T
        prev_t = t - T
        cmds = {}
        for rid, a in agents.items():
            if k > 0:  # the previous tick's states, as delivered over the network
                for pid, p in prev_pose.items():
                    if pid == rid:
                        continue
                    w = twist[pid]
                    if pid == sc.leader:
                        curv = w.omega / w.v if abs(w.v) > 1e-9 else 0.0
                        a.know.leader = LeaderState(p, w.v, w.omega, curv, prev_t)
                    a.know.peers[pid] = PeerView(prev_t, p, w.v, w.omega)
            cmds[rid], _ = a.decide(k, t, pose[rid])
        prev_pose = dict(pose)
        twist = cmds
        ids = sorted(pose)
        for j in range(1, SUBSTEPS + 1):
            at = {
                r: integrate_unicycle(prev_pose[r], cmds[r].v, cmds[r].omega, T * j / SUBSTEPS)
                for r in ids
            }
            for i, a_id in enumerate(ids):
                for b_id in ids[i + 1 :]:
                    lead = sc.leader in (a_id, b_id)
                    dmin[lead] = min(dmin[lead], math.dist(at[a_id][:2], at[b_id][:2]))
        pose = {
            r: Pose(*integrate_unicycle(prev_pose[r], cmds[r].v, cmds[r].omega, T)) for r in ids
        }
    return dmin[False], dmin[True]


def test_a_peer_straight_ahead_is_never_closed_in_on() -> None:
    ego = Pose(0.0, 0.0, 0.0)
    peer = {"p": Pose(1.0, 0.0, 0.0)}
    assert safety_filter(ego, Twist(1.0, 0.0), peer) == (Twist(0.0, 0.0), True)
    behind = {"p": Pose(-1.0, 0.0, 0.0)}
    assert safety_filter(ego, Twist(1.0, 0.0), behind) == (Twist(1.0, 0.0), False)


@pytest.mark.parametrize(("scenario", "seeds"), [("paper-triangle", SEEDS), ("s-curve", 40)])
def test_the_minimum_spacing_over_seeded_random_starts(scenario: str, seeds: int) -> None:
    runs = [(run_kinematic(seed, scenario), seed) for seed in range(seeds)]
    (ff, seed_ff) = min((r[0][0], r[1]) for r in runs)
    (lf, seed_lf) = min((r[0][1], r[1]) for r in runs)
    print(
        f"{scenario}: min spacing over {seeds} random starts: followers {ff:.6f} m (seed "
        f"{seed_ff}), leader-follower {lf:.6f} m (seed {seed_lf})"
    )
    # what the README states the layer holds, between followers and with the leader alike
    assert ff >= SAFETY_RADIUS - 1e-9, f"seed {seed_ff}: {ff:.6f} m"
    assert lf >= SAFETY_RADIUS - 1e-9, f"seed {seed_lf}: {lf:.6f} m"


def _track(p: Pose, w: Twist, T: float, n: int = 64) -> list[tuple[float, float]]:
    return [integrate_unicycle(p, w.v, w.omega, T * j / n)[:2] for j in range(n + 1)]


def test_two_robots_that_both_change_course_keep_the_radius() -> None:
    """Stage 2's reciprocity, pure: two robots near each other, each with a random last motion
    (what the other holds of it) and a random new command, filtered on the same numbers; their
    arcs over the period, sampled finely, never come nearer than min(radius, the distance
    now). Without the shares (each on its own, the peer standing or going on) they do."""
    rng = random.Random(17)
    T = 1.0
    worst = math.inf
    acted = 0
    for _ in range(3000):
        a = Pose(0.0, 0.0, rng.uniform(-math.pi, math.pi))
        r, phi = rng.uniform(0.5, 3.5), rng.uniform(-math.pi, math.pi)
        b = Pose(r * math.cos(phi), r * math.sin(phi), rng.uniform(-math.pi, math.pi))
        last = [(rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0)) for _ in range(2)]
        new = [Twist(rng.uniform(-1.0, 1.0), rng.uniform(-2.0, 2.0)) for _ in range(2)]
        wa, ia = safety_filter(a, new[0], {"b": b}, T=T, motion={"b": last[1]}, own=last[0])
        wb, ib = safety_filter(b, new[1], {"a": a}, T=T, motion={"a": last[0]}, own=last[1])
        acted += ia or ib
        floor = min(SAFETY_RADIUS, r)
        d = min(math.dist(p, q) for p, q in zip(_track(a, wa, T), _track(b, wb, T), strict=True))
        worst = min(worst, d - floor)
    assert acted > 500  # the draws do bring the layer into play
    assert worst >= -1e-9, worst


def test_the_shares_of_a_pair_add_up_and_a_follower_gets_the_room() -> None:
    rng = random.Random(3)
    for _ in range(500):
        a = Pose(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
        b = Pose(rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
        ma = (rng.uniform(-1, 1), rng.uniform(-2, 2))
        mb = (rng.uniform(-1, 1), rng.uniform(-2, 2))
        assert _shares(a, ma, b, mb, 1.0) + _shares(b, mb, a, ma, 1.0) == pytest.approx(1.0)
    # a follower 1.6 m behind a peer driving away at 0.8 m/s: nearly all of the 0.4 m of room
    ego, ahead = Pose(0.0, 0.0, 0.0), Pose(1.6, 0.0, 0.0)
    w, acted = safety_filter(
        ego, Twist(0.8, 0.0), {"p": ahead}, T=1.0, motion={"p": (0.8, 0.0)}, own=(0.8, 0.0)
    )
    assert acted and 0.3 < w.v <= 0.4
    # head on, both at 1 m/s, 1.6 m apart: half the room each (stage 2), both end at the radius
    head_on = Pose(1.6, 0.0, math.pi)
    v = _side_speed(
        ego, 1.0, 0.0, {"p": head_on}, SAFETY_RADIUS, 1.0, {"p": (1.0, 0.0)}, (1.0, 0.0)
    )
    assert v == pytest.approx(0.2)
    # ... and the whole layer stops: the peer might miss its tick and drive on (stage 3)
    w, _ = safety_filter(
        ego, Twist(1.0, 0.0), {"p": head_on}, T=1.0, motion={"p": (1.0, 0.0)}, own=(1.0, 0.0)
    )
    assert w.v == 0.0


def test_a_peer_that_may_miss_a_tick_is_kept_clear_of_over_the_hold_time() -> None:
    """Stage 3: a peer crossing ahead may drive its last command on for the hold time (2 T by
    default); the arc held for that long keeps clear of it (to sampling: a few cm)."""
    ego, peer = Pose(0.0, 0.0, 0.0), Pose(2.0, -2.0, math.pi / 2)  # both at (2, 0) at 2 s
    hold = hold_time(1.0, 1.0)
    d0 = math.dist((ego.x, ego.y), (peer.x, peer.y))
    w, acted = safety_filter(
        ego,
        Twist(1.0, 0.0),
        {"p": peer},
        T=1.0,
        motion={"p": (1.0, 0.0)},
        own=(1.0, 0.0),
        hold=hold,
    )
    on = min(
        math.dist(a, b)
        for a, b in zip(_track(ego, w, hold), _track(peer, Twist(1.0, 0.0), hold), strict=True)
    )
    full = min(
        math.dist(a, b)
        for a, b in zip(
            _track(ego, Twist(1.0, 0.0), hold), _track(peer, Twist(1.0, 0.0), hold), strict=True
        )
    )
    assert full < 0.5  # unfiltered, the two meet
    assert acted and 0.0 < w.v < 1.0 and on >= min(SAFETY_RADIUS, d0) - 0.05, (w, on)


def test_a_command_may_be_held_to_the_watchdog() -> None:
    assert hold_time(1.0, 1.0) == 2.0  # the world applies a command of age T <= timeout
    assert hold_time(0.5, 1.2) == 1.5
    assert hold_time(1.0, 0.5) == 1.0

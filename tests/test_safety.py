"""The short-range safety layer (agents.agent.safety_filter) over many seeded random starts.

Issue 17, item 8: the README says no robot closes in on a peer nearer than SAFETY_RADIUS
(1.2 m). The harness is kinematic: the real Agent objects (leader plan, follower law,
degradation, the safety layer) decide every tick as in a run, with the leader state and peer
states of the previous tick (what the network gives them), and every robot then drives its
command exactly for the period T (unicycle arcs, no physics: the layer's own promise, not the
contact model's). The distance between every pair is sampled SUBSTEPS times per period.
"""

from __future__ import annotations

import dataclasses
import math
import random

from agents.agent import SAFETY_RADIUS, Agent, AgentConfig, PeerView, safety_filter
from agents.core import LeaderState, Pose, Twist
from agents.geometry import integrate_unicycle
from world.scenario import load_scenario

SUBSTEPS = 8
SEEDS = 150
TICKS = 60
FOLLOWERS_HOLD = 1.0  # [m] see the README: what the layer holds between two followers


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


def test_the_minimum_spacing_over_seeded_random_starts() -> None:
    runs = [(run_kinematic(seed), seed) for seed in range(SEEDS)]
    (ff, seed_ff) = min((r[0][0], r[1]) for r in runs)
    (lf, seed_lf) = min((r[0][1], r[1]) for r in runs)
    print(
        f"min spacing over {SEEDS} random starts: followers {ff:.3f} m (seed {seed_ff}), "
        f"leader-follower {lf:.3f} m (seed {seed_lf})"
    )
    # what the README states the layer holds (measured here; the leader does not yield)
    assert ff >= FOLLOWERS_HOLD, f"seed {seed_ff}: {ff:.3f} m"

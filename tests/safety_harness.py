"""The kinematic loop of the real agents, for the safety layer's property tests and its bench.

Every robot is a real :class:`formation.agents.agent.Agent` (the leader's plan and group speed,
the follower law, degradation, the safety layer), deciding every tick with its own exact pose
and what the network would give it: the states of the previous tick of the robots it listens to
(``Agent.listen``), and for the leader its followers' statuses. Every robot then drives its
command exactly for the period T (unicycle arcs, no physics: the layer's own promise, not the
contact model's); the distance of every pair is sampled ``substeps`` times per period.

The families of starts (issue 28, item 5): crowded wedges of 5, 9 and 12 robots (wedge-9's
45-degree wedge, ranks 1-2, 1-4, and 1-5 plus one follower on the centre line), every follower
3-5 m from its slot in a random direction with a random heading, starts >= 1.5 m apart; and the
triangle on the s-curve with each follower 0.5-2 m from the other's slot, starts >= 2 m apart.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

from formation.agents.agent import Agent, AgentConfig, PeerView
from formation.agents.core import LeaderState, Pose, Slot, Twist
from formation.agents.geometry import formation_error, integrate_unicycle, path_point
from formation.agents.laws import slot_sigma
from formation.protocol import messages
from formation.world.scenario import Scenario, load_scenario

WEDGE_SIZES = (5, 9, 12)
SQRT2 = math.sqrt(2.0)
CENTRE_AT: float | None = None  # [m] l_q of wedge-12's centre-line follower (None: last rank)


def wedge(n: int) -> Scenario:
    """wedge-9's 45-degree wedge with n robots (5, 9 or 12): ranks 1..(n-1)//2 on both sides
    (d_q = 2 i s, l_q = 2 sqrt(2) i) and, for an even n, one follower on the centre line level
    with the last rank (l_q = 2 sqrt(2) (n - 1) // 2); e_2 scaled as wedge-9's (0.5 m x
    followers / 2)."""
    base = load_scenario("wedge-9")
    ranks = (n - 1) // 2
    slots: dict[str, Slot] = {}
    for i in range(1, ranks + 1):
        slots[f"f{2 * i - 1}"] = Slot(2.0 * i, 2.0 * SQRT2 * i)
        slots[f"f{2 * i}"] = Slot(-2.0 * i, 2.0 * SQRT2 * i)
    if (n - 1) % 2:  # on the centre line, level with the last rank (CENTRE_AT: elsewhere)
        slots[f"f{n - 1}"] = Slot(0.0, CENTRE_AT or 2.0 * SQRT2 * ranks)
    leader = base.robot(base.leader)
    follower = next(r for r in base.robots if r.role == "follower")
    robots = (leader, *(dataclasses.replace(follower, id=f) for f in slots))
    control = dataclasses.replace(base.control, e_2=0.25 * len(slots))
    formation = dataclasses.replace(base.formation, followers=slots)
    return dataclasses.replace(
        base, name=f"wedge-{n}", robots=robots, formation=formation, control=control
    )


def slot_positions(sc: Scenario) -> dict[str, tuple[float, float]]:
    """Where every follower's slot lies at t = 0 (the leader at its start, straight ahead)."""
    lead = sc.robot(sc.leader).start
    return {
        f: path_point(lead, 0.0, slot_sigma(0.0, s.d_q, s.l_q), s.d_q)
        for f, s in sc.formation.followers.items()
    }


def _place(rng, sc, centres, r_lo, r_hi, apart) -> dict[str, Pose]:
    out = {sc.leader: sc.robot(sc.leader).start}
    for f in sc.followers:
        cx, cy = centres[f]
        while True:
            r, b = rng.uniform(r_lo, r_hi), rng.uniform(-math.pi, math.pi)
            p = Pose(cx + r * math.cos(b), cy + r * math.sin(b), rng.uniform(-math.pi, math.pi))
            if all(math.dist((p.x, p.y), (q.x, q.y)) >= apart for q in out.values()):
                out[f] = p
                break
    return out


def with_starts(sc: Scenario, starts: dict[str, Pose]) -> Scenario:
    robots = tuple(dataclasses.replace(r, start=starts[r.id]) for r in sc.robots)
    return dataclasses.replace(sc, robots=robots)


def crowded_wedge(n: int, seed: int) -> Scenario:
    """A wedge of n robots, every follower 3-5 m from its slot (random direction and heading),
    starts >= 1.5 m apart; seeded."""
    sc = wedge(n)
    rng = random.Random(1000 * n + seed)
    return with_starts(sc, _place(rng, sc, slot_positions(sc), 3.0, 5.0, 1.5))


def crossing_triangle(seed: int) -> Scenario:
    """The triangle on the s-curve, each follower 0.5-2 m from the other's slot, starts >= 2 m
    apart; seeded."""
    sc = load_scenario("s-curve")
    at = slot_positions(sc)
    f1, f2 = sc.followers
    rng = random.Random(seed)
    return with_starts(sc, _place(rng, sc, {f1: at[f2], f2: at[f1]}, 0.5, 2.0, 2.0))


@dataclass
class Outcome:
    """What one kinematic run measured."""

    d_min: float  # [m] smallest centre distance of a pair that hears each other
    d_min_all: float  # [m] ... of any pair
    t_band: float  # [s] first time e(F) < e_2 (inf: never)
    e_F_end: float  # [m] final e(F)
    leader_s: float  # [m] the leader's progress on its plan at the end
    stuck: float  # [s] longest time the leader made no progress (its plan not done)
    cpu_filter: float  # [s] CPU time in the safety layer
    cpu_total: float  # [s] CPU time in the agents' decisions
    robot_ticks: int


def _status(fid: str, k: int, t: float, status: dict) -> messages.AgentStatus:
    clean = {
        f: (None if isinstance(v, float) and not math.isfinite(v) else v) for f, v in status.items()
    }
    return messages.AgentStatus(src=fid, k=k, t=t, **clean)


def run_kinematic(
    sc: Scenario,
    duration: float,
    substeps: int = 4,
    *,
    hears_all: bool = False,
    frozen: Callable[[str, int], bool] | None = None,
    until_band: bool = False,
    filter_fn: Callable | None = None,
) -> Outcome:
    """Run ``sc`` for ``duration`` [s] in the kinematic loop (module docstring).

    hears_all: every robot hears every other (else each hears only ``Agent.listen``); frozen:
    (robot, tick) -> True when that robot misses that tick (the world drives its last command on
    until it is older than command_timeout, then stops it; its peers hear nothing new of it).
    until_band: stop 10 s after e(F) entered its band (a shorter run, the same figures up to
    then but the final e(F)). filter_fn: a safety filter with safety_filter's signature in the
    agents' place (bench/safety_anchors.py)."""
    from formation.agents import agent as agent_mod

    T = sc.control_period
    agents = {r.id: Agent(AgentConfig(scenario=sc, robot=r.id, run_id="safety")) for r in sc.robots}
    leader = sc.leader
    ids = sorted(agents)
    hears = {rid: (set(ids) - {rid}) if hears_all else set(a.listen) for rid, a in agents.items()}
    mutual = {(a, b) for a in ids for b in ids if a < b and (b in hears[a]) and (a in hears[b])}
    pose = {r.id: r.start for r in sc.robots}
    cmd = {r: Twist(0.0, 0.0) for r in ids}
    applied_since = dict.fromkeys(ids, 0.0)  # sim time of the command the world applies
    published: dict[str, tuple] = {}  # robot -> (t, pose, command, status, curvature)
    slots = dict(sc.formation.followers)
    e_2 = sc.control.e_2
    d_min = d_min_all = math.inf
    band_at = math.inf
    stuck = longest = 0.0
    s_prev = 0.0
    cpu_f = [0.0]
    real_filter = agent_mod.safety_filter
    use = real_filter if filter_fn is None else filter_fn

    def timed(*a, **kw):
        c0 = time.process_time()
        try:
            return use(*a, **kw)
        finally:
            cpu_f[0] += time.process_time() - c0

    agent_mod.safety_filter = timed
    cpu_all = 0.0
    n = int(math.floor(duration / T + 1e-9))
    e_F = math.inf
    try:
        for k in range(n):
            t = k * T
            news: dict[str, tuple] = {}
            for rid in ids:
                a = agents[rid]
                if frozen is not None and frozen(rid, k):
                    if t - applied_since[rid] > sc.faults.command_timeout + 1e-9:
                        cmd[rid] = Twist(0.0, 0.0)  # the world's watchdog
                    continue
                for pid in hears[rid]:
                    got = published.get(pid)
                    if got is None:
                        continue
                    pt, pp, pw, st, curv = got
                    if pid == leader:
                        a.know.leader = LeaderState(pp, pw.v, pw.omega, curv, pt)
                    a.know.peers[pid] = PeerView(pt, pp, pw.v, pw.omega)
                    if a.is_leader and st is not None:
                        a.know.status[pid] = _status(pid, int(round(pt / T)), pt, st)
                c0 = time.process_time()
                tw, st = a.decide(k, t, pose[rid])
                cpu_all += time.process_time() - c0
                cmd[rid] = tw
                applied_since[rid] = t
                curv = getattr(a, "_curvature", 0.0) if a.is_leader else 0.0
                news[rid] = (t, pose[rid], tw, None if a.is_leader else st, curv)
            published.update(news)
            # e(F) of this tick, in the frame of the leader's input
            e_F = formation_error(pose, leader, cmd[leader], slots, matrices=False).e_F
            if e_F < e_2 and band_at == math.inf:
                band_at = t
            s = agents[leader]._progress  # [m] the leader law's arc length on its plan
            if s > s_prev + 1e-3 or agents[leader].plan.length - s < 0.05:
                stuck = 0.0
            else:
                stuck += T
            longest = max(longest, stuck)
            s_prev = max(s_prev, s)
            start = dict(pose)
            for j in range(1, substeps + 1):
                tau = T * j / substeps
                at = {r: integrate_unicycle(start[r], cmd[r].v, cmd[r].omega, tau) for r in ids}
                for i, a_id in enumerate(ids):
                    for b_id in ids[i + 1 :]:
                        dd = math.dist(at[a_id][:2], at[b_id][:2])
                        d_min_all = min(d_min_all, dd)
                        if (a_id, b_id) in mutual:
                            d_min = min(d_min, dd)
            pose = {r: Pose(*integrate_unicycle(start[r], cmd[r].v, cmd[r].omega, T)) for r in ids}
            if until_band and band_at < math.inf and t - band_at >= 10.0:
                break
    finally:
        agent_mod.safety_filter = real_filter
    return Outcome(
        d_min=d_min,
        d_min_all=d_min_all,
        t_band=band_at,
        e_F_end=e_F,
        leader_s=s_prev,
        stuck=longest,
        cpu_filter=cpu_f[0],
        cpu_total=cpu_all,
        robot_ticks=n * len(ids),
    )

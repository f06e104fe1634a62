"""A kinematic closed loop of a whole formation: exact unicycle integration, no physics.

Every period T the leader runs :func:`agents.trajectory.leader_step`, each follower runs
:func:`agents.laws.follower_step` and every robot then drives its (piecewise-constant) command
exactly for T. The follower sees either the leader state of the same tick, or (``delayed``) the
state of the previous tick predicted forward with :func:`agents.geometry.predict_leader`, as in
the networked system. Used by the closed-loop tests and by benchmarks.

e(F) is taken in the frame of the leader's input of the tick (the paper's u_p, Sec. 2), as the
recorder logs it; ``e_F_measured`` in the frame of the leader's motion over the period before
(what a world's odometry reports at the tick: the previous input), the frame the recorder used
before it read the leader's input. At a curvature switch the two differ for a tick: that tick
alone made the networked triangle "converge" some 75 s earlier than this loop (the frames table
of docs/paper-comparison.md, `python3 dev.py figures --only frames`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot, Twist
from formation.agents.geometry import formation_error, integrate_unicycle, predict_leader
from formation.agents.laws import FollowerMemory, follower_step
from formation.agents.trajectory import (
    GroupParams,
    LeaderMemory,
    LeaderParams,
    LeaderPlan,
    MemberView,
    group_speed,
    leader_step,
)


@dataclass(frozen=True, slots=True)
class KinematicRun:
    """Time series of a kinematic run; index i is the tick at t[i] (before its command)."""

    ids: tuple[str, ...]  # leader first, then sorted followers
    t: np.ndarray  # (K,) [s]
    poses: dict[str, np.ndarray]  # id -> (K, 3) x [m], y [m], yaw [rad]
    twists: dict[str, np.ndarray]  # id -> (K, 2) v [m/s], omega [rad/s] commanded at t[i]
    modes: dict[str, np.ndarray]  # follower id -> (K,) str
    d: dict[str, np.ndarray]  # follower id -> (K,) offset [m] (eq 14, true poses)
    l: dict[str, np.ndarray]  # noqa: E741 - the paper's symbol; follower id -> (K,) spacing [m]
    e_F: np.ndarray  # (K,) formation error [m] (eq 3, true poses, the leader's input's frame)
    e_F_measured: np.ndarray  # (K,) [m] the same in the frame of the previous period's input
    e_F_fixed: np.ndarray  # (K,) [m] eq 3 with the straight segment's Q(L)
    min_distance: np.ndarray  # (K,) [m] smallest distance between two robots
    leader_s: np.ndarray  # (K,) [m] leader's progress on its plan
    done: bool  # the leader reached the end of its plan
    slow: np.ndarray | None = None  # (K,) str: why the leader bounds its speed (group_speed)
    # (K,) [m] largest difference, over the followers, between the state carried across the
    # leader's curvature switch by eqs 9-13 and the one recomputed from the poses: offset d,
    # rho_f, rho_f * theta_f, rho_d and rho_d * theta_d; NaN on ticks without a carried state
    carry_err: np.ndarray | None = None


def simulate(
    leader_plan: LeaderPlan,
    follower_starts: Mapping[str, Pose],
    slots: Mapping[str, Slot],
    gains: Gains | Mapping[str, Gains],
    limits: Limits | Mapping[str, Limits],
    T: float,
    duration: float,
    *,
    leader_id: str = "leader",
    delayed: bool = False,
    leader_params: LeaderParams = LeaderParams(),  # noqa: B008 - frozen, immutable default
    outer_offset: float | None = None,
    stop_when_done: bool = False,
    shared_error: bool = True,
    group: GroupParams | None = None,
) -> KinematicRun:
    """Run the formation for ``duration`` [s] with control period T [s].

    gains: one Gains for all followers or one per follower id. outer_offset [m] for the
    leader's speed cap defaults to the largest |d_q|. e(F) for the Fig. 2 switch is the
    formation error of the true poses (what peers share) when ``shared_error``; otherwise each
    follower uses its own pair's share 0.5 sqrt(e(d)^2 + e(l)^2), as a follower that knows
    only its leader does. limits: one Limits for all robots or one per robot id. group: the
    leader slows for its formation (:func:`agents.trajectory.group_speed`, from the followers'
    true spacings and last commands, every report fresh); None: the fixed speed cap.
    """
    followers = tuple(sorted(follower_starts))
    ids = (leader_id, *followers)
    lims = (
        {r: limits[r] for r in ids} if isinstance(limits, Mapping) else dict.fromkeys(ids, limits)
    )
    gmap = (
        {f: gains[f] for f in followers}
        if isinstance(gains, Mapping)
        else dict.fromkeys(followers, gains)
    )
    outer = (
        max((abs(slots[f].d_q) for f in followers), default=0.0)
        if outer_offset is None
        else outer_offset
    )
    n = int(math.floor(duration / T + 1e-9)) + 1
    pose = {leader_id: leader_plan.start, **dict(follower_starts)}
    lmem = LeaderMemory.initial()
    fmem = dict.fromkeys(followers, FollowerMemory.initial())
    prev: LeaderState | None = None
    t_arr = np.zeros(n)
    P = {r: np.zeros((n, 3)) for r in ids}
    W = {r: np.zeros((n, 2)) for r in ids}
    modes = {f: np.empty(n, dtype=object) for f in followers}
    d = {f: np.zeros(n) for f in followers}
    spc = {f: np.zeros(n) for f in followers}
    e_F = np.zeros(n)
    e_F_meas = np.zeros(n)
    e_F_fix = np.zeros(n)
    dmin = np.zeros(n)
    s_arr = np.zeros(n)
    done = False
    last = n
    slow = np.empty(n, dtype=object)
    carry_err = np.full(n, np.nan)
    k_seen: float | None = None
    e_prev: float | None = None
    e_now: float | None = None
    for i in range(n):
        t = i * T
        group_fn = None
        if group is not None:
            fe0 = formation_error(
                pose, leader_id, Twist(*W[leader_id][i - 1]) if i else Twist(0, 0), slots
            )
            e_prev, e_now = e_now, fe0.e_F
            members = {
                f: MemberView(
                    slots[f],
                    lims[f],
                    0.0,
                    "ok",
                    fmem[f].mode,
                    fe0.followers[f].l - slots[f].l_q,
                    float(W[f][i - 1][0]) if i else 0.0,
                )
                for f in followers
            }

            def group_fn(k_p, v_hat, members=members, e_now=e_now, e_prev=e_prev):
                return group_speed(k_p, v_hat, lims[leader_id], members, e_now, e_prev, group)

        lout = leader_step(
            leader_plan, pose[leader_id], lmem, lims[leader_id], T, outer, leader_params, group_fn
        )
        slow[i] = None if lout.group is None else lout.group.reason
        lmem, done = lout.memory, lout.done
        state = LeaderState(pose[leader_id], lout.twist.v, lout.twist.omega, lout.curvature, t)
        fe = formation_error(pose, leader_id, lout.twist, slots)
        cmds = {leader_id: lout.twist}
        if delayed:
            seen = None if prev is None else predict_leader(prev, t)
        else:
            seen = state
        for f in followers:
            if seen is None:
                cmds[f] = Twist(0.0, 0.0)
                modes[f][i] = fmem[f].mode
            else:
                e_sw = fe.e_F if shared_error else None
                l_c = slots[f].l_q if fmem[f].l_d is None else fmem[f].l_d
                fo = follower_step(
                    pose[f], seen, slots[f], gmap[f], lims[f], fmem[f], T, e_sw, k_seen
                )
                if fo.carried is not None:
                    err = _carry_error(fo.carried, pose[f], seen, k_seen, slots[f], l_c)
                    carry_err[i] = err if np.isnan(carry_err[i]) else max(carry_err[i], err)
                fmem[f] = fo.memory
                cmds[f] = fo.twist
                modes[f][i] = fo.mode
            d[f][i] = fe.followers[f].d
            spc[f][i] = fe.followers[f].l
        t_arr[i] = t
        e_F[i] = fe.e_F
        e_F_fix[i] = fe.e_F_fixed
        moved = Twist(0.0, 0.0) if prev is None else Twist(prev.v, prev.omega)
        e_F_meas[i] = formation_error(pose, leader_id, moved, slots, matrices=False).e_F
        s_arr[i] = lout.s
        iu = np.triu_indices(len(ids), 1)
        dmin[i] = float(fe.L[iu].min()) if len(ids) > 1 else math.inf
        for r in ids:
            p = pose[r]
            P[r][i] = (p.x, p.y, p.yaw)
            W[r][i] = (cmds[r].v, cmds[r].omega)
            x, y, yaw = integrate_unicycle(p, cmds[r].v, cmds[r].omega, T)
            pose[r] = Pose(x, y, yaw)
        prev = state
        if seen is not None:
            k_seen = seen.curvature
        if stop_when_done and done:
            last = i + 1
            break
    cut = slice(0, last)
    return KinematicRun(
        ids=ids,
        t=t_arr[cut],
        poses={r: a[cut] for r, a in P.items()},
        twists={r: a[cut] for r, a in W.items()},
        modes={f: a[cut] for f, a in modes.items()},
        d={f: a[cut] for f, a in d.items()},
        l={f: a[cut] for f, a in spc.items()},
        e_F=e_F[cut],
        e_F_measured=e_F_meas[cut],
        e_F_fixed=e_F_fix[cut],
        min_distance=dmin[cut],
        leader_s=s_arr[cut],
        done=done,
        slow=slow[cut],
        carry_err=carry_err[cut],
    )


def _carry_error(c, ego: Pose, leader: LeaderState, k_old: float, slot: Slot, l_d: float) -> float:
    """[m] the state carried by eqs 9-13 against the new frame's polar coordinates recomputed
    from the poses: the follower (d, rho_f, theta_f), the leader (rho_p, theta_p) and the
    desired position of the old frame (rho_d; theta_d is eq 20 on it, as eq 12 says)."""
    from formation.agents.core import wrap_angle
    from formation.agents.geometry import formation_frame, path_coords, path_point, polar
    from formation.agents.laws import slot_sigma

    fr = formation_frame(leader.pose, leader.curvature)
    rho_f, theta_f = polar(fr, ego.x, ego.y)
    dx, dy = path_point(leader.pose, k_old, slot_sigma(k_old, slot.d_q, l_d), slot.d_q)
    rho_d, _ = polar(fr, dx, dy)
    d = path_coords(leader.pose, leader.curvature, ego.x, ego.y)[1]
    return max(
        abs(c.d - d),
        abs(c.rho_f - rho_f),
        rho_f * abs(wrap_angle(c.theta_f - theta_f)),
        abs(c.rho_p - fr.rho_p),
        fr.rho_p * abs(wrap_angle(c.theta_p - fr.theta_p)),
        abs(c.rho_d - rho_d),
    )


def settle_time(t: np.ndarray, ok: np.ndarray) -> float:
    """First time [s] from which ``ok`` holds to the end of the run (inf if it never settles)."""
    bad = np.flatnonzero(~np.asarray(ok, dtype=bool))
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == len(t) - 1:
        return math.inf
    return float(t[bad[-1] + 1])


def paper_triangle_starts() -> dict[str, Pose]:
    """The Sec. 4 start poses from formation coordinates (rho, theta, lambda), O at (0, 0).

    Leader (12, 0.5 pi, 0) -> (0, 12) heading east; f1 (7, 0.6 pi, 0.8 pi); f2 (22, 0.55 pi,
    0.5 pi). Returns all three, keyed "leader", "f1", "f2".
    """

    def from_polar(rho: float, theta: float, lam: float) -> Pose:
        return Pose(rho * math.cos(theta), rho * math.sin(theta), lam)

    return {
        "leader": from_polar(12.0, 0.5 * math.pi, 0.0),
        "f1": from_polar(7.0, 0.6 * math.pi, 0.8 * math.pi),
        "f2": from_polar(22.0, 0.55 * math.pi, 0.5 * math.pi),
    }

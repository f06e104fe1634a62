"""The built-in laws, each a class of the law API (:mod:`formation.agents.api`) registered in
:mod:`formation.agents.registry`, each a thin shell that keeps its memory and calls the pure
function it wraps:

- ``paper`` (follower): :class:`PaperFollower`, the paper's scheme (Sec. 3.3, Fig. 2: OTR or
  SDR by the formation error) by :func:`agents.laws.follower_step`, in the form ``[control]
  laws`` names ("pursuit" or "printed");
- ``desai`` and ``gradient`` (followers): the baselines of :mod:`agents.baselines`;
- ``paper`` (leader): :class:`PaperLeader`, the leader's law (Sec. 3.1, eqs 4-8) with the
  group speed (:func:`agents.trajectory.leader_step`, :func:`agents.trajectory.group_speed`).

Pure (no I/O) but for one warning of :class:`PaperFollower`'s check of eqs 9-13.
"""

from __future__ import annotations

import logging

from formation.agents import baselines, trajectory
from formation.agents import laws as paper_laws
from formation.agents.api import Command, GroupBounds, Observation, Setup
from formation.agents.registry import register

log = logging.getLogger("formation.agent")


@register("paper")
class PaperFollower:
    """The paper's follower law (Fig. 2 switching OTR and SDR; eqs 9-21).

    Its ``info`` holds the status's formation coordinates (d, l, e_d, e_l: eqs 2 and 14 with
    the offset carried across a curvature switch by eqs 9-13). ``carried`` counts the
    switches carried and the largest gap between the carried offset and the poses' (a check
    the agent reports at its end).
    """

    status_e_F_source = True  # the status says which e(F) Fig. 2 switched on

    def __init__(self, setup: Setup) -> None:
        self.robot = setup.robot
        self.gains = setup.gains
        self.limits = setup.limits
        self.T = setup.T
        self.memory = paper_laws.FollowerMemory.initial()
        self.k_held: float | None = None  # curvature of the leader state used last
        self.carried = (0, 0.0)  # (switches carried by eqs 9-13, largest |d - d(poses)|)

    def step(self, obs: Observation) -> Command:
        ego, est = obs.pose, obs.leader
        out = paper_laws.follower_step(
            ego, est, obs.slot, self.gains, self.limits, self.memory, self.T, obs.e_F, self.k_held
        )
        self.memory = out.memory
        self.k_held = est.curvature
        if out.carried is not None:
            self._check_carried(out.carried.d, ego, est)
        info = {"d": out.d, "l": out.l, "e_d": out.e_d, "e_l": out.e_l}
        return Command(out.twist.v, out.twist.omega, info=info, mode=out.mode)

    def _check_carried(self, d_carried: float, ego, est) -> None:
        """Eqs 9-13 in the loop: the offset carried across the switch against the poses."""
        from formation.agents.geometry import offset

        err = abs(d_carried - offset(est.pose, est.curvature, (ego.x, ego.y)))
        self.carried = (self.carried[0] + 1, max(self.carried[1], err))
        if err > 1e-6:
            log.warning("%s: eqs 9-13 carried d off the poses by %.3g m", self.robot, err)


@register("desai")
class DesaiFollower:
    """Desai's l-psi controller (:func:`agents.baselines.desai_step`)."""

    def __init__(self, setup: Setup) -> None:
        self.limits, self.T = setup.limits, setup.T
        # Desai's law is continuous-time, held here for one control period T: its heading loop
        # gain per period, v T / d for the offset point d, must stay below about 1 or the held
        # command overshoots every period (measured on paper-triangle, T = 1 s: d = 0.3 m
        # never converges, d = v_max T at 101 s).
        self.gains = baselines.DesaiGains(
            d=max(baselines.DesaiGains().d, setup.limits.v_max * setup.T)
        )

    def step(self, obs: Observation) -> Command:
        twist = baselines.desai_step(
            obs.pose, obs.leader, obs.slot, self.gains, self.limits, self.T
        )
        return Command(twist.v, twist.omega, mode="DESAI")


@register("gradient")
class GradientFollower:
    """The distance-based formation gradient law (:func:`agents.baselines.gradient_step`) on
    the peers heard within ``stop_after``."""

    def __init__(self, setup: Setup) -> None:
        self.leader, self.limits, self.T = setup.leader, setup.limits, setup.T
        self.stop_after = setup.stop_after
        self.gains = baselines.GradientGains()

    def step(self, obs: Observation) -> Command:
        peers = {pid: p.pose for pid, p in obs.peers.items() if p.age <= self.stop_after}
        twist = baselines.gradient_step(
            obs.pose,
            obs.robot,
            obs.leader,
            peers,
            obs.slots,
            self.leader,
            self.gains,
            self.limits,
            self.T,
        )
        return Command(twist.v, twist.omega, mode="GRADIENT")


@register("paper", role="leader")
class PaperLeader:
    """The leader's law: its plan followed at eq 4's speed, smoothed by eq 5, bounded by what
    its formation can hold and by its followers' reports (the group speed, Sec. 2).

    ``info["s"]`` is the arc length reached on the plan [m] (the sensed shape, agents.passage,
    looks ahead from it).
    """

    def __init__(self, setup: Setup) -> None:
        if setup.plan is None:
            raise ValueError("the leader's law needs a plan (Setup.plan)")
        self.plan = setup.plan
        self.limits, self.T = setup.limits, setup.T
        self.limits_of = setup.limits_of
        self.params = trajectory.LeaderParams(v_p_max=setup.v_path)
        self.group_params = trajectory.GroupParams(
            stale_after=setup.stale_after,
            # a follower unheard for slow_after is slowing down by its own degradation
            stop_after=setup.slow_after,
            e_2=setup.gains.e_2,
        )
        self.memory = trajectory.LeaderMemory.initial()
        self.e_F_prev: float | None = None

    def members(self, obs: Observation) -> dict[str, trajectory.MemberView]:
        """What the leader holds of each follower (never heard: as old as the run)."""
        out = {}
        for fid, slot in obs.slots.items():
            rep, peer = obs.reports.get(fid), obs.peers.get(fid)
            out[fid] = trajectory.MemberView(
                slot=slot,
                limits=self.limits_of[fid],
                age=obs.t if rep is None else rep.age,
                degraded="ok" if rep is None else rep.degraded,
                mode="WAIT" if rep is None else rep.mode,
                lag=0.0 if rep is None or rep.l is None else rep.l - slot.l_q,
                v=0.0 if peer is None else peer.v,
            )
        return out

    def step(self, obs: Observation) -> Command:
        outer = max((abs(s.d_q) for s in obs.slots.values()), default=0.0)
        members = self.members(obs)
        e_F, e_prev = obs.e_F, self.e_F_prev
        self.e_F_prev = e_F

        def group(k_p: float, v_hat: float) -> trajectory.GroupSpeed:
            return trajectory.group_speed(
                k_p, v_hat, self.limits, members, e_F, e_prev, self.group_params
            )

        out = trajectory.leader_step(
            self.plan, obs.pose, self.memory, self.limits, self.T, outer, self.params, group
        )
        self.memory = out.memory
        g = out.group  # None: the end of the plan
        bounds = (
            GroupBounds(0.0, 0.0, "stopped", 0.0)
            if g is None
            else GroupBounds(g.v_cap, g.v_slow, g.reason, g.factor)
        )
        return Command(
            out.twist.v,
            out.twist.omega,
            info={"s": out.memory.s},
            mode="LEAD",
            curvature=out.curvature,
            group=bounds,
        )

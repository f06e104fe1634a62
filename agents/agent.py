"""The robot process: inputs -> observation -> law -> command, one process per robot.

Each control tick the world publishes the measured poses (``clock``). An agent answers every
tick with one output on ``robot/<id>/out`` (protocol.bundle): its state for its peers, its
command for the world and its status for the log; the leader's also holds its leader state
and, at the start and on every shape change, the formation spec.

The rooms of a robot process:

- :mod:`formation.agents.engine`: the tick engine (a tick's arrival, the wait for the previous
  tick's peer messages, the forced step; its threading rules);
- :mod:`formation.agents.peers`: the knowledge of peers (held messages, the fault model, the
  newest state of each);
- this module: the :class:`Agent` (what it knows -> the law's :class:`Observation`, the law
  chosen through :mod:`formation.agents.registry`, then the stages every law goes through),
  :func:`outputs` (one tick's output) and :func:`main` (the process: handshake, main thread).

Robots that survive a bad network (issue: fault injection), around any law:
- delay compensation: the held leader state is predicted forward along its arc to the present
  (exact for the paper's piecewise-constant (v, omega) between curvature switches);
- degradation by the age of the leader state: ``ok`` -> ``stale`` (keep predicting) ->
  ``slow`` (speed scaled down linearly) -> ``stop``;
- a short-range safety layer (agents.safety) that slows or stops a robot heading into a near
  peer.

A law that raises or returns a bad command ends the process with :data:`EXIT_LAW` and, as the
last line of its log, :attr:`LawFailure.line` (docs/laws.md).

This module imports neither pymunk, mcap nor plotting (an agent process stays small).
"""

from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
import types
from dataclasses import dataclass

from formation.agents import engine, registry
from formation.agents.api import Command, GroupBounds, Observation, Report, Setup
from formation.agents.core import LeaderState, Limits, Pose, Slot, Twist
from formation.agents.engine import SCAN_HOLD, Runner  # noqa: F401 - the engine's, re-exported
from formation.agents.faults import FaultsConfig
from formation.agents.geometry import integrate_unicycle
from formation.agents.guard import COORDS, EXIT_LAW, LawFailure, command_fault
from formation.agents.peers import (  # noqa: F401 - re-exported for the tools and tests
    _FROM_FOLLOWER,
    _FROM_LEADER,
    _FROM_PEER,
    NEIGHBOURS,
    Knowledge,
    Peers,
    PeerView,
    process_down,
)
from formation.agents.safety import hold_time, safety_filter
from formation.protocol import bundle, keys, messages
from formation.protocol.session import direct, lossless

log = logging.getLogger("formation.agent")

HELLO_PERIOD = engine.HELLO_PERIOD


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """What an agent process needs besides its zenoh session."""

    scenario: object  # world.scenario.Scenario (kept untyped: no import cycle at module level)
    robot: str
    run_id: str
    wait_peers: float = 2.0  # [s wall] bound on waiting for the previous tick's peer messages
    idle_timeout: float = 120.0  # [s wall] exit if no tick (or no hello) arrives for this long


@dataclass(slots=True)
class Counters:
    """Message counters reported in every status."""

    received: int = 0
    dropped: int = 0
    invalid: int = 0
    sent: int = 0
    safety_acts: int = 0
    late: int = 0  # ticks at which the wait for a peer's previous-tick message timed out
    rejected: int = 0  # valid messages their key's owner may not send (protocol.wire)


def degrade_level(age: float, faults: FaultsConfig) -> str:
    """The degradation level for a leader state of this age [s]."""
    if age <= faults.stale_after:
        return "ok"
    if age <= faults.slow_after:
        return "stale"
    if age <= faults.stop_after:
        return "slow"
    return "stop"


def degrade(twist: Twist, age: float, faults: FaultsConfig) -> tuple[Twist, str]:
    """Scale a command by the leader state's age: keep, then slow linearly, then stop."""
    level = degrade_level(age, faults)
    if level in ("ok", "stale"):
        return twist, level
    if level == "stop":
        return Twist(0.0, 0.0), level
    span = max(faults.stop_after - faults.slow_after, 1e-9)
    scale = max(0.0, 1.0 - (age - faults.slow_after) / span)
    return Twist(twist.v * scale, twist.omega * scale), level


class Agent:
    """One robot's mind: what it knows, its law, and the stages around the law."""

    def __init__(self, cfg: AgentConfig) -> None:
        from formation.agents import trajectory

        sc = cfg.scenario
        self.cfg = cfg
        self.sc = sc
        self.id = cfg.robot
        self.spec = sc.robot(cfg.robot)
        self.is_leader = self.spec.role == "leader"
        self.limits: Limits = self.spec.limits
        self.T = sc.control_period
        self.faults: FaultsConfig = sc.faults
        self.hold = hold_time(self.T, self.faults.command_timeout)  # [s] the safety layer's
        self._last_twist = (0.0, 0.0)  # the last command (v, omega), as its state tells peers
        self.counters = Counters()
        # this tick's range scan from the world (protocol.messages.Scan); None without a
        # scanner, or when the scan of this tick did not come
        self.scan: messages.Scan | None = None
        self.scans = 0  # ticks answered with their scan
        self.robots = frozenset(r.id for r in sc.robots)
        from formation.protocol import wire

        self.ticks = wire.Ticks(T=self.T, K=wire.last_tick(sc.duration, self.T))
        self.peers = Peers(sc, self.id, self.counters, self.ticks)
        self.next_change = 0
        self.plan = plan_from_path(trajectory, sc.path, self.spec.start) if self.is_leader else None
        self.law_name = registry.law_name(sc, self.id)
        self.mode_label = registry.label(self.law_name)
        self.setup = Setup(
            robot=self.id,
            role=self.spec.role,
            leader=sc.leader,
            T=self.T,
            limits=self.limits,
            gains=sc.control,
            seed=sc.seed,
            stale_after=self.faults.stale_after,
            slow_after=self.faults.slow_after,
            stop_after=self.faults.stop_after,
            limits_of=types.MappingProxyType({r.id: r.limits for r in sc.robots}),
            plan=self.plan,
            v_path=sc.path.v_max if self.is_leader else None,
        )
        try:
            self.law = registry.build(self.law_name, self.spec.role, self.setup)
        except Exception as exc:  # noqa: BLE001 - the law's own failure, reported in one line
            raise LawFailure(self.id, self.law_name, None, None, exc) from exc
        if self.is_leader:
            self._lead_prev = Twist(0.0, 0.0)  # the law's last command (v, v k) for eq 3
            self._curvature = 0.0  # [1/m] published with the leader state
            self._progress = 0.0  # [m] the law's info["s"]: its arc length on the plan
            self._group_msg: messages.GroupStateMsg | None = None
            self._reason = "free"
            self._init_passage(sc)

    # -- what the peers' module holds (the names the tools and tests use) ------------------
    @property
    def know(self) -> Knowledge:
        return self.peers.know

    @property
    def listen(self) -> tuple[str, ...]:
        """The peers this robot listens to (agents.peers.listened)."""
        return self.peers.listen

    @listen.setter
    def listen(self, ids: tuple[str, ...]) -> None:
        self.peers.listen = tuple(ids)

    @property
    def pending(self) -> dict:
        return self.peers.pending

    def absorb(self, frames, src: str) -> None:
        self.peers.absorb(frames, src)

    def take_due(self, t: float, k: int) -> None:
        self.peers.take_due(t, k)

    def others_now(self, t: float) -> dict[str, Pose]:
        return self.peers.others_now(t)

    # -- deciding --------------------------------------------------------------------------
    def decide(self, k: int, t: float, ego: Pose) -> tuple[Twist, dict]:
        """The command for this tick and the status fields."""
        if self.is_leader:
            return self._decide_leader(k, t, ego)
        return self._decide_follower(k, t, ego)

    def _observe(self, k: int, t: float, ego: Pose, **what) -> Observation:
        return Observation(
            robot=self.id,
            k=k,
            t=t,
            T=self.T,
            pose=ego,
            limits=self.limits,
            slots=types.MappingProxyType(self.know.slots),
            peers=self.peers.observed(t),
            **what,
        )

    def _step_law(self, obs: Observation) -> Command:
        """The law's step; a raise or a bad command is a :class:`LawFailure` (the traceback
        in this robot's log)."""
        try:
            cmd = self.law.step(obs)
        except Exception as exc:  # noqa: BLE001 - any failure of the law ends the run
            raise LawFailure(self.id, self.law_name, obs.k, obs.t, exc) from exc
        why = command_fault(cmd)
        if why is not None:
            raise LawFailure(self.id, self.law_name, obs.k, obs.t, ValueError(why))
        return cmd

    def _decide_leader(self, k: int, t: float, ego: Pose) -> tuple[Twist, dict]:
        """The leader's period (its law: the paper's, Sec. 3.1, eqs 4-5, slowing for what its
        followers report), then the safety layer; the group state it publishes."""
        e_F = self._leader_error(t, ego)
        know = self.know
        reports = {
            fid: Report(t - st.t, st.mode, st.degraded, st.l) for fid, st in know.status.items()
        }
        cmd = self._step_law(
            self._observe(
                k, t, ego, slot=None, leader=None, leader_age=None, e_F=e_F, reports=reports
            )
        )
        curvature = cmd.curvature
        if curvature is None:
            curvature = cmd.omega / cmd.v if cmd.v != 0.0 else 0.0
        self._lead_prev = Twist(cmd.v, cmd.v * curvature)
        self._curvature = curvature
        info = dict(cmd.info)
        self._progress = info.get("s", self._progress)
        g = cmd.group
        if g is None:  # a law that bounds nothing: free at its own speed
            v = min(max(cmd.v, 0.0), messages.SPEED_MAX)
            g = GroupBounds(v, v, "free", 1.0)
        stale = self.faults.stale_after
        heard = sum(1 for fid in know.slots if fid in reports and reports[fid].age <= stale)
        self._group_msg = messages.GroupStateMsg(
            src=self.id,
            k=int(round(t / self.T)),
            t=t,
            e_F=e_F,
            v_cap=g.v_cap,
            v_slow=g.v_slow,
            reason=g.reason,
            factor=min(max(g.factor, 0.0), 1.0),
            heard=heard,
        )
        if g.reason != self._reason:
            log.info("%s: t=%.1f group speed %s (x%.2f)", self.id, t, g.reason, g.factor)
            self._reason = g.reason
        coords = [info.pop(c, 0.0) for c in COORDS]
        status = {
            "mode": cmd.mode or "LEAD",
            **dict(zip(COORDS, coords, strict=True)),
            "e_F": e_F,
            "leader_age": 0.0,
            "degraded": "ok",
            "info": info,
        }
        # the leader yields too: the safety layer's reciprocity needs both of a pair to keep to
        # their side (its law's speed, eq 5's memory, is the law's, not the layer's)
        return self._safe(t, ego, Twist(cmd.v, cmd.omega)), status

    def _leader_error(self, t: float, ego: Pose) -> float | None:
        """e(F) of eq 3 from the followers' states predicted to t (None unless every follower
        is fresh), with the leader's last command as its motion."""
        from formation.agents.geometry import formation_error

        know = self.know
        poses = {self.id: ego}
        for fid in know.slots:
            pv = know.peers.get(fid)
            if pv is None or t - pv.t > self.faults.stale_after:
                return None
            poses[fid] = Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, t - pv.t))
        if not know.slots:
            return None
        return formation_error(poses, self.id, self._lead_prev, know.slots, matrices=False).e_F

    def _decide_follower(self, k: int, t: float, ego: Pose) -> tuple[Twist, dict]:
        lead = self.know.leader
        slot = self.know.slots.get(self.id)
        if lead is None or slot is None:
            status = {
                "mode": "WAIT",
                "d": None,
                "l": None,
                "e_d": None,
                "e_l": None,
                "e_F": None,
                "leader_age": None,
                "degraded": "stop" if t > self.faults.stop_after else "ok",
            }
            return Twist(0.0, 0.0), status
        age = t - lead.t
        est = self._predict(lead, t) if self.faults.compensation else lead
        # Fig. 2's e(F): the formation's from the leader, or the pair's fallback (None)
        e_F = self._formation_error(t)
        obs = self._observe(k, t, ego, slot=slot, leader=est, leader_age=age, e_F=e_F)
        cmd = self._step_law(obs)
        info = dict(cmd.info)
        coords = [info.pop(c, None) for c in COORDS]
        if None in coords:  # eq 2 from the leader state, for a law that does not say
            from formation.agents.geometry import offset

            d = offset(est.pose, est.curvature, (ego.x, ego.y))
            l = math.hypot(ego.x - est.pose.x, ego.y - est.pose.y)  # noqa: E741
            mine = (d, l, abs(d - slot.d_q), abs(l - slot.l_q))
            coords = [m if c is None else c for c, m in zip(coords, mine, strict=True)]
        d, l, e_d, e_l = coords  # noqa: E741
        mode = cmd.mode or self.mode_label
        twist, level = degrade(Twist(cmd.v, cmd.omega), age, self.faults)
        if level == "stop":
            mode = "STOP"
        twist = self._safe(t, ego, twist)
        e_F_source = None
        if getattr(self.law, "status_e_F_source", False):
            e_F_source = "pair" if e_F is None else "formation"
        status = {
            "mode": mode,
            "d": d,
            "l": l,
            "e_d": e_d,
            "e_l": e_l,
            "e_F": math.hypot(e_d, e_l) / 2.0,
            "leader_age": age,
            "degraded": level,
            "e_F_source": e_F_source,
            "info": info,
        }
        return twist, status

    def _safe(self, t: float, ego: Pose, twist: Twist) -> Twist:
        """The command through the safety layer (:func:`safety_filter`: the period T, a held
        command's hold time, this robot's last command for the shares), every action counted."""
        others = self.others_now(t)
        heard = self.know.peers
        if self.faults.compensation:  # along the last command no longer than the world holds it
            others = {
                pid: Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, min(t - pv.t, self.hold)))
                for pid, pv in ((pid, heard[pid]) for pid in others)
            }
        motion = {pid: (pv.v, pv.omega) for pid, pv in heard.items() if pid in others}
        twist, acted = safety_filter(
            ego,
            twist,
            others,
            self.sc.safety_distance,
            T=self.T,
            motion=motion,
            own=self._last_twist,
            hold=self.hold,
            limits=self.limits,
            ages={pid: t - heard[pid].t for pid in others},
            speeds={pid: self.sc.robot(pid).limits.v_wheel_max for pid in others},
        )
        if acted:
            self.counters.safety_acts += 1
        finite = math.isfinite(twist.v) and math.isfinite(twist.omega)  # else outputs() stops
        self._last_twist = (twist.v, twist.omega) if finite else (0.0, 0.0)  # as peers hold it
        return twist

    def _formation_error(self, t: float) -> float | None:
        """Fig. 2's e(F): the formation's, as the leader aggregates and publishes it, while
        fresh; None (the follower's own pair) otherwise, which the log says on each change."""
        g = self.know.group
        e_F = None
        if g is not None and g.e_F is not None and t - g.t <= self.faults.stale_after:
            e_F = g.e_F
        source = "pair" if e_F is None else "formation"
        if source != getattr(self, "_e_F_source", None):
            log.info("%s: t=%.1f Fig. 2 switches on the %s e(F)", self.id, t, source)
            self._e_F_source = source
        return e_F

    def _predict(self, lead: LeaderState, t: float) -> LeaderState:
        from formation.agents.geometry import predict_leader

        return predict_leader(lead, t)

    def _init_passage(self, sc) -> None:
        """The sensed shape ([formation.sensed], agents.passage): its parameters and memory,
        and the shape in force at the start (the written one scaled to d_max)."""
        from formation.agents import passage

        self.passage_out = None
        sensed = sc.formation.sensed
        if sensed is None:
            self.passage = None
            return
        self._passage = passage
        self.base_slots = dict(sc.formation.followers)
        params = passage.PassageParams(
            d_min=sensed.d_min,
            d_max=sensed.d_max,
            margin=sensed.margin,
            radius=max(r.limits.radius for r in sc.robots),
            look_ahead=sensed.look_ahead,
            step=sensed.step,
            widen=sensed.widen,
            hold=sensed.hold,
            cell=sensed.cell,
            confirm=sensed.confirm,
        )
        rear = passage.rear_extent(self.base_slots, params)
        self.passage = passage.PassageParams(**{**_fields(params), "rear": rear})
        self.passage_mem = passage.PassageMemory.initial(self.passage)
        self.know.slots = passage.scaled_slots(self.base_slots, self.passage.d_max)

    def _sensed_due(self, t: float, ego: Pose) -> dict[str, Slot] | None:
        """The leader's sensed shape change at t (agents.passage), from this tick's scan."""
        p = self._passage
        peers = [(q.x, q.y) for q in self.others_now(t).values()]
        out = p.sense_passage(
            self.scan,
            ego,
            self.plan,
            self._progress,
            self.base_slots,
            self.passage,
            self.passage_mem,
            peers,
        )
        self.passage_mem, self.passage_out = out.memory, out
        if not out.changed:
            return None
        log.info(
            "%s: t=%.1f sensed width %.2f m (left %.2f, right %.2f): outer offset %.2f m",
            self.id,
            t,
            out.width,
            out.left,
            out.right,
            out.offset,
        )
        return p.scaled_slots(self.base_slots, out.offset)

    def spec_due(self, t: float, ego: Pose | None = None) -> dict[str, Slot] | None:
        """The leader's shape change that takes effect at t, if any: sensed from this tick's
        scan where the scenario says so (ego: the leader's measured pose), else scheduled."""
        if self.passage is not None and ego is not None:
            return self._sensed_due(t, ego)
        changes = self.sc.formation.changes
        new = None
        while self.next_change < len(changes) and changes[self.next_change].t <= t + 1e-9:
            new = dict(changes[self.next_change].followers)
            self.next_change += 1
        return new


def _fields(obj) -> dict:
    return {f: getattr(obj, f) for f in obj.__slots__}


def plan_from_path(trajectory, path, start: Pose):
    """The leader's plan from the scenario's path: a curvature schedule, or fitted waypoints."""
    if path.schedule:
        segs = [trajectory.ArcSegment(a.length, a.k) for a in path.schedule]
        return trajectory.LeaderPlan.from_schedule(start, segs)
    return trajectory.LeaderPlan.from_waypoints(start, path.waypoints, path.k_max)


def outputs(agent: Agent, pubs: dict, tick: messages.Tick, ego: Pose) -> list:
    """Decide tick ``tick`` and build what to publish: one output (protocol.bundle) with,
    in order, the spec when due, the states peers need, the command the world waits for and
    the status; then the fault events the injector logged, each on the fault key."""
    me, k, t = agent.id, tick.k, tick.t
    frames = []
    if agent.is_leader:
        change = agent.spec_due(t, ego)
        if k == 0 or change is not None:
            if change is not None:
                agent.know.slots = change
            spec = messages.FormationSpecMsg(
                t=t,
                leader=me,
                followers={f: (s.d_q, s.l_q) for f, s in agent.know.slots.items()},
            )
            frames.append(spec.encode())
    twist, status = agent.decide(k, t, ego)
    if not (math.isfinite(twist.v) and math.isfinite(twist.omega)):
        log.error("%s: t=%.2f non-finite command %s; stopping", me, t, twist)
        twist = Twist(0.0, 0.0)
        status = {**status, "mode": "STOP", "degraded": "stop"}
    status = {
        f: (None if isinstance(v, float) and not math.isfinite(v) else v) for f, v in status.items()
    }
    # the fields a leader state and a peer state share
    moving = dict(src=me, k=k, t=t, x=ego.x, y=ego.y, yaw=ego.yaw, v=twist.v, omega=twist.omega)
    if agent.is_leader:
        leader = messages.LeaderStateMsg(**moving, curvature=agent._curvature)
        frames.append(leader.encode(check=False))
        if agent._group_msg is not None:
            frames.append(agent._group_msg.encode())
        out = agent.passage_out
        if out is not None and math.isfinite(out.width):
            passage = messages.PassageMsg(
                src=me,
                k=k,
                t=t,
                width=out.width,
                left=out.left,
                right=out.right,
                offset=out.offset,
            )
            frames.append(passage.encode())
    frames.append(messages.PeerState(**moving).encode(check=False))
    cmd = messages.Command(src=me, k=k, t=t, v=twist.v, omega=twist.omega)
    frames.append(cmd.encode(check=False))
    # the faults of the links into this robot, in its own output (protocol.wire: dst = the
    # key's robot); what does not fit goes with the next tick's
    room = bundle.MAX_FRAMES - len(frames) - 1
    held = agent.peers.fault_events
    faults, agent.peers.fault_events = held[:room], held[room:]
    frames.extend(ev.encode() for ev in faults)
    c = agent.counters
    c.sent += len(frames) + 1  # messages, the status included
    report = messages.AgentStatus(
        src=me,
        k=k,
        t=t,
        received=c.received,
        dropped=c.dropped,
        invalid=c.invalid,
        safety_acts=c.safety_acts,
        sent=c.sent,
        rejected=c.rejected,
        compensation=agent.faults.compensation and not agent.is_leader,
        **status,
    )
    frames.append(report.encode(check=False))
    return [(pubs["out"], bundle.pack(frames))]


def _world_absent(session, world_key: str) -> bool:
    """Whether no liveliness token is on the world's key (asked, not inferred from a
    deletion: that may be another session's token on the same key)."""
    for reply in session.liveliness().get(world_key, timeout=1.0):
        if reply.ok is not None:
            return False
    return True


def main(cfg: AgentConfig, session) -> int:
    """Run one robot until the world has ended the run, SIGINT/SIGTERM, or no tick for
    idle_timeout.

    The world's "end" event is information, not a command (issue 17: anyone who can put on
    its key could send one): the agent leaves when the world said so and the world's
    liveliness token is gone, which only the world's own session can make happen.
    """
    import zenoh

    engine._DELETE = zenoh.SampleKind.DELETE
    run, me = cfg.run_id, cfg.robot
    try:
        agent = Agent(cfg)
    except LawFailure as failure:
        log.error("%s: the law could not be built", me, exc_info=failure.__cause__)
        return report_law_failure(failure)
    ended = threading.Event()  # SIGINT/SIGTERM, or the world has ended the run
    world_said_end = threading.Event()
    world_gone = threading.Event()
    world_key = keys.alive(run, "world", "world")

    def on_event(sample) -> None:
        try:
            ev = messages.WorldEvent.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if ev.kind in ("end", "abort"):
            world_said_end.set()

    def on_world_token(sample) -> None:
        if sample.kind == engine._DELETE:
            world_gone.set()
        else:
            world_gone.clear()

    def stop(signum, frame) -> None:
        ended.set()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)

    pubs = {
        # not express: it may share a write with other messages to the same link (session)
        "out": session.declare_publisher(keys.output(run, me), **lossless()),
    }
    runner = Runner(agent, lambda tick, ego: outputs(agent, pubs, tick, ego))
    # Outputs that come before the handshake ends are kept: the first tick's wait ignores
    # them, and later ticks need them.
    subs = [
        session.declare_subscriber(keys.world_event(run), direct(on_event)),
        session.liveliness().declare_subscriber(world_key, direct(on_world_token), history=True),
    ]
    for src in agent.listen:
        handler = direct(lambda sample, src=src: runner.on_output(sample, src))
        subs.append(session.declare_subscriber(keys.output(run, src), handler))
    subs.append(
        session.liveliness().declare_subscriber(keys.alive_all(run), direct(runner.on_alive))
    )
    if not engine.handshake(session, run, me, agent.listen, ended, cfg.idle_timeout, subs):
        return 3
    if agent.spec.scanner is not None:  # before the clock: a tick's scan comes before it
        subs.append(session.declare_subscriber(keys.scan(run, me), direct(runner.on_scan)))
    subs.append(session.declare_subscriber(keys.clock(run), direct(runner.on_tick)))
    token = session.liveliness().declare_token(keys.alive(run, "agent", me))
    log.info("agent %s (%s) ready in run %s", me, agent.spec.role, run)
    runner.last_tick_wall = time.monotonic()
    rc = 0
    try:
        while not ended.is_set() and not runner.stopped.is_set():
            ended.wait(0.05)
            runner.run_expired(cfg.wait_peers)
            if world_said_end.is_set() and world_gone.is_set():
                if _world_absent(session, world_key):
                    break
                world_gone.clear()  # another session's token on the world's key went
            if time.monotonic() - runner.last_tick_wall > cfg.idle_timeout:
                log.error("%s: no tick for %.0f s; leaving", me, cfg.idle_timeout)
                rc = 3
                break
    finally:
        token.undeclare()
        for s in subs:
            s.undeclare()
    if isinstance(runner.failed, LawFailure):
        return report_law_failure(runner.failed)  # its traceback logged by the engine
    if runner.failed is not None:
        log.error("%s: stopped by %r", me, runner.failed)
        return 1
    log.info("agent %s done at tick %d", me, runner.last_k)
    if agent.spec.scanner is not None:
        log.info("%s: answered %d ticks with their scan", me, agent.scans)
    carried = getattr(agent.law, "carried", None)  # the paper's follower law's check
    if carried is not None:
        n, worst = carried
        log.info(
            "%s: eqs 9-13 carried the state across %d switches, max |d - d(poses)| %.3g m",
            me,
            n,
            worst,
        )
    return rc


def report_law_failure(failure: LawFailure) -> int:
    """The end of an agent whose law failed: the one-line reason as the log's last line (the
    launcher reports it; the CLI adds nothing after it), exit :data:`EXIT_LAW`."""
    for h in logging.getLogger().handlers:
        h.flush()
    sys.stderr.write(failure.line + "\n")
    sys.stderr.flush()
    return EXIT_LAW

"""The robot process: inputs -> estimate -> law -> command, one process per robot.

Each control tick the world publishes the measured poses (``clock``). An agent answers every
tick with its command (``robot/<id>/cmd``), its state for its peers (``robot/<id>/state``) and
its status for the log (``robot/<id>/status``); the leader also publishes ``leader/state`` and,
at the start and on every shape change, ``formation/spec``.

Lockstep determinism although agents talk to each other directly: a message sent during tick k
is due no earlier than tick k+1. At tick k an agent first waits (bounded, wall clock) until it
holds the tick-(k-1) message of every live peer it listens to, then hands the messages, in a
fixed order, to its fault injector, which decides in simulated time what is delivered. Arrival
races between processes therefore never change a run; only a wall-clock deadline firing can.

Robots that survive a bad network (issue: fault injection):
- delay compensation: the held leader state is predicted forward along its arc to the present
  (exact for the paper's piecewise-constant (v, omega) between curvature switches);
- degradation by the age of the leader state: ``ok`` -> ``stale`` (keep predicting) ->
  ``slow`` (speed scaled down linearly) -> ``stop``;
- a short-range safety layer that slows or stops a robot heading into a near peer.

This module imports neither pymunk, mcap nor plotting (an agent process stays small).
"""

from __future__ import annotations

import logging
import math
import queue
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

from agents.core import LeaderState, Limits, Pose, Slot, Twist, wrap_angle
from agents.geometry import integrate_unicycle
from protocol import keys, messages
from protocol.faults import FaultInjector, FaultsConfig

log = logging.getLogger("formation.agent")

SAFETY_RADIUS = 1.2  # [m] centre distance under which a robot may not close in on a peer
SAFETY_SLOW = 2.0  # [m] centre distance under which closing speed is scaled down
NEIGHBOURS = 3  # followers whose state a follower listens to (nearest slots)
HELLO_PERIOD = 0.05  # [s wall] between two hello requests (and answers) of one agent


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


class Inbox:
    """Messages handed over from zenoh callbacks to the control thread."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._ticks: list[bytes] = []
        self._peer: list[bytes] = []
        self._gone: set[str] = set()
        self._back: set[str] = set()
        self.stop = False

    def on_tick(self, sample) -> None:
        with self._cond:
            self._ticks.append(sample.payload.to_bytes())
            self._cond.notify()

    def on_peer(self, sample) -> None:
        with self._cond:
            self._peer.append(sample.payload.to_bytes())
            self._cond.notify()

    def on_alive(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 2 or parts[-2] != "agent":
            return
        ident = parts[-1]
        with self._cond:
            if sample.kind == _DELETE:
                self._gone.add(ident)
            else:
                self._gone.discard(ident)
            self._cond.notify()

    def wake(self) -> None:
        with self._cond:
            self.stop = True
            self._cond.notify_all()

    def wait_tick(self, timeout: float) -> list[bytes]:
        """Every tick payload received so far (the caller keeps the newest valid one)."""
        with self._cond:
            if not self._ticks and not self.stop:
                self._cond.wait(timeout)
            ticks, self._ticks = self._ticks, []
            return ticks

    def take_peer(self, timeout: float) -> list[bytes]:
        with self._cond:
            if not self._peer and timeout > 0 and not self.stop:
                self._cond.wait(timeout)
            got, self._peer = self._peer, []
            return got

    def gone(self) -> set[str]:
        with self._cond:
            return set(self._gone)


_DELETE = None  # zenoh.SampleKind.DELETE, bound in main() (zenoh is imported lazily)


def process_down(faults: FaultsConfig, robot: str, t: float) -> bool:
    """Whether a scheduled process fault has ``robot`` down (killed or frozen) at sim time t."""
    for f in faults.processes:
        if f.robot == robot and f.at <= t and (f.until is None or t < f.until):
            return True
    return False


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


def safety_filter(
    ego: Pose, twist: Twist, others: Mapping[str, Pose], radius: float = SAFETY_RADIUS
) -> tuple[Twist, bool]:
    """Short-range collision avoidance: never close in on a peer nearer than ``radius``.

    Only the forward speed is limited (the heading law keeps its intent); a peer behind the
    robot never stops it. Returns the filtered command and whether the layer acted.
    """
    v = twist.v
    acted = False
    for p in others.values():
        dx, dy = p.x - ego.x, p.y - ego.y
        dist = math.hypot(dx, dy)
        if dist >= SAFETY_SLOW or dist == 0.0:
            continue
        # closing rate per unit forward speed: cosine of the bearing of the peer
        closing = math.cos(wrap_angle(math.atan2(dy, dx) - ego.yaw))
        if v * closing <= 0.0:
            continue
        if dist <= radius:
            v_allowed = 0.0
        else:
            v_allowed = abs(v) * (dist - radius) / (SAFETY_SLOW - radius)
        if abs(v) > v_allowed:
            v = math.copysign(v_allowed, v)
            acted = True
    if not acted:
        return twist, False
    return Twist(v, twist.omega), True


@dataclass(slots=True)
class PeerView:
    """The newest delivered state of one peer."""

    t: float
    pose: Pose
    v: float
    omega: float


@dataclass(slots=True)
class Knowledge:
    """What an agent holds from the network, in simulated time."""

    leader: LeaderState | None = None
    peers: dict[str, PeerView] = field(default_factory=dict)
    slots: dict[str, Slot] = field(default_factory=dict)
    spec_t: float = -math.inf


class Agent:
    """One robot's mind: the control law between the wire and its command."""

    def __init__(self, cfg: AgentConfig) -> None:
        from agents import laws, trajectory  # the pure control library

        self._laws = laws
        self._trajectory = trajectory
        sc = cfg.scenario
        self.cfg = cfg
        self.sc = sc
        self.id = cfg.robot
        self.spec = sc.robot(cfg.robot)
        self.is_leader = self.spec.role == "leader"
        self.limits: Limits = self.spec.limits
        self.T = sc.control_period
        self.faults: FaultsConfig = sc.faults
        self.counters = Counters()
        self.know = Knowledge(slots=dict(sc.formation.followers))
        self.injector = (
            FaultInjector(self.faults, sc.seed, self.id) if self._has_link_faults() else None
        )
        self.listen = self._listened()
        self.pending: dict[tuple[str, str, int], tuple[bytes, object]] = {}
        self.fault_events: list = []
        self._decoded: dict[int, tuple[bytes, object]] = {}
        self.next_change = 0
        if self.is_leader:
            self.plan = plan_from_path(trajectory, sc.path, self.spec.start)
            self.leader_params = trajectory.LeaderParams(v_p_max=sc.path.v_max)
            self.memory = trajectory.LeaderMemory.initial()
        else:
            self.memory = laws.FollowerMemory.initial()
            self.law = getattr(self.spec, "law", "paper")
            if self.law != "paper":
                from agents import baselines

                # Desai's law is continuous-time, held here for one control period T: its
                # heading loop gain per period, v T / d for the offset point d, must stay below
                # about 1 or the held command overshoots every period (measured on
                # paper-triangle, T = 1 s: d = 0.3 m never converges, d = v_max T at 101 s).
                self.desai_gains = baselines.DesaiGains(
                    d=max(baselines.DesaiGains().d, self.limits.v_max * self.T)
                )
                self.gradient_gains = baselines.GradientGains()

    def _has_link_faults(self) -> bool:
        return bool(self.faults.links or self.faults.partitions)

    def _listened(self) -> tuple[str, ...]:
        """The peers whose messages this agent needs each tick: its leader and its neighbours.

        Neighbours are the NEIGHBOURS followers whose slots lie nearest to this follower's
        slot in the desired shape (the peers the safety layer and the gradient law need), so
        the traffic grows with N, not N^2.
        """
        if self.is_leader:
            return ()
        from agents.geometry import slot_body_position

        slots = self.sc.formation.followers
        mine = slot_body_position(slots[self.id])
        others = [f for f in self.sc.followers if f != self.id and f in slots]
        others.sort(key=lambda f: (math.dist(mine, slot_body_position(slots[f])), f))
        return (self.sc.leader, *sorted(others[:NEIGHBOURS]))

    # -- receiving -------------------------------------------------------------------------
    def absorb(self, raws: list[bytes]) -> None:
        """Decode raw peer payloads into ``pending``; invalid ones are counted and dropped."""
        for raw in raws:
            self.counters.received += 1
            try:
                msg = messages.decode(raw)
            except messages.ProtocolError:
                self.counters.invalid += 1
                continue
            kind = _KINDS.get(type(msg))
            src = getattr(msg, "src", None) if kind != "spec" else self.sc.leader
            if kind is None or src not in self.listen:
                self.counters.dropped += 1
                continue
            # a spec is not tick-stamped: it belongs to the tick of its time
            k = msg.k if kind != "spec" else int(round(msg.t / self.T))
            if kind in ("leader", "spec") and src != self.sc.leader:
                self.counters.dropped += 1
                continue
            self.pending[(src, kind, k)] = (raw, msg)

    def expected(self, k_prev: int, t_prev: float, gone: set[str]) -> set[tuple[str, str]]:
        """The (src, kind) messages of tick k_prev this agent waits for."""
        need: set[tuple[str, str]] = set()
        if k_prev < 0:
            return need
        for src in self.listen:
            if src in gone or process_down(self.faults, src, t_prev):
                continue
            need.add((src, "leader" if src == self.sc.leader else "peer"))
        return need

    def collect(self, inbox: Inbox, k: int, t: float, first: bool = False) -> None:
        """Wait (bounded) for every expected tick-(k-1) message, then deliver what is due.

        At its first tick (the run's, or a restarted agent's) an agent holds no earlier
        message and waits for none.
        """
        need = set() if first else self.expected(k - 1, t - self.T, inbox.gone())
        deadline = time.monotonic() + self.cfg.wait_peers
        self.absorb(inbox.take_peer(0.0))
        while need:
            have = {(s, kind) for (s, kind, kk) in self.pending if kk == k - 1}
            missing = need - have
            if not missing:
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0 or inbox.stop:
                self.counters.late += 1
                log.warning(
                    "%s: tick %d: no tick-%d message from %s", self.id, k, k - 1, sorted(missing)
                )
                break
            self.absorb(inbox.take_peer(remaining))
            if not first:
                need = self.expected(k - 1, t - self.T, inbox.gone())
        ready = sorted(key for key in self.pending if key[2] < k)
        if self.injector is None:
            for key in ready:
                raw, msg = self.pending.pop(key)
                self.deliver(key[0], key[1], msg)
            return
        for key in ready:
            raw, msg = self.pending.pop(key)
            if process_down(self.faults, key[0], msg.t):
                continue
            self.injector.offer(key[0], key[1], msg.t, raw)
            self._decoded[id(raw)] = (raw, msg)
        for d in self.injector.due(t):
            kept = self._decoded.get(id(d.payload))
            if kept is not None and kept[0] is d.payload:
                msg = kept[1]
            else:
                try:
                    msg = messages.decode(d.payload)
                except messages.ProtocolError:
                    self.counters.invalid += 1
                    continue
            self.deliver(d.src, d.kind, msg)
        self._decoded.clear()
        for ev in self.injector.drain_events():
            self.fault_events.append(ev)
            if ev.kind in ("drop", "partition"):
                self.counters.dropped += 1

    def deliver(self, src: str, kind: str, msg) -> None:
        """Take a delivered message into what the agent knows (newest by send time wins)."""
        if kind == "leader":
            if self.know.leader is None or msg.t >= self.know.leader.t:
                self.know.leader = LeaderState(
                    Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega, msg.curvature, msg.t
                )
            self.know.peers[src] = PeerView(msg.t, Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega)
        elif kind == "peer":
            held = self.know.peers.get(src)
            if held is None or msg.t >= held.t:
                self.know.peers[src] = PeerView(
                    msg.t, Pose(msg.x, msg.y, msg.yaw), msg.v, msg.omega
                )
        elif kind == "spec" and msg.t >= self.know.spec_t:
            self.know.spec_t = msg.t
            self.know.slots = {
                fid: Slot(float(d), float(l)) for fid, (d, l) in msg.followers.items()
            }

    # -- deciding --------------------------------------------------------------------------
    def others_now(self, t: float) -> dict[str, Pose]:
        """Peers' poses predicted to sim time t from their last delivered states."""
        out = {}
        for pid, pv in self.know.peers.items():
            age = t - pv.t
            if age > self.faults.stop_after:
                continue
            out[pid] = (
                Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, age))
                if self.faults.compensation
                else pv.pose
            )
        return out

    def decide(self, k: int, t: float, ego: Pose) -> tuple[Twist, dict]:
        """The command for this tick and the status fields."""
        if self.is_leader:
            return self._decide_leader(t, ego)
        return self._decide_follower(t, ego)

    def _decide_leader(self, t: float, ego: Pose) -> tuple[Twist, dict]:
        outer = max((abs(s.d_q) for s in self.know.slots.values()), default=0.0)
        out = self._trajectory.leader_step(
            self.plan, ego, self.memory, self.limits, self.T, outer, self.leader_params
        )
        self.memory = out.memory
        self._curvature = out.curvature
        status = {
            "mode": "LEAD",
            "d": 0.0,
            "l": 0.0,
            "e_d": 0.0,
            "e_l": 0.0,
            "e_F": 0.0,
            "leader_age": 0.0,
            "degraded": "ok",
        }
        return out.twist, status

    def _decide_follower(self, t: float, ego: Pose) -> tuple[Twist, dict]:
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
        if self.law == "paper":
            out = self._laws.follower_step(
                ego, est, slot, self.sc.control, self.limits, self.memory, self.T
            )
            self.memory = out.memory
            twist, mode = out.twist, out.mode
            d, l, e_d, e_l = out.d, out.l, out.e_d, out.e_l
        else:
            twist, mode, d, l, e_d, e_l = self._baseline(ego, est, slot, t)
        twist, level = degrade(twist, age, self.faults)
        if level == "stop":
            mode = "STOP"
        others = self.others_now(t)
        twist, acted = safety_filter(ego, twist, others)
        if acted:
            self.counters.safety_acts += 1
        status = {
            "mode": mode,
            "d": d,
            "l": l,
            "e_d": e_d,
            "e_l": e_l,
            "e_F": math.hypot(e_d, e_l) / 2.0,
            "leader_age": age,
            "degraded": level,
        }
        return twist, status

    def _predict(self, lead: LeaderState, t: float) -> LeaderState:
        from agents.geometry import predict_leader

        return predict_leader(lead, t)

    def _baseline(self, ego: Pose, lead: LeaderState, slot: Slot, t: float):
        from agents import baselines
        from agents.geometry import offset

        if self.law == "desai":
            twist = baselines.desai_step(ego, lead, slot, self.desai_gains, self.limits, self.T)
        else:
            peers = {pid: p for pid, p in self.others_now(t).items() if pid != self.sc.leader}
            twist = baselines.gradient_step(
                ego,
                self.id,
                lead,
                peers,
                self.know.slots,
                self.sc.leader,
                self.gradient_gains,
                self.limits,
                self.T,
            )
        d = offset(lead.pose, lead.curvature, (ego.x, ego.y))
        l = math.hypot(ego.x - lead.pose.x, ego.y - lead.pose.y)
        return twist, self.law.upper(), d, l, abs(d - slot.d_q), abs(l - slot.l_q)

    def spec_due(self, t: float) -> dict[str, Slot] | None:
        """The leader's scheduled shape change that takes effect at t, if any."""
        changes = self.sc.formation.changes
        new = None
        while self.next_change < len(changes) and changes[self.next_change].t <= t + 1e-9:
            new = dict(changes[self.next_change].followers)
            self.next_change += 1
        return new


def plan_from_path(trajectory, path, start: Pose):
    """The leader's plan from the scenario's path: a curvature schedule, or fitted waypoints."""
    if path.schedule:
        segs = [trajectory.ArcSegment(a.length, a.k) for a in path.schedule]
        return trajectory.LeaderPlan.from_schedule(start, segs)
    return trajectory.LeaderPlan.from_waypoints(start, path.waypoints, path.k_max)


_KINDS = {
    messages.LeaderStateMsg: "leader",
    messages.PeerState: "peer",
    messages.FormationSpecMsg: "spec",
}


def main(cfg: AgentConfig, session) -> int:
    """Run one robot until the world ends the run, SIGINT/SIGTERM, or no tick for idle_timeout."""
    import zenoh

    global _DELETE
    _DELETE = zenoh.SampleKind.DELETE
    run, me = cfg.run_id, cfg.robot
    agent = Agent(cfg)
    inbox = Inbox()
    ended = threading.Event()

    def on_event(sample) -> None:
        try:
            ev = messages.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if isinstance(ev, messages.WorldEvent) and ev.kind == "end":
            ended.set()
            inbox.wake()

    def stop(signum, frame) -> None:
        ended.set()
        inbox.wake()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)

    subs = [
        session.declare_subscriber(keys.clock(run), inbox.on_tick),
        session.declare_subscriber(keys.world_event(run), on_event),
    ]
    for src in agent.listen:
        if src == cfg.scenario.leader:
            subs.append(session.declare_subscriber(keys.leader_state(run), inbox.on_peer))
            subs.append(session.declare_subscriber(keys.spec(run), inbox.on_peer))
        else:
            subs.append(session.declare_subscriber(keys.state(run, src), inbox.on_peer))
    subs.append(session.liveliness().declare_subscriber(keys.alive_all(run), inbox.on_alive))
    pub_cmd = session.declare_publisher(keys.command(run, me), express=True)
    pub_state = session.declare_publisher(keys.state(run, me), express=True)
    pub_status = session.declare_publisher(keys.status(run, me))
    pub_fault = session.declare_publisher(keys.fault_event(run))
    pub_leader = (
        session.declare_publisher(keys.leader_state(run), express=True) if agent.is_leader else None
    )
    pub_spec = session.declare_publisher(keys.spec(run)) if agent.is_leader else None
    # Hello handshake (protocol.messages.Hello): request until the hello of every listened
    # peer has come, answer every request (also mid-run, for a restarted peer), and declare the
    # token (ready) only then, so every route exists before this agent's first tick.
    heard: set[str] = set()
    heard_cond = threading.Condition()
    answers: queue.SimpleQueue = queue.SimpleQueue()
    pub_hello = session.declare_publisher(keys.hello(run, me))
    request = messages.Hello(src=me).encode()
    answer = messages.Hello(src=me, reply=True).encode()

    def on_hello(sample) -> None:
        # runs on a zenoh thread: no zenoh call and no lock that a zenoh caller may hold here
        try:
            h = messages.Hello.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if h.src == me:
            return
        if not h.reply:
            answers.put(h.src)
        with heard_cond:
            heard.add(h.src)
            heard_cond.notify_all()

    def answerer() -> None:
        # one answer per HELLO_PERIOD at most, however many requests came: with N agents
        # starting at once, answering each request would be O(N^2) messages per period
        while not ended.is_set():
            try:
                answers.get(timeout=0.5)
            except queue.Empty:
                continue
            pub_hello.put(answer)
            ended.wait(HELLO_PERIOD)
            while True:
                try:
                    answers.get_nowait()
                except queue.Empty:
                    break

    threading.Thread(target=answerer, name="hello-answers", daemon=True).start()
    subs.append(session.declare_subscriber(keys.hello_all(run), on_hello))
    deadline = time.monotonic() + cfg.idle_timeout
    while not ended.is_set():
        with heard_cond:
            missing = set(agent.listen) - heard
        if not missing:
            break
        if time.monotonic() > deadline:
            log.error("%s: no hello from %s", me, sorted(missing))
            return 3
        pub_hello.put(request)  # never while holding heard_cond (a zenoh thread may want it)
        with heard_cond:
            heard_cond.wait_for(lambda: set(agent.listen) <= heard, HELLO_PERIOD)
    pub_hello.put(request)  # the recorder and the world may still be listening for it
    agent.counters.received = 0
    token = session.liveliness().declare_token(keys.alive(run, "agent", me))
    log.info("agent %s (%s) ready in run %s", me, agent.spec.role, run)

    last_k = -1
    last_tick = time.monotonic()
    try:
        while not ended.is_set():
            raws = inbox.wait_tick(0.5)
            tick = None
            for raw in raws:
                try:
                    m = messages.Tick.decode(raw)
                except messages.ProtocolError:
                    agent.counters.invalid += 1
                    continue
                if m.k > last_k and (tick is None or m.k > tick.k):
                    tick = m
            if tick is None:
                if time.monotonic() - last_tick > cfg.idle_timeout:
                    log.error("%s: no tick for %.0f s; leaving", me, cfg.idle_timeout)
                    return 3
                continue
            last_tick = time.monotonic()
            k, t = tick.k, tick.t
            first = last_k < 0
            last_k = k
            rec = tick.poses.get(me)
            if rec is None:
                continue
            ego = Pose(rec.x, rec.y, rec.yaw)
            agent.collect(inbox, k, t, first)
            if agent.is_leader:
                change = agent.spec_due(t)
                if k == 0 or change is not None:
                    if change is not None:
                        agent.know.slots = change
                    spec = messages.FormationSpecMsg(
                        t=t,
                        leader=me,
                        followers={f: (s.d_q, s.l_q) for f, s in agent.know.slots.items()},
                    )
                    pub_spec.put(spec.encode())
            twist, status = agent.decide(k, t, ego)
            if not (math.isfinite(twist.v) and math.isfinite(twist.omega)):
                log.error("%s: t=%.2f non-finite command %s; stopping", me, t, twist)
                twist = Twist(0.0, 0.0)
                status = {**status, "mode": "STOP", "degraded": "stop"}
            status = {
                f: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for f, v in status.items()
            }
            if agent.is_leader:
                pub_leader.put(
                    messages.LeaderStateMsg(
                        src=me,
                        k=k,
                        t=t,
                        x=ego.x,
                        y=ego.y,
                        yaw=ego.yaw,
                        v=twist.v,
                        omega=twist.omega,
                        curvature=agent._curvature,
                    ).encode(check=False)
                )
            pub_state.put(
                messages.PeerState(
                    src=me, k=k, t=t, x=ego.x, y=ego.y, yaw=ego.yaw, v=twist.v, omega=twist.omega
                ).encode(check=False)
            )
            pub_cmd.put(
                messages.Command(src=me, k=k, t=t, v=twist.v, omega=twist.omega).encode(check=False)
            )
            c = agent.counters
            c.sent += 4 + (1 if agent.is_leader else 0)  # state, cmd, status (+ leader state)
            pub_status.put(
                messages.AgentStatus(
                    src=me,
                    k=k,
                    t=t,
                    received=c.received,
                    dropped=c.dropped,
                    invalid=c.invalid,
                    safety_acts=c.safety_acts,
                    sent=c.sent,
                    compensation=agent.faults.compensation and not agent.is_leader,
                    **status,
                ).encode(check=False)
            )
            for ev in agent.fault_events:
                pub_fault.put(ev.encode())
            agent.fault_events.clear()
    finally:
        token.undeclare()
        for s in subs:
            s.undeclare()
    log.info("agent %s done at tick %d", me, last_k)
    return 0

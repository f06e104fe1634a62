"""The robot process: inputs -> estimate -> law -> command, one process per robot.

Each control tick the world publishes the measured poses (``clock``). An agent answers every
tick with one output on ``robot/<id>/out`` (protocol.bundle): its state for its peers, its
command for the world and its status for the log; the leader's also holds its leader state
and, at the start and on every shape change, the formation spec.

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
from dataclasses import dataclass, field

from formation.agents.core import LeaderState, Limits, Pose, Slot, Twist
from formation.agents.faults import FaultInjector, FaultsConfig
from formation.agents.geometry import integrate_unicycle
from formation.agents.safety import hold_time, safety_filter
from formation.protocol import bundle, keys, messages, wire
from formation.protocol.session import direct, lossless

log = logging.getLogger("formation.agent")

NEIGHBOURS = 3  # followers whose state a follower listens to (nearest slots)
HELLO_PERIOD = 0.05  # [s wall] between two hello requests (and answers) of one agent
PENDING_MAX = 20_000  # peer messages held for later ticks, at most (a hostile peer's bound)
SCAN_HOLD = 4  # scans held for ticks not yet answered, at most (the next tick's is one)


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


class Runner:
    """Tick processing driven by arrivals, on zenoh's callback thread.

    A tick is processed the moment its inputs are complete: when it arrives and every
    expected tick-(k-1) peer message is already held (the common case: a peer publishes its
    state before its command, and the world sends tick k only after every command of tick
    k-1), else when the last missing peer message arrives or a peer it waits for leaves.
    Only if none of that happens within ``wait_peers`` does the main thread process the tick
    without it (counted as late). No thread hand-off on the hot path: the callback that
    completes a tick computes and publishes the answer.

    All state is guarded by one lock, and no zenoh call is ever made while holding it: a zenoh
    thread blocked on it while holding zenoh's own locks would deadlock a put.
    """

    def __init__(self, agent: Agent, publish) -> None:
        self.agent = agent
        self.publish = publish  # (tick, ego) -> list of (publisher, payload); called locked
        self.lock = threading.Lock()
        self.tick: messages.Tick | None = None  # received, not yet answered
        self.tick_wall = 0.0  # [s wall] when it came
        self.last_k = -1  # newest tick answered
        self.last_tick_wall = time.monotonic()
        self.gone: set[str] = set()
        self.failed: BaseException | None = None
        self.stopped = threading.Event()
        self.held: messages.Tick | None = None  # the newest tick out of the window (resync)
        # the scans taken from the world for ticks not yet answered, by tick (SCAN_HOLD at most)
        self.scans_in: dict[int, messages.Scan] = {}

    # -- zenoh callbacks (each catches everything: an exception would be lost in zenoh) ----
    def on_tick(self, sample) -> None:
        self._guarded(self._tick, sample.payload.to_bytes())

    def on_scan(self, sample) -> None:
        """The world's scan for this robot, on its own scan key (protocol.keys.scan)."""
        self._guarded(self._scan, sample.payload.to_bytes())

    def on_output(self, sample, src: str) -> None:
        """A listened peer's output (protocol.bundle) on ``output(run, src)``."""
        self._guarded(self._peer, (src, sample.payload.to_bytes()))

    def on_alive(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) < 2 or parts[-2] != "agent":
            return
        self._guarded(self._alive, (parts[-1], sample.kind == _DELETE))

    def _guarded(self, fn, arg) -> None:
        try:
            out = fn(arg)
            if out:
                for pub, payload in out:
                    pub.put(payload)
        except Exception as exc:  # noqa: BLE001 - reported by the main thread, which exits 1
            log.exception("%s: failure in the tick path", self.agent.id)
            self.failed = exc
            self.stopped.set()

    def _tick(self, raw: bytes):
        a = self.agent
        try:
            m = messages.Tick.decode(raw)
        except messages.ProtocolError:
            with self.lock:
                a.counters.invalid += 1
            return None
        with self.lock:
            if not m.poses.keys() <= a.robots:
                a.counters.rejected += 1
                return None
            now = time.monotonic()
            if a.ticks.verdict(m.k, m.t, now) is not None:
                # out of the window (protocol.wire.Ticks): not a tick of the world's sequence,
                # unless no tick comes for the resync time (then the main thread takes it)
                a.counters.rejected += 1
                if wire.tick_time_ok(m.k, m.t, a.T) and m.k <= a.ticks.K:
                    self.held = m
                return None
            return self._take(m, now)

    def _scan(self, raw: bytes):
        """Take a scan: valid, this robot's and its scanner's (protocol.wire.scan_verdict),
        of a tick of the run not yet answered and not already held; else counted and never
        used. At most SCAN_HOLD are held: a flood of scans for later ticks cannot push out
        the one of the next tick (the lowest ticks are kept)."""
        a = self.agent
        try:
            m = messages.Scan.decode(raw)
        except messages.ProtocolError:
            with self.lock:
                a.counters.invalid += 1
            return None
        with self.lock:
            held = self.scans_in
            why = wire.scan_verdict(m, a.id, a.spec.scanner)
            if why is None:
                if m.k <= self.last_k or m.k in held:
                    why = wire.REPEAT
                elif m.k > a.ticks.K or not wire.tick_time_ok(m.k, m.t, a.T):
                    why = wire.TICK
                elif len(held) >= SCAN_HOLD:
                    latest = max(held)
                    if m.k > latest:
                        why = wire.TICK
                    else:
                        del held[latest]
                        a.counters.rejected += 1  # the one it replaces
            if why is not None:
                a.counters.rejected += 1
                return None
            held[m.k] = m
            # a tick that came first waits for its scan: it may go now
            return self._step(force=False) if self.tick is not None else None

    def _take(self, m: messages.Tick, now: float):
        """Take tick ``m`` (locked): a newer tick replaces one still waiting (the newest
        wins)."""
        self.agent.ticks.take(m.k, now)
        self.held = None
        self.tick = m
        self.tick_wall = self.last_tick_wall = now
        return self._step(force=False)

    def _peer(self, arg: tuple[str, bytes]):
        src, raw = arg
        try:
            frames = bundle.unpack(raw)
        except messages.ProtocolError:
            with self.lock:
                self.agent.counters.invalid += 1
            return None
        with self.lock:
            self.agent.absorb(frames, src)
            return self._step(force=False) if self.tick is not None else None

    def _alive(self, arg: tuple[str, bool]):
        ident, deleted = arg
        with self.lock:
            if deleted:
                self.gone.add(ident)
            else:
                self.gone.discard(ident)
            return self._step(force=False) if self.tick is not None else None

    # -- the main thread -------------------------------------------------------------------
    def run_expired(self, wait_peers: float) -> None:
        """Process a tick whose peer messages did not all come within ``wait_peers``."""
        self._guarded(self._expired, wait_peers)

    def _expired(self, wait_peers: float):
        with self.lock:
            held, now = self.held, time.monotonic()
            if held is not None and self.agent.ticks.verdict(held.k, held.t, now) is None:
                log.warning(
                    "%s: no tick in the window for %.1f s: taking tick %d",
                    self.agent.id,
                    now - self.agent.ticks.taken_wall,
                    held.k,
                )
                return self._take(held, now)
            if self.tick is None or now - self.tick_wall < wait_peers:
                return None
            return self._step(force=True)

    # -- locked ----------------------------------------------------------------------------
    def _step(self, force: bool):
        a, tick = self.agent, self.tick
        rec = tick.poses.get(a.id)
        if rec is None:  # not in this tick (not yet spawned): nothing to answer
            self.tick = None
            self.last_k = tick.k
            return None
        first = self.last_k < 0
        scan = self.scans_in.get(tick.k)
        # its scan comes just before the tick (world.server): waited for like a peer's message
        no_scan = scan is None and a.spec.scanner is not None
        missing = a.missing(tick.k, tick.t, first, self.gone)
        if missing or no_scan:
            if not force:
                return None
            a.counters.late += 1
        if no_scan:
            log.warning("%s: tick %d: no scan", a.id, tick.k)
        if missing:
            log.warning(
                "%s: tick %d: no tick-%d message from %s",
                a.id,
                tick.k,
                tick.k - 1,
                sorted(missing),
            )
        self.tick = None
        self.last_k = tick.k
        for k in [j for j in self.scans_in if j <= tick.k]:
            del self.scans_in[k]
        a.scan = scan
        if scan is not None:
            a.scans += 1
        a.take_due(tick.t, tick.k)
        return self.publish(tick, Pose(rec.x, rec.y, rec.yaw))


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
    status: dict[str, messages.AgentStatus] = field(default_factory=dict)  # leader: followers'
    group: messages.GroupStateMsg | None = None  # follower: the leader's group state
    slots: dict[str, Slot] = field(default_factory=dict)
    spec_t: float = -math.inf


class Agent:
    """One robot's mind: the control law between the wire and its command."""

    def __init__(self, cfg: AgentConfig) -> None:
        from formation.agents import laws, trajectory  # the pure control library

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
        self.hold = hold_time(self.T, self.faults.command_timeout)  # [s] the safety layer's
        self._last_twist = (0.0, 0.0)  # the last command (v, omega), as its state tells peers
        self.counters = Counters()
        # this tick's range scan from the world (protocol.messages.Scan); None without a
        # scanner, or when the scan of this tick did not come
        self.scan: messages.Scan | None = None
        self.scans = 0  # ticks answered with their scan
        self.robots = frozenset(r.id for r in sc.robots)
        self.ticks = wire.Ticks(T=self.T, K=wire.last_tick(sc.duration, self.T))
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
            self.group_params = trajectory.GroupParams(
                stale_after=self.faults.stale_after,
                # a follower unheard for slow_after is slowing down by its own degradation
                stop_after=self.faults.slow_after,
                e_2=sc.control.e_2,
            )
            self._e_F_prev: float | None = None
            self._group_msg: messages.GroupStateMsg | None = None
            self._init_passage(sc)
        else:
            self.memory = laws.FollowerMemory.initial()
            self._k_held: float | None = None  # curvature of the leader state used last
            self.carried = (0, 0.0)  # (switches carried by eqs 9-13, largest |d - d(poses)|)
            self.law = getattr(self.spec, "law", "paper")
            if self.law != "paper":
                from formation.agents import baselines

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
            # the leader hears its followers (their state and status): it slows for them
            return tuple(sorted(self.sc.followers))
        from formation.agents.geometry import slot_body_position

        slots = self.sc.formation.followers
        mine = slot_body_position(slots[self.id])
        others = [f for f in self.sc.followers if f != self.id and f in slots]
        others.sort(key=lambda f: (math.dist(mine, slot_body_position(slots[f])), f))
        return (self.sc.leader, *sorted(others[:NEIGHBOURS]))

    # -- receiving -------------------------------------------------------------------------
    def absorb(self, frames, src: str) -> None:
        """Decode the frames of ``src``'s output that this agent uses into ``pending``.

        From the leader its leader state and the spec, from a peer its state; the rest of an
        output (command, status, faults) is not for peers. A frame that fails to decode is
        counted as invalid; one that the key's owner may not send (protocol.wire: a kind not
        of its role, another sender than the key's, a tick beyond the run) is rejected.
        """
        c = self.counters
        if src not in self.listen:
            c.rejected += 1
            return
        if src == self.sc.leader:
            wanted = _FROM_LEADER
        else:
            wanted = _FROM_FOLLOWER if self.is_leader else _FROM_PEER
        allowed = wire.frames_of(src, self.sc.leader)
        for raw in frames:
            kind = bundle.kind_of(raw)
            if kind is None:
                c.invalid += 1
                continue
            cls = wanted.get(kind)
            if cls is None:
                if kind not in allowed:  # a tick, an event, a leader state of a follower...
                    c.rejected += 1
                continue
            try:
                msg = cls.decode(raw)
            except messages.ProtocolError:
                c.invalid += 1
                continue
            if kind == "spec":
                if msg.leader != src:
                    c.rejected += 1
                    continue
                k = int(round(msg.t / self.T))  # not tick-stamped: the tick of its time
            else:
                if msg.src != src:
                    c.rejected += 1
                    continue
                k = msg.k
            if k > self.ticks.K or len(self.pending) >= PENDING_MAX:
                c.rejected += 1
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

    def missing(self, k: int, t: float, first: bool, gone: set[str]) -> set[tuple[str, str]]:
        """The expected tick-(k-1) messages not yet held (none at an agent's first tick).

        At its first tick (the run's, or a restarted agent's) an agent holds no earlier
        message and waits for none.
        """
        if first:
            return set()
        need = self.expected(k - 1, t - self.T, gone)
        if not need:
            return need
        have = {(s, kind) for (s, kind, kk) in self.pending if kk == k - 1}
        return need - have

    def take_due(self, t: float, k: int) -> None:
        """Hand every held message older than tick k, in a fixed order, to the fault model;
        deliver what it says is due at t."""
        ready = sorted(key for key in self.pending if key[2] < k)
        self.counters.received += len(ready)  # counted here, not on arrival: no race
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
        elif kind == "status":
            held = self.know.status.get(src)
            if held is None or msg.t >= held.t:
                self.know.status[src] = msg
        elif kind == "group":
            if self.know.group is None or msg.t >= self.know.group.t:
                self.know.group = msg
        elif kind == "spec" and msg.t >= self.know.spec_t:
            self.know.spec_t = msg.t
            self.know.slots = {
                fid: Slot(float(d), float(l)) for fid, (d, l) in msg.followers.items()
            }

    # -- deciding --------------------------------------------------------------------------
    def others_now(self, t: float) -> dict[str, Pose]:
        """Peers' poses predicted to sim time t from their last delivered states (along their
        last command for no longer than the hold time: the world's watchdog stops it then)."""
        out = {}
        for pid, pv in self.know.peers.items():
            age = t - pv.t
            if age > self.faults.stop_after:
                continue
            out[pid] = (
                Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, min(age, self.hold)))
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
        """The leader's period (Sec. 3.1, eqs 4-5), slowing for what its followers report."""
        tr = self._trajectory
        outer = max((abs(s.d_q) for s in self.know.slots.values()), default=0.0)
        members, e_F = self._members(t, ego)
        e_prev, self._e_F_prev = self._e_F_prev, e_F

        def group(k_p: float, v_hat: float):
            return tr.group_speed(k_p, v_hat, self.limits, members, e_F, e_prev, self.group_params)

        out = tr.leader_step(
            self.plan, ego, self.memory, self.limits, self.T, outer, self.leader_params, group
        )
        self.memory = out.memory
        self._curvature = out.curvature
        g = out.group
        heard = sum(
            1
            for fid, m in members.items()
            if fid in self.know.status and m.age <= self.group_params.stale_after
        )
        self._group_msg = messages.GroupStateMsg(
            src=self.id,
            k=int(round(t / self.T)),
            t=t,
            e_F=e_F,
            v_cap=0.0 if g is None else g.v_cap,
            v_slow=0.0 if g is None else g.v_slow,
            reason="stopped" if g is None else g.reason,  # None: the end of the plan
            factor=0.0 if g is None else g.factor,
            heard=heard,
        )
        if g is not None and g.reason != getattr(self, "_reason", "free"):
            log.info("%s: t=%.1f group speed %s (x%.2f)", self.id, t, g.reason, g.factor)
        self._reason = "stopped" if g is None else g.reason
        status = {
            "mode": "LEAD",
            "d": 0.0,
            "l": 0.0,
            "e_d": 0.0,
            "e_l": 0.0,
            "e_F": e_F,
            "leader_age": 0.0,
            "degraded": "ok",
        }
        # the leader yields too: the safety layer's reciprocity needs both of a pair to keep to
        # their side (its plan's speed, eq 5's memory, is the plan's, not the layer's)
        return self._safe(t, ego, out.twist), status

    def _members(self, t: float, ego: Pose):
        """What the leader holds of each follower (agents.trajectory.MemberView) and e(F) of
        eq 3 from their reported poses predicted to t (None unless every follower is fresh)."""
        from formation.agents.geometry import formation_error

        tr = self._trajectory
        members = {}
        poses = {self.id: ego}
        fresh = True
        for fid, slot in self.know.slots.items():
            st = self.know.status.get(fid)
            pv = self.know.peers.get(fid)
            # never heard: as old as the run (a follower may take a tick to start)
            age = t if st is None else t - st.t
            lag = 0.0 if st is None or st.l is None else st.l - slot.l_q
            members[fid] = tr.MemberView(
                slot=slot,
                limits=self.sc.robot(fid).limits,
                age=age,
                degraded="ok" if st is None else st.degraded,
                mode="WAIT" if st is None else st.mode,
                lag=lag,
                v=0.0 if pv is None else pv.v,
            )
            if pv is None or t - pv.t > self.faults.stale_after:
                fresh = False
            else:
                poses[fid] = Pose(*integrate_unicycle(pv.pose, pv.v, pv.omega, t - pv.t))
        e_F = None
        if fresh and self.know.slots:
            prev = Twist(self.memory.v, self.memory.v * getattr(self, "_curvature", 0.0))
            e_F = formation_error(poses, self.id, prev, self.know.slots, matrices=False).e_F
        return members, e_F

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
        e_F = self._formation_error(t)
        # Fig. 2's e(F): the formation's from the leader, or the pair's fallback (None)
        e_F_source = None
        if self.law == "paper":
            e_F_source = "pair" if e_F is None else "formation"
            k_before = self._k_held
            out = self._laws.follower_step(
                ego, est, slot, self.sc.control, self.limits, self.memory, self.T, e_F, k_before
            )
            self.memory = out.memory
            self._k_held = est.curvature
            if out.carried is not None:
                self._check_carried(out.carried.d, ego, est)
            twist, mode = out.twist, out.mode
            d, l, e_d, e_l = out.d, out.l, out.e_d, out.e_l
        else:
            twist, mode, d, l, e_d, e_l = self._baseline(ego, est, slot, t)
        twist, level = degrade(twist, age, self.faults)
        if level == "stop":
            mode = "STOP"
        twist = self._safe(t, ego, twist)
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
        }
        return twist, status

    def _safe(self, t: float, ego: Pose, twist: Twist) -> Twist:
        """The command through the safety layer (:func:`safety_filter`: the period T, a held
        command's hold time, this robot's last command for the shares), every action counted."""
        others = self.others_now(t)
        motion = {pid: (pv.v, pv.omega) for pid, pv in self.know.peers.items() if pid in others}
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
            ages={pid: t - self.know.peers[pid].t for pid in others},
            speeds={pid: self.sc.robot(pid).limits.v_wheel_max for pid in others},
        )
        if acted:
            self.counters.safety_acts += 1
        finite = math.isfinite(twist.v) and math.isfinite(twist.omega)  # else outputs() stops
        self._last_twist = (twist.v, twist.omega) if finite else (0.0, 0.0)  # as peers hold it
        return twist

    def _check_carried(self, d_carried: float, ego: Pose, est: LeaderState) -> None:
        """Eqs 9-13 in the loop: the offset carried across the switch against the poses."""
        from formation.agents.geometry import offset

        err = abs(d_carried - offset(est.pose, est.curvature, (ego.x, ego.y)))
        self.carried = (self.carried[0] + 1, max(self.carried[1], err))
        if err > 1e-6:
            log.warning("%s: eqs 9-13 carried d off the poses by %.3g m", self.id, err)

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

    def _baseline(self, ego: Pose, lead: LeaderState, slot: Slot, t: float):
        from formation.agents import baselines
        from formation.agents.geometry import offset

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
            self.memory.s,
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


_FROM_LEADER = {
    "leader": messages.LeaderStateMsg,
    "spec": messages.FormationSpecMsg,
    "group": messages.GroupStateMsg,
}
_FROM_PEER = {"peer": messages.PeerState}
_FROM_FOLLOWER = {"peer": messages.PeerState, "status": messages.AgentStatus}  # to the leader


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
    faults, agent.fault_events = agent.fault_events[:room], agent.fault_events[room:]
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

    global _DELETE
    _DELETE = zenoh.SampleKind.DELETE
    run, me = cfg.run_id, cfg.robot
    agent = Agent(cfg)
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
        if sample.kind == _DELETE:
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
    subs.append(session.declare_subscriber(keys.hello_all(run), direct(on_hello)))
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
    if runner.failed is not None:
        log.error("%s: stopped by %r", me, runner.failed)
        return 1
    log.info("agent %s done at tick %d", me, runner.last_k)
    if agent.spec.scanner is not None:
        log.info("%s: answered %d ticks with their scan", me, agent.scans)
    if not agent.is_leader:
        n, worst = agent.carried
        log.info(
            "%s: eqs 9-13 carried the state across %d switches, max |d - d(poses)| %.3g m",
            me,
            n,
            worst,
        )
    return rc

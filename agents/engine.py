"""The tick engine of a robot process: from a tick's arrival to the command sent.

One tick, in order (each step a method below, all under ``Runner.lock``):

1. **arrive** (:meth:`Runner._tick`): the world's tick ``k`` comes on the clock key. Decoded and
   checked (its poses are of this run's robots; its index is in the window of
   :class:`protocol.wire.Ticks`: the next one, or any after ``resync`` wall seconds without
   one). A tick of the run out of the window is *held* (the newest only) for the resync, not
   taken. A taken tick replaces one still waiting (the newest wins) and goes to step 2.
2. **wait** (:meth:`Runner._step` with ``force=False``): the tick may go once its inputs are
   complete: the tick-(k-1) message of every live peer it listens to
   (:meth:`agents.peers.Peers.missing`) and, with a scanner, the scan of tick k. Each arrival
   of one of them (:meth:`_peer`, :meth:`_scan`, :meth:`_alive` when a peer leaves) retries
   this step. If it is still incomplete after ``wait_peers`` wall seconds, the main thread's
   poll (:meth:`run_expired`, every 50 ms) forces it (counted as late) - or, when a held tick
   has become takeable (no tick in the window for ``resync``), takes that one (step 1).
3. **deliver** (:meth:`agents.peers.Peers.take_due`): every held peer message of an earlier
   tick, in a fixed order, through the fault injector, into the robot's knowledge.
4. **decide and send** (``publish``: agents.agent.outputs): the law's step on the observation,
   degradation, the safety filter; one output (protocol.bundle) with the state, the command
   and the status, put by the callback thread that completed the tick, after the lock is
   released.

Lockstep: a message sent during tick k is due no earlier than tick k+1, and arrival order
never changes what is delivered (step 3 sorts), so only a wall-clock deadline firing (step 2's
force) can change a run.

Threads:

- zenoh's callback threads run :meth:`on_tick`, :meth:`on_scan`, :meth:`on_output` and
  :meth:`on_alive`. Each takes ``lock`` for the whole of its step and returns what to put;
  :meth:`_guarded` puts it after releasing the lock. No zenoh call is ever made while holding
  the lock: a zenoh thread blocked on it while holding zenoh's own locks would deadlock a put.
- the main thread (agents.agent.main) polls :meth:`run_expired` every 50 ms, under the same
  lock; it also watches for the run's end.
- the hello thread (:func:`handshake`) answers peers' hello requests; it never takes ``lock``.

An exception anywhere in a step is caught by :meth:`_guarded` (zenoh would lose it), logged
with its traceback, kept in ``failed`` and ends the process: ``stopped`` is set, the main
thread returns (exit 5 for a :class:`agents.agent.LawFailure`, else 1).
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from formation.agents.core import Pose
from formation.protocol import bundle, keys, messages, wire
from formation.protocol.session import direct

log = logging.getLogger("formation.agent")

HELLO_PERIOD = 0.05  # [s wall] between two hello requests (and answers) of one agent
SCAN_HOLD = 4  # scans held for ticks not yet answered, at most (the next tick's is one)

_DELETE = None  # zenoh.SampleKind.DELETE, bound by agents.agent.main (zenoh is imported lazily)


class Runner:
    """The tick engine of one agent (module docstring): callbacks in, one output per tick out.

    ``agent`` is the robot's mind (agents.agent.Agent: its peers, counters, tick window and
    decision); ``publish(tick, ego)`` decides tick ``tick`` at the measured pose ``ego`` and
    returns the ``(publisher, payload)`` pairs to put (called locked, puts nothing itself).
    """

    def __init__(self, agent, publish) -> None:
        self.agent = agent
        self.publish = publish
        self.lock = threading.Lock()
        self.tick: messages.Tick | None = None  # taken, not yet answered (step 2)
        self.tick_wall = 0.0  # [s wall] when it was taken
        self.last_k = -1  # newest tick answered
        self.last_tick_wall = time.monotonic()
        self.gone: set[str] = set()  # peers whose liveliness token went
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
        except Exception as exc:  # noqa: BLE001 - reported by the main thread, which exits
            log.exception("%s: failure in the tick path", self.agent.id)
            self.failed = exc
            self.stopped.set()

    # -- step 1: a tick arrives --------------------------------------------------------------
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
            of_run = m.k <= a.ticks.K and wire.tick_time_ok(m.k, m.t, a.T)
            if of_run:
                a.ticks.arm(now)  # the resync clock runs from the first tick of the run seen
            if not of_run or a.ticks.check(m.k, m.t, now) is not None:
                # out of the window: not a tick of the world's sequence, unless no tick comes
                # for the resync time (then the main thread takes the one held here)
                a.counters.rejected += 1
                if of_run:
                    self.held = m
                return None
            return self._take(m, now)

    def _take(self, m: messages.Tick, now: float):
        """Take tick ``m`` (locked) and try step 2 at once."""
        self.agent.ticks.take(m.k, now)
        self.held = None
        self.tick = m
        self.tick_wall = self.last_tick_wall = now
        return self._step(force=False)

    # -- step 2's inputs: each arrival retries a waiting tick -------------------------------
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

    def _peer(self, arg: tuple[str, bytes]):
        src, raw = arg
        try:
            frames = bundle.unpack(raw)
        except messages.ProtocolError:
            with self.lock:
                self.agent.counters.invalid += 1
            return None
        with self.lock:
            self.agent.peers.absorb(frames, src)
            return self._step(force=False) if self.tick is not None else None

    def _alive(self, arg: tuple[str, bool]):
        ident, deleted = arg
        with self.lock:
            if deleted:
                self.gone.add(ident)
            else:
                self.gone.discard(ident)
            return self._step(force=False) if self.tick is not None else None

    # -- the main thread's poll: a held tick, or a tick that waited too long ----------------
    def run_expired(self, wait_peers: float) -> None:
        """Process a tick whose peer messages did not all come within ``wait_peers``."""
        self._guarded(self._expired, wait_peers)

    def _expired(self, wait_peers: float):
        with self.lock:
            held, now = self.held, time.monotonic()
            if held is not None and self.agent.ticks.check(held.k, held.t, now) is None:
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

    # -- steps 2 to 4 (locked) ----------------------------------------------------------------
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
        missing = a.peers.missing(tick.k, tick.t, first, self.gone)
        if missing or no_scan:
            if not force:
                return None  # step 2: wait for the next arrival, or the main thread's force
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
        a.peers.take_due(tick.t, tick.k)  # step 3
        return self.publish(tick, Pose(rec.x, rec.y, rec.yaw))  # step 4


def handshake(
    session, run: str, me: str, listen, ended: threading.Event, idle_timeout: float, subs: list
) -> bool:
    """The hello handshake (protocol.messages.Hello), before the first tick: request until the
    hello of every peer in ``listen`` has come, and answer every request (also mid-run, for a
    restarted peer: the hello thread runs until ``ended``), so every route exists before this
    agent declares itself ready. False when a hello did not come within ``idle_timeout``.
    Its subscriber is appended to ``subs``."""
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
    deadline = time.monotonic() + idle_timeout
    while not ended.is_set():
        with heard_cond:
            missing = set(listen) - heard
        if not missing:
            break
        if time.monotonic() > deadline:
            log.error("%s: no hello from %s", me, sorted(missing))
            return False
        pub_hello.put(request)  # never while holding heard_cond (a zenoh thread may want it)
        with heard_cond:
            heard_cond.wait_for(lambda: set(listen) <= heard, HELLO_PERIOD)
    pub_hello.put(request)  # the recorder and the world may still be listening for it
    return True

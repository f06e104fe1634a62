"""The world process: clock authority, sensing, commands, physics stepping.

Lockstep (the default): at each control tick k the world publishes the range scan of every robot
that carries a scanner (on that robot's scan key, just before the tick), the tick with every
robot's measured pose and the ground truth, waits for the tick-k command of every robot that is
alive (liveliness) and not scheduled down, applies them as wheel speeds within the limits, and
steps pymunk with substeps. A robot that does not answer within a generous wall-clock deadline
is declared unresponsive (a logged event) and no longer waited for until it answers again, so a
dead or frozen robot cannot hang the run; whenever no deadline fires, the run is deterministic.
A robot whose last command is older than ``faults.command_timeout`` (simulated) is stopped: the
motor controller's watchdog.

Real-time mode paces the same loop to the wall clock, with a speed factor.

Process faults (kill/restart, freeze/resume) are announced here as fault events at the first
tick at or after their time; the launcher, which owns the processes, carries out those of its
own schedule (never an event on the wire). The world waits (bounded) for a killed robot's
liveliness to go and for a restarted or resumed one's to come back, so the tick at which a robot
leaves or rejoins never depends on process timing. A robot up (not scheduled down) that does
not answer a tick is counted, and the count goes to the launcher with the end.

The recorder is waited for too: no tick is published while its liveliness token is gone (its
link closed: it froze or was cut off for longer than the zenoh lease), so that a run does not go
on unrecorded (:func:`await_recorder`). After the end, the world (the run's router) stays up
until the recorder has left, bounded, so that nothing on its way to the log is cut off.

The launcher hears the world on a private pipe, never on the wire (:class:`Status`, fd in
``FORMATION_STATUS_FD``): the endpoint its router got (it listens on port 0), the simulated
time of each process fault it announces, and its end, each written before the world acts on it.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import threading
import time
from dataclasses import dataclass

from formation.agents.core import Twist, plural
from formation.protocol import bundle, keys, messages, wire
from formation.protocol.session import direct, lossless

log = logging.getLogger("formation.world")


@dataclass(frozen=True, slots=True)
class ServerConfig:
    """What the world process needs besides its zenoh session."""

    scenario: object  # world.scenario.Scenario
    run_id: str
    realtime: float | None = None  # speed factor (1.0 = wall clock); None = lockstep, flat out
    deadline: float = 5.0  # [s wall] per tick, for a robot's command
    start_timeout: float = 30.0  # [s wall] for every process to be alive before tick 0
    expect_recorder: bool = True
    ros2: object | None = None  # world.ros2server.Ros2ServerConfig: serve the robots over ROS 2


RECORDER = ("recorder", "recorder")  # the recorder's (role, id) in liveliness
STATUS_FD = "FORMATION_STATUS_FD"  # env: the write end of the launcher's pipe (Status)
RECORDER_LEAVES = 30.0  # [s wall] after the end, for the recorder to close its log and leave
END_FD = "FORMATION_END_FD"  # env: the read end of the launcher's end notice to the recorder
# the world's exit codes (formation.runend judges a run on them)
EXIT = {"complete": 0, "stopped": 1, "not alive": 2, "unanswered": 3}
EXIT_MEANING = {
    "complete": "the run reached its last tick and every robot up answered it",
    "stopped": "stopped before its last tick (a signal, the recorder lost)",
    "not alive": "a process was not alive before tick 0 (`start_timeout`)",
    "unanswered": "complete, but a robot never answered a tick or was unresponsive at the end",
}


class Status:
    """One JSON object a line to the launcher's private pipe (none: a no-op).

    Each line is one ``os.write`` far below PIPE_BUF, so a line is never torn. A launcher that
    is gone (EPIPE) is logged once; the run does not depend on it.
    """

    def __init__(self, fd: int | None) -> None:
        self.fd = fd

    @classmethod
    def from_env(cls) -> Status:
        raw = os.environ.get(STATUS_FD, "")
        return cls(int(raw) if raw.isdigit() else None)

    def send(self, **fields) -> None:
        if self.fd is None:
            return
        try:
            os.write(self.fd, (json.dumps(fields) + "\n").encode())
        except OSError as e:
            log.warning("world: the launcher's pipe is gone (%s)", e)
            self.fd = None


class EndNotice:
    """The recorder's end of the launcher's notice that the world wrote its end line (fd in
    ``FORMATION_END_FD``; none: never). The launcher is the one that knows: the world's end
    event and its liveliness token on an open router can be forged or held by anyone."""

    def __init__(self, fd: int | None) -> None:
        self.fd = fd
        if fd is not None:
            os.set_blocking(fd, False)
        self.came = False

    @classmethod
    def from_env(cls) -> EndNotice:
        raw = os.environ.get(END_FD, "")
        return cls(int(raw) if raw.isdigit() else None)

    def poll(self) -> bool:
        """Whether the notice has come (a launcher gone without it is no notice)."""
        if self.fd is not None and not self.came:
            try:
                self.came = os.read(self.fd, 64).startswith(b"end")
            except (BlockingIOError, OSError):
                pass
        return self.came


def listening_endpoints() -> list[str]:
    """The TCP endpoints this process listens on, from Linux's /proc: the port that a listener
    on port 0 got (the kernel picks it; nothing else can take it in between)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    out = []
    for path, family in (("/proc/self/net/tcp", socket.AF_INET), ("/proc/self/net/tcp6", None)):
        try:
            with open(path) as fh:
                rows = fh.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if len(f) < 10 or f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            addr_hex, port_hex = f[1].split(":")
            raw = bytes.fromhex(addr_hex)
            # /proc prints each 32-bit word of the address in host (little-endian) order
            raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
            if family == socket.AF_INET:
                host = socket.inet_ntop(socket.AF_INET, raw)
            else:
                host = f"[{socket.inet_ntop(socket.AF_INET6, raw)}]"
            out.append(f"tcp/{host}:{int(port_hex, 16)}")
    return sorted(out)


class Liveliness:
    """The set of live tokens under alive/<role>/<id>, kept by a liveliness subscriber."""

    def __init__(self, on_change) -> None:
        self._cond = threading.Condition()
        self._alive: set[tuple[str, str]] = set()
        self._on_change = on_change
        self._delete = None

    def bind(self, delete_kind) -> None:
        self._delete = delete_kind

    def on_sample(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        ident = (parts[-2], parts[-1])
        with self._cond:
            if sample.kind == self._delete:
                self._alive.discard(ident)
            else:
                self._alive.add(ident)
            self._cond.notify_all()
        self._on_change()  # wake a world waiting for commands (no lock held here)

    def snapshot(self) -> set[tuple[str, str]]:
        with self._cond:
            return set(self._alive)

    def __contains__(self, ident: tuple[str, str]) -> bool:
        with self._cond:
            return ident in self._alive

    def wait_for(self, pred, timeout: float, stop: threading.Event | None = None) -> bool:
        """Wait until ``pred(alive)``, at most ``timeout`` [s wall]; in slices when ``stop``
        is given, so that setting it ends the wait (False)."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                if pred(self._alive):
                    return True
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._cond.wait(min(left, 0.1) if stop is not None else left)


class Commands:
    """The commands of the current tick, gathered on zenoh's thread.

    The callback decodes and files each command and wakes the world once, when the last
    expected one is in (not once per command): one thread hand-off per tick.
    """

    def __init__(self, run: str, robots) -> None:
        self.cond = threading.Condition(threading.Lock())
        self.robot_of = {keys.output(run, r): r for r in robots}  # the only keys it takes
        self.k = -1  # the tick whose commands are gathered
        self.expected: frozenset[str] = frozenset()
        self.got: dict[str, messages.Command] = {}
        self.invalid = 0
        self.rejected = wire.Rejections()  # valid, but not what the key's owner may send
        self.changed = False  # liveliness changed since the world last looked

    def on_sample(self, sample) -> None:
        """A robot's output (protocol.bundle): its command frame is what the world takes,
        from the robot's own key and for itself only (protocol.wire)."""
        rid = self.robot_of.get(str(sample.key_expr))
        if rid is None:
            with self.cond:
                self.rejected.add(wire.KEY)  # a robot that is not in the scenario
            return
        cmd = None
        try:
            for frame in bundle.unpack(sample.payload.to_bytes()):
                if bundle.kind_of(frame) == "cmd":
                    cmd = messages.Command.decode(frame)
                    break
        except messages.ProtocolError:
            cmd = None
        with self.cond:
            if cmd is None:
                self.invalid += 1
                return
            if rid != cmd.src:
                self.rejected.add(wire.SENDER)
                return
            if cmd.k != self.k:
                return  # an answer to an earlier tick, after its deadline
            self.got[rid] = cmd
            if self.expected <= self.got.keys():
                self.cond.notify()

    def wake(self) -> None:
        with self.cond:
            self.changed = True
            self.cond.notify()

    def open(self, k: int) -> None:
        """Start gathering tick k (before the tick is published)."""
        with self.cond:
            self.k = k
            self.got = {}
            self.expected = frozenset()


def await_recorder(
    alive: Liveliness, stop: threading.Event, timeout: float, t: float, truth=None
) -> float | None:
    """Wait for the recorder to come back; the wait [s wall], None if it did not in ``timeout``
    (or ``stop`` was set).

    Its token goes when its link to the run does (it froze, or its network was cut, for longer
    than the zenoh lease): what the world sends from then on would never be logged, so the run
    waits. The ticks sent before the lease ran out are lost; the summary counts them. Back
    means its token and, when the world's ground-truth publisher ``truth`` is given, its
    subscription to the run (the one subscriber of that key): zenoh re-declares both when the
    link is up again, in no order the world can rely on.
    """
    gone = time.monotonic()
    end = gone + timeout
    log.warning("world: t=%.2f the recorder is gone; waiting up to %.0f s for it", t, timeout)
    back = alive.wait_for(lambda a: RECORDER in a, timeout, stop)
    if back and truth is not None:
        matched = threading.Event()
        listener = truth.declare_matching_listener(lambda st: st.matching and matched.set())
        try:
            if truth.matching_status.matching:
                matched.set()
            while not matched.wait(0.1):
                if stop.is_set() or time.monotonic() > end:
                    back = False
                    break
        finally:
            listener.undeclare()
    if not back:
        if not stop.is_set():
            log.error("world: t=%.2f the recorder did not come back; stopping", t)
        return None
    waited = time.monotonic() - gone
    log.info("world: t=%.2f the recorder is back after %.1f s", t, waited)
    return waited


def main(cfg: ServerConfig, session) -> int:
    """Run the world until the scenario's duration; an exit code of :data:`EXIT` (0: a
    complete run)."""
    # both imported before the router's endpoint is announced, as the run's timing has it
    import zenoh  # noqa: F401
    from formation.world.physics import World  # noqa: F401

    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    status = Status.from_env()
    endpoints = listening_endpoints()
    log.info("world: listening on %s", ", ".join(endpoints) or "-")
    status.send(listening=endpoints)
    w = WorldRun(cfg, session, stop, status)
    if not w.started():
        return EXIT["not alive"]
    complete, k = w.run()
    return w.end(k, complete)


class WorldRun:
    """One run of the world: its publishers and subscribers, the physics, and what it knows of
    the robots. :meth:`run` is the tick loop; each tick, in order: the process faults due
    (:meth:`process_faults`), the recorder's presence, the real-time pacing, the tick's
    publications (:meth:`publish`), the robots' commands (:meth:`gather`), and the step
    (:meth:`step`)."""

    def __init__(self, cfg: ServerConfig, session, stop: threading.Event, status: Status):
        import zenoh
        from formation.world.physics import World  # pymunk: before the run's keys are declared

        self.World = World

        self.cfg, self.stop, self.status = cfg, stop, status
        sc = self.sc = cfg.scenario
        run = cfg.run_id
        self.robots = [r.id for r in sc.robots]
        self.external = set(cfg.ros2.external) if cfg.ros2 is not None else set()  # via ROS 2
        self.box = Commands(run, [r for r in self.robots if r not in self.external])
        self.alive = Liveliness(self.box.wake)
        self.alive.bind(zenoh.SampleKind.DELETE)
        self.sub_cmd = session.declare_subscriber(keys.outputs_all(run), direct(self.box.on_sample))
        self.sub_alive = session.liveliness().declare_subscriber(
            keys.alive_all(run), direct(self.alive.on_sample), history=True
        )
        # not express, as no publisher of a run is (protocol.session): fewer writes, wake-ups
        self.pub_tick = session.declare_publisher(keys.clock(run), **lossless())
        self.pub_truth = session.declare_publisher(keys.world_truth(run), **lossless())
        self.pub_event = session.declare_publisher(keys.world_event(run), **lossless())
        self.pub_fault = session.declare_publisher(keys.fault_event(run), **lossless())
        # each scanning robot's scan, on a key of its own (protocol.keys.scan): only that robot
        # and the recorder take it. Not in a bundle with the tick: that would send every
        # robot's scans to every robot, hold at most bundle.MAX_FRAMES - 1 of them within
        # MAX_PAYLOAD, and change what every consumer of the clock decodes; the cost of both
        # ways is measured by bench/bench_lockstep.py --scanner 64 (its wire floor "own key"
        # and "bundle")
        self.pub_scan = {
            r.id: (session.declare_publisher(keys.scan(run, r.id), **lossless()), r.scanner)
            for r in sc.robots
            if r.scanner is not None
        }
        self.token = session.liveliness().declare_token(keys.alive(run, "world", "world"))
        self.ros2 = None
        if cfg.ros2 is not None:
            from formation.world.ros2server import Ros2Server

            self.ros2 = Ros2Server(session, cfg.ros2, self.robots)

    def event(self, t: float, kind: str, **detail) -> None:
        msg = messages.WorldEvent(t=t, kind=kind, detail=json.dumps(detail))
        self.pub_event.put(msg.encode())

    def started(self) -> bool:
        """Wait for every process of the run to be alive (at most ``start_timeout``), then set
        up the physics; False: the run is aborted (its end line and event said so)."""
        cfg, alive = self.cfg, self.alive
        needed = {("agent", r) for r in self.robots if r not in self.external}
        if cfg.expect_recorder:
            needed.add(RECORDER)
        log.info("world: waiting for %s of run %s", plural(len(needed), "process"), cfg.run_id)
        if not alive.wait_for(lambda a: needed <= a, cfg.start_timeout, self.stop):
            missing = sorted(f"{role}/{i}" for role, i in needed - alive.snapshot())
            why = "stopped" if self.stop.is_set() else f"not alive after {cfg.start_timeout:.0f} s"
            log.error("world: %s: %s", why, ", ".join(missing))
            self.status.send(end=0, t=0.0, complete=False)
            self.event(0.0, "abort", reason="processes not alive", missing=missing)
            self.token.undeclare()
            return False
        sc, robots = self.sc, self.robots
        self.world = self.World(sc)
        self.noisy = sc.sensing.pose_noise_xy > 0.0 or sc.sensing.pose_noise_yaw > 0.0
        self.last_cmd: dict[str, Twist] = {r: Twist(0.0, 0.0) for r in robots}
        self.last_cmd_t: dict[str, float] = {r: 0.0 for r in robots}
        self.unresponsive: set[str] = set()
        self.answered: set[str] = set()  # robots that answered at least one tick
        self.missed: dict[str, int] = {}  # ticks a robot was up for and did not answer
        self.down: set[str] = set()
        self.late = 0
        faults = sc.faults.processes
        self.pending_faults = sorted(
            [(f.at, "kill" if f.kind == "kill" else "freeze", f.robot) for f in faults]
            + [
                (f.until, "restart" if f.kind == "kill" else "resume", f.robot)
                for f in faults
                if f.until is not None
            ]
        )
        return True

    def run(self) -> tuple[bool, int]:
        """The tick loop: (whether the run reached its last tick, the last tick k)."""
        cfg, sc, stop = self.cfg, self.sc, self.stop
        T = sc.control_period
        K = self.K = int(round(sc.duration / T))
        self.t0_wall = time.monotonic()
        k = 0
        for k in range(K + 1):
            if stop.is_set():
                break
            t = k * T
            self.process_faults(k, t)
            if cfg.expect_recorder and RECORDER not in self.alive and not self.recorder_back(k, t):
                break
            if cfg.realtime:
                wait = self.t0_wall + t / cfg.realtime - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
            self.publish(k, t)
            got = self.gather(k, t)
            if k == K:
                # the last tick's answers are waited for too (and not applied): the router
                # (this process) then ends only after it has passed every output on to the
                # recorder
                return True, k
            self.step(t, got)
        return False, k

    def process_faults(self, k: int, t: float) -> None:
        """Announce the process faults due at tick k (the launcher carries them out) and wait,
        bounded, for the robot's liveliness to go or come back."""
        alive, timeout = self.alive, self.cfg.start_timeout
        while self.pending_faults and self.pending_faults[0][0] <= t + 1e-9:
            _, kind, rid = self.pending_faults.pop(0)
            self.status.send(fault=kind, robot=rid, k=k, t=t)  # the launcher carries it out
            fault = messages.FaultEvent(t=t, kind=kind, src=rid, dst="world", detail="process")
            self.pub_fault.put(fault.encode())
            log.info("world: t=%.2f %s %s", t, kind, rid)
            if kind == "kill":
                self.down.add(rid)
                self.world.set_enabled(rid, False)
                if not alive.wait_for(lambda a, r=rid: ("agent", r) not in a, timeout):
                    log.warning("world: %s still alive after its kill", rid)
            elif kind == "freeze":
                self.down.add(rid)
            else:  # restart, resume: the tick it rejoins at never depends on its link
                if not alive.wait_for(lambda a, r=rid: ("agent", r) in a, timeout):
                    log.warning("world: %s did not come back", rid)
                self.down.discard(rid)
                if kind == "restart":
                    self.world.set_enabled(rid, True)

    def recorder_back(self, k: int, t: float) -> bool:
        """The recorder is gone: wait for it (:func:`await_recorder`); False: it did not come
        back (the run is aborted)."""
        waited = await_recorder(self.alive, self.stop, self.cfg.start_timeout, t, self.pub_truth)
        if waited is None:
            if not self.stop.is_set():
                self.event(t, "abort", reason="recorder lost", k=k)
            return False
        self.t0_wall += waited  # real-time pacing resumes where it paused, without a rush
        self.event(t, "recorder_back", k=k, waited_s=round(waited, 3))
        return True

    def publish(self, k: int, t: float) -> None:
        """Tick k's scans, the tick (measured poses), the ground truth and the contacts."""
        world = self.world
        truth = world.poses()
        vel = world.velocities()
        records = {
            r: messages.PoseRecord(p.x, p.y, p.yaw, vel[r].v, vel[r].omega)
            for r, p in truth.items()
        }
        if self.ros2 is not None:
            self.ros2.publish(t, truth, vel)
        if self.noisy:
            measured = {
                r: messages.PoseRecord(p.x, p.y, p.yaw, vel[r].v, vel[r].omega)
                for r, p in world.measured_poses().items()
            }
        else:
            measured = records
        self.box.open(k)
        # the scans of tick k go before the tick: on the one link to each robot, in order, so
        # an agent holds its scan when the tick comes (it waits, bounded, if not)
        for rid, (pub, sc_r) in self.pub_scan.items():
            if rid in self.down:
                continue
            scan = messages.Scan(
                robot=rid,
                k=k,
                t=t,
                angle_min=sc_r.angle_min,
                angle_increment=sc_r.angle_increment,
                range_max=sc_r.range_max,
                ranges=world.scan(rid),
            )
            pub.put(scan.encode(check=False))
        self.pub_tick.put(messages.Tick(k=k, t=t, poses=measured).encode(check=False))
        if self.noisy:  # without noise the tick is the ground truth: the recorder takes it
            truth_msg = messages.GroundTruth(k=k, t=t, robots=records)
            self.pub_truth.put(truth_msg.encode(check=False))
        for c in world.contacts():
            self.event(c.t, "contact", a=c.a, b=c.b, impulse=c.impulse, contact=c.kind)

    def gather(self, k: int, t: float) -> dict[str, messages.Command]:
        """Tick k's commands of every robot alive, up and responsive, within the deadline
        (a liveliness change or a signal ends the wait early); who missed it, who is late."""
        box, alive, down, external = self.box, self.alive, self.down, self.external
        deadline = time.monotonic() + self.cfg.deadline
        silent_now: list[str] = []
        with box.cond:  # no zenoh call while holding it: its callback takes it
            while not self.stop.is_set():
                box.changed = False
                live = {i for role, i in alive.snapshot() if role == "agent"}
                expected = frozenset(
                    r
                    for r in self.robots
                    if r in live
                    and r not in down
                    and r not in self.unresponsive
                    and r not in external
                )
                box.expected = expected
                if expected <= box.got.keys():
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    silent_now = sorted(expected - box.got.keys())
                    break
                if not box.changed:  # slices: a signal or a liveliness change ends the wait
                    box.cond.wait(min(remaining, 0.1))
            got = {r: c for r, c in box.got.items() if r not in down}
            box.k = -1
        for r in self.robots:  # for the launcher: a robot up (not scheduled down) answers
            if r not in down and r not in got and r not in external:  # external: over ROS 2
                self.missed[r] = self.missed.get(r, 0) + 1
        for r in silent_now:
            self.unresponsive.add(r)
            self.late += 1
            log.warning("world: t=%.2f %s unresponsive", t, r)
            self.event(t, "unresponsive", robot=r, k=k)
        for rid in got:
            if rid in self.unresponsive:
                self.unresponsive.discard(rid)
                self.event(t, "responsive", robot=rid, k=k)
        return got

    def step(self, t: float, got: dict[str, messages.Command]) -> None:
        """Apply the newest command of each robot (the motor controller's watchdog stops one
        whose command is older than ``command_timeout``) and step the physics by T."""
        self.answered.update(got)
        for rid, cmd in got.items():
            self.last_cmd[rid] = Twist(cmd.v, cmd.omega)
            self.last_cmd_t[rid] = t
        if self.ros2 is not None:  # the external robots' newest cmd_vel since the last tick
            for rid, tw in self.ros2.take_commands().items():
                self.answered.add(rid)
                self.last_cmd[rid], self.last_cmd_t[rid] = tw, t
        timeout = self.sc.faults.command_timeout
        applied = {}
        for rid in self.robots:
            if t - self.last_cmd_t[rid] > timeout + 1e-9:
                applied[rid] = Twist(0.0, 0.0)
            else:
                applied[rid] = self.last_cmd[rid]
        self.world.apply(applied)
        self.world.step(self.sc.control_period)

    def end(self, k: int, complete: bool) -> int:
        """The end, in order: the launcher's end line, the ``end`` event, the token gone, the
        recorder waited for (bounded); the exit code."""
        T = self.sc.control_period
        silent = sorted(set(self.robots) - self.answered) if self.K > 0 else []
        with self.box.cond:
            rejected = self.box.rejected.as_dict()
        missed = self.missed
        if missed:
            log.warning(
                "world: ticks not answered while up: %s", json.dumps(missed, sort_keys=True)
            )
        # before anyone can leave on the event
        self.status.send(end=k, t=k * T, complete=complete, missed=missed)
        self.event(
            k * T,
            "end",
            k=k,
            complete=complete,
            invalid=self.box.invalid,
            rejected=rejected,
            unresponsive=self.late,
            silent=silent,
        )
        if rejected:
            log.warning("world: rejected %s", rejected)
        wall = time.monotonic() - self.t0_wall
        log.info(
            "world: %s at t=%.1f s after %.2f s wall",
            "done" if complete else "stopped",
            k * T,
            wall,
        )
        if self.ros2 is not None:
            self.ros2.close()
        self.token.undeclare()
        if self.cfg.expect_recorder:
            self.recorder_leaves()
        self.sub_cmd.undeclare()
        self.sub_alive.undeclare()
        if not complete:
            return EXIT["stopped"]
        if silent or self.unresponsive:
            # a run in which a robot never answered, or stopped answering, is not a result
            log.error(
                "world: unresponsive at the end: %s; never answered: %s",
                ", ".join(sorted(self.unresponsive)) or "-",
                ", ".join(silent) or "-",
            )
            return EXIT["unanswered"]
        return EXIT["complete"]

    def recorder_leaves(self) -> None:
        """Stay up (the run's router) until the recorder has left, bounded: what is on its way
        to the log is not cut off. A signal shortens the wait (the recorder has the end event
        too), never skips it."""

        def gone(a) -> bool:
            return RECORDER not in a

        alive = self.alive
        if not (alive.wait_for(gone, RECORDER_LEAVES, self.stop) or alive.wait_for(gone, 3.0)):
            log.warning("world: the recorder is still there after the end; leaving")

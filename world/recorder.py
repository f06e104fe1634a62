"""The recorder process: every message of a run, and the derived channels, into one MCAP file.

It subscribes to ``formation/<run>/**`` and writes each wire message (``/wire/...``) in the
documented JSON layout (a binary frame, protocol.codec, transcoded once it has validated),
plus the derived channels that docs/CONTRACTS.md and the README specify: ``/world/poses`` and
``/formation/spec`` (the public contract), ``/formation/error`` (D, L, e(F) from the ground
truth), ``/agents/<id>/status``, ``/world/contacts``, ``/world/events``, ``/faults/events``,
``/scene`` (foxglove.SceneUpdate), ``/log`` (foxglove.Log) and, for a robot with a range
scanner, ``/agents/<id>/scan`` (foxglove.LaserScan) with its frame on ``/tf``
(foxglove.FrameTransforms). Log time is simulated time.

Small chunks (LogWriter's default) bound what a killed recorder loses to about the open chunk;
a clean stop (the world's ``end`` event, SIGINT or SIGTERM) writes the summary. A log that cannot
be written (a full disk, a file size limit) stops the recorder at once with a one-line reason
and an exit code that names it (WRITE_EXIT), the file left as a killed writer leaves it.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass

from formation.agents.core import Pose, Slot, Twist
from formation.agents.geometry import curvature_of
from formation.protocol import bundle, keys, messages, wire

log = logging.getLogger("formation.recorder")

SCENE_PERIOD = 1.0  # [s sim] between two /scene updates of the robots
PATH_PERIOD = 5.0  # [s sim] between two updates of the paths (the costly part of a scene)
TRAIL_STEP = 0.5  # [s sim] between two points of a robot's path
DRAIN_PERIOD = 0.02  # [s wall] between two batches taken from zenoh's channel
CHANNEL_CAPACITY = 1 << 16  # samples zenoh may hold for the recorder between two batches
PROGRESS_PERIOD = 0.25  # [s wall] between two progress summaries for the launcher
QUIET = 0.3  # [s wall] after the world's end, stop once nothing came for this long
TRAIL = 200  # points kept per robot path in /scene (100 s at TRAIL_STEP)
LIVE_CHANNELS = (  # declared at the start of a live run (the rest appear with their messages)
    "/world/poses",
    "/formation/spec",
    "/formation/error",
    "/scene",
    "/log",
    "/world/events",
    "/world/contacts",
    "/faults/events",
)
WINDOW = 100  # [ticks] how far ahead of the newest tick a robot's message may be stamped
REJECTED = "/wire/rejected"  # the record of rejected messages (protocol.wire)
FAULT_REPORTS = "/faults/reports"  # the faults robots say were injected on their links
REJECTS_PER_S = 20  # records of rejections per simulated second, at most
REJECTS_MAX = 2000  # records of rejections in one log, at most (~0.4 MB)
KEY_SHOWN = 128  # characters of a rejected key kept in its record
HELLOS_LOGGED = 8  # hello requests (and answers) logged per process
# messages per key and simulated second, at most, over the control rate (a robot sends one
# output per tick; the world a tick, a truth and a few events)
BUDGET_PER_TICK = 8
BUDGET_SLACK = 64
INPUT_WAIT = 2  # [ticks] e(F) of tick k waits this long for the leader's state of tick k
INPUT_KEEP = 16  # [ticks] the leader's states kept for a tick whose own state never came
# the recorder's exit code when its log cannot be written, by errno (the launcher says why from
# it: the recorder's own log is on the same full disk, maybe unwritable too)
WRITE_EXIT = {errno.ENOSPC: 4, errno.EFBIG: 5, errno.EDQUOT: 6}
WRITE_EXIT_OTHER = 7
WRITE_REASONS = {
    4: "no space left on the device",
    5: "the file size limit was reached",
    6: "the disk quota was exceeded",
    7: "an I/O error",
}
# The derived channels' work (/world/poses, /formation/frame, /formation/error, /scene, a spec
# change) in batches: queued while a batch of wire messages is checked and logged, then done at
# the batch's end (Derive.settle), in the order it came, so the log holds the same messages.
# Measured side by side (bench/bench_lockstep.py --recorder tick batch): see the README.
DERIVE_BATCHED = False
ENV_DERIVE = "FORMATION_RECORDER_DERIVE"  # "tick" or "batch": the measurement's switch


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    scenario: object  # world.scenario.Scenario
    run_id: str
    out: str  # path of the MCAP file
    metadata: dict  # extra metadata (command line, ...)
    idle_timeout: float = 120.0  # [s wall] give up if the run never starts or stalls
    external: tuple[str, ...] = ()  # robots driven from outside the run (ROS 2): no hello
    live: object | None = None  # a world.mcaplog.LogTee that gets every message too (--live)


def package_versions() -> dict[str, str]:
    from importlib import metadata as md

    out = {}
    for name in ("formation-zenoh", "eclipse-zenoh", "pymunk", "mcap", "numpy"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "unknown"
    return out


class Derive:
    """Derived channels from the wire messages, written through a LogWriter."""

    def __init__(
        self,
        writer,
        scenario,
        run_id: str | None = None,
        external: tuple[str, ...] = (),
        batched: bool = DERIVE_BATCHED,
    ) -> None:
        from formation.agents.geometry import formation_error
        from formation.world.faultlog import FaultLog
        from formation.world.mcaplog import TF_CHANNEL, frame_transforms, laser_scan

        self.tf_channel, self.frame_transforms, self.laser_scan = (
            TF_CHANNEL,
            frame_transforms,
            laser_scan,
        )
        self.batched = batched  # the derived work queued until settle() (DERIVE_BATCHED)
        self._queue: list[tuple] = []
        self.w = writer
        self.sc = scenario
        self.formation_error = formation_error
        self.slots: dict[str, Slot] = dict(scenario.formation.followers)
        self.next_scene = 0.0
        self.next_path = 0.0
        self.next_trail = 0.0
        self.paths: dict[str, deque] = {r.id: deque(maxlen=TRAIL) for r in scenario.robots}
        self.t = 0.0  # [s] the run's newest simulated time seen
        self.k = -1  # the newest tick seen
        self.has_truth = False
        self.e_F: float | None = None  # [m] the newest e(F), for the progress summary
        self.modes: dict[str, str] = {}  # each follower's newest mode
        # e(F) of tick k waits for the input the leader applies from tick k (its state of k)
        self.pending: dict[int, tuple] = {}  # k -> (t, records, slots)
        self.inputs: dict[int, messages.LeaderStateMsg] = {}  # k -> the leader's state
        self._keys: dict[str, tuple] = {}  # key -> (kind, channel, robot or process id)
        self.run_id = run_id  # None: any run's keys (a log of one run's messages)
        T = scenario.control_period
        self.robots = frozenset(r.id for r in scenario.robots)
        self.scanners = {r.id: r.scanner for r in scenario.robots if r.scanner is not None}
        self.scan_k: dict[str, int] = {}  # robot -> newest tick of its scan logged
        self.ticks = wire.Ticks(T=T, K=wire.last_tick(scenario.duration, T), first=0)
        self.truth_k = -1
        self.spec_t = -1.0
        # every shape in force and from when [s]: e(F) of tick k takes the one in force at its
        # time, whichever of tick k's poses and the leader's spec of tick k came first
        self.shapes: list[tuple[float, dict[str, Slot]]] = [(0.0, dict(self.slots))]
        self.newest: dict[tuple[str, str], int] = {}  # (robot, frame kind) -> newest k logged
        self.hellos: dict[tuple[str, bool], int] = {}
        self._topics: dict[tuple[str, str], str] = {}  # (robot, frame kind) -> channel
        self.budget = wire.Budget(BUDGET_PER_TICK / T + BUDGET_SLACK)
        self.rejected = wire.Rejections()
        self.reject_budget = wire.Budget(REJECTS_PER_S)
        self.reject_records = 0
        self.invalid = 0  # messages that did not decode
        self.accepted = 0  # messages taken whole (a flood of rejected ones keeps no log open)
        self.unlogged = False  # the message in hand was valid but not logged (a repeat hello)
        self.world_ended = False  # the world's end event came (on the world's key)
        # the injected link faults: the receivers' fault models replayed on what they take
        # (world.faultlog), never what a robot reports (those go on FAULT_REPORTS)
        self.faultlog = FaultLog(scenario, external)
        self.write_spec(0.0, scenario.leader, self.slots)

    def write_spec(self, t: float, leader: str, slots: dict[str, Slot]) -> None:
        self.w.write(
            "/formation/spec",
            t,
            {
                "t": t,
                "leader": leader,
                "followers": {f: {"d_q": s.d_q, "l_q": s.l_q} for f, s in slots.items()},
            },
        )

    # frames of a robot's output, by kind: the channel each is logged on (as if it had come on
    # a key of its own); what a robot may send at all is protocol.wire's
    FRAME_TOPIC = {
        "cmd": "/wire/robot/{rid}/cmd",
        "peer": "/wire/robot/{rid}/state",
        "leader": "/wire/leader/state",
        "group": "/wire/leader/group",  # GroupStateMsg: the formation's e(F), the slow-down
        "passage": "/wire/leader/passage",  # PassageMsg: the sensed width, the outer offset
        "status": "/wire/robot/{rid}/status",
        "spec": "/wire/formation/spec",
        "fault": "/wire/robot/{rid}/fault",
    }
    # what each key of the world carries (protocol.wire: the key's owner's kinds)
    WORLD_KEYS = {
        key: next(cls for cls in messages.MESSAGE_TYPES if cls.KIND == kind)
        for key, kind in wire.WORLD_KINDS.items()
    }

    def _key(self, key: str) -> tuple:
        """(kind, channel, robot or process id) of a key; kind None for a key not of the run
        or of a robot not in the scenario. Cached for the run's keys only (hostile keys would
        grow the cache)."""
        known = self._keys.get(key)
        if known is not None:
            return known
        try:
            run, kind, rid = keys.parse(key)
        except ValueError:
            return (None, None, None)
        if run != self.run_id and self.run_id is not None:
            return (None, None, None)
        if kind == keys.OUTPUT and rid not in self.robots:
            return (None, None, None)
        if kind == keys.SCAN and rid not in self.scanners:
            return (None, None, None)
        if kind == keys.HELLO and rid not in self.robots and rid != "recorder":
            return (None, None, None)
        if kind == keys.ALIVE:
            return (None, None, None)
        known = self._keys[key] = (kind, "/wire/" + key.split("/", 2)[-1], rid)
        return known

    def on(self, key: str, raw: bytes) -> None:
        """Record one wire message (a robot's output: each of its frames) if its key's owner
        may send it (protocol.wire); reject it otherwise. Every message is decoded and
        validated before it is logged: nothing that is not a valid message lands on a
        channel of its own."""
        before = self.rejected.total + self.invalid
        self.unlogged = False
        self._on(key, raw)
        if self.rejected.total + self.invalid == before and not self.unlogged:
            self.accepted += 1

    def _on(self, key: str, raw: bytes) -> None:
        kind, topic, rid = self._key(key)
        if kind == keys.PROGRESS:  # the launcher's, derived from this log: not recorded
            return
        if kind is None:
            self.reject(key, wire.KEY, raw)
            return
        if kind == keys.HELLO:  # small, and logged only HELLOS_LOGGED times: no budget
            self.on_hello(key, topic, rid, raw)
            return
        if not self.budget.take(key, self.t):
            self.reject(key, wire.RATE, raw)
            return
        if kind != keys.OUTPUT:
            self.on_world(key, kind, topic, raw, rid)
            return
        try:
            frames = bundle.unpack(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        allowed = wire.frames_of(rid, self.sc.leader)
        for frame in frames:
            self.on_frame(key, rid, allowed, frame)

    def on_hello(self, key: str, topic: str, rid: str, raw: bytes) -> None:
        if len(raw) > wire.HELLO_MAX:
            self.reject(key, wire.SIZE, raw)
            return
        try:
            h = messages.Hello.decode(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        if h.src != rid:
            self.reject(key, wire.SENDER, raw)
            return
        # the handshake repeats every 50 ms while a process starts: the first few are enough
        n = self.hellos.get((rid, h.reply), 0)
        self.hellos[(rid, h.reply)] = n + 1
        if n < HELLOS_LOGGED:
            self.w.write(topic, self.t, messages.json_form(raw, h))
        else:
            self.unlogged = True

    def on_world(self, key: str, kind: str, topic: str, raw: bytes, rid: str | None) -> None:
        try:
            msg = self.WORLD_KEYS[kind].decode(raw)
        except KeyError:
            self.reject(key, wire.KEY, raw)
            return
        except messages.KindMismatchError:
            self.reject(key, wire.KIND, raw)
            return
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        if kind in (keys.CLOCK, keys.WORLD_TRUTH):
            robots = msg.poses if kind == keys.CLOCK else msg.robots
            if not robots.keys() <= self.robots:
                self.reject(key, wire.KEY, raw)
                return
        if kind == keys.SCAN:
            self.on_scan(key, topic, raw, rid, msg)
        elif kind == keys.CLOCK:
            why = self.ticks.verdict(msg.k, msg.t, time.monotonic())
            if why is not None:
                self.reject(key, why, raw)
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.on_tick(msg)
        elif kind == keys.WORLD_TRUTH:
            if msg.k != self.k or msg.k <= self.truth_k:
                self.reject(key, wire.TICK, raw)
                return
            self.truth_k = msg.k
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.has_truth = True
            self.on_truth(msg.k, msg.t, msg.robots)
        elif kind == keys.FAULT_EVENT:
            # the world's announcements of process faults; a robot's faults come in its output
            if msg.dst != "world" or msg.kind not in wire.PROCESS_FAULTS:
                self.reject(key, wire.SENDER, raw)
                return
            if not self.time_ok(msg.t):
                self.reject(key, wire.TIME, raw)
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.write_fault(msg)
        else:  # WORLD_EVENT
            if not self.time_ok(msg.t):
                self.reject(key, wire.TIME, raw)
                return
            self.w.write(topic, msg.t, messages.json_form(raw, msg))
            self.on_world_event(msg)

    def on_scan(self, key: str, topic: str, raw: bytes, rid: str, msg: messages.Scan) -> None:
        """A robot's scan from the world: its scanner's (protocol.wire.scan_verdict), one per
        tick, of the tick after the newest (the world puts it just before its tick, on the same
        link); logged as it came and as a foxglove.LaserScan on ``/agents/<id>/scan``."""
        why = wire.scan_verdict(msg, rid, self.scanners.get(rid))
        if why is None:
            if msg.k <= self.scan_k.get(rid, -1):
                why = wire.REPEAT
            elif (
                msg.k != self.k + 1
                or msg.k > self.ticks.K
                or not wire.tick_time_ok(msg.k, msg.t, self.sc.control_period)
            ):
                why = wire.TICK
        if why is not None:
            self.reject(key, why, raw)
            return
        self.scan_k[rid] = msg.k
        self.w.write(topic, msg.t, messages.json_form(raw, msg))
        self.w.write(f"/agents/{rid}/scan", msg.t, self.laser_scan(msg.t, msg))

    def time_ok(self, t: float) -> bool:
        """A simulated time near the run's: at most WINDOW ticks ahead of the newest tick."""
        return t <= self.t + WINDOW * self.sc.control_period

    def on_frame(self, key: str, rid: str, allowed: frozenset, frame: bytes) -> None:
        fk = bundle.kind_of(frame)
        if fk is not None and fk not in allowed:
            self.reject(key, wire.KIND, frame)
            return
        try:
            msg = messages.decode(frame)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, frame)
            return
        fk = msg.KIND
        if fk not in allowed:  # the kind hint lied (not possible for a valid frame; cheap)
            self.reject(key, wire.KIND, frame)
            return
        if fk == "spec":
            sender = msg.leader
        elif fk == "fault":
            sender = msg.dst  # a robot logs the faults of the links into it
        else:
            sender = msg.src
        if sender != rid:
            self.reject(key, wire.SENDER, frame)
            return
        topic = self._topics.get((rid, fk))
        if topic is None:  # rid is a robot of the scenario, fk a frame kind: bounded
            topic = self._topics[(rid, fk)] = self.FRAME_TOPIC[fk].format(rid=rid)
        if fk in ("spec", "fault"):
            if not self.time_ok(msg.t):
                self.reject(key, wire.TIME, frame)
                return
            if fk == "spec":
                if msg.t < self.spec_t:
                    self.reject(key, wire.REPEAT, frame)
                    return
                self.spec_t = msg.t
            self.w.write(topic, msg.t, messages.json_form(frame, msg))
            if fk == "fault":
                self.write_fault(msg, FAULT_REPORTS)
            else:
                k = int(round(msg.t / self.sc.control_period))  # the tick of its time
                self.faultlog.take(rid, fk, k, msg.t, frame)
                slots = {f: Slot(float(d), float(l)) for f, (d, l) in msg.followers.items()}
                self._derived(self._spec, msg.t, msg.leader, slots)
            return
        # tick-stamped: one per tick and kind, newer than the last, near the run's newest tick
        k = msg.k
        newest = self.newest.get((rid, fk), -1)
        if k <= newest:
            self.reject(key, wire.REPEAT, frame)
            return
        if k > self.k + WINDOW or not wire.tick_time_ok(k, msg.t, self.sc.control_period):
            self.reject(key, wire.TICK, frame)
            return
        self.newest[(rid, fk)] = k
        logged = messages.json_form(frame, msg)
        self.w.write(topic, msg.t, logged)
        self.faultlog.take(rid, fk, k, msg.t, frame)
        if fk == "status":
            self.w.write(f"/agents/{rid}/status", msg.t, logged)
            if msg.mode != "LEAD":  # a law's own word is "LAW" in the progress line
                self.modes[rid] = msg.mode if msg.mode in messages.MODES else "LAW"
        elif fk == "passage":  # the leader's sensed width (agents.passage), for review
            self.w.write(f"/agents/{rid}/passage", msg.t, logged)
        elif fk == "leader":  # the leader's own key (checked above): its input, e(F)'s frame
            self.on_leader(msg)

    def reject(self, key: str, reason: str, raw: bytes) -> None:
        """Count a rejected message; log a short record of it on REJECTED, at most
        REJECTS_PER_S per simulated second and REJECTS_MAX in all."""
        self.rejected.add(reason)
        if self.reject_records >= REJECTS_MAX or not self.reject_budget.take("", self.t):
            return
        self.reject_records += 1
        self.w.write(REJECTED, self.t, self._reject_record(key, reason, raw))

    def _reject_record(self, key: str, reason: str, raw: bytes) -> dict:
        return {
            "t": self.t,
            "key": key[:KEY_SHOWN],
            "reason": reason,
            "kind": (bundle.kind_of(raw) or "")[:32] if isinstance(raw, bytes) else "",
            "size": len(raw),
            "rejected": self.rejected.as_dict(),
        }

    def close(self) -> None:
        """The replayed faults not yet written, and the rejections' totals, once at the end
        (beyond the records' caps)."""
        for ev in self.faultlog.finish():
            self.write_fault(ev)
        if self.rejected.total:
            self.w.write(
                REJECTED,
                self.t,
                {
                    "t": self.t,
                    "key": "",
                    "reason": "total",
                    "kind": "",
                    "size": 0,
                    "rejected": self.rejected.as_dict(),
                },
            )

    def write_invalid(self, key: str, error: Exception, raw: bytes) -> None:
        """Count a message that does not decode; log a short record of it (as for rejections,
        at most REJECTS_PER_S per simulated second and REJECTS_MAX in all)."""
        self.invalid += 1
        if self.invalid > REJECTS_MAX or not self.reject_budget.take("invalid", self.t):
            return
        self.w.write(
            "/wire/invalid",
            self.t,
            {"key": key[:KEY_SHOWN], "error": str(error)[:200], "size": len(raw)},
        )

    def write_fault(self, msg, channel: str = "/faults/events") -> None:
        """A fault event: an injected one on /faults/events (the world's process faults, the
        replayed link faults), or a robot's report of one on FAULT_REPORTS."""
        self.w.write(
            channel,
            msg.t,
            {"t": msg.t, "kind": msg.kind, "src": msg.src, "dst": msg.dst, "detail": msg.detail},
        )

    def on_tick(self, msg) -> None:
        now = time.monotonic()
        if self.k >= 0 and msg.k > self.k + 1:
            log.warning(
                "recorder: ticks %d-%d (t=%.1f-%.1f s) never came: the link to the run "
                "was closed (this process frozen or cut off longer than the zenoh lease?)",
                self.k + 1,
                msg.k - 1,
                self.t + self.sc.control_period,
                msg.t - self.sc.control_period,
            )
        self.ticks.take(msg.k, now)
        self.k = msg.k
        self.t = msg.t
        for ev in self.faultlog.tick(msg.k):
            self.write_fault(ev)
        if not self.has_truth:  # without sensor noise the world sends no separate truth
            self.on_truth(msg.k, msg.t, msg.poses)

    def _derived(self, work, *args) -> None:
        """Do derived work now, or (batched) at the end of the batch, in the order it came."""
        if self.batched:
            self._queue.append((work, args))
        else:
            work(*args)

    def settle(self) -> None:
        """Do the derived work queued during a batch (batched; nothing otherwise)."""
        queue, self._queue = self._queue, []
        for work, args in queue:
            work(*args)

    def _spec(self, t: float, leader: str, slots: dict[str, Slot]) -> None:
        if slots != self.slots:
            self.slots = slots
            self.shapes.append((t, slots))
            self.write_spec(t, leader, slots)

    def on_truth(self, k: int, t: float, records) -> None:
        self.t = t  # the run's time, for every check of the messages that follow: now
        self._derived(self._truth, k, t, records)

    def _truth(self, k: int, t: float, records) -> None:
        robots = {
            r: {"x": p.x, "y": p.y, "yaw": p.yaw, "v": p.v, "omega": p.omega}
            for r, p in records.items()
        }
        self.w.write("/world/poses", t, {"t": t, "robots": robots})
        if self.scanners:  # the frames the scans are drawn in
            frames = {r: records[r] for r in self.scanners if r in records}
            self.w.write(self.tf_channel, t, self.frame_transforms(t, frames))
        poses = {r: Pose(p.x, p.y, p.yaw) for r, p in records.items()}
        slots = {f: s for f, s in self.slots.items() if f in poses}
        if self.sc.leader in records and slots:
            self.pending[k] = (t, records, slots)
            if k in self.inputs:
                self.write_error(k)
        # a tick whose leader state never came (leader dead, or its state lost on the way)
        for old in [j for j in self.pending if j <= k - INPUT_WAIT]:
            self.write_error(old)
        for old in [j for j in self.inputs if j <= k - INPUT_KEEP]:
            del self.inputs[old]
        if t + 1e-9 >= self.next_trail:
            self.next_trail = t + TRAIL_STEP
            for r, p in poses.items():
                self.paths.setdefault(r, deque(maxlen=TRAIL)).append((p.x, p.y))
        if t + 1e-9 >= self.next_scene:
            self.next_scene = t + SCENE_PERIOD
            # paths and the static scene persist in a viewer until replaced: sent less often
            if t + 1e-9 >= self.next_path:
                self.next_path = t + PATH_PERIOD
                paths = {r: list(pts) for r, pts in self.paths.items()}
                self.w.scene(t, poses, paths, self.sc.obstacles, self.sc.arena, self.sc.leader)
            else:
                self.w.scene(t, poses, leader=self.sc.leader)

    def on_leader(self, msg: messages.LeaderStateMsg) -> None:
        """The leader's state of tick k: its pose and the input u_p (v, omega, curvature) it
        applies from t, the frame of the formation error of tick k (Sec. 2, eq 1)."""
        self._derived(self._leader, msg)

    def _leader(self, msg: messages.LeaderStateMsg) -> None:
        self.inputs[msg.k] = msg
        if msg.k in self.pending:
            self.write_error(msg.k)

    def flush(self) -> None:
        """The derived work still queued; the formation error of every tick still waiting for
        the leader's state."""
        self.settle()
        for k in sorted(self.pending):
            self.write_error(k)

    def write_error(self, k: int) -> None:
        """``/formation/frame`` and ``/formation/error`` of tick k: e(F) (eq 3, Q(L) of the
        current frame) in the frame of the leader's input, with e_F_fixed (the straight
        segment's Q(L)) and e_F_measured (the frame of the leader's measured v, omega)."""
        t, records, slots = self.pending.pop(k)
        in_force = next(sl for t0, sl in reversed(self.shapes) if t0 <= t + 1e-9)
        slots = {f: s for f, s in in_force.items() if f in records}
        msg = self.inputs.get(k)
        before = [j for j in self.inputs if j < k]
        lead = records[self.sc.leader]
        if msg is not None:
            source, v, omega, k_p = "command", msg.v, msg.omega, msg.curvature
        elif before:
            last = self.inputs[max(before)]  # the newest input the leader announced before k
            source, v, omega, k_p = "held", last.v, last.omega, last.curvature
        else:
            source, v, omega = "measured", lead.v, lead.omega
            k_p = curvature_of(Twist(v, omega))
        k_meas = curvature_of(Twist(lead.v, lead.omega))
        poses = {r: Pose(p.x, p.y, p.yaw) for r, p in records.items()}
        leader = self.sc.leader
        fe = self.formation_error(poses, leader, Twist(v, omega), slots, matrices=False, k=k_p)
        fm = self.formation_error(poses, leader, Twist(lead.v, lead.omega), slots, matrices=False)
        self.e_F = float(fe.e_F)
        self.w.write(
            "/formation/frame",
            t,
            {
                "t": t,
                "leader": leader,
                "source": source,
                "v": float(v),
                "omega": float(omega),
                "k": float(k_p),
                "k_measured": float(k_meas),
            },
        )
        self.w.write(
            "/formation/error",
            t,
            {
                "t": t,
                "e_F": float(fe.e_F),
                "e_D": float(fe.e_D),
                "e_L": float(fe.e_L),
                "e_F_fixed": float(fe.e_F_fixed),
                "e_F_measured": float(fm.e_F),
                "k": float(k_p),
                "frame": source,
                "followers": {
                    f: {
                        "d": float(e.d),
                        "l": float(e.l),
                        "e_d": float(e.e_d),
                        "e_l": float(e.e_l),
                    }
                    for f, e in fe.followers.items()
                },
            },
        )

    def progress(self) -> messages.Progress:
        """The running summary: newest simulated time, e(F) and each follower's mode."""
        return messages.Progress(t=self.t, e_F=self.e_F, modes=dict(self.modes))

    def on_world_event(self, msg) -> None:
        t = msg.t
        try:
            detail = json.loads(msg.detail) if msg.detail else {}
        except ValueError:
            detail = {"text": msg.detail}
        if msg.kind == "contact":
            self.w.write(
                "/world/contacts",
                t,
                {
                    "t": t,
                    "a": detail.get("a"),
                    "b": detail.get("b"),
                    "impulse": detail.get("impulse", 0.0),
                    "kind": detail.get("contact", "robot-robot"),
                },
            )
            return
        self.w.write("/world/events", t, {"t": t, "kind": msg.kind, "detail": detail})
        level = "WARNING" if msg.kind in ("unresponsive", "abort", "recorder_back") else "INFO"
        self.w.log(t, level, f"{msg.kind}: {json.dumps(detail)}", "world")
        if msg.kind in ("end", "abort"):
            # information, not a command: the recorder stops once the world's token is gone too
            self.world_ended = True


def main(cfg: RecorderConfig, session) -> int:
    """Record the run until the world ends it, SIGINT/SIGTERM, or idle_timeout."""
    # The recorder runs at normal priority: a starved recorder does not read its socket, and
    # the router's puts to it then wait (measured: nice 10 made 16 robots 40% slower).
    from formation.world.mcaplog import LogWriteError

    sc = cfg.scenario
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    meta = {
        "run_id": cfg.run_id,
        "scenario": sc.name,
        "scenario_source": sc.source,
        "seed": str(sc.seed),
        "control_period": str(sc.control_period),
        "duration": str(sc.duration),
        "band": str(sc.control.e_2),
        "leader": sc.leader,
        "versions": json.dumps(package_versions()),
        "scenario_toml": sc.text,
        **{k: str(v) for k, v in cfg.metadata.items()},
    }
    try:
        return _record(cfg, session, stop, meta)
    except LogWriteError as e:
        rc = WRITE_EXIT.get(e.errno, WRITE_EXIT_OTHER)
        # one line, no traceback; the launcher reads the reason from the exit code too, since
        # this process's own log may be on the same full disk (logging then drops the line)
        log.error("recorder: stopped: %s", e)
        return rc


def _record(cfg: RecorderConfig, session, stop: threading.Event, meta: dict) -> int:
    import zenoh
    from formation.world.mcaplog import LogWriter

    sc = cfg.scenario
    written = 0
    with LogWriter(cfg.out, meta, tee=cfg.live) as writer:  # type: ignore[arg-type]
        batched = {"tick": False, "batch": True}.get(os.environ.get(ENV_DERIVE, ""), DERIVE_BATCHED)
        derive = Derive(writer, sc, cfg.run_id, cfg.external, batched=batched)
        if cfg.live is not None:
            writer.declare(LIVE_CHANNELS + tuple(f"/agents/{r.id}/status" for r in sc.robots))
        run = cfg.run_id
        # The world's token: the run has ended when the world says so and its token is gone
        # (a message alone, real or forged, does not stop the log).
        world_key = keys.alive(run, "world", "world")
        world_gone = threading.Event()

        def on_world_token(sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                world_gone.set()
            else:
                world_gone.clear()

        sub_world = session.liveliness().declare_subscriber(world_key, on_world_token, history=True)
        # Zenoh queues the samples in its own channel, without the GIL; this loop takes them
        # in batches every DRAIN_PERIOD, not one thread hand-off per message.
        sub = session.declare_subscriber(
            keys.everything(run), zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )

        def drain(limit: int):
            out = []
            for _ in range(limit):
                sample = sub.try_recv()
                if sample is None:
                    break
                out.append((str(sample.key_expr), sample.payload.to_bytes()))
            return out

        def record(batch) -> int:
            for key, raw in batch:
                derive.on(key, raw)
            derive.settle()
            return len(batch)

        # ready once every robot has answered its hello request: no tick-0 message is lost
        robots = {r.id for r in sc.robots} - set(cfg.external)
        heard: set[str] = set()
        early: list = []  # what came before the handshake ended, recorded in order
        pub_hello = session.declare_publisher(keys.hello(run, "recorder"))
        request = messages.Hello(src="recorder").encode()
        deadline = time.monotonic() + cfg.idle_timeout
        while not robots <= heard and not stop.is_set() and time.monotonic() < deadline:
            pub_hello.put(request)
            stop.wait(0.02)
            for key, raw in drain(CHANNEL_CAPACITY):
                early.append((key, raw))
                try:
                    msg = messages.Hello.decode(raw)
                except messages.ProtocolError:
                    continue
                if key == keys.hello(run, msg.src):  # a hello counts on its sender's key only
                    heard.add(msg.src)
        if not robots <= heard:
            log.warning("recorder: no hello from %s", sorted(robots - heard))
        written += record(early)
        token = session.liveliness().declare_token(keys.alive(run, "recorder", "recorder"))
        log.info(
            "recorder: writing %s for run %s (derived channels %s)",
            cfg.out,
            run,
            "in batches" if batched else "per tick",
        )
        # the launcher's progress line comes from here, not from every status of every tick
        pub_progress = session.declare_publisher(
            keys.progress(run), allowed_destination=zenoh.Locality.REMOTE
        )
        last = last_progress = time.monotonic()
        said_last = False
        try:
            while True:
                batch = drain(CHANNEL_CAPACITY)
                taken = derive.accepted
                written += record(batch)
                now = time.monotonic()
                if not said_last and derive.k == derive.ticks.K and derive.k not in derive.pending:
                    # when the log caught up with the world's end: the recorder's lag (bench/)
                    said_last = True
                    log.info(
                        "recorder: the last tick k=%d (t=%.2f s) is written", derive.k, derive.t
                    )
                if derive.accepted != taken:  # rejected messages do not keep the run open
                    last = now
                    if now - last_progress >= PROGRESS_PERIOD:
                        last_progress = now
                        pub_progress.put(derive.progress().encode())
                if stop.is_set():
                    break
                if derive.world_ended and now - last > QUIET and world_gone.is_set():
                    if _world_absent(session, world_key):
                        break
                    world_gone.clear()  # a token on the world's key is still there
                if now - last > cfg.idle_timeout:
                    log.error("recorder: nothing for %.0f s; closing", cfg.idle_timeout)
                    break
                if len(batch) < CHANNEL_CAPACITY:
                    stop.wait(DRAIN_PERIOD)
        finally:
            token.undeclare()
            rest = drain(CHANNEL_CAPACITY)  # the channel goes with its subscriber
            sub.undeclare()
            sub_world.undeclare()
            written += record(rest)
            derive.flush()
            derive.close()
    log.info("recorder: %d messages recorded to %s", written, cfg.out)
    if derive.rejected.total:
        log.warning("recorder: rejected %s", derive.rejected.as_dict())
    return 0


def _world_absent(session, world_key: str) -> bool:
    """Whether no liveliness token is on the world's key (a get: a deletion seen on the
    subscriber may be another session's token on that key, not the world's)."""
    replies = session.liveliness().get(world_key, timeout=1.0)
    for reply in replies:
        if reply.ok is not None:
            return False
    return True

"""The recorder process: every message of a run, and the derived channels, into one MCAP file.

It subscribes to ``formation/<run>/**`` and writes each wire message as it came (``/wire/...``),
plus the derived channels that docs/CONTRACTS.md and the README specify: ``/world/poses`` and
``/formation/spec`` (the public contract), ``/formation/error`` (D, L, e(F) from the ground
truth), ``/agents/<id>/status``, ``/world/contacts``, ``/world/events``, ``/faults/events``,
``/scene`` (foxglove.SceneUpdate) and ``/log`` (foxglove.Log). Log time is simulated time.

Small chunks (LogWriter's default) bound what a killed recorder loses to about the open chunk;
a clean stop (the world's ``end`` event, SIGINT or SIGTERM) writes the summary.
"""

from __future__ import annotations

import json
import logging
import re
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass

from agents.core import Pose, Slot, Twist
from agents.geometry import curvature_of
from protocol import bundle, keys, messages

log = logging.getLogger("formation.recorder")

SCENE_PERIOD = 1.0  # [s sim] between two /scene updates of the robots
PATH_PERIOD = 5.0  # [s sim] between two updates of the paths (the costly part of a scene)
TRAIL_STEP = 0.5  # [s sim] between two points of a robot's path
DRAIN_PERIOD = 0.02  # [s wall] between two batches taken from zenoh's channel
CHANNEL_CAPACITY = 1 << 16  # samples zenoh may hold for the recorder between two batches
PROGRESS_PERIOD = 0.25  # [s wall] between two progress summaries for the launcher
QUIET = 0.3  # [s wall] after the world's end, stop once nothing came for this long
TRAIL = 200  # points kept per robot path in /scene (100 s at TRAIL_STEP)
INPUT_WAIT = 2  # [ticks] e(F) of tick k waits this long for the leader's state of tick k
INPUT_KEEP = 16  # [ticks] the leader's states kept for a tick whose own state never came
_T_FIELD = re.compile(rb'"t":(-?[0-9][0-9.eE+-]*)')


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    scenario: object  # world.scenario.Scenario
    run_id: str
    out: str  # path of the MCAP file
    metadata: dict  # extra metadata (command line, ...)
    idle_timeout: float = 120.0  # [s wall] give up if the run never starts or stalls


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

    def __init__(self, writer, scenario) -> None:
        from agents.geometry import formation_error

        self.w = writer
        self.sc = scenario
        self.formation_error = formation_error
        self.slots: dict[str, Slot] = dict(scenario.formation.followers)
        self.next_scene = 0.0
        self.next_path = 0.0
        self.next_trail = 0.0
        self.paths: dict[str, deque] = {r.id: deque(maxlen=TRAIL) for r in scenario.robots}
        self.ended = False
        self.t = 0.0  # [s] the run's newest simulated time seen
        self.k = -1  # the newest tick seen
        self.has_truth = False
        self.e_F: float | None = None  # [m] the newest e(F), for the progress summary
        self.modes: dict[str, str] = {}  # each follower's newest mode
        # e(F) of tick k waits for the input the leader applies from tick k (its state of k)
        self.pending: dict[int, tuple] = {}  # k -> (t, records, slots)
        self.inputs: dict[int, messages.LeaderStateMsg] = {}  # k -> the leader's state
        self._keys: dict[str, tuple] = {}  # key -> (kind, topic, frame topics, other topic)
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
    # a key of its own), and whether a derived channel needs it decoded
    FRAME_TOPIC = {
        "cmd": ("/wire/robot/{rid}/cmd", False),
        "peer": ("/wire/robot/{rid}/state", False),
        "leader": ("/wire/leader/state", True),  # its input u_p: the frame of e(F)
        "status": ("/wire/robot/{rid}/status", True),
        "spec": ("/wire/formation/spec", True),
    }

    def _frame_topics(self, rid: str | None) -> dict[str, tuple[str, bool]]:
        """For robot ``rid``'s output: frame kind -> (channel, decode it?). Only the leader
        speaks for the leader; any other frame goes to ``/wire/robot/<rid>/other``, decoded."""
        out = {}
        for kind, (topic, decode) in self.FRAME_TOPIC.items():
            if kind in ("leader", "spec") and rid != self.sc.leader:
                continue
            out[kind] = (topic.format(rid=rid), decode)
        return out

    def on(self, key: str, raw: bytes) -> None:
        """Record one wire message (a robot's output: each of its frames); decode (and
        validate) only what a derived channel needs."""
        known = self._keys.get(key)
        if known is None:
            rid = None
            try:
                _, kind, rid = keys.parse(key)
            except ValueError:
                kind = "unknown"
            suffix = key.split("/", 2)[-1] if key.count("/") >= 2 else key
            frames = self._frame_topics(rid) if kind == keys.OUTPUT else {}
            known = self._keys[key] = (kind, "/wire/" + suffix, frames, f"/wire/robot/{rid}/other")
        kind, topic, frame_topics, other = known
        if kind == keys.PROGRESS:  # the launcher's, derived from this log: not recorded
            return
        if kind == keys.HELLO:
            self.write_raw(topic, raw)
            return
        if kind != keys.OUTPUT:
            self.one(key, topic, raw)
            return
        try:
            frames = bundle.unpack(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        for frame in frames:
            where = frame_topics.get(bundle.kind_of(frame) or "")
            if where is None:
                self.one(key, other, frame)
            elif where[1]:
                self.one(key, where[0], frame)
            else:
                self.write_raw(where[0], frame)

    def write_raw(self, topic: str, raw: bytes) -> None:
        """Log a message as it came, without decoding it."""
        # log time: the message's own stamp when it has a sane one, else the run's time
        m = _T_FIELD.search(raw)
        t = float(m.group(1)) if m else self.t
        if not (0.0 <= t < 1e9):
            t = self.t
        self.w.write(topic, t, raw)

    def write_invalid(self, key: str, error: Exception, raw: bytes) -> None:
        self.w.write(
            "/wire/invalid", self.t, {"key": key, "error": str(error)[:200], "size": len(raw)}
        )

    def one(self, key: str, topic: str, raw: bytes) -> None:
        """Log one message and feed the derived channels that need it."""
        try:
            msg = messages.decode(raw)
        except messages.ProtocolError as e:
            self.write_invalid(key, e, raw)
            return
        t = float(getattr(msg, "t", self.t))
        self.w.write(topic, t, raw)
        if isinstance(msg, messages.GroundTruth):
            self.has_truth = True
            self.on_truth(msg.k, msg.t, msg.robots)
        elif isinstance(msg, messages.Tick):
            if self.k >= 0 and msg.k > self.k + 1:
                log.warning(
                    "recorder: ticks %d-%d (t=%.1f-%.1f s) never came: the link to the run "
                    "was closed (this process frozen or cut off longer than the zenoh lease?)",
                    self.k + 1,
                    msg.k - 1,
                    self.t + self.sc.control_period,
                    msg.t - self.sc.control_period,
                )
            self.k = max(self.k, msg.k)
            self.t = msg.t
            if not self.has_truth:  # without sensor noise the world sends no separate truth
                self.on_truth(msg.k, msg.t, msg.poses)
        elif isinstance(msg, messages.FormationSpecMsg):
            slots = {f: Slot(float(d), float(l)) for f, (d, l) in msg.followers.items()}
            if slots != self.slots:
                self.slots = slots
                self.write_spec(msg.t, msg.leader, slots)
        elif isinstance(msg, messages.LeaderStateMsg):
            self.on_leader(msg)
        elif isinstance(msg, messages.AgentStatus):
            self.w.write(f"/agents/{msg.src}/status", t, raw)
            if msg.mode != "LEAD":
                self.modes[msg.src] = msg.mode
        elif isinstance(msg, messages.FaultEvent):
            self.w.write(
                "/faults/events",
                t,
                {"t": t, "kind": msg.kind, "src": msg.src, "dst": msg.dst, "detail": msg.detail},
            )
        elif isinstance(msg, messages.WorldEvent):
            self.on_world_event(msg)

    def on_truth(self, k: int, t: float, records) -> None:
        self.t = t
        robots = {
            r: {"x": p.x, "y": p.y, "yaw": p.yaw, "v": p.v, "omega": p.omega}
            for r, p in records.items()
        }
        self.w.write("/world/poses", t, {"t": t, "robots": robots})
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
        if msg.src != self.sc.leader:
            return
        self.inputs[msg.k] = msg
        if msg.k in self.pending:
            self.write_error(msg.k)

    def flush(self) -> None:
        """The formation error of every tick still waiting for the leader's state."""
        for k in sorted(self.pending):
            self.write_error(k)

    def write_error(self, k: int) -> None:
        """``/formation/frame`` and ``/formation/error`` of tick k: e(F) (eq 3, Q(L) of the
        current frame) in the frame of the leader's input, with e_F_fixed (the straight
        segment's Q(L)) and e_F_measured (the frame of the leader's measured v, omega)."""
        t, records, slots = self.pending.pop(k)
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
            self.ended = True


def main(cfg: RecorderConfig, session) -> int:
    """Record the run until the world ends it, SIGINT/SIGTERM, or idle_timeout."""
    # The recorder runs at normal priority: a starved recorder does not read its socket, and
    # the router's puts to it then wait (measured: nice 10 made 16 robots 40% slower).
    import zenoh

    from world.mcaplog import LogWriter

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
    written = 0
    with LogWriter(cfg.out, meta) as writer:
        derive = Derive(writer, sc)
        run = cfg.run_id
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
            return len(batch)

        # ready once every robot has answered its hello request: no tick-0 message is lost
        robots = {r.id for r in sc.robots}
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
                    msg = messages.decode(raw)
                except messages.ProtocolError:
                    continue
                if isinstance(msg, messages.Hello):
                    heard.add(msg.src)
        if not robots <= heard:
            log.warning("recorder: no hello from %s", sorted(robots - heard))
        written += record(early)
        token = session.liveliness().declare_token(keys.alive(run, "recorder", "recorder"))
        log.info("recorder: writing %s for run %s", cfg.out, run)
        # the launcher's progress line comes from here, not from every status of every tick
        pub_progress = session.declare_publisher(
            keys.progress(run), allowed_destination=zenoh.Locality.REMOTE
        )
        last = last_progress = time.monotonic()
        try:
            while True:
                batch = drain(CHANNEL_CAPACITY)
                written += record(batch)
                now = time.monotonic()
                if batch:
                    last = now
                    if now - last_progress >= PROGRESS_PERIOD:
                        last_progress = now
                        pub_progress.put(derive.progress().encode())
                if stop.is_set():
                    break
                if derive.ended and now - last > QUIET:
                    break
                if now - last > cfg.idle_timeout:
                    log.error("recorder: nothing for %.0f s; closing", cfg.idle_timeout)
                    break
                if len(batch) < CHANNEL_CAPACITY:
                    stop.wait(DRAIN_PERIOD)
        finally:
            token.undeclare()
            rest = drain(CHANNEL_CAPACITY)  # the channel goes with its subscriber
            sub.undeclare()
            written += record(rest)
            derive.flush()
    log.info("recorder: %d messages recorded to %s", written, cfg.out)
    return 0

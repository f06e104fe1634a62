"""The recorder process: every message of a run, and the derived channels, into one MCAP file.

It subscribes to ``formation/<run>/**`` and writes each wire message (``/wire/...``) in the
documented JSON layout (a binary frame, protocol.codec, transcoded once it has validated),
plus the derived channels that docs/CONTRACTS.md and the README specify: ``/world/poses`` and
``/formation/spec`` (the public contract), ``/formation/error`` (D, L, e(F) from the ground
truth), ``/agents/<id>/status``, ``/world/contacts``, ``/world/events``, ``/faults/events``,
``/scene`` (foxglove.SceneUpdate), ``/log`` (foxglove.Log) and, for a robot with a range
scanner, ``/agents/<id>/scan`` (foxglove.LaserScan) with its frame on ``/tf``
(foxglove.FrameTransforms). Log time is simulated time.

This module is the process (the handshake, the drain loop, the end of the log); the checks of
every wire message are world/recorder_intake.py, the derived channels world/recorder_derive.py
(their names are re-exported here).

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
from dataclasses import dataclass

from formation.protocol import keys, messages
from formation.world.recorder_derive import (
    DERIVE_BATCHED,
    INPUT_KEEP,
    INPUT_WAIT,
    PATH_PERIOD,
    SCENE_PERIOD,
    TRAIL,
    TRAIL_STEP,
    Derive,
)
from formation.world.recorder_intake import (
    BUDGET_PER_TICK,
    BUDGET_SLACK,
    FAULT_REPORTS,
    HELLOS_LOGGED,
    KEY_SHOWN,
    REJECTED,
    REJECTS_MAX,
    REJECTS_PER_S,
    WINDOW,
    Intake,
)

__all__ = [
    "BUDGET_PER_TICK",
    "BUDGET_SLACK",
    "CHANNEL_CAPACITY",
    "DERIVE_BATCHED",
    "DRAIN_PERIOD",
    "ENV_DERIVE",
    "FAULT_REPORTS",
    "HELLOS_LOGGED",
    "INPUT_KEEP",
    "INPUT_WAIT",
    "KEY_SHOWN",
    "LIVE_CHANNELS",
    "PATH_PERIOD",
    "PROGRESS_PERIOD",
    "QUIET",
    "REJECTED",
    "REJECTS_MAX",
    "REJECTS_PER_S",
    "SCENE_PERIOD",
    "TRAIL",
    "TRAIL_STEP",
    "WINDOW",
    "WRITE_EXIT",
    "WRITE_EXIT_OTHER",
    "WRITE_REASONS",
    "Derive",
    "Intake",
    "RecorderConfig",
    "main",
    "package_versions",
]

log = logging.getLogger("formation.recorder")

DRAIN_PERIOD = 0.02  # [s wall] between two batches taken from zenoh's channel
CHANNEL_CAPACITY = 1 << 16  # samples zenoh may hold for the recorder between two batches
PROGRESS_PERIOD = 0.25  # [s wall] between two progress summaries for the launcher
QUIET = 0.3  # [s wall] after the world's end, stop once nothing came for this long
NOTICE_HOLD = 1.0  # [s wall] after the launcher's end notice, for the world's token to go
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
    from formation.world.server import EndNotice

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
        notice, noticed = EndNotice.from_env(), None  # the launcher's word that the world ended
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
                if noticed is None and notice.poll():
                    noticed = now
                if derive.world_ended and noticed is not None and now - last > QUIET:
                    if now - noticed > NOTICE_HOLD:  # a foreign token holds the world's key
                        log.info("recorder: the launcher says the world ended; closing")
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

"""``formation run``: start world, recorder and one process per robot; watch; summarize.

The launcher owns the processes. It shows progress (simulated time, e(F), each follower's mode),
carries out the process faults the world announces (SIGKILL and restart, SIGSTOP and SIGCONT),
stops everything cleanly at the end, on Ctrl-C, and when the world or the recorder dies, and
prints the summary table it also writes to ``DIR/summary.json``. A robot process that dies
without a scheduled fault is reported; the world carries on without it.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from formation.overrides import override_argv
from protocol import keys, messages
from protocol.session import direct

log = logging.getLogger("formation.run")

# The run's topology on loopback (see launch()); FORMATION_MODE_WORLD=peer and
# FORMATION_MODE_OTHERS=peer give the peer mesh instead.
MODE_WORLD = os.environ.get("FORMATION_MODE_WORLD", "router")
MODE_OTHERS = os.environ.get("FORMATION_MODE_OTHERS", "client")
STOP_GRACE = 5.0  # [s wall] for a process to exit after SIGINT before SIGKILL
STALLED = 30.0  # [s wall] without progress: a recorder that exits then was starved, not broken


def free_port() -> int:
    """A free TCP port on loopback (bound then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, world: Child, timeout: float) -> bool:
    """Whether the world's router accepts TCP connections on loopback ``port`` in time."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and world.alive():
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.01)
    return False


def run_id_for(name: str, seed: int) -> str:
    base = re.sub(r"[^A-Za-z0-9_-]", "-", name)[:40]
    return f"{base}-{seed}-{secrets.token_hex(3)}"


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    expected_exit: bool = False  # a scheduled kill
    frozen: bool = False
    reported: bool = False

    def start(self, env: dict) -> None:
        fh = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                self.argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
            )
        finally:
            fh.close()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass


@dataclass
class Progress:
    """What the launcher hears of the run, for its progress line."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    t: float = 0.0
    modes: dict[str, str] = field(default_factory=dict)
    e_F: float | None = None  # [m] the recorder's newest e(F)
    advanced: float = field(default_factory=time.monotonic)  # [s wall] when t last grew
    ended: bool = False
    faults: list = field(default_factory=list)  # process faults to carry out


def launch(sc, ns) -> int:
    """Run scenario ``sc`` as separate processes; 0 when the run completed and was recorded."""
    seed = sc.seed
    out = Path(ns.out or f"runs/{sc.name}-{seed}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    mcap_path = out / "run.mcap"
    if mcap_path.exists():
        mcap_path.unlink()
    run = run_id_for(sc.name, seed)
    port = free_port()
    # The world's session is the run's router (zenoh routes in its own threads, outside the
    # GIL); every other process is a client of it. A peer mesh without multicast needs every
    # pair of peers to meet through gossip, which sometimes leaves a pair unlinked.
    listen = ["--mode", MODE_WORLD, "--listen", f"tcp/127.0.0.1:{port}"]
    connect = ["--mode", MODE_OTHERS, "--connect", f"tcp/127.0.0.1:{port}"]
    scen_arg = sc.source[len("builtin:") :] if sc.source.startswith("builtin:") else sc.source
    common = [scen_arg, "--run-id", run, *override_argv(ns)]
    base = [sys.executable, "-m", "formation.cli"]
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.pop("ZENOH_CONFIG", None)  # the launcher's loopback settings are explicit

    from formation import ros2cli  # ROS 2 (issue 19): the world's flags, robots left outside

    world_argv = [*base, "world", *common, "--deadline", str(ns.deadline), *listen]
    world_argv += ros2cli.world_argv(ns)
    external = ros2cli.external(ns)
    if ns.realtime:
        world_argv += ["--realtime", str(ns.realtime)]
    live = ["--live", ns.live] if getattr(ns, "live", None) else []
    if live:
        from formation.live import FOXGLOVE_APP, parse_address, ws_url

        url = ws_url(*parse_address(ns.live))
        log.info(
            "live: open %s in Foxglove (Open connection), or %s", url, FOXGLOVE_APP.format(url=url)
        )
    children: dict[str, Child] = {
        "world": Child("world", world_argv, out / "logs" / "world.log"),
        "recorder": Child(
            "recorder",
            [*base, "recorder", *common, "--out", str(mcap_path), *live, *connect]
            + [f"--external={rid}" for rid in sorted(external)],
            out / "logs" / "recorder.log",
        ),
    }
    for r in sc.robots:
        if r.id in external:
            continue
        children[r.id] = Child(
            r.id, [*base, "agent", *common, "--robot", r.id, *connect], out / "logs" / f"{r.id}.log"
        )
    for c in children.values():
        c.log_path.write_bytes(b"")

    import zenoh

    from protocol.session import open_session

    interrupted = threading.Event()
    old_int = signal.signal(signal.SIGINT, lambda s, f: interrupted.set())
    old_term = signal.signal(signal.SIGTERM, lambda s, f: interrupted.set())
    prog = Progress()
    t_start = time.monotonic()
    log.info("run %s: %s, seed %d, %d robots -> %s", run, sc.name, seed, len(sc.robots), out)
    children["world"].start(env)
    if not wait_listening(port, children["world"], 30.0):
        _finish(children, True)
        print(
            f"formation: run failed: the world never listened on port {port}; "
            f"see {children['world'].log_path}",
            file=sys.stderr,
        )
        return 1
    # where to attach to the run (a subscriber, a viewer): the world's session is its router
    log.info("run %s: router listening on tcp/127.0.0.1:%d", run, port)
    for name, c in children.items():
        if name != "world":
            c.start(env)
    reason = None
    deaths: list[str] = []
    try:
        # the scenario's session settings, as its processes have them, on the run's router
        mine = replace(sc.zenoh, mode="client", connect=(f"tcp/127.0.0.1:{port}",), listen=())
        session = open_session(mine)
    except zenoh.ZError as e:  # pragma: no cover - the world's listener is not up yet
        reason = f"cannot open a zenoh session: {e}"
        session = None
    subs = []
    if session is not None:
        subs = _subscribe(session, run, prog)
    show = not ns.quiet
    last_show = 0.0
    try:
        while reason is None:
            if interrupted.is_set():
                reason = "interrupted"
                break
            w = children["world"]
            if not w.alive():
                break
            rec = children["recorder"]
            if not rec.alive():
                if rec.proc.returncode == 0:
                    # a recorder exits 0 by itself 0.3 s after the world's end: the world's
                    # own teardown may take longer (measured > 0.35 s with the leader
                    # listening to its followers), so give it its grace before blaming
                    try:
                        w.proc.wait(timeout=STOP_GRACE)
                        break
                    except subprocess.TimeoutExpired:
                        pass
                with prog.lock:
                    stalled, t_last = time.monotonic() - prog.advanced, prog.t
                reason = _recorder_gone(rec, w, stalled, t_last)
                break
            with prog.lock:
                todo, prog.faults = prog.faults, []
            for kind, rid in todo:
                _process_fault(children, kind, rid, env)
            for r in sc.robots:
                c = children.get(r.id)
                if c is None:  # an external robot: no process of the run
                    continue
                # an agent leaves with exit 0 only at the world's end (or on SIGINT)
                if (
                    not c.alive()
                    and c.proc.returncode != 0
                    and not c.expected_exit
                    and not c.reported
                ):
                    c.reported = True
                    msg = f"robot {r.id} died (exit {c.proc.returncode}) at t={prog.t:.1f} s"
                    deaths.append(msg)
                    log.error("%s; the run goes on without it (log: %s)", msg, c.log_path)
            now = time.monotonic()
            if show and now - last_show > 0.5:
                last_show = now
                _show(prog, sc)
            time.sleep(0.02)
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    world_rc = _finish(children, reason is not None)
    for s in subs:
        s.undeclare()
    if session is not None:
        session.close()
    wall = time.monotonic() - t_start
    if reason is None and world_rc == 3:
        reason = f"robots did not answer the world; see {children['world'].log_path}"
    if reason is None and world_rc != 0:
        reason = f"the world stopped early (exit {world_rc}); see {children['world'].log_path}"
    rec_rc = children["recorder"].proc.returncode
    if reason is None and rec_rc not in (0, None):
        reason = f"the recorder failed (exit {rec_rc}); see {children['recorder'].log_path}"
    summary = _summarize(mcap_path, sc, wall, deaths, reason)
    if reason is None and summary is not None and summary.ticks_missing:
        # the run went on, but its record did not: the log is the run's result
        from formation.metrics import gaps_text

        reason = (
            f"the log is missing {gaps_text(summary)}: the recorder lost its link to the run; "
            f"see {children['recorder'].log_path}"
        )
    if show:  # the last line from the log itself: the world (the router) may end first
        if summary is not None and summary.t_end is not None:
            with prog.lock:
                prog.t, prog.e_F = summary.t_end, summary.final_e_F
                prog.modes.update({f: segs[-1][2] for f, segs in summary.modes.items() if segs})
        _show(prog, sc, final=True)
    if summary is not None:
        print(summary.format_table())
        data = summary.to_json()
        data = json.loads(data) if isinstance(data, str) else dict(data)
        data.update({"run_id": run, "wall_s": round(wall, 3), "deaths": deaths, "failure": reason})
        (out / "summary.json").write_text(json.dumps(data, indent=2) + "\n")
        print(f"log: {mcap_path}\nsummary: {out / 'summary.json'}")
    if reason is None and deaths:
        reason = "; ".join(deaths)
    if reason is not None:
        print(f"formation: run failed: {reason}", file=sys.stderr)
        return 130 if reason == "interrupted" else 1
    return 0


def _subscribe(session, run: str, prog: Progress) -> list:
    """Subscribers for the progress line (the recorder's summary), faults and the end."""

    def on_progress(sample) -> None:
        try:
            m = messages.Progress.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        with prog.lock:
            if m.t > prog.t:
                prog.t, prog.advanced = m.t, time.monotonic()
            prog.modes = dict(m.modes)
            prog.e_F = m.e_F

    def on_fault(sample) -> None:
        try:
            m = messages.FaultEvent.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if m.dst == "world" and m.kind in ("kill", "restart", "freeze", "resume"):
            with prog.lock:
                prog.faults.append((m.kind, m.src))

    def on_event(sample) -> None:
        try:
            m = messages.WorldEvent.decode(sample.payload.to_bytes())
        except messages.ProtocolError:
            return
        if m.kind in ("end", "abort"):
            with prog.lock:
                prog.ended = True

    return [
        session.declare_subscriber(keys.progress(run), direct(on_progress)),
        session.declare_subscriber(keys.fault_event(run), direct(on_fault)),
        session.declare_subscriber(keys.world_event(run), direct(on_event)),
    ]


def _process_fault(children: dict[str, Child], kind: str, rid: str, env: dict) -> None:
    c = children.get(rid)
    if c is None:
        return
    log.info("fault: %s %s", kind, rid)
    if kind == "kill":
        c.expected_exit = True
        c.signal(signal.SIGKILL)
    elif kind == "restart":
        if c.proc is not None:
            c.proc.wait(timeout=5)
        c.expected_exit = False
        c.reported = False
        c.start(env)
    elif kind == "freeze":
        c.frozen = True
        c.signal(signal.SIGSTOP)
    elif kind == "resume":
        c.frozen = False
        c.signal(signal.SIGCONT)


def _show(prog: Progress, sc, final: bool = False) -> None:
    with prog.lock:
        t = prog.t
        modes = " ".join(f"{f}:{m}" for f, m in sorted(prog.modes.items()))
        e_F = prog.e_F
    err = "   -  " if e_F is None else f"{e_F:6.2f}"
    line = f"t={t:7.1f}/{sc.duration:.0f} s  e(F)={err} m  {modes}"
    if sys.stderr.isatty():
        sys.stderr.write("\r" + line[:120].ljust(120) + ("\n" if final else ""))
        sys.stderr.flush()
    elif final:
        print(line, file=sys.stderr)


def _finish(children: dict[str, Child], abort: bool) -> int:
    """Stop every process cleanly; the world's exit code."""
    w = children["world"]
    rec = children["recorder"]
    for c in children.values():
        if c.frozen:
            c.signal(signal.SIGCONT)
    if abort:
        w.signal(signal.SIGINT)
    if w.proc is not None:
        try:
            w.proc.wait(timeout=STOP_GRACE)
        except subprocess.TimeoutExpired:
            w.signal(signal.SIGKILL)
            w.proc.wait()
    # the recorder stops by itself once the world's end has come and gone quiet
    if rec.proc is not None:
        try:
            rec.proc.wait(timeout=0.1 if abort else STOP_GRACE)
        except subprocess.TimeoutExpired:
            rec.signal(signal.SIGINT)
    for c in children.values():
        if c is not w and c.alive() and c is not rec:
            c.signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_GRACE
    for c in children.values():
        if c.proc is None:
            continue
        try:
            c.proc.wait(timeout=max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop; killing it", c.name)
            c.signal(signal.SIGKILL)
            c.proc.wait()
    return w.proc.returncode if w.proc is not None else 1


def _recorder_gone(rec: Child, world: Child, stalled: float, t: float) -> str:
    """Why the run stops when the recorder has exited before the end. A recorder ends by itself
    when nothing has come for its idle timeout: then the run had stopped advancing, and the
    cause is upstream (a world frozen or stuck), not the recorder."""
    rc = rec.proc.returncode
    if stalled > STALLED:
        return (
            f"the run made no progress for {stalled:.0f} s after t={t:.1f} s (the world frozen "
            f"or stuck?), and the recorder gave up (exit {rc}); see {world.log_path}"
        )
    return f"the recorder died (exit {rc}); see {rec.log_path}"


def _summarize(mcap_path: Path, sc, wall: float, deaths: list[str], reason: str | None):
    if not mcap_path.exists():
        log.error("no log was written (%s)", mcap_path)
        return None
    from formation.metrics import summarize
    from world.mcaplog import read_log

    try:
        return summarize(read_log(str(mcap_path)), band=sc.control.e_2)
    except Exception as e:  # the summary must never hide the run's own failure
        log.error("cannot summarize %s: %s", mcap_path, e)
        return None

"""``formation run``: start world, recorder and one process per robot; watch; summarize.

The launcher owns the processes. It shows progress (simulated time, e(F), each follower's mode),
carries out the scenario's process faults (SIGKILL and restart, SIGSTOP and SIGCONT), stops
everything cleanly at the end, on Ctrl-C, SIGTERM or SIGHUP, and when the world or the recorder
dies, and prints the summary table it also writes to ``DIR/summary.json``. A robot process that
dies or leaves without a scheduled fault is reported; the world carries on without it.

What the launcher acts on comes from its own scenario and from the world's private pipe
(``world.server.Status``), never from the wire: anyone on the run's router may put a FaultEvent
or a WorldEvent there, and those are information for the log, not commands. The world tells the
launcher the port its router got (it listens on port 0), the simulated time of each process
fault it announces (the launcher then carries out the faults of its own schedule due by then)
and its end, each before it acts on it.

The end of a run is one sequence, in this order: the world's end line (written before its
``end`` event goes out, so before anyone can leave on it), the recorder's clean exit after it,
the world's exit, then the agents'. Every exit the launcher sees is judged against the end line
read after it was seen: a process that exited before the end line existed left early, and one
that exited 0 after it did its part. No wall-clock race decides the outcome.

Exit 0 only for a complete run: the world reached its end and every robot answered it (the
world's own exit code), no robot died or left early, the recorder closed a log that has every
tick up to the world's last, and the summary was written. A signal stops the run cleanly
(exit 128 + its number: 130 for Ctrl-C); a failure is exit 1 with a one-line reason.

The children die with the launcher, however it dies (:mod:`formation.lifeline`), and share a
process group of their own, so a terminal's Ctrl-C reaches only the launcher, which stops them
in order.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from formation import lifeline
from formation.agents.guard import EXIT_LAW
from formation.overrides import override_argv
from formation.protocol import keys, messages
from formation.protocol.session import direct, run_modes
from formation.world.server import STATUS_FD  # the world's private pipe to the launcher

log = logging.getLogger("formation.run")

STOP_GRACE = 5.0  # [s wall] for a process to exit after SIGINT before SIGKILL
END_GRACE = 60.0  # [s wall] after the world's end, for the recorder to write the rest and close
STALLED = 30.0  # [s wall] without progress: a recorder that exits then was starved, not broken
LISTEN_WAIT = 30.0  # [s wall] for the world to say where its router listens
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
# The log's size before a run, for the free-space check: robots x ticks x this. Measured on
# real logs (the file's size / (robots x ticks of /world/poses)): paper-triangle 200 s at
# T = 1 s 2,198 B (1,325,469 B; its /scene paths grow to 100 s of trail), the same at T = 0.1 s
# for 60 s 1,130 B, wedge-9 60 s 1,199 B; the largest is taken, so the check errs on the safe
# side. tests/test_repair.py checks it against the log of a real run.
LOG_BYTES_PER_ROBOT_TICK = 2200  # [B]
SPACE_MARGIN = 1.5  # the free space asked for: this x the estimate, plus SPACE_EXTRA
SPACE_EXTRA = 1 << 20  # [B] the processes' own logs and summary.json


def log_estimate(sc) -> int:
    """The expected size [B] of a run's log: robots x ticks x LOG_BYTES_PER_ROBOT_TICK."""
    ticks = int(sc.duration / sc.control_period) + 1
    return len(sc.robots) * ticks * LOG_BYTES_PER_ROBOT_TICK


def space_problem(out: Path, sc) -> str | None:
    """Why the file system of ``out`` (or of its nearest existing parent) has too little free
    space for the run's log, in one line with the figures (None: it has enough, or its free
    space cannot be read)."""
    where = Path(os.path.abspath(out))
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        st = os.statvfs(where)
    except OSError:
        return None  # the folder's own checks (prepare_out) say why
    free = st.f_bavail * st.f_frsize
    need = log_estimate(sc)
    want = int(SPACE_MARGIN * need) + SPACE_EXTRA
    if free >= want:
        return None
    return (
        f"{_mib(free)} free on its file system, the log needs ~{_mib(need)} ({len(sc.robots)} "
        f"robots x {int(sc.duration / sc.control_period) + 1} ticks x "
        f"{LOG_BYTES_PER_ROBOT_TICK} B) and {_mib(want)} are asked with the margin"
    )


def _mib(n: int) -> str:
    return f"{n / (1 << 20):.1f} MiB"


def free_port() -> int:
    """A free TCP port on loopback (bound then released; for tests that start their own
    processes: a run's world listens on port 0 and says which port it got)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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

    def start(self, env: dict, fds: tuple[int, ...] = (), group: int | None = None) -> None:
        """Start the process, its output appended to its log; in process group ``group`` (0:
        a group of its own), with the descriptors ``fds`` inherited."""
        fh = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                self.argv,
                stdout=fh,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                pass_fds=fds,
                process_group=group,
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
    """What the launcher hears of the run, for its progress line (the recorder's summary on the
    wire: shown, never acted on)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    t: float = 0.0
    modes: dict[str, str] = field(default_factory=dict)
    e_F: float | None = None  # [m] the recorder's newest e(F)
    advanced: float = field(default_factory=time.monotonic)  # [s wall] when t last grew


class StatusPipe:
    """The launcher's end of the world's private pipe: one JSON object a line."""

    def __init__(self, fd: int) -> None:
        os.set_blocking(fd, False)
        self.fd = fd
        self.buf = b""
        self.eof = False

    def drain(self) -> list[dict]:
        """Every complete line written so far (all of it: it reads until the pipe is empty)."""
        while not self.eof:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                self.eof = True
                break
            self.buf += chunk
        *lines, self.buf = self.buf.split(b"\n")
        out = []
        for raw in lines:
            try:
                msg = json.loads(raw)
            except ValueError:
                log.warning("the world's pipe: not a JSON line: %r", raw[:80])
                continue
            if isinstance(msg, dict):
                out.append(msg)
        return out

    def wait(self, timeout: float) -> None:
        """Until something can be read, at most ``timeout`` [s wall]."""
        if self.eof:
            time.sleep(timeout)  # nothing more will come; this only paces the watch loop
        else:
            select.select([self.fd], [], [], timeout)

    def close(self) -> None:
        os.close(self.fd)


@dataclass
class Stop:
    """The signals the launcher got (SIGINT, SIGTERM, SIGHUP): the first one, and whether more
    came (then the stop does not wait out its graces)."""

    signum: int | None = None
    count: int = 0

    def __call__(self, signum, frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum

    @property
    def hurry(self) -> bool:
        return self.count > 1


def schedule_of(sc) -> list[tuple[float, str, str]]:
    """The scenario's process faults as (t [s] simulated, kind, robot), in the order the world
    announces them: the only faults the launcher carries out."""
    faults = sc.faults.processes
    return sorted(
        [(f.at, "kill" if f.kind == "kill" else "freeze", f.robot) for f in faults]
        + [
            (f.until, "restart" if f.kind == "kill" else "resume", f.robot)
            for f in faults
            if f.until is not None
        ]
    )


class Fleet:
    """The run's processes, tied to the launcher (:mod:`formation.lifeline`) in one process
    group led by the world."""

    def __init__(self, children: dict[str, Child], env: dict) -> None:
        self.children = children
        self.env = env
        self.lifeline_r, self.lifeline_w = os.pipe()  # neither is inherited unless passed
        self.group: int | None = None
        self.auth = None  # the run's auth files (formation.deploy.LocalAuth); None: insecure

    def start(self, c: Child, extra_fds: tuple[int, ...] = (), extra_env: dict | None = None):
        env = dict(self.env)
        env.update(extra_env or {})
        # a robot is SIGKILLed when the launcher dies (a frozen one acts on nothing else); the
        # world and the recorder get SIGTERM, to end the run and close the log, then SIGKILL
        # from their lifeline watcher if that takes longer than lifeline.GRACE
        pdeath = signal.SIGTERM if c.name in ("world", "recorder") else signal.SIGKILL
        env.update(
            {
                lifeline.ENV_FD: str(self.lifeline_r),
                lifeline.ENV_PARENT: str(os.getpid()),
                lifeline.ENV_SIGNAL: str(int(pdeath)),
            }
        )
        fds = (self.lifeline_r, *extra_fds)
        try:
            c.start(env, fds, 0 if self.group is None else self.group)
        except PermissionError:  # the group's leader and members are all gone
            c.start(env, fds, 0)
        if self.group is None:
            self.group = c.proc.pid

    def any_alive(self) -> bool:
        return any(c.alive() for c in self.children.values())

    def kill_all(self) -> None:
        """SIGKILL whatever is left (the last resort: the launcher itself failed)."""
        alive = [c for c in self.children.values() if c.alive()]
        if alive and self.group is not None:
            try:  # the group exists while a member does: its id cannot be another's
                os.killpg(self.group, signal.SIGKILL)
            except OSError:
                pass
        for c in alive:
            c.signal(signal.SIGKILL)
            try:
                c.proc.wait(timeout=STOP_GRACE)
            except subprocess.TimeoutExpired:
                log.error("%s (pid %d) survived SIGKILL", c.name, c.proc.pid)

    def close(self) -> None:
        for fd in (self.lifeline_r, self.lifeline_w):
            try:
                os.close(fd)
            except OSError:
                pass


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
    # By default the world's session is the run's router (zenoh routes in its own threads,
    # outside the GIL); every other process is a client of it. With --topology peer every
    # process is a peer linked to each other directly (protocol.session.TOPOLOGIES); a mesh
    # without multicast needs every pair to meet through gossip, which has left a pair
    # unlinked (the hello handshake then holds the run up until it links). The world
    # listens on port 0: the kernel picks a free port, and the world says which (its pipe).
    world_mode, others_mode = run_modes(getattr(ns, "topology", None))
    listen = ["--mode", world_mode, "--listen", "tcp/127.0.0.1:0"]
    scen_arg = sc.source[len("builtin:") :] if sc.source.startswith("builtin:") else sc.source
    common = [scen_arg, "--run-id", run, *override_argv(ns)]
    base = [sys.executable, "-m", "formation.lifeline"]
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.pop("ZENOH_CONFIG", None)  # the launcher's loopback settings are explicit
    env.pop(STATUS_FD, None)

    from formation import ros2cli  # ROS 2 (issue 19): the world's flags, robots left outside

    world_argv = [*base, "world", *common, "--deadline", str(ns.deadline), *listen]
    world_argv += ros2cli.world_argv(ns)
    if ns.realtime:
        world_argv += ["--realtime", str(ns.realtime)]
    if getattr(ns, "live", None):
        from formation.live import FOXGLOVE_APP, parse_address, ws_url

        url = ws_url(*parse_address(ns.live))
        log.info(
            "live: open %s in Foxglove (Open connection), or %s", url, FOXGLOVE_APP.format(url=url)
        )
    auth = None
    if _insecure(ns):
        log.warning(_insecure(ns))
    else:
        from formation import deploy

        try:  # per-run credentials and access control: no foreign process can join the run
            auth = deploy.local_run(
                run, [r.id for r in sc.robots], sc.leader, out / deploy.LOCAL_DIR
            )
        except OSError as e:
            why = f"cannot write the run's credentials: {e}"
            print(f"formation: run failed: {why}", file=sys.stderr)
            return 1
        world_argv += ["--auth", str(auth.router)]
    children: dict[str, Child] = {"world": Child("world", world_argv, out / "logs" / "world.log")}
    for c in children.values():
        c.log_path.write_bytes(b"")

    stop = Stop()
    old = {s: signal.signal(s, stop) for s in SIGNALS}
    fleet = Fleet(children, env)
    fleet.auth = auth
    t_start = time.monotonic()
    log.info("run %s: %s, seed %d, %d robots -> %s", run, sc.name, seed, len(sc.robots), out)
    try:
        return _launch(sc, ns, run, out, mcap_path, common, base, fleet, stop, t_start)
    except Exception as e:  # the OS failing the launcher, or a bug: never orphan the fleet
        if isinstance(e, OSError | subprocess.SubprocessError):
            log.error("the launcher failed: %s", e)
        else:
            log.exception("the launcher failed")
        print(f"formation: run failed: the launcher failed: {e}", file=sys.stderr)
        return 1
    finally:
        if fleet.any_alive():
            fleet.kill_all()
        fleet.close()
        if auth is not None:  # its passwords are dead with the run
            from formation import deploy

            deploy.remove_local_run(auth)
        for s, h in old.items():
            signal.signal(s, h)


def _insecure(ns) -> str | None:
    """Why the run's router is open (its one-line warning), or None: a secured run."""
    if getattr(ns, "insecure", False):
        return "--insecure: the run's router on 127.0.0.1 is open: any process may join the run"
    if getattr(ns, "ros2", None):
        return (
            "--ros2: the run's router on 127.0.0.1 is open (ROS 2 nodes join without "
            "credentials): any process may join the run"
        )
    if run_modes(getattr(ns, "topology", None)) != ("router", "client"):
        return (
            "--topology peer: the run's processes are linked to each other directly, with no "
            "router to enforce access control: any process may join the run"
        )
    return None


def _launch(sc, ns, run, out, mcap_path, common, base, fleet, stop, t_start) -> int:
    children = fleet.children
    status_r, status_w = os.pipe()
    try:
        fleet.start(children["world"], (status_w,), {STATUS_FD: str(status_w)})
    finally:
        os.close(status_w)  # the world holds the only write end: end of file = the world left
    status = StatusPipe(status_r)
    try:
        return _watch_run(sc, ns, run, out, mcap_path, common, base, fleet, stop, t_start, status)
    finally:
        status.close()


def _listening(status: StatusPipe, world: Child, stop: Stop) -> tuple[str | None, list[dict]]:
    """The loopback endpoint the world's router listens on, from its first line; and any
    lines after it (None: the world died, did not say in LISTEN_WAIT, or a signal came)."""
    deadline = time.monotonic() + LISTEN_WAIT
    while time.monotonic() < deadline and stop.signum is None:
        lines = status.drain()
        for i, msg in enumerate(lines):
            eps = msg.get("listening")
            if isinstance(eps, list):
                ours = [e for e in eps if isinstance(e, str) and e.startswith("tcp/127.0.0.1:")]
                return (ours[0] if ours else None), lines[i + 1 :]
        if status.eof or not world.alive():
            break
        status.wait(0.1)
    return None, []


def _watch_run(sc, ns, run, out, mcap_path, common, base, fleet, stop, t_start, status) -> int:
    import zenoh

    from formation.protocol.session import open_session

    children = fleet.children
    auth = fleet.auth  # the run's auth files (formation.deploy.local_run); None: insecure
    endpoint, early = _listening(status, children["world"], stop)
    if endpoint is None:
        _finish(fleet, ended=False, stop=stop)
        why = (
            "interrupted"
            if stop.signum is not None
            else f"the world never said where its router listens; see {children['world'].log_path}"
        )
        print(f"formation: run failed: {why}", file=sys.stderr)
        return _code(stop) if stop.signum is not None else 1
    # where to attach to the run (a subscriber, a viewer): the world's session is its router
    log.info("run %s: router listening on %s", run, endpoint)
    connect = ["--mode", run_modes(getattr(ns, "topology", None))[1], "--connect", endpoint]
    from formation import ros2cli

    external = ros2cli.external(ns)  # robots driven from outside the run: no process of ours
    live = ["--live", ns.live] if getattr(ns, "live", None) else []

    def own(user: str) -> list[str]:  # the path of the process's own auth file, no secret
        return [] if auth is None else ["--auth", str(auth.clients[user])]

    children["recorder"] = Child(
        "recorder",
        [*base, "recorder", *common, "--out", str(mcap_path), *live, *connect, *own("recorder")]
        + [f"--external={rid}" for rid in sorted(external)],
        out / "logs" / "recorder.log",
    )
    for r in sc.robots:
        if r.id in external:
            continue
        children[r.id] = Child(
            r.id,
            [*base, "agent", *common, "--robot", r.id, *connect, *own(r.id)],
            out / "logs" / f"{r.id}.log",
        )
    for name, c in children.items():
        if name != "world":
            c.log_path.write_bytes(b"")
            fleet.start(c)
    reason = None
    deaths: list[str] = []
    prog = Progress()
    session = None
    subs = []
    try:
        # the scenario's session settings, as its processes have them, on the run's router
        mine = replace(sc.zenoh, mode="client", connect=(endpoint,), listen=())
        session = open_session(mine, None if auth is None else str(auth.clients["launcher"]))
        subs = _subscribe(session, run, prog)
    except zenoh.ZError as e:  # the progress line only: the run goes on without it
        log.warning("no progress line: cannot open a zenoh session: %s", e)
    pending = schedule_of(sc)
    end: dict | None = None
    show = not ns.quiet
    last_show = 0.0
    robots = [r.id for r in sc.robots if r.id not in external]
    lines = early
    while True:
        # what has exited, seen before the world's lines are read: an exit seen here happened
        # before every line read below that says the run ended (it was written before the
        # world's end event, which is what the others leave on)
        exited = [(c, c.proc, c.proc.poll()) for c in children.values() if c.proc is not None]
        for msg in lines + status.drain():
            if "fault" in msg:
                pending = _due_faults(fleet, pending, msg, deaths)
            elif "end" in msg and end is None:
                end = msg
        lines = []
        if end is not None:
            break  # the run's end: the end sequence takes over (_finish)
        if stop.signum is not None:
            reason = "interrupted"
            break
        gone = {c.name: rc for c, proc, rc in exited if rc is not None and c.proc is proc}
        if "world" in gone:
            break  # without an end line: judged below
        if "recorder" in gone:
            with prog.lock:
                stalled, t_last = time.monotonic() - prog.advanced, prog.t
            reason = _recorder_gone(children["recorder"], children["world"], stalled, t_last)
            break
        for rid in robots:
            c = children[rid]
            if rid in gone and not c.expected_exit and not c.reported:
                c.reported = True
                if gone[rid] == EXIT_LAW:  # its law failed: the run ends on its one line
                    reason = _law_failure(c.log_path, rid)
                    break
                with prog.lock:
                    t = prog.t
                if gone[rid] == 0:  # an agent leaves with exit 0 only at the world's end
                    msg = f"robot {rid} left at t={t:.1f} s, before the run's end"
                else:
                    msg = f"robot {rid} died (exit {gone[rid]}) at t={t:.1f} s"
                deaths.append(msg)
                log.error("%s; the run goes on without it (log: %s)", msg, c.log_path)
        if reason is not None:
            break
        now = time.monotonic()
        if show and now - last_show > 0.5:
            last_show = now
            _show(prog, sc)
        status.wait(0.02)
    if end is None and reason is None and children["world"].proc.poll() is not None:
        end = next((m for m in status.drain() if "end" in m), None)  # a last look
    late = _finish(fleet, ended=end is not None and reason is None, stop=stop)
    # the world's last tick, measured: its end line, also when it was stopped (the recorder
    # died, a signal) and wrote it only during the stop (issue 17: truthful loss)
    last = end if end is not None else next((m for m in status.drain() if "end" in m), None)
    world_end = _world_end(last)
    for s in subs:
        s.undeclare()
    if session is not None:
        session.close()
    wall = time.monotonic() - t_start
    world_rc = children["world"].proc.returncode
    if reason is None:
        reason = _verdict(children, robots, end, world_rc, late, deaths)
    summary, why_not = _summarize(mcap_path, sc, world_end)
    if reason is None and summary is None:
        reason = why_not
    loss_said = False  # the reason is the log's loss already
    if reason is None and summary is not None:
        reason = _log_incomplete(summary, end, children["recorder"], sc.control_period)
        loss_said = reason is not None
    if reason is None and deaths:
        reason = "; ".join(deaths)
    written = False
    if summary is not None:  # first to disk: the terminal may be gone (SIGHUP)
        data = json.loads(summary.to_json())
        data.update({"run_id": run, "wall_s": round(wall, 3), "deaths": deaths, "failure": reason})
        data["world_end"] = None if world_end is None else {"k": last["end"], "t": world_end[0]}
        if reason is not None and not loss_said and summary.truncated:
            # the one-line reason says what the log lost, measured (issue 17)
            reason = f"{reason}; {_loss_line(summary)}"
            data["failure"] = reason
        try:
            _write_whole(out / "summary.json", json.dumps(data, indent=2) + "\n")
            written = True
        except OSError as e:
            # no summary.json (not a cut one): the summary goes to stderr
            reason = reason or f"cannot write {out / 'summary.json'}: {e.strerror or e}"
            data["failure"] = reason
            _say(json.dumps(data, indent=2), sys.stderr)
            _say(
                f"formation: cannot write {out / 'summary.json'} ({e.strerror or e}): "
                "the summary above is the run's",
                sys.stderr,
            )
    if show:  # the last line from the log itself: the world (the router) may end first
        if summary is not None and summary.t_end is not None:
            with prog.lock:
                prog.t, prog.e_F = summary.t_end, summary.final_e_F
                prog.modes.update({f: segs[-1][2] for f, segs in summary.modes.items() if segs})
        try:
            _show(prog, sc, final=True)
        except OSError:
            _say("", sys.stderr)  # the terminal is gone: from now on nothing is shown
    if summary is not None:
        _say(summary.format_table())
        if written:
            _say(f"log: {mcap_path}\nsummary: {out / 'summary.json'}")
    if reason is not None:
        _say(f"formation: run failed: {reason}", sys.stderr)
        return _code(stop) if reason == "interrupted" else 1
    return 0


def _law_failure(log_path: Path, rid: str) -> str:
    """The one-line reason of an agent whose law failed: its log's last ``law failed:`` line
    (agents.guard.LawFailure; the traceback stays in the log)."""
    try:
        lines = log_path.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    found = [line for line in lines if line.startswith("law failed: ")]
    return found[-1] if found else f"robot {rid}: its law failed (exit {EXIT_LAW}; see {log_path})"


def _write_whole(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (a full disk leaves no cut file): a temporary file
    beside it, renamed over it once written."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


def _loss_line(summary) -> str:
    """What a cut log lost, measured (formation.metrics.loss_text)."""
    from formation.metrics import loss_text

    s = summary
    return loss_text(
        s.t_end, s.planned, s.seconds_lost, s.world_end, s.world_end_source, s.seconds_unlogged
    )


def _say(text: str, file=None) -> None:
    """Print to stdout (or ``file``), unless the terminal is gone (EIO after a hang-up, EPIPE):
    the run's result is then in summary.json and the exit code. A stream that failed once is
    replaced by /dev/null, so that the interpreter's last flush cannot fail the exit code."""
    name = "stderr" if file is sys.stderr else "stdout"
    stream = getattr(sys, name)
    try:
        print(text, file=stream, flush=True)
    except OSError:
        setattr(sys, name, open(os.devnull, "w"))  # open as long as sys.<name> is it


def _code(stop: Stop) -> int:
    """The exit code of a run stopped by a signal: 128 + its number (130 for Ctrl-C)."""
    return 128 + int(stop.signum or signal.SIGINT)


def _due_faults(fleet: Fleet, pending: list, msg: dict, deaths: list[str]) -> list:
    """Carry out the faults of the launcher's own schedule due by the simulated time of the
    world's fault line ``msg``; what is left of the schedule."""
    t = msg.get("t")
    if isinstance(t, bool) or not isinstance(t, int | float):
        log.warning("the world's pipe: a fault line without a time: %r", msg)
        return pending
    due = [p for p in pending if p[0] <= t + 1e-9]
    if (msg.get("fault"), msg.get("robot")) not in {(kind, rid) for _, kind, rid in due}:
        log.warning(
            "the world announced %s %s at t=%s; not in the launcher's schedule",
            msg.get("fault"),
            msg.get("robot"),
            t,
        )
    for _, kind, rid in due:
        _process_fault(fleet, kind, rid, deaths)
    return pending[len(due) :]


def _subscribe(session, run: str, prog: Progress) -> list:
    """The subscriber for the progress line (the recorder's summary)."""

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

    return [session.declare_subscriber(keys.progress(run), direct(on_progress))]


def _process_fault(fleet: Fleet, kind: str, rid: str, deaths: list[str]) -> None:
    c = fleet.children.get(rid)
    if c is None:
        return
    log.info("fault: %s %s", kind, rid)
    if kind == "kill":
        c.expected_exit = True
        c.signal(signal.SIGKILL)
    elif kind == "restart":
        if c.proc is not None:
            try:
                c.proc.wait(timeout=STOP_GRACE)
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                try:
                    c.proc.wait(timeout=STOP_GRACE)
                except subprocess.TimeoutExpired:
                    msg = f"robot {rid} was not restarted: its killed process is still there"
                    log.error(msg)
                    deaths.append(msg)
                    return
        c.expected_exit = False
        c.reported = False
        try:
            fleet.start(c)
        except OSError as e:
            c.expected_exit = True  # nothing runs to be judged
            msg = f"robot {rid} could not be restarted: {e}"
            log.error(msg)
            deaths.append(msg)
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


def _wait(c: Child, timeout: float, stop: Stop) -> bool:
    """Wait for ``c`` to exit, at most ``timeout`` [s wall] (less once a second signal came);
    whether it has."""
    if c.proc is None:
        return True
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if stop.hurry:
            left = min(left, 0.0)
        try:
            c.proc.wait(timeout=max(0.0, min(left, 0.1)))
            return True
        except subprocess.TimeoutExpired:
            if left <= 0:
                return False


def _stop(c: Child, stop: Stop) -> None:
    """SIGINT, then SIGKILL after STOP_GRACE."""
    c.signal(signal.SIGINT)
    if not _wait(c, STOP_GRACE, stop):
        log.warning("%s did not stop; killing it", c.name)
        c.signal(signal.SIGKILL)
        c.proc.wait(timeout=STOP_GRACE)


def _finish(fleet: Fleet, ended: bool, stop: Stop) -> set[str]:
    """Stop every process in the run's order; the names of those that had to be stopped after
    the world's end (they did not end by themselves in their grace).

    The world first (told to stop unless it ``ended``: it then publishes its end), the recorder
    after it (it ends by itself once the world's end has come and gone quiet), the world's exit
    (it waits for the recorder to leave), then the agents (they leave on the world's end).
    """
    children = fleet.children
    w = children["world"]
    rec = children.get("recorder")
    late: set[str] = set()
    for c in children.values():
        if c.frozen:
            c.signal(signal.SIGCONT)
    if not ended:
        w.signal(signal.SIGINT)
    if rec is not None and rec.proc is not None:
        # a world that died never sent its end: the recorder is told to close the log
        if not w.alive() and not ended:
            rec.signal(signal.SIGINT)
        if not _wait(rec, END_GRACE if ended else STOP_GRACE, stop):
            late.add(rec.name)
            _stop(rec, stop)
    if w.proc is not None and not _wait(w, STOP_GRACE, stop):
        late.add(w.name)
        _stop(w, stop)
    agents = [c for name, c in children.items() if name not in ("world", "recorder")]
    deadline = time.monotonic() + STOP_GRACE
    for c in agents:
        if c.proc is not None and not _wait(c, max(0.0, deadline - time.monotonic()), stop):
            late.add(c.name)
    for c in agents:
        if c.alive():
            log.info("%s did not leave on the world's end; stopping it", c.name)
            c.signal(signal.SIGINT)
    for c in agents:
        if c.alive() and not _wait(c, STOP_GRACE, stop):
            log.warning("%s did not stop; killing it", c.name)
            c.signal(signal.SIGKILL)
            c.proc.wait(timeout=STOP_GRACE)
    return late


def _verdict(
    children, robots, end: dict | None, world_rc: int, late: set[str], deaths: list[str] = ()
) -> str | None:
    """Why a run that was not interrupted is not complete, judged on the processes' exits after
    the end sequence (None: it is)."""
    world_log = children["world"].log_path
    if end is None:
        return f"the world stopped early (exit {world_rc}); see {world_log}"
    if world_rc == 3:
        return f"robots did not answer the world; see {world_log}"
    if end.get("complete") is not True:
        return f"the world stopped early (exit {world_rc}) at t={end.get('t')} s; see {world_log}"
    if world_rc != 0:  # a world stopped after its end (its wait for the recorder) exits 0
        return f"the world failed after its end (exit {world_rc}); see {world_log}"
    if deaths:  # they explain the ticks that went unanswered
        return "; ".join(deaths)
    missed = end.get("missed")
    if isinstance(missed, dict) and missed:
        return (
            "; ".join(
                f"robot {rid} did not answer {n} ticks it was up for"
                for rid, n in sorted(missed.items())
            )
            + f"; see {world_log}"
        )
    rec = children["recorder"]
    if "recorder" in late:
        return f"the recorder did not close its log after the world's end; see {rec.log_path}"
    if rec.proc.returncode != 0:
        return f"the recorder failed (exit {rec.proc.returncode}); see {rec.log_path}"
    failed = [
        f"robot {rid} exited {children[rid].proc.returncode} after the end"
        for rid in robots
        if not children[rid].expected_exit
        and not children[rid].reported
        and children[rid].proc.returncode != 0
    ]
    return "; ".join(failed) or None


def _log_incomplete(summary, end: dict | None, rec: Child, T: float) -> str | None:
    """Why the log is not the whole run (None: it is): a gap, or an end before the world's
    last tick (``T`` [s] the control period)."""
    from formation.metrics import gaps_text

    if summary.ticks_missing:
        # the run went on, but its record did not: the log is the run's result
        return (
            f"the log is missing {gaps_text(summary)}: the recorder lost its link to the run; "
            f"see {rec.log_path}"
        )
    t_world = end.get("t") if end is not None else None
    if summary.truncated or (
        isinstance(t_world, int | float)
        and (summary.t_end is None or summary.t_end < t_world - T / 2)
    ):
        t_log = "-" if summary.t_end is None else f"{summary.t_end:.1f}"
        return f"the log ends at t={t_log} s, the world's run at t={t_world} s; see {rec.log_path}"
    return None


def _recorder_gone(rec: Child, world: Child, stalled: float, t: float) -> str:
    """Why the run stops when the recorder has exited before the end. A recorder ends by itself
    when nothing has come for its idle timeout: then the run had stopped advancing, and the
    cause is upstream (a world frozen or stuck), not the recorder."""
    from formation.world.recorder import WRITE_REASONS

    rc = rec.proc.returncode
    if rc in WRITE_REASONS:  # it stopped cleanly: its log could not be written
        where = rec.argv[rec.argv.index("--out") + 1] if "--out" in rec.argv else "its log"
        return f"the recorder could not write {where}: {WRITE_REASONS[rc]} (exit {rc})"
    if stalled > STALLED:
        return (
            f"the run made no progress for {stalled:.0f} s after t={t:.1f} s (the world frozen "
            f"or stuck?), and the recorder gave up (exit {rc}); see {world.log_path}"
        )
    return f"the recorder died (exit {rc}); see {rec.log_path}"


def _world_end(line: dict | None) -> tuple[float, str] | None:
    """(t [s], source) of the world's last tick from its end line (None: it wrote none)."""
    if line is None:
        return None
    t, k = line.get("t"), line.get("end")
    ok = type(t) in (int, float) and type(k) is int
    return (float(t), "the world's end line") if ok else None


def _summarize(mcap_path: Path, sc, world_end: tuple[float, str] | None = None):
    """The run's summary from its log, or None and the one-line reason why there is none;
    ``world_end`` (t [s], source): the world's last tick, for the log's loss."""
    if not mcap_path.exists():
        return None, f"no log was written ({mcap_path})"
    from formation.metrics import summarize
    from formation.world.mcaplog import read_log

    try:
        return summarize(read_log(str(mcap_path)), band=sc.control.e_2, world_end=world_end), None
    except Exception as e:  # the summary must never hide the run's own failure
        log.error("cannot summarize %s: %s", mcap_path, e)
        text = " ".join(str(e).split())[:200]  # one line, whatever the error says
        return None, f"cannot summarize {mcap_path}: {type(e).__name__}: {text}"

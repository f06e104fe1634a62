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

What the launcher sees becomes the events of one state machine, :mod:`formation.runend`
(its tables are in docs/CONTRACTS.md), which decides the reason and the exit code: exit 0 only
for a complete run (the world reached its end and every robot answered it, no robot died or
left early, the recorder closed a log that has every tick up to the world's last, the summary
was written; with ``--expect converge`` also in the band and without a stall); a signal stops
the run cleanly (exit 128 + its number: 130 for Ctrl-C); a failure is exit 1 with a one-line
reason. The processes themselves, and the stop sequence, are :mod:`formation.fleet`'s.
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

from formation.fleet import (
    SIGNALS,
    Child,
    Fleet,
    StatusPipe,
    Stop,
    due_faults,
    finish,
    schedule_of,
)
from formation.overrides import override_argv
from formation.protocol import keys, messages
from formation.protocol.session import direct, run_modes
from formation.runend import (
    LAW_FAILED,
    LOSS_CHECKS,
    Event,
    Facts,
    RunEnd,
    State,
    law_line,
    recorder_event,
    world_end,
)
from formation.world.server import END_FD, STATUS_FD  # the world's pipe; the recorder's notice

log = logging.getLogger("formation.run")

LISTEN_WAIT = 30.0  # [s wall] for the world to say where its router listens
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
class Progress:
    """What the launcher hears of the run, for its progress line (the recorder's summary on the
    wire: shown, never acted on)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    t: float = 0.0
    modes: dict[str, str] = field(default_factory=dict)
    e_F: float | None = None  # [m] the recorder's newest e(F)
    advanced: float = field(default_factory=time.monotonic)  # [s wall] when t last grew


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
        return _launch(Launch(sc, ns, run, out, mcap_path, common, base, fleet, stop, t_start))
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


@dataclass
class Launch:
    """What the watch of a run works with: its scenario and flags, its names and paths, the
    argv every process shares, its processes, its signals and the world's pipe."""

    sc: object  # world.scenario.Scenario
    ns: object  # the command's flags (argparse.Namespace)
    run: str
    out: Path
    mcap_path: Path
    common: list[str]  # scenario, run id and overrides: every process's
    base: list[str]  # the interpreter and formation.lifeline
    fleet: Fleet
    stop: Stop
    t_start: float  # [s wall]
    status: StatusPipe | None = None


def _launch(ctx: Launch) -> int:
    children = ctx.fleet.children
    status_r, status_w = os.pipe()
    try:
        ctx.fleet.start(children["world"], (status_w,), {STATUS_FD: str(status_w)})
    finally:
        os.close(status_w)  # the world holds the only write end: end of file = the world left
    ctx.status = StatusPipe(status_r)
    try:
        return _watch_run(ctx)
    finally:
        ctx.status.close()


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


def _watch_run(ctx: Launch) -> int:
    """The run from the world's start to the launcher's exit code: what the launcher sees, as
    the events of :mod:`formation.runend`'s state machine, which decides the reason and code."""
    machine = RunEnd()
    children = ctx.fleet.children
    endpoint, early = _listening(ctx.status, children["world"], ctx.stop)
    if endpoint is None:
        finish(ctx.fleet, ended=False, stop=ctx.stop)
        if ctx.stop.signum is not None:
            machine.on(Event.SIGNAL, signum=ctx.stop.signum)
        else:
            machine.on(Event.NO_ROUTER, world_log=children["world"].log_path)
        print(f"formation: run failed: {machine.reason}", file=sys.stderr)
        return machine.exit_code()
    machine.on(Event.LISTENING)
    # where to attach to the run (a subscriber, a viewer): the world's session is its router
    log.info("run %s: router listening on %s", ctx.run, endpoint)
    notice = _start_rest(ctx, endpoint)
    prog = Progress()
    session, subs = _progress_session(ctx, endpoint, prog)
    try:
        end, deaths = _watch(ctx, machine, prog, early, notice)
    finally:
        os.close(notice)
    signals = ctx.stop.count
    late = finish(ctx.fleet, ended=machine.ended, stop=ctx.stop)
    if ctx.stop.count > signals:
        machine.on(Event.SIGNAL, signum=ctx.stop.signum)  # it shortened the graces
    machine.on(Event.STOPPED)
    # the world's last tick, measured: its end line, also when it was stopped (the recorder
    # died, a signal) and wrote it only during the stop (issue 17: truthful loss)
    last = end if end is not None else next((m for m in ctx.status.drain() if "end" in m), None)
    for s in subs:
        s.undeclare()
    if session is not None:
        session.close()
    return _conclude(ctx, machine, prog, end, last, late, deaths)


def _start_rest(ctx: Launch, endpoint: str) -> int:
    """Start the recorder and the robots' processes, clients of the world's router at
    ``endpoint``; the write end of the recorder's end notice (END_FD)."""
    ns, fleet, children = ctx.ns, ctx.fleet, ctx.fleet.children
    auth = fleet.auth  # the run's auth files (formation.deploy.local_run); None: insecure
    connect = ["--mode", run_modes(getattr(ns, "topology", None))[1], "--connect", endpoint]
    from formation import ros2cli

    external = ros2cli.external(ns)  # robots driven from outside the run: no process of ours
    live = ["--live", ns.live] if getattr(ns, "live", None) else []

    def own(user: str) -> list[str]:  # the path of the process's own auth file, no secret
        return [] if auth is None else ["--auth", str(auth.clients[user])]

    children["recorder"] = Child(
        "recorder",
        [*ctx.base, "recorder", *ctx.common, "--out", str(ctx.mcap_path), *live, *connect]
        + own("recorder")
        + [f"--external={rid}" for rid in sorted(external)],
        ctx.out / "logs" / "recorder.log",
    )
    for r in ctx.sc.robots:
        if r.id in external:
            continue
        children[r.id] = Child(
            r.id,
            [*ctx.base, "agent", *ctx.common, "--robot", r.id, *connect, *own(r.id)],
            ctx.out / "logs" / f"{r.id}.log",
        )
    notice_r, notice_w = os.pipe()
    try:
        for name, c in children.items():
            if name == "recorder":
                c.log_path.write_bytes(b"")
                fleet.start(c, (notice_r,), {END_FD: str(notice_r)})
            elif name != "world":
                c.log_path.write_bytes(b"")
                fleet.start(c)
    except BaseException:
        os.close(notice_w)
        raise
    finally:
        os.close(notice_r)
    return notice_w


def _progress_session(ctx: Launch, endpoint: str, prog: Progress):
    """The launcher's own session on the run's router, for the progress line only (the run
    goes on without it): (session, subscribers), (None, []) when it cannot be opened."""
    import zenoh

    from formation.protocol.session import open_session

    auth = ctx.fleet.auth
    try:
        # the scenario's session settings, as its processes have them, on the run's router
        mine = replace(ctx.sc.zenoh, mode="client", connect=(endpoint,), listen=())
        session = open_session(mine, None if auth is None else str(auth.clients["launcher"]))
    except zenoh.ZError as e:
        log.warning("no progress line: cannot open a zenoh session: %s", e)
        return None, []
    try:
        return session, _subscribe(session, ctx.run, prog)
    except zenoh.ZError as e:
        log.warning("no progress line: %s", e)
        return session, []


def _robots(ctx: Launch) -> list[str]:
    from formation import ros2cli

    external = ros2cli.external(ctx.ns)
    return [r.id for r in ctx.sc.robots if r.id not in external]


def _watch(ctx: Launch, machine: RunEnd, prog: Progress, lines: list[dict], notice: int):
    """Watch the running run until the state machine leaves RUNNING; (the world's end line or
    None, the robots that died or left meanwhile)."""
    children, stop, status = ctx.fleet.children, ctx.stop, ctx.status
    pending = schedule_of(ctx.sc)
    end: dict | None = None
    deaths: list[str] = []
    show = not ctx.ns.quiet
    last_show = 0.0
    robots = _robots(ctx)
    while machine.state is State.RUNNING:
        # what has exited, seen before the world's lines are read: an exit seen here happened
        # before every line read below that says the run ended (it was written before the
        # world's end event, which is what the others leave on)
        exited = [(c, c.proc, c.proc.poll()) for c in children.values() if c.proc is not None]
        for msg in lines + status.drain():
            if "fault" in msg:
                pending = due_faults(ctx.fleet, pending, msg, deaths)
                machine.on(Event.FAULT)
            elif "end" in msg and end is None:
                end = msg
        lines = []
        gone = {c.name: rc for c, proc, rc in exited if rc is not None and c.proc is proc}
        if end is None and stop.signum is None and "world" in gone:
            end = next((m for m in status.drain() if "end" in m), None)  # a last look
        if end is not None:
            _notify_end(notice)
            machine.on(Event.WORLD_END)  # the end sequence takes over (_finish)
        elif stop.signum is not None:
            machine.on(Event.SIGNAL, signum=stop.signum)
        elif "world" in gone:
            machine.on(Event.WORLD_EXIT)  # without an end line: the verdict says why
        elif "recorder" in gone:
            _recorder_exit(machine, children["recorder"], children["world"], prog)
        else:
            for rid in robots:
                c = children[rid]
                if rid in gone and not c.expected_exit and not c.reported:
                    c.reported = True
                    _robot_exit(machine, c, gone[rid], prog, deaths)
            now = time.monotonic()
            if show and now - last_show > 0.5:
                last_show = now
                _show(prog, ctx.sc)
            status.wait(0.02)
    return end, deaths


def _notify_end(fd: int) -> None:
    """Tell the recorder that the world's end line came (world.server.END_FD): a foreign token
    on the world's key (an open router) then cannot hold the log open."""
    try:
        os.write(fd, b"end\n")
    except OSError as e:  # the recorder is gone: the verdict says so
        log.warning("the recorder's end notice: %s", e)


def _robot_exit(machine: RunEnd, c: Child, rc: int, prog: Progress, deaths: list[str]) -> None:
    with prog.lock:
        t = prog.t
    if rc == LAW_FAILED:  # the robot's law failed: the run stops, its log says why
        machine.on(Event.LAW_FAILED, robot=c.name, line=law_line(c.log_path, c.name))
        log.error("robot %s: its law failed at t=%.1f s (log: %s)", c.name, t, c.log_path)
        return
    if rc == 0:  # an agent leaves with exit 0 only at the world's end
        msg = f"robot {c.name} left at t={t:.1f} s, before the run's end"
    else:
        msg = f"robot {c.name} died (exit {rc}) at t={t:.1f} s"
    deaths.append(msg)
    machine.on(Event.ROBOT_LEFT)
    log.error("%s; the run goes on without it (log: %s)", msg, c.log_path)


def _recorder_exit(machine: RunEnd, rec: Child, world: Child, prog: Progress) -> None:
    """The recorder exited before the end: which event it is, with what its reason names."""
    from formation.world.recorder import WRITE_REASONS

    with prog.lock:
        stalled, t = time.monotonic() - prog.advanced, prog.t
    rc = rec.proc.returncode
    where = rec.argv[rec.argv.index("--out") + 1] if "--out" in rec.argv else "its log"
    machine.on(
        recorder_event(rc, stalled),
        rc=rc,
        where=where,
        why=WRITE_REASONS.get(rc, ""),
        stalled=stalled,
        t=t,
        world_log=world.log_path,
        recorder_log=rec.log_path,
    )


def _facts(
    children, robots, end, world_rc, late, deaths=(), summary=None, no_summary=None, T=1.0
) -> Facts:
    """What the verdict judges, from the processes' exits after the stop."""
    failed = []
    for rid in robots:
        c = children[rid]
        rc = c.proc.returncode
        if c.expected_exit or c.reported or rc == 0:
            continue
        why = f": {law_line(c.log_path, c.name)}" if rc == LAW_FAILED else ""
        failed.append(f"robot {rid} exited {rc} after the end{why}")
    rec = children.get("recorder")
    return Facts(
        world_log=children["world"].log_path,
        recorder_log=None if rec is None else rec.log_path,
        end=end,
        world_rc=world_rc,
        recorder_rc=None if rec is None or rec.proc is None else rec.proc.returncode,
        late=set(late),
        deaths=list(deaths),
        failed=failed,
        summary=summary,
        no_summary=no_summary,
        T=T,
    )


def _conclude(ctx: Launch, machine: RunEnd, prog, end, last, late, deaths) -> int:
    """The verdict, summary.json, the final table and line; the exit code."""
    sc, out, children = ctx.sc, ctx.out, ctx.fleet.children
    wall = time.monotonic() - ctx.t_start
    w_end = world_end(last)
    summary, why_not = _summarize(ctx.mcap_path, sc, w_end)
    facts = _facts(
        children,
        _robots(ctx),
        end,
        children["world"].proc.returncode,
        late,
        deaths,
        summary,
        why_not,
        sc.control_period,
    )
    facts.expect = getattr(ctx.ns, "expect", None)
    machine.judged(facts)
    written = False
    if summary is not None:  # first to disk: the terminal may be gone (SIGHUP)
        data = json.loads(summary.to_json())
        data.update({"run_id": ctx.run, "wall_s": round(wall, 3), "deaths": deaths})
        data["world_end"] = None if w_end is None else {"k": last["end"], "t": w_end[0]}
        if machine.reason is not None and machine.check not in LOSS_CHECKS and summary.truncated:
            machine.amend(_loss_line(summary))  # the reason says what the log lost (issue 17)
        data["failure"] = machine.reason
        try:
            _write_whole(out / "summary.json", json.dumps(data, indent=2) + "\n")
            written = True
        except OSError as e:
            # no summary.json (not a cut one): the summary goes to stderr
            machine.set_reason(f"cannot write {out / 'summary.json'}: {e.strerror or e}")
            data["failure"] = machine.reason
            _say(json.dumps(data, indent=2), sys.stderr)
            _say(
                f"formation: cannot write {out / 'summary.json'} ({e.strerror or e}): "
                "the summary above is the run's",
                sys.stderr,
            )
    if not ctx.ns.quiet:  # the last line from the log itself: the world (the router) may end first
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
            _say(f"log: {ctx.mcap_path}\nsummary: {out / 'summary.json'}")
    if machine.reason is not None:
        _say(f"formation: run failed: {machine.reason}", sys.stderr)
    return machine.exit_code()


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

"""The processes of a run (``formation run``): each one's handle, the fleet tied to the launcher,
the world's private pipe, the signals the launcher got, the scenario's process faults carried
out, and the stop sequence (:func:`finish`).

The children die with the launcher, however it dies (:mod:`formation.lifeline`), and share a
process group of their own, so a terminal's Ctrl-C reaches only the launcher, which stops them
in order. What the run's end is, and the reason it ends with, is :mod:`formation.runend`'s.
"""

from __future__ import annotations

import json
import logging
import os
import select
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from formation import lifeline

log = logging.getLogger("formation.run")

STOP_GRACE = 5.0  # [s wall] for a process to exit after SIGINT before SIGKILL
END_GRACE = 60.0  # [s wall] after the world's end, for the recorder to write the rest and close
# [s wall] from the launcher's death to the world's SIGKILL (issue 31 item 7): its clean stop
# (the end event, the wait for the recorder) serves no launcher; the recorder keeps
# lifeline.GRACE to close the log
WORLD_GRACE = 1.0
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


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
        if c.name == "world":  # it may be deep in a long physics step: no log of its own to close
            env[lifeline.ENV_GRACE] = str(WORLD_GRACE)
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


def due_faults(fleet: Fleet, pending: list, msg: dict, deaths: list[str]) -> list:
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
        process_fault(fleet, kind, rid, deaths)
    return pending[len(due) :]


def process_fault(fleet: Fleet, kind: str, rid: str, deaths: list[str]) -> None:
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


def _wait(c: Child, timeout: float, stop: Stop | None) -> bool:
    """Wait for ``c`` to exit, at most ``timeout`` [s wall] (less once a second signal came,
    unless ``stop`` is None); whether it has."""
    if c.proc is None:
        return True
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if stop is not None and stop.hurry:
            left = min(left, 0.0)
        try:
            c.proc.wait(timeout=max(0.0, min(left, 0.1)))
            return True
        except subprocess.TimeoutExpired:
            if left <= 0:
                return False


def _stop(c: Child, stop: Stop | None) -> None:
    """SIGINT, then SIGKILL after STOP_GRACE (shortened by a second signal unless ``stop`` is
    None)."""
    c.signal(signal.SIGINT)
    if not _wait(c, STOP_GRACE, stop):
        log.warning("%s did not stop; killing it", c.name)
        c.signal(signal.SIGKILL)
        c.proc.wait(timeout=STOP_GRACE)


def finish(fleet: Fleet, ended: bool, stop: Stop) -> set[str]:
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
            # told to close its log, it gets its whole grace: a second signal hurries the rest
            # of the stop, never cuts the log before it is closed (issue 31 item 6)
            _stop(rec, None)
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

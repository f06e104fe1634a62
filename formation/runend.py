"""The end of a run, as one state machine that the launcher (:mod:`formation.run`) drives.

The launcher watches the run and turns what it sees into events: the world's lines on its
private pipe (where its router listens, its end), the processes' exits, the signals it gets.
Each (state, event) has one row in :data:`TRANSITIONS`: the next state, the one-line reason the
run ends with (None: no failure yet) and the exit code. Two states stop the processes:
``ENDING`` (the world ended: the end sequence, in the run's order, with its graces) and
``STOPPING`` (a failure or a signal: everything is told to stop). Once they have all exited the
launcher judges the run on the exits and the log (``JUDGING``): the first row of
:data:`VERDICT` that holds is the reason (exit 1); none holds: exit 0. A run whose reason is
``interrupted`` exits 128 + the signal's number (130 for Ctrl-C).

What the world's exit codes mean is the world's (:data:`formation.world.server.EXIT`); the
verdict reads them from there. ``python -m formation.runend`` prints both tables, as
docs/CONTRACTS.md has them (tests/test_runend.py checks that they agree).
"""

from __future__ import annotations

import enum
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

from formation.agents.guard import EXIT_LAW as LAW_FAILED  # an agent whose law failed
from formation.world.server import EXIT as WORLD_EXIT
from formation.world.server import EXIT_MEANING

STALLED = 30.0  # [s wall] without progress: a recorder that exits then was starved, not broken
SIGNALLED = -1  # TRANSITIONS' exit code for 128 + the signal's number
LAW_LINE = "law failed:"  # the prefix of the agent's one-line reason in its log


class State(enum.Enum):
    STARTING = "starting"  # the world runs; the launcher waits for its router's endpoint
    RUNNING = "running"  # every process is started; the launcher watches
    ENDING = "ending"  # the world wrote its end line: the end sequence stops the rest in order
    STOPPING = "stopping"  # a failure or a signal: every process is told to stop
    JUDGING = "judging"  # every process has exited: the verdict on the exits and the log
    DONE = "done"


class Event(enum.Enum):
    LISTENING = "the world says where its router listens"
    NO_ROUTER = "the world exits, or says nothing for 30 s, before that"
    SIGNAL = "SIGINT, SIGTERM or SIGHUP"
    FAULT = "the world announces a process fault of the schedule"
    ROBOT_LEFT = "a robot exits, not by a scheduled kill, with a code other than 5"
    LAW_FAILED = "a robot exits with code 5 (its law failed)"
    WORLD_END = "the world's end line"
    WORLD_EXIT = "the world exits without an end line"
    RECORDER_WRITE = "the recorder exits with a write error code (4-7)"
    RECORDER_GAVE_UP = "the recorder exits after 30 s without progress"
    RECORDER_DIED = "the recorder exits otherwise"
    STOPPED = "every process has exited"
    JUDGED = "the verdict"


@dataclass(frozen=True, slots=True)
class Row:
    next: State
    reason: str | None = None  # a template of the event's details; None: no failure (yet)
    code: int | None = None  # the exit code (SIGNALLED: 128 + N); None: not decided here


TRANSITIONS: dict[tuple[State, Event], Row] = {
    (State.STARTING, Event.LISTENING): Row(State.RUNNING),
    (State.STARTING, Event.NO_ROUTER): Row(
        State.DONE, "the world never said where its router listens; see {world_log}", 1
    ),
    (State.STARTING, Event.SIGNAL): Row(State.DONE, "interrupted", SIGNALLED),
    (State.RUNNING, Event.FAULT): Row(State.RUNNING),
    # the run goes on without it; the verdict names it
    (State.RUNNING, Event.ROBOT_LEFT): Row(State.RUNNING),
    (State.RUNNING, Event.LAW_FAILED): Row(State.STOPPING, "{line}", 1),
    (State.RUNNING, Event.WORLD_END): Row(State.ENDING),
    (State.RUNNING, Event.SIGNAL): Row(State.STOPPING, "interrupted", SIGNALLED),
    (State.RUNNING, Event.WORLD_EXIT): Row(State.STOPPING),  # the verdict says why
    (State.RUNNING, Event.RECORDER_WRITE): Row(
        State.STOPPING, "the recorder could not write {where}: {why} (exit {rc})", 1
    ),
    (State.RUNNING, Event.RECORDER_GAVE_UP): Row(
        State.STOPPING,
        "the run made no progress for {stalled:.0f} s after t={t:.1f} s (the world frozen or "
        "stuck?), and the recorder gave up (exit {rc}); see {world_log}",
        1,
    ),
    (State.RUNNING, Event.RECORDER_DIED): Row(
        State.STOPPING, "the recorder died (exit {rc}); see {recorder_log}", 1
    ),
    # a signal during the end sequence shortens its graces; a complete run stays complete
    (State.ENDING, Event.SIGNAL): Row(State.ENDING),
    (State.ENDING, Event.STOPPED): Row(State.JUDGING),
    (State.STOPPING, Event.SIGNAL): Row(State.STOPPING),
    (State.STOPPING, Event.STOPPED): Row(State.JUDGING),
    (State.JUDGING, Event.JUDGED): Row(State.DONE),  # reason and code: VERDICT
}


@dataclass
class Facts:
    """What the verdict is judged on, gathered once every process has exited."""

    world_log: Path
    recorder_log: Path
    end: dict | None  # the world's end line (None: it wrote none)
    world_rc: int | None
    recorder_rc: int | None = None
    late: set[str] = field(default_factory=set)  # stopped after their grace in the end sequence
    deaths: list[str] = field(default_factory=list)  # robots that died or left during the run
    failed: list[str] = field(default_factory=list)  # robots that exited != 0 after the end
    summary: object | None = None  # formation.metrics.RunSummary (None: no log read)
    no_summary: str | None = None  # why there is none
    T: float = 1.0  # [s] the control period
    expect: str | None = None  # --expect: "converge" or None

    def missed(self) -> str:
        """The robots up that did not answer ticks, from the end line (empty: none)."""
        missed = (self.end or {}).get("missed")
        if not isinstance(missed, dict):
            return ""
        return "; ".join(
            f"robot {rid} did not answer {n} ticks it was up for"
            for rid, n in sorted(missed.items())
        )

    def text(self) -> dict:
        """The fields the reasons' templates name."""
        s = self.summary
        final = getattr(s, "final_e_F", None)
        return {
            "world_log": self.world_log,
            "recorder_log": self.recorder_log,
            "world_rc": self.world_rc,
            "recorder_rc": self.recorder_rc,
            "t": (self.end or {}).get("t"),
            "deaths": "; ".join(self.deaths),
            "missed": self.missed(),
            "failed": "; ".join(self.failed),
            "no_summary": self.no_summary,
            "gaps": _gaps(s) if getattr(s, "ticks_missing", 0) else "",
            "t_log": "-" if s is None or s.t_end is None else f"{s.t_end:.1f}",
            "final": "-" if final is None else f"{final:.2f}",
            "band": "-" if s is None else f"{getattr(s, 'band', float('nan')):g}",
            "stalled": _stalls(s),
        }


def _gaps(s) -> str:
    from formation.metrics import gaps_text

    return gaps_text(s)


def _stalls(s) -> str:
    from formation.stall import stalls_text

    return stalls_text(getattr(s, "stalled", None) or [])


def _log_short(f: Facts) -> bool:
    s, t_world = f.summary, (f.end or {}).get("t")
    if s is None:
        return False
    known = isinstance(t_world, int | float) and not isinstance(t_world, bool)
    return s.truncated or (known and (s.t_end is None or s.t_end < t_world - f.T / 2))


def _failed_end(f: Facts) -> bool:
    return f.end is not None and f.end.get("complete") is not True


@dataclass(frozen=True, slots=True)
class Check:
    name: str  # when it holds, in words (the docs' table)
    holds: object  # Facts -> bool
    reason: str  # a template of Facts.text()


# The verdict: the first check that holds is the reason the run failed (exit 1); none: exit 0.
# The order is the precedence: what explains the rest comes first (a world that stopped early
# explains the ticks that went unanswered; a robot that died explains its missed ticks).
VERDICT: tuple[Check, ...] = (
    Check(
        "no end line from the world",
        lambda f: f.end is None,
        "the world stopped early (exit {world_rc}); see {world_log}",
    ),
    Check(
        f"the world exited {WORLD_EXIT['unanswered']} (robots never or no longer answered)",
        lambda f: f.world_rc == WORLD_EXIT["unanswered"],
        "robots did not answer the world; see {world_log}",
    ),
    Check(
        "the end line says the run is not complete",
        _failed_end,
        "the world stopped early (exit {world_rc}) at t={t} s; see {world_log}",
    ),
    Check(
        "the world exited != 0 after a complete end",
        lambda f: f.world_rc != WORLD_EXIT["complete"],
        "the world failed after its end (exit {world_rc}); see {world_log}",
    ),
    Check("a robot died or left during the run", lambda f: bool(f.deaths), "{deaths}"),
    Check(
        "a robot up did not answer ticks (the end line's missed)",
        lambda f: bool(f.missed()),
        "{missed}; see {world_log}",
    ),
    Check(
        "the recorder was still there after END_GRACE",
        lambda f: "recorder" in f.late,
        "the recorder did not close its log after the world's end; see {recorder_log}",
    ),
    Check(
        "the recorder exited != 0",
        lambda f: f.recorder_rc != 0,
        "the recorder failed (exit {recorder_rc}); see {recorder_log}",
    ),
    Check("a robot exited != 0 after the end", lambda f: bool(f.failed), "{failed}"),
    Check("no summary from the log", lambda f: f.summary is None, "{no_summary}"),
    Check(
        "ticks missing from the log",
        lambda f: bool(f.summary.ticks_missing),
        "the log is missing {gaps}: the recorder lost its link to the run; see {recorder_log}",
    ),
    Check(
        "the log ends before the world's last tick, or is cut",
        _log_short,
        "the log ends at t={t_log} s, the world's run at t={t} s; see {recorder_log}",
    ),
    Check(
        "--expect converge, and robots stalled",
        lambda f: f.expect == "converge" and bool(getattr(f.summary, "stalled", None)),
        "--expect converge: the run stalled: {stalled}",
    ),
    Check(
        "--expect converge, and e(F) did not end in the band",
        lambda f: f.expect == "converge" and f.summary.time_to_converge is None,
        "--expect converge: the run did not converge in the band (final e(F) {final} m, "
        "band {band} m)",
    ),
)


# the checks whose reason is the log's loss already (the reason gets no loss line added)
LOSS_CHECKS = (
    "ticks missing from the log",
    "the log ends before the world's last tick, or is cut",
)


def judge(f: Facts) -> tuple[str | None, str | None]:
    """(the reason the run failed, the name of the check that said so); (None, None): exit 0."""
    for c in VERDICT:
        if c.holds(f):
            return c.reason.format(**f.text()), c.name
    return None, None


class RunEnd:
    """The launcher's state of its run: what happened, why it ends, its exit code."""

    def __init__(self) -> None:
        self.state = State.STARTING
        self.reason: str | None = None
        self.code: int | None = None
        self.signum: int | None = None
        self.check: str | None = None  # the verdict's check that gave the reason
        self.history: list[tuple[State, Event, State]] = []

    def on(self, event: Event, **detail) -> State:
        """Take ``event`` (its details fill the row's reason); the new state."""
        row = TRANSITIONS.get((self.state, event))
        if row is None:
            raise ValueError(f"no transition from {self.state.name} on {event.name}")
        if event is Event.SIGNAL and self.signum is None:
            self.signum = detail.get("signum")
        if row.reason is not None and self.reason is None:
            self.reason = row.reason.format(**detail)
            self.code = row.code
        self.history.append((self.state, event, row.next))
        self.state = row.next
        return self.state

    @property
    def ended(self) -> bool:
        """Whether the stop is the end sequence (the world ended), not a stop on a failure."""
        return self.state is State.ENDING

    def judged(self, facts: Facts) -> None:
        """The verdict, once every process has exited (a reason already set stands)."""
        if self.reason is None:
            self.reason, self.check = judge(facts)
            self.code = None if self.reason is None else 1
        self.on(Event.JUDGED)

    def amend(self, text: str) -> None:
        """Add ``text`` to the reason (what the log lost); the exit code stays."""
        self.reason = f"{self.reason}; {text}"

    def set_reason(self, reason: str) -> None:
        """A failure found after the verdict (the summary could not be written)."""
        if self.reason is None:
            self.reason, self.code = reason, 1

    def exit_code(self) -> int:
        if self.reason is None:
            return 0
        if self.code == SIGNALLED:
            return 128 + int(self.signum or signal.SIGINT)
        return 1


def recorder_event(rc: int, stalled: float) -> Event:
    """Which event a recorder's exit before the end is (its code; ``stalled`` [s wall] since
    the run last advanced). A recorder ends by itself when nothing has come for its idle
    timeout: the run had stopped advancing, and the cause is upstream (a world frozen or stuck),
    not the recorder."""
    from formation.world.recorder import WRITE_REASONS

    if rc in WRITE_REASONS:
        return Event.RECORDER_WRITE
    return Event.RECORDER_GAVE_UP if stalled > STALLED else Event.RECORDER_DIED


def law_line(log_path: Path, rid: str) -> str:
    """The one-line reason of robot ``rid`` whose law failed: the last line of its log with
    ``law failed:`` (agents.guard.LawFailure), from there on (after a logging prefix, if any);
    the traceback stays in the log."""
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        text = ""
    found = [ln[ln.index(LAW_LINE) :].strip() for ln in text.splitlines() if LAW_LINE in ln]
    if found:
        return found[-1]
    return f"robot {rid}: its law failed (exit {LAW_FAILED}; see {log_path})"


def world_end(line: dict | None) -> tuple[float, str] | None:
    """(t [s], source) of the world's last tick from its end line (None: it wrote none)."""
    if line is None:
        return None
    t, k = line.get("t"), line.get("end")
    ok = type(t) in (int, float) and type(k) is int
    return (float(t), "the world's end line") if ok else None


def _code_text(code: int | None) -> str:
    return {None: "-", SIGNALLED: "128 + N"}.get(code, str(code))


def markdown() -> str:
    """Both tables, as docs/CONTRACTS.md has them."""
    out = [
        "| state | event | next state | reason (one line) | exit |",
        "| --- | --- | --- | --- | --- |",
    ]
    for (state, event), row in TRANSITIONS.items():
        reason = "-" if row.reason is None else f"`{row.reason}`"
        if event is Event.JUDGED:
            reason = "the first row of the verdict below that holds"
        code = "0 or 1" if event is Event.JUDGED else _code_text(row.code)
        out.append(
            f"| {state.name} | {event.name}: {event.value} | {row.next.name} | {reason} | {code} |"
        )
    out += ["", "| verdict (first that holds) | reason | exit |", "| --- | --- | --- |"]
    out += [f"| {c.name} | `{c.reason}` | 1 |" for c in VERDICT]
    out.append("| none holds | - | 0 |")
    out += ["", "| world exit | meaning |", "| --- | --- |"]
    out += [f"| {code} | {name}: {EXIT_MEANING[name]} |" for name, code in WORLD_EXIT.items()]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(markdown())

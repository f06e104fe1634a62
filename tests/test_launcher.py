"""The launcher: its reasons for stopping a run (without processes), and what it does with
forged events on the run's router (real processes over zenoh on loopback)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
from formation.protocol import keys, messages
from formation.protocol.session import open_session

import formation.run as run_module
from formation.cli import build_parser
from formation.fleet import Child, Fleet, process_fault
from formation.overrides import load_with_overrides
from formation.run import Progress, _facts, _recorder_exit, _summarize
from formation.runend import STALLED, Event, RunEnd, State, judge
from tests.test_multiprocess import _children, _outputs, _pid_of, _run_of, _wait_progress
from tests.test_run_end import exited, fast_scenario, start, state


def child(name: str, returncode: int | None = None) -> Child:
    c = Child(name, [], Path(f"logs/{name}.log"))
    c.proc = SimpleNamespace(returncode=returncode)
    return c


def _recorder_gone(rec: Child, world: Child, stalled: float, t: float) -> str:
    """The reason of a run whose recorder exited while it ran, ``stalled`` [s wall] since the
    run last advanced at ``t`` [s]."""
    machine = RunEnd()
    machine.on(Event.LISTENING)
    prog = Progress(t=t)
    prog.advanced -= stalled
    _recorder_exit(machine, rec, world, prog)
    assert machine.state is State.STOPPING and machine.exit_code() == 1
    return machine.reason


def test_a_recorder_that_gave_up_on_a_stalled_run_points_at_the_world():
    why = _recorder_gone(child("recorder", 0), child("world"), STALLED + 90.0, 75.0)
    assert why.startswith("the run made no progress for 120 s after t=75.0 s")
    assert "the recorder gave up (exit 0)" in why and why.endswith("logs/world.log")


def test_a_recorder_that_died_mid_run_is_named():
    why = _recorder_gone(child("recorder", -9), child("world"), 0.3, 75.0)
    assert why == "the recorder died (exit -9); see logs/recorder.log"
    rec = child("recorder", 4)
    rec.argv = ["--out", "x/run.mcap"]
    why = _recorder_gone(rec, child("world"), 0.3, 75.0)
    assert why == "the recorder could not write x/run.mcap: no space left on the device (exit 4)"


# -- forged events on the run's router: information for the log, never commands ----------------


def _forge(session, key: str, frames: list[bytes]) -> None:
    pub = session.declare_publisher(key)
    for raw in frames:
        pub.put(raw)
    pub.undeclare()


def _done_tick(log_path: Path) -> int | None:
    """The tick at which an agent says it was done, from its log (None: it never said)."""
    m = re.search(r"agent \S+ done at tick (-?\d+)", log_path.read_text())
    return int(m.group(1)) if m else None


@pytest.mark.multiprocess
def test_forged_fault_events_kill_restart_and_freeze_nothing(tmp_path: Path) -> None:
    """A foreign client on the router of an ``--insecure`` run (a default run lets none join:
    tests/test_hostile.py) puts FaultEvents (kill of the world, of the
    recorder and of f2, restart of a live f1, freeze of the leader): the launcher carries out
    only its own schedule (f1 killed at 8 s and restarted at 10 s) and the run exits 0."""
    out = tmp_path / "forged-faults"
    p = start(
        fast_scenario(tmp_path),
        out,
        "--duration",
        "20",
        "--realtime",
        "4",
        "--kill",
        "f1@8-10",
        "--insecure",
    )
    settings, run = _run_of(p)
    with open_session(settings) as s:
        _wait_progress(s, run, 2.0)
        before = {cmd: pid for pid, cmd in _children(p.pid)}
        assert len(before) == 5
        forged = [
            messages.FaultEvent(t=2.0, kind=kind, src=src, dst="world", detail="process").encode()
            for kind, src in (
                ("kill", "world"),
                ("kill", "recorder"),
                ("kill", "f2"),
                ("restart", "f1"),
                ("freeze", "leader"),
                ("restart", "f2"),
            )
        ]
        _forge(s, keys.fault_event(run), forged)
        _wait_progress(s, run, 5.0)  # time for the launcher to act, were it to
        now = {cmd: pid for pid, cmd in _children(p.pid)}
        assert now == before  # nothing killed, nothing restarted
        assert all(state(pid) not in ("T", None) for pid in now.values())  # nothing frozen
        _wait_progress(s, run, 12.0)
        after = {cmd: pid for pid, cmd in _children(p.pid)}
    stdout, stderr = _outputs(p, 60)
    assert p.returncode == 0, stderr
    f1 = [cmd for cmd in before if "--robot f1" in cmd][0]
    assert after[f1] != before[f1]  # the scheduled kill and restart, once
    assert {c: i for c, i in after.items() if c != f1} == {
        c: i for c, i in before.items() if c != f1
    }
    assert "world: done at t=20.0 s" in (out / "logs" / "world.log").read_text()


@pytest.mark.multiprocess
def test_a_forged_world_end_ends_nothing_and_the_exit_code_says_who_left(tmp_path: Path) -> None:
    """A forged WorldEvent ``end`` (and ``abort``), from a foreign client on an ``--insecure``
    run, does not end the run: the world runs to its
    end, and the exit code is 0 only if no robot left before it (a robot that believed the
    forgery and left is named, exit 1)."""
    out = tmp_path / "forged-end"
    p = start(fast_scenario(tmp_path), out, "--duration", "20", "--realtime", "4", "--insecure")
    settings, run = _run_of(p)
    with open_session(settings) as s:
        _wait_progress(s, run, 2.0)
        world = _pid_of(p, " world ")
        forged = [
            messages.WorldEvent(t=2.0, kind=kind, detail="{}").encode() for kind in ("end", "abort")
        ]
        _forge(s, keys.world_event(run), forged)
        _wait_progress(s, run, 6.0)
        assert not exited(world)
    stdout, stderr = _outputs(p, 60)
    assert "world: done at t=20.0 s" in (out / "logs" / "world.log").read_text()
    left = sorted(
        rid
        for rid in ("leader", "f1", "f2")
        if (_done_tick(out / "logs" / f"{rid}.log") or 0) < 200
    )
    if left:
        assert p.returncode == 1, stderr
        for rid in left:
            assert f"robot {rid} left at" in stderr
    else:
        assert p.returncode == 0, stderr
    data = json.loads((out / "summary.json").read_text())
    assert (data["failure"] is None) == (not left)


# -- the launcher failing: the fleet never outlives it -----------------------------------------


class _Stuck:
    """A process handle whose process never exits (as one in uninterruptible sleep)."""

    pid = 0
    returncode = None

    def poll(self):
        return None

    def wait(self, timeout=None):
        raise subprocess.TimeoutExpired("stuck", timeout)

    def send_signal(self, sig):
        pass


def test_a_restart_whose_killed_process_stays_is_reported_not_raised(tmp_path: Path) -> None:
    c = Child("f1", [], tmp_path / "f1.log")
    c.proc = _Stuck()
    fleet = Fleet({"f1": c}, {})
    deaths: list[str] = []
    try:
        process_fault(fleet, "restart", "f1", deaths)
    finally:
        fleet.close()
    assert deaths == ["robot f1 was not restarted: its killed process is still there"]
    assert c.proc.__class__ is _Stuck  # no second process was started beside it


@pytest.mark.multiprocess
def test_an_error_in_the_launcher_leaves_no_child_running(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """An OSError (or TimeoutExpired) raised inside the watch: exit 1 with one line, and every
    process already started is gone when launch() returns."""
    started: list[int] = []

    def failing_watch(ctx):
        fleet, out = ctx.fleet, ctx.out
        for i in range(2):
            c = Child(f"x{i}", [sys.executable, "-c", "import time; time.sleep(60)"], out / "x.log")
            fleet.children[c.name] = c
            fleet.start(c)
        started.extend(c.proc.pid for c in fleet.children.values())
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(run_module, "_watch_run", failing_watch)
    ns = build_parser().parse_args(["run", "--out", str(tmp_path / "out"), "--quiet"])
    sc = load_with_overrides("paper-triangle", ns)
    assert run_module.launch(sc, ns) == 1
    err = capsys.readouterr().err
    assert "formation: run failed: the launcher failed: [Errno 28] No space left on device" in err
    assert len(started) == 3  # the world and the two
    assert all(exited(pid) for pid in started)


# -- the verdict of the end sequence, on given exits -------------------------------------------


def fleet_of(world: int | None, recorder: int | None, **robots: int | None) -> dict[str, Child]:
    out = {"world": child("world", world), "recorder": child("recorder", recorder)}
    out.update({rid: child(rid, rc) for rid, rc in robots.items()})
    return out


END = {"end": 200, "t": 20.0, "complete": True}
WHOLE = SimpleNamespace(ticks_missing=0, truncated=False, t_end=20.0, stalled=[])


def _verdict(children, robots, end, world_rc, late, deaths=(), summary=WHOLE) -> str | None:
    """The verdict of formation.runend on the given exits and a whole log."""
    return judge(_facts(children, robots, end, world_rc, late, deaths, summary, "none", 0.1))[0]


def test_every_exit_0_after_a_complete_end_is_a_complete_run():
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), ["leader", "f1"], END, 0, set()) is None


def test_the_verdict_names_what_did_not_end_well():
    robots = ["leader", "f1"]
    no_end = _verdict(fleet_of(-9, 0, leader=0, f1=0), robots, None, -9, set())
    assert no_end.startswith("the world stopped early (exit -9)")
    stopped = dict(END, complete=False, t=7.5)
    assert "stopped early (exit 1) at t=7.5 s" in _verdict(
        fleet_of(1, 0, leader=0, f1=0), robots, stopped, 1, set()
    )
    assert _verdict(fleet_of(3, 0, leader=0, f1=0), robots, END, 3, set()).startswith(
        "robots did not answer"
    )
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, END, 0, {"recorder"}).startswith(
        "the recorder did not close its log"
    )
    assert _verdict(fleet_of(0, 1, leader=0, f1=0), robots, END, 0, set()).startswith(
        "the recorder failed (exit 1)"
    )
    assert (
        _verdict(fleet_of(0, 0, leader=0, f1=-9), robots, END, 0, set())
        == "robot f1 exited -9 after the end"
    )
    missed = dict(END, missed={"f1": 12})
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, missed, 0, set()).startswith(
        "robot f1 did not answer 12 ticks it was up for"
    )
    left = ["robot f1 left at t=3.0 s, before the run's end"]
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, missed, 0, set(), left) == left[0]
    killed = fleet_of(0, 0, leader=0, f1=-9)
    killed["f1"].expected_exit = True  # a scheduled kill that the schedule did not restart
    assert _verdict(killed, robots, END, 0, set()) is None
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, END, 0, set(), (), None) == "none"


def test_a_log_that_ends_before_the_world_is_incomplete():
    robots = ["leader", "f1"]
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, END, 0, set()) is None
    short = SimpleNamespace(ticks_missing=0, truncated=False, t_end=12.3, stalled=[])
    why = _verdict(fleet_of(0, 0, leader=0, f1=0), robots, END, 0, set(), (), short)
    assert why.startswith("the log ends at t=12.3 s, the world's run at t=20.0 s")
    cut = SimpleNamespace(ticks_missing=0, truncated=True, t_end=20.0, stalled=[])
    assert _verdict(fleet_of(0, 0, leader=0, f1=0), robots, END, 0, set(), (), cut) is not None


def test_a_summary_that_fails_is_one_line_of_reason(tmp_path: Path, monkeypatch) -> None:
    import formation.metrics

    def deep(log, band=None, world_end=None):
        raise RecursionError("maximum recursion depth exceeded\nwhile decoding a JSON object")

    path = tmp_path / "run.mcap"
    path.write_bytes(b"\x89MCAP0\r\n")
    monkeypatch.setattr(formation.metrics, "summarize", deep)
    sc = load_with_overrides("paper-triangle", build_parser().parse_args(["run"]))
    summary, why = _summarize(path, sc)
    assert summary is None
    assert why == (
        f"cannot summarize {path}: RecursionError: maximum recursion depth exceeded while "
        "decoding a JSON object"
    )
    assert _summarize(tmp_path / "none.mcap", sc) == (
        None,
        f"no log was written ({tmp_path}/none.mcap)",
    )

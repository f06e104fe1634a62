"""The end of a run and the launcher's exit code (#24, #17): real ``formation run`` processes over
zenoh on loopback, the MCAP log read back with the standard ``mcap`` reader.

The race of #24 is reproduced deterministically: a foreign client on the run's router holds the
recorder's liveliness token, which the world waits for after its end, so the real recorder has
exited while the world is still there (checked in /proc) before the test lets the world go.
The stress test of many ends runs ``END_RUNS`` ends here; ``tests/stress_run_end.py`` runs 200.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from formation.protocol import keys
from formation.protocol.session import ZenohSettings, open_session
from formation.world.mcaplog import read_log
from mcap.reader import make_reader

from tests.test_multiprocess import (
    _children,
    _observer,
    _outputs,
    _pid_of,
    _run_of,
    _wait_progress,
)
from tests.test_router import wait_for

pytestmark = pytest.mark.multiprocess

CLI = [sys.executable, "-m", "formation.cli"]
# how the short runs end, in turn: plainly; a robot killed and restarted near the end; one
# restarted at the last tick; one killed at the last tick and left down (0.5 s = tick 5)
ENDINGS = (
    [],
    ["--kill", "f1@0.3-0.4"],
    ["--kill", "f2@0.4-0.5"],
    ["--kill", "leader@0.5", "--force"],
)
ROOT = Path(__file__).resolve().parents[1]
END_RUNS = 12  # ends of a short run in CI (tests/stress_run_end.py: 200)


def fast_scenario(tmp_path: Path) -> Path:
    """paper-triangle at T = 0.1 s: many ticks in little wall time."""
    text = (ROOT / "world" / "scenarios" / "paper-triangle.toml").read_text()
    text = text.replace("control_period = 1.0", "control_period = 0.1")
    assert "control_period = 0.1" in text
    path = tmp_path / "fast.toml"
    path.write_text(text)
    return path


def start(sc: Path, out: Path, *flags: str) -> subprocess.Popen:
    """``formation run`` in the background, its pipes unbuffered bytes (``_run_of``)."""
    return subprocess.Popen(
        [*CLI, "run", str(sc), "--out", str(out), "--quiet", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        bufsize=0,
    )


def state(pid: int) -> str | None:
    """The process's state letter (R, S, T, Z, ...); None when it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def exited(pid: int) -> bool:
    return state(pid) in (None, "Z", "X")


def closed_log(path: Path) -> None:
    """The log reads with the standard reader, summary section included (a clean close)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages()) > 0


def test_a_recorder_that_ends_while_the_world_is_held_open_is_no_failure(tmp_path: Path) -> None:
    """#24 deterministically: the recorder ends after the world's end while the world process
    is still shutting down (held open here), and the run exits 0."""
    out = tmp_path / "held"
    p = start(fast_scenario(tmp_path), out, "--duration", "20", "--realtime", "4")
    settings, run = _run_of(p)
    world, rec = _pid_of(p, " world "), _pid_of(p, " recorder ")
    with open_session(settings, _observer(out)) as s:
        _wait_progress(s, run, 1.0)  # under way, with its real recorder
        hold = s.liveliness().declare_token(keys.alive(run, "recorder", "recorder"))
        assert not exited(rec), "the run ended before the hold (a loaded machine?)"
        wait_for(lambda: exited(rec), 60, "the recorder never ended")
        assert not exited(world), "the world was not held open"
        hold.undeclare()
    stdout, stderr = _outputs(p, 60)
    assert p.returncode == 0, stderr
    assert "recorder died" not in stderr
    assert json.loads((out / "summary.json").read_text())["failure"] is None
    closed_log(out / "run.mcap")
    # the router the launcher named is the one the world got on port 0 and said it got
    world_log = (out / "logs" / "world.log").read_text()
    assert f"world: listening on {settings.connect[0]}\n" in world_log


def test_ctrl_c_during_the_end_keeps_a_complete_run_complete(tmp_path: Path) -> None:
    out = tmp_path / "late-int"
    p = start(fast_scenario(tmp_path), out, "--duration", "20", "--realtime", "4")
    settings, run = _run_of(p)
    world, rec = _pid_of(p, " world "), _pid_of(p, " recorder ")
    with open_session(settings, _observer(out)) as s:
        _wait_progress(s, run, 1.0)
        hold = s.liveliness().declare_token(keys.alive(run, "recorder", "recorder"))
        assert not exited(rec), "the run ended before the hold (a loaded machine?)"
        wait_for(lambda: exited(rec), 60, "the recorder never ended")
        assert not exited(world)
        p.send_signal(signal.SIGINT)  # the world's end has come: the run is complete
        hold.undeclare()
    stdout, stderr = _outputs(p, 60)
    assert p.returncode == 0, stderr
    assert json.loads((out / "summary.json").read_text())["failure"] is None


@pytest.mark.parametrize(
    "sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name
)
def test_a_signal_stops_the_run_cleanly(tmp_path: Path, sig: signal.Signals) -> None:
    """Ctrl-C, SIGTERM and SIGHUP (a closed terminal) alike: every process stops, the log is
    closed with its summary section, summary.json is written, exit 128 + the signal."""
    out = tmp_path / sig.name
    p = start(fast_scenario(tmp_path), out, "--duration", "60", "--realtime", "5")
    settings, run = _run_of(p)
    with open_session(settings, _observer(out)) as s:
        _wait_progress(s, run, 2.0)
    pids = [pid for pid, _ in _children(p.pid)]
    assert len(pids) == 5
    p.send_signal(sig)
    stdout, stderr = _outputs(p, 60)
    assert p.returncode == 128 + sig, stderr
    assert "formation: run interrupted" in stderr and "run failed" not in stderr
    assert all(exited(pid) for pid in pids)
    data = json.loads((out / "summary.json").read_text())
    assert data["failure"] == "interrupted" and 2.0 <= data["t_end"] < 60.0
    closed_log(out / "run.mcap")


def test_no_child_outlives_a_sigkilled_launcher(tmp_path: Path) -> None:
    """SIGKILL of ``formation run`` (nothing of it runs after): its children go with it, a
    frozen (SIGSTOPped) robot too, and the recorder still closes the log."""
    out = tmp_path / "killed"
    p = start(fast_scenario(tmp_path), out, "--duration", "60", "--realtime", "5")
    pids: dict[str, int] = {}
    try:
        settings, run = _run_of(p)
        with open_session(settings, _observer(out)) as s:
            _wait_progress(s, run, 1.0)
        pids = {cmd: pid for pid, cmd in _children(p.pid)}
        assert len(pids) == 5
        f2 = _pid_of(p, "--robot f2")
        os.kill(f2, signal.SIGSTOP)  # as a freeze fault leaves it
        wait_for(lambda: state(f2) == "T", 10, "f2 not stopped")
        p.kill()
        p.wait(timeout=10)
        wait_for(
            lambda: all(exited(pid) for pid in pids.values()),
            30,
            f"children outlived the launcher: {[c for c, i in pids.items() if not exited(i)]}",
        )
    finally:  # a failed test leaves nothing behind either
        for cmd, pid in pids.items():
            if not exited(pid) and cmd in cmdline(pid):
                os.kill(pid, signal.SIGKILL)
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)
    closed_log(out / "run.mcap")


def test_repeated_ends_give_no_wrong_exit_code(tmp_path: Path) -> None:
    """Many ends of a short run (ENDINGS in turn): every one exits 0, and every log read back
    holds every tick to the end (the exit code is the truth). tests/stress_run_end.py runs the
    same 200 times."""
    sc = fast_scenario(tmp_path)
    wrong = []
    for i in range(END_RUNS):
        out = tmp_path / f"end-{i}"
        flags = ["--duration", "0.5", "--seed", str(i)]
        flags += ENDINGS[i % len(ENDINGS)]
        r = subprocess.run(
            [*CLI, "run", str(sc), "--out", str(out), "--quiet", *flags],
            capture_output=True,
            text=True,
            timeout=120,
            stdin=subprocess.DEVNULL,
        )
        log = read_log(str(out / "run.mcap"))
        ticks = [round(t * 10) for t, _ in log.channels.get("/world/poses", [])]
        complete = not log.truncated and ticks == list(range(6))
        if r.returncode != 0 or not complete:
            wrong.append((i, r.returncode, complete, r.stderr.strip().splitlines()[-1:]))
    assert not wrong, wrong


def test_sighup_with_the_terminal_gone_still_writes_the_summary(tmp_path: Path) -> None:
    """A closed terminal: SIGHUP, and every later write to it fails (EIO). The run still stops
    cleanly, writes summary.json and exits 129."""
    import pty

    out = tmp_path / "hangup"
    master, slave = pty.openpty()
    p = subprocess.Popen(
        [*CLI, "run", str(fast_scenario(tmp_path)), "--out", str(out), "--duration", "60"]
        + ["--realtime", "5"],
        stdout=slave,
        stderr=slave,
        stdin=subprocess.DEVNULL,
    )
    os.close(slave)
    try:
        world_log = out / "logs" / "world.log"
        wait_for(lambda: world_log.exists() and "of run " in world_log.read_text(), 60, "no world")
        text = world_log.read_text()
        endpoint = text.split("world: listening on ", 1)[1].split()[0]
        run = text.split("of run ", 1)[1].split()[0]
        settings = ZenohSettings(mode="client", connect=(endpoint,))
        with open_session(settings, _observer(out)) as s:
            _wait_progress(s, run, 2.0)
        pids = [pid for pid, _ in _children(p.pid)]
        assert len(pids) == 5
        os.close(master)  # the terminal goes ...
        master = None
        p.send_signal(signal.SIGHUP)  # ... and says so
        assert p.wait(timeout=60) == 128 + signal.SIGHUP
    finally:
        if master is not None:
            os.close(master)
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
    assert all(exited(pid) for pid in pids)
    data = json.loads((out / "summary.json").read_text())
    assert data["failure"] == "interrupted"
    closed_log(out / "run.mcap")

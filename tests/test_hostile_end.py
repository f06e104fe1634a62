"""The end of a run under pressure (issue 31 items 6-7, issue 32 item 2, issue 34 item 2, issue
28 item 4): real ``formation run`` processes over zenoh on loopback.

Two Ctrl-C's, a world deep in a long physics step when its launcher is SIGKILLed, a foreign
liveliness token on the world's key, a ``--live`` port already taken, a Foxglove client that
vanishes, an agent whose law failed, and ``--expect converge`` on a run that stalls and on one
that converges.
"""

from __future__ import annotations

import base64
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from formation.protocol import keys
from formation.protocol.session import open_session

from formation.cli import build_parser
from formation.fleet import Child
from formation.overrides import load_with_overrides
from formation.run import free_port, launch
from tests.test_multiprocess import _observer, _outputs, _pid_of, _run_of, _wait_progress
from tests.test_router import wait_for
from tests.test_run_end import CLI, ROOT, closed_log, exited, fast_scenario, start

pytestmark = pytest.mark.multiprocess


def test_two_ctrl_c_exit_130_with_a_log_the_mcap_reader_reads(tmp_path: Path) -> None:
    """Before: the second SIGINT cut the recorder's close (SIGKILL), the reason grew the log's
    loss and the exit code became 1."""
    out = tmp_path / "twice"
    p = start(fast_scenario(tmp_path), out, "--duration", "60", "--realtime", "5")
    settings, run = _run_of(p)
    with open_session(settings, _observer(out)) as s:
        _wait_progress(s, run, 2.0)
    p.send_signal(signal.SIGINT)
    time.sleep(0.2)  # the gap between the two signals is the test's input, not a wait
    p.send_signal(signal.SIGINT)
    stdout, stderr = _outputs(p, 60)
    assert p.returncode == 130, stderr
    assert "run failed: interrupted" in stderr
    closed_log(out / "run.mcap")
    assert json.loads((out / "summary.json").read_text())["failure"].startswith("interrupted")


def _slow_physics(tmp_path: Path) -> Path:
    """paper-triangle whose every control tick takes seconds of physics (400,000 substeps)."""
    text = (ROOT / "world" / "scenarios" / "paper-triangle.toml").read_text()
    text = text.replace("physics_rate = 100.0", "physics_rate = 400000.0")
    assert "physics_rate = 400000.0" in text
    path = tmp_path / "slow.toml"
    path.write_text(text)
    return path


def test_a_world_deep_in_a_physics_step_dies_within_2_s_of_a_sigkilled_launcher(
    tmp_path: Path,
) -> None:
    """Before: the world's lifeline SIGKILLed it 10 s after the launcher died."""
    out = tmp_path / "slow"
    p = start(_slow_physics(tmp_path), out, "--no-space-check")
    world = None
    try:
        settings, run = _run_of(p)
        world = _pid_of(p, " world ")
        with open_session(settings, _observer(out)) as s:
            _wait_progress(s, run, 0.0)  # tick 0 is out: the world is in its first step
        p.kill()
        p.wait(timeout=10)
        t0 = time.monotonic()
        wait_for(lambda: exited(world), 30, "the world outlived its launcher")
        took = time.monotonic() - t0
    finally:
        if world is not None and not exited(world):
            os.kill(world, signal.SIGKILL)
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)
    assert took <= 2.0, f"the world outlived its SIGKILLed launcher by {took:.1f} s"


def test_a_foreign_token_on_the_worlds_key_does_not_hold_the_end(tmp_path: Path) -> None:
    """``--insecure``: a foreign client declares a token on the world's key. Before: the
    recorder waited for it to go, the world for the recorder (30 s), the end took 34 s."""
    out = tmp_path / "token"
    p = start(fast_scenario(tmp_path), out, "--duration", "4", "--realtime", "2", "--insecure")
    settings, run = _run_of(p)
    world_log = out / "logs" / "world.log"
    with open_session(settings) as s:
        _wait_progress(s, run, 1.0)
        token = s.liveliness().declare_token(keys.alive(run, "world", "world"))
        wait_for(lambda: "world: done" in world_log.read_text(), 60, "the world never ended")
        t0 = time.monotonic()
        wait_for(lambda: p.poll() is not None, 60, "the run never ended")
        took = time.monotonic() - t0
        token.undeclare()
    stdout, stderr = _outputs(p, 10)
    assert p.returncode == 0, stderr
    assert took <= 8.0, f"the end took {took:.1f} s after the world's"
    closed_log(out / "run.mcap")


def test_a_live_port_in_use_is_refused_at_once(tmp_path: Path) -> None:
    """Before: the URL was printed, the recorder failed to bind, 17.7 s later exit 1."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        t0 = time.monotonic()
        r = subprocess.run(
            [*CLI, "run", "--live", f"127.0.0.1:{port}", "--duration", "1"]
            + ["--out", str(tmp_path / "busy")],
            capture_output=True,
            text=True,
            timeout=60,
            stdin=subprocess.DEVNULL,
        )
        took = time.monotonic() - t0
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "--live" in lines[0] and str(port) in lines[0] and "in use" in lines[0]
    assert took < 10.0 and not (tmp_path / "busy").exists()


def _half_close_client(port: int, deadline: float) -> None:
    """A WebSocket client of the live view that goes without a closing handshake: the upgrade,
    a message read, then its end of the TCP connection closed."""
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # the recorder's server is not up yet: poll with a deadline
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ).encode()
    )
    assert s.recv(4096).startswith(b"HTTP/1.1 101")
    s.shutdown(socket.SHUT_WR)
    s.settimeout(0.2)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        try:
            if not s.recv(65536):
                break
        except OSError:
            pass
    s.close()


def test_a_foxglove_client_gone_without_a_close_stays_in_the_recorders_log(tmp_path: Path):
    out, port = tmp_path / "live", free_port()
    p = start(
        fast_scenario(tmp_path), out, "--duration", "15", "--realtime", "2", "--live", str(port)
    )
    _half_close_client(port, time.monotonic() + 60)
    stdout, stderr = _outputs(p, 120)
    assert p.returncode == 0, stderr
    rec_log = (out / "logs" / "recorder.log").read_text()
    assert "without closing handshake" in rec_log
    assert "without closing handshake" not in stderr + stdout


def test_an_agent_whose_law_failed_ends_the_run_with_its_line(tmp_path, monkeypatch, capsys):
    """An agent exits 5 (its law failed; agents' side): exit 1, the reason is its log's line,
    no traceback, no hang. Here f1's process is a stand-in that says so and exits 5."""
    line = "2026-12-21 12:00:00,000 ERROR formation.agent: law failed: ValueError: bad slot"
    fake = f"import sys, time; time.sleep(0.5); print({line!r}, flush=True); sys.exit(5)"
    real_start = Child.start

    def start_child(self, env, fds=(), group=None):
        if self.name == "f1":
            self.argv = [sys.executable, "-c", fake]
        return real_start(self, env, fds, group)

    monkeypatch.setattr(Child, "start", start_child)
    ns = build_parser().parse_args(
        ["run", str(fast_scenario(tmp_path)), "--out", str(tmp_path / "law"), "--quiet"]
    )
    sc = load_with_overrides(ns.scenario, ns)
    t0 = time.monotonic()
    assert launch(sc, ns) == 1
    assert time.monotonic() - t0 < 60
    err = capsys.readouterr().err
    assert "formation: run failed: law failed: ValueError: bad slot" in err
    assert "Traceback" not in err
    # it failed before tick 0: its log has no tick to summarize, and the reason stays its own
    assert err.count("formation: run failed:") == 1


BLOCKED = """
# f1's last slot (d_q = 2 m, l_q = 4 m, on the right) is inside a fixed circle: it never gets
# there, and the leader, at the end of its 10 m path, waits for it
name = "blocked-slot"
seed = 1
duration = 45.0
control_period = 0.5
physics_rate = 100.0
leader = "leader"

[[robots]]
id = "leader"
role = "leader"
start = { x = 0.0, y = 0.0, yaw = 0.0 }

[[robots]]
id = "f1"
role = "follower"
start = { x = -4.0, y = 2.0, yaw = 0.0 }

[path]
v_max = 1.0
k_max = 0.5

[[path.schedule]]
length = 10.0
k = 0.0

[formation]
origin = [0.0, 0.0]

[formation.followers]
f1 = { d_q = 2.0, l_q = 4.0 }

[[obstacles]]
kind = "circle"
centre = [6.0, -2.0]
radius = 1.0
"""


def _run(sc: Path, out: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "run", str(sc), "--out", str(out), "--quiet", *flags],
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def test_expect_converge_fails_a_run_that_stalled_and_passes_one_that_converged(tmp_path):
    sc = tmp_path / "blocked.toml"
    sc.write_text(BLOCKED)
    r = _run(sc, tmp_path / "stall", "--expect", "converge")
    assert r.returncode == 1, r.stderr
    data = json.loads((tmp_path / "stall" / "summary.json").read_text())
    f1 = [s for s in data["stalled"] if s["robot"] == "f1"]
    assert f1 and f1[0]["seconds"] >= 20.0 and f1[0]["until"] == 45.0
    assert "--expect converge: the run stalled: f1 from t=" in r.stderr.splitlines()[-1]
    assert "stalled (>= 20 s)" in r.stdout and "f1 from t=" in r.stdout
    # without the flag, the same run is a complete run: exit 0, its stall in the summary
    plain = _run(sc, tmp_path / "plain")
    assert plain.returncode == 0, plain.stderr
    assert (
        json.loads((tmp_path / "plain" / "summary.json").read_text())["stalled"] == data["stalled"]
    )
    good = _run(
        Path("paper-triangle"), tmp_path / "good", "--duration", "60", "--expect", "converge"
    )
    assert good.returncode == 0, good.stderr
    assert json.loads((tmp_path / "good" / "summary.json").read_text())["stalled"] == []

"""Zenoh session configuration, and discovery between real processes on loopback.

The multi-process tests start this module as a child program (``python -m tests.test_session
child ...``): it opens a session with the project's settings, declares a liveliness token,
subscribes to the run's peer states and tokens, reports what it sees on stdout, publishes on
a ``put`` line from stdin, and exits cleanly on SIGINT.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from formation.protocol import keys
from formation.protocol.messages import PeerState, decode
from formation.protocol.session import (
    CLIENT_RUNTIME,
    ZenohSettings,
    add_zenoh_args,
    loopback_settings,
    settings_from_args,
    tcp,
    transport,
    use_client_runtime,
    zenoh_config,
)

ROOT = Path(__file__).resolve().parents[1]
RUN = "sessiontest"
DEADLINE = 15.0  # [s] wall-clock bound of every wait


# --------------------------------------------------------------------------- unit tests


def parse(argv: list[str]) -> ZenohSettings:
    return settings_from_args(add_zenoh_args(argparse.ArgumentParser()).parse_args(argv))


def test_flags_default_to_peer_mode_on_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)
    s = parse([])
    assert s == ZenohSettings()
    cfg = zenoh_config(s)
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(cfg.get_json("transport/unicast/lowlatency")) is False  # batched
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 2000
    low = zenoh_config(ZenohSettings(low_latency=True))
    assert json.loads(low.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(low.get_json("transport/unicast/qos/enabled")) is False


def test_flags_are_applied(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)
    s = parse(["-m", "client", "-e", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447"])
    assert s.mode == "client"
    assert s.connect == ("tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447")
    cfg = zenoh_config(s)
    assert json.loads(cfg.get_json("connect/endpoints")) == list(s.connect)
    assert json.loads(cfg.get_json("listen/endpoints")) == []


def test_config_file_from_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/10.1.2.3:7447"]}}')
    monkeypatch.setenv("ZENOH_CONFIG", str(path))
    s = parse([])
    assert s.config == str(path) and s.mode == "client"
    cfg = zenoh_config(s)
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/10.1.2.3:7447"]
    # An explicit flag wins over the file.
    s = parse(["--mode", "peer", "--listen", "tcp/127.0.0.1:0"])
    assert json.loads(zenoh_config(s).get_json("mode")) == "peer"


def test_a_scenarios_settings_are_the_base_and_flags_win(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZENOH_CONFIG", raising=False)
    args = add_zenoh_args(argparse.ArgumentParser())
    base = ZenohSettings(
        mode="client", connect=("tcp/10.0.0.9:7447",), low_latency=True, lease_ms=5000
    )
    s = settings_from_args(args.parse_args([]), base)
    assert s == base
    cfg = zenoh_config(s)
    assert json.loads(cfg.get_json("transport/unicast/lowlatency")) is True
    assert json.loads(cfg.get_json("transport/link/tx/lease")) == 5000
    assert transport(s) == "low-latency" and transport(ZenohSettings()) == "batched"
    s = settings_from_args(args.parse_args(["-m", "peer", "-e", "tcp/127.0.0.1:7500"]), base)
    assert (s.mode, s.connect) == ("peer", ("tcp/127.0.0.1:7500",))
    assert (s.low_latency, s.lease_ms) == (True, 5000)  # no flag for them: the base's


def test_a_config_file_decides_the_transport(tmp_path: Path) -> None:
    path = tmp_path / "z.json5"
    path.write_text('{mode: "client", connect: {endpoints: ["tcp/10.1.2.3:7447"]}}')
    assert transport(ZenohSettings(mode="client", config=str(path), low_latency=True)) == "batched"
    path.write_text(
        '{mode: "client", connect: {endpoints: ["tcp/10.1.2.3:7447"]},'
        " transport: {unicast: {lowlatency: true, qos: {enabled: false}}}}"
    )
    assert transport(ZenohSettings(mode="client", config=str(path))) == "low-latency"


def test_a_client_gets_the_one_thread_runtime_unless_zenoh_runtime_is_set() -> None:
    # an environment of its own: the variable must not reach the peers and routers that later
    # tests start from this process
    env: dict[str, str] = {}
    use_client_runtime(ZenohSettings(mode="router"), env)
    use_client_runtime(ZenohSettings(mode="peer"), env)
    assert "ZENOH_RUNTIME" not in env
    use_client_runtime(ZenohSettings(mode="client", connect=("tcp/127.0.0.1:7447",)), env)
    assert env["ZENOH_RUNTIME"] == CLIENT_RUNTIME
    env["ZENOH_RUNTIME"] = "(app: (worker_threads: 2))"
    use_client_runtime(ZenohSettings(mode="client", connect=("tcp/127.0.0.1:7447",)), env)
    assert env["ZENOH_RUNTIME"] == "(app: (worker_threads: 2))"


@pytest.mark.parametrize(
    ("flags", "reason"),
    [
        (["--mode", "client"], "client mode needs --connect"),
        (["--listen", "nowhere"], "listen endpoint 'nowhere' is not like"),
        (["--config", "/nonexistent/z.json5"], "No such file"),
    ],
)
def test_a_process_with_bad_zenoh_flags_fails_with_one_line(flags: list, reason: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "agent", "paper-triangle", "--robot", "f1"]
        + ["--run-id", "x", *flags],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("formation agent: error: zenoh ") and reason in lines[0]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mode": "bridge"},
        {"mode": "client"},  # no endpoint to connect to
        {"connect": "tcp/127.0.0.1:7447"},
        {"listen": ("nowhere",)},
        {"lease_ms": 10},
        {"keep_alive": 0},
    ],
)
def test_invalid_settings_are_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        ZenohSettings(**kwargs)


def test_loopback_settings() -> None:
    w = loopback_settings(7500, listen=True)
    assert w.listen == ("tcp/127.0.0.1:7500",) and w.connect == ()
    p = loopback_settings(7500, listen=False)
    assert p.connect == ("tcp/127.0.0.1:7500",) and p.listen == ("tcp/127.0.0.1:0",)
    c = loopback_settings(7500, listen=False, mode="client")
    assert c.mode == "client" and c.listen == ()
    with pytest.raises(ValueError):
        tcp(70000)


# --------------------------------------------------------------------------- processes


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Child:
    """A child process of this module; its stdout lines are collected by a thread."""

    def __init__(self, name: str, port: int, role: str) -> None:
        self.name = name
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.test_session", "child", name, str(port), role],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                self.lines.put(line.strip())
        except ValueError:  # the pipe was closed by stop()
            pass

    def expect(self, line: str, deadline: float = DEADLINE) -> float:
        """Wait until the child printed ``line``; return the wall time it took."""
        t0 = time.monotonic()
        if line in self.seen:
            return 0.0
        end = t0 + deadline
        while True:
            try:
                got = self.lines.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"{self.name} did not print {line!r}: {self.seen}") from None
            self.seen.append(got)
            if got == line:
                return time.monotonic() - t0

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self) -> int:
        """SIGINT, then wait (bounded) for a clean exit."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=DEADLINE)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise
        finally:
            self.close()

    def close(self) -> None:
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None and not pipe.closed:
                try:
                    pipe.close()
                except OSError:
                    pass


@pytest.fixture
def children():
    started: list[Child] = []

    def start(name: str, port: int, role: str) -> Child:
        c = Child(name, port, role)
        started.append(c)
        c.expect("ready")
        return c

    yield start
    for c in started:
        c.stop()


@pytest.mark.multiprocess
def test_three_peers_meet_through_a_common_peer_and_talk_directly(children) -> None:
    """A and B only connect to W; after W exits, A's message still reaches B (direct link)."""
    port = free_port()
    w = children("W", port, "listen")
    a = children("A", port, "connect")
    b = children("B", port, "connect")
    # Peers do not relay liveliness tokens: seeing one proves a direct link.
    a.expect("alive B")
    b.expect("alive A")
    w.expect("alive A")
    w.expect("alive B")
    assert w.stop() == 0
    a.expect("gone W")
    b.expect("gone W")
    a.send("put")
    b.expect("got A")
    b.send("put")
    a.expect("got B")


@pytest.mark.multiprocess
def test_clients_talk_through_a_router(children) -> None:
    port = free_port()
    children("R", port, "router")
    a = children("A", port, "client")
    b = children("B", port, "client")
    a.expect("alive B")
    b.expect("alive A")
    a.send("put")
    b.expect("got A")


@pytest.mark.multiprocess
def test_frozen_peer_token_goes_within_the_lease(children) -> None:
    port = free_port()
    children("W", port, "listen")
    a = children("A", port, "connect")
    b = children("B", port, "connect")
    a.expect("alive B")
    b.proc.send_signal(signal.SIGSTOP)
    waited = a.expect("gone B", deadline=10.0)
    b.proc.send_signal(signal.SIGCONT)
    # lease 2 s: the token goes between one keep-alive period and a little over the lease.
    assert 0.3 < waited < 4.0, waited


# --------------------------------------------------------------------------- child program


def child(name: str, port: int, role: str) -> int:
    """The child program: see the module docstring."""
    import zenoh

    # SIGINT ends it (KeyboardInterrupt), also when started by a shell's background job,
    # which hands its commands SIGINT ignored: Python then installs no handler of its own
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if role == "router":
        settings = loopback_settings(port, listen=True, mode="router")
    elif role == "client":
        settings = loopback_settings(port, listen=False, mode="client")
    else:
        settings = loopback_settings(port, listen=(role == "listen"))
    out_lock = threading.Lock()

    def say(line: str) -> None:
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def on_state(sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes())
        say(f"got {msg.src}")

    def on_alive(sample: zenoh.Sample) -> None:
        _, _, ident = keys.parse(str(sample.key_expr))
        if ident != name:
            say(("alive " if sample.kind == zenoh.SampleKind.PUT else "gone ") + ident)

    with zenoh.open(zenoh_config(settings)) as session:
        token = session.liveliness().declare_token(keys.alive(RUN, "test", name))
        states = session.declare_subscriber(keys.outputs_all(RUN), on_state)
        tokens = session.liveliness().declare_subscriber(
            keys.alive_all(RUN), on_alive, history=True
        )
        say("ready")
        k = 0
        try:
            for line in sys.stdin:
                if line.strip() == "put":
                    msg = PeerState(name, k, 0.1 * k, 0.0, 0.0, 0.0, 0.0, 0.0)
                    session.put(keys.output(RUN, name), msg.encode())
                    k += 1
        except KeyboardInterrupt:
            pass
        for entity in (tokens, states, token):
            entity.undeclare()
    return 0


if __name__ == "__main__" and len(sys.argv) == 5 and sys.argv[1] == "child":
    raise SystemExit(child(sys.argv[2], int(sys.argv[3]), sys.argv[4]))

"""The router from the wheel (formation.router): config, routing between clients, clean stop.

The helpers at the top are shared by the other deployment tests (security, namespaces).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from formation import router

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT = 20.0  # [s] a router process is up well within this on a loaded 2-core machine
STOP_TIMEOUT = 10.0  # [s]


def free_port() -> int:
    """A TCP port on loopback that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(
    predicate: Callable[[], object], timeout: float, what: str, poll: float = 0.02
) -> object:
    """Poll ``predicate`` every ``poll`` s until it is true and return what it gave; fail the
    test naming ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)
    return value


def client_config(endpoint: str, **settings: object) -> zenoh.Config:
    """A client config for ``endpoint``, multicast scouting off, plus JSON ``settings``
    given as ``path__with__slashes=value``."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    for path, value in settings.items():
        config.insert_json5(path.replace("__", "/"), json.dumps(value))
    return config


def open_when_up(config: zenoh.Config, timeout: float = START_TIMEOUT) -> zenoh.Session:
    """Open a client session, retrying while the router is still starting."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def delivered(publisher: zenoh.Session, subscriber: zenoh.Session, key: str) -> bool:
    """True once a put on ``key`` from ``publisher`` reaches ``subscriber`` (retries puts
    until the subscription has propagated through the router)."""
    seen = threading.Event()
    sub = subscriber.declare_subscriber(key, lambda _sample: seen.set())
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            publisher.put(key, b"ping")
            if seen.wait(0.05):
                return True
        return False
    finally:
        sub.undeclare()


@contextmanager
def router_thread(config: zenoh.Config) -> Iterator[zenoh.Session]:
    """Run :func:`formation.router.serve` in a thread; yield its session once it is open."""
    stop = threading.Event()
    ready: list[zenoh.Session] = []
    is_ready = threading.Event()
    codes: list[int] = []

    def on_ready(session: zenoh.Session) -> None:
        ready.append(session)
        is_ready.set()

    def run() -> None:
        codes.append(router.serve(config, stop, on_ready))
        is_ready.set()

    thread = threading.Thread(target=run, name="router", daemon=True)
    thread.start()
    try:
        assert is_ready.wait(START_TIMEOUT), "router did not start"
        assert ready, f"router failed to open (exit code {codes})"
        yield ready[0]
    finally:
        stop.set()
        thread.join(STOP_TIMEOUT)
        assert not thread.is_alive(), "router thread did not stop"
    assert codes == [0]


class RouterProcess:
    """``formation router ARGS`` as a child process (python -m formation.router); its stderr lines
    are collected as they come."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, fragment: str, timeout: float = START_TIMEOUT) -> str:
        """The first stderr line holding ``fragment``, waiting for it up to ``timeout``."""
        found: list[str] = []

        def seen() -> bool:
            found[:] = [line for line in self.lines if fragment in line]
            return bool(found) or self.proc.poll() is not None

        wait_for(seen, timeout, f"router log line {fragment!r}")
        assert found, f"router exited {self.proc.returncode} without {fragment!r}: {self.lines}"
        return found[0]

    def stop(self, sig: int = signal.SIGINT) -> int:
        self.proc.send_signal(sig)
        code = self.proc.wait(STOP_TIMEOUT)
        self._reader.join(STOP_TIMEOUT)
        return code


@contextmanager
def router_process(*args: str, env: dict[str, str] | None = None) -> Iterator[RouterProcess]:
    """Start ``formation router ARGS``; wait until it listens; kill it at exit if still up."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation.router", *args],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    handle = RouterProcess(proc)
    try:
        handle.wait_line("listening on")
        yield handle
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(STOP_TIMEOUT)
        handle._reader.join(STOP_TIMEOUT)
        assert proc.stderr is not None
        proc.stderr.close()


# --- config ---------------------------------------------------------------------------------


def test_config_is_router_mode_without_multicast_on_the_default_endpoint() -> None:
    config = router.router_config()
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == [router.DEFAULT_LISTEN]


def test_listen_flag_overrides_the_config_file(tmp_path: Path) -> None:
    path = tmp_path / "r.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:1"] } }')
    from_file = router.router_config(config_file=str(path))
    assert json.loads(from_file.get_json("listen/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(from_file.get_json("mode")) == "router"
    overridden = router.router_config(["tcp/127.0.0.1:2"], str(path))
    assert json.loads(overridden.get_json("listen/endpoints")) == ["tcp/127.0.0.1:2"]


def test_invalid_config_file_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.json5"
    path.write_text("{ mode: ")
    assert router.main(["--config", str(path)]) == 2


# --- routing ---------------------------------------------------------------------------------


def test_in_process_router_routes_between_two_clients() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with router_thread(router.router_config([endpoint])):
        with open_when_up(client_config(endpoint)) as a, open_when_up(client_config(endpoint)) as b:
            assert delivered(a, b, "formation/test/router/in-process")
            # Clients talk only through the router: each sees the router, no peer.
            assert len(a.info.routers_zid()) == 1
            assert a.info.peers_zid() == []


@pytest.mark.multiprocess
@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_router_process_routes_and_stops_cleanly(stop_signal: signal.Signals) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with router_process("--listen", endpoint) as proc:
        assert endpoint in proc.wait_line("listening on")
        with open_when_up(client_config(endpoint)) as a, open_when_up(client_config(endpoint)) as b:
            assert delivered(a, b, "formation/test/router/process")
            routers = a.info.routers_zid()
            assert routers == b.info.routers_zid() and len(routers) == 1
            for zid in (a.info.zid(), b.info.zid()):
                proc.wait_line(f"client {zid} connected")
        assert str(routers[0]) in proc.wait_line("listening on")
        assert proc.stop(stop_signal) == 0, proc.lines
    assert "stopping" in proc.lines[-1]


@pytest.mark.multiprocess
def test_router_process_takes_its_config_from_the_environment(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "router.json5"
    path.write_text(json.dumps({"listen": {"endpoints": [endpoint]}}))
    with router_process(env={router.CONFIG_ENV: str(path)}) as proc:
        with open_when_up(client_config(endpoint)) as a, open_when_up(client_config(endpoint)) as b:
            assert delivered(a, b, "formation/test/router/env")
        assert proc.stop() == 0

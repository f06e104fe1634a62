"""Multi-host without machines: every process in its own network namespace, through the router.

The fixture makes a router namespace holding a bridge (10.231.0.1/24) and one namespace per
host, each joined to the bridge by a veth pair, with its own address 10.231.0.<n>/24 and no
other route. These namespaces and addresses exist only inside this test; nothing else is
addressed. The router (formation.router with the deployment's secured config) runs in the router
namespace; every other process runs in its own host namespace and reaches the others only
through the router. The test skips where namespaces cannot be made (not root, no ``ip``,
EPERM in a container without CAP_SYS_ADMIN).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from formation.protocol import keys

from formation import deploy
from tests.test_router import REPO, START_TIMEOUT, STOP_TIMEOUT, wait_for

SUBNET = "10.231.0"  # private /24 that exists only inside the test's namespaces
ROUTER_ADDR = f"{SUBNET}.1"
PORT = 7447
RUN = "netns"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def _namespaces_unavailable() -> str | None:
    """Why namespaces cannot be made here, or None if they can."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"fzprobe{os.getpid()}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"ip netns add failed: {made.stderr.strip() or made.returncode}"
    _ip("netns", "del", probe, check=False)
    return None


_WHY_NOT = _namespaces_unavailable()
pytestmark = [
    pytest.mark.multiprocess,
    pytest.mark.skipif(_WHY_NOT is not None, reason=f"no network namespaces: {_WHY_NOT}"),
]


@dataclass
class Hosts:
    """The test's namespaces: ``router`` and one per host name, with their addresses."""

    tag: str
    router: str
    hosts: dict[str, str] = field(default_factory=dict)  # host name -> namespace
    addrs: dict[str, str] = field(default_factory=dict)  # host name -> address

    def exec(self, host: str) -> list[str]:
        """The command prefix that runs a program in ``host``'s namespace."""
        ns = self.router if host == "router" else self.hosts[host]
        return ["ip", "netns", "exec", ns]


@pytest.fixture
def hosts(request: pytest.FixtureRequest) -> Iterator[Hosts]:
    """Namespaces for the router and for the hosts named by the test's ``names`` param."""
    names: list[str] = request.param
    tag = uuid.uuid4().hex[:6]
    made = Hosts(tag=tag, router=f"fz{tag}r")
    try:
        _ip("netns", "add", made.router)
        r = made.exec("router")
        subprocess.run([*r, "ip", "link", "set", "lo", "up"], check=True, timeout=10)
        subprocess.run([*r, "ip", "link", "add", "br0", "type", "bridge"], check=True, timeout=10)
        subprocess.run(
            [*r, "ip", "addr", "add", f"{ROUTER_ADDR}/24", "dev", "br0"], check=True, timeout=10
        )
        subprocess.run([*r, "ip", "link", "set", "br0", "up"], check=True, timeout=10)
        for i, name in enumerate(names):
            ns = f"fz{tag}h{i}"
            addr = f"{SUBNET}.{10 + i}"
            _ip("netns", "add", ns)
            made.hosts[name], made.addrs[name] = ns, addr
            host_end, bridge_end = f"fz{tag}h{i}", f"fz{tag}b{i}"
            # Both ends are made in the router namespace, then one is moved to the host.
            subprocess.run(
                [*r, "ip", "link", "add", host_end, "type", "veth", "peer", "name", bridge_end],
                check=True,
                timeout=10,
            )
            subprocess.run([*r, "ip", "link", "set", host_end, "netns", ns], check=True, timeout=10)
            subprocess.run(
                [*r, "ip", "link", "set", bridge_end, "master", "br0"], check=True, timeout=10
            )
            subprocess.run([*r, "ip", "link", "set", bridge_end, "up"], check=True, timeout=10)
            h = made.exec(name)
            subprocess.run([*h, "ip", "link", "set", "lo", "up"], check=True, timeout=10)
            subprocess.run(
                [*h, "ip", "addr", "add", f"{addr}/24", "dev", host_end], check=True, timeout=10
            )
            subprocess.run([*h, "ip", "link", "set", host_end, "up"], check=True, timeout=10)
        yield made
    finally:
        for ns in [*made.hosts.values(), made.router]:
            _ip("netns", "del", ns, check=False)


def _spawn(hosts: Hosts, host: str, *args: str, log: Path) -> subprocess.Popen:
    """Run ``python ARGS`` in ``host``'s namespace, its output into ``log``."""
    with log.open("w") as out:
        return subprocess.Popen(
            [*hosts.exec(host), sys.executable, *args],
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )


def _start_router(hosts: Hosts, dep: deploy.Deployment, tmp_path: Path) -> subprocess.Popen:
    """The secured router in the router namespace, once it listens."""
    log = tmp_path / "router.log"
    proc = _spawn(hosts, "router", "-m", "formation.router", "--config", str(dep.router), log=log)

    def listening() -> bool:
        return "listening on" in log.read_text() or proc.poll() is not None

    wait_for(listening, START_TIMEOUT, "the router to listen")
    assert proc.poll() is None, log.read_text()
    return proc


def _stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_TIMEOUT)


def _deployment(tmp_path: Path, robots: tuple[str, ...], leader: str) -> deploy.Deployment:
    endpoint = f"tcp/{ROUTER_ADDR}:{PORT}"
    return deploy.generate(
        RUN, robots, leader, tmp_path / "deploy", connect=[endpoint], listen=[endpoint]
    )


# A subscriber that exits 0 on its first sample and 1 at its deadline; a publisher that puts
# until it is stopped. Both take a client config and a key.
_SUBSCRIBE = """
import sys, threading, zenoh
config, key, timeout = sys.argv[1], sys.argv[2], float(sys.argv[3])
got = threading.Event()
with zenoh.open(zenoh.Config.from_file(config)) as s:
    with s.declare_subscriber(key, lambda sample: got.set()):
        print("subscribed", flush=True)
        sys.exit(0 if got.wait(timeout) else 1)
"""
_PUBLISH = """
import sys, time, zenoh
config, key = sys.argv[1], sys.argv[2]
with zenoh.open(zenoh.Config.from_file(config)) as s:
    while True:
        s.put(key, b"hello")
        time.sleep(0.05)
"""


@pytest.mark.parametrize("hosts", [["f1", "f2"]], indirect=True)
def test_a_message_crosses_hosts_only_through_the_router(hosts: Hosts, tmp_path: Path) -> None:
    dep = _deployment(tmp_path, ("f1", "f2"), "f1")
    procs = [_start_router(hosts, dep, tmp_path)]
    try:
        key = keys.output(RUN, "f1")
        sub = _spawn(
            hosts,
            "f2",
            "-c",
            _SUBSCRIBE,
            str(dep.clients["f2"]),
            key,
            str(START_TIMEOUT),
            log=tmp_path / "sub.log",
        )
        procs.append(sub)
        procs.append(
            _spawn(
                hosts, "f1", "-c", _PUBLISH, str(dep.clients["f1"]), key, log=tmp_path / "pub.log"
            )
        )
        code = sub.wait(START_TIMEOUT + STOP_TIMEOUT)
        assert code == 0, (tmp_path / "sub.log").read_text() + (tmp_path / "router.log").read_text()
        # Clients reach each other only through the router: it saw both arrive.
        router_log = (tmp_path / "router.log").read_text()
        assert router_log.count(" connected") >= 2, router_log
    finally:
        _stop(procs)


PAPER_HOSTS = ["world", "recorder", "leader", "f1", "f2"]
RUN_TIMEOUT = 240.0  # [s] wall: 200 simulated seconds in lockstep, through the router


def _logs(tmp_path: Path) -> str:
    return "\n".join(
        f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(tmp_path.glob("*.log"))
    )


@pytest.mark.slow
@pytest.mark.parametrize("hosts", [PAPER_HOSTS], indirect=True)
def test_paper_formation_converges_through_the_router(hosts: Hosts, tmp_path: Path) -> None:
    """The whole runtime, one namespace per process, secured router: the formation converges."""
    from formation.world.mcaplog import read_log

    from formation.metrics import summarize

    robots, leader = deploy.scenario_robots("paper-triangle")
    assert sorted(robots) == sorted(["leader", "f1", "f2"])
    dep = _deployment(tmp_path, tuple(robots), leader)
    mcap = tmp_path / "run.mcap"
    common = ["--run-id", RUN, "--mode", "client", "--connect", f"tcp/{ROUTER_ADDR}:{PORT}"]
    cli = ["-m", "formation.cli"]
    procs = [_start_router(hosts, dep, tmp_path)]
    try:
        children = {
            "recorder": [*cli, "recorder", "paper-triangle", "--out", str(mcap)],
            "world": [*cli, "world", "paper-triangle", "--start-timeout", "30"],
            **{r: [*cli, "agent", "paper-triangle", "--robot", r] for r in robots},
        }
        for host, args in children.items():
            config = ["--config", str(dep.clients[host])]
            procs.append(_spawn(hosts, host, *args, *common, *config, log=tmp_path / f"{host}.log"))
        world = procs[1 + list(children).index("world")]

        def over() -> bool:
            # The world finished, or some process already failed (no need to wait longer).
            return world.poll() is not None or any(p.poll() not in (None, 0) for p in procs)

        wait_for(over, RUN_TIMEOUT, f"the run to finish: {_logs(tmp_path)}")
        assert world.wait(STOP_TIMEOUT) == 0, _logs(tmp_path)
        for proc in procs[1:]:
            assert proc.wait(STOP_TIMEOUT * 3) == 0, _logs(tmp_path)
        summary = summarize(read_log(str(mcap)))
        assert summary.followers and sorted(summary.followers) == ["f1", "f2"]
        assert summary.time_to_converge is not None, summary
        assert summary.final_e_F is not None and summary.final_e_F <= summary.band
    finally:
        _stop(procs)

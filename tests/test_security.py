"""Authentication, access control and mutual TLS of a generated deployment (formation.deploy).

Every test runs a real router (formation.router.serve, in a thread) with the router config that
formation.deploy writes, and real client sessions on loopback with the client configs it writes.
An ACL denial is silent to the publisher, so a denied put is shown by a subscriber that is
allowed to receive it and never does, while it does receive an allowed put sent after it on
the same session (zenoh keeps a session's messages of one priority in order).
"""

from __future__ import annotations

import json
import shutil
import stat
import subprocess
import threading
from collections.abc import Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from formation.protocol import keys

from formation import deploy, router
from tests.test_router import (
    REPO,
    START_TIMEOUT,
    free_port,
    open_when_up,
    router_thread,
    wait_for,
)

RUN = "sec"
ROBOTS = ("leader", "f1", "f2")
ROUNDS = 20  # forged/allowed pairs per check


@dataclass
class Deployed:
    dep: deploy.Deployment
    endpoint: str

    def config(self, user: str) -> zenoh.Config:
        return zenoh.Config.from_file(str(self.dep.clients[user]))

    def password(self, user: str) -> str:
        for line in self.dep.credentials.read_text().splitlines():
            name, _, password = line.partition(":")
            if name == user:
                return password
        raise KeyError(user)


@pytest.fixture
def deployed(tmp_path: Path) -> Iterator[Deployed]:
    """A generated deployment and its router, running."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    dep = deploy.generate(
        RUN, ROBOTS, "leader", tmp_path / "deploy", connect=[endpoint], listen=[endpoint]
    )
    with router_thread(router.router_config(config_file=str(dep.router))):
        yield Deployed(dep, endpoint)


class Inbox:
    """Payloads received by a subscriber, by key."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.by_key: dict[str, list[bytes]] = {}

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.by_key.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    def get(self, key: str) -> list[bytes]:
        with self.lock:
            return list(self.by_key.get(key, []))


def settle_route(pub: zenoh.Session, key: str, inbox: Inbox) -> None:
    """Put on ``key`` until ``inbox`` hears it: the subscription has reached the router."""
    wait_for(lambda: pub.put(key, b"route") or inbox.get(key), START_TIMEOUT, f"route to {key}")


# --- generated files -------------------------------------------------------------------------


def test_files_with_secrets_are_private_and_passwords_random(tmp_path: Path) -> None:
    a = deploy.generate(RUN, ROBOTS, "leader", tmp_path / "a")
    b = deploy.generate(RUN, ROBOTS, "leader", tmp_path / "b")
    for path in [a.credentials, a.router, *a.clients.values()]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    lines = a.credentials.read_text().splitlines()
    users = [line.split(":", 1)[0] for line in lines]
    assert sorted(users) == sorted(["world", "recorder", *ROBOTS])
    passwords = [line.split(":", 1)[1] for line in lines]
    assert len(set(passwords)) == len(passwords) and min(map(len, passwords)) >= 32
    assert set(passwords).isdisjoint(
        line.split(":", 1)[1] for line in b.credentials.read_text().splitlines()
    )
    # A client config holds its own password and nobody else's.
    f1 = json.loads(a.clients["f1"].read_text())
    assert f1["transport"]["auth"]["usrpwd"]["user"] == "f1"
    assert f1["mode"] == "client" and f1["scouting"]["multicast"]["enabled"] is False
    text = a.clients["f1"].read_text()
    assert sum(p in text for p in passwords) == 1


def test_router_config_is_default_deny_with_one_subject_per_user(tmp_path: Path) -> None:
    dep = deploy.generate(RUN, ROBOTS, "leader", tmp_path, mount="/config")
    config = json.loads(dep.router.read_text())
    acl = config["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(rule["permission"] == "allow" for rule in acl["rules"])
    assert {s["id"] for s in acl["subjects"]} == {"world", "recorder", *ROBOTS}
    assert config["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/config/credentials.txt"
    recorder_puts = [
        key
        for r in acl["rules"]
        if r["id"].startswith("recorder:") and "put" in r["messages"] and r["flows"] == ["ingress"]
        for key in r["key_exprs"]
    ]
    # its start handshake and the launcher's progress summary: nothing a robot acts on
    assert recorder_puts == [keys.hello(RUN, "recorder"), keys.progress(RUN)]
    # zenoh accepts the file as a router config.
    router.router_config(config_file=str(dep.router))


def test_robot_ids_that_collide_with_process_users_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="collides"):
        deploy.generate(RUN, ("world", "f1"), "f1", tmp_path)
    with pytest.raises(keys.KeyExprError):
        deploy.generate(RUN, ("f/1",), "f/1", tmp_path)


# --- authentication --------------------------------------------------------------------------


def test_wrong_credentials_cannot_open_a_session(deployed: Deployed) -> None:
    # Positive control: the right credentials open.
    with open_when_up(deployed.config("f1")) as ok:
        assert len(ok.info.routers_zid()) == 1
    wrong_password = deployed.config("f1")
    wrong_password.insert_json5("transport/auth/usrpwd/password", json.dumps("not-the-password"))
    unknown_user = deployed.config("f1")
    unknown_user.insert_json5("transport/auth/usrpwd/user", json.dumps("mallory"))
    other_password = deployed.config("f1")  # f2's password does not open f1's account
    other_password.insert_json5(
        "transport/auth/usrpwd/password", json.dumps(deployed.password("f2"))
    )
    no_credentials = zenoh.Config()
    no_credentials.insert_json5("mode", json.dumps("client"))
    no_credentials.insert_json5("connect/endpoints", json.dumps([deployed.endpoint]))
    no_credentials.insert_json5("scouting/multicast/enabled", "false")
    # The router closes the handshake; a client (which exits on failure) fails to open.
    for config in (wrong_password, unknown_user, other_password, no_credentials):
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(config)


# --- access control --------------------------------------------------------------------------


def test_a_robot_cannot_command_another_robot(deployed: Deployed) -> None:
    with ExitStack() as stack:
        world = stack.enter_context(open_when_up(deployed.config("world")))
        f1 = stack.enter_context(open_when_up(deployed.config("f1")))
        f2 = stack.enter_context(open_when_up(deployed.config("f2")))
        inbox = Inbox()
        stack.enter_context(world.declare_subscriber(keys.outputs_all(RUN), inbox))
        settle_route(f2, keys.output(RUN, "f2"), inbox)
        settle_route(f1, keys.output(RUN, "f1"), inbox)
        for i in range(ROUNDS):
            f1.put(keys.output(RUN, "f2"), f"forged {i}".encode())  # denied
            f1.put(keys.output(RUN, "f1"), f"own {i}".encode())  # allowed, after it
            f2.put(keys.output(RUN, "f2"), f"f2 {i}".encode())  # positive control
        last_f1, last_f2 = f"own {ROUNDS - 1}".encode(), f"f2 {ROUNDS - 1}".encode()
        wait_for(lambda: last_f1 in inbox.get(keys.output(RUN, "f1")), START_TIMEOUT, "f1's own")
        wait_for(lambda: last_f2 in inbox.get(keys.output(RUN, "f2")), START_TIMEOUT, "f2's own")
        assert not any(p.startswith(b"forged") for p in inbox.get(keys.output(RUN, "f2")))
        assert len([p for p in inbox.get(keys.output(RUN, "f2")) if p.startswith(b"f2 ")]) == ROUNDS


def test_only_the_world_ticks_and_only_the_leader_speaks_for_the_leader(deployed: Deployed) -> None:
    with ExitStack() as stack:
        world = stack.enter_context(open_when_up(deployed.config("world")))
        leader = stack.enter_context(open_when_up(deployed.config("leader")))
        f1 = stack.enter_context(open_when_up(deployed.config("f1")))
        f2 = stack.enter_context(open_when_up(deployed.config("f2")))
        inbox = Inbox()
        stack.enter_context(f2.declare_subscriber(keys.clock(RUN), inbox))
        stack.enter_context(f2.declare_subscriber(keys.outputs_all(RUN), inbox))
        settle_route(world, keys.clock(RUN), inbox)
        settle_route(leader, keys.output(RUN, "leader"), inbox)
        settle_route(f1, keys.output(RUN, "f1"), inbox)
        for i in range(ROUNDS):
            f1.put(keys.clock(RUN), b"forged tick")
            f1.put(keys.output(RUN, "leader"), b"forged leader")  # the leader state's only key
            f1.put(keys.output(RUN, "f1"), f"f1 {i}".encode())
        last = f"f1 {ROUNDS - 1}".encode()
        wait_for(lambda: last in inbox.get(keys.output(RUN, "f1")), START_TIMEOUT, "f1's output")
        for key in (keys.clock(RUN), keys.output(RUN, "leader")):
            assert not any(p.startswith(b"forged") for p in inbox.get(key)), key
        # The leader's own output does go through.
        settle_route(leader, keys.output(RUN, "leader"), inbox)


def test_the_recorder_hears_everything_and_can_put_nothing(deployed: Deployed) -> None:
    with ExitStack() as stack:
        world = stack.enter_context(open_when_up(deployed.config("world")))
        recorder = stack.enter_context(open_when_up(deployed.config("recorder")))
        f1 = stack.enter_context(open_when_up(deployed.config("f1")))
        at_recorder, at_world, at_f1 = Inbox(), Inbox(), Inbox()
        stack.enter_context(recorder.declare_subscriber(keys.everything(RUN), at_recorder))
        stack.enter_context(world.declare_subscriber(keys.outputs_all(RUN), at_world))
        stack.enter_context(f1.declare_subscriber(keys.clock(RUN), at_f1))
        settle_route(world, keys.clock(RUN), at_f1)
        settle_route(f1, keys.output(RUN, "f1"), at_world)
        wait_for(lambda: at_recorder.get(keys.output(RUN, "f1")), START_TIMEOUT, "recorder hears")
        assert at_recorder.get(keys.clock(RUN))
        for i in range(ROUNDS):
            recorder.put(keys.output(RUN, "f1"), b"forged cmd")
            recorder.put(keys.clock(RUN), b"forged tick")
            # Markers from other sessions, sent after each forged pair.
            world.put(keys.clock(RUN), f"tick {i}".encode())
            f1.put(keys.output(RUN, "f1"), f"cmd {i}".encode())
        wait_for(
            lambda: f"tick {ROUNDS - 1}".encode() in at_f1.get(keys.clock(RUN)),
            START_TIMEOUT,
            "ticks",
        )
        wait_for(
            lambda: f"cmd {ROUNDS - 1}".encode() in at_world.get(keys.output(RUN, "f1")),
            START_TIMEOUT,
            "commands",
        )
        assert not any(p.startswith(b"forged") for p in at_f1.get(keys.clock(RUN)))
        assert not any(p.startswith(b"forged") for p in at_world.get(keys.output(RUN, "f1")))


def test_declared_publishers_reach_wildcard_subscribers(deployed: Deployed) -> None:
    """The runtime's pattern: declared (express) publishers on exact keys, subscribers on
    wildcards (the world on every output, the recorder on everything). A publisher sends
    only once it has learnt of a matching subscription, so the router must pass the
    subscription's declaration on to the publisher."""
    with ExitStack() as stack:
        world = stack.enter_context(open_when_up(deployed.config("world")))
        recorder = stack.enter_context(open_when_up(deployed.config("recorder")))
        f1 = stack.enter_context(open_when_up(deployed.config("f1")))
        # Publishers first, as when robots start before the world: subscriptions then
        # reach the publishers as new declarations.
        out = stack.enter_context(f1.declare_publisher(keys.output(RUN, "f1"), express=True))
        truth = stack.enter_context(world.declare_publisher(keys.world_truth(RUN)))
        fault = stack.enter_context(world.declare_publisher(keys.fault_event(RUN)))
        at_world, at_recorder = Inbox(), Inbox()
        stack.enter_context(world.declare_subscriber(keys.outputs_all(RUN), at_world))
        stack.enter_context(recorder.declare_subscriber(keys.everything(RUN), at_recorder))

        def all_heard() -> bool:
            out.put(b"out")
            truth.put(b"truth")
            fault.put(b"fault")
            return bool(
                at_world.get(keys.output(RUN, "f1"))
                and at_recorder.get(keys.output(RUN, "f1"))
                and at_recorder.get(keys.world_truth(RUN))
                and at_recorder.get(keys.fault_event(RUN))
            )

        wait_for(all_heard, START_TIMEOUT, "declared publishers to reach wildcard subscribers")


def test_a_robot_cannot_subscribe_to_the_ground_truth(deployed: Deployed) -> None:
    with ExitStack() as stack:
        world = stack.enter_context(open_when_up(deployed.config("world")))
        f1 = stack.enter_context(open_when_up(deployed.config("f1")))
        f2 = stack.enter_context(open_when_up(deployed.config("f2")))
        inbox = Inbox()
        stack.enter_context(f1.declare_subscriber(keys.world_truth(RUN), inbox))  # denied
        stack.enter_context(f1.declare_subscriber(keys.output(RUN, "f2"), inbox))  # allowed
        settle_route(f2, keys.output(RUN, "f2"), inbox)
        for i in range(ROUNDS):
            world.put(keys.world_truth(RUN), b"secret")
            f2.put(keys.output(RUN, "f2"), f"out {i}".encode())
        last = f"out {ROUNDS - 1}".encode()
        wait_for(lambda: last in inbox.get(keys.output(RUN, "f2")), START_TIMEOUT, "f2's output")
        assert inbox.get(keys.world_truth(RUN)) == []


def test_health_probe_sees_a_live_token_through_the_router(deployed: Deployed) -> None:
    with open_when_up(deployed.config("f1")) as f1:
        token = f1.liveliness().declare_token(keys.alive(RUN, deploy.AGENT_ROLE, "f1"))
        args = ["--run-id", RUN, "--role", deploy.AGENT_ROLE, "--timeout", "2"]
        config = ["--config", str(deployed.dep.clients["f1"])]
        assert deploy.health_main([*args, "--id", "f1", *config]) == 0
        assert deploy.health_main([*args, "--id", "f2", *config]) == 1
        token.undeclare()


def test_health_probe_fails_without_a_router(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    dep = deploy.generate(RUN, ROBOTS, "leader", tmp_path, connect=[endpoint])
    args = ["--run-id", RUN, "--role", "agent", "--id", "f1", "--config", str(dep.clients["f1"])]
    assert deploy.health_main(args) == 1


# --- mutual TLS ------------------------------------------------------------------------------

needs_openssl = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="openssl is not installed: no test certificates"
)


def make_certs(out: Path, *names: str) -> None:
    subprocess.run(
        ["bash", str(REPO / "docker" / "make-certs.sh"), str(out), *names],
        check=True,
        capture_output=True,
        timeout=60,
    )


@needs_openssl
def test_mutual_tls_admits_certified_clients_and_refuses_others(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    make_certs(certs, "world", "f1", "f2")
    port = free_port()
    tls = deploy.TlsFiles(ca=str(certs / "ca.pem"), directory=str(certs))
    dep = deploy.generate(
        RUN,
        ROBOTS,
        "leader",
        tmp_path / "deploy",
        connect=[f"tls/localhost:{port}"],
        listen=[f"tls/127.0.0.1:{port}"],
        tls=tls,
    )
    rogue = tmp_path / "rogue"
    make_certs(rogue, "f1")  # the same names, signed by another CA
    with router_thread(router.router_config(config_file=str(dep.router))):
        with ExitStack() as stack:
            world = stack.enter_context(
                open_when_up(zenoh.Config.from_file(str(dep.clients["world"])))
            )
            f1 = stack.enter_context(open_when_up(zenoh.Config.from_file(str(dep.clients["f1"]))))
            inbox = Inbox()
            stack.enter_context(world.declare_subscriber(keys.outputs_all(RUN), inbox))
            settle_route(f1, keys.output(RUN, "f1"), inbox)
            # ACL still applies over TLS.
            for i in range(ROUNDS):
                f1.put(keys.output(RUN, "f2"), b"forged")
                f1.put(keys.output(RUN, "f1"), f"own {i}".encode())
            last = f"own {ROUNDS - 1}".encode()
            wait_for(
                lambda: last in inbox.get(keys.output(RUN, "f1")), START_TIMEOUT, "f1 over TLS"
            )
            assert inbox.get(keys.output(RUN, "f2")) == []

        no_cert = zenoh.Config.from_file(str(dep.clients["f1"]))
        no_cert.insert_json5("transport/link/tls/enable_mtls", "false")
        no_cert.insert_json5("transport/link/tls/connect_certificate", "null")
        no_cert.insert_json5("transport/link/tls/connect_private_key", "null")
        other_ca = zenoh.Config.from_file(str(dep.clients["f1"]))
        other_ca.insert_json5(
            "transport/link/tls/connect_certificate", json.dumps(str(rogue / "f1.pem"))
        )
        other_ca.insert_json5(
            "transport/link/tls/connect_private_key", json.dumps(str(rogue / "f1.key"))
        )
        plain_tcp = zenoh.Config.from_file(str(dep.clients["f1"]))
        plain_tcp.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        for config in (no_cert, other_ca, plain_tcp):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(config)


def test_deploy_command_generates_the_scenarios_users(tmp_path: Path) -> None:
    out = tmp_path / "d"
    assert deploy.main(["paper-triangle", "--out", str(out), "--run-id", "lab1"]) == 0
    manifest = json.loads((out / deploy.MANIFEST_FILE).read_text())
    robots, leader = deploy.scenario_robots("paper-triangle")
    assert manifest["robots"] == robots and manifest["leader"] == leader
    assert set(manifest["clients"]) == {"world", "recorder", *robots}
    client = json.loads((out / manifest["clients"]["f1"]).read_text())
    assert client["connect"]["endpoints"] == [deploy.DEFAULT_CONNECT]
    router_cfg = json.loads((out / deploy.ROUTER_FILE).read_text())
    assert keys.output("lab1", "f1") in json.dumps(router_cfg["access_control"])
    assert deploy.main(["paper-triangle", "--out", str(out), "--run-id", "bad/id"]) == 2
    assert deploy.main(["no-such-scenario", "--out", str(out)]) == 2

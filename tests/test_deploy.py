"""Mutual TLS of a generated deployment binds each certificate to its user (issue 17, item 6).

A real router process (``formation router``) with the config ``formation deploy --tls-dir``
writes, certificates made by docker/make-certs.sh (common name = the user), and real client
sessions in this process. Each process's own pair (its certificate and its password) is granted
its rules; one user's certificate with another user's password is granted nothing: what it puts
reaches no one and it hears nothing. An ACL denial is silent, so a denied put is shown by a
subscriber that hears everything of the run and never gets it, while it gets an allowed put
sent after it (tests/test_security.py).
"""

from __future__ import annotations

import json
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from formation import deploy
from protocol import keys
from tests.test_router import START_TIMEOUT, free_port, open_when_up, router_process, wait_for
from tests.test_security import ROBOTS, RUN, Inbox, make_certs, needs_openssl, settle_route

USERS = (deploy.WORLD_USER, deploy.RECORDER_USER, *ROBOTS)
ROUNDS = 20


def crossed(dep: deploy.Deployment, cert_of: str, password_of: str) -> zenoh.Config:
    """``cert_of``'s client config (its certificate) with ``password_of``'s user and password."""
    mine = json.loads(dep.clients[cert_of].read_text())
    theirs = json.loads(dep.clients[password_of].read_text())
    mine["transport"]["auth"] = theirs["transport"]["auth"]
    return zenoh.Config.from_json5(json.dumps(mine))


@needs_openssl
@pytest.mark.multiprocess
def test_a_certificate_is_bound_to_its_user(tmp_path: Path) -> None:
    certs = tmp_path / "certs"
    make_certs(certs, *USERS)
    port = free_port()
    dep = deploy.generate(
        RUN,
        ROBOTS,
        "leader",
        tmp_path / "deploy",
        connect=[f"tls/localhost:{port}"],
        listen=[f"tls/127.0.0.1:{port}"],
        tls=deploy.TlsFiles(ca=str(certs / "ca.pem"), directory=str(certs)),
    )
    subjects = json.loads(dep.router.read_text())["access_control"]["subjects"]
    assert all(s["usernames"] == s["cert_common_names"] == [s["id"]] for s in subjects)
    clock, f1_out = keys.clock(RUN), keys.output(RUN, "f1")
    with router_process("--config", str(dep.router)), ExitStack() as stack:
        own = {
            u: stack.enter_context(
                open_when_up(zenoh.Config.from_file(str(dep.clients[u])), START_TIMEOUT)
            )
            for u in USERS
        }
        heard = Inbox()  # the recorder hears every key of the run
        stack.enter_context(own["recorder"].declare_subscriber(keys.everything(RUN), heard))
        # each own pair is granted its rules: every robot's output and the world's clock arrive
        for rid in ROBOTS:
            settle_route(own[rid], keys.output(RUN, rid), heard)
        settle_route(own["world"], clock, heard)
        # f1's certificate with the world's password, and the world's with f1's: nothing
        for cert_of, password_of in (("f1", "world"), ("world", "f1")):
            try:
                bad = stack.enter_context(zenoh.open(crossed(dep, cert_of, password_of)))
            except zenoh.ZError:
                continue  # refused at the handshake: as good as granted nothing
            overheard = Inbox()
            remote = zenoh.Locality.REMOTE  # not its own puts
            stack.enter_context(bad.declare_subscriber(clock, overheard, allowed_origin=remote))
            for i in range(ROUNDS):
                bad.put(clock, f"forged clock {cert_of}".encode())
                bad.put(f1_out, f"forged out {cert_of}".encode())
                own["world"].put(clock, f"real {cert_of} {i}".encode())
            last = f"real {cert_of} {ROUNDS - 1}".encode()
            wait_for(lambda last=last: last in heard.get(clock), START_TIMEOUT, "the real clock")
            forged = [m for k in (clock, f1_out) for m in heard.get(k) if m.startswith(b"forged")]
            assert forged == [], f"{cert_of}'s certificate with {password_of}'s password: {forged}"
            assert overheard.get(clock) == [], "a crossed pair heard the clock"

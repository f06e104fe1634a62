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
from formation.protocol import keys

from formation import deploy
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


# --- a local run's auth files (formation run) ------------------------------------------------


def test_a_local_runs_auth_files_are_private_and_hold_only_their_own_secret(
    tmp_path: Path,
) -> None:
    import os
    import stat

    from formation.protocol.session import ZenohSettings, auth_sections, zenoh_config

    old = os.umask(0o000)  # a permissive umask changes nothing
    try:
        auth = deploy.local_run("r1", ROBOTS, "leader", tmp_path / deploy.LOCAL_DIR)
    finally:
        os.umask(old)
    assert stat.S_IMODE(auth.directory.stat().st_mode) == 0o700
    files = list(auth.directory.iterdir())
    assert {stat.S_IMODE(f.stat().st_mode) for f in files} == {0o600}
    assert set(auth.clients) == {*USERS, deploy.LAUNCHER_USER}
    passwords = dict(line.split(":", 1) for line in auth.credentials.read_text().splitlines())
    for user, path in auth.clients.items():
        usrpwd = auth_sections(str(path))["transport/auth/usrpwd"]
        assert usrpwd == {"user": user, "password": passwords[user]}
        others = [pw for u, pw in passwords.items() if u != user]
        assert not any(pw in path.read_text() for pw in others), user
    router = auth_sections(str(auth.router))
    assert router["transport/auth/usrpwd"] == {"dictionary_file": str(auth.credentials.resolve())}
    assert not any(pw in auth.router.read_text() for pw in passwords.values())
    # the launcher may hear the progress summary and nothing else; it may put nothing
    acl = router["access_control"]
    assert acl["default_permission"] == "deny"
    mine = [r for r in acl["rules"] if r["id"].startswith(f"{deploy.LAUNCHER_USER}:")]
    heard = {k for r in mine if r["messages"] == ["put"] for k in r["key_exprs"]}
    assert heard == {keys.progress("r1")}
    assert not [r for r in mine if r["flows"] == ["ingress"] and r["messages"] == ["put"]]
    # set over the project's defaults: the transport settings stay the scenario's
    cfg = zenoh_config(ZenohSettings(mode="client", connect=("tcp/127.0.0.1:1",), lease_ms=1500))
    with_auth = zenoh_config(
        ZenohSettings(mode="client", connect=("tcp/127.0.0.1:1",), lease_ms=1500),
        str(auth.clients["f1"]),
    )
    assert with_auth.get_json("transport/link/tx/lease") == cfg.get_json("transport/link/tx/lease")
    assert json.loads(with_auth.get_json("transport/auth/usrpwd/user")) == "f1"
    deploy.remove_local_run(auth)
    assert not auth.directory.exists()


def test_an_auth_file_sets_only_authentication_and_access_control(tmp_path: Path) -> None:
    from formation.protocol.session import auth_sections

    sneaky = tmp_path / "a.json"
    sneaky.write_text(json.dumps({"transport/unicast/lowlatency": True}))
    with pytest.raises(ValueError, match="lowlatency"):
        auth_sections(str(sneaky))
    sneaky.write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON object"):
        auth_sections(str(sneaky))


def test_a_bad_auth_flag_is_one_line_exit_2(tmp_path: Path) -> None:
    import subprocess
    import sys

    missing = tmp_path / "nope.json"
    p = subprocess.run(
        [sys.executable, "-m", "formation.cli", "agent", "paper-triangle", "--robot", "f1"]
        + ["--run-id", "x", "--mode", "client", "--connect", "tcp/127.0.0.1:1"]
        + ["--auth", str(missing)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and "--auth" in lines[0] and "Traceback" not in p.stderr, lines

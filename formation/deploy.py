"""Secured deployment configs for a scenario: ``formation deploy SCENARIO --out DIR``.

Generates, for one run of one scenario, the zenoh router's config and one client config per
process (the world, the recorder, one per robot):

- authentication: ``transport.auth.usrpwd``; one user per process, with a random password.
  The router reads the users from a credentials file; each client config holds its own user
  and password. Every file with a secret is written with mode 0600.
- access control: ``access_control`` with ``default_permission: "deny"`` on the router, and
  one subject (the user name) per process. Robot ``i`` may put only its own output
  (``robot/i/out``: its state, command, status and the faults of the links into it, the
  leader's also the leader state and the spec); it may subscribe to the clock, world events and
  the robots' outputs. Only the leader's key carries what speaks for the leader (agents drop a
  leader state or spec on any other key). The world alone puts the clock, the ground truth and world
  events, and subscribes to the outputs (for the commands). The recorder only subscribes (to
  every key of the run), but for its own hello request of the start handshake and its
  progress summary. Every process may put its own hello, hear every hello,
  declare its own liveliness token and watch the run's tokens.
- optionally, mutual TLS (``transport.link.tls`` with ``enable_mtls`` on both sides) with
  certificates such as ``docker/make-certs.sh`` makes: ``ca.pem``, ``router.pem/.key`` and
  ``<user>.pem/.key`` (common name: the user). Each ACL subject is then bound to both its user
  name and its certificate's common name: one user's certificate with another's password is
  granted nothing.

An ACL denial is silent: zenoh drops the message at the router and the publisher is not told.
Keys come from :mod:`protocol.keys`; nothing here spells a key.

``formation health`` (:func:`health_main`) is the containers' healthcheck: it opens a session
with a process's own client config and succeeds when that process's liveliness token is seen
through the router.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import secrets
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from formation.protocol import keys

log = logging.getLogger(__name__)

WORLD_USER = "world"
RECORDER_USER = "recorder"
ROUTER_FILE = "router.json5"
CREDENTIALS_FILE = "credentials.txt"
CLIENTS_DIR = "clients"
MANIFEST_FILE = "deployment.json"
DEFAULT_CONNECT = "tcp/router:7447"
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
PASSWORD_BYTES = 24  # secrets.token_urlsafe: 32 characters, 192 bits

# Liveliness tokens (protocol.keys.alive): robots declare alive/agent/<id>, the world
# alive/world/world and the recorder alive/recorder/recorder.
AGENT_ROLE = "agent"
WORLD_ROLE = "world"
RECORDER_ROLE = "recorder"

# Message kinds of zenoh's ACL (zenoh 1.x) that a rule names.
_LIVELINESS_OWN = ["liveliness_token"]
_LIVELINESS_WATCH = ["declare_liveliness_subscriber", "liveliness_query"]
_LIVELINESS_SEEN = ["liveliness_token", "reply"]


@dataclass(frozen=True, slots=True)
class Principal:
    """One process of the deployment: its zenoh user and what it may put and subscribe to.

    ``puts``: key expressions the router accepts puts on from this user (ingress).
    ``subscribes``: key expressions this user may subscribe to and receive puts on (egress).
    ``token``: the liveliness key expression this user may declare a token on.
    """

    user: str
    role: str
    puts: tuple[str, ...]
    subscribes: tuple[str, ...]
    token: str | None  # None: it declares no token (the launcher)


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """Where the processes find the certificates (paths as seen by the processes)."""

    ca: str  # the CA certificate (PEM) every side verifies the other with
    directory: str  # holds router.pem/.key and <user>.pem/.key

    def certificate(self, name: str) -> str:
        return f"{self.directory.rstrip('/')}/{name}.pem"

    def private_key(self, name: str) -> str:
        return f"{self.directory.rstrip('/')}/{name}.key"


def principals(run_id: str, robots: Sequence[str], leader: str) -> list[Principal]:
    """The world, the recorder and one principal per robot, with least-privilege key sets."""
    keys.check_id(run_id, "run id")
    for robot in robots:
        keys.check_id(robot, "robot id")
        if robot in (WORLD_USER, RECORDER_USER):
            raise ValueError(f"robot id {robot!r} collides with the {robot} process's user")
    if leader not in robots:
        raise ValueError(f"leader {leader!r} is not one of the robots {list(robots)}")
    if len(set(robots)) != len(robots):
        raise ValueError(f"robot ids are not unique: {list(robots)}")
    world = Principal(
        user=WORLD_USER,
        role=WORLD_ROLE,
        puts=(
            keys.clock(run_id),
            keys.world_truth(run_id),
            keys.world_event(run_id),
            keys.fault_event(run_id),
            keys.hello(run_id, WORLD_USER),
            # each robot's range scan goes to that robot alone (world/scan/<id>)
            *(keys.scan(run_id, robot) for robot in robots),
        ),
        subscribes=(
            keys.hello_all(run_id),
            keys.outputs_all(run_id),
            keys.fault_event(run_id),
        ),
        token=keys.alive(run_id, WORLD_ROLE, WORLD_USER),
    )
    recorder = Principal(
        user=RECORDER_USER,
        role=RECORDER_ROLE,
        # Its hello request (the start handshake) and its progress summary (for a launcher):
        # no data that a robot acts on.
        puts=(keys.hello(run_id, RECORDER_USER), keys.progress(run_id)),
        subscribes=(keys.everything(run_id),),
        token=keys.alive(run_id, RECORDER_ROLE, RECORDER_USER),
    )
    out = [world, recorder]
    for robot in robots:
        # Its own output only (a peer's key is another principal's): what speaks for the
        # leader comes on the leader's key, which no follower may write.
        # (its link faults go in its output: the fault key is the world's process faults)
        puts = [
            keys.output(run_id, robot),
            keys.hello(run_id, robot),
        ]
        subscribes = (
            keys.clock(run_id),
            keys.world_event(run_id),
            keys.outputs_all(run_id),
            keys.hello_all(run_id),
            keys.scan(run_id, robot),  # its own range scan, no other robot's
        )
        out.append(
            Principal(
                user=robot,
                role=AGENT_ROLE,
                puts=tuple(puts),
                subscribes=subscribes,
                token=keys.alive(run_id, AGENT_ROLE, robot),
            )
        )
    return out


def access_control(run_id: str, users: Iterable[Principal], tls: bool = False) -> dict:
    """The router's ``access_control`` section: default deny, one subject and policy per user.

    With ``tls`` (mutual TLS on) a subject is its user name AND its certificate's common name
    (zenoh combines a subject's lists as a Cartesian product: AND across lists): a client is
    granted a user's rules only with both that user's password and that user's certificate, so
    f1's certificate with the world's password is granted nothing (docker/make-certs.sh names
    a client's certificate after its user).

    At the router a client's put is ``ingress``, and its delivery to a subscriber ``egress``;
    a subscription is an ingress ``declare_subscriber``. A rule matches a message only when
    its key expression includes the message's, so a subscription wider than what is allowed
    (e.g. ``formation/<run>/**`` for a robot) is refused as a whole.
    """
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    everyone_alive = [keys.alive_all(run_id)]
    run_all = [keys.everything(run_id)]
    for p in users:
        grants: list[tuple[str, str, list[str], Sequence[str]]] = []
        if p.puts:
            grants.append(("put", "ingress", ["put"], p.puts))
            # A publisher sends only once it knows of a matching subscription, and a rule
            # matches a declaration only when it includes the declared key: the world's
            # `robot/*/out` or the recorder's `**` must reach the robots whole. Knowing what
            # others subscribe to grants no write.
            grants.append(("learn-subscribers", "egress", ["declare_subscriber"], run_all))
        if p.subscribes:
            grants.append(("subscribe", "ingress", ["declare_subscriber"], p.subscribes))
            grants.append(("receive", "egress", ["put"], p.subscribes))
        if p.token is not None:
            grants.append(("token", "ingress", _LIVELINESS_OWN, [p.token]))
        grants.append(("watch", "ingress", _LIVELINESS_WATCH, everyone_alive))
        grants.append(("seen", "egress", _LIVELINESS_SEEN, everyone_alive))
        ids = [f"{p.user}:{name}" for name, *_ in grants]
        for rule_id, (_, flow, messages, key_exprs) in zip(ids, grants, strict=True):
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": messages,
                    "key_exprs": list(key_exprs),
                }
            )
        subject: dict = {"id": p.user, "usernames": [p.user]}
        if tls:
            subject["cert_common_names"] = [p.user]
        subjects.append(subject)
        policies.append({"id": p.user, "rules": ids, "subjects": [p.user]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    run_id: str,
    users: Sequence[Principal],
    credentials_file: str,
    listen: Sequence[str] = (DEFAULT_LISTEN,),
    tls: TlsFiles | None = None,
) -> dict:
    """The router's zenoh config (a JSON-compatible dict; JSON is valid JSON5)."""
    config: dict = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": credentials_file}}},
        "access_control": access_control(run_id, users, tls=tls is not None),
    }
    if tls is not None:
        config["transport"]["link"] = {
            "tls": {
                "root_ca_certificate": tls.ca,
                "listen_certificate": tls.certificate("router"),
                "listen_private_key": tls.private_key("router"),
                "enable_mtls": True,
            }
        }
    return config


def client_config(
    user: str, password: str, connect: Sequence[str], tls: TlsFiles | None = None
) -> dict:
    """One process's zenoh config: client mode, the router's endpoints, its credentials."""
    config: dict = {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": user, "password": password}}},
    }
    if tls is not None:
        config["transport"]["link"] = {
            "tls": {
                "root_ca_certificate": tls.ca,
                "connect_certificate": tls.certificate(user),
                "connect_private_key": tls.private_key(user),
                "enable_mtls": True,
            }
        }
    return config


@dataclass(frozen=True, slots=True)
class Deployment:
    """What :func:`generate` wrote (paths on the machine that ran it)."""

    router: Path
    credentials: Path
    clients: dict[str, Path]  # user -> client config
    manifest: Path


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to a new file readable by its owner only (0600 from creation on)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def generate(
    run_id: str,
    robots: Sequence[str],
    leader: str,
    out: Path,
    *,
    scenario: str = "",
    connect: Sequence[str] = (DEFAULT_CONNECT,),
    listen: Sequence[str] = (DEFAULT_LISTEN,),
    mount: str | None = None,
    tls: TlsFiles | None = None,
) -> Deployment:
    """Write the router config, the credentials and every client config under ``out``.

    ``mount`` is where ``out`` is seen by the router (e.g. ``/config`` in a container); the
    router config names the credentials file under it. Passwords are fresh on every call.
    """
    users = principals(run_id, robots, leader)
    out.mkdir(parents=True, exist_ok=True)
    (out / CLIENTS_DIR).mkdir(exist_ok=True)
    base = mount if mount is not None else str(out.resolve())
    passwords = {p.user: secrets.token_urlsafe(PASSWORD_BYTES) for p in users}

    credentials = out / CREDENTIALS_FILE
    _write_private(credentials, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    router = out / ROUTER_FILE
    router_dict = router_config(
        run_id, users, f"{base.rstrip('/')}/{CREDENTIALS_FILE}", listen=listen, tls=tls
    )
    _write_private(router, json.dumps(router_dict, indent=2) + "\n")
    clients: dict[str, Path] = {}
    for p in users:
        path = out / CLIENTS_DIR / f"{p.user}.json5"
        cfg = client_config(p.user, passwords[p.user], connect, tls=tls)
        _write_private(path, json.dumps(cfg, indent=2) + "\n")
        clients[p.user] = path
    manifest = out / MANIFEST_FILE
    manifest.write_text(
        json.dumps(
            {
                "scenario": scenario,
                "run_id": run_id,
                "leader": leader,
                "robots": list(robots),
                "router": ROUTER_FILE,
                "clients": {u: f"{CLIENTS_DIR}/{u}.json5" for u in clients},
                "tls": tls is not None,
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    log.info("deployment of run %s (%d users) written to %s", run_id, len(users), out)
    return Deployment(router=router, credentials=credentials, clients=clients, manifest=manifest)


# --- a local run's credentials (formation run) ---------------------------------------------

LOCAL_DIR = "zenoh"  # in a run's folder: its per-run auth files, mode 0700, each file 0600
LAUNCHER_USER = "launcher"


def launcher_principal(run_id: str) -> Principal:
    """The launcher of a local run: it only hears the recorder's progress summary."""
    return Principal(
        user=LAUNCHER_USER,
        role="launcher",
        puts=(),
        subscribes=(keys.progress(run_id),),
        token=None,
    )


@dataclass(frozen=True, slots=True)
class LocalAuth:
    """The auth files of one local run (protocol.session.auth_sections): the world's (its
    router's credentials file and access control) and one per client, by user."""

    directory: Path
    credentials: Path
    router: Path
    clients: dict[str, Path]


def _private_dir(path: Path) -> None:
    """``path`` as a directory that only its owner may enter (0700), made if missing; refused
    (OSError) if it is a symlink or belongs to another user."""
    path.mkdir(mode=0o700, exist_ok=True)
    st = os.lstat(path)
    if not os.path.isdir(path) or os.path.islink(path) or st.st_uid != os.getuid():
        raise OSError(f"{path}: not a directory of this user")
    os.chmod(path, 0o700)  # mkdir's mode is masked by the umask, and it may have existed


def local_run(run_id: str, robots: Sequence[str], leader: str, directory: Path) -> LocalAuth:
    """Write a local run's per-run credentials and access control under ``directory``.

    The same users and rules as :func:`generate` (one user per process with a fresh random
    password, default deny, each process allowed only its own keys), plus the launcher (it may
    only hear the progress summary), as auth files that a process's ``--auth`` sets over its
    own config: each process is given the path of its own file, never a secret on a command
    line or in an environment. ``directory`` is made 0700 and every file in it is 0600.
    """
    users = [*principals(run_id, robots, leader), launcher_principal(run_id)]
    _private_dir(directory)
    passwords = {p.user: secrets.token_urlsafe(PASSWORD_BYTES) for p in users}
    credentials = directory / CREDENTIALS_FILE
    _write_private(credentials, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    router = directory / ROUTER_FILE
    sections = {
        "transport/auth/usrpwd": {"dictionary_file": str(credentials.resolve())},
        "access_control": access_control(run_id, users),
    }
    _write_private(router, json.dumps(sections, indent=2) + "\n")
    clients: dict[str, Path] = {}
    for p in users:
        path = directory / f"{p.user}.json"
        own = {"transport/auth/usrpwd": {"user": p.user, "password": passwords[p.user]}}
        _write_private(path, json.dumps(own) + "\n")
        clients[p.user] = path
    return LocalAuth(directory=directory, credentials=credentials, router=router, clients=clients)


def remove_local_run(auth: LocalAuth) -> None:
    """Remove a local run's auth files once the run is over (its passwords are dead then)."""
    for path in (auth.credentials, auth.router, *auth.clients.values()):
        path.unlink(missing_ok=True)
    try:
        auth.directory.rmdir()
    except OSError:  # something else in it: left as it is
        pass


def scenario_robots(name: str) -> tuple[list[str], str]:
    """The robot ids and the leader of a scenario (a built-in name or a TOML file)."""
    from formation.world import scenario as scenario_mod

    sc = scenario_mod.load_scenario(name)
    return [r.id for r in sc.robots], sc.leader


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="formation deploy",
        description="Generate the secured router and client zenoh configs of a scenario's run.",
        epilog="examples:\n  formation deploy paper-triangle --out deploy\n"
        "  formation deploy wedge-9 --out deploy --run-id lab1 --connect tcp/router:7447",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("scenario", help="built-in scenario name or TOML file")
    parser.add_argument("--out", required=True, type=Path, help="output directory (required)")
    parser.add_argument(
        "--run-id", default="paper", help="the run's id (keys are per run; default paper)"
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"router endpoint for the clients (repeatable; default {DEFAULT_CONNECT})",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"router listen endpoint (repeatable; default {DEFAULT_LISTEN})",
    )
    parser.add_argument(
        "--mount",
        default=None,
        help="where OUT is mounted for the router (default: OUT's absolute path)",
    )
    parser.add_argument(
        "--tls-dir",
        default=None,
        metavar="DIR",
        help="mutual TLS with the certificates in DIR (as seen by the processes; "
        "made by docker/make-certs.sh); use tls/ endpoints",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """``formation deploy SCENARIO --out DIR [--run-id ID] [--connect E] [--tls-dir DIR]``."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    tls = TlsFiles(ca=f"{args.tls_dir}/ca.pem", directory=args.tls_dir) if args.tls_dir else None
    try:
        robots, leader = scenario_robots(args.scenario)
        dep = generate(
            args.run_id,
            robots,
            leader,
            args.out,
            scenario=args.scenario,
            connect=args.connect or [DEFAULT_CONNECT],
            listen=args.listen or [DEFAULT_LISTEN],
            mount=args.mount,
            tls=tls,
        )
    except (ValueError, OSError) as exc:  # ScenarioError and KeyExprError are ValueErrors
        print(f"formation deploy: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    log.info("router config %s; client configs in %s", dep.router, dep.router.parent / CLIENTS_DIR)
    return 0


HEALTH_EXAMPLES = """examples (a container's healthcheck; exit 0: alive, 1: not, 2: bad flags):
  formation health --run-id lab1 --role world --id world --config /etc/zenoh/client.json5
  formation health --run-id lab1 --role agent --id f1 --connect tcp/router:7447
"""


def zenoh_text(exc: BaseException) -> str:
    """A zenoh error in one line, without the Rust source paths and the JSON5 wrapper."""
    import re

    text = str(exc)
    m = re.search(r'msg: "(.*?)"', text)
    if m:
        text = m.group(1)
    text = re.sub(r"\s*at /\S+\.rs:\d+\.?", "", text)
    return " ".join(text.split())


def _ident(what: str):
    def check(value: str) -> str:
        try:
            return keys.check_id(value, what)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    check.__name__ = "identifier"
    return check


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return value


def health_main(argv: Sequence[str] | None = None) -> int:
    """``formation health --run-id ID --role ROLE --id ID [--config FILE] [--timeout S]``.

    Exit 0 when the liveliness token ``alive/<role>/<id>`` of the run is seen through the
    router with the given (the process's own) client config, 1 otherwise, 2 for bad flags (one
    line naming the flag).
    """
    import zenoh

    from formation.overrides import CliError, HelpFormatter, Parser

    parser = Parser(
        prog="formation health",
        description="Healthcheck of one process of a run: whether its liveliness token\n"
        "alive/<role>/<id> is seen through the router, as a client of it.",
        epilog=HEALTH_EXAMPLES,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--run-id", required=True, type=_ident("run id"), help="the run's id")
    parser.add_argument(
        "--role",
        required=True,
        choices=(AGENT_ROLE, WORLD_ROLE, RECORDER_ROLE),
        help="the process's role",
    )
    parser.add_argument(
        "--id",
        required=True,
        dest="ident",
        type=_ident("id"),
        help="the process's id: the robot's id for an agent, else the role (world, recorder)",
    )
    parser.add_argument(
        "--config",
        default=os.environ.get("ZENOH_CONFIG"),
        metavar="FILE",
        help="zenoh client config (JSON5) of the process (default: $ZENOH_CONFIG, else none)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; default: the config's)",
    )
    parser.add_argument(
        "--timeout", type=_timeout, default=3.0, metavar="S", help="wait for a reply [s wall]"
    )
    args = parser.parse_args(argv)
    try:
        config = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    except zenoh.ZError as exc:
        raise CliError(f"--config {args.config}: {zenoh_text(exc)}") from None
    config.insert_json5("mode", json.dumps("client"))
    config.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        try:
            config.insert_json5("connect/endpoints", json.dumps(args.connect))
        except zenoh.ZError as exc:
            raise CliError(f"--connect {' '.join(args.connect)}: {zenoh_text(exc)}") from None
    key = keys.alive(args.run_id, args.role, args.ident)
    try:
        with zenoh.open(config) as session:
            replies = session.liveliness().get(key, timeout=args.timeout)
            alive = any(reply.ok is not None for reply in replies)
    except zenoh.ZError as exc:
        log.error("health: cannot reach the router: %s", zenoh_text(exc))
        return 1
    if not alive:
        log.error("health: %s is not alive", key)
    return 0 if alive else 1


if __name__ == "__main__":
    raise SystemExit(main())

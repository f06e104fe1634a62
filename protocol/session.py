"""Zenoh session configuration: peer mode on loopback by default, client/router for multi-host.

Discovery without multicast scouting (measured on eclipse-zenoh 1.10.2): every peer listens
on an ephemeral loopback port and connects to one common peer (the meeting point, e.g. the
world server, which listens on a known port). The meeting point's gossip tells each peer the
others' locators and the peers then connect to each other directly, so a message from peer A
reaches peer B over the A-B link, and keeps doing so after the meeting point exits. Peers do
not route for each other: without the direct link, A's message would never reach B. With
``transport/unicast/lowlatency`` two peers that learn of each other at the same time may both
dial and both fail; the ``greater-zid`` gossip autoconnect strategy (only one side dials)
makes the mesh form reliably. Liveliness tokens are not relayed by peers either, so a process
that sees another's token has a direct link to it: the token is the readiness signal.

The transport is zenoh's default, batched one, and no publisher of a run is express: a message
not marked express may wait for the link's other messages of the moment and go out in one write
with them (a follower's tick and its peers' outputs; every output of a tick, to the recorder).
That saves wake-ups, which are what the per-tick path costs on a small machine. Measured here
(lockstep, 1000-2000 ticks, three or four runs each, ticks/s): 3 robots 471-592 against 456-509
on the low-latency transport, 8 robots 177-212 against 149-170, 16 robots 90-117 against 76-88,
32 robots 38-44 against 35-37; with express outputs the batched transport was no faster than the
low-latency one. ``low_latency`` gives the low-latency transport, whose round trip of a message
alone is the shorter (measured: ~160-240 us against ~220-370 us for a Python ping-pong).

Authentication and access control come from a file of their own (``--auth FILE``, see
:func:`auth_sections`): a JSON object of zenoh config paths and their values (the user and
password of a client; the credentials file and the ACL of a router), set over the rest of the
config, whether that is a config file or the project's defaults. The launcher writes one per
process of a local run (formation.deploy.local_run), so a secret is never on a command line or
in an environment, and the run's transport settings stay those of its scenario.

A short lease (``transport/link/tx/lease``, with ``keep_alive`` messages per lease) makes a
frozen (SIGSTOP) process's token vanish in about 1 to 2 s instead of 10 s.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from collections.abc import MutableMapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:  # zenoh is imported only when a session is configured
    import zenoh

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]
MODES = ("peer", "client", "router")
LOOPBACK = "127.0.0.1"
DEFAULT_ROUTER_PORT = 7447
ENV_CONFIG = "ZENOH_CONFIG"


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """How a process opens its zenoh session (its flags win over a scenario's table)."""

    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = ()  # endpoints, e.g. "tcp/127.0.0.1:7447"
    listen: tuple[str, ...] = ()  # endpoints; peer default: an ephemeral loopback port
    config: str | None = None  # path of a zenoh JSON5 config file (or ZENOH_CONFIG)
    multicast_scouting: bool = False
    low_latency: bool = False  # transport/unicast/lowlatency, qos off; else batched (session.py)
    lease_ms: int = 2000  # [ms] transport/link/tx/lease: a silent peer is dropped after this
    keep_alive: int = 4  # keep-alive messages per lease

    def __post_init__(self) -> None:
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise ValueError(f"{name} must be a list of endpoints, got the string {value!r}")
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
            for e in getattr(self, name):
                if not isinstance(e, str) or "/" not in e:
                    raise ValueError(f"{name} endpoint {e!r} is not like tcp/127.0.0.1:7447")
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        if isinstance(self.lease_ms, bool) or not isinstance(self.lease_ms, int):
            raise ValueError(f"lease_ms must be an integer [ms], got {self.lease_ms!r}")
        if not 100 <= self.lease_ms <= 3_600_000:
            raise ValueError(f"lease_ms must be in [100, 3600000] ms, got {self.lease_ms}")
        if isinstance(self.keep_alive, bool) or not isinstance(self.keep_alive, int):
            raise ValueError(f"keep_alive must be an integer, got {self.keep_alive!r}")
        if not 1 <= self.keep_alive <= 100:
            raise ValueError(f"keep_alive must be in [1, 100], got {self.keep_alive}")
        if self.mode == "client" and not self.connect and self.config is None:
            raise ValueError("client mode needs --connect (multicast scouting is off)")


def tcp(port: int, host: str = LOOPBACK) -> str:
    """The endpoint ``tcp/<host>:<port>``."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ValueError(f"port {port!r} is not in [0, 65535]")
    return f"tcp/{host}:{port}"


def loopback_settings(port: int, listen: bool, mode: Mode = "peer") -> ZenohSettings:
    """Settings for the processes of one machine meeting at ``tcp/127.0.0.1:<port>``.

    ``listen=True`` is the meeting point (the world server, or a router with mode="router"):
    it listens on the port. Every other process (``listen=False``) connects to it; a peer
    also listens on an ephemeral loopback port so that the others can connect to it directly
    once gossip has told them where it is. ``mode="client"`` connects through a router only.
    """
    if listen:
        return ZenohSettings(mode=mode, listen=(tcp(port),))
    if mode == "client":
        return ZenohSettings(mode="client", connect=(tcp(port),))
    return ZenohSettings(mode=mode, connect=(tcp(port),), listen=(tcp(0),))


# The topology of a run on one machine: the world's session mode, and every other process's.
# "router": the world's session is the run's router and every other process is its client, so
# every message between two processes takes two hops (A -> the world's process -> B) and the
# router is the one place where a deployment's authentication and access control apply
# (formation deploy). "peer": every process a peer that meets the others through the world's
# gossip and then links to each directly (one hop), with no central point to enforce access
# control (each peer would have to enforce it against the others). Measured side by side by
# bench/bench_lockstep.py --topology router peer (README, Performance).
TOPOLOGIES: dict[str, tuple[Mode, Mode]] = {
    "router": ("router", "client"),
    "peer": ("peer", "peer"),
}
DEFAULT_TOPOLOGY = "router"


def run_modes(topology: str | None = None) -> tuple[Mode, Mode]:
    """(the world's mode, every other process's mode) of a run's ``topology`` (None: the
    default, :data:`DEFAULT_TOPOLOGY`). ValueError names the topologies for any other."""
    name = DEFAULT_TOPOLOGY if topology is None else topology
    if name not in TOPOLOGIES:
        raise ValueError(f"topology {name!r} is not one of {tuple(TOPOLOGIES)}")
    return TOPOLOGIES[name]


def add_zenoh_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the zenoh examples' flags ``--mode/--connect/--listen/--config`` to ``parser``."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "-m",
        "--mode",
        choices=MODES,
        default=None,
        help="session mode (default: the config file's, else the scenario's [zenoh], else peer)",
    )
    g.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="connect to ENDPOINT, e.g. tcp/127.0.0.1:7447 (repeatable; default: the "
        "scenario's [zenoh])",
    )
    g.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="listen on ENDPOINT (repeatable; default: the scenario's [zenoh])",
    )
    g.add_argument(
        "-c",
        "--config",
        default=None,
        metavar="FILE",
        help=f"zenoh JSON5 config (default: ${ENV_CONFIG}, else the scenario's [zenoh])",
    )
    g.add_argument(
        "--auth",
        default=None,
        metavar="FILE",
        help="zenoh authentication/access-control sections (JSON: config path -> value) set "
        "over the config, e.g. the per-run file formation run writes (default: none)",
    )
    g.add_argument(
        "--multicast-scouting",
        action="store_true",
        help="enable multicast scouting (off by default)",
    )
    return parser


def _file_mode(path: str) -> Mode:
    import zenoh

    mode = json.loads(zenoh.Config.from_file(path).get_json("mode"))
    return mode if mode in MODES else "peer"


def settings_from_args(ns: argparse.Namespace, base: ZenohSettings | None = None) -> ZenohSettings:
    """ZenohSettings from parsed :func:`add_zenoh_args` flags over ``base`` (a scenario's
    ``[zenoh]`` table; the defaults without one).

    A flag given wins over ``base``: the config file (--config, else ``$ZENOH_CONFIG``, else
    the base's), the endpoints, multicast scouting (either turns it on). The mode is --mode's,
    else the config file's, else the base's. The transport settings (low latency, lease,
    keep-alive) have no flag: they are the base's.
    """
    base = base or ZenohSettings()
    config = ns.config or os.environ.get(ENV_CONFIG) or base.config
    mode = ns.mode
    if mode is None:
        mode = _file_mode(config) if config else base.mode
    return replace(
        base,
        mode=mode,
        connect=tuple(ns.connect) or base.connect,
        listen=tuple(ns.listen) or base.listen,
        config=config,
        multicast_scouting=bool(getattr(ns, "multicast_scouting", False))
        or base.multicast_scouting,
    )


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


AUTH_PATHS = ("transport/auth/usrpwd", "access_control")  # what an auth file may set


def auth_sections(path: str) -> dict[str, object]:
    """The sections of auth file ``path``: ``{"transport/auth/usrpwd": {...}, ...}``.

    Only the paths of :data:`AUTH_PATHS`; anything else is refused (ValueError naming it), so
    that such a file cannot quietly change a run's transport.
    """
    with open(path, encoding="utf-8") as f:
        try:
            data = json.load(f)
        except ValueError as e:
            raise ValueError(f"auth file {path}: not JSON ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"auth file {path}: expected a JSON object of config paths")
    for key in data:
        if key not in AUTH_PATHS:
            raise ValueError(f"auth file {path}: {key!r} is not one of {AUTH_PATHS}")
    return data


def zenoh_config(settings: ZenohSettings, auth: str | None = None) -> zenoh.Config:
    """The zenoh.Config of ``settings``, with the sections of auth file ``auth`` over it.

    Without a config file: the project's defaults (multicast scouting off, zenoh's batched
    transport unless ``low_latency``, short lease, gossip with the greater-zid strategy,
    loopback listeners). With one: the file, over which only the mode and any given endpoints
    are set.
    """
    import zenoh

    if settings.config is not None:
        cfg = zenoh.Config.from_file(settings.config)
        _insert(cfg, "mode", settings.mode)
    else:
        cfg = zenoh.Config()
        _insert(cfg, "mode", settings.mode)
        _insert(cfg, "scouting/multicast/enabled", settings.multicast_scouting)
        cfg.insert_json5(
            "scouting/gossip/autoconnect_strategy",
            '{peer: {to_router: "always", to_peer: "greater-zid"}}',
        )
        _insert(cfg, "transport/link/tx/lease", settings.lease_ms)
        _insert(cfg, "transport/link/tx/keep_alive", settings.keep_alive)
        if settings.low_latency:
            _insert(cfg, "transport/unicast/lowlatency", True)
            _insert(cfg, "transport/unicast/qos/enabled", False)
        if not settings.listen:
            if settings.mode == "peer":
                _insert(cfg, "listen/endpoints", [tcp(0)])
            elif settings.mode == "router":
                _insert(cfg, "listen/endpoints", [tcp(DEFAULT_ROUTER_PORT)])
            else:
                _insert(cfg, "listen/endpoints", [])
    if settings.listen:
        _insert(cfg, "listen/endpoints", list(settings.listen))
    if settings.connect:
        _insert(cfg, "connect/endpoints", list(settings.connect))
    if auth is not None:
        for key, value in auth_sections(auth).items():
            _insert(cfg, key, value)
    return cfg


# zenoh's runtimes (ZENOH_RUNTIME, RON) for a client process: every pool handed over to one
# application thread. By default a message that arrives on one of two rx workers wakes another
# thread to drive the runtime, and each send from a callback hands its worker over to a
# blocking thread (the low-latency transport's block_in_place): several thread switches per
# message. A client has a single link, so one thread loses no parallelism. Measured here: on
# the low-latency transport, 1000 ticks of 8 robots in 4.67-5.08 s against 5.44-6.16 s (four
# runs each); on the batched one, 1500 ticks of 16 robots at 93-106 ticks/s against 69-96 with
# zenoh's default runtimes (three runs each). Only for clients: a peer or a router has many
# links, and the router measured no gain from it (on either transport).
CLIENT_RUNTIME = (
    "(rx: (handover: app), acc: (handover: app), tx: (handover: app), "
    "net: (handover: app), app: (worker_threads: 1))"
)


def use_client_runtime(
    settings: ZenohSettings, environ: MutableMapping[str, str] | None = None
) -> None:
    """Give a client process :data:`CLIENT_RUNTIME`, unless ``$ZENOH_RUNTIME`` says otherwise.

    zenoh reads the variable (from ``environ``, the process's environment) when it starts its
    first runtime: call this before opening the process's first session.
    """
    if settings.mode == "client":
        (os.environ if environ is None else environ).setdefault("ZENOH_RUNTIME", CLIENT_RUNTIME)


def open_session(settings: ZenohSettings, auth: str | None = None) -> zenoh.Session:
    """Open a zenoh session with ``settings`` and auth file ``auth`` (use it in a ``with``
    block)."""
    import zenoh

    log.debug("opening zenoh session %s", settings)
    return zenoh.open(zenoh_config(settings, auth))


def transport(settings: ZenohSettings) -> str:
    """The unicast transport a session of ``settings`` has: ``"low-latency"``, or zenoh's default
    ``"batched"`` (a config file may choose another than the settings' ``low_latency``)."""
    on = json.loads(zenoh_config(settings).get_json("transport/unicast/lowlatency"))
    return "low-latency" if on else "batched"


def lossless() -> dict:
    """Publisher options for what the lockstep and the log must never lose: every tick, output,
    event and fault. zenoh's default congestion control drops a message that finds its link's
    queue full (zenoh's batched transport, after 1 ms); a lost tick-k message then stalls its
    receivers for their whole wait bound and ends the run's determinism. Blocking instead holds
    the sender until the link drains, as the low-latency transport's blocking write does anyway.
    """
    import zenoh

    return {"congestion_control": zenoh.CongestionControl.BLOCK}


def direct(callback):
    """A subscriber handler that runs ``callback`` on zenoh's network thread.

    zenoh-python's default for a plain function hands every sample to a Python thread of its
    own (one per subscriber): a thread wake-up per message on the per-tick path. A direct
    callback saves that hand-off; it must be short and must never block on anything a
    zenoh call may wait for (it holds up the link's other messages while it runs).
    """
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)

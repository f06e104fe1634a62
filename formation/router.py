"""The deployment's zenoh router, from the Python wheel: ``formation router``.

A zenoh session opened in router mode routes between client sessions exactly as the ``zenohd``
binary does (the wheel embeds the same Rust runtime), so a deployment needs no extra binary.
It takes the router's JSON5 config (``--config`` or ``ZENOH_CONFIG``), e.g. the one that
:mod:`formation.deploy` generates with authentication and access control; ``--listen`` overrides
the config's endpoints. Multicast scouting is always off: every process connects to the router
by its address. Sessions that come and go are logged; SIGINT or SIGTERM closes the router.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence

import zenoh

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
CONFIG_ENV = "ZENOH_CONFIG"


def router_config(listen: Sequence[str] = (), config_file: str | None = None) -> zenoh.Config:
    """The router's zenoh config: the file's settings, in router mode, multicast scouting off.

    ``listen`` replaces the file's listen endpoints; with neither, the router listens on
    :data:`DEFAULT_LISTEN` (a file without listen endpoints gets zenoh's default).
    Raises ``zenoh.ZError`` for a config file zenoh refuses.
    """
    config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    config.insert_json5("mode", json.dumps("router"))
    config.insert_json5("scouting/multicast/enabled", "false")
    # Nothing is scouted, so the session need not wait for scouting answers when it opens.
    config.insert_json5("scouting/delay", "0")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    elif config_file is None:
        config.insert_json5("listen/endpoints", json.dumps([DEFAULT_LISTEN]))
    return config


def _listen_endpoints(config: zenoh.Config) -> list[str]:
    """The endpoints a router config listens on (a list, or a mapping per mode)."""
    endpoints = json.loads(config.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):
        endpoints = endpoints.get("router", [])
    return list(endpoints)


def serve(
    config: zenoh.Config,
    stop: threading.Event,
    on_ready: Callable[[zenoh.Session], None] | None = None,
) -> int:
    """Run a router session with ``config`` until ``stop`` is set; return the exit code.

    ``on_ready`` is called with the open session (tests use it to learn the router is up).
    """
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        log.error("router could not start: %s", exc)
        return 1
    with session:
        listener = session.info.declare_transport_events_listener(_log_transport, history=True)
        log.info(
            "router %s listening on %s",
            session.info.zid(),
            ", ".join(_listen_endpoints(config)),
        )
        if on_ready is not None:
            on_ready(session)
        stop.wait()
        listener.undeclare()
        log.info("router %s stopping", session.info.zid())
    return 0


def _log_transport(event: zenoh.TransportEvent) -> None:
    transport = event.transport
    verb = "connected" if event.kind == zenoh.SampleKind.PUT else "disconnected"
    log.info("%s %s %s", transport.whatami, transport.zid, verb)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="formation router",
        description="Run a zenoh router from the Python package (no zenohd needed).",
        epilog="examples:\n  formation router --listen tcp/0.0.0.0:7447\n"
        "  formation deploy paper-triangle --out deploy && "
        "formation router --config deploy/router.json5",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN} or the config's)",
    )
    parser.add_argument(
        "--config",
        default=os.environ.get(CONFIG_ENV),
        metavar="FILE",
        help=f"zenoh JSON5 router config (default: ${CONFIG_ENV})",
    )
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """``formation router [--listen ENDPOINT]... [--config FILE]``; stops on SIGINT/SIGTERM."""
    args = parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        config = router_config(args.listen, args.config)
    except zenoh.ZError as exc:
        from formation.deploy import zenoh_text

        print(
            f"formation router: error: --config {args.config}: {zenoh_text(exc)}", file=sys.stderr
        )
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in _STOP_SIGNALS}
    try:
        return serve(config, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

if __name__ == "__main__":
    raise SystemExit(main())

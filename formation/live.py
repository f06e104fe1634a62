"""A run served live over the Foxglove WebSocket protocol (``formation run --live``).

The recorder hands every message it writes to its MCAP file to a :class:`LiveView` as well
(``world.mcaplog.LogTee``): the same channels, the same schemas and the same JSON payloads,
with simulated time as each message's log time and as the server's broadcast time. Foxglove's
"Open connection" (``ws://HOST:PORT``) then shows the robots move while the run goes, at
``--realtime F`` or flat out.

The server is Foxglove's own SDK (``foxglove-sdk``, subprotocol ``foxglove.sdk.v1``). It keeps
a bounded queue per client and drops a slow client's oldest messages, so no client can stall
the run; the SDK's notices of a full outbox are counted (:attr:`LiveView.drop_warnings`; it
gives no count of the messages) and logged. With no client connected, a message costs one call
into the SDK, which has nothing to send it to.
"""

from __future__ import annotations

import ipaddress
import logging
import re
import socket
import threading
import time
from collections.abc import Callable

log = logging.getLogger("formation.live")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
LINGER = 0.5  # [s wall] the server stays up after the run's last message, for the tail to go out
STOP_BOUND = 2.0  # [s wall] for the SDK's server to stop
BACKLOG = 1024  # messages queued per client before its oldest are dropped (the SDK's default)
FOXGLOVE_APP = "https://app.foxglove.dev/?ds=foxglove-websocket&ds.url={url}"
# the SDK's notice that a client's outbox is full, its oldest messages dropped (it gives no count)
_DROPPED = re.compile(r"outbox for client .* full|dropped since last", re.IGNORECASE)
LATCHED = ("/formation/spec",)  # sent again to a client that subscribes mid-run


class LiveAddressError(ValueError):
    """A ``--live`` value that is not ``[HOST:]PORT``."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to loopback, port 0 picks a free one."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise LiveAddressError(f"expected [HOST:]PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise LiveAddressError(f"port {port} is outside 0-65535")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise LiveAddressError(f"host {host!r} is not an IP address or localhost") from None
    return host, port


def port_taken(host: str, port: int) -> str | None:
    """Why ``host``:``port`` cannot be served (None: it can, or port 0, which picks a free one):
    a bind, as the server binds (SO_REUSEADDR), released at once."""
    if port == 0:
        return None
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            return e.strerror or str(e)
    return None


def is_loopback(host: str) -> bool:
    return host == "localhost" or ipaddress.ip_address(host).is_loopback


class _DropCounter(logging.Handler):
    """Counts the SDK's log records about messages it dropped for a slow client."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.records = 0

    def emit(self, record: logging.LogRecord) -> None:
        if _DROPPED.search(record.getMessage()):
            self.records += 1


def _listener(view: LiveView):
    """The SDK's server listener: re-sends a latched channel to a client that subscribes (its
    other callbacks are the SDK's no-ops)."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:
            view._subscribed(channel.topic)

    return Listener()


class LiveView:
    """A Foxglove WebSocket server fed with a run's log (a ``world.mcaplog.LogTee``).

    host, port : where to listen (port 0: any free port, see :attr:`port`);
    name : shown by Foxglove as the server's name.
    """

    def __init__(self, host: str, port: int, name: str) -> None:
        import foxglove
        from foxglove.websocket import Capability

        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._drops = _DropCounter()
        logging.getLogger("foxglove").addHandler(self._drops)
        foxglove.set_log_level("INFO")  # the SDK's own notices reach Python's logging
        self._channels: dict[str, object] = {}
        self._latest: dict[str, tuple[bytes, int]] = {}  # LATCHED topic -> (payload, t_ns)
        self._lock = threading.Lock()
        self._server = foxglove.start_server(
            name=name,
            host=host,
            port=port,
            capabilities=[Capability.Time],
            server_listener=_listener(self),
            context=self._context,
            message_backlog_size=BACKLOG,
        )
        self.host = host
        self.port = self._server.port
        self.messages = 0

    @property
    def url(self) -> str:
        return ws_url(self.host, self.port)

    @property
    def drop_warnings(self) -> int:
        """How many times the SDK said a client's outbox was full (messages dropped for it)."""
        return self._drops.records

    def channel(self, topic: str, schema_name: str, schema: bytes) -> Callable[[bytes, int], None]:
        fg = self._foxglove
        ch = fg.Channel(
            topic,
            message_encoding="json",
            schema=fg.Schema(name=schema_name, encoding="jsonschema", data=schema),
            context=self._context,
        )
        with self._lock:
            self._channels[topic] = ch
        latched = topic in LATCHED

        def send(data: bytes, t_ns: int) -> None:
            if latched:
                with self._lock:
                    self._latest[topic] = (data, t_ns)
            ch.log(data, log_time=t_ns)
            self.messages += 1

        return send

    def _subscribed(self, topic: str) -> None:
        """A client subscribed to ``topic``: a latched channel's newest message goes again."""
        with self._lock:
            latest, ch = self._latest.get(topic), self._channels.get(topic)
        if latest is not None and ch is not None:
            ch.log(latest[0], log_time=latest[1])

    def time(self, t_ns: int) -> None:
        self._server.broadcast_time(t_ns)

    def close(self) -> None:
        """Stop serving (idempotent), LINGER after the last message so that connected clients
        get the run's tail (its last tick, the world's end event). The SDK's stop waits for
        its clients' sockets; a client that stopped reading would hold it, so the stop gets
        STOP_BOUND and the process ends without it past that."""
        with self._lock:
            server, self._server = self._server, None
            channels, self._channels = list(self._channels.values()), {}
        if server is None:
            return
        if self.messages:
            time.sleep(LINGER)

        def stop() -> None:
            for ch in channels:
                ch.close()
            server.stop()

        stopper = threading.Thread(target=stop, name="live-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_BOUND)
        if stopper.is_alive():
            log.warning("live view: a client did not let go within %.0f s; left behind", STOP_BOUND)
        logging.getLogger("foxglove").removeHandler(self._drops)
        if self.drop_warnings:
            log.warning(
                "live view: the server dropped messages for a slow client %d time(s)",
                self.drop_warnings,
            )

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ws_url(host: str, port: int) -> str:
    """The ``ws://`` URL a client opens for a server on ``host``:``port``."""
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"

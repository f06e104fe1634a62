"""A ROS 2 node on a zenoh session, without ROS: publishers and subscriptions of protocol.ros2.

Under the ``rmw_zenoh`` convention the node declares rmw_zenoh's liveliness tokens (the node's
``NN``, a publisher's ``MP``, a subscription's ``MS``), so that ``ros2 topic list`` and
``ros2 topic info`` on a ROS 2 machine with ``RMW_IMPLEMENTATION=rmw_zenoh_cpp`` see it, and
every put carries rmw_zenoh's attachment (sequence number, source timestamp, GID). Under the
``bridge`` convention (zenoh-bridge-ros2dds) a topic is a plain key with CDR on it.

A subscription takes every type hash of its type (``.../<type>/*``): a sample that does not
decode is counted and dropped, never raised into zenoh's thread.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time

from formation.protocol import ros2
from formation.protocol.session import direct

log = logging.getLogger("formation.ros2")


class Ros2Node:
    """One ROS 2 node: ``ns`` (absolute), ``name``; entity ids drawn from ``ids``."""

    def __init__(
        self,
        session,
        convention: str,
        domain: int,
        ns: str,
        name: str,
        ids: itertools.count | None = None,
    ) -> None:
        if convention not in ros2.CONVENTIONS:
            raise ros2.Ros2Error(f"ROS 2 convention must be one of {ros2.CONVENTIONS}")
        self.session = session
        self.convention = convention
        self.domain = ros2.domain_id(domain)
        self.ns = ros2.namespace(ns)
        self._ids = ids if ids is not None else itertools.count()
        self.info = ros2.NodeInfo(
            self.domain, str(session.info.zid()), next(self._ids), self.ns, name
        )
        self._tokens = []
        self._entities = []
        if convention == ros2.RMW_ZENOH:
            self._tokens.append(session.liveliness().declare_token(ros2.node_token(self.info)))

    def topic(self, name: str) -> str:
        """``name`` fully qualified in this node's namespace (an absolute name stays)."""
        if name.startswith("/"):
            return ros2.topic_name("/", name.lstrip("/"))
        return ros2.topic_name(self.ns, name)

    def _token(self, kind: str, topic: str, typ: ros2.Ros2Type) -> str | None:
        if self.convention != ros2.RMW_ZENOH:
            return None
        key = ros2.endpoint_token(self.info, next(self._ids), kind, topic, typ)
        self._tokens.append(self.session.liveliness().declare_token(key))
        return key

    def publisher(self, name: str, typ: ros2.Ros2Type) -> Ros2Publisher:
        topic = self.topic(name)
        token = self._token(ros2.PUBLISHER, topic, typ)
        key = ros2.data_key(self.convention, self.domain, topic, typ)
        pub = Ros2Publisher(self.session.declare_publisher(key), key, token)
        self._entities.append(pub.publisher)
        return pub

    def subscriber(self, name: str, cls, callback) -> Ros2Subscriber:
        """Call ``callback(msg, attachment_or_None)`` for each sample that decodes as ``cls``."""
        topic = self.topic(name)
        typ = cls.TYPE
        self._token(ros2.SUBSCRIPTION, topic, typ)
        if self.convention == ros2.RMW_ZENOH:
            key = ros2.rmw_zenoh_key(self.domain, topic, typ, type_hash="*")
        else:
            key = ros2.bridge_key(topic)
        sub = Ros2Subscriber(cls, callback, self.convention == ros2.RMW_ZENOH)
        sub.subscriber = self.session.declare_subscriber(key, direct(sub.on_sample))
        self._entities.append(sub.subscriber)
        return sub

    def close(self) -> None:
        for e in reversed(self._entities):
            e.undeclare()
        for tok in reversed(self._tokens):
            tok.undeclare()
        self._entities.clear()
        self._tokens.clear()


class Ros2Publisher:
    """A topic's publisher; under rmw_zenoh each put carries the attachment."""

    def __init__(self, publisher, key: str, token: str | None) -> None:
        self.publisher = publisher
        self.key = key
        self.token = token
        self.gid = ros2.gid_for(token) if token is not None else None
        self.seq = 0
        self._lock = threading.Lock()

    def put(self, msg) -> None:
        payload = msg.encode()
        if self.gid is None:
            self.publisher.put(payload)
            return
        with self._lock:
            self.seq += 1
            seq = self.seq
        att = ros2.Attachment(seq, time.time_ns(), self.gid).encode()
        self.publisher.put(payload, attachment=att)


class Ros2Subscriber:
    """Decodes samples into ``cls``; counts what does not decode (``invalid``)."""

    def __init__(self, cls, callback, want_attachment: bool) -> None:
        self.cls = cls
        self.callback = callback
        self.want_attachment = want_attachment
        self.received = 0
        self.invalid = 0
        self.subscriber = None

    def on_sample(self, sample) -> None:
        try:
            msg = self.cls.decode(sample.payload.to_bytes())
            att = None
            if self.want_attachment and sample.attachment is not None:
                att = ros2.Attachment.decode(sample.attachment.to_bytes())
        except ros2.Ros2DecodeError as e:
            self.invalid += 1
            log.debug("dropped a sample on %s: %s", sample.key_expr, e)
            return
        self.received += 1
        try:
            self.callback(msg, att)
        except Exception:  # noqa: BLE001 - an exception would be lost in zenoh's thread
            log.exception("failure in the callback of %s", sample.key_expr)

"""The ROS 2 wire over zenoh: names, keys, attachments, liveliness tokens and CDR messages.

Two conventions put ROS 2 traffic on zenoh (checked against ros2/rmw_zenoh's sources and
eclipse-zenoh/zenoh-plugin-ros2dds; docs/ros2.md):

- **rmw_zenoh** (the RMW of ROS 2 since Jazzy): a topic's data key is
  ``<domain>/<fully qualified topic without its leading />/<DDS type name>/<RIHS01 type hash>``,
  e.g. ``0/tb3_0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...``. Every put carries an
  attachment serialized by zenoh's own serializer: the sequence number (int64), the source
  timestamp (int64, ns) and the 16-byte GID of the publisher, as a length-prefixed byte array:
  33 bytes, little-endian. Discovery (``ros2 topic list``) is by liveliness tokens
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<ns>/<node>[/<topic>/<type>/
  <hash>/<qos>]`` with every ``/`` inside a part mangled to ``%`` (an empty part is ``%``).
- **zenoh-bridge-ros2dds**: the key is the ROS name without its leading ``/``, prefixed by the
  bridge's namespace (``tb3_0/cmd_vel``); no attachment, no token.

Both carry the message as CDR (XCDR1) with its 4-byte encapsulation header. The few messages the
project speaks are written by hand here (one frozen dataclass each, ``encode``/``decode``), and
tested byte for byte against ``rosbags``' serializer, as the type hashes are against ``rosbags``'
RIHS01 (tests/test_ros2.py). A message that fails to decode raises :class:`Ros2DecodeError`.

This module is pure: no zenoh import, no I/O.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct
from dataclasses import dataclass, field

from formation.protocol.messages import DecodeError, ProtocolError

# -- conventions --------------------------------------------------------------------------------
RMW_ZENOH = "rmw_zenoh"
BRIDGE = "bridge"
CONVENTIONS = (RMW_ZENOH, BRIDGE)

ADMIN_SPACE = "@ros2_lv"  # rmw_zenoh's liveliness prefix
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
SLASH_REPLACEMENT = "%"
# rmw_zenoh's QoS part of a token: reliability:durability:history,depth:deadline:lifespan:
# liveliness, each left empty when it is the default (reliable, volatile, keep last 10, ...).
DEFAULT_QOS = "::,:,:,:,,"
DOMAIN_MAX = 232  # ROS_DOMAIN_ID range [0, 232] (ROS 2 docs; DDS port arithmetic)
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE


class Ros2Error(ProtocolError, ValueError):
    """A ROS name, namespace or domain that the ROS 2 conventions refuse."""


class Ros2DecodeError(DecodeError):
    """Bytes that are not the expected CDR message or attachment."""


# -- ROS names ----------------------------------------------------------------------------------
# A ROS 2 name token: letters, digits, underscores, not starting with a digit (design doc
# "Topic and Service name mapping to DDS"); no "__", no trailing "_".
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _check_tokens(tokens: list[str], what: str, text: str) -> None:
    for t in tokens:
        if _TOKEN.fullmatch(t) is None or "__" in t or t.endswith("_"):
            raise Ros2Error(
                f"{what} {text!r}: expected tokens of [A-Za-z0-9_], not starting with a digit, "
                f"without '__' or a trailing '_' (got {t!r})"
            )


def namespace(text: str) -> str:
    """A ROS namespace in its absolute form: ``""``/``"/"`` -> ``"/"``, ``"tb3_0"`` ->
    ``"/tb3_0"``; Ros2Error for anything else than slash-separated name tokens."""
    if not isinstance(text, str):
        raise Ros2Error(f"namespace must be a string, got {type(text).__name__}")
    parts = [p for p in text.strip("/").split("/")] if text.strip("/") else []
    if "//" in text:
        raise Ros2Error(f"namespace {text!r}: empty token ('//')")
    _check_tokens(parts, "namespace", text)
    return "/" + "/".join(parts)


def topic_name(ns: str, name: str) -> str:
    """The fully qualified topic ``name`` (relative, e.g. ``cmd_vel``) in namespace ``ns``."""
    _check_tokens(name.split("/"), "topic", name)
    base = namespace(ns)
    return f"{base.rstrip('/')}/{name}"


def domain_id(value: object) -> int:
    """A ROS_DOMAIN_ID in [0, 232], else Ros2Error."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= DOMAIN_MAX:
        raise Ros2Error(f"ROS domain id must be an integer in [0, {DOMAIN_MAX}], got {value!r}")
    return value


def mangle(text: str) -> str:
    """A name as one part of a liveliness key: every ``/`` as ``%``, an empty name ``%``."""
    return text.replace("/", SLASH_REPLACEMENT) or SLASH_REPLACEMENT


# -- message types ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Ros2Type:
    """A ROS 2 message type as the wire names it."""

    name: str  # e.g. "geometry_msgs/msg/Twist"
    rihs01: str  # REP-2011 type hash, "RIHS01_<64 hex>"

    @property
    def dds_name(self) -> str:
        """The DDS type name rmw_zenoh puts in keys: ``geometry_msgs::msg::dds_::Twist_``."""
        pkg, sub, msg = self.name.split("/")
        return f"{pkg}::{sub}::dds_::{msg}_"


# RIHS01 hashes of ROS 2 Jazzy's definitions; each is checked against rosbags' hash_rihs01
# (tests/test_ros2.py::test_type_hashes_match_rosbags). Humble has none: TypeHashNotSupported.
TWIST = Ros2Type(
    "geometry_msgs/msg/Twist",
    "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
)
TWIST_STAMPED = Ros2Type(
    "geometry_msgs/msg/TwistStamped",
    "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
)
POSE_STAMPED = Ros2Type(
    "geometry_msgs/msg/PoseStamped",
    "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
)
ODOMETRY = Ros2Type(
    "nav_msgs/msg/Odometry",
    "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
)
CLOCK = Ros2Type(
    "rosgraph_msgs/msg/Clock",
    "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
)
TF_MESSAGE = Ros2Type(
    "tf2_msgs/msg/TFMessage",
    "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
)
TYPES = (TWIST, TWIST_STAMPED, POSE_STAMPED, ODOMETRY, CLOCK, TF_MESSAGE)


# -- keys ---------------------------------------------------------------------------------------
def rmw_zenoh_key(domain: int, topic: str, typ: Ros2Type, type_hash: str | None = None) -> str:
    """rmw_zenoh's data key of a fully qualified ``topic`` (``/tb3_0/cmd_vel``).

    ``type_hash`` defaults to the type's RIHS01; ``"TypeHashNotSupported"`` reaches Humble.
    """
    return f"{domain_id(domain)}/{topic.lstrip('/')}/{typ.dds_name}/{type_hash or typ.rihs01}"


def bridge_key(topic: str, bridge_namespace: str = "/") -> str:
    """zenoh-bridge-ros2dds' key of ``topic``: its ROS name without the leading ``/``, prefixed
    by the bridge's namespace (none by default)."""
    ns = namespace(bridge_namespace).strip("/")
    name = topic.lstrip("/")
    return f"{ns}/{name}" if ns else name


def data_key(convention: str, domain: int, topic: str, typ: Ros2Type) -> str:
    """The key of ``topic`` under ``convention`` (``rmw_zenoh`` or ``bridge``)."""
    if convention == RMW_ZENOH:
        return rmw_zenoh_key(domain, topic, typ)
    if convention == BRIDGE:
        return bridge_key(topic)
    raise Ros2Error(f"ROS 2 convention must be one of {CONVENTIONS}, got {convention!r}")


@dataclass(frozen=True, slots=True)
class NodeInfo:
    """A ROS 2 node as rmw_zenoh's liveliness tokens describe it."""

    domain: int
    zid: str  # the zenoh session id (hex)
    nid: int  # the node's id within the session
    ns: str  # absolute namespace ("/" for none)
    name: str  # node name (one token)
    enclave: str = "/"  # SROS enclave; "/" when none


def node_token(node: NodeInfo) -> str:
    """The node's ``NN`` liveliness key (its entity id is its node id)."""
    return "/".join(
        (
            ADMIN_SPACE,
            str(domain_id(node.domain)),
            node.zid,
            str(node.nid),
            str(node.nid),
            NODE,
            mangle(node.enclave),
            mangle(node.ns),
            mangle(node.name),
        )
    )


def endpoint_token(
    node: NodeInfo, eid: int, kind: str, topic: str, typ: Ros2Type, qos: str = DEFAULT_QOS
) -> str:
    """The liveliness key of a publisher (``MP``) or subscription (``MS``) of ``node``."""
    if kind not in (PUBLISHER, SUBSCRIPTION):
        raise Ros2Error(f"endpoint kind must be MP or MS, got {kind!r}")
    head = node_token(node).split("/")
    head[4], head[5] = str(eid), kind
    return "/".join((*head, mangle(topic), typ.dds_name, typ.rihs01, qos))


@dataclass(frozen=True, slots=True)
class Token:
    """A parsed rmw_zenoh liveliness key."""

    domain: int
    zid: str
    nid: str
    eid: str
    kind: str
    enclave: str
    ns: str
    node: str
    topic: str | None = None
    type_name: str | None = None
    type_hash: str | None = None
    qos: str | None = None


def parse_token(key: str) -> Token:
    """Split an ``@ros2_lv/...`` key (node or endpoint) into its parts, demangled."""
    parts = key.split("/")
    if len(parts) not in (9, 13) or parts[0] != ADMIN_SPACE or not parts[1].isdigit():
        raise Ros2DecodeError(f"not an rmw_zenoh liveliness key: {key!r}")

    def demangle(p: str) -> str:
        return p.replace(SLASH_REPLACEMENT, "/")

    head = (int(parts[1]), parts[2], parts[3], parts[4], parts[5], *map(demangle, parts[6:9]))
    if len(parts) == 13:
        return Token(*head, demangle(parts[9]), parts[10], parts[11], parts[12])
    return Token(*head)


def gid_for(token_key: str) -> bytes:
    """A 16-byte GID for the entity of ``token_key``: the first 16 bytes of its SHA-256.

    rmw_zenoh derives its GIDs from the token with XXH3-128; a GID only has to be unique and
    stable, so any such hash serves a peer that never hashes our tokens itself.
    """
    return hashlib.sha256(token_key.encode()).digest()[:GID_SIZE]


# -- the attachment of an rmw_zenoh put -----------------------------------------------------------
# zenoh's serializer (zenoh-ext) of (int64 sequence_number, int64 source_timestamp,
# uint8[16] source_gid): two little-endian int64, the array's LEB128 length (16: one byte), its
# bytes. Checked against zenoh.ext.z_serialize in tests/test_ros2.py.
_ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATTACHMENT.size  # 33


@dataclass(frozen=True, slots=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    source_gid: bytes

    def encode(self) -> bytes:
        if len(self.source_gid) != GID_SIZE:
            raise Ros2Error(f"source_gid must be {GID_SIZE} bytes, got {len(self.source_gid)}")
        return _ATTACHMENT.pack(
            self.sequence_number, self.source_timestamp_ns, GID_SIZE, self.source_gid
        )

    @classmethod
    def decode(cls, raw: bytes) -> Attachment:
        if len(raw) != ATTACHMENT_SIZE:
            raise Ros2DecodeError(f"attachment of {len(raw)} bytes, expected {ATTACHMENT_SIZE}")
        seq, ts, n, gid = _ATTACHMENT.unpack(raw)
        if n != GID_SIZE:
            raise Ros2DecodeError(f"attachment gid length {n}, expected {GID_SIZE}")
        return cls(seq, ts, gid)


# -- CDR (XCDR1, with the 4-byte encapsulation header) --------------------------------------------
CDR_LE = b"\x00\x01\x00\x00"
CDR_BE = b"\x00\x00\x00\x00"
STRING_MAX = 1 << 16  # [bytes] a longer frame id is refused on decode (trust nothing)


class _Writer:
    """Little-endian CDR; alignment is relative to the byte after the header."""

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        self.buf += b"\x00" * pad

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def f64s(self, vs) -> None:
        self._align(8)
        self.buf += struct.pack(f"<{len(vs)}d", *vs)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def stamp(self, stamp_ns: int) -> None:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        if not -(2**31) <= sec < 2**31:
            raise Ros2Error(f"stamp {stamp_ns} ns does not fit builtin_interfaces/Time")
        self.i32(sec)
        self.u32(nanosec)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.stamp(stamp_ns)
        self.string(frame_id)


class _Reader:
    def __init__(self, raw: bytes, what: str) -> None:
        self.what = what
        if not isinstance(raw, bytes | bytearray | memoryview):
            raise Ros2DecodeError(f"{what}: expected bytes, got {type(raw).__name__}")
        raw = bytes(raw)
        if len(raw) < 4 or raw[:4] not in (CDR_LE, CDR_BE):
            raise Ros2DecodeError(f"{what}: no CDR encapsulation header")
        self.order = "<" if raw[:4] == CDR_LE else ">"
        self.raw = raw
        self.pos = 4

    def _take(self, n: int, align: int) -> bytes:
        self.pos += (-(self.pos - 4)) % align
        end = self.pos + n
        if end > len(self.raw):
            raise Ros2DecodeError(f"{self.what}: truncated at byte {self.pos} of {len(self.raw)}")
        out = self.raw[self.pos : end]
        self.pos = end
        return out

    def i32(self) -> int:
        return struct.unpack(self.order + "i", self._take(4, 4))[0]

    def u32(self) -> int:
        return struct.unpack(self.order + "I", self._take(4, 4))[0]

    def f64s(self, n: int) -> tuple[float, ...]:
        return struct.unpack(f"{self.order}{n}d", self._take(8 * n, 8))

    def string(self) -> str:
        n = self.u32()
        if not 1 <= n <= STRING_MAX:
            raise Ros2DecodeError(f"{self.what}: string length {n}")
        raw = self._take(n, 1)
        if raw[-1] != 0:
            raise Ros2DecodeError(f"{self.what}: string without its NUL terminator")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError as e:
            raise Ros2DecodeError(f"{self.what}: string is not UTF-8 ({e})") from None

    def stamp(self) -> int:
        sec = self.i32()
        nanosec = self.u32()
        if nanosec >= 1_000_000_000:
            raise Ros2DecodeError(f"{self.what}: nanosec {nanosec} out of range")
        return sec * 1_000_000_000 + nanosec

    def end(self) -> None:
        # a sample may be padded to a multiple of 4 bytes, never longer than that
        if len(self.raw) - self.pos > 3:
            raise Ros2DecodeError(f"{self.what}: {len(self.raw) - self.pos} bytes past its end")


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (x, y, z, w)
ZERO3: Vec3 = (0.0, 0.0, 0.0)
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
ZERO36: tuple[float, ...] = (0.0,) * 36


def quaternion_from_yaw(yaw: float) -> Quat:
    """The rotation by ``yaw`` [rad] about z, as (x, y, z, w)."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def yaw_from_quaternion(q: Quat) -> float:
    """The heading [rad] in [-pi, pi] of rotation ``q`` (x, y, z, w) projected on the plane."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _vec(v, n: int, what: str) -> tuple[float, ...]:
    t = tuple(float(x) for x in v)
    if len(t) != n:
        raise Ros2Error(f"{what}: expected {n} numbers, got {len(t)}")
    return t


@dataclass(frozen=True, slots=True)
class Twist:
    """geometry_msgs/msg/Twist: linear [m/s] and angular [rad/s] velocity in the body frame."""

    linear: Vec3 = ZERO3
    angular: Vec3 = ZERO3
    TYPE = TWIST

    @classmethod
    def planar(cls, v: float, omega: float) -> Twist:
        """A unicycle's command: forward speed v [m/s], turn rate omega [rad/s]."""
        return cls((float(v), 0.0, 0.0), (0.0, 0.0, float(omega)))

    def _write(self, w: _Writer) -> None:
        w.f64s(_vec(self.linear, 3, "linear") + _vec(self.angular, 3, "angular"))

    @classmethod
    def _read(cls, r: _Reader) -> Twist:
        vs = r.f64s(6)
        return cls(vs[:3], vs[3:])

    def encode(self) -> bytes:
        w = _Writer()
        self._write(w)
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> Twist:
        r = _Reader(raw, "Twist")
        out = cls._read(r)
        r.end()
        return out


@dataclass(frozen=True, slots=True)
class TwistStamped:
    """geometry_msgs/msg/TwistStamped (TurtleBot3 on Jazzy with ``enable_stamped_cmd_vel``)."""

    stamp_ns: int = 0
    frame_id: str = ""
    twist: Twist = field(default_factory=Twist)
    TYPE = TWIST_STAMPED

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        self.twist._write(w)
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> TwistStamped:
        r = _Reader(raw, "TwistStamped")
        stamp, frame = r.stamp(), r.string()
        out = cls(stamp, frame, Twist._read(r))
        r.end()
        return out


@dataclass(frozen=True, slots=True)
class PoseStamped:
    """geometry_msgs/msg/PoseStamped: a pose [m] and orientation in ``frame_id``."""

    stamp_ns: int = 0
    frame_id: str = ""
    position: Vec3 = ZERO3
    orientation: Quat = IDENTITY
    TYPE = POSE_STAMPED

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.f64s(_vec(self.position, 3, "position") + _vec(self.orientation, 4, "orientation"))
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> PoseStamped:
        r = _Reader(raw, "PoseStamped")
        stamp, frame = r.stamp(), r.string()
        vs = r.f64s(7)
        r.end()
        return cls(stamp, frame, vs[:3], vs[3:])


@dataclass(frozen=True, slots=True)
class Odometry:
    """nav_msgs/msg/Odometry: pose in ``frame_id`` (odom), twist in ``child_frame_id`` (body)."""

    stamp_ns: int = 0
    frame_id: str = "odom"
    child_frame_id: str = "base_footprint"
    position: Vec3 = ZERO3
    orientation: Quat = IDENTITY
    pose_covariance: tuple[float, ...] = ZERO36
    linear: Vec3 = ZERO3
    angular: Vec3 = ZERO3
    twist_covariance: tuple[float, ...] = ZERO36
    TYPE = ODOMETRY

    def encode(self) -> bytes:
        w = _Writer()
        w.header(self.stamp_ns, self.frame_id)
        w.string(self.child_frame_id)
        w.f64s(_vec(self.position, 3, "position") + _vec(self.orientation, 4, "orientation"))
        w.f64s(_vec(self.pose_covariance, 36, "pose covariance"))
        w.f64s(_vec(self.linear, 3, "linear") + _vec(self.angular, 3, "angular"))
        w.f64s(_vec(self.twist_covariance, 36, "twist covariance"))
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> Odometry:
        r = _Reader(raw, "Odometry")
        stamp, frame, child = r.stamp(), r.string(), r.string()
        pose = r.f64s(7)
        pcov = r.f64s(36)
        tw = r.f64s(6)
        tcov = r.f64s(36)
        r.end()
        return cls(stamp, frame, child, pose[:3], pose[3:], pcov, tw[:3], tw[3:], tcov)


@dataclass(frozen=True, slots=True)
class Clock:
    """rosgraph_msgs/msg/Clock: the simulated time, for nodes with ``use_sim_time``."""

    stamp_ns: int = 0
    TYPE = CLOCK

    def encode(self) -> bytes:
        w = _Writer()
        w.stamp(self.stamp_ns)
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> Clock:
        r = _Reader(raw, "Clock")
        out = cls(r.stamp())
        r.end()
        return out


@dataclass(frozen=True, slots=True)
class TransformStamped:
    """geometry_msgs/msg/TransformStamped: ``child_frame_id`` in ``frame_id``."""

    stamp_ns: int = 0
    frame_id: str = "odom"
    child_frame_id: str = "base_footprint"
    translation: Vec3 = ZERO3
    rotation: Quat = IDENTITY


TF_MAX = 4096  # transforms in one TFMessage on decode


@dataclass(frozen=True, slots=True)
class TFMessage:
    """tf2_msgs/msg/TFMessage: a batch of transforms (``/tf``)."""

    transforms: tuple[TransformStamped, ...] = ()
    TYPE = TF_MESSAGE

    def encode(self) -> bytes:
        w = _Writer()
        w.u32(len(self.transforms))
        for tf in self.transforms:
            w.header(tf.stamp_ns, tf.frame_id)
            w.string(tf.child_frame_id)
            w.f64s(_vec(tf.translation, 3, "translation") + _vec(tf.rotation, 4, "rotation"))
        return bytes(w.buf)

    @classmethod
    def decode(cls, raw: bytes) -> TFMessage:
        r = _Reader(raw, "TFMessage")
        n = r.u32()
        if n > TF_MAX:
            raise Ros2DecodeError(f"TFMessage: {n} transforms (at most {TF_MAX})")
        out = []
        for _ in range(n):
            stamp, frame, child = r.stamp(), r.string(), r.string()
            vs = r.f64s(7)
            out.append(TransformStamped(stamp, frame, child, vs[:3], vs[3:]))
        r.end()
        return cls(tuple(out))

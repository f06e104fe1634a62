"""What crosses the wire: one frozen dataclass per message kind and a versioned, validated codec.

After the mcap library's style: named layouts, a schema version in every payload, a typed
error hierarchy, and decoding that never trusts its input.

Each field is declared once, with its type (:mod:`protocol.fields`): ``v: float =
field(SPEED)``. From that declaration :mod:`protocol.codec` compiles the dataclass's checks
and both layouts (docs/wire-format.md); ``python -m formation.protocol.codec --show KIND``
prints what it generates. On the wire, a kind's binary layout (``encode``; the kind code is in
its ``@message`` line); a kind without one, and the MCAP log, use the JSON layout
(``encode_json``). :func:`decode` takes either, with the same validation.

JSON layout (``SCHEMA_VERSION`` 1): one compact JSON object, UTF-8,
``{"v": 1, "kind": "<kind>", <the message's fields>, "crc": "<8 hex digits>"}``. The ``crc``
member is always last and is the CRC-32 (zlib) of every byte before ``,"crc":``, written as
eight lowercase hex digits. CRC-32 detects every burst error of up to 32 bits, so any flipped
byte (also inside a number, where JSON alone would still parse) is caught; the payload stays
valid JSON, so a recorder can log it as it is (and transcodes a binary frame to it). Times are
float seconds of simulated time named ``t``; ``k`` is the integer control tick index.

Decoding validates everything: size (<= ``MAX_PAYLOAD`` bytes), integrity, JSON syntax, known
version and kind, the exact field set, types, finite numbers within physical bounds, string
lengths and identifiers, and collection sizes (<= ``MAX_ROBOTS``). Every failure raises a
subclass of :class:`DecodeError`; nothing else escapes :func:`decode`.
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self, dataclass_transform

from formation.protocol import codec as _codec
from formation.protocol.codec import SCHEMA_VERSION
from formation.protocol.fields import (  # noqa: F401  (the names users import from here)
    ANGLE,
    ANGLE_MAX,
    BOOL,
    COUNT,
    COUNT_MAX,
    CURVATURE,
    CURVATURE_MAX,
    DIST,
    DIST_MAX,
    ID,
    ID_MAX_LEN,
    ID_PATTERN,
    INFO,
    INFO_KEY_MAX_LEN,
    INFO_MAX,
    LENGTH,
    LINK_END,
    MAX_PAYLOAD,
    MAX_ROBOTS,
    MODE,
    MODE_TABLE,
    MODES,
    POS,
    POS_MAX,
    POSES,
    RATE,
    RATE_MAX,
    REACH,
    SLOTS,
    SPEED,
    SPEED_MAX,
    TEXT,
    TEXT_MAX_LEN,
    TICK,
    TICK_MAX,
    TIME,
    TIME_MAX,
    Check,
    DecodeError,
    EncodeError,
    FieldType,
    IntegrityError,
    KindMismatchError,
    MalformedError,
    OversizeError,
    PoseRecord,
    ProtocolError,
    UnknownKindError,
    ValidationError,
    VersionError,
    choice,
    field,
    floats,
    optional,
    real,
)

BINARY_MAGIC = _codec.MAGIC  # how a frame of the binary layout begins (protocol.codec)
_BIN_MAGIC = BINARY_MAGIC

DEGRADED = ("ok", "stale", "slow", "stop")
# Which e(F) a follower's Fig. 2 switched on: the formation's, aggregated and published by the
# leader (GroupStateMsg), or its own pair's share (the fallback while it holds none fresh).
E_F_SOURCES = ("formation", "pair")
# why a leader bounds its speed (agents.trajectory.group_speed)
GROUP_REASONS = ("free", "limits", "lagging", "error", "stale", "stopped")
SCAN_BEAMS_MAX = 1024  # most ranges in one Scan

_CRC_HEAD = b',"crc":"'
_CRC_TAIL = b'"}'
_TRAILER_LEN = len(_CRC_HEAD) + 8 + len(_CRC_TAIL)
_SEALED = b"%b" + _CRC_HEAD + b"%08x" + _CRC_TAIL  # (body without its "}", CRC-32 of it)
_JSON = _codec._JSON
_DECODER = json.JSONDecoder()  # json.loads' own


# --------------------------------------------------------------------------- JSON envelope


def _check_hex(n: int) -> bytes:
    return b"%08x" % n


def seal(body: bytes) -> bytes:
    """Append the CRC trailer to a compact, non-empty JSON object ``body`` and return it.

    The layout of :meth:`Message.encode`; public so that tests and tools can build payloads
    of any content that pass the integrity check and reach validation.
    """
    if len(body) < 3 or body[:1] != b"{" or body[-1:] != b"}":
        raise EncodeError("body must be a non-empty JSON object")
    prefix = body[:-1]
    return _SEALED % (prefix, zlib.crc32(prefix))


def _bytes(data: Any) -> bytes:
    """``data`` as bytes (bytes, bytearray, memoryview or zenoh.ZBytes), its size checked."""
    if type(data) is not bytes:
        if isinstance(data, bytearray | memoryview):
            data = bytes(data)
        elif hasattr(data, "to_bytes") and callable(data.to_bytes):  # zenoh.ZBytes
            data = data.to_bytes()
            if type(data) is not bytes:
                raise MalformedError("payload is not bytes")
        else:
            raise MalformedError(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD:
        raise OversizeError(f"payload of {len(data)} bytes is larger than {MAX_PAYLOAD}")
    return data


def _unseal(data: Any) -> dict[str, Any]:
    """Check size and integrity and parse the JSON object; the ``crc`` member is removed."""
    data = _bytes(data)
    n = len(data)
    if n < _TRAILER_LEN + 1 or not data.endswith(_CRC_TAIL):
        raise MalformedError("payload is truncated or has no integrity trailer")
    cut = n - _TRAILER_LEN
    if data[cut : cut + len(_CRC_HEAD)] != _CRC_HEAD:
        raise MalformedError("payload has no integrity trailer")
    if data[cut + len(_CRC_HEAD) : n - len(_CRC_TAIL)] != _check_hex(zlib.crc32(data[:cut])):
        raise IntegrityError("CRC-32 mismatch: the payload is corrupted")
    if data[0] != 0x7B:  # docs/wire-format.md: a JSON frame begins with "{" (no whitespace)
        raise MalformedError("payload is neither a binary frame nor a JSON object")
    try:
        if data[1]:
            # json.loads' own steps for bytes that open with "{" then a non-NUL byte (UTF-8 to
            # its encoding detection, no leading whitespace) at half its cost. The payload
            # ends with "}", so a document that ends early means extra data: json.loads then
            # raises its own error.
            text = data.decode("utf-8", "surrogatepass")
            obj, end = _DECODER.raw_decode(text)
            if end != len(text):
                obj = json.loads(data)
        else:
            obj = json.loads(data)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, digits
        raise MalformedError(f"payload is not valid JSON: {exc}") from None
    if type(obj) is not dict:
        raise MalformedError("payload is not a JSON object")
    obj.pop("crc", None)
    return obj


def _kind_of(obj: dict[str, Any]) -> type[Message]:
    v = obj.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise VersionError(f"schema version {v!r} is not {SCHEMA_VERSION}")
    kind = obj.get("kind")
    cls = _REGISTRY.get(kind) if type(kind) is str else None
    if cls is None:
        raise UnknownKindError(f"unknown message kind {kind!r}")
    return cls


class Message:
    """Base of every message: ``encode() -> bytes`` and ``decode(bytes) -> Self``.

    A subclass is declared with :func:`message`: a frozen slotted dataclass whose every field
    names its type. ``to_obj`` and ``_from_obj`` here are the reference definitions, over the
    declared fields (``_FIELDS``: name, JSON name, type); :func:`protocol.codec.compile_kind`
    replaces them in each subclass by compiled equivalents.
    """

    __slots__ = ()
    KIND: ClassVar[str]
    _FIELDS: ClassVar[tuple[tuple[str, str, FieldType], ...]]  # (field, JSON name, type)
    _KEYS: ClassVar[frozenset[str]]
    # the binary layout's, set by protocol.codec (None: the kind travels as JSON)
    _BIN_ENCODE: ClassVar[Callable[[Any], bytes] | None] = None
    _BIN_DECODE: ClassVar[Callable[[bytes, int], Any] | None] = None
    _BIN_CODE: ClassVar[int | None] = None
    _BIN_TO_JSON: ClassVar[Callable[[Any], bytes] | None] = None  # of a decoded binary frame

    def to_obj(self) -> dict[str, Any]:
        """The wire object without the integrity trailer (``{"v", "kind", fields...}``)."""
        obj: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": self.KIND}
        for name, wire, t in self._FIELDS:
            value = getattr(self, name)
            obj[wire] = value if t.out is None else t.out(value)
        return obj

    def encode(self, check: bool = True) -> bytes:
        """The wire bytes: the kind's binary layout (:mod:`protocol.codec`) if it has one, else
        the JSON layout (:meth:`encode_json`). EncodeError if a field is invalid.

        ``check=False`` skips the validation (the per-tick path of a sender whose fields are
        finite by construction); a receiver validates every message anyway.
        """
        enc = self._BIN_ENCODE
        if enc is None:
            return self.encode_json(check)
        if check:
            try:
                self._from_obj(self.to_obj())  # the exact types and bounds of every field
            except ValidationError as exc:
                raise EncodeError(f"{self.KIND}: {exc}") from None
        return enc(self)

    def encode_json(self, check: bool = True) -> bytes:
        """Compact JSON bytes with the CRC trailer (the documented layout, SCHEMA_VERSION): what
        the MCAP log holds for every wire message. EncodeError if a field is invalid."""
        obj = self.to_obj()
        if check:
            try:
                self._from_obj(obj)
            except ValidationError as exc:
                raise EncodeError(f"{self.KIND}: {exc}") from None
        # seal() without its check of the body: a dict's JSON is a non-empty object.
        prefix = _JSON.encode(obj).encode()[:-1]
        return _SEALED % (prefix, zlib.crc32(prefix))

    @classmethod
    def _from_obj(cls, obj: dict[str, Any]) -> Self:
        """Validate the wire object (``crc`` removed) and build the message from it."""
        if obj.keys() != cls._KEYS:
            raise _codec.field_set_error(cls, obj)
        return cls(*[t.check(obj[wire], wire) for _, wire, t in cls._FIELDS])

    @classmethod
    def decode(cls, data: bytes) -> Self:
        """Decode and validate ``data`` (either layout) as this kind; a DecodeError subclass on
        any failure."""
        data = _bytes(data)
        if data[:2] == _BIN_MAGIC:
            return _codec.decode(data, cls)  # type: ignore[return-value]
        obj = _unseal(data)
        found = _kind_of(obj)
        if found is not cls:
            raise KindMismatchError(f"expected a {cls.KIND!r} message, got {found.KIND!r}")
        return cls._from_obj(obj)


_REGISTRY: dict[str, type[Message]] = {}


@dataclass_transform(frozen_default=True, field_specifiers=(field,))
def message(kind: str, code: int | None = None, joint: Callable[[Any], Any] | None = None):
    """Declare a message kind: the class becomes a frozen slotted dataclass, its layouts are
    compiled from its fields' types (:func:`protocol.codec.compile_kind`) and it is registered.

    ``code``: its binary kind code (never reused; None: the kind travels as JSON). ``joint``:
    a check across fields, run on the message after each field's own (it returns the message
    or raises ValidationError).
    """

    def declare(cls: type) -> type:
        if kind in _REGISTRY:
            raise TypeError(f"{cls.__name__}: kind {kind!r} is taken")
        cls.KIND = kind
        cls = dataclass(frozen=True, slots=True)(cls)
        _codec.compile_kind(cls, code)
        if joint is not None:
            from_fields, bin_decode = cls._from_obj, cls._BIN_DECODE
            cls._from_obj = staticmethod(lambda obj: joint(from_fields(obj)))
            if bin_decode is not None:
                cls._BIN_DECODE = staticmethod(lambda data, end: joint(bin_decode(data, end)))
            cls._JOINT = staticmethod(joint)
        _REGISTRY[kind] = cls
        return cls

    return declare


def json_form(data: bytes, msg: Message) -> bytes:
    """The documented JSON layout of ``msg``, decoded from ``data``: ``data`` itself if it came
    as JSON, else its transcoding (what the recorder logs for a binary frame), byte for byte
    ``msg.encode_json()``."""
    if data[:1] == b"{":
        return data
    to_json = msg._BIN_TO_JSON
    return msg.encode_json(check=False) if to_json is None else to_json(msg)


def decode(data: bytes) -> Message:
    """Decode any message (either layout), dispatching on its kind; a DecodeError subclass on
    any failure."""
    data = _bytes(data)
    if data[:2] == _BIN_MAGIC:
        return _codec.decode(data)
    obj = _unseal(data)
    return _kind_of(obj)._from_obj(obj)


# --------------------------------------------------------------------------- messages
# One declaration per field: its Python type, its wire type (protocol.fields), its default.


@message("tick", code=1)
class Tick(Message):
    """World -> agents, each control tick: the tick index, sim time and measured poses."""

    k: int = field(TICK)  # tick index
    t: float = field(TIME)  # [s] simulated time
    poses: Mapping[str, PoseRecord] = field(POSES)  # measured (possibly noisy), by robot id


@message("truth", code=2)
class GroundTruth(Message):
    """World -> recorder, each control tick: the true poses (the ``/world/poses`` contract)."""

    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    robots: Mapping[str, PoseRecord] = field(POSES)


@message("cmd", code=3)
class Command(Message):
    """Agent -> world: the unicycle command of robot ``src`` for tick ``k``."""

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    v: float = field(SPEED)  # [m/s]
    omega: float = field(RATE)  # [rad/s]


@message("peer", code=4)
class PeerState(Message):
    """Agent -> agents: what robot ``src`` believes its state is at tick ``k``."""

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    x: float = field(POS)  # [m]
    y: float = field(POS)  # [m]
    yaw: float = field(ANGLE)  # [rad]
    v: float = field(SPEED)  # [m/s]
    omega: float = field(RATE)  # [rad/s]


@message("leader", code=5)
class LeaderStateMsg(Message):
    """Leader -> followers: pose at ``t``, the (v, omega) it applies from ``t``, curvature."""

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    x: float = field(POS)  # [m]
    y: float = field(POS)  # [m]
    yaw: float = field(ANGLE)  # [rad]
    v: float = field(SPEED)  # [m/s]
    omega: float = field(RATE)  # [rad/s]
    curvature: float = field(CURVATURE)  # [1/m]


@message("group", code=6)
class GroupStateMsg(Message):
    """Leader -> followers and log: the formation as the leader hears it, and its speed for it.

    ``e_F`` is the formation error of eq 3 from the followers' reported poses (None until it
    has heard them all); the followers switch Fig. 2 on it. ``v_cap`` is the speed at which
    every member holds its slot within its wheels, ``v_slow`` the bound from the followers'
    reports, ``reason`` the binding one and ``factor`` the speed bound over eq 4's speed.
    """

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    e_F: float | None = field(optional(LENGTH))  # [m]
    v_cap: float = field(SPEED)  # [m/s]
    v_slow: float = field(SPEED)  # [m/s]
    reason: str = field(choice(GROUP_REASONS))
    factor: float = field(real(0.0, 1.0))  # [-]
    heard: int = field(COUNT)  # followers whose newest report is fresh


@message("status", code=7)
class AgentStatus(Message):
    """Agent -> recorder/launcher: mode, formation coordinates and errors, health counters.

    ``d``, ``l``, the errors and ``leader_age`` are None while the agent holds no leader state.
    """

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    mode: str = field(ID)  # the law's word: "ALIGN" | "OTR" | "SDR" | "STOP" | "LEAD" | ...
    d: float | None = field(optional(DIST))  # [m] offset to the leader's reference (eq 2)
    l: float | None = field(optional(DIST))  # noqa: E741  [m] spacing to the leader (eq 3)
    e_d: float | None = field(optional(DIST))  # [m] d - d_q
    e_l: float | None = field(optional(DIST))  # [m] l - l_q
    e_F: float | None = field(optional(LENGTH))  # [m] this follower's formation error (eq 14)
    leader_age: float | None = field(optional(TIME), None)  # [s] age of the leader state used
    degraded: str = field(choice(DEGRADED), "ok")
    received: int = field(COUNT, 0)  # messages delivered to the agent
    dropped: int = field(COUNT, 0)  # messages lost (fault model or transport)
    invalid: int = field(COUNT, 0)  # payloads that failed to decode
    safety_acts: int = field(COUNT, 0)  # ticks on which the safety layer changed the command
    compensation: bool = field(BOOL, False)  # the leader state was predicted forward by its age
    sent: int = field(COUNT, 0)  # messages the agent published
    rejected: int = field(COUNT, 0)  # valid messages its key's owner may not send (wire.py)
    # follower: the e(F) Fig. 2 switched on (E_F_SOURCES)
    e_F_source: str | None = field(optional(choice(E_F_SOURCES)), None)
    info: dict[str, float] = field(INFO, default_factory=dict)  # the law's numbers (Command.info)


@message("spec", code=8)
class FormationSpecMsg(Message):
    """The desired shape: the leader and each follower's slot (d_q, l_q) [m] (Sec. 2)."""

    t: float = field(TIME)  # [s]
    leader: str = field(ID)
    followers: dict[str, tuple[float, float]] = field(SLOTS)  # d_q > 0 right; l_q > 0


@message("fault", code=9)
class FaultEvent(Message):
    """An injected fault on link ``src -> dst`` at sim time ``t`` (``/faults/events``)."""

    t: float = field(TIME)  # [s]
    kind: str = field(ID)  # "drop", "burst", "partition", "duplicate", "corrupt", "kill", ...
    src: str = field(LINK_END)
    dst: str = field(LINK_END)
    detail: str = field(TEXT, "")


@message("event", code=10)
class WorldEvent(Message):
    """Something the world noticed at sim time ``t``: a contact, an unresponsive robot, ..."""

    t: float = field(TIME)  # [s]
    kind: str = field(ID)  # "contact", "unresponsive", "started", ...
    detail: str = field(TEXT, "")


@message("hello", code=11)
class Hello(Message):
    """Agent -> peers and recorder before tick 0, on its own keys: "my messages reach you".

    A process declares itself ready (its liveliness token) only once it has heard the hello
    of every peer it listens to, so no tick-0 message is lost to a route not yet set up. A
    request is answered by every agent that hears it, also mid-run: a restarted agent rejoins
    through the same handshake. The answer proves the round trip (and that the requester's
    subscriptions reached the peer).
    """

    src: str = field(ID)
    reply: bool = field(BOOL, False)  # False: a request ("answer me"); True: the answer to one


@message("progress", code=12)
class Progress(Message):
    """Recorder -> launcher, a few times a second: how far the run is, for the progress line.

    It spares the launcher every status of every tick.
    """

    t: float = field(TIME)  # [s] newest simulated time recorded
    e_F: float | None = field(optional(LENGTH))  # [m] newest e(F) of the ground truth
    modes: dict[str, str] = field(MODE_TABLE)  # each follower's newest mode


def _ranges_within_reach(m: Scan) -> Scan:
    """What joins Scan's fields, checked after each field's own: every range <= range_max."""
    if max(m.ranges) > m.range_max:
        raise ValidationError(f"a range is larger than range_max={m.range_max!r}")
    return m


# A scan (world -> one robot, on its own key) travels as JSON by choice: its ranges are checked
# against its own range_max (the joint check), which a column's fixed bounds do not express.
@message("scan", joint=_ranges_within_reach)
class Scan(Message):
    """World -> robot ``robot``, each control tick: its planar range scan (world.physics.scan).

    Beam i points at bearing ``angle_min + i * angle_increment`` [rad] in the robot frame
    (0 = heading, CCW +) and reads ``ranges[i]`` [m] from the robot's centre, in [0,
    range_max]; a beam with no return reads ``range_max``. A receiver checks the count and
    the angles against the robot's scanner in the scenario (protocol.wire.scan_verdict).
    """

    robot: str = field(ID)
    k: int = field(TICK)  # tick index of the tick it was measured at
    t: float = field(TIME)  # [s] simulated time of that tick
    angle_min: float = field(real(-math.pi - 1e-9, math.pi))  # [rad] first beam, robot frame
    angle_increment: float = field(real(0.0, 2.0 * math.pi))  # [rad] step between beams
    range_max: float = field(REACH)  # [m] reach; no return = range_max
    ranges: tuple[float, ...] = field(floats(SCAN_BEAMS_MAX, 0.0, DIST_MAX))  # [m] one per beam


@message("passage", code=13)
class PassageMsg(Message):
    """Leader -> log, each control tick of a sensed shape: the free width it senses across its
    path ahead and the shape's outer offset it holds for it (agents.passage, issue 23).

    ``left`` and ``right`` are the clearances either side of the path (right: the d > 0 side,
    eq 14), each capped at the scanner's range; ``width`` = left + right; ``offset`` the
    largest |d_q| of the shape in force.
    """

    src: str = field(ID)
    k: int = field(TICK)
    t: float = field(TIME)  # [s]
    width: float = field(LENGTH)  # [m]
    left: float = field(LENGTH)  # [m]
    right: float = field(LENGTH)  # [m]
    offset: float = field(LENGTH)  # [m]


MESSAGE_TYPES: tuple[type[Message], ...] = tuple(_REGISTRY.values())

"""What crosses the wire: one frozen dataclass per message kind and a versioned, validated codec.

After the mcap library's style: named layouts, a schema version in every payload, a typed
error hierarchy, and decoding that never trusts its input.

Two layouts (docs/wire-format.md). On the wire, a kind's binary layout (:mod:`protocol.codec`,
``encode``); a kind without one, and the MCAP log, use the JSON layout (``encode_json``).
:func:`decode` takes either, with the same validation.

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
import re
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Self

SCHEMA_VERSION = 1  # of the JSON layout; the binary layout's is protocol.codec.BINARY_VERSION
BINARY_MAGIC = b"FM"  # how a frame of the binary layout begins (protocol.codec)
_BIN_MAGIC = BINARY_MAGIC
MAX_PAYLOAD = 64 * 1024  # [bytes] largest payload accepted
MAX_ROBOTS = 1024  # largest number of robots in one message
ID_MAX_LEN = 64  # longest robot/run/process identifier
ID_PATTERN = r"[A-Za-z0-9_-]+"
TEXT_MAX_LEN = 1024  # longest free-text field (event details)

POS_MAX = 1.0e6  # [m] |x|, |y|
DIST_MAX = 1.0e7  # [m] |d|, |l|, errors, slot offsets
SPEED_MAX = 100.0  # [m/s] |v|
RATE_MAX = 100.0  # [rad/s] |omega|
ANGLE_MAX = 4.0 * math.pi  # [rad] |yaw| (wrapped to [-pi, pi) by senders; slack for rounding)
CURVATURE_MAX = 1.0e6  # [1/m] |curvature|
TIME_MAX = 1.0e9  # [s] simulated time, 0 <= t
TICK_MAX = 2**53  # largest tick index k
COUNT_MAX = 2**53  # largest counter

# the modes of the built-in laws; "LAW" stands for any other word of a law's own in a Progress
# (a status carries the law's word itself: an identifier)
MODES = ("ALIGN", "OTR", "SDR", "STOP", "LEAD", "WAIT", "DESAI", "GRADIENT", "LAW")
INFO_MAX = 16  # most numbers in a status's info (a law's Command.info)
INFO_KEY_MAX_LEN = 32  # longest key of a status's info
DEGRADED = ("ok", "stale", "slow", "stop")
# Which e(F) a follower's Fig. 2 switched on: the formation's, aggregated and published by the
# leader (GroupStateMsg), or its own pair's share (the fallback while it holds none fresh).
E_F_SOURCES = ("formation", "pair")

_ID_RE = re.compile(ID_PATTERN)
_CRC_HEAD = b',"crc":"'
_CRC_TAIL = b'"}'
_TRAILER_LEN = len(_CRC_HEAD) + 8 + len(_CRC_TAIL)
_SEALED = b"%b" + _CRC_HEAD + b"%08x" + _CRC_TAIL  # (body without its "}", CRC-32 of it)
_ENVELOPE = ("v", "kind")
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_DECODER = json.JSONDecoder()  # json.loads' own
# Fields whose names are the envelope's go on the wire under another name.
_WIRE_NAME = {"v": "speed", "kind": "event"}


# --------------------------------------------------------------------------- errors


class ProtocolError(Exception):
    """Base of every error of the protocol package."""


class EncodeError(ProtocolError, ValueError):
    """A message cannot be encoded: a field is out of its bounds, not finite, or of a wrong type."""


class DecodeError(ProtocolError):
    """Bytes that are not a valid message. The receiving loop counts and drops it."""


class MalformedError(DecodeError):
    """Not a JSON object of the wire layout: wrong type, truncated, not UTF-8 JSON, no trailer."""


class IntegrityError(DecodeError):
    """The CRC-32 does not match the payload: bytes were corrupted on the way."""


class OversizeError(DecodeError):
    """The payload is larger than MAX_PAYLOAD."""


class VersionError(DecodeError):
    """The payload's schema version is not SCHEMA_VERSION."""


class UnknownKindError(DecodeError):
    """The payload's kind is not a known message kind."""


class KindMismatchError(DecodeError):
    """A valid message of another kind than the one asked for (``Command.decode`` of a Tick)."""


class ValidationError(DecodeError):
    """A field is missing, unexpected, of a wrong type, not finite or out of its bounds."""


# --------------------------------------------------------------------------- field checks

Check = Callable[[Any, str], Any]


def _inline(check: Check, test: str, **consts: Any) -> Check:
    """Give ``check`` an inline fast path for the compiled decoders (:func:`_compile`).

    ``test`` is a Python expression in ``{x}`` (the value) and ``{name}`` for each of
    ``consts``; it must be true only for values that ``check`` accepts and returns unchanged.
    A decoder evaluates it in place of the call and calls ``check`` only when it is false: to
    convert the value (an int to float) or to raise the precise error.
    """
    check.inline = (test, consts)  # type: ignore[attr-defined]
    return check


def _real(lo: float, hi: float) -> Check:
    """A finite number in [lo, hi], returned as float (NaN and inf fail the comparison)."""

    def check(x: Any, name: str) -> float:
        t = type(x)
        if (t is float or t is int) and lo <= x <= hi:
            return float(x)
        if t is float or t is int:
            raise ValidationError(f"{name}={x!r} is not a finite number in [{lo:g}, {hi:g}]")
        raise ValidationError(f"{name} must be a number, got {t.__name__}")

    return _inline(check, "type({x}) is float and {lo} <= {x} <= {hi}", lo=lo, hi=hi)


def _integer(lo: int, hi: int) -> Check:
    def check(x: Any, name: str) -> int:
        if type(x) is int and lo <= x <= hi:
            return x
        if type(x) is int:
            raise ValidationError(f"{name}={x} is not in [{lo}, {hi}]")
        raise ValidationError(f"{name} must be an integer, got {type(x).__name__}")

    return _inline(check, "type({x}) is int and {lo} <= {x} <= {hi}", lo=lo, hi=hi)


def _optional(inner: Check) -> Check:
    def check(x: Any, name: str) -> Any:
        return None if x is None else inner(x, name)

    fast = getattr(inner, "inline", None)
    if fast is None:
        return check
    test, consts = fast
    return _inline(check, f"{{x}} is None or ({test})", **consts)


# Identifiers already validated: the same few ids come in every tick, and a set lookup costs a
# fraction of the regex. Bounded (emptied when full) so that hostile input cannot grow it.
_ID_CACHE_MAX = 4096
_known_ids: set[str] = set()


def _ident(x: Any, name: str) -> str:
    if type(x) is str and x in _known_ids:
        return x
    if type(x) is str and 0 < len(x) <= ID_MAX_LEN and _ID_RE.fullmatch(x) is not None:
        if len(_known_ids) >= _ID_CACHE_MAX:
            _known_ids.clear()
        _known_ids.add(x)
        return x
    raise ValidationError(f"{name} must be an identifier of 1 to {ID_MAX_LEN} [A-Za-z0-9_-]")


_inline(_ident, "type({x}) is str and {x} in {known}", known=_known_ids)


def _link_end(x: Any, name: str) -> str:
    """A fault event's src or dst: an identifier, or "*" for every robot."""
    if x == "*":
        return x
    return _ident(x, name)


def _text(x: Any, name: str) -> str:
    if type(x) is str and len(x) <= TEXT_MAX_LEN:
        return x
    raise ValidationError(f"{name} must be a string of at most {TEXT_MAX_LEN} characters")


_inline(_text, "type({x}) is str and len({x}) <= {n}", n=TEXT_MAX_LEN)


def _bool(x: Any, name: str) -> bool:
    if type(x) is bool:
        return x
    raise ValidationError(f"{name} must be true or false")


_inline(_bool, "type({x}) is bool")


def _choice(values: tuple[str, ...]) -> Check:
    allowed = frozenset(values)

    def check(x: Any, name: str) -> str:
        if type(x) is str and x in allowed:
            return x
        raise ValidationError(f"{name}={x!r} is not one of {', '.join(values)}")

    return _inline(check, "type({x}) is str and {x} in {allowed}", allowed=allowed)


_time = _real(0.0, TIME_MAX)
_tick = _integer(0, TICK_MAX)
_count = _integer(0, COUNT_MAX)
_pos = _real(-POS_MAX, POS_MAX)
_angle = _real(-ANGLE_MAX, ANGLE_MAX)
_speed = _real(-SPEED_MAX, SPEED_MAX)
_rate = _real(-RATE_MAX, RATE_MAX)
_dist = _real(-DIST_MAX, DIST_MAX)
_curv = _real(-CURVATURE_MAX, CURVATURE_MAX)


# --------------------------------------------------------------------------- records


@dataclass(frozen=True, slots=True)
class PoseRecord:
    """One robot's pose and velocity, as in the ``/world/poses`` contract."""

    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    v: float  # [m/s]
    omega: float  # [rad/s]


_POSE_KEYS = frozenset(("x", "y", "yaw", "v", "omega"))


def _slots_twin(cls: type) -> type:
    """A plain class with the slot layout of the frozen slotted dataclass ``cls``.

    An instance made on it, its slots set by plain assignment, then given ``cls`` as its class
    is the instance ``cls(...)`` would make (same type, equality and hash), at a third (5
    fields) to a fifth (17) of the cost of a frozen ``__init__``, which calls
    ``object.__setattr__`` per field. The decoders build their records and messages so, from
    values they have validated.
    """
    if "__post_init__" in cls.__dict__:
        raise TypeError(f"{cls.__name__}: a twin-built class must not need __post_init__")
    return type(f"_{cls.__name__}Slots", cls.__bases__, {"__slots__": cls.__slots__})


_PoseSlots = _slots_twin(PoseRecord)


def _poses(x: Any, name: str) -> dict[str, PoseRecord]:
    if type(x) is not dict:
        raise ValidationError(f"{name} must be an object of robot id -> pose")
    if len(x) > MAX_ROBOTS:
        raise ValidationError(f"{name} holds {len(x)} robots, more than {MAX_ROBOTS}")
    # The per-tick hot loop: the five number checks are inlined (see _real) and the record
    # is built on its slots twin; ints and out-of-bounds values take the checks' own path.
    known, new, pose_cls = _known_ids, object.__new__, PoseRecord
    pos, ang, spd, rat = POS_MAX, ANGLE_MAX, SPEED_MAX, RATE_MAX
    neg_pos, neg_ang, neg_spd, neg_rat = -pos, -ang, -spd, -rat
    n_keys = len(_POSE_KEYS)
    out: dict[str, PoseRecord] = {}
    for rid, p in x.items():
        if type(rid) is not str or rid not in known:
            _ident(rid, f"{name} key")
        # Five entries and each of the five keys: exactly the keys, cheaper than comparing sets.
        if type(p) is not dict or len(p) != n_keys:
            raise ValidationError(f"{name}[{rid}] must have exactly x, y, yaw, v, omega")
        try:
            px = p["x"]
            py = p["y"]
            yaw = p["yaw"]
            v = p["v"]
            omega = p["omega"]
        except KeyError:
            raise ValidationError(f"{name}[{rid}] must have exactly x, y, yaw, v, omega") from None
        if not (
            type(px) is float
            and neg_pos <= px <= pos
            and type(py) is float
            and neg_pos <= py <= pos
            and type(yaw) is float
            and neg_ang <= yaw <= ang
            and type(v) is float
            and neg_spd <= v <= spd
            and type(omega) is float
            and neg_rat <= omega <= rat
        ):
            px, py = _pos(px, "x"), _pos(py, "y")
            yaw, v, omega = _angle(yaw, "yaw"), _speed(v, "v"), _rate(omega, "omega")
        rec = new(_PoseSlots)
        rec.x = px
        rec.y = py
        rec.yaw = yaw
        rec.v = v
        rec.omega = omega
        rec.__class__ = pose_cls
        out[rid] = rec
    return out


def _poses_out(poses: dict[str, PoseRecord]) -> dict[str, dict[str, float]]:
    return {
        rid: {"x": p.x, "y": p.y, "yaw": p.yaw, "v": p.v, "omega": p.omega}
        for rid, p in poses.items()
    }


_SLOT_KEYS = frozenset(("d_q", "l_q"))
_d_q = _real(-DIST_MAX, DIST_MAX)
_l_q = _real(math.ulp(0.0), DIST_MAX)  # l_q > 0


def _followers(x: Any, name: str) -> dict[str, tuple[float, float]]:
    if type(x) is not dict:
        raise ValidationError(f"{name} must be an object of robot id -> slot")
    if len(x) > MAX_ROBOTS:
        raise ValidationError(f"{name} holds {len(x)} robots, more than {MAX_ROBOTS}")
    out: dict[str, tuple[float, float]] = {}
    for rid, s in x.items():
        if type(rid) is not str or rid not in _known_ids:
            _ident(rid, f"{name} key")
        if type(s) is not dict or s.keys() != _SLOT_KEYS:
            raise ValidationError(f"{name}[{rid}] must be an object with exactly d_q, l_q")
        out[rid] = (_d_q(s["d_q"], "d_q"), _l_q(s["l_q"], "l_q"))
    return out


def _followers_out(followers: dict[str, tuple[float, float]]) -> dict[str, dict[str, float]]:
    return {rid: {"d_q": s[0], "l_q": s[1]} for rid, s in followers.items()}


# --------------------------------------------------------------------------- codec core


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
    try:
        if data[0] == 0x7B and data[1]:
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

    A subclass is a frozen slotted dataclass that names its wire ``KIND`` and a check per field
    in ``_CHECKS``; fields whose wire form is nested have an encoder in ``_OUT``. ``to_obj`` and
    ``_from_obj`` here are the reference definitions; :func:`_register` replaces them in each
    subclass by compiled equivalents (:func:`_compile`).
    """

    __slots__ = ()
    KIND: ClassVar[str]
    _CHECKS: ClassVar[dict[str, Check]]
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {}
    _KEYS: ClassVar[frozenset[str]]
    _WIRE: ClassVar[tuple[tuple[str, str, Check], ...]]  # (field, wire name, check)
    # the binary layout's, set by protocol.codec.layout (None: the kind travels as JSON)
    _BIN_ENCODE: ClassVar[Callable[[Any], bytes] | None] = None
    _BIN_DECODE: ClassVar[Callable[[bytes, int], Any] | None] = None
    _BIN_CODE: ClassVar[int | None] = None
    _BIN_TYPES: ClassVar[dict[str, Any]] = {}
    _BIN_TO_JSON: ClassVar[Callable[[Any], bytes] | None] = None  # of a decoded binary frame

    def to_obj(self) -> dict[str, Any]:
        """The wire object without the integrity trailer (``{"v", "kind", fields...}``)."""
        obj: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": self.KIND}
        out = self._OUT
        for name, wire, _ in self._WIRE:
            value = getattr(self, name)
            enc = out.get(name)
            obj[wire] = enc(value) if enc is not None else value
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
            raise _field_set_error(cls, obj)
        return cls(*[check(obj[wire], wire) for _, wire, check in cls._WIRE])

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


def _field_set_error(cls: type[Message], obj: dict[str, Any]) -> ValidationError:
    got = set(obj) - set(_ENVELOPE)
    want = cls._KEYS - set(_ENVELOPE)
    missing = ", ".join(sorted(want - got)) or "-"
    extra = ", ".join(sorted(str(k)[:32] for k in got - want)) or "-"
    return ValidationError(f"{cls.KIND}: missing fields: {missing}; unexpected: {extra}")


def _compile(cls: type[Message]) -> None:
    """Give ``cls`` straight-line ``to_obj`` and ``_from_obj``, as dataclasses does ``__init__``.

    They do what the reference definitions in :class:`Message` do, field by field in the same
    order with the same checks and errors, without their per-field loop and calls: a check
    with an inline fast path (:func:`_inline`) is evaluated in place, and the message is built
    on its slots twin (:func:`_slots_twin`). This is the per-tick path of every process.
    """
    ns: dict[str, Any] = {
        "cls": cls,
        "twin": _slots_twin(cls),
        "new": object.__new__,
        "keys": cls._KEYS,
        "field_set_error": _field_set_error,
    }
    wire_obj = [f"'v': {SCHEMA_VERSION!r}", f"'kind': {cls.KIND!r}"]
    decode = [
        "def _from_obj(obj):",
        "    if obj.keys() != keys:",
        "        raise field_set_error(cls, obj)",
    ]
    for i, (name, wire, check) in enumerate(cls._WIRE):
        enc = cls._OUT.get(name)
        if enc is None:
            wire_obj.append(f"{wire!r}: self.{name}")
        else:
            ns[f"out_{i}"] = enc
            wire_obj.append(f"{wire!r}: out_{i}(self.{name})")
        ns[f"check_{i}"] = check
        decode.append(f"    x{i} = obj[{wire!r}]")
        fast = getattr(check, "inline", None)
        if fast is None:
            decode.append(f"    x{i} = check_{i}(x{i}, {wire!r})")
        else:
            test, consts = fast
            local = {c: f"{c}_{i}" for c in consts}
            ns.update({local[c]: value for c, value in consts.items()})
            decode.append(f"    if not ({test.format(x=f'x{i}', **local)}):")
            decode.append(f"        x{i} = check_{i}(x{i}, {wire!r})")
    decode.append("    m = new(twin)")
    decode += [f"    m.{name} = x{i}" for i, (name, _, _) in enumerate(cls._WIRE)]
    decode += ["    m.__class__ = cls", "    return m"]
    encode = ["def to_obj(self):", f"    return {{{', '.join(wire_obj)}}}"]
    exec("\n".join(encode + decode), ns)  # the source is built above from field names only
    to_obj, from_obj = ns["to_obj"], ns["_from_obj"]
    to_obj.__qualname__ = f"{cls.__qualname__}.to_obj"
    from_obj.__qualname__ = f"{cls.__qualname__}._from_obj"
    cls.to_obj = to_obj  # type: ignore[method-assign]
    cls._from_obj = staticmethod(from_obj)  # type: ignore[method-assign, assignment]


_REGISTRY: dict[str, type[Message]] = {}


def _register(cls: type[Message]) -> type[Message]:
    names = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    if names != tuple(cls._CHECKS):
        raise TypeError(f"{cls.__name__}: _CHECKS must list the fields in order")
    cls._WIRE = tuple((n, _WIRE_NAME.get(n, n), cls._CHECKS[n]) for n in names)
    cls._KEYS = frozenset(w for _, w, _ in cls._WIRE) | {"v", "kind"}
    _compile(cls)
    _REGISTRY[cls.KIND] = cls
    return cls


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


@_register
@dataclass(frozen=True, slots=True)
class Tick(Message):
    """World -> agents, each control tick: the tick index, sim time and measured poses."""

    KIND: ClassVar[str] = "tick"
    k: int  # tick index
    t: float  # [s] simulated time
    poses: Mapping[str, PoseRecord]  # measured (possibly noisy) poses by robot id
    _CHECKS: ClassVar[dict[str, Check]] = {"k": _tick, "t": _time, "poses": _poses}
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {"poses": _poses_out}


@_register
@dataclass(frozen=True, slots=True)
class GroundTruth(Message):
    """World -> recorder, each control tick: the true poses (the ``/world/poses`` contract)."""

    KIND: ClassVar[str] = "truth"
    k: int
    t: float  # [s]
    robots: Mapping[str, PoseRecord]
    _CHECKS: ClassVar[dict[str, Check]] = {"k": _tick, "t": _time, "robots": _poses}
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {"robots": _poses_out}


@_register
@dataclass(frozen=True, slots=True)
class Command(Message):
    """Agent -> world: the unicycle command of robot ``src`` for tick ``k``."""

    KIND: ClassVar[str] = "cmd"
    src: str
    k: int
    t: float  # [s]
    v: float  # [m/s]
    omega: float  # [rad/s]
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "v": _speed,
        "omega": _rate,
    }


@_register
@dataclass(frozen=True, slots=True)
class PeerState(Message):
    """Agent -> agents: what robot ``src`` believes its state is at tick ``k``."""

    KIND: ClassVar[str] = "peer"
    src: str
    k: int
    t: float  # [s]
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    v: float  # [m/s]
    omega: float  # [rad/s]
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "x": _pos,
        "y": _pos,
        "yaw": _angle,
        "v": _speed,
        "omega": _rate,
    }


@_register
@dataclass(frozen=True, slots=True)
class LeaderStateMsg(Message):
    """Leader -> followers: pose at ``t``, the (v, omega) it applies from ``t``, curvature."""

    KIND: ClassVar[str] = "leader"
    src: str
    k: int
    t: float  # [s]
    x: float  # [m]
    y: float  # [m]
    yaw: float  # [rad]
    v: float  # [m/s]
    omega: float  # [rad/s]
    curvature: float  # [1/m]
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "x": _pos,
        "y": _pos,
        "yaw": _angle,
        "v": _speed,
        "omega": _rate,
        "curvature": _curv,
    }


_opt_dist = _optional(_dist)
_mode = _choice(MODES)


def _info(x: Any, name: str) -> dict[str, float]:
    """A law's numbers to log: at most INFO_MAX keys, each an identifier of at most
    INFO_KEY_MAX_LEN characters, each value a finite number (as a float)."""
    if type(x) is not dict:
        raise ValidationError(f"{name} must be an object of key -> number")
    if len(x) > INFO_MAX:
        raise ValidationError(f"{name} holds {len(x)} keys, more than {INFO_MAX}")
    out = {}
    for key, v in x.items():
        if (
            type(key) is not str
            or not 0 < len(key) <= INFO_KEY_MAX_LEN
            or not _ID_RE.fullmatch(key)
        ):
            raise ValidationError(
                f"{name} keys must be identifiers of 1 to {INFO_KEY_MAX_LEN} [A-Za-z0-9_-]"
            )
        if type(v) not in (int, float) or not math.isfinite(v):
            raise ValidationError(f"{name}[{key}] must be a finite number")
        out[key] = float(v)
    return out


# why a leader bounds its speed (agents.trajectory.group_speed)
GROUP_REASONS = ("free", "limits", "lagging", "error", "stale", "stopped")


@_register
@dataclass(frozen=True, slots=True)
class GroupStateMsg(Message):
    """Leader -> followers and log: the formation as the leader hears it, and its speed for it.

    ``e_F`` is the formation error of eq 3 from the followers' reported poses (None until it
    has heard them all); the followers switch Fig. 2 on it. ``v_cap`` is the speed at which
    every member holds its slot within its wheels, ``v_slow`` the bound from the followers'
    reports, ``reason`` the binding one and ``factor`` the speed bound over eq 4's speed.
    """

    KIND: ClassVar[str] = "group"
    src: str
    k: int
    t: float  # [s]
    e_F: float | None  # [m]
    v_cap: float  # [m/s]
    v_slow: float  # [m/s]
    reason: str
    factor: float  # [-] in [0, 1]
    heard: int  # followers whose newest report is fresh
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "e_F": _optional(_real(0.0, DIST_MAX)),
        "v_cap": _speed,
        "v_slow": _speed,
        "reason": _choice(GROUP_REASONS),
        "factor": _real(0.0, 1.0),
        "heard": _count,
    }


@_register
@dataclass(frozen=True, slots=True)
class AgentStatus(Message):
    """Agent -> recorder/launcher: mode, formation coordinates and errors, health counters.

    ``d``, ``l``, the errors and ``leader_age`` are None while the agent holds no leader state.
    """

    KIND: ClassVar[str] = "status"
    src: str
    k: int
    t: float  # [s]
    mode: str  # the law's word: "ALIGN" | "OTR" | "SDR" | "STOP" | "LEAD" | "WAIT" | ...
    d: float | None  # [m] offset to the leader's reference trajectory (eq 2)
    l: float | None  # noqa: E741  [m] spacing distance to the leader (eq 3)
    e_d: float | None  # [m] d - d_q
    e_l: float | None  # [m] l - l_q
    e_F: float | None  # [m] this follower's formation error (eq 14)
    leader_age: float | None = None  # [s] age of the leader state used
    degraded: str = "ok"  # "ok" | "stale" | "slow" | "stop"
    received: int = 0  # messages delivered to the agent
    dropped: int = 0  # messages lost (fault model or transport)
    invalid: int = 0  # payloads that failed to decode
    safety_acts: int = 0  # ticks on which the safety layer changed the command
    compensation: bool = False  # the leader state was predicted forward by its age
    sent: int = 0  # messages the agent published
    rejected: int = 0  # valid messages its key's owner may not send (protocol.wire)
    e_F_source: str | None = None  # follower: the e(F) Fig. 2 switched on (E_F_SOURCES)
    info: dict[str, float] = field(default_factory=dict)  # the law's numbers (Command.info)
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "mode": _ident,  # the law's word (Command.mode): a built-in's of MODES, or its own
        "d": _opt_dist,
        "l": _opt_dist,
        "e_d": _opt_dist,
        "e_l": _opt_dist,
        "e_F": _optional(_real(0.0, DIST_MAX)),
        "leader_age": _optional(_time),
        "degraded": _choice(DEGRADED),
        "received": _count,
        "dropped": _count,
        "invalid": _count,
        "safety_acts": _count,
        "compensation": _bool,
        "sent": _count,
        "rejected": _count,
        "e_F_source": _optional(_choice(E_F_SOURCES)),
        "info": _info,
    }
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {"info": dict}


@_register
@dataclass(frozen=True, slots=True)
class FormationSpecMsg(Message):
    """The desired shape: the leader and each follower's slot (d_q, l_q) [m] (Sec. 2)."""

    KIND: ClassVar[str] = "spec"
    t: float  # [s]
    leader: str
    followers: dict[str, tuple[float, float]]  # id -> (d_q, l_q); d_q > 0 right; l_q > 0
    _CHECKS: ClassVar[dict[str, Check]] = {"t": _time, "leader": _ident, "followers": _followers}
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {"followers": _followers_out}


_event_kind = _ident  # short machine-readable names: "drop", "burst", "contact", ...


@_register
@dataclass(frozen=True, slots=True)
class FaultEvent(Message):
    """An injected fault on link ``src -> dst`` at sim time ``t`` (``/faults/events``)."""

    KIND: ClassVar[str] = "fault"
    t: float  # [s]
    kind: str  # "drop", "burst", "partition", "duplicate", "corrupt", "reorder", "kill", ...
    src: str
    dst: str
    detail: str = ""
    _CHECKS: ClassVar[dict[str, Check]] = {
        "t": _time,
        "kind": _event_kind,
        "src": _link_end,
        "dst": _link_end,
        "detail": _text,
    }


@_register
@dataclass(frozen=True, slots=True)
class WorldEvent(Message):
    """Something the world noticed at sim time ``t``: a contact, an unresponsive robot, ..."""

    KIND: ClassVar[str] = "event"
    t: float  # [s]
    kind: str  # "contact", "unresponsive", "started", ...
    detail: str = ""
    _CHECKS: ClassVar[dict[str, Check]] = {"t": _time, "kind": _event_kind, "detail": _text}


@_register
@dataclass(frozen=True, slots=True)
class Hello(Message):
    """Agent -> peers and recorder before tick 0, on its own keys: "my messages reach you".

    A process declares itself ready (its liveliness token) only once it has heard the hello
    of every peer it listens to, so no tick-0 message is lost to a route not yet set up. A
    request is answered by every agent that hears it, also mid-run: a restarted agent rejoins
    through the same handshake. The answer proves the round trip (and that the requester's
    subscriptions reached the peer).
    """

    KIND: ClassVar[str] = "hello"
    src: str
    reply: bool = False  # False: a request ("answer me"); True: the answer to one
    _CHECKS: ClassVar[dict[str, Check]] = {"src": _ident, "reply": _bool}


def _modes(x: Any, name: str) -> dict[str, str]:
    if type(x) is not dict:
        raise ValidationError(f"{name} must be an object of robot id -> mode")
    if len(x) > MAX_ROBOTS:
        raise ValidationError(f"{name} holds {len(x)} robots, more than {MAX_ROBOTS}")
    for rid, m in x.items():
        _ident(rid, f"{name} key")
        _mode(m, f"{name}[{rid}]")
    return dict(x)


@_register
@dataclass(frozen=True, slots=True)
class Progress(Message):
    """Recorder -> launcher, a few times a second: how far the run is, for the progress line.

    It spares the launcher every status of every tick.
    """

    KIND: ClassVar[str] = "progress"
    t: float  # [s] newest simulated time recorded
    e_F: float | None  # [m] newest e(F) from the ground truth (None before the first)
    modes: dict[str, str]  # each follower's newest mode
    _CHECKS: ClassVar[dict[str, Check]] = {
        "t": _time,
        "e_F": _optional(_real(0.0, DIST_MAX)),
        "modes": _modes,
    }


SCAN_BEAMS_MAX = 1024  # most ranges in one Scan


def _ranges(x: Any, name: str) -> tuple[float, ...]:
    """1 to SCAN_BEAMS_MAX finite ranges >= 0 [m] (each <= range_max: checked by Scan)."""
    if type(x) is not list and type(x) is not tuple:
        raise ValidationError(f"{name} must be an array of ranges")
    n = len(x)
    if not 0 < n <= SCAN_BEAMS_MAX:
        raise ValidationError(f"{name} holds {n} ranges, not 1 to {SCAN_BEAMS_MAX}")
    hi = DIST_MAX
    # the common case in C loops: all floats, within bounds, and finite (a NaN escapes min and
    # max but not the sum); anything else is looked at element by element
    if all(type(r) is float for r in x) and 0.0 <= min(x) and max(x) <= hi:
        if math.isfinite(sum(x)):
            return tuple(x)
    for r in x:
        t = type(r)
        if not ((t is float or t is int) and 0.0 <= r <= hi):
            raise ValidationError(f"{name} holds {r!r}, not a finite range in [0, {hi:g}]")
    return tuple(float(r) for r in x)


@_register
@dataclass(frozen=True, slots=True)
class Scan(Message):
    """World -> robot ``robot``, each control tick: its planar range scan (world.physics.scan).

    Beam i points at bearing ``angle_min + i * angle_increment`` [rad] in the robot frame
    (0 = heading, CCW +) and reads ``ranges[i]`` [m] from the robot's centre, in [0,
    range_max]; a beam with no return reads ``range_max``. A receiver checks the count and
    the angles against the robot's scanner in the scenario (protocol.wire.scan_verdict).
    """

    KIND: ClassVar[str] = "scan"
    robot: str
    k: int  # tick index of the tick it was measured at
    t: float  # [s] simulated time of that tick
    angle_min: float  # [rad] bearing of the first beam, robot frame
    angle_increment: float  # [rad] bearing step between beams
    range_max: float  # [m] reach; no return = range_max
    ranges: tuple[float, ...]  # [m] one per beam, each in [0, range_max]
    _CHECKS: ClassVar[dict[str, Check]] = {
        "robot": _ident,
        "k": _tick,
        "t": _time,
        "angle_min": _real(-math.pi - 1e-9, math.pi),
        "angle_increment": _real(0.0, 2.0 * math.pi),
        "range_max": _real(math.ulp(0.0), DIST_MAX),
        "ranges": _ranges,
    }
    _OUT: ClassVar[dict[str, Callable[[Any], Any]]] = {"ranges": list}


def _scan_joint(m: Scan) -> Scan:
    """What joins Scan's fields, checked after each field's own: every range <= range_max."""
    if max(m.ranges) > m.range_max:
        raise ValidationError(f"a range is larger than range_max={m.range_max!r}")
    return m


def _scan_from_obj(obj: dict[str, Any], _fields=Scan._from_obj) -> Scan:
    """Scan's compiled field checks, then its joint check (:func:`_scan_joint`)."""
    return _scan_joint(_fields(obj))


Scan._from_obj = staticmethod(_scan_from_obj)  # type: ignore[method-assign, assignment]
Scan._JOINT = staticmethod(_scan_joint)  # type: ignore[attr-defined]


@_register
@dataclass(frozen=True, slots=True)
class PassageMsg(Message):
    """Leader -> log, each control tick of a sensed shape: the free width it senses across its
    path ahead and the shape's outer offset it holds for it (agents.passage, issue 23).

    ``left`` and ``right`` are the clearances either side of the path (right: the d > 0 side,
    eq 14), each capped at the scanner's range; ``width`` = left + right; ``offset`` the
    largest |d_q| of the shape in force.
    """

    KIND: ClassVar[str] = "passage"
    src: str
    k: int
    t: float  # [s]
    width: float  # [m]
    left: float  # [m]
    right: float  # [m]
    offset: float  # [m]
    _CHECKS: ClassVar[dict[str, Check]] = {
        "src": _ident,
        "k": _tick,
        "t": _time,
        "width": _real(0.0, DIST_MAX),
        "left": _real(0.0, DIST_MAX),
        "right": _real(0.0, DIST_MAX),
        "offset": _real(0.0, DIST_MAX),
    }


MESSAGE_TYPES: tuple[type[Message], ...] = tuple(_REGISTRY.values())

# The binary layouts (protocol.codec) of the kinds above; a kind without one travels as JSON.
# (Imported last: codec reads the classes above. Imported first, codec imports this module.)
from formation.protocol import codec as _codec  # noqa: E402

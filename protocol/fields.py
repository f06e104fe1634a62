"""The vocabulary of the messages' fields: limits, errors, and one type per kind of field.

A message of :mod:`protocol.messages` declares each of its fields once, with a type from here:
``v: float = field(SPEED)``. The type is all the codec (:mod:`protocol.codec`) needs of it:

- its **check**: what a decoder of either layout accepts and returns (finite numbers within
  physical bounds, identifiers, bounded strings and collections; an int in a float field comes
  back as a float); a failure is a :class:`ValidationError` that names the field;
- its **inline test**, the compiled decoders' fast path: an expression that is true only for a
  value that the check accepts and returns unchanged (the check runs only when it is false);
- its **JSON form** (``out``: the wire object of a nested value; None: the value itself);
- its **binary form** (``form``, laid out by :mod:`protocol.codec`, docs/wire-format.md).

Imports nothing of the package: the errors and limits here are re-exported by
:mod:`protocol.messages`, where users name them.
"""

from __future__ import annotations

import linecache
import math
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, fields
from dataclasses import field as _dc_field
from typing import Any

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


# --------------------------------------------------------------------------- generated code

SOURCES: dict[str, str] = {}  # what generate() compiled, by its name (codec --show prints it)


def generate(name: str, source: str, namespace: dict[str, Any]) -> dict[str, Any]:
    """Run ``source`` (functions built from declarations, never from input) in ``namespace``.

    Its lines go to ``linecache`` under ``<name>`` so that a traceback shows them, and to
    :data:`SOURCES`, from which ``python -m formation.protocol.codec --show KIND`` prints them.
    """
    filename = f"<{name}>"
    SOURCES[name] = source
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    exec(compile(source, filename, "exec"), namespace)  # noqa: S102
    return namespace


def slots_twin(cls: type) -> type:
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


# --------------------------------------------------------------------------- field types

Check = Callable[[Any, str], Any]


@dataclass(frozen=True, eq=False, slots=True)
class FieldType:
    """How a field is checked, written as JSON and laid out in a binary frame.

    ``form`` names the binary layout (docs/wire-format.md): ``real`` f64, ``int`` i64, ``bool``
    u8, ``choice`` u8 index, ``opt_real`` f64 and a mask bit, ``opt_choice`` u8 (255: none),
    ``id``, ``link_end``, ``text``, ``table``, ``modes``, ``floats``; "" for a type with no
    binary layout (its kind travels as JSON).
    """

    name: str  # as a declaration names it, e.g. "real(-100.0, 100.0)"
    form: str
    check: Check
    inline: Callable[[str], str] | None = None  # the fast-path test of the value named x
    names: Mapping[str, Any] = _dc_field(default_factory=dict)  # globals the test reads
    out: Callable[[Any], Any] | None = None  # the JSON wire object of a nested value
    lo: Any = None  # a number's bounds
    hi: Any = None
    values: tuple[str, ...] = ()  # a choice's values, in wire order (the u8 index)
    limit: int = 0  # a float array's longest length, a map's most keys
    key_len: int = 0  # a map's longest key
    columns: tuple[tuple[str, FieldType], ...] = ()  # a table's row: (JSON key, type)
    record: type | None = None  # a table's row class (None: a tuple)

    def __repr__(self) -> str:
        return self.name


def field(type_: FieldType, default: Any = MISSING, *, default_factory: Any = MISSING) -> Any:
    """A message's (or a record's) field of type ``type_``: its one declaration."""
    if not isinstance(type_, FieldType):
        raise TypeError(f"a field's type is a FieldType, got {type_!r}")
    return _dc_field(default=default, default_factory=default_factory, metadata={"type": type_})


def field_types(cls: type) -> tuple[tuple[str, FieldType], ...]:
    """(name, type) of each field of the dataclass ``cls``, in order."""
    out = []
    for f in fields(cls):  # type: ignore[arg-type]
        t = f.metadata.get("type")
        if t is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with field(TYPE)")
        out.append((f.name, t))
    return tuple(out)


def real(lo: float, hi: float) -> FieldType:
    """A finite number in [lo, hi], returned as float (NaN and inf fail the comparison)."""

    def check(x: Any, name: str) -> float:
        t = type(x)
        if (t is float or t is int) and lo <= x <= hi:
            return float(x)
        if t is float or t is int:
            raise ValidationError(f"{name}={x!r} is not a finite number in [{lo:g}, {hi:g}]")
        raise ValidationError(f"{name} must be a number, got {t.__name__}")

    lo, hi = float(lo), float(hi)
    return FieldType(
        f"real({lo!r}, {hi!r})", "real", check,
        lambda x: f"type({x}) is float and {lo!r} <= {x} <= {hi!r}", lo=lo, hi=hi,
    )  # fmt: skip


def integer(lo: int, hi: int) -> FieldType:
    """An integer in [lo, hi] (not a bool, not a float)."""

    def check(x: Any, name: str) -> int:
        if type(x) is int and lo <= x <= hi:
            return x
        if type(x) is int:
            raise ValidationError(f"{name}={x} is not in [{lo}, {hi}]")
        raise ValidationError(f"{name} must be an integer, got {type(x).__name__}")

    return FieldType(
        f"integer({lo}, {hi})", "int", check,
        lambda x: f"type({x}) is int and {lo} <= {x} <= {hi}", lo=lo, hi=hi,
    )  # fmt: skip


def choice(values: tuple[str, ...]) -> FieldType:
    """One of ``values`` (JSON: the string; binary: its index, u8)."""
    values = tuple(values)
    if not 0 < len(values) < 255:
        raise ValueError("a choice has 1 to 254 values")
    allowed = frozenset(values)
    literal = "{" + ", ".join(map(repr, values)) + "}"  # compiled to a frozenset constant

    def check(x: Any, name: str) -> str:
        if type(x) is str and x in allowed:
            return x
        raise ValidationError(f"{name}={x!r} is not one of {', '.join(values)}")

    inline = lambda x: f"type({x}) is str and {x} in {literal}"  # noqa: E731
    return FieldType(f"choice({values!r})", "choice", check, inline, values=values)


def optional(inner: FieldType) -> FieldType:
    """``inner`` or None (JSON null); a binary layout for a real (a bit of the frame's mask) and
    a choice (index 255)."""
    check_inner = inner.check

    def check(x: Any, name: str) -> Any:
        return None if x is None else check_inner(x, name)

    form = {"real": "opt_real", "choice": "opt_choice"}.get(inner.form, "")
    test = inner.inline
    return FieldType(
        f"optional({inner.name})", form, check,
        None if test is None else (lambda x: f"{x} is None or ({test(x)})"),
        inner.names, inner.out, inner.lo, inner.hi, inner.values,
    )  # fmt: skip


# Identifiers already validated: the same few ids come in every tick, and a set lookup costs a
# fraction of the regex. Bounded (emptied when full) so that hostile input cannot grow it.
_ID_CACHE_MAX = 4096
_known_ids: set[str] = set()
_ID_RE = re.compile(ID_PATTERN)


def ident(x: Any, name: str) -> str:
    """An identifier: 1 to ID_MAX_LEN characters of [A-Za-z0-9_-]."""
    if type(x) is str and x in _known_ids:
        return x
    if type(x) is str and 0 < len(x) <= ID_MAX_LEN and _ID_RE.fullmatch(x) is not None:
        if len(_known_ids) >= _ID_CACHE_MAX:
            _known_ids.clear()
        _known_ids.add(x)
        return x
    raise ValidationError(f"{name} must be an identifier of 1 to {ID_MAX_LEN} [A-Za-z0-9_-]")


def _link_end(x: Any, name: str) -> str:
    if x == "*":
        return x
    return ident(x, name)


def _text(x: Any, name: str) -> str:
    if type(x) is str and len(x) <= TEXT_MAX_LEN:
        return x
    raise ValidationError(f"{name} must be a string of at most {TEXT_MAX_LEN} characters")


def _bool(x: Any, name: str) -> bool:
    if type(x) is bool:
        return x
    raise ValidationError(f"{name} must be true or false")


ID = FieldType(
    "ID", "id", ident, lambda x: f"type({x}) is str and {x} in known_ids", {"known_ids": _known_ids}
)
LINK_END = FieldType("LINK_END", "link_end", _link_end)  # a fault's src or dst: an id or "*"
TEXT = FieldType(
    "TEXT", "text", _text, lambda x: f"type({x}) is str and len({x}) <= {TEXT_MAX_LEN}"
)
BOOL = FieldType("BOOL", "bool", _bool, lambda x: f"type({x}) is bool")
TIME = real(0.0, TIME_MAX)  # [s] simulated time
TICK = integer(0, TICK_MAX)
COUNT = integer(0, COUNT_MAX)
POS = real(-POS_MAX, POS_MAX)  # [m]
ANGLE = real(-ANGLE_MAX, ANGLE_MAX)  # [rad]
SPEED = real(-SPEED_MAX, SPEED_MAX)  # [m/s]
RATE = real(-RATE_MAX, RATE_MAX)  # [rad/s]
DIST = real(-DIST_MAX, DIST_MAX)  # [m]
CURVATURE = real(-CURVATURE_MAX, CURVATURE_MAX)  # [1/m]
LENGTH = real(0.0, DIST_MAX)  # [m] >= 0
REACH = real(math.ulp(0.0), DIST_MAX)  # [m] > 0


def floats(limit: int, lo: float, hi: float) -> FieldType:
    """A tuple of 1 to ``limit`` finite numbers in [lo, hi] (JSON: an array; binary: u16 count,
    then the f64)."""
    lo, hi = float(lo), float(hi)

    def check(x: Any, name: str) -> tuple[float, ...]:
        if type(x) is not list and type(x) is not tuple:
            raise ValidationError(f"{name} must be an array of numbers")
        n = len(x)
        if not 0 < n <= limit:
            raise ValidationError(f"{name} holds {n} numbers, not 1 to {limit}")
        # the common case in C loops: all floats, within bounds, and finite (a NaN escapes min
        # and max but not the sum); anything else is looked at element by element
        if all(type(r) is float for r in x) and lo <= min(x) and max(x) <= hi:
            if math.isfinite(sum(x)):
                return tuple(x)
        for r in x:
            t = type(r)
            if not ((t is float or t is int) and lo <= r <= hi):
                raise ValidationError(
                    f"{name} holds {r!r}, not a finite number in [{lo:g}, {hi:g}]"
                )
        return tuple(float(r) for r in x)

    return FieldType(f"floats({limit}, {lo!r}, {hi!r})", "floats", check, out=list, lo=lo, hi=hi,
                     limit=limit)  # fmt: skip


FINITE = real(-sys.float_info.max, sys.float_info.max)  # any finite number


def numbers(limit: int, key_len: int) -> FieldType:
    """Name -> finite number (a float), at most ``limit`` names, each an identifier of at most
    ``key_len`` characters. JSON: ``{name: number}``; binary: a table's layout with one column
    (u16 count, u16 length + the names joined by ``,``, the f64)."""
    value = FINITE.check
    hi = sys.float_info.max

    def check(x: Any, name: str) -> dict[str, float]:
        if type(x) is not dict:
            raise ValidationError(f"{name} must be an object of name -> number")
        if len(x) > limit:
            raise ValidationError(f"{name} holds {len(x)} numbers, more than {limit}")
        out = {}
        for key, v in x.items():
            if type(key) is not str or not 0 < len(key) <= key_len or not _ID_RE.fullmatch(key):
                raise ValidationError(
                    f"{name} keys must be identifiers of 1 to {key_len} [A-Za-z0-9_-]"
                )
            out[key] = v if type(v) is float and -hi <= v <= hi else value(v, f"{name}[{key}]")
        return out

    return FieldType(f"numbers({limit}, {key_len})", "map", check, out=dict,
                     columns=(("", FINITE),), limit=limit, key_len=key_len)  # fmt: skip


# --------------------------------------------------------------------------- tables


def _map_head(x: Any, name: str, what: str) -> None:
    if type(x) is not dict:
        raise ValidationError(f"{name} must be an object of robot id -> {what}")
    if len(x) > MAX_ROBOTS:
        raise ValidationError(f"{name} holds {len(x)} robots, more than {MAX_ROBOTS}")


def table(name: str, row: str, record: type | None = None, **columns: FieldType) -> FieldType:
    """Robot id -> a row of numbers (at most MAX_ROBOTS rows). JSON: ``{id: {key: number}}``;
    binary: an ids block, then one f64 per column per row. A row is a ``record`` whose fields
    are the columns (``record`` declared with field(), its columns its fields) or a tuple.

    The JSON check is generated (the per-tick path of a JSON tick): each column's inline test
    in place, the record built on its slots twin (:func:`slots_twin`).
    """
    if record is not None:
        columns = dict(field_types(record))
    cols = tuple(columns.items())
    if not cols or any(t.form != "real" for _, t in cols):
        raise TypeError(f"{name}: a table's columns are reals")
    keys = ", ".join(k for k, _ in cols)
    ns: dict[str, Any] = {
        "head": _map_head, "ident": ident, "known_ids": _known_ids, "Invalid": ValidationError,
        "record": record, "new": object.__new__,
        "twin": None if record is None else slots_twin(record),
    }  # fmt: skip
    xs = [f"c{i}" for i in range(len(cols))]
    src = [
        "def check(x, name):",
        f"    head(x, name, {row!r})",
        "    out = {}",
        "    for rid, p in x.items():",
        "        if type(rid) is not str or rid not in known_ids:",
        "            ident(rid, f'{name} key')",
        f"        if type(p) is not dict or len(p) != {len(cols)}:",
        f"            raise Invalid(f'{{name}}[{{rid}}] must have exactly {keys}')",
        "        try:",
        *[f"            {c} = p[{k!r}]" for c, (k, _) in zip(xs, cols, strict=True)],
        "        except KeyError:",
        f"            raise Invalid(f'{{name}}[{{rid}}] must have exactly {keys}') from None",
        "        if not (",
        "            "
        + "\n            and ".join(t.inline(c) for c, (_, t) in zip(xs, cols, strict=True)),
        "        ):",
    ]
    for c, (k, t) in zip(xs, cols, strict=True):
        ns[f"check_{k}"] = t.check
        src.append(f"            {c} = check_{k}({c}, {k!r})")
    if record is None:
        src.append(f"        out[rid] = ({', '.join(xs)},)")
        row_out = ", ".join(f"{k!r}: s[{i}]" for i, (k, _) in enumerate(cols))
    else:
        src += ["        row = new(twin)"]
        src += [f"        row.{k} = {c}" for c, (k, _) in zip(xs, cols, strict=True)]
        src += ["        row.__class__ = record", "        out[rid] = row"]
        row_out = ", ".join(f"{k!r}: s.{k}" for k, _ in cols)
    src += [
        "    return out",
        "",
        "def out(x):",
        f"    return {{rid: {{{row_out}}} for rid, s in x.items()}}",
    ]
    generate(f"table {name}", "\n".join(src) + "\n", ns)
    return FieldType(name, "table", ns["check"], out=ns["out"], columns=cols, record=record)


def _modes(x: Any, name: str) -> dict[str, str]:
    _map_head(x, name, "mode")
    check = MODE.check
    for rid, m in x.items():
        ident(rid, f"{name} key")
        check(m, f"{name}[{rid}]")
    return dict(x)


MODE = choice(MODES)
MODE_TABLE = FieldType("MODE_TABLE", "modes", _modes, values=MODES)  # robot id -> mode


@dataclass(frozen=True, slots=True)
class PoseRecord:
    """One robot's pose and velocity, as in the ``/world/poses`` contract."""

    x: float = field(POS)  # [m]
    y: float = field(POS)  # [m]
    yaw: float = field(ANGLE)  # [rad]
    v: float = field(SPEED)  # [m/s]
    omega: float = field(RATE)  # [rad/s]


INFO = numbers(INFO_MAX, INFO_KEY_MAX_LEN)  # a law's numbers to log (Command.info)
POSES = table("POSES", "pose", PoseRecord)  # robot id -> PoseRecord: the /world/poses layout
SLOTS = table("SLOTS", "slot", d_q=DIST, l_q=REACH)  # robot id -> (d_q, l_q) [m], l_q > 0

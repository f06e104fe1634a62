"""The binary wire layout: fixed struct layouts per message kind, CRC-32 per frame (issue 22).

A message kind with a layout here is encoded by ``Message.encode`` in this layout; a kind
without one keeps the JSON layout of :mod:`protocol.messages` (the fallback), and both decode
through ``messages.decode``. The JSON layout stays the documented form of every message: the
recorder transcodes binary frames to it (``Message.encode_json``), so the MCAP log holds the
same JSON as before (``_BIN_TO_JSON``, compiled here too, writes it from a decoded frame
without the JSON encoder's object walk). Validation is that of the JSON decoder, field for
field, with the same bounds (read from each message's own ``_CHECKS``) and identifier rules.

Frame layout (``BINARY_VERSION`` 2; the JSON layout is ``SCHEMA_VERSION`` 1), little-endian::

    magic b"FM" | version u8 | kind code u8 | [mask u8] | scalars | variable parts | CRC-32 u32

- *scalars*, in field order, one ``struct`` record: ``FLOAT`` f64, ``INT`` i64, ``BOOL`` u8
  (0 or 1), ``choice(values)`` u8 (the index in ``values``), ``OPT_FLOAT`` f64 with its bit in
  the mask (bit i: the i-th optional field is present; absent: 0.0, None when decoded);
- *variable parts*, in field order: ``ID`` and ``LINK_END`` u8 length + ASCII; ``TEXT`` u16
  length + UTF-8; the tables ``POSES`` (x, y, yaw, v, omega), ``SLOTS`` (d_q, l_q) and
  ``MODES``: u16 count n, u16 length + the ids joined by ``,``, then n x width f64 (row per
  robot) or, for MODES, n u8 indices into ``messages.MODES``;
- the CRC-32 (zlib) of every byte before it.

A decode checks, in this order: bytes, size (<= MAX_PAYLOAD), magic, CRC (IntegrityError),
version (VersionError), kind code (UnknownKindError, KindMismatchError), lengths (exactly the
frame; MalformedError), then every field (ValidationError). A table's numbers are checked at
once: their sum is finite only if every one is, then each column's min and max against its
bounds (C loops over one tuple; numpy would cost every agent ~110 ms and ~15 MB of start,
measured). A tick's ids block, the same every tick, is parsed once (bounded cache). Poses
decode to a :class:`PoseTable`: the whole table is validated, but a PoseRecord is built only
for the robot a receiver reads (an agent reads its own).

Adding a layout for a new kind is one line in ``LAYOUTS`` below, its fields in dataclass order
with their wire types: e.g. ``layout(ScanMsg, 13, src=ID, k=INT, t=FLOAT, ranges=floats(1024))``
for a tuple of at most 1024 floats whose bounds are those of the message's own check. Codes are
never reused; changing a kind's layout means a new BINARY_VERSION.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

from formation.protocol import messages as m

MAGIC = m.BINARY_MAGIC
BINARY_VERSION = 3  # 3: the status's mode as an identifier and its info (a law's numbers)
_HEAD = struct.Struct("<2sBB")  # magic, version, kind code
_HEAD_LEN = _HEAD.size
_CRC = struct.Struct("<I")
_HH = struct.Struct("<HH")
MIN_FRAME = _HEAD_LEN + _CRC.size


# --------------------------------------------------------------------------- wire types


@dataclass(frozen=True, slots=True)
class WireType:
    """How a field travels: ``fmt`` a struct code of the scalar record, or a variable part."""

    name: str
    fmt: str = ""  # "" for a variable part
    values: tuple[str, ...] = ()  # a choice's values, in wire order
    width: int = 0  # a table's numbers per robot (0: a table of modes)
    limit: int = 0  # a float array's largest length


FLOAT = WireType("float", "d")
INT = WireType("int", "q")
BOOL = WireType("bool", "B")
OPT_FLOAT = WireType("opt_float", "d")
ID = WireType("id")
LINK_END = WireType("link_end")  # an identifier or "*"
TEXT = WireType("text")
POSES = WireType("poses", width=5)
SLOTS = WireType("slots", width=2)
MODES = WireType("modes", values=m.MODES)
INFO = WireType("info")  # a law's numbers: u8 count, then (key as an id, f64) pairs


def choice(values: tuple[str, ...]) -> WireType:
    """One of ``values`` as its index (u8)."""
    if not 0 < len(values) <= 256:
        raise ValueError("a choice has 1 to 256 values")
    return WireType("choice", "B", values=tuple(values))


def opt_choice(values: tuple[str, ...]) -> WireType:
    """One of ``values`` as its index (u8), or None as 255."""
    if not 0 < len(values) < 255:
        raise ValueError("an optional choice has 1 to 254 values")
    return WireType("opt_choice", "B", values=tuple(values))


def floats(limit: int) -> WireType:
    """A tuple of at most ``limit`` f64 (u16 count, then the numbers), bounds from the check."""
    return WireType("floats", limit=limit)


# --------------------------------------------------------------------------- poses


class PoseTable(Mapping):
    """Robot id -> PoseRecord, validated whole, each record built when it is read."""

    __slots__ = ("_ids", "_index", "_vals")

    def __init__(self, ids: tuple[str, ...], index: dict[str, int], vals: tuple[float, ...]):
        self._ids, self._index, self._vals = ids, index, vals

    def __getitem__(self, rid: str) -> m.PoseRecord:
        i = self._index[rid] * 5
        v = self._vals
        rec = _new(_PoseSlots)
        rec.x, rec.y, rec.yaw, rec.v, rec.omega = v[i], v[i + 1], v[i + 2], v[i + 3], v[i + 4]
        rec.__class__ = m.PoseRecord
        return rec

    def get(self, rid: str, default: Any = None) -> Any:
        return self[rid] if rid in self._index else default

    def __contains__(self, rid: object) -> bool:
        return rid in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self._ids)

    def __len__(self) -> int:
        return len(self._ids)

    def keys(self):  # a dict's keys view: set operations at C speed
        return self._index.keys()

    def __repr__(self) -> str:
        return repr(dict(self.items()))


_new = object.__new__
_PoseSlots = m._slots_twin(m.PoseRecord)


# --------------------------------------------------------------------------- reading parts

_IDS_RE = re.compile(
    rb"[A-Za-z0-9_-]{1,%d}(?:,[A-Za-z0-9_-]{1,%d})*" % (m.ID_MAX_LEN, m.ID_MAX_LEN)
)
_IDS_CACHE_MAX = 256
_ids_cache: dict[bytes, tuple[tuple[str, ...], dict[str, int]]] = {}
_F64: dict[int, struct.Struct] = {}


def _f64(n: int) -> struct.Struct:
    s = _F64.get(n)
    if s is None:
        s = struct.Struct(f"<{n}d")
        if len(_F64) < 4096:
            _F64[n] = s
    return s


def _truncated(name: str) -> m.MalformedError:
    return m.MalformedError(f"frame is truncated in {name}")


def _read_id(data: bytes, o: int, end: int, name: str) -> tuple[str, int]:
    if o >= end:
        raise _truncated(name)
    e = o + 1 + data[o]
    if e > end:
        raise _truncated(name)
    try:
        s = data[o + 1 : e].decode("ascii")
    except UnicodeDecodeError:
        raise m.ValidationError(f"{name} must be an identifier of [A-Za-z0-9_-]") from None
    return m._ident(s, name), e


def _read_link_end(data: bytes, o: int, end: int, name: str) -> tuple[str, int]:
    if o + 2 <= end and data[o] == 1 and data[o + 1] == 0x2A:  # "*"
        return "*", o + 2
    return _read_id(data, o, end, name)


def _read_text(data: bytes, o: int, end: int, name: str) -> tuple[str, int]:
    if o + 2 > end:
        raise _truncated(name)
    e = o + 2 + int.from_bytes(data[o : o + 2], "little")
    if e > end:
        raise _truncated(name)
    try:
        s = data[o + 2 : e].decode("utf-8", "surrogatepass")
    except UnicodeDecodeError:
        raise m.ValidationError(f"{name} is not UTF-8") from None
    return m._text(s, name), e


def _read_ids(data: bytes, o: int, end: int, name: str) -> tuple[tuple, dict, int, int]:
    """(ids, id -> row, count, offset after the block) of a table."""
    if o + 4 > end:
        raise _truncated(name)
    n, size = _HH.unpack_from(data, o)
    if n > m.MAX_ROBOTS:
        raise m.ValidationError(f"{name} holds {n} robots, more than {m.MAX_ROBOTS}")
    o += 4
    e = o + size
    if e > end:
        raise _truncated(name)
    block = data[o:e]
    known = _ids_cache.get(block)
    if known is None:
        if not block:
            known = ((), {})
        else:
            if _IDS_RE.fullmatch(block) is None:
                raise m.ValidationError(
                    f"{name} keys must be identifiers of 1 to {m.ID_MAX_LEN} [A-Za-z0-9_-]"
                )
            ids = tuple(block.decode("ascii").split(","))
            index = {rid: i for i, rid in enumerate(ids)}
            if len(index) != len(ids):
                raise m.ValidationError(f"{name} names a robot twice")
            known = (ids, index)
        if len(_ids_cache) >= _IDS_CACHE_MAX:
            _ids_cache.clear()
        _ids_cache[block] = known
    if len(known[0]) != n:
        raise m.MalformedError(f"{name}: {n} entries but {len(known[0])} ids")
    return known[0], known[1], n, e


def _read_numbers(
    data: bytes, o: int, end: int, count: int, columns: tuple, name: str
) -> tuple[tuple[float, ...], int]:
    """``count`` rows of len(columns) f64, each column (lo, hi, check, wire name) checked at
    once: the sum is finite only if every number is; then each column's min and max."""
    width = len(columns)
    e = o + 8 * width * count
    if e > end:
        raise _truncated(name)
    vals = _f64(width * count).unpack_from(data, o)
    if count:
        s = sum(vals)
        bad = s - s != 0.0  # NaN or inf somewhere
        if not bad:
            for c, (lo, hi, _, _) in enumerate(columns):
                col = vals[c::width] if width > 1 else vals
                if min(col) < lo or max(col) > hi:
                    bad = True
                    break
        if bad:  # the precise error of the first number out of its bounds
            for i, x in enumerate(vals):
                lo, hi, check, wire = columns[i % width]
                check(x, wire)
            raise m.ValidationError(f"{name}: a number is out of its bounds")  # not reached
    return vals, e


def _bounds(check: m.Check, name: str) -> tuple[float, float, m.Check, str]:
    consts = getattr(check, "inline", (None, {}))[1]
    if "lo" not in consts:
        raise TypeError(f"{name}: its check has no numeric bounds")
    return (consts["lo"], consts["hi"], check, name)


_POSE_COLS = (
    _bounds(m._pos, "x"),
    _bounds(m._pos, "y"),
    _bounds(m._angle, "yaw"),
    _bounds(m._speed, "v"),
    _bounds(m._rate, "omega"),
)
_SLOT_COLS = (_bounds(m._d_q, "d_q"), _bounds(m._l_q, "l_q"))


def _read_poses(data: bytes, o: int, end: int, name: str) -> tuple[PoseTable, int]:
    ids, index, n, o = _read_ids(data, o, end, name)
    vals, o = _read_numbers(data, o, end, n, _POSE_COLS, name)
    table = _new(PoseTable)
    table._ids, table._index, table._vals = ids, index, vals
    return table, o


def _read_slots(data: bytes, o: int, end: int, name: str) -> tuple[dict, int]:
    ids, _, n, o = _read_ids(data, o, end, name)
    vals, o = _read_numbers(data, o, end, n, _SLOT_COLS, name)
    return {rid: (vals[2 * i], vals[2 * i + 1]) for i, rid in enumerate(ids)}, o


def _read_modes(data: bytes, o: int, end: int, name: str) -> tuple[dict, int]:
    ids, _, n, o = _read_ids(data, o, end, name)
    e = o + n
    if e > end:
        raise _truncated(name)
    out = {}
    for rid, i in zip(ids, data[o:e], strict=True):
        if i >= len(m.MODES):
            raise m.ValidationError(f"{name}[{rid}]: mode index {i} is not one of {m.MODES}")
        out[rid] = m.MODES[i]
    return out, e


def _read_info(data: bytes, o: int, end: int, name: str) -> tuple[dict, int]:
    if o >= end:
        raise _truncated(name)
    n, o = data[o], o + 1
    out = {}
    for _ in range(n):
        key, o = _read_id(data, o, end, name)
        if o + 8 > end:
            raise _truncated(name)
        out[key] = _f64(1).unpack_from(data, o)[0]
        o += 8
    if len(out) != n:
        raise m.ValidationError(f"{name} names a key twice")
    return m._info(out, name), o


def _reader_of_floats(check: m.Check, limit: int, name: str) -> Callable:
    col = (_bounds(check, name),)

    def read(data: bytes, o: int, end: int, name: str) -> tuple[tuple[float, ...], int]:
        if o + 2 > end:
            raise _truncated(name)
        n = int.from_bytes(data[o : o + 2], "little")
        if n > limit:
            raise m.ValidationError(f"{name} holds {n} numbers, more than {limit}")
        return _read_numbers(data, o + 2, end, n, col, name)

    return read


# --------------------------------------------------------------------------- writing parts


def _write_id(s: str) -> bytes:
    b = s.encode("ascii")
    return bytes((len(b),)) + b


def _write_text(s: str) -> bytes:
    b = s.encode("utf-8", "surrogatepass")
    return len(b).to_bytes(2, "little") + b


def _ids_block(ids) -> bytes:
    block = ",".join(ids).encode("ascii")
    return _HH.pack(len(ids), len(block)) + block


def _write_poses(poses: Mapping[str, m.PoseRecord]) -> bytes:
    if type(poses) is PoseTable:
        vals = poses._vals
    else:
        vals = [c for p in poses.values() for c in (p.x, p.y, p.yaw, p.v, p.omega)]
    return _ids_block(poses) + _f64(len(vals)).pack(*vals)


def _write_slots(followers: Mapping[str, tuple[float, float]]) -> bytes:
    vals = [c for s in followers.values() for c in s[:2]]
    if len(vals) != 2 * len(followers):
        raise ValueError("a slot is (d_q, l_q)")
    return _ids_block(followers) + _f64(len(vals)).pack(*vals)


_MODE_INDEX = {mode: i for i, mode in enumerate(m.MODES)}


def _write_modes(modes: Mapping[str, str]) -> bytes:
    return _ids_block(modes) + bytes(_MODE_INDEX[v] for v in modes.values())


def _write_info(info: Mapping[str, float]) -> bytes:
    if len(info) > 255:
        raise ValueError("an info holds at most 255 keys")
    parts = [bytes((len(info),))]
    for key, v in info.items():
        parts += [_write_id(key), _f64(1).pack(v)]
    return b"".join(parts)


def _write_floats(values) -> bytes:
    return len(values).to_bytes(2, "little") + _f64(len(values)).pack(*values)


# --------------------------------------------------------------------------- JSON of a frame
# What the recorder logs for a binary frame: byte for byte ``encode_json(check=False)`` of the
# message it decoded, without building the wire object and running the JSON encoder on it. Valid
# by construction: numbers are finite floats (f64 on the wire) or ints, and an id holds only
# [A-Za-z0-9_-] (or "*"), so neither needs escaping; text goes through the JSON encoder.


def _json_opt(x: float | None) -> str:
    return "null" if x is None else repr(x)  # json.dumps' float form is float.__repr__


def _json_text(x: str) -> str:
    return m._JSON.encode(x)


def _json_poses(poses: Mapping[str, m.PoseRecord]) -> str:
    if type(poses) is PoseTable:
        v, ids = poses._vals, poses._ids
        rows = [
            f'"{rid}":{{"x":{v[i]!r},"y":{v[i + 1]!r},"yaw":{v[i + 2]!r},'
            f'"v":{v[i + 3]!r},"omega":{v[i + 4]!r}}}'
            for rid, i in zip(ids, range(0, 5 * len(ids), 5), strict=True)
        ]
    else:
        rows = [
            f'"{rid}":{{"x":{p.x!r},"y":{p.y!r},"yaw":{p.yaw!r},"v":{p.v!r},"omega":{p.omega!r}}}'
            for rid, p in poses.items()
        ]
    return "{" + ",".join(rows) + "}"


def _json_slots(followers: Mapping[str, tuple[float, float]]) -> str:
    rows = [f'"{rid}":{{"d_q":{s[0]!r},"l_q":{s[1]!r}}}' for rid, s in followers.items()]
    return "{" + ",".join(rows) + "}"


def _json_modes(modes: Mapping[str, str]) -> str:
    return "{" + ",".join(f'"{rid}":"{mode}"' for rid, mode in modes.items()) + "}"


def _json_info(info: Mapping[str, float]) -> str:
    return "{" + ",".join(f'"{key}":{v!r}' for key, v in info.items()) + "}"


def _json_floats(values) -> str:
    return "[" + ",".join(map(repr, values)) + "]"


def _json_opt_choice(x: str | None) -> str:
    return "null" if x is None else f'"{x}"'


def _json_bool(x: bool) -> str:
    return "true" if x else "false"


# each wire type's JSON, an f-string part in which @ stands for the field
_TO_JSON = {
    "float": "{@!r}",
    "int": "{@}",
    "opt_float": "{opt(@)}",
    "bool": "{boolean(@)}",
    "choice": '"{@}"',
    "opt_choice": "{optc(@)}",
    "id": '"{@}"',
    "link_end": '"{@}"',
    "text": "{text(@)}",
    "poses": "{poses(@)}",
    "slots": "{slots(@)}",
    "modes": "{modes(@)}",
    "info": "{info(@)}",
    "floats": "{floats(@)}",
}


_VARIABLE = {
    "id": (_read_id, _write_id),
    "link_end": (_read_link_end, _write_id),
    "text": (_read_text, _write_text),
    "poses": (_read_poses, _write_poses),
    "slots": (_read_slots, _write_slots),
    "modes": (_read_modes, _write_modes),
    "info": (_read_info, _write_info),
}


# --------------------------------------------------------------------------- layouts

_BY_CODE: dict[int, type[m.Message]] = {}
KIND_BY_CODE: dict[int, str] = {}
_ENCODE_ERRORS = (struct.error, TypeError, ValueError, AttributeError, KeyError, OverflowError)


def layout(cls: type[m.Message], code: int, **wire_types: WireType) -> None:
    """Give ``cls`` the binary layout ``wire_types`` (every field, in dataclass order) under the
    kind code ``code``: a compiled encoder (``cls._BIN_ENCODE``) and decoder (``_BIN_DECODE``),
    as :func:`messages._compile` does for the JSON layout."""
    names = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    if tuple(wire_types) != names:
        raise TypeError(f"{cls.__name__}: a layout lists every field in order: {names}")
    if not 0 < code < 256 or code in _BY_CODE:
        raise TypeError(f"{cls.__name__}: kind code {code} is taken or not a byte")
    wire_name = {n: w for n, w, _ in cls._WIRE}
    ns: dict[str, Any] = {
        "opt": _json_opt,
        "optc": _json_opt_choice,
        "boolean": _json_bool,
        "text": _json_text,
        "poses": _json_poses,
        "slots": _json_slots,
        "modes": _json_modes,
        "info": _json_info,
        "floats": _json_floats,
        "cls": cls,
        "twin": m._slots_twin(cls),
        "new": _new,
        "crc32": zlib.crc32,
        "crc_pack": _CRC.pack,
        "Malformed": m.MalformedError,
        "Invalid": m.ValidationError,
    }
    fmt = "<2sBB"
    head = [repr(MAGIC), str(BINARY_VERSION), str(code)]
    optional = [n for n in names if wire_types[n] is OPT_FLOAT]
    if len(optional) > 8:
        raise TypeError(f"{cls.__name__}: at most 8 optional fields")
    if optional:
        fmt += "B"
        bits = [f"(self.{n} is not None) << {b}" for b, n in enumerate(optional)]
        head.append(" | ".join(bits))
    scalars = [n for n in names if wire_types[n].fmt]
    fmt += "".join(wire_types[n].fmt for n in scalars)
    record = struct.Struct(fmt)
    ns["record"] = record
    enc_vals, dec_checks, parts = [], [], []
    read_vars = []
    for i, n in enumerate(names):
        wt, wire, check = wire_types[n], wire_name[n], cls._CHECKS[n]
        ns[f"check_{i}"] = check
        if wt is FLOAT or wt is INT:
            lo, hi = _bounds(check, wire)[:2]
            if (wt is INT) != (type(lo) is int):
                raise TypeError(f"{cls.__name__}.{n}: its check is not of a {wt.name}")
            ns[f"lo_{i}"], ns[f"hi_{i}"] = lo, hi
            enc_vals.append(f"self.{n}")
            dec_checks += [
                f"    if not (lo_{i} <= x{i} <= hi_{i}):",
                f"        x{i} = check_{i}(x{i}, {wire!r})",
            ]
        elif wt is OPT_FLOAT:
            lo, hi = _bounds(check, wire)[:2]
            ns[f"lo_{i}"], ns[f"hi_{i}"] = lo, hi
            bit = 1 << optional.index(n)
            enc_vals.append(f"(0.0 if self.{n} is None else self.{n})")
            dec_checks += [
                f"    if mask & {bit}:",
                f"        if not (lo_{i} <= x{i} <= hi_{i}):",
                f"            x{i} = check_{i}(x{i}, {wire!r})",
                f"    elif x{i} != 0.0:",
                f"        raise Malformed({wire + ': an absent value that is not 0'!r})",
                "    else:",
                f"        x{i} = None",
            ]
        elif wt is BOOL:
            check(True, wire)  # a check of booleans, or the layout is wrong
            enc_vals.append(f"(1 if self.{n} else 0)")
            dec_checks += [
                f"    if x{i} > 1:",
                f"        raise Invalid({wire + ' must be true or false'!r})",
                f"    x{i} = x{i} == 1",
            ]
        elif wt.name in ("choice", "opt_choice"):
            optional_choice = wt.name == "opt_choice"
            allowed = getattr(check, "inline", (None, {}))[1].get("allowed")
            if allowed != frozenset(wt.values):
                raise TypeError(f"{cls.__name__}.{n}: the choice's values are not its check's")
            if optional_choice:
                check(None, wire)  # a check that takes None, or the layout is wrong
            ns[f"index_{i}"] = {v: j for j, v in enumerate(wt.values)}
            ns[f"values_{i}"] = wt.values
            ns[f"bad_{i}"] = f"{wire}: the index is not of one of {', '.join(wt.values)}" + (
                " or none" if optional_choice else ""
            )
            test = f"if x{i} >= {len(wt.values)}:"
            if optional_choice:  # 255: None
                enc_vals.append(f"(255 if self.{n} is None else index_{i}[self.{n}])")
                dec_checks += [f"    if x{i} == 255:", f"        x{i} = None", f"    el{test}"]
            else:
                enc_vals.append(f"index_{i}[self.{n}]")
                dec_checks.append(f"    {test}")
            dec_checks += [
                f"        raise Invalid(bad_{i})",
                "    else:",
                f"        x{i} = values_{i}[x{i}]",
            ]
        elif wt.name == "floats":
            ns[f"read_{i}"] = _reader_of_floats(check, wt.limit, wire)
            ns[f"write_{i}"] = _write_floats
            parts.append(f"write_{i}(self.{n})")
            read_vars.append(f"    x{i}, o = read_{i}(data, o, end, {wire!r})")
        else:
            read, write = _VARIABLE[wt.name]
            ns[f"read_{i}"], ns[f"write_{i}"] = read, write
            parts.append(f"write_{i}(self.{n})")
            read_vars.append(f"    x{i}, o = read_{i}(data, o, end, {wire!r})")
    ns["fixed_end"] = record.size
    scalar_vars = [f"x{names.index(n)}" for n in scalars]
    unpacked = ["_m", "_v", "_c"] + (["mask"] if optional else []) + scalar_vars
    encode = [
        "def encode(self):",
        f"    body = b''.join((record.pack({', '.join(head + enc_vals)}), {', '.join(parts)}))"
        if parts
        else f"    body = record.pack({', '.join(head + enc_vals)})",
        "    return body + crc_pack(crc32(body))",
    ]
    decode = [
        "def decode(data, end):",
        "    if end < fixed_end:",
        f"        raise Malformed('frame is truncated in the fields of a {cls.KIND}')",
        f"    {', '.join(unpacked)}, = record.unpack_from(data)",
        "    o = fixed_end",
        *read_vars,
        "    if o != end:",
        f"        raise Malformed('{cls.KIND}: ' + str(end - o) + ' bytes after the last field')",
    ]
    if optional:
        decode += [
            f"    if mask >> {len(optional)}:",
            "        raise Malformed('unknown bits in the mask of optional fields')",
        ]
    decode += dec_checks
    decode.append("    msg = new(twin)")
    decode += [f"    msg.{n} = x{i}" for i, n in enumerate(names)]
    decode += ["    msg.__class__ = cls", "    return msg"]
    # the JSON layout of messages.Message.encode_json: v, kind, the fields under their wire names
    json_parts = [f'{{{{"v":{m.SCHEMA_VERSION},"kind":"{cls.KIND}"']
    for n in names:
        part = _TO_JSON[wire_types[n].name].replace("@", f"self.{n}")
        json_parts.append(f',"{wire_name[n]}":{part}')
    to_json = [
        "def to_json(self):",
        f"    prefix = f{''.join(json_parts)!r}.encode()",
        '    return b\'%b,"crc":"%08x"}\' % (prefix, crc32(prefix))',
    ]
    exec("\n".join(encode + decode + to_json), ns)  # built above from field names only
    enc, dec = ns["encode"], ns["decode"]
    enc.__qualname__ = f"{cls.__qualname__}.encode_binary"
    dec.__qualname__ = f"{cls.__qualname__}.decode_binary"

    def encode_binary(msg: m.Message) -> bytes:
        try:
            return enc(msg)
        except _ENCODE_ERRORS as exc:
            raise m.EncodeError(f"{cls.KIND}: {type(exc).__name__}: {exc}") from None

    cls._BIN_ENCODE = staticmethod(encode_binary)  # type: ignore[attr-defined]
    cls._BIN_DECODE = staticmethod(dec)  # type: ignore[attr-defined]
    cls._BIN_CODE = code  # type: ignore[attr-defined]
    cls._BIN_TYPES = dict(wire_types)  # type: ignore[attr-defined]
    cls._BIN_TO_JSON = staticmethod(ns["to_json"])  # type: ignore[attr-defined]
    _BY_CODE[code] = cls
    KIND_BY_CODE[code] = cls.KIND


def decode(data: bytes, want: type[m.Message] | None = None) -> m.Message:
    """A binary frame (bytes, its size checked by the caller), validated whole."""
    n = len(data)
    if n < MIN_FRAME:
        raise m.MalformedError("binary frame is truncated")
    end = n - 4
    if _CRC.unpack_from(data, end)[0] != zlib.crc32(data[:end]):
        raise m.IntegrityError("CRC-32 mismatch: the frame is corrupted")
    if data[2] != BINARY_VERSION:
        raise m.VersionError(f"binary version {data[2]} is not {BINARY_VERSION}")
    cls = _BY_CODE.get(data[3])
    if cls is None:
        raise m.UnknownKindError(f"unknown message kind code {data[3]}")
    if want is not None and cls is not want:
        raise m.KindMismatchError(f"expected a {want.KIND!r} message, got {cls.KIND!r}")
    return cls._BIN_DECODE(data, end)  # type: ignore[attr-defined]


def kind_of(frame: bytes) -> str | None:
    """The kind a binary frame's header names (a routing hint, nothing validated)."""
    return KIND_BY_CODE.get(frame[3]) if len(frame) >= MIN_FRAME else None


def forge(body: bytes) -> bytes:
    """``body`` (header and fields) with a valid CRC: for tests and tools that reach validation."""
    return body + _CRC.pack(zlib.crc32(body))


# Codes are never reused; a new kind takes the next free one.
layout(m.Tick, 1, k=INT, t=FLOAT, poses=POSES)
layout(m.GroundTruth, 2, k=INT, t=FLOAT, robots=POSES)
layout(m.Command, 3, src=ID, k=INT, t=FLOAT, v=FLOAT, omega=FLOAT)
layout(m.PeerState, 4, src=ID, k=INT, t=FLOAT, x=FLOAT, y=FLOAT, yaw=FLOAT, v=FLOAT, omega=FLOAT)
layout(
    m.LeaderStateMsg, 5,
    src=ID, k=INT, t=FLOAT, x=FLOAT, y=FLOAT, yaw=FLOAT, v=FLOAT, omega=FLOAT, curvature=FLOAT,
)  # fmt: skip
layout(
    m.GroupStateMsg, 6,
    src=ID, k=INT, t=FLOAT, e_F=OPT_FLOAT, v_cap=FLOAT, v_slow=FLOAT,
    reason=choice(m.GROUP_REASONS), factor=FLOAT, heard=INT,
)  # fmt: skip
layout(
    m.AgentStatus, 7,
    src=ID, k=INT, t=FLOAT, mode=ID, d=OPT_FLOAT, l=OPT_FLOAT, e_d=OPT_FLOAT,
    e_l=OPT_FLOAT, e_F=OPT_FLOAT, leader_age=OPT_FLOAT, degraded=choice(m.DEGRADED),
    received=INT, dropped=INT, invalid=INT, safety_acts=INT, compensation=BOOL, sent=INT,
    rejected=INT, e_F_source=opt_choice(m.E_F_SOURCES), info=INFO,
)  # fmt: skip
layout(m.FormationSpecMsg, 8, t=FLOAT, leader=ID, followers=SLOTS)
layout(m.FaultEvent, 9, t=FLOAT, kind=ID, src=LINK_END, dst=LINK_END, detail=TEXT)
layout(m.WorldEvent, 10, t=FLOAT, kind=ID, detail=TEXT)
layout(m.Hello, 11, src=ID, reply=BOOL)
layout(m.Progress, 12, t=FLOAT, e_F=OPT_FLOAT, modes=MODES)
layout(
    m.PassageMsg, 13,
    src=ID, k=INT, t=FLOAT, width=FLOAT, left=FLOAT, right=FLOAT, offset=FLOAT,
)  # fmt: skip
# Scan (world -> one robot, on its own key) travels as JSON: its ranges are checked against its
# own range_max (Scan._JOINT), which a floats() column's fixed bounds do not express.

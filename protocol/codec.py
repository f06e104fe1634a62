"""The two layouts of every message kind, compiled from its one declaration (issues 22, 34).

A kind is declared once in :mod:`protocol.messages`: a dataclass whose every field names its
type (:mod:`protocol.fields`), e.g. ``v: float = field(SPEED)``. :func:`compile_kind` builds
from that declaration, as ``dataclasses`` builds ``__init__``, straight-line functions of each
layout: the JSON layout's ``to_obj`` and ``_from_obj`` (with the fields' checks) and, for a
kind with a binary kind code, the binary encoder, decoder and the transcoder of a decoded frame
to the JSON the log holds. ``python -m formation.protocol.codec --show KIND`` prints what is
generated for a kind; a traceback through it shows its lines.

Frame layout (``BINARY_VERSION`` 3; the JSON layout is ``SCHEMA_VERSION`` 1), little-endian::

    magic b"FM" | version u8 | kind code u8 | [mask u8] | scalars | variable parts | CRC-32 u32

- *scalars*, in field order, one ``struct`` record: a real f64, an integer i64, a boolean u8 (0
  or 1), a choice u8 (the index of its value), an optional choice u8 (255: none), an optional
  real f64 with its bit in the mask (bit i: the i-th optional real is present; absent: 0.0);
- *variable parts*, in field order: an identifier (``ID``, ``LINK_END``) u8 length + ASCII;
  ``TEXT`` u16 length + UTF-8; a table (``POSES``, ``SLOTS``) or ``MODE_TABLE``: u16 count n,
  u16 length + the ids joined by ``,``, then n rows of its columns' f64 (or n u8 mode indices);
  ``numbers`` (a map of names to numbers) the same with one column; ``floats``: u16 count n,
  then n f64;
- the CRC-32 (zlib) of every byte before it.

A decode checks, in this order: bytes, size (<= MAX_PAYLOAD), magic, CRC (IntegrityError),
version (VersionError), kind code (UnknownKindError, KindMismatchError), lengths (exactly the
frame; MalformedError), then every field (ValidationError) with its type's bounds. A table's
numbers are checked at once: their sum is finite only if every one is, then each column's min
and max (C loops over one tuple; numpy would cost every agent ~110 ms and ~15 MB of start,
measured). A tick's ids block, the same every tick, is parsed once (bounded cache). Poses
decode to a :class:`PoseTable`: validated whole, a PoseRecord built only for the robot a
receiver reads (an agent reads its own). Codes are never reused; changing a kind's layout means
a new BINARY_VERSION.
"""

from __future__ import annotations

import json
import math
import re
import struct
import sys
import zlib
from collections.abc import Iterator, Mapping
from typing import Any

from formation.protocol import fields as f

SCHEMA_VERSION = 1  # of the JSON layout
BINARY_VERSION = 3  # of the binary layout; 3: the status's mode as an identifier, its info
MAGIC = b"FM"  # how a binary frame begins
_HEAD_LEN = 4  # magic, version, kind code
_CRC = struct.Struct("<I")
_HH = struct.Struct("<HH")
MIN_FRAME = _HEAD_LEN + _CRC.size
# Fields whose names are the JSON envelope's go on the wire under another name.
WIRE_NAME = {"v": "speed", "kind": "event"}
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
_new = object.__new__
_ident, _check_text = f.ident, f.TEXT.check


# --------------------------------------------------------------------------- poses


class PoseTable(Mapping):
    """Robot id -> PoseRecord of a decoded frame, validated whole, each record built when read."""

    __slots__ = ("_ids", "_index", "_vals", "_row")

    def __getitem__(self, rid: str) -> f.PoseRecord:
        return self._row(self._vals, self._index[rid])

    def get(self, rid: str, default: Any = None) -> Any:
        return self._row(self._vals, self._index[rid]) if rid in self._index else default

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


# --------------------------------------------------------------------------- reading parts

_IDS_RE = re.compile(
    rb"[A-Za-z0-9_-]{1,%d}(?:,[A-Za-z0-9_-]{1,%d})*" % (f.ID_MAX_LEN, f.ID_MAX_LEN)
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


def _truncated(name: str) -> f.MalformedError:
    return f.MalformedError(f"frame is truncated in {name}")


def _read_id(data: bytes, o: int, end: int, name: str) -> tuple[str, int]:
    if o >= end:
        raise _truncated(name)
    e = o + 1 + data[o]
    if e > end:
        raise _truncated(name)
    try:
        s = data[o + 1 : e].decode("ascii")
    except UnicodeDecodeError:
        raise f.ValidationError(f"{name} must be an identifier of [A-Za-z0-9_-]") from None
    return _ident(s, name), e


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
        raise f.ValidationError(f"{name} is not UTF-8") from None
    return _check_text(s, name), e


def _read_ids(data: bytes, o: int, end: int, name: str) -> tuple[tuple, dict, int, int]:
    """(ids, id -> row, count, offset after the block) of a table."""
    if o + 4 > end:
        raise _truncated(name)
    n, size = _HH.unpack_from(data, o)
    if n > f.MAX_ROBOTS:
        raise f.ValidationError(f"{name} holds {n} robots, more than {f.MAX_ROBOTS}")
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
                raise f.ValidationError(
                    f"{name} keys must be identifiers of 1 to {f.ID_MAX_LEN} [A-Za-z0-9_-]"
                )
            ids = tuple(block.decode("ascii").split(","))
            index = {rid: i for i, rid in enumerate(ids)}
            if len(index) != len(ids):
                raise f.ValidationError(f"{name} names a robot twice")
            known = (ids, index)
        if len(_ids_cache) >= _IDS_CACHE_MAX:
            _ids_cache.clear()
        _ids_cache[block] = known
    if len(known[0]) != n:
        raise f.MalformedError(f"{name}: {n} entries but {len(known[0])} ids")
    return known[0], known[1], n, e


def _read_numbers(
    data: bytes, o: int, end: int, count: int, columns: tuple, name: str
) -> tuple[tuple[float, ...], int]:
    """``count`` rows of len(columns) f64, each column (key, type) checked at once: the sum is
    finite only if every number is; then each column's min and max."""
    width = len(columns)
    e = o + 8 * width * count
    if e > end:
        raise _truncated(name)
    vals = _f64(width * count).unpack_from(data, o)
    if count:
        s = sum(vals)
        bad = s - s != 0.0  # NaN or inf somewhere
        if not bad:
            for c, (_, t) in enumerate(columns):
                col = vals[c::width] if width > 1 else vals
                if min(col) < t.lo or max(col) > t.hi:
                    bad = True
                    break
        if bad:  # the precise error of the first number out of its bounds
            for i, x in enumerate(vals):
                key, t = columns[i % width]
                t.check(x, key)
            raise f.ValidationError(f"{name}: a number is out of its bounds")  # not reached
    return vals, e


def _reader_of_table(t: f.FieldType):
    cols, width = t.columns, len(t.columns)
    if t.record is None:

        def read(data: bytes, o: int, end: int, name: str) -> tuple[dict, int]:
            ids, _, n, o = _read_ids(data, o, end, name)
            vals, o = _read_numbers(data, o, end, n, cols, name)
            return {rid: vals[width * i : width * i + width] for i, rid in enumerate(ids)}, o

        return read
    record, twin = t.record, f.slots_twin(t.record)
    src = ["def row(v, i):", f"    i *= {width}", "    rec = new(twin)"]
    src += [f"    rec.{k} = v[i + {j}]" for j, (k, _) in enumerate(cols)]
    src += ["    rec.__class__ = record", "    return rec"]
    row = f.generate(f"row {t.name}", "\n".join(src) + "\n", {"new": _new, "twin": twin,
                                                            "record": record})["row"]  # fmt: skip

    def read_records(data: bytes, o: int, end: int, name: str) -> tuple[PoseTable, int]:
        ids, index, n, o = _read_ids(data, o, end, name)
        vals, o = _read_numbers(data, o, end, n, cols, name)
        table = _new(PoseTable)
        table._ids, table._index, table._vals, table._row = ids, index, vals, row
        return table, o

    return read_records


def _read_modes(data: bytes, o: int, end: int, name: str) -> tuple[dict, int]:
    ids, _, n, o = _read_ids(data, o, end, name)
    e = o + n
    if e > end:
        raise _truncated(name)
    out = {}
    for rid, i in zip(ids, data[o:e], strict=True):
        if i >= len(f.MODES):
            raise f.ValidationError(f"{name}[{rid}]: mode index {i} is not one of {f.MODES}")
        out[rid] = f.MODES[i]
    return out, e


def _reader_of_numbers(t: f.FieldType):
    cols, limit, key_len = t.columns, t.limit, t.key_len

    def read(data: bytes, o: int, end: int, name: str) -> tuple[dict[str, float], int]:
        if o + 4 > end:
            raise _truncated(name)
        n = int.from_bytes(data[o : o + 2], "little")
        if n > limit:
            raise f.ValidationError(f"{name} holds {n} numbers, more than {limit}")
        keys, _, n, o = _read_ids(data, o, end, name)
        if n and max(map(len, keys)) > key_len:
            raise f.ValidationError(f"{name} keys must be identifiers of 1 to {key_len} chars")
        vals, o = _read_numbers(data, o, end, n, cols, name)
        return dict(zip(keys, vals, strict=True)), o

    return read


def _write_numbers(values: Mapping[str, float]) -> bytes:
    return _ids_block(values) + _f64(len(values)).pack(*values.values())


def _json_numbers(values: Mapping[str, float]) -> str:
    return "{" + ",".join(f'"{key}":{v!r}' for key, v in values.items()) + "}"


def _reader_of_floats(t: f.FieldType):
    col, limit = (("", t),), t.limit

    def read(data: bytes, o: int, end: int, name: str) -> tuple[tuple[float, ...], int]:
        if o + 2 > end:
            raise _truncated(name)
        n = int.from_bytes(data[o : o + 2], "little")
        if not 0 < n <= limit:
            raise f.ValidationError(f"{name} holds {n} numbers, not 1 to {limit}")
        vals, o = _read_numbers(data, o + 2, end, n, col, name)
        return vals, o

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


def _writer_of_table(t: f.FieldType):
    width = len(t.columns)
    if t.record is None:

        def write(rows: Mapping[str, tuple]) -> bytes:
            vals = [c for s in rows.values() for c in s[:width]]
            if len(vals) != width * len(rows):
                raise ValueError(f"a row of {t.name} has {width} numbers")
            return _ids_block(rows) + _f64(len(vals)).pack(*vals)

        return write
    row = ", ".join(f"p.{k}" for k, _ in t.columns)
    src = [
        "def write(rows):",
        "    if type(rows) is Table:",
        "        vals = rows._vals",
        "    else:",
        f"        vals = [c for p in rows.values() for c in ({row})]",
        "    return ids_block(rows) + f64(len(vals)).pack(*vals)",
    ]
    ns = {"Table": PoseTable, "ids_block": _ids_block, "f64": _f64}
    return f.generate(f"write {t.name}", "\n".join(src) + "\n", ns)["write"]


_MODE_INDEX = {mode: i for i, mode in enumerate(f.MODES)}


def _write_modes(modes: Mapping[str, str]) -> bytes:
    return _ids_block(modes) + bytes(_MODE_INDEX[v] for v in modes.values())


def _write_floats(values) -> bytes:
    return len(values).to_bytes(2, "little") + _f64(len(values)).pack(*values)


def _parts(t: f.FieldType):
    """(reader, writer, JSON transcoder or None) of a variable part of type ``t``."""
    if t.form == "table":
        return _reader_of_table(t), _writer_of_table(t), _json_of_table(t)
    if t.form == "floats":
        return _reader_of_floats(t), _write_floats, _json_floats
    if t.form == "map":
        return _reader_of_numbers(t), _write_numbers, _json_numbers
    return {
        "id": (_read_id, _write_id, None),
        "link_end": (_read_link_end, _write_id, None),
        "text": (_read_text, _write_text, _JSON.encode),
        "modes": (_read_modes, _write_modes, _json_modes),
    }[t.form]


# --------------------------------------------------------------------------- JSON of a frame
# What the recorder logs for a binary frame: byte for byte ``encode_json(check=False)`` of the
# message it decoded, without building the wire object and running the JSON encoder on it. Valid
# by construction: numbers are finite floats (f64 on the wire) or ints, and an id holds only
# [A-Za-z0-9_-] (or "*"), so neither needs escaping; text goes through the JSON encoder.


def _json_of_table(t: f.FieldType):
    keys = [k for k, _ in t.columns]
    if t.record is None:
        row = ",".join(f'"{k}":{{s[{j}]!r}}' for j, k in enumerate(keys))
        src = [
            "def to_json(x):",
            f"    rows = [f'\"{{rid}}\":{{{{{row}}}}}' for rid, s in x.items()]",
        ]
    else:
        lazy = ",".join(f'"{k}":{{v[i + {j}]!r}}' for j, k in enumerate(keys))
        built = ",".join(f'"{k}":{{s.{k}!r}}' for k in keys)
        src = [
            "def to_json(x):",
            "    if type(x) is Table:",
            "        v, ids = x._vals, x._ids",
            f"        rows = [f'\"{{rid}}\":{{{{{lazy}}}}}'",
            f"                for rid, i in zip(ids, range(0, {len(keys)} * len(ids), "
            f"{len(keys)}), strict=True)]",
            "    else:",
            f"        rows = [f'\"{{rid}}\":{{{{{built}}}}}' for rid, s in x.items()]",
        ]
    src.append("    return '{' + ','.join(rows) + '}'")
    return f.generate(f"json {t.name}", "\n".join(src) + "\n", {"Table": PoseTable})["to_json"]


def _json_modes(modes: Mapping[str, str]) -> str:
    return "{" + ",".join(f'"{rid}":"{mode}"' for rid, mode in modes.items()) + "}"


def _json_floats(values) -> str:
    return "[" + ",".join(map(repr, values)) + "]"


def _json_opt(x: float | None) -> str:
    return "null" if x is None else repr(x)  # json.dumps' float form is float.__repr__


def _json_bool(x: bool) -> str:
    return "true" if x else "false"


def _json_opt_choice(x: str | None) -> str:
    return "null" if x is None else f'"{x}"'


# each scalar form's JSON, an f-string part in which @ stands for the field
_SCALAR_JSON = {
    "real": "{@!r}",
    "int": "{@}",
    "opt_real": "{opt(@)}",
    "bool": "{boolean(@)}",
    "choice": '"{@}"',
    "opt_choice": "{optc(@)}",
    "id": '"{@}"',
    "link_end": '"{@}"',
}
_SCALAR_FMT = {"real": "d", "int": "q", "bool": "B", "choice": "B", "opt_choice": "B",
               "opt_real": "d"}  # fmt: skip


# --------------------------------------------------------------------------- compiling a kind

_BY_CODE: dict[int, type] = {}
KIND_BY_CODE: dict[int, str] = {}
_ENCODE_ERRORS = (struct.error, TypeError, ValueError, AttributeError, KeyError, OverflowError)


def field_set_error(cls: type, obj: dict[str, Any]) -> f.ValidationError:
    got = set(obj) - {"v", "kind"}
    want = cls._KEYS - {"v", "kind"}
    missing = ", ".join(sorted(want - got)) or "-"
    extra = ", ".join(sorted(str(k)[:32] for k in got - want)) or "-"
    return f.ValidationError(f"{cls.KIND}: missing fields: {missing}; unexpected: {extra}")


def compile_kind(cls: type, code: int | None) -> None:
    """Give the message class ``cls`` (its fields declared with ``field(TYPE)``) its layouts:
    the JSON one always, the binary one under kind ``code`` (None: the kind travels as JSON)."""
    decl = f.field_types(cls)
    cls._FIELDS = tuple((n, WIRE_NAME.get(n, n), t) for n, t in decl)
    cls._KEYS = frozenset(w for _, w, _ in cls._FIELDS) | {"v", "kind"}
    _compile_json(cls)
    if code is not None:
        _compile_binary(cls, code)


def _compile_json(cls: type) -> None:
    """Straight-line ``to_obj`` and ``_from_obj``: what the reference definitions of
    ``messages.Message`` do, field by field with the same checks and errors, each type's inline
    test in place and the message built on its slots twin (the per-tick path of every process)."""
    ns: dict[str, Any] = {"cls": cls, "twin": f.slots_twin(cls), "new": _new,
                          "keys": cls._KEYS, "field_set_error": field_set_error}  # fmt: skip
    wire_obj = [f"'v': {SCHEMA_VERSION!r}", f"'kind': {cls.KIND!r}"]
    dec = [
        "def _from_obj(obj):",
        "    if obj.keys() != keys:",
        "        raise field_set_error(cls, obj)",
    ]
    for name, wire, t in cls._FIELDS:
        if t.out is None:
            wire_obj.append(f"{wire!r}: self.{name}")
        else:
            ns[f"out_{name}"] = t.out
            wire_obj.append(f"{wire!r}: out_{name}(self.{name})")
        ns[f"check_{name}"] = t.check
        ns.update(t.names)
        dec.append(f"    v_{name} = obj[{wire!r}]")
        if t.inline is not None:
            dec.append(f"    if not ({t.inline(f'v_{name}')}):")
            dec.append(f"        v_{name} = check_{name}(v_{name}, {wire!r})")
        else:
            dec.append(f"    v_{name} = check_{name}(v_{name}, {wire!r})")
    dec.append("    msg = new(twin)")
    dec += [f"    msg.{name} = v_{name}" for name, _, _ in cls._FIELDS]
    dec += ["    msg.__class__ = cls", "    return msg"]
    enc = ["def to_obj(self):", f"    return {{{', '.join(wire_obj)}}}"]
    f.generate(f"json {cls.KIND}", "\n".join(enc + [""] + dec) + "\n", ns)
    ns["to_obj"].__qualname__ = f"{cls.__qualname__}.to_obj"
    ns["_from_obj"].__qualname__ = f"{cls.__qualname__}._from_obj"
    cls.to_obj = ns["to_obj"]
    cls._from_obj = staticmethod(ns["_from_obj"])


def _compile_binary(cls: type, code: int) -> None:
    """The binary encoder (``cls._BIN_ENCODE``), decoder (``_BIN_DECODE``) and JSON transcoder
    (``_BIN_TO_JSON``) of ``cls`` under kind ``code``."""
    if not 0 < code < 256 or code in _BY_CODE:
        raise TypeError(f"{cls.__name__}: kind code {code} is taken or not a byte")
    missing = [n for n, _, t in cls._FIELDS if not t.form]
    if missing:
        raise TypeError(f"{cls.__name__}: {', '.join(missing)} has no binary layout")
    ns: dict[str, Any] = {
        "opt": _json_opt, "optc": _json_opt_choice, "boolean": _json_bool, "cls": cls,
        "twin": f.slots_twin(cls), "new": _new, "copysign": math.copysign, "crc32": zlib.crc32,
        "crc_pack": _CRC.pack,
        "Malformed": f.MalformedError, "Invalid": f.ValidationError,
    }  # fmt: skip
    fields_ = cls._FIELDS
    optional = [n for n, _, t in fields_ if t.form == "opt_real"]
    if len(optional) > 8:
        raise TypeError(f"{cls.__name__}: at most 8 optional reals")
    scalars = [n for n, _, t in fields_ if t.form in _SCALAR_FMT]
    fmt = "<2sBB" + ("B" if optional else "")
    fmt += "".join(_SCALAR_FMT[t.form] for n, _, t in fields_ if n in scalars)
    record = struct.Struct(fmt)
    ns["record"] = record
    head = [repr(MAGIC), str(BINARY_VERSION), str(code)]
    if optional:
        head.append(" | ".join(f"(self.{n} is not None) << {b}" for b, n in enumerate(optional)))
    enc_vals, checks, parts, reads, json_parts = [], [], [], [], []
    for n, wire, t in fields_:
        v, form = f"v_{n}", t.form
        ns[f"check_{n}"] = t.check
        in_bounds = f"{t.lo!r} <= {v} <= {t.hi!r}"
        if form in ("real", "int"):
            enc_vals.append(f"self.{n}")
            checks += [f"    if not ({in_bounds}):", f"        {v} = check_{n}({v}, {wire!r})"]
        elif form == "opt_real":
            enc_vals.append(f"(0.0 if self.{n} is None else self.{n})")
            checks += [
                f"    if mask & {1 << optional.index(n)}:",
                f"        if not ({in_bounds}):",
                f"            {v} = check_{n}({v}, {wire!r})",
                f"    elif {v} != 0.0 or copysign(1.0, {v}) < 0.0:  # 0.0 only, not -0.0",
                f"        raise Malformed({wire + ': an absent value that is not 0'!r})",
                "    else:",
                f"        {v} = None",
            ]
        elif form == "bool":
            enc_vals.append(f"(1 if self.{n} else 0)")
            checks += [
                f"    if {v} > 1:",
                f"        raise Invalid({wire + ' must be true or false'!r})",
                f"    {v} = {v} == 1",
            ]
        elif form in ("choice", "opt_choice"):
            ns[f"index_{n}"] = {x: j for j, x in enumerate(t.values)}
            bad = f"{wire}: the index is not of one of {', '.join(t.values)}"
            if form == "opt_choice":
                enc_vals.append(f"(255 if self.{n} is None else index_{n}[self.{n}])")
                checks += [f"    if {v} == 255:", f"        {v} = None"]
                checks.append(f"    elif {v} >= {len(t.values)}:")
                bad += " or none"
            else:
                enc_vals.append(f"index_{n}[self.{n}]")
                checks.append(f"    if {v} >= {len(t.values)}:")
            checks += [f"        raise Invalid({bad!r})", "    else:",
                       f"        {v} = {t.values!r}[{v}]"]  # fmt: skip
        else:
            read, write, to_json = _parts(t)
            ns[f"read_{n}"], ns[f"write_{n}"] = read, write
            if to_json is not None:
                ns[f"json_{n}"] = to_json
            parts.append(f"write_{n}(self.{n})")
            reads.append(f"    {v}, o = read_{n}(data, o, end, {wire!r})")
        part = _SCALAR_JSON.get(form, f"{{json_{n}(@)}}").replace("@", f"self.{n}")
        json_parts.append(f',"{wire}":{part}')
    pack = f"record.pack({', '.join(head + enc_vals)})"
    encode = [
        "def encode(self):",
        f"    body = b''.join(({pack}, {', '.join(parts)}))" if parts else f"    body = {pack}",
        "    return body + crc_pack(crc32(body))",
    ]
    unpacked = ["_magic", "_version", "_code"] + (["mask"] if optional else [])
    unpacked += [f"v_{n}" for n in scalars]
    decode = [
        "def decode(data, end):",
        f"    if end < {record.size}:",
        f"        raise Malformed('frame is truncated in the fields of a {cls.KIND}')",
        f"    {', '.join(unpacked)}, = record.unpack_from(data)",
        f"    o = {record.size}",
        *reads,
        "    if o != end:",
        f"        raise Malformed('{cls.KIND}: ' + str(end - o) + ' bytes after the last field')",
    ]
    if optional:
        decode += [
            f"    if mask >> {len(optional)}:",
            "        raise Malformed('unknown bits in the mask of optional fields')",
        ]
    decode += checks
    decode.append("    msg = new(twin)")
    decode += [f"    msg.{n} = v_{n}" for n, _, _ in fields_]
    decode += ["    msg.__class__ = cls", "    return msg"]
    # the JSON layout of messages.Message.encode_json: v, kind, the fields under their wire names
    prefix = "".join([f'{{{{"v":{SCHEMA_VERSION},"kind":"{cls.KIND}"', *json_parts])
    to_json = [
        "def to_json(self):",
        f"    prefix = f{prefix!r}.encode()",
        '    return b\'%b,"crc":"%08x"}\' % (prefix, crc32(prefix))',
    ]
    source = "\n".join(encode + [""] + decode + [""] + to_json) + "\n"
    f.generate(f"binary {cls.KIND}", source, ns)
    enc, dec = ns["encode"], ns["decode"]
    enc.__qualname__ = f"{cls.__qualname__}.encode_binary"
    dec.__qualname__ = f"{cls.__qualname__}.decode_binary"

    def encode_binary(msg: Any) -> bytes:
        try:
            return enc(msg)
        except _ENCODE_ERRORS as exc:
            raise f.EncodeError(f"{cls.KIND}: {type(exc).__name__}: {exc}") from None

    cls._BIN_ENCODE = staticmethod(encode_binary)
    cls._BIN_DECODE = staticmethod(dec)
    cls._BIN_CODE = code
    cls._BIN_TO_JSON = staticmethod(ns["to_json"])
    _BY_CODE[code] = cls
    KIND_BY_CODE[code] = cls.KIND


def decode(data: bytes, want: type | None = None) -> Any:
    """A binary frame (bytes, its size checked by the caller), validated whole."""
    n = len(data)
    if n < MIN_FRAME:
        raise f.MalformedError("binary frame is truncated")
    end = n - 4
    if _CRC.unpack_from(data, end)[0] != zlib.crc32(data[:end]):
        raise f.IntegrityError("CRC-32 mismatch: the frame is corrupted")
    if data[2] != BINARY_VERSION:
        raise f.VersionError(f"binary version {data[2]} is not {BINARY_VERSION}")
    cls = _BY_CODE.get(data[3])
    if cls is None:
        raise f.UnknownKindError(f"unknown message kind code {data[3]}")
    if want is not None and cls is not want:
        raise f.KindMismatchError(f"expected a {want.KIND!r} message, got {cls.KIND!r}")
    return cls._BIN_DECODE(data, end)


def kind_of(frame: bytes) -> str | None:
    """The kind a binary frame's header names (a routing hint, nothing validated)."""
    return KIND_BY_CODE.get(frame[3]) if len(frame) >= MIN_FRAME else None


def forge(body: bytes) -> bytes:
    """``body`` (header and fields) with a valid CRC: for tests and tools that reach validation."""
    return body + _CRC.pack(zlib.crc32(body))


def show(kind: str) -> str:
    """The declaration of message kind ``kind`` and the source generated from it."""
    from formation.protocol import messages

    cls = next((c for c in messages.MESSAGE_TYPES if c.KIND == kind), None)
    if cls is None:
        kinds = ", ".join(c.KIND for c in messages.MESSAGE_TYPES)
        raise KeyError(f"--show: unknown kind {kind!r} (one of {kinds})")
    code = "none: travels as JSON" if cls._BIN_CODE is None else cls._BIN_CODE
    lines = [f"# {cls.__name__}: kind {kind!r}, binary kind code {code}", "# fields:"]
    lines += [f"#   {n}: {t!r}" + (f" (JSON {w!r})" if w != n else "") for n, w, t in cls._FIELDS]
    lines += [
        "# check_<field> is its type's check (protocol.fields); read_, write_ and json_<field> the",
        "# binary reader, writer and JSON transcoder of a variable part (protocol.codec); the",
        "# other names are protocol.codec's and protocol.fields' own.",
    ]
    names = [f"json {kind}", f"binary {kind}"]
    names += [f"{p} {t.name}" for _, _, t in cls._FIELDS for p in ("table", "row", "write", "json")
              if t.form == "table"]  # fmt: skip
    for name in dict.fromkeys(names):
        if name in f.SOURCES:
            lines += ["", f"# ---- generated: <{name}>", f.SOURCES[name].rstrip()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] != "--show":
        print("usage: python -m formation.protocol.codec --show KIND", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(show(args[1]))
    except KeyError as exc:
        print(exc.args[0], file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

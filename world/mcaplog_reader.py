"""The reader of a run's MCAP log (the review, the metrics, the export and the repair use it):
also a truncated file, read up to its last complete record, saying how much was lost.

Format reference: the MCAP specification (mcap.dev/spec); the reader walks the records of the
data section itself, so that a cut at any byte ends the read at a record boundary.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from formation.world.mcaplog_schemas import MCAP_MAGIC, NS_PER_S, contract_ok
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

log = logging.getLogger("formation.world.mcaplog")

# MCAP opcodes of the records the reader needs (MCAP specification, "Records")
_OP_SCHEMA = 0x03
_OP_CHANNEL = 0x04
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_METADATA = 0x0C
_OP_DATA_END = 0x0F
_OP_FOOTER = 0x02
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode u8, length u64

_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False).encode


def _not_json(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


# strict JSON: NaN and Infinity, which json.loads takes, are not JSON (RFC 8259)
_READ_JSON = json.JSONDecoder(parse_constant=_not_json).decode


# ---------------------------------------------------------------------------------------------
# Reader


@dataclass(slots=True)
class RunLog:
    """What :func:`read_log` read from a run's MCAP file.

    ``channels`` maps a topic to its messages as (t [s] simulated, decoded JSON) in file
    order; ``bytes_read`` is the offset just after the last complete record, so
    ``bytes_total - bytes_read`` bytes were lost when ``truncated``.
    """

    path: str
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    channels: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    truncated: bool = False
    bytes_total: int = 0
    bytes_read: int = 0
    messages_read: int = 0
    messages_invalid: int = 0  # complete records whose payload is not valid JSON
    data_complete: bool = False  # the data section's end was read: no message was lost
    checked: bool = False  # the channels' shapes were checked (check_contract)

    def series(self, channel: str, key: str | None = None) -> tuple[list[float], list[Any]]:
        """Times [s] and messages of a channel (or ``message[key]`` of each), in time order."""
        items = sorted(self.channels.get(channel, ()), key=lambda tm: tm[0])
        times = [t for t, _ in items]
        if key is None:
            return times, [m for _, m in items]
        return times, [m.get(key) for _, m in items]

    def topics(self, prefix: str = "") -> list[str]:
        """The topics read that start with ``prefix``, sorted."""
        return sorted(c for c in self.channels if c.startswith(prefix))

    @property
    def t_start(self) -> float | None:
        """First simulated time [s] of any message read."""
        ts = [m[0][0] for m in self.channels.values() if m]
        return min(ts) if ts else None

    @property
    def t_end(self) -> float | None:
        """Last simulated time [s] of any message read."""
        ts = [max(t for t, _ in m) for m in self.channels.values() if m]
        return max(ts) if ts else None

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_read

    @property
    def seconds_lost(self) -> float:
        """Approximate simulated seconds lost: the lost bytes at the file's mean byte rate."""
        if not self.truncated or self.data_complete or self.bytes_lost <= 0:
            return 0.0
        t0, t1 = self.t_start, self.t_end
        if t0 is None or t1 is None or t1 <= t0 or self.bytes_read <= 0:
            return math.nan
        return self.bytes_lost * (t1 - t0) / self.bytes_read


def check_contract(run: RunLog) -> RunLog:
    """Drop, from the channels whose readers rely on a shape (:func:`contract_ok`), every
    message of another shape, counting it in ``messages_invalid``; once per log (issue 17:
    hostile content on a channel must not make a summary fail)."""
    if run.checked:
        return run
    for topic, items in run.channels.items():
        kept = [tm for tm in items if contract_ok(topic, tm[1])]
        if len(kept) != len(items):
            run.messages_invalid += len(items) - len(kept)
            run.channels[topic] = kept
    run.checked = True
    return run


class _Truncated(Exception):
    """The data ends inside a record."""


def _records(buf: bytes, start: int, end: int) -> Iterable[tuple[int, int, int]]:
    """(opcode, body start, body end) of each complete record in buf[start:end]."""
    pos = start
    size = _RECORD_PREFIX.size
    while pos < end:
        if pos + size > end:
            raise _Truncated(pos)
        opcode, length = _RECORD_PREFIX.unpack_from(buf, pos)
        body = pos + size
        if body + length > end:
            raise _Truncated(pos)
        yield opcode, body, body + length
        pos = body + length


def _stream(buf: bytes, a: int, b: int) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(buf[a:b]))


def read_log(path: str, exclude: Sequence[str] = ()) -> RunLog:
    """Read a run's MCAP file, also a truncated one (from a killed writer).

    Reads records in file order up to the last complete one; a cut anywhere (inside a chunk,
    a record's header, the summary) ends the read there with ``truncated = True``. Messages
    on topics starting with any of ``exclude`` are counted but not decoded.
    """
    run = RunLog(path=str(path))
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        run.bytes_total = size
        if size == 0:
            run.truncated = True
            return run
        data = f.read()
    _read_into(run, data, len(data), tuple(exclude))
    return run


def _read_into(run: RunLog, buf: bytes, size: int, exclude: tuple[str, ...]) -> None:
    n_magic = len(MCAP_MAGIC)
    if size < n_magic or bytes(buf[:n_magic]) != MCAP_MAGIC:
        if size >= n_magic:
            raise McapError(f"{run.path}: not an MCAP file")
        run.truncated = True
        return
    schemas: dict[int, str] = {}
    topics: dict[int, str] = {}
    skip: dict[int, bool] = {}
    run.bytes_read = n_magic
    footer = False
    channels = run.channels

    def on_message(msg: Message) -> None:
        topic = topics.get(msg.channel_id)
        if topic is None:
            run.messages_invalid += 1
            return
        run.messages_read += 1
        if skip[msg.channel_id]:
            return
        try:
            obj = _READ_JSON(bytes(msg.data).decode("utf-8"))
        except (ValueError, UnicodeDecodeError, RecursionError):  # RecursionError: deep nesting
            run.messages_invalid += 1
            return
        channels[topic].append((msg.log_time / NS_PER_S, obj))

    def on_channel(ch: Channel) -> None:
        topics[ch.id] = ch.topic
        skip[ch.id] = ch.topic.startswith(exclude) if exclude else False
        run.schemas[ch.topic] = schemas.get(ch.schema_id, "")
        channels.setdefault(ch.topic, [])

    try:
        for opcode, a, b in _records(buf, n_magic, size):
            if opcode == _OP_CHUNK:
                try:
                    inner = breakup_chunk(Chunk.read(_stream(buf, a, b)))
                except (McapError, ValueError, RuntimeError, struct.error) as e:
                    log.warning("%s: unreadable chunk at byte %d: %s", run.path, a, e)
                    raise _Truncated(a) from e
                for rec in inner:
                    if isinstance(rec, Message):
                        on_message(rec)
                    elif isinstance(rec, Channel):
                        on_channel(rec)
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
            elif opcode == _OP_MESSAGE:
                on_message(Message.read(_stream(buf, a, b), b - a))
            elif opcode == _OP_CHANNEL:
                on_channel(Channel.read(_stream(buf, a, b)))
            elif opcode == _OP_SCHEMA:
                rec = Schema.read(_stream(buf, a, b))
                schemas[rec.id] = rec.name
            elif opcode == _OP_METADATA:
                md = Metadata.read(_stream(buf, a, b))
                run.metadata[md.name] = dict(md.metadata)
            elif opcode == _OP_DATA_END:
                # the summary repeats schemas and channels: the data section is complete
                run.bytes_read = b
                run.data_complete = True
                break
            run.bytes_read = b
        for opcode, _a, b in _records(buf, run.bytes_read, size - n_magic):
            run.bytes_read = b
            if opcode == _OP_FOOTER:
                footer = True
                break
        if footer and bytes(buf[size - n_magic : size]) == MCAP_MAGIC:
            run.bytes_read = size
    except _Truncated:
        pass
    run.truncated = not footer or run.bytes_read != size

"""``formation repair RUN.mcap [-o OUT.mcap]``: rewrite a cut log into a complete MCAP file.

A recorder killed mid-run (SIGKILL, a power cut, a full disk) leaves a log without its summary
section and often with a cut record at its end: ``mcap``'s ``make_reader(...).iter_messages()``
then fails on it. This walks the data section record by record, as ``mcap recover`` and
``ros2 bag reindex`` do, keeps every record that survived whole (the header's profile, schemas,
channels, messages, metadata, attachments) and writes them into a new file with chunk indexes,
statistics and a summary; the messages of a cut chunk are kept as far as its compressed data
decodes. The input is never written to; an existing OUT is refused unless ``--force``.

It reports what was recovered and what was lost: the bytes after the last whole record, the
cut chunk's time span, and how much of the run is missing from the log, measured against the
world's last tick where it is known (the world's ``end`` event in the log, or the launcher's
``summary.json`` beside it: :func:`world_end`) and against the run's planned duration.

Format reference: the MCAP specification (mcap.dev/spec), "Records" and "Chunk".
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import struct
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from formation.world.mcaplog import MCAP_MAGIC, NS_PER_S

# MCAP opcodes (MCAP specification, "Records")
OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_ATTACHMENT = 0x09
OP_METADATA = 0x0C
OP_DATA_END = 0x0F
_PREFIX = struct.Struct("<BQ")  # opcode u8, length u64
# a chunk's fixed fields before its compression string: start, end [ns], uncompressed size,
# uncompressed CRC
_CHUNK_HEAD = struct.Struct("<QQQI")
REPAIR_METADATA = "repair"  # the metadata record a repaired log gets (docs/CONTRACTS.md)
SUMMARY_FILE = "summary.json"  # the launcher's summary beside a run's log (formation run)
CHUNK_SIZE = 4096  # [bytes] chunks of the repaired file, as the recorder writes them


class RepairError(ValueError):
    """Bad input: not an MCAP file, OUT exists or is the input."""


@dataclass(slots=True)
class Repair:
    """What :func:`repair` recovered and lost. Times [s] are log times (simulated)."""

    src: str
    out: str
    bytes_total: int = 0
    bytes_kept: int = 0  # the offset just after the last whole record of the data section
    complete: bool = False  # the input had its whole data section (nothing was lost)
    schemas: int = 0
    channels: int = 0
    messages: int = 0
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0  # whole chunks read
    bad_chunks: int = 0  # whole chunk records whose data did not decode: their messages lost
    orphans: int = 0  # messages on a channel never declared before them (not kept)
    cut_chunk: dict | None = None  # the cut chunk: its span [s], sizes, messages read from it
    t_first: float | None = None
    t_last: float | None = None  # the newest log time kept
    world_end: float | None = None  # [s] the world's last tick, where known
    world_end_source: str = ""
    planned: float | None = None  # [s] the run's planned duration (its metadata)
    t_last_tick: float | None = None  # [s] the last control tick kept (/world/poses)
    seconds_lost: float = 0.0  # [s] of the run missing from the log (metrics.loss_of)
    loss: str = ""  # the same in words (metrics.loss_text)
    per_channel: dict[str, int] = field(default_factory=dict)

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_kept if not self.complete else 0

    def lines(self) -> list[str]:
        """The report, a few lines."""
        t = "-" if self.t_first is None else f"{self.t_first:.1f}-{self.t_last:.1f} s"
        out = [
            f"recovered: {self.messages} messages on {self.channels} channels ({self.schemas} "
            f"schemas, {self.metadata} metadata, {self.attachments} attachments), log time {t}",
        ]
        if self.complete:
            out.append("lost: nothing (the data section was whole; indexes rewritten)")
        else:
            lost = [
                f"{self.bytes_lost} of {self.bytes_total} B after byte {self.bytes_kept}"
                if self.bytes_lost
                else "the summary section (the file ends at a record's end)"
            ]
            c = self.cut_chunk
            if c is not None:
                lost.append(
                    f"a cut chunk (t={c['t_start']:.2f}-{c['t_end']:.2f} s, {c['bytes_present']}"
                    f" of {c['bytes_total']} B, {c['messages_read']} of its messages read back)"
                )
            if self.bad_chunks:
                lost.append(f"{self.bad_chunks} unreadable chunks")
            if self.orphans:
                lost.append(f"{self.orphans} messages of undeclared channels")
            out.append("lost: " + "; ".join(lost))
        out.append("run: " + self.loss)
        return out

    def to_json(self) -> str:
        d = asdict(self)
        d["bytes_lost"] = self.bytes_lost
        return json.dumps(d, indent=2, allow_nan=False, default=str)


def launcher_world_end(path: str) -> tuple[float, str] | None:
    """The world's last tick [s] as the launcher heard it from the world's private pipe, from
    ``world_end`` in the ``summary.json`` beside the log at ``path`` (None: no such file or
    field). It is known even when the recorder died before the world's end event."""
    beside = Path(path).resolve().parent / SUMMARY_FILE
    try:
        we = json.loads(beside.read_text(encoding="utf-8")).get("world_end")
    except (OSError, ValueError, AttributeError, RecursionError):
        return None
    if isinstance(we, dict) and _finite(we.get("t")):
        return float(we["t"]), SUMMARY_FILE
    return None


def _finite(x) -> bool:
    return (type(x) is float or type(x) is int) and math.isfinite(x)


# ---------------------------------------------------------------------------------------------


def _stream(b: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(b))


def _inner_records(data: bytes):
    """(opcode, body) of each whole record in a chunk's uncompressed data (a prefix of it when
    the chunk was cut)."""
    pos, n = 0, len(data)
    while pos + _PREFIX.size <= n:
        opcode, length = _PREFIX.unpack_from(data, pos)
        body = pos + _PREFIX.size
        if body + length > n:
            return
        yield opcode, data[body : body + length]
        pos = body + length


def _decompress(compression: str, data: bytes, size: int, partial: bool) -> bytes:
    """A chunk's records; for a cut chunk (``partial``) as much as its data decodes to."""
    if compression == "":
        return data
    if compression == "lz4":
        import lz4.frame

        if not partial:
            return lz4.frame.decompress(data)
        return lz4_prefix(data)
    if compression == "zstd":
        import zstandard

        if not partial:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError:
            return b""
    raise McapError(f"unknown chunk compression {compression!r}")


def lz4_prefix(src: bytes) -> bytes:
    """What a cut LZ4 frame decodes to, up to its last whole sequence (the LZ4 frame and block
    format specifications, lz4.org): lz4's own decoder gives nothing for a cut block, and a
    4 KiB chunk is one block."""
    out = bytearray()
    n = len(src)
    if n < 7 or int.from_bytes(src[:4], "little") != 0x184D2204:
        return b""
    flg = src[4]
    p = 6 + (8 if flg & 0x08 else 0) + (4 if flg & 0x01 else 0) + 1  # FLG BD size dict HC
    try:
        while p + 4 <= n:
            word = int.from_bytes(src[p : p + 4], "little")
            p += 4
            if word == 0:
                break  # end mark
            end = min(p + (word & 0x7FFFFFFF), n)
            if word & 0x80000000:  # an uncompressed block
                out += src[p:end]
                p = end
            else:
                while p < end:
                    token = src[p]
                    p += 1
                    lit = token >> 4
                    if lit == 15:
                        while True:
                            b = src[p]
                            p += 1
                            lit += b
                            if b != 255:
                                break
                    if p + lit > end:
                        return bytes(out)  # cut inside the literals
                    out += src[p : p + lit]
                    p += lit
                    if p >= end:
                        break  # the block's last sequence: literals only
                    if p + 2 > end:
                        return bytes(out)
                    offset = src[p] | (src[p + 1] << 8)
                    p += 2
                    m = token & 15
                    if m == 15:
                        while True:
                            b = src[p]
                            p += 1
                            m += b
                            if b != 255:
                                break
                    m += 4
                    if offset == 0 or offset > len(out):
                        return bytes(out)  # not LZ4: stop at what decoded
                    for _ in range(m):  # a match may overlap its own output
                        out.append(out[-offset])
            if flg & 0x10:
                p += 4  # block checksum
    except IndexError:  # cut inside a length or an offset
        pass
    return bytes(out)


class _Copy:
    """The records kept, handed to a Writer with ids of its own."""

    def __init__(self, rep: Repair, writer_for) -> None:
        self.rep = rep
        self.writer_for = writer_for  # compression -> Writer (started at the first record)
        self.w: Writer | None = None
        self.header: Header | None = None
        self.schemas: dict[int, int] = {}  # input id -> output id
        self.channels: dict[int, tuple[int, str]] = {}  # input id -> (output id, topic)
        self.pending: list = []  # records before the first chunk (its compression unknown)
        self.compression: str | None = None

    def writer(self) -> Writer:
        if self.w is None:
            self.w = self.writer_for(self.compression or "", self.header)
            for rec in self.pending:
                self._take(rec)
            self.pending = []
        return self.w

    def take(self, rec) -> None:
        if self.w is None and self.compression is None:
            self.pending.append(rec)
        else:
            self._take(rec)

    def _take(self, rec) -> None:
        w = self.writer()
        rep = self.rep
        if isinstance(rec, Schema):
            if rec.id not in self.schemas and rec.id != 0:
                self.schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                rep.schemas += 1
        elif isinstance(rec, Channel):
            if rec.id not in self.channels:
                sid = self.schemas.get(rec.schema_id, 0)
                cid = w.register_channel(rec.topic, rec.message_encoding, sid, dict(rec.metadata))
                self.channels[rec.id] = (cid, rec.topic)
                rep.channels += 1
        elif isinstance(rec, Message):
            known = self.channels.get(rec.channel_id)
            if known is None:
                rep.orphans += 1
                return
            w.add_message(known[0], rec.log_time, rec.data, rec.publish_time, rec.sequence)
            rep.messages += 1
            rep.per_channel[known[1]] = rep.per_channel.get(known[1], 0) + 1
            t = rec.log_time / NS_PER_S
            rep.t_first = t if rep.t_first is None else min(rep.t_first, t)
            rep.t_last = t if rep.t_last is None else max(rep.t_last, t)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
            rep.metadata += 1
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            rep.attachments += 1

    def chunk_records(self, data: bytes) -> int:
        """Take the records of a chunk's uncompressed data; how many messages it held."""
        n = 0
        for opcode, body in _inner_records(data):
            if opcode == OP_SCHEMA:
                self.take(Schema.read(_stream(body)))
            elif opcode == OP_CHANNEL:
                self.take(Channel.read(_stream(body)))
            elif opcode == OP_MESSAGE:
                self.take(Message.read(_stream(body), len(body)))
                n += 1
        return n


def _cut_chunk(copy: _Copy, body: bytes, declared: int) -> dict | None:
    """The messages of a chunk cut by the end of the file, as far as they decode, and what
    the chunk's header says of it (its time span, its size)."""
    if len(body) < _CHUNK_HEAD.size + 4:
        return None
    t0, t1, size, _crc = _CHUNK_HEAD.unpack_from(body, 0)
    (n_comp,) = struct.unpack_from("<I", body, _CHUNK_HEAD.size)
    at = _CHUNK_HEAD.size + 4
    try:
        compression = body[at : at + n_comp].decode("utf-8")
    except UnicodeDecodeError:
        return None
    at += n_comp + 8  # the records' length
    read = 0
    if at <= len(body) and copy.compression in (None, compression):
        copy.compression = compression
        try:
            read = copy.chunk_records(_decompress(compression, body[at:], size, partial=True))
        except (McapError, ValueError, RuntimeError, struct.error):
            read = 0
    return {
        "t_start": t0 / NS_PER_S,
        "t_end": t1 / NS_PER_S,
        "bytes_total": _PREFIX.size + declared,
        "bytes_present": _PREFIX.size + len(body),
        "uncompressed_size": size,
        "compression": compression,
        "messages_read": read,
    }


def scan(buf: bytes, copy: _Copy) -> None:
    """Walk the data section of ``buf``, handing every whole record to ``copy``."""
    rep = copy.rep
    n, m = len(buf), len(MCAP_MAGIC)
    pos = m
    rep.bytes_kept = m
    while pos + _PREFIX.size <= n:
        opcode, length = _PREFIX.unpack_from(buf, pos)
        body_at = pos + _PREFIX.size
        if body_at + length > n:  # cut inside this record
            if opcode == OP_CHUNK:
                rep.cut_chunk = _cut_chunk(copy, buf[body_at:], length)
            return
        body = buf[body_at : body_at + length]
        pos = body_at + length
        try:
            if opcode == OP_HEADER:
                copy.header = Header.read(_stream(body))
            elif opcode == OP_CHUNK:
                chunk = Chunk.read(_stream(body))
                if copy.compression is None:
                    copy.compression = chunk.compression
                data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size, False)
                copy.chunk_records(data)
                rep.chunks += 1
            elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_ATTACHMENT):
                cls = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_METADATA: Metadata}.get(
                    opcode, Attachment
                )
                copy.take(cls.read(_stream(body)))
            elif opcode == OP_MESSAGE:
                copy.take(Message.read(_stream(body), length))
            elif opcode in (OP_DATA_END, OP_FOOTER):
                rep.bytes_kept = pos
                rep.complete = True
                return
        except (McapError, ValueError, RuntimeError, struct.error, UnicodeDecodeError):
            if opcode != OP_CHUNK:  # a record cut into garbage: the rest is not trusted
                return
            rep.bad_chunks += 1  # its framing is whole: the next record is found by its length
        rep.bytes_kept = pos


def repair(src: str, out: str | None = None, force: bool = False) -> Repair:
    """Rewrite the MCAP log ``src`` into ``out`` (default ``<src stem>-repaired.mcap`` beside
    it) with every whole record of its data section; see the module's docstring."""
    src_p = Path(src)
    if not src_p.is_file():
        raise RepairError(f"{src}: no such file")
    out_p = Path(out) if out is not None else src_p.with_name(src_p.stem + "-repaired.mcap")
    if out_p.exists() and (out_p.resolve() == src_p.resolve() or os.path.samefile(out_p, src_p)):
        raise RepairError(f"-o {out_p}: is the input (the input is never overwritten)")
    if out_p.exists() and not force:
        raise RepairError(f"-o {out_p}: exists; give another file, or --force to replace it")
    if out_p.is_dir():
        raise RepairError(f"-o {out_p}: is a folder, not a file")
    with open(src_p, "rb") as f:
        buf = f.read()
    if len(buf) < len(MCAP_MAGIC) or buf[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise RepairError(f"{src}: not an MCAP file (no MCAP magic at its start)")
    rep = Repair(src=str(src_p), out=str(out_p), bytes_total=len(buf))
    folder = out_p.parent if str(out_p.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{out_p.name}.", suffix=".part", dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:

            def writer_for(compression: str, header: Header | None) -> Writer:
                comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}.get(
                    compression, CompressionType.NONE
                )
                w = Writer(fh, chunk_size=CHUNK_SIZE, compression=comp)
                profile = header.profile if header is not None else ""
                library = header.library if header is not None else ""
                w.start(profile=profile, library=library or "formation-zenoh (repaired)")
                return w

            copy = _Copy(rep, writer_for)
            scan(buf, copy)
            # what the repair knew, for a later review of OUT wherever it is (metrics.loss_of)
            w = copy.writer()
            known = launcher_world_end(str(src_p))
            w.add_metadata(
                REPAIR_METADATA,
                {
                    "source": str(src_p),
                    "cut": "false" if rep.complete else "true",
                    "bytes_total": str(rep.bytes_total),
                    "bytes_kept": str(rep.bytes_kept),
                    "world_end": "" if known is None else repr(known[0]),
                    "world_end_source": "" if known is None else known[1],
                },
            )
            w.finish()
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, out_p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    # the loss against the world's last tick (its end event in what was kept, else the
    # launcher's summary.json) and the planned duration, as the review measures it
    from formation import metrics
    from formation.world.mcaplog import read_log

    kept = read_log(str(out_p), exclude=("/wire/",))
    times = kept.series(metrics.POSES)[0]
    t_end = times[-1] if times else kept.t_end
    T = metrics.control_period(kept, times)
    w_end, w_src, planned, unlogged, lost = metrics.loss_of(
        kept, t_end, launcher_world_end(str(src_p)), T, cut=not rep.complete
    )
    rep.world_end, rep.world_end_source, rep.planned = w_end, w_src, planned
    rep.t_last_tick, rep.seconds_lost = t_end, lost
    rep.loss = metrics.loss_text(t_end, planned, lost, w_end, w_src, unlogged)
    return rep


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="formation repair",
        description="Rewrite a cut MCAP log (a recorder killed mid-run: no summary section, a "
        "cut chunk)\ninto a complete one that any MCAP reader opens, keeping every message, "
        "schema,\nchannel, metadata and attachment that survived, and report what was lost. "
        "The input\nis never written to. Exit 0 when OUT was written, 2 for bad input.",
        epilog="examples:\n  formation repair runs/paper-triangle-1/run.mcap\n"
        "  formation repair cut.mcap -o whole.mcap --force",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", metavar="RUN.mcap", help="the cut log (read only)")
    p.add_argument(
        "-o", "--out", metavar="OUT.mcap", help="where to write (default: RUN-repaired.mcap)"
    )
    p.add_argument("--force", action="store_true", help="replace an existing OUT (default: refuse)")
    p.add_argument("--json", action="store_true", help="the report as JSON")
    args = p.parse_args(argv)
    try:
        rep = repair(args.log, args.out, args.force)
    except RepairError as e:
        print(f"formation repair: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"formation repair: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    if args.json:
        print(rep.to_json())
    else:
        print(f"formation repair: {rep.src} -> {rep.out}")
        for line in rep.lines():
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())

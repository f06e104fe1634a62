"""The MCAP writer of a run's log (the recorder uses it).

Durability: chunks are small (4 KiB by default, and closed at least once per simulated
second) and each closed chunk goes straight to the operating system, so a writer killed with
SIGKILL loses at most its open chunk. The file is also synced to the disk (``fsync``) every
SYNC_PERIOD (1 s wall) while it grows, by a thread of its own (a sync can take a second on a busy
disk: the writer never waits for it), and at the close: a power cut loses at most the open chunk
and what was written in the last period and the sync under way. A write that fails (a full disk,
ENOSPC; a file size limit, EFBIG) raises :class:`LogWriteError` once and the writer is failed
from then on: every later write raises it again at once, and :meth:`LogWriter.close` closes the
file without its summary (the log is then like a killed writer's; ``formation repair`` makes it
whole). :func:`read_log` reads such a file up to its last
complete record, and says how much was lost. The file ends with a summary (indexes,
statistics) only on a clean :meth:`LogWriter.close`.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

from formation.agents.core import Pose
from formation.world.mcaplog_scene import _stamp, scene_update
from formation.world.mcaplog_schemas import (
    LOG_CHANNEL,
    METADATA_NAME,
    NS_PER_S,
    PROFILE,
    SCENE_CHANNEL,
    SYNC_PERIOD,
    channel_schema,
)
from mcap.writer import CompressionType, Writer

_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False).encode

# ---------------------------------------------------------------------------------------------
# Writer


class LogWriteError(OSError):
    """The log could not be written (its ``errno``: ENOSPC, EFBIG, EIO, ...); one line."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


class _UnbufferedFile:
    """A write-only file whose every write reaches the OS at once.

    Not an ``io.RawIOBase`` on purpose: the mcap Writer would wrap one in a BufferedWriter.
    With this, each closed chunk is in the file before the next message is taken.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self.synced = 0  # the offset up to which the file was synced to the disk
        self.syncs = 0
        self.sync_error: LogWriteError | None = None  # a failed sync of the syncer thread
        self._syncer: threading.Thread | None = None
        self._stop_syncer = threading.Event()
        self._lock = threading.Lock()  # a sync and the close never overlap (the fd)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                self._pos += n
        except OSError as e:
            raise LogWriteError(e.errno, e.strerror, self.path) from None
        return len(data)

    def sync(self) -> None:
        """Hand what was written to the disk (fsync)."""
        with self._lock:
            if self._fd < 0:
                return
            pos = self._pos
            try:
                os.fsync(self._fd)
            except OSError as e:
                raise LogWriteError(e.errno, e.strerror, self.path) from None
            self.synced = pos
            self.syncs += 1

    def start_syncer(self, period: float) -> None:
        """Sync every ``period`` [s wall] what was written since the last sync, in a thread
        (os.fsync releases the GIL: the writer goes on meanwhile)."""

        def loop() -> None:
            while not self._stop_syncer.wait(period):
                if self._pos > self.synced:
                    try:
                        self.sync()
                    except LogWriteError as e:
                        self.sync_error = e  # the writer raises it at its next write
                        return

        self._syncer = threading.Thread(target=loop, name="log-sync", daemon=True)
        self._syncer.start()

    def stop_syncer(self) -> None:
        self._stop_syncer.set()
        if self._syncer is not None:
            self._syncer.join()
            self._syncer = None

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.stop_syncer()
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


class LogTee(Protocol):
    """A second destination for everything a LogWriter writes (a live view, for example): the
    same channels, schemas and payloads, with simulated time in ns."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> Callable[[bytes, int], None]:
        """Register a JSON channel; returns the function that logs (payload, log time [ns])."""
        ...

    def time(self, t_ns: int) -> None:
        """The run's simulated time advanced to ``t_ns``."""
        ...


class LogWriter:
    """Writes one run to an MCAP file (context manager).

    path : str  output file;  metadata : the run's metadata record (``run``), str -> str;
    chunk_size : int  [bytes] a chunk is closed once it holds more than this;
    max_chunk_span : float  [s] of simulated time, a chunk is also closed once it spans this;
    compression : "lz4", "zstd" or "none";  tee : a LogTee that gets every message too;
    sync_period : float  [s wall] the file is synced to the disk this often while it grows, by
    a thread (0: at every closed chunk, by the writer itself; None: only at the close).
    """

    def __init__(
        self,
        path: str,
        metadata: Mapping[str, str],
        chunk_size: int = 4096,
        max_chunk_span: float = 1.0,
        compression: str = "lz4",
        tee: LogTee | None = None,
        sync_period: float | None = SYNC_PERIOD,
    ) -> None:
        self.path = str(path)
        self.failed: LogWriteError | None = None  # the write error that stopped the log
        self._sync_period = sync_period
        self._tee = tee
        self._tee_log: dict[int, Callable[[bytes, int], None]] = {}
        self._tee_t = -1  # [ns] the newest time told to the tee
        self._file = _UnbufferedFile(self.path)
        comp = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}.get(
            compression, CompressionType.NONE
        )
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)  # type: ignore[arg-type]
        try:
            self._writer.start(profile=PROFILE, library="formation-zenoh")
            self._writer.add_metadata(METADATA_NAME, {str(k): str(v) for k, v in metadata.items()})
        except LogWriteError as e:
            self._file.close()
            raise e from None
        if sync_period:
            self._file.start_syncer(sync_period)
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._span_ns = round(max_chunk_span * NS_PER_S)
        self._chunk_t0: int | None = None
        self._closed = False
        self.messages_written = 0

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _register(self, channel: str) -> int:
        name, schema = channel_schema(channel)
        data = _JSON(schema).encode()
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
            self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(
            topic=channel, message_encoding="json", schema_id=schema_id
        )
        self._channels[channel] = channel_id
        if self._tee is not None:
            self._tee_log[channel_id] = self._tee.channel(channel, name, data)
        return channel_id

    def declare(self, channels: Iterable[str]) -> None:
        """Register ``channels`` now rather than at their first message: a live client then
        subscribes to them before a rare message (the world's end event) goes out."""
        for channel in channels:
            if channel not in self._channels:
                self._register(channel)

    def write(self, channel: str, t: float, obj: Mapping[str, Any] | bytes) -> None:
        """Write one message; ``t`` [s] simulated time is its log and publish time.

        ``obj`` is a JSON-serialisable mapping, or bytes already holding the JSON payload.
        """
        if self.failed is not None:
            raise self.failed
        channel_id = self._channels.get(channel)
        if channel_id is None:
            channel_id = self._register(channel)
        data = obj if isinstance(obj, bytes | bytearray) else _JSON(obj).encode()
        t_ns = round(t * NS_PER_S)
        try:
            self._writer.add_message(channel_id, t_ns, data, t_ns)
            self.messages_written += 1
            t0 = self._chunk_t0
            if t0 is None:
                self._chunk_t0 = t_ns
            elif t_ns - t0 >= self._span_ns:
                self._writer.flush()  # closes the chunk: at most max_chunk_span of the run open
                self._chunk_t0 = None
            self._maybe_sync()
        except LogWriteError as e:
            self.failed = e
            raise
        if self._tee is not None:
            self._tee_log[channel_id](bytes(data), t_ns)
            if t_ns > self._tee_t:
                self._tee_t = t_ns
                self._tee.time(t_ns)

    def _maybe_sync(self) -> None:
        """A failed sync of the syncer thread fails the log; with sync_period 0, fsync each
        closed chunk now."""
        f = self._file
        if f.sync_error is not None:
            raise f.sync_error
        if self._sync_period == 0.0 and f.tell() > f.synced:
            f.sync()

    @property
    def syncs(self) -> int:
        """How many times the file was synced to the disk."""
        return self._file.syncs

    def scene(
        self,
        t: float,
        robots: Mapping[str, Pose],
        paths: Mapping[str, Sequence[tuple[float, float]]] | None = None,
        obstacles: Sequence[Any] | None = None,
        arena: Any = None,
        leader: str | None = None,
        radius: float = 0.25,
    ) -> None:
        """Write a foxglove.SceneUpdate on ``/scene`` (see :func:`scene_update`)."""
        self.write(
            SCENE_CHANNEL, t, scene_update(t, robots, paths, obstacles, arena, leader, radius)
        )

    def log(self, t: float, level: int | str, message: str, name: str) -> None:
        """Write a foxglove.Log on ``/log``; level 1..5 or DEBUG, INFO, WARNING, ERROR, FATAL."""
        if isinstance(level, str):
            level = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "WARN": 3, "ERROR": 4, "FATAL": 5}.get(
                level.upper(), 0
            )
        t_ns = round(t * NS_PER_S)
        msg = {
            "timestamp": _stamp(t_ns),
            "level": int(level),
            "message": message,
            "name": name,
            "file": "",
            "line": 0,
        }
        self.write(LOG_CHANNEL, t, msg)

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS."""
        if self.failed is not None:
            raise self.failed
        try:
            self._writer.flush()
        except LogWriteError as e:
            self.failed = e
            raise
        self._chunk_t0 = None

    def close(self) -> None:
        """Write the summary, sync and close the file (a clean stop); after a failed write,
        only close it. Idempotent; raises LogWriteError if the summary cannot be written."""
        if self._closed:
            return
        self._closed = True
        self._file.stop_syncer()  # the close's own sync follows the summary
        try:
            if self.failed is None:
                try:
                    self._writer.finish()
                    self._file.sync()
                except LogWriteError as e:
                    self.failed = e
                    raise
        finally:
            self._file.close()

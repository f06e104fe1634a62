"""An agent's output of one tick in one zenoh put: its messages, each sealed, in frames.

An agent answers every tick with its peer state, its command and its status (the leader also
with its leader state, and at the start and on a shape change with the formation spec). On this
kind of machine every zenoh message costs each process it passes through a wake-up, so one put
per agent and tick instead of three to five is the largest saving of the per-tick path. The
messages stay what they are: each frame is one sealed message of :mod:`protocol.messages`, with
its own version, kind and CRC, decoded and validated on its own by the receiver that needs it
(the world takes the command, peers the state, the recorder logs every frame as it came).

Layout (``BUNDLE_VERSION`` 1): the magic ``b"FZB"``, one version byte, then for each frame its
length as 2 bytes big-endian and its bytes. At most ``MAX_FRAMES`` frames, the whole at most
``messages.MAX_PAYLOAD`` bytes. :func:`unpack` raises a :class:`messages.DecodeError`
subclass on anything else.
"""

from __future__ import annotations

from collections.abc import Sequence

from formation.protocol import codec
from formation.protocol.messages import MAX_PAYLOAD, MalformedError, OversizeError

MAGIC = b"FZB"
BUNDLE_VERSION = 1
_HEAD = MAGIC + bytes((BUNDLE_VERSION,))
MAX_FRAMES = 16
_KIND_AT = b'{"v":1,"kind":"'  # how every sealed message of schema version 1 begins


def pack(frames: Sequence[bytes]) -> bytes:
    """One payload of ``frames`` (sealed messages), in order."""
    if not 0 < len(frames) <= MAX_FRAMES:
        raise ValueError(f"a bundle holds 1 to {MAX_FRAMES} frames, not {len(frames)}")
    parts = [_HEAD]
    for f in frames:
        parts.append(len(f).to_bytes(2, "big"))
        parts.append(f)
    out = b"".join(parts)
    if len(out) > MAX_PAYLOAD:
        raise ValueError(f"a bundle of {len(out)} bytes is larger than {MAX_PAYLOAD}")
    return out


def unpack(data: bytes) -> list[bytes]:
    """The frames of a bundle; MalformedError or OversizeError if it is not one."""
    if type(data) is not bytes:
        raise MalformedError(f"bundle must be bytes, got {type(data).__name__}")
    n = len(data)
    if n > MAX_PAYLOAD:
        raise OversizeError(f"bundle of {n} bytes is larger than {MAX_PAYLOAD}")
    if data[:3] != MAGIC:
        raise MalformedError("not a bundle (no FZB magic)")
    if n < 4 or data[3] != BUNDLE_VERSION:
        raise MalformedError(f"bundle version {data[3:4]!r} is not {BUNDLE_VERSION}")
    frames = []
    i = 4
    while i < n:
        if len(frames) == MAX_FRAMES:
            raise MalformedError(f"bundle holds more than {MAX_FRAMES} frames")
        if i + 2 > n:
            raise MalformedError("bundle is truncated in a frame length")
        size = int.from_bytes(data[i : i + 2], "big")
        i += 2
        if size == 0 or i + size > n:
            raise MalformedError("bundle is truncated in a frame")
        frames.append(data[i : i + size])
        i += size
    if not frames:
        raise MalformedError("bundle holds no frame")
    return frames


def kind_of(frame: bytes) -> str | None:
    """The kind a frame says it is, read from its first bytes without decoding it (a hint for
    routing frames; the decode of that kind validates it). None if it does not say."""
    if frame[:2] == codec.MAGIC:  # a binary frame: its header's kind code
        return codec.kind_of(frame)
    if not frame.startswith(_KIND_AT):
        return None
    start = len(_KIND_AT)
    end = frame.find(b'"', start, start + 32)
    if end < 0:
        return None
    try:
        return frame[start:end].decode("ascii")
    except UnicodeDecodeError:
        return None

"""protocol.bundle: an agent's per-tick messages in one payload; hostile bytes never escape
as anything but a DecodeError."""

from __future__ import annotations

import pytest
from formation.protocol import bundle, messages
from hypothesis import given
from hypothesis import strategies as st


def outputs() -> list[bytes]:
    return [
        messages.PeerState("f1", 7, 0.7, 1.0, 2.0, 0.1, 0.5, 0.0).encode(),
        messages.Command("f1", 7, 0.7, 0.5, 0.0).encode(),
        messages.AgentStatus("f1", 7, 0.7, "OTR", 1.0, 2.0, 0.1, 0.2, 0.11).encode(),
    ]


def test_pack_then_unpack_gives_the_frames_back_in_order() -> None:
    frames = outputs()
    data = bundle.pack(frames)
    assert data[:4] == b"FZB\x01"
    assert bundle.unpack(data) == frames
    assert [bundle.kind_of(f) for f in frames] == ["peer", "cmd", "status"]
    assert [type(messages.decode(f)) for f in bundle.unpack(data)] == [
        messages.PeerState,
        messages.Command,
        messages.AgentStatus,
    ]


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"FZB",
        b"XYZ\x01\x00\x01a",
        b"FZB\x02\x00\x01a",  # another version
        b"FZB\x01",  # no frame
        b"FZB\x01\x00",  # truncated length
        b"FZB\x01\x00\x05abc",  # truncated frame
        b"FZB\x01\x00\x00",  # empty frame
        b"FZB\x01" + b"\x00\x01a" * (bundle.MAX_FRAMES + 1),
    ],
)
def test_malformed_bundles_raise_a_decode_error(data: bytes) -> None:
    with pytest.raises(messages.MalformedError):
        bundle.unpack(data)


def test_oversize_and_non_bytes_are_refused() -> None:
    with pytest.raises(messages.OversizeError):
        bundle.unpack(b"FZB\x01" + b"x" * messages.MAX_PAYLOAD)
    with pytest.raises(messages.MalformedError):
        bundle.unpack("FZB\x01")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        bundle.pack([])
    with pytest.raises(ValueError):
        bundle.pack([b"x"] * (bundle.MAX_FRAMES + 1))


def test_kind_of_reads_only_a_well_formed_prefix() -> None:
    assert bundle.kind_of(b'{"v":1,"kind":"cmd","src":"f1"}') == "cmd"
    assert bundle.kind_of(b'{"kind":"cmd","v":1}') is None
    assert bundle.kind_of(b'{"v":1,"kind":"' + b"x" * 40) is None
    assert bundle.kind_of(b'{"v":1,"kind":"\xff\xfe"}') is None
    assert bundle.kind_of(b"") is None


@given(st.binary(max_size=300))
def test_any_bytes_unpack_to_frames_or_a_decode_error(data: bytes) -> None:
    for prefix in (b"", b"FZB\x01"):
        try:
            frames = bundle.unpack(prefix + data)
        except messages.DecodeError:
            continue
        assert all(isinstance(f, bytes) and f for f in frames)
        for f in frames:
            bundle.kind_of(f)  # never raises
            try:
                messages.decode(f)
            except messages.DecodeError:
                pass

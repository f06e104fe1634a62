"""The wire codec: round trips, golden byte vectors, and bad input raising the typed errors.

Golden vectors live in tests/data/<kind>.json (one payload per file, the exact bytes). They
are written once by ``python -m tests.test_messages --write-golden``; a change of the wire
layout must change SCHEMA_VERSION and the vectors together.
"""

from __future__ import annotations

import json
import math
import random
import sys
import zlib
from pathlib import Path

import pytest

from protocol import messages as m
from protocol.faults import corrupt_bytes

DATA = Path(__file__).parent / "data"

P1 = m.PoseRecord(1.25, -2.5, 0.75, 0.5, -0.125)
P2 = m.PoseRecord(-3.0, 4.0, -3.0, 0.0, 0.25)

SAMPLES: dict[str, m.Message] = {
    "tick": m.Tick(42, 4.2, {"leader": P1, "f1": P2}),
    "truth": m.GroundTruth(42, 4.2, {"leader": P2, "f1": P1}),
    "cmd": m.Command("f1", 42, 4.2, 0.734, -0.0312),
    "peer": m.PeerState("f2", 42, 4.2, 12.3456, -3.21, 1.234, 0.734, -0.0312),
    "leader": m.LeaderStateMsg("leader", 42, 4.2, 1.0, 2.0, 0.5, 0.8, 0.08, 0.1),
    "status": m.AgentStatus(
        "f1", 42, 4.2, "SDR", 1.01, 2.02, 0.01, 0.02, 0.0224, 0.1, "stale", 99, 3, 1, 2, True
    ),
    "spec": m.FormationSpecMsg(0.0, "leader", {"f1": (1.0, 2.0), "f2": (-1.0, 2.0)}),
    "fault": m.FaultEvent(12.5, "drop", "leader", "f1", "leader #7 loss"),
    "event": m.WorldEvent(12.5, "contact", "f1-f2 impulse 0.3"),
    "hello": m.Hello("f1", True),
}


def test_every_kind_has_a_sample() -> None:
    assert set(SAMPLES) == {cls.KIND for cls in m.MESSAGE_TYPES}
    assert all(SAMPLES[cls.KIND].__class__ is cls for cls in m.MESSAGE_TYPES)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_round_trip(kind: str) -> None:
    msg = SAMPLES[kind]
    data = msg.encode()
    assert m.decode(data) == msg
    assert type(msg).decode(data) == msg
    assert len(data) <= m.MAX_PAYLOAD
    obj = json.loads(data)
    assert obj["v"] == m.SCHEMA_VERSION and obj["kind"] == kind


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_golden_vector(kind: str) -> None:
    golden = (DATA / f"{kind}.json").read_bytes()
    assert SAMPLES[kind].encode() == golden
    assert m.decode(golden) == SAMPLES[kind]


def test_optional_status_fields_and_defaults() -> None:
    s = m.AgentStatus("f1", 0, 0.0, "ALIGN", None, None, None, None, None)
    assert m.decode(s.encode()) == s
    assert s.degraded == "ok" and s.leader_age is None and s.received == 0


def test_contract_layout_of_poses_and_spec() -> None:
    """GroundTruth and FormationSpecMsg carry the /world/poses and /formation/spec layouts."""
    truth = json.loads(SAMPLES["truth"].encode())
    assert truth["robots"]["f1"] == {"x": 1.25, "y": -2.5, "yaw": 0.75, "v": 0.5, "omega": -0.125}
    spec = json.loads(SAMPLES["spec"].encode())
    assert spec["followers"]["f2"] == {"d_q": -1.0, "l_q": 2.0}


def test_kind_mismatch() -> None:
    with pytest.raises(m.KindMismatchError):
        m.Command.decode(SAMPLES["tick"].encode())


def vars_pose() -> dict:
    return {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 0.0, "omega": 0.0}


def forge(obj: dict) -> bytes:
    """A payload with a valid trailer, so that decoding reaches validation."""
    return m.seal(json.dumps(obj, separators=(",", ":")).encode())


def wire(kind: str) -> dict:
    return SAMPLES[kind].to_obj()


@pytest.mark.parametrize(
    ("data", "error"),
    [
        (b"", m.MalformedError),
        (b"{}", m.MalformedError),
        (b"garbage", m.MalformedError),
        ("a string", m.MalformedError),
        (None, m.MalformedError),
        (12, m.MalformedError),
        (b"x" * (m.MAX_PAYLOAD + 1), m.OversizeError),
        (forge({"v": 2, "kind": "cmd"}), m.VersionError),
        (forge({"v": "1", "kind": "cmd"}), m.VersionError),
        (forge({"v": True, "kind": "cmd"}), m.VersionError),
        (forge({"kind": "cmd"}), m.VersionError),
        (forge({"v": 1, "kind": "teleport"}), m.UnknownKindError),
        (forge({"v": 1, "kind": ["cmd"]}), m.UnknownKindError),
        (forge({"v": 1}), m.UnknownKindError),
        (m.seal(b'{"a":[}'), m.MalformedError),
    ],
)
def test_bad_payloads(data: object, error: type[Exception]) -> None:
    with pytest.raises(error):
        m.decode(data)  # type: ignore[arg-type]


def test_json_that_is_not_an_object() -> None:
    body = b'["v",1,"kind","cmd"'
    with pytest.raises(m.MalformedError):
        m.decode(body + b',"crc":"' + b"%08x" % zlib.crc32(body) + b'"}')


@pytest.mark.parametrize(
    ("kind", "field", "value"),
    [
        ("cmd", "speed", math.nan),
        ("cmd", "speed", math.inf),
        ("cmd", "speed", -math.inf),
        ("cmd", "speed", 101.0),
        ("cmd", "speed", "0.5"),
        ("cmd", "speed", True),
        ("cmd", "speed", None),
        ("cmd", "omega", 1e300),
        ("cmd", "k", -1),
        ("cmd", "k", 1.0),
        ("cmd", "k", 2**60),
        ("cmd", "t", -0.1),
        ("cmd", "src", "f/1"),
        ("cmd", "src", ""),
        ("cmd", "src", "x" * 65),
        ("peer", "x", 1.0e6 + 1.0),
        ("peer", "yaw", 20.0),
        ("status", "mode", "DANCE"),
        ("status", "degraded", "fine"),
        ("status", "received", -3),
        ("status", "e_F", -0.1),
        ("status", "compensation", 1),
        ("spec", "followers", {"f1": {"d_q": 1.0, "l_q": 0.0}}),
        ("spec", "followers", {"f1": {"d_q": 1.0}}),
        ("spec", "followers", {"f 1": {"d_q": 1.0, "l_q": 1.0}}),
        ("spec", "followers", [1, 2]),
        ("tick", "poses", {"a": {"x": 0, "y": 0, "yaw": 0, "v": 0}}),
        ("tick", "poses", {"a": {"x": 0, "y": 0, "yaw": 0, "v": 0, "omega": 0, "z": 0}}),
        ("tick", "poses", {"a": [0, 0, 0, 0, 0]}),
        ("tick", "poses", {f"r{i}": dict(vars_pose()) for i in range(m.MAX_ROBOTS + 1)}),
        ("fault", "detail", "x" * (m.TEXT_MAX_LEN + 1)),
        ("fault", "event", 3),
        ("event", "event", "a b"),
    ],
)
def test_invalid_fields_raise_validation_error(kind: str, field: str, value: object) -> None:
    obj = wire(kind)
    obj[field] = value
    data = m.seal(m._JSON.encode(obj).encode()) if _finite(value) else forge_nan(obj)
    with pytest.raises(m.ValidationError):
        m.decode(data)


def _finite(value: object) -> bool:
    return not (isinstance(value, float) and not math.isfinite(value))


def forge_nan(obj: dict) -> bytes:
    # json.dumps writes NaN/Infinity tokens, which Python's json.loads accepts: validation
    # must refuse them.
    return m.seal(json.dumps(obj, separators=(",", ":")).encode())


@pytest.mark.parametrize("kind", ["cmd", "tick", "status"])
def test_missing_and_extra_fields(kind: str) -> None:
    obj = wire(kind)
    obj.pop(next(k for k in obj if k not in ("v", "kind")))
    with pytest.raises(m.ValidationError):
        m.decode(forge(obj))
    obj = wire(kind)
    obj["extra"] = 1
    with pytest.raises(m.ValidationError):
        m.decode(forge(obj))


def test_encode_refuses_invalid_messages() -> None:
    with pytest.raises(m.EncodeError):
        m.Command("f1", 0, 0.0, math.nan, 0.0).encode()
    with pytest.raises(m.EncodeError):
        m.Command("bad id", 0, 0.0, 0.0, 0.0).encode()
    with pytest.raises(m.EncodeError):
        m.PeerState("f1", 0, 0.0, 2e6, 0.0, 0.0, 0.0, 0.0).encode()


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_truncation_is_refused(kind: str) -> None:
    data = SAMPLES[kind].encode()
    for n in range(len(data)):
        with pytest.raises(m.DecodeError):
            m.decode(data[:n])


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_single_byte_flip_is_caught(kind: str) -> None:
    """Each byte XORed with several masks (also digits inside numbers): always a DecodeError."""
    data = SAMPLES[kind].encode()
    for i in range(len(data)):
        for mask in (0x01, 0x02, 0x10, 0x80, 0xFF):
            bad = bytearray(data)
            bad[i] ^= mask
            with pytest.raises(m.DecodeError):
                m.decode(bytes(bad))


def test_fault_model_corruption_is_always_caught() -> None:
    """The fault model flips up to 4 consecutive bytes: a burst CRC-32 always detects."""
    rng = random.Random(7)
    for msg in SAMPLES.values():
        data = msg.encode()
        for _ in range(300):
            bad = corrupt_bytes(rng, data)
            assert bad != data
            with pytest.raises(m.DecodeError):
                m.decode(bad)


def test_error_hierarchy() -> None:
    for err in (
        m.MalformedError,
        m.IntegrityError,
        m.OversizeError,
        m.VersionError,
        m.UnknownKindError,
        m.KindMismatchError,
        m.ValidationError,
    ):
        assert issubclass(err, m.DecodeError)
    assert issubclass(m.DecodeError, m.ProtocolError)
    assert issubclass(m.EncodeError, m.ProtocolError)


def test_decode_accepts_zenoh_bytes() -> None:
    import zenoh

    data = SAMPLES["cmd"].encode()
    assert m.decode(zenoh.ZBytes(data)) == SAMPLES["cmd"]
    assert m.decode(bytearray(data)) == SAMPLES["cmd"]
    assert m.decode(memoryview(data)) == SAMPLES["cmd"]


def write_golden() -> None:
    DATA.mkdir(exist_ok=True)
    for kind, msg in SAMPLES.items():
        (DATA / f"{kind}.json").write_bytes(msg.encode())


if __name__ == "__main__" and sys.argv[1:] == ["--write-golden"]:
    write_golden()

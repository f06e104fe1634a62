"""The wire codec: round trips, golden byte vectors, and bad input raising the typed errors.

Every kind has two layouts: the binary one (``encode``, protocol/codec.py) and the documented
JSON one (``encode_json``, what the log holds); ``decode`` takes either. Golden vectors live in
tests/data/<kind>.json and <kind>.bin (one payload per file, the exact bytes). They are written
once by ``python -m tests.test_messages --write-golden``; a change of a wire layout must change
SCHEMA_VERSION (JSON) or codec.BINARY_VERSION and the vectors together. The binary layout's own
hostile tests are in tests/test_codec.py.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import sys
import zlib
from collections.abc import Mapping
from pathlib import Path

import pytest
from formation.agents.faults import corrupt_bytes
from formation.protocol import messages as m

DATA = Path(__file__).parent / "data"

P1 = m.PoseRecord(1.25, -2.5, 0.75, 0.5, -0.125)
P2 = m.PoseRecord(-3.0, 4.0, -3.0, 0.0, 0.25)

SAMPLES: dict[str, m.Message] = {
    "tick": m.Tick(42, 4.2, {"leader": P1, "f1": P2}),
    "truth": m.GroundTruth(42, 4.2, {"leader": P2, "f1": P1}),
    "cmd": m.Command("f1", 42, 4.2, 0.734, -0.0312),
    "peer": m.PeerState("f2", 42, 4.2, 12.3456, -3.21, 1.234, 0.734, -0.0312),
    "leader": m.LeaderStateMsg("leader", 42, 4.2, 1.0, 2.0, 0.5, 0.8, 0.08, 0.1),
    "group": m.GroupStateMsg("leader", 42, 4.2, 0.75, 0.54, 0.43, "lagging", 0.56, 2),
    "passage": m.PassageMsg("leader", 42, 42.0, 3.5, 1.25, 2.25, 1.0),
    "status": m.AgentStatus(
        "f1",
        42,
        4.2,
        "SDR",
        1.01,
        2.02,
        0.01,
        0.02,
        0.0224,
        0.1,
        "stale",
        99,
        3,
        1,
        2,
        True,
        e_F_source="formation",
        info={"gain": 0.5, "s_reached": 12.25},
    ),
    "spec": m.FormationSpecMsg(0.0, "leader", {"f1": (1.0, 2.0), "f2": (-1.0, 2.0)}),
    "fault": m.FaultEvent(12.5, "drop", "leader", "f1", "leader #7 loss"),
    "event": m.WorldEvent(12.5, "contact", "f1-f2 impulse 0.3"),
    "hello": m.Hello("f1", True),
    "progress": m.Progress(42.0, 0.0123, {"f1": "OTR", "f2": "SDR"}),
    "scan": m.Scan("f1", 42, 4.2, -1.5, 0.75, 8.0, (1.2345, 8.0, 0.0, 7.5, 3.25)),
}


ENCODINGS = {"binary": lambda msg: msg.encode(), "json": lambda msg: msg.encode_json()}


def test_every_kind_has_a_sample() -> None:
    assert set(SAMPLES) == {cls.KIND for cls in m.MESSAGE_TYPES}
    assert all(SAMPLES[cls.KIND].__class__ is cls for cls in m.MESSAGE_TYPES)


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_round_trip(kind: str) -> None:
    msg = SAMPLES[kind]
    for data in (msg.encode(), msg.encode_json()):
        assert m.decode(data) == msg
        assert type(msg).decode(data) == msg
        assert len(data) <= m.MAX_PAYLOAD
    obj = json.loads(msg.encode_json())
    assert obj["v"] == m.SCHEMA_VERSION and obj["kind"] == kind
    # every kind but the scan (JSON by choice: protocol/codec.py) has a binary layout
    assert msg.encode()[:2] == (b'{"' if kind == "scan" else b"FM")


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_golden_vector(kind: str) -> None:
    golden = (DATA / f"{kind}.json").read_bytes()
    assert SAMPLES[kind].encode_json() == golden
    assert m.decode(golden) == SAMPLES[kind]
    if kind == "scan":
        return  # JSON by choice: no binary layout
    golden = (DATA / f"{kind}.bin").read_bytes()
    assert SAMPLES[kind].encode() == golden
    assert m.decode(golden) == SAMPLES[kind]


def test_optional_status_fields_and_defaults() -> None:
    s = m.AgentStatus("f1", 0, 0.0, "ALIGN", None, None, None, None, None)
    assert m.decode(s.encode()) == s
    assert m.decode(s.encode_json()) == s
    assert s.degraded == "ok" and s.leader_age is None and s.received == 0


def test_contract_layout_of_poses_and_spec() -> None:
    """GroundTruth and FormationSpecMsg carry the /world/poses and /formation/spec layouts."""
    truth = json.loads(SAMPLES["truth"].encode_json())
    assert truth["robots"]["f1"] == {"x": 1.25, "y": -2.5, "yaw": 0.75, "v": 0.5, "omega": -0.125}
    spec = json.loads(SAMPLES["spec"].encode_json())
    assert spec["followers"]["f2"] == {"d_q": -1.0, "l_q": 2.0}


def test_kind_mismatch() -> None:
    for data in (SAMPLES["tick"].encode(), SAMPLES["tick"].encode_json()):
        with pytest.raises(m.KindMismatchError):
            m.Command.decode(data)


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
        ("status", "mode", "a b"),  # a law's word is an identifier
        ("status", "mode", "M" * (m.ID_MAX_LEN + 1)),
        ("status", "info", {"gain": "0.5"}),
        ("status", "info", {"a b": 0.5}),
        ("status", "info", {"k" * (m.INFO_KEY_MAX_LEN + 1): 0.5}),
        ("status", "info", {f"k{i}": 1.0 for i in range(m.INFO_MAX + 1)}),
        ("status", "info", {"gain": True}),
        ("status", "info", [0.5]),
        ("status", "degraded", "fine"),
        ("status", "received", -3),
        ("status", "e_F", -0.1),
        ("status", "compensation", 1),
        ("status", "e_F_source", "aggregate"),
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
        ("scan", "ranges", [1.0, math.nan, 2.0]),
        ("scan", "ranges", [1.0, math.inf]),
        ("scan", "ranges", [1.0, -0.5]),
        ("scan", "ranges", [1.0, 8.5]),  # beyond the scan's own range_max
        ("scan", "ranges", []),
        ("scan", "ranges", [1.0] * (m.SCAN_BEAMS_MAX + 1)),
        ("scan", "ranges", [1.0, "2.0"]),
        ("scan", "ranges", {"0": 1.0}),
        ("scan", "range_max", 0.0),
        ("scan", "range_max", math.nan),
        ("scan", "angle_min", 4.0),
        ("scan", "angle_increment", -0.1),
        ("scan", "robot", "f/1"),
    ],
)
def test_invalid_fields_raise_validation_error(kind: str, field: str, value: object) -> None:
    obj = wire(kind)
    obj[field] = value
    data = m.seal(m._JSON.encode(obj).encode()) if _finite(value) else forge_nan(obj)
    with pytest.raises(m.ValidationError):
        m.decode(data)


def _finite(value: object) -> bool:
    if isinstance(value, list):
        return all(_finite(v) for v in value)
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


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_truncation_is_refused(kind: str, encoding: str) -> None:
    data = ENCODINGS[encoding](SAMPLES[kind])
    for n in range(len(data)):
        with pytest.raises(m.DecodeError):
            m.decode(data[:n])


@pytest.mark.parametrize("encoding", sorted(ENCODINGS))
@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_single_byte_flip_is_caught(kind: str, encoding: str) -> None:
    """Each byte XORed with several masks (also digits inside numbers): always a DecodeError."""
    data = ENCODINGS[encoding](SAMPLES[kind])
    for i in range(len(data)):
        for mask in (0x01, 0x02, 0x10, 0x80, 0xFF):
            bad = bytearray(data)
            bad[i] ^= mask
            with pytest.raises(m.DecodeError):
                m.decode(bytes(bad))


def test_fault_model_corruption_is_always_caught() -> None:
    """The fault model flips up to 4 consecutive bytes: a burst CRC-32 always detects."""
    rng = random.Random(7)
    for data in [enc(msg) for msg in SAMPLES.values() for enc in ENCODINGS.values()]:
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

    for data in (SAMPLES["cmd"].encode(), SAMPLES["cmd"].encode_json()):
        assert m.decode(zenoh.ZBytes(data)) == SAMPLES["cmd"]
        assert m.Command.decode(zenoh.ZBytes(data)) == SAMPLES["cmd"]
        assert m.decode(bytearray(data)) == SAMPLES["cmd"]
        assert m.decode(memoryview(data)) == SAMPLES["cmd"]


def reference_encode(msg: m.Message) -> bytes:
    """The wire layout as first written, kept plain: the compiled encoder must match it.

    json with separators (",", ":"); keys v, kind, then the fields in dataclass order under
    their wire names (poses as x, y, yaw, v, omega objects, slots as d_q, l_q objects); then
    the CRC trailer as ``seal`` writes it.
    """
    obj: dict = {"v": m.SCHEMA_VERSION, "kind": msg.KIND}
    for f in dataclasses.fields(msg):  # type: ignore[arg-type]
        value = getattr(msg, f.name)
        if isinstance(value, dict):
            value = {
                k: (
                    {g.name: getattr(v, g.name) for g in dataclasses.fields(v)}
                    if isinstance(v, m.PoseRecord)
                    else {"d_q": v[0], "l_q": v[1]}
                    if isinstance(v, tuple)
                    else v
                )
                for k, v in value.items()
            }
        obj[{"v": "speed", "kind": "event"}.get(f.name, f.name)] = value
    prefix = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()[:-1]
    return prefix + b',"crc":"' + b"%08x" % zlib.crc32(prefix) + b'"}'


MANY = {f"r{i}": m.PoseRecord(1.5 * i, -0.25 * i, math.sin(i), 0.8, 0.05) for i in range(32)}
VARIANTS: list[m.Message] = [
    *SAMPLES.values(),
    m.Tick(2**53, 1.0e9, MANY),
    m.GroundTruth(0, 0.0, {}),
    m.Tick(1, 0.5, {"a": m.PoseRecord(1, -2, 0, 0, 0)}),  # ints stay ints on the wire
    m.Tick(1, 5e-324, {"a": m.PoseRecord(-0.0, 1e-300, -12.5, 99.99, -1e-9)}),
    m.Command("f-1_x", 0, 0, 0, 0),
    m.AgentStatus("f1", 0, 0.0, "ALIGN", None, None, None, None, None),
    m.AgentStatus("f1", 7, 0.7, "STOP", -1, 2, 3, 4, 5, 6, "stop", 1, 2, 3, 4, False, 5),
    m.FormationSpecMsg(1.0, "L", {f"f{i}": (i - 8.5, 0.25 * i + 0.1) for i in range(16)}),
    m.FaultEvent(0.0, "kill", "*", "*", 'caf\u00e9 \u2713 "quoted" \\ \n\t\x00'),
    m.WorldEvent(1e9, "contact", ""),
    m.Hello("recorder"),
]


@pytest.mark.parametrize("msg", VARIANTS, ids=lambda msg: msg.KIND)
def test_encoding_is_byte_identical_to_the_reference_layout(msg: m.Message) -> None:
    want = reference_encode(msg)
    assert msg.encode_json() == want
    assert msg.encode_json(check=False) == want
    assert m.decode(want) == msg
    assert m.decode(msg.encode()) == msg
    assert msg.encode(check=False) == msg.encode()


@pytest.mark.parametrize("msg", VARIANTS, ids=lambda msg: msg.KIND)
def test_decoded_messages_are_what_the_constructor_makes(msg: m.Message) -> None:
    """Decoders build on slots twins: same type, values, equality, repr, hash and frozenness."""
    cls = type(msg)
    # what the constructor makes of the same wire object (the reference _from_obj calls cls)
    want = m.Message._from_obj.__func__(cls, m._unseal(msg.encode_json()))  # type: ignore[attr-defined]
    for got in (cls.decode(msg.encode_json()), cls.decode(msg.encode())):
        check_built_as_constructed(cls, got, want, msg)


def check_built_as_constructed(cls: type, got: m.Message, want: m.Message, msg: m.Message) -> None:
    assert type(got) is cls and got == want == msg and repr(got) == repr(want)
    first = dataclasses.fields(cls)[0].name  # type: ignore[arg-type]
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(got, first, getattr(got, first))
    if not any(isinstance(getattr(got, name), Mapping) for name, _, _ in cls._WIRE):
        assert hash(got) == hash(want)
    for rec in [*getattr(got, "poses", {}).values(), *getattr(got, "robots", {}).values()]:
        assert type(rec) is m.PoseRecord and type(rec.x) is float
        assert hash(rec) == hash(m.PoseRecord(rec.x, rec.y, rec.yaw, rec.v, rec.omega))
        with pytest.raises(dataclasses.FrozenInstanceError):
            rec.x = 0.0  # type: ignore[misc]


HOSTILE = [None, True, False, 0, 1, -1, 1.5, -0.0, 2**60, 1e300, "", "f1", "f 1", "*", [], {}]


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_compiled_codec_matches_the_reference_definitions(kind: str) -> None:
    """Each kind's compiled to_obj/_from_obj agree with Message's loops, field by field."""
    msg = SAMPLES[kind]
    cls = type(msg)
    assert msg.to_obj() == m.Message.to_obj(msg)
    reference = m.Message._from_obj.__func__  # type: ignore[attr-defined]
    joint = getattr(cls, "_JOINT", lambda got: got)  # a kind's check across its fields

    def outcome(fn, obj: dict) -> tuple:
        try:
            got = fn(obj)
        except m.DecodeError as exc:
            return type(exc), str(exc)
        return type(got), repr(got)

    base = m.Message.to_obj(msg)
    cases = [base, {**base, "extra": 1}, {k: v for k, v in base.items() if k != "t"}]
    for wire in base:
        cases += [{**base, wire: value} for value in HOSTILE]
    for obj in cases:
        assert outcome(cls._from_obj, obj) == outcome(lambda o: joint(reference(cls, o)), obj), obj


POSE_BOUNDS = {
    "x": m.POS_MAX,
    "y": m.POS_MAX,
    "yaw": m.ANGLE_MAX,
    "v": m.SPEED_MAX,
    "omega": m.RATE_MAX,
}


@pytest.mark.parametrize("key", sorted(POSE_BOUNDS))
def test_each_pose_number_is_checked_in_the_inlined_loop(key: str) -> None:
    hi = POSE_BOUNDS[key]
    for value in (hi, -hi, 0, -3, 0.5):
        obj = wire("tick") | {"poses": {"a": vars_pose() | {key: value}}}
        got = getattr(m.Tick.decode(forge(obj)).poses["a"], key)
        assert got == value and type(got) is float
    beyond = math.nextafter(hi, math.inf)
    for value in (beyond, -beyond, 2**60, True, None, "0", [], math.nan, math.inf):
        obj = wire("tick") | {"poses": {"a": vars_pose(), "b": vars_pose() | {key: value}}}
        with pytest.raises(m.ValidationError, match=key):
            m.decode(forge_nan(obj))
    obj = wire("truth") | {"robots": {"a": {k: 0.0 for k in POSE_BOUNDS if k != key} | {"z": 0.0}}}
    with pytest.raises(m.ValidationError, match="exactly"):
        m.decode(forge(obj))


def test_the_shortcut_parse_reads_what_json_loads_reads() -> None:
    def sealed(prefix: bytes) -> bytes:
        return prefix + b',"crc":"%08x"}' % zlib.crc32(prefix)

    prefix = SAMPLES["cmd"].encode_json()[: -len(b',"crc":"00000000"}')]
    assert m.decode(sealed(prefix)) == SAMPLES["cmd"]
    assert m.decode(sealed(b" \n" + prefix)) == SAMPLES["cmd"]  # json.loads skips it
    with pytest.raises(m.MalformedError, match="Extra data"):
        m.decode(sealed(b'{"a":1} ' + prefix))
    for bad in (b"{\x00" + prefix[1:], prefix.replace(b'"f1"', b'"\xff"')):
        with pytest.raises(m.MalformedError):
            m.decode(sealed(bad))
    with pytest.raises(m.ValidationError):  # raw UTF-8 parses, then fails the id check
        m.decode(sealed(prefix.replace(b'"f1"', '"\u00e9"'.encode())))


def test_identifier_cache_is_bounded_and_holds_only_valid_ids() -> None:
    for i in range(m._ID_CACHE_MAX + 100):
        m.Command.decode(m.Command(f"robot{i}", 0, 0.0, 0.0, 0.0).encode())
        assert len(m._known_ids) <= m._ID_CACHE_MAX
    bad = m.Command("f1", 0, 0.0, 0.0, 0.0).to_obj() | {"src": "f 1"}
    with pytest.raises(m.ValidationError):
        m.decode(forge(bad))
    assert "f 1" not in m._known_ids
    m.Command.decode(SAMPLES["cmd"].encode())
    assert "f1" in m._known_ids


def write_golden() -> None:
    DATA.mkdir(exist_ok=True)
    for kind, msg in SAMPLES.items():
        (DATA / f"{kind}.json").write_bytes(msg.encode_json())
        (DATA / f"{kind}.bin").write_bytes(msg.encode())


if __name__ == "__main__" and sys.argv[1:] == ["--write-golden"]:
    write_golden()

"""The binary wire layout (protocol/codec.py): hostile frames raise the typed errors.

Frames are forged with a valid CRC (``encode(check=False)`` of a message holding the hostile
value, or bytes patched and resealed with ``codec.forge``) so that decoding reaches the check
under test. A differential property test holds the binary decoder to the JSON one: for values
of the right types, both accept the same messages and refuse the same ones.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import subprocess
import sys
import textwrap
import zlib

import pytest
from formation.protocol import bundle, codec
from formation.protocol import messages as m
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_messages import SAMPLES

BINARY = {kind: msg for kind, msg in SAMPLES.items() if type(msg)._BIN_ENCODE is not None}
HEAD = codec._HEAD_LEN


def reseal(frame: bytes | bytearray) -> bytes:
    """The frame's body (without its CRC) with a fresh valid CRC."""
    return codec.forge(bytes(frame[:-4]))


def scalar_fields(kind: str) -> list[tuple[str, codec.WireType]]:
    cls = type(SAMPLES[kind])
    return [
        (n, wt)
        for n, wt in cls._BIN_TYPES.items()
        if wt in (codec.FLOAT, codec.INT, codec.OPT_FLOAT)
    ]


def bounds_of(kind: str, name: str) -> tuple:
    cls = type(SAMPLES[kind])
    return codec._bounds(cls._CHECKS[name], name)[:2]


# Kinds that travel as JSON by choice: a scan goes from the world to one robot on its own key, and
# its ranges are checked against its own range_max (Scan._JOINT), not a column's fixed bounds.
JSON_ONLY = {"scan"}


def test_every_kind_has_a_binary_layout_and_a_code_of_its_own() -> None:
    assert set(BINARY) == set(SAMPLES) - JSON_ONLY
    for kind in JSON_ONLY:
        frame = SAMPLES[kind].encode()
        assert frame.startswith(b'{"v":') and m.decode(frame) == SAMPLES[kind]
    codes = [cls._BIN_CODE for cls in m.MESSAGE_TYPES if cls.KIND not in JSON_ONLY]
    assert len(set(codes)) == len(codes)
    for kind, msg in BINARY.items():
        frame = msg.encode()
        assert frame[:2] == codec.MAGIC and frame[2] == codec.BINARY_VERSION
        assert bundle.kind_of(frame) == kind
        assert zlib.crc32(frame[:-4]) == struct.unpack("<I", frame[-4:])[0]


@pytest.mark.parametrize("kind", sorted(BINARY))
def test_every_bit_flip_after_the_magic_is_an_integrity_error(kind: str) -> None:
    data = BINARY[kind].encode()
    for i in range(len(data)):
        for bit in range(8):
            bad = bytearray(data)
            bad[i] ^= 1 << bit
            expected = m.IntegrityError if i >= 2 else m.DecodeError
            with pytest.raises(expected):
                m.decode(bytes(bad))


@pytest.mark.parametrize("kind", sorted(BINARY))
def test_every_resealed_truncation_and_extension_is_refused(kind: str) -> None:
    """Cut or padded frames with a valid CRC: the lengths are checked, not only the CRC."""
    data = BINARY[kind].encode()
    for n in range(HEAD, len(data) - 4):
        with pytest.raises((m.MalformedError, m.ValidationError)):
            m.decode(codec.forge(data[:n]))
    for pad in (b"\x00", b"\x00" * 8, b"junk"):
        with pytest.raises(m.MalformedError):
            m.decode(codec.forge(data[:-4] + pad))


def test_unknown_version_and_kind_code() -> None:
    data = bytearray(SAMPLES["cmd"].encode())
    for version in (0, 1, 2, 4, 255):
        data[2] = version
        with pytest.raises(m.VersionError):
            m.decode(reseal(data))
    data[2] = codec.BINARY_VERSION
    for code in (0, max(codec.KIND_BY_CODE) + 1, 200, 255):
        data[3] = code
        with pytest.raises(m.UnknownKindError):
            m.decode(reseal(data))
        assert bundle.kind_of(reseal(data)) is None
    with pytest.raises(m.KindMismatchError):
        m.Command.decode(SAMPLES["peer"].encode())
    with pytest.raises(m.MalformedError):
        m.decode(codec.MAGIC + b"\x02")


HOSTILE_FLOATS = [math.nan, math.inf, -math.inf, -math.nan]


@pytest.mark.parametrize("kind", sorted(BINARY))
def test_hostile_scalars_are_validation_errors(kind: str) -> None:
    """NaN, inf and the first value beyond each bound, in every scalar field of every kind."""
    msg = BINARY[kind]
    fields = scalar_fields(kind)
    assert fields or kind == "hello"
    for name, wt in fields:
        lo, hi = bounds_of(kind, name)
        if wt is codec.INT:
            values = [lo - 1, hi + 1]
        else:
            values = [*HOSTILE_FLOATS, math.nextafter(hi, math.inf), math.nextafter(lo, -math.inf)]
        for value in values:
            data = dataclasses.replace(msg, **{name: value}).encode(check=False)
            with pytest.raises(m.ValidationError):
                m.decode(data)
        for value in (lo, hi):  # the bounds themselves are in
            got = m.decode(dataclasses.replace(msg, **{name: value}).encode(check=False))
            assert getattr(got, name) == value


POSE_KEYS = ("x", "y", "yaw", "v", "omega")


@pytest.mark.parametrize("key", POSE_KEYS)
@pytest.mark.parametrize("row", [0, 7, 15])
def test_each_number_of_a_pose_table_is_checked(key: str, row: int) -> None:
    hi = {k: c[1] for k, c in zip(POSE_KEYS, codec._POSE_COLS, strict=True)}[key]
    for value in (*HOSTILE_FLOATS, math.nextafter(hi, math.inf), -math.nextafter(hi, math.inf)):
        poses = {f"r{i}": m.PoseRecord(1.0, 2.0, 0.5, 0.25, 0.125) for i in range(16)}
        poses[f"r{row}"] = dataclasses.replace(poses[f"r{row}"], **{key: value})
        for cls in (m.Tick, m.GroundTruth):
            data = cls(3, 0.3, poses).encode(check=False)
            with pytest.raises(m.ValidationError, match=key):
                m.decode(data)


def test_slot_and_mode_tables() -> None:
    spec = SAMPLES["spec"]
    for slot in ((1.0, 0.0), (1.0, -2.0), (math.nan, 1.0), (1.0, math.inf), (2e7, 1.0)):
        bad = dataclasses.replace(spec, followers={"f1": slot})
        with pytest.raises(m.ValidationError):
            m.decode(bad.encode(check=False))
    data = bytearray(SAMPLES["progress"].encode())
    data[-5] = len(m.MODES)  # the last mode's index, one past the last mode
    with pytest.raises(m.ValidationError, match="mode index"):
        m.decode(reseal(data))


def frame_of(kind: str, **fields: object) -> bytes:
    return dataclasses.replace(SAMPLES[kind], **fields).encode(check=False)


VERSION = codec.BINARY_VERSION


def test_hostile_ids_and_id_blocks() -> None:
    for src in ("f 1", "f,1", "f/1", "", "x" * 65, "caf\u00e9"):
        try:
            data = frame_of("cmd", src=src)
        except m.EncodeError:  # not ASCII: patched in below
            data = frame_of("cmd", src="cafe").replace(b"\x04cafe", b"\x05caf\xc3\xa9")
            data = reseal(data)
        with pytest.raises(m.ValidationError):
            m.decode(data)
    p = m.PoseRecord(0.0, 0.0, 0.0, 0.0, 0.0)
    for ids in (["a", "a"], ["a b"], ["a", ""], ["x" * 65]):
        block = ",".join(ids).encode()
        body = struct.pack("<2sBBqdHH", codec.MAGIC, VERSION, 1, 1, 0.1, len(ids), len(block))
        data = codec.forge(body + block + struct.pack(f"<{5 * len(ids)}d", *[0.0] * 5 * len(ids)))
        with pytest.raises(m.ValidationError):
            m.decode(data)
    good = m.Tick(1, 0.1, {"a": p, "b": p}).encode()
    # the count says 3 robots for 2 ids; a block longer than the frame
    for patched in (good.replace(b"\x02\x00\x03\x00a,b", b"\x03\x00\x03\x00a,b"),
                    good.replace(b"\x02\x00\x03\x00a,b", b"\x02\x00\xff\x00a,b")):  # fmt: skip
        assert patched != good
        with pytest.raises(m.MalformedError):
            m.decode(reseal(patched))
    many = struct.pack("<2sBBqdHH", codec.MAGIC, VERSION, 1, 1, 0.1, m.MAX_ROBOTS + 1, 0)
    with pytest.raises(m.ValidationError, match="more than"):
        m.decode(codec.forge(many))
    assert len(codec._ids_cache) <= codec._IDS_CACHE_MAX


def test_booleans_choices_masks_and_text() -> None:
    hello = bytearray(m.Hello("f1", True).encode())
    hello[4] = 2  # reply: neither 0 nor 1
    with pytest.raises(m.ValidationError, match="true or false"):
        m.decode(reseal(hello))
    status = bytearray(SAMPLES["status"].encode())
    mask_at = HEAD
    status[mask_at] |= 0x80  # a bit of no optional field
    with pytest.raises(m.MalformedError, match="mask"):
        m.decode(reseal(status))
    status = bytearray(SAMPLES["status"].encode())
    status[mask_at] &= ~1  # d absent, but its 8 bytes are not 0
    with pytest.raises(m.MalformedError, match="absent"):
        m.decode(reseal(status))
    status = SAMPLES["status"].encode()  # its mode, a law's word: an identifier
    assert b"\x03SDR" in status
    with pytest.raises(m.ValidationError, match="mode"):
        m.decode(reseal(status.replace(b"\x03SDR", b"\x03S R")))
    # its info: a count, then (key, f64) pairs; a count beyond the pairs, a key twice, a NaN
    info = status[status.index(b"\x04gain") - 1 : -4]
    assert info[0] == 2
    for bad, err in (
        (bytes((3,)) + info[1:], m.MalformedError),
        (info[:1] + info[1:14] + info[1:14], m.ValidationError),
        (info[:6] + struct.pack("<d", math.nan) + info[14:], m.ValidationError),
    ):
        with pytest.raises(err):
            m.decode(reseal(status.replace(info, bad)))
    with pytest.raises(m.ValidationError):
        m.decode(frame_of("fault", detail="x" * (m.TEXT_MAX_LEN + 1)))
    ev = frame_of("event", detail="ok!")
    with pytest.raises(m.ValidationError, match="UTF-8"):
        m.decode(reseal(ev.replace(b"ok!", b"o\xff!")))
    assert m.decode(frame_of("fault", src="*", dst="*")).src == "*"


def test_poses_materialise_on_read() -> None:
    poses = {f"r{i}": m.PoseRecord(1.0 * i, -1.0 * i, 0.5, 0.25, 0.125) for i in range(16)}
    tick = m.Tick.decode(m.Tick(5, 0.5, poses).encode())
    table = tick.poses
    assert type(table) is codec.PoseTable and len(table) == 16
    assert "r3" in table and "r16" not in table and table.get("r16") is None
    assert table.keys() <= set(poses) and list(table) == list(poses)
    rec = table["r7"]
    assert type(rec) is m.PoseRecord and rec == poses["r7"] and type(rec.x) is float
    assert table == poses and dict(table) == poses and repr(table) == repr(poses)
    with pytest.raises(KeyError):
        table["zz"]
    assert m.decode(tick.encode()) == tick  # a decoded table encodes again, as it came


def test_encode_refuses_what_the_layout_cannot_hold() -> None:
    with pytest.raises(m.EncodeError):
        dataclasses.replace(SAMPLES["cmd"], k=1.5).encode(check=False)
    with pytest.raises(m.EncodeError):
        dataclasses.replace(SAMPLES["cmd"], src="x" * 300).encode(check=False)
    with pytest.raises(m.EncodeError):
        dataclasses.replace(SAMPLES["status"], mode="D" * 300).encode(check=False)
    with pytest.raises(m.EncodeError):
        dataclasses.replace(SAMPLES["status"], info={"gain": "high"}).encode(check=False)
    with pytest.raises(m.EncodeError):
        dataclasses.replace(SAMPLES["cmd"], k=2**64).encode(check=False)
    with pytest.raises(m.EncodeError):  # check=True: the JSON checks' exact types (no bool)
        dataclasses.replace(SAMPLES["cmd"], v=True).encode()


def test_json_form_is_the_documented_layout() -> None:
    """What the recorder logs for a binary frame is byte for byte encode_json of its message."""
    from tests.test_messages import VARIANTS

    for msg in SAMPLES.values():
        binary, text = msg.encode(), msg.encode_json()
        assert m.json_form(binary, m.decode(binary)) == text
        assert m.json_form(text, m.decode(text)) is text
    for msg in VARIANTS:  # ints in float fields come back as floats: the decoded message's JSON
        decoded = m.decode(msg.encode())
        assert m.json_form(msg.encode(), decoded) == decoded.encode_json()


# ---------------------------------------------------------------- differential property

VALID_IDS = st.sampled_from(["f1", "leader", "a-b_C9", "x" * 64])
IDS = st.one_of(
    VALID_IDS,
    VALID_IDS,
    st.text(alphabet="ab,/ *\u00e9-", max_size=5),
    st.just("x" * 65),
)
VALID_FLOATS = st.floats(-12.0, 12.0)
VALID_INTS = st.integers(0, 1000)
FLOATS = st.one_of(
    VALID_FLOATS,
    VALID_FLOATS,
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, 4 * math.pi, 100.0, 1e6, 1e7, 1e9, 5e-324]),
)
INTS = st.one_of(
    st.integers(0, 1000),
    st.integers(-5, 5),
    st.integers(-(2**63), 2**63 - 1),
    st.just(2**53 + 1),
)


def value_of(cls: type[m.Message], name: str, wt: codec.WireType, hostile: bool):
    """A strategy of values of field ``name``: within its bounds, or of any value of its type."""
    floats, ints, ids = (FLOATS, INTS, IDS) if hostile else (VALID_FLOATS, VALID_INTS, VALID_IDS)
    if wt in (codec.FLOAT, codec.OPT_FLOAT, codec.INT) and not hostile:
        lo, hi = codec._bounds(cls._CHECKS[name], name)[:2]
        v = st.integers(lo, min(hi, 10**6)) if wt is codec.INT else st.floats(lo, hi)
        return st.one_of(st.none(), v) if wt is codec.OPT_FLOAT else v
    if wt is codec.FLOAT:
        return floats
    if wt is codec.OPT_FLOAT:
        return st.one_of(st.none(), floats)
    if wt is codec.INT:
        return ints
    if wt is codec.BOOL:
        return st.booleans()
    if wt.name == "choice":
        return st.sampled_from(wt.values)
    if wt.name == "opt_choice":
        return st.one_of(st.none(), st.sampled_from(wt.values))
    if wt in (codec.ID, codec.LINK_END):
        return st.one_of(ids, st.just("*")) if hostile else ids
    if wt is codec.TEXT:
        return st.text(max_size=20) | st.just("y" * (m.TEXT_MAX_LEN + 1)) if hostile else st.text()
    if wt is codec.POSES:
        pose = st.builds(m.PoseRecord, floats, floats, floats, floats, floats)
        return st.dictionaries(ids, pose, max_size=3)
    if wt is codec.SLOTS:
        l_q = floats if hostile else st.floats(0.01, 10.0)
        return st.dictionaries(ids, st.tuples(floats, l_q), max_size=3)
    if wt is codec.MODES:
        return st.dictionaries(ids, st.sampled_from(m.MODES), max_size=3)
    if wt is codec.INFO:
        keys = ids | st.just("k" * (m.INFO_KEY_MAX_LEN + 1)) if hostile else VALID_IDS
        return st.dictionaries(keys, floats, max_size=m.INFO_MAX + 1 if hostile else 3)
    raise AssertionError(wt)


@st.composite
def hostile_messages(draw: st.DrawFn) -> m.Message:
    """A message of any kind with 0 to 2 fields of hostile values (NaN, beyond bounds, ...)."""
    cls = draw(st.sampled_from([type(msg) for msg in BINARY.values()]))
    names = list(cls._BIN_TYPES)
    hostile = set(draw(st.lists(st.sampled_from(names), max_size=2)))
    return cls(**{n: draw(value_of(cls, n, wt, n in hostile)) for n, wt in cls._BIN_TYPES.items()})


def outcome(encode, msg: m.Message) -> object:
    """The decoded message, or "refused" (by the encoder: JSON has no NaN, the binary layout
    no int beyond 64 bits; or by the decoder)."""
    try:
        data = encode(msg)
    except ValueError:
        return "refused"
    try:
        return m.decode(data)
    except m.DecodeError:
        return "refused"


@settings(max_examples=500, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
@given(hostile_messages())
def test_binary_accepts_exactly_what_json_accepts(msg: m.Message) -> None:
    binary = outcome(lambda x: x.encode(check=False), msg)
    text = outcome(lambda x: x.encode_json(check=False), msg)
    assert binary == text
    if binary != "refused":  # and the recorder's transcoding of the frame is its JSON layout
        assert m.json_form(msg.encode(check=False), binary) == binary.encode_json()


def test_a_kind_without_a_layout_travels_as_json_and_one_line_gives_it_one() -> None:
    """A new kind (a range scan with a tuple of floats) before and after its layout line."""
    script = textwrap.dedent(
        """
        import math
        from dataclasses import dataclass
        from typing import ClassVar
        from formation.protocol import codec, messages as m

        def ranges(x, name):  # JSON gives a list, the binary layout a tuple
            if type(x) in (tuple, list) and len(x) <= 360 and all(
                    type(r) is float and 0.0 <= r <= 50.0 for r in x):
                return tuple(x)
            raise m.ValidationError(f"{name} must be at most 360 ranges in [0, 50]")
        m._inline(ranges, "False", lo=0.0, hi=50.0)

        @m._register
        @dataclass(frozen=True, slots=True)
        class Scan(m.Message):
            KIND: ClassVar[str] = "scan"
            src: str
            k: int
            t: float
            ranges: tuple
            _CHECKS: ClassVar[dict] = {"src": m._ident, "k": m._tick, "t": m._time,
                                       "ranges": ranges}

        s = Scan("f1", 3, 0.3, (1.0, 2.5, 50.0))
        assert s.encode()[:1] == b"{" and m.decode(s.encode()) == s
        codec.layout(Scan, 200, src=codec.ID, k=codec.INT, t=codec.FLOAT,
                     ranges=codec.floats(360))
        data = s.encode()
        assert data[:2] == codec.MAGIC and m.decode(data) == s and Scan.decode(data) == s
        for bad in ((1.0, math.nan), (51.0,), (-1.0,), (1.0,) * 361):
            try:
                m.decode(Scan("f1", 3, 0.3, bad).encode(check=False))
            except m.ValidationError:
                continue
            raise SystemExit(f"accepted {bad[:3]}")
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr

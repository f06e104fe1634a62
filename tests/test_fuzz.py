"""Hostile input: generated payloads against every decoder raise only the typed errors.

Three families, each of several thousand examples (more than 10,000 in all): random bytes,
valid messages with mutated bytes, and random JSON objects (sealed with a valid CRC so that
they reach validation, some of them shaped like real messages with hostile field values).
"""

from __future__ import annotations

import json

from formation.protocol import messages as m
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.test_messages import SAMPLES

DECODERS = [m.decode, *(cls.decode for cls in m.MESSAGE_TYPES)]
FUZZ = settings(
    max_examples=3500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def check_all(data: bytes) -> None:
    for dec in DECODERS:
        try:
            msg = dec(data)
        except m.DecodeError:
            continue
        # Anything accepted must be a valid message that encodes again.
        assert isinstance(msg, m.Message)
        assert m.decode(msg.encode()) == msg


@FUZZ
@given(st.binary(max_size=512))
def test_random_bytes(data: bytes) -> None:
    check_all(data)


VALID = [msg.encode() for msg in SAMPLES.values()]


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    data = bytearray(draw(st.sampled_from(VALID)))
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(("flip", "delete", "insert", "truncate")))
        if not data:
            break
        i = draw(st.integers(0, len(data) - 1))
        if op == "flip":
            data[i] ^= draw(st.integers(1, 255))
        elif op == "delete":
            del data[i]
        elif op == "insert":
            data.insert(i, draw(st.integers(0, 255)))
        else:
            del data[i:]
    return bytes(data)


@FUZZ
@given(mutated())
def test_mutated_valid_messages(data: bytes) -> None:
    check_all(data)


scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=80)
)
json_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5)
    ),
    max_leaves=20,
)


@st.composite
def hostile_objects(draw: st.DrawFn) -> bytes:
    if draw(st.booleans()):
        # shaped like a real message, a few fields replaced by hostile values
        obj = dict(draw(st.sampled_from(list(SAMPLES.values()))).to_obj())
        for _ in range(draw(st.integers(1, 3))):
            key = draw(st.sampled_from(sorted(obj) + ["extra"]))
            if draw(st.integers(0, 5)) == 0:
                obj.pop(key, None)
            else:
                obj[key] = draw(json_values)
    else:
        obj = draw(st.dictionaries(st.text(max_size=8), json_values, max_size=8))
        obj.setdefault("v", draw(st.sampled_from([1, 1, 0, 2, "1", None])))
        obj.setdefault("kind", draw(st.sampled_from([c.KIND for c in m.MESSAGE_TYPES] + ["x"])))
    body = json.dumps(obj, separators=(",", ":")).encode()
    if len(body) < 3:
        body = b'{"v":1}'
    return m.seal(body)


@FUZZ
@given(hostile_objects())
def test_random_json_with_valid_crc(data: bytes) -> None:
    check_all(data)

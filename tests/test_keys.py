"""Key expressions: every key under formation/<run>/, ids validated, parse inverts the builders."""

from __future__ import annotations

import pytest
from formation.protocol import keys
from formation.protocol.keys import KeyExprError
from formation.protocol.messages import ProtocolError


def test_every_key_is_under_the_run() -> None:
    built = [
        keys.clock("r1"),
        keys.world_truth("r1"),
        keys.world_event("r1"),
        keys.output("r1", "f1"),
        keys.fault_event("r1"),
        keys.alive("r1", "agent", "f1"),
        keys.hello("r1", "f1"),
        keys.progress("r1"),
    ]
    assert len(set(built)) == len(built)
    assert all(k.startswith("formation/r1/") for k in built)
    assert keys.everything("r1") == "formation/r1/**"


@pytest.mark.parametrize(
    ("key", "expected"),
    [
        (keys.clock("run-7"), ("run-7", keys.CLOCK, None)),
        (keys.world_truth("run-7"), ("run-7", keys.WORLD_TRUTH, None)),
        (keys.world_event("run-7"), ("run-7", keys.WORLD_EVENT, None)),
        (keys.output("run-7", "f_2"), ("run-7", keys.OUTPUT, "f_2")),
        (keys.hello("run-7", "f_2"), ("run-7", keys.HELLO, "f_2")),
        (keys.progress("run-7"), ("run-7", keys.PROGRESS, None)),
        (keys.fault_event("run-7"), ("run-7", keys.FAULT_EVENT, None)),
        (keys.alive("run-7", "world", "w"), ("run-7", keys.ALIVE, "w")),
    ],
)
def test_parse_inverts_the_builders(key: str, expected: tuple) -> None:
    assert keys.parse(key) == expected


def test_parse_alive_gives_the_role() -> None:
    assert keys.parse_alive(keys.alive("r", "agent", "f3")) == ("r", "agent", "f3")
    with pytest.raises(KeyExprError):
        keys.parse_alive(keys.clock("r"))


@pytest.mark.parametrize(
    "bad", ["", "a/b", "a*", "**", "$x", "a b", "é", "x" * 65, "a?b", "a#b", 3, None]
)
def test_unsafe_ids_are_refused(bad: object) -> None:
    with pytest.raises(KeyExprError):
        keys.clock(bad)  # type: ignore[arg-type]
    with pytest.raises(KeyExprError):
        keys.output("r", bad)  # type: ignore[arg-type]
    with pytest.raises(KeyExprError):
        keys.alive("r", "agent", bad)  # type: ignore[arg-type]


def test_id_length_bounds() -> None:
    assert keys.output("r", "x" * 64).endswith("/" + "x" * 64 + "/out")


@pytest.mark.parametrize(
    "bad",
    [
        "formation",
        "formation/r1",
        "other/r1/clock",
        "formation/r1/clock/extra",
        "formation/r1/robot/f1",
        "formation/r1/robot/f1/unknown",
        "formation/r1/robot/f*/out",
        "formation/r1/robot/f1/cmd",
        "formation/r1/leader/state",
        "formation/r*/clock",
        "formation/r1/alive/agent",
        "formation/r1/**",
    ],
)
def test_unknown_keys_are_refused(bad: str) -> None:
    with pytest.raises(KeyExprError):
        keys.parse(bad)


def test_key_error_is_a_protocol_error_and_a_value_error() -> None:
    assert issubclass(KeyExprError, ProtocolError)
    assert issubclass(KeyExprError, ValueError)


def test_wildcards_match_the_concrete_keys() -> None:
    import zenoh

    pairs = [
        (keys.outputs_all("r"), keys.output("r", "f1")),
        (keys.alive_all("r"), keys.alive("r", "agent", "f1")),
        (keys.hello_all("r"), keys.hello("r", "f1")),
        (keys.everything("r"), keys.output("r", "f1")),
        (keys.everything("r"), keys.clock("r")),
    ]
    for pattern, key in pairs:
        assert zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))
    assert not zenoh.KeyExpr(keys.everything("r")).intersects(zenoh.KeyExpr(keys.clock("r2")))
    assert not zenoh.KeyExpr(keys.outputs_all("r")).intersects(zenoh.KeyExpr(keys.clock("r")))

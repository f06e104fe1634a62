"""The binary layout as docs/wire-format.md documents it, built by hand (issue 30 item 6).

tests/data/<kind>.bin are written by the codec itself (``--write-golden``), so they cannot show
that the codec follows its documentation. Here every kind's frame is built independently from
the documented layout, field by field with ``struct.pack`` and ``zlib.crc32``, from literal
values: ``"FM" | version u8 | kind code u8 | [mask u8] | scalars | variable parts | CRC-32
u32``, little-endian. The codec's ``encode`` must give these bytes, its ``decode`` the fields
back, and the golden files must hold them. The doc's table of each kind's fields is checked
against the declarations, so the table that these vectors follow is the code's.
"""

from __future__ import annotations

import math
import re
import struct
import zlib
from pathlib import Path

import pytest
from formation.protocol import messages as m

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "wire-format.md"
DATA = ROOT / "tests" / "data"


def frame(code: int, body: bytes) -> bytes:
    """Header (magic, version 3, kind code), the body, the CRC-32 of every byte before it."""
    head = b"FM" + struct.pack("<BB", 3, code)
    return head + body + struct.pack("<I", zlib.crc32(head + body))


def ident(s: str) -> bytes:  # u8 length + ASCII
    return struct.pack("<B", len(s)) + s.encode("ascii")


def text(s: str) -> bytes:  # u16 length + UTF-8
    b = s.encode("utf-8")
    return struct.pack("<H", len(b)) + b


def ids_block(ids: list[str]) -> bytes:  # u16 count, u16 length + the ids joined by ","
    block = ",".join(ids).encode("ascii")
    return struct.pack("<HH", len(ids), len(block)) + block


def rows(table: dict[str, tuple[float, ...]]) -> bytes:  # the ids, then one f64 row per robot
    return ids_block(list(table)) + b"".join(struct.pack(f"<{len(r)}d", *r) for r in table.values())


MODES = ["ALIGN", "OTR", "SDR", "STOP", "LEAD", "WAIT", "DESAI", "GRADIENT", "LAW"]
DEGRADED = ["ok", "stale", "slow", "stop"]
E_F_SOURCES = ["formation", "pair"]
GROUP_REASONS = ["free", "limits", "lagging", "error", "stale", "stopped"]

P1, P2 = (1.25, -2.5, 0.75, 0.5, -0.125), (-3.0, 4.0, -3.0, 0.0, 0.25)
PR1, PR2 = m.PoseRecord(*P1), m.PoseRecord(*P2)

# kind -> (the message, from literals; its frame, built from the same literals by the doc)
VECTORS: dict[str, tuple[m.Message, bytes]] = {
    "tick": (
        m.Tick(42, 4.2, {"leader": PR1, "f1": PR2}),
        frame(1, struct.pack("<qd", 42, 4.2) + rows({"leader": P1, "f1": P2})),
    ),
    "truth": (
        m.GroundTruth(42, 4.2, {"leader": PR2, "f1": PR1}),
        frame(2, struct.pack("<qd", 42, 4.2) + rows({"leader": P2, "f1": P1})),
    ),
    "cmd": (
        m.Command("f1", 42, 4.2, 0.734, -0.0312),
        frame(3, struct.pack("<qddd", 42, 4.2, 0.734, -0.0312) + ident("f1")),
    ),
    "peer": (
        m.PeerState("f2", 42, 4.2, 12.3456, -3.21, 1.234, 0.734, -0.0312),
        frame(4, struct.pack("<q6d", 42, 4.2, 12.3456, -3.21, 1.234, 0.734, -0.0312) + ident("f2")),
    ),
    "leader": (
        m.LeaderStateMsg("leader", 42, 4.2, 1.0, 2.0, 0.5, 0.8, 0.08, 0.1),
        frame(5, struct.pack("<q7d", 42, 4.2, 1.0, 2.0, 0.5, 0.8, 0.08, 0.1) + ident("leader")),
    ),
    "group": (
        m.GroupStateMsg("leader", 42, 4.2, 0.75, 0.54, 0.43, "lagging", 0.56, 2),
        frame(
            6,
            struct.pack("<B", 0b1)  # mask: e_F present
            + struct.pack("<qdddd", 42, 4.2, 0.75, 0.54, 0.43)
            + struct.pack("<B", GROUP_REASONS.index("lagging"))
            + struct.pack("<dq", 0.56, 2)
            + ident("leader"),
        ),
    ),
    "status": (
        m.AgentStatus(
            *("f1", 42, 4.2, "SDR", 1.01, 2.02, 0.01, 0.02, 0.0224, 0.1, "stale", 99, 3, 1, 2),
            True,
            e_F_source="formation",
            info={"gain": 0.5, "s_reached": 12.25},
        ),
        frame(
            7,
            struct.pack("<B", 0b111111)  # mask: d, l, e_d, e_l, e_F, leader_age all present
            + struct.pack("<qd", 42, 4.2)
            + struct.pack("<6d", 1.01, 2.02, 0.01, 0.02, 0.0224, 0.1)
            + struct.pack("<B", DEGRADED.index("stale"))
            + struct.pack("<4q", 99, 3, 1, 2)  # received, dropped, invalid, safety_acts
            + struct.pack("<B", 1)  # compensation
            + struct.pack("<2q", 0, 0)  # sent, rejected
            + struct.pack("<B", E_F_SOURCES.index("formation"))
            + ident("f1")
            + ident("SDR")  # mode: the law's word, an identifier
            + rows({"gain": (0.5,), "s_reached": (12.25,)}),  # info: a table of one column
        ),
    ),
    "status-none": (  # every optional absent: its mask bit 0, its f64 0.0; the choice 255
        m.AgentStatus("f3", 7, 0.7, "my-law", None, 2.5, None, None, None, 0.25, "ok", 1, 2, 3, 4),
        frame(
            7,
            struct.pack("<B", 0b100010)  # l (bit 1) and leader_age (bit 5)
            + struct.pack("<qd", 7, 0.7)
            + struct.pack("<6d", 0.0, 2.5, 0.0, 0.0, 0.0, 0.25)
            + struct.pack("<B", DEGRADED.index("ok"))
            + struct.pack("<4qB2q", 1, 2, 3, 4, 0, 0, 0)
            + struct.pack("<B", 255)
            + ident("f3")
            + ident("my-law")
            + ids_block([]),  # no info: count and length 0
        ),
    ),
    "spec": (
        m.FormationSpecMsg(0.0, "leader", {"f1": (1.0, 2.0), "f2": (-1.0, 2.0)}),
        frame(
            8,
            struct.pack("<d", 0.0) + ident("leader") + rows({"f1": (1.0, 2.0), "f2": (-1.0, 2.0)}),
        ),
    ),
    "fault": (
        m.FaultEvent(12.5, "drop", "leader", "f1", "leader #7 loss"),
        frame(
            9,
            struct.pack("<d", 12.5)
            + ident("drop")
            + ident("leader")
            + ident("f1")
            + text("leader #7 loss"),
        ),  # fmt: skip
    ),
    "fault-star": (
        m.FaultEvent(0.0, "kill", "*", "*", "caf\u00e9 \u2713"),
        frame(
            9,
            struct.pack("<d", 0.0)
            + ident("kill")
            + ident("*")
            + ident("*")
            + text("caf\u00e9 \u2713"),
        ),
    ),
    "event": (
        m.WorldEvent(12.5, "contact", "f1-f2 impulse 0.3"),
        frame(10, struct.pack("<d", 12.5) + ident("contact") + text("f1-f2 impulse 0.3")),
    ),
    "hello": (m.Hello("f1", True), frame(11, struct.pack("<B", 1) + ident("f1"))),
    "progress": (
        m.Progress(42.0, 0.0123, {"f1": "OTR", "f2": "SDR"}),
        frame(
            12,
            struct.pack("<Bdd", 0b1, 42.0, 0.0123)
            + ids_block(["f1", "f2"])
            + bytes([MODES.index("OTR"), MODES.index("SDR")]),
        ),
    ),
    "progress-none": (
        m.Progress(0.5, None, {}),
        frame(12, struct.pack("<Bdd", 0, 0.5, 0.0) + ids_block([])),
    ),
    "passage": (
        m.PassageMsg("leader", 42, 42.0, 3.5, 1.25, 2.25, 1.0),
        frame(13, struct.pack("<q5d", 42, 42.0, 3.5, 1.25, 2.25, 1.0) + ident("leader")),
    ),
}


def test_every_binary_kind_has_an_independent_vector() -> None:
    kinds = {name.split("-")[0] for name in VECTORS}
    assert kinds == {cls.KIND for cls in m.MESSAGE_TYPES if cls._BIN_CODE is not None}


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_encode_gives_the_documented_bytes_and_decode_the_fields(name: str) -> None:
    msg, want = VECTORS[name]
    assert msg.encode() == want
    got = m.decode(want)
    assert type(got) is type(msg)
    for f, _, _ in type(msg)._FIELDS:
        value, expected = getattr(got, f), getattr(msg, f)
        assert value == expected, f
        if isinstance(expected, float):
            assert math.copysign(1.0, value) == math.copysign(1.0, expected), f
    # and what the recorder logs for it is the JSON layout of the same fields
    assert m.json_form(want, got) == msg.encode_json()


@pytest.mark.parametrize("kind", sorted({n for n in VECTORS if "-" not in n}))
def test_the_golden_files_hold_the_documented_bytes(kind: str) -> None:
    assert (DATA / f"{kind}.bin").read_bytes() == VECTORS[kind][1]


def test_an_absent_optional_real_must_hold_zero() -> None:
    """The doc: an absent optional real holds 0.0 (not -0.0, not anything else)."""
    msg, good = VECTORS["status-none"]
    at = 4 + 1 + 8 + 8  # header, mask, k, t: then d (absent)
    for bits in (struct.pack("<d", -0.0), struct.pack("<d", 1.0), struct.pack("<d", math.nan)):
        body = bytearray(good[:-4])
        body[at : at + 8] = bits
        with pytest.raises(m.MalformedError, match="absent"):
            m.decode(bytes(body) + struct.pack("<I", zlib.crc32(body)))


# --------------------------------------------------------------------------- the doc's table

_DOC_TYPES = {  # the doc's names of the binary forms (protocol.fields.FieldType.form)
    "f64": "real",
    "i64": "int",
    "bool": "bool",
    "choice": "choice",
    "f64?": "opt_real",
    "choice?": "opt_choice",
    "id": "id",
    "link-end": "link_end",
    "text": "text",
    "poses": "table",
    "slots": "table",
    "modes": "modes",
    "numbers": "map",
}


def doc_layouts() -> dict[str, tuple[int, list[tuple[str, str]]]]:
    """kind -> (code, [(field, doc type), ...]) from the doc's table of the binary kinds."""
    out = {}
    for line in DOC.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and re.fullmatch(r"`\w+`", cells[0]) and cells[1].isdigit():
            out[cells[0].strip("`")] = (int(cells[1]), re.findall(r"`(\w+)` ([\w?-]+)", cells[2]))
    return out


def test_the_docs_table_is_every_kinds_declaration() -> None:
    layouts = doc_layouts()
    binary = {cls.KIND: cls for cls in m.MESSAGE_TYPES if cls._BIN_CODE is not None}
    assert set(layouts) == set(binary), "docs/wire-format.md: a kind is missing from the table"
    for kind, (code, fields) in layouts.items():
        cls = binary[kind]
        assert code == cls._BIN_CODE, kind
        declared = [(n, t.form) for n, _, t in cls._FIELDS]
        assert [(n, _DOC_TYPES[t]) for n, t in fields] == declared, kind

"""A run watched live: ``formation run --live`` against Foxglove's own protocol client.

The client is ``@foxglove/ws-protocol``'s FoxgloveClient (tests/js/live_client.js, installed
from npm by dev.py), the one Foxglove uses; what it receives is compared with the run's MCAP
read back by the standard ``mcap`` reader, so the live view and the log are checked against
each other and neither against the project's own reader.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from formation import live

pytestmark = pytest.mark.multiprocess

JS = Path(__file__).resolve().parent / "js"
NODE = shutil.which("node")
needs_node = pytest.mark.skipif(
    NODE is None or not (JS / "node_modules" / "@foxglove" / "ws-protocol").exists(),
    reason="Node.js and tests/js/node_modules (python3 dev.py test installs them) are needed",
)
CONTRACT = ("/world/poses", "/formation/spec", "/formation/error", "/scene", "/world/events")
ROBOTS = ("leader", "f1", "f2")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_run(out: Path, port: int, *extra: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", "formation.cli", "run", *extra, "--out", str(out), "--quiet"]
    argv += ["--live", f"127.0.0.1:{port}"]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_listening(port: int, run: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert run.poll() is None, run.communicate()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.02)
    raise AssertionError(f"nothing listened on {port} within {timeout} s")


def client(port: int, seconds: float, stall: bool = False) -> subprocess.Popen:
    argv = [NODE, str(JS / "live_client.js"), f"ws://127.0.0.1:{port}", str(seconds)]
    return subprocess.Popen(
        [*argv, *(["--stall"] if stall else [])], cwd=JS, stdout=subprocess.PIPE, text=True
    )


def report(c: subprocess.Popen, timeout: float = 120.0) -> dict:
    out, _ = c.communicate(timeout=timeout)
    return json.loads(out)


def mcap_channels(path: Path) -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, schema bytes), by the standard mcap reader."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {
        ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data)
        for ch in summary.channels.values()
    }


def mcap_messages(path: Path, topic: str) -> list[dict]:
    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@needs_node
def test_a_foxglove_client_sees_every_contract_channel_and_the_simulated_time(tmp_path):
    port = free_port()
    out = tmp_path / "run"
    run = start_run(out, port, "paper-triangle", "--duration", "60", "--realtime", "5")
    wait_listening(port, run)
    early = client(port, 60)
    # a second client connects mid-run, once a part of the run is in the log
    deadline = time.monotonic() + 60
    mcap = out / "run.mcap"
    while (not mcap.exists() or mcap.stat().st_size < 40_000) and time.monotonic() < deadline:
        assert run.poll() is None
        time.sleep(0.05)
    late = client(port, 60)
    a, b = report(early), report(late)
    stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 0, stderr
    assert f"live: open ws://127.0.0.1:{port}" in stderr

    assert "time" in a["serverInfo"]["capabilities"]
    logged = mcap_channels(mcap)
    wanted = [*CONTRACT, *(f"/agents/{r}/status" for r in ROBOTS)]
    for r in (a, b):
        assert set(wanted) <= set(r["channels"]), sorted(r["channels"])
        for topic, ch in r["channels"].items():  # the same channels and schemas as the log
            name, data = logged[topic]
            assert (ch["schemaName"], ch["encoding"], ch["schemaEncoding"]) == (
                name,
                "json",
                "jsonschema",
            )
            assert json.loads(ch["schema"]) == json.loads(data), topic
        for topic in wanted:
            assert r["counts"].get(topic, 0) > 0, (topic, r["counts"])

    poses = mcap_messages(mcap, "/world/poses")
    by_t = {p["t"]: p for p in poses}
    for r in (a, b):  # what the client got is what the log holds
        last = r["last"]["/world/poses"]
        assert by_t[last["t"]] == last
        times = r["times"]
        assert times == sorted(times) and len(times) >= 5
        assert times[-1] == round(poses[-1]["t"] * 1e9)  # the run's end, in simulated ns
    assert a["first"]["/world/poses"]["t"] < b["first"]["/world/poses"]["t"]  # b came later
    assert b["times"][0] > 0
    # the spec went out at t = 0, before b connected: it is latched for a late subscriber
    assert b["first"]["/formation/spec"] == mcap_messages(mcap, "/formation/spec")[-1]


@needs_node
def test_a_client_that_never_reads_cannot_stall_the_run(tmp_path):
    port = free_port()
    out = tmp_path / "run"
    # flat out, 9 robots, 601 ticks: ~20k messages, far more than the server queues for a client
    run = start_run(out, port, "wedge-9", "--duration", "600")
    wait_listening(port, run)
    stalled = client(port, 600, stall=True)  # subscribes to everything, then never reads
    try:
        _, stderr = run.communicate(timeout=240)
    finally:
        stalled.kill()
        stalled.communicate()
    assert run.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks_missing"] == 0 and summary["failure"] is None
    with open(out / "run.mcap", "rb") as f:
        meta = next(m for m in make_reader(f).iter_metadata() if m.name == "run").metadata
    ticks = round(float(meta["duration"]) / float(meta["control_period"])) + 1
    assert len(mcap_messages(out / "run.mcap", "/world/poses")) == ticks == 601


@needs_node
def test_the_logged_foxglove_schemas_are_foxgloves_own():
    """world/foxglove/schemas/ against @foxglove/schemas' JSON schemas (npm): the same
    structure; only the prose of descriptions may differ between versions."""
    script = (
        "const s = require('@foxglove/schemas/jsonschema');"
        "process.stdout.write(JSON.stringify({SceneUpdate: s.SceneUpdate, Log: s.Log}))"
    )
    theirs = json.loads(subprocess.check_output([NODE, "-e", script], cwd=JS, text=True))

    def shape(o):
        if isinstance(o, dict):
            return {k: shape(v) for k, v in o.items() if k not in ("description", "$comment")}
        if isinstance(o, list):
            return [shape(v) for v in o]
        return o

    shipped = Path(live.__file__).resolve().parents[1] / "world" / "foxglove" / "schemas"
    for name in ("SceneUpdate", "Log"):
        mine = json.loads((shipped / f"{name}.json").read_text())
        assert shape(mine) == shape(theirs[name]), name


@pytest.mark.parametrize(
    ("text", "want"),
    [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)), (":0", ("127.0.0.1", 0))],
)
def test_live_addresses(text, want):
    assert live.parse_address(text) == want


@pytest.mark.parametrize("text", ["abc", "host:1", "127.0.0.1:70000", "1.2.3.4:x"])
def test_a_bad_live_address_is_refused_in_one_line(text):
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", "--live", text, "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("formation run: error: --live:"), r.stderr


def test_the_sdks_notice_of_a_full_outbox_is_counted():
    """Whether a stalled client fills the SDK's queue depends on the kernel's socket buffers
    (seen in 3 of 4 stalled runs here); the counting of the SDK's notice is checked on its own,
    with the notice's text as the SDK logs it (foxglove.websocket.connected_client.send_lossy)."""
    import logging

    counter = live._DropCounter()
    sdk = logging.getLogger("foxglove.websocket.connected_client.send_lossy")
    sdk.addHandler(counter)
    level = sdk.level
    sdk.setLevel(logging.INFO)  # as the recorder logs
    try:
        sdk.info("outbox for client 127.0.0.1:50156 full")
        sdk.info("Registered client 127.0.0.1:50156")
        sdk.error("Dropping client 127.0.0.1:50828: handshake failed")  # not a message drop
    finally:
        sdk.removeHandler(counter)
        sdk.setLevel(level)
    assert counter.records == 1

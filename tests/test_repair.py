"""Truthful loss and the log on a bad disk (issue 17, item 5): ``formation repair`` on real cut
logs, read back by the standard ``mcap`` reader and by Foxglove's TypeScript ``@mcap/core``;
the review's loss line of a run whose recorder was SIGKILLed at t = 56 s of a 200 s run; a full
disk mid-run; a read-only ``--out``; the free-space check; the writer's syncs and write errors.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from formation.protocol.session import open_session
from formation.world.mcaplog import LogWriteError, LogWriter, read_log
from mcap.exceptions import McapError
from mcap.reader import make_reader

from formation import repair as repair_mod
from formation import review
from formation.run import LOG_BYTES_PER_ROBOT_TICK
from tests.test_multiprocess import _observer, _pid_of, _run_of, _wait_progress

CLI = [sys.executable, "-m", "formation.cli"]
JS = Path(__file__).resolve().parent / "js"
NODE = shutil.which("node")
KILL_AT = 56.0  # [s] simulated: the recorder is SIGKILLed once the run has reached this
DURATION = 200.0  # [s] simulated


def formation(*args: str, cwd: Path | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=120, cwd=cwd, **kw)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def mcap_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message through the standard reader's summary (make_reader: raises on a cut log)."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def foxglove_read(path: Path) -> dict:
    """@mcap/core's indexed reader (CRCs validated) on ``path`` (tests/js/read_mcap.mjs)."""
    if NODE is None or not (JS / "node_modules" / "@mcap" / "core").exists():
        pytest.fail("Node.js and tests/js/node_modules (python3 dev.py test installs them)")
    p = subprocess.run(
        [NODE, str(JS / "read_mcap.mjs"), str(path)],
        capture_output=True,
        text=True,
        cwd=JS,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


@pytest.fixture(scope="module")
def cut_run(tmp_path_factory) -> Path:
    """A real run of paper-triangle for 200 s whose recorder is SIGKILLed at t = 56 s: its
    folder (the launcher's exit code and stderr in ``launcher.json``)."""
    out = tmp_path_factory.mktemp("cut") / "run"
    launcher = subprocess.Popen(
        [*CLI, "run", "paper-triangle", "--duration", str(DURATION), "--realtime", "10"]
        + ["--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        bufsize=0,
    )
    try:
        settings, run = _run_of(launcher)
        # the launcher's own rights on the run's secured router: it hears the progress summary
        with open_session(settings, _observer(out, "launcher")) as session:
            _wait_progress(session, run, 1.0)
            recorder = _pid_of(launcher, " recorder ")
            seen = _wait_progress(session, run, KILL_AT)
        os.kill(recorder, signal.SIGKILL)
        stdout, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    info = {"rc": launcher.returncode, "stderr": stderr.decode(), "seen": seen}
    (out.parent / "launcher.json").write_text(json.dumps(info))
    return out


def launcher_of(run: Path) -> dict:
    return json.loads((run.parent / "launcher.json").read_text())


@pytest.mark.multiprocess
def test_a_sigkilled_recorder_fails_the_run_and_its_loss_is_measured(cut_run: Path) -> None:
    """Recorder SIGKILLed at t = 56 s of a 200 s run: exit 1, and the summary, the launcher's
    reason and the review say ~144 s of the run are missing, from the log's last tick and the
    world's last tick (its end line), not from bytes."""
    info = launcher_of(cut_run)
    assert info["rc"] == 1, info["stderr"][-2000:]
    assert "Traceback" not in info["stderr"]
    failed = [ln for ln in info["stderr"].splitlines() if "run failed" in ln]
    assert len(failed) == 1 and "the recorder died" in failed[0], failed
    log = read_log(str(cut_run / "run.mcap"))
    assert log.truncated and not log.data_complete
    poses = log.series("/world/poses")[0]
    t_log = poses[-1]
    # killed once the recorder said it reached 56 s (its progress comes every 2.5 s of this run)
    assert KILL_AT - 1.0 <= t_log <= info["seen"] + 3.0
    summary = json.loads((cut_run / "summary.json").read_text())
    world = summary["world_end"]["t"]
    assert world >= t_log  # the world ran on a little until the launcher stopped it
    assert summary["world_end_source"] == "the world's end line"
    assert summary["seconds_lost"] == pytest.approx(DURATION - t_log)
    assert summary["seconds_unlogged"] == pytest.approx(world - t_log)
    assert f"{DURATION - t_log:.1f} s of the 200 s run missing" in failed[0]

    p = formation("review", str(cut_run), "--no-figures", "--out", str(cut_run.parent / "rev"))
    assert p.returncode == 0, p.stderr
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith(str(cut_run / "run.mcap")))
    lost = float(re.search(r"([\d.]+) s of the 200 s run missing", line).group(1))
    assert lost == pytest.approx(DURATION - t_log, abs=0.05) and 140.0 < lost < 146.0
    assert f"world's last tick t={world:.1f} s (summary.json)" in line
    assert "log gaps" in p.stdout


@pytest.mark.multiprocess
def test_repair_makes_a_cut_run_readable_by_mcap_and_foxglove(cut_run: Path, tmp_path) -> None:
    """The cut log fails the standard reader; the repaired one has every message that survived,
    in both the standard reader and @mcap/core, and the input is untouched."""
    src = cut_run / "run.mcap"
    before = digest(src)
    with pytest.raises(McapError):  # RecordLengthLimitExceeded: what the issue saw
        mcap_messages(src)
    out = tmp_path / "whole.mcap"
    p = formation("repair", str(src), "-o", str(out), "--json")
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout)
    assert digest(src) == before

    cut = read_log(str(src))
    msgs = mcap_messages(out)
    from_cut = rep["cut_chunk"]["messages_read"] if rep["cut_chunk"] else 0
    assert len(msgs) == cut.messages_read + from_cut == rep["messages"]
    counts: dict[str, int] = {}
    for topic, _, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    if not from_cut:
        assert counts == {t: len(m) for t, m in cut.channels.items() if m}
    whole = read_log(str(out))
    assert not whole.truncated and whole.data_complete
    assert whole.schemas == cut.schemas
    assert {k: v for k, v in whole.metadata.items() if k != "repair"} == cut.metadata
    assert whole.metadata["repair"]["cut"] == "true"
    poses = cut.channels["/world/poses"]
    assert whole.channels["/world/poses"][: len(poses)] == poses

    js = foxglove_read(out)
    assert js["messages"] == len(msgs) and js["channels"] == counts
    assert js["metadata"] == ["run", "repair"]
    assert int(js["last"]) == max(t for _, t, _ in msgs)

    # the loss, against the launcher's world end and the planned duration
    t_log = cut.series("/world/poses")[0][-1]
    assert rep["world_end_source"] == "summary.json"
    assert rep["seconds_lost"] == pytest.approx(DURATION - t_log)
    assert rep["bytes_lost"] == cut.bytes_lost
    # reviewed away from its run's folder, the repaired log still says what the run lacks
    s = review.review([str(out)], str(tmp_path / "rev"), figures=False).summaries[0]
    assert s.seconds_lost == pytest.approx(DURATION - t_log)
    assert s.world_end == rep["world_end"] and s.world_end_source == "summary.json"


@pytest.mark.multiprocess
def test_the_log_size_estimate_holds_for_a_real_log(cut_run: Path) -> None:
    """LOG_BYTES_PER_ROBOT_TICK against the bytes per robot and tick of a real run's log."""
    log = read_log(str(cut_run / "run.mcap"))
    ticks = len(log.series("/world/poses")[0])
    measured = log.bytes_read / (3 * ticks)
    assert 0.6 * measured <= LOG_BYTES_PER_ROBOT_TICK <= 1.5 * measured, measured


def _synthetic(path: Path) -> list[tuple[str, int, bytes]]:
    with LogWriter(str(path), {"duration": "30", "scenario": "synthetic"}) as w:
        for k in range(3000):
            t = 0.01 * k
            robots = {"a": {"x": 0.1 * k, "y": 1.0, "yaw": 0.2, "v": 0.5, "omega": 0.0}}
            w.write("/world/poses", t, {"t": t, "robots": robots})
            if k % 50 == 0:
                w.log(t, "INFO", f"step {k}", "test")
        w._writer.add_attachment(5, 6, "notes.txt", "text/plain", b"a note")
    return mcap_messages(path)


def test_repair_keeps_every_whole_record_at_any_cut(tmp_path) -> None:
    """A real writer's log cut at many byte offsets: the repaired file holds exactly the
    messages a record-by-record read of the cut file finds, in order, as a prefix of the
    original's; schemas, channels, metadata kept; @mcap/core reads one of them."""
    src = tmp_path / "full.mcap"
    original = _synthetic(src)
    data = src.read_bytes()
    offsets = sorted({len(data) * i // 11 + 13 * i for i in range(1, 11)} | {len(data) - 1})
    salvaged = 0
    for i, off in enumerate(offsets):
        cut = tmp_path / f"cut{i}.mcap"
        cut.write_bytes(data[:off])
        out = tmp_path / f"out{i}.mcap"
        rep = repair_mod.repair(str(cut), str(out))
        got = mcap_messages(out)
        assert got == original[: len(got)], off
        # every whole record, and the messages of a cut chunk as far as its LZ4 data decodes
        from_cut = rep.cut_chunk["messages_read"] if rep.cut_chunk else 0
        assert len(got) == read_log(str(cut)).messages_read + from_cut == rep.messages, off
        salvaged += from_cut
        md = read_log(str(out)).metadata
        if rep.messages:
            assert md["run"]["scenario"] == "synthetic"
        assert rep.complete == (off >= len(data) - 1 and rep.messages == len(original))
    assert salvaged > 0  # some cuts fall inside a chunk: its first messages are kept
    # the whole file: the attachment is kept, nothing is lost
    rep = repair_mod.repair(str(src), str(tmp_path / "again.mcap"))
    assert rep.complete and rep.attachments == 1 and rep.messages == len(original)
    js = foxglove_read(tmp_path / "out5.mcap")
    assert js["messages"] == len(mcap_messages(tmp_path / "out5.mcap"))
    js = foxglove_read(tmp_path / "again.mcap")
    assert js["attachments"] == ["notes.txt"] and js["messages"] == len(original)


def test_repair_never_overwrites(tmp_path, capsys) -> None:
    """OUT taken: exit 2, one line naming -o, OUT untouched; OUT = the input: refused even with
    --force; the input is never written to (its digest)."""
    src = tmp_path / "run.mcap"
    _synthetic(src)
    src.write_bytes(src.read_bytes()[:20000])
    before = digest(src)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep me")

    def run(*args: str) -> tuple[int, str, str]:
        rc = repair_mod.main(list(args))
        out, err = capsys.readouterr()
        return rc, out, err

    rc, _, err = run(str(src), "-o", str(taken))
    assert rc == 2 and err.count("\n") == 1 and f"-o {taken}: exists" in err, err
    assert taken.read_bytes() == b"keep me"
    rc, _, err = run(str(src), "-o", str(src), "--force")
    assert rc == 2 and "is the input" in err and digest(src) == before
    rc, out, _ = run(str(src), "-o", str(taken), "--force")
    assert rc == 0 and "recovered:" in out and "lost:" in out and mcap_messages(taken)
    assert digest(src) == before
    rc, _, err = run(str(tmp_path / "nothing.mcap"))
    assert rc == 2 and err.count("\n") == 1
    (tmp_path / "text.mcap").write_text("not a log")
    rc, _, err = run(str(tmp_path / "text.mcap"))
    assert rc == 2 and "not an MCAP file" in err
    rc, _, _ = run(str(src))  # the default OUT, beside the input
    assert rc == 0 and (tmp_path / "run-repaired.mcap").exists() and digest(src) == before
    assert not list(tmp_path.glob(".*.part"))  # no temporary file left behind


# ---------------------------------------------------------------------------------------------
# The disk


def _mount_tmpfs(path: Path, options: str) -> bool:
    """Mount a tmpfs at ``path`` (needs root); whether it worked."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    p = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True
    )
    return p.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], capture_output=True)


@pytest.fixture
def small_disk(tmp_path):
    """A full-disk setting: a 300 KiB tmpfs where it can be mounted (root), else a 300 KiB
    RLIMIT_FSIZE on the run's processes (EFBIG instead of ENOSPC). (folder, kind, preexec)."""
    mnt = tmp_path / "disk"
    if _mount_tmpfs(mnt, "size=300k"):
        yield mnt, "tmpfs", None
        _umount(mnt)
    else:
        limit = 300 * 1024

        def preexec() -> None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        yield mnt, "rlimit", preexec


@pytest.mark.multiprocess
def test_a_full_disk_mid_run_stops_cleanly_with_the_loss_measured(small_disk) -> None:
    """ENOSPC (or EFBIG) mid-run: the recorder stops with one line, the launcher exits 1 with
    the reason and the measured loss, the summary on stderr when it cannot be written (no cut
    summary.json), no traceback."""
    disk, kind, preexec = small_disk
    out = disk / "run"
    p = subprocess.run(
        [*CLI, "run", "paper-triangle", "--duration", str(DURATION), "--out", str(out)]
        + ["--quiet", "--no-space-check"],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=preexec,
    )
    assert p.returncode == 1, p.stderr[-3000:]
    assert "Traceback" not in p.stderr
    failed = [ln for ln in p.stderr.splitlines() if "run failed" in ln]
    why = "no space left on the device" if kind == "tmpfs" else "the file size limit"
    assert len(failed) == 1 and f"could not write {out / 'run.mcap'}: {why}" in failed[0], failed
    log = read_log(str(out / "run.mcap"))
    t_log = log.series("/world/poses")[0][-1]
    assert t_log < DURATION - 50.0
    assert f"{DURATION - t_log:.1f} s of the 200 s run missing" in failed[0]
    if (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
    else:  # printed to stderr instead, whole
        text = p.stderr[p.stderr.index("{\n") : p.stderr.rindex("\n}") + 2]
        summary = json.loads(text)
        assert "the summary above is the run's" in p.stderr
    assert summary["seconds_lost"] == pytest.approx(DURATION - t_log)
    assert summary["world_end"]["t"] >= t_log
    # the cut log is repaired elsewhere
    rep = repair_mod.repair(str(out / "run.mcap"), str(disk.parent / "whole.mcap"))
    from_cut = rep.cut_chunk["messages_read"] if rep.cut_chunk else 0
    assert rep.messages == log.messages_read + from_cut
    assert rep.messages == len(mcap_messages(disk.parent / "whole.mcap"))


def test_the_free_space_check_refuses_a_small_disk(small_disk, tmp_path) -> None:
    disk, kind, _ = small_disk
    if kind != "tmpfs":
        pytest.skip("a small file system needs root (mount); RLIMIT_FSIZE leaves free space")
    p = formation("run", "paper-triangle", "--out", str(disk / "run"), "--quiet")
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert f"--out {disk / 'run'}:" in p.stderr and "MiB free" in p.stderr
    assert "3 robots x 201 ticks" in p.stderr and not (disk / "run").exists()


def test_a_read_only_out_is_refused_at_the_start(tmp_path) -> None:
    ro = tmp_path / "ro"
    if _mount_tmpfs(ro, "size=1m,ro"):
        try:
            p = formation("run", "paper-triangle", "--out", str(ro / "run"), "--quiet")
        finally:
            _umount(ro)
    else:  # not root: a folder without write permission
        ro.mkdir()
        ro.chmod(0o555)
        p = formation("run", "paper-triangle", "--out", str(ro / "run"), "--quiet")
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and f"--out {ro / 'run'}" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_the_writer_syncs_closed_chunks(tmp_path) -> None:
    with LogWriter(str(tmp_path / "a.mcap"), {}, sync_period=0.0) as w:
        for k in range(500):
            w.write("/x", 0.01 * k, {"t": 0.01 * k, "pad": "x" * 100})
        during = w.syncs
    assert during >= 5  # about one per 4 KiB chunk
    assert w.syncs == during + 1  # and at the close
    with LogWriter(str(tmp_path / "b.mcap"), {}, sync_period=3600.0) as w:
        for k in range(500):
            w.write("/x", 0.01 * k, {"t": 0.01 * k, "pad": "x" * 100})
        assert w.syncs == 0
    assert w.syncs == 1
    # the syncer thread: what was written is synced within its period, the writer not waiting
    with LogWriter(str(tmp_path / "c.mcap"), {}, sync_period=0.05) as w:
        for k in range(500):
            w.write("/x", 0.01 * k, {"t": 0.01 * k, "pad": "x" * 100})
        deadline = time.monotonic() + 10.0
        while w.syncs == 0 and time.monotonic() < deadline:
            threading.Event().wait(0.01)
        assert w.syncs >= 1 and w._file.synced > 0
    assert read_log(str(tmp_path / "c.mcap")).messages_read == 500


def test_a_failed_write_is_one_error_and_leaves_a_repairable_log(tmp_path) -> None:
    """EFBIG under RLIMIT_FSIZE, in a child process: LogWriteError, later writes fail at once,
    close() leaves the file as a killed writer would (no summary)."""
    code = f"""
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
from formation.world.mcaplog import LogWriter, LogWriteError
w = LogWriter({str(tmp_path / "c.mcap")!r}, {{"duration": "9"}})
n = 0
try:
    for k in range(100000):
        w.write("/x", 0.01 * k, {{"t": 0.01 * k, "pad": "y" * 100}})
        n += 1
except LogWriteError as e:
    first = e
try:
    w.write("/x", 1e3, {{"t": 1e3}})
except LogWriteError as e:
    assert e is first
w.close()
print(n, first.errno, str(first))
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    n, err, text = p.stdout.split(" ", 2)
    assert int(err) == 27 and "File too large" in text  # EFBIG
    log = read_log(str(tmp_path / "c.mcap"))
    assert log.truncated and 0 < log.messages_read <= int(n)
    with pytest.raises(LogWriteError):
        LogWriter("/dev/full", {})  # ENOSPC at the header: the file is closed, the error raised


def test_review_loss_line_without_a_world_end_uses_the_plan(tmp_path) -> None:
    """A cut log with no world's end anywhere: the loss is the planned duration minus the log's
    last tick, and the world's last tick is said to be unknown."""
    src = tmp_path / "run.mcap"
    _synthetic(src)
    src.write_bytes(src.read_bytes()[:30000])
    res = review.review([str(src)], str(tmp_path / "out"), figures=False)
    s = res.summaries[0]
    t_log = read_log(str(src)).series("/world/poses")[0][-1]
    assert s.seconds_lost == pytest.approx(30.0 - t_log) and s.world_end is None
    assert "world's last tick unknown" in res.format_table()

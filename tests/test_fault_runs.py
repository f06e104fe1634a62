"""Fault injection through the real system: world, recorder and robot processes over zenoh on
loopback, faults applied on the receiving side in simulated time, the MCAP log read back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from formation.world.mcaplog import read_log

from formation.metrics import summarize

pytestmark = pytest.mark.multiprocess

CLI = [sys.executable, "-m", "formation.cli"]
BAND = 0.5  # [m] paper-triangle's e_2


def run(out: Path, *flags: str, expect: int = 0):
    r = subprocess.run(
        [*CLI, "run", "paper-triangle", "--out", str(out), "--quiet", *flags],
        capture_output=True,
        text=True,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == expect, r.stdout + r.stderr
    log = read_log(str(out / "run.mcap"))
    assert not log.truncated
    return log, summarize(log, band=BAND)


def events(log) -> list[tuple]:
    return sorted(tuple(sorted(m.items())) for _, m in log.channels["/faults/events"])


def statuses(log, robot: str) -> list[tuple[float, dict]]:
    return log.channels.get(f"/agents/{robot}/status", [])


def test_same_seed_and_faults_twice_give_identical_world_poses(tmp_path: Path) -> None:
    flags = (
        "--seed",
        "5",
        "--duration",
        "60",
        "--latency",
        "0.3",
        "--jitter",
        "0.1",
        "--loss",
        "0.2",
    )
    a, sa = run(tmp_path / "a", *flags)
    b, sb = run(tmp_path / "b", *flags)
    assert a.channels["/world/poses"] == b.channels["/world/poses"]
    # each receiver's fates are deterministic; the recorder interleaves receivers by arrival
    assert events(a) == events(b)
    assert sa.faults > 0
    c, _ = run(tmp_path / "c", *flags[:1], "6", *flags[2:])  # another seed: other fates
    assert events(c) != events(a)


def test_latency_jitter_and_loss_on_every_link_converges(tmp_path: Path) -> None:
    log, s = run(tmp_path, "--latency", "0.3", "--jitter", "0.1", "--loss", "0.2")
    assert s.time_to_converge is not None, s.format_table()
    assert s.collisions == 0
    drops = s.faults_by_kind.get("drop", 0)
    offered = s.messages["received"]
    assert 0.12 < drops / offered < 0.28  # Bernoulli 20 % within a generous binomial band


def test_burst_loss_converges(tmp_path: Path) -> None:
    # Gilbert-Elliott: mean burst 1/p_bg = 2 messages = 2 s at T = 1 s; loss p_gb/(p_gb+p_bg) = 15 %
    log, s = run(tmp_path, "--burst", "0.0882,0.5")
    assert s.time_to_converge is not None, s.format_table()
    assert s.collisions == 0
    assert s.faults > 0


def test_leader_cut_off_followers_degrade_then_reconverge(tmp_path: Path) -> None:
    log, s = run(tmp_path, "--partition", "leader@60-70")
    assert s.collisions == 0
    for f in ("f1", "f2"):
        levels = {m["degraded"] for t, m in statuses(log, f) if 60 < t <= 71}
        assert {"stale", "slow", "stop"} <= levels, levels
        assert all(m["degraded"] == "ok" for t, m in statuses(log, f) if t >= 72)
    # back in the band within 30 s of the partition's end, and there from then on but for the
    # frame's one-tick jumps at the leader's curvature switches (formation.metrics' grace)
    assert s.time_to_converge is not None and s.time_to_converge <= 100.0, s.time_to_converge
    assert all(w.recovery is not None and w.recovery <= 2.0 for w in s.switches if w.t >= 100)


def test_follower_killed_and_restarted_rejoins(tmp_path: Path) -> None:
    log, s = run(tmp_path, "--kill", "f1@60-70")
    kinds = [m["kind"] for _, m in log.channels["/faults/events"] if m["dst"] == "world"]
    assert kinds == ["kill", "restart"]
    times = [t for t, _ in statuses(log, "f1")]
    assert not [t for t in times if 60 < t < 70]  # it was down
    assert times[-1] >= 199.0  # and back until the end
    assert s.collisions == 0
    assert s.final_e_F < BAND


def test_frozen_follower_is_stopped_by_the_watchdog_and_resumes(tmp_path: Path) -> None:
    log, s = run(tmp_path, "--freeze", "f2@50-60")
    assert s.collisions == 0
    poses = {round(t): m["robots"]["f2"] for t, m in log.channels["/world/poses"]}
    # the world's command watchdog stops a robot whose command is older than 1 s
    assert abs(poses[58]["v"]) < 1e-3 and abs(poses[59]["v"]) < 1e-3
    assert max(t for t, _ in statuses(log, "f2")) >= 199.0


def test_corrupted_bytes_are_counted_as_invalid_and_nothing_crashes(tmp_path: Path) -> None:
    log, s = run(tmp_path, "--corrupt", "0.05")
    assert s.messages["invalid"] > 0
    assert s.faults_by_kind.get("corrupt", 0) >= s.messages["invalid"]
    assert s.time_to_converge is not None


def test_delay_compensation_lowers_the_steady_error_at_half_a_second_of_latency(
    tmp_path: Path,
) -> None:
    _, on = run(tmp_path / "on", "--latency", "0.5")
    _, off = run(tmp_path / "off", "--latency", "0.5", "--no-compensation")
    # the leader state is at least one period (1 s) old: predicted along its arc it is exact
    assert on.time_to_converge is not None
    assert on.final_e_F < off.final_e_F
    assert off.time_to_converge is None or on.time_to_converge < off.time_to_converge


@pytest.mark.slow
def test_after_a_15_s_cut_of_the_leaders_links_the_formation_is_back_within_30_s(
    tmp_path: Path,
) -> None:
    """The leader, hearing no follower, stops with them; once the links are back the formation
    is in its band within 30 s (measured: max e(F) 0.53 m during the cut, in the band for good
    from 79 s, 4 s after the cut; before the leader heard its followers: 8.2 m and 114 s)."""
    log, s = run(tmp_path / "cut", "--partition", "leader@60-75", "--duration", "120")
    e_F = [(t, m["e_F"]) for t, m in log.channels["/formation/error"]]
    # in the band within 30 s of the cut's end (the frame's one-tick jumps at the leader's
    # curvature switches excused, formation.metrics' grace)
    assert s.time_to_converge is not None and s.time_to_converge <= 75.0 + 30.0
    assert max(e for t, e in e_F if 60.0 <= t < 75.0) < 2 * BAND
    groups = [m for _, m in log.channels["/wire/leader/group"]]
    reasons = {g["reason"] for g in groups if 64 <= g["t"] < 75}
    assert reasons == {"stopped"}

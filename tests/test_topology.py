"""``formation run --topology``: the world's process as the run's router, or every process a
peer linked to each directly (protocol.session.TOPOLOGIES). Lockstep makes the run the same
either way: the ground truth of both runs is equal, and each log is complete."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from formation.protocol.session import TOPOLOGIES, run_modes
from formation.world.mcaplog import read_log

from tests.test_run_end import fast_scenario

CLI = [sys.executable, "-m", "formation.cli"]


def test_run_modes_name_each_topology_and_refuse_others() -> None:
    assert run_modes() == run_modes("router") == ("router", "client")
    assert run_modes("peer") == ("peer", "peer")
    with pytest.raises(ValueError, match="mesh"):
        run_modes("mesh")
    assert set(TOPOLOGIES) == {"router", "peer"}


@pytest.mark.multiprocess
def test_a_peer_run_is_the_router_runs_twin(tmp_path: Path) -> None:
    sc = fast_scenario(tmp_path)
    poses = {}
    for topology in ("router", "peer"):
        out = tmp_path / topology
        p = subprocess.run(
            [*CLI, "run", str(sc), "--duration", "5", "--quiet", "--out", str(out)]
            + ["--topology", topology],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stderr
        world, others = run_modes(topology)
        assert f"zenoh {world} session" in (out / "logs" / "world.log").read_text()
        for name in ("recorder", "leader", "f1", "f2"):
            assert f"zenoh {others} session" in (out / "logs" / f"{name}.log").read_text()
        # the recorder says when it has written the world's last tick (the bench's lag)
        assert (
            "the last tick k=50 (t=5.00 s) is written"
            in (out / "logs" / "recorder.log").read_text()
        )
        poses[topology] = read_log(str(out / "run.mcap"), exclude=("/wire/",)).channels[
            "/world/poses"
        ]
    assert len(poses["router"]) == 51
    assert poses["peer"] == poses["router"]

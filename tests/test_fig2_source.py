"""Which e(F) Fig. 2 switched on, in the follower's status (``AgentStatus.e_F_source``): the
formation's, aggregated and published by the leader (GroupStateMsg), or its own pair's share
(the fallback). A real run (world, recorder and robot processes over zenoh, the pymunk world)
with the leader's group state to f1 cut by a fault; the MCAP log read back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from formation.world.mcaplog import read_log
from formation.world.scenario import load_scenario

from formation.metrics import format_tables, summarize

CLI = [sys.executable, "-m", "formation.cli"]
DURATION = 30.0  # [s] simulated


def _scenario(tmp_path: Path) -> Path:
    from formation.paper.plan import builtin_text, set_table

    text = set_table(builtin_text("paper-triangle"), None, {"duration": DURATION}, "short")
    # every group state of the leader to f1 is lost; its leader state and peers' still arrive
    text += '\n[[faults.links]]\nlinks = ["leader->f1"]\nkinds = ["group"]\nloss = 1.0\n'
    path = tmp_path / "cut-group.toml"
    path.write_text(text, encoding="utf-8")
    sc = load_scenario(str(path))
    assert sc.faults.links[0].kinds == ("group",) and sc.duration == DURATION
    return path


@pytest.mark.multiprocess
def test_a_follower_without_the_leaders_group_state_reports_the_pair_fallback(tmp_path: Path):
    scenario = _scenario(tmp_path)
    out = tmp_path / "run"
    r = subprocess.run(
        [*CLI, "run", str(scenario), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_log(str(out / "run.mcap"))
    st = {f: [m for _, m in log.channels[f"/agents/{f}/status"]] for f in ("f1", "f2")}
    running = {f: [m for m in ms if m["mode"] not in ("WAIT",)] for f, ms in st.items()}
    assert len(running["f1"]) >= DURATION - 2 and len(running["f2"]) >= DURATION - 2
    # f1 never holds the formation's e(F): every status of its law says "pair"
    assert {m["e_F_source"] for m in running["f1"]} == {"pair"}
    # ... while it still hears the leader's state (only the group kind was cut)
    assert all(m["leader_age"] is not None and m["leader_age"] <= 1.5 for m in running["f1"][2:])
    assert all(m["degraded"] == "ok" for m in running["f1"])
    # f2 switches on the formation's e(F) once the leader holds every follower's state
    src2 = [m["e_F_source"] for m in running["f2"]]
    first = src2.index("formation")
    assert first <= 4 and set(src2[first:]) == {"formation"}, src2
    # the cut is in the log as injected faults on the group kind of leader -> f1
    drops = [m for _, m in log.channels["/faults/events"] if m["dst"] == "f1"]
    assert drops and all(m["src"] == "leader" and "group" in m["detail"] for m in drops)
    # review's summary: the share of ticks on the fallback per follower
    s = summarize(log)
    assert s.fig2_fallback["f1"] == 1.0
    assert s.fig2_fallback["f2"] == pytest.approx(first / len(src2))
    assert s.fig2_fallback["f2"] < 0.2
    table = format_tables([s])
    assert "Fig. 2 on pair e(F) f1" in table and "100.0 % of ticks" in table

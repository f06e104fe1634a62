"""examples/: the API tour runs as a user would run it, and prints the run's own figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.multiprocess
@pytest.mark.slow
def test_the_api_tour_runs_and_prints_the_runs_figures(tmp_path):
    out = tmp_path / "tour"
    argv = [sys.executable, str(ROOT / "examples" / "api_tour.py"), "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure"] is None and summary["t_end"] == 40.0
    assert f"final e(F) [m]: {summary['final_e_F']:.3f}" in done.stdout
    dropped, sent = summary["messages"]["dropped"], summary["messages"]["sent"]
    assert dropped > 0  # its 10 % loss happened
    assert f"messages dropped: {dropped} of {sent} sent" in done.stdout
    assert "ticks per mode:" in done.stdout


def test_the_example_scenario_names_the_example_law(monkeypatch):
    from formation.agents import registry
    from formation.world.scenario import ScenarioError, load_scenario

    path = ROOT / "examples" / "my_law" / "scenario.toml"
    monkeypatch.delitem(sys.modules, "law", raising=False)
    with pytest.raises(ScenarioError, match="law"):  # its folder not on the path: refused
        load_scenario(str(path))
    monkeypatch.syspath_prepend(str(path.parent))
    sc = load_scenario(str(path))
    laws = {r.id: registry.law_name(sc, r.id) for r in sc.robots}
    assert laws == {"leader": "paper", "f1": "law:SlotTracking", "f2": "law:SlotTracking"}

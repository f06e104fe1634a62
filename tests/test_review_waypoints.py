"""Review draws a waypoint path's waypoints beside the arcs the leader fitted to them (eqs 6-8):
a real run of the ``waypoints`` built-in (processes over zenoh, the pymunk world), its MCAP read
back, the scenario taken from the log's metadata."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib
import pytest

matplotlib.use("Agg")

from formation.world.scenario import load_scenario  # noqa: E402

from formation import review  # noqa: E402


@pytest.mark.multiprocess
def test_review_draws_the_waypoints_beside_the_fitted_arcs(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = subprocess.run(
        [*(sys.executable, "-m", "formation.cli"), "run", "waypoints", "--out", str(out)]
        + ["--quiet", "--duration", "30"],
        capture_output=True,
        text=True,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    run = review.load_run(str(out / "run.mcap"))
    wp = review.waypoint_path(run)
    assert wp is not None
    pts, fitted = wp
    sc = load_scenario("waypoints")
    assert pts == [tuple(p) for p in sc.path.waypoints]  # from the log's recorded scenario
    start = sc.robot("leader").start
    assert math.dist(fitted[0], (start.x, start.y)) < 1e-9  # the fit starts at the leader
    assert math.dist(fitted[-1], pts[-1]) < 0.5  # ... and ends on the last waypoint
    # every waypoint within 2 m of the fitted arcs (docs/control-extensions.md: 1.97 m)
    assert max(min(math.dist(p, q) for q in fitted) for p in pts) < 2.0
    # the leader drove the fitted arcs: its logged positions lie on them
    _, msgs = run.log.series("/world/poses")
    lead = [(m["robots"]["leader"]["x"], m["robots"]["leader"]["y"]) for m in msgs]
    assert max(min(math.dist(p, q) for q in fitted) for p in lead[::5]) < 0.3
    fig = review.plot_paths([run])
    lines = {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines()}
    drawn = lines["waypoints (scenario)"]
    assert list(zip(drawn.get_xdata(), drawn.get_ydata(), strict=True)) == pts
    assert len(lines["fitted arcs (eqs 6-8)"].get_xdata()) == len(fitted)
    fig.clear()


def test_a_curvature_schedule_or_no_recorded_scenario_draws_no_waypoints() -> None:
    from formation.paper.plan import builtin_text

    text = builtin_text("paper-triangle")
    for md in ({"run": {"scenario_toml": text}}, {}, {"run": {"scenario_toml": "x = ["}}):
        run = SimpleNamespace(log=SimpleNamespace(metadata=md, path="p.mcap"))
        assert review.waypoint_path(run) is None

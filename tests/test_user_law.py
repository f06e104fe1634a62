"""A user's law from a file outside the package, in real ``formation run``s: its commands and
``info`` in the log (read back with the standard ``mcap`` reader); a law that raises or returns
NaN ends the run with exit 1 and one line naming the robot, the law and the tick, never a hang,
its traceback in the robot's log only (agents.guard, formation.run)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from formation.world.scenario import load_scenario
from mcap.reader import make_reader

from formation.paper.plan import set_array_key

pytestmark = pytest.mark.multiprocess

LAWS = textwrap.dedent(
    """
    import math

    from formation.laws import Command


    class Chase:
        '''Drive at the slot's point behind the leader: v by the distance, omega by the bearing.'''

        def __init__(self, setup):
            self.T, self.v_max = setup.T, setup.limits.v_max

        def step(self, obs):
            lead, slot, me = obs.leader.pose, obs.slot, obs.pose
            gx = lead.x - slot.l_q * math.cos(lead.yaw)
            gy = lead.y - slot.l_q * math.sin(lead.yaw)
            dist = math.hypot(gx - me.x, gy - me.y)
            bearing = math.atan2(gy - me.y, gx - me.x) - me.yaw
            bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
            v = min(self.v_max, 0.5 * dist) * max(0.0, math.cos(bearing))
            return Command(v, 0.8 * bearing, info={"k": float(obs.k), "dist": dist}, mode="CHASE")


    class RaiseAt5(Chase):
        def step(self, obs):
            if obs.k == 5:
                raise RuntimeError("the law gave up")
            return super().step(obs)


    class NanAt3(Chase):
        def step(self, obs):
            return Command(math.nan, 0.0) if obs.k == 3 else super().step(obs)
    """
)


def run_with(tmp_path: Path, laws: dict[int, str], duration: float = 12.0):
    """``formation run`` of paper-triangle with robot i's law = laws[i] (a module in tmp_path,
    on PYTHONPATH only), its stdout, stderr and the run folder."""
    (tmp_path / "userlaws.py").write_text(LAWS)
    text = load_scenario("paper-triangle").text
    for i, law in laws.items():
        text = set_array_key(text, "robots", i, "law", f"userlaws:{law}", "test")
    path = tmp_path / "user.toml"
    path.write_text(text)
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", str(path), "--out", str(out), "--quiet",
         "--seed", "3", "--duration", str(duration)],
        capture_output=True, text=True, timeout=180, stdin=subprocess.DEVNULL, env=env,
    )  # fmt: skip
    return r, out


def statuses(mcap: Path, robot: str) -> list[dict]:
    with mcap.open("rb") as f:
        return [
            json.loads(msg.data)
            for _, ch, msg in make_reader(f).iter_messages(topics=[f"/agents/{robot}/status"])
        ]


def test_a_user_law_runs_and_its_info_and_mode_are_in_the_log(tmp_path: Path) -> None:
    r, out = run_with(tmp_path, {1: "Chase", 2: "Chase"})
    assert r.returncode == 0, r.stderr
    for robot in ("f1", "f2"):
        got = statuses(out / "run.mcap", robot)
        assert len(got) == 13  # ticks 0..12
        moving = [s for s in got if s["mode"] != "WAIT"]
        assert len(moving) >= 10 and {s["mode"] for s in moving} == {"CHASE"}
        for s in moving:  # the law's numbers, as its step had them at that tick
            assert s["info"]["k"] == s["k"] and math.isfinite(s["info"]["dist"])
        assert moving[-1]["info"]["dist"] < moving[0]["info"]["dist"]  # it closed in
    assert all(s["info"] == {"s": s["info"]["s"]} for s in statuses(out / "run.mcap", "leader"))
    # review draws them: the figure "info", from the same numbers
    from formation import lawinfo
    from formation.review import review

    result = review([str(out)], str(tmp_path / "figs"))
    assert Path(result.figures["info"]).stat().st_size > 0
    series = lawinfo.info_series(result.runs[0].log)
    ts, ks = series["f1"]["k"]
    assert ks == ts and len(ts) == len([s for s in statuses(out / "run.mcap", "f1") if s["info"]])


@pytest.mark.parametrize(
    ("robot", "law", "tick", "error"),
    [
        (1, "RaiseAt5", 5, "RuntimeError: the law gave up"),
        (2, "NanAt3", 3, "ValueError: command v=nan is not a finite number"),
    ],
)
def test_a_law_that_fails_ends_the_run_on_one_line(
    tmp_path: Path, robot: int, law: str, tick: int, error: str
) -> None:
    r, out = run_with(tmp_path, {robot: law}, duration=60.0)
    rid = f"f{robot}"
    line = f"law failed: robot {rid}, law userlaws:{law}, tick {tick} (t={tick} s): {error}"
    assert r.returncode == 1, r.stderr
    assert f"formation: run failed: {line}" in r.stderr
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    log = (out / "logs" / f"{rid}.log").read_text().splitlines()
    assert log[-1] == line  # the reason is the robot log's last line; its traceback before it
    assert any(x.startswith("Traceback") for x in log)
    summary = json.loads((out / "summary.json").read_text())
    # ended before the run's 60 s, no hang: how many ticks the world ran on before the launcher
    # stopped it depends on the machine's load (38 s measured under CI's load, < 30 s quiet)
    assert summary["failure"].startswith(line) and summary["t_end"] < 60.0

"""Sensed passages in closed loop (issue 23): real `formation run`s (world, recorder and one
process per robot over zenoh, pymunk, the scanner), read back from their MCAP logs.

No shape change is written in these scenarios: the leader senses the passage with its scanner
and changes the shape itself (agents.passage), announcing it on /formation/spec."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from itertools import pairwise
from pathlib import Path

import pytest
from formation.world.mcaplog import read_log
from formation.world.scenario import load_scenario

pytestmark = pytest.mark.multiprocess

CLI = [sys.executable, "-m", "formation.cli"]


def run(scenario: str, out: Path, *args: str):
    r = subprocess.run(
        [*CLI, "run", scenario, "--out", str(out), "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=180,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_log(str(out / "run.mcap"))
    assert not log.truncated
    return log, json.loads((out / "summary.json").read_text())


def specs(log) -> list[tuple[float, float]]:
    """(t, d_q of f1) of every /formation/spec."""
    return [(t, m["followers"]["f1"]["d_q"]) for t, m in log.channels["/formation/spec"]]


def pose_at(log, t: float, rid: str) -> dict:
    return next(m["robots"][rid] for tt, m in log.channels["/world/poses"] if tt >= t - 1e-9)


def passage_of(sc) -> tuple[float, float, float, float]:
    """(x0, x1, y_lo, y_hi): the x-span of the two blocks and the gap between them."""
    blocks = [ob for ob in sc.obstacles if ob.kind == "polygon"]
    xs = [p[0] for p in blocks[0].points]
    tops = sorted((max(p[1] for p in b.points), min(p[1] for p in b.points)) for b in blocks)
    return min(xs), max(xs), tops[0][0], tops[1][1]


def widths_while(log, x0: float, x1: float) -> list[float]:
    """The sensed widths of the ticks at which the leader is between x0 and x1."""
    xs = {round(t, 6): m["robots"]["leader"]["x"] for t, m in log.channels["/world/poses"]}
    return [
        m["width"]
        for t, m in log.channels["/wire/leader/passage"]
        if x0 <= xs.get(round(t, 6), -math.inf) <= x1
    ]


def test_narrow_passage_sensed_shrinks_to_what_fits_and_recovers(tmp_path: Path) -> None:
    sc = load_scenario("narrow-passage")
    x0, x1, y_lo, y_hi = passage_of(sc)
    log, summary = run("narrow-passage", tmp_path, "--duration", "185")
    got = specs(log)
    assert got[0] == (0.0, 5.0)
    # the offset drops to what fits: 2.25 m on the right - radius 0.25 - margin 1 = 1 m ...
    t_in, d_in = got[1]
    assert d_in == pytest.approx(1.0)
    follower = pose_at(log, t_in, "f1")
    assert follower["x"] < x0 - 10.0  # ... announced well before the follower reaches it
    # ... and back to the rigid shape once the formation is through, in one step each way
    t_out, d_out = got[2]
    assert d_out == pytest.approx(5.0) and len(got) == 3
    assert pose_at(log, t_out, "f1")["x"] > x1
    # in the passage: the follower held between the blocks, the width measured as built
    for t, m in log.channels["/world/poses"]:
        f = m["robots"]["f1"]
        if x0 - 0.25 <= f["x"] <= x1 + 0.25:
            assert y_lo + 0.25 < f["y"] < y_hi - 0.25, (t, f)
    inside = widths_while(log, x0, x1)
    assert inside and all(w == pytest.approx(y_hi - y_lo, abs=0.15) for w in inside)
    assert summary["collisions"] == 0
    # after the passage the follower regulates its 5 m offset again
    assert pose_at(log, 184.0, "f1")["y"] == pytest.approx(-5.0, abs=0.5)
    # review's offsets figure draws the sensed width beside d_q (a right-hand axis)
    import matplotlib

    matplotlib.use("Agg")
    from formation.review import load_run, plot_offsets

    fig = plot_offsets([load_run(str(tmp_path / "run.mcap"))])
    [ax, twin] = fig.axes[:2]
    assert twin.get_ylabel() == "sensed width [m]"
    [line] = twin.get_lines()
    assert min(line.get_ydata()) == pytest.approx(y_hi - y_lo, abs=0.15)
    # every message on a channel declared JSON is JSON (the wire's binary frames are transcoded),
    # read with the standard mcap reader
    from mcap.reader import make_reader

    with open(tmp_path / "run.mcap", "rb") as f:
        kinds = set()
        for _, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data)
                kinds.add(channel.topic.rsplit("/", 1)[-1])
    assert {"passage", "scan", "state", "cmd", "status"} <= kinds


def test_wide_passage_sensed_keeps_the_rigid_shape(tmp_path: Path) -> None:
    sc = load_scenario("wide-passage")
    x0, x1, y_lo, y_hi = passage_of(sc)
    log, summary = run("wide-passage", tmp_path, "--duration", "160")
    assert specs(log) == [(0.0, 5.0)]  # never changed
    inside = widths_while(log, x0, x1)
    assert inside and all(w == pytest.approx(y_hi - y_lo, abs=0.15) for w in inside)
    assert summary["collisions"] == 0


UNFORESEEN = """
name = "unforeseen"
duration = 75.0
control_period = 1.0
physics_rate = 50.0

[[robots]]
id = "leader"
role = "leader"
start = {{ x = 0.0, y = 0.0, yaw = 0.0 }}

[robots.scanner]
beams = 180
range_max = 15.0

[[robots]]
id = "f1"
role = "follower"
start = {{ x = 0.0, y = -4.0, yaw = 0.0 }}

[[path.schedule]]
length = 70.0
k = 0.0

[formation.followers]
f1 = {{ d_q = 4.0, l_q = 4.0 }}

[formation.sensed]
d_min = 1.0
margin = 0.5
look_ahead = 12.0

{obstacles}
"""


def test_a_passage_the_scenario_does_not_mention_is_handled(tmp_path: Path) -> None:
    """Two blocks placed here, a 4 m gap (y from -2.5 to 1.5) at x 30-36: the 4 m line does
    not fit, the shape does at D = 2.5 - 0.25 - 0.5 = 1.75 -> 1.5 m (steps of 0.5 m)."""
    blocks = "\n".join(
        f"[[obstacles]]\nkind = 'polygon'\npoints = {pts}\n"
        for pts in (
            [[30.0, 1.5], [36.0, 1.5], [36.0, 6.0], [30.0, 6.0]],
            [[30.0, -9.0], [36.0, -9.0], [36.0, -2.5], [30.0, -2.5]],
        )
    )
    path = tmp_path / "unforeseen.toml"
    path.write_text(UNFORESEEN.format(obstacles=blocks))
    log, summary = run(str(path), tmp_path / "run")
    got = specs(log)
    assert got[0] == (0.0, 4.0)
    narrowest = min(d for _, d in got)
    assert narrowest == pytest.approx(1.5)
    t_narrow = next(t for t, d in got if d == narrowest)
    assert pose_at(log, t_narrow, "f1")["x"] < 30.0 - 5.0
    assert got[-1][1] == pytest.approx(4.0) and pose_at(log, got[-1][0], "f1")["x"] > 36.0
    assert summary["collisions"] == 0
    for _, m in log.channels["/world/poses"]:
        f = m["robots"]["f1"]
        if 29.75 <= f["x"] <= 36.25:
            assert -2.25 < f["y"] < 1.25


TRIANGLE = """
name = "triangle-gap"
duration = {duration}
control_period = 1.0
physics_rate = 50.0

[[robots]]
id = "leader"
role = "leader"
start = {{ x = 0.0, y = 0.0, yaw = 0.0 }}

[robots.scanner]
beams = 180
range_max = 15.0
{robots}
[[path.schedule]]
length = {length}
k = 0.0

[formation.followers]
{slots}

[formation.sensed]
d_min = 0.5
look_ahead = 12.0

[[obstacles]]
kind = 'polygon'
points = [[30.0, {hi}], [36.0, {hi}], [36.0, 6.0], [30.0, 6.0]]

[[obstacles]]
kind = 'polygon'
points = [[30.0, -6.0], [36.0, -6.0], [36.0, {lo}], [30.0, {lo}]]
"""


SLOTS = {"f1": (2.0, 4.0), "f2": (-2.0, 4.0), "f3": (4.0, 8.0), "f4": (-4.0, 8.0)}


def gap_scenario(n: int, lo: float, hi: float) -> str:
    """The triangle (n = 2) or the wedge of 4 on a straight, at their slots, a gap at x 30-36
    spanning y in [lo, hi]."""
    fs = list(SLOTS)[:n]
    robots = "".join(
        f'\n[[robots]]\nid = "{f}"\nrole = "follower"\n'
        f"start = {{ x = {-math.sqrt(SLOTS[f][1] ** 2 - SLOTS[f][0] ** 2):.3f}, "
        f"y = {-SLOTS[f][0]}, yaw = 0.0 }}\n"
        for f in fs
    )
    slots = "\n".join(f"{f} = {{ d_q = {SLOTS[f][0]}, l_q = {SLOTS[f][1]} }}" for f in fs)
    duration = 90.0 if n == 2 else 140.0
    return TRIANGLE.format(
        lo=lo, hi=hi, robots=robots, slots=slots, duration=duration, length=duration - 5.0
    )


@pytest.mark.parametrize(
    ("n", "lo", "hi"),
    [(2, -1.5, 1.5), (2, -1.0, 1.0), (2, -2.5, 0.5), (4, -1.5, 1.5)],
    ids=["3m-centred", "2m-centred", "3m-off-centre", "4-followers-3m"],
)
def test_a_triangle_meeting_a_gap_too_narrow_for_it_abreast_passes_in_a_column(
    tmp_path: Path, n: int, lo: float, hi: float
) -> None:
    """Issue 28 item 3: the triangle (d_q = +-2 m, l_q = 4 m; or a wedge of 4) meets a gap of
    3 m or 2 m, sensed only. Scaled to fit (d_q = +-0.5 m) the two front followers would be
    1 m apart, under d_s = 1.2 m: the leader announces a column on the gap instead, then the
    written shape again."""
    path = tmp_path / "gap.toml"
    path.write_text(gap_scenario(n, lo, hi))
    fs = list(SLOTS)[:n]
    log, summary = run(str(path), tmp_path / "run")
    shapes = [(t, m["followers"]) for t, m in log.channels["/formation/spec"]]
    written = {f: {"d_q": SLOTS[f][0], "l_q": SLOTS[f][1]} for f in fs}
    assert shapes[0] == (0.0, written) and shapes[-1][1] == written
    columns = shapes[1:-1]
    assert len(columns) >= 2
    # first staggered (each at its own d_q), then on one line inside the gap (y = -d_q)
    t, sl = columns[0]
    assert all(sl[f]["d_q"] == written[f]["d_q"] for f in fs)
    pos = sorted(math.sqrt(s["l_q"] ** 2 - s["d_q"] ** 2) for s in sl.values())
    assert all(b - a >= 1.2 + 0.3 for a, b in pairwise(pos)), (t, sl)
    for t, sl in columns[1:]:
        (d,) = {s["d_q"] for s in sl.values()}
        assert lo + 0.25 < -d < hi - 0.25, (t, sl)
        pos = sorted(math.sqrt(s["l_q"] ** 2 - d * d) for s in sl.values())
        assert all(b - a >= 1.2 + 0.3 for a, b in pairwise(pos)), (t, sl)  # d_s + margin
        assert pose_at(log, t, "f1")["x"] < 30.0 - 5.0  # announced before the gap
    assert all(pose_at(log, shapes[-1][0], f)["x"] > 36.0 for f in fs)  # back once through
    # each change logged by the leader with its reason
    said = (tmp_path / "run" / "logs" / "leader.log").read_text()
    assert said.count("sensed shape change:") == len(shapes) - 1
    assert "cannot hold the followers abreast (abreast needs slots f1 and f2" in said
    assert f"abreast again at outer offset {max(abs(SLOTS[f][0]) for f in fs):.2f} m" in said
    # in the gap: every follower between the blocks; nobody ever under d_s; nobody stalls
    for t, m in log.channels["/world/poses"]:
        for rid in fs:
            f = m["robots"][rid]
            if 29.75 <= f["x"] <= 36.25:
                assert lo + 0.25 < f["y"] < hi - 0.25, (t, rid, f)
    assert summary["collisions"] == 0
    assert summary["min_spacing"] >= 1.2
    end = log.channels["/world/poses"][-1][1]["robots"]
    assert all(end[rid]["x"] > 60.0 for rid in fs)
    # e(F) back in the band after the gap, and in it at the end
    assert summary["time_to_converge"] is not None
    assert summary["time_to_converge"] <= summary["planned"] - 5.0
    assert summary["final_e_F"] <= summary["band"]

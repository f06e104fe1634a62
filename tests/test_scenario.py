"""Scenario files: loading, validation errors, built-ins, overrides, reference (world.scenario)."""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from formation.agents.core import Gains, Limits, Pose, Slot
from formation.world.scenario import (
    Scenario,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    obstacle_clearance,
    parse_scenario,
    reference_markdown,
    to_toml,
    with_overrides,
)

ROOT = Path(__file__).resolve().parents[1]

MINIMAL = """\
name = "mini"
duration = 10.0

[[robots]]
id = "L"
role = "leader"
start = { x = 0.0, y = 0.0, yaw = 0.0 }

[[robots]]
id = "F"
role = "follower"
start = { x = -3.0, y = -1.0, yaw = 0.0 }

[path]
schedule = [{ length = 10.0, k = 0.0 }]

[formation.followers]
F = { d_q = 1.0, l_q = 3.0 }
"""


def write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "case.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def error_of(tmp_path: Path, text: str) -> ScenarioError:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: ")
    return info.value


def test_minimal_file_loads_with_defaults(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, MINIMAL))
    assert s.name == "mini"
    assert s.leader == "L"  # derived from the roles
    assert s.followers == ("F",)
    assert s.robot("F").start == Pose(-3.0, -1.0, 0.0)
    assert s.robot("F").limits == Limits()
    assert s.robot("F").mass == 10.0
    assert s.control == Gains()
    assert s.control_period == 1.0 and s.physics_rate == 100.0
    assert s.formation.followers == {"F": Slot(1.0, 3.0)}
    assert s.text == MINIMAL
    assert s.source.endswith("case.toml")
    with pytest.raises(KeyError):
        s.robot("nobody")


# -- each error path gives "<file>: <field.path>: expected ..., got ..." -----------------------


def test_bad_type(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL.replace("duration = 10.0", 'duration = "long"'))
    assert err.path == "duration"
    assert str(err).endswith("duration: expected a number, got string 'long'")


def test_bad_type_nested_in_a_foreign_dataclass(tmp_path: Path) -> None:
    text = MINIMAL + '\n[robots.limits]\nwheel_base = "wide"\n'
    # [robots.limits] after [formation.followers] belongs to the last robot (TOML rules).
    err = error_of(tmp_path, text)
    assert err.path == "robots[1].limits.wheel_base"
    assert "expected a number, got string 'wide'" in str(err)


def test_unknown_key_suggests_closest(tmp_path: Path) -> None:
    err = error_of(
        tmp_path, MINIMAL.replace("duration = 10.0", "duration = 10.0\ncontrol_perod = 1.0")
    )
    assert err.path == "control_perod"
    assert "(did you mean 'control_period'?)" in str(err)
    assert str(err).endswith("got unknown key 'control_perod'")


def test_unknown_key_in_faults_suggests_closest(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL + "\n[[faults.links]]\nlos = 0.1\n")
    assert err.path == "faults.links[0].los"
    assert "did you mean 'loss'?" in str(err)


def test_unknown_key_in_start_pose(tmp_path: Path) -> None:
    err = error_of(
        tmp_path,
        MINIMAL.replace("{ x = 0.0, y = 0.0, yaw = 0.0 }", "{ x = 0.0, y = 0.0, yew = 0.0 }"),
    )
    assert err.path == "robots[0].start.yew"
    assert "did you mean 'yaw'?" in str(err)


def test_missing_required_field(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL.replace("duration = 10.0\n", ""))
    assert err.path == "duration"
    assert str(err).endswith("duration: expected a number (a required field), got nothing")


def test_missing_required_field_of_a_robot(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL.replace('role = "follower"\n', ""))
    assert err.path == "robots[1].role"
    assert "expected one of 'leader', 'follower' (a required field), got nothing" in str(err)


@pytest.mark.parametrize(
    ("addition", "path", "expected"),
    [
        (
            "\n[faults]\n[[faults.links]]\nloss = 1.5\n",
            "faults.links[0].loss",
            "a number >= 0 and <= 1",
        ),
        ("\n[sensing]\npose_noise_xy = -0.1\n", "sensing.pose_noise_xy", "a number >= 0"),
        ("\n[control]\nr_1 = 0.0\n", "control.r_1", "a number > 0"),
    ],
)
def test_out_of_range_value(tmp_path: Path, addition: str, path: str, expected: str) -> None:
    err = error_of(tmp_path, MINIMAL + addition)
    assert err.path == path
    assert f"expected {expected}, got" in str(err)


def test_out_of_range_period(tmp_path: Path) -> None:
    err = error_of(
        tmp_path, MINIMAL.replace("duration = 10.0", "duration = 10.0\ncontrol_period = -1.0")
    )
    assert err.path == "control_period"
    assert str(err).endswith("control_period: expected a number > 0, got float -1.0")


def test_bad_literal(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL + '\n[zenoh]\nmode = "peers"\n')
    assert err.path == "zenoh.mode"
    assert "expected one of 'peer', 'client', 'router', got string 'peers'" in str(err)


def test_invalid_toml(tmp_path: Path) -> None:
    err = error_of(tmp_path, MINIMAL + "\nthis is not toml\n")
    assert err.path == "<toml>"
    assert "expected valid TOML" in str(err)


@pytest.mark.parametrize(
    ("change", "path", "fragment"),
    [
        (
            ('role = "follower"', 'role = "leader"'),
            "robots",
            "exactly one robot with role 'leader'",
        ),
        (('id = "F"', 'id = "L"'), "robots[1].id", "a unique robot id"),
        (
            ("F = { d_q", "G = { d_q"),
            "formation.followers.F",
            "a slot {d_q, l_q} for every follower",
        ),
        (
            ("x = -3.0, y = -1.0", "x = 0.3, y = 0.0"),
            "robots[1].start",
            "does not overlap robots[0]",
        ),
        (
            ("duration = 10.0", "duration = 10.0\nphysics_rate = 33.3"),
            "physics_rate",
            "whole number",
        ),
        (("k = 0.0 }", "k = 0.9 }"), "path.schedule[0].k", "|k| <= path.k_max"),
        (
            ("schedule = [", "waypoints = [[0.0, 0.0], [5.0, 0.0]]\nschedule = ["),
            "path",
            "exactly one of 'waypoints' and 'schedule'",
        ),
        (("duration = 10.0", 'duration = 10.0\nleader = "F"'), "leader", "the id of the robot"),
    ],
)
def test_cross_field_rules(
    tmp_path: Path, change: tuple[str, str], path: str, fragment: str
) -> None:
    assert change[0] in MINIMAL
    err = error_of(tmp_path, MINIMAL.replace(change[0], change[1], 1))
    assert err.path == path
    assert fragment in err.expected


def test_faults_refer_to_known_robots(tmp_path: Path) -> None:
    text = MINIMAL + '\n[[faults.processes]]\nrobot = "X"\nkind = "kill"\nat = 3.0\n'
    err = error_of(tmp_path, text)
    assert err.path == "faults.processes[0].robot"
    text = MINIMAL + '\n[[faults.partitions]]\nstart = 5.0\nend = 4.0\nisolate = ["F"]\n'
    err = error_of(tmp_path, text)
    assert err.path.startswith("faults.partitions[0]")
    assert "end" in str(err)


def test_faults_parse_nested_dataclasses(tmp_path: Path) -> None:
    text = (
        MINIMAL
        + """
[faults]
stale_after = 1.0
[[faults.links]]
links = ["L->F"]
kinds = ["leader"]
latency = 0.05
jitter_dist = "normal"
[faults.links.burst]
p_gb = 0.1
[[faults.partitions]]
start = 2.0
end = 4.0
isolate = ["F"]
[[faults.processes]]
robot = "F"
kind = "freeze"
at = 5.0
until = 6.0
"""
    )
    s = load_scenario(write(tmp_path, text))
    link = s.faults.links[0]
    assert link.links == ("L->F",) and link.kinds == ("leader",)
    assert link.latency == 0.05 and link.jitter_dist == "normal"
    assert link.burst is not None and link.burst.p_gb == 0.1 and link.burst.loss_bad == 1.0
    assert s.faults.partitions[0].isolate == ("F",)
    assert s.faults.processes[0].until == 6.0
    assert s.faults.stale_after == 1.0


def test_obstacles_and_arena(tmp_path: Path) -> None:
    text = (
        MINIMAL
        + """
[[obstacles]]
kind = "circle"
centre = [5.0, 5.0]
radius = 1.0
[[obstacles]]
kind = "polygon"
points = [[8.0, 0.0], [9.0, 0.0], [9.0, 1.0]]
[[obstacles]]
kind = "segment"
points = [[0.0, 9.0], [3.0, 9.0], [3.0, 12.0]]
thickness = 0.2
[arena]
xmin = -10.0
ymin = -10.0
xmax = 20.0
ymax = 20.0
"""
    )
    s = load_scenario(write(tmp_path, text))
    assert [o.kind for o in s.obstacles] == ["circle", "polygon", "segment"]
    assert s.arena is not None and s.arena.xmax == 20.0
    concave = text.replace(
        "[[8.0, 0.0], [9.0, 0.0], [9.0, 1.0]]", "[[8, 0], [9, 0], [8.5, 0.2], [9, 1]]"
    )
    assert error_of(tmp_path, concave).path == "obstacles[1].points"
    blocked = text.replace("centre = [5.0, 5.0]", "centre = [0.5, 0.0]")
    assert error_of(tmp_path, blocked).path == "robots[0].start"
    outside = text.replace("xmin = -10.0", "xmin = -2.0")
    assert error_of(tmp_path, outside).path == "robots[1].start"


def test_formation_coordinates_start_and_pi_angles(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        "{ x = 0.0, y = 0.0, yaw = 0.0 }", '{ rho = 2.0, theta = "0.5pi", lam = "-pi" }'
    )
    text = text.replace(
        "[formation.followers]", "[formation]\norigin = [1.0, -1.0]\n[formation.followers]"
    )
    s = load_scenario(write(tmp_path, text))
    p = s.robot("L").start
    assert (p.x, p.y) == pytest.approx((1.0, 1.0))
    assert p.yaw == pytest.approx(-math.pi)
    bad = text.replace('"0.5pi"', '"half pi"')
    assert error_of(tmp_path, bad).path == "robots[0].start.theta"


def test_formation_changes(tmp_path: Path) -> None:
    text = (
        MINIMAL
        + """
[[formation.changes]]
t = 4.0
followers = { F = { d_q = 0.5, l_q = 1.0 } }
"""
    )
    s = load_scenario(write(tmp_path, text))
    assert s.slots_at(3.9) == {"F": Slot(1.0, 3.0)}
    assert s.slots_at(4.0) == {"F": Slot(0.5, 1.0)}
    late = text.replace("t = 4.0", "t = 40.0")
    assert error_of(tmp_path, late).path == "formation.changes[0].t"
    stranger = text.replace("followers = { F =", "followers = { Q =")
    assert error_of(tmp_path, stranger).path == "formation.changes[0].followers.Q"


def test_formation_shape_helper(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        "[formation.followers]\nF = { d_q = 1.0, l_q = 3.0 }\n",
        '[formation]\nshape = "wedge"\noffset = 1.5\nspacing = 3.0\n',
    )
    s = load_scenario(write(tmp_path, text))
    assert s.formation.followers == {"F": Slot(1.5, 3.0)}
    bad = text.replace('"wedge"', '"blob"')
    assert error_of(tmp_path, bad).path == "formation.shape"


def test_unknown_builtin_name_suggests() -> None:
    with pytest.raises(ScenarioError, match="did you mean 'paper-triangle'"):
        load_scenario("paper-triangel")


# -- built-ins --------------------------------------------------------------------------------


def test_builtin_list() -> None:
    names = builtin_scenarios()
    assert {"paper-triangle", "narrow-passage", "wide-passage", "wedge-9", "s-curve"} <= set(names)
    assert all(desc for desc in names.values())


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_every_builtin_loads_and_round_trips(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert s.source == f"builtin:{name}"
    assert s.text.startswith("#")  # commented files
    robots = s.robots
    for i, a in enumerate(robots):
        for b in robots[:i]:
            assert math.hypot(a.start.x - b.start.x, a.start.y - b.start.y) > 1.0
        assert a.limits.radius == 0.25 and a.mass == 10.0
    back = parse_scenario(to_toml(s), s.source)
    assert dataclasses.replace(back, text=s.text) == s


def test_paper_triangle_matches_the_paper() -> None:
    s = load_scenario("paper-triangle")
    assert [r.id for r in s.robots] == ["leader", "f1", "f2"]
    leader = s.robot("leader").start
    assert (leader.x, leader.y, leader.yaw) == pytest.approx((0.0, 12.0, 0.0), abs=1e-12)

    def polar(rho: float, theta: float, lam: float) -> tuple[float, float, float]:
        return (rho * math.cos(theta), rho * math.sin(theta), lam)

    f1, f2 = s.robot("f1").start, s.robot("f2").start
    assert (f1.x, f1.y, f1.yaw) == pytest.approx(polar(7.0, 0.6 * math.pi, 0.8 * math.pi))
    assert (f2.x, f2.y, f2.yaw) == pytest.approx(polar(22.0, 0.55 * math.pi, 0.5 * math.pi))
    assert s.formation.followers == {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0)}
    assert (s.control.k_l, s.control.k_d, s.control.variable_gains) == (2.0, 3.0, True)
    assert s.control.r_1 / s.control.r_2 == 2.0
    assert s.control_period == 1.0 and s.physics_rate == 100.0 and s.duration == 200.0
    assert s.path.v_max == 1.0
    assert all(r.limits.wheel_base == 0.4 and r.limits.v_wheel_max == 1.0 for r in s.robots)
    assert [a.length for a in s.path.schedule] == [40.0, 30.0, 40.0, 50.0]
    assert [a.k for a in s.path.schedule] == pytest.approx([-1 / 12, 0.0, 1 / 15, 0.0])


def test_wedge_is_large() -> None:
    s = load_scenario("wedge-9")
    assert len(s.followers) >= 8


def path_points(s: Scenario, ds: float = 0.05) -> list[tuple[float, float, float]]:
    """The leader's planned path (x, y, heading) every ds metres of its curvature schedule."""
    start = s.robot(s.leader).start
    x, y, th = start.x, start.y, start.yaw
    out = [(x, y, th)]
    for arc in s.path.schedule:
        n = max(1, round(arc.length / ds))
        h = arc.length / n
        for _ in range(n):
            if arc.k == 0.0:
                x, y = x + h * math.cos(th), y + h * math.sin(th)
            else:
                th2 = th + arc.k * h
                x += (math.sin(th2) - math.sin(th)) / arc.k
                y -= (math.cos(th2) - math.cos(th)) / arc.k
                th = th2
            out.append((x, y, th))
    return out


def lane_clearance(s: Scenario, d: float, x_range: tuple[float, float]) -> float:
    """Least clearance [m] of a robot offset d to the right of the path, within an x range."""
    radius = 0.25
    worst = math.inf
    for x, y, th in path_points(s):
        px, py = x + d * math.sin(th), y - d * math.cos(th)  # d > 0: right of the heading
        if x_range[0] <= px <= x_range[1]:
            for ob in s.obstacles:
                worst = min(worst, obstacle_clearance(ob, (px, py)) - radius)
    return worst


def test_narrow_passage_needs_the_shape_change() -> None:
    s = load_scenario("narrow-passage-scheduled")
    passage = (90.0, 110.0)
    assert lane_clearance(s, 0.0, passage) > 0.5  # the leader passes
    assert lane_clearance(s, 1.0, passage) > 0.5  # with d_q = 1 the follower passes
    assert lane_clearance(s, 5.0, passage) < 0.0  # with d_q = 5 it would not
    assert s.slots_at(0.0)["f1"] == Slot(5.0, 5.0)
    assert s.slots_at(100.0)["f1"] == Slot(1.0, 1.0)  # narrowed before the passage (s >= 96 m)
    assert s.slots_at(s.duration)["f1"] == Slot(5.0, 5.0)  # restored after it


@pytest.mark.parametrize("name", ["narrow-passage", "wide-passage"])
def test_builtin_passages_are_sensed_with_no_shape_change_written(name: str) -> None:
    s = load_scenario(name)
    sched = load_scenario(f"{name}-scheduled")
    assert s.formation.changes == () and s.formation.sensed is not None
    assert s.formation.sensed.d_min == 1.0 and s.formation.sensed.d_max == 5.0  # d_max: written
    assert s.robot(s.leader).scanner is not None
    assert s.formation.sensed.look_ahead <= s.robot(s.leader).scanner.range_max
    assert sched.formation.sensed is None and sched.robot(sched.leader).scanner is None
    # the same world and path: only how the shape changes differs
    assert (s.obstacles, s.path, s.formation.followers) == (
        sched.obstacles,
        sched.path,
        sched.formation.followers,
    )


SENSED = """
[formation.sensed]
d_min = 1.0
"""


@pytest.mark.parametrize(
    ("edit", "where", "expected"),
    [
        (lambda t: t + SENSED + "d_max = 6.0\n", "formation.sensed.d_max", "largest |d_q| (5 m)"),
        (lambda t: t + SENSED.replace("1.0", "5.5"), "formation.sensed.d_min", "<= d_max (5 m)"),
        (lambda t: t + SENSED.replace("1.0", "-1.0"), "formation.sensed.d_min", "> 0"),
        (lambda t: t + SENSED + "look_ahead = 30.0\n", "formation.sensed.look_ahead", "25 m"),
        (lambda t: t + SENSED + "confirm = 0\n", "formation.sensed.confirm", ">= 1"),
        (lambda t: t + SENSED + "hold = -1.0\n", "formation.sensed.hold", ">= 0"),
        (lambda t: t + SENSED + "lookahead = 3.0\n", "formation.sensed", "look_ahead"),
        (lambda t: t.replace("[robots.scanner]", "[robots.scannerx]"), "robots[0]", "scanner"),
    ],
)
def test_sensed_shape_fields_are_validated(tmp_path: Path, edit, where: str, expected: str):
    from formation.world.scenario import builtin_toml

    base = builtin_toml("wide-passage")
    i = base.index("\n[formation.sensed]\n")
    j = base.index("# District a")
    text = edit(base[:i] + base[j:])  # the table moved to the end, where edits append to it
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    assert info.value.path.startswith(where), str(info.value)
    assert expected in str(info.value), str(info.value)


def test_sensed_shape_excludes_a_schedule_and_needs_the_leaders_scanner(tmp_path: Path):
    from formation.world.scenario import builtin_toml

    text = builtin_toml("narrow-passage")
    sched = "\n[[formation.changes]]\nt = 70.0\nfollowers = { f1 = { d_q = 1.0, l_q = 1.0 } }\n"
    i = text.index("# District a")
    with pytest.raises(ScenarioError, match="formation.sensed: expected either a sensed shape"):
        load_scenario(write(tmp_path, text[:i] + sched + text[i:]))
    no_scanner = re.sub(r"\n\[robots.scanner\]\n(.+\n)*", "\n", text, count=1)
    with pytest.raises(
        ScenarioError, match=r"robots\[0\].scanner: expected a scanner on the leader"
    ):
        load_scenario(write(tmp_path, no_scanner))


def test_wide_passage_passes_rigidly() -> None:
    s = load_scenario("wide-passage")
    assert lane_clearance(s, 0.0, (-math.inf, math.inf)) > 0.5
    assert lane_clearance(s, 5.0, (-math.inf, math.inf)) > 0.5
    assert s.formation.changes == ()


@pytest.mark.parametrize("name", ["narrow-passage", "wide-passage"])
def test_district_a_obstacle_blocks_an_unshifted_formation(name: str) -> None:
    s = load_scenario(name)
    disc = s.obstacles[0]
    assert disc.kind == "circle" and disc.centre is not None
    for lane_y in (0.0, -5.0):  # the straight lanes of leader and follower
        assert abs(disc.centre[1] - lane_y) < disc.radius + 0.25
    assert lane_clearance(s, 0.0, (-math.inf, math.inf)) > 0.5
    assert lane_clearance(s, 5.0, (0.0, 80.0)) > 0.5  # the shifted path clears it


# -- overrides, reference, purity -------------------------------------------------------------


def test_with_overrides_revalidates() -> None:
    s = load_scenario("paper-triangle")
    t = with_overrides(s, seed=7, duration=50)
    assert t.seed == 7 and t.duration == 50.0 and isinstance(t.duration, float)
    assert t.robots == s.robots
    assert parse_scenario(t.text, t.source) == dataclasses.replace(t, text=t.text)
    with pytest.raises(
        ScenarioError, match=r"builtin:paper-triangle: duration: expected a number > 0"
    ):
        with_overrides(s, duration=-1.0)
    with pytest.raises(ScenarioError, match="did you mean 'seed'"):
        with_overrides(s, sead=3)
    with pytest.raises(ScenarioError, match="physics_rate"):
        with_overrides(s, physics_rate=33.3)
    with pytest.raises(ScenarioError, match="expected an integer"):
        with_overrides(s, seed="x")


def test_reference_is_up_to_date_and_documents_every_field() -> None:
    doc = (ROOT / "docs" / "scenario-reference.md").read_text(encoding="utf-8")
    generated = reference_markdown()
    assert doc == generated, (
        "regenerate: python -m formation.world.scenario --reference > docs/scenario-reference.md"
    )
    for line in generated.splitlines():
        if line.startswith("| `"):
            meaning = line.rstrip(" |").rsplit("|", 1)[1].strip()
            assert meaning, f"undocumented field: {line}"


def test_scenario_module_is_pure() -> None:
    code = (
        "import sys, world.scenario as s; s.load_scenario('narrow-passage');"
        "bad = [m for m in ('pymunk', 'zenoh', 'numpy', 'mcap') if m in sys.modules];"
        "sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr.decode()


# -- bounds: what the wire and the log can carry (protocol.messages) --------------------------
@pytest.mark.parametrize(
    ("change", "path", "fragment"),
    [
        (("duration = 10.0", "duration = 2e9"), "duration", "<= 1e+09 s"),
        (
            ("duration = 10.0", "duration = 10.0\ncontrol_period = 1e-7\nphysics_rate = 1e7"),
            "control_period",
            ">= 1e-06 s",
        ),
        (
            ("duration = 10.0", "duration = 1e9\nphysics_rate = 1e8"),
            "physics_rate",
            "duration * physics_rate <= 9007199254740992",
        ),
        (("x = -3.0, y = -1.0", "x = -3.0, y = -2e6"), "robots[1].start.y", "<= 1e+06 m"),
        (
            ("schedule = [{ length = 10.0, k = 0.0 }]", "waypoints = [[0.0, 0.0], [2e6, 0.0]]"),
            "path.waypoints[1]",
            "<= 1e+06 m",
        ),
        (
            ("[formation.followers]", "[formation]\norigin = [0.0, 1.5e6]\n[formation.followers]"),
            "formation.origin",
            "<= 1e+06 m",
        ),
        (("F = { d_q = 1.0,", "F = { d_q = 2e7,"), "formation.followers.F.d_q", "<= 1e+07 m"),
    ],
)
def test_bounds_of_the_wire_are_refused_at_load(
    tmp_path: Path, change: tuple[str, str], path: str, fragment: str
) -> None:
    assert change[0] in MINIMAL
    err = error_of(tmp_path, MINIMAL.replace(change[0], change[1], 1))
    assert err.path == path
    assert fragment in err.expected, err


def many_robots(n: int) -> str:
    """MINIMAL with ``n`` robots: the leader and n - 1 followers on a grid 1 m apart."""
    rows = [
        f'[[robots]]\nid = "F{i}"\nrole = "follower"\n'
        f"start = {{ x = {-1.0 - i % 100}, y = {float(i // 100)}, yaw = 0.0 }}\n"
        for i in range(n - 1)
    ]
    slots = "".join(f"F{i} = {{ d_q = 0.0, l_q = {1.0 + i} }}\n" for i in range(n - 1))
    head, rest = MINIMAL.split('[[robots]]\nid = "F"', 1)
    rest = rest.split("[path]", 1)[1].split("[formation.followers]", 1)[0]
    return head + "".join(rows) + "\n[path]" + rest + "[formation.followers]\n" + slots


@pytest.mark.parametrize(
    ("text", "path", "fragment"),
    [  # issue 31 item 2: each was accepted
        (many_robots(1025), "robots", "at most 1024 robots (the wire's limit)"),
        (many_robots(10_000), "robots", "at most 1024 robots"),
        (
            MINIMAL.replace("duration = 10.0", "duration = 10.0\nphysics_rate = 1e12"),
            "physics_rate",
            "<= 1e+06 Hz",
        ),
        (MINIMAL.replace("[path]\n", "[path]\nv_max = 1e300\n"), "path.v_max", "<= 100"),
        (
            MINIMAL.replace(
                'role = "leader"\n', 'role = "leader"\nlimits = { v_wheel_max = 1e300 }\n'
            ),
            "robots[0].limits.v_wheel_max",
            "<= 100",
        ),
        (MINIMAL.replace("[path]\n", "[path]\nk_max = 1e300\n"), "path.k_max", "<= 1e+06"),
    ],
    ids=["1025-robots", "10000-robots", "physics-1e12", "v_max", "v_wheel_max", "k_max"],
)
def test_what_the_wire_and_the_physics_cannot_carry_is_refused_at_load(
    tmp_path: Path, text: str, path: str, fragment: str
) -> None:
    err = error_of(tmp_path, text)
    assert err.path == path and fragment in err.expected, err
    if len(text) > 100_000:  # 10,000 robots: the command says the same (TOML takes seconds)
        return
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", write(tmp_path, text)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and f": {path}: " in lines[0], r.stderr
    assert fragment in lines[0]


def test_1024_robots_and_the_speed_limit_are_accepted(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, many_robots(1024)))
    assert len(s.robots) == 1024
    fast = MINIMAL.replace("[path]\n", "[path]\nv_max = 100.0\n")
    assert load_scenario(write(tmp_path, fast)).path.v_max == 100.0


def test_bounds_hold_at_the_limit(tmp_path: Path) -> None:
    """On the limits themselves: accepted (|x| = 1e6 m, duration 1e9 s, T = 1 us)."""
    text = MINIMAL.replace("duration = 10.0", "duration = 1e9").replace(
        "x = 0.0, y = 0.0", "x = 1e6, y = 0.0"
    )
    text = text.replace("x = -3.0, y = -1.0", "x = 999997.0, y = -1.0")
    s = load_scenario(write(tmp_path, text))
    assert s.duration == 1e9 and s.robot("L").start.x == 1e6
    fast = MINIMAL.replace(
        "duration = 10.0", "duration = 1.0\ncontrol_period = 1e-6\nphysics_rate = 1e6"
    )
    assert load_scenario(write(tmp_path, fast)).control_period == 1e-6


def test_a_binary_file_is_refused_as_not_text(tmp_path: Path) -> None:
    path = tmp_path / "binary.toml"
    path.write_bytes(b"name = \xff\xfe\x00\x81")
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    assert info.value.path == "<file>" and "UTF-8" in info.value.expected


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_builtin_toml_loads_back_as_the_builtin(tmp_path: Path, name: str) -> None:
    """`formation scenarios --show NAME` prints this text: a file of it is the same scenario."""
    from formation.world.scenario import builtin_toml

    text = builtin_toml(name)
    mine = load_scenario(write(tmp_path, text))
    builtin = load_scenario(name)
    assert dataclasses.replace(mine, source=builtin.source) == builtin
    with pytest.raises(ScenarioError, match="did you mean"):
        builtin_toml(name[:-1] + "x")

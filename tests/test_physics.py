"""The pymunk world: arcs, wheel limits, walls, contacts, determinism, sensing (world.physics)."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from formation.agents.core import Limits, Pose, Slot, Twist
from formation.world.physics import BATCH_THRESHOLD, World
from formation.world.scenario import (
    ArcSpec,
    Arena,
    FormationSpec,
    Obstacle,
    PathSpec,
    RobotSpec,
    Scenario,
    Sensing,
    load_scenario,
)


def make_scenario(
    starts: dict[str, Pose],
    *,
    limits: dict[str, Limits] | None = None,
    obstacles: tuple[Obstacle, ...] = (),
    arena: Arena | None = None,
    sensing: Sensing | None = None,
    seed: int = 0,
) -> Scenario:
    """A scenario built in code (the first robot leads)."""
    limits = limits or {}
    ids = list(starts)
    robots = tuple(
        RobotSpec(
            id=rid,
            role="leader" if i == 0 else "follower",
            start=starts[rid],
            limits=limits.get(rid, Limits()),
        )
        for i, rid in enumerate(ids)
    )
    return Scenario(
        name="test",
        duration=100.0,
        robots=robots,
        path=PathSpec(schedule=(ArcSpec(10.0, 0.0),)),
        formation=FormationSpec(followers={rid: Slot(1.0, 2.0) for rid in ids[1:]}),
        obstacles=obstacles,
        arena=arena,
        sensing=sensing or Sensing(),
        seed=seed,
    )


def fit_circle(xy: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle (Kasa fit): centre x, centre y, radius."""
    x, y = xy[:, 0], xy[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    (c0, c1, c2), *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = c0 / 2.0, c1 / 2.0
    return float(cx), float(cy), float(math.sqrt(c2 + cx * cx + cy * cy))


@pytest.mark.parametrize(("v", "omega"), [(0.5, 0.25), (0.8, -0.4), (-0.4, 0.5), (0.3, 1.0)])
def test_constant_twist_traces_arc_of_radius_v_over_omega(v: float, omega: float) -> None:
    """Over 10 s the path is a circle of radius |v / omega| within 0.5 % (after the 0.5 s ramp)."""
    world = World(make_scenario({"r": Pose(0.0, 0.0, 0.0)}))
    world.apply({"r": Twist(v, omega)})
    world.step(0.5)  # the wheels ramp up at a_wheel_max
    points = []
    for _ in range(100):
        world.step(0.1)
        p = world.poses()["r"]
        points.append((p.x, p.y))
    assert world.t == pytest.approx(10.5)
    _, _, radius = fit_circle(np.array(points))
    expected = abs(v / omega)
    assert radius == pytest.approx(expected, rel=5e-3)
    # The body moves at the commanded twist (no slip, no lateral drift).
    twist = world.velocities()["r"]
    assert twist.v == pytest.approx(v, abs=1e-3)
    assert twist.omega == pytest.approx(omega, abs=1e-3)
    # No lateral velocity (the nonholonomic constraint), up to the chord of one substep: the
    # body moves along the heading of the middle of the substep, half a turn step away.
    body = world._by_id["r"].body
    yaw = body.angle
    lateral = -body.velocity.x * math.sin(yaw) + body.velocity.y * math.cos(yaw)
    assert abs(lateral) <= abs(v * omega) * 0.5 / world.physics_rate + 1e-6


def test_straight_line_keeps_heading() -> None:
    world = World(make_scenario({"r": Pose(1.0, 2.0, 0.7)}))
    world.apply({"r": Twist(1.0, 0.0)})
    world.step(5.0)
    p = world.poses()["r"]
    assert p.yaw == pytest.approx(0.7, abs=1e-9)
    travelled = math.hypot(p.x - 1.0, p.y - 2.0)
    # 0.5 s ramp to 1 m/s covers 0.25 m, then 4.5 s at 1 m/s.
    assert travelled == pytest.approx(4.75, abs=0.02)
    assert math.atan2(p.y - 2.0, p.x - 1.0) == pytest.approx(0.7, abs=1e-6)


@pytest.mark.parametrize("batch", [False, True])
def test_wheel_limits_hold_when_over_commanded(batch: bool) -> None:
    """No wheel exceeds v_wheel_max nor accelerates faster than a_wheel_max (heterogeneous)."""
    limits = {
        "a": Limits(),
        "b": Limits(wheel_base=0.6, v_wheel_max=0.5, a_wheel_max=1.0, radius=0.3),
    }
    starts = {"a": Pose(0.0, 0.0, 0.0), "b": Pose(0.0, 10.0, 1.0)}
    world = World(make_scenario(starts, limits=limits), batch=batch)
    rng = random.Random(7)
    h = 1.0 / world.physics_rate
    previous = {rid: (0.0, 0.0) for rid in starts}
    worst_speed = {rid: 0.0 for rid in starts}
    for k in range(300):
        if k % 25 == 0:  # a new wild command every 0.25 s
            world.apply({rid: Twist(rng.uniform(-5, 5), rng.uniform(-20, 20)) for rid in starts})
        world.step(h)
        for rid, tw in world.velocities().items():
            lim = limits[rid]
            half = 0.5 * tw.omega * lim.wheel_base
            wheels = (tw.v - half, tw.v + half)  # measured from the body's motion
            for w in wheels:
                assert abs(w) <= lim.v_wheel_max + 1e-6, (rid, k, wheels)
            worst_speed[rid] = max(worst_speed[rid], *map(abs, wheels))
            drive = world.wheel_speeds(rid)
            for now, before in zip(drive, previous[rid], strict=True):
                assert abs(now - before) <= lim.a_wheel_max * h + 1e-12
            previous[rid] = drive
    # The limits were actually reached (the commands were over the limits).
    for rid, lim in limits.items():
        assert worst_speed[rid] == pytest.approx(lim.v_wheel_max, rel=1e-3)


def test_saturation_keeps_curvature() -> None:
    world = World(make_scenario({"r": Pose(0.0, 0.0, 0.0)}))
    world.apply({"r": Twist(3.0, 1.5)})  # curvature 0.5 1/m, far over the speed limit
    world.step(2.0)
    tw = world.velocities()["r"]
    assert tw.omega / tw.v == pytest.approx(0.5, rel=1e-4)
    left, right = world.wheel_speeds("r")
    assert right == pytest.approx(1.0)  # the faster wheel at v_wheel_max
    assert left == pytest.approx((3.0 - 0.3) / 3.3)  # both scaled by the same factor


def test_robot_driven_into_wall_stops_and_one_contact_is_reported() -> None:
    arena = Arena(xmin=-5.0, ymin=-5.0, xmax=3.0, ymax=5.0)
    world = World(make_scenario({"r": Pose(0.0, 0.0, 0.0)}, arena=arena))
    world.apply({"r": Twist(1.0, 0.0)})
    world.step(4.0)
    contacts = world.contacts()
    world.step(4.0)  # keeps pushing against the wall
    p = world.poses()["r"]
    radius = Limits().radius
    assert 3.0 - radius - 0.02 <= p.x <= 3.0 - radius + 0.01
    assert abs(world.velocities()["r"].v) < 1e-2
    assert len(contacts) == 1
    c = contacts[0]
    assert (c.a, c.b, c.kind) == ("r", "arena", "robot-obstacle")
    assert c.impulse > 0.0
    # Touches at x = 2.75 m: 0.25 m of ramp in 0.5 s, then 2.5 m at 1 m/s: t = 3 s.
    assert c.t == pytest.approx(3.0, abs=0.03)
    assert world.contacts() == []  # drained, and pushing on is the same contact


def test_robot_hits_each_obstacle_kind() -> None:
    obstacles = (
        Obstacle(kind="circle", centre=(4.0, 0.0), radius=0.5),
        Obstacle(kind="polygon", points=((3.0, 4.0), (4.0, 4.0), (4.0, 5.0), (3.0, 5.0))),
        Obstacle(kind="segment", points=((3.0, -6.0), (3.0, -4.0)), thickness=0.2),
    )
    starts = {"c": Pose(0.0, 0.0, 0.0), "p": Pose(0.0, 4.5, 0.0), "s": Pose(0.0, -5.0, 0.0)}
    world = World(make_scenario(starts, obstacles=obstacles))
    world.apply({rid: Twist(1.0, 0.0) for rid in starts})
    world.step(6.0)
    hits = {(c.a, c.b) for c in world.contacts()}
    assert hits == {("c", "obstacle:0"), ("p", "obstacle:1"), ("s", "obstacle:2")}
    poses = world.poses()
    assert poses["c"].x == pytest.approx(4.0 - 0.5 - 0.25, abs=0.02)
    assert poses["p"].x == pytest.approx(3.0 - 0.25, abs=0.02)
    assert poses["s"].x == pytest.approx(3.0 - 0.1 - 0.25, abs=0.02)


@pytest.mark.parametrize("batch", [False, True])
def test_two_robots_driven_into_each_other_give_one_contact(batch: bool) -> None:
    starts = {"a": Pose(-2.0, 0.0, 0.0), "b": Pose(2.0, 0.05, math.pi)}
    world = World(make_scenario(starts), batch=batch)
    world.apply({"a": Twist(0.5, 0.0), "b": Twist(0.5, 0.0)})
    contacts = []
    for _ in range(10):  # 10 s in control periods; they meet and keep pushing
        world.step(1.0)
        contacts.extend(world.contacts())
    assert len(contacts) == 1
    c = contacts[0]
    assert (c.a, c.b, c.kind) == ("a", "b", "robot-robot")
    assert c.impulse > 0.0
    # Each covers 1.75 m: 0.0625 m of ramp in 0.25 s, then 1.6875 m at 0.5 m/s: t = 3.625 s.
    assert c.t == pytest.approx(3.625, abs=0.03)
    gap = math.hypot(*(np.subtract(*[(p.x, p.y) for p in world.poses().values()])))
    assert gap == pytest.approx(0.5, abs=0.02)  # touching, not overlapping


def run_trajectory(scenario: Scenario, seed: int, periods: int) -> list[object]:
    """A run with varied commands; returns every pose, measurement and contact, per period."""
    world = World(scenario)
    rng = random.Random(seed)
    out: list[object] = []
    for _ in range(periods):
        world.apply(
            {rid: Twist(rng.uniform(0.2, 1.0), rng.uniform(-0.3, 0.3)) for rid in world.ids}
        )
        world.step(scenario.control_period)
        out.append((world.t, world.poses(), world.velocities(), world.measured_poses()))
        out.append(world.contacts())
    return out


@pytest.mark.parametrize("n", [3, BATCH_THRESHOLD + 4])
def test_same_scenario_and_seed_give_bit_identical_runs(n: int) -> None:
    """Two runs: identical poses (==, so bit for bit), noise draws and contacts."""
    # On a circle of radius 4 m around an obstacle, facing it: they meet and collide.
    starts = {}
    for i in range(n):
        a = 2.0 * math.pi * i / n
        starts[f"r{i}"] = Pose(4.0 + 4.0 * math.cos(a), 4.0 + 4.0 * math.sin(a), a + math.pi)
    arena = Arena(-3.0, -3.0, 11.0, 11.0)
    obstacles = (Obstacle(kind="circle", centre=(4.0, 4.0), radius=0.5),)
    sensing = Sensing(pose_noise_xy=0.05, pose_noise_yaw=0.01)
    scenario = make_scenario(starts, arena=arena, obstacles=obstacles, sensing=sensing, seed=11)
    first = run_trajectory(scenario, 3, 20)
    second = run_trajectory(scenario, 3, 20)
    assert first == second
    assert any(contacts for contacts in first[1::2])  # the run did exercise contacts
    # Another seed draws other noise for the same motion.
    other = run_trajectory(
        make_scenario(starts, arena=arena, obstacles=obstacles, sensing=sensing, seed=12), 3, 20
    )
    assert [step[1] for step in other[::2]] == [step[1] for step in first[::2]]
    assert [step[3] for step in other[::2]] != [step[3] for step in first[::2]]


def test_batch_and_plain_drive_agree() -> None:
    starts = {f"r{i}": Pose(3.0 * i, 0.0, 0.3 * i) for i in range(5)}
    scenario = make_scenario(starts)
    worlds = [World(scenario, batch=False), World(scenario, batch=True)]
    for w in worlds:
        w.apply({rid: Twist(0.2 * i, 0.5 - 0.2 * i) for i, rid in enumerate(starts)})
        w.step(5.0)
    plain, batch = (w.poses() for w in worlds)
    for rid in starts:
        assert plain[rid].x == pytest.approx(batch[rid].x, abs=1e-9)
        assert plain[rid].y == pytest.approx(batch[rid].y, abs=1e-9)
        assert plain[rid].yaw == pytest.approx(batch[rid].yaw, abs=1e-9)


def test_yaw_is_wrapped() -> None:
    world = World(make_scenario({"r": Pose(0.0, 0.0, 3.0)}))
    world.apply({"r": Twist(0.0, 4.0)})
    yaws = []
    for _ in range(50):
        world.step(0.1)
        yaws.append(world.poses()["r"].yaw)
    assert all(-math.pi <= y < math.pi for y in yaws)
    assert max(yaws) - min(yaws) > 6.0  # it did go round


def test_measured_poses_add_seeded_gaussian_noise() -> None:
    sensing = Sensing(pose_noise_xy=0.1, pose_noise_yaw=0.02)
    world = World(make_scenario({"r": Pose(1.0, 2.0, 0.5)}, sensing=sensing, seed=5))
    draws = np.array(
        [[p.x, p.y, p.yaw] for p in (world.measured_poses()["r"] for _ in range(4000))]
    )
    assert draws.mean(axis=0) == pytest.approx([1.0, 2.0, 0.5], abs=0.01)
    assert draws.std(axis=0) == pytest.approx([0.1, 0.1, 0.02], rel=0.05)
    exact = World(make_scenario({"r": Pose(1.0, 2.0, 0.5)}))
    assert exact.measured_poses() == exact.poses()


def test_disabled_robot_stops_ignores_commands_and_stays() -> None:
    starts = {"a": Pose(0.0, 0.0, 0.0), "b": Pose(0.0, 5.0, 0.0)}
    world = World(make_scenario(starts))
    world.apply({"a": Twist(1.0, 0.0), "b": Twist(1.0, 0.0)})
    world.step(2.0)
    world.set_enabled("a", False)
    world.apply({"a": Twist(1.0, 0.5)})
    world.step(2.0)  # friction (mu g ~ 7.8 m/s^2) stops it within a substep or two
    stopped = world.poses()["a"]
    world.step(2.0)
    assert world.poses()["a"] == stopped
    assert world.velocities()["a"].v == pytest.approx(0.0, abs=1e-9)
    assert world.wheel_speeds("a") == (0.0, 0.0)
    assert world.poses()["b"].x > 5.0  # the other one drives on
    world.set_enabled("a", True)
    world.apply({"a": Twist(0.5, 0.0)})
    world.step(2.0)
    assert world.poses()["a"].x > stopped.x + 0.5


def test_obstacle_sensor_sees_obstacles_not_robots() -> None:
    obstacles = (Obstacle(kind="circle", centre=(5.0, 0.0), radius=1.0),)
    sensing = Sensing(obstacle_sensor=True, sensor_range=10.0, sensor_beams=8)
    starts = {"r": Pose(0.0, 0.0, 0.0), "other": Pose(0.0, 3.0, 0.0)}
    world = World(make_scenario(starts, obstacles=obstacles, sensing=sensing))
    hits = world.sense_obstacles("r")
    assert len(hits) == 1  # only the beam straight ahead; the robot at 90 degrees is not seen
    rng, bearing = hits[0]
    assert rng == pytest.approx(4.0, abs=1e-6)
    assert bearing == pytest.approx(0.0)
    # Turned by 90 degrees, the obstacle is at bearing -pi/2 (to the right).
    world2 = World(
        make_scenario({"r": Pose(0.0, 0.0, math.pi / 2)}, obstacles=obstacles, sensing=sensing)
    )
    ((rng2, bearing2),) = world2.sense_obstacles("r")
    assert rng2 == pytest.approx(4.0, abs=1e-6)
    assert bearing2 == pytest.approx(-math.pi / 2)


def test_step_refuses_fractional_substeps() -> None:
    world = World(make_scenario({"r": Pose(0.0, 0.0, 0.0)}))
    with pytest.raises(ValueError, match="whole number"):
        world.step(0.015)
    world.step(0.02)
    assert world.t == pytest.approx(0.02)


def test_every_builtin_scenario_builds_a_world() -> None:
    from formation.world.scenario import builtin_scenarios

    for name in builtin_scenarios():
        scenario = load_scenario(name)
        world = World.from_scenario(scenario)
        assert set(world.poses()) == {r.id for r in scenario.robots}
        for r in scenario.robots:
            p = world.poses()[r.id]
            assert (p.x, p.y, p.yaw) == pytest.approx((r.start.x, r.start.y, r.start.yaw))
        world.step(scenario.control_period)
        assert world.contacts() == []  # nothing touches at the start

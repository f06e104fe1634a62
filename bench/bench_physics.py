"""Cost of one physics substep of world.physics.World, for 3, 32 and 256 robots with obstacles.

Robots sit on a grid inside an arena with circle, polygon and segment obstacles between the
rows, and are driven on arcs (so contacts with walls and each other happen over the run).
Prints microseconds per physics step (one ``space.step`` plus the drive update): the best and
the median of a few repeats (the best is the least disturbed by other load on the machine).
Target: < 30 us per step for 32 robots.

    python -m bench.bench_physics [--seconds S] [--repeats N]   (from the repository root)
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from formation.agents.core import Pose, Slot, Twist
from formation.world.physics import BATCH_THRESHOLD, World
from formation.world.scenario import (
    ArcSpec,
    Arena,
    FormationSpec,
    Obstacle,
    PathSpec,
    RobotSpec,
    Scenario,
)


def grid_scenario(n: int) -> Scenario:
    """``n`` robots 2 m apart on a square grid, obstacles between the rows, walls around."""
    side = math.ceil(math.sqrt(n))
    robots = []
    for i in range(n):
        row, col = divmod(i, side)
        start = Pose(2.0 * col, 3.0 * row, 0.3 * (i % 7))
        robots.append(RobotSpec(id=f"r{i}", role="leader" if i == 0 else "follower", start=start))
    width, height = 2.0 * side, 3.0 * side
    obstacles = []
    for row in range(side):
        y = 3.0 * row + 1.5
        obstacles.append(Obstacle(kind="circle", centre=(0.5 * width, y), radius=0.3))
        x = 0.25 * width
        obstacles.append(
            Obstacle(kind="polygon", points=((x, y - 0.2), (x + 0.4, y - 0.2), (x + 0.4, y + 0.2)))
        )
        obstacles.append(
            Obstacle(kind="segment", points=((0.75 * width, y), (0.75 * width + 0.8, y)))
        )
    followers = {r.id: Slot(1.0, 2.0) for r in robots[1:]}
    return Scenario(
        name=f"bench-{n}",
        duration=1000.0,
        robots=tuple(robots),
        path=PathSpec(schedule=(ArcSpec(10.0, 0.0),)),
        formation=FormationSpec(followers=followers),
        obstacles=tuple(obstacles),
        arena=Arena(-2.0, -2.0, width + 1.0, height + 1.0),
    )


def per_step_us(n: int, seconds: float) -> tuple[float, int]:
    """Microseconds per physics substep over ``seconds`` of simulated time; contacts seen."""
    world = World(grid_scenario(n))
    world.apply({rid: Twist(0.6, 0.4 if k % 2 else -0.3) for k, rid in enumerate(world.ids)})
    world.step(1.0)  # warm up: wheels ramp, first contacts
    steps = world.substeps(seconds)
    t0 = time.perf_counter()
    world.step(seconds)
    elapsed = time.perf_counter() - t0
    return 1e6 * elapsed / steps, len(world.contacts())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"physics substep cost (100 Hz), batch API from {BATCH_THRESHOLD} robots")
    for n in (3, 32, 256):
        runs = [per_step_us(n, args.seconds) for _ in range(args.repeats)]
        best = min(r[0] for r in runs)
        median = statistics.median(r[0] for r in runs)
        note = "  (target < 30 us)" if n == 32 else ""
        print(
            f"{n:4d} robots: best {best:7.1f} us/step, median {median:7.1f}"
            f"   contacts in run: {runs[0][1]}{note}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

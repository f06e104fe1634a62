"""What a run will cost, estimated from its scenario before any process starts (issue 31 item 2).

``formation run`` starts one process per robot, plus the world, the recorder and the router:
10,000 robots once started processes until the machine ran out, and a 1 MHz control rate or a
duration of 1e9 s was refused only by the free-space check. The hard limits (what the wire or
the physics can carry) are the scenario loader's (world/scenario_checks.py); these are
estimates, so ``--force`` runs anyway. The figures are below what was measured, so that a run
the machine can do is not refused: the README's lockstep table (bench/bench_lockstep.py) gives
39.5-42.5 MB of peak RSS per agent, 52-78 MB for the world and the recorder, and 1.4-1.5 ms of
CPU per robot and tick (4.5 ms for 3 robots, 22-29 ms for 16); pymunk takes 2.3-2.9 us per
robot and physics substep (world.physics.World.step on paper-triangle and wedge-9). The log's
size is formation.run.log_estimate's, checked against the free space by formation.run.
"""

from __future__ import annotations

import math
import resource
from dataclasses import dataclass

AGENT_RSS = 32 << 20  # [B] memory of one agent process (measured peak: 39.5-42.5 MB)
SERVICE_RSS = 48 << 20  # [B] of the world, the recorder and the router each (52-78 MB)
SERVICES = 3  # the world, the recorder, the router
CPU_PER_ROBOT_TICK = 1.0e-3  # [s] CPU of the lockstep loop per robot and tick (1.4-1.5 ms)
CPU_PER_SUBSTEP = 2.0e-6  # [s] pymunk's per robot and physics substep (2.3-2.9 us)
CPU_MAX = 24 * 3600.0  # [s] at most a day of CPU time for one run without --force
MEMINFO = "/proc/meminfo"


@dataclass(frozen=True, slots=True)
class Estimate:
    """What a run of a scenario needs (at least)."""

    processes: int  # the robots' and the services'
    memory: int  # [B] their memory together
    cpu: float  # [s] CPU time: the lockstep loop's and the physics'
    ticks: int  # control ticks of the run
    substeps: float  # physics substeps of the run


def estimate(sc) -> Estimate:
    """The resources a run of scenario ``sc`` needs, at least (the module's figures)."""
    robots = len(sc.robots)
    ticks = int(sc.duration / sc.control_period) + 1
    substeps = sc.duration * sc.physics_rate
    cpu = robots * (ticks * CPU_PER_ROBOT_TICK + substeps * CPU_PER_SUBSTEP)
    return Estimate(
        processes=robots + SERVICES,
        memory=robots * AGENT_RSS + SERVICES * SERVICE_RSS,
        cpu=cpu,
        ticks=ticks,
        substeps=substeps,
    )


def available_memory() -> int | None:
    """[B] MemAvailable of /proc/meminfo (None where it cannot be read)."""
    try:
        with open(MEMINFO, encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def process_limit() -> int | None:
    """The user's soft limit on processes (RLIMIT_NPROC; None: unlimited)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    return None if soft in (resource.RLIM_INFINITY, -1) else int(soft)


def resource_problem(
    sc, memory: int | None = None, processes: int | None = None, cpu_max: float = CPU_MAX
) -> str | None:
    """Why a run of ``sc`` does not fit the machine, in one line with the figures (None: it
    fits); ``memory`` [B] available and the ``processes`` limit default to the machine's."""
    e = estimate(sc)
    memory = available_memory() if memory is None else memory
    processes = process_limit() if processes is None else processes
    n = len(sc.robots)
    if processes is not None and e.processes > processes:
        return (
            f"robots: {n} robots need {e.processes} processes, over the limit of {processes} "
            "(ulimit -u)"
        )
    if memory is not None and e.memory > memory:
        return (
            f"robots: {n} robots need ~{_mib(e.memory)} of memory ({_mib(AGENT_RSS)} per robot "
            f"and {_mib(SERVICE_RSS)} per service), {_mib(memory)} are available"
        )
    if e.cpu > cpu_max:
        physics = n * e.substeps * CPU_PER_SUBSTEP
        if physics > e.cpu - physics:  # the substeps cost the most
            field = "physics_rate"
            what = f"{e.substeps:.3g} substeps ({sc.duration:g} s at {sc.physics_rate:g} Hz)"
        else:
            field = "duration / control_period"
            what = f"{e.ticks:.3g} ticks ({sc.duration:g} s at T = {sc.control_period:g} s)"
        return (
            f"{field}: {what} x {n} robots need ~{_hours(e.cpu)} of CPU time, over the limit "
            f"of {_hours(cpu_max)}"
        )
    return None


def _mib(n: float) -> str:
    return f"{n / (1 << 20):.0f} MiB"


def _hours(s: float) -> str:
    return f"{s / 3600.0:.3g} h" if math.isfinite(s) else "inf h"

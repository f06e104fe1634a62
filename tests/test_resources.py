"""What a run costs, estimated before any process starts (formation.resources, issue 31 item 2):
beyond the machine, ``formation run`` refuses it in one line naming the field (exit 2), before
the free-space check and with no folder left behind; ``--force`` runs anyway."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from formation.world.scenario import load_scenario, parse_scenario, with_overrides

from formation import resources
from tests.test_scenario import MINIMAL

CLI = [sys.executable, "-m", "formation.cli"]
MHZ = MINIMAL.replace(  # a 1 MHz control rate for 200 s: 2e8 ticks
    "duration = 10.0", "duration = 200.0\ncontrol_period = 1e-6\nphysics_rate = 1e6"
)


def run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "run", *args], capture_output=True, text=True, timeout=60, cwd=tmp_path
    )


def test_the_estimate_counts_processes_memory_and_cpu() -> None:
    sc = load_scenario("paper-triangle")  # 3 robots, 200 s at T = 1 s, 100 Hz
    e = resources.estimate(sc)
    assert e.processes == 3 + resources.SERVICES and e.ticks == 201 and e.substeps == 20_000
    assert e.memory == 3 * resources.AGENT_RSS + resources.SERVICES * resources.SERVICE_RSS
    cpu = 3 * (201 * resources.CPU_PER_ROBOT_TICK + 20_000 * resources.CPU_PER_SUBSTEP)
    assert abs(e.cpu - cpu) < 1e-9
    assert resources.resource_problem(sc, memory=1 << 40, processes=10_000) is None


def test_a_run_beyond_the_machine_names_the_field_that_costs() -> None:
    sc = load_scenario("wedge-9")  # 9 robots
    too_few = resources.resource_problem(sc, memory=1 << 40, processes=11)
    assert too_few is not None and too_few.startswith("robots: 9 robots need 12 processes")
    no_room = resources.resource_problem(sc, memory=100 << 20, processes=10_000)
    assert (
        no_room is not None
        and no_room.startswith("robots: 9 robots need ~")
        and "100 MiB" in no_room
    )
    long = with_overrides(load_scenario("paper-triangle"), duration=1e9)
    why = resources.resource_problem(long, memory=1 << 40, processes=10_000)
    assert why is not None and why.startswith("duration / control_period: 1e+09 ticks")
    fast = parse_scenario(MHZ)
    why = resources.resource_problem(fast, memory=1 << 40, processes=10_000)
    assert why is not None and why.startswith("duration / control_period: 2e+08 ticks"), why
    physics = parse_scenario(
        MINIMAL.replace(
            "duration = 10.0", "duration = 1e6\nphysics_rate = 1e6\ncontrol_period = 1e-3"
        )
    )
    why = resources.resource_problem(physics, memory=1 << 40, processes=10_000, cpu_max=1e9)
    assert why is None  # within a larger budget
    why = resources.resource_problem(physics, memory=1 << 40, processes=10_000)
    assert why is not None and why.startswith("physics_rate: 1e+12 substeps"), why


def test_formation_run_refuses_before_any_process_and_force_overrides(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = run(tmp_path, "paper-triangle", "--duration", "1e9", "--no-space-check", "--out", str(out))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "duration / control_period:" in lines[0] and "--force runs anyway" in lines[0]
    assert not out.exists() and "router" not in r.stderr  # nothing started, nothing made
    mhz = tmp_path / "mhz.toml"
    mhz.write_text(MHZ, encoding="utf-8")
    r = run(tmp_path, str(mhz), "--no-space-check", "--out", str(out))
    assert r.returncode == 2 and "2e+08 ticks" in r.stderr and not out.exists(), r.stderr
    # --force: only a warning, and the run goes on to its next check (a file as --out)
    blocker = tmp_path / "a-file"
    blocker.write_text("", encoding="utf-8")
    r = run(tmp_path, str(mhz), "--no-space-check", "--force", "--out", str(blocker))
    assert "(--force)" in r.stderr and "2e+08 ticks" in r.stderr, r.stderr
    assert r.returncode == 2 and "--force runs anyway" not in r.stderr

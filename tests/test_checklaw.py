"""formation check-law: the example law passes, broken laws fail on the check they break.

The broken laws are defined here (``tests.test_checklaw:Name``), each with one deliberate
fault: a step that returns a tuple, a NaN on a stale leader, wheels past their limit, an
unseeded random number, state shared between robots. The example law's full check (real
runs on the built-in scenarios and the fault grid) is the slow one.
"""

from __future__ import annotations

import math
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

from formation import checklaw
from formation.laws import Command, Observation, Setup

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "my_law"
FORMATION = [sys.executable, "-m", "formation.cli"]


class _Base:
    def __init__(self, setup: Setup) -> None:
        self.setup = setup

    def toward(self, obs: Observation) -> tuple[float, float]:
        """A proper pursuit of the leader, within the wheel limits."""
        if obs.leader is None:
            return 0.0, 0.0
        p, lp = obs.pose, obs.leader.pose
        bearing = math.atan2(lp.y - p.y, lp.x - p.x) - p.yaw
        bearing = math.atan2(math.sin(bearing), math.cos(bearing))
        lim = obs.limits
        v = 0.5 * lim.v_wheel_max * max(math.cos(bearing), 0.0)
        omega = max(-1.0, min(1.0, bearing)) * (lim.v_wheel_max - v) / (0.5 * lim.wheel_base)
        return v, omega


class Tuple(_Base):
    """Returns (v, omega) instead of a Command."""

    def step(self, obs):
        return self.toward(obs)


class NanWhenStale(_Base):
    """Gives up with a NaN once the leader's state is more than a period old."""

    def step(self, obs):
        v, omega = self.toward(obs)
        if obs.leader_age is not None and obs.leader_age > obs.T:
            v = math.nan
        return Command(v, omega)


class PastTheWheels(_Base):
    """Clips v and omega each to its own maximum, so both wheels can be over their limit."""

    def step(self, obs):
        v, omega = self.toward(obs)
        lim = obs.limits
        if obs.leader is not None and obs.leader.v == 0.0:  # "catch up at full speed"
            v = lim.v_max
            omega = math.copysign(lim.omega_max, omega) if omega else lim.omega_max
        return Command(v, omega)


class Jittery(_Base):
    """Adds a little noise from an unseeded generator."""

    def __init__(self, setup: Setup) -> None:
        super().__init__(setup)
        self.rng = random.Random()

    def step(self, obs):
        v, omega = self.toward(obs)
        return Command(v * (1.0 - 0.01 * self.rng.random()), omega)


_TICKS_SEEN = [0]  # one counter for every instance: what a robot does depends on another's


class Shared(_Base):
    """Keeps its tick count in a module global, shared by every instance."""

    def step(self, obs):
        _TICKS_SEEN[0] += 1
        v, omega = self.toward(obs)
        return Command(v * (1.0 if _TICKS_SEEN[0] % 2 else 0.9), omega)


class Good(_Base):
    def step(self, obs):
        v, omega = self.toward(obs)
        return Command(v, omega, info={"speed": v})


def _results(name: str) -> dict[str, checklaw.Result]:
    out = checklaw.check(f"tests.test_checklaw:{name}", runs=False, examples=50)
    return {r.check: r for r in out}


def test_a_law_that_keeps_the_contract_passes_without_runs():
    res = _results("Good")
    assert [r.check for r in res.values()] == ["contract", "deterministic", "bounded"]
    assert all(r.ok for r in res.values()), res
    assert "info: speed" in res["contract"].detail


@pytest.mark.parametrize(
    "name, check, why",
    [
        ("Tuple", "contract", "not a Command"),
        ("NanWhenStale", "bounded", "v=nan"),
        ("PastTheWheels", "bounded", "v_wheel_max"),
        ("Jittery", "deterministic", "two instances"),
        ("Shared", "deterministic", "two instances"),
    ],
)
def test_a_broken_law_fails_the_check_it_breaks(name, check, why):
    res = _results(name)
    assert res[check].ok is False, res
    assert why in res[check].detail
    assert all(r.ok for c, r in res.items() if c != check), res  # only that one


def test_the_command_exits_1_and_names_the_failing_check(capsys):
    rc = checklaw.main(["tests.test_checklaw:NanWhenStale", "--examples", "50"])
    out = capsys.readouterr().out
    assert rc == 1
    assert re.search(r"^bounded +FAIL ", out, re.M) and "check-law: FAIL (bounded)" in out
    assert "skip" in out  # the runs are skipped after a failure


@pytest.mark.parametrize(
    "spec, why",
    [
        ("no_such_module_here:Law", "no module 'no_such_module_here'"),
        ("tests.test_checklaw:NoSuchLaw", "has no 'NoSuchLaw'"),
        ("tests.test_checklaw:ROOT", "not a law class"),
        ("tests.test_checklaw:", "expected package.module:Name"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(spec, why, capsys):
    assert checklaw.main([spec]) == 2
    err = capsys.readouterr().err
    assert why in err and len(err.strip().splitlines()) == 1


def test_the_cli_runs_it_and_a_module_that_fails_to_import_is_a_failed_contract(tmp_path):
    (tmp_path / "broken_law.py").write_text("import math\nraise RuntimeError('boom')\n")
    argv = [*FORMATION, "check-law", "broken_law:X", "--law-path", str(tmp_path)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1, done.stderr
    assert "importing it raised RuntimeError: boom" in done.stdout
    done = subprocess.run([*FORMATION, "check-law", "nope:X"], capture_output=True, text=True)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr


@pytest.mark.parametrize("name", ["paper", "desai", "gradient"])
def test_the_built_in_follower_laws_keep_the_contract(name):
    res = {r.check: r for r in checklaw.check(name, runs=False, examples=50)}
    assert list(res) == ["contract", "deterministic", "bounded"]
    assert all(r.ok for r in res.values()), res


def test_the_example_law_passes_without_runs():
    env = {**os.environ, "PYTHONPATH": str(EXAMPLE)}
    argv = [*FORMATION, "check-law", "law:SlotTracking", "--no-runs"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "info: e_x e_y e_theta v_r" in done.stdout


@pytest.mark.multiprocess
@pytest.mark.slow
def test_the_example_law_passes_in_real_runs_with_faults():
    """The whole check: paper-triangle and s-curve, and the fault grid (5 runs of 40 s: the
    grid's cell without faults is paper-triangle's own run)."""
    env = {**os.environ, "PYTHONPATH": str(EXAMPLE)}
    argv = [*FORMATION, "check-law", "law:SlotTracking", "--duration", "40", "--jobs", "2"]
    argv += ["--examples", "100"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    rows = [ln for ln in done.stdout.splitlines() if "  pass  " in ln]
    names = [ln.split("  ")[0] for ln in rows]
    assert names[:3] == ["contract", "deterministic", "bounded"]
    assert sum(ln.startswith(("paper-triangle ", "s-curve ", "faults ")) for ln in rows) == 6

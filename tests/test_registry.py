"""The law registry (agents.registry): names, ``package.module:Name``, entry points, the
scenario's one-line errors; the built-ins through it give the commands of the pure functions
they wrap (agents.laws.follower_step, agents.baselines, agents.trajectory.leader_step)."""

from __future__ import annotations

import dataclasses
import math
import random
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from formation.agents import baselines, builtin, registry, trajectory
from formation.agents import laws as paper_laws
from formation.agents.agent import Agent, AgentConfig, plan_from_path
from formation.agents.api import Command, Observation, PeerState, Report, Setup
from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot
from formation.world.scenario import ScenarioError, load_scenario, parse_scenario

from formation.paper.plan import set_array_key, set_table

TRIANGLE = load_scenario("paper-triangle")


@pytest.fixture
def user_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A module of laws in a folder outside the package, on sys.path for this test."""
    name = f"userlaws_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{name}.py").write_text(
        textwrap.dedent(
            """
            from formation.laws import Command

            class Still:
                def __init__(self, setup):
                    self.setup = setup

                def step(self, obs):
                    return Command(0.0, 0.0, info={"k": float(obs.k)}, mode="STILL")

            class NoStep:
                def __init__(self, setup):
                    pass

            NOT_A_LAW = 3
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


# -- the registry -------------------------------------------------------------------------------
def test_every_built_in_is_registered_under_its_name_and_role() -> None:
    assert registry.names("follower") == ["desai", "gradient", "paper"]
    assert registry.names("leader") == ["paper"]
    assert registry.resolve("paper") is builtin.PaperFollower
    assert registry.resolve("paper", "leader") is builtin.PaperLeader
    assert registry.resolve("desai") is builtin.DesaiFollower
    assert registry.resolve("gradient") is builtin.GradientFollower


def test_a_name_registered_twice_raises_naming_it() -> None:
    class Other:
        def step(self, obs):
            return Command(0.0, 0.0)

    with pytest.raises(ValueError, match=r"law 'desai' \(follower\) is registered twice"):
        registry.register("desai")(Other)
    assert registry.resolve("desai") is builtin.DesaiFollower  # untouched
    registry.register("desai")(builtin.DesaiFollower)  # the same factory again: no error


def test_unknown_names_and_roles_say_what_is_known() -> None:
    with pytest.raises(registry.LawError, match=r"no law 'pape' \(registered: desai, gradient"):
        registry.resolve("pape")
    with pytest.raises(registry.LawError, match="'desai' is a follower law, not a leader law"):
        registry.resolve("desai", "leader")
    with pytest.raises(registry.LawError, match="package.module:Name"):
        registry.resolve("a b:c")


def test_package_module_name_resolves_and_bad_references_are_one_line(user_module) -> None:
    law = registry.resolve(f"{user_module}:Still")
    assert law.__name__ == "Still"
    assert registry.resolve(f"{user_module}:Still", "leader") is law  # either role
    cases = {
        "no_such_module_xyz:Law": "module 'no_such_module_xyz' does not import",
        f"{user_module}:Missing": f"module '{user_module}' has no attribute 'Missing'",
        f"{user_module}:NoStep": "is not a law: it has no step(obs) method",
        f"{user_module}:NOT_A_LAW": "is not a law: neither a class nor a callable",
    }
    for name, msg in cases.items():
        with pytest.raises(registry.LawError, match=re.escape(msg)) as e:
            registry.resolve(name)
        assert "\n" not in str(e.value)


def test_an_installed_distribution_registers_a_name_by_entry_point(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, user_module
) -> None:
    dist = tmp_path / "mylaws_dist-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mylaws-dist\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        f"[formation.laws]\nstill = {user_module}:Still\nbroken = no_such_module_xyz:Law\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert registry.resolve("still").__name__ == "Still"
    with pytest.raises(registry.LawError, match="entry point 'broken' .* does not load"):
        registry.resolve("broken")
    law = registry.build("still", "follower", setup_of(TRIANGLE, "f1"))
    assert law.step(observation_of(TRIANGLE, "f1", 3)).info == {"k": 3.0}


def test_law_name_is_the_control_law_for_every_follower_else_the_robots_own() -> None:
    assert [registry.law_name(TRIANGLE, r.id) for r in TRIANGLE.robots] == ["paper"] * 3
    text = set_array_key(TRIANGLE.text, "robots", 1, "law", "desai", "test")
    own = parse_scenario(text, "own.toml")
    assert [registry.law_name(own, r.id) for r in own.robots] == ["paper", "desai", "paper"]
    common = parse_scenario(set_table(text, "control", {"law": "gradient"}, "test"), "c.toml")
    assert [registry.law_name(common, r.id) for r in common.robots] == [
        "paper",
        "gradient",
        "gradient",
    ]


# -- bad input at scenario load: one line naming the robot and the law, exit 2 -------------------
@pytest.mark.parametrize(
    ("where", "law", "says"),
    [
        ("robot", "no_such_module_xyz:Law", "module 'no_such_module_xyz' does not import"),
        ("robot", "formation.agents.api:Nothing", "has no attribute 'Nothing'"),
        ("robot", "formation.agents.api:INFO_MAX", "is not a law"),
        ("robot", "pape", "no law 'pape'"),
        ("control", "formation.agents.api:Setup", "is not a law: it has no step(obs)"),
    ],
)
def test_a_bad_law_is_one_line_naming_the_robot_and_the_law(
    tmp_path: Path, where: str, law: str, says: str
) -> None:
    if where == "robot":
        text = set_array_key(TRIANGLE.text, "robots", 2, "law", law, "test")
        field, robot = "robots[2].law", "f2"
    else:  # every follower's: the first one names it
        text = set_table(TRIANGLE.text, "control", {"law": law}, "test")
        field, robot = "control.law", "f1"
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, "bad.toml")
    assert str(e.value).startswith(f"bad.toml: {field}: expected a follower law, got {law!r}")
    assert f"for robot {robot}" in str(e.value) and says in str(e.value)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    r = subprocess.run(
        [sys.executable, "-m", "formation.cli", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert f"{field}: expected a follower law, got {law!r} for robot {robot}" in lines[0]


def test_the_leader_may_not_run_a_follower_only_law() -> None:
    text = set_array_key(TRIANGLE.text, "robots", 0, "law", "desai", "test")
    with pytest.raises(ScenarioError, match=r"robots\[0\]\.law: expected a leader law, got "):
        parse_scenario(text, "bad.toml")


# -- the built-ins are the pure functions they wrap --------------------------------------------
def setup_of(sc, rid: str) -> Setup:
    return Agent(AgentConfig(scenario=sc, robot=rid, run_id="t")).setup


def random_pose(rng: random.Random, span: float = 20.0) -> Pose:
    return Pose(rng.uniform(-span, span), rng.uniform(-span, span), rng.uniform(-math.pi, math.pi))


def observation_of(sc, rid: str, k: int, rng: random.Random | None = None) -> Observation:
    rng = rng or random.Random(k)
    lead = LeaderState(
        random_pose(rng, 5.0),
        rng.uniform(0.0, 1.0),
        rng.uniform(-0.3, 0.3),
        rng.choice([0.0, rng.uniform(-0.2, 0.2)]),
        k * sc.control_period,
    )
    slots = dict(sc.formation.followers)
    peers = {
        pid: PeerState(random_pose(rng), rng.uniform(0, 1), rng.uniform(-1, 1), rng.uniform(0, 12))
        for pid in sc.followers
        if pid != rid
    }
    return Observation(
        robot=rid,
        k=k,
        t=k * sc.control_period,
        T=sc.control_period,
        pose=random_pose(rng),
        limits=sc.robot(rid).limits,
        slot=slots.get(rid),
        slots=slots,
        leader=lead,
        leader_age=rng.uniform(0.0, 3.0),
        peers=peers,
        e_F=rng.choice([None, rng.uniform(0.0, 3.0)]),
    )


@pytest.mark.parametrize("form", ["pursuit", "printed"])
def test_the_paper_follower_is_follower_step_with_its_memory(form: str) -> None:
    sc = parse_scenario(set_table(TRIANGLE.text, "control", {"laws": form}, "t"), "t.toml")
    law = registry.build("paper", "follower", setup_of(sc, "f1"))
    rng = random.Random(11)
    memory, k_held = paper_laws.FollowerMemory.initial(), None
    for k in range(60):
        obs = observation_of(sc, "f1", k, rng)
        cmd = law.step(obs)
        out = paper_laws.follower_step(
            obs.pose, obs.leader, obs.slot, sc.control, obs.limits, memory, sc.control_period,
            obs.e_F, k_held,
        )  # fmt: skip
        memory, k_held = out.memory, obs.leader.curvature
        assert (cmd.v, cmd.omega, cmd.mode) == (out.twist.v, out.twist.omega, out.mode)
        assert cmd.info == {"d": out.d, "l": out.l, "e_d": out.e_d, "e_l": out.e_l}
    assert memory.aligned  # the sequence went past the alignment


def test_the_baselines_are_desai_step_and_gradient_step() -> None:
    rng = random.Random(5)
    desai = registry.build("desai", "follower", setup_of(TRIANGLE, "f1"))
    gradient = registry.build("gradient", "follower", setup_of(TRIANGLE, "f2"))
    T, lim = TRIANGLE.control_period, TRIANGLE.robot("f1").limits
    d_gains = baselines.DesaiGains(d=max(baselines.DesaiGains().d, lim.v_max * T))
    for k in range(40):
        obs = observation_of(TRIANGLE, "f1", k, rng)
        want = baselines.desai_step(obs.pose, obs.leader, obs.slot, d_gains, lim, T)
        assert desai.step(obs) == Command(want.v, want.omega, mode="DESAI")
        obs = dataclasses.replace(observation_of(TRIANGLE, "f2", k, rng), peers={
            "f1": PeerState(random_pose(rng), 0.5, 0.1, rng.choice([0.5, 9.0]))
        })  # fmt: skip
        near = {p: s.pose for p, s in obs.peers.items() if s.age <= TRIANGLE.faults.stop_after}
        want = baselines.gradient_step(
            obs.pose, "f2", obs.leader, near, obs.slots, "leader", baselines.GradientGains(),
            lim, T,
        )  # fmt: skip
        assert gradient.step(obs) == Command(want.v, want.omega, mode="GRADIENT")


def test_the_paper_leader_is_leader_step_with_the_group_speed() -> None:
    sc = TRIANGLE
    setup = setup_of(sc, "leader")
    law = registry.build("paper", "leader", setup)
    plan = plan_from_path(trajectory, sc.path, sc.robot("leader").start)
    params = trajectory.LeaderParams(v_p_max=sc.path.v_max)
    gp = trajectory.GroupParams(
        stale_after=sc.faults.stale_after, stop_after=sc.faults.slow_after, e_2=sc.control.e_2
    )
    memory, e_prev = trajectory.LeaderMemory.initial(), None
    rng = random.Random(3)
    pose = sc.robot("leader").start
    for k in range(80):
        t = k * sc.control_period
        calm = k < 40  # reports that let it go, then any
        reports = {
            fid: Report(0.5, "OTR", "ok", 9.0) if calm else
            Report(rng.uniform(0, 10), rng.choice(["OTR", "SDR", "STOP"]),
                   rng.choice(["ok", "stale", "slow"]), rng.choice([None, 9.0]))
            for fid in sc.followers if calm or rng.random() < 0.8
        }  # fmt: skip
        peers = {f: PeerState(random_pose(rng), rng.uniform(0, 1), 0.0, 0.5) for f in sc.followers}
        e_F = rng.choice([None, rng.uniform(0, 2)])
        obs = Observation(
            "leader", k, t, sc.control_period, pose, setup.limits, None, sc.formation.followers,
            None, None, peers, e_F, reports,
        )  # fmt: skip
        cmd = law.step(obs)
        members = {
            fid: trajectory.MemberView(
                slot, sc.robot(fid).limits,
                t if fid not in reports else reports[fid].age,
                reports[fid].degraded if fid in reports else "ok",
                reports[fid].mode if fid in reports else "WAIT",
                0.0 if fid not in reports or reports[fid].l is None
                else reports[fid].l - slot.l_q,
                peers[fid].v,
            )
            for fid, slot in sc.formation.followers.items()
        }  # fmt: skip

        def group(k_p, v_hat, members=members, e_F=e_F, e_prev=e_prev):
            return trajectory.group_speed(k_p, v_hat, setup.limits, members, e_F, e_prev, gp)

        outer = max(abs(s.d_q) for s in sc.formation.followers.values())
        out = trajectory.leader_step(
            plan, pose, memory, setup.limits, sc.control_period, outer, params, group
        )
        memory, e_prev = out.memory, e_F
        assert (cmd.v, cmd.omega, cmd.curvature) == (out.twist.v, out.twist.omega, out.curvature)
        assert cmd.info == {"s": out.memory.s} and cmd.mode == "LEAD"
        assert (cmd.group.v_cap, cmd.group.reason) == (out.group.v_cap, out.group.reason)
        x, y = pose.x, pose.y
        pose = Pose(x + cmd.v * math.cos(pose.yaw), y + cmd.v * math.sin(pose.yaw), pose.yaw)
    assert memory.s > 5.0  # it went along its plan


def test_gains_and_limits_of_the_setup_are_the_scenarios() -> None:
    s = setup_of(TRIANGLE, "f1")
    assert s.gains == Gains() and s.limits == Limits() and s.plan is None
    assert s.limits_of.keys() == {"leader", "f1", "f2"} and s.stop_after == 8.0
    assert setup_of(TRIANGLE, "leader").plan is not None
    assert isinstance(TRIANGLE.formation.followers["f1"], Slot)

"""formation check-law: does a follower law keep the law contract, and does it work?

A conformance check in the spirit of PettingZoo's ``api_test``, for a law written against
:mod:`formation.laws` (agents/api.py: ``Name(setup) -> law``, ``law.step(obs) -> Command``):

- contract: the name resolves as the robots resolve it (the registry), builds from a
  :class:`Setup`, and ``step`` returns a :class:`Command` that the system's own check takes
  (finite v and omega, a mode and info it can log) for a first tick with the leader ahead;
- deterministic: two instances built from the same Setup, stepped alternately along the same
  closed loop (a leader on arcs, the follower moved by its own commands), give the same
  commands bit for bit (no clock, no unseeded random numbers, no state shared between robots);
- bounded: for random observations (hypothesis, seeded and derandomized: the same examples
  every time), every command is finite and within the robot's wheel limits
  (``|v| + |omega| b / 2 <= v_wheel_max``, Limits) and its info finite;
- the built-in scenarios (paper-triangle, s-curve), real runs with the law on every follower:
  converged into the band e_2 and still in it at the end, no collision;
- a fault grid on paper-triangle, loss 0/0.1 x latency 0/0.3 s: the same.

The runs are ``formation run`` itself (through :mod:`formation.api`); the robots import the law
as this command does: from the current folder, ``--law-path`` and PYTHONPATH, or an installed
package. Prints a table; exit 0 when every check holds, 1 otherwise (the runs are skipped once
a check without runs failed), 2 for bad input (no such module or name).

example: PYTHONPATH=examples/my_law formation check-law law:SlotTracking
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from formation.agents.api import Command, FollowerLaw, Observation, PeerState, Setup
from formation.agents.core import Gains, LeaderState, Limits, Pose, Slot
from formation.agents.geometry import integrate_unicycle
from formation.agents.guard import command_fault

SCENARIOS = ("paper-triangle", "s-curve")
GRID = tuple((loss, lat) for loss in (0.0, 0.1) for lat in (0.0, 0.3))  # (loss, latency [s])
DURATION = 60.0  # [s] simulated, per run: the paper's law is in its band by 25 s on both
LOOP_TICKS = 120  # ticks of the determinism check's closed loop
EXAMPLES = 200  # hypothesis examples of the bounded check
TOL = 1e-9  # relative slack of the wheel limit (rounding of a saturation)


class BadInput(Exception):
    """The spec names no law: one line, exit 2."""


@dataclass(frozen=True, slots=True)
class Result:
    check: str
    ok: bool | None  # None: skipped
    detail: str


# -- finding the law ----------------------------------------------------------------------
def resolve(spec: str) -> Callable[[Setup], Any]:
    """The follower law factory ``spec`` names, as the robots resolve it
    (:func:`formation.agents.registry.resolve`): a registered name, an entry point or
    ``package.module:Name``. BadInput when there is no such module or name, or it is not a law;
    any other error of the module's import goes up (the contract check reports it)."""
    from formation.agents import registry

    mod_name, sep, attr = spec.partition(":")
    if not sep:
        try:
            return registry.resolve(spec, "follower")
        except registry.LawError as e:
            raise BadInput(f"law {spec!r}: {e}") from None
    if not mod_name or not attr:
        raise BadInput(f"law {spec!r}: expected package.module:Name")
    try:
        module = importlib.import_module(mod_name)
    except ModuleNotFoundError as e:
        if e.name is not None and (mod_name == e.name or mod_name.startswith(f"{e.name}.")):
            raise BadInput(
                f"law {spec!r}: no module {e.name!r} (is its folder on PYTHONPATH or --law-path?)"
            ) from None
        raise
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise BadInput(f"law {spec!r}: module {mod_name!r} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise BadInput(f"law {spec!r}: {attr!r} is a {type(obj).__name__}, not a law class")
    try:  # what the robots' processes accept as a law
        return registry.resolve(spec, "follower")
    except registry.LawError as e:
        raise BadInput(f"law {spec!r}: {e}") from None


# -- what the in-process checks feed the law ----------------------------------------------
def base_setup(seed: int, T: float = 1.0, limits: Limits | None = None) -> Setup:
    """f1 of paper-triangle: the Setup a follower gets in a run of it."""
    lim = limits or Limits()
    return Setup(
        robot="f1",
        role="follower",
        leader="leader",
        T=T,
        limits=lim,
        gains=Gains(),
        seed=seed,
        limits_of={"leader": lim, "f1": lim, "f2": lim},
    )


SLOTS = {"f1": Slot(d_q=2.0, l_q=4.0), "f2": Slot(d_q=-2.0, l_q=4.0)}


def _obs(setup: Setup, k: int, pose: Pose, leader: LeaderState, **kw: Any) -> Observation:
    return Observation(
        robot=setup.robot,
        k=k,
        t=k * setup.T,
        T=setup.T,
        pose=pose,
        limits=setup.limits,
        slot=SLOTS.get(setup.robot, Slot(2.0, 4.0)),
        slots=SLOTS,
        leader=leader,
        leader_age=kw.pop("leader_age", 0.0),
        peers=kw.pop("peers", {}),
        **kw,
    )


def _wheel_peak(cmd: Command, limits: Limits) -> float:
    return abs(cmd.v) + 0.5 * abs(cmd.omega) * limits.wheel_base


def command_problem(cmd: Any, limits: Limits) -> str | None:
    """Why ``cmd`` breaks the contract (None: it keeps it): what the system's own check of a
    command refuses in a run (:func:`formation.agents.guard.command_fault`: finite numbers, a
    mode and info it can log), and wheels past the robot's limit."""
    why = command_fault(cmd)
    if why is not None:
        return why
    peak = _wheel_peak(cmd, limits)
    if peak > limits.v_wheel_max * (1.0 + TOL):
        return (
            f"v = {cmd.v:.4g} m/s, omega = {cmd.omega:.4g} rad/s: a wheel at {peak:.4g} m/s "
            f"> v_wheel_max {limits.v_wheel_max:g} m/s"
        )
    return None


def check_contract(factory: Callable[[Setup], Any], seed: int) -> Result:
    name = "contract"
    setup = base_setup(seed)
    try:
        law = factory(setup)
    except Exception as e:
        return Result(name, False, f"building it from a Setup raised {type(e).__name__}: {e}")
    if not isinstance(law, FollowerLaw):
        return Result(name, False, f"{type(law).__name__} has no step(obs) method")
    leader = LeaderState(Pose(0.0, 0.0, 0.0), 0.5, 0.0, 0.0, 0.0)
    try:
        cmd = law.step(_obs(setup, 0, Pose(-3.5, -2.0, 0.0), leader))
    except Exception as e:
        return Result(name, False, f"step raised {type(e).__name__}: {e}")
    why = command_problem(cmd, setup.limits)
    if why is not None:
        return Result(name, False, f"first tick, the leader ahead: {why}")
    keys = " ".join(cmd.info) or "none"
    return Result(name, True, f"{type(law).__name__}(Setup).step -> Command; info: {keys}")


def _loop(seed: int, ticks: int) -> list[tuple[float, float]]:
    """The leader's (v, omega) per tick of the closed loop: arcs left and right with straights
    between, from a seed (so that two seeds give two loops)."""
    import random

    rnd = random.Random(seed)
    out: list[tuple[float, float]] = []
    while len(out) < ticks:
        v = rnd.uniform(0.4, 0.9)
        k = rnd.choice((0.0, 1 / 12, -1 / 12, 1 / 15, -1 / 15))
        out += [(v, v * k)] * rnd.randint(10, 30)
    return out[:ticks]


def check_deterministic(factory: Callable[[Setup], Any], seed: int, ticks: int) -> Result:
    name = "deterministic"
    setup = base_setup(seed)
    try:
        a, b = factory(setup), factory(setup)
    except Exception as e:
        return Result(name, False, f"building it raised {type(e).__name__}: {e}")
    leader = Pose(0.0, 0.0, 0.0)
    ego = Pose(-3.5, -2.0, 0.3)
    peer = PeerState(Pose(-3.5, 2.0, 0.0), 0.0, 0.0, 0.0)
    for k, (vl, wl) in enumerate(_loop(seed, ticks)):
        ls = LeaderState(leader, vl, wl, wl / vl, k * setup.T)
        obs = _obs(setup, k, ego, ls, peers={"f2": peer})
        try:
            ca, cb = a.step(obs), b.step(obs)  # alternately: state shared between them shows
        except Exception as e:
            return Result(name, False, f"tick {k}: step raised {type(e).__name__}: {e}")
        why = command_problem(ca, setup.limits)
        if why is not None:
            return Result(name, False, f"tick {k} of the closed loop: {why}")
        if (ca.v, ca.omega, ca.mode, dict(ca.info)) != (cb.v, cb.omega, cb.mode, dict(cb.info)):
            return Result(
                name,
                False,
                f"tick {k}: two instances from the same Setup gave v = {ca.v!r} / {cb.v!r}, "
                f"omega = {ca.omega!r} / {cb.omega!r} for the same observation",
            )
        ego = Pose(*integrate_unicycle(ego, ca.v, ca.omega, setup.T))
        leader = Pose(*integrate_unicycle(leader, vl, wl, setup.T))
    return Result(name, True, f"2 instances x {ticks} ticks of a closed loop: equal commands")


def check_bounded(factory: Callable[[Setup], Any], seed: int, examples: int) -> Result:
    name = "bounded"
    try:
        from hypothesis import HealthCheck, Phase, given, settings
        from hypothesis import strategies as st
    except ImportError:
        return Result(name, False, "hypothesis is missing: pip install 'formation-zenoh[api]'")

    finite = {"allow_nan": False, "allow_infinity": False}
    angle = st.floats(-math.pi, math.pi, exclude_max=True, **finite)

    def pose_near(r: float):
        return st.builds(Pose, st.floats(-r, r, **finite), st.floats(-r, r, **finite), angle)

    @st.composite
    def leader_state(draw, limits: Limits):
        v = draw(st.floats(0.0, limits.v_max, **finite))
        omega = draw(st.floats(-1.0, 1.0, **finite))
        curvature = omega / v if v > 1e-3 else 0.0
        return LeaderState(draw(pose_near(30.0)), v, omega, curvature, 0.0)

    @st.composite
    def case(draw):
        limits = Limits(
            wheel_base=draw(st.floats(0.2, 0.8, **finite)),
            v_wheel_max=draw(st.floats(0.3, 2.0, **finite)),
        )
        T = draw(st.sampled_from((0.1, 0.2, 0.5, 1.0)))
        steps = []
        for _ in range(draw(st.integers(1, 4))):
            d_q = draw(st.floats(-4.0, 4.0, **finite))
            slot = Slot(d_q=d_q, l_q=abs(d_q) + draw(st.floats(0.5, 6.0, **finite)))
            peers = draw(
                st.dictionaries(
                    st.just("f2"),
                    st.builds(
                        PeerState,
                        pose_near(30.0),
                        st.floats(-2.0, 2.0, **finite),
                        st.floats(-5.0, 5.0, **finite),
                        st.floats(0.0, 5.0, **finite),
                    ),
                    max_size=1,
                )
            )
            steps.append(
                dict(
                    pose=draw(pose_near(30.0)),
                    slot=slot,
                    leader=draw(leader_state(limits)),
                    leader_age=draw(st.floats(0.0, 5.0, **finite)),
                    peers=peers,
                    e_F=draw(st.none() | st.floats(0.0, 30.0, **finite)),
                )
            )
        return limits, T, steps

    failure: list[str] = []

    @settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        phases=(Phase.explicit, Phase.generate),  # the first failure found, not shrunk: fast
    )
    @given(case())
    def prop(c) -> None:
        limits, T, steps = c
        setup = base_setup(seed, T, limits)
        law = factory(setup)
        for k, s in enumerate(steps):
            ls = replace(s["leader"], t=k * T)
            obs = Observation(
                robot="f1",
                k=k,
                t=k * T,
                T=T,
                pose=s["pose"],
                limits=limits,
                slot=s["slot"],
                slots={**SLOTS, "f1": s["slot"]},
                leader=ls,
                leader_age=s["leader_age"],
                peers=s["peers"],
                e_F=s["e_F"],
            )
            try:
                cmd = law.step(obs)
            except Exception as e:
                why = f"step raised {type(e).__name__}: {e}"
            else:
                why = command_problem(cmd, limits)
            if why is not None:
                failure[:] = [f"{why} (tick {k}; {_show(obs)})"]
                raise AssertionError(why)

    try:
        prop()
    except AssertionError:
        return Result(name, False, failure[0] if failure else "a command broke the contract")
    except Exception as e:  # the factory itself raised on some Setup
        return Result(name, False, f"{type(e).__name__}: {e}")
    return Result(
        name, True, f"{examples} random observation sequences: finite, wheels within limits"
    )


def _show(obs: Observation) -> str:
    p = obs.pose
    text = f"pose ({p.x:.3g}, {p.y:.3g}, {p.yaw:.3g})"
    lp = obs.leader.pose
    text += (
        f", leader ({lp.x:.3g}, {lp.y:.3g}, {lp.yaw:.3g}) v {obs.leader.v:.3g} "
        f"omega {obs.leader.omega:.3g} age {obs.leader_age:.3g}"
    )
    if obs.slot is not None:
        text += f", slot d_q {obs.slot.d_q:.3g} l_q {obs.slot.l_q:.3g}"
    return text + f", T {obs.T:g}, wheels <= {obs.limits.v_wheel_max:.3g} m/s"


# -- the real runs ------------------------------------------------------------------------
def law_fields(scenario: str, spec: str) -> dict[str, str]:
    """``--set`` fields that give every follower of ``scenario`` the law ``spec``."""
    from formation.world.scenario import load_scenario

    sc = load_scenario(scenario)
    return {f"robots.{r.id}.law": spec for r in sc.robots if r.role == "follower"}


def judge(summary: Mapping[str, Any]) -> tuple[bool, str]:
    """Whether a run's summary shows the formation held (converged, in its band at the end,
    no collision), and its figures in one line."""
    band = summary.get("band")
    ttc = summary.get("time_to_converge")
    final = summary.get("final_e_F")
    dmin = summary.get("min_spacing")
    hits = summary.get("collisions") or 0
    ok = ttc is not None and final is not None and band is not None and final <= band
    ok = ok and hits == 0
    when = "never" if ttc is None else f"{ttc:.1f} s"
    text = (
        f"in band {band:g} m: {when}, final e(F) {_m(final)}, min spacing {_m(dmin)}, "
        f"collisions {hits}"
    )
    return ok, text


def _m(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f} m"


def run_check(
    label: str,
    scenario: str,
    spec: str,
    seed: int,
    duration: float,
    faults: dict,
    env: dict,
    out: Path | None = None,
) -> Result:
    """One real run with ``spec`` on every follower, judged; kept in ``out/<label>`` when
    ``out`` is given, else in a temporary folder removed after."""
    if out is None:
        with tempfile.TemporaryDirectory(prefix="formation-check-law-") as tmp:
            return run_check(label, scenario, spec, seed, duration, faults, env, Path(tmp))
    from formation import api

    folder = out / re.sub(r"[^A-Za-z0-9.-]+", "-", label)
    try:
        r = api.run(
            scenario,
            seed=seed,
            duration=duration,
            faults=faults,
            set=law_fields(scenario, spec),
            env=env,
            out=folder,
        )
    except api.RunError as e:
        return Result(label, False, "the run failed: " + str(e).split(": ", 1)[-1])
    except ValueError as e:
        return Result(label, False, f"the run refused its input: {e}")
    ok, text = judge(r.summary)
    return Result(label, ok, text)


# -- the command --------------------------------------------------------------------------
def parser() -> argparse.ArgumentParser:
    doc = __doc__ or ""
    p = argparse.ArgumentParser(
        prog="formation check-law",
        description=doc.split("\n\n", 1)[0],
        epilog=doc.rsplit("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("law", help="package.module:Name (a FollowerLaw factory), or a built-in name")
    p.add_argument(
        "--law-path",
        action="append",
        default=[],
        metavar="DIR",
        help="a folder to import the law from (repeatable; the runs get it on PYTHONPATH)",
    )
    p.add_argument("--seed", type=int, default=1, help="seed of every check (default %(default)s)")
    p.add_argument(
        "--duration",
        type=float,
        default=DURATION,
        help="simulated seconds per run (default %(default)g)",
    )
    p.add_argument(
        "--examples",
        type=int,
        default=EXAMPLES,
        help="hypothesis examples of the bounded check (default %(default)s)",
    )
    p.add_argument(
        "--no-runs", action="store_true", help="only the checks without runs (no scenario, no grid)"
    )
    p.add_argument("--jobs", type=int, default=1, help="runs at a time (default %(default)s)")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="keep each run's folder in DIR/<check> (default: temporary, removed after)",
    )
    return p


def format_table(spec: str, results: list[Result]) -> str:
    w = max(len(r.check) for r in results)
    lines = [f"check-law {spec}", f"{'check':<{w}}  result  detail", "-" * (w + 40)]
    for r in results:
        word = "skip" if r.ok is None else ("pass" if r.ok else "FAIL")
        lines.append(f"{r.check:<{w}}  {word:<6}  {r.detail}")
    return "\n".join(lines)


def check(
    spec: str,
    *,
    seed: int = 1,
    duration: float = DURATION,
    examples: int = EXAMPLES,
    runs: bool = True,
    jobs: int = 1,
    env: Mapping[str, str] | None = None,
    out: Path | None = None,
) -> list[Result]:
    """Every check of ``spec``; raises BadInput when it names no law."""
    try:
        factory = resolve(spec)
    except BadInput:
        raise
    except Exception as e:  # the module is there but fails to import
        return [Result("contract", False, f"importing it raised {type(e).__name__}: {e}")]
    results = [check_contract(factory, seed)]
    if results[0].ok:
        results.append(check_deterministic(factory, seed, LOOP_TICKS))
        results.append(check_bounded(factory, seed, examples))
    cells = [(sc, sc, {}) for sc in SCENARIOS]
    cells += [
        (
            f"faults loss {loss:g} latency {lat:g} s",
            "paper-triangle",
            {"loss": loss, "latency": lat},
        )
        for loss, lat in GRID
    ]
    if not runs:
        return results
    if not all(r.ok for r in results):
        return results + [
            Result(label, None, "skipped: a check above failed") for label, *_ in cells
        ]
    # a cell without faults is the scenario's own run (the same seed): run once, said twice
    key = {label: (sc, tuple((k, v) for k, v in f.items() if v)) for label, sc, f in cells}
    first = {}
    for label in key:
        first.setdefault(key[label], label)
    with ThreadPoolExecutor(max(1, jobs)) as pool:
        futures = {
            label: pool.submit(run_check, label, sc, spec, seed, duration, f, dict(env or {}), out)
            for label, sc, f in cells
            if first[key[label]] == label
        }
        for label in key:
            r = futures[first[key[label]]].result()
            results.append(Result(label, r.ok, r.detail))
    return results


def main(argv: list[str]) -> int:
    p = parser()
    ns = p.parse_args(argv)
    for name, v in (("--duration", ns.duration), ("--examples", ns.examples), ("--jobs", ns.jobs)):
        if not v > 0:
            print(f"formation check-law: error: {name}: expected > 0, got {v}", file=sys.stderr)
            return 2
    paths = [os.path.abspath(d) for d in ns.law_path]
    for d in paths:
        if not Path(d).is_dir():
            print(f"formation check-law: error: --law-path {d}: no such folder", file=sys.stderr)
            return 2
    # the robots' processes (python -m) import from their current folder, as this does
    sys.path[:0] = [d for d in (*paths, os.getcwd()) if d not in sys.path]
    env = {}
    if paths:
        env["PYTHONPATH"] = os.pathsep.join([*paths, *filter(None, [os.environ.get("PYTHONPATH")])])
    t0 = time.monotonic()
    try:
        results = check(
            ns.law,
            seed=ns.seed,
            duration=ns.duration,
            examples=ns.examples,
            runs=not ns.no_runs,
            jobs=ns.jobs,
            env=env,
            out=None if ns.out is None else Path(ns.out),
        )
    except BadInput as e:
        print(f"formation check-law: error: {e}", file=sys.stderr)
        return 2
    print(format_table(ns.law, results))
    failed = [r.check for r in results if r.ok is False]
    took = time.monotonic() - t0
    if failed:
        print(f"check-law: FAIL ({', '.join(failed)}) in {took:.0f} s")
        return 1
    print(f"check-law: every check holds ({took:.0f} s)")
    return 0

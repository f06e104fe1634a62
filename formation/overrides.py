"""The scenario overrides that ``formation run`` takes and hands on to the processes it starts.

The fault and duration flags, parsed into a scenario (``load_with_overrides``) and written back
as arguments for a child process (``override_argv``), so the launcher and the command share one
definition of them.
"""

from __future__ import annotations

import argparse


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


# -- scenario overrides shared by `run` and the processes it starts -------------------------
def add_override_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario overrides")
    g.add_argument("--seed", type=int, help="random seed of the run (default: the scenario's)")
    g.add_argument("--duration", type=float, help="simulated duration [s]")
    g.add_argument("--latency", type=float, help="fixed latency on every agent link [s]")
    g.add_argument("--jitter", type=float, help="uniform jitter on every agent link [s]")
    g.add_argument("--loss", type=float, help="Bernoulli loss probability on every agent link")
    g.add_argument(
        "--burst", metavar="P_GB,P_BG", help="Gilbert-Elliott burst loss transition probabilities"
    )
    g.add_argument(
        "--partition",
        action="append",
        default=[],
        metavar="SPEC",
        help="cut links in a time window, e.g. leader@60-70 (repeatable)",
    )
    g.add_argument("--corrupt", type=float, help="probability a message's bytes are corrupted")
    g.add_argument(
        "--kill",
        action="append",
        default=[],
        metavar="ROBOT@T[-T2]",
        help="SIGKILL a robot's process at sim time T, restart it at T2 (repeatable)",
    )
    g.add_argument(
        "--freeze",
        action="append",
        default=[],
        metavar="ROBOT@T-T2",
        help="SIGSTOP a robot's process at sim time T, SIGCONT at T2 (repeatable)",
    )
    g.add_argument(
        "--no-compensation",
        action="store_true",
        help="followers do not predict the leader state forward by its age",
    )


def override_argv(ns: argparse.Namespace) -> list[str]:
    """The override flags of ``ns`` as arguments for a child process."""
    out: list[str] = []
    for name in ("seed", "duration", "latency", "jitter", "loss", "burst", "corrupt"):
        val = getattr(ns, name, None)
        if val is not None:
            out += [f"--{name}", str(val)]
    for flag in ("partition", "kill", "freeze"):
        for spec in getattr(ns, flag, []) or []:
            out += [f"--{flag}", spec]
    if getattr(ns, "no_compensation", False):
        out.append("--no-compensation")
    return out


def parse_process_fault(text: str, kind: str):
    """``ROBOT@T`` or ``ROBOT@T-T2`` -> ProcessFault (``--kill``, ``--freeze``)."""
    from protocol.faults import ProcessFault

    form = f"--{kind} {text!r}: expected ROBOT@T or ROBOT@T-T2 (simulated seconds)"
    robot, sep, window = text.partition("@")
    if not sep or not robot:
        raise ValueError(form)
    times = window.split("-")
    try:
        at = float(times[0])
        until = float(times[1]) if len(times) == 2 else None
    except ValueError:
        raise ValueError(form) from None
    if len(times) > 2 or (kind == "freeze" and until is None):
        raise ValueError(form)
    try:
        return ProcessFault(robot=robot, kind=kind, at=at, until=until)
    except ValueError as e:
        raise ValueError(f"--{kind} {text!r}: {e}") from None


def load_with_overrides(name: str, ns: argparse.Namespace):
    """Load a scenario (built-in name or TOML path) and apply the command-line overrides."""
    import dataclasses

    from protocol import faults as pf
    from world.scenario import ScenarioError, load_scenario, with_overrides

    try:
        sc = load_scenario(name)
    except ScenarioError as e:
        raise CliError(str(e)) from None
    changes: dict = {}
    if ns.seed is not None:
        changes["seed"] = ns.seed
    if ns.duration is not None:
        if not ns.duration > 0:
            raise CliError(f"--duration: expected a positive number of seconds, got {ns.duration}")
        changes["duration"] = ns.duration
    fcfg = sc.faults
    try:
        burst = None
        if ns.burst is not None:
            parts = ns.burst.split(",")
            if len(parts) != 2:
                raise ValueError(f"--burst: expected P_GB,P_BG, got {ns.burst!r}")
            burst = (float(parts[0]), float(parts[1]))
        if any(v is not None for v in (ns.latency, ns.jitter, ns.loss)) or burst is not None:
            link = pf.link_fault_from_flags(
                ns.latency or 0.0, ns.jitter or 0.0, ns.loss or 0.0, burst
            )
            fcfg = dataclasses.replace(fcfg, links=fcfg.links + (link,))
        if ns.partition:
            parts = tuple(pf.parse_partition(s) for s in ns.partition)
            fcfg = dataclasses.replace(fcfg, partitions=fcfg.partitions + parts)
        if ns.corrupt is not None:
            fcfg = dataclasses.replace(fcfg, links=fcfg.links + (pf.LinkFault(corrupt=ns.corrupt),))
        procs = tuple(parse_process_fault(x, "kill") for x in ns.kill)
        procs += tuple(parse_process_fault(x, "freeze") for x in ns.freeze)
        ids = {r.id for r in sc.robots}
        for f in procs:
            if f.robot not in ids:
                raise ValueError(f"--{f.kind} {f.robot}: no such robot ({', '.join(sorted(ids))})")
        if procs:
            fcfg = dataclasses.replace(fcfg, processes=fcfg.processes + procs)
    except ValueError as e:
        raise CliError(str(e)) from None
    if ns.no_compensation:
        fcfg = dataclasses.replace(fcfg, compensation=False)
    if fcfg is not sc.faults:
        changes["faults"] = fcfg
    if changes:
        try:
            sc = with_overrides(sc, **changes)
        except (ScenarioError, ValueError) as e:
            raise CliError(str(e)) from None
    return sc

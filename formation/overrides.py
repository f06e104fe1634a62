"""The scenario overrides that ``formation run`` takes and hands on to the processes it starts.

The fault and duration flags, parsed into a scenario (``load_with_overrides``) and written back
as arguments for a child process (``override_argv``), so the launcher and the command share one
definition of them.
"""

from __future__ import annotations

import argparse
import math

SEED_MAX = 2**63 - 1  # a seed any 64-bit reader of the log's metadata can hold


class CliError(Exception):
    """A user error: printed as one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``<prog>: error: <message>``, exit 2
    (argparse's own prints the usage first; the usage is one ``--help`` away)."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and example epilogs keep their lines; defaults are shown where a flag's help
    does not already say its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" not in text
            and action.default not in (None, False, [], argparse.SUPPRESS)
            and action.option_strings
        ):
            text += " (default %(default)s)"
        return text


# -- flag types: each names what is allowed (argparse adds "argument --flag: ") --------------
def _number(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return x


def positive(text: str) -> float:
    """A finite number > 0 (seconds, factors)."""
    x = _number(text)
    if not x > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return x


def non_negative(text: str) -> float:
    """A finite number >= 0 (latencies, jitters)."""
    x = _number(text)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return x


def probability(text: str) -> float:
    """A probability in [0, 1]."""
    x = _number(text)
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}")
    return x


def seed(text: str) -> int:
    """An integer seed in [0, SEED_MAX]."""
    try:
        x = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= x <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**63 - 1], got {text!r}")
    return x


def burst_spec(text: str) -> str:
    """``P_GB,P_BG``: two probabilities (kept as text: it is handed on to the processes)."""
    parts = text.split(",")
    form = f"expected two probabilities P_GB,P_BG in [0, 1], e.g. 0.006,0.05, got {text!r}"
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(form)
    for part in parts:
        try:
            x = float(part)
        except ValueError:
            raise argparse.ArgumentTypeError(form) from None
        if not 0.0 <= x <= 1.0:
            raise argparse.ArgumentTypeError(form)
    return text


def partition_spec(text: str) -> str:
    """``TARGETS@START-END`` (robot ids are checked against the scenario at load)."""
    from formation.agents.faults import parse_partition

    try:
        parse_partition(text)
    except ValueError as e:
        reason = str(e).removeprefix(f"partition {text!r}: ")
        raise argparse.ArgumentTypeError(f"{text!r}: {reason}") from None
    return text


def _process_spec(kind: str):
    def check(text: str) -> str:
        try:
            _process_fault(text, kind)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{text!r}: {e}") from None
        return text

    check.__name__ = f"{kind}_spec"  # argparse names the type in some messages
    return check


# -- scenario overrides shared by `run` and the processes it starts -------------------------
def add_override_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario overrides (default: the scenario's own)")
    g.add_argument(
        "--seed",
        type=seed,
        help="random seed of the run, an integer in [0, 2**63 - 1] (default: the scenario's)",
    )
    g.add_argument(
        "--duration",
        type=positive,
        metavar="S",
        help="simulated duration [s] (default: the scenario's)",
    )
    g.add_argument(
        "--latency",
        type=non_negative,
        metavar="S",
        help="fixed latency on every agent link [s] (default: none)",
    )
    g.add_argument(
        "--jitter",
        type=non_negative,
        metavar="S",
        help="uniform jitter U(0, S) on every agent link [s] (default: none)",
    )
    g.add_argument(
        "--loss",
        type=probability,
        metavar="P",
        help="Bernoulli loss probability in [0, 1] on every agent link (default: none)",
    )
    g.add_argument(
        "--burst",
        type=burst_spec,
        metavar="P_GB,P_BG",
        help="Gilbert-Elliott burst loss: good->bad and bad->good transition probabilities, "
        "e.g. 0.006,0.05 (default: none)",
    )
    g.add_argument(
        "--partition",
        action="append",
        default=[],
        type=partition_spec,
        metavar="SPEC",
        help="cut links in a simulated time window: ROBOTS@T-T2 or SRC->DST@T-T2, e.g. "
        "leader@60-70 (repeatable; default: none)",
    )
    g.add_argument(
        "--corrupt",
        type=probability,
        metavar="P",
        help="probability in [0, 1] that a message's bytes are corrupted (default: none)",
    )
    g.add_argument(
        "--kill",
        action="append",
        default=[],
        type=_process_spec("kill"),
        metavar="ROBOT@T[-T2]",
        help="SIGKILL a robot's process at sim time T, restart it at T2 (repeatable; "
        "default: none)",
    )
    g.add_argument(
        "--freeze",
        action="append",
        default=[],
        type=_process_spec("freeze"),
        metavar="ROBOT@T-T2",
        help="SIGSTOP a robot's process at sim time T, SIGCONT at T2 (repeatable; default: none)",
    )
    g.add_argument(
        "--no-compensation",
        action="store_true",
        help="followers do not predict the leader state forward by its age (default: they do)",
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


def _process_fault(text: str, kind: str):
    """``ROBOT@T`` or ``ROBOT@T-T2`` -> ProcessFault; ValueError says what is wrong, in the
    flag's terms."""
    from formation.agents.faults import ProcessFault

    form = (
        "expected ROBOT@T-T2 (simulated seconds, T2 > T)"
        if kind == "freeze"
        else "expected ROBOT@T or ROBOT@T-T2 (simulated seconds, T2 > T)"
    )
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
    if not math.isfinite(at) or (until is not None and not math.isfinite(until)):
        raise ValueError(f"times must be finite; {form}")
    verb = {"kill": ("kill", "restart"), "freeze": ("freeze", "resume")}[kind]
    if until is not None and not until > at:
        raise ValueError(
            f"the {verb[1]} time T2 = {until:g} s must be after the {verb[0]} time T = {at:g} s"
        )
    try:
        return ProcessFault(robot=robot, kind=kind, at=at, until=until)
    except ValueError as e:
        raise ValueError(f"{e}; {form}") from None


def parse_process_fault(text: str, kind: str):
    """``ROBOT@T`` or ``ROBOT@T-T2`` -> ProcessFault (``--kill``, ``--freeze``)."""
    try:
        return _process_fault(text, kind)
    except ValueError as e:
        raise ValueError(f"--{kind} {text!r}: {e}") from None


def load_with_overrides(name: str, ns: argparse.Namespace):
    """Load a scenario (built-in name or TOML path) and apply the command-line overrides.

    Errors raise :class:`CliError` in the terms of the flag that caused them (``--kill``,
    ``--partition``, ...), or of the scenario file's field."""
    import dataclasses

    from formation.agents import faults as pf
    from formation.world.scenario import ScenarioError, load_scenario, with_overrides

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
    ids = [r.id for r in sc.robots]
    known = f"the robots of {sc.name}: {', '.join(ids)}"
    try:
        burst = None
        if ns.burst is not None:
            burst = pf.parse_burst(ns.burst)
        if any(v is not None for v in (ns.latency, ns.jitter, ns.loss)) or burst is not None:
            link = pf.link_fault_from_flags(
                ns.latency or 0.0, ns.jitter or 0.0, ns.loss or 0.0, burst
            )
            fcfg = dataclasses.replace(fcfg, links=fcfg.links + (link,))
        parts = []
        for spec in ns.partition:
            part = pf.parse_partition(spec)
            ends = [e for pat in part.links for e in pat.split("->")]
            for rid in (*part.isolate, *(e.strip() for e in ends if not set(e) & set("*?["))):
                if rid not in ids:
                    raise ValueError(f"--partition {spec!r}: no robot {rid!r} ({known})")
            parts.append(part)
        if parts:
            fcfg = dataclasses.replace(fcfg, partitions=fcfg.partitions + tuple(parts))
        if ns.corrupt is not None:
            fcfg = dataclasses.replace(fcfg, links=fcfg.links + (pf.LinkFault(corrupt=ns.corrupt),))
        procs = tuple(parse_process_fault(x, "kill") for x in ns.kill)
        procs += tuple(parse_process_fault(x, "freeze") for x in ns.freeze)
        for f in procs:
            if f.robot not in ids:
                spec = next(x for x in getattr(ns, f.kind) if x.startswith(f"{f.robot}@"))
                raise ValueError(f"--{f.kind} {spec!r}: no robot {f.robot!r} ({known})")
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
        except ScenarioError as e:
            raise CliError(f"{_culprit(e, ns)}: {e}") from None
        except ValueError as e:
            raise CliError(str(e)) from None
    return sc


def _culprit(e, ns: argparse.Namespace) -> str:
    """The flag(s) behind a scenario error raised once the overrides were applied."""
    if ns.duration is not None and (e.path == "duration" or "duration" in e.expected):
        return f"--duration {ns.duration:g}"
    if ns.seed is not None and e.path == "seed":
        return f"--seed {ns.seed}"
    given = [f"--{k}" for k in ("latency", "jitter", "loss", "burst", "corrupt")]
    given = [f for f in given if getattr(ns, f[2:], None) is not None]
    given += [f"--{k}" for k in ("partition", "kill", "freeze") if getattr(ns, k, None)]
    return "with " + ", ".join(given) if given else "with the overrides"


def faults_outside(sc, ns: argparse.Namespace) -> list[str]:
    """The faults of scenario ``sc`` that would never happen: they start at or after the run's
    end (``duration``). Each is named by its flag (``--kill 'f1@500-600'``) when it came from
    one, else by its field in the scenario file. A window that only ends after the run is cut
    at the end and is not listed."""
    end = sc.duration
    out = []
    flag_parts = len(getattr(ns, "partition", []) or [])
    n_file_parts = len(sc.faults.partitions) - flag_parts
    for i, part in enumerate(sc.faults.partitions):
        if part.start >= end:
            what = (
                f"--partition {ns.partition[i - n_file_parts]!r}"
                if i >= n_file_parts
                else f"{sc.source}: faults.partitions[{i}]"
            )
            out.append(f"{what} starts at {part.start:g} s")
    flags = [("kill", x) for x in ns.kill or []] + [("freeze", x) for x in ns.freeze or []]
    n_file = len(sc.faults.processes) - len(flags)
    for i, proc in enumerate(sc.faults.processes):
        if proc.at >= end:
            if i >= n_file:
                kind, spec = flags[i - n_file]
                what = f"--{kind} {spec!r}"
            else:
                what = f"{sc.source}: faults.processes[{i}]"
            out.append(f"{what} starts at {proc.at:g} s")
    return out

"""The ``formation`` command: one entry point for every process and tool of the project.

Subcommands import what they need when they run, so that ``formation agent`` (one per robot)
stays small and starts fast. The folder a run writes into is chosen in
:mod:`formation.rundir`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from formation.overrides import (
    CliError,
    HelpFormatter,
    Parser,
    add_override_args,
    faults_outside,
    load_with_overrides,
    positive,
)
from formation.protocol.session import DEFAULT_TOPOLOGY, TOPOLOGIES
from formation.rundir import (  # noqa: F401  (re-exported: cli.prepare_out, ...)
    RUN_ENTRIES,
    RUN_MARKS,
    RUNS_DIR,
    _clear_run,
    _new_run_dir,
    _os_text,
    is_run_dir,
    prepare_out,
)

log = logging.getLogger("formation")

DEFAULT_SCENARIO = "paper-triangle"


class RunFailed(Exception):
    """A run that started and did not complete: one line, exit code 1."""


CONNECT_RETRY = (
    30.0  # [s wall] a client retries its router for this long (containers start in any order)
)


def _session(ns: argparse.Namespace, sc=None):
    """The process's zenoh session: its flags over scenario ``sc``'s [zenoh] table."""
    import time

    import zenoh

    from formation.protocol.session import (
        auth_sections,
        open_session,
        settings_from_args,
        transport,
        use_client_runtime,
    )

    auth = getattr(ns, "auth", None)
    if auth is not None:
        try:
            auth_sections(auth)
        except (OSError, ValueError) as e:
            raise CliError(f"--auth: {' '.join(str(e).split())}") from None
    try:
        settings = settings_from_args(ns, sc.zenoh if sc is not None else None)
        use_client_runtime(settings)
        kind = transport(settings)
    except ValueError as e:  # e.g. client mode without an endpoint to connect to
        raise CliError(f"zenoh settings: {e}") from None
    except zenoh.ZError as e:  # a config file that is missing or that zenoh refuses
        raise CliError(f"zenoh config: {' '.join(str(e).split())}") from None
    log.info("zenoh %s session, %s transport", settings.mode, kind)
    deadline = time.monotonic() + CONNECT_RETRY
    while True:
        try:
            return open_session(settings, auth)
        except zenoh.ZError as e:
            if settings.mode != "client" or time.monotonic() > deadline:
                raise CliError(f"cannot open a zenoh session ({settings.mode}): {e}") from None
            time.sleep(0.2)


def _setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


# -- process subcommands --------------------------------------------------------------------
def cmd_world(ns: argparse.Namespace) -> int:
    from formation.world.server import ServerConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    cfg = ServerConfig(
        scenario=sc,
        run_id=ns.run_id,
        realtime=ns.realtime,
        deadline=ns.deadline,
        start_timeout=ns.start_timeout,
        expect_recorder=not ns.no_recorder,
    )
    cfg = _with_ros2(cfg, ns, sc)
    with _session(ns, sc) as session:
        return main(cfg, session)


def cmd_agent(ns: argparse.Namespace) -> int:
    from formation.agents.agent import AgentConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    ids = [r.id for r in sc.robots]
    if ns.robot not in ids:
        raise CliError(
            f"--robot: {ns.robot!r} is not in scenario {sc.name} (robots: {', '.join(ids)})"
        )
    if ns.ros2:  # hardware mode: a ROS 2 robot, on the wall clock (docs/ros2.md)
        from formation.ros2cli import cmd_agent_hardware

        return cmd_agent_hardware(ns, sc, _session)
    cfg = AgentConfig(scenario=sc, robot=ns.robot, run_id=ns.run_id)
    with _session(ns, sc) as session:
        return main(cfg, session)


def cmd_recorder(ns: argparse.Namespace) -> int:
    from formation.world.recorder import RecorderConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    try:
        os.makedirs(os.path.dirname(os.path.abspath(ns.out)), exist_ok=True)
    except OSError as e:
        raise CliError(f"--out {ns.out}: cannot create its folder: {_os_text(e)}") from None
    live = _live_view(ns.live, f"formation {sc.name} ({ns.run_id})") if ns.live else None
    cfg = RecorderConfig(
        scenario=sc,
        run_id=ns.run_id,
        out=ns.out,
        metadata={"command": " ".join(sys.argv)},
        external=tuple(ns.external),  # ROS 2 (issue 19)
        live=live,
    )
    try:
        with _session(ns, sc) as session:
            return main(cfg, session)
    finally:
        if live is not None:
            live.close()


def _live_view(address: str, name: str):
    """The run's live Foxglove server on ``[HOST:]PORT`` (``--live``)."""
    from formation.live import LiveAddressError, LiveView, is_loopback, parse_address

    try:
        host, port = parse_address(address)
    except LiveAddressError as e:
        raise CliError(f"--live: {e}") from None
    if not is_loopback(host):
        log.warning("--live %s: the run is served beyond this machine, unauthenticated", host)
    try:
        view = LiveView(host, port, name)
    except (OSError, RuntimeError) as e:  # the port is taken, or the host is not ours
        raise CliError(f"--live {address}: cannot serve: {e}") from None
    log.info("live view on %s", view.url)
    return view


def cmd_run(ns: argparse.Namespace) -> int:
    if ns.live is not None:
        from formation.live import LiveAddressError, parse_address, port_taken

        try:
            host, port = parse_address(ns.live)
        except LiveAddressError as e:
            raise CliError(f"--live: {e}") from None
        taken = port_taken(host, port)  # refused before any process starts (issue 32 item 2)
        if taken is not None:
            raise CliError(f"--live {ns.live}: port {port} cannot be served: {taken}")
    sc = load_with_overrides(ns.scenario or DEFAULT_SCENARIO, ns)
    never = faults_outside(sc, ns)
    if never:
        what = "; ".join(never) + f", at or after the run's end ({sc.duration:g} s)"
        if not ns.force:
            raise CliError(f"{what}: it would never happen (--force runs anyway)")
        log.warning("%s: it will never happen (--force)", what)
    from formation.ros2cli import check_run

    check_run(ns, sc)  # ROS 2 (issue 19)
    from formation.resources import resource_problem
    from formation.run import space_problem

    too_much = resource_problem(sc)  # processes, memory, CPU: before any process (issue 31)
    if too_much is not None:
        if not ns.force:
            raise CliError(f"{too_much} (an estimate: --force runs anyway)")
        log.warning("%s (--force)", too_much)

    given = ns.out
    made = given is None or not Path(given).exists()
    ns.out = str(prepare_out(ns.out, sc.name, ns.force))
    short = space_problem(Path(ns.out), sc)  # the free space against the log's estimate
    if short is not None:
        if not ns.no_space_check:
            if made:  # a refused run leaves no folder behind
                try:
                    Path(ns.out).rmdir()
                except OSError:
                    pass
            raise CliError(f"--out {given or ns.out}: {short} (--no-space-check runs anyway)")
        log.warning("--out %s: %s (--no-space-check)", ns.out, short)
    print(f"formation run: {sc.name} -> {ns.out}", flush=True)
    from formation.run import launch

    try:
        return launch(sc, ns)
    except OSError as e:  # the disk filled up, a folder vanished: the run failed, not the input
        raise RunFailed(_os_text(e)) from None


# -- ROS 2 (issue 19; formation/ros2cli.py) --------------------------------------------------
def _with_ros2(cfg, ns: argparse.Namespace, sc):
    """The world's config with its ROS 2 server part, when ``--ros2`` is given."""
    from dataclasses import replace

    from formation.ros2cli import server_config

    ros2 = server_config(ns, sc)
    return cfg if ros2 is None else replace(cfg, ros2=ros2)


def _add_ros2_args(run, world, agent, recorder) -> None:
    from formation import ros2cli

    ros2cli.add_run_args(run)
    ros2cli.add_run_args(world)
    ros2cli.add_agent_args(agent)
    recorder.add_argument(
        "--external",
        action="append",
        default=[],
        metavar="ID",
        help="a robot driven via ROS 2 (default: none)",
    )


def cmd_scenarios(ns: argparse.Namespace) -> int:
    from formation.world.scenario import ScenarioError, builtin_scenarios, builtin_toml

    if ns.show:
        try:
            sys.stdout.write(builtin_toml(ns.show))
        except ScenarioError as e:
            raise CliError(f"--show: {e.expected}, got {e.got}") from None
        return 0
    items = builtin_scenarios()
    width = max(len(n) for n in items)
    for name, desc in sorted(items.items()):
        print(f"{name:<{width}}  {desc}")
    return 0


def version() -> str:
    """The installed package's version."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as v

    try:
        return v("formation-zenoh")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree without install
        return "unknown"


class _Version(argparse.Action):
    """``--version``, looked up only when asked (every process parses this parser)."""

    def __init__(self, option_strings, dest, **kw) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        sys.stdout.write(f"formation {version()}\n")
        parser.exit(0)


RUN_EXAMPLES = """examples:
  formation run                             paper-triangle into a new runs/paper-triangle-<n>
  formation run narrow-passage --out runs/np the narrow passage into runs/np
  formation run --out runs/np --force       replace the run in runs/np
  formation run my.toml --seed 3            your own scenario (`formation scenarios --show`)
  formation run --kill f1@60-70 --loss 0.2  f1 killed at 60 s, restarted at 70 s; 20 % loss
"""

SCENARIOS_EXAMPLES = """examples:
  formation scenarios                                  list the built-ins
  formation scenarios --show wide-passage > my.toml    a starting point of your own
  formation run my.toml                                run it
"""


def _process_examples(cmd: str, extra: str) -> str:
    zenoh = (
        "--mode router --listen tcp/0.0.0.0:7447"
        if cmd == "world"
        else "--mode client --connect tcp/127.0.0.1:7447"
    )
    return (
        "example (`formation run` starts one per process; by hand, e.g. in a container):\n"
        f"  formation {cmd} paper-triangle --run-id lab1 {extra}\\\n      {zenoh}\n"
    )


def _wrap(text: str) -> str:
    import textwrap

    return textwrap.fill(text, 88)


def build_parser() -> argparse.ArgumentParser:
    from formation.protocol.session import add_zenoh_args

    fmt = HelpFormatter
    p = Parser(
        prog="formation",
        description=_wrap(
            "Decentralized formation control of mobile robots over zenoh "
            "(Chen, Zhuang, Wang scheme): run, record, review."
        ),
        epilog="examples:\n  formation run\n  formation review runs/paper-triangle-1\n"
        "  formation paper --quick\n\n`formation COMMAND --help` tells more of each.",
        formatter_class=fmt,
    )
    p.add_argument("-V", "--version", action=_Version, help="print the version and exit")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser(
        "run",
        help="run a scenario: world, recorder and one process per robot",
        description=_wrap(
            "Run a scenario as separate processes over zenoh on loopback: the world "
            "(pymunk, the clock), the MCAP recorder and one process per robot. Shows progress, "
            "prints a summary, and writes run.mcap, summary.json and logs/ into the run's folder. "
            "Exit 0 only for a run that completed and was recorded; 1 for a failed run; 2 for bad "
            "input; 130 on Ctrl-C. With --expect converge, 1 also for a run that did not "
            "converge in its band or stalled."
        ),
        epilog=RUN_EXAMPLES,
        formatter_class=fmt,
    )
    r.add_argument(
        "scenario", nargs="?", help=f"built-in name or TOML file (default {DEFAULT_SCENARIO})"
    )
    r.add_argument(
        "--out",
        metavar="DIR",
        help=f"the run's folder (default: a new {RUNS_DIR}/<scenario>-<n>); a folder that "
        "holds a run is refused unless --force",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="replace the run in --out (its run.mcap, summary.json, logs/ and figures/ only), "
        "and run even with faults after the run's end or beyond the estimate of its processes, "
        "memory and CPU time (formation/resources.py) (default: refuse)",
    )
    r.add_argument(
        "--realtime",
        type=positive,
        metavar="FACTOR",
        help="pace simulated time to the wall clock x FACTOR (default: as fast as it goes)",
    )
    r.add_argument("--quiet", action="store_true", help="no progress line (default: shown)")
    r.add_argument(
        "--expect",
        choices=("converge",),
        help="'converge': exit 1 also when e(F) did not end in the band or a robot stalled (made "
        "no progress for 20 s while e(F) was above e_2; summary.json's 'stalled'), so that a "
        "CI can rely on the exit code (default: the exit code says only whether the run "
        "completed and was recorded)",
    )
    r.add_argument(
        "--insecure",
        action="store_true",
        help="an open router on 127.0.0.1 (no credentials, no access control): any process "
        "on the machine may join the run (default: per-run credentials and access control)",
    )
    r.add_argument(
        "--topology",
        choices=tuple(TOPOLOGIES),
        default=DEFAULT_TOPOLOGY,
        help="zenoh between the run's processes: 'router' (the world's session routes, the "
        "others are its clients) or 'peer' (every process a peer, linked to each directly; no "
        "router to enforce access control) (default: %(default)s)",
    )
    r.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="watch the run live in Foxglove (Open connection, ws://HOST:PORT); without a value "
        "127.0.0.1:8765; a host other than loopback only when given, with a warning; a port "
        "in use is refused before the run starts (exit 2) (default: not served)",
    )
    r.add_argument(
        "--deadline",
        type=positive,
        default=5.0,
        metavar="S",
        help="per-tick command deadline [s wall], > 0",
    )
    r.add_argument(
        "--no-space-check",
        action="store_true",
        help="run even when the free space of --out is below the log's estimated size "
        "(default: refuse)",
    )
    add_override_args(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios, or print one's TOML",
        description=_wrap(
            "List the built-in scenarios, or print one's TOML file (comments "
            "included) as a starting point for a scenario of your own: `formation run FILE` takes "
            "it back unchanged. Field reference: docs/scenario-reference.md."
        ),
        epilog=SCENARIOS_EXAMPLES,
        formatter_class=fmt,
    )
    s.add_argument(
        "--show", metavar="NAME", help="print built-in NAME's TOML (default: list them all)"
    )
    s.set_defaults(func=cmd_scenarios)

    run_id_help = "the run's id: every key of the run is under it (launchers make one per run)"
    w = sub.add_parser(
        "world",
        help="the world server process (clock authority)",
        description=_wrap(
            "The world server: the pymunk world and the clock of the run, in lockstep "
            "with the robots' commands."
        ),
        epilog=_process_examples("world", ""),
        formatter_class=fmt,
    )
    w.add_argument("scenario", help="built-in name or TOML file")
    w.add_argument("--run-id", required=True, help=run_id_help)
    w.add_argument(
        "--realtime",
        type=positive,
        metavar="FACTOR",
        help="pace to the wall clock x FACTOR (default: as fast as it goes)",
    )
    w.add_argument(
        "--deadline",
        type=positive,
        default=5.0,
        metavar="S",
        help="per-tick command deadline [s wall], > 0",
    )
    w.add_argument(
        "--start-timeout",
        type=positive,
        default=120.0,
        metavar="S",
        help="wait this long for the processes [s wall]",
    )
    w.add_argument(
        "--no-recorder", action="store_true", help="do not wait for a recorder (default: wait)"
    )
    add_override_args(w)
    add_zenoh_args(w)
    w.set_defaults(func=cmd_world)

    a = sub.add_parser(
        "agent",
        help="one robot's process",
        description=_wrap("One robot's process: its control law, over zenoh."),
        epilog=_process_examples("agent", "--robot f1 "),
        formatter_class=fmt,
    )
    a.add_argument("scenario", help="built-in name or TOML file")
    a.add_argument("--robot", required=True, help="the robot's id in the scenario")
    a.add_argument("--run-id", required=True, help=run_id_help)
    add_override_args(a)
    add_zenoh_args(a)
    a.set_defaults(func=cmd_agent)

    c = sub.add_parser(
        "recorder",
        help="the MCAP recorder process",
        description=_wrap(
            "The recorder: every message of the run into one MCAP file (Foxglove opens it)."
        ),
        epilog=_process_examples("recorder", "--out run.mcap "),
        formatter_class=fmt,
    )
    c.add_argument("scenario", help="built-in name or TOML file")
    c.add_argument("--run-id", required=True, help=run_id_help)
    c.add_argument("--out", required=True, metavar="FILE", help="MCAP file to write")
    c.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        help="also serve the run over the Foxglove WebSocket protocol (default: not served)",
    )
    add_override_args(c)
    add_zenoh_args(c)
    c.set_defaults(func=cmd_recorder)

    _add_ros2_args(r, w, a, c)  # ROS 2 (issue 19)

    for name, helptext in PASSTHROUGH_HELP:
        sub.add_parser(name, help=f"{helptext} (see `formation {name} --help`)", add_help=False)
    return p


PASSTHROUGH_HELP = (
    ("review", "figures and summary from MCAP logs"),
    ("paper", "the paper's experiments through the real system"),
    ("sweep", "a study over scenario fields and faults, locally or on Dask/Ray"),
    ("router", "a zenoh router from the Python package"),
    ("deploy", "router config with auth and ACL for a scenario"),
    ("health", "healthcheck: is a process's liveliness token seen (containers)"),
    ("export", "a run's log as a ROS 2 bag (MCAP, ros2msg/CDR)"),
    ("repair", "rewrite a cut MCAP log (a killed recorder) into a complete one; report the loss"),
    ("check-law", "a follower law against the law contract, the built-in scenarios and faults"),
)

PASSTHROUGH = {
    "review": "formation.review",
    "router": "formation.router",
    "deploy": "formation.deploy",
    "paper": "formation.paper",
    "sweep": "formation.sweep",
    "export": "formation.export",
    "repair": "formation.repair",
    "check-law": "formation.checklaw",
}


def _passthrough(argv: list[str]) -> int:
    """A tool that parses its own arguments (flags included)."""
    import importlib

    if argv[0] == "health":
        from formation.deploy import health_main

        return int(health_main(argv[1:]) or 0)
    return int(importlib.import_module(PASSTHROUGH[argv[0]]).main(argv[1:]) or 0)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _failure(cmd: str, e: BaseException, verbose: bool) -> int:
    """An exception that escaped a command, as one line and an exit code: 2 for bad input (a
    path, a file that is not what it should be), 1 for anything else (a run that failed, a
    bug: ``-v`` shows the traceback)."""
    name = f"formation {cmd}" if cmd else "formation"
    if isinstance(e, CliError):
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    if isinstance(e, RunFailed):
        print(f"{name}: run failed: {_one_line(e)}", file=sys.stderr)
        return 1
    if isinstance(e, UnicodeDecodeError):
        print(f"{name}: error: not a text file ({e.reason} at byte {e.start})", file=sys.stderr)
        return 2
    if isinstance(e, OSError):
        print(f"{name}: error: {_one_line(_os_text(e))}", file=sys.stderr)
        return 2
    if type(e).__module__.split(".")[0] == "mcap":  # the MCAP reader's errors: not an MCAP log
        print(f"{name}: error: not a readable MCAP log: {_one_line(e)}", file=sys.stderr)
        return 2
    if verbose:
        raise e
    print(
        f"{name}: internal error: {type(e).__name__}: {_one_line(e)} "
        f"(`formation -v {cmd}` shows the traceback)",
        file=sys.stderr,
    )
    return 1


def _exit_process(rc: int) -> None:
    """End a run's process now, its session closed and its log flushed. Interpreter shutdown
    can still meet a zenoh thread inside a Python callback; the thread is then unwound through
    the binding's Rust frames and the process aborts (SIGABRT, "FATAL: exception not rethrown")
    after a clean exit 0, seen about once in a few hundred process ends. Nothing is left to run
    at that point, so the process skips the interpreter's shutdown."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(rc)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    lead_v = argv[:1] in (["-v"], ["--verbose"])
    if lead_v and argv[1:2] and (argv[1] in PASSTHROUGH or argv[1] == "health"):
        argv = argv[1:]  # `formation -v review ...`: the tool does not know -v
    else:
        lead_v = False
    if argv and (argv[0] in PASSTHROUGH or argv[0] == "health"):
        verbose = lead_v or "-v" in argv[1:] or "--verbose" in argv[1:]
        _setup_logging(verbose)
        try:
            return _passthrough(argv)
        except KeyboardInterrupt:
            print(f"formation {argv[0]}: interrupted", file=sys.stderr)
            return 130
        except Exception as e:
            return _failure(argv[0], e, verbose)
    parser = build_parser()
    ns = parser.parse_args(argv)
    if not getattr(ns, "func", None):
        parser.print_help()
        return 2
    verbose = getattr(ns, "verbose", False)
    _setup_logging(verbose)
    try:
        prof_dir = os.environ.get("FORMATION_PROFILE")
        if prof_dir and ns.command in ("world", "agent", "recorder"):
            import cProfile

            prof = cProfile.Profile()
            rc = int(prof.runcall(ns.func, ns) or 0)
            prof.dump_stats(os.path.join(prof_dir, f"{ns.command}-{os.getpid()}.prof"))
        else:
            rc = int(ns.func(ns) or 0)
        if ns.command in ("world", "agent", "recorder"):
            import resource

            ru = resource.getrusage(resource.RUSAGE_SELF)
            # an agent whose law failed (exit 5) has its one-line reason as its log's last line
            (log.debug if ns.command == "agent" and rc == 5 else log.info)(
                "%s exit %d peak_rss_mb=%.1f cpu_s=%.2f",
                ns.command,
                rc,
                ru.ru_maxrss / 1024.0,
                ru.ru_utime + ru.ru_stime,
            )
            _exit_process(rc)
        return rc
    except KeyboardInterrupt:
        print(f"formation {ns.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        return _failure(ns.command, e, verbose)


if __name__ == "__main__":
    sys.exit(main())

"""The ``formation`` command: one entry point for every process and tool of the project.

Subcommands import what they need when they run, so that ``formation agent`` (one per robot)
stays small and starts fast.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from formation.overrides import CliError, add_override_args, load_with_overrides

log = logging.getLogger("formation")

DEFAULT_SCENARIO = "paper-triangle"


CONNECT_RETRY = (
    30.0  # [s wall] a client retries its router for this long (containers start in any order)
)


def _session(ns: argparse.Namespace, sc=None):
    """The process's zenoh session: its flags over scenario ``sc``'s [zenoh] table."""
    import time

    import zenoh

    from protocol.session import open_session, settings_from_args, transport, use_client_runtime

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
            return open_session(settings)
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
    from world.server import ServerConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    if ns.realtime is not None and not ns.realtime > 0:
        raise CliError(f"--realtime: expected a positive speed factor, got {ns.realtime}")
    cfg = ServerConfig(
        scenario=sc,
        run_id=ns.run_id,
        realtime=ns.realtime,
        deadline=ns.deadline,
        start_timeout=ns.start_timeout,
        expect_recorder=not ns.no_recorder,
    )
    with _session(ns, sc) as session:
        return main(cfg, session)


def cmd_agent(ns: argparse.Namespace) -> int:
    from agents.agent import AgentConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    ids = [r.id for r in sc.robots]
    if ns.robot not in ids:
        raise CliError(
            f"--robot: {ns.robot!r} is not in scenario {sc.name} (robots: {', '.join(ids)})"
        )
    cfg = AgentConfig(scenario=sc, robot=ns.robot, run_id=ns.run_id)
    with _session(ns, sc) as session:
        return main(cfg, session)


def cmd_recorder(ns: argparse.Namespace) -> int:
    from world.recorder import RecorderConfig, main

    sc = load_with_overrides(ns.scenario, ns)
    os.makedirs(os.path.dirname(os.path.abspath(ns.out)), exist_ok=True)
    live = _live_view(ns.live, f"formation {sc.name} ({ns.run_id})") if ns.live else None
    cfg = RecorderConfig(
        scenario=sc,
        run_id=ns.run_id,
        out=ns.out,
        metadata={"command": " ".join(sys.argv)},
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
    from formation.run import launch

    if ns.live is not None:
        from formation.live import LiveAddressError, parse_address

        try:
            parse_address(ns.live)
        except LiveAddressError as e:
            raise CliError(f"--live: {e}") from None
    sc = load_with_overrides(ns.scenario or DEFAULT_SCENARIO, ns)
    if ns.realtime is not None and not ns.realtime > 0:
        raise CliError(f"--realtime: expected a positive speed factor, got {ns.realtime}")
    return launch(sc, ns)


def cmd_scenarios(ns: argparse.Namespace) -> int:
    from world.scenario import builtin_scenarios

    items = builtin_scenarios()
    width = max(len(n) for n in items)
    for name, desc in sorted(items.items()):
        print(f"{name:<{width}}  {desc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from protocol.session import add_zenoh_args

    p = argparse.ArgumentParser(
        prog="formation",
        description="Decentralized formation control of mobile robots over zenoh "
        "(Chen, Zhuang, Wang scheme): run, record, review.",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="run a scenario: world, recorder and one process per robot")
    r.add_argument(
        "scenario", nargs="?", help=f"built-in name or TOML file (default {DEFAULT_SCENARIO})"
    )
    r.add_argument("--out", help="output directory (default runs/<scenario>-<seed>)")
    r.add_argument(
        "--realtime", type=float, metavar="FACTOR", help="pace to the wall clock x FACTOR"
    )
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="watch the run live in Foxglove (Open connection, ws://HOST:PORT); without a value "
        "127.0.0.1:8765; a host other than loopback only when given, with a warning",
    )
    r.add_argument("--deadline", type=float, default=5.0, help="per-tick command deadline [s wall]")
    add_override_args(r)
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)

    w = sub.add_parser("world", help="the world server process (clock authority)")
    w.add_argument("scenario")
    w.add_argument("--run-id", required=True)
    w.add_argument("--realtime", type=float, metavar="FACTOR")
    w.add_argument("--deadline", type=float, default=5.0, help="per-tick command deadline [s wall]")
    w.add_argument("--start-timeout", type=float, default=120.0, help="wait for processes [s wall]")
    w.add_argument("--no-recorder", action="store_true", help="do not wait for a recorder")
    add_override_args(w)
    add_zenoh_args(w)
    w.set_defaults(func=cmd_world)

    a = sub.add_parser("agent", help="one robot's process")
    a.add_argument("scenario")
    a.add_argument("--robot", required=True)
    a.add_argument("--run-id", required=True)
    add_override_args(a)
    add_zenoh_args(a)
    a.set_defaults(func=cmd_agent)

    c = sub.add_parser("recorder", help="the MCAP recorder process")
    c.add_argument("scenario")
    c.add_argument("--run-id", required=True)
    c.add_argument("--out", required=True, help="MCAP file to write")
    c.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        help="also serve the run over the Foxglove WebSocket protocol (loopback unless a host)",
    )
    add_override_args(c)
    add_zenoh_args(c)
    c.set_defaults(func=cmd_recorder)

    for name, helptext in (
        ("review", "figures and summary from MCAP logs"),
        ("paper", "the paper's experiments through the real system"),
        ("sweep", "robustness sweep over latency x loss"),
        ("router", "a zenoh router from the Python package"),
        ("deploy", "router config with auth and ACL for a scenario"),
        ("health", "healthcheck: is a process's liveliness token seen (containers)"),
    ):
        sub.add_parser(name, help=f"{helptext} (see `formation {name} --help`)")
    return p


PASSTHROUGH = {
    "review": "formation.review",
    "router": "formation.router",
    "deploy": "formation.deploy",
    "paper": "formation.paper",
    "sweep": "formation.sweep",
}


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
    if argv and argv[0] in PASSTHROUGH or argv[:1] == ["health"]:
        # these tools parse their own arguments (flags included)
        import importlib

        _setup_logging("-v" in argv[1:])
        if argv[0] == "health":
            from formation.deploy import health_main

            return int(health_main(argv[1:]) or 0)
        return int(importlib.import_module(PASSTHROUGH[argv[0]]).main(argv[1:]) or 0)
    parser = build_parser()
    ns = parser.parse_args(argv)
    if not getattr(ns, "func", None):
        parser.print_help()
        return 2
    _setup_logging(getattr(ns, "verbose", False))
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
            log.info(
                "%s exit %d peak_rss_mb=%.1f cpu_s=%.2f",
                ns.command,
                rc,
                ru.ru_maxrss / 1024.0,
                ru.ru_utime + ru.ru_stime,
            )
            _exit_process(rc)
        return rc
    except CliError as e:
        print(f"formation: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("formation: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

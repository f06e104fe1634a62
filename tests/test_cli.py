"""The ``formation`` command as a user meets it: one-line errors with the right exit code, flags
checked at parse in their own terms, runs never overwritten, help for every command
(issue #18). The error cases run real ``formation`` subprocesses."""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from formation.world.scenario import builtin_scenarios, load_scenario

from formation import cli

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "formation.cli"]


def formation(*args: str, cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def one_line_error(r: subprocess.CompletedProcess, cmd: str, code: int = 2) -> str:
    """The single stderr line of a refused command (no traceback, nothing else)."""
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"formation {cmd}: error: "), lines[0]
    assert "Traceback" not in r.stderr
    return lines[0]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- bad input: one line, exit 2, nothing written ----------------------------------------------
def test_run_of_a_binary_file(tmp_path: Path) -> None:
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)))
    line = one_line_error(formation("run", "binary.toml", cwd=tmp_path), "run")
    assert "binary.toml" in line and "UTF-8" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["binary.toml"]  # no runs/ made


def test_run_out_where_nothing_can_be_written(tmp_path: Path) -> None:
    line = one_line_error(formation("run", "--out", "/proc/x", cwd=tmp_path), "run")
    assert line.startswith("formation run: error: --out /proc/x: cannot write there")


def test_run_out_a_file(tmp_path: Path) -> None:
    f = tmp_path / "notes.txt"
    f.write_text("mine\n")
    line = one_line_error(formation("run", "--out", "notes.txt", cwd=tmp_path), "run")
    assert "--out notes.txt: is a file, not a folder" in line
    assert f.read_text() == "mine\n"
    line = one_line_error(formation("run", "--out", "notes.txt/sub", cwd=tmp_path), "run")
    assert "--out notes.txt/sub: cannot write there" in line


def test_paper_out_where_nothing_can_be_written(tmp_path: Path) -> None:
    line = one_line_error(formation("paper", "--out", "/proc/x", cwd=tmp_path), "paper")
    assert line.startswith("formation paper: error: --out /proc/x: cannot write there")


@pytest.mark.parametrize(
    ("args", "wanted"),
    [
        (["--deadline", "-1"], ["argument --deadline:", "> 0", "'-1'"]),
        (["--seed", "-1"], ["argument --seed:", "[0, 2**63 - 1]", "'-1'"]),
        (["--burst", "a,b"], ["argument --burst:", "P_GB,P_BG", "[0, 1]", "'a,b'"]),
        (["--kill", "f1@70-60"], ["argument --kill:", "'f1@70-60'", "restart time T2 = 60 s"]),
        (["--freeze", "f1@70"], ["argument --freeze:", "ROBOT@T-T2"]),
        (["--loss", "1.5"], ["argument --loss:", "probability in [0, 1]"]),
        (["--realtime", "0"], ["argument --realtime:", "> 0"]),
        (["--partition", "nobody@60-70"], ["--partition 'nobody@60-70'", "no robot 'nobody'"]),
        (["--kill", "zz@5"], ["--kill 'zz@5'", "no robot 'zz'", "leader, f1, f2"]),
        (["--kill", "f1@500-600"], ["--kill 'f1@500-600'", "run's end (200 s)", "--force"]),
        (
            ["--duration", "50", "--partition", "leader@60-70"],
            ["--partition 'leader@60-70' starts at 60 s", "run's end (50 s)"],
        ),
    ],
)
def test_run_flags_are_answered_in_their_own_terms(
    tmp_path: Path, args: list[str], wanted: list[str]
) -> None:
    line = one_line_error(formation("run", *args, cwd=tmp_path), "run")
    for w in wanted:
        assert w in line, line
    for internal in ("faults.", "ProcessFault", "could not convert", "builtin:"):
        assert internal not in line, line
    assert not (tmp_path / "runs").exists()  # refused before anything was written


def test_health_flags_and_zenoh_errors(tmp_path: Path) -> None:
    base = ["health", "--run-id", "r1", "--id", "f1"]
    line = one_line_error(formation(*base, "--role", "bogus", cwd=tmp_path), "health")
    assert "argument --role: invalid choice: 'bogus'" in line and "'agent'" in line
    line = one_line_error(
        formation("health", "--run-id", "a/b", "--role", "agent", "--id", "f1", cwd=tmp_path),
        "health",
    )
    assert "argument --run-id:" in line
    for flag, value in (("--connect", "nowhere"), ("--config", "/nonexistent/z.json5")):
        r = formation(*base, "--role", "agent", flag, value, cwd=tmp_path)
        line = one_line_error(r, "health")
        assert line.startswith(f"formation health: error: {flag} {value}: "), line
        assert ".rs:" not in line and "/root/.cargo" not in line and "Json5Err" not in line


def test_health_without_a_router_is_unhealthy_not_a_crash(tmp_path: Path) -> None:
    from formation.run import free_port

    r = formation(
        "health",
        *("--run-id", "r1", "--role", "agent", "--id", "f1", "--timeout", "1"),
        *("--connect", f"tcp/127.0.0.1:{free_port()}"),
        cwd=tmp_path,
    )
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and ".rs:" not in r.stderr


def test_a_scenario_that_is_not_known_and_show_of_one(tmp_path: Path) -> None:
    line = one_line_error(
        formation("scenarios", "--show", "paper-triangl", cwd=tmp_path), "scenarios"
    )
    assert "--show:" in line and "paper-triangle" in line


# -- finding one's way -------------------------------------------------------------------------
def test_version(tmp_path: Path) -> None:
    from importlib.metadata import version

    r = formation("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == f"formation {version('formation-zenoh')}"


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _own_parsers() -> dict[str, argparse.ArgumentParser]:
    from formation import paper

    subs = _subparsers(cli.build_parser())
    own = {n: subs[n] for n in ("run", "scenarios", "world", "agent", "recorder")}
    own["paper"] = paper.parser()
    return own


@pytest.mark.parametrize("name", ["run", "scenarios", "world", "agent", "recorder", "paper"])
def test_every_command_has_a_description_examples_and_flag_help_with_defaults(name: str) -> None:
    p = _own_parsers()[name]
    assert p.description and len(p.description) > 40, name
    assert p.epilog and p.epilog.startswith("example"), name
    text = p.format_help()
    for action in p._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        assert action.help, f"{name} {action.option_strings or action.dest}: no help"
        shown = p.formatter_class(prog=p.prog)._get_help_string(action)
        required = action.required or not action.option_strings
        assert required or "default" in shown, f"{name} {action.option_strings}: {shown}"
    assert p.epilog.splitlines()[0].rstrip(":") in text


@pytest.mark.parametrize(
    "name", ["run", "scenarios", "world", "agent", "recorder", "health", *cli.PASSTHROUGH]
)
def test_every_commands_help_fits_100_columns(name: str, monkeypatch, capsys) -> None:
    """issue 32 item 8: `formation repair --help` printed its description as one line of 313
    characters (a raw description is never wrapped by argparse)."""
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as e:
        cli.main([name, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "usage: formation" in text
    long = [line for line in text.splitlines() if len(line) > 100]
    assert not long, long


@pytest.mark.parametrize(
    "n, noun, nouns, text",
    [
        (1, "seed", None, "1 seed"),
        (2, "seed", None, "2 seeds"),
        (0, "switch", None, "0 switches"),
        (1, "switch", None, "1 switch"),
        (1, "process", None, "1 process"),
        (3, "process", None, "3 processes"),
        (2, "box", None, "2 boxes"),
        (2, "mesh", None, "2 meshes"),
        (4, "entry", "entries", "4 entries"),
        (1, "entry", "entries", "1 entry"),
    ],
)
def test_plural_names_a_count_in_the_number_it_asks_for(n, noun, nouns, text) -> None:
    """issue 32 item 8: "2 points x 1 seeds", "waiting for 1 processes", "each of 0 switches"."""
    from formation.agents.core import plural

    assert plural(n, noun, nouns) == text


@pytest.mark.parametrize(
    "name", ["router", "deploy", "paper", "sweep", "export", "repair", "health", "review"]
)
def test_every_tool_command_shows_examples_in_its_help(name: str, tmp_path: Path) -> None:
    """The README says every command has --help; each shows at least one example command line
    (`formation export --help` had none)."""
    r = formation(name, "--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    at = next(i for i, line in enumerate(lines) if line.lower().startswith("example"))
    assert any(f"formation {name}" in line for line in lines[at:]), r.stdout


def test_health_help_has_a_description_and_examples(tmp_path: Path) -> None:
    r = formation("health", "--help", cwd=tmp_path)
    assert r.returncode == 0
    assert "liveliness token" in r.stdout and "examples" in r.stdout
    assert "--role {agent,world,recorder}" in r.stdout


@pytest.mark.parametrize("name", sorted(builtin_scenarios()))
def test_scenarios_show_prints_a_file_that_loads_as_the_builtin(tmp_path: Path, name: str) -> None:
    r = formation("scenarios", "--show", name, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    mine = tmp_path / "my.toml"
    mine.write_text(r.stdout)
    sc = load_scenario(str(mine))
    builtin = load_scenario(name)
    assert sc.source == str(mine)
    assert sc.text == r.stdout  # the whole file, comments included
    assert sc == type(sc)(**{**_fields(builtin), "source": sc.source, "text": sc.text})


def _fields(sc) -> dict:
    import dataclasses

    return {f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)}


# -- the run's folder: never overwritten ---------------------------------------------------------
def test_prepare_out_refuses_a_run_and_clears_only_a_runs_own_files(tmp_path: Path) -> None:
    run = tmp_path / "r"
    (run / "logs").mkdir(parents=True)
    (run / "logs" / "f8.log").write_text("old")
    (run / "summary.json").write_text("{}")
    (run / "notes.txt").write_text("mine")
    with pytest.raises(cli.CliError, match="holds a run already"):
        cli.prepare_out(str(run), "x", force=False)
    assert (run / "logs" / "f8.log").exists()
    assert cli.prepare_out(str(run), "x", force=True) == run
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]
    # a folder that holds no run is used as it is, and never cleared
    other = tmp_path / "other"
    (other / "figures").mkdir(parents=True)
    (other / "figures" / "keep.png").write_bytes(b"x")
    assert cli.prepare_out(str(other), "x", force=True) == other
    assert (other / "figures" / "keep.png").exists()


def test_new_run_folders_count_up_past_what_is_there(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    (runs / "paper-triangle-7").mkdir(parents=True)
    (runs / "paper-triangle-x").mkdir()
    (runs / "wedge-9-12").mkdir()
    assert cli.prepare_out(None, "paper-triangle", False, str(runs)).name == "paper-triangle-8"
    assert cli.prepare_out(None, "paper-triangle", False, str(runs)).name == "paper-triangle-9"
    assert cli.prepare_out(None, "wedge-9", False, str(runs)).name == "wedge-9-13"
    assert cli.prepare_out(None, "s-curve", False, str(runs)).name == "s-curve-1"


def _started_into(r: subprocess.CompletedProcess) -> str:
    first = r.stdout.splitlines()[0]
    assert first.startswith("formation run: paper-triangle -> "), r.stdout
    return first.split(" -> ", 1)[1]


@pytest.mark.multiprocess
@pytest.mark.slow
def test_runs_are_never_overwritten(tmp_path: Path) -> None:
    """Two runs without --out go to two new folders, each printed first; --out of a run is
    refused (its log untouched) unless --force, which replaces the run's own files only."""
    short = ["--duration", "5", "--quiet"]
    r1 = formation("run", *short, cwd=tmp_path)
    assert r1.returncode == 0, r1.stderr
    assert _started_into(r1) == "runs/paper-triangle-1"
    first = tmp_path / "runs" / "paper-triangle-1"
    log1 = digest(first / "run.mcap")
    r2 = formation("run", *short, "--seed", "4", cwd=tmp_path)
    assert r2.returncode == 0, r2.stderr
    assert _started_into(r2) == "runs/paper-triangle-2"
    assert digest(first / "run.mcap") == log1
    assert (
        json.loads((tmp_path / "runs/paper-triangle-2/summary.json").read_text())["failure"] is None
    )

    line = one_line_error(formation("run", *short, "--out", str(first), cwd=tmp_path), "run")
    assert "holds a run already" in line and "--force" in line
    assert digest(first / "run.mcap") == log1

    (first / "logs" / "f8.log").write_text("a robot of an earlier, bigger run\n")
    (first / "notes.txt").write_text("mine\n")
    r3 = formation("run", *short, "--seed", "5", "--out", str(first), "--force", cwd=tmp_path)
    assert r3.returncode == 0, r3.stderr
    assert digest(first / "run.mcap") != log1
    assert not (first / "logs" / "f8.log").exists()
    assert (first / "notes.txt").read_text() == "mine\n"
    assert json.loads((first / "summary.json").read_text())["failure"] is None


@pytest.mark.multiprocess
@pytest.mark.slow
def test_force_runs_a_fault_after_the_end_with_a_warning(tmp_path: Path) -> None:
    r = formation(
        "run",
        "--duration",
        "5",
        "--kill",
        "f1@10",
        "--force",
        "--quiet",
        "--out",
        "r",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "--kill 'f1@10' starts at 10 s, at or after the run's end (5 s)" in r.stderr
    assert "will never happen (--force)" in r.stderr
    assert (tmp_path / "r" / "run.mcap").is_file()


@pytest.mark.multiprocess
@pytest.mark.slow
def test_a_shown_scenario_runs(tmp_path: Path) -> None:
    """`formation scenarios --show` -> my.toml -> `formation run my.toml`, unchanged."""
    shown = formation("scenarios", "--show", "s-curve", cwd=tmp_path)
    (tmp_path / "my.toml").write_text(shown.stdout)
    r = formation("run", "my.toml", "--duration", "5", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    name = load_scenario("s-curve").name
    assert r.stdout.splitlines()[0] == f"formation run: {name} -> runs/{name}-1"
    assert (tmp_path / "runs" / f"{name}-1" / "run.mcap").is_file()


# -- the commands that parse their own flags share the one error path ---------------------------
def test_review_of_a_file_that_is_not_mcap_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "some.toml").write_text('name = "x"\n')
    r = formation("review", "some.toml", "--out", "figs", cwd=tmp_path)
    one_line_error(r, "review")


def test_an_unknown_command_is_one_line(tmp_path: Path) -> None:
    r = formation("rn", cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("formation: error: argument COMMAND: invalid choice: 'rn'")


def test_paper_progress_eta_from_the_pace_so_far() -> None:
    """4 runs and 2 figure sets: the ETA is the runs left at the pace so far, plus the figure
    sets (at FIGURE_GUESS each until one is drawn, marked '~')."""
    import io

    from formation.paper.command import Progress
    from formation.paper.plan import RunResult

    now = [0.0]
    out = io.StringIO()
    p = Progress(4, 2, stream=out)
    p.clock, p.t0 = (lambda: now[0]), 0.0

    def res(name: str) -> RunResult:
        return RunResult(name, "s.toml", "d", "d/run.mcap", 0, 20.0)

    now[0] = 20.0
    p.run_done(res("a"))  # 20 s per run so far: 3 left = 60 s, + 2 x 5 s guessed
    now[0] = 40.0
    p.run_done(res("b"))
    now[0] = 80.0
    p.run_done(res("c"))
    p.run_done(res("d"))
    now[0] = 100.0
    p.figure("gains")
    now[0] = 130.0
    p.figure("ratio")  # the first set took 30 s
    now[0] = 150.0
    p.figures_done()
    lines = out.getvalue().splitlines()
    assert lines == [
        "formation paper: [1/6] run a ok in 20 s; ETA ~70 s",
        "formation paper: [2/6] run b ok in 20 s; ETA ~50 s",
        "formation paper: [3/6] run c ok in 20 s; ETA ~37 s",
        "formation paper: [4/6] run d ok in 20 s; ETA ~10 s",
        "formation paper: [4/6] drawing figures gains (1 of 2); ETA ~10 s",
        "formation paper: [5/6] drawing figures ratio (2 of 2); ETA 30 s",
        "formation paper: [6/6] figures drawn in 50 s; ETA 0 s",
    ]


def test_paper_out_refuses_a_comparison_and_force_clears_only_its_own(tmp_path: Path) -> None:
    from formation.overrides import CliError
    from formation.paper.command import prepare_out

    out = tmp_path / "pq"
    (out / "runs" / "triangle-desai").mkdir(parents=True)
    (out / "runs" / "triangle-desai" / "run.mcap").write_bytes(b"old")
    (out / "paper.json").write_text("{}")
    (out / "mine.txt").write_text("mine")
    with pytest.raises(CliError, match="holds a comparison already"):
        prepare_out(out, force=False)
    assert (out / "runs" / "triangle-desai" / "run.mcap").exists()
    prepare_out(out, force=True)
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    with pytest.raises(CliError, match="is a file, not a folder"):
        prepare_out(out / "mine.txt", force=True)
    assert (out / "mine.txt").read_text() == "mine"


@pytest.mark.parametrize(
    ("args", "wanted"),
    [
        (["--duration", "2e9"], ["--duration 2e+09: ", "<= 1e+09 s (the wire's time limit)"]),
        (
            ["narrow-passage-scheduled", "--duration", "50"],
            ["--duration 50: ", "formation.changes[0].t"],
        ),
    ],
)
def test_a_duration_the_scenario_cannot_take_names_the_flag_first(
    tmp_path: Path, args: list[str], wanted: list[str]
) -> None:
    line = one_line_error(formation("run", *args, cwd=tmp_path), "run")
    assert line.startswith(f"formation run: error: {wanted[0]}"), line
    assert wanted[1] in line, line


def test_recorder_out_where_nothing_can_be_written(tmp_path: Path) -> None:
    r = formation(
        "recorder", "paper-triangle", "--run-id", "r1", "--out", "/proc/x/run.mcap", cwd=tmp_path
    )
    line = one_line_error(r, "recorder")
    assert line.startswith("formation recorder: error: --out /proc/x/run.mcap: cannot create")


def test_router_and_deploy_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{bad")
    cases = [
        (["router", "--config", str(bad)], "formation router: error: --config "),
        (["deploy", "nosuch", "--out", str(tmp_path / "d")], "formation deploy: error: "),
    ]
    for args, prefix in cases:
        r = formation(*args, cwd=tmp_path, timeout=60)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(prefix), r.stderr
        assert ".rs:" not in r.stderr  # no zenoh source paths
    assert not (tmp_path / "d").exists()  # nothing written for a bad scenario

"""``formation sweep``: axes over scenario fields, executors, Ctrl-C and resume, its figures.

The sweeps here are real: every cell is a ``formation run`` of paper-triangle shortened to
20 s (about 2 s of wall time each), on the local executor, an embedded Dask cluster, a Dask
scheduler and worker started as plain processes (as the compose ``sweep`` profile starts
them), and Ray where it is installed.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from formation.world.scenario import load_scenario

from formation.overrides import CliError
from formation.sweep import plan, report
from formation.sweep.plan import Cell
from tests.test_router import wait_for

FORMATION = [sys.executable, "-m", "formation.cli"]
# A tiny grid whose cells differ (k_l and a 1.5 s latency both change the final e(F)).
GRID = ["paper-triangle", "--set", "duration=20", "--set", "control.k_l=1,2",
        "--latency", "0", "1.5", "--seeds", "1"]  # fmt: skip


def sweep(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*FORMATION, "sweep", *args], capture_output=True, text=True, timeout=timeout,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def processes_mentioning(text: str) -> list[str]:
    """Command lines of this machine's processes that contain ``text`` (the test's own dirs)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            out.append(f"{d.name}: {cmd}")
    return out


# -- the plan, without processes ---------------------------------------------------------------
def test_set_reaches_nested_fields_of_the_scenario_model():
    sc = load_scenario("paper-triangle")
    sc = plan.set_field(sc, "control.k_l", 1.5)
    sc = plan.set_field(sc, "formation.followers.f1.d_q", 3)
    sc = plan.set_field(sc, "robots.f2.mass", 12.5)
    sc = plan.set_field(sc, "robots.0.limits.v_wheel_max", 0.8)
    assert sc.control.k_l == 1.5 and sc.control.k_d == 3.0  # the rest of the table is kept
    assert sc.formation.followers["f1"].d_q == 3.0 and sc.formation.followers["f1"].l_q == 4.0
    assert sc.robot("f2").mass == 12.5 and sc.robot("f1").mass == 10.0
    assert sc.robot("leader").limits.v_wheel_max == 0.8
    again = load_scenario("paper-triangle")
    assert plan.set_field(again, "duration", 20).duration == 20.0


@pytest.mark.parametrize(
    "spec, words",
    [
        ("control.k_ll=1,2", ["control.k_ll", "did you mean 'k_l'"]),
        ("contrl.k_l=1", ["contrl", "did you mean 'control'"]),
        ("control.k_l=abc", ["control.k_l", "expected a number"]),
        ("robots.f7.mass=1", ["robots.f7", "ids leader, f1, f2"]),
        ("duration=-1", ["duration"]),
        ("control.k_l", ["expected FIELD=V1,V2"]),
        ("seed=1,2", ["--seeds"]),
    ],
)
def test_a_bad_axis_is_refused_by_the_scenario_model(spec, words):
    with pytest.raises(CliError) as e:
        axes = [plan.parse_set(spec)]
        plan.points("paper-triangle", axes, zipped=False, duration=None)
    for w in words:
        assert w in str(e.value)


def test_product_and_zip_of_axes():
    axes = [plan.parse_set("control.k_l=1,2,3"), plan.parse_set("faults.latency=0,0.5,1")]
    assert axes[1].name == "latency"  # the fault shorthand, as `formation run --latency`
    prod = plan.points("paper-triangle", axes, zipped=False, duration=20.0)
    zipped = plan.points("paper-triangle", axes, zipped=True, duration=20.0)
    assert len(prod) == 9 and len(zipped) == 3
    assert [p.params for p in zipped] == [
        (("control.k_l", "1"), ("latency", "0")),
        (("control.k_l", "2"), ("latency", "0.5")),
        (("control.k_l", "3"), ("latency", "1")),
    ]
    last = zipped[2].scenario
    assert last.control.k_l == 3.0 and last.duration == 20.0
    assert [lf.latency for lf in last.faults.links] == [1.0]
    with pytest.raises(CliError, match="--zip"):
        plan.points("paper-triangle", [*axes, plan.parse_set("duration=10,20")], True, None)
    assert len({c.name() for c in plan.cells(prod, [1, 2])}) == 18  # one directory per run


def test_the_csvs_write_never_alike_and_no_result_as_empty():
    cells = [Cell(0, (("latency", "0"),), 1), Cell(0, (("latency", "0"),), 2),
             Cell(1, (("latency", "1"),), 1)]  # fmt: skip
    rows = {
        cells[0].name(): {"summary": True, "final_error": 0.7, "time_to_converge": None,
                          "collisions": 0, "exit": 0},
        cells[1].name(): {"summary": True, "final_error": 0.9, "time_to_converge": None,
                          "collisions": 1, "exit": 0},
        cells[2].name(): {"summary": False, "exit": 1},
    }  # fmt: skip
    per_run = report.run_rows(cells, rows, ["latency"])
    assert [r["time_to_converge"] for r in per_run] == ["never", "never", ""]
    stats = report.aggregate(cells, rows)
    assert [s.row(["latency"])["time_to_converge"] for s in stats] == ["never", ""]
    assert stats[0].final_error == pytest.approx(0.8) and stats[0].collisions == 0.5
    table = report.format_table(stats, ["latency"])
    assert "never" in table and "nan" not in table


def test_colour_scales_start_at_zero_and_do_not_magnify_float_noise():
    assert report.scale([2.030e-7, 2.037e-7], floor=0.5) == (0.0, 0.5)
    assert report.scale([0.0, 0.0, None], floor=1.0) == (0.0, 1.0)
    assert report.scale([3.0, 7.5], floor=1.0) == (0.0, 7.5)


def test_one_field_gives_line_plots_and_two_give_heat_maps(tmp_path):
    def stats_for(axes):
        pts = plan.points("paper-triangle", axes, False, 20.0)
        cells = plan.cells(pts, [1])
        rows = {c.name(): {"summary": True, "final_error": 0.1 * c.point, "collisions": 0,
                           "time_to_converge": None if c.point % 2 else 12.0, "exit": 0}
                for c in cells}  # fmt: skip
        return report.aggregate(cells, rows)

    one = [plan.parse_set("control.k_l=1,2,3"),
           plan.Axis("compensation", ("on", "off"), (True, False))]  # fmt: skip
    assert report.figure(stats_for(one), one, 0.5, 20.0, tmp_path / "a.png", "t") == "lines"
    two = [plan.parse_set("control.k_l=1,2"), plan.parse_set("faults.loss=0,0.2")]
    assert report.figure(stats_for(two), two, 0.5, 20.0, tmp_path / "b.png", "t") == "heatmap"
    assert (tmp_path / "a.png").stat().st_size > 10_000
    assert (tmp_path / "b.png").stat().st_size > 10_000


# -- the command ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, words",
    [
        (["nosuch"], ["nosuch", "a built-in scenario", "paper-triangle"]),
        (["paper-triangl"], ["did you mean 'paper-triangle'"]),
        (["--set", "control.k_ll=1,2"], ["did you mean 'k_l'"]),
        (["--latency", "abc"], ["--latency", "expected a time in seconds"]),
        (["--loss", "0", "1.5"], ["--loss", "probability"]),
        (["--seeds", "0"], ["--seeds", ">= 1"]),
        (["--executor", "local", "--address", "tcp://127.0.0.1:1"], ["--address"]),
        (["--executor", "dask", "--address", "tcp://127.0.0.1:9"], ["no Dask scheduler"]),
    ],
)
def test_a_typo_costs_one_line_and_nothing_on_disk(tmp_path, args, words):
    out = tmp_path / "out"
    r = sweep(*args, "--out", str(out), timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in lines[0]
    assert not out.exists()


def test_help_says_the_defaults():
    r = sweep("--help", timeout=60)
    assert r.returncode == 0
    text = " ".join(r.stdout.split())
    for w in ["default paper-triangle", "default 2", "default local", "default runs/sweep",
              "latency 0 0.25 0.5 1 x loss 0 0.1 0.3 0.5", "--set FIELD=V1,V2,..."]:  # fmt: skip
        assert w in text, w
    assert "``" not in r.stdout and "_seconds" not in r.stdout


@pytest.fixture(scope="module")
def local_grid(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "sweep"
    r = sweep(*GRID, "--out", str(out), "--jobs", "2")
    assert r.returncode == 0, r.stderr
    assert "sweep: 4/4 runs done" in r.stdout
    return out


@pytest.mark.multiprocess
@pytest.mark.slow
def test_the_local_grid_is_complete_and_its_cells_differ(local_grid: Path):
    rows = read_csv(local_grid / "sweep.csv")
    assert [(r["control.k_l"], r["latency"]) for r in rows] == [
        ("1", "0"), ("1", "1.5"), ("2", "0"), ("2", "1.5")]  # fmt: skip
    assert all(r["exit"] == "0" and r["final_error"] for r in rows)
    assert len({r["final_error"] for r in rows}) == 4  # both fields reach the runs
    for name in os.listdir(local_grid / "runs"):
        assert (local_grid / "runs" / name / "run.mcap").stat().st_size > 0
    assert (local_grid / "sweep.png").stat().st_size > 10_000


@pytest.mark.multiprocess
@pytest.mark.slow
def test_an_embedded_dask_cluster_gives_the_same_csvs(local_grid: Path, tmp_path: Path):
    out = tmp_path / "dask"
    r = sweep(*GRID, "--out", str(out), "--executor", "dask", "--jobs", "2")
    assert r.returncode == 0, r.stderr
    assert "dask embedded" in r.stdout and "sweep: 4/4 runs done" in r.stdout
    for name in ("sweep.csv", "cells.csv"):
        assert (out / name).read_text() == (local_grid / name).read_text(), name
    assert processes_mentioning(str(tmp_path)) == []


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def compose_sweep_services() -> dict:
    """The compose file's services with the ``sweep`` profile, resolved by docker-compose."""
    from tests.test_compose import COMPOSE_BIN, compose_config

    if COMPOSE_BIN is None:
        pytest.skip("docker-compose is not installed (Debian package docker-compose)")
    return compose_config("--profile", "sweep")["services"]


def test_the_compose_sweep_profile_is_a_dask_cluster_and_its_client():
    services = compose_sweep_services()
    sched, worker, client = (services[n] for n in ("sweep-scheduler", "sweep-worker", "sweep"))
    for s in (sched, worker, client):
        assert s["profiles"] == ["sweep"] and s["image"] == services["router"]["image"]
    assert sched["entrypoint"] == ["dask", "scheduler"] and "8786" in sched["command"]
    assert worker["entrypoint"] == ["dask", "worker"]
    assert worker["command"][0] == "tcp://sweep-scheduler:8786"
    assert worker["command"][worker["command"].index("--resources") + 1].startswith("processes=")
    cmd = client["command"]
    assert cmd[0] == "sweep" and cmd[cmd.index("--executor") + 1] == "dask"
    assert cmd[cmd.index("--address") + 1] == "tcp://sweep-scheduler:8786"
    out = cmd[cmd.index("--out") + 1]
    assert "--shared-out" in cmd  # the workers write to the same volume as the client reads
    mounts = [{v.split(":")[1] for v in s["volumes"]} for s in (worker, client)]
    assert all(any(out.startswith(m + "/") for m in ms) for ms in mounts)
    assert client["depends_on"]["sweep-worker"]["condition"] == "service_healthy"


@pytest.fixture
def dask_cluster(tmp_path: Path):
    """The compose profile's Dask scheduler and worker, run as plain processes on loopback."""
    pytest.importorskip("distributed")
    services = compose_sweep_services()
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "cluster"
    logs.mkdir()
    (tmp_path / "worker-tmp").mkdir()
    swap = {"0.0.0.0": "127.0.0.1", "8786": str(port), "tcp://sweep-scheduler:8786": addr,
            "/tmp/dask": str(logs / "work")}  # fmt: skip
    bindir = Path(sys.executable).parent
    procs = []
    for name in ("sweep-scheduler", "sweep-worker"):
        s = services[name]
        argv = [str(bindir / s["entrypoint"][0]), *s["entrypoint"][1:], *s["command"]]
        argv = [swap.get(a, a) for a in argv]
        env = {**os.environ, **{k: str(v) for k, v in (s.get("environment") or {}).items()}}
        env["TMPDIR"] = str(tmp_path / "worker-tmp")  # where the worker's runs go
        with open(logs / f"{name}.log", "wb") as fh:
            procs.append(subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=env))
    try:
        wait_for(
            lambda: "Registered to" in (logs / "sweep-worker.log").read_text(errors="replace"),
            60.0, "the Dask worker to register",
        )  # fmt: skip
        yield addr
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.multiprocess
@pytest.mark.slow
def test_a_dask_scheduler_and_worker_processes_run_the_sweep(
    local_grid: Path, tmp_path: Path, dask_cluster: str
):
    out = tmp_path / "remote"
    r = sweep(*GRID, "--out", str(out), "--executor", "dask", "--address", dask_cluster)
    assert r.returncode == 0, r.stderr
    assert f"dask {dask_cluster}, 1 worker(s)" in r.stdout
    for name in ("sweep.csv", "cells.csv"):
        assert (out / name).read_text() == (local_grid / name).read_text(), name
    # not a shared path: each run's files came back from the worker into --out
    runs = sorted(os.listdir(out / "runs"))
    assert len(runs) == 4
    for name in runs:
        assert (out / "runs" / name / "run.mcap").stat().st_size > 0
        assert (out / "runs" / name / "summary.json").exists()
    assert processes_mentioning(str(tmp_path / "worker-tmp")) == []  # the worker's runs
    left = [n for n in os.listdir(tmp_path / "worker-tmp") if n.startswith("formation-sweep-")]
    assert left == []  # their temporary directories are gone


@pytest.mark.multiprocess
@pytest.mark.slow
def test_ray_gives_the_same_csvs(local_grid: Path, tmp_path: Path):
    pytest.importorskip("ray", reason="Ray is not installed (the `cluster` extra)")
    out = tmp_path / "ray"
    r = sweep(*GRID, "--out", str(out), "--executor", "ray", "--jobs", "2", timeout=300)
    assert r.returncode == 0, r.stderr
    for name in ("sweep.csv", "cells.csv"):
        assert (out / name).read_text() == (local_grid / name).read_text(), name
    assert processes_mentioning(str(tmp_path)) == []


@pytest.mark.multiprocess
@pytest.mark.slow
def test_a_drain_after_results_gives_no_cell_twice(monkeypatch):
    """LocalExecutor.results() called again (the sweep's drain after Ctrl-C) yields only what
    it has not yielded: before, it walked every future again."""
    from formation.sweep import executors

    monkeypatch.setattr(executors, "run_spec", lambda spec, stop: {"name": spec, "exit": 0})
    ex = executors.LocalExecutor(jobs=2)
    try:
        ex.submit(["a", "b", "c"])
        first = sorted(r["name"] for r in ex.results())
        assert first == ["a", "b", "c"]
        assert list(ex.results(timeout=1.0)) == []
    finally:
        ex.close()


@pytest.mark.parametrize("executor", ["local", "dask", "ray"])
def test_ctrl_c_keeps_what_finished_and_resume_runs_the_rest(
    local_grid: Path, tmp_path: Path, executor: str
):
    if executor == "ray":
        pytest.importorskip("ray", reason="Ray is not installed (the `cluster` extra)")
    out = tmp_path / "int"
    # its own process group, which gets the SIGINT, as a terminal's Ctrl-C reaches every
    # process of the foreground job (an embedded cluster's processes too)
    proc = subprocess.Popen(
        [*FORMATION, "sweep", *GRID, "--out", str(out), "--jobs", "1", "--executor", executor],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    rows = out / "rows.jsonl"
    try:
        wait_for(lambda: rows.exists() and rows.read_text().count("\n") >= 1, 120.0,
                 "the first run to finish")  # fmt: skip
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "--resume" in stderr
    # each finished cell is in rows.jsonl once (the drain after Ctrl-C walked every future
    # again and wrote a finished cell twice)
    names = [json.loads(line)["name"] for line in rows.read_text().splitlines()]
    assert len(names) == len(set(names)), names
    kept = read_csv(out / "sweep.csv")
    assert 1 <= len(kept) < 4
    assert all(r["exit"] == "0" for r in kept)
    assert (out / "sweep.png").exists() and (out / "cells.csv").exists()
    assert processes_mentioning(str(out)) == []  # no run outlived its stopped task

    r = sweep("--resume", str(out))
    assert r.returncode == 0, r.stderr
    assert f"{len(kept)} done before" in r.stdout
    assert r.stdout.count("runs done") == 4 - len(kept)
    for name in ("sweep.csv", "cells.csv"):
        assert (out / name).read_text() == (local_grid / name).read_text(), name


def test_resume_refuses_a_changed_sweep(tmp_path: Path):
    r = sweep("--resume", str(tmp_path), timeout=60)
    assert r.returncode == 2 and "no sweep there" in r.stderr
    (tmp_path / "sweep.json").write_text('{"argv": ["--seeds", "1"]}')
    r = sweep("--resume", str(tmp_path), "--seeds", "3", timeout=60)
    assert r.returncode == 2 and "--seeds" in r.stderr and len(r.stderr.splitlines()) == 1

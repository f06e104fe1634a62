"""formation.api: run() is `formation run` (the same summary), frames() is the log, load(), sweep().

The runs are real and short (paper-triangle cut to 10 s: a few seconds of wall time each). The
expected values come from elsewhere than formation.api: the CLI's own summary.json, and the log
read with the standard ``mcap`` reader (not the project's).
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

import formation.api as fa

FORMATION = [sys.executable, "-m", "formation.cli"]
SEED = 4
DURATION = 10.0
# What differs between two runs of the same scenario and seed: the wall clock (run id, wall
# time, the recorder's command line with its port and folder), the folder, and the log's
# size and message count through the hello handshake (how many hellos the recorder sent
# before the world heard it is a matter of wall-clock timing).
VARYING = {"run_id", "wall_s", "path", "bytes_total", "messages_read"}
VARYING_METADATA = {"run_id", "command"}

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[fa.Run, Path]:
    """The same scenario and seed through the API and through the CLI."""
    d = tmp_path_factory.mktemp("api")
    api_run = fa.run("paper-triangle", seed=SEED, duration=DURATION, out=d / "api")
    cli = d / "cli"
    argv = [*FORMATION, "run", "paper-triangle", "--seed", str(SEED), "--duration"]
    argv += [str(DURATION), "--out", str(cli), "--quiet"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    return api_run, cli


def _comparable(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in VARYING}
    out["metadata"] = {k: v for k, v in summary["metadata"].items() if k not in VARYING_METADATA}
    return out


def test_run_summary_is_the_cli_summary(runs):
    api_run, cli = runs
    assert api_run.returncode == 0
    assert api_run.summary == json.loads((api_run.path / "summary.json").read_text())
    want = json.loads((cli / "summary.json").read_text())
    assert _comparable(api_run.summary) == _comparable(want)
    assert api_run.summary["t_end"] == DURATION and api_run.summary["failure"] is None


def _standard_reader(path: Path) -> dict[str, list[tuple[float, dict]]]:
    """Every JSON message of the log by topic, read with the mcap package's own reader."""
    out: dict[str, list[tuple[float, dict]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append(
                (message.log_time / 1e9, json.loads(message.data))
            )
    return out


def test_frames_are_the_logged_poses_modes_and_errors(runs):
    api_run, _ = runs
    df = api_run.frames()
    assert list(df.columns[: len(fa.FRAME_COLUMNS)]) == list(fa.FRAME_COLUMNS)
    log = _standard_reader(api_run.mcap)
    poses = log["/world/poses"]
    robots = ["leader", "f1", "f2"]
    assert len(poses) == DURATION + 1  # ticks 0..10 s at T = 1 s
    assert len(df) == len(poses) * len(robots)
    errors = {round(t, 6): m for t, m in log["/formation/error"]}
    rows = df.set_index(["t", "robot"])
    for t, msg in poses:
        for rid in robots:
            row = rows.loc[(t, rid)]
            p = msg["robots"][rid]
            for col in ("x", "y", "yaw", "v", "omega"):
                assert row[col] == p[col], (t, rid, col)
            assert row["e_F"] == errors[round(t, 6)]["e_F"]
            if rid == "leader":
                assert math.isnan(row["d"]) and math.isnan(row["l"])
            else:
                fol = errors[round(t, 6)]["followers"][rid]
                assert (row["d"], row["l"]) == (fol["d"], fol["l"])
    for rid in robots:
        want = [m["mode"] for _, m in log[f"/agents/{rid}/status"]]
        assert list(df[df.robot == rid]["mode"]) == want
        cmds = [m["speed"] for _, m in log[f"/wire/robot/{rid}/cmd"]]
        assert list(df[df.robot == rid]["v_cmd"]) == cmds
    assert set(df[df.robot == "leader"]["mode"]) == {"LEAD"}


def test_load_a_folder_and_an_mcap_file(runs, tmp_path):
    api_run, cli = runs
    folder = fa.load(cli)
    assert folder.path == cli and folder.mcap == cli / "run.mcap"
    assert folder.summary == json.loads((cli / "summary.json").read_text())
    assert folder.frames().equals(fa.load(cli / "run.mcap").frames())
    # a log alone, away from its summary: the summary is computed from the log
    lone = tmp_path / "copy.mcap"
    shutil.copyfile(api_run.mcap, lone)
    computed = fa.load(lone).summary
    for key in ("final_e_F", "min_spacing", "modes", "messages", "t_end", "collisions"):
        assert computed[key] == api_run.summary[key], key
    assert fa.load(lone).frames().equals(api_run.frames())


def test_load_says_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such run folder"):
        fa.load(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="no run.mcap"):
        fa.load(tmp_path)
    (tmp_path / "x.mcap").write_bytes(b"not a log at all")
    with pytest.raises(ValueError, match="not an MCAP log"):
        fa.load(tmp_path / "x.mcap")


def test_bad_input_is_a_value_error_with_the_cli_line(tmp_path):
    with pytest.raises(ValueError, match="no such fault"):
        fa.run("paper-triangle", faults={"lag": 1.0}, out=tmp_path / "a")
    with pytest.raises(ValueError, match="no_such_field"):
        fa.run("paper-triangle", set={"control.no_such_field": 1}, out=tmp_path / "b")
    with pytest.raises(ValueError, match="--loss"):  # the launcher's own exit 2
        fa.run("paper-triangle", faults={"loss": 1.5}, out=tmp_path / "c")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "summary.json").write_text("{}")
    with pytest.raises(ValueError, match="holds a run already"):  # its own check and the CLI's
        fa.run("paper-triangle", set={"control.k_l": 1.0}, out=tmp_path / "d")
    with pytest.raises(ValueError, match="holds a run already"):
        fa.run("paper-triangle", out=tmp_path / "d")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["summary.json"]


def test_frames_without_pandas_names_the_extra(runs, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match=r"formation-zenoh\[api\]"):
        runs[0].frames()


def test_sweep_returns_the_cells(tmp_path):
    df = fa.sweep(
        "paper-triangle",
        set={"control.k_l": [2.0]},
        seeds=1,
        duration=DURATION,
        out=tmp_path / "sw",
    )
    assert list(df["control.k_l"]) == [2.0]
    assert list(df["runs"]) == [1] and list(df["completed"]) == [1]
    summary = json.loads(next((tmp_path / "sw" / "runs").glob("*/summary.json")).read_text())
    assert df["final_error"].iloc[0] == pytest.approx(summary["final_e_F"], rel=1e-12)
    assert df.attrs["path"] == str(tmp_path / "sw")


def test_frames_hold_a_user_laws_info(tmp_path):
    """A law of one's own on f1 (tests/test_checklaw.py's Good: info {"speed": its v}): its
    numbers are columns info.<key>, as the log's statuses hold them."""
    root = Path(__file__).resolve().parent.parent
    r = fa.run(
        "paper-triangle",
        duration=5.0,
        set={"robots.f1.law": "tests.test_checklaw:Good"},
        env={"PYTHONPATH": str(root)},
        out=tmp_path / "law",
    )
    df = r.frames()
    assert "info.speed" in df.columns
    log = _standard_reader(r.mcap)
    want = [m.get("info", {}).get("speed", math.nan) for _, m in log["/agents/f1/status"]]
    got = list(df[df.robot == "f1"]["info.speed"])
    assert len(got) == len(want) == 6
    same = [g == w or (math.isnan(g) and math.isnan(w)) for g, w in zip(got, want, strict=True)]
    assert same == [True] * 6
    assert not all(math.isnan(g) for g in got)  # the law ran and logged
    assert df[df.robot == "f2"]["info.speed"].isna().all()  # the paper's law logs no speed

"""``python3 dev.py figures`` (formation.figures): the measured blocks of the README and docs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from formation import figures

REPO = Path(__file__).resolve().parents[1]

TEXT = """# Title

<!-- figures:a -->
old a
<!-- /figures -->

middle

<!-- figures:b -->
old b
<!-- /figures -->
"""


def test_replace_blocks_replaces_only_the_named_blocks():
    assert figures.blocks_in(TEXT) == {"a": "old a\n", "b": "old b\n"}
    out = figures.replace_blocks(TEXT, {"b": "new b\nline 2"})
    assert figures.blocks_in(out) == {"a": "old a\n", "b": "new b\nline 2\n"}
    assert out.replace("new b\nline 2", "old b") == TEXT
    assert figures.replace_blocks(out, {"b": "old b\n"}) == TEXT


@pytest.mark.parametrize(
    "bad",
    [
        "<!-- figures:a -->\nno end\n",
        TEXT + "<!-- figures:a -->\nagain\n<!-- /figures -->\n",
    ],
)
def test_broken_markers_are_refused(bad):
    with pytest.raises(figures.FiguresError):
        figures.blocks_in(bad)


def test_every_block_has_its_markers_once_in_the_files():
    names = []
    for rel in figures.FILES:
        names += list(figures.blocks_in((REPO / rel).read_text(encoding="utf-8")))
    assert sorted(names) == sorted(figures.BLOCKS)


def _copy_docs(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    for rel in figures.FILES:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / rel, root / rel)
    return root


def test_unknown_block_is_one_line_exit_2_and_nothing_written(tmp_path, capsys):
    root = _copy_docs(tmp_path)
    before = {rel: (root / rel).read_text() for rel in figures.FILES}
    rc = figures.main(["--only", "nope", "--root", str(root), "--work", str(tmp_path / "w")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--only" in err[0] and "nope" in err[0]
    assert {rel: (root / rel).read_text() for rel in figures.FILES} == before


@pytest.mark.multiprocess
def test_deterministic_blocks_match_a_fresh_run(tmp_path, capsys):
    """The run sample (README) and the frames table (docs/paper-comparison.md) equal what a
    fresh `formation run paper-triangle` and the kinematic loop give now. (The paper, sweep
    and circles blocks are deterministic too but take minutes: `python3 dev.py figures
    --check` checks them.)"""
    root = _copy_docs(tmp_path)
    args = ["--only", "run-sample", "frames", "--root", str(root), "--work", str(tmp_path / "w")]
    rc = figures.main([*args, "--check"])
    out = capsys.readouterr().out
    assert rc == 0, out
    # and a stale block is found and rewritten
    readme = root / "README.md"
    stale = figures.replace_blocks(readme.read_text(), {"run-sample": "stale\n"})
    readme.write_text(stale)
    assert figures.main([*args, "--check"]) == 1
    assert "stale: README.md:run-sample" in capsys.readouterr().out
    assert figures.main(args) == 0
    assert readme.read_text() == (REPO / "README.md").read_text()


def test_kinematic_loop_is_judged_like_the_networked_runs():
    """The table1-loops block's kinematic column: the experiment's own gains run in the loop,
    and the claims of ``formation paper`` read its series (7a: e(F)'s graced time to converge,
    recomputed here from the loop's e(F) and the leader's switches)."""
    from formation import metrics
    from formation.paper.claims import claims_convergence, gains_in_effect

    m = figures.kinematic_measured("triangle-constant", delayed=True)
    assert (m.gains.variable_gains, m.gains.k_1, m.gains.k_2) == (False, 0.02, 0.6)
    g = gains_in_effect(m, m.followers[0], None)
    assert g["otr_ticks"] > 0 and g["k_1"] == pytest.approx(0.02) and g["k_2"] == pytest.approx(0.6)
    row = claims_convergence({"triangle-variable": m})[0]
    inside = [(t, e) for t, e in zip(m.t, m.e_F, strict=True) if t <= m.t_eval + 1e-9]
    want = metrics.time_to_converge_graced(inside, m.band, m.switches, metrics.SWITCH_GRACE)
    assert row.values["time_to_converge"] == want and want is not None


def _bench():
    """bench/bench_lockstep.py as a module (bench/ is scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "bench_lockstep", REPO / "bench" / "bench_lockstep.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_lockstep_table_is_made_from_the_benchs_json():
    """The README's performance table (block lockstep) holds the bench's figures: ratios of
    one measurement's system and floors, medians over measurements, a failed variant named."""
    b = _bench()

    def system(tps: float, lag: float) -> dict:
        rss = {"world": 50.0, "recorder": 45.0, "agent_max": 39.5, "agent_median": 39.0}
        return {
            "ticks": 1000, "ticks_per_s": tps, "sim_per_wall": tps / 10, "recorder_lag_s": lag,
            "wall_total_s": 9.0, "rss_mb": {**rss, "total": 250.0},
            "cpu_s": {"world": 1.0, "recorder": 1.0, "agents": 3.0},
        }  # fmt: skip

    runs = []
    for scale in (1.0, 3.0):  # two measurements: the median is their mean here
        run = {
            "n": 3,
            "system": {"router/tick": system(400 * scale, 0.05), "peer/tick": {"error": "x"}},
            "floor": {"ticks_per_s": 1000 * scale},
            "wire_floor": {"ticks_per_s": 800 * scale, "cpu_ms_per_tick": 2.0},
            "wire_floor_frames": {"ticks_per_s": 500 * scale, "cpu_ms_per_tick": 2.6},
            "raw_floor": {"ticks_per_s": 2000 * scale},
        }
        f = b.figures(run, 3)
        f["load_average"] = [1.5 * scale, 1.0, 1.0]
        runs.append(f)
    s = runs[0]["system"]["router/tick"]
    assert (s["system_raw"], s["system_wire"], runs[0]["floor_raw"]) == (0.2, 0.5, 0.5)
    assert "peer/tick" not in runs[0]["system"]
    # 1/500 - 1/800 s per tick over 3 frames in every output, 3 agents
    assert abs(runs[0]["frame_cost_us"] - 250.0) < 1e-9
    assert abs(runs[0]["frame_cost_us_per_agent"] - 250.0 / 3) < 1e-9
    doc = {
        "command": "python bench/bench_lockstep.py --n 3",
        "ticks": 1000,
        "cores": 2,
        "transport": "batched",
        "variants": [["router", "tick"], ["peer", "tick"]],
        "results": [{"n": 3, "runs": runs, "errors": [], "median": b.median_of(runs)}],
        "paper_triangle": [{"wall_s": 2.5, "exit": 0}],
        "sweep_cell": [{"wall_s": 6.25, "exit": 0}],
    }
    lines = figures.lockstep_table(b.finite(doc)).splitlines()
    row = next(ln for ln in lines if ln.startswith("| 3 | router, recorder per tick |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:12] == [
        "800 (80.0x)", "2000", "1600", "4000", "0.20", "0.50", "0.80", "0.50", "0.05", "5.00"
    ]  # fmt: skip
    assert any(ln.startswith("| 3 | peer, recorder per tick | failed") for ln in lines)
    text = "\n".join(lines)
    assert "load average 1.50-4.50" in text and "python bench/bench_lockstep.py --n 3" in text
    assert "167 µs of the tick" in text  # the median of 250 and 250/3
    assert "200 µs of CPU per tick" in text  # (2.6 - 2.0) ms over 3 frames
    assert "2.50 s" in text and "6.25 s" in text

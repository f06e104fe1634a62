"""``python3 dev.py figures`` (tools.figures): the measured blocks of the README and docs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tools import figures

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


def _printed_measures(**over) -> dict:
    m = {
        "f2_d0": -10.0, "f2_dq": -2.0, "f2_dmax": 7.25, "f2_t_dmax": 53.0, "f2_head": 0.8249,
        "f2_head_at": "40-45 s", "f1_dmin": 4.78, "f1_dmax": 6.9, "f1_dq": 2.0, "f1_head": 0.551,
        "e_d1": 3.0, "k1e": 0.0544, "omega_p": 0.0563, "f1_v0": "-0.38, 0.02",
        "t_f1_v0": "1-2 s", "radius": 12.0, "v_arc": 0.676, "v_sdr": 0.0381, "dsigma": 2.848,
        "t_straight": "61-98 s", "v_straight": 0.79,
        "stand": {"f1": ("72-98 s", 72.0, 9.2, 98.0, 29.0), "f2": ("82 s", 82.0, 7.6, 82.0, 7.6)},
        "t_switch": 99.0, "d1_switch": 22.4, "d2_switch": -11.7, "final_e_F": 82.23,
    }  # fmt: skip
    m.update(over)
    return m


def test_the_printed_loop_block_formats_its_measures_and_links_both_figures():
    """Block printed-loop's text: the measures as given (rounded), the spacing's growth rate
    computed from the standing span's ends, a one-tick span without a rate, both images."""
    text = figures.printed_text(_printed_measures(), {"printed": 31.4882, "pursuit": 0.0001})
    assert "from -10.0 m through d_q = -2 m to +7.2 m at 53 s" in text  # 7.25 rounds to even
    assert "up to 0.82 rad off the reference direction, at 40-45 s" in text
    assert "k_1 e = 0.054 rad/s against omega_p = 0.056 rad/s" in text
    assert "l_1 9.2 m at 72 s, 29.0 m at 98 s, 0.76 m/s)" in text  # (29.0 - 9.2) / 26
    assert "f2 at 82 s (l_2 7.6 m at 82 s, 7.6 m at 82 s)" in text
    assert "d_2 = -11.7 m; final e(F) 82.2 m." in text
    assert "printed 31.488 m, pursuit 0.000 m" in text
    for n in figures.PRINTED_FIGURES:
        assert f"(figures/printed-vs-pursuit-{n}.png)" in text
    assert "stands (|v| < 0.01 m/s): none;" in figures.printed_text(_printed_measures(stand={}))
    assert "Networked" not in figures.printed_text(_printed_measures())


def test_the_printed_loop_measures_come_from_the_kinematic_loop():
    """The kinematic half of printed-loop (under a second): what
    test_printed_form_on_paper_triangle_oscillates_in_otr_and_stops_in_sdr_on_straights
    asserts, and eq 21's lag distance from its own speed row."""
    m = figures.printed_kinematic()
    assert m["f2_d0"] < -9.0 and m["f2_dmax"] > 3.0 and m["final_e_F"] > 10.0
    assert m["v_sdr"] == pytest.approx(m["radius"] * (m["v_arc"] / m["radius"]) ** 2)
    assert m["dsigma"] ** 2 / m["radius"] == pytest.approx(m["v_arc"])  # |k| dsigma^2 / T = v_p
    assert m["stand"] and all(lb > la for _, _, la, _, lb in m["stand"].values())


def test_the_eqs_9_13_block_reads_the_followers_log_lines():
    log = (
        "2026-12-16 10:58:52,640 INFO formation.agent: agent f1 done at tick 200\n"
        "2026-12-16 10:58:52,640 INFO formation.agent: f1: eqs 9-13 carried the state "
        "across 159 switches, max |d - d(poses)| 1.23e-10 m\n"
    )
    other = "x INFO formation.agent: f2: eqs 9-13 carried the state across 7 switches, max |d - d(poses)| 0 m\n"  # noqa: E501
    net = figures.carried_in_logs([log, "leader: nothing here\n", other])
    assert net == {"f1": (159, 1.23e-10), "f2": (7, 0.0)}
    text = figures.carry_text([("-1/12, +1/15", True, 92, 1.51e-14)], net)
    lines = text.splitlines()
    assert len(lines) == 2 + 1 + 2
    want = "| kinematic, ticks (the larger of the followers) | -1/12, +1/15 | one period late |"
    assert lines[2] == want + " 92 | 1.5e-14 m |"
    assert (
        "| networked paper-triangle, f1's log |" in lines[3] and "| 159 | 1.2e-10 m |" in lines[3]
    )
    assert lines[4].endswith("| 7 | 0 m |")


def test_the_arc_fitting_block_formats_the_fit_and_the_run():
    fit = {"waypoints": 36, "arcs": 18, "k_abs_max": 0.12796, "k_max": 0.15, "dist_max": 1.9699,
           "dist_mean": 0.7175, "end": 1e-14, "length": 173.478, "eq6_n": 2,
           "fitted_points": 37, "samples": 37}  # fmt: skip
    s = {"time_to_converge": 10.0, "time_to_converge_strict": None, "final_e_F": 0.0002,
         "collisions_robot_robot": 0, "collisions_robot_obstacle": 2}  # fmt: skip
    text = figures.waypoint_text(fit, s)
    assert text.startswith("36 waypoints fitted by 18 arcs (173.5 m), |k| <= 0.128 1/m")
    assert "within 1.97 m of the fitted path (mean 0.72 m)" in text
    assert "from 10 s (strict never), final 0.000 m, collisions r-r / r-o 0 / 2." in text
    assert "Networked" not in figures.waypoint_text(fit, None)
    assert "Eq 6 gives N = 2 samples" in text and "eq 6 has no effect here" in text
    assert "eq 6's N decides" in figures.waypoint_text({**fit, "eq6_n": 40, "samples": 40}, s)
    real = figures.waypoint_fit()  # the fit itself is cheap: the built-in's own numbers
    assert real["k_abs_max"] <= real["k_max"] + 1e-12 and real["end"] < 1e-6
    assert 0.0 < real["dist_mean"] <= real["dist_max"]
    # the leader fits its start and the 36 waypoints of the scenario file
    assert real["fitted_points"] == 37
    assert real["samples"] == max(real["eq6_n"], real["fitted_points"], 3)


def test_the_arc_fitting_table_has_one_row_per_variant_and_five_columns():
    fit = {"waypoints": 3, "arcs": 2, "k_abs_max": 0.1, "k_max": 0.15, "dist_max": 1.0,
           "dist_mean": 0.5, "end": 0.0, "length": 10.0, "at_k_max": 0, "eq6_n": 2,
           "fitted_points": 4, "samples": 4}  # fmt: skip
    variants = [
        {**fit, "samples_per_arc": 2, "look_ahead": 1},
        {**fit, "samples_per_arc": 5, "look_ahead": 0, "at_k_max": 6, "end": 39.04},
    ]
    rows = [ln for ln in figures.waypoint_text(fit, None, variants).splitlines() if ln[:1] == "|"]
    assert len(rows) == 4 and all(r.count("|") == 6 for r in rows)  # no stray | in a cell
    assert rows[3] == "| 5, 0 | 2 | 39.04 m | 1.00 m | 6 |"

"""Review: every figure written from a run, a truncated run, two runs compared, the CLI, its
one-line refusals, outages and counters across restarts, labels from differences, fault
spans per kind, drops as a rug, legends and text inside the figure, and the animation."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")  # no display; review builds Figure objects (no pyplot state to close)

from formation.world import mcaplog
from formation.world.mcaplog import read_log

from formation import metrics, review
from tests.test_mcaplog import HANDOVER, SLOTS, Synthetic, write_synthetic_run


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Synthetic, Synthetic]:
    d = tmp_path_factory.mktemp("review")
    a = write_synthetic_run(d / "a.mcap", tau=12.0, label="fast")
    b = write_synthetic_run(d / "b.mcap", tau=20.0, label="slow", faults=False)
    return a, b


@pytest.fixture(scope="module")
def single(runs, tmp_path_factory) -> review.ReviewResult:
    return review.review([runs[0].path], str(tmp_path_factory.mktemp("out1")))


def _labels(fig) -> list[list[str]]:
    return [[ln.get_label() for ln in ax.get_lines()] for ax in fig.axes]


def test_review_writes_every_figure(single):
    assert set(single.figures) == set(review.FIGURES)
    for path in single.figures.values():
        p = Path(path)
        assert p.is_file() and p.stat().st_size > 10_000
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert single.summaries[0].label == "fast"


def test_offsets_and_spacings_have_measured_and_desired_lines(single, runs):
    syn = runs[0]
    for plot, key, desired in (
        (review.plot_offsets, "d", "d_q"),
        (review.plot_spacings, "l", "l_q"),
    ):
        fig = plot(single.runs)
        assert len(fig.axes) == len(SLOTS)
        for i, (ax, fid) in enumerate(zip(fig.axes, sorted(SLOTS), strict=True)):
            lines = {ln.get_label(): ln for ln in ax.get_lines()}
            measured = lines[f"${key}_{{{i + 1}}}$ ({fid})"]
            want = [fm for _, fm in read_log(syn.path).channels["/formation/error"]]
            assert list(measured.get_ydata()) == [m["followers"][fid][key] for m in want]
            q = lines["_desired"]
            value = SLOTS[fid][0 if key == "d" else 1]
            assert set(q.get_ydata()) == {value}
            assert q.get_linestyle() == "--"
            assert ax.get_ylabel().endswith("[m]")
        # faults shaded and collisions marked, each once in the figure's one legend
        legend = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "partition" in legend and "collision" in legend
        assert f"desired ${desired.replace('_', '_{')}}}$" in legend and "measured" in legend
        assert len(legend) == len(set(legend))
        assert fig.axes[-1].get_xlabel() == "time t [s]"
        assert fig.get_suptitle()


def test_error_figure_has_band_and_converge_mark(single, runs):
    fig = review.plot_error(single.runs)
    ax = fig.axes[0]
    labels = _labels(fig)[0]
    tc = single.summaries[0].time_to_converge
    name = f"fast: e(F), converged {tc:.1f} s"
    assert name in labels and "band $e_2$ = 0.5 m" in labels
    e_line = next(ln for ln in ax.get_lines() if ln.get_label() == name)
    assert list(e_line.get_ydata()) == [e for _, e in runs[0].e_F]
    assert any(list(ln.get_xdata()) == [tc, tc] for ln in ax.get_lines())
    assert ax.get_ylabel() == "formation error e(F) [m]"


def test_modes_figure_rows_and_handover(single):
    fig = review.plot_modes(single.runs)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_yticklabels()] == sorted(HANDOVER)
    bars = ax.collections
    assert len(bars) >= 2 * len(HANDOVER)  # an OTR and an SDR bar per follower
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert sorted(float(m.get_xdata()[0]) for m in marks) == sorted(HANDOVER.values())
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "OTR" in legend and "SDR" in legend and "first OTR→SDR" in legend


def test_paths_figure_has_robots_snapshots_obstacles_collisions(single):
    fig = review.plot_paths(single.runs)
    ax = fig.axes[0]
    labels = [ln.get_label() for ln in ax.get_lines()]
    for name in ("L (leader)", "f1 (follower)", "f2 (follower)", "formation snapshots"):
        assert name in labels
    assert "collision" in labels and "obstacles" in labels
    snaps = [ln for ln in ax.get_lines() if ln.get_color() == "#555555"]
    assert len(snaps) == 8
    assert all(len(s.get_xdata()) == 4 for s in snaps)  # triangle L-f1-f2 closed
    assert len(ax.patches) == 3  # circle + box + arena
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"


def test_two_runs_overlaid_and_labelled(runs, tmp_path):
    res = review.review([r.path for r in runs], str(tmp_path), labels=["k const", "k var"])
    assert [s.label for s in res.summaries] == ["k const", "k var"]
    fig = review.plot_error(res.runs)
    labels = _labels(fig)[0]
    assert any(x.startswith("k const: e(F)") for x in labels)
    assert any(x.startswith("k var: e(F)") for x in labels)
    fig = review.plot_offsets(res.runs)
    labels = _labels(fig)[0]
    assert "k const: $d_{1}$ (f1)" in labels and "k var: $d_{1}$ (f1)" in labels
    paths = [a for a in review.plot_paths(res.runs).axes if a.get_visible()]
    assert len(paths) == 2
    assert [t.get_text() for t in review.plot_modes(res.runs).axes[0].get_yticklabels()] == [
        "k const: f1",
        "k const: f2",
        "k var: f1",
        "k var: f2",
    ]
    # the slower run converges later
    assert res.summaries[1].time_to_converge > res.summaries[0].time_to_converge
    assert "k const" in res.format_table() and "k var" in res.format_table()


def test_truncated_run_still_gives_figures_and_reports_loss(runs, tmp_path):
    data = Path(runs[0].path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.55)])
    res = review.review([str(cut)], str(tmp_path / "out"))
    s = res.summaries[0]
    # no world's end and no planned duration in this log: the loss is unknown, not guessed
    assert s.truncated and s.bytes_lost > 0 and math.isnan(s.seconds_lost)
    assert s.label.endswith("(truncated)")
    for path in res.figures.values():
        assert Path(path).stat().st_size > 10_000
    e_line = next(
        ln
        for ln in review.plot_error(res.runs).axes[0].get_lines()
        if "e(F)" in str(ln.get_label())
    )
    n = len(e_line.get_xdata())
    assert 0.3 * len(runs[0].e_F) < n < len(runs[0].e_F)
    assert list(e_line.get_ydata()) == [e for _, e in runs[0].e_F[:n]]


def test_review_error_agrees_with_recomputed(single):
    """The review's e(F) (from /formation/error) against e(F) recomputed from /world/poses and
    /formation/spec alone."""
    r = single.runs[0]
    rec = metrics.recompute_error(r.log)
    assert len(rec) == len(r.e_F)
    for (t, e), t_r, e_r in zip(rec, r.t_err, r.e_F, strict=True):
        assert t == pytest.approx(t_r) and e == pytest.approx(e_r, abs=1e-6)


def test_cli(runs, tmp_path, capsys):
    out = tmp_path / "cli"
    rc = review.main(
        [runs[0].path, runs[1].path, "--out", str(out), "--label", "A", "--label", "B"]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "final e(F) [m]" in text and "A" in text and "B" in text
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{n}.png" for n in review.FIGURES)
    assert review.main([str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and err.count("\n") == 1
    assert review.main([runs[0].path, "--label", "a", "--label", "b", "--out", str(out)]) == 2


def test_foxglove_layout_refers_to_recorded_channels():
    import json

    layout = json.loads(
        (Path(mcaplog.__file__).parent / "foxglove" / "formation-layout.json").read_text()
    )
    panels = layout["configById"]

    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    kinds = {pid.split("!")[0] for pid in panels}
    assert {"3D", "Plot", "StateTransitions"} <= kinds
    assert panels["3D!formation"]["topics"]["/scene"]["visible"] is True
    topics = set()
    for cfg in panels.values():
        for p in cfg.get("paths", ()):
            topics.add(p["value"].split(".")[0])
    assert topics == {
        "/formation/error",
        "/formation/spec",
        "/agents/f1/status",
        "/agents/f2/status",
        "/agents/leader/status",
    }
    modes = [p["value"] for p in panels["StateTransitions!formation-modes"]["paths"]]
    assert all(v.endswith("/status.mode") for v in modes)


def test_ticks_missing_from_the_log_are_hatched_and_counted(runs, tmp_path):
    from formation.world.mcaplog import LogWriter

    full = read_log(runs[0].path)
    gapped = tmp_path / "gapped.mcap"
    with LogWriter(str(gapped), {"scenario": "synthetic-arc", "label": "gapped"}) as w:
        for channel in ("/world/poses", "/formation/spec", "/formation/error"):
            for t, m in full.channels[channel]:
                if not 40.0 < t < 50.0:  # what a recorder without its link never got
                    w.write(channel, t, m)
    res = review.review([str(gapped)], str(tmp_path / "figs"))
    s = res.summaries[0]
    assert s.ticks_missing == 99 and s.log_gaps == [pytest.approx((40.1, 49.9))]
    fig = review.plot_error(res.runs)
    ax = fig.axes[0]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "not recorded" in legend
    hatched = [p for p in ax.patches if p.get_hatch() == "//"]
    assert len(hatched) == 1
    box = hatched[0].get_bbox()  # in data x, axes y
    assert (box.x0, box.x1) == (pytest.approx(40.1), pytest.approx(49.9))
    assert "99 ticks (t=40.1-49.9 s)" in res.format_table()


# ---------------------------------------------------------------------------------------------
# The command: a run's folder, the default output next to the log, one-line refusals


@pytest.fixture
def run_dir(runs, tmp_path) -> Path:
    """A run's folder as the launcher leaves it: run.mcap and summary.json."""
    d = tmp_path / "run-1"
    d.mkdir()
    shutil.copy(runs[0].path, d / "run.mcap")
    (d / "summary.json").write_text('{"label": "fast"}\n')
    return d


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("formation review: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def test_cli_takes_a_run_folder_and_writes_next_to_its_log(run_dir, capsys):
    assert review.main([str(run_dir)]) == 0
    out = capsys.readouterr().out
    figs = run_dir / "figures"
    assert sorted(p.name for p in figs.iterdir()) == sorted(f"{n}.png" for n in review.FIGURES)
    assert f"review: figures in {figs}" in out
    # its MCAP file gives the same place
    assert review.main([str(run_dir / "run.mcap"), "--format", "svg"]) == 0
    assert (figs / "paths.svg").read_text()[:200].lstrip().startswith(("<?xml", "<svg"))


def test_help_shows_the_default_output_folder(capsys):
    with pytest.raises(SystemExit) as e:
        review.main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "default: RUN/figures next to the first run's log" in text
    assert "png,pdf,svg" in text and "examples:" in text


@pytest.mark.parametrize(
    "name, content, why",
    [
        ("some.toml", b'name = "x"\nduration = 10.0\n', "not an MCAP file"),
        ("summary.json", b'{"label": "x"}\n', "not an MCAP file"),
        ("empty.mcap", b"", "empty file"),
        ("notes.txt", b"hello\n", "not an MCAP file"),
        ("binary.mcap", bytes(range(256)), "not an MCAP file"),
    ],
)
def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path, capsys, name, content, why):
    bad = tmp_path / name
    bad.write_bytes(content)
    before = sorted(tmp_path.iterdir())
    assert review.main([str(bad)]) == 2
    assert why in _one_line_error(capsys)
    assert sorted(tmp_path.iterdir()) == before  # no figures folder made, nothing written


def test_summary_json_of_a_run_points_at_the_folder(run_dir, capsys):
    assert review.main([str(run_dir / "summary.json")]) == 2
    assert "give the run's folder" in _one_line_error(capsys)


def test_a_folder_without_a_log_and_a_missing_path_are_refused(tmp_path, capsys):
    assert review.main([str(tmp_path)]) == 2
    assert "without run.mcap" in _one_line_error(capsys)
    assert review.main([str(tmp_path / "nope")]) == 2
    assert "no such file" in _one_line_error(capsys)


def test_out_that_is_a_file_or_cannot_be_made_is_refused(run_dir, tmp_path, capsys):
    f = tmp_path / "keep.txt"
    f.write_text("mine\n")
    assert review.main([str(run_dir), "--out", str(f)]) == 2
    assert "is a file" in _one_line_error(capsys)
    assert f.read_text() == "mine\n"  # not overwritten
    assert review.main([str(run_dir), "--out", "/proc/x"]) == 2
    assert "--out: cannot make folder /proc/x" in _one_line_error(capsys)
    assert not (run_dir / "figures").exists()


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--band", "-1"], "--band"),
        (["--band", "0"], "--band"),
        (["--band", "nan"], "--band"),
        (["--format", "jpg"], "--format"),
        (["--dpi", "0"], "--dpi"),
        (["--speed", "-2"], "--speed"),
        (["--still", "-1"], "--still"),
    ],
)
def test_bad_flag_values_are_refused_at_parse_naming_the_flag(run_dir, capsys, argv, flag):
    with pytest.raises(SystemExit) as e:
        review.main([str(run_dir), *argv])
    assert e.value.code == 2
    err = _one_line_error(capsys)
    assert flag in err
    assert not (run_dir / "figures").exists()


def test_labels_of_another_count_are_refused(run_dir, capsys):
    assert review.main([str(run_dir), "--label", "a", "--label", "b"]) == 2
    assert _one_line_error(capsys).rstrip().endswith("--label: 2 labels for 1 run")  # not "runs"


@pytest.mark.parametrize("fmt, magic", [("pdf", b"%PDF"), ("svg", b"<?xml"), ("png", b"\x89PNG")])
def test_every_figure_in_each_format(runs, tmp_path, fmt, magic):
    res = review.review([runs[0].path], str(tmp_path), fmt=fmt)
    assert set(res.figures) == set(review.FIGURES)
    for path in res.figures.values():
        assert path.endswith(f".{fmt}") and Path(path).read_bytes()[: len(magic)] == magic


# ---------------------------------------------------------------------------------------------
# Outages and counters across restarts


def _killed_run(path: Path, events: bool = True) -> Path:
    """f1 killed at 60 s and restarted at 70 s (the world server's events), f2 alive; each
    robot's status counters count 2 per tick and restart with f1's process."""
    from formation.world.mcaplog import LogWriter

    with LogWriter(str(path), {"scenario": "killed", "control_period": "1.0"}) as w:
        w.write(
            "/formation/spec",
            0.0,
            {
                "t": 0.0,
                "leader": "L",
                "followers": {"f1": {"d_q": 2.0, "l_q": 4.0}, "f2": {"d_q": -2.0, "l_q": 4.0}},
            },
        )
        for k in range(101):
            t = float(k)
            robots = {
                r: {"x": t, "y": y, "yaw": 0.0, "v": 1.0, "omega": 0.0}
                for r, y in (("L", 0.0), ("f1", -2.0), ("f2", 2.0))
            }
            w.write("/world/poses", t, {"t": t, "robots": robots})
            if events and k in (60, 70):
                kind = "kill" if k == 60 else "restart"
                w.write(
                    "/faults/events",
                    t,
                    {"t": t, "kind": kind, "src": "f1", "dst": "world", "detail": "process"},
                )
            for f in ("f1", "f2"):
                if f == "f1" and 60 <= k < 70:
                    continue  # a dead process reports nothing
                n = k - 70 if f == "f1" and k >= 70 else k  # counters restart with the process
                mode = "WAIT" if f == "f1" and k == 70 else ("OTR" if k < 10 else "SDR")
                w.write(
                    f"/agents/{f}/status",
                    t,
                    {
                        "src": f,
                        "t": t,
                        "mode": mode,
                        "received": 2 * n,
                        "sent": 3 * n,
                        "dropped": 0,
                        "invalid": 0,
                    },
                )
    return path


def test_a_killed_robot_is_an_outage_in_modes_never_its_last_mode(tmp_path):
    rl = read_log(str(_killed_run(tmp_path / "k.mcap")))
    s = metrics.summarize(rl)
    assert s.outages == [("f1", 60.0, 70.0, "DEAD")]
    segs = s.modes["f1"]
    assert ("f1", 60.0, 70.0, "DEAD")[1:] in segs
    for t0, t1, mode in segs:  # nothing but the outage covers 60-70 s
        if mode != "DEAD":
            assert t1 <= 60.0 or t0 >= 70.0, (t0, t1, mode)
    assert s.modes["f2"] == [(0.0, 10.0, "OTR"), (10.0, 100.0, "SDR")]
    assert "f1 dead 60.0-70.0 s" in s.format_table()


def test_counters_are_summed_over_incarnations(tmp_path):
    rl = read_log(str(_killed_run(tmp_path / "k.mcap")))
    inc = metrics.counters_by_incarnation(rl)
    assert [c["received"] for c in inc["f1"]] == [2 * 59, 2 * 30]
    assert [c["received"] for c in inc["f2"]] == [200]
    s = metrics.summarize(rl)
    assert s.messages["received"] == 2 * 59 + 2 * 30 + 200
    assert s.messages["sent"] == 3 * 59 + 3 * 30 + 300
    assert s.incarnations == inc


def test_a_restart_is_found_by_the_counter_going_down_without_events(tmp_path):
    rl = read_log(str(_killed_run(tmp_path / "k.mcap", events=False)))
    inc = metrics.counters_by_incarnation(rl)
    assert len(inc["f1"]) == 2 and metrics.summarize(rl).messages["received"] == 378
    assert metrics.summarize(rl).outages == []  # no event: no outage claimed


def test_modes_figure_draws_the_outage_as_its_own_bar(tmp_path):
    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path / "figs"))
    fig = review.plot_modes(res.runs)
    ax = fig.axes[0]
    dead = [c for c in ax.collections if c.get_hatch() == review.MODE_HATCH["DEAD"]]
    assert len(dead) == 1
    ((x0, w),) = [(p.vertices[:, 0].min(), np.ptp(p.vertices[:, 0])) for p in dead[0].get_paths()]
    assert (x0, w) == (pytest.approx(60.0), pytest.approx(10.0))
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "DEAD (process killed)" in legend
    # the time figures shade it once, in the kill's colour
    fig = review.plot_error(res.runs)
    spans = [p for p in fig.axes[0].patches if p.get_label() == "process killed"]
    assert len(spans) == 1
    assert matplotlib.colors.to_hex(spans[0].get_facecolor()) == review.FAULT_COLORS["kill"]


# ---------------------------------------------------------------------------------------------
# Figures a reviewer accepts: spans per kind, drops, labels, references, no clipped text


def _faulty_run(path: Path) -> Path:
    """A run with a partition window (recorded scenario), burst states, per-message drops of
    three causes and a kill."""
    from formation.world.mcaplog import LogWriter

    toml = (
        'name = "faulty"\ndescription = "Paper Fig. 9 left: test"\n'
        '[faults]\npartitions = [{ start = 20.0, end = 30.0, isolate = ["L"] }]\n'
    )
    with LogWriter(str(path), {"scenario": "faulty", "scenario_toml": toml}) as w:
        for k in range(61):
            t = float(k)
            ys = (("L", 0.0), ("f1", -2.0), ("f2", 2.0))
            robots = {r: {"x": t, "y": y, "yaw": 0.0} for r, y in ys}
            w.write("/world/poses", t, {"t": t, "robots": robots})
            for f in ("f1", "f2"):
                w.write(f"/agents/{f}/status", t, {"t": t, "mode": "SDR", "received": k})
        ev = [(20.0 + i, "partition", "L #x") for i in range(10)]
        ev += [
            (5.0, "burst", "good->bad"),
            (6.0, "drop", "L #6 burst"),
            (7.0, "drop", "L #7 burst"),
            (8.0, "burst", "bad->good"),
            (40.0, "drop", "L #40 loss"),
            (41.0, "corrupt", "L"),
        ]
        ev += [(50.0, "kill", "process"), (55.0, "restart", "process")]
        ev = [(t, k, d, "f1") for t, k, d in ev]
        ev += [(10.0, "burst", "good->bad", "f2"), (11.0, "drop", "L #11 burst", "f2")]
        ev += [(12.0, "burst", "bad->good", "f2"), (45.0, "drop", "L #45 loss", "f2")]
        for t, kind, detail, dst in sorted(ev):
            src = "f1" if kind in ("kill", "restart") else "L"
            w.write(
                "/faults/events",
                t,
                {"t": t, "kind": kind, "src": src, "dst": dst, "detail": detail},
            )
    return path


def test_fault_windows_one_colour_and_one_legend_entry_per_kind(tmp_path):
    res = review.review([str(_faulty_run(tmp_path / "f.mcap"))], str(tmp_path / "figs"))
    r = res.runs[0]
    kinds = sorted((k, a, b) for a, b, k in r.faults)
    assert kinds == [
        ("burst", 5.0, 8.0),
        ("burst", 10.0, 12.0),
        ("kill", 50.0, 55.0),
        ("partition", 20.0, 30.0),
    ]
    causes = sorted(c for _, c, _ in r.drops)
    assert causes == ["burst"] * 3 + ["corrupt"] + ["loss"] * 2 + ["partition"] * 10
    fig = review.plot_error(res.runs)
    ax = fig.axes[0]
    spans = {}
    for p in ax.patches:
        name = p.get_label().lstrip("_")
        spans.setdefault(name, set()).add(matplotlib.colors.to_hex(p.get_facecolor()))
    assert {k: len(v) for k, v in spans.items() if k in review.FAULT_NAMES.values()} == {
        "partition": 1,
        "burst loss (bad state)": 1,
        "process killed": 1,
    }
    colours = [
        next(iter(spans[n])) for n in ("partition", "burst loss (bad state)", "process killed")
    ]
    assert len(set(colours)) == 3
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert len(legend) == len(set(legend))
    # not one line per dropped message: a per-second histogram strip below e(F)
    strip = fig.axes[1]
    heights = sorted(p.get_height() for p in strip.patches if p.get_height() > 0)
    assert sum(heights) == 16 and max(heights) == 1
    # and a rug on the other time axes, one tick per message
    fig = review.plot_modes(res.runs)
    rug = [ln for ln in fig.axes[0].get_lines() if ln.get_marker() == "|"]
    assert sum(len(ln.get_xdata()) for ln in rug) == 16
    # a follower's panel: the drops and burst states of the links to it only
    fig = review.plot_offsets(res.runs)
    for ax, fid, n, burst in (
        (fig.axes[0], "f1", 14, (5.0, 8.0)),
        (fig.axes[1], "f2", 2, (10.0, 12.0)),
    ):
        assert ax.get_title(loc="left") == f"follower {fid}"
        rug = [ln for ln in ax.get_lines() if ln.get_marker() == "|"]
        assert sum(len(ln.get_xdata()) for ln in rug) == n
        spans = [p for p in ax.patches if p.get_label().lstrip("_") == "burst loss (bad state)"]
        assert [(p.get_x(), p.get_x() + p.get_width()) for p in spans] == [burst]


def test_labels_say_what_differs_between_runs_of_one_scenario():
    base = {"name": "tri", "seed": 1, "faults": {"links": [], "partitions": [], "processes": []}}
    loss = {**base, "faults": {"links": [{"links": ["*"], "loss": 0.2}]}}
    lat = {**base, "faults": {"links": [{"links": ["*"], "latency": 0.3}]}}
    kill = {
        **base,
        "faults": {"processes": [{"robot": "f1", "kind": "kill", "at": 60.0, "until": 70.0}]},
    }
    seed = {**base, "seed": 2}
    assert review.difference_labels([base, loss, lat, kill]) == [
        "no faults",
        "loss 0.2",
        "latency 0.3 s",
        "kill f1@60-70",
    ]
    assert review.difference_labels([base, seed]) == ["seed 1", "seed 2"]
    assert review.difference_labels([base, base]) == ["", ""]


def test_paper_figure_references_follow_the_scenario():
    def run(desc):
        return type("R", (), {"scenario": {"description": desc}})()

    left = [run("Paper Fig. 9 left: line formation narrows")]
    assert review.paper_figure(left, "paths") == " (cf. paper Fig. 9 left)"
    assert review.paper_figure(left, "modes") == " (cf. paper Fig. 10 upper)"
    assert review.paper_figure(left, "offsets") == ""
    tri = [run("Paper Sec. 4 / Table 1: leader and two followers (Fig. 8)")]
    assert review.paper_figure(tri, "paths") == " (cf. paper Fig. 8)"
    assert review.paper_figure(tri, "offsets") == " (cf. paper Figs 4-5)"
    assert review.paper_figure([run("A wedge of 9")], "paths") == ""


def test_passage_window_zooms_where_a_path_passes_between_two_obstacles():
    boxes = [(95.0, 1.25, 105.0, 8.0), (95.0, -12.0, 105.0, -2.25), (39.4, -5.5, 45.4, 0.5)]
    xs = [float(x) for x in range(0, 150)]
    through = [(xs, [0.0] * len(xs)), (xs, [-1.0] * len(xs))]
    win = review.passage_window(boxes, through)
    assert win is not None
    x0, y0, x1, y1 = win
    assert x0 < 95.0 and x1 > 105.0 and y0 <= -2.25 and y1 >= 1.25 and y1 - y0 < 8.0
    assert review.passage_window(boxes, [(xs, [20.0] * len(xs))]) is None


def _text_outside(fig) -> list[str]:
    """What is drawn (axes with their tick labels and titles, annotations, legends, the
    title) beyond the figure's edges."""
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    box = fig.bbox

    def out(bb) -> bool:
        return bb.x0 < box.x0 - 1 or bb.x1 > box.x1 + 1 or bb.y0 < box.y0 - 1 or bb.y1 > box.y1 + 1

    bad = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        if out(ax.get_tightbbox(renderer)):
            bad.append(f"axes {ax.get_title() or ax.get_ylabel()}")
        bad += [t.get_text() for t in ax.texts if out(t.get_window_extent(renderer))]
    bad += [
        f"legend {i}" for i, lg in enumerate(fig.legends) if out(lg.get_window_extent(renderer))
    ]
    if fig._suptitle is not None and out(fig._suptitle.get_window_extent(renderer)):
        bad.append("suptitle")
    return bad


def test_overlaid_runs_curvature_switches_are_drawn_in_each_runs_colour(runs, tmp_path):
    """issue 32 item 7: both runs' switch entries of an overlay's error.png were one grey."""
    from matplotlib.colors import to_rgba

    res = review.review([runs[0].path, runs[1].path], str(tmp_path), figures=False)
    res.runs[0].summary.switch_times = [30.0, 70.0]  # the synthetic arcs have no switch
    res.runs[1].summary.switch_times = [50.0]
    ax = review.plot_error(res.runs).axes[0]
    colour = {}
    for r in res.runs:
        (curve,) = [ln for ln in ax.get_lines() if ln.get_label().startswith(f"{r.label}: e(F)")]
        (switch,) = [
            ln for ln in ax.get_lines() if ln.get_label() == f"{r.label}: curvature switch"
        ]
        assert to_rgba(switch.get_color()) == to_rgba(curve.get_color()), r.label
        colour[r.label] = to_rgba(switch.get_color())
    assert len(set(colour.values())) == 2


def test_the_desired_lines_key_is_drawn_as_the_desired_lines_are(runs, tmp_path):
    """issue 32 item 7: offsets.png's legend showed a black dashed d_q where the plot drew the
    run's blue."""
    from matplotlib.colors import to_rgba

    res = review.review([runs[0].path, runs[1].path], str(tmp_path), figures=False)
    for rs in (res.runs[:1], res.runs):
        fig = review.plot_offsets(rs)
        (legend,) = fig.legends
        keys = dict(
            zip([t.get_text() for t in legend.get_texts()], legend.legend_handles, strict=True)
        )
        (want,) = [h for lab, h in keys.items() if lab.startswith("desired")]
        dashed = [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "--"]
        drawn = {to_rgba(ln.get_color(), alpha=1.0) for ln in dashed}
        if len(rs) == 1:
            assert drawn == {to_rgba(want.get_color())}
        else:  # one key for several colours: neutral, and says so
            assert len(drawn) == 2 and to_rgba(want.get_color()) not in drawn
            assert "each run's colour" in [lab for lab in keys if lab.startswith("desired")][0]


def _tall_run(path: Path, height: float, width: float, label: str) -> str:
    """A leader and a follower on a half sine wave ``height`` x ``width`` [m]: a taller than
    wide path, as paper-triangle's."""
    from formation.world.mcaplog import LogWriter

    with LogWriter(str(path), {"scenario": "tall", "label": label, "control_period": "1.0"}) as w:
        slots = {"f1": {"d_q": 2.0, "l_q": 4.0}}
        w.write("/formation/spec", 0.0, {"t": 0.0, "leader": "L", "followers": slots})
        for k in range(101):
            x, y = width * math.sin(math.pi * k / 100), height * k / 100
            robots = {
                r: {"x": x + dx, "y": y, "yaw": 0.0, "v": 1.0, "omega": 0.0}
                for r, dx in (("L", 0.0), ("f1", -2.0))
            }
            w.write("/world/poses", float(k), {"t": float(k), "robots": robots})
    return str(path)


def test_the_paths_panel_titles_stay_clear_of_the_main_title(tmp_path):
    """issue 32 item 7: in an overlay's paths.png a run's panel title overlapped the title
    (two tall paths of different shapes, as two runs of paper-triangle)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    paths = [
        _tall_run(tmp_path / "a.mcap", 75, 65, "a"),
        _tall_run(tmp_path / "b.mcap", 60, 70, "b"),
    ]
    res = review.review(paths, str(tmp_path), figures=False)
    fig = review.plot_paths(res.runs)
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    top = fig._suptitle.get_window_extent(renderer)
    titles = [ax.title for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert [title.get_text() for title in titles] == ["a", "b"]
    for title in titles:
        assert title.get_window_extent(renderer).y1 <= top.y0, title.get_text()


def test_no_text_is_clipped_at_the_figure_edge(runs, tmp_path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    res = review.review([r.path for r in runs], str(tmp_path), labels=["k const", "k var"])
    more = [
        review.review([str(make(tmp_path / f"{i}.mcap"))], str(tmp_path / f"f{i}")).runs
        for i, make in enumerate((_killed_run, _faulty_run))
    ]
    for name, plot in review.PLOTTERS.items():
        for rs in (res.runs[:1], res.runs, *more):
            fig = plot(rs)
            FigureCanvasAgg(fig)
            assert _text_outside(fig) == [], name


# ---------------------------------------------------------------------------------------------
# The animation


def test_animation_gif_has_a_frame_per_step_and_a_still(tmp_path):
    from formation import animate

    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path), figures=False)
    r = res.runs[0]
    times = animate.frame_times(r, speed=20.0, fps=5)
    assert times[0] == 0.0 and times[-1] == pytest.approx(100.0) and len(times) == 26
    out = animate.animate(r, str(tmp_path), speed=20.0, fps=5, dpi=40)
    gif = tmp_path / "animation.gif"
    assert str(gif) in out and gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert animate.frames_of(str(gif)) == len(times)
    png = animate.still(r, 65.0, str(tmp_path / "still.png"), dpi=40)
    assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_animation_frame_shows_time_error_modes_and_the_dead_robot(tmp_path):
    from formation import animate

    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path), figures=False)
    scene = animate._Scene(res.runs[0], dpi=40)
    scene.draw(65.0)
    assert "t    =   65.0 s" in scene.clock.get_text() and "e(F)" in scene.clock.get_text()
    assert "f1: DEAD" in scene.modes_text and "f2: SDR" in scene.modes_text
    assert scene.names["f1"].get_text() == "f1 (dead)"
    assert len(scene.bodies) == 3 and set(scene.links) == {"f1", "f2"}
    scene.draw(80.0)
    assert scene.names["f1"].get_text() == "f1" and "f1: SDR" in scene.modes_text


def test_cli_animate_writes_the_gif_and_stills(run_dir, capsys):
    from formation import animate

    argv = ["--animate", "--speed", "40", "--fps", "2", "--still", "30", "--no-figures"]
    rc = review.main([str(run_dir), *argv])
    assert rc == 0
    captured = capsys.readouterr()
    out = captured.out
    # a frame every 40/2 = 20 s of the 120 s run: 7 frames, and the count told on stderr
    assert animate.frames_of(str(run_dir / "figures" / "animation.gif")) == 7
    assert captured.err.splitlines()[-1].startswith("animation animation.gif: frame 7 of 7")
    figs = run_dir / "figures"
    want = ["animation-t30.png", "animation.gif"]
    if shutil.which("ffmpeg"):  # MP4 too where ffmpeg exists
        want.append("animation.mp4")
    assert sorted(p.name for p in figs.iterdir()) == want
    assert f"animation {figs / 'animation.gif'}" in out


def test_animation_tells_frames_n_of_N_and_its_one_layout_keeps_the_text_inside(tmp_path):
    """issue 32 item 3: the animation drew in silence, laying the figure out again each frame;
    now it is laid out once (from frames spread over the run) and counts its frames."""
    import io

    from formation import animate

    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path), figures=False)
    told = io.StringIO()
    animate.animate(res.runs[0], str(tmp_path), speed=20.0, fps=5, dpi=40, progress=told)
    lines = told.getvalue().splitlines()
    assert lines and lines[-1].startswith("animation animation.gif: frame 26 of 26")
    scene = animate._Scene(res.runs[0], dpi=40)
    times = animate.frame_times(res.runs[0], speed=20.0, fps=5)
    animate._freeze_layout(scene, times)
    assert scene.fig.get_layout_engine() is None  # not laid out again on each frame
    for t in times[::3]:
        scene.draw(t)
        assert _text_outside(scene.fig) == [], t


def test_a_still_outside_the_runs_span_is_refused_naming_the_flag_and_the_span(run_dir, capsys):
    """issue 32 item 5: --still 999 on a 120 s run drew its last tick, named the file t999
    and exited 0."""
    assert review.main([str(run_dir), "--still", "999"]) == 2
    err = _one_line_error(capsys)
    assert "--still 999" in err and "0 to 120 s" in err
    assert not (run_dir / "figures").exists()  # refused before anything is written


def test_a_still_of_several_runs_draws_each_runs_frame(runs, tmp_path, capsys):
    short = write_synthetic_run(tmp_path / "short.mcap", tau=30.0, duration=60.0, label="short")
    out = tmp_path / "out"
    argv = [runs[0].path, short.path, "--still", "30", "--still", "60", "--no-figures"]
    assert review.main([*argv, "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"animation-t{t}-run{i}.png" for t in (30, 60) for i in (1, 2)]
    assert (out / "animation-t30-run1.png").read_bytes() != (
        out / "animation-t30-run2.png"
    ).read_bytes()
    capsys.readouterr()
    argv = [runs[0].path, short.path, "--still", "90", "--no-figures"]
    assert review.main([*argv, "--out", str(tmp_path / "o2")]) == 2
    err = _one_line_error(capsys)
    assert "--still 90" in err and "short" in err and "0 to 60 s" in err
    assert not (tmp_path / "o2").exists()


# ---------------------------------------------------------------------------------------------
# Through the real system: a run with a killed and a frozen robot, then `formation review`


@pytest.mark.multiprocess
@pytest.mark.slow
def test_real_run_with_a_killed_and_a_frozen_robot(tmp_path):
    import json
    import subprocess
    import sys

    cli = [sys.executable, "-m", "formation.cli"]
    run_dir = tmp_path / "run"
    r = subprocess.run(
        [
            *cli,
            "run",
            "paper-triangle",
            "--duration",
            "100",
            "--kill",
            "f1@60-70",
            "--freeze",
            "f2@30-40",
            "--out",
            str(run_dir),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    modes = {f: [tuple(s) for s in segs] for f, segs in summary["modes"].items()}
    assert (60.0, 70.0, "DEAD") in modes["f1"] and (30.0, 40.0, "FROZEN") in modes["f2"]
    assert not [s for s in modes["f1"] if s[2] != "DEAD" and s[0] < 70.0 and s[1] > 60.0]
    # the received counter of f1's two incarnations, from its raw statuses: the last status
    # before the kill and the last one of the run
    log = read_log(str(run_dir / "run.mcap"), exclude=("/wire/",))
    f1 = sorted(log.channels["/agents/f1/status"], key=lambda tm: tm[0])
    before = [m["received"] for t, m in f1 if t < 60.0][-1]
    after = f1[-1][1]["received"]
    assert 0 < after < before + after
    others = sum(
        sorted(log.channels[f"/agents/{rid}/status"], key=lambda tm: tm[0])[-1][1]["received"]
        for rid in ("leader", "f2")
    )
    assert summary["messages"]["received"] == before + after + others
    assert len(summary["incarnations"]["f1"]) == 2 and len(summary["incarnations"]["f2"]) == 1
    r = subprocess.run(
        [*cli, "review", str(run_dir)],
        capture_output=True,
        text=True,
        timeout=240,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "f2 frozen 30.0-40.0 s, f1 dead 60.0-70.0 s" in r.stdout
    assert f"review: figures in {run_dir / 'figures'}" in r.stdout
    assert sorted(p.name for p in (run_dir / "figures").iterdir()) == sorted(
        f"{n}.png" for n in review.FIGURES
    )


def test_an_mcap_without_messages_is_refused_and_nothing_is_made(tmp_path, capsys):
    from formation.world.mcaplog import MCAP_MAGIC

    bare = tmp_path / "run.mcap"
    bare.write_bytes(MCAP_MAGIC)
    assert review.main([str(tmp_path)]) == 2
    assert "no messages" in _one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]


def test_paths_mark_where_a_robot_was_killed(tmp_path):
    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path / "figs"))
    ax = review.plot_paths(res.runs).axes[0]
    (mark,) = [ln for ln in ax.get_lines() if ln.get_label() == "process killed (outage)"]
    assert (list(mark.get_xdata()), list(mark.get_ydata())) == ([60.0], [-2.0])  # f1 at 60 s


def test_animation_mp4_where_ffmpeg_exists(tmp_path):
    from matplotlib.animation import writers

    from formation import animate

    if not writers.is_available("ffmpeg"):
        pytest.skip("no ffmpeg on this machine: GIF only")
    res = review.review([str(_killed_run(tmp_path / "k.mcap"))], str(tmp_path), figures=False)
    out = animate.animate(res.runs[0], str(tmp_path), speed=50.0, fps=5, dpi=40)
    mp4 = tmp_path / "animation.mp4"
    assert str(mp4) in out and mp4.read_bytes()[4:8] == b"ftyp"

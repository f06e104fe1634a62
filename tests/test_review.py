"""Review: every figure written from a run, a truncated run, two runs compared, the CLI, its
one-line refusals, outages and counters across restarts, labels from differences, fault
spans per kind, drops as a rug, legends and text inside the figure, and the animation."""

from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")  # no display; review builds Figure objects (no pyplot state to close)

from formation import metrics, review
from tests.test_mcaplog import HANDOVER, SLOTS, Synthetic, write_synthetic_run
from world import mcaplog
from world.mcaplog import read_log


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
    assert s.truncated and s.bytes_lost > 0 and 0 < s.seconds_lost < 2.0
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
    from world.mcaplog import LogWriter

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
    assert "--label: 2 labels for 1 runs" in _one_line_error(capsys)


@pytest.mark.parametrize("fmt, magic", [("pdf", b"%PDF"), ("svg", b"<?xml"), ("png", b"\x89PNG")])
def test_every_figure_in_each_format(runs, tmp_path, fmt, magic):
    res = review.review([runs[0].path], str(tmp_path), fmt=fmt)
    assert set(res.figures) == set(review.FIGURES)
    for path in res.figures.values():
        assert path.endswith(f".{fmt}") and Path(path).read_bytes()[: len(magic)] == magic

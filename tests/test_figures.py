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

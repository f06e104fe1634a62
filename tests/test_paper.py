"""``formation paper``: scenario variants, the measures, and the table built from real runs."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import re
from pathlib import Path

import pytest
from formation.world.scenario import load_scenario

from formation import paper
from formation.paper import report

CLAIM_IDS = [
    "1a", "1b", "1c", "2a", "2b", "3a", "3b", "4a", "4b", "4c",
    "5a", "5b", "5c", "5d", "5e", "5f", "5g", "6a", "6b", "6c", "7a", "7b", "7c",
]  # fmt: skip


def _same_but(variant, base, **changed):
    """``variant`` equals ``base`` with ``changed`` fields (source and text aside)."""
    want = dataclasses.replace(base, **changed, source=variant.source, text=variant.text)
    assert variant == want


# -- scenario variants ------------------------------------------------------------------------


def test_variants_load_and_differ_as_intended(tmp_path: Path) -> None:
    exps = paper.experiments(baselines=True)
    paths = paper.write_variants(exps, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{e.name}.toml" for e in exps)
    for e in exps:
        v = load_scenario(str(paths[e.name]))
        base = load_scenario(e.base)
        control = dataclasses.replace(base.control, **dict(e.control))
        robots = tuple(
            dataclasses.replace(r, law=e.law) if e.law and r.role == "follower" else r
            for r in base.robots
        )
        _same_but(v, base, control=control, robots=robots)
    const = load_scenario(str(paths["triangle-constant"])).control
    assert (const.variable_gains, const.k_1, const.k_2) == (False, 0.02, 0.6)
    fast = load_scenario(str(paths["triangle-r1to3"])).control
    slow = load_scenario(str(paths["triangle-r8to1"])).control
    assert (fast.r_1, fast.r_2, slow.r_1, slow.r_2) == (1.0, 3.0, 8.0, 1.0)
    desai = load_scenario(str(paths["narrow-desai-faults"]))
    assert [r.law for r in desai.robots] == ["paper", "desai"]  # the leader keeps its law
    assert paper.experiments(baselines=True)[0].faults is False
    assert {e.faults for e in exps if e.name.endswith("-faults")} == {True}


def test_quick_variants_shorten_and_drop_late_shape_changes(tmp_path: Path) -> None:
    """On the scheduled form of the narrow passage (the built-in one senses its changes)."""
    name = "narrow-passage-scheduled"
    exp = paper.Experiment("narrow", name, "x")
    duration = 160.0  # between its two changes (70 s and 170 s)
    path = tmp_path / "v.toml"
    path.write_text(paper.variant_text(paper.builtin_text(name), exp, duration))
    v = load_scenario(str(path))
    base = load_scenario(name)
    kept = tuple(c for c in base.formation.changes if c.t < duration)
    assert 0 < len(kept) < len(base.formation.changes)
    _same_but(
        v, base, duration=duration, formation=dataclasses.replace(base.formation, changes=kept)
    )


def test_the_paper_runs_the_sensed_passages() -> None:
    for exp in paper.experiments():
        if exp.base in (paper.NARROW, paper.WIDE):
            sc = load_scenario(exp.base)
            assert sc.formation.sensed is not None and sc.formation.changes == ()


def test_variant_keeps_the_file_text_and_says_what_changed() -> None:
    exp = paper.Experiment("x", paper.TRIANGLE, "x", control=paper.CONSTANT_GAINS)
    base = paper.builtin_text(paper.TRIANGLE)
    text = paper.variant_text(base, exp)
    assert text.startswith("# Written by `formation paper` (x): builtin:paper-triangle")
    assert "variable_gains = false" in text
    kept = [ln for ln in base.splitlines() if ln.startswith("#")]
    assert all(ln in text.splitlines() for ln in kept)  # the file's comments survive


def test_variant_edit_that_goes_astray_is_refused() -> None:
    # [control] given inline at the top level: a [control] table cannot be added beside it
    text = 'name = "x"\nduration = 10.0\ncontrol = { k_l = 2.0 }\n'
    exp = paper.Experiment("x", "x", "x", control=(("k_1", 0.5),))
    with pytest.raises(paper.VariantError):
        paper.variant_text(text, exp)


def test_set_table_appends_a_missing_table_and_replaces_keys() -> None:
    text = 'a = 1\n\n[control]\nk_1 = 0.1  # old\n\n[[robots]]\nid = "r"\n'
    out = paper.set_table(text, "control", {"k_1": 0.3, "r_2": 3.0}, "why")
    import tomllib

    got = tomllib.loads(out)
    assert got["control"] == {"k_1": 0.3, "r_2": 3.0}
    assert got["robots"] == [{"id": "r"}]
    out2 = paper.set_table('a = 1\n[[robots]]\nid = "r"\n', "sensing", {"x": True}, "why")
    assert tomllib.loads(out2)["sensing"] == {"x": True}


# -- the measures -----------------------------------------------------------------------------


def test_settling_time_is_the_start_of_the_last_stay_within_the_bound() -> None:
    t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert paper.settling_time(t, [3, 0.1, 2, 0.2, 0.3, 0.1], 0.5) == 3.0
    assert paper.settling_time(t, [0.1] * 6, 0.5) == 0.0
    assert paper.settling_time(t, [3, 0.1, 0.1, 0.1, 0.1, 2], 0.5) is None
    # only up to t_end: the late excursion after the leader's arrival does not count
    assert paper.settling_time(t, [3, 0.1, 0.1, 0.1, 0.1, 2], 0.5, t_end=4.0) == 1.0
    assert paper.settling_time(t, [3, 0.1, math.nan, 0.1, 0.1, 0.1], 0.5) == 3.0
    assert paper.settling_time([], [], 0.5) is None


def test_first_hold_is_the_first_stay_of_at_least_the_hold() -> None:
    t = [float(i) for i in range(10)]
    err = [3, 0.1, 0.1, 2, 0.1, 0.1, 0.1, 0.1, 3, 0.1]
    assert paper.first_hold(t, err, 0.5, 3.0, t_end=9.0) == 4.0
    # no stay of 5 s; the last one (9 s) runs into the end of the window, so it counts
    assert paper.first_hold(t, err, 0.5, 5.0, t_end=9.0) == 9.0
    assert paper.first_hold(t, [*err[:-1], 3], 0.5, 5.0, t_end=9.0) is None
    # a stay cut short by the leader's arrival counts as held
    assert paper.first_hold(t, err, 0.5, 5.0, t_end=7.0) == 4.0
    assert paper.first_hold(t, [math.nan] * 10, 0.5, 1.0, t_end=9.0) is None


def test_window_mean_switches_and_handovers() -> None:
    t = [0.0, 1.0, 2.0, 3.0]
    assert paper.window_mean(t, [1.0, 2.0, 3.0, math.nan], 1.0, 3.0) == 2.5
    assert paper.window_mean(t, [1.0] * 4, 5.0, 6.0) is None
    segs = [(0, 1, "WAIT"), (1, 3, "ALIGN"), (3, 7, "OTR"), (7, 9, "SDR"), (9, 10, "OTR"),
            (10, 20, "SDR")]  # fmt: skip
    assert paper.first_regulation(segs) == "OTR"
    assert paper.handovers(segs) == (7, 10)
    assert paper.mode_switches(segs, 0, 20) == 3
    assert paper.mode_switches(segs, 8, 9.5) == 1
    assert paper.handovers([(0, 5, "SDR")]) == (None, None)


def test_leader_arrival_and_passage_span() -> None:
    assert paper.leader_arrival([0, 1, 2, 3], [0.0, 0.8, 0.5, 0.01]) == 2
    assert paper.leader_arrival([0, 1], [0.0, 0.0]) is None
    assert paper.passage_span(load_scenario(paper.NARROW).obstacles) == (95.0, 105.0)
    assert paper.passage_span(load_scenario(paper.TRIANGLE).obstacles) is None


def _passage_run(name: str, d_passage: float, sensed: bool, changes: list[float]):
    """A synthetic measured passage run: d_1 = 5 m, d_passage [m] while the follower's x is
    in 95-105 m (the leader at x = t), 5 m again after; the spec changes at ``changes``."""
    t = [float(i) for i in range(200)]
    x = [ti - 1.0 for ti in t]
    d = [d_passage if 90.0 <= xi <= 110.0 else 5.0 for xi in x]
    dq = [d_passage if changes and changes[0] <= ti < changes[-1] else 5.0 for ti in t]
    modes = [(0.0, 100.0, "SDR"), (100.0, 110.0, "OTR"), (110.0, 120.0, "SDR")]
    modes += [(120.0, 125.0, "OTR"), (125.0, 200.0, "SDR")]
    return paper.Measured(
        name=name, label=name, band=0.5, followers=["f1"], t=t, e_F=[0.1] * 200,
        d={"f1": d}, l={"f1": d}, d_q={"f1": dq}, l_q={"f1": dq}, x={"f1": x},
        spec_times=[0.0, *changes], modes={"f1": modes}, collisions_rr=0, collisions_ro=0,
        min_spacing=1.5, t_eval=199.0, passage=(95.0, 105.0), sensed=sensed,
        width=[3.5 if 80.0 <= xi <= 106.0 else 40.0 for xi in x],
    )  # fmt: skip


def test_passage_rows_judge_the_sensed_run_and_say_so() -> None:
    from formation.paper.claims import claims_narrow, claims_wide

    rows = {
        r.id: r for r in claims_narrow({"narrow": _passage_run("narrow", 1.0, True, [80, 115])})
    }
    for i in ("5a", "5b", "5d", "5e"):
        assert rows[i].verdict == paper.AGREES, rows[i]
        assert rows[i].criterion.startswith("the sensed run"), rows[i]
    assert "sensed width >= 3.50 m" in rows["5b"].measured
    # a sensed run that keeps 3 m in the passage differs: nothing holds by construction
    wrong = {
        r.id: r for r in claims_narrow({"narrow": _passage_run("narrow", 3.0, True, [80, 115])})
    }
    assert wrong["5b"].verdict == paper.DIFFERS
    # the scheduled form's rows say they hold by construction
    sched = {
        r.id: r for r in claims_narrow({"narrow": _passage_run("narrow", 1.0, False, [80, 115])})
    }
    assert sched["5b"].verdict == paper.BY_CONSTRUCTION
    assert sched["5b"].criterion.startswith("by construction")
    [wide, _] = claims_wide({"wide": _passage_run("wide", 5.0, True, [])})
    assert wide.verdict == paper.AGREES and wide.criterion.startswith("the sensed run")
    [changed, _] = claims_wide({"wide": _passage_run("wide", 1.0, True, [80, 115])})
    assert changed.verdict == paper.DIFFERS  # the leader changed the shape: not rigid


def test_the_table_says_what_an_agreement_of_each_row_proves() -> None:
    """Issue 30 item 2, the rows named there: 4a, 5d and 6a hold whatever the law does (the
    start poses, Fig. 2 on a 4 m change of d_q, no change on a wide gap); 5a, 5b and 5e measure
    tracking of the scenario's own targets; 5c and 6b are backed by the safety layer. The table
    itself carries the column."""
    from formation.paper.report import format_claims
    from formation.paper.rows import PROVES

    rows = paper.build_claims({})
    want = {"4a": "scenario", "5d": "scenario", "6a": "scenario", "5a": "tracking",
            "5b": "tracking", "5e": "tracking", "5c": "safety", "6b": "safety"}  # fmt: skip
    got = {r.id: r.proves for r in rows}
    assert {i: got[i] for i in want} == want
    assert {got[i] for i in got if i not in want} == {"law"}
    table = format_claims(rows)
    assert "an agreement proves" in table.splitlines()[0]
    for line in [x for x in table.splitlines()[2:] if x.startswith("|")]:
        cells = [c.strip() for c in line.split("|")]
        if cells[1] in want:
            assert cells[4] == PROVES[want[cells[1]]], line


def test_a_passage_not_reached_is_not_measured_no_collision_included() -> None:
    """A run whose follower never reaches the passage proves nothing about passing it: its
    'no collision' row is 'not measured', like the rows of the passage itself (the quick
    printed form's 6b said 'agrees' while 6a showed the follower never got there)."""
    from formation.paper.claims import claims_narrow, claims_wide

    far = _passage_run("wide", 5.0, True, [])
    far.x["f1"] = [xi - 150.0 for xi in far.x["f1"]]  # the follower stays 150 m behind
    wide = claims_wide({"wide": far})
    assert [r.verdict for r in wide] == [paper.NOT_MEASURED, paper.NOT_MEASURED]
    assert "did not reach the passage" in wide[1].measured
    far_n = _passage_run("narrow", 1.0, True, [80, 115])
    far_n.x["f1"] = [xi - 150.0 for xi in far_n.x["f1"]]
    rows = {r.id: r for r in claims_narrow({"narrow": far_n})}
    assert rows["5c"].verdict == paper.NOT_MEASURED
    # reached: judged as before
    near = {r.id: r for r in claims_wide({"wide": _passage_run("wide", 5.0, True, [])})}
    assert near["6b"].verdict == paper.AGREES


def test_claims_of_failed_runs_are_not_measured() -> None:
    rows = paper.build_claims({})
    assert [r.id for r in rows] == CLAIM_IDS
    assert {r.verdict for r in rows} == {paper.NOT_MEASURED}
    assert all(r.measured.startswith("run failed") for r in rows)


# -- the table from real runs (processes over zenoh, the pymunk world) ------------------------


# CI runs every claim in the default (pursuit) form and, in the printed form, the claims of the
# triangle's two gain runs (variable and constant): two runs more, not six.
PRINTED_IDS = ("1a", "1b", "1c", "2a", "2b", "4a", "4b", "7a")
FORM_FLAGS = ("--form", "pursuit", "--form", "printed:" + ",".join(PRINTED_IDS))


def test_form_flag_selects_forms_and_claims_and_refuses_bad_input(tmp_path: Path, capsys) -> None:
    from formation.paper import command

    assert command.parse_forms(None) == {"pursuit": None, "printed": None}
    forms = command.parse_forms(["pursuit", "printed:1a,7a"])
    assert forms == {"pursuit": None, "printed": ["1a", "7a"]}
    assert command.form_runs(forms) == {"pursuit": None, "printed": ["triangle-variable"]}
    runs = command.form_runs(command.parse_forms(["printed:" + ",".join(PRINTED_IDS)]))
    assert runs == {"printed": ["triangle-constant", "triangle-variable"]}
    names = [e.name for e in paper.experiments(forms=command.form_runs(forms))]
    assert names == [e.name for e in paper.experiments(forms={"pursuit": None})] + [
        "triangle-variable-printed"
    ]
    # the baselines' own paper-law row is the default form's run, made even without that form
    only = [e.name for e in paper.experiments(True, True, {"printed": ["triangle-variable"]})]
    assert only[:2] == ["triangle-variable-printed", "triangle-variable"]
    for bad, word in (("printed:1z", "1z"), ("straight", "straight"), ("pursuit:", None)):
        if word is None:  # an empty claim list is every claim
            assert command.parse_forms([bad]) == {"pursuit": None}
            continue
        out = tmp_path / bad.replace(":", "_")
        rc = paper.main(["--out", str(out), "--form", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "--form" in err[0] and word in err[0], err
        assert not out.exists()  # nothing written


def test_printed_variant_sets_the_law_form_and_keeps_the_rest(tmp_path: Path) -> None:
    exps = {e.name: e for e in paper.experiments()}
    assert {n for n in exps if n.endswith("-printed")} == {
        f"{e}-printed"
        for e in ("triangle-variable", "triangle-constant", "triangle-r1to3", "triangle-r8to1")
        + ("narrow", "wide")
    }
    p = paper.write_variants([exps["triangle-constant-printed"]], tmp_path)
    c = load_scenario(str(p["triangle-constant-printed"])).control
    assert (c.laws, c.variable_gains, c.k_1, c.k_2) == ("printed", False, 0.02, 0.6)
    assert load_scenario(paper.TRIANGLE).control.laws == "pursuit"


def test_form_claims_have_a_cell_per_form_and_say_what_was_not_run() -> None:
    rows = paper.build_form_claims({}, {"pursuit": None, "printed": ["7a"]})
    assert [r.id for r in rows] == CLAIM_IDS
    for r in rows:
        assert set(r.forms) == {"pursuit", "printed"}
        assert r.measured == r.forms["pursuit"].measured  # the row's own: the default form's
        assert r.forms["pursuit"].runs == r.runs
        assert all(n.endswith("-printed") for n in r.forms["printed"].runs)
        p = r.forms["printed"]
        assert p.verdict == paper.NOT_MEASURED
        assert p.measured.startswith("run failed" if r.id == "7a" else "not run"), p
    table = report.format_claims(rows)
    assert "pursuit form: this system" in table and "printed form: this system" in table
    assert table.splitlines()[-2].startswith("pursuit form: 0 of")
    assert table.splitlines()[-1].startswith("printed form: 0 of")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[int, Path]:
    out = tmp_path_factory.mktemp("paper")
    err = io.StringIO()  # the progress lines (formation.paper.command.Progress)
    with contextlib.redirect_stderr(err):
        rc = paper.main(["--out", str(out), "--quick", "--baselines", "--jobs", "2", *FORM_FLAGS])
    (out / "stderr.txt").write_text(err.getvalue())
    return rc, out


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_shows_progress_with_an_eta_through_the_figures(quick_run) -> None:
    """One [N/M] line per finished run and per figure set, N counting up to M, each with an
    ETA; the last says the figures are drawn; a second run into the folder is refused."""
    rc, out = quick_run
    lines = [x for x in (out / "stderr.txt").read_text().splitlines() if "] " in x]
    steps = [
        re.match(r"formation paper: \[(\d+)/(\d+)\] (.*); ETA (~?\d+ (s|min)|-)$", x) for x in lines
    ]
    assert all(steps), lines
    n = [int(m.group(1)) for m in steps]
    from formation.paper import command

    forms = command.parse_forms(FORM_FLAGS[1::2])
    runs = len(paper.experiments(True, True, command.form_runs(forms)))
    figs = len(report.figure_sets(True, True, forms))
    assert {int(m.group(2)) for m in steps} == {runs + figs}
    # runs as they finish (1..runs), then each figure set as it starts, then the end
    assert n == [*range(1, runs + 1), *range(runs, runs + figs), runs + figs], lines
    assert all("run " in m.group(3) for m in steps[:runs])
    assert all("drawing figures" in m.group(3) for m in steps[runs:-1])
    assert steps[-1].group(3).startswith("figures drawn in ")
    assert paper.main(["--out", str(out), "--quick"]) == 2  # holds a comparison: not replaced


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_writes_every_claim_with_a_verdict(quick_run) -> None:
    rc, out = quick_run
    assert rc == 0
    data = json.loads((out / "paper.json").read_text())
    rows = {r["id"]: r for r in data["claims"]}
    assert list(rows) == CLAIM_IDS
    for r in data["claims"]:
        assert r["verdict"] in (
            paper.AGREES,
            paper.DIFFERS,
            paper.NOT_MEASURED,
            paper.BY_CONSTRUCTION,
            paper.REPORTED,
        ), r
        assert r["paper"] and r["measured"] and r["criterion"], r
        assert not r["measured"].startswith("run failed"), r
    assert data["differs"] == [r["id"] for r in data["claims"] if r["verdict"] == paper.DIFFERS]
    md = (out / "paper.md").read_text()
    assert all(f"| {i} " in md for i in CLAIM_IDS)
    laws = {(b["law"], b["faults"] != "none") for b in data["baselines"]}
    assert laws == {(law, f) for law in paper.LAWS for f in (False, True)}
    assert all(b["ok"] for b in data["baselines"])
    for figs in data["figures"].values():
        for p in figs.values():
            assert Path(p).stat().st_size > 1000
    assert {"gains", "ratio", "triangle", "passages", "baselines-triangle", "forms"} <= set(
        data["figures"]
    )
    # one cell per form for every claim; the printed form's for the claims it ran
    for r in data["claims"]:
        cells = r["forms"]
        assert set(cells) == {"pursuit", "printed"}, r
        assert (cells["pursuit"]["measured"], cells["pursuit"]["verdict"]) == (
            r["measured"],
            r["verdict"],
        )
        if r["id"] in PRINTED_IDS:
            assert not cells["printed"]["measured"].startswith(("run failed", "not run")), r
            assert all(n.endswith("-printed") for n in cells["printed"]["runs"]), r
        else:
            assert cells["printed"]["verdict"] == paper.NOT_MEASURED, r
    assert set(data["differs_by_form"]) == {"pursuit", "printed"}
    assert "printed form: this system" in md


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_values_come_from_the_logs(quick_run) -> None:
    """The table's figures agree with the run's own summary and with e(F) recomputed from
    /world/poses alone (formation.metrics.recompute_error)."""
    from formation.world.mcaplog import read_log

    from formation import metrics

    rc, out = quick_run
    data = json.loads((out / "paper.json").read_text())
    rows = {r["id"]: r for r in data["claims"]}
    scen = load_scenario(str(out / "scenarios" / "triangle-variable.toml"))
    assert paper.check_run(str(out / "runs" / "triangle-variable" / "run.mcap"), scen) is None
    summary = json.loads((out / "runs" / "narrow" / "summary.json").read_text())
    assert rows["5c"]["values"]["robot_robot"] == summary["collisions_robot_robot"]
    assert rows["5c"]["values"]["robot_obstacle"] == summary["collisions_robot_obstacle"]
    assert (rows["5c"]["verdict"] == paper.AGREES) == (summary["collisions"] == 0)
    rl = read_log(str(out / "runs" / "triangle-variable" / "run.mcap"), exclude=("/wire/",))
    series = metrics.recompute_error(rl)
    t_eval = data["runs"]["triangle-variable"]["t_eval"]
    band = rows["7a"]["values"]["band"]
    t = [s[0] for s in series]
    e = [s[1] for s in series]
    tc = paper.settling_time(t, e, band, t_eval)
    assert rows["7a"]["values"]["time_to_converge_strict"] == pytest.approx(tc, abs=1.0)
    switches = [w[0] for w in metrics.curvature_switches(metrics.frame_series(rl))]
    inside = [(ti, ei) for ti, ei in series if ti <= t_eval + 1e-9]
    graced = metrics.time_to_converge_graced(inside, band, switches, metrics.SWITCH_GRACE)
    assert rows["7a"]["values"]["time_to_converge"] == pytest.approx(graced, abs=1.0)
    assert (rows["7a"]["verdict"] == paper.AGREES) == (graced is not None)
    # baselines: the paper's own no-fault row is the triangle-variable run
    b = next(r for r in data["baselines"] if r["law"] == "paper" and r["faults"] == "none")
    assert b["run"] == "triangle-variable"
    assert b["time_to_converge"] == rows["7a"]["values"]["time_to_converge"]


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_printed_column_is_what_its_runs_measured(quick_run) -> None:
    """The closed loop of each form on the paper's scenario: the printed column's 7a is e(F)
    recomputed from the printed run's /world/poses alone (so a diverging printed form shows as
    'differs', a converging one as 'agrees'), and the runs ran the form they are labelled by."""
    from formation.world.mcaplog import read_log

    from formation import metrics

    rc, out = quick_run
    data = json.loads((out / "paper.json").read_text())
    rows = {r["id"]: r for r in data["claims"]}
    for form, name in (("pursuit", "triangle-variable"), ("printed", "triangle-variable-printed")):
        scen = load_scenario(str(out / "scenarios" / f"{name}.toml"))
        assert scen.control.laws == form
        rl = read_log(str(out / "runs" / name / "run.mcap"), exclude=("/wire/",))
        series = metrics.recompute_error(rl)
        t_eval = data["runs"][name]["t_eval"]
        switches = [w[0] for w in metrics.curvature_switches(metrics.frame_series(rl))]
        inside = [(ti, ei) for ti, ei in series if ti <= t_eval + 1e-9]
        band = scen.control.e_2
        graced = metrics.time_to_converge_graced(inside, band, switches, metrics.SWITCH_GRACE)
        cell = rows["7a"]["forms"][form]
        assert cell["runs"] == [name]
        got = cell["values"]["time_to_converge"]
        assert (got is None) == (graced is None), (form, got, graced)
        if graced is not None:
            assert got == pytest.approx(graced, abs=1.0)
        assert cell["verdict"] == (paper.AGREES if graced is not None else paper.DIFFERS)


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_gain_rows_show_the_gains_each_form_ran(quick_run) -> None:
    """Rows 1a-1c give, per form, the (k_1, k_2) the law applied on its OTR ticks (from the
    followers' statuses): the constant run's are the constant gains, the variable run's follow
    e(d) (for the pursuit form also its offset step min(k_2 T, 1))."""
    rc, out = quick_run
    data = json.loads((out / "paper.json").read_text())
    rows = {r["id"]: r for r in data["claims"]}
    for form in ("pursuit", "printed"):
        for rid in ("1b", "1c"):
            v = rows[rid]["forms"][form]["values"]
            assert v["gains_variable_otr_ticks"] > 0 and v["gains_constant_otr_ticks"] > 0, v
            assert v["gains_constant_k_1"] == pytest.approx(0.02)
            assert v["gains_constant_k_2"] == pytest.approx(0.6)
            assert v["gains_variable_k_2"] != pytest.approx(0.6)  # eq 18's gains differ
            assert 0.0 < v["gains_variable_k_1"] <= 0.2 and 0.6 <= v["gains_variable_k_2"] <= 2.0
            text = rows[rid]["forms"][form]["measured"]
            assert ("min(k_2 T, 1)" in text) == (form == "pursuit"), text
        assert rows["1b"]["forms"]["pursuit"]["values"]["gains_constant_step"] == pytest.approx(0.6)


@pytest.mark.slow
@pytest.mark.multiprocess
def test_quick_paper_marks_what_each_row_proves(quick_run) -> None:
    """Rows that hold because the scenario sets them are marked 'by construction'; the
    passages' rows measure the sensed run and say so; the rows that measure the law beside
    them are reported; the baselines state the floor a rigid formation has on the triangle's
    R = 12 m arc (0.583 m: agents.geometry.rigid_floor)."""
    rc, out = quick_run
    data = json.loads((out / "paper.json").read_text())
    rows = {r["id"]: r for r in data["claims"]}
    for i in ("2a", "2b"):
        assert rows[i]["criterion"].startswith("by construction"), rows[i]
        assert rows[i]["verdict"] == paper.BY_CONSTRUCTION, rows[i]
    for i in ("5a", "5b", "5d", "5e", "6a"):
        assert rows[i]["criterion"].startswith("the sensed run"), rows[i]
        assert rows[i]["verdict"] in (paper.AGREES, paper.DIFFERS), rows[i]
    for i in ("5f", "5g", "6c"):
        assert rows[i]["verdict"] == paper.REPORTED, rows[i]
    assert rows["5g"]["values"]["l_min"] > 0.0
    assert rows["5g"]["values"]["safety_acts_passage"] is not None
    for b in data["baselines"]:
        assert b["floor_max"] >= 0.58, b  # the R = 12 m arc lies in the evaluation window
        assert b["floor_steady"] is not None and b["floor_steady"] < 0.1, b  # mostly straight
    md = (out / "paper.md").read_text()
    assert "By construction" in md and "Rigid floor" in md


def test_the_convergence_claim_counts_its_switches_in_words():
    """issue 32 item 8: "grace 10 s after each of 0 switches" (and "each of 1 switches")."""
    from formation.paper.claims import claims_convergence
    from tools.figures import kinematic_measured

    m = kinematic_measured("triangle-constant", delayed=True)
    inside = [t for t in m.switches if t <= m.t_eval]
    assert len(inside) >= 2  # the triangle's leader switches its curvature three times
    for switches, words in (
        ([], "after no switch;"),
        (inside[:1], "after the 1 switch;"),
        (inside[:2], "after each of 2 switches;"),
    ):
        m_n = dataclasses.replace(m, switches=switches)
        row = claims_convergence({"triangle-variable": m_n})[0]
        assert words in row.measured, row.measured

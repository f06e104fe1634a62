"""Every measured block of the README and the docs, regenerated from real runs.

A measured block sits between two marker comments in a Markdown file::

    <!-- figures:NAME -->
    ... written by this module, never by hand ...
    <!-- /figures -->

``python3 dev.py figures`` (or ``python -m tools.figures``) runs what each block needs
(real ``formation run`` / ``formation paper`` / ``formation sweep`` runs: processes over zenoh,
the pymunk world) and replaces the text between its markers; ``--check`` writes nothing and
exits 1 if a block differs from a fresh run; ``--only NAME`` regenerates some blocks. Runs go
to ``--work DIR`` (default ``runs/figures``). Every block is deterministic (lockstep, seeded
faults) except where its text says otherwise, so ``--check`` holds on any machine.

Blocks (name: what it holds, the file it is in):

- ``run-sample``: ``formation run paper-triangle``'s summary (README);
- ``paper-claims``, ``paper-baselines``: ``formation paper --baselines``'s two tables (README);
- ``sweep``: ``formation sweep paper-triangle`` over latency x loss, 2 seeds (README);
- ``frames``: the triangle's time to converge in each frame, networked and kinematic
  (docs/paper-comparison.md);
- ``circles``: wedges of 5 and 9 robots on circles of both signs, closed loop over the
  network, e(F) with the current frame's and the fixed Q(L) (docs/paper-comparison.md);
- ``forms-builtins``: every built-in in both law forms (``[control] laws``), networked
  (docs/control-extensions.md);
- ``leader-slows``: the paper's leader slowing for its formation: a slower follower, a cut
  of the leader's links, Table 1 (docs/control-extensions.md);
- ``table1-loops``: the triangle's claims on the kinematic loop (same tick, one period late)
  and over the network, judged by ``formation paper``'s criteria (docs/control-extensions.md).
- ``printed-loop``: the printed form's failure on paper-triangle, kinematic figures and
  ``formation review``'s paths and spacings of the two networked runs (written to
  docs/figures/printed-vs-pursuit-*.png) (docs/control-extensions.md);
- ``eqs-9-13``: the state carried across curvature switches, kinematic and networked
  (docs/control-extensions.md);
- ``arc-fitting``: the waypoints fit of eqs 6-8 and its networked run (docs/control-extensions.md);
- ``lockstep``: ``bench/bench_lockstep.py --json``'s performance table (README). A
  measurement of the machine, not deterministic: ``--check`` leaves it out unless named.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import math
import re
import shutil
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("tools.figures")

ROOT = Path(__file__).resolve().parents[1]
FILES = (
    "README.md",
    "docs/control-scheme.md",
    "docs/sweeps.md",
    "docs/performance.md",
    "docs/paper-comparison.md",
    "docs/control-extensions.md",
)
_BLOCK = re.compile(r"(<!-- figures:([a-z0-9-]+) -->\n)(.*?)(<!-- /figures -->)", re.S)
_OPEN = re.compile(r"<!-- figures:([a-z0-9-]+) -->")

SWEEP_LATENCY = ("0", "0.25", "0.5", "0.75", "1", "1.5", "2")
SWEEP_LOSS = ("0", "0.1", "0.3", "0.5")
SWEEP_SEEDS = "2"
SWEEP_JITTER = "0.25"  # [s] uniform, on top of each latency
CIRCLE_FROM = 160.0  # [s] the circles' steady window starts (the leader is on the circle)
RUN_TIMEOUT = 3600.0  # [s wall] per command


class FiguresError(Exception):
    """A block could not be regenerated (a run failed, a marker is broken)."""


def _cli(args: Sequence[str], cwd: Path, timeout: float = RUN_TIMEOUT, tries: int = 2) -> str:
    """Run ``formation ARGS`` in ``cwd``; its stdout, or FiguresError with its stderr tail.
    A failed command is run again (at most ``tries`` times in all) and says so on stderr: on
    a loaded machine a run can fail for reasons that are not its own (the launcher's)."""
    cmd = [sys.executable, "-m", "formation.cli", *args]
    for attempt in range(1, tries + 1):
        log.info("figures: %s", " ".join(["formation", *args]))
        p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
        if p.returncode == 0:
            return p.stdout
        tail = " | ".join((p.stderr or p.stdout).strip().splitlines()[-2:])
        log.warning(
            "figures: attempt %d of %d failed: exit %d: %s", attempt, tries, p.returncode, tail
        )
    raise FiguresError(f"formation {' '.join(args)}: exit {p.returncode}: {tail}")


def _fence(lines: Sequence[str]) -> str:
    return "```\n" + "\n".join(lines).rstrip() + "\n```\n"


# --- the blocks ------------------------------------------------------------------------------


def block_run_sample(work: Path) -> str:
    """``formation run paper-triangle``: its summary table, as printed."""
    args = ["run", "paper-triangle", "--out", "runs/paper-triangle", "--quiet"]
    for attempt in (1, 2):  # figures' own work folder: cleared, since a run is never overwritten
        shutil.rmtree(work / "runs" / "paper-triangle", ignore_errors=True)
        try:
            out = _cli(args, work, tries=1)
            break
        except FiguresError:
            if attempt == 2:
                raise
    lines = ["$ formation run paper-triangle --out runs/paper-triangle", *out.splitlines()]
    return _fence(lines)


_PAPER_DONE: set[Path] = set()  # work directories whose `formation paper` ran in this process


REUSE = {"on": False}  # --reuse: keep the paper's and the sweep's finished runs in --work


def _paper(work: Path) -> str:
    """``formation paper --baselines`` run once per call of main; its paper.md."""
    out = work / "paper"
    if REUSE["on"] and (out / "paper.md").exists():
        _PAPER_DONE.add(work)
    if work not in _PAPER_DONE:
        _cli(["paper", "--baselines", "--out", str(out)], work)
        _PAPER_DONE.add(work)
    return (out / "paper.md").read_text(encoding="utf-8")


def _table_after(md: str, start: str) -> list[str]:
    """The lines of the first Markdown table at or after the line that starts with ``start``
    (and the text lines that follow the table up to a blank line, if any)."""
    lines = md.splitlines()
    i = next(j for j, ln in enumerate(lines) if ln.startswith(start))
    while not lines[i].startswith("|"):
        i += 1
    out = []
    while i < len(lines) and lines[i].startswith("|"):
        out.append(lines[i])
        i += 1
    while i < len(lines) and lines[i].strip():  # the text right below it (one line per form)
        out.append(lines[i])
        i += 1
    return out


def block_paper_claims(work: Path) -> str:
    """``formation paper --baselines``: the claims table as it prints it (without paper.md's
    last column, how each row is measured: docs/paper-comparison.md has it)."""
    from formation.paper.report import _md_table

    lines = _table_after(_paper(work), "| #")
    table = [ln for ln in lines if ln.startswith("|")]
    tail = [ln for ln in lines if not ln.startswith("|")]
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")][:-1] for ln in table]
    return _fence([*_md_table(rows[0], rows[2:]).splitlines(), *tail])


def block_paper_baselines(work: Path) -> str:
    """``formation paper --baselines``: the baselines' table and its note."""
    md = _paper(work)
    lines = md.splitlines()
    i = lines.index("## Baselines")
    note = next(ln for ln in lines[i + 1 :] if ln.strip())
    table = [ln for ln in _table_after(md, "## Baselines") if ln.startswith("|")]
    return note + "\n\n" + _fence(table or ["(none)"])


def block_sweep(work: Path) -> str:
    """``formation sweep paper-triangle``: time to converge [s] / final e(F) [m] per cell."""
    out = work / "sweep"
    args = ["sweep", "paper-triangle", "--latency", *SWEEP_LATENCY, "--loss", *SWEEP_LOSS]
    args += ["--jitter", SWEEP_JITTER, "--seeds", SWEEP_SEEDS]
    if REUSE["on"] and (out / "sweep.json").exists():
        _cli(["sweep", "--resume", str(out)], work)  # only the cells not done yet
    else:
        _cli([*args, "--out", str(out)], work)
    with open(out / "cells.csv", newline="") as f:
        cells = list(csv.DictReader(f))
    with open(out / "sweep.csv", newline="") as f:
        runs = list(csv.DictReader(f))
    losses = [float(x) for x in SWEEP_LOSS]
    head = "| compensation, latency [s] | " + " | ".join(f"loss {x:g}" for x in losses) + " |"
    lines = [head, "|" + " --- |" * (len(losses) + 1)]
    for comp in ("on", "off"):
        for lat in SWEEP_LATENCY:
            row = []
            for loss in losses:
                c = next(
                    (
                        c
                        for c in cells
                        if c["compensation"] == comp
                        and float(c["latency"]) == float(lat)
                        and float(c["loss"]) == loss
                    ),
                    None,
                )
                row.append("-" if c is None else _cell_text(c))
            lines.append(f"| {comp}, {float(lat):g} | " + " | ".join(row) + " |")
    collisions = sum(int(float(r["collisions"] or 0)) for r in runs)
    tail = (
        f"\n{len(runs)} runs ({SWEEP_SEEDS} seeds per cell, jitter {SWEEP_JITTER} s "
        f"uniform on top of the latency, every agent link); collisions in all runs: "
        f"{collisions}. A cell: time to converge [s] (mean over the seeds that converged, "
        "'k of n' when not all did) / final e(F) [m] (mean).\n"
    )
    return "\n".join(lines) + "\n" + tail


def _cell_text(c: Mapping[str, str]) -> str:
    n, k = int(c["runs"]), int(c["converged"])
    tc = float(c["time_to_converge"]) if k else math.nan  # "never" where no seed converged
    fe = float(c["final_error"]) if c["final_error"] else math.nan
    t = "never" if k == 0 else f"{tc:g}" + ("" if k == n else f" ({k} of {n})")
    return f"{t} / {fe:.3f}"


def block_frames(work: Path) -> str:
    """The triangle's time to converge in the frame of the leader's input and in the measured
    frame, networked (the run of run-sample, or a fresh one) and on the kinematic loop."""
    from formation.world.mcaplog import read_log

    from formation import metrics

    mcap = work / "runs" / "paper-triangle" / "run.mcap"
    if not mcap.exists():
        block_run_sample(work)
    s = metrics.summarize(read_log(str(mcap), exclude=("/wire/",)))
    kin = kinematic_triangle()
    rows = [
        "| paper-triangle, band 0.5 m | networked (pymunk, zenoh) | kinematic loop |",
        "| --- | --- | --- |",
        f"| strict, frame of the leader's input u_p | {_t(s.time_to_converge_strict)} | "
        f"{_t(kin['strict'])} |",
        f"| strict, measured frame (the previous period's motion) | "
        f"{_t(s.time_to_converge_measured)} | {_t(kin['measured'])} |",
        f"| graced ({s.grace:g} s after each curvature switch), leader's input | "
        f"{_t(s.time_to_converge)} | {_t(kin['graced'])} |",
        f"| e(F) out of the band after first entering it | {_ticks(s)} | {kin['late']} |",
    ]
    return "\n".join(rows) + "\n"


def _t(v: float | None) -> str:
    return "never" if v is None or not math.isfinite(v) else f"{v:g} s"


def _ticks(s) -> str:
    return ", ".join(f"{w.t:g} s ({w.peak_e_F:.2f} m)" for w in s.switches if w.recovery) or "-"


def kinematic_triangle() -> dict[str, object]:
    """The paper-triangle scenario on tools.kinematic (followers see the leader one period
    late, as over the network): strict/graced/measured-frame times to converge."""
    from formation.agents.core import Limits
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from formation import metrics
    from tools.kinematic import paper_triangle_starts, settle_time, simulate

    sc = load_scenario("paper-triangle")
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(
        st["leader"], [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    )
    fs = {r.id: st[r.id] for r in sc.robots if r.role == "follower"}
    run = simulate(
        plan, fs, dict(sc.formation.followers), sc.control, Limits(), sc.control_period,
        sc.duration, delayed=True,
    )  # fmt: skip
    band = sc.control.e_2
    w = run.twists["leader"]
    frames = [
        (float(t), float(o / v) if v > 1e-9 else 0.0) for t, (v, o) in zip(run.t, w, strict=True)
    ]
    switches = [x[0] for x in metrics.curvature_switches(frames)]
    series = [(float(t), float(e)) for t, e in zip(run.t, run.e_F, strict=True)]
    strict = settle_time(run.t, run.e_F <= band)
    entered = next(t for t, e in series if e <= band)
    late = [f"{t:g} s ({e:.2f} m)" for t, e in series if t > entered and e > band]
    return {
        "strict": strict,
        "measured": settle_time(run.t, run.e_F_measured <= band),
        "graced": metrics.time_to_converge_graced(series, band, switches, metrics.SWITCH_GRACE),
        "late": ", ".join(late) or "-",
    }


def block_circles(work: Path) -> str:
    """Wedges on circles of both signs over the network: e(F) from CIRCLE_FROM on."""
    from formation.agents.core import Slot
    from formation.world.mcaplog import read_log
    from formation.world.scenario import load_scenario

    w5 = {"f1": Slot(2.0, 4.0), "f2": Slot(-2.0, 4.0), "f3": Slot(4.0, 8.0), "f4": Slot(-4.0, 8.0)}
    w9 = dict(load_scenario("wedge-9").formation.followers)
    rows = [
        "| formation | circle | e(F) max (mean) | e_F_fixed mean | collisions |",
        "| --- | --- | --- | --- | --- |",
    ]
    (work / "circles").mkdir(parents=True, exist_ok=True)
    for name, slots, radius, e_2 in (("wedge of 5", w5, 10.0, 1.0), ("wedge-9", w9, 30.0, 2.0)):
        for sign in (1.0, -1.0):
            tag = f"{'w5' if len(slots) == 4 else 'w9'}-r{radius:g}-{'ccw' if sign > 0 else 'cw'}"
            path = work / "circles" / f"{tag}.toml"
            path.write_text(circle_scenario(tag, slots, sign / radius, e_2), encoding="utf-8")
            _cli(["run", str(path), "--out", f"circles/{tag}", "--quiet"], work)
            rl = read_log(str(work / "circles" / tag / "run.mcap"), exclude=("/wire/",))
            err = [m for t, m in rl.channels["/formation/error"] if t >= CIRCLE_FROM]
            e = [float(m["e_F"]) for m in err]
            ef = [float(m["e_F_fixed"]) for m in err]
            turn = "counter-clockwise" if sign > 0 else "clockwise"
            rows.append(
                f"| {name} ({len(slots) + 1} robots) | R = {radius:g} m {turn} | "
                f"{max(e):.4f} m ({sum(e) / len(e):.4f} m) | {sum(ef) / len(ef):.3f} m | "
                f"{len(rl.channels.get('/world/contacts', ()))} |"
            )
    return "\n".join(rows) + "\n"


def circle_scenario(name: str, slots: Mapping, k: float, e_2: float) -> str:
    """A scenario: the leader 20 m straight then on a circle of curvature k [1/m], the
    followers starting in their straight slots (TOML text)."""
    from formation.agents.core import Pose
    from formation.agents.geometry import path_point, slot_path_position

    out = [
        f'name = "{name}"',
        f'description = "{len(slots) + 1} robots on a circle of curvature {k:g} 1/m"',
        "seed = 1",
        "duration = 260.0",
        "control_period = 1.0",
        "physics_rate = 100.0",
        "",
        '[[robots]]\nid = "leader"\nrole = "leader"\nstart = { x = 0.0, y = 0.0, yaw = 0.0 }\n',
    ]
    for f, s in slots.items():
        x, y = path_point(Pose(0.0, 0.0, 0.0), 0.0, *slot_path_position(s, 0.0))
        out.append(
            f'[[robots]]\nid = "{f}"\nrole = "follower"\n'
            f"start = {{ x = {x!r}, y = {y!r}, yaw = 0.0 }}\n"
        )
    out += [
        "[path]\nv_max = 1.0\nk_max = 0.5\n",
        "[[path.schedule]]\nlength = 20.0\nk = 0.0\n",
        f"[[path.schedule]]\nlength = 400.0\nk = {k!r}\n",
        "[formation.followers]",
        *(f"{f} = {{ d_q = {s.d_q!r}, l_q = {s.l_q!r} }}" for f, s in slots.items()),
        "",
        f"[control]\ne_2 = {e_2!r}",
    ]
    return "\n".join(out) + "\n"


# --- docs/control-extensions.md: the law forms on every built-in, the leader of the paper ---

BUILTINS = ("paper-triangle", "s-curve", "wedge-9", "narrow-passage", "wide-passage", "waypoints")
FORMS_FIRST_ARC = (30.0, 50.0)  # [s] paper-triangle's first arc, after the start's transient


def _variant_run(work: Path, tag: str, text: str, *flags: str) -> dict:
    """A ``formation run`` of scenario ``text`` into ``work/tag`` (cleared first: runs are
    never overwritten); its summary.json."""
    import json

    (work / "scenarios").mkdir(parents=True, exist_ok=True)
    path = work / "scenarios" / f"{tag}.toml"
    path.write_text(text, encoding="utf-8")
    shutil.rmtree(work / tag, ignore_errors=True)
    _cli(["run", str(path), "--out", tag, "--quiet", *flags], work)
    return json.loads((work / tag / "summary.json").read_text(encoding="utf-8"))


def _form_text(name: str, form: str) -> str:
    from formation.paper.plan import builtin_text, set_table

    return set_table(builtin_text(name), "control", {"laws": form}, f"figures: {form} form")


def block_forms_builtins(work: Path) -> str:
    """Every built-in in both law forms over the network: final and largest e(F), the time to
    converge (graced; strict in brackets), collisions."""
    from formation.paper.plan import FORMS

    rows = [
        "| scenario | form | final e(F) | max e(F) | in band for good from (strict) | "
        "collisions r-r / r-o |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    out = work / "forms"
    for name in BUILTINS:
        for form in FORMS:
            s = _variant_run(out, f"{name}-{form}", _form_text(name, form))
            rows.append(
                f"| {name} | {form} | {_m(s['final_e_F'])} | {_m(s['max_e_F'])} | "
                f"{_t(s['time_to_converge'])} ({_t(s['time_to_converge_strict'])}) | "
                f"{s['collisions_robot_robot']} / {s['collisions_robot_obstacle']} |"
            )
    return "\n".join(rows) + "\n"


def _m(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3f} m"


def block_leader_slows(work: Path) -> str:
    """The leader of the paper (eqs 4-5, slowing for its formation) on paper-triangle: f2 with
    v_wheel_max = 0.8 m/s, a 15 s cut of the leader's links, and Table 1 as it is."""
    from formation.world.mcaplog import read_log

    from formation.paper.plan import builtin_text

    base = builtin_text("paper-triangle")
    slow = base.replace(
        'id = "f2"\nrole = "follower"\n',
        'id = "f2"\nrole = "follower"\nlimits = { v_wheel_max = 0.8 }  # figures: slower f2\n',
    )
    if slow == base:
        raise FiguresError("paper-triangle: the f2 robot table is not where it was")
    runs = (
        ("f2 `v_wheel_max = 0.8`", "slow-f2", slow, ()),
        ("`--partition leader@60-75`", "cut", base, ("--partition", "leader@60-75")),
        ("Table 1", "table1", base, ()),
    )
    rows = [
        "| paper-triangle | in band for good from (strict) | max e(F) after 30 s | "
        "leader speed on the first arc (30-50 s) | the leader's reasons (ticks) |",
        "| --- | --- | --- | --- | --- |",
    ]
    out = work / "leader"
    for label, tag, text, flags in runs:
        s = _variant_run(out, tag, text, *flags)
        rl = read_log(str(out / tag / "run.mcap"))
        err = [float(m["e_F"]) for t, m in rl.channels.get("/formation/error", []) if t >= 30.0]
        a, b = FORMS_FIRST_ARC
        v = [
            float(m["robots"]["leader"]["v"])
            for t, m in rl.channels.get("/world/poses", [])
            if a <= t <= b and "leader" in m["robots"]
        ]
        reasons: dict[str, int] = {}
        for _, m in rl.channels.get("/wire/leader/group", []):
            reasons[str(m.get("reason"))] = reasons.get(str(m.get("reason")), 0) + 1
        why = ", ".join(f"{k} {n}" for k, n in sorted(reasons.items(), key=lambda x: -x[1]))
        rows.append(
            f"| {label} | {_t(s['time_to_converge'])} ({_t(s['time_to_converge_strict'])}) | "
            f"{_m(max(err) if err else None)} | "
            + (f"{sum(v) / len(v):.3f} m/s" if v else "-")
            + f" | {why or '-'} |"
        )
    return "\n".join(rows) + "\n"


TABLE1_CLAIMS = ("1a", "1b", "1c", "2a", "2b", "3a", "3b", "4a", "4b", "7a")
TABLE1_RUNS = ("triangle-variable", "triangle-constant", "triangle-r1to3", "triangle-r8to1")


def kinematic_measured(name: str, delayed: bool):
    """The paper's experiment ``name`` (formation.paper.plan) on the kinematic loop
    (tools.kinematic, the leader slowing for its formation as in the processes; followers one
    period late when ``delayed``), as a formation.paper Measured: the claims of ``formation
    paper`` judge it by the same criteria as the networked runs."""
    import dataclasses

    from formation.agents.core import Limits
    from formation.agents.trajectory import ArcSegment, GroupParams, LeaderPlan
    from formation.world.scenario import load_scenario

    from formation import metrics
    from formation.paper.measure import Measured, leader_arrival
    from formation.paper.plan import paper_experiments
    from tools.kinematic import paper_triangle_starts, simulate

    exp = next(e for e in paper_experiments() if e.name == name)
    sc = load_scenario(exp.base)
    gains = dataclasses.replace(sc.control, **dict(exp.control))
    st = paper_triangle_starts()
    plan = LeaderPlan.from_schedule(
        st["leader"], [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    )
    slots = dict(sc.formation.followers)
    fs = [r.id for r in sc.robots if r.role == "follower"]
    run = simulate(
        plan, {f: st[f] for f in fs}, slots, gains, Limits(), sc.control_period, sc.duration,
        delayed=delayed, group=GroupParams(e_2=gains.e_2),
    )  # fmt: skip
    t = [float(x) for x in run.t]
    v = run.twists["leader"][:, 0]
    w = run.twists["leader"][:, 1]
    frames = [(ti, float(o / u) if u > 1e-9 else 0.0) for ti, u, o in zip(t, v, w, strict=True)]
    arrival = leader_arrival(t, [float(u) for u in v])
    segs = {}
    for f in fs:
        out: list[tuple[float, float, str]] = []
        for ti, mode in zip(t, run.modes[f], strict=True):
            if out and out[-1][2] == mode:
                out[-1] = (out[-1][0], ti, mode)
            else:
                out.append((ti, ti, str(mode)))
        segs[f] = out
    e_d = {f: [abs(float(x) - slots[f].d_q) for x in run.d[f]] for f in fs}
    return Measured(
        name=name,
        label=name,
        band=gains.e_2,
        followers=fs,
        t=t,
        e_F=[float(x) for x in run.e_F],
        d={f: [float(x) for x in run.d[f]] for f in fs},
        l={f: [float(x) for x in run.l[f]] for f in fs},
        d_q={f: [slots[f].d_q] * len(t) for f in fs},
        l_q={f: [slots[f].l_q] * len(t) for f in fs},
        x={f: [float(p[0]) for p in run.poses[f]] for f in fs},
        spec_times=[0.0],
        modes=segs,
        collisions_rr=0,
        collisions_ro=0,
        min_spacing=float(min(run.min_distance)),
        t_eval=t[-1] if arrival is None else min(t[-1], arrival),
        passage=None,
        switches=[x[0] for x in metrics.curvature_switches(frames)],
        grace=metrics.SWITCH_GRACE,
        law_mode={f: [str(m) for m in run.modes[f]] for f in fs},
        law_e_d=e_d,
        gains=gains,
        period=sc.control_period,
    )


def block_table1_loops(work: Path) -> str:
    """The claims of the triangle (Table 1) on the kinematic loop (same tick / one period late)
    and over the network (the runs of ``formation paper``), pursuit form, judged alike."""
    from formation.world.scenario import load_scenario

    from formation.paper.claims import build_claims
    from formation.paper.measure import measure
    from formation.paper.plan import RunResult

    _paper(work)
    loops: dict[str, dict] = {}
    for tag, delayed in (("kinematic", False), ("kinematic, delayed", True)):
        loops[tag] = {n: kinematic_measured(n, delayed) for n in TABLE1_RUNS}
    net = {}
    for n in TABLE1_RUNS:
        rd = work / "paper" / "runs" / n
        res = RunResult(n, str(work / "paper" / "scenarios" / f"{n}.toml"), str(rd),
                        str(rd / "run.mcap"), 0, 0.0)  # fmt: skip
        net[n] = measure(res, load_scenario(res.scenario))
    loops["networked (pymunk, zenoh)"] = net
    cols = {tag: {r.id: r for r in build_claims(ms)} for tag, ms in loops.items()}
    first = next(iter(cols.values()))
    rows = [
        "| # | claim | paper | " + " | ".join(cols) + " |",
        "|---|---|---|" + "---|" * len(cols),
    ]
    for cid in TABLE1_CLAIMS:
        r = first[cid]
        # the gains each law applied are in formation paper's table; here the times only
        cells = [f"{c[cid].measured.split('; gains')[0]} ({c[cid].verdict})" for c in cols.values()]
        rows.append(f"| {cid} | {r.claim} | {r.paper} | " + " | ".join(cells) + " |")
    spacing = [
        "-" if ms["triangle-variable"].min_spacing is None
        else f"{ms['triangle-variable'].min_spacing:.2f} m"
        for ms in loops.values()
    ]  # fmt: skip
    rows.append("| - | min distance between robots | > 0 | " + " | ".join(spacing) + " |")
    return "\n".join(rows) + "\n"


LOCKSTEP_ARGS = ("--n", "3", "16", "--repeat", "2", "--topology", "router", "peer")


def block_lockstep(work: Path) -> str:
    """``bench/bench_lockstep.py --json``: the README's performance table, from its JSON (a
    measurement of this machine at the time, not deterministic: its load average is given)."""
    import json

    path = work / "lockstep.json"
    if not (REUSE["on"] and path.exists()):
        cmd = [sys.executable, str(ROOT / "bench" / "bench_lockstep.py"), *LOCKSTEP_ARGS]
        log.info("figures: %s", " ".join(cmd[1:]))
        p = subprocess.run(
            [*cmd, "--json", str(path)], cwd=ROOT, capture_output=True, text=True,
            timeout=RUN_TIMEOUT,
        )  # fmt: skip
        if p.returncode != 0 or not path.exists():
            tail = " | ".join((p.stderr or p.stdout).strip().splitlines()[-2:])
            raise FiguresError(f"bench_lockstep.py: exit {p.returncode}: {tail}")
    return lockstep_table(json.loads(path.read_text(encoding="utf-8")))


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def lockstep_table(doc: Mapping) -> str:
    """The performance table of a ``bench_lockstep.py --json`` document: per N and topology the
    medians of the system, the floors, their ratios, the recorder's lag and peak memory; then
    what a frame of an output costs, and the end-to-end commands' wall times."""
    rows = [
        "| robots | system: topology, recorder | ticks/s (x real time) | floor | wire floor "
        "| raw floor | system / raw | floor / raw | wire / floor | system / wire "
        "| recorder lag [s] | CPU per tick [ms] | peak RSS [MB]: agent, world, recorder, all |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    frames = []
    floors = []
    loads = []
    for entry in doc["results"]:
        med = entry.get("median")
        if med is None:
            rows.append(f"| {entry['n']} | - | failed: {'; '.join(entry['errors'])[:80]} |")
            continue
        loads += [r["load_average"][0] for r in entry["runs"]]
        for topology, derive in doc["variants"]:
            name = f"{topology}, recorder {'in batches' if derive == 'batch' else 'per tick'}"
            s = med["system"].get(f"{topology}/{derive}")
            if s is None:
                rows.append(f"| {entry['n']} | {name} | failed |")
                continue
            r = s["rss_mb"]
            rows.append(
                f"| {entry['n']} | {name} | {_f(s['ticks_per_s'], '.0f')} "
                f"({_f(s['x_real_time'], '.1f')}x) | {_f(med['floor_ticks_per_s'], '.0f')} "
                f"| {_f(med['wire_floor_ticks_per_s'], '.0f')} "
                f"| {_f(med['raw_floor_ticks_per_s'], '.0f')} | {_f(s['system_raw'], '.2f')} "
                f"| {_f(med['floor_raw'], '.2f')} | {_f(med['wire_floor'], '.2f')} "
                f"| {_f(s['system_wire'], '.2f')} | {_f(s['recorder_lag_s'], '.2f')} "
                f"| {_f(s.get('cpu_ms_per_tick'), '.2f')} "
                f"| {_f(r['agent_max'], '.1f')}, {_f(r['world'], '.1f')}, "
                f"{_f(r['recorder'], '.1f')}, {_f(r['total'], '.0f')} |"
            )
        if med.get("frame_cost_us") is not None:
            frames.append(
                f"{entry['n']} robots {_f(med['frame_cost_us'], '.0f')} µs of the tick "
                f"(wire floor {_f(med['wire_floor_ticks_per_s'], '.0f')} ticks/s, with "
                f"{med['extra_frames']:g} frames more "
                f"{_f(med['wire_floor_frames_ticks_per_s'], '.0f')}), "
                f"{_f(med.get('frame_cpu_us'), '.0f')} µs of CPU per tick "
                f"({_f(med.get('frame_cpu_us_per_agent'), '.1f')} µs per frame sent)"
            )
        floors.append(
            f"{entry['n']} robots: floor {_f(med.get('floor_cpu_ms_per_tick'), '.2f')}, wire "
            f"floor {_f(med.get('wire_floor_cpu_ms_per_tick'), '.2f')}, raw floor "
            f"{_f(med.get('raw_floor_cpu_ms_per_tick'), '.2f')}"
        )
    n_runs = len(doc["results"][0]["runs"]) if doc["results"] else 0
    text = [
        *rows,
        "",
        f"`{doc['command']}`: {doc['ticks']} ticks per "
        f"measurement, the median of {n_runs}, {doc['cores']} cores, {doc['transport']} "
        f"transport, load average {min(loads, default=0):.2f}-{max(loads, default=0):.2f} "
        "(1 min) during the measurements.",
    ]
    if frames:
        text.append(
            "What one status frame more in every agent's output costs the tick (wire floor): "
            + "; ".join(frames)
            + "."
        )
    if floors:
        text.append("CPU per tick [ms] of the floors' processes: " + "; ".join(floors) + ".")
    for key, what in (
        ("paper_triangle", "`formation run paper-triangle` (200 s at T = 1 s)"),
        ("sweep_cell", "`formation sweep paper-triangle` of one cell (1 seed)"),
    ):
        walls = [f"{w['wall_s']:.2f}" for w in doc.get(key, [])]
        if walls:
            text.append(f"{what} end to end: {', '.join(walls)} s of wall time.")
    return "\n".join(text) + "\n"


# --- docs/control-extensions.md: the printed form in closed loop, eqs 9-13, the waypoints fit ---

PRINTED_FIGURES = ("paths", "spacings")  # docs/figures/printed-vs-pursuit-NAME.png
PRINTED_ALIGNED = 0.01  # [rad] a follower "aligned" with the reference direction; [m/s] "stands"
CARRY_PATHS = (
    ("-1/12, +1/15, -1/10", ((40.0, -1 / 12), (30.0, 1 / 15), (40.0, -1 / 10))),
    ("-1/12, +1/15, -1/10, 0", ((40.0, -1 / 12), (30.0, 1 / 15), (40.0, -1 / 10), (30.0, 0.0))),
)  # [m, 1/m] arcs to arcs with two sign switches (tests/test_closed_loop.py), then a straight
CARRY_DURATION = 200.0  # [s] the longer path's end
_CARRIED = re.compile(
    r"(\w+): eqs 9-13 carried the state across (\d+) switches, max \|d - d\(poses\)\| (\S+) m"
)


def _heading_off(run, f: str, i: int) -> float:
    """[rad] follower f's heading off the reference direction at its own polar angle, tick i
    (the leader's input's frame), wrapped by the project's wrap_angle."""
    from formation.agents.core import Pose, wrap_angle
    from formation.agents.geometry import path_coords, path_heading

    lead = Pose(*(float(x) for x in run.poses[run.ids[0]][i]))
    v, w = (float(x) for x in run.twists[run.ids[0]][i])
    k = 0.0 if v < 1e-9 else w / v
    x, y, yaw = (float(q) for q in run.poses[f][i])
    sigma, _ = path_coords(lead, k, x, y)
    return wrap_angle(yaw - path_heading(lead, k, sigma))


def _spans(times: Sequence[float], gap: float = 1.5) -> str:
    """Ticks as spans ``a-b s`` (a new span after a gap > ``gap`` s)."""
    out: list[list[float]] = []
    for t in times:
        if out and t - out[-1][1] <= gap:
            out[-1][1] = t
        else:
            out.append([t, t])
    return ", ".join(f"{a:g} s" if a == b else f"{a:g}-{b:g} s" for a, b in out) or "-"


def printed_kinematic() -> dict[str, float | str]:
    """paper-triangle with ``laws = "printed"`` on the kinematic loop (tools.kinematic, the
    leader state of the same tick, the leader's own limits: the setup of
    tests/test_closed_loop.py::test_printed_form_on_paper_triangle_oscillates_in_otr_and_stops_in_sdr_on_straights):
    what the text's list of failures quotes."""
    import dataclasses

    import numpy as np
    from formation.agents.core import Limits
    from formation.agents.laws import otr_gains
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from tools.kinematic import paper_triangle_starts, simulate

    sc = load_scenario("paper-triangle")
    sched = [ArcSegment(a.length, a.k) for a in sc.path.schedule]
    st = paper_triangle_starts()
    slots = dict(sc.formation.followers)
    gains = dataclasses.replace(sc.control, laws="printed")
    plan = LeaderPlan.from_schedule(st["leader"], sched)
    run = simulate(
        plan, {f: st[f] for f in slots}, slots, gains, Limits(), sc.control_period, sc.duration,
    )  # fmt: skip
    t = run.t
    T = sc.control_period
    ends = np.cumsum([s.length for s in sched])
    # the first arc, after the initial heading regulation (ALIGN)
    arc = np.flatnonzero((run.leader_s < ends[0]) & (run.modes["f1"] != "ALIGN"))
    f1, f2 = "f1", "f2"
    head = {f: np.array([_heading_off(run, f, i) for i in arc]) for f in (f1, f2)}
    i2 = arc[int(np.argmax(run.d[f2][arc]))]
    h2 = np.abs(head[f2])
    peak2 = float(h2.max())
    k1 = abs(sched[0].k)
    v_arc = float(run.twists["leader"][arc, 0].max())
    e_d1 = abs(float(run.d[f1][0]) - slots[f1].d_q)
    k_1, _ = otr_gains(e_d1, gains)
    straight = np.flatnonzero((run.leader_s >= ends[0]) & (run.leader_s < ends[1]))
    stand = {
        f: [
            i for i in straight
            if run.modes[f][i] == "SDR" and abs(_heading_off(run, f, i)) < PRINTED_ALIGNED
            and abs(run.twists[f][i][0]) < PRINTED_ALIGNED
        ]
        for f in slots
    }  # fmt: skip
    nxt = next(i for i in range(len(t)) if run.leader_s[i] >= ends[1])
    otr = [i for i in range(len(t)) if run.modes[f1][i] == "OTR"][:5]
    return {
        "f2_d0": float(run.d[f2][0]),
        "f2_dq": slots[f2].d_q,
        "f2_dmax": float(run.d[f2][i2]),
        "f2_t_dmax": float(t[i2]),
        "f2_head": peak2,
        "f2_head_at": _spans([float(t[arc[j]]) for j in np.flatnonzero(h2 >= peak2 - 0.05)]),
        "f1_dmin": float(run.d[f1][arc].min()),
        "f1_dmax": float(run.d[f1][arc].max()),
        "f1_dq": slots[f1].d_q,
        "f1_head": float(np.abs(head[f1]).max()),
        "e_d1": e_d1,
        "k1e": k_1 * e_d1,
        "omega_p": v_arc * k1,
        "f1_v0": ", ".join(f"{run.twists[f1][i][0]:.2f}" for i in otr),
        "t_f1_v0": _spans([float(t[i]) for i in otr]),
        "radius": 1.0 / k1,
        "v_arc": v_arc,
        "v_sdr": v_arc**2 * T * k1,  # rho_f omega_p^2 T on the leader's radius
        "dsigma": math.sqrt(v_arc * T / k1),  # |k| dsigma^2 / T = v_p
        "t_straight": _spans([float(t[i]) for i in straight]),
        "v_straight": float(run.twists["leader"][straight, 0].mean()),
        "stand": {
            f: (
                _spans([float(t[i]) for i in ix]),
                float(t[ix[0]]),
                float(run.l[f][ix[0]]),
                float(t[ix[-1]]),
                float(run.l[f][ix[-1]]),
            )
            for f, ix in stand.items()
            if ix
        },  # fmt: skip
        "t_switch": float(t[nxt]),
        "d1_switch": float(run.d[f1][nxt]),
        "d2_switch": float(run.d[f2][nxt]),
        "final_e_F": float(run.e_F[-1]),
    }


def printed_text(m: Mapping[str, float | str], net: Mapping[str, float] | None = None) -> str:
    """The list of what the printed form does on paper-triangle (kinematic ``m`` of
    printed_kinematic; ``net``: final e(F) [m] of the networked runs by form)."""
    stand = [
        f"{f} at {span} (l_{f[1:]} {la:.1f} m at {ta:g} s, {lb:.1f} m at {tb:g} s"
        + (f", {(lb - la) / (tb - ta):.2f} m/s)" if tb > ta else ")")
        for f, (span, ta, la, tb, lb) in sorted(m["stand"].items())
    ]
    lines = [
        "Kinematic loop (`tools.kinematic.simulate`, the leader state of the same tick):",
        f"- eq 18 on the first (clockwise) arc: f2's offset goes from {m['f2_d0']:.1f} m through "
        f"d_q = {m['f2_dq']:g} m to {m['f2_dmax']:+.1f} m at {m['f2_t_dmax']:g} s (its heading "
        f"up to {m['f2_head']:.2f} rad off the reference direction, at {m['f2_head_at']}); "
        f"f1's offset swings between {m['f1_dmin']:.1f} and {m['f1_dmax']:.1f} m (heading up to "
        f"+-{m['f1_head']:.2f} rad) with d_q = {m['f1_dq']:g} m;",
        f"- eq 18's polar slip at e(d_1) = {m['e_d1']:.1f} m: k_1 e = {m['k1e']:.3f} rad/s "
        f"against omega_p = {m['omega_p']:.3f} rad/s; f1's speed in its first OTR ticks "
        f"({m['t_f1_v0']}): {m['f1_v0']} m/s;",
        f"- eq 21 for an aligned follower at its slot on radius {m['radius']:g} m behind a leader "
        f"at {m['v_arc']:.2f} m/s: rho_f omega_p^2 T = {m['v_sdr']:.2f} m/s; it lags until "
        f"dsigma ~ {m['dsigma']:.1f} m;",
        f"- on the straight ({m['t_straight']}, the leader at {m['v_straight']:.2f} m/s) a "
        f"follower aligned in SDR stands (|v| < {PRINTED_ALIGNED:g} m/s): "
        + ("; ".join(stand) or "none")
        + ";",
        f"- at the next curvature switch (t = {m['t_switch']:g} s) the offsets of eq 14 in the "
        f"new frame are d_1 = {m['d1_switch']:.1f} m and d_2 = {m['d2_switch']:.1f} m; final "
        f"e(F) {m['final_e_F']:.1f} m.",
    ]
    if net:
        lines.append(
            "\nNetworked (`formation run paper-triangle`, `[control] laws` set), final e(F): "
            + ", ".join(f"{form} {e:.3f} m" for form, e in net.items())
            + "."
        )
    lines.append("")
    lines += [
        f"![{n}: printed and pursuit form, paper-triangle, networked]"
        f"(figures/printed-vs-pursuit-{n}.png)"
        for n in PRINTED_FIGURES
    ]
    return "\n".join(lines) + "\n"


_FORMS_DONE: set[Path] = set()  # run folders of _forms_runs made in this process


def _forms_runs(work: Path, name: str, forms: Sequence[str] = ("pursuit", "printed")):
    """The networked runs of built-in ``name`` in the law ``forms``: form -> folder in
    ``work/forms`` (forms-builtins' names; run once per process, kept with --reuse)."""
    out = work / "forms"
    runs = {}
    for form in forms:
        tag = f"{name}-{form}"
        done = REUSE["on"] and (out / tag / "summary.json").exists()
        if out / tag not in _FORMS_DONE and not done:
            _variant_run(out, tag, _form_text(name, form))
        _FORMS_DONE.add(out / tag)
        runs[form] = out / tag
    return runs


def block_printed_loop(work: Path) -> str:
    """The printed form on paper-triangle: the kinematic loop's figures of its failure, the
    networked runs' final e(F), and formation review's paths and spacings figures of the two
    networked runs (written to docs/figures/printed-vs-pursuit-*.png)."""
    import json

    from formation import review

    runs = _forms_runs(work, "paper-triangle")
    order = ("printed", "pursuit")
    data = [review.load_run(str(runs[f] / "run.mcap"), label=f"laws = {f}") for f in order]
    plots = {"paths": review.plot_paths, "spacings": review.plot_spacings}
    for n in PRINTED_FIGURES:
        buf = io.BytesIO()
        plots[n](data).savefig(buf, format="png", dpi=130)
        _write_if_changed(ROOT / "docs" / "figures" / f"printed-vs-pursuit-{n}.png", buf.getvalue())
    net = {
        f: float(json.loads((runs[f] / "summary.json").read_text(encoding="utf-8"))["final_e_F"])
        for f in order
    }
    return printed_text(printed_kinematic(), net)


def _write_if_changed(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` unless it holds them already (a fresh figure is not touched).
    The blocks get no --root and no --check: an image goes to this repository's docs/figures
    and is written even under --check when it differs."""
    if path.exists() and path.read_bytes() == data:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    log.info("figures: wrote %s", path)


def carried_in_logs(texts: Sequence[str]) -> dict[str, tuple[int, float]]:
    """follower -> (switches carried, largest |d - d(poses)| [m]) from the agents' logs (the
    line each follower writes at exit, agents/agent.py)."""
    out = {}
    for text in texts:
        for m in _CARRIED.finditer(text):
            out[m.group(1)] = (int(m.group(2)), float(m.group(3)))
    return out


def carry_kinematic() -> list[tuple[str, bool, int, float]]:
    """Eqs 9-13 in the kinematic loop (tools.kinematic's carry_err) on CARRY_PATHS, same tick
    and one period late: (path, delayed, carried ticks, largest difference [m])."""
    import numpy as np
    from formation.agents.core import Gains, Limits
    from formation.agents.trajectory import ArcSegment, LeaderPlan
    from formation.world.scenario import load_scenario

    from tools.kinematic import paper_triangle_starts, simulate

    st = paper_triangle_starts()
    slots = dict(load_scenario("paper-triangle").formation.followers)
    rows = []
    for label, segs in CARRY_PATHS:
        plan = LeaderPlan.from_schedule(st["leader"], [ArcSegment(a, k) for a, k in segs])
        for delayed in (False, True):
            run = simulate(
                plan, {f: st[f] for f in slots}, slots, Gains(), Limits(), 1.0, CARRY_DURATION,
                delayed=delayed,
            )  # fmt: skip
            c = run.carry_err[~np.isnan(run.carry_err)]
            rows.append((label, delayed, int(c.size), float(c.max()) if c.size else math.nan))
    return rows


def carry_text(kin: Sequence[tuple[str, bool, int, float]], net: Mapping[str, tuple]) -> str:
    """The eqs 9-13 block: the kinematic rows of carry_kinematic, the networked followers'."""
    rows = [
        "| loop | leader path (curvature [1/m]) | leader state | carried ticks or switches | "
        "max difference to the state from the poses |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, delayed, n, worst in kin:
        rows.append(
            f"| kinematic, ticks (the larger of the followers) | {label} | "
            f"{'one period late' if delayed else 'same tick'} | {n} | {worst:.2g} m |"
        )
    for f, (n, worst) in sorted(net.items()):
        rows.append(
            f"| networked paper-triangle, {f}'s log | the built-in's | one period late, "
            f"predicted | {n} | {worst:.2g} m |"
        )
    return "\n".join(rows) + "\n"


def block_eqs_9_13(work: Path) -> str:
    """Eqs 9-13 in the loop: kinematic carry_err, and each follower's count and largest
    difference logged at exit in the networked paper-triangle run (the pursuit run of
    forms-builtins' paper-triangle)."""
    run = _forms_runs(work, "paper-triangle", ("pursuit",))["pursuit"]
    logs = [p.read_text(encoding="utf-8") for p in sorted((run / "logs").glob("*.log"))]
    net = carried_in_logs(logs)
    if not net:
        raise FiguresError(f"{run}/logs: no follower logged its eqs 9-13 line")
    return carry_text(carry_kinematic(), net)


WAYPOINT_VARIANTS = ((2, 1), (5, 1), (2, 0))  # (samples per arc, look-ahead): X8's, then not
NEAR_K_MAX = 0.9  # an arc "at k_max": |k| >= NEAR_K_MAX k_max


def waypoint_fit(
    name: str = "waypoints", step: float = 0.05, samples_per_arc: int = 2, look_ahead: int = 1
) -> dict[str, float]:
    """The fit of eqs 6-8 of built-in ``name`` (the leader's own call,
    LeaderPlan.from_waypoints, or with other ``samples_per_arc`` / ``look_ahead``): counts,
    largest |k|, arcs at k_max, each waypoint's distance to the fitted path (sampled every
    ``step`` m) and the end's distance to the last waypoint."""
    from formation.agents.trajectory import LeaderPlan
    from formation.world.scenario import load_scenario

    sc = load_scenario(name)
    leader = next(r for r in sc.robots if r.role == "leader")
    plan = LeaderPlan.from_waypoints(
        leader.start, sc.path.waypoints, sc.path.k_max, samples_per_arc, look_ahead
    )
    n = max(2, math.ceil(plan.length / step) + 1)
    pts = [plan.pose_at(plan.length * i / (n - 1)) for i in range(n)]
    dist = [min(math.hypot(p.x - x, p.y - y) for p in pts) for x, y in sc.path.waypoints]
    end = pts[-1]
    wx, wy = sc.path.waypoints[-1]
    return {
        "waypoints": len(sc.path.waypoints),
        "arcs": len(plan.segments),
        "k_abs_max": max(abs(s.k) for s in plan.segments),
        "k_max": sc.path.k_max,
        "dist_max": max(dist),
        "dist_mean": sum(dist) / len(dist),
        "end": math.hypot(end.x - wx, end.y - wy),
        "length": plan.length,
        "at_k_max": sum(abs(s.k) >= NEAR_K_MAX * sc.path.k_max for s in plan.segments),
        "samples_per_arc": samples_per_arc,
        "look_ahead": look_ahead,
    }


def waypoint_text(
    fit: Mapping[str, float], s: Mapping | None, variants: Sequence[Mapping] = ()
) -> str:
    """The arc-fitting block: the fit (waypoint_fit), the networked run's summary.json, and
    the fits of other ``variants`` (waypoint_fit's, X8's choice first) as a table."""
    lines = [
        f"{fit['waypoints']:g} waypoints fitted by {fit['arcs']:g} arcs ({fit['length']:.1f} m), "
        f"|k| <= {fit['k_abs_max']:.3f} 1/m (k_max = {fit['k_max']:g} 1/m); every waypoint "
        f"within {fit['dist_max']:.2f} m of the fitted path (mean {fit['dist_mean']:.2f} m); "
        f"the path ends {fit['end']:.2f} m from the last waypoint."
    ]
    if s is not None:
        lines.append(
            f"Networked run (pursuit form): e(F) in band for good from "
            f"{_t(s['time_to_converge'])} (strict {_t(s['time_to_converge_strict'])}), final "
            f"{_m(s['final_e_F'])}, collisions r-r / r-o {s['collisions_robot_robot']} / "
            f"{s['collisions_robot_obstacle']}."
        )
    if variants:
        lines += [
            "",
            "| samples per arc, look-ahead [groups] | arcs | end to the last waypoint | "
            f"largest waypoint distance | arcs at {NEAR_K_MAX:g} k_max or more |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {v['samples_per_arc']:g}, {v['look_ahead']:g} | {v['arcs']:g} | {v['end']:.2f} m "
            f"| {v['dist_max']:.2f} m | {v['at_k_max']:g} |"
            for v in variants
        ]
    return "\n".join(lines) + "\n"


def block_arc_fitting(work: Path) -> str:
    """Built-in waypoints: the fit of eqs 6-8 and the networked run (forms-builtins' pursuit
    run of it)."""
    import json

    run = _forms_runs(work, "waypoints", ("pursuit",))["pursuit"]
    s = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    variants = [waypoint_fit(samples_per_arc=a, look_ahead=b) for a, b in WAYPOINT_VARIANTS]
    return waypoint_text(waypoint_fit(), s, variants)


@dataclass(frozen=True, slots=True)
class Block:
    name: str
    make: Callable[[Path], str]
    deterministic: bool = True


BLOCKS = {
    b.name: b
    for b in (
        Block("run-sample", block_run_sample),
        Block("frames", block_frames),
        Block("circles", block_circles),
        Block("paper-claims", block_paper_claims),
        Block("paper-baselines", block_paper_baselines),
        Block("sweep", block_sweep),
        Block("forms-builtins", block_forms_builtins),
        Block("leader-slows", block_leader_slows),
        Block("table1-loops", block_table1_loops),
        Block("printed-loop", block_printed_loop),
        Block("eqs-9-13", block_eqs_9_13),
        Block("arc-fitting", block_arc_fitting),
        Block("lockstep", block_lockstep, deterministic=False),
    )
}


# --- the files -------------------------------------------------------------------------------


def blocks_in(text: str) -> dict[str, str]:
    """The measured blocks of a Markdown text: name -> content. FiguresError for a marker
    without its end or a name twice."""
    found = {m.group(2): m.group(3) for m in _BLOCK.finditer(text)}
    opened = _OPEN.findall(text)
    if len(opened) != len(found) or len(set(opened)) != len(opened):
        raise FiguresError(f"unclosed or repeated markers: {sorted(opened)}")
    return found


def replace_blocks(text: str, contents: Mapping[str, str]) -> str:
    """``text`` with the blocks named in ``contents`` replaced (others kept)."""
    blocks_in(text)

    def sub(m: re.Match) -> str:
        name = m.group(2)
        if name not in contents:
            return m.group(0)
        body = contents[name]
        return m.group(1) + body + ("" if body.endswith("\n") else "\n") + m.group(4)

    return _BLOCK.sub(sub, text)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="formation-figures",
        description="Regenerate the measured blocks of the README and docs from real runs.",
    )
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"blocks: {', '.join(BLOCKS)}")
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if stale")
    ap.add_argument("--work", default="runs/figures", help="directory for the runs")
    ap.add_argument("--root", default=str(ROOT), help="the repository (README.md, docs/)")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="keep the finished runs of an earlier call in --work (formation paper's paper.md, "
        "formation sweep's runs with a summary.json)",
    )
    ns = ap.parse_args(argv)
    REUSE["on"] = ns.reuse
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    # a measurement of the machine (deterministic=False) is checked only when named
    names = list(ns.only or (n for n, b in BLOCKS.items() if b.deterministic or not ns.check))
    unknown = [n for n in names if n not in BLOCKS]
    if unknown:
        print(f"formation-figures: error: --only: unknown block {unknown[0]!r}", file=sys.stderr)
        return 2
    root = Path(ns.root)
    texts = {}
    try:
        for rel in FILES:
            texts[rel] = (root / rel).read_text(encoding="utf-8")
            blocks_in(texts[rel])
    except (OSError, FiguresError) as e:
        print(f"formation-figures: error: {rel}: {e}", file=sys.stderr)
        return 2
    work = Path(ns.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    contents: dict[str, str] = {}
    try:
        for n in names:
            contents[n] = BLOCKS[n].make(work)
    except (FiguresError, subprocess.TimeoutExpired) as e:
        print(f"formation-figures: {e}", file=sys.stderr)
        return 1
    stale = []
    for rel, text in texts.items():
        new = replace_blocks(text, contents)
        present = [n for n in contents if n in blocks_in(text)]
        for n in present:
            if blocks_in(new)[n] != blocks_in(text)[n]:
                stale.append(f"{rel}:{n}")
        if not ns.check and new != text:
            (root / rel).write_text(new, encoding="utf-8")
    missing = [n for n in contents if not any(n in blocks_in(t) for t in texts.values())]
    for n in missing:
        print(f"formation-figures: block {n!r} has no markers in {', '.join(FILES)}")
    if ns.check:
        for s in stale:
            print(f"stale: {s}")
        return 1 if stale else 0
    print(f"updated: {', '.join(stale) or 'nothing (all blocks fresh)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

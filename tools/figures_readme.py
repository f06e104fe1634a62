"""The measured blocks of the README and docs/paper-comparison.md (:mod:`tools.figures`): a
run's summary, ``formation paper``'s claims and baselines, the sweep, the frames, the circles,
and the lockstep bench's table."""

from __future__ import annotations

import csv
import math
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

from tools.figures_run import REUSE, ROOT, RUN_TIMEOUT, FiguresError, _cli, _fence, log

SWEEP_LATENCY = ("0", "0.25", "0.5", "0.75", "1", "1.5", "2")
SWEEP_LOSS = ("0", "0.1", "0.3", "0.5")
SWEEP_SEEDS = "2"
SWEEP_JITTER = "0.25"  # [s] uniform, on top of each latency
CIRCLE_FROM = 160.0  # [s] the circles' steady window starts (the leader is on the circle)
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
